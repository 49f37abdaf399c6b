//! Paddock's arena: the ground truth of a race. It knows nothing of the
//! network.
//!
//! - [`map`]: occupancy grids (ROS map_server yaml + image) and the exact ray caster;
//! - [`centerline`]: the centerline, arc length and projection;
//! - [`extract`]: the centerline of a map that has none (its corridor's medial axis);
//! - [`track`]: a map plus its centerline, loading by either file, the start grid;
//! - [`builtin`]: the tracks Paddock ships, and naming a track by name or file;
//! - [`vehicle`]: the F1TENTH single-track dynamics as f1tenth_gym steps them;
//! - [`lidar`]: the 2-D LiDAR scan (walls and other cars);
//! - [`noise`]: the LiDAR's Gaussian range noise (inverse transform, one u32 a beam);
//! - [`scan_rng`]: the noise's generator (xoshiro256++, eight streams at once);
//! - [`gym_scan`]: f1tenth_gym's own ray marching, which its collision test reads;
//! - [`collision`]: footprints against walls and cars;
//! - [`ttc`]: f1tenth_gym's collision test (time to collision on the scan);
//! - [`race`]: a whole race in-process (laps, collisions, results);
//! - [`limits`]: how large a map or centerline may be;
//! - [`generate`]: procedural tracks;
//! - [`pursuit`]: a scripted centerline follower for demos and benchmarks.

pub mod builtin;
pub mod centerline;
pub mod collision;
pub mod error;
pub mod extract;
pub mod generate;
pub mod gym_scan;
pub mod lidar;
pub mod limits;
pub mod map;
pub mod noise;
pub mod pursuit;
pub mod race;
pub mod scan_rng;
pub mod track;
pub mod ttc;
pub mod vehicle;

pub use builtin::{resolve_track, resolve_track_at};
pub use error::LoadError;
pub use lidar::{Lidar, LidarConfig, LidarModel};
pub use map::OccupancyMap;
pub use race::{CarResult, CarSpec, CollisionPolicy, Command, Event, Odometry, Race, RaceSettings};
pub use scan_rng::ScanRng;
pub use track::Track;
pub use vehicle::{Integrator, State, Vehicle, VehicleParams};
