//! `paddock race`: the one-command race. It is the arena process, and it
//! starts one agent process per car (`external` cars wait for an agent the
//! user starts) on loopback, Zenoh peer mode with explicit endpoints.

use crate::arena_server::{self, ArenaOptions};
use crate::race_config::{CarConfig, Mode, RaceConfig};
use agents::session::Endpoints;
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[derive(Args)]
pub struct RaceArgs {
    /// Race config (TOML); without it, the built-in race.
    config: Option<PathBuf>,
    /// Output folder (default runs/<timestamp>/).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Track: built-in name, map yaml or centerline csv.
    #[arg(long)]
    track: Option<String>,
    #[arg(long)]
    laps: Option<u32>,
    /// One car per entry: ftg or external.
    #[arg(long, value_delimiter = ',')]
    agents: Option<Vec<String>>,
    #[arg(long)]
    noise_std: Option<f64>,
    #[arg(long)]
    mode: Option<Mode>,
    #[arg(long)]
    seed: Option<u64>,
    /// Sim seconds after which the race ends.
    #[arg(long)]
    time_limit: Option<f64>,
    /// Also join a wider Zenoh network (e.g. a trainer's router). The race
    /// is then named <config name>-<host> unless --name is given, so races
    /// on several hosts do not share keys.
    #[arg(long)]
    connect: Vec<String>,
    /// The race's name (its key prefix paddock/<name>/...).
    #[arg(long)]
    name: Option<String>,
    /// Every agent of the race records its samples for a `paddock trainer`
    /// (over the --connect network; without it, a trainer on this machine
    /// at tcp/127.0.0.1:7447).
    #[arg(long)]
    record: bool,
    /// This host's name in recorded stream keys (default: $PADDOCK_HOST or
    /// the system host name).
    #[arg(long)]
    host: Option<String>,
    /// Loopback port the arena listens on (default: a free one).
    #[arg(long)]
    port: Option<u16>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

fn host(a: &RaceArgs) -> String {
    a.host.clone().unwrap_or_else(agents::session::host_name)
}

/// `tcp/127.0.0.1:<a free port>`.
pub fn loopback_endpoint() -> Result<String> {
    Ok(format!("tcp/127.0.0.1:{}", free_port()?))
}

/// A loopback TCP port nobody listens on now.
pub fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

pub fn build_config(a: &RaceArgs) -> Result<RaceConfig> {
    let mut cfg = match &a.config {
        Some(p) => RaceConfig::load(p)?,
        None => RaceConfig::default(),
    };
    if let Some(t) = &a.track {
        cfg.track = t.clone();
    }
    if let Some(l) = a.laps {
        cfg.laps = l;
    }
    if let Some(list) = &a.agents {
        cfg.cars = list
            .iter()
            .enumerate()
            .map(|(i, kind)| CarConfig {
                name: format!("car{}", i + 1),
                agent: kind.trim().to_string(),
                params: Default::default(),
                vehicle: Default::default(),
            })
            .collect();
    }
    if let Some(x) = a.noise_std {
        if !(x.is_finite() && x >= 0.0) {
            bail!("--noise-std must be >= 0");
        }
        cfg.lidar.noise_std = x;
    }
    if let Some(m) = a.mode {
        cfg.mode = m;
    }
    if let Some(s) = a.seed {
        cfg.seed = s;
    }
    if let Some(n) = &a.name {
        cfg.name = n.clone();
    } else if !a.connect.is_empty() {
        cfg.name = format!("{}-{}", cfg.name, host(a));
    }
    if let Some(t) = a.time_limit {
        if !(t.is_finite() && t > 0.0) {
            bail!("--time-limit must be > 0");
        }
        cfg.time_limit = t;
    }
    cfg.validate()?;
    Ok(cfg)
}

/// The agent processes of a race, with their cars' names.
struct Agents(Vec<(String, Child)>);

impl Agents {
    /// Waits (up to `limit`) for every agent to end and returns what each
    /// printed last on stdout: its stats JSON (ticks, policy compute p50 and
    /// p99, CBF counters, ...).
    fn collect_stats(&mut self, limit: Duration) -> Vec<(String, serde_json::Value)> {
        let start = std::time::Instant::now();
        let mut out = Vec::new();
        for (car, child) in &mut self.0 {
            while child.try_wait().ok().flatten().is_none() && start.elapsed() < limit {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = child.kill();
            let mut text = String::new();
            if let Some(mut so) = child.stdout.take() {
                let _ = std::io::Read::read_to_string(&mut so, &mut text);
            }
            let stats = text
                .lines()
                .rev()
                .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
                .unwrap_or(serde_json::Value::Null);
            out.push((car.clone(), stats));
        }
        out
    }
}

impl Drop for Agents {
    fn drop(&mut self) {
        for (_, c) in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

pub fn run(a: RaceArgs) -> Result<()> {
    let cfg = build_config(&a)?;
    let out = a.out.clone().unwrap_or_else(crate::sim::default_run_dir);
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create", out.display()))?;
    let port = match a.port {
        Some(p) => p,
        None => free_port()?,
    };
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let exe = std::env::current_exe()?;
    // The wider network through a gateway router on loopback (see
    // router_cmd): the arena and the recorders connect to it, and only it
    // holds the links that leave this host.
    let mut gateway = Agents(Vec::new());
    let wide: Vec<String> = if a.connect.is_empty() {
        Vec::new()
    } else {
        let gw = loopback_endpoint()?;
        let mut cmd = Command::new(&exe);
        cmd.args(["router", "--listen", &gw]);
        for e in &a.connect {
            cmd.args(["--connect", e]);
        }
        let child = cmd
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .context("starting the gateway router")?;
        gateway.0.push(("gateway".into(), child));
        vec![gw]
    };
    let mut children = Agents(Vec::new());
    for car in &cfg.cars {
        if car.agent == "external" {
            eprintln!(
                "{}: waiting for an external agent on race {:?} (connect to {endpoint})",
                car.name, cfg.name
            );
            continue;
        }
        let mut cmd = Command::new(&exe);
        cmd.args([
            "agent",
            &car.agent,
            "--race",
            &cfg.name,
            "--car",
            &car.name,
            "--connect",
            &endpoint,
        ]);
        if !car.params.is_empty() {
            cmd.args(["--params", &serde_json::to_string(&car.params)?]);
        }
        if a.record {
            cmd.args(["--record", "--host", &host(&a)]);
            if wide.is_empty() {
                cmd.args(["--join", agents::session::DEFAULT_TRAINER]);
            }
            for e in &wide {
                cmd.args(["--join", e]);
            }
        }
        let child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting the agent of {}", car.name))?;
        children.0.push((car.name.clone(), child));
    }
    let endpoints = Endpoints {
        listen: vec![endpoint.clone()],
        connect: wide.clone(),
        mode: None,
        bulk: false,
    };
    let mut results = run_arena(&cfg, endpoints, &out, a.quiet)?;
    // Each agent's own report (compute per tick, CBF changes) joins its car.
    // Recording agents wait for the trainer's last acknowledgements.
    let stats = children.collect_stats(Duration::from_secs(if a.record { 45 } else { 5 }));
    drop(children);
    drop(gateway);
    for (car, st) in stats {
        if let Some(c) = results["cars"]
            .as_array_mut()
            .and_then(|cs| cs.iter_mut().find(|c| c["car"] == car.as_str()))
        {
            c["agent_stats"] = st;
        }
    }
    std::fs::write(
        out.join("results.json"),
        serde_json::to_string_pretty(&results)?,
    )?;
    print_table(&results);
    println!(
        "results: {}\nlog:     {}",
        out.join("results.json").display(),
        out.join("race.mcap").display()
    );
    Ok(())
}

/// Runs the arena of `cfg` in this process until the race ends or Ctrl-C,
/// writing results.json and race.mcap to `out`.
pub fn run_arena(
    cfg: &RaceConfig,
    endpoints: Endpoints,
    out: &std::path::Path,
    quiet: bool,
) -> Result<serde_json::Value> {
    let opts = ArenaOptions {
        endpoints,
        out: out.to_path_buf(),
        progress: !quiet,
        stop: ctrl_c_flag()?,
        log: true,
    };
    arena_server::run(cfg, &opts)
}

/// A flag that Ctrl-C sets (the race then ends cleanly and keeps its log).
fn ctrl_c_flag() -> Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))
        .context("installing the Ctrl-C handler")?;
    Ok(stop)
}

pub fn print_table(results: &serde_json::Value) {
    println!(
        "{} laps of {} ({}), {:.2} s of sim time",
        results["laps"],
        results["track"].as_str().unwrap_or("?"),
        results["mode"].as_str().unwrap_or("?"),
        results["sim_time"].as_f64().unwrap_or(0.0)
    );
    println!(
        "{:<4} {:<10} {:<9} {:>5} {:>10} {:>9} {:>10} {:>8} {:>8}",
        "pos", "car", "agent", "laps", "total s", "best lap", "collisions", "missed", "rejected"
    );
    let mut cars: Vec<&serde_json::Value> = results["cars"]
        .as_array()
        .map(|v| v.iter().collect())
        .unwrap_or_default();
    cars.sort_by_key(|c| c["position"].as_u64().unwrap_or(99));
    for c in cars {
        let best = c["lap_times"]
            .as_array()
            .and_then(|v| v.iter().filter_map(|x| x.as_f64()).reduce(f64::min));
        let state = if c["finished"] == true {
            ""
        } else if c["retired"] == true {
            " (retired)"
        } else {
            " (running)"
        };
        println!(
            "{:<4} {:<10} {:<9} {:>5} {:>10.2} {:>9} {:>10} {:>8} {:>8}{state}",
            c["position"].to_string(),
            c["car"].as_str().unwrap_or("?"),
            c["agent"].as_str().unwrap_or("?"),
            c["laps_completed"].to_string(),
            c["total_time"].as_f64().unwrap_or(0.0),
            best.map(|b| format!("{b:.2}"))
                .unwrap_or_else(|| "-".into()),
            c["collisions"].to_string(),
            c["missed_deadlines"].to_string(),
            c["rejected_commands"].to_string(),
        );
    }
}
