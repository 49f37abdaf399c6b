//! `paddock sim ...`, `paddock track ...`, `paddock bench ...`.

use crate::agent_cmd::PolicyArgs;
use crate::common::{choice, exe, run_dir, stop_flag};
use anyhow::{bail, Context, Result};
use arena::{Integrator, Lidar, LidarConfig, OccupancyMap, State, Vehicle, VehicleParams};
use clap::Args;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct ScanArgs {
    /// Map yaml (or a centerline csv, or a built-in track name).
    #[arg(long)]
    map: String,
    /// Sensor pose X,Y,YAW.
    #[arg(
        long,
        allow_hyphen_values = true,
        conflicts_with = "poses",
        required_unless_present = "poses"
    )]
    pose: Option<String>,
    /// JSON file with an array of [x, y, yaw] poses.
    #[arg(long)]
    poses: Option<PathBuf>,
    #[arg(long, default_value_t = 1080)]
    beams: usize,
    #[arg(long, default_value_t = 4.7)]
    fov: f64,
    #[arg(long, default_value_t = 30.0)]
    max_range: f64,
    #[arg(long, default_value_t = 0.0)]
    noise_std: f64,
    /// Seed of the range noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Another car at X,Y,YAW (repeat for more): its footprint (the
    /// default car's, 0.58 x 0.31 m) shortens the beams it blocks, as in a race.
    #[arg(long = "car", allow_hyphen_values = true)]
    cars: Vec<String>,
}

fn load_map(spec: &str) -> Result<OccupancyMap> {
    let p = Path::new(spec);
    let is_yaml = p.extension().is_some_and(|e| e == "yaml" || e == "yml");
    if is_yaml && p.exists() {
        Ok(OccupancyMap::load(p)?)
    } else {
        Ok(arena::resolve_track(spec)?.map)
    }
}

fn parse_pose(s: &str) -> Result<[f64; 3]> {
    crate::common::pose(s).map_err(|e| anyhow::anyhow!("--pose {e}"))
}

pub fn scan(a: ScanArgs) -> Result<()> {
    let config = LidarConfig {
        beams: a.beams,
        fov: a.fov,
        max_range: a.max_range,
        noise_std: a.noise_std,
        mount_offset: 0.0,
        model: arena::LidarModel::Exact,
    };
    config.validate(&bounds::Fields::new(""))?;
    let map = load_map(&a.map)?;
    let lidar = Lidar::new(config);
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(a.seed);
    let mut out = Vec::new();
    let body = VehicleParams::default();
    let cars = a
        .cars
        .iter()
        .map(|c| {
            let [x, y, yaw] = crate::common::pose(c).map_err(|e| anyhow::anyhow!("--car {e}"))?;
            Ok(arena::collision::Footprint {
                x,
                y,
                yaw,
                length: body.length,
                width: body.width,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let mut scan_one = |pose: [f64; 3]| {
        lidar.scan(&map, pose, &cars, &mut rng, &mut out);
        out.clone()
    };
    let stdout = std::io::stdout();
    let mut w = std::io::BufWriter::new(stdout.lock());
    if let Some(file) = a.poses {
        let text = std::fs::read_to_string(&file)
            .with_context(|| format!("{}: cannot read", file.display()))?;
        let poses: Vec<[f64; 3]> = serde_json::from_str(&text)
            .with_context(|| format!("{}: expected a JSON array of [x, y, yaw]", file.display()))?;
        let scans: Vec<Vec<f32>> = poses.into_iter().map(&mut scan_one).collect();
        serde_json::to_writer(&mut w, &serde_json::json!({ "scans": scans }))?;
    } else {
        let pose = parse_pose(a.pose.as_deref().unwrap_or_default())?;
        serde_json::to_writer(&mut w, &serde_json::json!({ "ranges": scan_one(pose) }))?;
    }
    writeln!(w)?;
    Ok(())
}

#[derive(Args)]
pub struct RolloutArgs {
    /// CSV with one `steer,speed` row per step, no header.
    #[arg(long)]
    commands: PathBuf,
    #[arg(long, default_value = "rk4", value_parser = choice::<Integrator>())]
    integrator: Integrator,
    #[arg(long, default_value_t = 0.01)]
    dt: f64,
    /// Drive on a map (a map yaml, centerline csv, folder or built-in
    /// track): the car starts at --start and a `collision` column (0/1, in
    /// contact with a wall after the step) follows the state.
    #[arg(long)]
    map: Option<String>,
    /// Start pose X,Y,YAW on the map (the car at rest there).
    #[arg(
        long,
        allow_hyphen_values = true,
        requires = "map",
        default_value = "0,0,0"
    )]
    start: String,
    /// The collision rule on the map (gym: f1tenth_gym's).
    #[arg(long, requires = "map", default_value = "gym", value_parser = choice::<arena::CollisionPolicy>())]
    collision: arena::CollisionPolicy,
    /// LiDAR range noise on the map (m; the collision test reads the scan).
    #[arg(long, requires = "map", default_value_t = 0.0)]
    noise_std: f64,
    /// Seed of the noise.
    #[arg(long, requires = "map", default_value_t = 0)]
    seed: u64,
}

/// One `steer,speed` row.
fn command_row(file: &Path, i: usize, line: &str) -> Result<(f64, f64)> {
    let v: Vec<f64> = line
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| {
            anyhow::anyhow!(
                "{}: line {}: expected steer,speed numbers, got {line:?}",
                file.display(),
                i + 1
            )
        })?;
    match v[..] {
        [steer, speed] => Ok((steer, speed)),
        _ => bail!(
            "{}: line {}: expected 2 columns steer,speed, got {}",
            file.display(),
            i + 1,
            v.len()
        ),
    }
}

pub fn rollout(a: RolloutArgs) -> Result<()> {
    bounds::Fields::new("").positive("dt", a.dt, 1.0)?;
    let text = std::fs::read_to_string(&a.commands)
        .with_context(|| format!("{}: cannot read", a.commands.display()))?;
    if let Some(map) = &a.map {
        return rollout_on_map(&a, map, &text);
    }
    let mut car = Vehicle::new(VehicleParams::default(), State::default());
    let stdout = std::io::stdout();
    let mut w = std::io::BufWriter::new(stdout.lock());
    writeln!(w, "x,y,steer,v,yaw,yaw_rate,slip")?;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let (steer, speed) = command_row(&a.commands, i, line)?;
        car.step(steer, speed, a.dt, a.integrator);
        let s = car.state;
        writeln!(
            w,
            "{},{},{},{},{},{},{}",
            s.x, s.y, s.steer, s.v, s.yaw, s.yaw_rate, s.slip
        )?;
    }
    Ok(())
}

/// `sim rollout --map`: one car of a race on the map, stepped by the
/// commands; the state and whether it touches a wall after each step.
fn rollout_on_map(a: &RolloutArgs, map: &str, text: &str) -> Result<()> {
    let start = crate::common::pose(&a.start).map_err(|e| anyhow::anyhow!("--start {e}"))?;
    let f = bounds::Fields::new("");
    f.float("--noise-std", a.noise_std, 0.0, 10.0)?;
    race::config::check_start(&f, start)?;
    let track = arena::resolve_track_at(map, Some(start))
        .map_err(|e| bounds::Invalid::config(format!("--map {map} --start {}: {e}", a.start)))?;
    let settings = arena::RaceSettings {
        laps: u32::MAX,
        time_limit: f64::MAX,
        dt: a.dt,
        integrator: a.integrator,
        seed: a.seed,
        collision: a.collision,
        lidar: LidarConfig {
            noise_std: a.noise_std,
            ..LidarConfig::default()
        },
        wrong_way_retire_m: None,
    };
    let mut race = arena::Race::new(
        std::sync::Arc::new(track),
        settings,
        vec![arena::CarSpec::new("car")],
    )
    .map_err(|e| bounds::Invalid::config(format!("--start {}: {e}", a.start)))?;
    let stdout = std::io::stdout();
    let mut w = std::io::BufWriter::new(stdout.lock());
    writeln!(w, "x,y,steer,v,yaw,yaw_rate,slip,collision")?;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let (steer, speed) = command_row(&a.commands, i, line)?;
        if race.status(0) != arena::race::CarStatus::Racing {
            break;
        }
        race.step(&[arena::Command { steer, speed }]);
        let s = race.state(0);
        writeln!(
            w,
            "{},{},{},{},{},{},{},{}",
            s.x,
            s.y,
            s.steer,
            s.v,
            s.yaw,
            s.yaw_rate,
            s.slip,
            u8::from(race.in_collision(0))
        )?;
    }
    Ok(())
}

#[derive(Args)]
pub struct DemoArgs {
    /// Built-in track name, map yaml, centerline csv or track folder.
    #[arg(long, default_value = arena::builtin::DEFAULT_TRACK)]
    track: String,
    #[arg(long, default_value_t = 3)]
    cars: usize,
    #[arg(long, default_value_t = 3)]
    laps: u32,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Folder for results.json (default runs/<timestamp>/).
    #[arg(long)]
    out: Option<PathBuf>,
}

pub fn demo(a: DemoArgs) -> Result<()> {
    let started = std::time::Instant::now();
    let (race, results) =
        race::demo::demo_race(&a.track, a.cars, a.laps, a.seed, |car, lap, t, time| {
            eprintln!("{time:>8.2} s  {car} lap {lap}: {t:.2} s");
        })?;
    let wall = started.elapsed().as_secs_f64();
    println!(
        "track {} ({:.1} m), {} laps, {:.1} s sim in {:.2} s wall ({:.0}x real time)",
        results.track,
        race.track().centerline.length(),
        a.laps,
        race.time(),
        wall,
        race.time() / wall
    );
    race::results::print_table(&results);
    let out = a.out.unwrap_or_else(|| run_dir(""));
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create", out.display()))?;
    results.save(&out.join("results.json"))?;
    println!("results: {}", out.join("results.json").display());
    Ok(())
}

#[derive(Args)]
pub struct GenerateArgs {
    #[arg(long)]
    seed: u64,
    /// Approximate centerline length in metres.
    #[arg(long)]
    length: f64,
    /// Output folder; the files are named after it (DIR/NAME_map.yaml, ...).
    #[arg(long)]
    out: PathBuf,
    /// Track width in metres, `M` or a range along the track `MIN..MAX`
    /// (each in [0.6, 5]); default 2.2.
    #[arg(long)]
    width: Option<String>,
}

pub fn generate(a: GenerateArgs) -> Result<()> {
    let name = a
        .out
        .file_name()
        .and_then(|s| s.to_str())
        .unwrap_or("track")
        .to_string();
    let width = match &a.width {
        Some(w) => arena::generate::Width::parse(w).map_err(bounds::Invalid::config)?,
        None => arena::generate::Width::default(),
    };
    let (track, stats) =
        arena::generate::generate(&name, a.seed, a.length, width).map_err(anyhow::Error::msg)?;
    let widths: Vec<f64> = track
        .centerline
        .points
        .iter()
        .map(|p| p.w_left + p.w_right)
        .collect();
    let (min_w, max_w) = widths.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), w| {
        (lo.min(*w), hi.max(*w))
    });
    arena::generate::write_track(&track, &a.out)?;
    println!(
        "{}",
        serde_json::json!({
            "out": a.out, "name": name, "seed": a.seed, "length_m": stats.length,
            "longest_straight_m": stats.longest_straight, "max_turn_in_16m_deg": stats.max_turn_in_16m_deg,
            "min_radius_m": stats.min_radius, "attempts": stats.attempts,
            "min_width_m": min_w, "max_width_m": max_w,
        })
    );
    Ok(())
}

#[derive(Args)]
pub struct CenterlineArgs {
    /// The map: a ROS map_server yaml and its image.
    map: PathBuf,
    /// Start pose X,Y,YAW: a point of the track and the direction of racing
    /// (default 0,0,0, as f1tenth_gym_ros starts).
    #[arg(long, value_parser = crate::common::pose, allow_hyphen_values = true)]
    start: Option<[f64; 3]>,
    /// The centerline CSV to write (f1tenth_racetracks layout).
    #[arg(long)]
    out: PathBuf,
}

pub fn centerline(a: CenterlineArgs) -> Result<()> {
    let started = std::time::Instant::now();
    let map = OccupancyMap::load(&a.map)?;
    let start = a.start.unwrap_or([0.0, 0.0, 0.0]);
    let cl = arena::extract::extract(&map, start, &a.map)?;
    std::fs::write(&a.out, cl.to_csv()).with_context(|| format!("writing {}", a.out.display()))?;
    let widths = cl.points.iter().map(|p| p.w_left + p.w_right);
    println!(
        "{}",
        serde_json::json!({
            "out": a.out, "start": start, "points": cl.len(), "length_m": cl.length(),
            "min_width_m": widths.clone().fold(f64::INFINITY, f64::min),
            "max_width_m": widths.fold(0.0, f64::max),
            "seconds": started.elapsed().as_secs_f64(),
        })
    );
    Ok(())
}

pub fn list_tracks() {
    for t in arena::builtin::TRACKS {
        let default = if t.name == arena::builtin::DEFAULT_TRACK {
            " (default)"
        } else {
            ""
        };
        println!("{}{default}", t.name);
    }
}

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
    /// Threads the cars' scans are spread over (1: the stepping thread).
    #[arg(long, default_value_t = 1)]
    threads: usize,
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
    #[arg(long, default_value = arena::builtin::DEFAULT_TRACK)]
    track: String,
    /// Also write race.mcap (off: the loop alone is timed).
    #[arg(long)]
    log: bool,
    /// Also run the loop with every agent recording to a `paddock trainer`
    /// process that trains online, after a reference run without; prints
    /// both and their ratios.
    #[arg(long)]
    record: bool,
    /// Also run the loop with `paddock view` and headless Chromium showing
    /// its page; prints both (medians of --rounds interleaved rounds) and
    /// their ratios.
    #[arg(long, conflicts_with_all = ["record", "slow_reader"])]
    view: bool,
    /// Also run the loop with a subscriber on paddock/<race>/** that sleeps
    /// 50 ms per sample; prints both and their ratios.
    #[arg(long, conflicts_with = "record")]
    slow_reader: bool,
    /// Also run the loop as a league runs it: each agent a team connecting
    /// over TLS with its password, the arena as the server, through a Zenoh
    /// router with the league's access control (on loopback); prints both
    /// (each round) and the medians of their ratios.
    #[arg(long, conflicts_with_all = ["record", "slow_reader", "view"])]
    secure: bool,
    /// Interleaved rounds of --view, --slow-reader and --secure.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// This bench, the arenas and agent processes it starts, on one CPU (the
    /// N-th this process may run on, default the first), as `paddock race
    /// --pin` runs a race; printed as `pinned_cpu`.
    #[arg(long, value_name = "N", num_args = 0..=1, default_missing_value = "0")]
    pin: Option<usize>,
}

#[derive(Args)]
pub struct SlowReaderArgs {
    #[arg(long)]
    connect: Vec<String>,
    /// The key expression it subscribes to.
    #[arg(long)]
    key: String,
    #[arg(long, default_value_t = 50)]
    sleep_ms: u64,
}

#[derive(Args)]
pub struct PongArgs {
    #[arg(long)]
    connect: Vec<String>,
    /// Keep the CPU awake between an answer and the next scan, as an agent
    /// process does.
    #[arg(long)]
    keep_awake: bool,
}

pub fn pong(a: PongArgs) -> Result<()> {
    race::bench::pingpong::pong(a.connect, a.keep_awake, &*stop_flag()?)
}

pub fn slow_reader(a: SlowReaderArgs) -> Result<()> {
    race::bench::lockstep::slow_reader(a.connect, &a.key, a.sleep_ms, &*stop_flag()?)
}

#[derive(Args)]
pub struct PolicyBenchArgs {
    /// ftg, pinp, attnp or resmlp.
    #[arg(long, value_parser = choice::<agents::Kind>())]
    kind: agents::Kind,
    /// --weights default: a freshly initialised model of the published size.
    #[command(flatten)]
    policy: PolicyArgs,
    #[arg(long, default_value_t = 2000)]
    ticks: usize,
    /// Track the simulated scans come from (FTG drives it).
    #[arg(long, default_value = arena::builtin::DEFAULT_TRACK)]
    track: String,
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

#[derive(Args)]
pub struct RepairArgs {
    /// The MCAP file (a race log, a dataset shard); rewritten in place.
    file: PathBuf,
}

pub fn repair(a: RepairArgs) -> Result<()> {
    print(&wire::log::repair(&a.file)?)
}

fn print<T: serde::Serialize>(v: &T) -> Result<()> {
    println!("{}", serde_json::to_string(v)?);
    Ok(())
}

pub fn bench_sim(a: SimBenchArgs) -> Result<()> {
    print(&race::bench::sim::run(
        &a.track, a.cars, a.steps, a.beams, a.threads,
    )?)
}

/// A bench's figures, with the CPU it ran pinned to (`--pin`).
#[derive(serde::Serialize)]
struct MaybePinned<T> {
    #[serde(flatten)]
    bench: T,
    #[serde(skip_serializing_if = "Option::is_none")]
    pinned_cpu: Option<usize>,
}

fn print_pinned<T: serde::Serialize>(bench: T, pinned_cpu: Option<usize>) -> Result<()> {
    print(&MaybePinned { bench, pinned_cpu })
}

pub fn bench_loop(a: LoopBenchArgs) -> Result<()> {
    // Before any thread or process of the bench.
    let pinned_cpu = a.pin.map(race::local::pin_command).transpose()?;
    let o = race::bench::lockstep::LoopOptions {
        exe: exe()?,
        agents: a.agents,
        ticks: a.ticks,
        track: a.track,
        log: a.log,
        beside: None,
        network: None,
        in_process: false,
    };
    use race::bench::lockstep::{run_beside, Beside};
    if a.secure {
        return print_pinned(league::serve::bench_secure_loop(&o, a.rounds)?, pinned_cpu);
    }
    if a.view {
        return print_pinned(run_beside(&o, Beside::Viewer, a.rounds)?, pinned_cpu);
    }
    if a.slow_reader {
        return print_pinned(run_beside(&o, Beside::SlowReader, a.rounds)?, pinned_cpu);
    }
    if a.record {
        print_pinned(race::bench::lockstep::run_recording(&o)?, pinned_cpu)
    } else {
        print_pinned(race::bench::lockstep::run_with_floor(&o)?, pinned_cpu)
    }
}

#[derive(Args)]
pub struct RealtimeBenchArgs {
    /// Concurrent races.
    #[arg(long, default_value_t = 8)]
    races: usize,
    /// FTG agent processes (cars) a race.
    #[arg(long, default_value_t = 4)]
    cars: usize,
    /// Race seconds each race runs (at 100 Hz).
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// Built-in track name, map yaml, centerline csv or track folder.
    #[arg(long, default_value = arena::builtin::DEFAULT_TRACK)]
    track: String,
}

pub fn bench_realtime(a: RealtimeBenchArgs) -> Result<()> {
    print(&race::bench::realtime::run(
        &race::bench::realtime::RealtimeOptions {
            exe: exe()?,
            races: a.races,
            cars: a.cars,
            seconds: a.seconds,
            track: a.track,
        },
    )?)
}

pub fn bench_policy(a: PolicyBenchArgs) -> Result<()> {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    print(&race::bench::policy::run(
        a.kind,
        a.policy.params()?,
        a.ticks,
        &a.track,
    )?)
}

pub fn bench_ingest(a: IngestBenchArgs) -> Result<()> {
    print(&race::bench::ingest::run(
        &race::bench::ingest::IngestOptions {
            exe: exe()?,
            samples: a.samples,
            bins: a.bins,
            streams: a.streams,
            batch: a.batch,
            train: a.train,
        },
    )?)
}
