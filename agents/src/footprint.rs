//! The footprint barrier filter: a steering filter that keeps the car's
//! whole body clear of every beam of the scan over a short horizon.
//!
//! The paper's filter ([`crate::cbf`]) constrains the rate of one number,
//! the closest beam's range minus a margin. On a corridor narrower than
//! twice that beam's reach (icra2025: 0.9 m), the closest beam is always a
//! wall, often the inner wall at a hairpin's entry, and pushing away from it
//! sends the car wide into the outer one (docs/learned.md, "Why the paper's
//! CBF adds collisions on icra2025"). This filter takes the barrier over the
//! whole body and a short future instead:
//!
//! ```text
//! points   p_i = (o + r_i cos th_i, r_i sin th_i)   every beam with 0 < r_i < max_range
//!                                                    (o: the LiDAR ahead of the pose)
//! h(x)     = min_i  box_clearance(p_i, footprint(x))  footprint: length x width + margin
//! x(t; d)  = the kinematic bicycle at the centre of gravity from the current
//!            speed v and the last sent steering, the steering moving to d at
//!            <= sv_max, the speed to rule(d) at <= a_max:
//!              beta = atan(lr / L tan delta)
//!              x' = v cos(psi + beta), y' = v sin(psi + beta),
//!              psi' = v cos(beta) tan(delta) / L
//! safe(d)  = h(x(k dt; d)) > 0 for k = 1 .. T / dt   (the scan taken as fixed)
//! d*       = argmin |d - d_raw|  over d in {d_raw} U linspace(-s_max, s_max, n)
//!            s.t. safe(d)
//! ```
//!
//! A safe raw command passes unchanged (the filter never steers a car that
//! is not about to touch anything). When no candidate is safe, the one whose
//! first contact comes latest is returned (ties: the one closest to d_raw).
//! The constraint is not convex in d (a wall on each side makes the safe set
//! an interval or several), so the one-variable problem is solved by
//! enumeration, not by a QP. Cost: one rollout (T / dt poses, each tested
//! against the points within reach) per candidate; a tick whose raw command
//! is safe tests one rollout.

use crate::filtered::Filtered;
use crate::ftg::SpeedConfig;
use serde::{Deserialize, Serialize};

/// The footprint filter's parameters (the body and limits default to
/// f1tenth_gym's car).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FootprintConfig {
    /// Look-ahead (s).
    pub horizon: f64,
    /// Rollout step (s).
    pub dt: f64,
    /// Added round the body on every side (m).
    pub margin: f64,
    pub length: f64,
    pub width: f64,
    /// Centre of gravity to the front and rear axles (m).
    pub lf: f64,
    pub lr: f64,
    /// The car's steering limit (rad): the candidates span +-s_max.
    pub s_max: f64,
    /// Steering rate and acceleration limits of the rollout.
    pub sv_max: f64,
    pub a_max: f64,
    /// The LiDAR ahead of the pose (m): the arena's `lidar.mount_offset`.
    pub lidar_offset: f64,
    /// Candidates on the grid (odd: straight ahead is one).
    pub candidates: usize,
}

impl Default for FootprintConfig {
    fn default() -> Self {
        Self {
            horizon: 0.2,
            dt: 0.02,
            margin: 0.02,
            length: 0.58,
            width: 0.31,
            lf: 0.15875,
            lr: 0.17145,
            s_max: 0.4189,
            sv_max: 3.2,
            a_max: 9.51,
            lidar_offset: 0.0,
            candidates: 21,
        }
    }
}

impl FootprintConfig {
    /// | field | range |
    /// |---|---|
    /// | horizon | (0, 5] s |
    /// | dt | (0, 1] s, <= horizon |
    /// | margin | [0, 1] m |
    /// | length, width | (0, 4] m |
    /// | lf, lr | (0, 2] m |
    /// | s_max | (0, 1.57] rad |
    /// | sv_max, a_max | (0, 100] |
    /// | lidar_offset | [-2, 2] m |
    /// | candidates | [3, 201] |
    pub fn validate(&self, f: &bounds::Fields) -> Result<(), bounds::Invalid> {
        f.positive("horizon", self.horizon, 5.0)?;
        f.positive("dt", self.dt, self.horizon.min(1.0))?;
        f.float("margin", self.margin, 0.0, 1.0)?;
        f.positive("length", self.length, 4.0)?;
        f.positive("width", self.width, 4.0)?;
        f.positive("lf", self.lf, 2.0)?;
        f.positive("lr", self.lr, 2.0)?;
        f.positive("s_max", self.s_max, 1.57)?;
        f.positive("sv_max", self.sv_max, 100.0)?;
        f.positive("a_max", self.a_max, 100.0)?;
        f.float("lidar_offset", self.lidar_offset, -2.0, 2.0)?;
        f.int("candidates", self.candidates, 3, 201)
    }

    fn steps(&self) -> usize {
        (self.horizon / self.dt).round().max(1.0) as usize
    }
}

/// The filter with its point buffer.
#[derive(Debug, Clone, Default)]
pub struct FootprintFilter {
    pub config: FootprintConfig,
    px: Vec<f32>,
    py: Vec<f32>,
    /// cos and sin of each beam's angle, for the scan layout in `layout`.
    trig: Vec<(f32, f32)>,
    layout: (f32, f32, usize),
    /// The candidates, nearest the raw command first (reused tick to tick).
    grid: Vec<f64>,
    /// A rollout's poses and the points near its footprints (reused).
    scratch: Scratch,
}

/// The buffers of one rollout, kept from candidate to candidate.
#[derive(Debug, Clone, Default)]
struct Scratch {
    /// (x, y, sin psi, cos psi) at each step.
    poses: Vec<(f32, f32, f32, f32)>,
    near: Vec<(f32, f32)>,
}

/// A candidate's rollout: the first step whose footprint holds a point.
/// The poses come first; only the points inside the bounding box of the
/// footprints' circumcircles (about the swept corridor ahead, a fraction of
/// the points within reach) are then tested step by step: the same answer
/// as testing every point at every step.
#[allow(clippy::too_many_arguments)]
fn first_contact(
    c: &FootprintConfig,
    px: &[f32],
    py: &[f32],
    v0: f64,
    steer0: f64,
    steer: f64,
    speed: f64,
    scratch: &mut Scratch,
) -> Option<usize> {
    let Scratch { poses, near } = scratch;
    let wheelbase = c.lf + c.lr;
    let (hl, hw) = (
        (c.length / 2.0 + c.margin) as f32,
        (c.width / 2.0 + c.margin) as f32,
    );
    let target = steer.clamp(-c.s_max, c.s_max);
    let (dsv, dv) = (c.sv_max * c.dt, c.a_max * c.dt);
    let (mut x, mut y, mut psi, mut v, mut delta) = (0.0f64, 0.0f64, 0.0f64, v0, steer0);
    poses.clear();
    let radius = hl.hypot(hw);
    let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
    for _ in 1..=c.steps() {
        delta += (target - delta).clamp(-dsv, dsv);
        v += (speed - v).clamp(-dv, dv);
        let beta = (c.lr / wheelbase * delta.tan()).atan();
        x += v * (psi + beta).cos() * c.dt;
        y += v * (psi + beta).sin() * c.dt;
        psi += v * beta.cos() * delta.tan() / wheelbase * c.dt;
        let (xf, yf) = (x as f32, y as f32);
        poses.push((xf, yf, psi.sin() as f32, psi.cos() as f32));
        lo = [lo[0].min(xf - radius), lo[1].min(yf - radius)];
        hi = [hi[0].max(xf + radius), hi[1].max(yf + radius)];
    }
    near.clear();
    near.extend(
        px.iter()
            .zip(py)
            .filter(|(&qx, &qy)| qx >= lo[0] && qx <= hi[0] && qy >= lo[1] && qy <= hi[1])
            .map(|(&qx, &qy)| (qx, qy)),
    );
    for (k, &(xf, yf, s, co)) in poses.iter().enumerate() {
        // The body frame: lx along the car, ly to its left.
        let hit = near.iter().any(|&(qx, qy)| {
            let (dx, dy) = (qx - xf, qy - yf);
            (co * dx + s * dy).abs() <= hl && (co * dy - s * dx).abs() <= hw
        });
        if hit {
            return Some(k + 1);
        }
    }
    None
}

impl FootprintFilter {
    pub fn new(config: FootprintConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    /// The scan's points within reach of the body over the horizon.
    fn points(&mut self, ranges: &[f32], angle_min: f32, increment: f32, max_range: f32, v: f64) {
        let c = &self.config;
        let reach = (v.abs() + c.a_max * c.horizon) * c.horizon
            + 0.5 * c.length.hypot(c.width)
            + c.margin
            + c.lidar_offset.abs();
        let limit = (reach as f32).min(max_range);
        let layout = (angle_min, increment, ranges.len());
        if self.layout != layout || self.trig.len() != ranges.len() {
            self.layout = layout;
            self.trig = (0..ranges.len())
                .map(|i| {
                    let th = angle_min + i as f32 * increment;
                    (th.cos(), th.sin())
                })
                .collect();
        }
        let offset = c.lidar_offset as f32;
        self.px.clear();
        self.py.clear();
        for (&r, &(co, si)) in ranges.iter().zip(&self.trig) {
            // NaN fails both comparisons and is skipped.
            if r > 0.0 && r < limit {
                self.px.push(offset + r * co);
                self.py.push(r * si);
            }
        }
    }

    /// Filters `raw` for one scan at forward speed `v`, the car's steering
    /// being `steer0` (the last command sent), `speed` the rule that turns a
    /// steering into a speed command.
    #[allow(clippy::too_many_arguments)]
    pub fn filter(
        &mut self,
        ranges: &[f32],
        angle_min: f32,
        increment: f32,
        max_range: f32,
        v: f64,
        steer0: f64,
        raw: f64,
        speed: &SpeedConfig,
    ) -> Filtered {
        self.points(ranges, angle_min, increment, max_range, v);
        let c = self.config;
        let steer0 = if steer0.is_finite() {
            steer0.clamp(-c.s_max, c.s_max)
        } else {
            0.0
        };
        let mut scratch = std::mem::take(&mut self.scratch);
        let filtered = self.choose(&c, v, steer0, raw, speed, &mut scratch);
        self.scratch = scratch;
        filtered
    }

    /// The raw command if its rollout stays clear, else the nearest
    /// candidate whose does, else the one whose contact comes last.
    fn choose(
        &mut self,
        c: &FootprintConfig,
        v: f64,
        steer0: f64,
        raw: f64,
        speed: &SpeedConfig,
        scratch: &mut Scratch,
    ) -> Filtered {
        let (px, py) = (&self.px, &self.py);
        let mut contact =
            |s: f64| first_contact(c, px, py, v, steer0, s, speed.speed(s), &mut *scratch);
        let Some(raw_contact) = contact(raw) else {
            return Filtered {
                steer: raw,
                changed: false,
                feasible: true,
            };
        };
        let n = c.candidates.max(3);
        self.grid.clear();
        self.grid
            .extend((0..n).map(|j| -c.s_max + 2.0 * c.s_max * j as f64 / (n - 1) as f64));
        self.grid
            .sort_by(|a, b| (a - raw).abs().total_cmp(&(b - raw).abs()));
        // The latest first contact so far: (step, steering).
        let mut best = (raw_contact, raw);
        for &s in &self.grid {
            match contact(s) {
                None => {
                    return Filtered {
                        steer: s,
                        changed: true,
                        feasible: true,
                    }
                }
                Some(k) if k > best.0 => best = (k, s),
                Some(_) => {}
            }
        }
        Filtered {
            steer: best.1,
            changed: best.1 != raw,
            feasible: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const A0: f32 = -2.35;
    const INC: f32 = 4.7 / 1079.0;

    /// The scan of a straight corridor: walls at y = left and y = -right,
    /// running along x, from the pose at heading `yaw`.
    fn corridor(left: f32, right: f32, yaw: f32) -> Vec<f32> {
        (0..1080)
            .map(|i| {
                let th = A0 + i as f32 * INC + yaw;
                let s = th.sin();
                if s > 1e-6 {
                    left / s
                } else if s < -1e-6 {
                    right / -s
                } else {
                    f32::INFINITY
                }
                .min(30.0)
            })
            .collect()
    }

    #[test]
    fn a_safe_command_passes_unchanged() {
        let mut f = FootprintFilter::new(FootprintConfig::default());
        let scan = corridor(0.6, 0.6, 0.0);
        let out = f.filter(
            &scan,
            A0,
            INC,
            30.0,
            5.0,
            0.0,
            0.01,
            &SpeedConfig::default(),
        );
        assert_eq!((out.steer, out.changed, out.feasible), (0.01, false, true));
    }

    #[test]
    fn steering_into_a_wall_is_turned_back() {
        let mut f = FootprintFilter::new(FootprintConfig::default());
        // Heading 0.3 rad towards the left wall 0.35 m away, at 3 m/s.
        let scan = corridor(0.35, 0.65, 0.3);
        let speed = SpeedConfig::default();
        let out = f.filter(&scan, A0, INC, 30.0, 3.0, 0.0, 0.4, &speed);
        assert!(out.changed && out.feasible && out.steer < 0.0, "{out:?}");
    }

    #[test]
    fn nan_and_zero_ranges_are_not_obstacles() {
        let mut f = FootprintFilter::new(FootprintConfig::default());
        let mut scan = corridor(0.6, 0.6, 0.0);
        scan[540] = f32::NAN;
        scan[541] = 0.0;
        let out = f.filter(&scan, A0, INC, 30.0, 5.0, 0.0, 0.0, &SpeedConfig::default());
        assert!(!out.changed, "{out:?}");
    }
}
