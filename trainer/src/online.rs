//! Online training as the paper's node did it, on the trainer's own thread:
//! a replay buffer of received samples (the oldest `purge` dropped when it
//! holds more than `replay`), and `steps` Adam steps of `batch` for every
//! `every` new samples; a checkpoint every `checkpoint_every` steps, saved,
//! served and announced.

use crate::dataset::Samples;
use crate::metrics::{Layout, Metrics, MetricsRow, MetricsWriter, Split};
use crate::train::Trainer;
use agents::models::{Model, ModelConfig};
use anyhow::{Context, Result};
use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use wire::json::{CheckpointInfo, TrainStatus, TrainingFigures};
use wire::{keys, SampleBatch};
use zenoh::Wait;

/// What online training does, the paper's settings by default.
#[derive(Debug, Clone)]
pub struct OnlineConfig {
    pub model: ModelConfig,
    /// The checkpoint's name on `paddock/models/<name>`.
    pub name: String,
    /// `metrics.csv` and `checkpoints/` go here.
    pub out: PathBuf,
    /// Train online (else only collect).
    pub train: bool,
    /// `steps` Adam steps per `every` new samples.
    pub every: usize,
    pub steps: usize,
    pub batch: usize,
    pub replay: usize,
    pub purge: usize,
    pub lr: f64,
    pub seed: u64,
    /// Stop training after this many steps (collection goes on).
    pub max_steps: Option<u64>,
    pub checkpoint_every: u64,
}

impl OnlineConfig {
    /// | field | range |
    /// |---|---|
    /// | name | a key chunk |
    /// | every | [1, 1000000] samples |
    /// | steps | [1, 1000] |
    /// | batch | [1, 100000] |
    /// | replay | [2, 100000000] samples |
    /// | purge | [1, replay - 1] |
    /// | lr | (0, 1] |
    /// | max_steps | [1, 1e12] |
    /// | checkpoint_every | [1, 1e7] |
    pub fn validate(&self) -> Result<(), bounds::Invalid> {
        let f = bounds::Fields::new("");
        if !keys::valid_name(&self.name) {
            return Err(f.invalid(
                "name",
                format!("{:?}", self.name),
                "a name of [A-Za-z0-9_.-]",
            ));
        }
        f.int("every", self.every, 1, 1_000_000)?;
        f.int("steps", self.steps, 1, 1000)?;
        f.int("batch", self.batch, 1, 100_000)?;
        f.int("replay", self.replay, 2, 100_000_000)?;
        f.int("purge", self.purge, 1, self.replay - 1)?;
        f.positive("lr", self.lr, 1.0)?;
        if let Some(m) = self.max_steps {
            f.int("max_steps", m, 1, 1_000_000_000_000)?;
        }
        f.int("checkpoint_every", self.checkpoint_every, 1, 10_000_000)
    }

    pub fn new(model: ModelConfig, out: PathBuf) -> Self {
        Self {
            name: model.kind.name().into(),
            model,
            out,
            train: true,
            every: 50,
            steps: 1,
            batch: 100,
            replay: 500_000,
            purge: 20_000,
            lr: 1e-3,
            seed: 0,
            max_steps: None,
            checkpoint_every: 100,
        }
    }
}

/// What the training thread shares with the rest of the trainer.
#[derive(Default)]
pub(crate) struct TrainState {
    pub(crate) status: Mutex<TrainStatus>,
    /// The latest checkpoint's bytes and info, as served.
    pub(crate) latest: Mutex<Option<(Vec<u8>, CheckpointInfo)>>,
    /// Samples received this run (what earns training steps).
    pub(crate) new_samples: AtomicU64,
    /// Samples the dataset holds.
    pub(crate) held: AtomicU64,
}

impl TrainState {
    pub(crate) fn status(&self) -> MutexGuard<'_, TrainStatus> {
        self.status.lock().unwrap_or_else(|e| e.into_inner())
    }
}

pub(crate) fn checkpoint_paths(out: &Path) -> (PathBuf, PathBuf) {
    let d = out.join("checkpoints");
    (d.join("latest.safetensors"), d.join("latest.json"))
}

/// Writes a file whole or not at all (a reader never sees half of it).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("{}: cannot write", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(())
}

/// The replay buffer: rows in arrival order; a batch continues its stream's
/// previous batch when nothing else came between.
pub(crate) struct Replay {
    pub(crate) data: Samples,
    last: HashMap<String, (u64, usize)>,
    pub(crate) candidates: Vec<usize>,
    np: bool,
    pub(crate) purged: u64,
    nonfinite: u64,
}

impl Replay {
    pub(crate) fn new(width: usize, np: bool) -> Self {
        Self {
            data: Samples::new(width),
            last: HashMap::new(),
            candidates: Vec::new(),
            np,
            purged: 0,
            nonfinite: 0,
        }
    }

    pub(crate) fn push(&mut self, b: &SampleBatch) {
        let follows = self
            .last
            .get(&b.stream)
            .is_some_and(|&(end, row)| end == b.first_seq && row + 1 == self.data.len());
        let from = self.data.len();
        self.nonfinite += self.data.push_batch(b, !follows) as u64;
        self.last
            .insert(b.stream.clone(), (b.end_seq(), self.data.len() - 1));
        for i in from..self.data.len() {
            if !self.np || !self.data.starts[i] {
                self.candidates.push(i);
            }
        }
    }

    pub(crate) fn purge(&mut self, max: usize, purge: usize) {
        if self.data.len() <= max {
            return;
        }
        let n = purge.max(self.data.len() - max);
        self.data.purge_front(n);
        self.purged += n as u64;
        self.last.retain(|_, v| v.1 >= n);
        for v in self.last.values_mut() {
            v.1 -= n;
        }
        self.candidates = (0..self.data.len())
            .filter(|&i| !self.np || !self.data.starts[i])
            .collect();
    }
}

/// The training loop's state.
struct Online<'a> {
    cfg: &'a OnlineConfig,
    sh: &'a TrainState,
    session: &'a zenoh::Session,
    replay: Replay,
    t: Trainer,
    /// The last 50 steps' training-batch metrics.
    recent: VecDeque<Metrics>,
    /// Steps taken by this process (a resumed run started at `t.steps`).
    done_here: u64,
    last_ckpt: u64,
    train_secs: f64,
    failed: u64,
    csv: MetricsWriter,
}

impl Online<'_> {
    /// Steps earned by the samples so far and not yet taken.
    fn owed(&self) -> u64 {
        let max = self.cfg.max_steps.unwrap_or(u64::MAX);
        if !self.cfg.train || self.t.steps >= max {
            return 0;
        }
        let new = self.sh.new_samples.load(Ordering::Relaxed);
        let earned = (new / self.cfg.every as u64) * self.cfg.steps as u64;
        earned
            .saturating_sub(self.done_here)
            .min(max - self.t.steps)
    }

    fn mean(&self, f: fn(&Metrics) -> f64) -> f64 {
        let v: Vec<f64> = self
            .recent
            .iter()
            .map(f)
            .filter(|x| x.is_finite())
            .collect();
        wire::stats::mean(&v)
    }

    /// Takes in what arrived (never waits).
    fn take_in(&mut self, rx: &mpsc::Receiver<SampleBatch>) {
        let mut got_any = false;
        while let Ok(b) = rx.try_recv() {
            self.replay.push(&b);
            got_any = true;
        }
        if got_any {
            self.replay.purge(self.cfg.replay, self.cfg.purge);
        }
    }

    /// One step. A failed step (a non-finite loss) is counted and skipped:
    /// the weights are left as they were.
    fn step(&mut self) -> Result<()> {
        let s0 = Instant::now();
        match self
            .t
            .step(&self.replay.data, &self.replay.candidates, self.cfg.batch)
        {
            Ok(m) => {
                self.csv.write(&MetricsRow {
                    step: self.t.steps,
                    split: Split::Train,
                    loss: m.loss,
                    mae: m.mae,
                    nll: m.nll,
                    replay_rows: Some(self.replay.data.len()),
                    new_samples: Some(self.sh.new_samples.load(Ordering::Relaxed)),
                })?;
                self.recent.push_back(m);
                if self.recent.len() > 50 {
                    self.recent.pop_front();
                }
            }
            Err(e) => {
                self.failed += 1;
                let mut st = self.sh.status();
                st.failed_steps = self.failed;
                st.error = Some(format!("{e:#}"));
            }
        }
        self.train_secs += s0.elapsed().as_secs_f64();
        self.done_here += 1;
        Ok(())
    }

    /// Saves, serves and announces the weights.
    fn checkpoint(&mut self) -> Result<()> {
        let info = CheckpointInfo {
            name: self.cfg.name.clone(),
            step: self.t.steps,
            samples: self.sh.held.load(Ordering::Relaxed),
            metrics: TrainingFigures {
                loss: self.mean(|m| m.loss),
                mae: self.mean(|m| m.mae),
                nll: self.mean(|m| m.nll),
                replay_rows: self.replay.data.len(),
            },
        };
        self.csv.flush()?;
        let bytes = self.t.model()?.to_bytes()?;
        let (p, pj) = checkpoint_paths(&self.cfg.out);
        write_atomic(&p, &bytes)?;
        write_atomic(&pj, &serde_json::to_vec_pretty(&info)?)?;
        let note = serde_json::to_vec(&info)?;
        *self.sh.latest.lock().unwrap_or_else(|e| e.into_inner()) = Some((bytes, info));
        let _ = self
            .session
            .put(keys::model_updated(&self.cfg.name), note)
            .wait();
        self.last_ckpt = self.t.steps;
        Ok(())
    }

    fn publish_status(&self) {
        let max = self.cfg.max_steps.unwrap_or(u64::MAX);
        let mut st = self.sh.status();
        st.steps = self.t.steps;
        st.owed = self.owed();
        st.replay_rows = self.replay.data.len();
        st.purged = self.replay.purged;
        st.nonfinite_rows = self.replay.nonfinite;
        st.loss = self.mean(|m| m.loss);
        st.mae = self.mean(|m| m.mae);
        st.nll = self.mean(|m| m.nll);
        st.steps_per_second = if self.train_secs > 0.0 {
            self.done_here as f64 / self.train_secs
        } else {
            0.0
        };
        st.checkpoint_step = self.last_ckpt;
        st.done = self.t.steps >= max;
    }
}

/// Trains on what `rx` brings until `stop` is set.
pub(crate) fn train_loop(
    cfg: &OnlineConfig,
    model: Model,
    start_step: u64,
    sh: &TrainState,
    session: &zenoh::Session,
    rx: mpsc::Receiver<SampleBatch>,
    stop: &AtomicBool,
) -> Result<()> {
    let mut t = Trainer::new(model, None, cfg.lr, cfg.seed)?;
    t.steps = start_step;
    let mut o = Online {
        cfg,
        sh,
        session,
        replay: Replay::new(cfg.model.preprocess.bins + 2, cfg.model.kind.is_np()),
        t,
        recent: VecDeque::new(),
        done_here: 0,
        last_ckpt: start_step,
        train_secs: 0.0,
        failed: 0,
        csv: MetricsWriter::open(&cfg.out.join("metrics.csv"), Layout::Online, true)?,
    };
    let max = cfg.max_steps.unwrap_or(u64::MAX);
    loop {
        o.take_in(&rx);
        let stopping = stop.load(Ordering::Relaxed);
        if o.owed() > 0 && !stopping && o.replay.candidates.len() >= cfg.batch.min(2) {
            o.step()?;
        } else if !stopping {
            std::thread::sleep(Duration::from_millis(5));
        }
        let steps = o.t.steps;
        let due = steps >= o.last_ckpt + cfg.checkpoint_every
            || (stopping && steps > o.last_ckpt)
            || (steps == max && steps > o.last_ckpt);
        if due {
            o.checkpoint()?;
        }
        o.publish_status();
        if stopping {
            return Ok(());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(stream: &str, first: u64, n: usize) -> SampleBatch {
        let mut b = SampleBatch::new(stream, "paper", 3, first);
        for i in 0..n {
            let s = first + i as u64;
            b.push(s * 10_000_000, &[0.5; 3], 1.0, 0.0, 0.1, 0.5, 0.0, 0.0, 2.0);
        }
        b
    }

    #[test]
    fn the_replay_buffer_purges_the_oldest_and_keeps_pairs_valid() {
        let mut r = Replay::new(5, true);
        // Stream a's second batch follows its first: one pair across them.
        r.push(&batch("h/r/a", 0, 50));
        r.push(&batch("h/r/a", 50, 50));
        assert_eq!(r.candidates.len(), 99);
        // Stream b interleaves: its batch starts a new stream segment.
        r.push(&batch("h/r/b", 0, 50));
        r.push(&batch("h/r/a", 100, 50));
        assert_eq!(r.candidates.len(), 99 + 49 + 49);
        // Full at 150 rows: the oldest 60 go (at least `purge`).
        r.purge(150, 60);
        assert_eq!(r.data.len(), 140);
        assert_eq!(r.purged, 60);
        assert!(r.data.starts[0]);
        for &i in &r.candidates {
            assert!(i > 0 && !r.data.starts[i] && i < r.data.len());
        }
        // What was stream a's last row moved with the purge: a continues.
        r.push(&batch("h/r/a", 150, 10));
        let n = r.data.len();
        assert!(!r.data.starts[n - 10], "a's batch continues its stream");
    }
}
