//! The 2-D LiDAR: beam i points at `yaw - fov/2 + i * fov/(beams - 1)` (right
//! to left, the ROS LaserScan order), returns the distance to the first wall
//! cell (see [`OccupancyMap::cast_fan`]) plus optional Gaussian noise, clamped to
//! [0, `max_range`] (the noise: [`crate::noise`]), then shortened to any other car it meets (exact, no
//! noise). That is f1tenth_gym's order: the walls' scan with its noise
//! first (its collision test reads that one, see [`crate::ttc`]), the other
//! cars cast in after.

use crate::collision::Footprint;
use crate::map::OccupancyMap;
use crate::noise::RangeNoise;
use parry2d_f64::math::{Point, Vector};
use parry2d_f64::query::{Ray, RayCast};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// How the walls' ranges are computed.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::Display,
    strum::VariantNames,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase")]
pub enum LidarModel {
    /// The exact first wall cell a beam enters ([`OccupancyMap::cast_fan`]).
    #[default]
    Exact,
    /// f1tenth_gym's ray marching ([`crate::gym_scan`]): about half a cell
    /// longer, beam angles quantised; no mount offset.
    Gym,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarConfig {
    pub beams: usize,
    /// Field of view in radians.
    pub fov: f64,
    pub max_range: f64,
    /// Standard deviation of the Gaussian range noise in metres; 0 turns it off.
    pub noise_std: f64,
    /// Sensor position ahead of the car's pose along its heading, metres.
    pub mount_offset: f64,
    /// The walls' ranges: `exact` or `gym` (f1tenth_gym's ray marching).
    pub model: LidarModel,
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self {
            beams: 1080,
            fov: 4.7,
            max_range: 30.0,
            noise_std: 0.01,
            mount_offset: 0.0,
            model: LidarModel::Exact,
        }
    }
}

impl LidarConfig {
    pub fn angle_increment(&self) -> f64 {
        if self.beams > 1 {
            self.fov / (self.beams - 1) as f64
        } else {
            0.0
        }
    }
    pub fn angle_min(&self) -> f64 {
        -self.fov / 2.0
    }

    /// | field | range |
    /// |---|---|
    /// | beams | [1, 8192] |
    /// | fov | (0, 2 pi] rad |
    /// | max_range | (0, 200] m |
    /// | noise_std | [0, 10] m |
    /// | mount_offset | [-2, 2] m; 0 with `model = "gym"` |
    pub fn validate(&self, f: &bounds::Fields) -> Result<(), bounds::Invalid> {
        f.int("beams", self.beams, 1, 8192)?;
        f.positive("fov", self.fov, std::f64::consts::TAU)?;
        f.positive("max_range", self.max_range, 200.0)?;
        f.float("noise_std", self.noise_std, 0.0, 10.0)?;
        f.float("mount_offset", self.mount_offset, -2.0, 2.0)?;
        // f1tenth_gym's LiDAR sits at the pose: its model has no offset.
        if self.model == LidarModel::Gym && self.mount_offset != 0.0 {
            return Err(f.invalid(
                "mount_offset",
                self.mount_offset,
                "0 with model = \"gym\" (f1tenth_gym's LiDAR sits at the pose)",
            ));
        }
        Ok(())
    }
}

/// A LiDAR with its beam directions precomputed.
#[derive(Debug, Clone)]
pub struct Lidar {
    pub config: LidarConfig,
    /// (cos, sin) of each beam's angle relative to the heading.
    dirs: Vec<(f64, f64)>,
    noise: Option<RangeNoise>,
}

impl Lidar {
    pub fn new(config: LidarConfig) -> Self {
        let inc = config.angle_increment();
        let dirs = (0..config.beams)
            .map(|i| {
                let a = config.angle_min() + i as f64 * inc;
                (a.cos(), a.sin())
            })
            .collect();
        let noise = (config.noise_std > 0.0).then_some(RangeNoise {
            std: config.noise_std as f32,
        });
        Self {
            config,
            dirs,
            noise,
        }
    }

    /// Scans from pose (x, y, yaw) into `out` (resized to `beams`), seeing the
    /// map and the footprints in `cars` (which must not include the scanning car).
    pub fn scan<R: Rng>(
        &self,
        map: &OccupancyMap,
        pose: [f64; 3],
        cars: &[Footprint],
        rng: &mut R,
        out: &mut Vec<f32>,
    ) {
        self.scan_walls(map, pose, rng, out);
        self.add_cars(pose, cars, out);
    }

    /// The sensor's position for a car pose.
    fn sensor(&self, [x, y, yaw]: [f64; 3]) -> (f64, f64) {
        let (s, c) = yaw.sin_cos();
        (
            x + self.config.mount_offset * c,
            y + self.config.mount_offset * s,
        )
    }

    /// The walls alone (the exact caster), with the noise.
    pub fn scan_walls<R: Rng>(
        &self,
        map: &OccupancyMap,
        pose: [f64; 3],
        rng: &mut R,
        out: &mut Vec<f32>,
    ) {
        self.cast_walls(map, pose, out);
        if let Some(noise) = &self.noise {
            noise.add_to(rng, out, self.config.max_range as f32);
        }
    }

    /// The walls alone, exact, no noise.
    pub fn cast_walls(&self, map: &OccupancyMap, pose: [f64; 3], out: &mut Vec<f32>) {
        let (sx, sy) = self.sensor(pose);
        map.cast_fan(sx, sy, pose[2], &self.dirs, self.config.max_range, out);
    }

    /// One noise sample per beam into `out` (empty without noise), drawn
    /// as [`Self::scan_walls`] draws them.
    pub fn draw_noise<R: Rng>(&self, rng: &mut R, out: &mut Vec<f32>) {
        out.clear();
        if let Some(noise) = &self.noise {
            out.resize(self.dirs.len(), 0.0);
            noise.fill(rng, out);
        }
    }

    /// Shortens a scan taken from `pose` to the footprints in `cars`.
    pub fn add_cars(&self, pose: [f64; 3], cars: &[Footprint], out: &mut [f32]) {
        self.add_cars_but(pose, cars, usize::MAX, out);
    }

    /// [`Self::add_cars`] for every footprint but `cars[skip]` (the
    /// scanning car's own).
    pub fn add_cars_but(&self, pose: [f64; 3], cars: &[Footprint], skip: usize, out: &mut [f32]) {
        let (sx, sy) = self.sensor(pose);
        for (k, car) in cars.iter().enumerate() {
            if k != skip {
                self.add_car(sx, sy, pose[2], car, out);
            }
        }
    }

    /// Shortens the beams that hit `car`; only beams within the angular span
    /// of its bounding circle are cast.
    fn add_car(&self, sx: f64, sy: f64, yaw: f64, car: &Footprint, out: &mut [f32]) {
        let n = self.dirs.len();
        if n == 0 {
            return;
        }
        let (dx, dy) = (car.x - sx, car.y - sy);
        let dist = dx.hypot(dy);
        let r = car.radius();
        if dist - r > self.config.max_range {
            return;
        }
        let shape = car.shape();
        let iso = car.isometry();
        let inc = self.config.angle_increment();
        let (first, last) = if dist <= r || inc <= 0.0 {
            (0i64, n as i64 - 1)
        } else {
            let centre = wrap_pi(dy.atan2(dx) - yaw) - self.config.angle_min();
            let half = (r / dist).asin();
            (
                ((centre - half) / inc).floor() as i64,
                ((centre + half) / inc).ceil() as i64,
            )
        };
        let (s, c) = yaw.sin_cos();
        for i in first.max(0)..=last.min(n as i64 - 1) {
            let (bc, bs) = self.dirs[i as usize];
            let ray = Ray::new(
                Point::new(sx, sy),
                Vector::new(c * bc - s * bs, s * bc + c * bs),
            );
            let current = out[i as usize] as f64;
            if let Some(toi) = shape.cast_ray(&iso, &ray, current, true) {
                if toi < current {
                    out[i as usize] = toi as f32;
                }
            }
        }
    }
}

fn wrap_pi(a: f64) -> f64 {
    let two_pi = 2.0 * std::f64::consts::PI;
    let mut a = a.rem_euclid(two_pi);
    if a > std::f64::consts::PI {
        a -= two_pi;
    }
    a
}
