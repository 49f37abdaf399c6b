//! Paddock's viewer: `paddock view`. A Zenoh subscriber (it never
//! publishes) with one self-contained web page in front of it, or the
//! player of a `race.mcap`.
//!
//! - [`frame`]: what the page shows, one JSON frame (cars, leaderboard,
//!   events, the selected car's LiDAR and drive command);
//! - [`live`]: the races seen on Zenoh, each car's latest pose, command
//!   and scan, and which race to follow;
//! - [`replay`]: a race log read into the page's timeline;
//! - [`foxglove`]: the Foxglove WebSocket protocol, with a race log's
//!   topics and ROS 2 types;
//! - [`server`]: the HTTP server: the page, its map, and the frames as
//!   server-sent events;
//! - `page.html`: the page (canvas, no library, nothing from the internet).

pub mod foxglove;
pub mod frame;
pub mod live;
pub mod replay;
pub mod server;

pub use server::{serve, Ready, ViewOptions};
