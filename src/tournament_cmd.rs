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
}

pub fn tournament(a: TournamentArgs) -> Result<()> {
    let c = TournamentConfig::load(&a.config)?;
    let out = a.out.clone().unwrap_or_else(|| run_dir("-tournament"));
    let o = RunOptions {
        exe: exe()?,
        out: out.clone(),
        jobs: a.jobs.unwrap_or_else(cores),
        quiet: a.quiet,
    };
    let text = std::fs::read_to_string(&a.config)?;
    let summary = tournament::run_tournament(&c, &text, &o)?;
    tournament::report::print_standings(&summary);
    println!("report: {}", out.join("index.html").display());
    Ok(())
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
}

pub fn reproduce(a: ReproduceArgs) -> Result<()> {
    let o = ReproduceOptions {
        exe: exe()?,
        out: a.out.unwrap_or_else(|| run_dir("-reproduce")),
        quick: a.quick,
        jobs: a.jobs.unwrap_or_else(cores),
        quiet: a.quiet,
    };
    let summary = tournament::reproduce::run(&o)?;
    tournament::report::print_standings(&summary);
    println!(
        "report: {}",
        o.out.canonicalize()?.join("index.html").display()
    );
    Ok(())
}
