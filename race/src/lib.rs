//! The race: the arena process as a library, and what runs races.
//!
//! - [`config`]: race configs (TOML) and their checks;
//! - [`sim`]: what every tick does (observations, commands, physics, events, log);
//! - [`arena`]: the arena process over Zenoh, its tick loop in named steps;
//! - [`local`]: `paddock race`, the arena with its agent processes;
//! - [`messages`]: the simulator's state as the protocol's messages;
//! - [`results`]: `results.json`, status samples, the results table;
//! - [`duel`]: overtakes and car contacts;
//! - [`inbox`]: the arena's drive commands as they arrive, per car;
//! - [`link`]: what the arena counts of each car's link to its agent;
//! - [`log`]: `race.mcap`, written and read;
//! - [`progress`]: the live display;
//! - [`collect`]: FTG driving data in-process (`paddock collect`);
//! - [`demo`]: scripted cars in-process (`paddock sim race`);
//! - [`bench`](mod@bench): `paddock bench`.

pub mod arena;
pub mod bench;
pub mod collect;
pub mod config;
pub mod demo;
pub mod duel;
pub mod inbox;
pub mod link;
pub mod local;
pub mod log;
pub mod messages;
pub mod progress;
pub mod results;
pub mod sim;

pub use config::{CarConfig, Driver, Mode, RaceConfig};
