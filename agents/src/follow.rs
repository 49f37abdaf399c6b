//! Following a trainer's weights: `paddock agent pinp --follow-weights NAME`.
//!
//! At start the agent asks the queryable `paddock/models/<NAME>` for the
//! latest checkpoint (retrying until one exists). A subscriber on
//! `paddock/models/<NAME>/updated` wakes a fetch thread on each announcement;
//! that thread queries the weights, parses them and builds the inference plan,
//! and leaves it for the policy, which swaps it in at the start of its next
//! tick (a pointer swap under an uncontended lock): no tick waits for the
//! network or the parsing.

use crate::learned::{LearnedPolicy, Weights};
use crate::models::{Model, ModelKind};
use crate::runtime::{Drive, Observation, Policy};
use anyhow::{Context, Result};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};
use wire::json::{CheckpointInfo, FollowStats, PolicyReport};
use wire::keys;
use wire::session::zerr;
use zenoh::Wait;

/// Queries `paddock/models/<name>` once; the newest reply wins.
pub fn fetch(
    session: &zenoh::Session,
    name: &str,
    kind: Option<ModelKind>,
    timeout: Duration,
) -> Result<Option<(Model, CheckpointInfo)>> {
    let replies = session
        .get(keys::model(name))
        .timeout(timeout)
        .wait()
        .map_err(zerr)?;
    let mut best: Option<(Model, CheckpointInfo)> = None;
    let mut last_err = None;
    while let Ok(r) = replies.recv() {
        let Ok(sample) = r.result() else { continue };
        let info: CheckpointInfo = sample
            .attachment()
            .and_then(|a| serde_json::from_slice(&a.to_bytes()).ok())
            .unwrap_or_default();
        match Model::from_bytes(&sample.payload().to_bytes(), kind) {
            Ok(m) => {
                if best.as_ref().is_none_or(|(_, b)| info.step >= b.step) {
                    best = Some((m, info));
                }
            }
            Err(e) => last_err = Some(e),
        }
    }
    if best.is_none() {
        if let Some(e) = last_err {
            return Err(e.context(format!("the weights served on {}", keys::model(name))));
        }
    }
    Ok(best)
}

/// Fetches, retrying each second, until weights exist or `wait` passes.
pub fn fetch_initial(
    session: &zenoh::Session,
    name: &str,
    kind: ModelKind,
    wait: Duration,
) -> Result<(Model, CheckpointInfo)> {
    let start = Instant::now();
    loop {
        if let Some(found) = fetch(session, name, Some(kind), Duration::from_secs(2))? {
            return Ok(found);
        }
        anyhow::ensure!(
            start.elapsed() < wait,
            "no weights on {} after {wait:?}: is a `paddock trainer --name {name}` reachable and has it saved a checkpoint?",
            keys::model(name)
        );
        std::thread::sleep(Duration::from_secs(1));
    }
}

#[derive(Default)]
struct Shared {
    ready: Option<(Weights, CheckpointInfo)>,
    fetch_errors: u64,
    last_error: Option<String>,
}

/// A learned policy whose weights follow a trainer's announcements.
pub struct FollowWeights {
    inner: LearnedPolicy,
    shared: Arc<Mutex<Shared>>,
    step: u64,
    updates: u64,
    name: String,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl FollowWeights {
    /// `inner` runs the weights of checkpoint `step`; `session` reaches the trainer.
    pub fn new(
        inner: LearnedPolicy,
        session: zenoh::Session,
        name: &str,
        step: u64,
    ) -> Result<Self> {
        let shared = Arc::new(Mutex::new(Shared::default()));
        let (tx, rx) = mpsc::channel::<u64>();
        let subscriber = session
            .declare_subscriber(keys::model_updated(name))
            .callback(move |s| {
                let info: CheckpointInfo =
                    serde_json::from_slice(&s.payload().to_bytes()).unwrap_or_default();
                let _ = tx.send(info.step);
            })
            .wait()
            .map_err(zerr)?;
        let kind = inner.kind();
        let (sh, nm) = (shared.clone(), name.to_string());
        std::thread::Builder::new()
            .name("follow-weights".into())
            .spawn(move || {
                let mut have = step;
                while let Ok(mut announced) = rx.recv() {
                    // Coalesce a burst of announcements into one fetch.
                    while let Ok(s) = rx.try_recv() {
                        announced = announced.max(s);
                    }
                    if announced <= have && announced != 0 {
                        continue;
                    }
                    let got = fetch(&session, &nm, Some(kind), Duration::from_secs(5))
                        .and_then(|f| f.context("no reply"))
                        .and_then(|(m, info)| Ok((Weights::new(&m)?, info)));
                    let mut g = sh.lock().unwrap_or_else(|e| e.into_inner());
                    match got {
                        Ok((w, info)) if info.step > have => {
                            have = info.step;
                            g.ready = Some((w, info));
                        }
                        Ok(_) => {}
                        Err(e) => {
                            g.fetch_errors += 1;
                            g.last_error = Some(format!("{e:#}"));
                        }
                    }
                }
            })?;
        Ok(Self {
            inner,
            shared,
            step,
            updates: 0,
            name: name.to_string(),
            _subscriber: subscriber,
        })
    }
}

impl Policy for FollowWeights {
    fn act(&mut self, obs: &Observation) -> Drive {
        let ready = self.shared.try_lock().ok().and_then(|mut g| g.ready.take());
        if let Some((w, info)) = ready {
            if self.inner.swap(w).is_ok() {
                self.step = info.step;
                self.updates += 1;
            }
        }
        self.inner.act(obs)
    }

    fn sent(&mut self, drive: Drive) {
        self.inner.sent(drive);
    }

    fn after_send(&mut self) {
        self.inner.after_send();
    }

    fn report(&self) -> PolicyReport {
        let g = self.shared.lock().unwrap_or_else(|e| e.into_inner());
        PolicyReport {
            follow: Some(FollowStats {
                name: self.name.clone(),
                updates: self.updates,
                step: self.step,
                fetch_errors: g.fetch_errors,
                last_error: g.last_error.clone(),
            }),
            ..self.inner.report()
        }
    }
}
