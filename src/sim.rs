//! `paddock sim ...`: conformance tools (scan, rollout) and the in-process demo race.

use crate::builtin;
use anyhow::{bail, Context, Result};
use arena::pursuit::PurePursuit;
use arena::{
    CarSpec, Command, Integrator, Lidar, LidarConfig, OccupancyMap, Race, RaceSettings, State,
    Vehicle, VehicleParams,
};
use clap::Args;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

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
}

fn load_map(spec: &str) -> Result<OccupancyMap> {
    let p = Path::new(spec);
    let is_yaml = p.extension().is_some_and(|e| e == "yaml" || e == "yml");
    if is_yaml && p.exists() {
        Ok(OccupancyMap::load(p)?)
    } else {
        Ok(builtin::resolve_track(spec)?.map)
    }
}

fn parse_pose(s: &str) -> Result<[f64; 3]> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| {
            x.trim()
                .parse::<f64>()
                .with_context(|| format!("--pose {s:?}: {x:?} is not a number"))
        })
        .collect::<Result<_>>()?;
    match v.as_slice() {
        [x, y, yaw] if v.iter().all(|a| a.is_finite()) => Ok([*x, *y, *yaw]),
        _ => bail!("--pose {s:?}: expected X,Y,YAW"),
    }
}

pub fn scan(a: ScanArgs) -> Result<()> {
    let positive = |x: f64| x.is_finite() && x > 0.0;
    let valid = a.beams > 0
        && positive(a.fov)
        && positive(a.max_range)
        && a.noise_std.is_finite()
        && a.noise_std >= 0.0;
    if !valid {
        bail!("--beams, --fov and --max-range must be > 0 and --noise-std >= 0");
    }
    let map = load_map(&a.map)?;
    let lidar = Lidar::new(LidarConfig {
        beams: a.beams,
        fov: a.fov,
        max_range: a.max_range,
        noise_std: a.noise_std,
        mount_offset: 0.0,
    });
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(a.seed);
    let mut out = Vec::new();
    let mut scan_one = |pose: [f64; 3]| {
        lidar.scan(&map, pose, &[], &mut rng, &mut out);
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
    #[arg(long, default_value = "rk4")]
    integrator: Integrator,
    #[arg(long, default_value_t = 0.01)]
    dt: f64,
}

pub fn rollout(a: RolloutArgs) -> Result<()> {
    if !(a.dt.is_finite() && a.dt > 0.0) {
        bail!("--dt must be > 0");
    }
    let text = std::fs::read_to_string(&a.commands)
        .with_context(|| format!("{}: cannot read", a.commands.display()))?;
    let mut car = Vehicle::new(VehicleParams::default(), State::default());
    let stdout = std::io::stdout();
    let mut w = std::io::BufWriter::new(stdout.lock());
    writeln!(w, "x,y,steer,v,yaw,yaw_rate,slip")?;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let v: Vec<f64> = line
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| {
                anyhow::anyhow!(
                    "{}: line {}: expected steer,speed numbers, got {line:?}",
                    a.commands.display(),
                    i + 1
                )
            })?;
        let [steer, speed] = v[..] else {
            bail!(
                "{}: line {}: expected 2 columns steer,speed, got {}",
                a.commands.display(),
                i + 1,
                v.len()
            );
        };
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

#[derive(Args)]
pub struct DemoArgs {
    /// Built-in track name, map yaml, centerline csv or track folder.
    #[arg(long, default_value = builtin::DEFAULT_TRACK)]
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

/// Each scripted driver's command for its car's current state.
pub fn scripted_commands(race: &Race, drivers: &[PurePursuit], cmds: &mut [Command]) {
    let cl = &race.track().centerline;
    let params = VehicleParams::default();
    for (i, cmd) in cmds.iter_mut().enumerate() {
        let st = race.state(i);
        let s = cl.project_near(st.x, st.y, race.segment(i), 8, 3.0).s;
        *cmd = drivers[i].command(cl, &params, &st, s);
    }
}

/// Scripted drivers of the demo: different lines and speeds so they race.
pub fn demo_driver(i: usize) -> PurePursuit {
    PurePursuit {
        max_speed: 5.0 + 0.5 * (i % 3) as f64,
        offset: [0.0, 0.35, -0.35][i % 3],
        ..PurePursuit::default()
    }
}

pub fn demo(a: DemoArgs) -> Result<()> {
    if a.cars == 0 || a.laps == 0 {
        bail!("--cars and --laps must be at least 1");
    }
    let track = Arc::new(builtin::resolve_track(&a.track)?);
    let settings = RaceSettings {
        laps: a.laps,
        seed: a.seed,
        ..RaceSettings::default()
    };
    let specs = (0..a.cars)
        .map(|i| CarSpec::new(format!("car{}", i + 1)))
        .collect();
    let mut race = Race::new(track.clone(), settings, specs)?;
    let drivers: Vec<PurePursuit> = (0..a.cars).map(demo_driver).collect();
    let started = std::time::Instant::now();
    let mut cmds = vec![Command::default(); a.cars];
    while !race.is_over() {
        scripted_commands(&race, &drivers, &mut cmds);
        for ev in race.step(&cmds) {
            if let arena::Event::Lap {
                car, lap, lap_time, ..
            } = ev
            {
                eprintln!(
                    "{:>8.2} s  {} lap {lap}: {lap_time:.2} s",
                    race.time(),
                    race.car_name(car)
                );
            }
        }
    }
    let wall = started.elapsed().as_secs_f64();
    let results = race.results();
    println!(
        "track {} ({:.1} m), {} laps, {:.1} s sim in {:.2} s wall ({:.0}x real time)",
        track.name,
        track.centerline.length(),
        a.laps,
        race.time(),
        wall,
        race.time() / wall
    );
    println!(
        "{:<4} {:<8} {:>5} {:>10} {:>10} {:>10}",
        "pos", "car", "laps", "total s", "best lap", "collisions"
    );
    let mut order: Vec<&arena::CarResult> = results.iter().collect();
    order.sort_by_key(|r| r.position);
    for r in order {
        let best = r.lap_times.iter().cloned().fold(f64::INFINITY, f64::min);
        println!(
            "{:<4} {:<8} {:>5} {:>10.2} {:>10.2} {:>10}",
            r.position, r.car, r.laps, r.total_time, best, r.collisions
        );
    }
    let out = a.out.unwrap_or_else(default_run_dir);
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create", out.display()))?;
    let json = serde_json::json!({
        "track": track.name, "laps": a.laps, "mode": "in-process", "cars": results,
    });
    std::fs::write(
        out.join("results.json"),
        serde_json::to_string_pretty(&json)?,
    )?;
    println!("results: {}", out.join("results.json").display());
    Ok(())
}

/// `runs/<UTC timestamp>/`.
pub fn default_run_dir() -> PathBuf {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (days, rem) = (secs / 86400, secs % 86400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    PathBuf::from(format!(
        "runs/{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    ))
}
