//! `paddock bench ...`: speed measurements printed as JSON.

use crate::builtin;
use crate::sim::{demo_driver, scripted_commands};
use anyhow::{bail, Result};
use arena::pursuit::PurePursuit;
use arena::{CarSpec, Command, Lidar, LidarConfig, Race, RaceSettings};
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
    let lidar = Lidar::new(lidar_cfg);
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
    let mut scan_buf = Vec::with_capacity(a.beams);
    let mut cmds = vec![Command::default(); a.cars];
    let mut step_us = Vec::with_capacity(a.steps);
    let mut scan_us = Vec::with_capacity(a.steps);
    let mut loop_time = 0.0;
    for _ in 0..a.steps {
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

#[derive(Args)]
pub struct LoopBenchArgs {
    /// FTG agent processes (one car each).
    #[arg(long, default_value_t = 1)]
    agents: usize,
    /// Lockstep ticks to run.
    #[arg(long, default_value_t = 3000)]
    ticks: u64,
    /// Built-in track name, map yaml, centerline csv or track folder.
    #[arg(long, default_value = builtin::DEFAULT_TRACK)]
    track: String,
    /// Also write race.mcap (off: the loop alone is timed).
    #[arg(long)]
    log: bool,
}

/// The arena's lockstep loop with N real FTG agent processes on loopback:
/// `round_trip_us` is from a car's scan publish to its drive's arrival,
/// `policy_us_p50` the agents' own FTG compute per scan (the median of
/// their medians), `ticks_per_second` the whole loop (physics, scans,
/// publish, wait for every car).
pub fn lockstep_loop(a: LoopBenchArgs) -> Result<()> {
    use crate::arena_server::{self, ArenaOptions};
    use crate::race_config::{CarConfig, RaceConfig};
    use std::process::{Command as Proc, Stdio};
    if a.agents == 0 || a.ticks == 0 {
        bail!("--agents and --ticks must be at least 1");
    }
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let cfg = RaceConfig {
        name: "benchloop".into(),
        track: a.track.clone(),
        laps: 1000,
        time_limit: a.ticks as f64 / 100.0,
        cars: (1..=a.agents)
            .map(|i| CarConfig {
                name: format!("car{i}"),
                agent: "external".into(),
                params: Default::default(),
                vehicle: Default::default(),
            })
            .collect(),
        ..RaceConfig::default()
    };
    let exe = std::env::current_exe()?;
    let mut children = Vec::new();
    for c in &cfg.cars {
        children.push(
            Proc::new(&exe)
                .args([
                    "agent",
                    "ftg",
                    "--race",
                    &cfg.name,
                    "--car",
                    &c.name,
                    "--connect",
                    &endpoint,
                ])
                .stdout(Stdio::piped())
                .stderr(Stdio::null())
                .spawn()?,
        );
    }
    let out = std::env::temp_dir().join(format!("paddock-bench-loop-{}", std::process::id()));
    let opts = ArenaOptions {
        endpoints: agents::session::Endpoints {
            listen: vec![endpoint],
            connect: vec![],
            mode: None,
        },
        out: out.clone(),
        progress: false,
        stop: Default::default(),
        log: a.log,
    };
    let results = arena_server::run(&cfg, &opts);
    let mut policy = Vec::new();
    for mut c in children {
        // Agents stop at the race's end event and print their stats.
        let start = Instant::now();
        while c.try_wait()?.is_none() && start.elapsed().as_secs() < 10 {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let _ = c.kill();
        let o = c.wait_with_output()?;
        if let Ok(v) = serde_json::from_slice::<serde_json::Value>(&o.stdout) {
            policy.extend(v["policy_us_p50"].as_f64());
        }
    }
    let results = results?;
    let _ = std::fs::remove_dir_all(&out);
    let t = &results["timing"];
    let missed: u64 = results["cars"]
        .as_array()
        .map(|v| {
            v.iter()
                .filter_map(|c| c["missed_deadlines"].as_u64())
                .sum()
        })
        .unwrap_or(0);
    println!(
        "{}",
        serde_json::json!({
            "agents": a.agents,
            "round_trip_us_p50": t["round_trip_us_p50"],
            "round_trip_us_p99": t["round_trip_us_p99"],
            "policy_us_p50": percentile(&mut policy, 0.5),
            "ticks_per_second": t["ticks_per_second"],
            "ticks": t["ticks"],
            "missed_deadlines": missed,
            "log": a.log,
        })
    );
    Ok(())
}
