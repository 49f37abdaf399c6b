//! The paper's Follow-the-Gap expert, as its published ROS 2 node computes it.
//!
//! 1. ranges: NaN -> 0, +inf -> `max_range`, clipped to [0, `max_range`] (6 m);
//! 2. beams `crop_start..crop_end` (135..945: 810 of 1080) kept;
//! 3. moving average of `smooth_window` (3; zero padded, same length), clipped again;
//! 4. the bubble: the `bubble` (60) beams from closest - 30 to closest + 29 zeroed;
//! 5. the gap: the longest run of non-zero beams (the first of equal runs);
//! 6. the best point: argmax of a `best_window` (400) moving average over the gap
//!    (zero padded, same length, as `np.convolve(.., 'same')`), or the gap's
//!    middle when the gap is shorter than the window;
//! 7. steering = (best - centre) * `angle_step` / 2 with centre 405 and
//!    angle_step 2 pi / 1080, clipped to +-0.6981 rad;
//! 8. speed from |steering|: > 10 deg 1.5 m/s, > 5 deg 3.0 m/s, else 5.0 m/s
//!    (the paper; the published code's 8/4 deg is `SpeedRule::Published`).
//!
//! Every step is O(beams): the moving averages are running sums.

use serde::{Deserialize, Serialize};

/// The speed heuristic on the steering angle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SpeedRule {
    /// The paper: 10 and 5 degree thresholds.
    #[default]
    Paper,
    /// The published node: 8 and 4 degree thresholds.
    Published,
}

/// The paper's speed rule with configurable thresholds and speeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SpeedConfig {
    pub rule: SpeedRule,
    pub high_deg: f64,
    pub low_deg: f64,
    pub slow: f64,
    pub medium: f64,
    pub fast: f64,
}

impl Default for SpeedConfig {
    fn default() -> Self {
        Self {
            rule: SpeedRule::Paper,
            high_deg: 10.0,
            low_deg: 5.0,
            slow: 1.5,
            medium: 3.0,
            fast: 5.0,
        }
    }
}

impl SpeedConfig {
    pub fn published() -> Self {
        Self {
            rule: SpeedRule::Published,
            high_deg: 8.0,
            low_deg: 4.0,
            ..Self::default()
        }
    }
    /// Thresholds of the named rule (the `*_deg` fields apply to `paper`).
    fn thresholds(&self) -> (f64, f64) {
        match self.rule {
            SpeedRule::Paper => (self.high_deg, self.low_deg),
            SpeedRule::Published => (8.0, 4.0),
        }
    }
    pub fn speed(&self, steer: f64) -> f64 {
        let (high, low) = self.thresholds();
        let a = steer.abs();
        if a > high.to_radians() {
            self.slow
        } else if a > low.to_radians() {
            self.medium
        } else {
            self.fast
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FtgConfig {
    pub max_range: f32,
    pub crop_start: usize,
    pub crop_end: usize,
    pub smooth_window: usize,
    pub bubble: usize,
    pub best_window: usize,
    /// Beam index (within the kept beams) that is straight ahead.
    pub centre: f64,
    /// Angle per beam the steering formula uses (the node: 2 pi / 1080).
    pub angle_step: f64,
    pub max_steer: f64,
    pub speed: SpeedConfig,
}

impl Default for FtgConfig {
    fn default() -> Self {
        Self {
            max_range: 6.0,
            crop_start: 135,
            crop_end: 945,
            smooth_window: 3,
            bubble: 60,
            best_window: 400,
            centre: 405.0,
            angle_step: 2.0 * std::f64::consts::PI / 1080.0,
            max_steer: 0.6981,
            speed: SpeedConfig::default(),
        }
    }
}

/// Follow-the-Gap with its working buffers.
#[derive(Debug, Clone, Default)]
pub struct Ftg {
    pub config: FtgConfig,
    raw: Vec<f32>,
    proc: Vec<f32>,
    prefix: Vec<f64>,
}

/// What FTG decided, with its intermediate results.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FtgOutput {
    pub steer: f64,
    pub speed: f64,
    /// Index of the best point within the kept beams.
    pub best: usize,
    pub gap: (usize, usize),
}

impl SpeedConfig {
    /// Thresholds in [0, 90] degrees, speeds in [-20, 50] m/s.
    pub fn validate(&self, f: &bounds::Fields) -> Result<(), bounds::Invalid> {
        f.float("high_deg", self.high_deg, 0.0, 90.0)?;
        f.float("low_deg", self.low_deg, 0.0, 90.0)?;
        for (k, v) in [
            ("slow", self.slow),
            ("medium", self.medium),
            ("fast", self.fast),
        ] {
            f.float(k, v, -20.0, 50.0)?;
        }
        Ok(())
    }
}

impl FtgConfig {
    /// | field | range |
    /// |---|---|
    /// | max_range | (0, 200] m |
    /// | crop_start < crop_end | [0, 8192] beams |
    /// | smooth_window | [1, 1000] |
    /// | bubble | [0, 8192] |
    /// | best_window | [1, 8192] |
    /// | centre | [0, 8192] |
    /// | angle_step | (0, 1] rad |
    /// | max_steer | (0, 1.57] rad |
    /// | speed | [`SpeedConfig::validate`] |
    pub fn validate(&self, f: &bounds::Fields) -> Result<(), bounds::Invalid> {
        f.positive("max_range", self.max_range as f64, 200.0)?;
        f.int("crop_start", self.crop_start, 0, 8191)?;
        f.int("crop_end", self.crop_end, 1, 8192)?;
        f.ordered(
            "crop_start",
            self.crop_start as f64,
            "crop_end",
            self.crop_end as f64,
        )?;
        f.int("smooth_window", self.smooth_window, 1, 1000)?;
        f.int("bubble", self.bubble, 0, 8192)?;
        f.int("best_window", self.best_window, 1, 8192)?;
        f.float("centre", self.centre, 0.0, 8192.0)?;
        f.positive("angle_step", self.angle_step, 1.0)?;
        f.positive("max_steer", self.max_steer, 1.57)?;
        self.speed.validate(&f.nested("speed"))
    }
}

impl FtgOutput {
    /// The command it decided.
    pub fn drive(&self) -> wire::Drive {
        wire::Drive {
            steer: self.steer,
            speed: self.speed,
        }
    }
}

impl Ftg {
    pub fn new(config: FtgConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    /// Steering and speed for one scan (ROS LaserScan order).
    pub fn compute(&mut self, ranges: &[f32]) -> FtgOutput {
        let c = self.config;
        let max = c.max_range;
        let start = c.crop_start.min(ranges.len());
        let end = c.crop_end.min(ranges.len()).max(start);
        self.raw.clear();
        self.raw.extend(ranges[start..end].iter().map(|&r| {
            let r = if r.is_nan() { 0.0 } else { r };
            r.clamp(0.0, max)
        }));
        let n = self.raw.len();
        if n == 0 {
            return FtgOutput {
                steer: 0.0,
                speed: c.speed.slow,
                best: 0,
                gap: (0, 0),
            };
        }
        // Moving average, zero padded, same length; then clipped again.
        moving_average_same(
            &self.raw,
            c.smooth_window.max(1),
            &mut self.prefix,
            &mut self.proc,
        );
        for v in self.proc.iter_mut() {
            *v = v.clamp(0.0, max);
        }
        // The bubble around the closest point (first minimum, as np.argmin).
        let closest =
            self.proc.iter().enumerate().fold(
                0,
                |best, (i, &v)| if v < self.proc[best] { i } else { best },
            );
        let half = c.bubble / 2;
        let b0 = closest.saturating_sub(half);
        let b1 = (closest + c.bubble - half).min(n);
        self.proc[b0..b1].iter_mut().for_each(|v| *v = 0.0);
        // The longest run of non-zero beams (the first of equal runs).
        let (mut gs, mut ge) = (0, 0);
        let mut run_start = None;
        for i in 0..=n {
            let nonzero = i < n && self.proc[i] > 0.0;
            match (nonzero, run_start) {
                (true, None) => run_start = Some(i),
                (false, Some(s)) => {
                    if i - s > ge - gs {
                        (gs, ge) = (s, i);
                    }
                    run_start = None;
                }
                _ => {}
            }
        }
        // The best point.
        let len = ge - gs;
        let best = if len == 0 {
            n / 2
        } else if len < c.best_window {
            gs + len / 2
        } else {
            let gap = self.proc[gs..ge].to_vec();
            let mut avg = Vec::new();
            moving_average_same(&gap, c.best_window, &mut self.prefix, &mut avg);
            let arg = avg
                .iter()
                .enumerate()
                .fold(0, |b, (i, &v)| if v > avg[b] { i } else { b });
            gs + arg
        };
        let steer =
            ((best as f64 - c.centre) * c.angle_step / 2.0).clamp(-c.max_steer, c.max_steer);
        FtgOutput {
            steer,
            speed: c.speed.speed(steer),
            best,
            gap: (gs, ge),
        }
    }
}

/// `np.convolve(x, ones(w) / w, 'same')` in O(n): output i averages
/// x[i - w/2 .. i + (w-1)/2] (out-of-range terms zero), w/2 = w - 1 - (w-1)/2.
fn moving_average_same(x: &[f32], w: usize, prefix: &mut Vec<f64>, out: &mut Vec<f32>) {
    let n = x.len();
    prefix.clear();
    prefix.push(0.0);
    let mut acc = 0.0f64;
    for &v in x {
        acc += v as f64;
        prefix.push(acc);
    }
    let ahead = (w - 1) / 2; // terms after i
    let behind = w - 1 - ahead; // terms before i
                                // A product, not a quotient per beam (a division's throughput is a
                                // fifth of a product's): at most one f64 ulp apart.
    let inv = 1.0 / w as f64;
    out.clear();
    out.extend((0..n).map(|i| {
        let lo = i.saturating_sub(behind);
        let hi = (i + ahead + 1).min(n);
        ((prefix[hi] - prefix[lo]) * inv) as f32
    }));
}

#[cfg(test)]
mod tests {
    use super::*;

    /// np.convolve(x, ones(w)/w, 'same'), written out.
    fn convolve_same(x: &[f32], w: usize) -> Vec<f32> {
        let n = x.len() as i64;
        let full: Vec<f64> = (0..n + w as i64 - 1)
            .map(|k| {
                (0..w as i64)
                    .filter(|j| (0..n).contains(&(k - j)))
                    .map(|j| x[(k - j) as usize] as f64)
                    .sum::<f64>()
                    / w as f64
            })
            .collect();
        let off = (w - 1) / 2;
        (0..n as usize).map(|i| full[i + off] as f32).collect()
    }

    #[test]
    fn running_sums_equal_numpy_convolve_same() {
        let x: Vec<f32> = (0..50).map(|i| ((i * 37) % 11) as f32 * 0.5).collect();
        for w in [1, 2, 3, 4, 7, 400] {
            let (mut p, mut out) = (Vec::new(), Vec::new());
            moving_average_same(&x, w, &mut p, &mut out);
            let want = convolve_same(&x, w);
            assert_eq!(
                (out.len(), want.len()),
                (x.len(), x.len()),
                "w {w}: lengths"
            );
            for (a, b) in out.iter().zip(&want) {
                assert!((a - b).abs() < 1e-5, "w {w}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn open_space_ahead_steers_straight_and_fast() {
        let mut ftg = Ftg::new(FtgConfig::default());
        // A corridor: the farthest ranges straight ahead (beam 540 of 1080).
        let scan: Vec<f32> = (0..1080)
            .map(|i| 8.0 - (i as f32 - 539.5).abs() * 0.01)
            .collect();
        let out = ftg.compute(&scan);
        // The closest point is the first kept beam: the bubble covers 30.
        assert_eq!(out.gap, (30, 810));
        assert!(out.steer.abs() < 0.01, "{out:?}");
        assert_eq!(out.speed, 5.0);
    }

    #[test]
    fn equal_ranges_take_the_first_maximum_as_numpy_argmax() {
        let mut ftg = Ftg::new(FtgConfig::default());
        let out = ftg.compute(&vec![10.0f32; 1080]);
        // Gap 30..810; the 400-wide average is flat from gap index 200 on.
        assert_eq!(out.best, 230);
    }

    #[test]
    fn a_wall_on_the_left_steers_right() {
        let mut ftg = Ftg::new(FtgConfig::default());
        // Beams right to left: close on the left half.
        let scan: Vec<f32> = (0..1080).map(|i| if i > 600 { 0.8 } else { 5.0 }).collect();
        let out = ftg.compute(&scan);
        assert!(out.steer < -0.05, "{out:?}");
    }

    #[test]
    fn speed_rules() {
        let paper = SpeedConfig::default();
        assert_eq!(paper.speed(9f64.to_radians()), 3.0);
        assert_eq!(paper.speed(11f64.to_radians()), 1.5);
        assert_eq!(paper.speed(4f64.to_radians()), 5.0);
        let published = SpeedConfig::published();
        assert_eq!(published.speed(9f64.to_radians()), 1.5);
        assert_eq!(published.speed(4.5f64.to_radians()), 3.0);
    }

    #[test]
    fn nan_and_inf_ranges_do_not_break_it() {
        let mut ftg = Ftg::new(FtgConfig::default());
        let mut scan = vec![5.0f32; 1080];
        scan[500] = f32::NAN;
        scan[501] = f32::INFINITY;
        let out = ftg.compute(&scan);
        assert!(out.steer.is_finite() && out.speed > 0.0);
    }
}
