//! From a LiDAR scan to the learned controllers' inputs: distance bins, the
//! widest bin's angle phi* and its distance d*.
//!
//! Two named preprocessings:
//! - [`Preprocess::Reference`]: exactly what the published ROS 2 node fed its
//!   models (needed to drive the published weights): NaN -> 0, +inf -> 6,
//!   clip to [0, 6] m, moving average of 3 (zero padded), clip again; beams
//!   135..945 kept; 256 bins of 810 / 256 = 3 beams, the last bin taking the
//!   remaining 45; bins / 6. phi* is computed as if the bins spanned
//!   -135..+135 degrees (they span about +-101): `(i* + 0.5) * 270/256 - 135`.
//! - [`Preprocess::Paper`]: the same kept arc cut into 256 bins of (nearly)
//!   equal beam count, no smoothing, each bin's true centre angle from the
//!   scan's `angle_min` and `angle_increment`; phi* is that true angle.
//!
//! Bins are in scan order (right to left), normalised by `max_range`.

use serde::{Deserialize, Serialize};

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
    strum::IntoStaticStr,
    strum::VariantNames,
)]
#[serde(rename_all = "kebab-case")]
#[strum(serialize_all = "kebab-case")]
pub enum Preprocess {
    #[default]
    Reference,
    Paper,
}

impl Preprocess {
    /// The name sample batches and configs carry.
    pub fn name(self) -> &'static str {
        self.into()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PreprocessConfig {
    pub kind: Preprocess,
    pub bins: usize,
    pub max_range: f32,
    pub crop_start: usize,
    pub crop_end: usize,
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        Self {
            kind: Preprocess::Reference,
            bins: 256,
            max_range: 6.0,
            crop_start: 135,
            crop_end: 945,
        }
    }
}

/// One tick's learned-controller features.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Features {
    /// Distance bins / max_range, in [0, 1].
    pub bins: Vec<f32>,
    /// Angle of the widest bin (rad, left positive).
    pub phi_star: f32,
    /// That bin's normalised distance.
    pub d_star: f32,
}

/// The scan with NaN -> 0, +inf -> max, clipped to [0, max].
fn sanitise(r: f32, max: f32) -> f32 {
    if r.is_nan() {
        0.0
    } else {
        r.clamp(0.0, max)
    }
}

/// `np.convolve(clip(x), ones(3) / 3, 'same')` clipped again, into `out`.
pub fn smooth3(ranges: &[f32], max: f32, out: &mut Vec<f32>) {
    let n = ranges.len();
    out.clear();
    let at = |i: isize| -> f32 {
        if i < 0 || i as usize >= n {
            0.0
        } else {
            sanitise(ranges[i as usize], max)
        }
    };
    out.extend((0..n as isize).map(|i| ((at(i - 1) + at(i) + at(i + 1)) / 3.0).clamp(0.0, max)));
}

/// Bin ranges of the kept beams: bin i covers kept beams `edges[i]..edges[i+1]`.
fn bin_edges(kind: Preprocess, kept: usize, bins: usize) -> Vec<usize> {
    match kind {
        Preprocess::Reference => {
            let per = kept / bins;
            let mut e: Vec<usize> = (0..bins).map(|i| i * per).collect();
            e.push(kept);
            e
        }
        Preprocess::Paper => (0..=bins).map(|i| i * kept / bins).collect(),
    }
}

/// Reusable preprocessing with its buffers.
#[derive(Debug, Clone, Default)]
pub struct Preprocessor {
    pub config: PreprocessConfig,
    smoothed: Vec<f32>,
}

impl Preprocessor {
    pub fn new(config: PreprocessConfig) -> Self {
        Self {
            config,
            smoothed: Vec::new(),
        }
    }

    /// Checks that a scan of `beams` beams can be preprocessed.
    pub fn check(&self, beams: usize) -> Result<(), String> {
        let c = &self.config;
        if c.crop_end > beams || c.crop_start >= c.crop_end || c.crop_end - c.crop_start < c.bins {
            return Err(format!(
                "a {beams}-beam scan cannot be cut into {} bins of beams {}..{}",
                c.bins, c.crop_start, c.crop_end
            ));
        }
        Ok(())
    }

    /// Features of one scan (ROS order, beam i at `angle_min + i * increment`).
    pub fn features(
        &mut self,
        ranges: &[f32],
        angle_min: f32,
        increment: f32,
        out: &mut Features,
    ) -> Result<(), String> {
        self.check(ranges.len())?;
        let c = self.config;
        let max = c.max_range;
        let kept = c.crop_end - c.crop_start;
        let edges = bin_edges(c.kind, kept, c.bins);
        out.bins.clear();
        match c.kind {
            Preprocess::Reference => {
                smooth3(ranges, max, &mut self.smoothed);
                let src = &self.smoothed[c.crop_start..c.crop_end];
                for w in edges.windows(2) {
                    let s: f32 = src[w[0]..w[1]].iter().sum();
                    out.bins.push(s / (w[1] - w[0]) as f32 / max);
                }
            }
            Preprocess::Paper => {
                let src = &ranges[c.crop_start..c.crop_end];
                for w in edges.windows(2) {
                    let s: f32 = src[w[0]..w[1]].iter().map(|&r| sanitise(r, max)).sum();
                    out.bins.push(s / (w[1] - w[0]) as f32 / max);
                }
            }
        }
        // The first maximum, as torch.argmax / np.argmax.
        let i_star = out
            .bins
            .iter()
            .enumerate()
            .fold(0, |b, (i, &v)| if v > out.bins[b] { i } else { b });
        out.d_star = out.bins[i_star];
        out.phi_star = match c.kind {
            Preprocess::Reference => {
                let width = 270f32.to_radians() / c.bins as f32;
                (i_star as f32 + 0.5) * width - 135f32.to_radians()
            }
            Preprocess::Paper => {
                let mid = (edges[i_star] + edges[i_star + 1] - 1) as f32 / 2.0;
                angle_min + (c.crop_start as f32 + mid) * increment
            }
        };
        Ok(())
    }
}

/// The NP / Res-MLP input `[bins, v, omega]`.
pub fn model_input(f: &Features, v: f32, omega: f32, out: &mut Vec<f32>) {
    out.clear();
    out.extend_from_slice(&f.bins);
    out.push(v);
    out.push(omega);
}

/// The learned prior's input `[phi*/3, d*, v/5, omega/5]`.
pub fn prior_input(f: &Features, v: f32, omega: f32) -> [f32; 4] {
    [f.phi_star / 3.0, f.d_star, v / 5.0, omega / 5.0]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan_angles() -> (f32, f32) {
        (-2.35, 4.7 / 1079.0)
    }

    #[test]
    fn reference_bins_follow_the_published_layout() {
        let mut p = Preprocessor::new(PreprocessConfig::default());
        // Ramp ranges so each bin's mean is predictable; all within 6 m.
        let ranges: Vec<f32> = (0..1080).map(|i| (i % 7) as f32 * 0.5).collect();
        let mut f = Features::default();
        let (a0, inc) = scan_angles();
        p.features(&ranges, a0, inc, &mut f).unwrap();
        assert_eq!(f.bins.len(), 256);
        let mut sm = Vec::new();
        smooth3(&ranges, 6.0, &mut sm);
        let first = (sm[135] + sm[136] + sm[137]) / 3.0 / 6.0;
        assert!((f.bins[0] - first).abs() < 1e-6);
        // The last bin averages 45 beams: 900..945.
        let last: f32 = sm[900..945].iter().sum::<f32>() / 45.0 / 6.0;
        assert!((f.bins[255] - last).abs() < 1e-6);
    }

    #[test]
    fn phi_star_points_at_the_open_side() {
        for kind in [Preprocess::Reference, Preprocess::Paper] {
            let mut p = Preprocessor::new(PreprocessConfig {
                kind,
                ..Default::default()
            });
            // Open on the left (high beam indices).
            let ranges: Vec<f32> = (0..1080).map(|i| if i > 800 { 9.0 } else { 1.0 }).collect();
            let mut f = Features::default();
            let (a0, inc) = scan_angles();
            p.features(&ranges, a0, inc, &mut f).unwrap();
            assert!(f.phi_star > 0.5, "{kind:?}: {}", f.phi_star);
            assert_eq!(f.d_star, 1.0, "clipped at 6 m then / 6");
        }
    }

    #[test]
    fn paper_angles_are_true_angles() {
        let mut p = Preprocessor::new(PreprocessConfig {
            kind: Preprocess::Paper,
            ..Default::default()
        });
        // Bin 135 holds cropped beams 405..=407 (scan beams 540..=542):
        // open only there, it is the widest, and phi* is the true angle of
        // its middle beam, 541: -2.35 + 541 * 4.7 / 1079 = 0.00653 rad.
        let mut ranges = vec![1.0f32; 1080];
        ranges[540..=542].fill(5.0);
        let mut f = Features::default();
        let (a0, inc) = scan_angles();
        p.features(&ranges, a0, inc, &mut f).unwrap();
        let want = a0 + 541.0 * inc;
        assert!((want - 0.006534).abs() < 1e-5, "{want}");
        assert!((f.phi_star - want).abs() < 1e-6, "{} vs {want}", f.phi_star);
        // The reference layout's angle of the same bin: (135 + 0.5) * 270/256 - 135 degrees.
        let mut r = Preprocessor::new(PreprocessConfig::default());
        r.features(&ranges, a0, inc, &mut f).unwrap();
        let want = ((135.5 * 270.0 / 256.0 - 135.0) as f32).to_radians();
        assert!((f.phi_star - want).abs() < 1e-6, "{} vs {want}", f.phi_star);
    }

    #[test]
    fn short_scans_are_an_error_not_a_panic() {
        let mut p = Preprocessor::new(PreprocessConfig::default());
        let mut f = Features::default();
        let e = p.features(&[1.0; 100], 0.0, 0.01, &mut f).unwrap_err();
        assert!(e.contains("100-beam"), "{e}");
    }
}
