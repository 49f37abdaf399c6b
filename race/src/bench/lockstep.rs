//! `paddock bench loop`: the arena's lockstep loop with N real FTG agent
//! processes on loopback. `round_trip_us` is from a car's scan publish to
//! its drive's arrival, `policy_us_p50` the agents' own FTG compute per scan
//! (the median of their medians), `ticks_per_second` the whole loop
//! (physics, scans, publish, wait for every car). With `record`, a reference
//! run first, then the same loop with every agent recording to a
//! `paddock trainer` process that trains online, and the ratios.

use crate::arena::{self, ArenaOptions};
use crate::config::{CarConfig, Driver, RaceConfig};
use crate::local::Children;
use anyhow::{bail, Result};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;
use wire::session::{loopback_endpoint, Endpoints};

#[derive(Debug, Clone)]
pub struct LoopOptions {
    /// The `paddock` binary (agents, trainer).
    pub exe: PathBuf,
    pub agents: usize,
    pub ticks: u64,
    pub track: String,
    /// Also write race.mcap.
    pub log: bool,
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

/// One lockstep run; with `record`, the agents record to that endpoint.
pub fn run(o: &LoopOptions, record: Option<&str>) -> Result<LoopBench> {
    if o.agents == 0 || o.ticks == 0 {
        bail!("--agents and --ticks must be at least 1");
    }
    let endpoint = loopback_endpoint()?;
    let cfg = RaceConfig {
        name: "benchloop".into(),
        track: o.track.clone(),
        laps: 1000,
        time_limit: o.ticks as f64 / 100.0,
        cars: (1..=o.agents)
            .map(|i| CarConfig::new(format!("car{i}"), Driver::External))
            .collect(),
        ..RaceConfig::default()
    };
    let mut children = Children::new();
    for c in &cfg.cars {
        let mut cmd = Command::new(&o.exe);
        cmd.args(["agent", "ftg", "--race", &cfg.name, "--car", &c.name]);
        cmd.args(["--connect", &endpoint]);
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
        endpoints: Endpoints::new(vec![endpoint], vec![]),
        out: out.clone(),
        progress: false,
        stop: Default::default(),
        log: o.log,
    };
    let results = arena::run(&cfg, &opts);
    // Agents stop at the race's end event and print their stats.
    let mut policy: Vec<f64> = children
        .collect_stats(Duration::from_secs(25))
        .into_iter()
        .filter_map(|(_, s)| s.map(|s| s.policy_us_p50))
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
