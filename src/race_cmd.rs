//! `paddock race`, `paddock arena`, `paddock router`.

use crate::common::{choice, exe, run_dir, stop_flag, ZenohArgs};
use anyhow::{bail, Result};
use clap::Args;
use race::local::{run_local, LocalOptions};
use race::{CarConfig, Driver, Mode, RaceConfig};
use std::path::PathBuf;
use std::time::Duration;
use wire::session::{Endpoints, Mode as SessionMode};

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
    /// Start pose X,Y,YAW: the start/finish line and the direction of
    /// racing (a map without a centerline gets one through it; default
    /// 0,0,0).
    #[arg(long, value_parser = crate::common::pose, allow_hyphen_values = true)]
    start: Option<[f64; 3]>,
    /// What a collision does: respawn, stop or retire.
    #[arg(long, value_parser = choice::<arena::CollisionPolicy>())]
    collision: Option<arena::CollisionPolicy>,
    #[arg(long)]
    laps: Option<u32>,
    /// Log every scan and odometry of every tick (default: scans at 10 Hz,
    /// odometry at 25 Hz, every drive; `[log]` in the config).
    #[arg(long)]
    full_log: bool,
    /// One car per entry: ftg, pinp, attnp, resmlp or external.
    #[arg(long, value_delimiter = ',', value_parser = choice::<Driver>())]
    agents: Option<Vec<Driver>>,
    #[arg(long)]
    noise_std: Option<f64>,
    #[arg(long, value_parser = choice::<Mode>())]
    mode: Option<Mode>,
    #[arg(long)]
    seed: Option<u64>,
    /// Sim seconds after which the race ends.
    #[arg(long)]
    time_limit: Option<f64>,
    /// --listen: more endpoints the arena listens on (agents on other
    /// hosts); --connect: also join a wider Zenoh network (e.g. a trainer's
    /// router) through a gateway router on loopback. The race is then named
    /// <config name>-<host> unless --name is given, so races on several
    /// hosts do not share keys.
    #[command(flatten)]
    zenoh: ZenohArgs,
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
    /// Built-in agents run as threads of the race process, on the arena's
    /// own Zenoh session (no socket, no thread hand-off a tick), instead of
    /// as agent processes: the same races, several times faster in lockstep.
    /// Not with --record (its agents stay processes).
    #[arg(long)]
    agents_in_process: bool,
    /// The race (the arena, the agent processes it starts) on one CPU: the
    /// N-th this process may run on (default the first). A lockstep race is
    /// a chain of wake-ups; on one CPU none crosses to another
    /// (docs/protocol.md, "One race on one CPU").
    #[arg(long, value_name = "N", num_args = 0..=1, default_missing_value = "0")]
    pin: Option<usize>,
    /// Also serve the live page of this race (`paddock view`) at ADDR
    /// (default 127.0.0.1:8080) and print its URL.
    #[arg(long, num_args = 0..=1, default_missing_value = "127.0.0.1:8080")]
    view: Option<String>,
    /// Also serve this race to Foxglove (its WebSocket protocol) at ADDR
    /// (default 127.0.0.1:8765) and print its URL.
    #[arg(long, num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    foxglove: Option<String>,
}

impl RaceArgs {
    fn host(&self) -> String {
        self.host.clone().unwrap_or_else(wire::session::host_name)
    }

    /// The config file (or the built-in race) with the flags applied.
    fn config(&self) -> Result<RaceConfig> {
        let mut cfg = match &self.config {
            Some(p) => RaceConfig::load(p)?,
            None => RaceConfig::default(),
        };
        if let Some(t) = &self.track {
            cfg.track = t.clone();
        }
        if let Some(l) = self.laps {
            cfg.laps = l;
        }
        if self.start.is_some() {
            cfg.start = self.start;
        }
        if let Some(c) = self.collision {
            cfg.collision = c;
        }
        if self.full_log {
            cfg.log.full = true;
        }
        if let Some(list) = &self.agents {
            cfg.cars = list
                .iter()
                .enumerate()
                .map(|(i, &d)| CarConfig::new(format!("car{}", i + 1), d))
                .collect();
        }
        if let Some(x) = self.noise_std {
            cfg.lidar.noise_std = x;
        }
        if let Some(m) = self.mode {
            cfg.mode = m;
        }
        if let Some(s) = self.seed {
            cfg.seed = s;
        }
        if let Some(n) = &self.name {
            cfg.name = n.clone();
        } else if !self.zenoh.connect.is_empty() {
            cfg.name = format!("{}-{}", cfg.name, self.host());
        }
        if let Some(t) = self.time_limit {
            cfg.time_limit = t;
        }
        if self.agents_in_process && self.record {
            return Err(bounds::Invalid::config(
                "--agents-in-process with --record: recording agents need sessions of their own; drop one of the two",
            )
            .into());
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

pub fn race(a: RaceArgs) -> Result<()> {
    let cfg = a.config()?;
    let out = a.out.clone().unwrap_or_else(|| run_dir(""));
    let watched = a.view.is_some() || a.foxglove.is_some();
    let port = match a.port {
        Some(p) => Some(p),
        None if watched => Some(wire::session::free_port()?),
        None => None,
    };
    let _viewer = match port {
        Some(port) if watched => Some(start_viewer(
            a.view.as_deref(),
            a.foxglove.as_deref(),
            port,
            &cfg.name,
        )?),
        _ => None,
    };
    // After the viewer (its own process, left to run anywhere), before
    // any thread or agent of the race.
    if let Some(w) = a.pin {
        let cpu = race::local::pin_command(w)?;
        if !a.quiet {
            eprintln!("pinned to CPU {cpu}: the arena and its agent processes");
        }
    }
    let o = LocalOptions {
        exe: exe()?,
        out: out.clone(),
        port,
        listen: a.zenoh.listen.clone(),
        connect: a.zenoh.connect.clone(),
        record: a.record,
        host: a.host(),
        quiet: a.quiet,
        in_process: a.agents_in_process,
        stop: stop_flag()?,
        on_router: None,
    };
    let results = run_local(&cfg, &o)?;
    race::results::print_table(&results);
    println!(
        "results: {}\nlog:     {}",
        out.join("results.json").display(),
        out.join("race.mcap").display()
    );
    Ok(())
}

/// `paddock view` on this race (its page at `page`, Foxglove at
/// `foxglove`), a child that ends with the race.
fn start_viewer(
    page: Option<&str>,
    foxglove: Option<&str>,
    port: u16,
    race: &str,
) -> Result<race::local::Children> {
    let mut cmd = std::process::Command::new(exe()?);
    race::local::die_with_parent(&mut cmd);
    cmd.args(["view", "--connect", &format!("tcp/127.0.0.1:{port}")])
        .args(["--race", race])
        .stdout(std::process::Stdio::null());
    match page {
        Some(addr) => {
            view::server::check_addr("--view", addr)?;
            cmd.args(["--listen", addr]);
        }
        None => {
            cmd.arg("--no-page");
        }
    }
    if let Some(addr) = foxglove {
        view::server::check_addr("--foxglove", addr)?;
        cmd.args(["--foxglove", addr]);
    }
    let mut children = race::local::Children::new();
    children.push("viewer", cmd.spawn()?);
    if let Some(addr) = page {
        eprintln!("view: http://{addr}/");
    }
    if let Some(addr) = foxglove {
        eprintln!("foxglove: ws://{addr}");
    }
    Ok(children)
}

#[derive(Args)]
pub struct ArenaArgs {
    #[arg(long)]
    config: PathBuf,
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Output folder for results.json and race.mcap (default runs/<timestamp>/).
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long)]
    quiet: bool,
}

pub fn arena(a: ArenaArgs) -> Result<()> {
    let cfg = RaceConfig::load(&a.config)?;
    let out = a.out.unwrap_or_else(|| run_dir(""));
    let opts = race::arena::ArenaOptions {
        endpoints: Endpoints::from(&a.zenoh),
        out: out.clone(),
        progress: !a.quiet,
        stop: stop_flag()?,
        log: true,
        startup_check: None,
        session: None,
    };
    let results = race::arena::run(&race::arena::Prepared::new(&cfg)?, &opts)?;
    race::results::print_table(&results);
    println!("results: {}", out.join("results.json").display());
    Ok(())
}

/// `paddock router`: a Zenoh router, nothing else (no zenohd needed).
///
/// `paddock race --connect EP` starts one on loopback as the host's gateway
/// to the wider network (see `race::local`).
#[derive(Args)]
pub struct RouterArgs {
    /// --listen (required): e.g. tcp/0.0.0.0:7447; --connect: routers or peers.
    #[command(flatten)]
    zenoh: ZenohArgs,
}

pub fn router(a: RouterArgs) -> Result<()> {
    if a.zenoh.listen.is_empty() {
        bail!("paddock router needs --listen EP");
    }
    let e = Endpoints::from(&a.zenoh)
        .with_mode(SessionMode::Router)
        .for_bulk();
    let _session = wire::session::open(&e)?;
    let stop = stop_flag()?;
    eprintln!(
        "router: listening on {:?}, connected to {:?}",
        a.zenoh.listen, a.zenoh.connect
    );
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(())
}
