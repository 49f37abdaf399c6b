//! `paddock`: the one command-line interface of Paddock.

mod agent_cmd;
mod arena_server;
mod bench;
mod builtin;
mod collect;
mod model_cmd;
mod progress;
mod race_cmd;
mod race_config;
mod racelog;
mod report;
mod reproduce;
mod router_cmd;
mod sim;
mod tournament;
mod train_cmd;
mod trainer_cmd;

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
    /// Runs a race: the arena here, one agent process per car, over Zenoh on loopback.
    Race(race_cmd::RaceArgs),
    /// Runs the arena process of a race config.
    Arena(ArenaArgs),
    /// Runs an agent process that drives one car.
    Agent(agent_cmd::AgentArgs),
    /// Model tools.
    #[command(subcommand)]
    Model(ModelCommand),
    /// FTG drives each track in-process; writes one race-log MCAP per track.
    Collect(collect::CollectArgs),
    /// Trains a learned controller on MCAP driving data.
    Train(train_cmd::TrainArgs),
    /// Collects recorded samples from every host over Zenoh, trains online, serves the weights.
    Trainer(trainer_cmd::TrainerArgs),
    /// A Zenoh router (a host's gateway to a wider network; no zenohd needed).
    Router(router_cmd::RouterArgs),
    /// Time trials and head-to-head races of several entrants; writes a report.
    Tournament(tournament::TournamentArgs),
    /// The paper end to end: collect, train, race on an unseen track, report.
    Reproduce(reproduce::ReproduceArgs),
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
enum ModelCommand {
    /// Runs a checkpoint on cases in the layout of reference_model_parity.json.
    Predict(model_cmd::PredictArgs),
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Simulator speed: steps per second, scan and step latency.
    Sim(bench::SimBenchArgs),
    /// The lockstep loop over Zenoh with N FTG agent processes.
    Loop(bench::LoopBenchArgs),
    /// Per-tick compute of a policy on simulated scans, and of the CBF alone.
    Policy(bench::PolicyBenchArgs),
    /// Trainer ingest over loopback: recorded samples into the dataset, per second.
    Ingest(bench::IngestBenchArgs),
}

#[derive(Subcommand)]
enum TrackCommand {
    /// Generates a closed 2.2 m wide track with straights, hairpins and a chicane.
    Generate(GenerateArgs),
    /// Lists the built-in tracks.
    List,
}

#[derive(Args)]
struct ArenaArgs {
    #[arg(long)]
    config: PathBuf,
    /// Zenoh endpoints to listen on (e.g. tcp/0.0.0.0:7447).
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh endpoints to connect to.
    #[arg(long)]
    connect: Vec<String>,
    /// Output folder for results.json and race.mcap (default runs/<timestamp>/).
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long)]
    quiet: bool,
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
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "warn,zenoh=error".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Race(a) => race_cmd::run(a),
        Command::Arena(a) => {
            let cfg = race_config::RaceConfig::load(&a.config)?;
            let out = a.out.unwrap_or_else(sim::default_run_dir);
            let endpoints = agents::session::Endpoints {
                listen: a.listen,
                connect: a.connect,
                mode: None,
                bulk: false,
            };
            let results = race_cmd::run_arena(&cfg, endpoints, &out, a.quiet)?;
            race_cmd::print_table(&results);
            println!("results: {}", out.join("results.json").display());
            Ok(())
        }
        Command::Agent(a) => agent_cmd::run(a),
        Command::Model(ModelCommand::Predict(a)) => model_cmd::predict_cmd(a),
        Command::Tournament(a) => tournament::run(a),
        Command::Trainer(a) => trainer_cmd::run(a),
        Command::Router(a) => router_cmd::run(a),
        Command::Reproduce(a) => reproduce::run(a),
        Command::Collect(a) => collect::run(a).map(|_| ()),
        Command::Train(a) => {
            let s = train_cmd::run(&a)?;
            train_cmd::print_summary(&[s]);
            println!("weights: {}", a.out.join("weights.safetensors").display());
            Ok(())
        }
        Command::Sim(SimCommand::Scan(a)) => sim::scan(a),
        Command::Sim(SimCommand::Rollout(a)) => sim::rollout(a),
        Command::Sim(SimCommand::Race(a)) => sim::demo(a),
        Command::Bench(BenchCommand::Sim(a)) => bench::sim(a),
        Command::Bench(BenchCommand::Loop(a)) => bench::lockstep_loop(a),
        Command::Bench(BenchCommand::Policy(a)) => bench::policy(a),
        Command::Bench(BenchCommand::Ingest(a)) => bench::ingest(a),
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
