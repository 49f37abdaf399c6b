//! `paddock bench sim`: steps a race of scripted cars on one thread (the
//! cars' scans on `--threads`).
//! `steps_per_second` is race ticks (physics, collisions, laps and every
//! car's scan) plus the drivers, per wall second; `step_us_p50` the median
//! tick; `scan_us_p50` the median of one car's scan timed on its own at each
//! tick's pose, and `cast_us_p50` its walls' exact ranges alone (no noise).
//! `gym_scan_us_p50` is f1tenth_gym's own ray marching (its algorithm as
//! `arena::gym_scan` ports it, f64, no noise) at every tenth tick's pose,
//! timed after the race: a reference in the same run, so that
//! `cast_over_gym_scan` compares across runs on a host whose speed moves.

use crate::demo::{demo_driver, scripted_commands};
use anyhow::Result;
use arena::pursuit::PurePursuit;
use arena::{CarSpec, Command, Lidar, LidarConfig, Race, RaceSettings};
use serde::Serialize;
use std::sync::Arc;
use std::time::Instant;
use wire::stats::percentile;

#[derive(Debug, Serialize)]
pub struct SimBench {
    pub cars: usize,
    /// Threads the cars' scans were spread over.
    pub threads: usize,
    pub steps_per_second: f64,
    pub scan_us_p50: f64,
    /// The walls' exact ranges alone (no noise, no cars) at the same poses.
    pub cast_us_p50: f64,
    /// f1tenth_gym's scan (`arena::gym_scan`) at every tenth tick's pose.
    pub gym_scan_us_p50: f64,
    /// `cast_us_p50 / gym_scan_us_p50`.
    pub cast_over_gym_scan: f64,
    pub step_us_p50: f64,
    pub beams: usize,
    pub track: String,
    pub sim_seconds: f64,
    pub collisions: u32,
}

pub fn run(
    track: &str,
    cars: usize,
    steps: usize,
    beams: usize,
    threads: usize,
) -> Result<SimBench> {
    let f = bounds::Fields::new("");
    f.int("cars", cars, 1, crate::config::MAX_CARS)?;
    f.int("steps", steps, 1, 1_000_000_000)?;
    let lidar_cfg = LidarConfig {
        beams,
        ..LidarConfig::default()
    };
    lidar_cfg.validate(&f)?;
    let track = Arc::new(arena::resolve_track(track)?);
    let settings = RaceSettings {
        laps: 1000,
        time_limit: 1e9,
        lidar: lidar_cfg,
        ..RaceSettings::default()
    };
    let specs = (0..cars)
        .map(|i| CarSpec::new(format!("car{}", i + 1)))
        .collect();
    f.int("threads", threads, 1, 64)?;
    let mut race = Race::new(track.clone(), settings, specs)?;
    race.set_scan_threads(threads).map_err(anyhow::Error::msg)?;
    let drivers: Vec<PurePursuit> = (0..cars).map(demo_driver).collect();
    let lidar = Lidar::new(lidar_cfg);
    let mut rng = <arena::ScanRng as rand::SeedableRng>::seed_from_u64(1);
    let mut scan_buf = Vec::with_capacity(beams);
    let mut cmds = vec![Command::default(); cars];
    let mut step_us = Vec::with_capacity(steps);
    let mut scan_us = Vec::with_capacity(steps);
    let mut cast_us = Vec::with_capacity(steps);
    let gym = arena::gym_scan::GymScan::new(&track.map);
    let mut gym_buf = Vec::with_capacity(beams);
    let mut gym_poses = Vec::with_capacity(steps / 10 + 1);
    let mut gym_us = Vec::with_capacity(steps / 10 + 1);
    let mut loop_time = 0.0;
    for step in 0..steps {
        let t0 = Instant::now();
        scripted_commands(&race, &drivers, &mut cmds);
        let t1 = Instant::now();
        race.step(&cmds);
        let t2 = Instant::now();
        loop_time += (t2 - t0).as_secs_f64();
        step_us.push((t2 - t1).as_secs_f64() * 1e6);
        let st = race.state(0);
        let t3 = Instant::now();
        lidar.scan(
            &track.map,
            [st.x, st.y, st.yaw],
            &[],
            &mut rng,
            &mut scan_buf,
        );
        scan_us.push(t3.elapsed().as_secs_f64() * 1e6);
        let t4 = Instant::now();
        lidar.cast_walls(&track.map, [st.x, st.y, st.yaw], &mut scan_buf);
        cast_us.push(t4.elapsed().as_secs_f64() * 1e6);
        if step % 10 == 0 {
            gym_poses.push([st.x, st.y, st.yaw]);
        }
    }
    // After the race, so that its field (eight bytes a cell) does not
    // crowd the caster's out of the caches between the race's ticks.
    for &pose in &gym_poses {
        let t5 = Instant::now();
        gym.scan(
            pose,
            beams,
            lidar_cfg.fov,
            lidar_cfg.max_range,
            &mut gym_buf,
        );
        gym_us.push(t5.elapsed().as_secs_f64() * 1e6);
    }
    let cast_us_p50 = percentile(&mut cast_us, 0.5);
    let gym_scan_us_p50 = percentile(&mut gym_us, 0.5);
    Ok(SimBench {
        cars,
        threads,
        steps_per_second: steps as f64 / loop_time,
        scan_us_p50: percentile(&mut scan_us, 0.5),
        cast_us_p50,
        gym_scan_us_p50,
        cast_over_gym_scan: cast_us_p50 / gym_scan_us_p50,
        step_us_p50: percentile(&mut step_us, 0.5),
        beams,
        track: track.name.clone(),
        sim_seconds: race.time(),
        collisions: race.results().iter().map(|r| r.collisions).sum(),
    })
}
