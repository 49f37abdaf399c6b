//! The agent runtime: subscribes a car's odometry and scan, calls a
//! [`Policy`] on each scan, and publishes the drive command stamped with the
//! scan's stamp (the arena's lockstep matches on it). A new policy is one
//! small type implementing [`Policy`].

use crate::session::{open, Endpoints};
use anyhow::{Context, Result};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use wire::{keys, AckermannDriveStamped, Header, LaserScan, Odometry};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::sample::{Locality, SampleKind};
use zenoh::Wait;

/// A drive command.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Drive {
    pub steer: f64,
    pub speed: f64,
}

/// What a policy sees each tick.
pub struct Observation<'a> {
    pub scan: &'a LaserScan,
    /// The latest odometry (published by the arena just before the scan).
    pub odom: Option<&'a Odometry>,
}

pub trait Policy: Send + 'static {
    fn act(&mut self, obs: &Observation) -> Drive;
    /// The command that was sent for the last `act` (after any filter).
    fn sent(&mut self, _drive: Drive) {}
    /// The run is over (flush what is buffered); called before `report`.
    fn finish(&mut self) {}
    /// Policy-specific counters for the agent's stats (JSON object or null).
    fn report(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
}

/// Runs `act` and tells the policy what was sent.
pub fn decide(policy: &mut dyn Policy, obs: &Observation) -> Drive {
    let d = policy.act(obs);
    let d = if d.steer.is_finite() && d.speed.is_finite() {
        d
    } else {
        Drive::default()
    };
    policy.sent(d);
    d
}

/// Counters an agent reports when it stops.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct AgentStats {
    pub ticks: u64,
    pub undecodable: u64,
    pub policy_us_p50: f64,
    pub policy_us_p99: f64,
    /// What the policy reports (CBF changes, model errors, ...).
    pub policy: serde_json::Value,
}

struct AgentState {
    policy: Box<dyn Policy>,
    odom: Option<Odometry>,
    stats: AgentStats,
    times: Vec<f64>,
    last_input: Instant,
    error: Option<String>,
}

/// Runs `policy` for car `car` of race `race` until the race ends, `stop` is
/// set, or no scan arrives for `idle_timeout`. The policy runs in the Zenoh
/// subscriber's callback: a scan is answered without a thread hand-off.
pub fn run(
    endpoints: &Endpoints,
    race: &str,
    car: &str,
    policy: Box<dyn Policy>,
    stop: Arc<AtomicBool>,
    idle_timeout: Duration,
) -> Result<AgentStats> {
    let session = open(endpoints)?;
    let publisher = session
        .declare_publisher(keys::drive(race, car))
        .encoding(Encoding::APPLICATION_CDR.with_schema(wire::msgs::ACKERMANN_DRIVE_STAMPED))
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(zerr)?;
    let state = Arc::new(Mutex::new(AgentState {
        policy,
        odom: None,
        stats: AgentStats::default(),
        times: Vec::new(),
        last_input: Instant::now(),
        error: None,
    }));
    let st = state.clone();
    let frame = car.to_string();
    let _inputs = session
        .declare_subscriber(format!("{}/{race}/{car}/*", keys::ROOT))
        .allowed_origin(Locality::Remote)
        .callback(move |sample| {
            if sample.kind() != SampleKind::Put {
                return;
            }
            let mut s = st.lock().unwrap_or_else(|e| e.into_inner());
            s.last_input = Instant::now();
            let key = sample.key_expr().as_str();
            let bytes = sample.payload().to_bytes();
            if key.ends_with("/odom") {
                match Odometry::decode(&bytes) {
                    Ok(o) => s.odom = Some(o),
                    Err(_) => s.stats.undecodable += 1,
                }
            } else if key.ends_with("/scan") {
                let Ok(scan) = LaserScan::decode(&bytes) else {
                    s.stats.undecodable += 1;
                    return;
                };
                let t0 = Instant::now();
                let s = &mut *s;
                let drive = decide(
                    s.policy.as_mut(),
                    &Observation {
                        scan: &scan,
                        odom: s.odom.as_ref(),
                    },
                );
                s.times.push(t0.elapsed().as_secs_f64() * 1e6);
                let msg = AckermannDriveStamped {
                    header: Header {
                        stamp: scan.header.stamp,
                        frame_id: frame.clone(),
                    },
                    steering_angle: drive.steer as f32,
                    speed: drive.speed as f32,
                    ..Default::default()
                };
                if let Err(e) = publisher.put(msg.encode()).wait() {
                    s.error = Some(format!("publishing the drive: {e}"));
                }
                s.stats.ticks += 1;
            }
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
    while !stop.load(Ordering::Relaxed) {
        if let Some(ev) = events
            .recv_timeout(Duration::from_millis(50))
            .map_err(zerr)?
        {
            if race_ended(&ev.payload().to_bytes(), car) {
                break;
            }
        }
        let s = state.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(e) = &s.error {
            anyhow::bail!("{e}");
        }
        if s.last_input.elapsed() > idle_timeout {
            tracing::info!("no input for {idle_timeout:?}: stopping");
            break;
        }
    }
    drop(_inputs);
    let mut s = state.lock().unwrap_or_else(|e| e.into_inner());
    let mut times = std::mem::take(&mut s.times);
    times.sort_by(f64::total_cmp);
    let pct = |q: f64| {
        if times.is_empty() {
            0.0
        } else {
            times[((times.len() - 1) as f64 * q).round() as usize]
        }
    };
    s.policy.finish();
    let mut stats = s.stats.clone();
    stats.policy = s.policy.report();
    stats.policy_us_p50 = pct(0.5);
    stats.policy_us_p99 = pct(0.99);
    Ok(stats)
}

/// Whether an event says the race is over, or this car is out of it.
fn race_ended(payload: &[u8], car: &str) -> bool {
    let Ok(v) = serde_json::from_slice::<serde_json::Value>(payload) else {
        return false;
    };
    match v["event"].as_str() {
        Some("end") => true,
        Some("finish") | Some("retire") => v["car"].as_str() == Some(car),
        _ => false,
    }
}

pub fn zerr(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

/// Runs a policy from the command line: connects, drives, prints its stats.
pub fn run_cli(
    endpoints: &Endpoints,
    race: &str,
    car: &str,
    policy: Box<dyn Policy>,
) -> Result<()> {
    anyhow::ensure!(
        keys::valid_name(race) && keys::valid_name(car),
        "--race and --car must be non-empty names of [A-Za-z0-9_.-]"
    );
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))
        .context("installing the Ctrl-C handler")?;
    let stats = run(endpoints, race, car, policy, stop, Duration::from_secs(120))?;
    println!("{}", serde_json::to_string(&stats)?);
    Ok(())
}
