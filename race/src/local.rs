//! `paddock race`: the arena in this process and one agent process per car
//! (`external` cars wait for an agent the user starts), over Zenoh on
//! loopback, peer mode with explicit endpoints: no router, no config.
//!
//! With `connect`, the race also joins a wider network through a gateway
//! `paddock router` on loopback: the arena and the recorders connect to it,
//! and only it holds the links that leave this host (a dead link's blocking
//! close then stalls no lockstep process; `docs/distributed.md`).

use crate::arena::{self, ArenaOptions};
use crate::config::RaceConfig;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};
use wire::json::{AgentStats, RaceResults};
use wire::session::{loopback_endpoint, Endpoints, DEFAULT_TRAINER};

pub struct LocalOptions {
    /// The `paddock` binary that agent processes run.
    pub exe: PathBuf,
    pub out: PathBuf,
    /// Loopback port the arena listens on (None: a free one).
    pub port: Option<u16>,
    /// More endpoints for the arena to listen on (agents on other hosts).
    pub listen: Vec<String>,
    /// A wider Zenoh network, reached through a gateway router.
    pub connect: Vec<String>,
    /// Every agent records its samples for a trainer.
    pub record: bool,
    /// This host's name in recorded stream keys.
    pub host: String,
    pub quiet: bool,
    pub stop: Arc<AtomicBool>,
}

/// Child processes, killed when dropped.
pub struct Children(Vec<(String, Child)>);

impl Children {
    pub fn new() -> Self {
        Self(Vec::new())
    }

    pub fn push(&mut self, name: &str, child: Child) {
        self.0.push((name.to_string(), child));
    }

    /// Waits (up to `limit` in all) for every child to end and returns what
    /// each printed last on stdout as its stats.
    pub fn collect_stats(&mut self, limit: Duration) -> Vec<(String, Option<AgentStats>)> {
        let start = Instant::now();
        let mut out = Vec::new();
        for (name, child) in &mut self.0 {
            while child.try_wait().ok().flatten().is_none() && start.elapsed() < limit {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = child.kill();
            let mut text = String::new();
            if let Some(mut so) = child.stdout.take() {
                let _ = std::io::Read::read_to_string(&mut so, &mut text);
            }
            out.push((name.clone(), AgentStats::from_output(&text)));
        }
        out
    }
}

impl Default for Children {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for (_, c) in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Starts `paddock router` on a loopback endpoint, connected to `connect`.
fn gateway(exe: &Path, connect: &[String]) -> Result<(String, Child)> {
    let gw = loopback_endpoint()?;
    let mut cmd = Command::new(exe);
    cmd.args(["router", "--listen", &gw]);
    for e in connect {
        cmd.args(["--connect", e]);
    }
    let child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .context("starting the gateway router")?;
    Ok((gw, child))
}

/// The command line of car `car`'s agent process.
fn agent_command(
    cfg: &RaceConfig,
    car: &crate::config::CarConfig,
    kind: agents::Kind,
    endpoint: &str,
    o: &LocalOptions,
    wide: &[String],
) -> Result<Command> {
    let mut cmd = Command::new(&o.exe);
    cmd.args([
        "agent",
        kind.name(),
        "--race",
        &cfg.name,
        "--car",
        &car.name,
    ]);
    cmd.args(["--connect", endpoint]);
    if !car.params.is_empty() {
        cmd.args(["--params", &serde_json::to_string(&car.params)?]);
    }
    if o.record {
        cmd.args(["--record", "--host", &o.host]);
        if wide.is_empty() {
            cmd.args(["--join", DEFAULT_TRAINER]);
        }
        for e in wide {
            cmd.args(["--join", e]);
        }
    }
    Ok(cmd)
}

/// Runs the race with its agents; writes `out/results.json` (with each
/// agent's own stats) and `out/race.mcap`.
pub fn run_local(cfg: &RaceConfig, o: &LocalOptions) -> Result<RaceResults> {
    std::fs::create_dir_all(&o.out)
        .with_context(|| format!("{}: cannot create", o.out.display()))?;
    let port = match o.port {
        Some(p) => p,
        None => wire::session::free_port()?,
    };
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut gateways = Children::new();
    let wide: Vec<String> = if o.connect.is_empty() {
        Vec::new()
    } else {
        let (gw, child) = gateway(&o.exe, &o.connect)?;
        gateways.push("gateway", child);
        vec![gw]
    };
    let mut children = Children::new();
    for car in &cfg.cars {
        let Some(kind) = car.agent.kind() else {
            eprintln!(
                "{}: waiting for an external agent on race {:?} (connect to {endpoint})",
                car.name, cfg.name
            );
            continue;
        };
        let child = agent_command(cfg, car, kind, &endpoint, o, &wide)?
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting the agent of {}", car.name))?;
        children.push(&car.name, child);
    }
    let mut listen = vec![endpoint];
    listen.extend(o.listen.iter().cloned());
    let opts = ArenaOptions {
        endpoints: Endpoints::new(listen, wide),
        out: o.out.clone(),
        progress: !o.quiet,
        stop: o.stop.clone(),
        log: true,
    };
    let mut results = arena::run(cfg, &opts)?;
    // Each agent's own report (compute per tick, CBF changes) joins its car.
    // Recording agents wait for the trainer's last acknowledgements.
    let limit = Duration::from_secs(if o.record { 45 } else { 5 });
    for (car, stats) in children.collect_stats(limit) {
        if let Some(c) = results.car_mut(&car) {
            c.agent_stats = stats;
        }
    }
    drop(children);
    drop(gateways);
    results.save(&o.out.join("results.json"))?;
    Ok(results)
}
