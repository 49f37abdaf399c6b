//! f1tenth_gym's own LiDAR (`ScanSimulator2D`, f1tenth_gym v0.2.1), ray
//! marching over a distance field, kept beside the exact caster of
//! [`crate::map`] because f1tenth_gym's collision test reads *its* ranges
//! (see [`crate::ttc`]), and those run about half a cell longer than exact.
//!
//! The field: `dt[r][c] = resolution * |(r, c) - nearest wall cell|`, the
//! Euclidean distance between cell centres (scipy's `distance_transform_edt`;
//! walls are pixels <= 128, row 0 at the bottom). A beam is sphere traced
//! from the pose:
//!
//! ```text
//! d = dt(x, y); total = d
//! while d > 1e-4 and total <= max_range:  x += d cos; y += d sin; d = dt(x, y); total += d
//! range = min(total, max_range)
//! ```
//!
//! It stops only inside a wall cell (dt = 0 there, >= one cell elsewhere).
//! A point off the map reads `dt[-1][-1]` (numpy's last cell), as
//! f1tenth_gym does. Beam angles are quantised: the beam's angle index
//! `theta_dis * angle / 2 pi` (theta_dis = 2000) is truncated to an integer
//! k, whose sine and cosine are those of `linspace(0, 2 pi, 2000)[k]`, that
//! is `k * 2 pi / 1999`. All in f64, as numpy computes it.

use crate::map::OccupancyMap;
use std::f64::consts::PI;

const THETA_DIS: usize = 2000;
const EPS: f64 = 0.0001;

/// The distance field and the angle tables of f1tenth_gym's scanner for one map.
#[derive(Debug, Clone)]
pub struct GymScan {
    width: usize,
    height: usize,
    resolution: f64,
    origin: (f64, f64),
    orig_c: f64,
    orig_s: f64,
    dt: Vec<f64>,
    sines: Vec<f64>,
    cosines: Vec<f64>,
}

impl GymScan {
    pub fn new(map: &OccupancyMap) -> Self {
        let info = map.info;
        let d2 = crate::map::squared_distance_to_walls(info.width, info.height, map.walls());
        let dt = d2
            .iter()
            .map(|&q| info.resolution * (q as f64).sqrt())
            .collect();
        let step = 2.0 * PI / (THETA_DIS - 1) as f64;
        let (sines, cosines) = (0..THETA_DIS)
            .map(|k| {
                let a = if k == THETA_DIS - 1 {
                    2.0 * PI
                } else {
                    k as f64 * step
                };
                a.sin_cos()
            })
            .unzip();
        Self {
            width: info.width,
            height: info.height,
            resolution: info.resolution,
            origin: (info.origin[0], info.origin[1]),
            orig_c: info.origin[2].cos(),
            orig_s: info.origin[2].sin(),
            dt,
            sines,
            cosines,
        }
    }

    /// `dt` at a world point (f1tenth_gym's `xy_2_rc` then `dt[r, c]`).
    fn distance(&self, x: f64, y: f64) -> f64 {
        let (xt, yt) = (x - self.origin.0, y - self.origin.1);
        let xr = xt * self.orig_c + yt * self.orig_s;
        let yr = -xt * self.orig_s + yt * self.orig_c;
        let res = self.resolution;
        if xr < 0.0 || xr >= self.width as f64 * res || yr < 0.0 || yr >= self.height as f64 * res {
            return self.dt[self.dt.len() - 1];
        }
        let (c, r) = ((xr / res) as usize, (yr / res) as usize);
        self.dt[r * self.width + c]
    }

    fn trace(&self, mut x: f64, mut y: f64, theta_index: f64, max_range: f64) -> f64 {
        let k = theta_index as usize;
        let (s, c) = (self.sines[k], self.cosines[k]);
        let mut d = self.distance(x, y);
        let mut total = d;
        while d > EPS && total <= max_range {
            x += d * c;
            y += d * s;
            d = self.distance(x, y);
            total += d;
        }
        total.min(max_range)
    }

    /// A scan of `beams` beams over `fov` from pose (x, y, yaw), no noise,
    /// into `out` (f1tenth_gym's `get_scan`).
    pub fn scan(
        &self,
        [x, y, yaw]: [f64; 3],
        beams: usize,
        fov: f64,
        max_range: f64,
        out: &mut Vec<f64>,
    ) {
        out.clear();
        let dis = THETA_DIS as f64;
        let increment = if beams > 1 {
            dis * (fov / (beams - 1) as f64) / (2.0 * PI)
        } else {
            0.0
        };
        let mut index = dis * (yaw - fov / 2.0) / (2.0 * PI);
        index %= dis;
        while index < 0.0 {
            index += dis;
        }
        for _ in 0..beams {
            out.push(self.trace(x, y, index, max_range));
            index += increment;
            while index >= dis {
                index -= dis;
            }
        }
    }
}
