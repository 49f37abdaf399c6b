//! `paddock collect`: the FTG expert drives each track in-process (no Zenoh)
//! and each run is written as a race log (`DIR/<track>.mcap`, the same
//! topics and encoding as `race.mcap`), the training data of the learned
//! controllers.

use crate::arena_server::{event_json, odom_message, scan_message};
use crate::builtin;
use crate::racelog::RaceLog;
use agents::ftg::{Ftg, FtgConfig};
use anyhow::{bail, Context, Result};
use arena::{CarSpec, Command, Race, RaceSettings};
use clap::Args;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use wire::msgs;

#[derive(Args, Clone)]
pub struct CollectArgs {
    /// Comma-separated tracks (built-in names, map yamls, centerline csvs or track folders).
    #[arg(long, value_delimiter = ',', required = true)]
    pub tracks: Vec<String>,
    #[arg(long, default_value_t = 2)]
    pub laps: u32,
    #[arg(long)]
    pub out: PathBuf,
    /// FTG cars per track (they share the grid).
    #[arg(long, default_value_t = 1)]
    pub cars: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Sim seconds after which a run stops even if the laps are not done.
    #[arg(long, default_value_t = 600.0)]
    pub time_limit: f64,
    #[arg(long)]
    pub quiet: bool,
}

/// What one track's run gave.
#[derive(Debug, Clone, serde::Serialize)]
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

pub fn collect_track(spec: &str, a: &CollectArgs, index: usize) -> Result<Collected> {
    let track = Arc::new(builtin::resolve_track(spec)?);
    let settings = RaceSettings {
        laps: a.laps,
        seed: a.seed.wrapping_add(index as u64),
        time_limit: a.time_limit,
        ..RaceSettings::default()
    };
    let lidar = settings.lidar;
    let dt_ns = (settings.dt * 1e9).round() as u64;
    let specs: Vec<CarSpec> = (0..a.cars)
        .map(|i| CarSpec::new(format!("car{}", i + 1)))
        .collect();
    let names: Vec<String> = specs.iter().map(|s| s.name.clone()).collect();
    let mut race = Race::new(track.clone(), settings, specs)?;
    let file = a.out.join(format!("{}.mcap", track_file_name(spec)));
    let mut log = RaceLog::create(&file, true)?;
    log.write_map(&track)?;
    let mut ftgs: Vec<Ftg> = (0..a.cars)
        .map(|_| Ftg::new(FtgConfig::default()))
        .collect();
    let mut cmds = vec![Command::default(); a.cars];
    while !race.is_over() {
        let stamp = wire::Time::from_tick(race.ticks(), dt_ns);
        let t_ns = stamp.as_nanos();
        for i in 0..a.cars {
            if race.status(i) != arena::race::CarStatus::Racing {
                continue;
            }
            let odom = odom_message(&race, i, stamp);
            log.write(
                &format!("/{}/odom", names[i]),
                msgs::ODOMETRY,
                t_ns,
                &odom.encode(),
            )?;
            let scan = scan_message(&race, &lidar, i, stamp, dt_ns);
            log.write(
                &format!("/{}/scan", names[i]),
                msgs::LASER_SCAN,
                t_ns,
                &scan.encode(),
            )?;
            let out = ftgs[i].compute(&scan.ranges);
            cmds[i] = Command {
                steer: out.steer,
                speed: out.speed,
            };
            let drive = wire::AckermannDriveStamped {
                header: wire::Header {
                    stamp,
                    frame_id: names[i].clone(),
                },
                steering_angle: out.steer as f32,
                speed: out.speed as f32,
                ..Default::default()
            };
            log.write(
                &format!("/{}/drive", names[i]),
                msgs::ACKERMANN_DRIVE_STAMPED,
                t_ns,
                &drive.encode(),
            )?;
        }
        for ev in race.step(&cmds) {
            let (v, _) = event_json(&ev, &names);
            log.write("/events", "json", t_ns, v.to_string().as_bytes())?;
        }
    }
    log.finish()?;
    let results = race.results();
    Ok(Collected {
        track: track.name.clone(),
        file,
        ticks: race.ticks(),
        sim_seconds: race.time(),
        laps: results.iter().map(|r| r.laps).collect(),
        collisions: results.iter().map(|r| r.collisions).collect(),
    })
}

pub fn run(a: CollectArgs) -> Result<Vec<Collected>> {
    if a.laps == 0 || a.cars == 0 {
        bail!("--laps and --cars must be at least 1");
    }
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("{}: cannot create", a.out.display()))?;
    let mut all = Vec::new();
    for (i, t) in a.tracks.iter().enumerate() {
        let c = collect_track(t, &a, i).with_context(|| format!("collecting on {t}"))?;
        if !a.quiet {
            eprintln!(
                "{}: {} ticks ({:.1} s sim), laps {:?}, collisions {:?} -> {}",
                c.track,
                c.ticks,
                c.sim_seconds,
                c.laps,
                c.collisions,
                c.file.display()
            );
        }
        all.push(c);
    }
    std::fs::write(
        a.out.join("collect.json"),
        serde_json::to_string_pretty(&all)?,
    )?;
    Ok(all)
}
