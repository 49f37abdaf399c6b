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
    #[arg(long)]
    laps: Option<u32>,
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
        if let Some(list) = &self.agents {
            cfg.cars = list
                .iter()
                .enumerate()
                .map(|(i, &d)| CarConfig::new(format!("car{}", i + 1), d))
                .collect();
        }
        if let Some(x) = self.noise_std {
            if !(x.is_finite() && x >= 0.0) {
                bail!("--noise-std must be >= 0");
            }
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
            if !(t.is_finite() && t > 0.0) {
                bail!("--time-limit must be > 0");
            }
            cfg.time_limit = t;
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

pub fn race(a: RaceArgs) -> Result<()> {
    let cfg = a.config()?;
    let out = a.out.clone().unwrap_or_else(|| run_dir(""));
    let o = LocalOptions {
        exe: exe()?,
        out: out.clone(),
        port: a.port,
        listen: a.zenoh.listen.clone(),
        connect: a.zenoh.connect.clone(),
        record: a.record,
        host: a.host(),
        quiet: a.quiet,
        stop: stop_flag()?,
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
    };
    let results = race::arena::run(&cfg, &opts)?;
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
