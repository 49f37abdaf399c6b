//! A track: an occupancy map plus its centerline, the start grid, and the
//! files they come from.
//!
//! Given `X_map.yaml` the centerline is `X_centerline.csv` beside it (the
//! f1tenth_racetracks naming); given `X_centerline.csv` the map is
//! `X_map.yaml` beside it when present, otherwise the walls are rasterised
//! from the centerline and its widths.

use crate::centerline::{CenterPoint, Centerline};
use crate::error::LoadError;
use crate::map::{MapInfo, MapYaml, OccupancyMap};
use std::path::{Path, PathBuf};

/// Resolution of maps rasterised from a centerline.
pub const RASTER_RESOLUTION: f64 = 0.05;

#[derive(Debug, Clone)]
pub struct Track {
    pub name: String,
    pub map: OccupancyMap,
    pub centerline: Centerline,
    /// The start pose given (`--start`, `start = [x, y, yaw]`): the pole
    /// car starts exactly there, as f1tenth_gym_ros puts its car. None:
    /// the grid is laid behind the centerline's first point.
    pub start: Option<[f64; 3]>,
}

/// A start slot on the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridSlot {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    /// Arc length of the slot's projection (behind the line: close to length).
    pub s: f64,
}

impl Track {
    /// Loads a track from a map yaml or a centerline csv.
    pub fn load(path: &Path) -> Result<Self, LoadError> {
        Self::load_at(path, None)
    }

    /// Loads a track, its start/finish line and direction at `start`
    /// (`[x, y, yaw]`) when given. A map with no centerline beside it gets
    /// one extracted from its corridor through `start`, or through
    /// x = 0, y = 0, yaw = 0 as f1tenth_gym_ros starts (see [`crate::extract`]).
    pub fn load_at(path: &Path, start: Option<[f64; 3]>) -> Result<Self, LoadError> {
        let (map_path, cl_path) = companion_paths(path)?;
        let mut track = match cl_path {
            Some(cl) => Self::load_pair(map_path.as_deref(), &cl)?,
            None => {
                let map_path = map_path.expect("a map when there is no centerline");
                let map = OccupancyMap::load(&map_path)?;
                let centerline =
                    crate::extract::extract(&map, start.unwrap_or([0.0, 0.0, 0.0]), &map_path)?;
                return Ok(Self {
                    name: track_name(&map_path),
                    map,
                    centerline,
                    start,
                });
            }
        };
        if let Some(start) = start {
            track.start_at(start)?;
        }
        Ok(track)
    }

    /// Moves the start/finish line (and the direction of racing) to `start`.
    pub fn start_at(&mut self, start: [f64; 3]) -> Result<(), LoadError> {
        self.centerline = self.centerline.starting_at(Path::new(&self.name), start)?;
        self.start = Some(start);
        Ok(())
    }

    /// Loads a track from an explicit centerline and an optional map yaml.
    pub fn load_pair(map_path: Option<&Path>, centerline_path: &Path) -> Result<Self, LoadError> {
        let centerline = Centerline::load(centerline_path)?;
        let map = match map_path {
            Some(p) => OccupancyMap::load(p)?,
            None => rasterize(&centerline, RASTER_RESOLUTION)
                .map_err(|m| LoadError::invalid(centerline_path, m))?,
        };
        let name = track_name(map_path.unwrap_or(centerline_path));
        Ok(Self {
            name,
            map,
            centerline,
            start: None,
        })
    }

    /// Builds a track from in-memory files (used for the built-in tracks).
    pub fn from_bytes(
        name: &str,
        yaml: &str,
        image: &[u8],
        centerline_csv: &str,
    ) -> Result<Self, LoadError> {
        let yaml_path = PathBuf::from(format!("{name}_map.yaml"));
        let parsed = MapYaml::parse(&yaml_path, yaml)?;
        let map = OccupancyMap::from_image_bytes(&yaml_path, &parsed, image)?;
        let centerline =
            Centerline::parse(Path::new(&format!("{name}_centerline.csv")), centerline_csv)?;
        Ok(Self {
            name: name.to_string(),
            map,
            centerline,
            start: None,
        })
    }

    /// A track from a centerline alone, walls rasterised from its widths.
    pub fn from_centerline(name: &str, centerline: Centerline) -> Result<Self, String> {
        let map = rasterize(&centerline, RASTER_RESOLUTION)?;
        Ok(Self {
            name: name.to_string(),
            map,
            centerline,
            start: None,
        })
    }

    /// The start grid for `cars` cars. With a start pose: the pole car
    /// exactly there, the others single file behind it along the
    /// centerline (at the pole's offset from it, heading along the track).
    /// Without: staggered behind the line, two abreast where the track has
    /// room, single file otherwise. Errors if a slot's car footprint would
    /// start in a wall.
    pub fn start_grid(
        &self,
        cars: usize,
        car_length: f64,
        car_width: f64,
    ) -> Result<Vec<GridSlot>, LoadError> {
        let cl = &self.centerline;
        let mut slots = Vec::with_capacity(cars);
        if let Some([x0, y0, yaw0]) = self.start {
            let p = cl.project(x0, y0);
            for i in 0..cars {
                let slot = if i == 0 {
                    GridSlot {
                        x: x0,
                        y: y0,
                        yaw: yaw0,
                        s: p.s,
                    }
                } else {
                    let s = cl.wrap(p.s - (car_length + 0.5) * i as f64);
                    let (cx, cy, heading, _) = cl.sample(s);
                    GridSlot {
                        x: cx - heading.sin() * p.lateral,
                        y: cy + heading.cos() * p.lateral,
                        yaw: heading,
                        s,
                    }
                };
                self.check_slot(i, &slot, car_length, car_width)?;
                slots.push(slot);
            }
            return Ok(slots);
        }
        let first_gap = 0.5 * car_length + 0.2;
        for i in 0..cars {
            let s_probe = cl.wrap(-first_gap);
            let (_, _, _, w) = cl.sample(s_probe);
            let lateral_room = w.w_left.min(w.w_right);
            let offset = 0.25 + 0.5 * car_width + 0.1;
            let two_abreast = lateral_room >= offset + 0.5 * car_width + 0.15;
            let (back, lateral) = if two_abreast {
                // Staggered: each car 0.8 m behind the one before, alternating sides.
                (
                    first_gap + 0.8 * i as f64,
                    if i % 2 == 0 { offset } else { -offset },
                )
            } else {
                (first_gap + (car_length + 0.5) * i as f64, 0.0)
            };
            let s = cl.wrap(-back);
            let (cx, cy, heading, _) = cl.sample(s);
            let (x, y) = (cx - heading.sin() * lateral, cy + heading.cos() * lateral);
            let slot = GridSlot {
                x,
                y,
                yaw: heading,
                s,
            };
            self.check_slot(i, &slot, car_length, car_width)?;
            slots.push(slot);
        }
        Ok(slots)
    }

    /// A slot whose car footprint is off the map or in a wall is an error.
    fn check_slot(
        &self,
        i: usize,
        slot: &GridSlot,
        car_length: f64,
        car_width: f64,
    ) -> Result<(), LoadError> {
        let GridSlot { x, y, yaw, .. } = *slot;
        if self.footprint_hits_wall(x, y, yaw, car_length, car_width) {
            return Err(LoadError::invalid(
                Path::new(&self.name),
                format!(
                    "start pose {} ({x:.3}, {y:.3}, {yaw:.3}) is inside a wall or off the map",
                    i + 1
                ),
            ));
        }
        Ok(())
    }

    /// Whether a car footprint at this pose overlaps a wall cell.
    pub fn footprint_hits_wall(&self, x: f64, y: f64, yaw: f64, length: f64, width: f64) -> bool {
        crate::collision::footprint_hits_wall(&self.map, x, y, yaw, length, width)
    }
}

fn track_name(path: &Path) -> String {
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("track");
    stem.trim_end_matches("_map")
        .trim_end_matches("_centerline")
        .to_string()
}

/// The (map, centerline) paths of the track that `path` names; no
/// centerline for a map without `X_centerline.csv` beside it.
fn companion_paths(path: &Path) -> Result<(Option<PathBuf>, Option<PathBuf>), LoadError> {
    let file = path
        .file_name()
        .and_then(|s| s.to_str())
        .unwrap_or_default();
    let dir = path.parent().unwrap_or(Path::new(""));
    let lower = file.to_ascii_lowercase();
    if lower.ends_with(".yaml") || lower.ends_with(".yml") {
        let stem = file.rsplit_once('.').map(|p| p.0).unwrap_or(file);
        let base = stem.strip_suffix("_map").unwrap_or(stem);
        let cl = dir.join(format!("{base}_centerline.csv"));
        Ok((Some(path.to_path_buf()), cl.exists().then_some(cl)))
    } else if lower.ends_with(".csv") {
        let stem = file.rsplit_once('.').map(|p| p.0).unwrap_or(file);
        let base = stem.strip_suffix("_centerline").unwrap_or(stem);
        let map = dir.join(format!("{base}_map.yaml"));
        Ok((map.exists().then_some(map), Some(path.to_path_buf())))
    } else if path.is_dir() {
        // A folder holding one track: NAME_map.yaml (f1tenth_racetracks) or
        // NAME.yaml (f1tenth_gym_ros maps).
        let name = path
            .file_name()
            .and_then(|s| s.to_str())
            .unwrap_or_default();
        let plain = path.join(format!("{name}.yaml"));
        let map = path.join(format!("{name}_map.yaml"));
        companion_paths(if !map.exists() && plain.exists() {
            &plain
        } else {
            &map
        })
    } else {
        Err(LoadError::invalid(
            path,
            "expected a map yaml (X_map.yaml or X.yaml) or a centerline csv (X_centerline.csv)",
        ))
    }
}

/// Rasterises the corridor of a centerline: a cell is free when it lies
/// within the interpolated left/right width of the nearest point of some
/// segment (round joints at the points); everything else is wall. Refused
/// past the map-pixel limit ([`crate::limits`]).
pub fn rasterize(cl: &Centerline, resolution: f64) -> Result<OccupancyMap, String> {
    let max_w = cl
        .points
        .iter()
        .map(|p| p.w_left.max(p.w_right))
        .fold(0.0, f64::max);
    let margin = max_w + 1.0;
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for p in &cl.points {
        x0 = x0.min(p.x);
        y0 = y0.min(p.y);
        x1 = x1.max(p.x);
        y1 = y1.max(p.y);
    }
    let (ox, oy) = (x0 - margin, y0 - margin);
    let width = ((x1 - x0 + 2.0 * margin) / resolution).ceil() as usize;
    let height = ((y1 - y0 + 2.0 * margin) / resolution).ceil() as usize;
    crate::limits::Limits::get().check_pixels(width as u64, height as u64)?;
    let mut walls = vec![true; width * height];
    let n = cl.points.len();
    for i in 0..n {
        let (a, b): (CenterPoint, CenterPoint) = (cl.points[i], cl.points[(i + 1) % n]);
        let w = a.w_left.max(a.w_right).max(b.w_left).max(b.w_right);
        let c0 = (((a.x.min(b.x) - w - ox) / resolution).floor().max(0.0)) as usize;
        let c1 = (((a.x.max(b.x) + w - ox) / resolution).ceil() as usize).min(width - 1);
        let r0 = (((a.y.min(b.y) - w - oy) / resolution).floor().max(0.0)) as usize;
        let r1 = (((a.y.max(b.y) + w - oy) / resolution).ceil() as usize).min(height - 1);
        let (ex, ey) = (b.x - a.x, b.y - a.y);
        let len2 = (ex * ex + ey * ey).max(1e-18);
        for r in r0..=r1 {
            for c in c0..=c1 {
                let (x, y) = (
                    ox + (c as f64 + 0.5) * resolution,
                    oy + (r as f64 + 0.5) * resolution,
                );
                let t = (((x - a.x) * ex + (y - a.y) * ey) / len2).clamp(0.0, 1.0);
                let (px, py) = (a.x + t * ex, a.y + t * ey);
                let d = (x - px).hypot(y - py);
                let left = ex * (y - a.y) - ey * (x - a.x) >= 0.0;
                let lim = if left {
                    a.w_left + t * (b.w_left - a.w_left)
                } else {
                    a.w_right + t * (b.w_right - a.w_right)
                };
                if d <= lim {
                    walls[r * width + c] = false;
                }
            }
        }
    }
    Ok(OccupancyMap::from_walls(
        MapInfo {
            width,
            height,
            resolution,
            origin: [ox, oy, 0.0],
        },
        walls,
    ))
}
