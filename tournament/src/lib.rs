//! Tournaments: several entrants, several tracks, time trials and
//! head-to-head races as real processes, their metrics, ratings and report.
//!
//! - [`config`]: tournament configs (TOML) and their checks;
//! - [`schedule`]: the races of a tournament;
//! - [`runner`]: each race as a `paddock race` process, in parallel; its rows;
//! - [`metrics`]: an entrant's figures over a set of rows;
//! - [`elo`]: ratings from the head-to-head races;
//! - [`summary`]: the typed `results.json`, standings;
//! - [`report`]: `results.md` and `index.html` from a summary;
//! - [`reproduce`]: the paper end to end.
//!
//! Who may join and where races run (teams, access control, the league
//! server, workers) is the `league` crate's, which builds on this one.

pub mod config;
pub mod elo;
pub mod metrics;
pub mod report;
pub mod reproduce;
pub mod runner;
pub mod schedule;
pub mod summary;

pub use config::TournamentConfig;
pub use summary::Summary;

use anyhow::{Context, Result};
use summary::Provenance;

/// Runs a tournament and writes its report to `o.out`; `config_text` goes
/// into the provenance.
pub fn run_tournament(
    c: &TournamentConfig,
    config_text: &str,
    o: &runner::RunOptions,
) -> Result<Summary> {
    std::fs::create_dir_all(&o.out)
        .with_context(|| format!("{}: cannot create", o.out.display()))?;
    let started = std::time::Instant::now();
    let (races, rows) = runner::run_races(c, o);
    let mut summary = summary::summarise(c, &races, &rows);
    summary.provenance =
        Provenance::here(config_text, c.seed, started.elapsed().as_secs_f64(), o.jobs);
    report::write(&summary, &o.out)?;
    Ok(summary)
}
