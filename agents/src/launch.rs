//! An agent process: the policy, its optional links to a trainer
//! (recording its samples, following its weights) and the runtime that
//! drives one car.
//!
//! Recording and weight following share a second Zenoh session that only
//! connects (the driving session keeps Zenoh's low-latency transport, which
//! cannot carry sample batches or weights): to `join`, else to the driving
//! session's `connect` endpoints, else to a trainer on this machine.

use crate::build::{build, Follow, Kind, PolicyParams};
use crate::preprocess::Preprocess;
use crate::record::{RecordConfig, Recording};
use anyhow::Result;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;
use wire::json::AgentStats;
use wire::session::{Endpoints, DEFAULT_TRAINER};
use zenoh::Wait;

/// `--record`: the recorder's settings.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// This host's name in the stream key `<host>/<race>/<car>`.
    pub host: String,
    pub batch: usize,
    pub buffer: usize,
    pub preprocess: Preprocess,
    pub flush_timeout: Duration,
}

/// `--follow-weights NAME`.
#[derive(Debug, Clone)]
pub struct FollowOptions {
    pub name: String,
    pub wait: Duration,
}

/// Everything an agent process needs.
#[derive(Debug, Clone)]
pub struct AgentOptions {
    pub kind: Kind,
    pub params: PolicyParams,
    pub race: String,
    pub car: String,
    /// The driving session's endpoints (the arena, or a router to it).
    pub endpoints: Endpoints,
    pub record: Option<RecordOptions>,
    pub follow: Option<FollowOptions>,
    /// The trainer's network (recording, weights).
    pub join: Vec<String>,
    /// Stop when no scan has come for this long.
    pub idle_timeout: Duration,
}

impl AgentOptions {
    /// The race and car are key chunks; record batch [1, 10000], buffer
    /// [1, 1e8], flush timeout [0, 3600] s; follow wait [0, 86400] s; the
    /// policy's parameters ([`PolicyParams::validate`]).
    pub fn validate(&self) -> Result<(), bounds::Invalid> {
        let f = bounds::Fields::new("");
        for (field, v) in [("race", &self.race), ("car", &self.car)] {
            if !wire::keys::valid_name(v) {
                return Err(f.invalid(field, format!("{v:?}"), "a name of [A-Za-z0-9_.-]"));
            }
        }
        if let Some(r) = &self.record {
            f.int("record_batch", r.batch, 1, 10_000)?;
            f.int("record_buffer", r.buffer, 1, 100_000_000)?;
            f.float(
                "record_flush_timeout",
                r.flush_timeout.as_secs_f64(),
                0.0,
                3600.0,
            )?;
            if !wire::keys::valid_name(&r.host) {
                return Err(f.invalid("host", format!("{:?}", r.host), "a name of [A-Za-z0-9_.-]"));
            }
        }
        if let Some(w) = &self.follow {
            f.float("follow_wait", w.wait.as_secs_f64(), 0.0, 86_400.0)?;
            if !wire::keys::valid_name(&w.name) {
                return Err(f.invalid(
                    "follow_weights",
                    format!("{:?}", w.name),
                    "a name of [A-Za-z0-9_.-]",
                ));
            }
        }
        self.params.validate(self.kind, self.follow.is_some())
    }

    /// The second session's endpoints, when recording or following.
    fn trainer_endpoints(&self) -> Option<Endpoints> {
        if self.record.is_none() && self.follow.is_none() {
            return None;
        }
        let connect = if !self.join.is_empty() {
            self.join.clone()
        } else if !self.endpoints.connect.is_empty() {
            self.endpoints.connect.clone()
        } else {
            vec![DEFAULT_TRAINER.to_string()]
        };
        Some(Endpoints::connecting(connect).for_bulk())
    }
}

/// Builds the policy and drives until the race ends or `stop` is set.
pub fn run_agent(o: &AgentOptions, stop: Arc<AtomicBool>) -> Result<AgentStats> {
    o.validate()?;
    let wide = o
        .trainer_endpoints()
        .map(|e| wire::session::open_unless(&e, &stop))
        .transpose()?;
    let follow = match (&o.follow, &wide) {
        (Some(f), Some(session)) => Some(Follow {
            session,
            name: &f.name,
            wait: f.wait,
        }),
        _ => None,
    };
    let mut policy = build(o.kind, &o.params, follow)?;
    if let (Some(r), Some(session)) = (&o.record, &wide) {
        let mut rc = RecordConfig::new(format!("{}/{}/{}", r.host, o.race, o.car));
        rc.batch = r.batch;
        rc.buffer_samples = r.buffer.max(r.batch);
        rc.preprocess.kind = r.preprocess;
        rc.flush_timeout = r.flush_timeout;
        policy = Box::new(Recording::new(policy, session.clone(), rc)?);
    }
    crate::runtime::run(&o.endpoints, &o.race, &o.car, policy, stop, o.idle_timeout)
}

/// A built-in agent as a thread of its arena's process, on the arena's own
/// session: it takes only that session's scans, and its answer reaches the
/// arena without a socket or a thread hand-off (`paddock race
/// --agents-in-process`). No recording, no weight following.
pub fn run_in_process(
    session: &zenoh::Session,
    kind: Kind,
    params: &PolicyParams,
    race: &str,
    car: &str,
    stop: Arc<AtomicBool>,
) -> Result<AgentStats> {
    params.validate(kind, false)?;
    let policy = build(kind, params, None)?;
    crate::runtime::run_on(
        session,
        race,
        car,
        policy,
        stop,
        Duration::from_secs(120),
        zenoh::sample::Locality::SessionLocal,
    )
}

/// The in-process agents of one race, each [`run_in_process`] on a thread
/// (what agent processes are to `race::local::Children`).
#[derive(Default)]
pub struct InProcess {
    threads: Vec<(String, std::thread::JoinHandle<Option<AgentStats>>)>,
    failed: Arc<std::sync::Mutex<Option<String>>>,
    stop: Arc<AtomicBool>,
}

impl InProcess {
    /// Starts car `car`'s agent of race `race` on `session`.
    pub fn spawn(
        &mut self,
        session: &zenoh::Session,
        kind: Kind,
        params: PolicyParams,
        race: &str,
        car: &str,
    ) -> Result<()> {
        let (session, stop, failed) = (session.clone(), self.stop.clone(), self.failed.clone());
        let (race, name) = (race.to_string(), car.to_string());
        let h = std::thread::Builder::new()
            .name(format!("agent-{name}"))
            .spawn(move || {
                let r = run_in_process(&session, kind, &params, &race, &name, stop);
                if let Err(e) = &r {
                    *failed.lock().unwrap_or_else(|e| e.into_inner()) =
                        Some(format!("the agent of {name}: {e:#}"));
                }
                r.ok()
            })?;
        self.threads.push((car.to_string(), h));
        Ok(())
    }

    /// Asks which agent ended with an error, and why (for the arena's
    /// wait for its agents, while the threads run).
    pub fn failures(&self) -> impl Fn() -> Option<String> + Send + Sync + 'static {
        let failed = self.failed.clone();
        move || failed.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Stops the agents still running (they end with their race) and
    /// gives each car's stats (None for an agent that failed).
    pub fn finish(self) -> Vec<(String, Option<AgentStats>)> {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.threads
            .into_iter()
            .map(|(name, h)| (name, h.join().ok().flatten()))
            .collect()
    }
}

/// `--follow-league`: joins every race of a league server that `team` is in,
/// one after another, until the server announces the league's end (or
/// `stop`). Each race is a [`run_agent`] with the announced race and the
/// team's car; returns each race's name and stats. A race that fails for
/// this agent is reported and the league goes on.
pub fn follow_league(
    team: &str,
    base: &AgentOptions,
    stop: Arc<AtomicBool>,
    mut on_race: impl FnMut(&str, &Result<AgentStats>),
) -> Result<()> {
    use std::sync::atomic::Ordering;
    anyhow::ensure!(
        wire::keys::valid_name(team),
        "--team {team:?}: a name of [A-Za-z0-9_.-]"
    );
    let session = wire::session::open_unless(&base.endpoints, &stop)?;
    let next = session
        .declare_subscriber(wire::keys::LEAGUE_NEXT)
        .wait()
        .map_err(wire::session::zerr)?;
    let mut raced = std::collections::HashSet::new();
    while !stop.load(Ordering::Relaxed) {
        let Some(sample) = next
            .recv_timeout(Duration::from_millis(200))
            .map_err(wire::session::zerr)?
        else {
            continue;
        };
        let a: wire::json::LeagueAnnouncement =
            match serde_json::from_slice(&sample.payload().to_bytes()) {
                Ok(a) => a,
                Err(e) => {
                    tracing::warn!("an announcement that does not parse: {e}");
                    continue;
                }
            };
        if a.done {
            tracing::info!("league {} is over", a.league);
            break;
        }
        let Some(car) = a.car_of(team) else { continue };
        // A race handed out again (its worker gone, then back) has the
        // same key name and a new start deadline: it is raced again.
        if !raced.insert((a.race.clone(), a.start_deadline_unix_s.to_bits())) {
            continue;
        }
        eprintln!(
            "league {}: race {} ({} of {}) on {}, {} laps, as {car}",
            a.league, a.race, a.index, a.races, a.track, a.laps
        );
        let o = AgentOptions {
            race: a.race.clone(),
            car: car.to_string(),
            ..base.clone()
        };
        let r = run_agent(&o, stop.clone());
        on_race(&a.race, &r);
    }
    Ok(())
}
