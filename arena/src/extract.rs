//! The centerline of a map that has none: the medial axis of the free
//! corridor that holds the start pose, as one closed loop leaving the start
//! along its heading.
//!
//! # Algorithm
//! 1. *Clearance*: the exact Euclidean distance transform of the wall cells
//!    and of those darker than the start's cell (map_server's unknown grey),
//!    c(p) = distance from cell centre p to the nearest such cell centre.
//! 2. *Corridor*: the cells with c ≥ [`MIN_CLEARANCE`], flood-filled
//!    (4-connected) from the start cell. Gaps in a wall narrower than
//!    2·MIN_CLEARANCE close, and the free space on the far side of a
//!    one-pixel wall line stays out.
//! 3. *Cut*: the corridor's cross-section through the start, perpendicular
//!    to the start heading, is blocked. Every path from just ahead of it to
//!    just behind it goes once round the loop.
//! 4. *Medial axis*: Dijkstra over the corridor (8-connected) from the cells
//!    just ahead of the cut to the first cell just behind it, a step of
//!    length ℓ costing ℓ / c². The clearance has a cusp on the medial axis,
//!    so a path that leaves it pays more clearance than it saves length: the
//!    cheapest loop runs along the axis, and dead-end spurs, small islands
//!    and bulges are never taken.
//! 5. *Shape*: the cell path is resampled every cell, smoothed by a moving
//!    average over [`SMOOTH_WINDOW`] (closed), resampled every [`SPACING`],
//!    and each point's half-widths are the exact ray casts to the walls on
//!    either side. The first point is the one nearest the start.

use crate::centerline::{CenterPoint, Centerline};
use crate::error::LoadError;
use crate::map::{squared_distance_to_walls, OccupancyMap};
use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::path::Path;

/// Cells closer than this to a wall are not part of the corridor (m).
pub const MIN_CLEARANCE: f64 = 0.15;
/// Length of the moving average that smooths the cell path (m).
pub const SMOOTH_WINDOW: f64 = 0.5;
/// Distance between the points of the extracted centerline (m).
pub const SPACING: f64 = 0.1;
/// How much darker than the start's cell a cell may be and still be part
/// of the corridor (grey levels; anti-aliased wall edges fall outside it
/// only within a pixel of the wall).
const SHADE_TOLERANCE: i32 = 32;
/// Longest half-width measured (m).
const MAX_WIDTH: f64 = 20.0;

/// The centerline of `map`'s corridor through `start` = [x, y, yaw]; `path`
/// names the map in errors.
pub fn extract(map: &OccupancyMap, start: [f64; 3], path: &Path) -> Result<Centerline, LoadError> {
    let grid = Grid::new(map, start);
    let start_cell = grid.start_cell(map, start, path)?;
    let corridor = grid.flood(start_cell);
    let cells = grid.loop_through(map, &corridor, start, path)?;
    let pts = shape(map, &cells, start);
    Centerline::new(path, pts)
}

struct Grid {
    w: usize,
    h: usize,
    /// Clearance of each cell centre, in cells.
    clearance: Vec<f32>,
    /// MIN_CLEARANCE in cells.
    min: f32,
}

impl Grid {
    fn new(map: &OccupancyMap, start: [f64; 3]) -> Self {
        let (w, h) = (map.info.width, map.info.height);
        // Space darker than the start's own shade (map_server's "unknown"
        // grey, 205 or 216 beside free 254) counts as wall: a corridor that
        // ends in it is a dead end, not a way out.
        let blocked: Vec<bool> = match start_shade(map, start) {
            Some(at) => map
                .walls()
                .iter()
                .zip(map.shade())
                .map(|(&w, &g)| w || (g as i32) < at as i32 - SHADE_TOLERANCE)
                .collect(),
            None => map.walls().to_vec(),
        };
        let clearance = squared_distance_to_walls(w, h, &blocked)
            .into_iter()
            .map(f32::sqrt)
            .collect();
        Self {
            w,
            h,
            clearance,
            min: (MIN_CLEARANCE / map.info.resolution) as f32,
        }
    }

    fn start_cell(
        &self,
        map: &OccupancyMap,
        [x, y, yaw]: [f64; 3],
        path: &Path,
    ) -> Result<usize, LoadError> {
        let pose = format!("start pose ({x}, {y}, {yaw})");
        let hint = "give the start on the track with --start X,Y,YAW (or start = [x, y, yaw] in the config)";
        let (cx, cy) = map.world_to_cell(x, y);
        if !(cx >= 0.0 && cy >= 0.0 && cx < self.w as f64 && cy < self.h as f64) {
            let (x0, y0) = map.cell_to_world(0.0, 0.0);
            let (x1, y1) = map.cell_to_world(self.w as f64, self.h as f64);
            return Err(LoadError::invalid(
                path,
                format!(
                    "{pose} is off the map (x {x0:.2} to {x1:.2}, y {y0:.2} to {y1:.2}): {hint}"
                ),
            ));
        }
        let i = cy as usize * self.w + cx as usize;
        let c = self.clearance[i];
        if c == 0.0 {
            let what = if map.walls()[i] {
                "a wall"
            } else {
                "unknown space"
            };
            return Err(LoadError::invalid(
                path,
                format!("{pose} is inside {what}: {hint}"),
            ));
        }
        if c < self.min {
            return Err(LoadError::invalid(
                path,
                format!(
                    "{pose} is {:.2} m from a wall, closer than {MIN_CLEARANCE} m: {hint}",
                    c as f64 * map.info.resolution
                ),
            ));
        }
        Ok(i)
    }

    /// The corridor cells 4-connected to `start`.
    fn flood(&self, start: usize) -> Vec<bool> {
        let mut inside = vec![false; self.w * self.h];
        let mut stack = vec![start];
        inside[start] = true;
        while let Some(i) = stack.pop() {
            let (x, y) = (i % self.w, i / self.w);
            let mut visit = |j: usize| {
                if !inside[j] && self.clearance[j] >= self.min {
                    inside[j] = true;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < self.w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - self.w);
            }
            if y + 1 < self.h {
                visit(i + self.w);
            }
        }
        inside
    }

    /// The cheapest cell path once round the corridor (step 3 and 4), in the
    /// start's direction.
    fn loop_through(
        &self,
        map: &OccupancyMap,
        corridor: &[bool],
        [x, y, yaw]: [f64; 3],
        path: &Path,
    ) -> Result<Vec<usize>, LoadError> {
        let (sx, sy) = map.world_to_cell(x, y);
        let heading = yaw - map.info.origin[2];
        let (hx, hy) = (heading.cos(), heading.sin());
        let (nx, ny) = (-hy, hx);
        let inside = |px: f64, py: f64| {
            px >= 0.0
                && py >= 0.0
                && (px as usize) < self.w
                && (py as usize) < self.h
                && corridor[py as usize * self.w + px as usize]
        };
        // The cross-section through the start: how far the corridor reaches
        // to either side.
        let reach = |sign: f64| {
            let mut d = 0.0;
            while inside(sx + sign * (d + 0.25) * nx, sy + sign * (d + 0.25) * ny) {
                d += 0.25;
            }
            d
        };
        let (left, right) = (reach(1.0), reach(-1.0));
        // Side of each cell: 0 = elsewhere, 1 = cut, 2 = just ahead, 3 = just behind.
        let side = |i: usize| {
            let (px, py) = (
                (i % self.w) as f64 + 0.5 - sx,
                (i / self.w) as f64 + 0.5 - sy,
            );
            let along = px * hx + py * hy;
            let lat = px * nx + py * ny;
            if lat < -right - 1.5 || lat > left + 1.5 || along.abs() > 2.5 {
                0
            } else if along.abs() <= 0.75 {
                1
            } else if along > 0.0 {
                2
            } else {
                3
            }
        };
        let (x0, y0) = (
            (sx - left - right - 4.0).max(0.0) as usize,
            (sy - left - right - 4.0).max(0.0) as usize,
        );
        let (x1, y1) = (
            ((sx + left + right + 4.0) as usize).min(self.w - 1),
            ((sy + left + right + 4.0) as usize).min(self.h - 1),
        );
        let mut cut = std::collections::HashMap::new();
        for yy in y0..=y1 {
            for xx in x0..=x1 {
                let i = yy * self.w + xx;
                if corridor[i] {
                    let s = side(i);
                    if s != 0 {
                        cut.insert(i, s);
                    }
                }
            }
        }
        let mut cost = vec![f64::INFINITY; self.w * self.h];
        let mut from = vec![usize::MAX; self.w * self.h];
        let mut heap = BinaryHeap::new();
        for (&i, &s) in &cut {
            if s == 2 {
                cost[i] = 0.0;
                heap.push(Reverse((Cost(0.0), i)));
            }
        }
        const STEPS: [(i64, i64, f64); 8] = [
            (1, 0, 1.0),
            (-1, 0, 1.0),
            (0, 1, 1.0),
            (0, -1, 1.0),
            (1, 1, std::f64::consts::SQRT_2),
            (1, -1, std::f64::consts::SQRT_2),
            (-1, 1, std::f64::consts::SQRT_2),
            (-1, -1, std::f64::consts::SQRT_2),
        ];
        let mut end = None;
        while let Some(Reverse((Cost(c), i))) = heap.pop() {
            if c > cost[i] {
                continue;
            }
            // Reached from elsewhere than the start's own side: round the loop.
            if cut.get(&i) == Some(&3) {
                end = Some(i);
                break;
            }
            let (x, y) = ((i % self.w) as i64, (i / self.w) as i64);
            for (dx, dy, len) in STEPS {
                let (xx, yy) = (x + dx, y + dy);
                if xx < 0 || yy < 0 || xx >= self.w as i64 || yy >= self.h as i64 {
                    continue;
                }
                let j = yy as usize * self.w + xx as usize;
                if !corridor[j] || cut.get(&j) == Some(&1) {
                    continue;
                }
                // Straight from ahead to behind only across the cut.
                if cut.get(&i) == Some(&2) && cut.get(&j) == Some(&3) {
                    continue;
                }
                let cl = 0.5 * (self.clearance[i] + self.clearance[j]) as f64;
                let next = c + len / (cl * cl);
                if next < cost[j] {
                    cost[j] = next;
                    from[j] = i;
                    heap.push(Reverse((Cost(next), j)));
                }
            }
        }
        let Some(mut i) = end else {
            return Err(LoadError::invalid(
                path,
                format!(
                    "no closed corridor around the start pose ({x}, {y}, {yaw}): the free space that holds it (at least {MIN_CLEARANCE} m from walls) does not lead back to it from behind; is the track closed, and is the start on it?"
                ),
            ));
        };
        let mut cells = vec![i];
        while from[i] != usize::MAX {
            i = from[i];
            cells.push(i);
        }
        cells.reverse();
        Ok(cells)
    }
}

/// The grey level of the start's cell, if the map has grey levels.
fn start_shade(map: &OccupancyMap, [x, y, _]: [f64; 3]) -> Option<u8> {
    let (cx, cy) = map.world_to_cell(x, y);
    let (w, h) = (map.info.width, map.info.height);
    (!map.shade().is_empty() && cx >= 0.0 && cy >= 0.0 && (cx as usize) < w && (cy as usize) < h)
        .then(|| map.shade()[cy as usize * w + cx as usize])
}

/// A total order on path costs (never NaN).
#[derive(Clone, Copy, PartialEq)]
struct Cost(f64);
impl Eq for Cost {}
impl PartialOrd for Cost {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Cost {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0)
    }
}

/// Step 5: smoothed, resampled world points with their half-widths, the
/// first one nearest the start.
fn shape(map: &OccupancyMap, cells: &[usize], start: [f64; 3]) -> Vec<CenterPoint> {
    let w = map.info.width;
    let world: Vec<(f64, f64)> = cells
        .iter()
        .map(|&i| map.cell_to_world((i % w) as f64 + 0.5, (i / w) as f64 + 0.5))
        .collect();
    let res = map.info.resolution;
    let fine = resample(&world, res);
    let half = ((0.5 * SMOOTH_WINDOW / res).round() as usize).max(1);
    let n = fine.len();
    let smooth: Vec<(f64, f64)> = (0..n)
        .map(|i| {
            let (mut sx, mut sy) = (0.0, 0.0);
            for k in 0..=2 * half {
                let (x, y) = fine[(i + n * 4 + k - half) % n];
                sx += x;
                sy += y;
            }
            let m = (2 * half + 1) as f64;
            (sx / m, sy / m)
        })
        .collect();
    let mut pts = resample(&smooth, SPACING);
    let first = (0..pts.len())
        .min_by(|&a, &b| {
            let d = |p: (f64, f64)| (p.0 - start[0]).hypot(p.1 - start[1]);
            d(pts[a]).total_cmp(&d(pts[b]))
        })
        .unwrap_or(0);
    pts.rotate_left(first);
    let n = pts.len();
    (0..n)
        .map(|i| {
            let (a, b) = (pts[(i + n - 1) % n], pts[(i + 1) % n]);
            let t = (b.1 - a.1).atan2(b.0 - a.0);
            let (x, y) = pts[i];
            let (nx, ny) = (-t.sin(), t.cos());
            let width = |dx: f64, dy: f64| {
                map.cast_reference(x, y, dx, dy, MAX_WIDTH)
                    .clamp(0.01, MAX_WIDTH)
            };
            CenterPoint {
                x,
                y,
                w_left: width(nx, ny),
                w_right: width(-nx, -ny),
            }
        })
        .collect()
}

/// A closed polyline resampled at equal arc-length steps of about `step`.
fn resample(pts: &[(f64, f64)], step: f64) -> Vec<(f64, f64)> {
    let n = pts.len();
    let seg = |i: usize| {
        let (a, b) = (pts[i], pts[(i + 1) % n]);
        (b.0 - a.0).hypot(b.1 - a.1)
    };
    let total: f64 = (0..n).map(seg).sum();
    let count = ((total / step).round() as usize).max(3);
    let ds = total / count as f64;
    let mut out = Vec::with_capacity(count);
    let (mut i, mut at) = (0usize, 0.0);
    for k in 0..count {
        let s = k as f64 * ds;
        while at + seg(i) < s && i + 1 < n {
            at += seg(i);
            i += 1;
        }
        let l = seg(i).max(1e-12);
        let t = ((s - at) / l).clamp(0.0, 1.0);
        let (a, b) = (pts[i], pts[(i + 1) % n]);
        out.push((a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1)));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::MapInfo;

    /// A 10 m x 6 m rectangle ring, 1.2 m wide, with a dead-end spur;
    /// 0.05 m cells.
    fn ring() -> OccupancyMap {
        let (w, h) = (240usize, 160usize);
        let res = 0.05;
        let mut walls = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                let (px, py) = (x as f64 * res, y as f64 * res);
                let outer = !(1.0..=11.0).contains(&px) || !(1.0..=7.0).contains(&py);
                let inner = (2.2..=9.8).contains(&px) && (2.2..=5.8).contains(&py);
                walls[y * w + x] = outer || inner;
            }
        }
        // A spur off the north straight into the inner block.
        for y in 80..116 {
            for x in 110..126 {
                walls[y * w + x] = false;
            }
        }
        OccupancyMap::from_walls(
            MapInfo {
                width: w,
                height: h,
                resolution: res,
                origin: [0.0, 0.0, 0.0],
            },
            walls,
        )
    }

    #[test]
    fn a_ring_gives_its_medial_loop_in_the_start_direction() {
        let map = ring();
        // On the south straight, heading east.
        let cl = extract(&map, [4.0, 1.6, 0.0], Path::new("ring")).unwrap();
        // The medial rectangle: x from 1.6 to 10.4, y from 1.6 to 6.4; the
        // smoothing rounds its four square corners (about 0.2 m each).
        let ideal = 2.0 * (8.8 + 4.8);
        assert!(
            cl.length() < ideal && cl.length() > ideal - 1.2,
            "length {} vs {ideal}",
            cl.length()
        );
        let p0 = cl.points[0];
        assert!(
            (p0.x - 4.0).abs() < 0.15 && (p0.y - 1.6).abs() < 0.1,
            "{p0:?}"
        );
        // Eastwards first, so counter-clockwise: the second point is east.
        assert!(cl.points[3].x > p0.x);
        // Away from corners and the spur the line is on the axis, 0.6 m from each wall.
        for p in &cl.points {
            if (3.0..9.0).contains(&p.x) && p.y < 3.0 {
                assert!((p.y - 1.6).abs() < 0.05, "{p:?}");
                assert!(
                    (p.w_left - 0.6).abs() < 0.06 && (p.w_right - 0.6).abs() < 0.06,
                    "{p:?}"
                );
            }
        }
        // Reversed heading: the same loop the other way.
        let back = extract(&map, [4.0, 1.6, std::f64::consts::PI], Path::new("ring")).unwrap();
        assert!((back.length() - cl.length()).abs() < 0.05 * ideal);
        assert!(back.points[3].x < back.points[0].x);
    }

    #[test]
    fn a_start_in_a_wall_or_a_dead_end_is_one_clear_error() {
        let map = ring();
        let e = extract(&map, [5.0, 4.0, 0.0], Path::new("ring.yaml")).unwrap_err();
        assert!(e.to_string().contains("inside a wall"), "{e}");
        let e = extract(&map, [50.0, 4.0, 0.0], Path::new("ring.yaml")).unwrap_err();
        assert!(e.to_string().contains("off the map"), "{e}");
        // Close the ring: the corridor is a dead end both ways.
        let mut walls = map.walls().to_vec();
        for y in 20..44 {
            for x in 150..152 {
                walls[y * 240 + x] = true;
            }
        }
        let closed = OccupancyMap::from_walls(map.info, walls);
        let e = extract(&closed, [4.0, 1.6, 0.0], Path::new("ring.yaml")).unwrap_err();
        assert!(e.to_string().contains("no closed corridor"), "{e}");
    }
}
