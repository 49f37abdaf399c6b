//! Recording: a policy wrapper that turns each tick into a driving sample
//! (the preprocessed observation, FTG's steering on the raw scan, the command
//! sent, the sim stamp, a per-stream sequence number) and a sender thread
//! that publishes them in batches on `paddock/samples/<host>/<race>/<car>`.
//!
//! Losing nothing: the sender keeps every batch the trainer has not
//! acknowledged in a bounded buffer. Once a second it asks the trainer's
//! queryable `paddock/trainer/acks/<stream>` which sequence ranges it holds
//! (flushed to its dataset), forgets the batches covered, and resends those
//! that are not covered and were last sent more than `resend_after` ago. When
//! the buffer is full the oldest batch is dropped and counted. At the end the
//! sender keeps resending until every batch is acknowledged or
//! `flush_timeout` has passed.
//!
//! Recording never blocks the lockstep: the policy hands full batches to the
//! sender over a channel, and the sender publishes with congestion control
//! `Drop` on its own session (the resend protocol covers what a congested or
//! broken link drops).

use crate::ftg::Ftg;
use crate::preprocess::{Features, PreprocessConfig, Preprocessor};
use crate::runtime::{Drive, Observation, Policy};
use anyhow::Result;
use std::collections::VecDeque;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use wire::json::{Acks, PolicyReport, RecordStats};
use wire::session::zerr;
use wire::{keys, SampleBatch};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

#[derive(Debug, Clone)]
pub struct RecordConfig {
    /// `<host>/<race>/<car>`.
    pub stream: String,
    pub preprocess: PreprocessConfig,
    /// Samples per batch (the paper trains every 50 scans).
    pub batch: usize,
    /// Unacknowledged samples kept for resending.
    pub buffer_samples: usize,
    pub ack_every: Duration,
    pub resend_after: Duration,
    /// At most this many samples resent per round (once a second), so a
    /// link that comes back is not flooded.
    pub resend_per_round: usize,
    /// How long the end of a run waits for the last acknowledgements.
    pub flush_timeout: Duration,
}

impl RecordConfig {
    pub fn new(stream: String) -> Self {
        Self {
            stream,
            preprocess: PreprocessConfig {
                kind: crate::preprocess::Preprocess::Paper,
                ..Default::default()
            },
            batch: 50,
            buffer_samples: 100_000,
            ack_every: Duration::from_secs(1),
            resend_after: Duration::from_secs(2),
            resend_per_round: 10_000,
            flush_timeout: Duration::from_secs(30),
        }
    }
}

struct Tick {
    stamp_ns: u64,
    v: f32,
    omega: f32,
}

/// Wraps a policy; records each tick's sample after the command is sent.
pub struct Recording {
    inner: Box<dyn Policy>,
    pre: Preprocessor,
    features: Features,
    ftg: Ftg,
    ftg_steer: f32,
    tick: Option<Tick>,
    batch: SampleBatch,
    config: RecordConfig,
    next_seq: u64,
    tx: Option<mpsc::Sender<SampleBatch>>,
    thread: Option<std::thread::JoinHandle<()>>,
    stats: Arc<Mutex<RecordStats>>,
}

impl Recording {
    /// Starts the sender on `session` (its own session: see the module doc).
    pub fn new(
        inner: Box<dyn Policy>,
        session: zenoh::Session,
        config: RecordConfig,
    ) -> Result<Self> {
        anyhow::ensure!(
            config.batch > 0,
            "the record batch must be at least 1 sample"
        );
        let key = keys::samples_of_stream(&config.stream).ok_or_else(|| {
            anyhow::anyhow!(
                "record stream {:?} is not <host>/<race>/<car> of [A-Za-z0-9_.-]",
                config.stream
            )
        })?;
        let stats = Arc::new(Mutex::new(RecordStats {
            stream: config.stream.clone(),
            ..Default::default()
        }));
        let (tx, rx) = mpsc::channel();
        let sender = Sender {
            publisher: session
                .declare_publisher(key)
                .encoding(
                    zenoh::bytes::Encoding::APPLICATION_CDR
                        .with_schema(wire::samples::SAMPLE_BATCH),
                )
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(zerr)?,
            session,
            config: config.clone(),
            buffer: VecDeque::new(),
            buffered: 0,
            stats: stats.clone(),
        };
        let thread = std::thread::Builder::new()
            .name("record".into())
            .spawn(move || sender.run(rx))?;
        Ok(Self {
            inner,
            pre: Preprocessor::new(config.preprocess),
            features: Features::default(),
            ftg: Ftg::new(Default::default()),
            ftg_steer: f32::NAN,
            tick: None,
            batch: SampleBatch::new(
                &config.stream,
                config.preprocess.kind.name(),
                config.preprocess.bins as u32,
                0,
            ),
            config,
            next_seq: 0,
            tx: Some(tx),
            thread: Some(thread),
            stats,
        })
    }

    fn ship(&mut self) {
        if self.batch.is_empty() {
            return;
        }
        let next = SampleBatch::new(
            &self.config.stream,
            &self.batch.preprocess,
            self.batch.bins,
            self.next_seq,
        );
        let full = std::mem::replace(&mut self.batch, next);
        if let Some(tx) = &self.tx {
            let _ = tx.send(full);
        }
    }
}

impl Policy for Recording {
    fn act(&mut self, obs: &Observation) -> Drive {
        let s = obs.scan;
        self.tick = match self.pre.features(
            &s.ranges,
            s.angle_min,
            s.angle_increment,
            &mut self.features,
        ) {
            Ok(()) => {
                let (v, omega) = crate::learned::velocities(obs);
                self.ftg_steer = self.ftg.compute(&s.ranges).steer as f32;
                Some(Tick {
                    stamp_ns: s.header.stamp.as_nanos(),
                    v,
                    omega,
                })
            }
            Err(_) => {
                self.stats
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .skipped_ticks += 1;
                None
            }
        };
        self.inner.act(obs)
    }

    fn after_send(&mut self) {
        self.inner.after_send();
    }

    fn sent(&mut self, drive: Drive) {
        self.inner.sent(drive);
        let Some(t) = self.tick.take() else { return };
        let f = &self.features;
        self.batch.push(
            t.stamp_ns,
            &f.bins,
            t.v,
            t.omega,
            f.phi_star,
            f.d_star,
            self.ftg_steer,
            drive.steer as f32,
            drive.speed as f32,
        );
        self.next_seq += 1;
        if self.batch.len() >= self.config.batch {
            self.ship();
        }
    }

    fn finish(&mut self) {
        self.inner.finish();
        self.ship();
        drop(self.tx.take());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }

    fn report(&self) -> PolicyReport {
        let mut st = self.stats.lock().unwrap_or_else(|e| e.into_inner()).clone();
        st.samples = self.next_seq;
        PolicyReport {
            record: Some(st),
            ..self.inner.report()
        }
    }
}

impl Drop for Recording {
    fn drop(&mut self) {
        drop(self.tx.take());
    }
}

struct Entry {
    first: u64,
    end: u64,
    bytes: zenoh::bytes::ZBytes,
    last_sent: Instant,
}

struct Sender {
    session: zenoh::Session,
    publisher: zenoh::pubsub::Publisher<'static>,
    config: RecordConfig,
    buffer: VecDeque<Entry>,
    buffered: usize,
    stats: Arc<Mutex<RecordStats>>,
}

impl Sender {
    fn stats(&self) -> std::sync::MutexGuard<'_, RecordStats> {
        self.stats.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn publish(&self, bytes: &zenoh::bytes::ZBytes) {
        if self.publisher.put(bytes.clone()).wait().is_err() {
            self.stats().publish_errors += 1;
        }
    }

    fn add(&mut self, b: SampleBatch) {
        let bytes = zenoh::bytes::ZBytes::from(b.encode());
        self.publish(&bytes);
        let n = b.len();
        self.buffer.push_back(Entry {
            first: b.first_seq,
            end: b.end_seq(),
            bytes,
            last_sent: Instant::now(),
        });
        self.buffered += n;
        let mut dropped = 0;
        while self.buffered > self.config.buffer_samples && self.buffer.len() > 1 {
            let e = self.buffer.pop_front().expect("non-empty");
            let k = (e.end - e.first) as usize;
            self.buffered -= k;
            dropped += k as u64;
        }
        let mut s = self.stats();
        s.batches += 1;
        s.dropped_samples += dropped;
    }

    /// Asks the trainer what it holds; forgets what it has and resends what
    /// it lacks. Returns whether a trainer answered.
    fn reconcile(&mut self, now: Instant) -> bool {
        let Some(acks) = self.query_acks() else {
            return false;
        };
        let mut acked = 0;
        self.buffer.retain(|e| {
            let keep = !acks.covers(e.first, e.end);
            if !keep {
                acked += e.end - e.first;
            }
            keep
        });
        self.buffered -= acked as usize;
        let mut resent = (0, 0);
        let mut budget = self.config.resend_per_round as u64;
        for e in &mut self.buffer {
            if budget < e.end - e.first {
                break;
            }
            if now.duration_since(e.last_sent) >= self.config.resend_after {
                budget -= e.end - e.first;
                if self.publisher.put(e.bytes.clone()).wait().is_err() {
                    continue;
                }
                e.last_sent = now;
                resent.0 += 1;
                resent.1 += e.end - e.first;
            }
        }
        let mut s = self.stats();
        s.ack_replies += 1;
        s.acked_samples += acked;
        s.resent_batches += resent.0;
        s.resent_samples += resent.1;
        true
    }

    fn query_acks(&self) -> Option<Acks> {
        let replies = self
            .session
            .get(keys::acks(&self.config.stream))
            .timeout(Duration::from_millis(800))
            .wait()
            .ok()?;
        while let Ok(r) = replies.recv() {
            if let Ok(s) = r.result() {
                if let Ok(a) = serde_json::from_slice::<Acks>(&s.payload().to_bytes()) {
                    return Some(a);
                }
            }
        }
        None
    }

    fn run(mut self, rx: mpsc::Receiver<SampleBatch>) {
        let mut last_check = Instant::now();
        loop {
            match rx.recv_timeout(Duration::from_millis(100)) {
                Ok(b) => self.add(b),
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
            if last_check.elapsed() >= self.config.ack_every && !self.buffer.is_empty() {
                self.reconcile(Instant::now());
                last_check = Instant::now();
            }
        }
        // The end: keep reconciling until everything is acknowledged.
        let deadline = Instant::now() + self.config.flush_timeout;
        while !self.buffer.is_empty() && Instant::now() < deadline {
            let t = Instant::now();
            self.reconcile(t);
            if self.buffer.is_empty() {
                break;
            }
            std::thread::sleep(Duration::from_millis(500).saturating_sub(t.elapsed()));
        }
        let unacked = self.buffered as u64;
        self.stats().unacked_samples = unacked;
    }
}
