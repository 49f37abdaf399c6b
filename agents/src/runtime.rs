//! The agent runtime: subscribes a car's scan (its odometry rides on it as
//! the sample's attachment; from an arena whose first scan carries none,
//! the odometry key is subscribed too), calls a [`Policy`] on each scan,
//! and publishes the drive command stamped with the scan's stamp (the
//! arena's lockstep matches on it).
//!
//! A new policy is one small type implementing [`Policy`]:
//!
//! ```
//! use agents::{decide, Drive, Observation, Policy};
//!
//! /// Drives at 2 m/s towards the longest range.
//! struct Longest;
//!
//! impl Policy for Longest {
//!     fn act(&mut self, obs: &Observation) -> Drive {
//!         let s = obs.scan;
//!         let (i, _) = s
//!             .ranges
//!             .iter()
//!             .enumerate()
//!             .fold((0, 0.0f32), |b, (i, &r)| if r > b.1 { (i, r) } else { b });
//!         let angle = s.angle_min + i as f32 * s.angle_increment;
//!         Drive { steer: (angle as f64).clamp(-0.4, 0.4), speed: 2.0 }
//!     }
//! }
//!
//! let scan = wire::LaserScan {
//!     angle_min: -1.0,
//!     angle_increment: 1.0,
//!     ranges: vec![1.0, 2.0, 5.0],
//!     ..Default::default()
//! };
//! let d = decide(&mut Longest, &Observation { scan: &scan, odom: None });
//! assert_eq!(d, Drive { steer: 0.4, speed: 2.0 });
//! // To race it: agents::runtime::run(&endpoints, "paddock", "car1", Box::new(Longest), stop, idle)
//! ```
//!
//! `agents/examples/longest_range.rs` is such a policy as a whole agent
//! process that joins a race.

use anyhow::Result;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use wire::json::{AgentStats, PolicyReport, RaceEvent};
use wire::session::{open_unless, zerr, Endpoints};
use wire::spin::{KeepAwake, Spin};
use wire::{keys, AckermannDriveStamped, LaserScan, Odometry};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::sample::{Locality, SampleKind};
use zenoh::Wait;

pub use wire::Drive;

/// What a policy sees each tick.
pub struct Observation<'a> {
    pub scan: &'a LaserScan,
    /// The latest odometry: the one the arena attached to this scan (the
    /// same it published on the odometry key just before), else the last
    /// one attached to an earlier scan.
    pub odom: Option<&'a Odometry>,
}

pub trait Policy: Send + 'static {
    fn act(&mut self, obs: &Observation) -> Drive;
    /// The command that was sent for the last `act` (after any filter).
    fn sent(&mut self, _drive: Drive) {}
    /// Called once the command is published: work for the next tick that
    /// needs nothing of it (the NP's context), off the scan-to-command path.
    /// A policy must not rely on it being called.
    fn after_send(&mut self) {}
    /// The run is over (flush what is buffered); called before `report`.
    fn finish(&mut self) {}
    /// Policy-specific counters for the agent's stats.
    fn report(&self) -> PolicyReport {
        PolicyReport::default()
    }
}

/// Runs `act`, replaces a non-finite command by a stop, and tells the
/// policy what was sent.
pub fn decide(policy: &mut dyn Policy, obs: &Observation) -> Drive {
    let d = policy.act(obs);
    let d = if d.is_finite() { d } else { Drive::default() };
    policy.sent(d);
    d
}

/// Where an agent takes its odometry from.
#[derive(Debug, Clone, Copy, PartialEq)]
enum OdomFrom {
    /// No scan yet.
    Unknown,
    /// The scans' attachments (Paddock's arena).
    Attachment,
    /// The first scan came without one (an arena of an older Paddock, or
    /// another's): the odometry key, subscribed from the next poll on.
    Key,
}

struct AgentState {
    policy: Box<dyn Policy>,
    odom: Option<Odometry>,
    odom_from: OdomFrom,
    stats: AgentStats,
    times: Vec<f64>,
    last_input: Instant,
    /// The stamp of the latest scan (sim s): an event stamped before it is
    /// not this race's end (see [`race_ended`]).
    last_stamp: f64,
    error: Option<String>,
}

impl AgentState {
    /// An odometry's CDR (a scan's attachment, or the odometry key's
    /// sample): the agent's odometry from now on, or counted undecodable.
    fn take_odom(&mut self, cdr: &[u8]) {
        match Odometry::decode(cdr) {
            Ok(o) => self.odom = Some(o),
            Err(_) => self.stats.undecodable += 1,
        }
    }

    /// One scan: decide, publish the drive with the scan's stamp.
    fn on_scan(&mut self, scan: &LaserScan, frame: &str) -> AckermannDriveStamped {
        let t0 = Instant::now();
        let drive = decide(
            self.policy.as_mut(),
            &Observation {
                scan,
                odom: self.odom.as_ref(),
            },
        );
        self.times.push(t0.elapsed().as_secs_f64() * 1e6);
        self.stats.ticks += 1;
        self.last_stamp = self.last_stamp.max(scan.header.stamp.as_secs());
        AckermannDriveStamped::new(scan.header.stamp, frame, drive)
    }

    /// Finishes the policy and sums up the run.
    fn finish(&mut self) -> AgentStats {
        let mut times = std::mem::take(&mut self.times);
        let mut pct = |q| {
            if times.is_empty() {
                0.0
            } else {
                wire::stats::percentile(&mut times, q)
            }
        };
        let (p50, p99) = (pct(0.5), pct(0.99));
        self.policy.finish();
        AgentStats {
            policy_us_p50: p50,
            policy_us_p99: p99,
            policy: self.policy.report(),
            ..self.stats.clone()
        }
    }
}

/// The publisher of car `car`'s drive commands in race `race`.
pub fn drive_publisher(
    session: &zenoh::Session,
    race: &str,
    car: &str,
) -> Result<zenoh::pubsub::Publisher<'static>> {
    session
        .declare_publisher(keys::drive(race, car))
        .encoding(Encoding::APPLICATION_CDR.with_schema(wire::msgs::ACKERMANN_DRIVE_STAMPED))
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(zerr)
}

/// Runs `policy` for car `car` of race `race` until the race ends, its
/// arena goes (its liveliness token `paddock/<race>/arena` is dropped, as
/// when the arena is killed), `stop` is set, or no scan arrives for
/// `idle_timeout`. The policy runs in the Zenoh
/// subscriber's callback: a scan is answered without a thread hand-off.
pub fn run(
    endpoints: &Endpoints,
    race: &str,
    car: &str,
    policy: Box<dyn Policy>,
    stop: Arc<AtomicBool>,
    idle_timeout: Duration,
) -> Result<AgentStats> {
    anyhow::ensure!(
        keys::valid_name(race) && keys::valid_name(car),
        "--race and --car must be non-empty names of [A-Za-z0-9_.-]"
    );
    let session = open_unless(endpoints, &stop)?;
    run_on(
        &session,
        race,
        car,
        policy,
        stop,
        idle_timeout,
        Locality::Remote,
    )
}

/// [`run`] on a session already open: `inputs` says whose scans it takes
/// ([`Locality::Remote`]: other processes', as an agent process; a
/// [`Locality::SessionLocal`] agent shares its arena's session and takes
/// only that arena's, in its publishing thread: `paddock race
/// --agents-in-process`).
pub fn run_on(
    session: &zenoh::Session,
    race: &str,
    car: &str,
    policy: Box<dyn Policy>,
    stop: Arc<AtomicBool>,
    idle_timeout: Duration,
    inputs: Locality,
) -> Result<AgentStats> {
    anyhow::ensure!(
        keys::valid_name(race) && keys::valid_name(car),
        "--race and --car must be non-empty names of [A-Za-z0-9_.-]"
    );
    let origin = inputs;
    let publisher = drive_publisher(session, race, car)?;
    let _input_keys = wire::session::declare_receiving_keys(session, [keys::scan(race, car)])?;
    let state = Arc::new(Mutex::new(AgentState {
        policy,
        odom: None,
        odom_from: OdomFrom::Unknown,
        stats: AgentStats::default(),
        times: Vec::new(),
        last_input: Instant::now(),
        last_stamp: 0.0,
        error: None,
    }));
    let st = state.clone();
    let frame = car.to_string();
    // An agent process keeps its CPU awake from its drive to the next scan
    // (as its waits choose: `wire::spin`); one on its arena's session
    // answers in the arena's own thread and has nothing to wait for.
    let awake = Arc::new(KeepAwake::start(match origin {
        Locality::Remote => wire::spin::agent_spin()?,
        _ => Spin::fixed(Duration::ZERO),
    })?);
    let awake_in = awake.clone();
    // The scan key alone: the arena attaches the car's odometry of the tick
    // to its scan (the bytes it puts on the odometry key just before), so
    // one message a tick reaches the agent, not two.
    let inputs = session
        .declare_subscriber(keys::scan(race, car))
        .allowed_origin(origin)
        .callback(move |sample| {
            if sample.kind() != SampleKind::Put {
                return;
            }
            let mut s = st.lock().unwrap_or_else(|e| e.into_inner());
            s.last_input = Instant::now();
            if let Some(odom) = sample.attachment() {
                s.take_odom(&odom.to_bytes());
            }
            if s.odom_from == OdomFrom::Unknown {
                s.odom_from = match sample.attachment() {
                    Some(_) => OdomFrom::Attachment,
                    None => OdomFrom::Key,
                };
            }
            let bytes = sample.payload().to_bytes();
            awake_in.input();
            if s.error.is_some() {
                return;
            }
            let Ok(scan) = LaserScan::decode(&bytes) else {
                s.stats.undecodable += 1;
                return;
            };
            // A policy that panics ends this agent (its car retires), not
            // the process the callback runs in: the arena's own, when the
            // agent shares its session.
            let acted =
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| s.on_scan(&scan, &frame)));
            let Ok(msg) = acted else {
                s.error = Some("the policy panicked".into());
                return;
            };
            if let Err(e) = publisher.put(msg.encode()).wait() {
                s.error = Some(format!("publishing the drive: {e}"));
            }
            awake_in.answered();
            s.policy.after_send();
        })
        .wait()
        .map_err(zerr)?;
    let events = session
        .declare_subscriber(keys::events(race))
        .wait()
        .map_err(zerr)?;
    let _token = session
        .liveliness()
        .declare_token(keys::agent_token(race, car))
        .wait()
        .map_err(zerr)?;
    // The arena's token: when it goes (the arena ended or died), so do we.
    let arena = session
        .liveliness()
        .declare_subscriber(keys::arena_token(race))
        .history(true)
        .wait()
        .map_err(zerr)?;
    let mut last_ask = Instant::now();
    let mut odom_key = None;
    while !stop.load(Ordering::Relaxed) {
        let from = state.lock().unwrap_or_else(|e| e.into_inner()).odom_from;
        if from == OdomFrom::Key && odom_key.is_none() {
            tracing::warn!(
                "the scans of race {race} carry no odometry (an arena of an older Paddock?): taking it from {}",
                keys::odom(race, car)
            );
            odom_key = Some(odometry_key_subscriber(session, race, car, origin, &state)?);
        }
        if let Some(ev) = events
            .recv_timeout(Duration::from_millis(50))
            .map_err(zerr)?
        {
            let seen = state.lock().unwrap_or_else(|e| e.into_inner()).last_stamp;
            if race_ended(&ev.payload().to_bytes(), car, seen) {
                break;
            }
        }
        if let Ok(Some(s)) = arena.try_recv() {
            if s.kind() == SampleKind::Delete {
                tracing::info!("the arena of race {race} is gone: stopping");
                break;
            }
        }
        let quiet = {
            let s = state.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(e) = &s.error {
                anyhow::bail!("{e}");
            }
            if s.last_input.elapsed() > idle_timeout {
                tracing::info!("no input for {idle_timeout:?}: stopping");
                break;
            }
            s.last_input.elapsed()
        };
        // A link lost and made again can miss the token's removal: after
        // 2 s without input, ask once a second whether the arena is there.
        if quiet > Duration::from_secs(2) && last_ask.elapsed() > Duration::from_secs(1) {
            last_ask = Instant::now();
            if !arena_alive(session, race) {
                tracing::info!("the arena of race {race} is gone (asked): stopping");
                break;
            }
        }
    }
    drop((inputs, odom_key));
    let ((spins, caught), (blocks, spun)) = (awake.spins(), awake.blocks());
    tracing::debug!(
        "kept awake: {spins} spins, {caught} ended by a scan; {spun} of {blocks} blocks of waits spun"
    );
    let stats = state.lock().unwrap_or_else(|e| e.into_inner()).finish();
    Ok(stats)
}

/// The odometry key's subscriber (and its declared key) for an arena whose
/// scans carry no odometry: each sample becomes the agent's odometry.
fn odometry_key_subscriber(
    session: &zenoh::Session,
    race: &str,
    car: &str,
    origin: Locality,
    state: &Arc<Mutex<AgentState>>,
) -> Result<(zenoh::pubsub::Subscriber<()>, wire::session::ReceivingKeys)> {
    let keys = wire::session::declare_receiving_keys(session, [keys::odom(race, car)])?;
    let st = state.clone();
    let sub = session
        .declare_subscriber(keys::odom(race, car))
        .allowed_origin(origin)
        .callback(move |sample| {
            if sample.kind() != SampleKind::Put {
                return;
            }
            let mut s = st.lock().unwrap_or_else(|e| e.into_inner());
            s.take_odom(&sample.payload().to_bytes());
        })
        .wait()
        .map_err(zerr)?;
    Ok((sub, keys))
}

/// Whether the arena's liveliness token is there now (a liveliness query).
fn arena_alive(session: &zenoh::Session, race: &str) -> bool {
    match session
        .liveliness()
        .get(keys::arena_token(race))
        .timeout(Duration::from_millis(500))
        .wait()
    {
        Ok(replies) => replies.recv().is_ok(),
        Err(_) => true,
    }
}

/// Whether an event says the race is over, or this car is out of it.
///
/// The arena stamps its end, and a car's finish or retirement, at or after
/// the last scan it sent that car; an event stamped more than a tick before
/// the latest scan seen (`seen`, sim s) belongs to an earlier race of the
/// same name, or is not the arena's, and is ignored (with a warning). The
/// league's access control is what keeps others off the events key; this
/// only keeps a stale or stray event from stopping a car.
fn race_ended(payload: &[u8], car: &str, seen: f64) -> bool {
    let ended = match serde_json::from_slice::<RaceEvent>(payload) {
        Ok(e @ RaceEvent::End { .. }) => e,
        Ok(e @ (RaceEvent::Finish { .. } | RaceEvent::Retire { .. })) if e.car() == Some(car) => e,
        _ => return false,
    };
    let stale = ended.time() + STALE_S < seen;
    if stale {
        tracing::warn!(
            "ignored an event stamped {:.2} s, before this car's latest scan ({seen:.2} s): {}",
            ended.time(),
            String::from_utf8_lossy(payload)
        );
    }
    !stale
}

/// How far before the latest scan an ending event may be stamped (sim s):
/// a few ticks of slack.
const STALE_S: f64 = 0.05;

#[cfg(test)]
mod tests {
    use super::*;

    /// Panics on its second scan.
    struct Fragile(u32);

    impl Policy for Fragile {
        fn act(&mut self, _: &Observation) -> Drive {
            self.0 += 1;
            assert!(self.0 < 2, "the second scan");
            Drive::default()
        }
    }

    #[test]
    fn a_policy_that_panics_on_a_shared_session_ends_its_agent_not_the_publisher() {
        let session = wire::session::open(&Endpoints::new(vec![], vec![])).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let (s2, st) = (session.clone(), stop.clone());
        let agent = std::thread::spawn(move || {
            let p = Box::new(Fragile(0));
            run_on(
                &s2,
                "r",
                "c",
                p,
                st,
                Duration::from_secs(20),
                Locality::SessionLocal,
            )
        });
        let drives = session
            .declare_subscriber("paddock/r/c/drive")
            .wait()
            .unwrap();
        let scans = session
            .declare_publisher("paddock/r/c/scan")
            .wait()
            .unwrap();
        let scan = LaserScan {
            ranges: vec![1.0; 8],
            ..Default::default()
        };
        // The agent's subscriber comes up in its own thread: publish until
        // the first drive comes back.
        let start = Instant::now();
        while drives.try_recv().unwrap().is_none() {
            assert!(start.elapsed() < Duration::from_secs(10), "no drive");
            scans.put(scan.encode()).wait().unwrap();
            std::thread::sleep(Duration::from_millis(20));
        }
        // The second scan panics inside this put, and the put returns.
        scans.put(scan.encode()).wait().unwrap();
        scans.put(scan.encode()).wait().unwrap();
        let r = agent.join().unwrap();
        let e = r.err().map(|e| e.to_string()).unwrap_or_default();
        assert!(e.contains("the policy panicked"), "{e}");
        stop.store(true, Ordering::Relaxed);
    }

    /// Keeps the forward speed of the odometry each scan came with.
    struct Speeds(Arc<Mutex<Vec<Option<f64>>>>);

    impl Policy for Speeds {
        fn act(&mut self, obs: &Observation) -> Drive {
            let v = obs.odom.map(|o| o.linear[0]);
            self.0.lock().unwrap().push(v);
            Drive::default()
        }
    }

    /// An agent of race "r", car "c", recording the forward speed of the
    /// odometry each scan came with, on a session connected to `arena`'s
    /// (the arena's side listens, the agent's connects: a remote agent, as
    /// an agent process is), and the arena side's keys.
    struct RemoteAgent {
        /// The arena side's session: kept open while the test runs.
        _arena: zenoh::Session,
        drives:
            zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
        scans: zenoh::pubsub::Publisher<'static>,
        odoms: zenoh::pubsub::Publisher<'static>,
        scan: Vec<u8>,
        seen: Arc<Mutex<Vec<Option<f64>>>>,
        stop: Arc<AtomicBool>,
        agent: std::thread::JoinHandle<Result<AgentStats>>,
    }

    fn remote_agent() -> RemoteAgent {
        let endpoint = wire::session::loopback_endpoint().unwrap();
        let arena = wire::session::open(&Endpoints::new(vec![endpoint.clone()], vec![])).unwrap();
        let agent_session = wire::session::open(&Endpoints::connecting(vec![endpoint])).unwrap();
        let seen = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (p, st) = (Box::new(Speeds(seen.clone())), stop.clone());
        let agent = std::thread::spawn(move || {
            let timeout = Duration::from_secs(20);
            run_on(&agent_session, "r", "c", p, st, timeout, Locality::Remote)
        });
        let scan = LaserScan {
            ranges: vec![1.0; 8],
            ..Default::default()
        };
        RemoteAgent {
            drives: arena
                .declare_subscriber(keys::drive("r", "c"))
                .wait()
                .unwrap(),
            scans: arena
                .declare_publisher(keys::scan("r", "c"))
                .wait()
                .unwrap(),
            odoms: arena
                .declare_publisher(keys::odom("r", "c"))
                .wait()
                .unwrap(),
            _arena: arena,
            scan: scan.encode(),
            seen,
            stop,
            agent,
        }
    }

    fn odom(v: f64) -> Vec<u8> {
        Odometry {
            linear: [v, 0.0, 0.0],
            ..Default::default()
        }
        .encode()
    }

    #[test]
    fn an_agent_process_takes_its_odometry_from_the_scans_attachment_only() {
        let a = remote_agent();
        let answered = || {
            a.drives
                .recv_timeout(Duration::from_secs(10))
                .unwrap()
                .expect("no drive came back")
        };
        // Until the agent's subscriber is up: a scan carrying v = 1.
        let start = Instant::now();
        while a.drives.try_recv().unwrap().is_none() {
            assert!(start.elapsed() < Duration::from_secs(10), "no drive");
            a.scans
                .put(a.scan.clone())
                .attachment(odom(1.0))
                .wait()
                .unwrap();
            std::thread::sleep(Duration::from_millis(20));
        }
        std::thread::sleep(Duration::from_millis(100));
        while a.drives.try_recv().unwrap().is_some() {}
        let before = a.seen.lock().unwrap().len();
        // The odometry key alone is not taken; a scan without an
        // attachment keeps the last one attached.
        a.odoms.put(odom(9.0)).wait().unwrap();
        a.scans.put(a.scan.clone()).wait().unwrap();
        answered();
        // An attachment that is not an Odometry is counted, and the scan
        // is still answered.
        a.scans
            .put(a.scan.clone())
            .attachment(vec![0xde, 0xad])
            .wait()
            .unwrap();
        answered();
        a.scans
            .put(a.scan.clone())
            .attachment(odom(2.0))
            .wait()
            .unwrap();
        answered();
        a.stop.store(true, Ordering::Relaxed);
        let stats = a.agent.join().unwrap().unwrap();
        let seen = a.seen.lock().unwrap();
        assert_eq!(
            seen[before..],
            [Some(1.0), Some(1.0), Some(2.0)],
            "{seen:?}"
        );
        assert!(seen[..before].iter().all(|v| *v == Some(1.0)), "{seen:?}");
        assert_eq!(stats.undecodable, 1);
    }

    #[test]
    fn an_agent_whose_first_scan_carries_no_odometry_takes_it_from_the_odometry_key() {
        let a = remote_agent();
        // As an older arena: the odometry on its key, then the scan bare,
        // each tick; until the agent takes it from the key.
        let start = Instant::now();
        while a.seen.lock().unwrap().last() != Some(&Some(5.0)) {
            assert!(
                start.elapsed() < Duration::from_secs(10),
                "{:?}",
                a.seen.lock().unwrap()
            );
            a.odoms.put(odom(5.0)).wait().unwrap();
            a.scans.put(a.scan.clone()).wait().unwrap();
            let _ = a.drives.recv_timeout(Duration::from_millis(100)).unwrap();
        }
        a.stop.store(true, Ordering::Relaxed);
        let stats = a.agent.join().unwrap().unwrap();
        let seen = a.seen.lock().unwrap();
        // Its first scans came before the key's subscriber: no odometry.
        assert_eq!(seen[0], None, "{seen:?}");
        assert_eq!(stats.undecodable, 0);
    }

    #[test]
    fn the_race_ends_for_a_car_on_end_or_its_own_finish() {
        let end = br#"{"event":"end","time":1.0,"reason":"x"}"#;
        assert!(race_ended(end, "a", 0.0));
        assert!(race_ended(end, "a", 1.0));
        let fin = br#"{"event":"finish","car":"a","position":1,"total_time":2.0,"time":2.0}"#;
        assert!(race_ended(fin, "a", 2.0));
        assert!(!race_ended(fin, "b", 2.0));
        assert!(!race_ended(b"garbage", "a", 0.0));
        assert!(!race_ended(
            br#"{"event":"lap","car":"a","lap":1,"lap_time":1.0,"time":1.0}"#,
            "a",
            0.0
        ));
    }

    #[test]
    fn an_end_stamped_before_the_latest_scan_is_ignored() {
        // A stray end at 0.0 s when the car has seen scans up to 64 s.
        let end = br#"{"event":"end","time":0.0,"reason":"stray"}"#;
        assert!(!race_ended(end, "a", 64.06));
        let retire = br#"{"event":"retire","car":"a","reason":"stray","time":10.0}"#;
        assert!(!race_ended(retire, "a", 64.06));
        // Within a few ticks: the arena's own (its last scan and the end
        // can share a tick).
        let end = br#"{"event":"end","time":64.03,"reason":"all cars done"}"#;
        assert!(race_ended(end, "a", 64.06));
    }
}
