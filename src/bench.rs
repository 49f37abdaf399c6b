//! `paddock bench ...`: speed measurements printed as JSON.

use crate::{builtin, sim::demo_driver};
use anyhow::{bail, Result};
use arena::pursuit::PurePursuit;
use arena::{CarSpec, Command, Lidar, LidarConfig, Race, RaceSettings, VehicleParams};
use clap::Args;
use std::sync::Arc;
use std::time::Instant;

#[derive(Args)]
pub struct SimBenchArgs {
    /// Built-in track name, map yaml, centerline csv or track folder.
    #[arg(long)]
    track: String,
    #[arg(long, default_value_t = 1)]
    cars: usize,
    #[arg(long, default_value_t = 10000)]
    steps: usize,
    #[arg(long, default_value_t = 1080)]
    beams: usize,
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Steps a race of `cars` scripted cars on one thread: `steps_per_second` is
/// race ticks (physics, collisions, laps and every car's scan) plus the
/// drivers, per wall second; `step_us_p50` the median tick; `scan_us_p50` the
/// median of one car's scan timed on its own at each tick's pose.
pub fn sim(a: SimBenchArgs) -> Result<()> {
    if a.cars == 0 || a.steps == 0 || a.beams == 0 {
        bail!("--cars, --steps and --beams must be at least 1");
    }
    let track = Arc::new(builtin::resolve_track(&a.track)?);
    let lidar_cfg = LidarConfig {
        beams: a.beams,
        ..LidarConfig::default()
    };
    let settings = RaceSettings {
        laps: 1000,
        time_limit: 1e9,
        lidar: lidar_cfg,
        ..RaceSettings::default()
    };
    let specs = (0..a.cars)
        .map(|i| CarSpec::new(format!("car{}", i + 1)))
        .collect();
    let mut race = Race::new(track.clone(), settings, specs)?;
    let drivers: Vec<PurePursuit> = (0..a.cars).map(demo_driver).collect();
    let params = VehicleParams::default();
    let lidar = Lidar::new(lidar_cfg);
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
    let mut scan_buf = Vec::with_capacity(a.beams);
    let mut cmds = vec![Command::default(); a.cars];
    let mut step_us = Vec::with_capacity(a.steps);
    let mut scan_us = Vec::with_capacity(a.steps);
    let mut loop_time = 0.0;
    for _ in 0..a.steps {
        let t0 = Instant::now();
        for (i, cmd) in cmds.iter_mut().enumerate() {
            let st = race.state(i);
            let s = track
                .centerline
                .project_near(st.x, st.y, race.segment(i), 8, 3.0)
                .s;
            *cmd = drivers[i].command(&track.centerline, &params, &st, s);
        }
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
    }
    let collisions: u32 = race.results().iter().map(|r| r.collisions).sum();
    println!(
        "{}",
        serde_json::json!({
            "cars": a.cars,
            "steps_per_second": a.steps as f64 / loop_time,
            "scan_us_p50": percentile(&mut scan_us, 0.5),
            "step_us_p50": percentile(&mut step_us, 0.5),
            "beams": a.beams,
            "track": track.name,
            "sim_seconds": race.time(),
            "collisions": collisions,
        })
    );
    Ok(())
}
