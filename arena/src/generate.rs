//! Procedural tracks: closed, non-self-intersecting loops (2.2 m wide, or
//! any [`Width`]) with straights, hairpins and a chicane, written in the
//! f1tenth_racetracks three-file format (`NAME_map.yaml`, `NAME_map.png`,
//! `NAME_centerline.csv`).
//!
//! A candidate is a star-shaped polygon (random radii at sorted angles, so it
//! never crosses itself) smoothed by a closed centripetal Catmull-Rom spline,
//! scaled to the requested length, with an S-bend (the chicane) laid on its
//! second-longest straight. Candidates are drawn until one passes every check:
//! turning radius >= 2 m everywhere, at least 4 m between non-neighbouring
//! parts of the centerline (the walls never merge), a straight >= 12 m, a
//! hairpin (>= 150 degrees of turn within 16 m). The start line is put in the
//! middle of the longest straight.
//!
//! Width: constant, or a range `min..max` along the track,
//! `w(s) = min + (max - min) (1 + cos(2 pi (2 s / L + phi))) / 2`: twice
//! from widest to narrowest and back round the loop, the phase phi drawn
//! from the seed after the shape (so a width never changes the shape). The
//! clearance between non-neighbouring parts grows with the widest part:
//! max(4 m, max + 1.8 m).

use crate::centerline::{CenterPoint, Centerline};
use crate::track::Track;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;
use std::path::Path;

pub const HALF_WIDTH: f64 = 1.1;

/// A generated track's width (m): `min == max` for a constant one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Width {
    pub min: f64,
    pub max: f64,
}

impl Default for Width {
    fn default() -> Self {
        Self {
            min: 2.0 * HALF_WIDTH,
            max: 2.0 * HALF_WIDTH,
        }
    }
}

impl Width {
    /// The range `--width` takes.
    pub const LIMITS: (f64, f64) = (0.6, 5.0);

    /// `M` or `MIN..MAX` (metres), each in [0.6, 5], min <= max.
    pub fn parse(text: &str) -> Result<Self, String> {
        let num = |t: &str| -> Result<f64, String> {
            let v: f64 = t
                .trim()
                .parse()
                .map_err(|_| format!("--width {text}: {t:?} is not a number (M or MIN..MAX)"))?;
            let (lo, hi) = Self::LIMITS;
            if !(lo..=hi).contains(&v) {
                return Err(format!("--width {text}: {v} m is outside [{lo}, {hi}] m"));
            }
            Ok(v)
        };
        let w = match text.split_once("..") {
            Some((a, b)) => Self {
                min: num(a)?,
                max: num(b)?,
            },
            None => {
                let v = num(text)?;
                Self { min: v, max: v }
            }
        };
        if w.min > w.max {
            return Err(format!(
                "--width {text}: min {} m is above max {} m",
                w.min, w.max
            ));
        }
        Ok(w)
    }

    fn clearance(&self) -> f64 {
        MIN_CLEARANCE.max(self.max + 1.8)
    }

    /// The width at arc length `s` of a loop of `length`.
    fn at(&self, s: f64, length: f64, phase: f64) -> f64 {
        let t = 2.0 * PI * (2.0 * s / length + phase);
        self.min + (self.max - self.min) * 0.5 * (1.0 + t.cos())
    }
}
const SPACING: f64 = 0.2;
const MIN_RADIUS: f64 = 2.0;
const MIN_CLEARANCE: f64 = 4.0;
const STRAIGHT_MIN: f64 = 12.0;
const STRAIGHT_CURVATURE: f64 = 0.025;

#[derive(Debug, Clone, PartialEq)]
pub struct GeneratedStats {
    pub attempts: u32,
    pub length: f64,
    pub longest_straight: f64,
    pub max_turn_in_16m_deg: f64,
    pub min_radius: f64,
}

/// Generates a track of about `length` metres from `seed`.
pub fn generate(
    name: &str,
    seed: u64,
    length: f64,
    width: Width,
) -> Result<(Track, GeneratedStats), String> {
    if !(60.0..=2000.0).contains(&length) {
        return Err(format!(
            "--length must be between 60 and 2000 m, got {length}"
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for attempt in 1..=20000u32 {
        let pts = candidate(&mut rng, length);
        if let Some((pts, stats)) = finish(pts, attempt, &mut rng, width.clearance()) {
            let phase: f64 = rng.random_range(0.0..1.0);
            let mut s = 0.0;
            let cl_points = pts
                .iter()
                .enumerate()
                .map(|(i, &(x, y))| {
                    if i > 0 {
                        s += (x - pts[i - 1].0).hypot(y - pts[i - 1].1);
                    }
                    let half = width.at(s, stats.length, phase) / 2.0;
                    CenterPoint {
                        x,
                        y,
                        w_right: half,
                        w_left: half,
                    }
                })
                .collect();
            let cl = Centerline::new(Path::new(name), cl_points).map_err(|e| e.to_string())?;
            return Ok((Track::from_centerline(name, cl)?, stats));
        }
    }
    Err(format!(
        "no valid track of {length} m found for seed {seed}"
    ))
}

/// Writes `DIR/NAME_map.yaml`, `DIR/NAME_map.png`, `DIR/NAME_centerline.csv`,
/// NAME being the folder's name.
pub fn write_track(track: &Track, dir: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let name = dir
        .file_name()
        .and_then(|s| s.to_str())
        .unwrap_or("track")
        .to_string();
    let info = track.map.info;
    let walls = track.map.walls();
    let mut img = image::GrayImage::new(info.width as u32, info.height as u32);
    for row in 0..info.height {
        for col in 0..info.width {
            let v = if walls[row * info.width + col] {
                0
            } else {
                255
            };
            // Image row 0 is the top of the map.
            img.put_pixel(col as u32, (info.height - 1 - row) as u32, image::Luma([v]));
        }
    }
    img.save(dir.join(format!("{name}_map.png")))
        .map_err(std::io::Error::other)?;
    let yaml = format!(
        "image: {name}_map.png\nresolution: {}\norigin: [{:.6}, {:.6}, 0.0]\nnegate: 0\noccupied_thresh: 0.45\nfree_thresh: 0.196\n",
        info.resolution, info.origin[0], info.origin[1]
    );
    std::fs::write(dir.join(format!("{name}_map.yaml")), yaml)?;
    std::fs::write(
        dir.join(format!("{name}_centerline.csv")),
        track.centerline.to_csv(),
    )?;
    Ok(())
}

fn candidate(rng: &mut ChaCha8Rng, length: f64) -> Vec<(f64, f64)> {
    let n = rng.random_range(7..=13);
    let mut angles: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..2.0 * PI)).collect();
    angles.sort_by(f64::total_cmp);
    let ctrl: Vec<(f64, f64)> = angles
        .iter()
        .map(|&a| {
            // Deep dents make hairpins; a wide radius range makes straights.
            let r = if rng.random_bool(0.3) {
                rng.random_range(0.25..0.5)
            } else {
                rng.random_range(0.7..1.0)
            };
            let (sx, sy) = (rng.random_range(0.8..1.25), 1.0);
            (r * a.cos() * sx, r * a.sin() * sy)
        })
        .collect();
    let spline = catmull_rom(&ctrl, 40);
    let l = polyline_length(&spline);
    let scale = length / l;
    resample(
        &spline
            .iter()
            .map(|&(x, y)| (x * scale, y * scale))
            .collect::<Vec<_>>(),
        SPACING,
    )
}

fn finish(
    mut pts: Vec<(f64, f64)>,
    attempt: u32,
    rng: &mut ChaCha8Rng,
    clearance: f64,
) -> Option<(Vec<(f64, f64)>, GeneratedStats)> {
    let mut runs = straights(&pts);
    if runs.len() < 2 {
        return None;
    }
    runs.sort_by(|a, b| b.1.total_cmp(&a.1));
    // Chicane on the second-longest straight: an S of two opposite bends.
    let (start, len) = runs[1];
    let lc = (len - 2.0).min(10.0);
    let amp = rng.random_range(0.7..1.0);
    let n = pts.len();
    let k0 = start + ((len - lc) / 2.0 / SPACING) as usize;
    let kc = (lc / SPACING) as usize;
    let normals: Vec<(f64, f64)> = (0..n)
        .map(|i| {
            let (a, b) = (pts[(i + n - 1) % n], pts[(i + 1) % n]);
            let (dx, dy) = (b.0 - a.0, b.1 - a.1);
            let l = dx.hypot(dy).max(1e-12);
            (-dy / l, dx / l)
        })
        .collect();
    for k in 0..=kc {
        let i = (k0 + k) % n;
        let u = k as f64 / kc as f64;
        let off = amp * (2.0 * PI * u).sin() * (PI * u).sin().powf(0.5);
        pts[i].0 += normals[i].0 * off;
        pts[i].1 += normals[i].1 * off;
    }
    let pts = resample(&pts, SPACING);
    // Checks.
    let radius = min_radius(&pts);
    if radius < MIN_RADIUS || !clear_of_itself(&pts, clearance) {
        return None;
    }
    let mut runs = straights(&pts);
    runs.sort_by(|a, b| b.1.total_cmp(&a.1));
    let &(s0, longest) = runs.first()?;
    if longest < STRAIGHT_MIN {
        return None;
    }
    let turn = max_turn(&pts, 16.0);
    if turn < 150f64.to_radians() {
        return None;
    }
    // Start line in the middle of the longest straight.
    let mid = (s0 + (longest / 2.0 / SPACING) as usize) % pts.len();
    let mut pts = pts;
    pts.rotate_left(mid);
    let stats = GeneratedStats {
        attempts: attempt,
        length: polyline_length(&pts),
        longest_straight: longest,
        max_turn_in_16m_deg: turn.to_degrees(),
        min_radius: radius,
    };
    Some((pts, stats))
}

/// Closed centripetal Catmull-Rom spline through `ctrl`, `per` samples a span.
fn catmull_rom(ctrl: &[(f64, f64)], per: usize) -> Vec<(f64, f64)> {
    let n = ctrl.len();
    let mut out = Vec::with_capacity(n * per);
    for i in 0..n {
        let p0 = ctrl[(i + n - 1) % n];
        let p1 = ctrl[i];
        let p2 = ctrl[(i + 1) % n];
        let p3 = ctrl[(i + 2) % n];
        let knot = |a: (f64, f64), b: (f64, f64)| ((b.0 - a.0).hypot(b.1 - a.1)).sqrt().max(1e-9);
        let t0 = 0.0;
        let t1 = t0 + knot(p0, p1);
        let t2 = t1 + knot(p1, p2);
        let t3 = t2 + knot(p2, p3);
        let lerp = |a: (f64, f64), b: (f64, f64), ta: f64, tb: f64, t: f64| {
            let w = (t - ta) / (tb - ta);
            (a.0 + w * (b.0 - a.0), a.1 + w * (b.1 - a.1))
        };
        for k in 0..per {
            let t = t1 + (t2 - t1) * k as f64 / per as f64;
            let a1 = lerp(p0, p1, t0, t1, t);
            let a2 = lerp(p1, p2, t1, t2, t);
            let a3 = lerp(p2, p3, t2, t3, t);
            let b1 = lerp(a1, a2, t0, t2, t);
            let b2 = lerp(a2, a3, t1, t3, t);
            out.push(lerp(b1, b2, t1, t2, t));
        }
    }
    out
}

fn polyline_length(p: &[(f64, f64)]) -> f64 {
    let n = p.len();
    (0..n)
        .map(|i| (p[(i + 1) % n].0 - p[i].0).hypot(p[(i + 1) % n].1 - p[i].1))
        .sum()
}

/// Resamples a closed polyline at (about) uniform spacing.
fn resample(p: &[(f64, f64)], spacing: f64) -> Vec<(f64, f64)> {
    let total = polyline_length(p);
    let m = (total / spacing).round().max(3.0) as usize;
    let step = total / m as f64;
    let n = p.len();
    let mut out = Vec::with_capacity(m);
    let (mut seg, mut seg_start) = (0usize, 0.0);
    for k in 0..m {
        let s = k as f64 * step;
        loop {
            let (a, b) = (p[seg % n], p[(seg + 1) % n]);
            let l = (b.0 - a.0).hypot(b.1 - a.1);
            if s <= seg_start + l || seg >= 2 * n {
                let w = if l > 0.0 { (s - seg_start) / l } else { 0.0 };
                out.push((a.0 + w * (b.0 - a.0), a.1 + w * (b.1 - a.1)));
                break;
            }
            seg_start += l;
            seg += 1;
        }
    }
    out
}

fn headings(p: &[(f64, f64)]) -> Vec<f64> {
    let n = p.len();
    (0..n)
        .map(|i| (p[(i + 1) % n].1 - p[i].1).atan2(p[(i + 1) % n].0 - p[i].0))
        .collect()
}

fn wrap(a: f64) -> f64 {
    (a + PI).rem_euclid(2.0 * PI) - PI
}

/// Curvature at each point (1/m) from heading differences over ~1 m.
fn curvatures(p: &[(f64, f64)]) -> Vec<f64> {
    let h = headings(p);
    let n = p.len();
    let w = (0.5 / SPACING).round() as usize;
    (0..n)
        .map(|i| wrap(h[(i + w) % n] - h[(i + n - w) % n]) / (2.0 * w as f64 * SPACING))
        .collect()
}

fn min_radius(p: &[(f64, f64)]) -> f64 {
    curvatures(p)
        .iter()
        .map(|k| 1.0 / k.abs().max(1e-9))
        .fold(f64::INFINITY, f64::min)
}

/// Maximal runs of low curvature: (start index, length in metres).
fn straights(p: &[(f64, f64)]) -> Vec<(usize, f64)> {
    let k = curvatures(p);
    let n = p.len();
    let Some(first_curved) = k.iter().position(|c| c.abs() >= STRAIGHT_CURVATURE) else {
        return vec![];
    };
    let mut out = Vec::new();
    let mut run_start: Option<usize> = None;
    for j in 1..=n {
        let i = (first_curved + j) % n;
        let straight = k[i].abs() < STRAIGHT_CURVATURE;
        match (straight, run_start) {
            (true, None) => run_start = Some(j),
            (false, Some(s)) => {
                out.push(((first_curved + s) % n, (j - s) as f64 * SPACING));
                run_start = None;
            }
            _ => {}
        }
    }
    out
}

/// The largest total heading change within any window of `window` metres.
fn max_turn(p: &[(f64, f64)], window: f64) -> f64 {
    let h = headings(p);
    let n = p.len();
    let w = (window / SPACING) as usize;
    let d: Vec<f64> = (0..n).map(|i| wrap(h[(i + 1) % n] - h[i])).collect();
    let mut best: f64 = 0.0;
    let mut acc: f64 = d[..w.min(n)].iter().sum();
    for i in 0..n {
        best = best.max(acc.abs());
        acc += d[(i + w) % n] - d[i];
    }
    best
}

/// No two points more than 3 * `clearance` apart along the loop are closer
/// than `clearance` (checked on a coarse hash grid).
fn clear_of_itself(p: &[(f64, f64)], clearance: f64) -> bool {
    use std::collections::HashMap;
    let n = p.len();
    let cell = clearance;
    let mut grid: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    for (i, &(x, y)) in p.iter().enumerate() {
        grid.entry(((x / cell).floor() as i64, (y / cell).floor() as i64))
            .or_default()
            .push(i);
    }
    let min_sep = (3.0 * clearance / SPACING) as usize;
    for (i, &(x, y)) in p.iter().enumerate() {
        let (cx, cy) = ((x / cell).floor() as i64, (y / cell).floor() as i64);
        for gx in cx - 1..=cx + 1 {
            for gy in cy - 1..=cy + 1 {
                for &j in grid.get(&(gx, gy)).map(Vec::as_slice).unwrap_or(&[]) {
                    let sep = (i as i64 - j as i64).unsigned_abs() as usize;
                    let sep = sep.min(n - sep);
                    if sep > min_sep && (p[j].0 - x).hypot(p[j].1 - y) < clearance {
                        return false;
                    }
                }
            }
        }
    }
    true
}
