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
    /// Also run the loop with every agent recording to a `paddock trainer`
    /// process that trains online, after a reference run without; prints
    /// both and their ratios.
    #[arg(long)]
    record: bool,
}

/// The arena's lockstep loop with N real FTG agent processes on loopback:
/// `round_trip_us` is from a car's scan publish to its drive's arrival,
/// `policy_us_p50` the agents' own FTG compute per scan (the median of
/// their medians), `ticks_per_second` the whole loop (physics, scans,
/// publish, wait for every car).
pub fn lockstep_loop(a: LoopBenchArgs) -> Result<()> {
    if !a.record {
        println!("{}", loop_once(&a, None)?);
        return Ok(());
    }
    let reference = loop_once(&a, None)?;
    // A trainer, training online, that the agents record to.
    let ep = crate::race_cmd::loopback_endpoint()?;
    let dir =
        std::env::temp_dir().join(format!("paddock-bench-loop-trainer-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut trainer = spawn_trainer(&ep, &dir, true)?;
    std::thread::sleep(std::time::Duration::from_millis(500));
    let recorded = loop_once(&a, Some(&ep));
    let status = stop_trainer(&mut trainer, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    let recorded = recorded?;
    let ratio = |k: &str| {
        recorded[k].as_f64().unwrap_or(f64::NAN) / reference[k].as_f64().unwrap_or(f64::NAN)
    };
    println!(
        "{}",
        serde_json::json!({
            "reference": reference,
            "recording": recorded,
            "round_trip_p50_ratio": ratio("round_trip_us_p50"),
            "round_trip_p99_ratio": ratio("round_trip_us_p99"),
            "ticks_per_second_ratio": ratio("ticks_per_second"),
            "trainer_samples": status["samples"],
            "trainer_gaps": status["gaps"],
            "trainer_steps": status["training"]["steps"],
        })
    );
    Ok(())
}

/// Starts a quiet `paddock trainer --model pinp` child listening on `ep`,
/// writing to `dir`; `train`: online training on.
fn spawn_trainer(ep: &str, dir: &std::path::Path, train: bool) -> Result<std::process::Child> {
    let mut cmd = std::process::Command::new(std::env::current_exe()?);
    cmd.args([
        "trainer", "--model", "pinp", "--listen", ep, "--quiet", "--out",
    ])
    .arg(dir)
    .stdout(std::process::Stdio::null())
    .stderr(std::process::Stdio::null());
    if !train {
        cmd.arg("--no-train");
    }
    Ok(cmd.spawn()?)
}

/// Stops a `paddock trainer` child with SIGINT (it saves and writes its
/// final status) and returns that status (null if unreadable).
fn stop_trainer(child: &mut std::process::Child, dir: &std::path::Path) -> serde_json::Value {
    let _ = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
    let _ = child.wait();
    std::fs::read(dir.join("status.json"))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default()
}

/// One lockstep run; with `record`, the agents record to that endpoint.
fn loop_once(a: &LoopBenchArgs, record: Option<&str>) -> Result<serde_json::Value> {
    use crate::arena_server::{self, ArenaOptions};
    use crate::race_config::{CarConfig, RaceConfig};
    use std::process::{Command as Proc, Stdio};
    if a.agents == 0 || a.ticks == 0 {
        bail!("--agents and --ticks must be at least 1");
    }
    let endpoint = crate::race_cmd::loopback_endpoint()?;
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
        let mut cmd = Proc::new(&exe);
        cmd.args([
            "agent",
            "ftg",
            "--race",
            &cfg.name,
            "--car",
            &c.name,
            "--connect",
            &endpoint,
        ]);
        if let Some(ep) = record {
            cmd.args(["--record", "--host", "bench", "--join", ep]);
        }
        children.push(cmd.stdout(Stdio::piped()).stderr(Stdio::null()).spawn()?);
    }
    let out = std::env::temp_dir().join(format!("paddock-bench-loop-{}", std::process::id()));
    let opts = ArenaOptions {
        endpoints: agents::session::Endpoints {
            listen: vec![endpoint],
            connect: vec![],
            mode: None,
            bulk: false,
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
        while c.try_wait()?.is_none() && start.elapsed().as_secs() < 25 {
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
    Ok(serde_json::json!({
        "agents": a.agents,
        "round_trip_us_p50": t["round_trip_us_p50"],
        "round_trip_us_p99": t["round_trip_us_p99"],
        "policy_us_p50": percentile(&mut policy, 0.5),
        "ticks_per_second": t["ticks_per_second"],
        "ticks": t["ticks"],
        "missed_deadlines": missed,
        "log": a.log,
        "record": record.is_some(),
    }))
}

#[derive(Args)]
pub struct PolicyBenchArgs {
    /// ftg, pinp, attnp or resmlp.
    #[arg(long)]
    kind: String,
    /// Time the policy with the CBF filter.
    #[arg(long)]
    cbf: bool,
    /// Weights (default: a freshly initialised model of the published size).
    #[arg(long)]
    weights: Option<std::path::PathBuf>,
    #[arg(long)]
    prior_weights: Option<std::path::PathBuf>,
    #[arg(long, default_value_t = 2000)]
    ticks: usize,
    /// Track the simulated scans come from (FTG drives it).
    #[arg(long, default_value = builtin::DEFAULT_TRACK)]
    track: String,
    /// CBF parameters as JSON (e.g. {"solver": "clarabel"}).
    #[arg(long)]
    cbf_params: Option<String>,
}

/// Scans and odometry of one FTG car driving `track` for `ticks` ticks.
pub fn simulated_observations(
    track: &str,
    ticks: usize,
) -> Result<Vec<(wire::LaserScan, wire::Odometry)>> {
    let track = Arc::new(builtin::resolve_track(track)?);
    let settings = RaceSettings {
        laps: 1000,
        time_limit: 1e9,
        ..RaceSettings::default()
    };
    let lidar = settings.lidar;
    let mut race = Race::new(track, settings, vec![CarSpec::new("car1")])?;
    let mut ftg = agents::ftg::Ftg::new(Default::default());
    let dt_ns = 10_000_000;
    let mut obs = Vec::with_capacity(ticks);
    for t in 0..ticks as u64 {
        let stamp = wire::Time::from_tick(t, dt_ns);
        let scan = crate::arena_server::scan_message(&race, &lidar, 0, stamp, dt_ns);
        let odom = crate::arena_server::odom_message(&race, 0, stamp);
        let out = ftg.compute(&scan.ranges);
        obs.push((scan, odom));
        race.step(&[Command {
            steer: out.steer,
            speed: out.speed,
        }]);
    }
    Ok(obs)
}

/// Per-tick compute of a policy (preprocess + prior + network + CBF) on
/// simulated scans, one thread, batch 1; and the CBF alone, closed form and
/// clarabel, on the same scans.
pub fn policy(a: PolicyBenchArgs) -> Result<()> {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    if a.ticks == 0 {
        bail!("--ticks must be at least 1");
    }
    let obs = simulated_observations(&a.track, a.ticks)?;
    let mut tmp = None;
    let weights = match (&a.weights, a.kind.as_str()) {
        (Some(w), _) => Some(w.clone()),
        (None, "ftg") => None,
        (None, k) => {
            let kind: agents::models::ModelKind = k.parse().map_err(anyhow::Error::msg)?;
            let m = agents::models::Model::new(agents::models::ModelConfig::new(kind))?;
            let p = std::env::temp_dir()
                .join(format!("paddock-bench-{}.safetensors", std::process::id()));
            m.save(&p)?;
            tmp = Some(p.clone());
            Some(p)
        }
    };
    let args = crate::agent_cmd::PolicyArgs {
        weights: weights.clone(),
        prior_weights: a.prior_weights.clone(),
        cbf: a.cbf,
        cbf_params: a.cbf_params.clone(),
        ..Default::default()
    };
    let mut policy = crate::agent_cmd::build_policy(&a.kind, &args);
    if let Some(p) = tmp {
        std::fs::remove_file(p).ok();
    }
    let policy = policy.as_mut().map_err(|e| anyhow::anyhow!("{e:#}"))?;
    let mut times = Vec::with_capacity(obs.len());
    for (scan, odom) in &obs {
        let o = agents::Observation {
            scan,
            odom: Some(odom),
        };
        let t0 = Instant::now();
        let d = agents::runtime::decide(policy.as_mut(), &o);
        times.push(t0.elapsed().as_secs_f64() * 1e6);
        std::hint::black_box(d);
    }
    // The CBF alone, on FTG's steering for the same scans.
    let cbf_times = |solver: agents::cbf::CbfSolver| {
        let mut cbf = agents::cbf::Cbf::new(agents::cbf::CbfConfig {
            solver,
            ..Default::default()
        });
        let mut ftg = agents::ftg::Ftg::new(Default::default());
        let mut t = Vec::with_capacity(obs.len());
        for (scan, odom) in &obs {
            let raw = ftg.compute(&scan.ranges).steer;
            let t0 = Instant::now();
            let f = cbf.filter(
                &scan.ranges,
                scan.angle_min,
                scan.angle_increment,
                odom.linear[0],
                raw,
            );
            t.push(t0.elapsed().as_secs_f64() * 1e6);
            std::hint::black_box(f);
        }
        (percentile(&mut t, 0.5), cbf.changed)
    };
    let (cf_us, cf_changed) = cbf_times(agents::cbf::CbfSolver::ClosedForm);
    let (cl_us, cl_changed) = cbf_times(agents::cbf::CbfSolver::Clarabel);
    let report = policy.report();
    println!(
        "{}",
        serde_json::json!({
            "kind": a.kind,
            "cbf": a.cbf,
            "us_p50": percentile(&mut times, 0.5),
            "us_p99": percentile(&mut times, 0.99),
            "ticks": obs.len(),
            "threads": 1,
            "weights": weights.map(|w| w.display().to_string()).unwrap_or_else(|| if a.kind == "ftg" { "none".into() } else { "fresh init".into() }),
            "cbf_closed_form_us_p50": cf_us,
            "cbf_clarabel_us_p50": cl_us,
            "cbf_changed": {"closed_form": cf_changed, "clarabel": cl_changed},
            "policy": report,
        })
    );
    Ok(())
}

#[derive(Args)]
pub struct IngestBenchArgs {
    /// Samples to send in all.
    #[arg(long, default_value_t = 200_000)]
    samples: u64,
    /// Distance bins per sample.
    #[arg(long, default_value_t = 256)]
    bins: u32,
    /// Streams sending at once.
    #[arg(long, default_value_t = 4)]
    streams: usize,
    /// Samples per batch.
    #[arg(long, default_value_t = 50)]
    batch: usize,
    /// Train online while ingesting (default: collection only).
    #[arg(long)]
    train: bool,
}

/// Batches of `bins`-bin samples shaped like real ones (bins in [0, 1]).
fn bench_batches(a: &IngestBenchArgs) -> Vec<wire::SampleBatch> {
    let per_stream = a.samples / a.streams as u64;
    let mut out = Vec::new();
    let mut x: u32 = 12345;
    let mut row = vec![0f32; a.bins as usize];
    for s in 0..a.streams {
        let stream = format!("bench/ingest/car{s}");
        let mut seq = 0;
        while seq < per_stream {
            let n = (a.batch as u64).min(per_stream - seq);
            let mut b = wire::SampleBatch::new(&stream, "paper", a.bins, seq);
            for k in 0..n {
                for v in row.iter_mut() {
                    x = x.wrapping_mul(1664525).wrapping_add(1013904223);
                    *v = (x >> 8) as f32 / 16_777_216.0;
                }
                let t = (seq + k) * 10_000_000;
                b.push(t, &row, 3.0, 0.1, 0.2, 0.8, 0.05, 0.05, 4.0);
            }
            seq += n;
            out.push(b);
        }
    }
    out
}

/// Sends the batches as fast as the link takes them (congestion control
/// Block: the receiver's pace sets the rate).
fn send_all(session: &zenoh::Session, batches: &[Vec<u8>], streams: &[String]) -> Result<()> {
    use zenoh::Wait;
    let pubs: Vec<_> = streams
        .iter()
        .map(|s| {
            session
                .declare_publisher(wire::keys::samples_of_stream(s).expect("valid"))
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait()
                .map_err(agents::runtime::zerr)
        })
        .collect::<Result<_>>()?;
    let per = batches.len() / streams.len().max(1);
    for (i, b) in batches.iter().enumerate() {
        let p = &pubs[(i / per.max(1)).min(pubs.len() - 1)];
        p.put(b.clone()).wait().map_err(agents::runtime::zerr)?;
    }
    Ok(())
}

/// Trainer ingest over loopback: the reference is a bare Zenoh subscriber in
/// another session that only counts what it gets; then a `paddock trainer`
/// process (collection only unless --train) takes the same batches into its
/// dataset, timed until its acknowledgements (flushed to disk) cover them all.
pub fn ingest(a: IngestBenchArgs) -> Result<()> {
    use std::sync::atomic::{AtomicU64, Ordering};
    use zenoh::Wait;
    anyhow::ensure!(
        a.streams > 0 && a.batch > 0 && a.samples >= a.streams as u64,
        "need --streams, --batch >= 1 and --samples >= --streams"
    );
    let batches = bench_batches(&a);
    let total: u64 = batches.iter().map(|b| b.len() as u64).sum();
    let streams: Vec<String> = (0..a.streams)
        .map(|s| format!("bench/ingest/car{s}"))
        .collect();
    let encoded: Vec<Vec<u8>> = batches.iter().map(|b| b.encode()).collect();
    let bytes: usize = encoded.iter().map(|b| b.len()).sum();
    let bulk = |listen: Vec<String>, connect: Vec<String>| agents::session::Endpoints {
        listen,
        connect,
        mode: None,
        bulk: true,
    };

    // Reference: a subscriber that counts.
    let ep = crate::race_cmd::loopback_endpoint()?;
    let rx = agents::session::open(&bulk(vec![ep.clone()], vec![]))?;
    let got = Arc::new(AtomicU64::new(0));
    let g = got.clone();
    let _sub = rx
        .declare_subscriber(wire::keys::SAMPLES_ALL)
        .callback(move |s| {
            if let Ok(b) = wire::SampleBatch::decode(&s.payload().to_bytes()) {
                g.fetch_add(b.len() as u64, Ordering::Relaxed);
            }
        })
        .wait()
        .map_err(agents::runtime::zerr)?;
    let tx = agents::session::open(&bulk(vec![], vec![ep]))?;
    std::thread::sleep(std::time::Duration::from_millis(500));
    let t0 = Instant::now();
    send_all(&tx, &encoded, &streams)?;
    while got.load(Ordering::Relaxed) < total && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    let ref_s = t0.elapsed().as_secs_f64();
    let ref_got = got.load(Ordering::Relaxed);
    drop(_sub);
    drop(tx);
    drop(rx);

    // The trainer.
    let ep = crate::race_cmd::loopback_endpoint()?;
    let dir = std::env::temp_dir().join(format!("paddock-bench-ingest-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut child = spawn_trainer(&ep, &dir, a.train)?;
    let tx = agents::session::open(&bulk(vec![], vec![ep]))?;
    // Wait for the trainer to answer.
    let alive = |tx: &zenoh::Session| -> bool {
        tx.get(wire::keys::acks(&streams[0]))
            .timeout(std::time::Duration::from_millis(500))
            .wait()
            .ok()
            .and_then(|r| r.recv().ok())
            .is_some()
    };
    let w0 = Instant::now();
    while !alive(&tx) {
        anyhow::ensure!(w0.elapsed().as_secs() < 30, "the trainer did not answer");
    }
    let t0 = Instant::now();
    send_all(&tx, &encoded, &streams)?;
    let held = |tx: &zenoh::Session| -> u64 {
        let mut n = 0;
        for s in &streams {
            if let Some(r) = tx
                .get(wire::keys::acks(s))
                .timeout(std::time::Duration::from_millis(500))
                .wait()
                .ok()
                .and_then(|r| r.recv().ok())
            {
                if let Ok(s) = r.result() {
                    if let Ok(acks) =
                        serde_json::from_slice::<agents::record::Acks>(&s.payload().to_bytes())
                    {
                        n += acks.ranges.iter().map(|r| r[1] - r[0]).sum::<u64>();
                    }
                }
            }
        }
        n
    };
    let mut have = 0;
    while t0.elapsed().as_secs() < 120 {
        have = held(&tx);
        if have >= total {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let s = t0.elapsed().as_secs_f64();
    let status = stop_trainer(&mut child, &dir);
    let disk: u64 = trainer::ingest::shards(&dir.join("data"))?
        .iter()
        .filter_map(|(_, p)| std::fs::metadata(p).ok().map(|m| m.len()))
        .sum();
    let _ = std::fs::remove_dir_all(&dir);
    println!(
        "{}",
        serde_json::json!({
            "samples": total, "bins": a.bins, "streams": a.streams, "batch": a.batch,
            "message_bytes": bytes / encoded.len().max(1),
            "reference_subscriber_samples_per_second": ref_got as f64 / ref_s,
            "trainer_samples_per_second": have as f64 / s,
            "trainer_over_reference": (have as f64 / s) / (ref_got as f64 / ref_s),
            "trainer_mb_per_second": bytes as f64 / s / 1e6 * (have as f64 / total as f64),
            "held": have, "gaps": status["gaps"], "duplicates": status["duplicates"],
            "training": a.train, "steps": status["training"]["steps"],
            "dataset_bytes": disk,
        })
    );
    Ok(())
}
