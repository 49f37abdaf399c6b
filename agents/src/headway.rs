//! Headway: a speed cap that keeps a time gap to whatever is straight ahead,
//! for races with other cars (`speed.headway`, off by default).
//!
//! ```text
//! d_ahead = min r_i over the beams within +-cone of straight ahead
//! v_cmd   = min(v_rule, max(v_floor, (d_ahead - standoff) / headway))
//! ```
//!
//! The paper's speed rule looks only at the steering, so a car behind a
//! slower one keeps its speed until it hits it: in fields of four on the
//! shared tracks nearly every car-to-car contact was a follower running
//! into the car ahead in the first two seconds. With a headway of 0.3 s
//! and a standoff of 0.5 m, a car 1 m behind another is held to 1.7 m/s.
//! Walls ahead count too (the scan does not tell cars from walls), which
//! is why it is off for time trials: a wall 1.4 m ahead at the end of a
//! straight holds the car to 3 m/s. `floor` keeps a car moving when
//! something stays inside the standoff (a car at rest after a collision).

use crate::runtime::{Drive, Observation, Policy};
use serde::{Deserialize, Serialize};
use wire::json::PolicyReport;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HeadwayConfig {
    /// The time gap (s); 0 turns the cap off.
    pub headway: f64,
    /// The distance kept at rest (m), from the LiDAR.
    pub standoff: f64,
    /// Half the angle of the cone that counts as ahead (degrees).
    pub cone_deg: f64,
    /// The lowest speed the cap commands (m/s).
    pub floor: f64,
}

impl Default for HeadwayConfig {
    fn default() -> Self {
        Self {
            headway: 0.0,
            standoff: 0.5,
            cone_deg: 10.0,
            floor: 0.3,
        }
    }
}

impl HeadwayConfig {
    /// | field | range |
    /// |---|---|
    /// | headway | [0, 10] s (0: off) |
    /// | standoff | [0, 10] m |
    /// | cone_deg | (0, 90] |
    /// | floor | [0, 20] m/s |
    pub fn validate(&self, f: &bounds::Fields) -> Result<(), bounds::Invalid> {
        f.float("headway", self.headway, 0.0, 10.0)?;
        f.float("standoff", self.standoff, 0.0, 10.0)?;
        f.positive("cone_deg", self.cone_deg, 90.0)?;
        f.float("floor", self.floor, 0.0, 20.0)
    }

    /// The closest range within the cone ahead (infinite when none).
    pub fn ahead(&self, ranges: &[f32], angle_min: f32, increment: f32) -> f64 {
        if ranges.is_empty() || increment.is_nan() || increment <= 0.0 {
            return f64::INFINITY;
        }
        let cone = self.cone_deg.to_radians() as f32;
        let index = |a: f32| ((a - angle_min) / increment).round();
        let lo = index(-cone).max(0.0) as usize;
        let hi = (index(cone).max(-1.0) + 1.0) as usize;
        ranges[lo.min(ranges.len())..hi.min(ranges.len())]
            .iter()
            .filter(|r| r.is_finite() && **r > 0.0)
            .fold(f64::INFINITY, |m, &r| m.min(r as f64))
    }

    /// The speed command capped for what is `ahead` (m).
    pub fn cap(&self, speed: f64, ahead: f64) -> f64 {
        if self.headway <= 0.0 || !ahead.is_finite() {
            return speed;
        }
        speed.min(((ahead - self.standoff) / self.headway).max(self.floor))
    }
}

/// Any policy with the headway cap on its speed.
pub struct Headway {
    pub inner: Box<dyn Policy>,
    pub config: HeadwayConfig,
    /// Ticks the cap lowered the speed.
    pub capped: u64,
}

impl Headway {
    pub fn new(inner: Box<dyn Policy>, config: HeadwayConfig) -> Self {
        Self {
            inner,
            config,
            capped: 0,
        }
    }
}

impl Policy for Headway {
    fn act(&mut self, obs: &Observation) -> Drive {
        let d = self.inner.act(obs);
        let s = obs.scan;
        let ahead = self.config.ahead(&s.ranges, s.angle_min, s.angle_increment);
        let speed = self.config.cap(d.speed, ahead);
        self.capped += u64::from(speed < d.speed);
        Drive { speed, ..d }
    }

    fn sent(&mut self, drive: Drive) {
        self.inner.sent(drive);
    }

    fn after_send(&mut self) {
        self.inner.after_send();
    }

    fn finish(&mut self) {
        self.inner.finish();
    }

    fn report(&self) -> PolicyReport {
        self.inner.report()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const A0: f32 = -2.35;
    const INC: f32 = 4.7 / 1079.0;

    #[test]
    fn a_car_ahead_caps_the_speed_and_the_sides_do_not() {
        let c = HeadwayConfig {
            headway: 0.3,
            ..HeadwayConfig::default()
        };
        let mut scan = vec![5.0f32; 1080];
        // Walls 0.4 m to either side do not count.
        for (i, r) in scan.iter_mut().enumerate() {
            let a = A0 + i as f32 * INC;
            if a.abs() > 1.0 {
                *r = 0.4;
            }
        }
        assert_eq!(c.ahead(&scan, A0, INC), 5.0);
        assert_eq!(c.cap(5.0, c.ahead(&scan, A0, INC)), 5.0);
        // A car 1 m ahead, 5 degrees off the axis.
        let i = ((5f32.to_radians() - A0) / INC).round() as usize;
        scan[i] = 1.0;
        let v = c.cap(5.0, c.ahead(&scan, A0, INC));
        assert!((v - (1.0 - 0.5) / 0.3).abs() < 1e-6, "{v}");
        // Inside the standoff: the floor, never below.
        assert_eq!(c.cap(5.0, 0.2), 0.3);
        // Off: unchanged; NaN and empty scans are nothing ahead.
        assert_eq!(HeadwayConfig::default().cap(5.0, 0.2), 5.0);
        assert_eq!(c.ahead(&[f32::NAN; 1080], A0, INC), f64::INFINITY);
        assert_eq!(c.ahead(&[], A0, INC), f64::INFINITY);
    }
}
