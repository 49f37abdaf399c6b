//! `paddock`: the one command-line interface of Paddock.

mod bench;
mod builtin;
mod sim;

use anyhow::Result;
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "paddock",
    version,
    about = "Zenoh-distributed multi-agent racing for F1TENTH"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Simulator conformance tools and the in-process demo race.
    #[command(subcommand)]
    Sim(SimCommand),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Track tools.
    #[command(subcommand)]
    Track(TrackCommand),
}

#[derive(Subcommand)]
enum SimCommand {
    /// Prints one LiDAR scan as {"ranges": [...]}, or several as {"scans": [[...], ...]}.
    Scan(sim::ScanArgs),
    /// Rolls out steer,speed commands from the all-zero state; prints the states as CSV.
    Rollout(sim::RolloutArgs),
    /// Runs an in-process race with scripted centerline-following cars.
    Race(sim::DemoArgs),
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Simulator speed: steps per second, scan and step latency.
    Sim(bench::SimBenchArgs),
}

#[derive(Subcommand)]
enum TrackCommand {
    /// Generates a closed 2.2 m wide track with straights, hairpins and a chicane.
    Generate(GenerateArgs),
    /// Lists the built-in tracks.
    List,
}

#[derive(Args)]
struct GenerateArgs {
    #[arg(long)]
    seed: u64,
    /// Approximate centerline length in metres.
    #[arg(long)]
    length: f64,
    /// Output folder; the files are named after it (DIR/NAME_map.yaml, ...).
    #[arg(long)]
    out: PathBuf,
}

fn main() {
    if let Err(e) = run() {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run() -> Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Sim(SimCommand::Scan(a)) => sim::scan(a),
        Command::Sim(SimCommand::Rollout(a)) => sim::rollout(a),
        Command::Sim(SimCommand::Race(a)) => sim::demo(a),
        Command::Bench(BenchCommand::Sim(a)) => bench::sim(a),
        Command::Track(TrackCommand::Generate(a)) => {
            let name = a
                .out
                .file_name()
                .and_then(|s| s.to_str())
                .unwrap_or("track")
                .to_string();
            let (track, stats) =
                arena::generate::generate(&name, a.seed, a.length).map_err(anyhow::Error::msg)?;
            arena::generate::write_track(&track, &a.out)?;
            println!(
                "{}",
                serde_json::json!({
                    "out": a.out, "name": name, "seed": a.seed, "length_m": stats.length,
                    "longest_straight_m": stats.longest_straight, "max_turn_in_16m_deg": stats.max_turn_in_16m_deg,
                    "min_radius_m": stats.min_radius, "attempts": stats.attempts,
                })
            );
            Ok(())
        }
        Command::Track(TrackCommand::List) => {
            for t in builtin::TRACKS {
                println!(
                    "{}{}",
                    t.name,
                    if t.name == builtin::DEFAULT_TRACK {
                        " (default)"
                    } else {
                        ""
                    }
                );
            }
            Ok(())
        }
    }
}
