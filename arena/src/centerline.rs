//! The centerline of a track: a closed loop of points with track widths,
//! arc length, and projection of a position onto it.
//!
//! CSV format (f1tenth_racetracks): `x_m, y_m, w_tr_right_m, w_tr_left_m`
//! with `#` comment lines; the first point is the start/finish line and the
//! point order is the driving direction.

use crate::error::LoadError;
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CenterPoint {
    pub x: f64,
    pub y: f64,
    pub w_right: f64,
    pub w_left: f64,
}

/// Where a position lies relative to the centerline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// Arc length of the nearest centerline point, in [0, length).
    pub s: f64,
    /// Index of the segment (point i to point i+1, wrapping).
    pub segment: usize,
    /// Signed lateral offset, positive to the left of the driving direction.
    pub lateral: f64,
    /// Distance to the centerline.
    pub distance: f64,
}

#[derive(Debug, Clone)]
pub struct Centerline {
    pub points: Vec<CenterPoint>,
    /// Arc length at each point; `cum[0] = 0`.
    cum: Vec<f64>,
    length: f64,
}

impl Centerline {
    pub fn new(path: &Path, mut points: Vec<CenterPoint>) -> Result<Self, LoadError> {
        // A closed loop written with its first point repeated at the end.
        if points.len() > 1 {
            let (a, b) = (points[0], points[points.len() - 1]);
            if (a.x - b.x).hypot(a.y - b.y) < 1e-9 {
                points.pop();
            }
        }
        let limits = crate::limits::Limits::get();
        if points.len() > limits.centerline_points {
            return Err(LoadError::invalid(
                path,
                format!(
                    "centerline has {} points, more than the limit of {} (PADDOCK_MAX_CENTERLINE_POINTS)",
                    points.len(),
                    limits.centerline_points
                ),
            ));
        }
        for p in &points {
            for (what, v) in [("x_m", p.x), ("y_m", p.y)] {
                limits
                    .check_coordinate(what, v)
                    .map_err(|m| LoadError::field(path, what, m))?;
            }
            for (what, v) in [("w_tr_right_m", p.w_right), ("w_tr_left_m", p.w_left)] {
                if !(v > 0.0 && v <= 50.0) {
                    return Err(LoadError::field(
                        path,
                        what,
                        format!("width must be in (0, 50] m, got {v}"),
                    ));
                }
            }
        }
        if points.len() < 3 {
            return Err(LoadError::invalid(
                path,
                format!(
                    "centerline has {} points, at least 3 are needed",
                    points.len()
                ),
            ));
        }
        let n = points.len();
        let mut cum = Vec::with_capacity(n);
        let mut s = 0.0;
        for i in 0..n {
            cum.push(s);
            let (a, b) = (points[i], points[(i + 1) % n]);
            s += (b.x - a.x).hypot(b.y - a.y);
        }
        if s <= 0.0 {
            return Err(LoadError::invalid(path, "centerline has zero length"));
        }
        Ok(Self {
            points,
            cum,
            length: s,
        })
    }

    /// Reads a centerline CSV.
    pub fn load(path: &Path) -> Result<Self, LoadError> {
        let text = std::fs::read_to_string(path).map_err(|e| LoadError::io(path, e))?;
        Self::parse(path, &text)
    }

    pub fn parse(path: &Path, text: &str) -> Result<Self, LoadError> {
        const FIELDS: [&str; 4] = ["x_m", "y_m", "w_tr_right_m", "w_tr_left_m"];
        let mut points = Vec::new();
        for (lineno, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let cols: Vec<&str> = line.split(',').map(str::trim).collect();
            if cols.len() < 4 {
                return Err(LoadError::invalid(
                    path,
                    format!(
                        "line {}: expected 4 columns x_m, y_m, w_tr_right_m, w_tr_left_m, got {}",
                        lineno + 1,
                        cols.len()
                    ),
                ));
            }
            let mut v = [0.0; 4];
            for (k, field) in FIELDS.iter().enumerate() {
                v[k] = cols[k]
                    .parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| {
                        LoadError::field(
                            path,
                            *field,
                            format!("line {}: not a number: {:?}", lineno + 1, cols[k]),
                        )
                    })?;
            }
            for (k, field) in FIELDS.iter().enumerate().skip(2) {
                if v[k] <= 0.0 {
                    return Err(LoadError::field(
                        path,
                        *field,
                        format!("line {}: width must be > 0, got {}", lineno + 1, v[k]),
                    ));
                }
            }
            points.push(CenterPoint {
                x: v[0],
                y: v[1],
                w_right: v[2],
                w_left: v[3],
            });
        }
        Self::new(path, points)
    }

    pub fn to_csv(&self) -> String {
        let mut out = String::from("# x_m, y_m, w_tr_right_m, w_tr_left_m\n");
        for p in &self.points {
            out.push_str(&format!(
                "{:.6}, {:.6}, {:.4}, {:.4}\n",
                p.x, p.y, p.w_right, p.w_left
            ));
        }
        out
    }

    /// Loop length in metres.
    pub fn length(&self) -> f64 {
        self.length
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Wraps an arc length into [0, length).
    pub fn wrap(&self, s: f64) -> f64 {
        s.rem_euclid(self.length)
    }

    fn segment_at(&self, s: f64) -> usize {
        let s = self.wrap(s);
        match self
            .cum
            .binary_search_by(|c| c.partial_cmp(&s).unwrap_or(std::cmp::Ordering::Less))
        {
            Ok(i) => i,
            Err(i) => i - 1,
        }
    }

    /// Position, heading and widths at arc length `s` (linear between points).
    pub fn sample(&self, s: f64) -> (f64, f64, f64, CenterPoint) {
        let s = self.wrap(s);
        let i = self.segment_at(s);
        let n = self.points.len();
        let (a, b) = (self.points[i], self.points[(i + 1) % n]);
        let seg_len = (b.x - a.x).hypot(b.y - a.y).max(1e-12);
        let t = ((s - self.cum[i]) / seg_len).clamp(0.0, 1.0);
        let heading = (b.y - a.y).atan2(b.x - a.x);
        let p = CenterPoint {
            x: a.x + t * (b.x - a.x),
            y: a.y + t * (b.y - a.y),
            w_right: a.w_right + t * (b.w_right - a.w_right),
            w_left: a.w_left + t * (b.w_left - a.w_left),
        };
        (p.x, p.y, heading, p)
    }

    fn project_segment(&self, i: usize, x: f64, y: f64) -> Projection {
        let n = self.points.len();
        let (a, b) = (self.points[i], self.points[(i + 1) % n]);
        let (ex, ey) = (b.x - a.x, b.y - a.y);
        let len2 = (ex * ex + ey * ey).max(1e-18);
        let t = (((x - a.x) * ex + (y - a.y) * ey) / len2).clamp(0.0, 1.0);
        let (px, py) = (a.x + t * ex, a.y + t * ey);
        let lateral_sign = (ex * (y - a.y) - ey * (x - a.x)).signum();
        let distance = (x - px).hypot(y - py);
        Projection {
            s: self.wrap(self.cum[i] + t * len2.sqrt()),
            segment: i,
            lateral: lateral_sign * distance,
            distance,
        }
    }

    /// Nearest point of the whole centerline.
    pub fn project(&self, x: f64, y: f64) -> Projection {
        let mut best = self.project_segment(0, x, y);
        for i in 1..self.points.len() {
            let p = self.project_segment(i, x, y);
            if p.distance < best.distance {
                best = p;
            }
        }
        best
    }

    /// Nearest point among the segments within `window` of `hint`; falls back
    /// to the whole centerline when that point is farther than `max_distance`.
    pub fn project_near(
        &self,
        x: f64,
        y: f64,
        hint: usize,
        window: usize,
        max_distance: f64,
    ) -> Projection {
        let n = self.points.len();
        if 2 * window + 1 >= n {
            return self.project(x, y);
        }
        let mut best = self.project_segment(hint % n, x, y);
        for k in 1..=window {
            for i in [(hint + k) % n, (hint + n - k % n) % n] {
                let p = self.project_segment(i, x, y);
                if p.distance < best.distance {
                    best = p;
                }
            }
        }
        if best.distance > max_distance {
            self.project(x, y)
        } else {
            best
        }
    }

    /// The same loop re-anchored at a start pose `[x, y, yaw]`: its first
    /// point (the start/finish line) is the start's projection, and its
    /// direction the one the start heading points along (reversed, with the
    /// widths swapped, when the heading is against the point order).
    pub fn starting_at(&self, path: &Path, [x, y, yaw]: [f64; 3]) -> Result<Self, LoadError> {
        let p = self.project(x, y);
        let (_, _, heading, at) = self.sample(p.s);
        let n = self.points.len();
        let i = p.segment;
        let mut pts = vec![at];
        if (heading - yaw).cos() >= 0.0 {
            pts.extend((1..=n).map(|k| self.points[(i + k) % n]));
        } else {
            pts.extend((0..n).map(|k| {
                let q = self.points[(i + n - k) % n];
                CenterPoint {
                    w_left: q.w_right,
                    w_right: q.w_left,
                    ..q
                }
            }));
        }
        pts.dedup_by(|b, a| (b.x - a.x).hypot(b.y - a.y) < 1e-9);
        Self::new(path, pts)
    }

    /// Signed shortest arc-length difference `to - from`, in (-length/2, length/2].
    pub fn delta(&self, from: f64, to: f64) -> f64 {
        let mut d = (to - from).rem_euclid(self.length);
        if d > self.length / 2.0 {
            d -= self.length;
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Centerline {
        let pts = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)]
            .iter()
            .map(|&(x, y)| CenterPoint {
                x,
                y,
                w_right: 1.0,
                w_left: 1.0,
            })
            .collect();
        Centerline::new(Path::new("square.csv"), pts).unwrap()
    }

    #[test]
    fn arc_length_and_projection() {
        let c = square();
        assert_eq!(c.length(), 40.0);
        let p = c.project(5.0, 0.5);
        assert!((p.s - 5.0).abs() < 1e-12 && (p.lateral - 0.5).abs() < 1e-12);
        let p = c.project(5.0, -0.5);
        assert!((p.lateral + 0.5).abs() < 1e-12);
        assert!((c.delta(39.0, 1.0) - 2.0).abs() < 1e-12);
        assert!((c.delta(1.0, 39.0) + 2.0).abs() < 1e-12);
        let (x, y, h, _) = c.sample(15.0);
        assert!(
            (x - 10.0).abs() < 1e-12
                && (y - 5.0).abs() < 1e-12
                && (h - std::f64::consts::FRAC_PI_2).abs() < 1e-12
        );
    }

    #[test]
    fn a_start_pose_reanchors_and_may_reverse_the_loop() {
        let c = square();
        let a = c.starting_at(Path::new("sq"), [10.3, 4.0, 1.5]).unwrap();
        assert_eq!((a.points[0].x, a.points[0].y), (10.0, 4.0));
        assert_eq!((a.points[1].x, a.points[1].y), (10.0, 10.0));
        assert!((a.length() - 40.0).abs() < 1e-9);
        let mut c2 = c.clone();
        c2.points[1].w_left = 2.0;
        let c2 = Centerline::new(Path::new("sq"), c2.points).unwrap();
        let b = c2.starting_at(Path::new("sq"), [10.0, 4.0, -1.6]).unwrap();
        assert_eq!((b.points[1].x, b.points[1].y), (10.0, 0.0));
        assert_eq!((b.points[1].w_right, b.points[1].w_left), (2.0, 1.0));
        assert!((b.length() - 40.0).abs() < 1e-9);
    }

    #[test]
    fn fewer_than_three_points_is_an_error() {
        let err = Centerline::parse(
            Path::new("two.csv"),
            "# x_m, y_m, w_tr_right_m, w_tr_left_m\n0,0,1,1\n1,0,1,1\n",
        )
        .unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("two.csv") && msg.contains("at least 3"),
            "{msg}"
        );
    }

    #[test]
    fn bad_number_names_the_field() {
        let err =
            Centerline::parse(Path::new("bad.csv"), "0,0,1,1\n1,zero,1,1\n2,2,1,1\n").unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("bad.csv") && msg.contains("y_m") && msg.contains("line 2"),
            "{msg}"
        );
    }
}
