//! `paddock bench loop`: the arena's lockstep loop with N real FTG agent
//! processes on loopback, after its floor (a bare Zenoh ping-pong with the
//! same traffic, [`super::pingpong`]) in the same run. `round_trip_us` is from a car's scan publish to
//! its drive's arrival, `policy_us_p50` the agents' own FTG compute per scan
//! (the median of their medians), `ticks_per_second` the whole loop
//! (physics, scans, publish, wait for every car). With `record`, a reference
//! run first, then the same loop with every agent recording to a
//! `paddock trainer` process that trains online, and the ratios. With a
//! [`Beside`] (a `paddock view` process with headless Chromium showing its
//! page, or a subscriber that sleeps 50 ms per sample), runs with and
//! without it, interleaved, and compares medians.

use crate::arena::{self, ArenaOptions};
use crate::config::{CarConfig, Driver, RaceConfig};
use crate::local::Children;
use anyhow::Result;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;
use wire::session::{loopback_endpoint, Endpoints};
use wire::spin::Spin;

#[derive(Debug, Clone)]
pub struct LoopOptions {
    /// The `paddock` binary (agents, trainer).
    pub exe: PathBuf,
    pub agents: usize,
    pub ticks: u64,
    pub track: String,
    /// Also write race.mcap.
    pub log: bool,
    /// What else watches the race.
    pub beside: Option<Beside>,
    /// Through a league router instead of the arena's own port: the arena's
    /// Zenoh config file and each agent's (`--credentials`).
    pub network: Option<Network>,
    /// The agents as threads on the arena's own session
    /// (`--agents-in-process`) instead of as processes.
    pub in_process: bool,
}

/// The Zenoh config files of a loop through a router.
#[derive(Debug, Clone)]
pub struct Network {
    pub arena: PathBuf,
    pub agents: Vec<PathBuf>,
    /// The router's own session, for an arena in the router's process (one
    /// hop to each agent) instead of a client of it from `arena` (two).
    pub router: Option<zenoh::Session>,
}

/// A third party watching the race.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Beside {
    /// `paddock view` on the race, and headless Chromium showing its page.
    Viewer,
    /// A subscriber on `paddock/<race>/**` that sleeps 50 ms per sample.
    SlowReader,
}

impl Beside {
    /// Its processes, killed when dropped.
    fn start(self, exe: &Path, endpoint: &str, race: &str) -> Result<Children> {
        match self {
            Self::Viewer => {
                let addr = format!("127.0.0.1:{}", wire::session::free_port()?);
                let mut children = Children::new();
                let mut view = Command::new(exe);
                crate::local::die_with_parent(&mut view);
                view.args([
                    "view",
                    "--connect",
                    endpoint,
                    "--race",
                    race,
                    "--listen",
                    &addr,
                ]);
                children.push(
                    "viewer",
                    view.stdout(Stdio::null()).stderr(Stdio::null()).spawn()?,
                );
                if std::env::var_os("PADDOCK_BENCH_NO_BROWSER").is_some() {
                    return Ok(children);
                }
                let chrome = ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
                    .into_iter()
                    .find(|c| Path::new(c).exists())
                    .ok_or_else(|| anyhow::anyhow!("bench loop --view needs chromium"))?;
                let profile = super::scratch("loop-chromium");
                let mut browser = Command::new(chrome);
                crate::local::die_with_parent(&mut browser);
                browser
                    .args([
                        "--headless",
                        "--no-sandbox",
                        "--disable-gpu",
                        "--no-first-run",
                    ])
                    .args(["--remote-debugging-port=0", "--window-size=1280,900"])
                    .arg(format!("--user-data-dir={}", profile.display()))
                    .arg(format!("http://{addr}/"));
                children.push(
                    "chromium",
                    browser
                        .stdout(Stdio::null())
                        .stderr(Stdio::null())
                        .spawn()?,
                );
                Ok(children)
            }
            // A process of its own: in this one, its sleeping callback would
            // hold one of the Zenoh runtime's threads that the arena shares.
            Self::SlowReader => {
                let mut children = Children::new();
                let mut reader = Command::new(exe);
                crate::local::die_with_parent(&mut reader);
                reader
                    .args(["bench", "slow-reader", "--connect", endpoint])
                    .args(["--key", &format!("paddock/{race}/**"), "--sleep-ms", "50"]);
                children.push(
                    "slow reader",
                    reader.stdout(Stdio::null()).stderr(Stdio::null()).spawn()?,
                );
                std::thread::sleep(Duration::from_millis(300));
                Ok(children)
            }
        }
    }
}

/// A subscriber on `key` that sleeps `sleep_ms` per sample, until `stop`.
pub fn slow_reader(
    connect: Vec<String>,
    key: &str,
    sleep_ms: u64,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<()> {
    use zenoh::Wait;
    // Zenoh's default transport, as a spectator's: a low-latency link is
    // written to by the publisher's own thread and would hold the arena.
    let session = wire::session::open(&Endpoints::connecting(connect).for_bulk())?;
    let sleep = Duration::from_millis(sleep_ms);
    let _sub = session
        .declare_subscriber(key.to_string())
        .callback(move |_| std::thread::sleep(sleep))
        .wait()
        .map_err(wire::session::zerr)?;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(())
}

#[derive(Debug, Clone, Serialize)]
pub struct BesideLoopBench {
    pub beside: Beside,
    pub rounds: usize,
    /// The medians of the rounds without and with.
    pub reference: LoopBench,
    pub with: LoopBench,
    /// The median of the rounds' ratios (with / without).
    pub ticks_per_second_ratio: f64,
    pub round_trip_p50_ratio: f64,
    pub round_trip_p99_ratio: f64,
    /// Every round's ticks per second, without and with.
    pub ticks_per_second: Vec<(f64, f64)>,
}

/// `rounds` runs without and with `beside`, interleaved; the medians.
pub fn run_beside(o: &LoopOptions, beside: Beside, rounds: usize) -> Result<BesideLoopBench> {
    bounds::Fields::new("").int("rounds", rounds, 1, 100)?;
    let (mut without, mut with) = (Vec::new(), Vec::new());
    for _ in 0..rounds {
        without.push(run(
            &LoopOptions {
                beside: None,
                ..o.clone()
            },
            None,
        )?);
        with.push(run(
            &LoopOptions {
                beside: Some(beside),
                ..o.clone()
            },
            None,
        )?);
    }
    let pairs = without
        .iter()
        .zip(&with)
        .map(|(a, b)| (a.ticks_per_second, b.ticks_per_second))
        .collect();
    let median = |v: &mut Vec<LoopBench>| {
        v.sort_by(|a, b| a.ticks_per_second.total_cmp(&b.ticks_per_second));
        v[v.len() / 2].clone()
    };
    // Each round's pair ran back to back: the median of their ratios is
    // what the machine's drift from round to round disturbs least.
    let mut ratios: Vec<f64> = without
        .iter()
        .zip(&with)
        .map(|(a, b)| b.ticks_per_second / a.ticks_per_second)
        .collect();
    let ratio = wire::stats::percentile(&mut ratios, 0.5);
    let (reference, with) = (median(&mut without), median(&mut with));
    Ok(BesideLoopBench {
        beside,
        rounds,
        ticks_per_second_ratio: ratio,
        round_trip_p50_ratio: with.round_trip_us_p50 / reference.round_trip_us_p50,
        round_trip_p99_ratio: with.round_trip_us_p99 / reference.round_trip_us_p99,
        ticks_per_second: pairs,
        reference,
        with,
    })
}

#[derive(Debug, Clone, Serialize)]
pub struct LoopBench {
    pub agents: usize,
    pub round_trip_us_p50: f64,
    pub round_trip_us_p99: f64,
    pub policy_us_p50: f64,
    pub ticks_per_second: f64,
    pub ticks: u64,
    pub missed_deadlines: u64,
    pub log: bool,
    pub record: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct RecordLoopBench {
    pub reference: LoopBench,
    pub recording: LoopBench,
    pub round_trip_p50_ratio: f64,
    pub round_trip_p99_ratio: f64,
    pub ticks_per_second_ratio: f64,
    pub trainer_samples: u64,
    pub trainer_gaps: u64,
    pub trainer_steps: u64,
}

/// The loop's race name (its keys' `<race>`).
pub const RACE: &str = "benchloop";

/// One lockstep run; with `record`, the agents record to that endpoint.
pub fn run(o: &LoopOptions, record: Option<&str>) -> Result<LoopBench> {
    let f = bounds::Fields::new("");
    f.int("agents", o.agents, 1, crate::config::MAX_CARS)?;
    f.int("ticks", o.ticks, 1, 100_000_000)?;
    let endpoint = loopback_endpoint()?;
    let cfg = RaceConfig {
        name: RACE.into(),
        track: o.track.clone(),
        laps: 1000,
        time_limit: o.ticks as f64 / 100.0,
        cars: (1..=o.agents)
            .map(|i| CarConfig::new(format!("car{i}"), Driver::External))
            .collect(),
        ..RaceConfig::default()
    };
    let prepared = arena::Prepared::new(&cfg)?;
    let _watcher = match o.beside {
        Some(b) => Some(b.start(&o.exe, &endpoint, &cfg.name)?),
        None => None,
    };
    let endpoints = match &o.network {
        Some(n) => Endpoints::default().with_config_file(n.arena.clone()),
        None => Endpoints::new(vec![endpoint.clone()], vec![]),
    };
    let mut session = o.network.as_ref().and_then(|n| n.router.clone());
    let mut threads = agents::launch::InProcess::default();
    if o.in_process {
        anyhow::ensure!(
            o.network.is_none() && record.is_none(),
            "in-process agents race on loopback alone"
        );
        let s = wire::session::open(&endpoints)?;
        for c in &cfg.cars {
            threads.spawn(
                &s,
                agents::Kind::Ftg,
                Default::default(),
                &cfg.name,
                &c.name,
            )?;
        }
        session = Some(s);
    }
    let mut children = Children::new();
    let processes = if o.in_process { &[][..] } else { &cfg.cars[..] };
    for (i, c) in processes.iter().enumerate() {
        let mut cmd = Command::new(&o.exe);
        crate::local::die_with_parent(&mut cmd);
        cmd.args(["agent", "ftg", "--race", &cfg.name, "--car", &c.name]);
        match &o.network {
            Some(n) => cmd.arg("--credentials").arg(&n.agents[i]),
            None => cmd.args(["--connect", &endpoint]),
        };
        if let Some(ep) = record {
            cmd.args(["--record", "--host", "bench", "--join", ep]);
        }
        children.push(
            &c.name,
            cmd.stdout(Stdio::piped()).stderr(Stdio::null()).spawn()?,
        );
    }
    let out = super::scratch("loop");
    let opts = ArenaOptions {
        endpoints,
        out: out.clone(),
        progress: false,
        stop: Default::default(),
        log: o.log,
        startup_check: None,
        session,
    };
    let results = arena::run(&prepared, &opts);
    // Agents stop at the race's end event and print their stats.
    let mut policy: Vec<f64> = children
        .collect_stats(Duration::from_secs(25))
        .into_iter()
        .filter_map(|(_, s)| s.map(|s| s.policy_us_p50))
        .chain(
            threads
                .finish()
                .into_iter()
                .filter_map(|(_, s)| s.map(|s| s.policy_us_p50)),
        )
        .collect();
    let results = results?;
    let _ = std::fs::remove_dir_all(&out);
    let t = results.timing.unwrap_or_default();
    Ok(LoopBench {
        agents: o.agents,
        round_trip_us_p50: t.round_trip_us_p50,
        round_trip_us_p99: t.round_trip_us_p99,
        policy_us_p50: wire::stats::percentile(&mut policy, 0.5),
        ticks_per_second: t.ticks_per_second,
        ticks: t.ticks,
        missed_deadlines: results.cars.iter().map(|c| c.missed_deadlines).sum(),
        log: o.log,
        record: record.is_some(),
    })
}

/// The plain loop beside its floor, measured in the same run.
#[derive(Debug, Clone, Serialize)]
pub struct FloorLoopBench {
    #[serde(flatten)]
    pub run: LoopBench,
    /// A bare Zenoh ping-pong with the loop's payloads and session settings
    /// ([`super::pingpong`]), just before the loop.
    pub ping_pong: super::pingpong::PingPong,
    /// The loop's round trip p50 over (ping-pong p50 + the agents' policy p50).
    pub round_trip_over_floor_p50: f64,
    /// The loop's round trip p99 over the ping-pong's p99.
    pub round_trip_over_ping_pong_p99: f64,
    /// The same ping-pong with the ping side waiting as the arena does
    /// ([`wire::spin::arena_spin`]: spinning before it sleeps as its waits
    /// choose) and the pong side keeping its CPU awake as an agent process
    /// does ([`wire::spin::KeepAwake`]), just after.
    pub ping_pong_spinning: super::pingpong::PingPong,
    /// The loop's round trip p50 over (spinning ping-pong p50 + policy p50):
    /// what the arena and the agent runtime add over Zenoh, waiting alike.
    pub round_trip_over_spinning_floor_p50: f64,
    /// The same loop with the agents as threads on the arena's session
    /// (`--agents-in-process`), just after: no socket, no thread woken.
    pub in_process: LoopBench,
    /// The process loop's round trip p50 over the in-process one's.
    pub round_trip_over_in_process_p50: f64,
}

/// The ping-pong (as many rounds as the loop's ticks), then the loop.
pub fn run_with_floor(o: &LoopOptions) -> Result<FloorLoopBench> {
    let ping_pong =
        super::pingpong::run(&o.exe, o.ticks as usize, Spin::fixed(Duration::ZERO), false)?;
    let spin = wire::spin::arena_spin()?;
    let ping_pong_spinning = super::pingpong::run(&o.exe, o.ticks as usize, spin, true)?;
    let in_process = run(
        &LoopOptions {
            in_process: true,
            ..o.clone()
        },
        None,
    )?;
    let run = run(o, None)?;
    Ok(FloorLoopBench {
        round_trip_over_in_process_p50: run.round_trip_us_p50 / in_process.round_trip_us_p50,
        in_process,
        round_trip_over_floor_p50: run.round_trip_us_p50
            / (ping_pong.round_trip_us_p50 + run.policy_us_p50),
        round_trip_over_ping_pong_p99: run.round_trip_us_p99 / ping_pong.round_trip_us_p99,
        round_trip_over_spinning_floor_p50: run.round_trip_us_p50
            / (ping_pong_spinning.round_trip_us_p50 + run.policy_us_p50),
        run,
        ping_pong,
        ping_pong_spinning,
    })
}

/// The reference run, then the run with recording to a training trainer.
pub fn run_recording(o: &LoopOptions) -> Result<RecordLoopBench> {
    let reference = run(o, None)?;
    let ep = loopback_endpoint()?;
    let dir = super::scratch("loop-trainer");
    let mut trainer = super::spawn_trainer(&o.exe, &ep, &dir, true)?;
    std::thread::sleep(Duration::from_millis(500));
    let recorded = run(o, Some(&ep));
    let status = super::stop_trainer(&mut trainer, &dir);
    let _ = std::fs::remove_dir_all(Path::new(&dir));
    let recording = recorded?;
    Ok(RecordLoopBench {
        round_trip_p50_ratio: recording.round_trip_us_p50 / reference.round_trip_us_p50,
        round_trip_p99_ratio: recording.round_trip_us_p99 / reference.round_trip_us_p99,
        ticks_per_second_ratio: recording.ticks_per_second / reference.ticks_per_second,
        trainer_samples: status.samples,
        trainer_gaps: status.gaps,
        trainer_steps: status.training.steps,
        reference,
        recording,
    })
}
