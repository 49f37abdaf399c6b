//! The arena process: owns the track and the physics, publishes each car's
//! scan and odometry over Zenoh, takes the agents' drive commands, and writes
//! `results.json` and `race.mcap`.
//!
//! Lockstep (default): each tick publishes every racing car's odometry then
//! scan, stamped with the sim time, and waits for each car's drive command
//! echoing that stamp, up to `deadline_ms` of wall time. A car that misses
//! keeps its previous command and the miss is counted; after `max_missed`
//! misses in a row it retires. Real-time: ticks on the wall clock at
//! `rate_hz` with each car's latest command. A car whose agent's liveliness
//! token goes away retires at once.

use crate::builtin;
use crate::race_config::{Mode, RaceConfig};
use crate::racelog::RaceLog;
use agents::runtime::zerr;
use agents::session::{open, Endpoints};
use anyhow::{Context, Result};
use arena::{CarSpec, Command, Event, Race, RaceSettings};
use serde_json::json;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use wire::{keys, msgs, AckermannDriveStamped, Header, LaserScan, Odometry, Time};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::Wait;

pub struct ArenaOptions {
    pub endpoints: Endpoints,
    pub out: PathBuf,
    /// Show a progress bar (laps, positions, sim time, real-time factor).
    pub progress: bool,
    /// Set to end the race early (Ctrl-C); results and log are still written.
    pub stop: Arc<AtomicBool>,
    /// Write race.mcap (benchmarks turn it off to time the loop alone).
    pub log: bool,
}

/// Per-car bookkeeping of the process (the simulator keeps the rest).
#[derive(Default, Clone)]
struct CarLink {
    alive: bool,
    command: Command,
    missed: u32,
    missed_in_row: u32,
    rejected: u32,
    last_warning: Option<Instant>,
}

fn warn_limited(link: &mut CarLink, car: &str, what: &str) {
    if link
        .last_warning
        .is_none_or(|t| t.elapsed() > Duration::from_secs(1))
    {
        tracing::warn!(
            "car {car}: dropped a drive command: {what} (further warnings for 1 s suppressed)"
        );
        link.last_warning = Some(Instant::now());
    }
}

/// Runs one race to its end. Returns the results JSON (also written to
/// `out/results.json`).
pub fn run(cfg: &RaceConfig, opts: &ArenaOptions) -> Result<serde_json::Value> {
    cfg.validate()?;
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("{}: cannot create", opts.out.display()))?;
    let track = Arc::new(builtin::resolve_track(&cfg.track)?);
    let dt_ns = cfg.dt_ns();
    let settings = RaceSettings {
        laps: cfg.laps,
        time_limit: cfg.time_limit,
        dt: dt_ns as f64 * 1e-9,
        integrator: cfg.integrator,
        seed: cfg.seed,
        collision: cfg.collision,
        lidar: cfg.lidar,
    };
    let specs: Vec<CarSpec> = cfg
        .cars
        .iter()
        .map(|c| {
            Ok(CarSpec {
                name: c.name.clone(),
                params: cfg.vehicle_params(c)?,
            })
        })
        .collect::<Result<_>>()?;
    let mut race = Race::new(track.clone(), settings, specs)?;
    let n = cfg.cars.len();
    let names: Vec<String> = cfg.cars.iter().map(|c| c.name.clone()).collect();
    let session = open(&opts.endpoints)?;
    let race_name = cfg.name.as_str();
    let cdr = |t: &str| Encoding::APPLICATION_CDR.with_schema(t);
    let mut scan_pubs = Vec::new();
    let mut odom_pubs = Vec::new();
    for name in &names {
        for (pubs, key, ty) in [
            (
                &mut scan_pubs,
                keys::scan(race_name, name),
                msgs::LASER_SCAN,
            ),
            (&mut odom_pubs, keys::odom(race_name, name), msgs::ODOMETRY),
        ] {
            pubs.push(
                session
                    .declare_publisher(key)
                    .encoding(cdr(ty))
                    .congestion_control(CongestionControl::Block)
                    .express(true)
                    .wait()
                    .map_err(zerr)?,
            );
        }
    }
    let status_pub = session
        .declare_publisher(keys::status(race_name))
        .encoding(Encoding::APPLICATION_JSON)
        .wait()
        .map_err(zerr)?;
    let events_pub = session
        .declare_publisher(keys::events(race_name))
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(zerr)?;
    let drives = session
        .declare_subscriber(keys::drives(race_name))
        .wait()
        .map_err(zerr)?;
    let tokens = session
        .liveliness()
        .declare_subscriber(keys::agent_tokens(race_name))
        .history(true)
        .wait()
        .map_err(zerr)?;
    let car_index = |key: &str| keys::car_of(key).and_then(|c| names.iter().position(|n| n == c));
    let mut links = vec![CarLink::default(); n];
    let mut log = RaceLog::create(&opts.out.join("race.mcap"), opts.log)?;
    log.write_map(&track)?;

    // Wait for every car's agent.
    let start_wait = Instant::now();
    let timeout = Duration::from_secs_f64(cfg.start_timeout_s);
    let progress = crate::progress::RaceProgress::new(opts.progress, &names, cfg.laps);
    progress.message(&format!("waiting for {n} agents on {}", track.name));
    while links.iter().any(|l| !l.alive)
        && start_wait.elapsed() < timeout
        && !opts.stop.load(Ordering::Relaxed)
    {
        if let Ok(Some(s)) = tokens.recv_timeout(Duration::from_millis(50)) {
            if let Some(i) = car_index(s.key_expr().as_str()) {
                links[i].alive = s.kind() == SampleKind::Put;
            }
        }
    }
    let publish_event = |log: &mut RaceLog, t_ns: u64, v: serde_json::Value| -> Result<()> {
        let text = v.to_string();
        events_pub.put(text.clone()).wait().map_err(zerr)?;
        log.write("/events", "json", t_ns, text.as_bytes())
    };
    for (i, l) in links.iter().enumerate() {
        if !l.alive {
            race.retire(i, "agent never joined");
        }
    }
    let joined: Vec<&str> = names
        .iter()
        .zip(&links)
        .filter(|(_, l)| l.alive)
        .map(|(n, _)| n.as_str())
        .collect();
    publish_event(
        &mut log,
        0,
        json!({"event": "start", "time": 0.0, "race": race_name, "track": track.name, "cars": joined, "mode": cfg.mode.name()}),
    )?;

    let wall_start = Instant::now();
    let mut last_status = Instant::now() - Duration::from_secs(1);
    let deadline = Duration::from_secs_f64(cfg.deadline_ms / 1000.0);
    let tick_period = Duration::from_nanos(dt_ns);
    let lidar = cfg.lidar;
    let mut events: Vec<Event> = Vec::new();
    let mut duel = Duel::new(n);
    let mut round_trips: Vec<f64> = Vec::new();
    let loop_start = Instant::now();
    while !race.is_over() {
        if opts.stop.load(Ordering::Relaxed) {
            break;
        }
        let tick = race.ticks();
        let stamp = Time::from_tick(tick, dt_ns);
        let t_ns = stamp.as_nanos();
        // Liveliness changes.
        while let Ok(Some(s)) = tokens.try_recv() {
            if let Some(i) = car_index(s.key_expr().as_str()) {
                let alive = s.kind() == SampleKind::Put;
                if links[i].alive && !alive {
                    race.retire(i, "agent left");
                }
                links[i].alive = alive;
            }
        }
        // Publish odometry then scan of every racing car.
        let mut sent = vec![None; n];
        for i in 0..n {
            if race.status(i) != arena::race::CarStatus::Racing {
                continue;
            }
            let odom = odom_message(&race, i, stamp);
            let bytes = odom.encode();
            odom_pubs[i].put(bytes.clone()).wait().map_err(zerr)?;
            log.write(&format!("/{}/odom", names[i]), msgs::ODOMETRY, t_ns, &bytes)?;
            let scan = scan_message(&race, &lidar, i, stamp, dt_ns);
            let bytes = scan.encode();
            sent[i] = Some(Instant::now());
            scan_pubs[i].put(bytes.clone()).wait().map_err(zerr)?;
            log.write(
                &format!("/{}/scan", names[i]),
                msgs::LASER_SCAN,
                t_ns,
                &bytes,
            )?;
        }
        // Collect commands.
        let mut answered = vec![false; n];
        let waiting = |race: &Race, links: &[CarLink], answered: &[bool]| {
            (0..n).any(|i| {
                race.status(i) == arena::race::CarStatus::Racing && links[i].alive && !answered[i]
            })
        };
        let tick_deadline = Instant::now()
            + if cfg.mode == Mode::Lockstep {
                deadline
            } else {
                Duration::ZERO
            };
        loop {
            let sample = match cfg.mode {
                Mode::Lockstep => {
                    if !waiting(&race, &links, &answered) {
                        break;
                    }
                    match drives.recv_deadline(tick_deadline).map_err(zerr)? {
                        Some(s) => s,
                        None => break,
                    }
                }
                Mode::Realtime => match drives.try_recv().map_err(zerr)? {
                    Some(s) => s,
                    None => break,
                },
            };
            let Some(i) = car_index(sample.key_expr().as_str()) else {
                continue;
            };
            let bytes = sample.payload().to_bytes();
            let verdict = match AckermannDriveStamped::decode(&bytes) {
                Err(e) => Err(format!("undecodable ({e})")),
                Ok(d) if !(d.steering_angle.is_finite() && d.speed.is_finite()) => {
                    Err("non-finite steering or speed".to_string())
                }
                Ok(d) if cfg.mode == Mode::Lockstep && d.header.stamp != stamp => Err(format!(
                    "stamp {}.{:09} is not this tick's {}.{:09}",
                    d.header.stamp.sec, d.header.stamp.nanosec, stamp.sec, stamp.nanosec
                )),
                Ok(d) => Ok(d),
            };
            match verdict {
                Ok(d) => {
                    links[i].command = Command {
                        steer: d.steering_angle as f64,
                        speed: d.speed as f64,
                    };
                    answered[i] = true;
                    if let Some(t) = sent[i] {
                        round_trips.push(t.elapsed().as_secs_f64() * 1e6);
                    }
                    log.write(
                        &format!("/{}/drive", names[i]),
                        msgs::ACKERMANN_DRIVE_STAMPED,
                        t_ns,
                        &bytes,
                    )?;
                }
                Err(why) => {
                    links[i].rejected += 1;
                    race.count_rejected(i);
                    warn_limited(&mut links[i], &names[i], &why);
                }
            }
        }
        if cfg.mode == Mode::Lockstep {
            for i in 0..n {
                if race.status(i) != arena::race::CarStatus::Racing || !links[i].alive {
                    continue;
                }
                if answered[i] {
                    links[i].missed_in_row = 0;
                } else {
                    links[i].missed += 1;
                    links[i].missed_in_row += 1;
                    if links[i].missed_in_row >= cfg.max_missed {
                        race.retire(i, &format!("missed {} deadlines in a row", cfg.max_missed));
                    }
                }
            }
        }
        let commands: Vec<Command> = links.iter().map(|l| l.command).collect();
        events.extend(race.step(&commands));
        duel.tick(&race, &events);
        for ev in events.drain(..) {
            let (v, _) = event_json(&ev, &names);
            progress.event(&ev, &names);
            publish_event(&mut log, t_ns, v)?;
        }
        if last_status.elapsed() >= Duration::from_millis(100) {
            last_status = Instant::now();
            let st = status_json(&race, &links, &names, wall_start.elapsed().as_secs_f64());
            let text = st.to_string();
            status_pub.put(text.clone()).wait().map_err(zerr)?;
            log.write("/status", "json", t_ns, text.as_bytes())?;
            progress.status(&race, &names, wall_start.elapsed().as_secs_f64());
        }
        if cfg.mode == Mode::Realtime {
            let next = wall_start + tick_period * (race.ticks() as u32);
            if let Some(wait) = next.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
    }
    let t_ns = Time::from_tick(race.ticks(), dt_ns).as_nanos();
    let reason = if opts.stop.load(Ordering::Relaxed) {
        "stopped"
    } else if race.time() >= cfg.time_limit - 1e-9 {
        "time limit"
    } else {
        "all cars done"
    };
    publish_event(
        &mut log,
        t_ns,
        json!({"event": "end", "time": race.time(), "reason": reason}),
    )?;
    progress.finish();
    let loop_seconds = loop_start.elapsed().as_secs_f64();
    let mut results = results_json(cfg, &track.name, &race, &links);
    for (i, c) in results["cars"]
        .as_array_mut()
        .into_iter()
        .flatten()
        .enumerate()
    {
        c["overtakes"] = json!(duel.overtakes[i]);
        c["car_contacts"] = json!(duel.contacts[i]);
    }
    round_trips.sort_by(f64::total_cmp);
    let pct = |q: f64| {
        round_trips
            .get(((round_trips.len().max(1) - 1) as f64 * q).round() as usize)
            .copied()
            .unwrap_or(0.0)
    };
    results["timing"] = json!({
        "ticks": race.ticks(),
        "ticks_per_second": race.ticks() as f64 / loop_seconds.max(1e-9),
        "real_time_factor": race.time() / loop_seconds.max(1e-9),
        "round_trip_us_p50": pct(0.5),
        "round_trip_us_p99": pct(0.99),
    });
    std::fs::write(
        opts.out.join("results.json"),
        serde_json::to_string_pretty(&results)?,
    )?;
    log.finish()?;
    Ok(results)
}

pub fn event_json(ev: &Event, names: &[String]) -> (serde_json::Value, usize) {
    match ev {
        Event::Lap {
            car,
            lap,
            lap_time,
            time,
        } => (
            json!({"event": "lap", "car": names[*car], "lap": lap, "lap_time": lap_time, "time": time}),
            *car,
        ),
        Event::Collision {
            car,
            with,
            x,
            y,
            time,
        } => {
            let with = match with {
                arena::race::Obstacle::Wall => json!("wall"),
                arena::race::Obstacle::Car(j) => json!(names[*j]),
            };
            (
                json!({"event": "collision", "car": names[*car], "with": with, "x": x, "y": y, "time": time}),
                *car,
            )
        }
        Event::Finish {
            car,
            position,
            total_time,
            time,
        } => (
            json!({"event": "finish", "car": names[*car], "position": position, "total_time": total_time, "time": time}),
            *car,
        ),
        Event::Retire { car, reason, time } => (
            json!({"event": "retire", "car": names[*car], "reason": reason, "time": time}),
            *car,
        ),
    }
}

fn status_json(race: &Race, links: &[CarLink], names: &[String], wall: f64) -> serde_json::Value {
    let results = race.results();
    json!({
        "time": race.time(),
        "tick": race.ticks(),
        "real_time_factor": if wall > 0.0 { race.time() / wall } else { 0.0 },
        "cars": results.iter().zip(links).zip(names).map(|((r, l), name)| json!({
            "car": name, "laps": r.laps, "lap_times": r.lap_times, "collisions": r.collisions,
            "position": r.position, "progress": r.progress, "finished": r.finished, "retired": r.retired,
            "missed_deadlines": l.missed, "rejected_commands": r.rejected_commands,
        })).collect::<Vec<_>>(),
    })
}

fn results_json(
    cfg: &RaceConfig,
    track: &str,
    race: &Race,
    links: &[CarLink],
) -> serde_json::Value {
    let results = race.results();
    json!({
        "track": track,
        "laps": cfg.laps,
        "mode": cfg.mode.name(),
        "race": cfg.name,
        "sim_time": race.time(),
        "cars": results.iter().zip(links).zip(&cfg.cars).map(|((r, l), c)| json!({
            "car": r.car, "agent": c.agent, "finished": r.finished, "retired": r.retired, "position": r.position,
            "laps_completed": r.laps, "lap_times": r.lap_times, "total_time": r.total_time, "collisions": r.collisions,
            "mean_abs_steer_rate": r.mean_abs_steer_rate, "abs_mean_steer_rate": r.abs_mean_steer_rate,
            "missed_deadlines": l.missed, "rejected_commands": r.rejected_commands, "progress_m": r.progress,
        })).collect::<Vec<_>>(),
    })
}

/// Head-to-head counters: overtakes (a racing car passing another racing
/// car on track, from their centerline progress, checked every 10 ticks)
/// and car-to-car contacts (collision events with another car).
pub struct Duel {
    pub overtakes: Vec<u32>,
    pub contacts: Vec<u32>,
    prev: Vec<Option<f64>>,
}

impl Duel {
    pub fn new(n: usize) -> Self {
        Self {
            overtakes: vec![0; n],
            contacts: vec![0; n],
            prev: vec![None; n],
        }
    }

    pub fn tick(&mut self, race: &Race, events: &[Event]) {
        for ev in events {
            if let Event::Collision {
                car,
                with: arena::race::Obstacle::Car(_),
                ..
            } = ev
            {
                self.contacts[*car] += 1;
            }
        }
        if !race.ticks().is_multiple_of(10) {
            return;
        }
        let n = self.prev.len();
        let cur: Vec<Option<f64>> = (0..n)
            .map(|i| (race.status(i) == arena::race::CarStatus::Racing).then(|| race.progress(i)))
            .collect();
        for i in 0..n {
            for j in 0..n {
                if let (Some(pi), Some(pj), Some(ci), Some(cj)) =
                    (self.prev[i], self.prev[j], cur[i], cur[j])
                {
                    if i != j && pi < pj && ci > cj {
                        self.overtakes[i] += 1;
                    }
                }
            }
        }
        self.prev = cur;
    }
}

/// Car `i`'s odometry message at `stamp` (frame `map`, child the car's name).
pub fn odom_message(race: &arena::Race, i: usize, stamp: Time) -> Odometry {
    let od = race.odometry(i);
    Odometry {
        header: Header {
            stamp,
            frame_id: "map".into(),
        },
        child_frame_id: race.car_name(i).to_string(),
        position: [od.x, od.y, 0.0],
        orientation: Odometry::quaternion_from_yaw(od.yaw),
        linear: [od.vx, od.vy, 0.0],
        angular: [0.0, 0.0, od.yaw_rate],
        ..Default::default()
    }
}

/// Car `i`'s latest scan as a LaserScan at `stamp`.
pub fn scan_message(
    race: &arena::Race,
    lidar: &arena::LidarConfig,
    i: usize,
    stamp: Time,
    dt_ns: u64,
) -> LaserScan {
    LaserScan {
        header: Header {
            stamp,
            frame_id: format!("{}/laser", race.car_name(i)),
        },
        angle_min: lidar.angle_min() as f32,
        angle_max: (lidar.angle_min() + lidar.fov) as f32,
        angle_increment: lidar.angle_increment() as f32,
        time_increment: 0.0,
        scan_time: (dt_ns as f64 * 1e-9) as f32,
        range_min: 0.0,
        range_max: lidar.max_range as f32,
        ranges: race.scan(i).to_vec(),
        intensities: Vec::new(),
    }
}
