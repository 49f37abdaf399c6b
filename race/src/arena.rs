//! The arena process: owns the track and the physics, publishes each car's
//! scan and odometry over Zenoh, takes the agents' drive commands, and writes
//! `results.json` and `race.mcap`.
//!
//! Lockstep (default): each tick publishes every racing car's odometry then
//! scan, stamped with the sim time, and waits for each car's drive command
//! echoing that stamp, up to `deadline_ms` of wall time. A car that misses
//! keeps its previous command and the miss is counted; after `max_missed`
//! misses in a row it retires. Real-time: ticks on the wall clock at
//! `rate_hz` with each car's latest command; while it sleeps to the next
//! tick the commands wait in their car's queue ([`crate::inbox`]), each
//! timed as it arrived (from the publish of the scan whose stamp it
//! echoes), to take effect at that tick, and it counts a tick that starts
//! more than [`LATE`] after its due time as late. A car
//! whose agent's liveliness token goes away retires at once.
//!
//! [`run`] is these steps: [`Io::declare`], [`wait_for_agents`], then each
//! tick [`Io::liveliness`], [`publish_observations`], [`collect_commands`],
//! [`apply_deadlines`], the physics step with its events and status, and at
//! the end `finish`.

use crate::config::{Mode, RaceConfig};
use crate::duel::Duel;
use crate::inbox::{Arrival, Inbox};
use crate::link::CarLink;
use crate::log::RaceLog;
use crate::progress::RaceProgress;
use crate::sim::Sim;
use anyhow::{Context, Result};
use arena::Command;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use wire::json::{RaceEvent, RaceResults, Timing};
use wire::session::{open, zerr, Endpoints};
use wire::{keys, msgs, AckermannDriveStamped, Drive, Time};
use zenoh::bytes::Encoding;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::{Sample, SampleKind};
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
    /// Asked while waiting for the agents: a reason to give up at once (an
    /// agent process that could not start).
    pub startup_check: Option<Arc<dyn Fn() -> Option<String> + Send + Sync>>,
    /// A session to race on instead of opening one from `endpoints` (`paddock
    /// serve`'s races, and `bench loop --secure`'s, on the router's own
    /// session: one hop from each agent).
    pub session: Option<zenoh::Session>,
}

type Subscribed = Subscriber<zenoh::handlers::FifoChannelHandler<Sample>>;

/// The arena's Zenoh publishers and subscribers. Every publisher drops
/// rather than blocks when a link's queue is full: a reader that is slow or
/// stalled (a spectator, a far logger, anything subscribing
/// `paddock/<race>/**`) loses samples, never the race's pace. The agents'
/// own links stay empty enough that nothing they need is dropped; a scan
/// that were would show as a missed deadline, counted.
pub struct Io {
    scans: Vec<Publisher<'static>>,
    odoms: Vec<Publisher<'static>>,
    status: Publisher<'static>,
    poses: Publisher<'static>,
    events: Publisher<'static>,
    drives: Inbox,
    tokens: Subscribed,
    /// Each car's drive key, declared for its cached route.
    _drive_keys: wire::session::ReceivingKeys,
    names: Vec<String>,
}

/// The publisher of a car's scan or odometry (CDR of ROS type `ty`).
pub fn observation_publisher(
    session: &zenoh::Session,
    key: String,
    ty: &str,
) -> Result<Publisher<'static>> {
    session
        .declare_publisher(key)
        .encoding(Encoding::APPLICATION_CDR.with_schema(ty))
        .congestion_control(CongestionControl::Drop)
        // Not express: on a default-transport link (a spectator's), express
        // messages take a batch each, and a burst of them left the link's
        // queue marked congested for good (zenoh 1.10: the viewer then
        // received nothing, 6 runs of 6). The agents' low-latency links do
        // not batch, so they lose nothing by it (bench loop, 2 agents: p50
        // 332/344 us with express, 350/373 us without; ticks/s within noise).
        .wait()
        .map_err(zerr)
}

impl Io {
    /// Declares every key of race `race` with cars `names`.
    pub fn declare(session: &zenoh::Session, race: &str, names: &[String]) -> Result<Self> {
        let cdr_publisher = |key: String, ty: &str| observation_publisher(session, key, ty);
        let json_publisher = |key: String| {
            session
                .declare_publisher(key)
                .encoding(Encoding::APPLICATION_JSON)
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(zerr)
        };
        Ok(Self {
            scans: names
                .iter()
                .map(|n| cdr_publisher(keys::scan(race, n), msgs::LASER_SCAN))
                .collect::<Result<_>>()?,
            odoms: names
                .iter()
                .map(|n| cdr_publisher(keys::odom(race, n), msgs::ODOMETRY))
                .collect::<Result<_>>()?,
            status: json_publisher(keys::status(race))?,
            poses: json_publisher(keys::poses(race))?,
            events: json_publisher(keys::events(race))?,
            drives: Inbox::declare(session, race, names, wire::spin::arena_spin()?)?,
            tokens: session
                .liveliness()
                .declare_subscriber(keys::agent_tokens(race))
                .history(true)
                .wait()
                .map_err(zerr)?,
            _drive_keys: wire::session::declare_receiving_keys(
                session,
                names.iter().map(|n| keys::drive(race, n)),
            )?,
            names: names.to_vec(),
        })
    }

    /// The car a key `paddock/<race>/<car>/<leaf>` is about.
    fn car_index(&self, key: &str) -> Option<usize> {
        keys::car_of(key).and_then(|c| self.names.iter().position(|n| n == c))
    }

    /// Applies liveliness changes; a car whose agent left retires.
    pub fn liveliness(&self, sim: &mut Sim, links: &mut [CarLink]) {
        while let Ok(Some(s)) = self.tokens.try_recv() {
            self.token(&s, sim, links);
        }
    }

    fn token(&self, s: &Sample, sim: &mut Sim, links: &mut [CarLink]) {
        if let Some(i) = self.car_index(s.key_expr().as_str()) {
            let alive = s.kind() == SampleKind::Put;
            if links[i].alive && !alive {
                sim.retire(i, "agent left");
            }
            links[i].alive = alive;
        }
    }

    /// Publishes and logs an event of the arena's own (start, end).
    fn event(&self, sim: &mut Sim, json: &str) -> Result<()> {
        self.publish_event(json)?;
        sim.log_event(json.as_bytes())
    }

    /// Publishes an event of a tick (the tick has logged it).
    fn publish_event(&self, json: &str) -> Result<()> {
        self.events.put(json.to_string()).wait().map_err(zerr)
    }
}

/// Waits up to the start timeout for every car's agent; the cars whose
/// agent did not come retire ("agent never joined").
pub fn wait_for_agents(
    io: &Io,
    sim: &mut Sim,
    links: &mut [CarLink],
    cfg: &RaceConfig,
    opts: &ArenaOptions,
) -> Result<()> {
    let start = Instant::now();
    let timeout = Duration::from_secs_f64(cfg.start_timeout_s);
    while links.iter().any(|l| !l.alive)
        && start.elapsed() < timeout
        && !opts.stop.load(Ordering::Relaxed)
    {
        if let Ok(Some(s)) = io.tokens.recv_timeout(Duration::from_millis(50)) {
            io.token(&s, sim, links);
        }
        if let Some(why) = opts.startup_check.as_ref().and_then(|c| c()) {
            anyhow::bail!("the race could not start: {why}");
        }
    }
    for (i, l) in links.iter().enumerate() {
        if !l.alive {
            sim.retire(i, "agent never joined");
        }
    }
    Ok(())
}

/// Publishes (and logs) every racing car's odometry then scan; returns when
/// each scan went out.
pub fn publish_observations(io: &Io, sim: &mut Sim) -> Result<Vec<Option<Instant>>> {
    let mut sent = vec![None; sim.cars()];
    for (i, t) in sent.iter_mut().enumerate() {
        if !sim.racing(i) {
            continue;
        }
        let o = sim.observe(i)?;
        // The odometry goes on its own key (ROS tools, other languages'
        // agents, spectators) and rides on the scan as its attachment, which
        // is all Paddock's own agents take: one message a car a tick reaches
        // them, not two (docs/protocol.md, "The scan carries its odometry").
        io.odoms[i].put(o.odom.clone()).wait().map_err(zerr)?;
        *t = Some(Instant::now());
        io.scans[i]
            .put(o.scan_cdr)
            .attachment(o.odom)
            .wait()
            .map_err(zerr)?;
    }
    Ok(sent)
}

/// A drive command as the arena takes it, or why it is dropped: it must
/// decode, be finite, and in lockstep echo this tick's stamp; in real time
/// its stamp (the scan it answers) must not be in the future.
pub fn check_drive(bytes: &[u8], mode: Mode, stamp: Time) -> Result<(Drive, Time), String> {
    let d = AckermannDriveStamped::decode(bytes).map_err(|e| format!("undecodable ({e})"))?;
    if !d.drive().is_finite() {
        return Err("non-finite steering or speed".to_string());
    }
    if mode == Mode::Realtime && d.header.stamp.as_nanos() > stamp.as_nanos() {
        return Err(format!(
            "stamp {}.{:09} is after this tick's {}.{:09}",
            d.header.stamp.sec, d.header.stamp.nanosec, stamp.sec, stamp.nanosec
        ));
    }
    if mode == Mode::Lockstep && d.header.stamp != stamp {
        return Err(format!(
            "stamp {}.{:09} is not this tick's {}.{:09}",
            d.header.stamp.sec, d.header.stamp.nanosec, stamp.sec, stamp.nanosec
        ));
    }
    Ok((d.drive(), d.header.stamp))
}

/// Takes the drive commands: in lockstep until every racing, live car has
/// answered or the deadline passes, one command a car (a second for the
/// same tick is rejected); in real time whatever has arrived, the last of a
/// car's taking effect. Every command that does not take effect is counted
/// as rejected. Returns which cars answered; round trips (µs) go to
/// `round_trips`.
pub fn collect_commands(
    io: &Io,
    sim: &mut Sim,
    links: &mut [CarLink],
    cfg: &RaceConfig,
    sent: &[Option<Instant>],
    round_trips: &mut Vec<f64>,
    arrived: &mut Arrived,
) -> Result<Vec<bool>> {
    let n = sim.cars();
    let stamp = sim.stamp();
    let mut answered = vec![false; n];
    let deadline = Instant::now() + Duration::from_secs_f64(cfg.deadline_ms / 1000.0);
    io.drives.take_dropped(|i, dropped| {
        for _ in 0..dropped {
            sim.race.count_rejected(i);
        }
        links[i].warn(
            &io.names[i],
            &format!(
                "{dropped} of them, over {} waiting at once",
                crate::inbox::CAPACITY
            ),
        );
    });
    // Real time: whatever arrived while the loop waited for this tick,
    // each car's in order; the round trip is from the publish of the scan
    // whose stamp it echoes to its arrival.
    let mut came = std::mem::take(&mut arrived.came);
    if cfg.mode == Mode::Realtime {
        io.drives.drain(&mut came);
        for (i, at, sample) in &came {
            let bytes = sample.payload().to_bytes();
            let published = arrived.published.get(*i).copied().flatten();
            if let (Ok((_, answers)), Some((published, t))) =
                (check_drive(&bytes, cfg.mode, stamp), published)
            {
                if answers == published {
                    round_trips.push(at.duration_since(t).as_secs_f64() * 1e6);
                }
            }
        }
    }
    let mut came_in_order = came.drain(..);
    loop {
        let (i, _, sample) = match cfg.mode {
            Mode::Lockstep => {
                let waiting = (0..n).any(|i| sim.racing(i) && links[i].alive && !answered[i]);
                if !waiting {
                    break;
                }
                match io.drives.pop(deadline) {
                    Some(a) => a,
                    None => break,
                }
            }
            Mode::Realtime => match came_in_order.next() {
                Some(a) => a,
                None => break,
            },
        };
        let bytes = sample.payload().to_bytes();
        let checked = match check_drive(&bytes, cfg.mode, stamp) {
            Ok(_) if cfg.mode == Mode::Lockstep && answered[i] => {
                Err("a second command for this tick".to_string())
            }
            other => other,
        };
        match checked {
            Ok((d, answers)) => {
                links[i].command = crate::messages::command(d);
                if answered[i] {
                    // Real time: the car's earlier command of this tick is superseded.
                    sim.race.count_rejected(i);
                    links[i].commands -= 1;
                    let last = links[i].last_age_ns;
                    links[i].ages_ns.remove(last);
                }
                answered[i] = true;
                links[i].commands += 1;
                let age_ns = stamp.as_nanos().saturating_sub(answers.as_nanos());
                links[i].ages_ns.add(age_ns);
                links[i].last_age_ns = age_ns;
                if let (Mode::Lockstep, Some(t)) = (cfg.mode, sent[i]) {
                    round_trips.push(t.elapsed().as_secs_f64() * 1e6);
                }
                sim.log_drive(i, &bytes)?;
            }
            Err(why) => {
                sim.race.count_rejected(i);
                links[i].warn(&io.names[i], &why);
            }
        }
    }
    drop(came_in_order);
    arrived.came = came;
    Ok(answered)
}

/// Lockstep: counts each racing, live car's missed deadline; `max_missed`
/// in a row retire it.
pub fn apply_deadlines(sim: &mut Sim, links: &mut [CarLink], answered: &[bool], max_missed: u32) {
    for (i, link) in links.iter_mut().enumerate() {
        if !sim.racing(i) || !link.alive {
            continue;
        }
        if answered[i] {
            link.missed_in_row = 0;
        } else {
            link.missed += 1;
            link.missed_in_row += 1;
            if link.missed_in_row >= max_missed {
                sim.retire(i, &format!("missed {max_missed} deadlines in a row"));
            }
        }
    }
}

/// Real time: each car's last scan published (its stamp and when), and
/// room for the commands that arrived while the loop waited for its tick.
#[derive(Default)]
pub struct Arrived {
    came: Vec<Arrival>,
    published: Vec<Option<(Time, Instant)>>,
}

/// How late a real-time tick may start and still be on time.
pub const LATE: Duration = Duration::from_millis(1);

/// The loop's state besides the simulator.
struct Loop {
    links: Vec<CarLink>,
    duel: Duel,
    round_trips: Vec<f64>,
    arrived: Arrived,
    /// Real time: ticks that started more than [`LATE`] after their due time.
    late_ticks: u64,
    wall_start: Instant,
    last_status: Instant,
    last_poses: Instant,
}

impl Loop {
    fn missed(&self) -> Vec<u64> {
        self.links.iter().map(|l| l.missed).collect()
    }

    /// One tick: observations out, commands in, deadlines, physics, events,
    /// status (10 Hz of wall time).
    fn tick(
        &mut self,
        io: &Io,
        sim: &mut Sim,
        cfg: &RaceConfig,
        progress: &RaceProgress,
    ) -> Result<()> {
        let period = Duration::from_nanos(sim.dt_ns());
        if cfg.mode == Mode::Realtime {
            let due = self.wall_start + period * (sim.race.ticks() as u32);
            if Instant::now().saturating_duration_since(due) > LATE {
                self.late_ticks += 1;
            }
        }
        io.liveliness(sim, &mut self.links);
        let sent = publish_observations(io, sim)?;
        for (link, s) in self.links.iter_mut().zip(&sent) {
            link.scans += u64::from(s.is_some());
        }
        let answered = collect_commands(
            io,
            sim,
            &mut self.links,
            cfg,
            &sent,
            &mut self.round_trips,
            &mut self.arrived,
        )?;
        let stamp = sim.stamp();
        self.arrived.published = sent.iter().map(|t| t.map(|t| (stamp, t))).collect();
        if cfg.mode == Mode::Lockstep {
            apply_deadlines(sim, &mut self.links, &answered, cfg.max_missed);
        }
        let commands: Vec<Command> = self.links.iter().map(|l| l.command).collect();
        let events = sim.step(&commands)?;
        self.duel.tick(&sim.race, events.iter().map(|(e, _)| e));
        for (ev, json) in &events {
            progress.event(ev, &sim.names);
            io.publish_event(json)?;
        }
        if self.last_poses.elapsed() >= Duration::from_millis(33) {
            self.last_poses = Instant::now();
            let json = serde_json::to_vec(&crate::results::poses(&sim.race, &sim.names))?;
            io.poses.put(json).wait().map_err(zerr)?;
        }
        if self.last_status.elapsed() >= Duration::from_millis(100) {
            self.last_status = Instant::now();
            let wall = self.wall_start.elapsed().as_secs_f64();
            let json =
                serde_json::to_vec(&crate::results::status(&sim.race, &self.missed(), wall))?;
            io.status.put(json.clone()).wait().map_err(zerr)?;
            sim.log_status(&json)?;
            progress.status(&sim.race, &sim.names, wall);
        }
        if cfg.mode == Mode::Realtime {
            // Until the next tick is due the drives wait in the inbox, timed
            // as they arrive (the round trip's end); they take effect at
            // that tick, as if it had found them waiting.
            let next = self.wall_start + period * (sim.race.ticks() as u32);
            std::thread::sleep(next.saturating_duration_since(Instant::now()));
        }
        Ok(())
    }
}

/// The race's config checked and its track loaded: what can be wrong
/// before anything starts.
pub struct Prepared {
    pub config: RaceConfig,
    pub track: Arc<arena::Track>,
}

impl Prepared {
    pub fn new(cfg: &RaceConfig) -> Result<Self> {
        cfg.validate()?;
        let track = cfg.load_track()?;
        Ok(Self {
            config: cfg.clone(),
            track: Arc::new(track),
        })
    }
}

/// Answers `paddock/<race>/map` with the track's map, for viewers: a PNG in
/// map_server's layout (0 wall, 255 free, top row first) sent as replies of
/// at most [`wire::json::MapPart::MAX_BYTES`] each (the arena's low-latency
/// session does not fragment), each with a [`wire::json::MapPart`] attachment.
fn serve_map(
    session: &zenoh::Session,
    race: &str,
    track: Arc<arena::Track>,
) -> Result<zenoh::query::Queryable<()>> {
    // Encoded at the first query (on Zenoh's thread), not at every race's start.
    let parts = std::sync::OnceLock::new();
    session
        .declare_queryable(keys::map(race))
        .callback(move |q| {
            let parts = parts.get_or_init(|| {
                map_parts(&track).unwrap_or_else(|e| {
                    tracing::warn!("the map of {}: {e:#}", track.name);
                    Vec::new()
                })
            });
            for (bytes, att) in parts {
                let _ = q
                    .reply(q.key_expr().clone(), bytes.clone())
                    .encoding(Encoding::IMAGE_PNG)
                    .attachment(att.clone())
                    .wait();
            }
        })
        .wait()
        .map_err(zerr)
}

/// The map's PNG in parts, each with its attachment.
fn map_parts(track: &arena::Track) -> Result<Vec<(Vec<u8>, Vec<u8>)>> {
    let info = track.map.info;
    let (w, h) = (info.width, info.height);
    let walls = track.map.walls();
    let img = image::GrayImage::from_fn(w as u32, h as u32, |x, y| {
        let row = h - 1 - y as usize;
        image::Luma([if walls[row * w + x as usize] { 0 } else { 255 }])
    });
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .context("encoding the map")?;
    let chunks: Vec<&[u8]> = png.chunks(wire::json::MapPart::MAX_BYTES).collect();
    let n = chunks.len();
    chunks
        .into_iter()
        .enumerate()
        .map(|(part, bytes)| {
            let att = serde_json::to_vec(&wire::json::MapPart {
                part,
                parts: n,
                track: track.name.clone(),
                width: w,
                height: h,
                resolution: info.resolution,
                origin: info.origin,
            })?;
            Ok((bytes.to_vec(), att))
        })
        .collect()
}

/// Runs one race to its end. Returns the results (also written to
/// `out/results.json`).
pub fn run(p: &Prepared, opts: &ArenaOptions) -> Result<RaceResults> {
    let (cfg, track) = (&p.config, p.track.clone());
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("{}: cannot create", opts.out.display()))?;
    let log = if opts.log {
        RaceLog::create(&opts.out.join("race.mcap"))?
    } else {
        RaceLog::off()
    };
    let mut sim = Sim::new(cfg, track, log)?;
    let session = match &opts.session {
        Some(s) => s.clone(),
        None => open(&opts.endpoints)?,
    };
    let io = Io::declare(&session, &cfg.name, &sim.names)?;
    let map = serve_map(&session, &cfg.name, sim.track.clone())?;
    let alive = session
        .liveliness()
        .declare_token(keys::arena_token(&cfg.name))
        .wait()
        .map_err(zerr)?;
    let progress = RaceProgress::new(opts.progress, &sim.names, cfg.laps);
    progress.message(&format!(
        "waiting for {} agents on {}",
        sim.cars(),
        sim.track.name
    ));
    let mut lp = Loop {
        links: vec![CarLink::default(); sim.cars()],
        duel: Duel::new(sim.cars()),
        round_trips: Vec::new(),
        arrived: Arrived::default(),
        late_ticks: 0,
        wall_start: Instant::now(),
        last_status: Instant::now() - Duration::from_secs(1),
        last_poses: Instant::now() - Duration::from_secs(1),
    };
    wait_for_agents(&io, &mut sim, &mut lp.links, cfg, opts)?;
    let start = RaceEvent::Start {
        time: 0.0,
        race: cfg.name.clone(),
        track: sim.track.name.clone(),
        cars: (0..sim.cars())
            .filter(|&i| lp.links[i].alive)
            .map(|i| sim.names[i].clone())
            .collect(),
        mode: cfg.mode.name().into(),
    };
    io.event(&mut sim, &serde_json::to_string(&start)?)?;
    lp.wall_start = Instant::now();
    while !sim.race.is_over() && !opts.stop.load(Ordering::Relaxed) {
        lp.tick(&io, &mut sim, cfg, &progress)?;
    }
    let loop_seconds = lp.wall_start.elapsed().as_secs_f64();
    progress.finish();
    let results = finish(cfg, opts, &io, sim, lp, loop_seconds);
    // Closing the session flushes what is queued (the end event the agents
    // wait for) and puts a close message on every link; Zenoh waits for room
    // in a link's queue, so a reader that stopped reading would hold the
    // race's end for ever. It closes on a thread of its own, and the race
    // waits for it at most 2 s (the results and the log are written).
    let (closed, done) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        drop((io, map, alive, session));
        let _ = closed.send(());
    });
    if done.recv_timeout(Duration::from_secs(2)).is_err() {
        tracing::warn!(
            "the Zenoh session did not close within 2 s (a reader that stopped reading?)"
        );
    }
    results
}

/// Publishes the end, writes results.json and finishes the log.
fn finish(
    cfg: &RaceConfig,
    opts: &ArenaOptions,
    io: &Io,
    mut sim: Sim,
    mut lp: Loop,
    loop_seconds: f64,
) -> Result<RaceResults> {
    let reason = if opts.stop.load(Ordering::Relaxed) {
        "stopped"
    } else if sim.race.time() >= cfg.time_limit - 1e-9 {
        "time limit"
    } else {
        "all cars done"
    };
    let end = RaceEvent::End {
        time: sim.race.time(),
        reason: reason.into(),
    };
    io.event(&mut sim, &serde_json::to_string(&end)?)?;
    let agents: Vec<&str> = cfg.cars.iter().map(|c| c.agent.name()).collect();
    let race = &sim.race;
    let timing = Timing {
        ticks: race.ticks(),
        ticks_per_second: race.ticks() as f64 / loop_seconds.max(1e-9),
        real_time_factor: race.time() / loop_seconds.max(1e-9),
        round_trip_us_p50: wire::stats::percentile(&mut lp.round_trips, 0.5),
        round_trip_us_p99: wire::stats::percentile(&mut lp.round_trips, 0.99),
        late_ticks: (cfg.mode == Mode::Realtime).then_some(lp.late_ticks),
    };
    let results = RaceResults {
        race: cfg.name.clone(),
        track: sim.track.name.clone(),
        laps: cfg.laps,
        mode: cfg.mode.name().into(),
        sim_time: race.time(),
        cars: crate::results::car_results(race, &agents, &lp.links, &lp.duel),
        timing: Some(timing),
    };
    results.save(&opts.out.join("results.json"))?;
    sim.finish()?;
    Ok(results)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{CarConfig, Driver};

    fn one_car(laps: u32) -> RaceConfig {
        RaceConfig {
            name: format!("unit{}", std::process::id()),
            track: "paddock_ring".into(),
            laps,
            cars: vec![CarConfig::new("car1", Driver::External)],
            ..RaceConfig::default()
        }
    }

    #[test]
    fn missed_deadlines_count_and_retire_after_max_in_a_row() {
        let cfg = one_car(1);
        let track = Arc::new(arena::resolve_track(&cfg.track).unwrap());
        let mut sim = Sim::new(&cfg, track, RaceLog::off()).unwrap();
        let mut links = vec![CarLink::default()];
        links[0].alive = true;
        apply_deadlines(&mut sim, &mut links, &[false], 3);
        apply_deadlines(&mut sim, &mut links, &[true], 3);
        assert_eq!((links[0].missed, links[0].missed_in_row), (1, 0));
        for _ in 0..3 {
            apply_deadlines(&mut sim, &mut links, &[false], 3);
        }
        assert_eq!(links[0].missed, 4);
        let events = sim.step(&[Command::default()]).unwrap();
        assert!(
            events
                .iter()
                .any(|(_, j)| j.contains("missed 3 deadlines in a row")),
            "{events:?}"
        );
        assert!(!sim.racing(0));
    }

    #[test]
    fn the_loop_races_an_in_process_agent_over_zenoh() {
        let cfg = one_car(1);
        let port = wire::session::free_port().unwrap();
        let ep = format!("tcp/127.0.0.1:{port}");
        let stop = Arc::new(AtomicBool::new(false));
        let (race, st) = (cfg.name.clone(), stop.clone());
        let agent_ep = Endpoints::connecting(vec![ep.clone()]);
        let agent = std::thread::spawn(move || {
            let ftg = Box::new(agents::ftg::Ftg::new(Default::default()));
            agents::runtime::run(&agent_ep, &race, "car1", ftg, st, Duration::from_secs(30))
        });
        let out = std::env::temp_dir().join(format!("race-unit-{}", std::process::id()));
        let opts = ArenaOptions {
            endpoints: Endpoints::new(vec![ep], vec![]),
            out: out.clone(),
            progress: false,
            stop: Arc::new(AtomicBool::new(false)),
            log: true,
            startup_check: None,
            session: None,
        };
        let r = run(&Prepared::new(&cfg).unwrap(), &opts).unwrap();
        let stats = agent.join().unwrap().unwrap();
        let car = r.car("car1").unwrap();
        assert!(car.finished && car.laps_completed == 1, "{car:?}");
        assert_eq!(car.missed_deadlines, 0);
        let ticks = r.timing.as_ref().unwrap().ticks;
        assert!(
            stats.ticks >= ticks - 1 && stats.ticks <= ticks + 1,
            "{} vs {ticks}",
            stats.ticks
        );
        assert_eq!(RaceResults::load(&out.join("results.json")).unwrap(), r);
        let _ = std::fs::remove_dir_all(&out);
    }

    #[test]
    fn a_drive_must_decode_be_finite_and_echo_the_stamp() {
        let stamp = Time::from_tick(7, 10_000_000);
        let good = AckermannDriveStamped::new(
            stamp,
            "car1",
            Drive {
                steer: 0.1,
                speed: 2.0,
            },
        );
        assert_eq!(
            check_drive(&good.encode(), Mode::Lockstep, stamp),
            Ok((
                Drive {
                    steer: 0.1f32 as f64,
                    speed: 2.0
                },
                stamp
            ))
        );
        // Real time: an answer to a scan not yet sent is refused.
        let ahead =
            AckermannDriveStamped::new(Time::from_tick(8, 10_000_000), "car1", good.drive());
        let e = check_drive(&ahead.encode(), Mode::Realtime, stamp).unwrap_err();
        assert!(e.contains("after this tick"), "{e}");
        let late = AckermannDriveStamped::new(Time::from_tick(6, 10_000_000), "car1", good.drive());
        let e = check_drive(&late.encode(), Mode::Lockstep, stamp).unwrap_err();
        assert!(e.contains("not this tick"), "{e}");
        assert!(check_drive(&late.encode(), Mode::Realtime, stamp).is_ok());
        let nan = AckermannDriveStamped::new(
            stamp,
            "car1",
            Drive {
                steer: f64::NAN,
                speed: 1.0,
            },
        );
        assert!(check_drive(&nan.encode(), Mode::Lockstep, stamp)
            .unwrap_err()
            .contains("non-finite"));
        assert!(
            check_drive(b"\x00\x01\x00\x00garbage", Mode::Lockstep, stamp)
                .unwrap_err()
                .contains("undecodable")
        );
    }
}
