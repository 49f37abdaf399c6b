//! The static world: an occupancy grid read from a ROS map_server pair
//! (`NAME_map.yaml` + PNG/PGM) or rasterised from a centerline, and the exact
//! ray caster the LiDAR uses against it.
//!
//! # Why a clearance field plus an exact grid traversal
//! An exact answer for a grid map is the first wall cell a ray enters, which
//! an Amanatides-Woo grid traversal gives; but walking every cell of a 30 m
//! ray at 5 cm cells costs hundreds of steps. Segments in a BVH would be exact
//! too, but a real map's walls are tens of thousands of pixel edges and a BVH
//! descent per beam costs more than the whole budget. So each cell stores its
//! *clearance*: the Euclidean distance, in quarter cells, from any point of the
//! cell to any point of a wall cell (an exact distance transform of the walls
//! dilated by one cell). From any point of a cell, the open disk of that radius
//! holds no wall, so a ray may jump that far (sphere tracing); it otherwise
//! steps exactly to the next cell boundary, and takes whichever step is longer.
//! Only a boundary step can enter a wall cell, so the answer is exactly the
//! grid traversal's, in about nine reads a beam. A cell step that passes
//! within the nudge of a corner crosses two boundaries at once; the cell
//! across the first (the y one on a tie, as the traversal takes it) is then
//! read too, so that no ray slips between two cells touching at a corner
//! (a wall one pixel thick along a diagonal). The field is one byte a cell,
//! row-major (its row stride kept off multiples of 16 cells, so that a
//! column's cells do not all fall in a few cache sets; on Spielberg a
//! 2048-cell stride measured the same), with a one-cell wall border so that
//! no ray ever leaves it. Where the CPU has AVX2 and FMA (checked at run
//! time), rays are cast eight neighbouring beams to a 256-bit vector, one
//! gather a step, three batches in flight (`cast_fan_avx2`: 8.3 reads a
//! beam on the shared tracks, 9.8 with a batch's lanes waiting for its
//! slowest). Its time goes to the step's instructions (about 35, and the
//! gather) more than to the gather's latency: two, three or four batches
//! in flight take the same time, and each instruction taken out of the
//! step shows. Elsewhere four rays go to an SSE2 vector (`cast_fan_sse2`).
//! A portable scalar twin (`cast_fan_cells`) and a plain f64 traversal
//! (`cast_reference`) are what the tests compare.
//!
//! Tried and measured against this, not kept (one session, the same
//! 864 poses on Spielberg): 8x8 tiles of 64 bytes (the layout before: 4 %
//! slower than rows); scalar loads instead of the gather (30 % slower); free
//! runs along each axis in a 32-bit cell, so that a ray grazing a wall
//! crosses a row in one step (5.7 reads a beam instead of 8.3, but 25 %
//! slower: the cell four times larger, twenty more instructions a step,
//! and the batch still waits for its slowest lane). Later, on an AMD EPYC
//! with AVX-512 (2026-12-20, one binary timing both casters at the same
//! poses, in both orders): sixteen lanes a 512-bit vector with every lane
//! its own beam (a lane that stops takes the next beam at once by
//! `vexpandps`, its range packed out by `vcompressps`; no lane waits for
//! its batch; the same bits as this caster, checked on 35,000 beams): no
//! faster (1 to 2 % with the expand's memory form, 10 % slower with its
//! register form); this caster compiled with AVX-512VL's 32 registers (no
//! spills): the same; five batches in flight instead of three: the same.
//! There half the profile's samples fall on the instruction after the
//! gather. Of two casts at one pose the second runs about 2.5 us faster
//! than the first (the order decided every comparison until both orders
//! were timed), so an A/B of casters must alternate their order; a scan
//! at the pose of the tick before costs what one at the pose just scanned
//! does (0.25 us apart), so `bench sim`'s `scan_us_p50` is what a race's
//! own scan costs.
//!
//! Later (2026-12-23, perf on cpu-clock samples, this machine: an AMD
//! EPYC with AVX2): 38 % of the cast's samples fall on the instruction
//! after the step's gather, 8.4 % in a batch's load and 5.5 % at its end;
//! every direction rotated before any stepping measured 0.25 us slower
//! (the load's samples are the refill after a batch's mispredicted exit),
//! and the boundary times as one multiply-add from the origin's cell
//! (four operations fewer a step) 1.5 % faster: neither kept. Here an
//! eight-lane gather from L1 costs 3.4 ns when independent and 9 ns in a
//! dependent chain (a loop of nothing else), so a scan's ~1,500 gathers
//! take at least 5 us of the cast's 14.
//!
//! Built and measured, not kept (2026-12-23): a cone field, sixteen
//! planes the field's size, one a direction sector of 22.5 degrees, each
//! cell holding how far a ray of that sector may go from any point of the
//! cell (a march along the sector's axis, covering the widening cone by
//! the clearance field's disks; the larger of that and the cell's own
//! clearance), built only over the corridor the centerline runs in (a
//! flood fill; 0.3 s a track), each lane reading its sector's plane (its
//! sector from the beam's angle, five operations a batch). In a scalar
//! model (200 centerline poses, 1,080 beams over 270 degrees) the reads a
//! beam fell from 9.27 to 7.41 on Spielberg (8.76 to 7.17 on Monza, 9.21
//! to 7.48 on Catalunya; the 2.42 cell steps a beam near walls stay), and
//! in this caster the batch steps a beam from 9.75 to 8.05 (a walk of
//! 3,433 poses 10 cm apart along Spielberg). The cast gained 1.5 % (ten
//! alternated walks), 3.5 % with the planes on 2 MiB pages
//! (`madvise(MADV_HUGEPAGE)`; 63 MB of huge pages in use), the clearance
//! field's own speed unchanged on them. The planes holding copies of the
//! plain clearance (the same steps) cast 8 % slower even on huge pages,
//! and about as fast as the field when every lane read the first plane: what a
//! step costs grows with the planes a scan reads, in the caches, not the
//! TLB. Eight sectors (8.77 steps) and 32 (7.66 steps, 1.7 s to build)
//! gained nothing either. For 3.5 % the planes cost 64 MB a map of 2000 x
//! 2000 cells and a third of a second a load.
//!
//! Counted, not built (2026-12-23, a scalar model of this caster, 200
//! poses along each of four shared centerlines): a beam may start where
//! its neighbour's free disks still cover it (disk k, at `t_k` with radius
//! `R_k`, holds the neighbour's point `s` when `|s - t_k| + s c <= R_k`,
//! `c` the chord of the angle between them; chained from the shared first
//! jump, it never skipped a wall). From the beam just before: 8.25 reads
//! a beam become 6.15 on Spielberg (7.77 to 5.83 on Monza); but this
//! caster's batch holds eight neighbours at once, so its start could only
//! come from the beam eight before (7.34, 11 % fewer reads) for about
//! seven more instructions a step (the cover's test and bound), about
//! 20 % more: no gain to expect, unless lanes walked their own sectors
//! one beam after another (and waited for their slowest neighbour far
//! more than now).
//!
//! Exact is up to f32's rounding: along the six shared centerlines (200
//! poses each, 1.3 million beams) 20 beams, 1 in 65,000, differ from the
//! f64 traversal by over 1 cm (up to 0.6 m); for 16 of them the f64
//! traversal itself gives this caster's answer from an origin moved
//! 2e-4 cells (about 10 um): rays grazing a pixel's corner, which f32's
//! rounding decides one way or the other.
//!
//! f1tenth_gym instead marches over a distance field to the nearest wall cell
//! *centre* and stops inside the wall, so its ranges run about half a cell
//! longer than the exact ones (measured: median |diff| 0.037 m over the six
//! shared tracks).

use crate::error::LoadError;
use std::path::Path;

/// The padded grid's width and height are multiples of this.
const PAD: usize = 8;

/// Geometry of a map: how world coordinates map onto its cells.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapInfo {
    /// Cells in x (image columns) and y (image rows).
    pub width: usize,
    pub height: usize,
    /// Metres per cell.
    pub resolution: f64,
    /// World pose `[x, y, yaw]` of the bottom-left corner of cell (0, 0).
    pub origin: [f64; 3],
}

/// An occupancy grid with its distance field.
#[derive(Debug, Clone)]
pub struct OccupancyMap {
    pub info: MapInfo,
    /// Row-major, row 0 at the bottom (y = origin), true = wall.
    walls: Vec<bool>,
    /// The image's grey level of each cell (255 = free, after `negate`),
    /// same layout; empty for a map rasterised from a centerline. Maps mark
    /// unknown space with a darker grey that f1tenth_gym drives on as free;
    /// centerline extraction keeps to the start's own shade.
    shade: Vec<u8>,
    /// Distance field over the padded grid (one wall cell all around).
    field: Field,
    cos_o: f64,
    sin_o: f64,
}

#[derive(Debug, Clone)]
struct Field {
    /// Padded width and height in cells (multiples of PAD).
    width: usize,
    height: usize,
    /// Cells a row in `data` (the padded width, or 8 more where that would
    /// be a multiple of 16: a row stride of a large power of two maps a
    /// column's cells to the same few cache sets). A cell's index is
    /// `cy * stride + cx`.
    stride: usize,
    /// The cells, then three zero bytes: a 4-byte gather at the last cell
    /// stays inside.
    data: Vec<u8>,
}

impl Field {
    #[inline(always)]
    fn index(&self, cx: usize, cy: usize) -> usize {
        cy * self.stride + cx
    }
    /// The value of cell (cx, cy); 0 (wall) off the grid.
    #[inline(always)]
    fn get(&self, cx: i64, cy: i64) -> u8 {
        // One unsigned comparison per axis also rejects negative indices.
        if (cx as u64) < self.width as u64 && (cy as u64) < self.height as u64 {
            self.data[self.index(cx as usize, cy as usize)]
        } else {
            0
        }
    }
}

/// The map_server yaml fields Paddock reads.
#[derive(Debug, Clone, PartialEq)]
pub struct MapYaml {
    pub image: String,
    pub resolution: f64,
    pub origin: [f64; 3],
    pub negate: bool,
    pub occupied_thresh: f64,
    pub free_thresh: f64,
}

impl MapYaml {
    pub fn parse(path: &Path, text: &str) -> Result<Self, LoadError> {
        let doc: serde_yaml::Value = serde_yaml::from_str(text)
            .map_err(|e| LoadError::invalid(path, format!("not valid yaml: {e}")))?;
        let map = doc
            .as_mapping()
            .ok_or_else(|| LoadError::invalid(path, "expected a yaml mapping"))?;
        let get = |key: &str| map.get(serde_yaml::Value::from(key));
        let missing = |key: &str| LoadError::field(path, key, "missing");
        let number = |key: &str, v: &serde_yaml::Value| {
            v.as_f64().filter(|x| x.is_finite()).ok_or_else(|| {
                LoadError::field(path, key, format!("expected a number, got {}", show(v)))
            })
        };
        let image = get("image").ok_or_else(|| missing("image"))?;
        let image = image
            .as_str()
            .filter(|s| !s.is_empty())
            .ok_or_else(|| {
                LoadError::field(
                    path,
                    "image",
                    format!("expected a file name, got {}", show(image)),
                )
            })?
            .to_string();
        let resolution = number(
            "resolution",
            get("resolution").ok_or_else(|| missing("resolution"))?,
        )?;
        if !(resolution > 0.0 && resolution <= 10.0) {
            return Err(LoadError::field(
                path,
                "resolution",
                format!("must be in (0, 10] m a pixel, got {resolution}"),
            ));
        }
        let origin_v = get("origin").ok_or_else(|| missing("origin"))?;
        let origin_seq = origin_v
            .as_sequence()
            .filter(|s| s.len() == 3)
            .ok_or_else(|| {
                LoadError::field(
                    path,
                    "origin",
                    format!("expected [x, y, yaw], got {}", show(origin_v)),
                )
            })?;
        let mut origin = [0.0; 3];
        for (o, v) in origin.iter_mut().zip(origin_seq) {
            *o = number("origin", v)?;
        }
        let negate = match get("negate") {
            None => false,
            Some(v) => match v.as_i64().or_else(|| v.as_bool().map(i64::from)) {
                Some(0) => false,
                Some(1) => true,
                _ => {
                    return Err(LoadError::field(
                        path,
                        "negate",
                        format!("expected 0 or 1, got {}", show(v)),
                    ))
                }
            },
        };
        let thresh = |key: &str, default: f64| -> Result<f64, LoadError> {
            match get(key) {
                None => Ok(default),
                Some(v) => {
                    let x = number(key, v)?;
                    if (0.0..=1.0).contains(&x) {
                        Ok(x)
                    } else {
                        Err(LoadError::field(
                            path,
                            key,
                            format!("must be in [0, 1], got {x}"),
                        ))
                    }
                }
            }
        };
        Ok(Self {
            image,
            resolution,
            origin,
            negate,
            occupied_thresh: thresh("occupied_thresh", 0.65)?,
            free_thresh: thresh("free_thresh", 0.196)?,
        })
    }
}

fn show(v: &serde_yaml::Value) -> String {
    serde_yaml::to_string(v)
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "?".into())
}

impl OccupancyMap {
    /// Reads a map_server yaml and its image.
    pub fn load(yaml_path: &Path) -> Result<Self, LoadError> {
        let text = std::fs::read_to_string(yaml_path).map_err(|e| LoadError::io(yaml_path, e))?;
        let yaml = MapYaml::parse(yaml_path, &text)?;
        let image_path = yaml_path
            .parent()
            .unwrap_or(Path::new("."))
            .join(&yaml.image);
        let bytes = std::fs::read(&image_path).map_err(|e| {
            LoadError::field(
                yaml_path,
                "image",
                format!("cannot read {}: {e}", image_path.display()),
            )
        })?;
        Self::from_image_bytes(yaml_path, &yaml, &bytes)
    }

    /// Builds a map from a parsed yaml and the bytes of its image (PNG or PGM).
    pub fn from_image_bytes(
        yaml_path: &Path,
        yaml: &MapYaml,
        bytes: &[u8],
    ) -> Result<Self, LoadError> {
        let limits = crate::limits::Limits::get();
        // The size from the image's header, before anything is decoded.
        let (w, h) = image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .ok()
            .and_then(|r| r.into_dimensions().ok())
            .ok_or_else(|| {
                LoadError::field(yaml_path, "image", format!("cannot decode {}", yaml.image))
            })?;
        limits
            .check_pixels(w as u64, h as u64)
            .map_err(|m| LoadError::field(yaml_path, "image", m))?;
        for (k, v) in [("origin x", yaml.origin[0]), ("origin y", yaml.origin[1])] {
            limits
                .check_coordinate(k, v)
                .map_err(|m| LoadError::field(yaml_path, "origin", m))?;
        }
        let img = image::load_from_memory(bytes)
            .map_err(|e| {
                LoadError::field(
                    yaml_path,
                    "image",
                    format!("cannot decode {}: {e}", yaml.image),
                )
            })?
            .into_luma8();
        let (w, h) = (img.width() as usize, img.height() as usize);
        if w == 0 || h == 0 {
            return Err(LoadError::field(yaml_path, "image", "image is empty"));
        }
        let mut walls = vec![false; w * h];
        let mut shade = vec![0u8; w * h];
        for (col, row, px) in img.enumerate_pixels() {
            let value = if yaml.negate { 255 - px.0[0] } else { px.0[0] };
            // Row 0 of the image is the top: flip so that row 0 is y = origin.
            let y = h - 1 - row as usize;
            // f1tenth_gym's rule.
            walls[y * w + col as usize] = value <= 128;
            shade[y * w + col as usize] = value;
        }
        let info = MapInfo {
            width: w,
            height: h,
            resolution: yaml.resolution,
            origin: yaml.origin,
        };
        let mut map = Self::from_walls(info, walls);
        map.shade = shade;
        Ok(map)
    }

    /// Builds a map from a wall grid (row 0 at the bottom).
    pub fn from_walls(info: MapInfo, walls: Vec<bool>) -> Self {
        assert_eq!(walls.len(), info.width * info.height);
        let field = build_field(&info, &walls);
        let (sin_o, cos_o) = info.origin[2].sin_cos();
        Self {
            info,
            walls,
            shade: Vec::new(),
            field,
            cos_o,
            sin_o,
        }
    }

    /// Wall cells, row-major with row 0 at the bottom.
    pub fn walls(&self) -> &[bool] {
        &self.walls
    }

    /// Grey level of each cell (see the field), row-major; empty for a
    /// rasterised map.
    pub fn shade(&self) -> &[u8] {
        &self.shade
    }

    /// Whether cell (col, row) is a wall; outside the map counts as wall.
    pub fn is_wall(&self, col: i64, row: i64) -> bool {
        self.field.get(col + 1, row + 1) == 0
    }

    /// A lower bound (metres) on the distance from any point of the cell
    /// holding (x, y) to any wall; 0 next to or in a wall or off the map;
    /// capped at 63.5 cells.
    pub fn clearance(&self, x: f64, y: f64) -> f64 {
        let (cx, cy) = self.world_to_padded(x, y);
        let q = self.field.get(cx.floor() as i64, cy.floor() as i64);
        q.saturating_sub(1) as f64 * 0.25 * self.info.resolution
    }

    /// World point to continuous cell coordinates of the map (not padded).
    pub fn world_to_cell(&self, x: f64, y: f64) -> (f64, f64) {
        let (dx, dy) = (x - self.info.origin[0], y - self.info.origin[1]);
        let mx = self.cos_o * dx + self.sin_o * dy;
        let my = -self.sin_o * dx + self.cos_o * dy;
        (mx / self.info.resolution, my / self.info.resolution)
    }

    /// World coordinates of the bottom-left corner of cell (col, row).
    pub fn cell_to_world(&self, col: f64, row: f64) -> (f64, f64) {
        let (mx, my) = (col * self.info.resolution, row * self.info.resolution);
        (
            self.info.origin[0] + self.cos_o * mx - self.sin_o * my,
            self.info.origin[1] + self.sin_o * mx + self.cos_o * my,
        )
    }

    #[inline(always)]
    fn world_to_padded(&self, x: f64, y: f64) -> (f64, f64) {
        let (cx, cy) = self.world_to_cell(x, y);
        (cx + 1.0, cy + 1.0)
    }

    /// Rotates a world direction into the map frame.
    fn dir_to_map(&self, dx: f64, dy: f64) -> (f64, f64) {
        (
            self.cos_o * dx + self.sin_o * dy,
            -self.sin_o * dx + self.cos_o * dy,
        )
    }

    /// Casts many rays from one origin: `dirs[i]` is the unit direction of ray
    /// i relative to heading `yaw` (as (cos, sin)); writes metres into `out`.
    /// Exact grid traversal, sped up by the distance field (module docs).
    pub fn cast_fan(
        &self,
        x: f64,
        y: f64,
        yaw: f64,
        dirs: &[(f64, f64)],
        max_range: f64,
        out: &mut Vec<f32>,
    ) {
        out.clear();
        out.resize(dirs.len(), 0.0);
        let (px, py) = self.world_to_padded(x, y);
        let (s, c) = (yaw - self.info.origin[2]).sin_cos();
        let max_t = (max_range / self.info.resolution) as f32;
        let metres = (self.info.resolution as f32, max_range as f32);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
            && self.field.data.len() < 1 << 24
        {
            // SAFETY: the CPU has AVX2 and FMA (checked just above), and
            // the field's cell indices are exact in f32. It writes metres.
            unsafe {
                cast_fan_avx2(
                    &self.field,
                    px as f32,
                    py as f32,
                    c,
                    s,
                    dirs,
                    max_t,
                    metres,
                    out,
                )
            };
            return;
        }
        #[cfg(target_arch = "x86_64")]
        cast_fan_sse2(&self.field, px as f32, py as f32, c, s, dirs, max_t, out);
        #[cfg(not(target_arch = "x86_64"))]
        cast_fan_cells(&self.field, px as f32, py as f32, c, s, dirs, max_t, out);
        let (res, max_r) = metres;
        for r in out.iter_mut() {
            *r = (*r * res).min(max_r);
        }
    }

    /// Exact distance (metres) from a ray cast in f64 by plain grid traversal;
    /// slow, used to check [`cast_fan`](Self::cast_fan).
    pub fn cast_reference(&self, x: f64, y: f64, dx: f64, dy: f64, max_range: f64) -> f64 {
        let (px, py) = self.world_to_padded(x, y);
        let (mdx, mdy) = self.dir_to_map(dx, dy);
        let (mut cx, mut cy) = (px.floor() as i64, py.floor() as i64);
        if self.field.get(cx, cy) == 0 {
            return 0.0;
        }
        let max_t = max_range / self.info.resolution;
        let step_x = if mdx > 0.0 { 1 } else { -1 };
        let step_y = if mdy > 0.0 { 1 } else { -1 };
        let inv_x = if mdx != 0.0 {
            1.0 / mdx.abs()
        } else {
            f64::INFINITY
        };
        let inv_y = if mdy != 0.0 {
            1.0 / mdy.abs()
        } else {
            f64::INFINITY
        };
        let mut tx = if mdx > 0.0 {
            (cx as f64 + 1.0 - px) * inv_x
        } else {
            (px - cx as f64) * inv_x
        };
        let mut ty = if mdy > 0.0 {
            (cy as f64 + 1.0 - py) * inv_y
        } else {
            (py - cy as f64) * inv_y
        };
        loop {
            let t;
            if tx < ty {
                t = tx;
                tx += inv_x;
                cx += step_x;
            } else {
                t = ty;
                ty += inv_y;
                cy += step_y;
            }
            if t >= max_t {
                return max_range;
            }
            if self.field.get(cx, cy) == 0 {
                return (t * self.info.resolution).min(max_range);
            }
        }
    }
}

const LANES: usize = 8;
/// Safety margin of a sphere-tracing jump and nudge past a cell boundary, in cells.
const JUMP_MARGIN: f32 = 1e-3;
const NUDGE: f32 = 1e-3;
/// Safe jump (cells) for each field value (1 + 4 x clearance in quarter cells).
const JUMPS: [f32; 256] = {
    let mut table = [0.0f32; 256];
    let mut q = 2;
    while q < 256 {
        table[q] = (q - 1) as f32 * 0.25 - JUMP_MARGIN;
        q += 1;
    }
    table
};

/// An exact grid traversal sped up by sphere tracing, for a fan of rays from
/// one origin. Each iteration of a ray is one read of the field followed by
/// the longer of two safe steps: the sphere-tracing jump (the open disk of
/// the cell's clearance holds no wall) and the exact cell step to the
/// boundary the ray leaves through, nudged into the next cell. Only a cell
/// step can enter a wall cell, and the answer is then the entry distance of
/// that cell, as a plain grid traversal gives it.
///
/// Eight lanes hold eight neighbouring beams and are stepped round-robin:
/// eight independent dependency chains hide the latency of the field reads,
/// and neighbouring beams read the same cache lines. A lane whose ray is done
/// takes the next beam. Every beam starts with the jump out of the origin's
/// free disk, which all of them share.
#[allow(clippy::too_many_arguments)]
#[cfg_attr(all(target_arch = "x86_64", not(test)), allow(dead_code))]
fn cast_fan_cells(
    field: &Field,
    ox: f32,
    oy: f32,
    c: f64,
    s: f64,
    dirs: &[(f64, f64)],
    max_t: f32,
    out: &mut [f32],
) {
    let n = dirs.len();
    let Some(t0) = first_jump(field, ox, oy) else {
        out.iter_mut().for_each(|r| *r = 0.0);
        return;
    };
    let mut beam = [NO_BEAM; LANES];
    let mut t = [0.0f32; LANES];
    let mut entry = [0.0f32; LANES];
    let mut dx = [0.0f32; LANES];
    let mut dy = [0.0f32; LANES];
    let mut rdx = [0.0f32; LANES];
    let mut rdy = [0.0f32; LANES];
    let mut bx = [0.0f32; LANES];
    let mut by = [0.0f32; LANES];
    let mut next = 0usize;
    let mut active = 0usize;
    macro_rules! start {
        ($l:expr) => {{
            let l = $l;
            if next < n {
                let (bc, bs) = dirs[next];
                // Components kept away from 0 so that boundary times stay finite.
                let ux = (c * bc - s * bs) as f32;
                let uy = (s * bc + c * bs) as f32;
                let ux = if ux.abs() < 1e-9 { 1e-9 } else { ux };
                let uy = if uy.abs() < 1e-9 { 1e-9 } else { uy };
                beam[l] = next;
                t[l] = t0;
                entry[l] = t0;
                dx[l] = ux;
                dy[l] = uy;
                rdx[l] = 1.0 / ux;
                rdy[l] = 1.0 / uy;
                bx[l] = if ux > 0.0 { 1.0 } else { 0.0 };
                by[l] = if uy > 0.0 { 1.0 } else { 0.0 };
                next += 1;
                true
            } else {
                beam[l] = NO_BEAM;
                false
            }
        }};
    }
    for l in 0..LANES {
        active += start!(l) as usize;
    }
    // The field's geometry in locals, so the loop does not reload it.
    let (data, width, height, stride) = (
        &field.data[..],
        field.width as u32,
        field.height as u32,
        field.stride as u32,
    );
    let read = |cx: u32, cy: u32| -> u8 {
        if cx < width && cy < height {
            let i = cy * stride + cx;
            data.get(i as usize).copied().unwrap_or(0)
        } else {
            0
        }
    };
    while active > 0 {
        for l in 0..LANES {
            if beam[l] == NO_BEAM {
                continue;
            }
            let px = ox + t[l] * dx[l];
            let py = oy + t[l] * dy[l];
            // Truncation without Rust's saturating cast (five instructions a
            // coordinate): the clamp makes the unchecked conversion sound for
            // any value, NaN included (`max` returns the non-NaN operand).
            // SAFETY: the clamped value is finite and within u32's range.
            let cx = px as u32;
            let cy = py as u32;
            let d = read(cx, cy);
            if d == 0 || t[l] >= max_t {
                out[beam[l]] = if d == 0 { entry[l] } else { max_t };
                if !start!(l) {
                    active -= 1;
                }
                continue;
            }
            let exit_x = (cx as f32 + bx[l] - px) * rdx[l];
            let exit_y = (cy as f32 + by[l] - py) * rdy[l];
            let exit = exit_x.min(exit_y);
            // A cell step past a corner crosses both boundaries: the cell
            // across the first one (y on a tie, as the traversal) is read too.
            let jump = JUMPS[d as usize];
            if jump < exit + NUDGE && (exit_x - exit_y).abs() <= NUDGE {
                let (sx, sy) = if exit_x < exit_y {
                    (
                        if dx[l] > 0.0 {
                            cx.wrapping_add(1)
                        } else {
                            cx.wrapping_sub(1)
                        },
                        cy,
                    )
                } else {
                    (
                        cx,
                        if dy[l] > 0.0 {
                            cy.wrapping_add(1)
                        } else {
                            cy.wrapping_sub(1)
                        },
                    )
                };
                if read(sx, sy) == 0 {
                    out[beam[l]] = t[l] + exit;
                    if !start!(l) {
                        active -= 1;
                    }
                    continue;
                }
            }
            entry[l] = t[l] + exit;
            t[l] += jump.max(exit + NUDGE);
        }
    }
}

/// [`cast_fan_cells`] with four rays a vector (SSE2, which every x86-64 CPU
/// has): the same steps and the same answers, about 40 scalar instructions an
/// iteration become about a dozen a ray. Two vectors (eight rays) are in
/// flight. Field reads stay scalar (SSE2 has no gather) and bounds-checked.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
fn cast_fan_sse2(
    field: &Field,
    ox: f32,
    oy: f32,
    c: f64,
    s: f64,
    dirs: &[(f64, f64)],
    max_t: f32,
    out: &mut [f32],
) {
    use std::arch::x86_64::*;
    const V: usize = 2; // vectors in flight
    const W: usize = 4 * V;
    let n = dirs.len();
    let Some(t0) = first_jump(field, ox, oy) else {
        out.iter_mut().for_each(|r| *r = 0.0);
        return;
    };
    let mut lanes = RayLanes::<W> {
        t: Lanes([0.0; W]),
        entry: Lanes([0.0; W]),
        dx: Lanes([0.0; W]),
        dy: Lanes([0.0; W]),
        rdx: Lanes([0.0; W]),
        rdy: Lanes([0.0; W]),
        bx: Lanes([0.0; W]),
        by: Lanes([0.0; W]),
        beam: [NO_BEAM; W],
    };
    let mut next = 0usize;
    let mut active = 0usize;
    let dir = |i: usize| {
        let (bc, bs) = dirs[i];
        ((c * bc - s * bs) as f32, (s * bc + c * bs) as f32)
    };
    for l in 0..W {
        if next < n {
            lanes.start(l, next, dir(next), t0);
            next += 1;
            active += 1;
        } else {
            lanes.park(l);
        }
    }
    let (data, stride) = (&field.data[..], field.stride as u32);
    // SAFETY: SSE2 is part of the x86-64 baseline; the loads and stores are
    // of 16-byte-aligned arrays of four f32 (Lanes is align(16)) or unaligned
    // 16-byte buffers on the stack.
    unsafe {
        let vox = _mm_set1_ps(ox);
        let voy = _mm_set1_ps(oy);
        let vmax = _mm_set1_ps(max_t);
        let vnudge = _mm_set1_ps(NUDGE);
        let sign = _mm_set1_epi32(i32::MIN);
        let vwidth = _mm_set1_epi32((field.width as u32 ^ 0x8000_0000) as i32);
        let vheight = _mm_set1_epi32((field.height as u32 ^ 0x8000_0000) as i32);
        while active > 0 {
            for v in 0..V {
                let o = 4 * v;
                let vt = _mm_load_ps(lanes.t.0.as_ptr().add(o));
                let px = _mm_add_ps(vox, _mm_mul_ps(vt, _mm_load_ps(lanes.dx.0.as_ptr().add(o))));
                let py = _mm_add_ps(voy, _mm_mul_ps(vt, _mm_load_ps(lanes.dy.0.as_ptr().add(o))));
                // Truncation (coordinates inside the grid are >= 0).
                let cx = _mm_cvttps_epi32(px);
                let cy = _mm_cvttps_epi32(py);
                // Off-grid coordinates (negative, or past the padded size)
                // read cell 0, a border wall (unsigned compares by flipping
                // the sign bit).
                let inside = _mm_and_si128(
                    _mm_cmplt_epi32(_mm_xor_si128(cx, sign), vwidth),
                    _mm_cmplt_epi32(_mm_xor_si128(cy, sign), vheight),
                );
                let (mut ix, mut iy) = ([0u32; 4], [0u32; 4]);
                _mm_storeu_si128(ix.as_mut_ptr() as *mut __m128i, _mm_and_si128(cx, inside));
                _mm_storeu_si128(iy.as_mut_ptr() as *mut __m128i, _mm_and_si128(cy, inside));
                let ia: [u32; 4] = std::array::from_fn(|k| iy[k] * stride + ix[k]);
                let q = ia.map(|i| data.get(i as usize).copied().unwrap_or(0));
                let hit = (q[0] == 0) as u32
                    | ((q[1] == 0) as u32) << 1
                    | ((q[2] == 0) as u32) << 2
                    | ((q[3] == 0) as u32) << 3;
                let jumps = _mm_setr_ps(
                    JUMPS[q[0] as usize],
                    JUMPS[q[1] as usize],
                    JUMPS[q[2] as usize],
                    JUMPS[q[3] as usize],
                );
                let exit_x = _mm_mul_ps(
                    _mm_sub_ps(
                        _mm_add_ps(_mm_cvtepi32_ps(cx), _mm_load_ps(lanes.bx.0.as_ptr().add(o))),
                        px,
                    ),
                    _mm_load_ps(lanes.rdx.0.as_ptr().add(o)),
                );
                let exit_y = _mm_mul_ps(
                    _mm_sub_ps(
                        _mm_add_ps(_mm_cvtepi32_ps(cy), _mm_load_ps(lanes.by.0.as_ptr().add(o))),
                        py,
                    ),
                    _mm_load_ps(lanes.rdy.0.as_ptr().add(o)),
                );
                let exit = _mm_min_ps(exit_x, exit_y);
                let step = _mm_max_ps(jumps, _mm_add_ps(exit, vnudge));
                let far = _mm_movemask_ps(_mm_cmpge_ps(vt, vmax)) as u32;
                // A cell step past a corner crosses both boundaries: the cell
                // across the first one (y on a tie) is read too.
                let gap = _mm_andnot_ps(_mm_set1_ps(-0.0), _mm_sub_ps(exit_x, exit_y));
                let corner = _mm_movemask_ps(_mm_and_ps(
                    _mm_cmplt_ps(jumps, _mm_add_ps(exit, vnudge)),
                    _mm_cmple_ps(gap, vnudge),
                )) as u32
                    & !(hit | far);
                let mut side_hit = 0u32;
                let mut side_entry = [0.0f32; 4];
                if corner != 0 {
                    let (mut xs, mut ys, mut ex, mut ey, mut vt4) =
                        ([0i32; 4], [0i32; 4], [0.0f32; 4], [0.0f32; 4], [0.0f32; 4]);
                    _mm_storeu_si128(xs.as_mut_ptr() as *mut __m128i, cx);
                    _mm_storeu_si128(ys.as_mut_ptr() as *mut __m128i, cy);
                    _mm_storeu_ps(ex.as_mut_ptr(), exit_x);
                    _mm_storeu_ps(ey.as_mut_ptr(), exit_y);
                    _mm_storeu_ps(vt4.as_mut_ptr(), vt);
                    for k in 0..4 {
                        if corner & (1 << k) == 0 {
                            continue;
                        }
                        let l = o + k;
                        let (sx, sy) = if ex[k] < ey[k] {
                            (xs[k] + if lanes.dx.0[l] > 0.0 { 1 } else { -1 }, ys[k])
                        } else {
                            (xs[k], ys[k] + if lanes.dy.0[l] > 0.0 { 1 } else { -1 })
                        };
                        if field.get(sx as i64, sy as i64) == 0 {
                            side_hit |= 1 << k;
                            side_entry[k] = vt4[k] + ex[k].min(ey[k]);
                        }
                    }
                }
                let done = hit | far | side_hit;
                // Keep the entry of the cell being left for lanes still going.
                let old_entry = _mm_load_ps(lanes.entry.0.as_ptr().add(o));
                _mm_store_ps(lanes.entry.0.as_mut_ptr().add(o), _mm_add_ps(vt, exit));
                _mm_store_ps(lanes.t.0.as_mut_ptr().add(o), _mm_add_ps(vt, step));
                if done != 0 {
                    let mut oe = [0.0f32; 4];
                    _mm_storeu_ps(oe.as_mut_ptr(), old_entry);
                    for (k, &entry_k) in oe.iter().enumerate() {
                        let l = o + k;
                        if done & (1 << k) == 0 || lanes.beam[l] == NO_BEAM {
                            continue;
                        }
                        out[lanes.beam[l]] = if hit & (1 << k) != 0 {
                            entry_k
                        } else if side_hit & (1 << k) != 0 {
                            side_entry[k]
                        } else {
                            max_t
                        };
                        if next < n {
                            lanes.start(l, next, dir(next), t0);
                            next += 1;
                        } else {
                            lanes.park(l);
                            active -= 1;
                        }
                    }
                }
            }
        }
    }
}

/// Batches in flight in [`cast_fan_avx2`].
#[cfg(target_arch = "x86_64")]
const BATCHES: usize = 3;

/// [`cast_fan_cells`]' steps with eight neighbouring rays a 256-bit vector
/// (AVX2 and FMA, where the CPU has them): the field is read with one gather
/// (4 bytes at each cell's byte offset, the low byte kept), the index is
/// `cy * stride + cx` in f32 from the floored coordinates (exact: the
/// field has fewer than 2^24 cells, or the SSE2 caster runs), and the jump
/// is `q / 4 - 1/4 - margin` computed, not looked up. The floored
/// coordinates also give the boundary times, with no conversion to and
/// from integers. A batch of eight beams stays together until
/// all eight are done: a lane that has stopped stays where it is (its `t`
/// and its answer, `entry`, kept), so no lane is refilled one by one (that
/// costs a mispredicted branch and a stalled store-to-load forward a beam);
/// neighbouring beams end after about as many steps. A lane stops at a wall
/// cell or once its last boundary (`entry`) is past the range (the answer
/// is then clamped to the range). Three batches are in flight, each an
/// independent dependency chain; a batch that is done is replaced by the
/// next eight beams. It writes metres (`entry * res`, clamped to the
/// range), eight at a time, as the batch ends.
///
/// The index needs no bounds test: a live lane is always in a free cell
/// (it stops at the first wall cell it reads), a jump stays inside its
/// cell's free disk, and a cell step lands in a neighbour of a free cell,
/// which the one-cell wall border keeps inside the padded grid. The index
/// is still clamped to the field (one instruction), so that a broken
/// invariant reads a wrong cell, never outside the field.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn cast_fan_avx2(
    field: &Field,
    ox: f32,
    oy: f32,
    c: f64,
    s: f64,
    dirs: &[(f64, f64)],
    max_t: f32,
    (res, max_r): (f32, f32),
    out: &mut [f32],
) {
    use std::arch::x86_64::*;
    let n = dirs.len();
    let Some(t0) = first_jump(field, ox, oy) else {
        out.iter_mut().for_each(|r| *r = 0.0);
        return;
    };
    let data = field.data.as_ptr() as *const i32;
    debug_assert!(field.data.len() >= field.height * field.stride + 3);
    debug_assert!(field.data.len() < 1 << 24);
    let vox = _mm256_set1_ps(ox);
    let voy = _mm256_set1_ps(oy);
    let vmax = _mm256_set1_ps(max_t);
    let vnudge = _mm256_set1_ps(NUDGE);
    let vquarter = _mm256_set1_ps(0.25);
    let vjump0 = _mm256_set1_ps(-(0.25 + JUMP_MARGIN));
    let one = _mm256_set1_ps(1.0);
    let tiny = _mm256_set1_ps(1e-9);
    let abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(i32::MAX));
    let low_byte = _mm256_set1_epi32(0xff);
    let vstride = _mm256_set1_ps(field.stride as f32);
    let lane_ids = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let vlast = _mm256_set1_epi32((field.data.len() - 4) as i32);
    // The cell's index, clamped to the field (see above).
    let index = |fx: __m256, fy: __m256| {
        _mm256_min_epu32(_mm256_cvttps_epi32(_mm256_fmadd_ps(fy, vstride, fx)), vlast)
    };
    let (vc, vs) = (_mm256_set1_pd(c), _mm256_set1_pd(s));
    let (vres, vmax_r) = (_mm256_set1_ps(res), _mm256_set1_ps(max_r));

    #[derive(Clone, Copy)]
    struct Batch {
        base: usize,
        t: __m256,
        entry: __m256,
        done: __m256,
        dx: __m256,
        dy: __m256,
        rdx: __m256,
        rdy: __m256,
        bx: __m256,
        by: __m256,
    }
    // The map-frame directions of beams base..base + 8, rotated in f64 as
    // the scalar caster does; lanes past the fan start done.
    let load = |base: usize| -> Batch {
        let mut cs = [(1.0f64, 0.0f64); 8];
        let m = (n - base).min(8);
        // A whole batch is read in place (a copy of a run of unknown
        // length is a call to memmove); the fan's last, short one padded.
        let p = if m == 8 {
            dirs.as_ptr().add(base) as *const f64
        } else {
            cs[..m].copy_from_slice(&dirs[base..base + m]);
            cs.as_ptr() as *const f64
        };
        let half = |k: usize| {
            let a = _mm256_loadu_pd(p.add(8 * k));
            let b = _mm256_loadu_pd(p.add(8 * k + 4));
            // [c0 s0 c1 s1], [c2 s2 c3 s3] -> [c0 c1 c2 c3], [s0 s1 s2 s3].
            let bc = _mm256_permute4x64_pd(_mm256_unpacklo_pd(a, b), 0b11_01_10_00);
            let bs = _mm256_permute4x64_pd(_mm256_unpackhi_pd(a, b), 0b11_01_10_00);
            let ux = _mm256_sub_pd(_mm256_mul_pd(vc, bc), _mm256_mul_pd(vs, bs));
            let uy = _mm256_add_pd(_mm256_mul_pd(vs, bc), _mm256_mul_pd(vc, bs));
            (_mm256_cvtpd_ps(ux), _mm256_cvtpd_ps(uy))
        };
        let (ux0, uy0) = half(0);
        let (ux1, uy1) = half(1);
        let keep_off_zero = |u: __m256| {
            let small = _mm256_cmp_ps(_mm256_and_ps(u, abs_mask), tiny, _CMP_LT_OQ);
            _mm256_blendv_ps(u, tiny, small)
        };
        let dx = keep_off_zero(_mm256_set_m128(ux1, ux0));
        let dy = keep_off_zero(_mm256_set_m128(uy1, uy0));
        let vt0 = _mm256_set1_ps(t0);
        Batch {
            base,
            t: vt0,
            entry: vt0,
            done: _mm256_castsi256_ps(_mm256_cmpgt_epi32(
                lane_ids,
                _mm256_set1_epi32(m as i32 - 1),
            )),
            dx,
            dy,
            rdx: _mm256_div_ps(one, dx),
            rdy: _mm256_div_ps(one, dy),
            bx: _mm256_and_ps(_mm256_cmp_ps(dx, _mm256_setzero_ps(), _CMP_GT_OQ), one),
            by: _mm256_and_ps(_mm256_cmp_ps(dy, _mm256_setzero_ps(), _CMP_GT_OQ), one),
        }
    };
    let mut batches = [None::<Batch>; BATCHES];
    let mut next = 0usize;
    for b in batches.iter_mut() {
        if next < n {
            *b = Some(load(next));
            next += 8;
        }
    }
    let mut active = batches.iter().filter(|b| b.is_some()).count();
    while active > 0 {
        for slot in batches.iter_mut() {
            let Some(b) = slot.as_mut() else { continue };
            let px = _mm256_fmadd_ps(b.t, b.dx, vox);
            let py = _mm256_fmadd_ps(b.t, b.dy, voy);
            let fx = _mm256_floor_ps(px);
            let fy = _mm256_floor_ps(py);
            let q = _mm256_and_si256(_mm256_i32gather_epi32::<1>(data, index(fx, fy)), low_byte);
            // A lane is done once its cell is a wall (its answer is the
            // entry time of that cell) or its last boundary lies past the
            // range; a done lane stays where it is, its entry kept.
            let hit = _mm256_castsi256_ps(_mm256_cmpeq_epi32(q, _mm256_setzero_si256()));
            b.done = _mm256_or_ps(
                b.done,
                _mm256_or_ps(hit, _mm256_cmp_ps(b.entry, vmax, _CMP_GE_OQ)),
            );
            let exit_x = _mm256_mul_ps(_mm256_sub_ps(_mm256_add_ps(fx, b.bx), px), b.rdx);
            let exit_y = _mm256_mul_ps(_mm256_sub_ps(_mm256_add_ps(fy, b.by), py), b.rdy);
            let exit = _mm256_min_ps(exit_x, exit_y);
            let jump = _mm256_fmadd_ps(_mm256_cvtepi32_ps(q), vquarter, vjump0);
            let cell_step = _mm256_add_ps(exit, vnudge);
            let step = _mm256_max_ps(jump, cell_step);
            // A cell step past a corner crosses both boundaries: the cell
            // across the first one (y on a tie, as the traversal) is read
            // too; rare, so behind a branch.
            let near_corner = _mm256_cmp_ps(
                _mm256_and_ps(_mm256_sub_ps(exit_x, exit_y), abs_mask),
                vnudge,
                _CMP_LE_OQ,
            );
            if _mm256_movemask_ps(near_corner) != 0 {
                let corner = _mm256_andnot_ps(
                    b.done,
                    _mm256_and_ps(_mm256_cmp_ps(jump, cell_step, _CMP_LT_OQ), near_corner),
                );
                let x_first = _mm256_cmp_ps(exit_x, exit_y, _CMP_LT_OQ);
                // +1 or -1 a cell along each axis, the way the ray goes.
                let sign_x = _mm256_sub_ps(_mm256_add_ps(b.bx, b.bx), one);
                let sign_y = _mm256_sub_ps(_mm256_add_ps(b.by, b.by), one);
                let sx = _mm256_add_ps(fx, _mm256_and_ps(x_first, sign_x));
                let sy = _mm256_add_ps(fy, _mm256_andnot_ps(x_first, sign_y));
                let sq =
                    _mm256_and_si256(_mm256_i32gather_epi32::<1>(data, index(sx, sy)), low_byte);
                let wall = _mm256_and_ps(
                    corner,
                    _mm256_castsi256_ps(_mm256_cmpeq_epi32(sq, _mm256_setzero_si256())),
                );
                b.entry = _mm256_blendv_ps(b.entry, _mm256_add_ps(b.t, exit), wall);
                b.done = _mm256_or_ps(b.done, wall);
            }
            b.entry = _mm256_blendv_ps(_mm256_add_ps(b.t, exit), b.entry, b.done);
            b.t = _mm256_blendv_ps(_mm256_add_ps(b.t, step), b.t, b.done);
            if _mm256_movemask_ps(b.done) == 0xff {
                // Metres, clamped to the range: `(entry * res).min(max_r)`
                // as the other casters' callers compute it, the same bits.
                let r = _mm256_min_ps(_mm256_mul_ps(b.entry, vres), vmax_r);
                let m = (n - b.base).min(8);
                if m == 8 {
                    _mm256_storeu_ps(out.as_mut_ptr().add(b.base), r);
                } else {
                    let mut tail = [0.0f32; 8];
                    _mm256_storeu_ps(tail.as_mut_ptr(), r);
                    out[b.base..b.base + m].copy_from_slice(&tail[..m]);
                }
                if next < n {
                    *b = load(next);
                    next += 8;
                } else {
                    *slot = None;
                    active -= 1;
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[repr(C, align(16))]
struct Lanes<const W: usize>([f32; W]);

/// The rays in flight of [`cast_fan_sse2`], one array per quantity.
#[cfg(target_arch = "x86_64")]
struct RayLanes<const W: usize> {
    t: Lanes<W>,
    entry: Lanes<W>,
    dx: Lanes<W>,
    dy: Lanes<W>,
    rdx: Lanes<W>,
    rdy: Lanes<W>,
    bx: Lanes<W>,
    by: Lanes<W>,
    beam: [usize; W],
}

#[cfg(target_arch = "x86_64")]
impl<const W: usize> RayLanes<W> {
    /// Puts ray `beam` (map-frame unit direction) into lane `l`, starting at `t0`.
    fn start(&mut self, l: usize, beam: usize, (ux, uy): (f32, f32), t0: f32) {
        // Components kept away from 0 so that boundary times stay finite.
        let ux = if ux.abs() < 1e-9 { 1e-9 } else { ux };
        let uy = if uy.abs() < 1e-9 { 1e-9 } else { uy };
        self.beam[l] = beam;
        self.t.0[l] = t0;
        self.entry.0[l] = t0;
        self.dx.0[l] = ux;
        self.dy.0[l] = uy;
        self.rdx.0[l] = 1.0 / ux;
        self.rdy.0[l] = 1.0 / uy;
        self.bx.0[l] = if ux > 0.0 { 1.0 } else { 0.0 };
        self.by.0[l] = if uy > 0.0 { 1.0 } else { 0.0 };
    }

    /// An idle lane: it steps on the spot at the origin, its results ignored.
    fn park(&mut self, l: usize) {
        self.start(l, 0, (0.0, 0.0), 0.0);
        self.beam[l] = NO_BEAM;
    }
}

const NO_BEAM: usize = usize::MAX;

/// The jump every beam starts with, out of the origin's free disk (cells);
/// None when the origin is in a wall or off the grid (every range 0).
fn first_jump(field: &Field, ox: f32, oy: f32) -> Option<f32> {
    let q = if ox >= 0.0 && oy >= 0.0 {
        field.get(ox as i64, oy as i64)
    } else {
        0
    };
    (q != 0).then(|| (q.saturating_sub(1) as f32 * 0.25 - JUMP_MARGIN).max(0.0))
}

/// Builds the padded clearance field with the exact
/// Felzenszwalb-Huttenlocher squared Euclidean distance transform: 0 for a
/// wall cell, else 1 + the distance (in quarter cells, floored, capped at
/// 254) from any point of the cell to any point of a wall cell.
fn build_field(info: &MapInfo, walls: &[bool]) -> Field {
    let pw = (info.width + 2).div_ceil(PAD) * PAD;
    let ph = (info.height + 2).div_ceil(PAD) * PAD;
    const INF: f32 = 1e12;
    // Padded wall grid: the map shifted by one cell, everything else wall.
    let mut wall = vec![true; pw * ph];
    for y in 0..info.height {
        for x in 0..info.width {
            wall[(y + 1) * pw + x + 1] = walls[y * info.width + x];
        }
    }
    // The distance between two cells as squares is the centre distance to
    // the nearest cell of the wall set dilated by one cell (3 x 3).
    let mut f = vec![INF; pw * ph];
    for y in 0..ph {
        for x in 0..pw {
            if wall[y * pw + x] {
                for yy in y.saturating_sub(1)..(y + 2).min(ph) {
                    for xx in x.saturating_sub(1)..(x + 2).min(pw) {
                        f[yy * pw + xx] = 0.0;
                    }
                }
            }
        }
    }
    distance_transform(&mut f, pw, ph);
    let stride = if pw.is_multiple_of(16) { pw + PAD } else { pw };
    let mut field = Field {
        width: pw,
        height: ph,
        stride,
        data: vec![0; ph * stride + 3],
    };
    for y in 0..ph {
        for x in 0..pw {
            let d = if wall[y * pw + x] {
                0
            } else {
                1 + (4.0 * f[y * pw + x].sqrt()).floor().min(254.0) as u8
            };
            let i = field.index(x, y);
            field.data[i] = d;
        }
    }
    field
}

/// Squared Euclidean distance (in cells²) from each cell centre to the
/// nearest wall cell centre, for a row-major grid (exact,
/// Felzenszwalb-Huttenlocher). A grid with no wall gives 1e12 everywhere.
pub(crate) fn squared_distance_to_walls(width: usize, height: usize, walls: &[bool]) -> Vec<f32> {
    let mut f: Vec<f32> = walls.iter().map(|&w| if w { 0.0 } else { 1e12 }).collect();
    distance_transform(&mut f, width, height);
    f
}

/// The 2-D squared distance transform of a row-major grid in place
/// (0 at the sites, a large value elsewhere): columns, then rows.
fn distance_transform(f: &mut [f32], width: usize, height: usize) {
    let mut buf = DtBuffers::new(width.max(height));
    for x in 0..width {
        for y in 0..height {
            buf.input[y] = f[y * width + x];
        }
        buf.transform(height);
        for y in 0..height {
            f[y * width + x] = buf.output[y];
        }
    }
    for y in 0..height {
        buf.input[..width].copy_from_slice(&f[y * width..(y + 1) * width]);
        buf.transform(width);
        f[y * width..(y + 1) * width].copy_from_slice(&buf.output[..width]);
    }
}

struct DtBuffers {
    input: Vec<f32>,
    output: Vec<f32>,
    v: Vec<usize>,
    z: Vec<f64>,
}

impl DtBuffers {
    fn new(n: usize) -> Self {
        Self {
            input: vec![0.0; n],
            output: vec![0.0; n],
            v: vec![0; n],
            z: vec![0.0; n + 1],
        }
    }

    /// 1-D squared distance transform of `input[..n]` into `output[..n]`.
    fn transform(&mut self, n: usize) {
        let (f, d, v, z) = (&self.input, &mut self.output, &mut self.v, &mut self.z);
        // The parabola intersections are computed in f64: the formula
        // subtracts large squared distances.
        let mut k = 0usize;
        v[0] = 0;
        z[0] = f64::NEG_INFINITY;
        z[1] = f64::INFINITY;
        for q in 1..n {
            loop {
                let p = v[k];
                let s = ((f[q] as f64 + (q * q) as f64) - (f[p] as f64 + (p * p) as f64))
                    / (2.0 * (q as f64 - p as f64));
                // z[0] is -inf, so k never goes below 0.
                if s <= z[k] {
                    k -= 1;
                } else {
                    k += 1;
                    v[k] = q;
                    z[k] = s;
                    z[k + 1] = f64::INFINITY;
                    break;
                }
            }
        }
        k = 0;
        for (q, out) in d.iter_mut().enumerate().take(n) {
            while z[k + 1] < q as f64 {
                k += 1;
            }
            let p = v[k];
            let dq = q as f64 - p as f64;
            *out = (dq * dq + f[p] as f64) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn boxed(w: usize, h: usize) -> OccupancyMap {
        let mut walls = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                walls[y * w + x] = x == 0 || y == 0 || x == w - 1 || y == h - 1;
            }
        }
        OccupancyMap::from_walls(
            MapInfo {
                width: w,
                height: h,
                resolution: 0.1,
                origin: [0.0, 0.0, 0.0],
            },
            walls,
        )
    }

    /// The default LiDAR's 1080 beam directions, (cos, sin).
    fn fan() -> Vec<(f64, f64)> {
        (0..1080)
            .map(|i| {
                let a = -2.35 + i as f64 * 4.7 / 1079.0;
                (a.cos(), a.sin())
            })
            .collect()
    }

    #[test]
    fn distance_field_is_exact_in_a_box() {
        let m = boxed(40, 30);
        // Cell (10, 10): the nearest wall cells (x = 0 or y = 0) are 9 cells
        // away as squares: 1 + 4 * 9.
        assert_eq!(m.field.get(11, 11), 37);
        // Cell (2, 1) touches the wall row y = 0 diagonally: clearance 0.
        assert_eq!(m.field.get(3, 2), 1);
        // Cell (5, 6): 4 cells from x = 0 and 5 from y = 0.
        assert_eq!(m.field.get(6, 7), 17);
        assert_eq!(m.field.get(1, 1), 0);
        assert_eq!(m.field.get(0, 0), 0);
    }

    #[test]
    fn fan_cast_equals_plain_traversal() {
        // A box with pillars of one to three cells inside: rays graze their
        // corners and pass between walls a cell apart.
        let (w, h) = (200, 120);
        let mut walls = boxed(w, h).walls;
        for k in 0..60usize {
            let (px, py, size) = (7 + (k * 37) % 185, 5 + (k * 53) % 108, 1 + k % 3);
            for y in py..py + size {
                for x in px..px + size {
                    walls[y * w + x] = true;
                }
            }
        }
        let m = OccupancyMap::from_walls(boxed(w, h).info, walls);
        let dirs = fan();
        let mut out = Vec::new();
        let mut worst: f64 = 0.0;
        for k in 0..40 {
            // Some poses on the cells' diagonals (rays through corners).
            let (x, y, yaw) = (
                1.0 + k as f64 * 0.43,
                1.0 + k as f64 * 0.23,
                k as f64 * 0.37,
            );
            m.cast_fan(x, y, yaw, &dirs, 30.0, &mut out);
            // The portable scalar version too.
            let (px, py) = m.world_to_padded(x, y);
            let mut scalar = vec![0.0f32; dirs.len()];
            let (s, c) = yaw.sin_cos();
            cast_fan_cells(
                &m.field,
                px as f32,
                py as f32,
                c,
                s,
                &dirs,
                (30.0 / m.info.resolution) as f32,
                &mut scalar,
            );
            // And the SSE2 one, where `cast_fan` takes the AVX2 one.
            #[cfg(target_arch = "x86_64")]
            let sse2 = {
                let mut v = vec![0.0f32; dirs.len()];
                cast_fan_sse2(
                    &m.field,
                    px as f32,
                    py as f32,
                    c,
                    s,
                    &dirs,
                    (30.0 / m.info.resolution) as f32,
                    &mut v,
                );
                v
            };
            #[cfg(not(target_arch = "x86_64"))]
            let sse2 = scalar.clone();
            for (i, &(bc, bs)) in dirs.iter().enumerate() {
                let slow = m.cast_reference(x, y, c * bc - s * bs, s * bc + c * bs, 30.0);
                worst = worst.max((out[i] as f64 - slow).abs());
                for cells in [scalar[i], sse2[i]] {
                    worst = worst.max(((cells as f64 * m.info.resolution).min(30.0) - slow).abs());
                }
            }
        }
        assert!(worst < 1e-3, "worst difference {worst}");
    }

    #[test]
    fn fan_cast_equals_plain_traversal_on_scattered_walls_and_short_ranges() {
        // Single wall pixels scattered at random (rays pass between them
        // and graze their corners), a box around, poses anywhere free
        // (next to the border too), and short ranges: the vector caster's
        // stop at the range and its lanes that stay where they stopped.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (w, h) = (173, 141);
        let mut walls = boxed(w, h).walls;
        for _ in 0..700 {
            let (x, y) = (rng.random_range(1..w - 1), rng.random_range(1..h - 1));
            walls[y * w + x] = true;
        }
        let m = OccupancyMap::from_walls(boxed(w, h).info, walls);
        let dirs = fan();
        let (mut out, mut worst, mut poses) = (Vec::new(), 0.0f64, 0);
        while poses < 60 {
            let (x, y) = (rng.random_range(0.1..17.2), rng.random_range(0.1..14.0));
            if m.clearance(x, y) <= 0.0 {
                continue;
            }
            poses += 1;
            let yaw = rng.random_range(-3.2..3.2);
            let max_range = [0.7, 3.0, 30.0][poses % 3];
            m.cast_fan(x, y, yaw, &dirs, max_range, &mut out);
            let (s, c) = yaw.sin_cos();
            for (i, &(bc, bs)) in dirs.iter().enumerate() {
                let slow = m.cast_reference(x, y, c * bc - s * bs, s * bc + c * bs, max_range);
                assert!(
                    out[i] as f64 <= max_range,
                    "beam {i}: {} past {max_range}",
                    out[i]
                );
                worst = worst.max((out[i] as f64 - slow).abs());
            }
        }
        assert!(worst < 1e-3, "worst difference {worst}");
    }
}
