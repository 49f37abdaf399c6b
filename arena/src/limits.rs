//! How large a track may be. A map or centerline past a limit is refused
//! with the limit named, before anything is allocated for it; the defaults
//! hold every real F1TENTH track with a wide margin (the largest shared
//! map is 2000 x 2000 pixels, the largest built-in 2398 x 2568; real tracks
//! span about 150 m and hold a few thousand centerline points).
//!
//! | limit | default | environment |
//! |---|---|---|
//! | map pixels (image, or a map rasterised from a centerline) | 50,000,000 | `PADDOCK_MAX_MAP_PIXELS` |
//! | track extent: any coordinate's distance from 0, in metres | 2,000 | `PADDOCK_MAX_TRACK_EXTENT_M` |
//! | centerline points | 200,000 | `PADDOCK_MAX_CENTERLINE_POINTS` |

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub map_pixels: u64,
    pub extent_m: f64,
    pub centerline_points: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            map_pixels: 50_000_000,
            extent_m: 2_000.0,
            centerline_points: 200_000,
        }
    }
}

impl Limits {
    /// The defaults, each overridden by its environment variable when set
    /// to a positive number.
    pub fn get() -> Self {
        let d = Self::default();
        fn env<T: std::str::FromStr + PartialOrd + Default>(key: &str, default: T) -> T {
            std::env::var(key)
                .ok()
                .and_then(|v| v.trim().parse::<T>().ok())
                .filter(|v| *v > T::default())
                .unwrap_or(default)
        }
        Self {
            map_pixels: env("PADDOCK_MAX_MAP_PIXELS", d.map_pixels),
            extent_m: env("PADDOCK_MAX_TRACK_EXTENT_M", d.extent_m),
            centerline_points: env("PADDOCK_MAX_CENTERLINE_POINTS", d.centerline_points),
        }
    }

    /// Why a `w` x `h` map is refused, if it is.
    pub fn check_pixels(&self, w: u64, h: u64) -> Result<(), String> {
        let n = w.saturating_mul(h);
        if n > self.map_pixels {
            Err(format!(
                "the map is {w} x {h} = {n} pixels, more than the limit of {} (PADDOCK_MAX_MAP_PIXELS)",
                self.map_pixels
            ))
        } else {
            Ok(())
        }
    }

    /// Why a coordinate is refused, if it is.
    pub fn check_coordinate(&self, what: &str, v: f64) -> Result<(), String> {
        if v.is_finite() && v.abs() <= self.extent_m {
            Ok(())
        } else {
            Err(format!(
                "{what} = {v} is farther than {} m from 0, the limit (PADDOCK_MAX_TRACK_EXTENT_M)",
                self.extent_m
            ))
        }
    }
}
