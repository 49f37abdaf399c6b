//! What the arena process counts of each car's link to its agent: whether
//! its agent is there, the command in force, missed deadlines, and each
//! taken command's age (the simulator keeps the rest). The tick loop
//! ([`crate::arena`]) fills it; `results.json` ([`crate::results`]) reads it.

use arena::Command;
use std::time::{Duration, Instant};

/// Per-car bookkeeping of the arena process (the simulator keeps the rest).
#[derive(Debug, Default, Clone)]
pub struct CarLink {
    /// The agent's liveliness token is there.
    pub alive: bool,
    /// The command in force (the last valid one).
    pub command: Command,
    pub missed: u64,
    pub missed_in_row: u32,
    /// Ticks the car was sent a scan (it was racing).
    pub scans: u64,
    /// Commands the arena took (at most one a tick).
    pub commands: u64,
    /// Each taken command's age (ns of sim time from the scan it answers),
    /// counted by value.
    pub ages_ns: wire::stats::Counts,
    /// The age of the last command taken: what a later one in the same
    /// real-time tick takes back out of `ages_ns` when it supersedes it.
    pub last_age_ns: u64,
    last_warning: Option<Instant>,
}

impl CarLink {
    /// Logs a dropped command, at most once a second a car.
    pub(crate) fn warn(&mut self, car: &str, what: &str) {
        if self
            .last_warning
            .is_none_or(|t| t.elapsed() > Duration::from_secs(1))
        {
            tracing::warn!(
                "car {car}: dropped a drive command: {what} (further warnings for 1 s suppressed)"
            );
            self.last_warning = Some(Instant::now());
        }
    }
}
