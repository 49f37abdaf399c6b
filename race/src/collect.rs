//! `paddock collect`: the FTG expert drives each track in-process (no
//! Zenoh) and each run is written as a race log (`DIR/<track>.mcap`, the
//! same topics and encoding as `race.mcap`, every scan kept), the training
//! data of the learned controllers; `DIR/collect.json` sums them up.

use crate::config::{CarConfig, Driver, RaceConfig};
use crate::log::RaceLog;
use crate::sim::Sim;
use agents::ftg::{Ftg, FtgConfig};
use anyhow::{Context, Result};
use arena::Command;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Debug, Clone)]
pub struct CollectConfig {
    /// Built-in names, map yamls, centerline csvs or track folders.
    pub tracks: Vec<String>,
    pub laps: u32,
    pub out: PathBuf,
    /// FTG cars per track (they share the grid).
    pub cars: usize,
    pub seed: u64,
    /// Sim seconds after which a run stops even if the laps are not done.
    pub time_limit: f64,
}

impl CollectConfig {
    /// tracks 1 to 100, laps [1, 10000], cars [1, 64], time_limit (0, 1e6] s.
    pub fn validate(&self) -> Result<(), bounds::Invalid> {
        let f = bounds::Fields::new("");
        f.int("tracks", self.tracks.len(), 1, 100)?;
        f.int("laps", self.laps, 1, 10_000)?;
        f.int("cars", self.cars, 1, crate::config::MAX_CARS)?;
        f.positive("time_limit", self.time_limit, 1e6)
    }
}

/// What one track's run gave (a row of `collect.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Collected {
    pub track: String,
    pub file: PathBuf,
    pub ticks: u64,
    pub sim_seconds: f64,
    pub laps: Vec<u32>,
    pub collisions: Vec<u32>,
}

/// A file name for a track spec (its stem for paths).
fn track_file_name(spec: &str) -> String {
    let p = Path::new(spec);
    let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or("track");
    stem.trim_end_matches("_map").replace(
        |c: char| !c.is_ascii_alphanumeric() && c != '_' && c != '-',
        "_",
    )
}

/// FTG drives track `spec` (the `index`-th of the run: its seed offset).
pub fn collect_track(spec: &str, c: &CollectConfig, index: usize) -> Result<Collected> {
    let cfg = RaceConfig {
        track: spec.to_string(),
        laps: c.laps,
        time_limit: c.time_limit,
        seed: c.seed.wrapping_add(index as u64),
        // Training data: every scan FTG saw.
        log: crate::config::LogConfig::FULL,
        cars: (1..=c.cars)
            .map(|i| CarConfig::new(format!("car{i}"), Driver::Ftg))
            .collect(),
        ..RaceConfig::default()
    };
    let track = Arc::new(arena::resolve_track(spec)?);
    let file = c.out.join(format!("{}.mcap", track_file_name(spec)));
    let mut sim = Sim::new(&cfg, track, RaceLog::create(&file)?)?.without_places();
    let mut ftgs: Vec<Ftg> = (0..c.cars)
        .map(|_| Ftg::new(FtgConfig::default()))
        .collect();
    let mut commands = vec![Command::default(); c.cars];
    while !sim.race.is_over() {
        let stamp = sim.stamp();
        for i in 0..c.cars {
            if !sim.racing(i) {
                continue;
            }
            let o = sim.observe(i)?;
            let drive = ftgs[i].compute(&o.scan.ranges).drive();
            commands[i] = crate::messages::command(drive);
            let msg = wire::AckermannDriveStamped::new(stamp, &sim.names[i], drive);
            sim.log_drive(i, &msg.encode())?;
        }
        sim.step(&commands)?;
    }
    let track_name = sim.track.name.clone();
    let race = sim.finish()?;
    let results = race.results();
    Ok(Collected {
        track: track_name,
        file,
        ticks: race.ticks(),
        sim_seconds: race.time(),
        laps: results.iter().map(|r| r.laps).collect(),
        collisions: results.iter().map(|r| r.collisions).collect(),
    })
}

/// Collects on every track; writes `collect.json`.
pub fn collect(c: &CollectConfig, quiet: bool) -> Result<Vec<Collected>> {
    c.validate()?;
    std::fs::create_dir_all(&c.out)
        .with_context(|| format!("{}: cannot create", c.out.display()))?;
    let mut all = Vec::new();
    for (i, t) in c.tracks.iter().enumerate() {
        let r = collect_track(t, c, i).with_context(|| format!("collecting on {t}"))?;
        if !quiet {
            eprintln!(
                "{}: {} ticks ({:.1} s sim), laps {:?}, collisions {:?} -> {}",
                r.track,
                r.ticks,
                r.sim_seconds,
                r.laps,
                r.collisions,
                r.file.display()
            );
        }
        all.push(r);
    }
    wire::json::write_file(&c.out.join("collect.json"), &all)?;
    Ok(all)
}
