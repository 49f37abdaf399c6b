//! Paddock's protocol (see `docs/protocol.md`): plain ROS 2 messages in CDR on
//! Zenoh key expressions, and JSON race status and events.

pub mod cdr;
pub mod keys;
pub mod msgs;
pub mod samples;

pub use msgs::{AckermannDriveStamped, Header, LaserScan, OccupancyGrid, Odometry, Time};
pub use samples::SampleBatch;

/// Zenoh encodings (MIME types) set on each sample.
pub mod encoding {
    /// CDR payloads: `application/cdr;<ros2 type>`.
    pub const CDR: &str = "application/cdr";
    pub const JSON: &str = "application/json";
}
