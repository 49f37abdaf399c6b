//! `paddock tournament`, `paddock reproduce`.

use crate::common::{cores, exe, run_dir};
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use tournament::reproduce::ReproduceOptions;
use tournament::runner::RunOptions;
use tournament::TournamentConfig;

#[derive(Args, Clone)]
pub struct TournamentArgs {
    pub config: PathBuf,
    /// Report folder (default runs/<timestamp>-tournament).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Races run at once (default: the cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    #[arg(long)]
    pub quiet: bool,
    /// Spread the races over `paddock worker` hosts (the config's
    /// `[workers]`, or its defaults: listen on tcp/127.0.0.1:7448, wait for
    /// one worker, --jobs local slots beside them). docs/workers.md.
    #[arg(long)]
    pub workers: bool,
    /// Each race's built-in agents run as threads of its race process
    /// (`paddock race --agents-in-process`): the same races, faster.
    #[arg(long)]
    pub agents_in_process: bool,
    /// Each of the --jobs races at once on a CPU of its own, with its
    /// agents (with --workers: each local slot's races); docs/protocol.md,
    /// "One race on one CPU".
    #[arg(long)]
    pub pin: bool,
}

pub fn tournament(a: TournamentArgs) -> Result<()> {
    let c = TournamentConfig::load(&a.config)?;
    let out = a.out.clone().unwrap_or_else(|| run_dir("-tournament"));
    let run = RunOptions {
        exe: exe()?,
        out: out.clone(),
        jobs: a.jobs.unwrap_or_else(cores),
        quiet: a.quiet,
        before_race: None,
        zenoh_config: None,
        abort: None,
        key_suffix: None,
        agents_in_process: a.agents_in_process,
        pin: a.pin,
        router: None,
    };
    let text = std::fs::read_to_string(&a.config)?;
    let summary = if a.workers || c.workers.is_some() {
        on_workers(&c, &text, run)?
    } else {
        tournament::run_tournament(&c, &text, &run)?
    };
    tournament::report::print_standings(&summary);
    println!("report: {}", out.join("index.html").display());
    failed_races(&summary)
}

/// The tournament spread over workers (`league::coordinator`).
fn on_workers(c: &TournamentConfig, text: &str, run: RunOptions) -> Result<tournament::Summary> {
    // (league::coordinator::run checks the config first.)
    // The coordinator's session only: its local races meet on loopback.
    let config_file = wire::session::config_file();
    std::env::remove_var(wire::session::CONFIG_ENV);
    let o = league::coordinator::CoordinatorOptions {
        run,
        workers: c.workers.clone().unwrap_or_default(),
        config_file,
        stop: crate::common::stop_flag()?,
    };
    league::coordinator::run(c, text, &o)
}

/// An error naming the races that failed for a reason other than a car's
/// driving (the report is written first).
fn failed_races(s: &tournament::Summary) -> Result<()> {
    if s.failed.is_empty() {
        return Ok(());
    }
    let lines: Vec<String> = s
        .failed
        .iter()
        .map(|f| format!("{}: {}", f.race, f.reason))
        .collect();
    anyhow::bail!(
        "{} of {} races failed:\n  {}",
        s.failed.len(),
        s.races.len(),
        lines.join("\n  ")
    )
}

#[derive(Args)]
pub struct ReproduceArgs {
    /// Output folder (default runs/<timestamp>-reproduce).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The same pipeline, smaller: 200 training steps, 1-lap races.
    #[arg(long)]
    pub quick: bool,
    /// Races at once (default: the cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    #[arg(long)]
    pub quiet: bool,
    /// Time-trial tracks, built-in names or map files (default
    /// icra2025,paddock_grand: the paper's evaluation track first).
    #[arg(long, value_delimiter = ',')]
    pub tracks: Option<Vec<String>>,
    /// Head-to-head tracks (default paddock_grand; `none` for no
    /// head-to-head).
    #[arg(long, value_delimiter = ',')]
    pub h2h_tracks: Option<Vec<String>>,
    /// What a collision does in the evaluation races (default respawn: the
    /// car is put back on the centerline at rest and drives on).
    #[arg(long, value_parser = crate::common::choice::<arena::CollisionPolicy>())]
    pub collision: Option<arena::CollisionPolicy>,
    /// Race the built-in agents as processes over Zenoh loopback instead of
    /// as threads of each race's process (the same races, slower).
    #[arg(long)]
    pub agent_processes: bool,
}

pub fn reproduce(a: ReproduceArgs) -> Result<()> {
    let mut o = ReproduceOptions::new(
        exe()?,
        a.out.unwrap_or_else(|| run_dir("-reproduce")),
        a.quick,
        a.jobs.unwrap_or_else(cores),
        a.quiet,
    );
    if let Some(t) = a.tracks {
        o.tracks = t;
    }
    if let Some(t) = a.h2h_tracks {
        o.h2h_tracks = t.into_iter().filter(|t| t != "none").collect();
    }
    if let Some(c) = a.collision {
        o.collision = c;
    }
    o.agents_in_process = !a.agent_processes;
    let summary = tournament::reproduce::run(&o)?;
    tournament::report::print_standings(&summary);
    println!(
        "report: {}",
        o.out.canonicalize()?.join("index.html").display()
    );
    failed_races(&summary)
}
