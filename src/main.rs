//! `paddock`: the one command-line interface of Paddock. Every command is
//! a clap struct turned into a library config; the work is in the crates.

// The commands' doc comments are their `--help` text, where `<host>` or
// `<timestamp>` is a placeholder, not HTML.
#![allow(rustdoc::invalid_html_tags)]

mod agent_cmd;
mod common;
mod race_cmd;
mod serve_cmd;
mod teams_cmd;
mod tools_cmd;
mod tournament_cmd;
mod train_cmd;
mod view_cmd;
mod worker_cmd;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "paddock",
    version,
    about = "Zenoh-distributed multi-agent racing for F1TENTH"
)]
struct Cli {
    /// A Zenoh config file (Zenoh's JSON5) every session of this process
    /// (and of the agents and races it starts) begins from: a team's
    /// credentials file, TLS, a router. Paddock's flags go on top. Also
    /// read from $ZENOH_CONFIG.
    #[arg(long, global = true, value_name = "FILE")]
    zenoh_config: Option<std::path::PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Runs a race: the arena here, one agent process per car, over Zenoh on loopback.
    Race(race_cmd::RaceArgs),
    /// Runs the arena process of a race config.
    Arena(race_cmd::ArenaArgs),
    /// Runs an agent process that drives one car.
    Agent(agent_cmd::AgentArgs),
    /// Model tools.
    #[command(subcommand)]
    Model(ModelCommand),
    /// FTG drives each track in-process; writes one race-log MCAP per track.
    Collect(train_cmd::CollectArgs),
    /// Trains a learned controller on MCAP driving data.
    Train(train_cmd::TrainArgs),
    /// Collects recorded samples from every host over Zenoh, trains online, serves the weights.
    Trainer(train_cmd::TrainerArgs),
    /// A Zenoh router (a host's gateway to a wider network; no zenohd needed).
    Router(race_cmd::RouterArgs),
    /// Time trials and head-to-head races of several entrants; writes a report.
    Tournament(tournament_cmd::TournamentArgs),
    /// The paper end to end: collect, train, race on an unseen track, report.
    Reproduce(tournament_cmd::ReproduceArgs),
    /// Simulator conformance tools and the in-process demo race.
    #[command(subcommand)]
    Sim(SimCommand),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Track tools.
    #[command(subcommand)]
    Track(TrackCommand),
    /// Race-log tools.
    #[command(subcommand)]
    Log(LogCommand),
    /// Watch races live in the browser (a Zenoh subscriber with a page in
    /// front of it), or replay a race.mcap.
    View(view_cmd::ViewArgs),
    /// A league's teams: their credentials and the Zenoh client config
    /// each is handed.
    #[command(subcommand)]
    Teams(teams_cmd::TeamsCommand),
    /// A league server: a Zenoh router with TLS, credentials and access
    /// control for remote teams, and the league's races one after another.
    Serve(serve_cmd::ServeArgs),
    /// Lends this host's race slots to tournaments run with --workers:
    /// claims races from the coordinators it reaches, runs them as local
    /// races and sends back their files.
    Worker(worker_cmd::WorkerArgs),
}

#[derive(Subcommand)]
enum LogCommand {
    /// Rewrites a log that a killed process left without its end as a
    /// finished MCAP file (every complete chunk kept); prints what it kept.
    Repair(tools_cmd::RepairArgs),
}

#[derive(Subcommand)]
enum SimCommand {
    /// Prints one LiDAR scan as {"ranges": [...]}, or several as {"scans": [[...], ...]}.
    Scan(tools_cmd::ScanArgs),
    /// Rolls out steer,speed commands from the all-zero state; prints the states as CSV.
    Rollout(tools_cmd::RolloutArgs),
    /// Runs an in-process race with scripted centerline-following cars.
    Race(tools_cmd::DemoArgs),
}

#[derive(Subcommand)]
enum ModelCommand {
    /// Runs a checkpoint on cases in the layout of reference_model_parity.json.
    Predict(train_cmd::PredictArgs),
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Simulator speed: steps per second, scan and step latency.
    Sim(tools_cmd::SimBenchArgs),
    /// The lockstep loop over Zenoh with N FTG agent processes.
    Loop(tools_cmd::LoopBenchArgs),
    /// R real-time races at once with C FTG agent processes each: late
    /// ticks (started over 1 ms after due), their share, round trips.
    Realtime(tools_cmd::RealtimeBenchArgs),
    /// Per-tick compute of a policy on simulated scans, and of the CBF alone.
    Policy(tools_cmd::PolicyBenchArgs),
    /// Trainer ingest over loopback: recorded samples into the dataset, per second.
    Ingest(tools_cmd::IngestBenchArgs),
    /// A subscriber that sleeps per sample, until killed (`bench loop
    /// --slow-reader` runs one as a process of its own).
    #[command(hide = true)]
    SlowReader(tools_cmd::SlowReaderArgs),
    /// The far side of `bench loop`'s ping-pong: answers each scan on the
    /// bench's car with a drive, until killed.
    #[command(hide = true)]
    Pong(tools_cmd::PongArgs),
}

#[derive(Subcommand)]
enum TrackCommand {
    /// Generates a closed track (2.2 m wide, or --width) with straights, hairpins and a chicane.
    Generate(tools_cmd::GenerateArgs),
    /// Lists the built-in tracks.
    List,
    /// Extracts the centerline of a map that has none (the medial axis of
    /// the corridor through the start pose) and writes it as a CSV.
    Centerline(tools_cmd::CenterlineArgs),
}

fn main() {
    // Before any thread: the environment is the process's alone here.
    if let Err(e) = wire::session::default_runtime().and_then(|_| wire::spin::check_env()) {
        eprintln!("error: {e:#}");
        std::process::exit(2);
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "warn,zenoh=error".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::try_parse().unwrap_or_else(|e| usage_error(e));
    if let Err(e) = zenoh_config(cli.zenoh_config.as_deref()).and_then(|_| run(cli.command)) {
        // A config or flag that cannot be used: its one line, exit code 2
        // (as clap's usage errors), and nothing was started.
        if e.chain().any(|c| c.is::<wire::session::Stopped>()) {
            // Asked to stop while a session was still connecting: end now.
            // A normal exit would wait up to a second more for Zenoh's
            // runtime to give up that connection (its pool's shutdown
            // timeout), and nothing is left to write.
            use std::io::Write;
            eprintln!("{e}");
            let _ = std::io::stderr().flush();
            let _ = std::io::stdout().flush();
            unsafe { libc::_exit(130) }
        }
        let invalid = e.chain().find_map(|c| c.downcast_ref::<bounds::Invalid>());
        match invalid {
            Some(i) => {
                eprintln!("error: {i}");
                std::process::exit(2);
            }
            None => {
                eprintln!("error: {e:#}");
                std::process::exit(1);
            }
        }
    }
}

/// A usage error (an unknown flag or value) as one line naming the flag,
/// the value and what is accepted, exit code 2; help and version as clap
/// prints them.
fn usage_error(e: clap::Error) -> ! {
    use clap::error::ErrorKind;
    if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion)
        || e.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
    {
        e.exit();
    }
    let text = e.render().to_string();
    let line: Vec<&str> = text
        .lines()
        .map(str::trim)
        .take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"))
        .filter(|l| !l.is_empty())
        .collect();
    eprintln!("{}", line.join(" "));
    std::process::exit(2);
}

/// `--zenoh-config` (or `ZENOH_CONFIG`) checked once, before anything starts,
/// and left in the environment for every session and child process.
fn zenoh_config(flag: Option<&std::path::Path>) -> Result<()> {
    if let Some(p) = flag {
        std::env::set_var(wire::session::CONFIG_ENV, p);
    }
    if let Some(p) = wire::session::config_file() {
        let what = if flag.is_some() {
            "--zenoh-config"
        } else {
            "ZENOH_CONFIG"
        };
        wire::session::load_config(&p)
            .map_err(|e| bounds::Invalid::config(format!("{what}: {e:#}")))?;
    }
    Ok(())
}

fn run(command: Command) -> Result<()> {
    match command {
        Command::Race(a) => race_cmd::race(a),
        Command::Arena(a) => race_cmd::arena(a),
        Command::Agent(a) => agent_cmd::agent(a),
        Command::Model(ModelCommand::Predict(a)) => train_cmd::predict(a),
        Command::Tournament(a) => tournament_cmd::tournament(a),
        Command::Trainer(a) => train_cmd::trainer(a),
        Command::Router(a) => race_cmd::router(a),
        Command::Reproduce(a) => tournament_cmd::reproduce(a),
        Command::Collect(a) => train_cmd::collect(a),
        Command::Train(a) => train_cmd::train(a),
        Command::Sim(SimCommand::Scan(a)) => tools_cmd::scan(a),
        Command::Sim(SimCommand::Rollout(a)) => tools_cmd::rollout(a),
        Command::Sim(SimCommand::Race(a)) => tools_cmd::demo(a),
        Command::Bench(BenchCommand::Sim(a)) => tools_cmd::bench_sim(a),
        Command::Bench(BenchCommand::Loop(a)) => tools_cmd::bench_loop(a),
        Command::Bench(BenchCommand::Policy(a)) => tools_cmd::bench_policy(a),
        Command::Bench(BenchCommand::Realtime(a)) => tools_cmd::bench_realtime(a),
        Command::Bench(BenchCommand::Ingest(a)) => tools_cmd::bench_ingest(a),
        Command::Bench(BenchCommand::SlowReader(a)) => tools_cmd::slow_reader(a),
        Command::Bench(BenchCommand::Pong(a)) => tools_cmd::pong(a),
        Command::Track(TrackCommand::Generate(a)) => tools_cmd::generate(a),
        Command::Track(TrackCommand::Centerline(a)) => tools_cmd::centerline(a),
        Command::Log(LogCommand::Repair(a)) => tools_cmd::repair(a),
        Command::View(a) => view_cmd::view(a),
        Command::Teams(c) => teams_cmd::teams(c),
        Command::Serve(a) => serve_cmd::serve(a),
        Command::Worker(a) => worker_cmd::worker(a),
        Command::Track(TrackCommand::List) => {
            tools_cmd::list_tracks();
            Ok(())
        }
    }
}
