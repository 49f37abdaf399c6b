//! A simple centerline-following driver (pure pursuit with a curvature speed
//! limit) for demos, benchmarks and tests. It reads the true pose, not the
//! scan: it is a scripted driver, not a racing policy.

use crate::centerline::Centerline;
use crate::race::Command;
use crate::vehicle::{State, VehicleParams};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PurePursuit {
    /// Lookahead distance = base + gain * speed (m).
    pub lookahead_base: f64,
    pub lookahead_gain: f64,
    pub max_speed: f64,
    /// Lateral acceleration the speed limit allows in curves (m/s^2).
    pub lateral_accel: f64,
    /// Lateral offset from the centerline to follow (m, left positive).
    pub offset: f64,
}

impl Default for PurePursuit {
    fn default() -> Self {
        Self {
            lookahead_base: 0.6,
            lookahead_gain: 0.25,
            max_speed: 6.0,
            lateral_accel: 5.0,
            offset: 0.0,
        }
    }
}

impl PurePursuit {
    /// The command for a car in `state`, whose nearest centerline arc length is `s`.
    pub fn command(
        &self,
        cl: &Centerline,
        params: &VehicleParams,
        state: &State,
        s: f64,
    ) -> Command {
        let ld = self.lookahead_base + self.lookahead_gain * state.v.max(0.0);
        let (tx, ty, heading, _) = cl.sample(s + ld);
        let (tx, ty) = (
            tx - heading.sin() * self.offset,
            ty + heading.cos() * self.offset,
        );
        let (dx, dy) = (tx - state.x, ty - state.y);
        let (sy, cy) = state.yaw.sin_cos();
        let local_y = -sy * dx + cy * dy;
        let dist2 = (dx * dx + dy * dy).max(1e-6);
        let curvature = 2.0 * local_y / dist2;
        let steer = (params.wheelbase() * curvature)
            .atan()
            .clamp(params.s_min, params.s_max);
        // Speed limit from the sharpest heading change over the next few metres.
        let horizon = 1.0 + 0.5 * state.v.max(0.0);
        let mut max_k: f64 = 0.0;
        let mut prev = cl.sample(s).2;
        let step = 0.5;
        let mut d = step;
        while d <= horizon + 1e-9 {
            let h = cl.sample(s + d).2;
            let dh = (h - prev + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
                - std::f64::consts::PI;
            max_k = max_k.max(dh.abs() / step);
            prev = h;
            d += step;
        }
        let speed = if max_k > 1e-6 {
            (self.lateral_accel / max_k).sqrt().min(self.max_speed)
        } else {
            self.max_speed
        };
        Command {
            steer,
            speed: speed.max(1.0),
        }
    }
}
