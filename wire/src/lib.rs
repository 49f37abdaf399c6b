//! Paddock's protocol, once (see `docs/protocol.md`): plain ROS 2 messages
//! in CDR on Zenoh key expressions, driving samples in batches, the Zenoh
//! sessions every process opens, the typed JSON every process writes and
//! reads, and the MCAP files it logs to.
//!
//! - [`cdr`]: XCDR1 little-endian, as ROS 2 writes it;
//! - [`msgs`]: LaserScan, Odometry, AckermannDriveStamped, OccupancyGrid, [`Drive`];
//! - [`scene`]: TFMessage and MarkerArray, where the cars are (for Foxglove and RViz);
//! - [`definitions`]: the `ros2msg` text of each of those types, as MCAP schemas carry it;
//! - [`samples`]: `paddock_msgs/msg/SampleBatch`, what recorders send trainers;
//! - [`keys`]: key expressions and MCAP topic names;
//! - [`session`]: Zenoh configuration and sessions;
//! - [`json`]: status, events, results, agent stats, acks, checkpoints, trainer status;
//! - [`log`]: MCAP writing and reading;
//! - [`spin`]: how a lockstep wait waits (spinning before it sleeps, as its waits choose);
//! - [`stats`]: percentiles, means, counts of integer values.

pub mod cdr;
pub mod definitions;
pub mod json;
pub mod keys;
pub mod log;
pub mod msgs;
pub mod samples;
pub mod scene;
pub mod session;
pub mod spin;
pub mod stats;

pub use msgs::{AckermannDriveStamped, Drive, Header, LaserScan, OccupancyGrid, Odometry, Time};
pub use samples::SampleBatch;

/// Zenoh encodings (MIME types) set on each sample.
pub mod encoding {
    /// CDR payloads: `application/cdr;<ros2 type>`.
    pub const CDR: &str = "application/cdr";
    pub const JSON: &str = "application/json";
}
