//! f1tenth_gym's collision test: an instantaneous time to collision (iTTC)
//! on the car's own scan (`RaceCar.check_ttc`, f1tenth_gym v0.2.1).
//!
//! For beam i at angle a_i (relative to the heading) with range r_i, at the
//! car's speed v != 0:
//!
//! ```text
//! ttc_i = (r_i - d_i) / (v cos a_i),  counted when 0 <= ttc_i < 0.005 s
//! d_i   = min(w / |sin a_i|, l / |cos a_i|),  w = width / 2, l = (lf + lr) / 2
//! ```
//!
//! `d_i` is the distance along the beam from the LiDAR (at the pose) to the
//! edge of a rectangle centred there, half-length l front and rear alike
//! (f1tenth_gym uses the wheelbase here, not the 0.58 m body length) and
//! half-width w. The scan is the one of the tick, walls only (before other
//! cars are cast in), with the race's noise. A car at rest never collides.
//!
//! When it fires f1tenth_gym sets `state[3:] = 0`: speed, **yaw**, yaw rate
//! and slip become 0, so the car is turned to face +x. That is a quirk of
//! f1tenth_gym that every simulator built on it inherits (f1tenth_gym_ros,
//! and so the paper's); Paddock keeps it under the `gym` rule for parity.

use crate::vehicle::VehicleParams;

/// f1tenth_gym's `ttc_thresh`.
pub const TTC_THRESHOLD_S: f64 = 0.005;

/// The per-beam constants of the test for one LiDAR and one car body.
#[derive(Debug, Clone)]
pub struct Ttc {
    cosines: Vec<f64>,
    side_distances: Vec<f64>,
}

impl Ttc {
    /// Beam i at `angle_min + i * increment`, as the LiDAR lays them out.
    pub fn new(beams: usize, angle_min: f64, increment: f64, body: &VehicleParams) -> Self {
        let w = body.width / 2.0;
        let l = (body.lf + body.lr) / 2.0;
        let (cosines, side_distances) = (0..beams)
            .map(|i| {
                let a = angle_min + i as f64 * increment;
                let (sin, cos) = a.sin_cos();
                (cos, (w / sin.abs()).min(l / cos.abs()))
            })
            .unzip();
        Self {
            cosines,
            side_distances,
        }
    }

    /// Whether the scan at speed `v` is a collision (f1tenth_gym's
    /// `check_ttc_jit`: the first beam under the threshold decides).
    pub fn collides(&self, scan: &[f64], v: f64) -> bool {
        if v == 0.0 {
            return false;
        }
        scan.iter()
            .zip(self.cosines.iter().zip(&self.side_distances))
            .any(|(&r, (&cos, &side))| {
                let ttc = (r - side) / (v * cos);
                (0.0..TTC_THRESHOLD_S).contains(&ttc)
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ttc() -> Ttc {
        Ttc::new(1080, -2.35, 4.7 / 1079.0, &VehicleParams::default())
    }

    #[test]
    fn side_distances_are_the_rectangle_edges() {
        let t = ttc();
        // Straight ahead (beam 540 is 0.0022 rad off the heading): l.
        assert!((t.side_distances[540] - 0.1651).abs() < 1e-5);
        // The beam nearest +90 degrees: w.
        let i = ((std::f64::consts::FRAC_PI_2 + 2.35) / (4.7 / 1079.0)).round() as usize;
        assert!((t.side_distances[i] - 0.155).abs() < 1e-4);
    }

    #[test]
    fn a_wall_just_past_the_front_at_speed_collides_and_at_rest_not() {
        let t = ttc();
        let mut scan = vec![5.0f64; 1080];
        // 1 cm ahead of the front edge: at 3 m/s that is 3.3 ms away.
        scan[540] = 0.1651 + 0.01;
        assert!(t.collides(&scan, 3.0));
        // At 1 m/s it is 10 ms away: not yet.
        assert!(!t.collides(&scan, 1.0));
        assert!(!t.collides(&scan, 0.0));
        // Reversing away from it: the time is negative.
        assert!(!t.collides(&scan, -3.0));
        assert!(!t.collides(&[5.0; 1080], 7.0));
    }
}
