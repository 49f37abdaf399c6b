//! `paddock trainer`: one process that many hosts' recording agents stream to.
//!
//! - subscribes `paddock/samples/**`, writes each sample once to the dataset
//!   ([`crate::ingest`]) and answers `paddock/trainer/acks/<stream>` with the
//!   sequence ranges it has flushed;
//! - trains online as the paper's node did: a replay buffer (500,000 samples
//!   by default, the oldest 20,000 purged when full) and `steps` Adam steps
//!   of `batch` for every `every` new samples, on a thread of its own so
//!   that ingest never waits for a step;
//! - saves a checkpoint every `checkpoint_every` steps to
//!   `DIR/checkpoints/latest.safetensors` (+ `latest.json`), serves it on the
//!   queryable `paddock/models/<name>` (payload: safetensors; attachment:
//!   JSON step, samples, metrics) and announces it with a put on
//!   `paddock/models/<name>/updated`;
//! - publishes its status (samples per stream, gaps, duplicates, loss, MAE,
//!   NLL) on `paddock/trainer/status` once a second and writes it to
//!   `DIR/status.json`.
//!
//! Restarting on the same DIR resumes: the dataset's samples refill the
//! replay buffer, the stream bookkeeping is rebuilt (so resent samples are
//! still recognised as duplicates), and training continues from the last
//! checkpoint (Adam's moments start afresh).

use crate::dataset::Samples;
use crate::ingest::Dataset;
use crate::train::{Metrics, Trainer};
use agents::follow::CheckpointInfo;
use agents::models::{Model, ModelConfig};
use agents::record::{preprocess_name, Acks};
use agents::runtime::zerr;
use agents::session::Endpoints;
use anyhow::{Context, Result};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};
use wire::{keys, SampleBatch};
use zenoh::bytes::Encoding;
use zenoh::Wait;

#[derive(Debug, Clone)]
pub struct ServeConfig {
    pub model: ModelConfig,
    /// The checkpoint's name on `paddock/models/<name>`.
    pub name: String,
    pub endpoints: Endpoints,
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
    pub shard_samples: u64,
    /// Exit once no sample arrived for this long (after the first) and no
    /// step is owed.
    pub idle_exit: Option<Duration>,
    pub progress: bool,
}

impl ServeConfig {
    pub fn new(model: ModelConfig, out: PathBuf) -> Self {
        Self {
            name: model.kind.name().into(),
            model,
            endpoints: Endpoints::default(),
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
            shard_samples: 200_000,
            idle_exit: None,
            progress: false,
        }
    }
}

/// Counters the ingest callback keeps besides the dataset's own.
#[derive(Default)]
struct IngestState {
    batches: u64,
    undecodable: u64,
    rejected: u64,
    other_preprocess: u64,
    write_errors: u64,
    last_error: Option<String>,
    last_sample: Option<Instant>,
}

#[derive(Debug, Clone, Default, serde::Serialize)]
struct TrainStatus {
    enabled: bool,
    steps: u64,
    owed: u64,
    replay_rows: usize,
    purged: u64,
    /// Means over the last 50 steps' training batches.
    loss: f64,
    mae: f64,
    nll: f64,
    steps_per_second: f64,
    checkpoint_step: u64,
    /// Steps skipped because the loss was not finite.
    failed_steps: u64,
    /// Received rows with a non-finite value, kept out of the replay buffer.
    nonfinite_rows: u64,
    /// The last failed step's error.
    error: Option<String>,
    done: bool,
}

struct Shared {
    dataset: Mutex<Dataset>,
    ingest: Mutex<IngestState>,
    train: Mutex<TrainStatus>,
    latest: Mutex<Option<(Vec<u8>, CheckpointInfo)>>,
    new_samples: AtomicU64,
}

fn checkpoint_paths(out: &Path) -> (PathBuf, PathBuf) {
    let d = out.join("checkpoints");
    (d.join("latest.safetensors"), d.join("latest.json"))
}

/// Writes a file whole or not at all (a reader never sees half of it).
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("{}: cannot write", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("{}: cannot write", path.display()))?;
    Ok(())
}

/// Runs the trainer until `stop` is set (or `idle_exit`); returns the final status.
pub fn run(cfg: &ServeConfig, stop: Arc<AtomicBool>) -> Result<serde_json::Value> {
    anyhow::ensure!(
        keys::valid_name(&cfg.name),
        "--name {:?}: use [A-Za-z0-9_.-]",
        cfg.name
    );
    anyhow::ensure!(
        cfg.every > 0 && cfg.batch > 0 && cfg.replay > cfg.purge && cfg.purge > 0,
        "need every, batch, purge > 0 and replay > purge"
    );
    std::fs::create_dir_all(cfg.out.join("checkpoints"))
        .with_context(|| format!("{}: cannot create", cfg.out.display()))?;
    let (mut dataset, old) = Dataset::open(&cfg.out.join("data"))?;
    dataset.max_shard_samples = cfg.shard_samples.max(1);
    let resumed_samples = dataset.samples;

    // The model: the last checkpoint of this DIR, else a fresh one.
    let (ckpt, ckpt_info) = checkpoint_paths(&cfg.out);
    let (model, info) = if ckpt.exists() {
        let m = Model::load(&ckpt, Some(cfg.model.kind))
            .with_context(|| format!("resuming from {}", ckpt.display()))?;
        let info: CheckpointInfo = std::fs::read(&ckpt_info)
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok())
            .unwrap_or_default();
        anyhow::ensure!(
            m.config.preprocess == cfg.model.preprocess && m.config.control_prior == cfg.model.control_prior,
            "{}: the checkpoint's preprocessing or control prior differs from the flags; use another --out",
            ckpt.display()
        );
        (m, info)
    } else {
        (
            Model::new_seeded(cfg.model, cfg.seed)?,
            CheckpointInfo::default(),
        )
    };
    let start_step = info.step;
    let shared = Arc::new(Shared {
        dataset: Mutex::new(dataset),
        ingest: Mutex::new(IngestState::default()),
        train: Mutex::new(TrainStatus {
            enabled: cfg.train,
            steps: start_step,
            checkpoint_step: start_step,
            ..Default::default()
        }),
        latest: Mutex::new(None),
        new_samples: AtomicU64::new(0),
    });
    if ckpt.exists() {
        let bytes = std::fs::read(&ckpt)?;
        *shared.latest.lock().unwrap() = Some((
            bytes,
            CheckpointInfo {
                name: cfg.name.clone(),
                ..info
            },
        ));
    }

    let session = agents::session::open(&cfg.endpoints)?;
    let (tx, rx) = mpsc::channel::<SampleBatch>();
    let want_pre = preprocess_name(&cfg.model.preprocess).to_string();
    let want_bins = cfg.model.preprocess.bins as u32;
    for b in old {
        if b.preprocess == want_pre && b.bins == want_bins {
            let _ = tx.send(b);
        }
    }

    let sh = shared.clone();
    let txc = tx.clone();
    let _samples = session
        .declare_subscriber(keys::SAMPLES_ALL)
        .callback(move |sample| {
            let key_stream = keys::stream_of_samples(sample.key_expr().as_str()).unwrap_or("");
            let mut ing = sh.ingest.lock().unwrap_or_else(|e| e.into_inner());
            ing.batches += 1;
            let bytes = sample.payload().to_bytes();
            let b = match SampleBatch::decode(&bytes) {
                Ok(b) => b,
                Err(e) => {
                    ing.undecodable += 1;
                    ing.last_error = Some(format!("{}: {e}", sample.key_expr()));
                    return;
                }
            };
            if b.stream != key_stream {
                ing.rejected += 1;
                ing.last_error = Some(format!(
                    "{}: the batch names stream {:?}",
                    sample.key_expr(),
                    b.stream
                ));
                return;
            }
            ing.last_sample = Some(Instant::now());
            drop(ing);
            let r = sh.dataset.lock().unwrap_or_else(|e| e.into_inner()).ingest(b, Some(&bytes));
            match r {
                Ok(done) => {
                    for piece in done.new {
                        if piece.preprocess == want_pre && piece.bins == want_bins {
                            sh.new_samples.fetch_add(piece.len() as u64, Ordering::Relaxed);
                            let _ = txc.send(piece);
                        } else {
                            let mut ing = sh.ingest.lock().unwrap_or_else(|e| e.into_inner());
                            ing.other_preprocess += piece.len() as u64;
                            ing.last_error = Some(format!(
                                "{}: {} bins of {:?} preprocessing, the model reads {want_bins} of {want_pre:?} (kept in the dataset, not trained on)",
                                piece.stream, piece.bins, piece.preprocess
                            ));
                        }
                    }
                }
                Err(e) => {
                    let mut ing = sh.ingest.lock().unwrap_or_else(|e| e.into_inner());
                    ing.write_errors += 1;
                    ing.last_error = Some(format!("writing the dataset: {e:#}"));
                }
            }
        })
        .wait()
        .map_err(zerr)?;
    drop(tx);

    let sh = shared.clone();
    let _acks = session
        .declare_queryable(keys::ACKS_ALL)
        .callback(move |q| {
            let stream = q
                .key_expr()
                .as_str()
                .strip_prefix("paddock/trainer/acks/")
                .unwrap_or("")
                .to_string();
            let ranges = sh
                .dataset
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .acks(&stream);
            let body = serde_json::to_vec(&Acks { stream, ranges }).unwrap_or_default();
            let key = q.key_expr().clone();
            let _ = q
                .reply(key, body)
                .encoding(Encoding::APPLICATION_JSON)
                .wait();
        })
        .wait()
        .map_err(zerr)?;

    let sh = shared.clone();
    let _models = session
        .declare_queryable(keys::model(&cfg.name))
        .callback(move |q| {
            let latest = sh.latest.lock().unwrap_or_else(|e| e.into_inner()).clone();
            if let Some((bytes, info)) = latest {
                let att = serde_json::to_vec(&info).unwrap_or_default();
                let key = q.key_expr().clone();
                let _ = q
                    .reply(key, bytes)
                    .encoding(Encoding::APPLICATION_OCTET_STREAM.with_schema("safetensors"))
                    .attachment(att)
                    .wait();
            }
        })
        .wait()
        .map_err(zerr)?;

    // Training thread.
    let train_stop = Arc::new(AtomicBool::new(false));
    let trainer_thread = {
        let (sh, cfg, session, ts) = (
            shared.clone(),
            cfg.clone(),
            session.clone(),
            train_stop.clone(),
        );
        std::thread::Builder::new()
            .name("train".into())
            .spawn(move || {
                crate::flush_denormals();
                if let Err(e) = train_loop(&cfg, model, start_step, &sh, &session, rx, &ts) {
                    sh.train.lock().unwrap_or_else(|e| e.into_inner()).error =
                        Some(format!("{e:#}"));
                }
            })?
    };

    let status_pub = session
        .declare_publisher(keys::TRAINER_STATUS)
        .encoding(Encoding::APPLICATION_JSON)
        .wait()
        .map_err(zerr)?;
    let bar = if cfg.progress {
        let b = indicatif::ProgressBar::new_spinner();
        b.enable_steady_tick(Duration::from_millis(200));
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let started = Instant::now();
    let mut last_status = Instant::now() - Duration::from_secs(2);
    let status = |sh: &Shared| -> serde_json::Value {
        let ds = sh.dataset.lock().unwrap_or_else(|e| e.into_inner());
        let streams = ds.stream_stats();
        let (samples, shards, dir) = (ds.samples, ds.shards_written, ds.dir().to_path_buf());
        drop(ds);
        let ing = sh.ingest.lock().unwrap_or_else(|e| e.into_inner());
        let tr = sh.train.lock().unwrap_or_else(|e| e.into_inner()).clone();
        serde_json::json!({
            "name": cfg.name,
            "model": cfg.model.kind.name(),
            "uptime_s": started.elapsed().as_secs_f64(),
            "samples": samples,
            "resumed_samples": resumed_samples,
            "gaps": streams.values().map(|s| s.gaps).sum::<u64>(),
            "duplicates": streams.values().map(|s| s.duplicates).sum::<u64>(),
            "streams": streams,
            "batches": ing.batches,
            "undecodable": ing.undecodable,
            "rejected": ing.rejected,
            "other_preprocess": ing.other_preprocess,
            "write_errors": ing.write_errors,
            "last_error": ing.last_error,
            "training": tr,
            "dataset": dir,
            "shards": shards,
        })
    };
    loop {
        std::thread::sleep(Duration::from_millis(50));
        if let Err(e) = shared
            .dataset
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .tick()
        {
            let mut ing = shared.ingest.lock().unwrap_or_else(|e| e.into_inner());
            ing.write_errors += 1;
            ing.last_error = Some(format!("flushing the dataset: {e:#}"));
        }
        let stopping = stop.load(Ordering::Relaxed) || idle(cfg, &shared);
        if last_status.elapsed() >= Duration::from_secs(1) || stopping {
            last_status = Instant::now();
            let st = status(&shared);
            bar.set_message(format!(
                "{} samples from {} streams · gaps {} · dup {} · step {} · MAE {:.4} · NLL {:.3}",
                st["samples"],
                st["streams"].as_object().map_or(0, |o| o.len()),
                st["gaps"],
                st["duplicates"],
                st["training"]["steps"],
                st["training"]["mae"].as_f64().unwrap_or(f64::NAN),
                st["training"]["nll"].as_f64().unwrap_or(f64::NAN),
            ));
            let text = serde_json::to_vec_pretty(&st)?;
            let _ = status_pub.put(text.clone()).wait();
            let _ = write_atomic(&cfg.out.join("status.json"), &text);
        }
        if stopping {
            break;
        }
    }
    drop(_samples);
    train_stop.store(true, Ordering::Relaxed);
    let _ = trainer_thread.join();
    shared
        .dataset
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .close()?;
    bar.finish_and_clear();
    let st = status(&shared);
    write_atomic(
        &cfg.out.join("status.json"),
        &serde_json::to_vec_pretty(&st)?,
    )?;
    let _ = status_pub.put(serde_json::to_vec(&st)?).wait();
    Ok(st)
}

/// No sample for `idle_exit` (after at least one) and training caught up.
fn idle(cfg: &ServeConfig, sh: &Shared) -> bool {
    let Some(limit) = cfg.idle_exit else {
        return false;
    };
    let last = sh
        .ingest
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .last_sample;
    let tr = sh.train.lock().unwrap_or_else(|e| e.into_inner());
    last.is_some_and(|t| t.elapsed() >= limit) && (!cfg.train || tr.owed == 0 || tr.done)
}

/// The replay buffer: rows in arrival order; a batch continues its stream's
/// previous batch when nothing else came between.
struct Replay {
    data: Samples,
    last: HashMap<String, (u64, usize)>,
    candidates: Vec<usize>,
    np: bool,
    purged: u64,
    nonfinite: u64,
}

impl Replay {
    fn push(&mut self, b: &SampleBatch) {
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

    fn purge(&mut self, max: usize, purge: usize) {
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

fn train_loop(
    cfg: &ServeConfig,
    model: Model,
    start_step: u64,
    sh: &Shared,
    session: &zenoh::Session,
    rx: mpsc::Receiver<SampleBatch>,
    stop: &AtomicBool,
) -> Result<()> {
    let mut replay = Replay {
        data: Samples::new(cfg.model.preprocess.bins + 2),
        last: HashMap::new(),
        candidates: Vec::new(),
        np: cfg.model.kind.is_np(),
        purged: 0,
        nonfinite: 0,
    };
    let mut t = Trainer::new(model, None, cfg.lr, cfg.seed)?;
    t.steps = start_step;
    let mut recent: std::collections::VecDeque<Metrics> = Default::default();
    let mut done_here: u64 = 0;
    let mut last_ckpt = start_step;
    let mut train_secs = 0.0;
    let mut failed = 0u64;
    // Every step's training-batch metrics, as `paddock train` writes them.
    let csv_path = cfg.out.join("metrics.csv");
    let fresh = !csv_path.exists();
    let mut csv = std::io::BufWriter::new(
        std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&csv_path)
            .with_context(|| format!("{}: cannot open", csv_path.display()))?,
    );
    if fresh {
        use std::io::Write;
        writeln!(csv, "step,split,loss,mae,nll,replay_rows,new_samples")?;
    }
    let max = cfg.max_steps.unwrap_or(u64::MAX);
    loop {
        // Take in what arrived (never waits while steps are owed).
        let mut got_any = false;
        loop {
            match rx.try_recv() {
                Ok(b) => {
                    replay.push(&b);
                    got_any = true;
                }
                Err(mpsc::TryRecvError::Empty) => break,
                Err(mpsc::TryRecvError::Disconnected) => break,
            }
        }
        if got_any {
            replay.purge(cfg.replay, cfg.purge);
        }
        let new = sh.new_samples.load(Ordering::Relaxed);
        let earned = (new / cfg.every as u64) * cfg.steps as u64;
        // Steps earned by the samples so far and not yet taken.
        let owed = |done_here: u64, steps: u64| {
            if cfg.train && steps < max {
                earned.saturating_sub(done_here).min(max - steps)
            } else {
                0
            }
        };
        let stopping = stop.load(Ordering::Relaxed);
        if owed(done_here, t.steps) > 0 && !stopping && replay.candidates.len() >= cfg.batch.min(2)
        {
            let s0 = Instant::now();
            // A failed step (a non-finite loss) is counted and skipped: the
            // weights are left as they were.
            match t.step(&replay.data, &replay.candidates, cfg.batch) {
                Ok(m) => {
                    use std::io::Write;
                    writeln!(
                        csv,
                        "{},train,{},{},{},{},{}",
                        t.steps,
                        m.loss,
                        m.mae,
                        m.nll,
                        replay.data.len(),
                        new
                    )?;
                    recent.push_back(m);
                    if recent.len() > 50 {
                        recent.pop_front();
                    }
                }
                Err(e) => {
                    failed += 1;
                    let mut st = sh.train.lock().unwrap_or_else(|e| e.into_inner());
                    st.failed_steps = failed;
                    st.error = Some(format!("{e:#}"));
                }
            }
            train_secs += s0.elapsed().as_secs_f64();
            done_here += 1;
        } else if !stopping {
            std::thread::sleep(Duration::from_millis(5));
        }
        let mean = |f: fn(&Metrics) -> f64| {
            let v: Vec<f64> = recent.iter().map(f).filter(|x| x.is_finite()).collect();
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        let due = t.steps >= last_ckpt + cfg.checkpoint_every
            || (stopping && t.steps > last_ckpt)
            || (t.steps == max && t.steps > last_ckpt);
        if due {
            let metrics = serde_json::json!({
                "loss": mean(|m| m.loss), "mae": mean(|m| m.mae), "nll": mean(|m| m.nll),
                "replay_rows": replay.data.len(),
            });
            let samples = sh.dataset.lock().unwrap_or_else(|e| e.into_inner()).samples;
            let info = CheckpointInfo {
                name: cfg.name.clone(),
                step: t.steps,
                samples,
                metrics,
            };
            {
                use std::io::Write;
                csv.flush()?;
            }
            let bytes = t.model.to_bytes()?;
            let (p, pj) = checkpoint_paths(&cfg.out);
            write_atomic(&p, &bytes)?;
            write_atomic(&pj, &serde_json::to_vec_pretty(&info)?)?;
            let note = serde_json::to_vec(&info)?;
            *sh.latest.lock().unwrap_or_else(|e| e.into_inner()) = Some((bytes, info));
            let _ = session.put(keys::model_updated(&cfg.name), note).wait();
            last_ckpt = t.steps;
        }
        {
            let mut st = sh.train.lock().unwrap_or_else(|e| e.into_inner());
            st.steps = t.steps;
            st.owed = owed(done_here, t.steps);
            st.replay_rows = replay.data.len();
            st.purged = replay.purged;
            st.nonfinite_rows = replay.nonfinite;
            st.loss = mean(|m| m.loss);
            st.mae = mean(|m| m.mae);
            st.nll = mean(|m| m.nll);
            st.steps_per_second = if train_secs > 0.0 {
                done_here as f64 / train_secs
            } else {
                0.0
            };
            st.checkpoint_step = last_ckpt;
            st.done = t.steps >= max;
        }
        if stopping {
            break;
        }
    }
    Ok(())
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
        let mut r = Replay {
            data: Samples::new(5),
            last: HashMap::new(),
            candidates: Vec::new(),
            np: true,
            purged: 0,
            nonfinite: 0,
        };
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
