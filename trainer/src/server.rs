//! `paddock trainer`: one process that many hosts' recording agents stream to.
//!
//! - subscribes `paddock/samples/**`, writes each sample once to the dataset
//!   ([`crate::ingest`]) and answers `paddock/trainer/acks/<stream>` with the
//!   sequence ranges it has flushed;
//! - trains online as the paper's node did ([`crate::online`]) on a thread
//!   of its own, so that ingest never waits for a step;
//! - saves a checkpoint every `checkpoint_every` steps to
//!   `DIR/checkpoints/latest.safetensors` (+ `latest.json`), serves it on the
//!   queryable `paddock/models/<name>` (payload: safetensors; attachment:
//!   JSON [`CheckpointInfo`]) and announces it with a put on
//!   `paddock/models/<name>/updated`;
//! - publishes its [`TrainerStatus`] on `paddock/trainer/status` once a
//!   second and writes it to `DIR/status.json`.
//!
//! Restarting on the same DIR resumes: the dataset's samples refill the
//! replay buffer, the stream bookkeeping is rebuilt (so resent samples are
//! still recognised as duplicates), and training continues from the last
//! checkpoint (Adam's moments start afresh).

use crate::ingest::Dataset;
use crate::online::{checkpoint_paths, write_atomic, OnlineConfig, TrainState};
use agents::models::{Model, ModelConfig};
use anyhow::{Context, Result};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use wire::json::{Acks, CheckpointInfo, TrainStatus, TrainerStatus};
use wire::session::{zerr, Endpoints};
use wire::{keys, SampleBatch};
use zenoh::bytes::Encoding;
use zenoh::Wait;

/// The trainer process: online training ([`OnlineConfig`]) plus where it
/// listens, how its dataset is cut, and when it stops.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    pub online: OnlineConfig,
    pub endpoints: Endpoints,
    pub shard_samples: u64,
    /// Exit once no sample arrived for this long (after the first) and no
    /// step is owed.
    pub idle_exit: Option<Duration>,
    pub progress: bool,
}

impl ServeConfig {
    /// [`OnlineConfig::validate`], shard_samples [1, 1e9], idle_exit [0, 1e6] s.
    pub fn validate(&self) -> Result<(), bounds::Invalid> {
        self.online.validate()?;
        let f = bounds::Fields::new("");
        f.int("shard_samples", self.shard_samples, 1, 1_000_000_000)?;
        if let Some(d) = self.idle_exit {
            f.float("idle_exit", d.as_secs_f64(), 0.0, 1e6)?;
        }
        Ok(())
    }

    pub fn new(model: ModelConfig, out: PathBuf) -> Self {
        Self {
            online: OnlineConfig::new(model, out),
            endpoints: Endpoints::default(),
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

/// What the ingest callback, the queryables, the training thread and the
/// status loop share.
struct Shared {
    dataset: Mutex<Dataset>,
    ingest: Mutex<IngestState>,
    train: Arc<TrainState>,
}

impl Shared {
    fn dataset(&self) -> MutexGuard<'_, Dataset> {
        self.dataset.lock().unwrap_or_else(|e| e.into_inner())
    }
    fn ingest(&self) -> MutexGuard<'_, IngestState> {
        self.ingest.lock().unwrap_or_else(|e| e.into_inner())
    }
    fn error(&self, why: String) {
        let mut ing = self.ingest();
        ing.write_errors += 1;
        ing.last_error = Some(why);
    }
}

/// The model to train: this DIR's last checkpoint, else a fresh one.
fn resume_model(cfg: &OnlineConfig) -> Result<(Model, CheckpointInfo, Option<Vec<u8>>)> {
    let (ckpt, ckpt_info) = checkpoint_paths(&cfg.out);
    if !ckpt.exists() {
        let m = Model::new_seeded(cfg.model, cfg.seed)?;
        return Ok((m, CheckpointInfo::default(), None));
    }
    let m = Model::load(&ckpt, Some(cfg.model.kind))
        .with_context(|| format!("resuming from {}", ckpt.display()))?;
    let info: CheckpointInfo = wire::json::read_file(&ckpt_info).unwrap_or_default();
    anyhow::ensure!(
        m.config.preprocess == cfg.model.preprocess && m.config.control_prior == cfg.model.control_prior,
        "{}: the checkpoint's preprocessing or control prior differs from the flags; use another --out",
        ckpt.display()
    );
    let bytes = std::fs::read(&ckpt)?;
    Ok((m, info, Some(bytes)))
}

/// Whether a batch's rows are what the model reads.
fn trainable(cfg: &OnlineConfig, b: &SampleBatch) -> bool {
    b.preprocess == cfg.model.preprocess.kind.name() && b.bins == cfg.model.preprocess.bins as u32
}

/// One received sample on `paddock/samples/<stream>`: decoded, checked
/// against its key, written once; the new rows go to training.
fn on_batch(
    cfg: &OnlineConfig,
    sh: &Shared,
    tx: &mpsc::Sender<SampleBatch>,
    sample: &zenoh::sample::Sample,
) {
    let key_stream = keys::stream_of_samples(sample.key_expr().as_str()).unwrap_or("");
    let bytes = sample.payload().to_bytes();
    {
        let mut ing = sh.ingest();
        ing.batches += 1;
    }
    let b = match SampleBatch::decode(&bytes) {
        Ok(b) => b,
        Err(e) => {
            let mut ing = sh.ingest();
            ing.undecodable += 1;
            ing.last_error = Some(format!("{}: {e}", sample.key_expr()));
            return;
        }
    };
    if b.stream != key_stream {
        let mut ing = sh.ingest();
        ing.rejected += 1;
        ing.last_error = Some(format!(
            "{}: the batch names stream {:?}",
            sample.key_expr(),
            b.stream
        ));
        return;
    }
    sh.ingest().last_sample = Some(Instant::now());
    let done = {
        let mut ds = sh.dataset();
        let done = ds.ingest(b, Some(&bytes));
        sh.train.held.store(ds.samples, Ordering::Relaxed);
        match done {
            Ok(done) => done,
            Err(e) => return sh.error(format!("writing the dataset: {e:#}")),
        }
    };
    for piece in done.new {
        if trainable(cfg, &piece) {
            sh.train
                .new_samples
                .fetch_add(piece.len() as u64, Ordering::Relaxed);
            let _ = tx.send(piece);
        } else {
            let mut ing = sh.ingest();
            ing.other_preprocess += piece.len() as u64;
            ing.last_error = Some(format!(
                "{}: {} bins of {:?} preprocessing, the model reads {} of {:?} (kept in the dataset, not trained on)",
                piece.stream, piece.bins, piece.preprocess, cfg.model.preprocess.bins, cfg.model.preprocess.kind.name()
            ));
        }
    }
}

/// The acks and weights queryables.
fn declare_queryables(
    session: &zenoh::Session,
    cfg: &OnlineConfig,
    shared: &Arc<Shared>,
) -> Result<(zenoh::query::Queryable<()>, zenoh::query::Queryable<()>)> {
    let sh = shared.clone();
    let acks = session
        .declare_queryable(keys::ACKS_ALL)
        .callback(move |q| {
            let stream = q
                .key_expr()
                .as_str()
                .strip_prefix("paddock/trainer/acks/")
                .unwrap_or("")
                .to_string();
            let ranges = sh.dataset().acks(&stream);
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
    let models = session
        .declare_queryable(keys::model(&cfg.name))
        .callback(move |q| {
            let latest = sh
                .train
                .latest
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .clone();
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
    Ok((acks, models))
}

/// The status, from the shared state.
fn status(cfg: &OnlineConfig, sh: &Shared, started: Instant, resumed: u64) -> TrainerStatus {
    let ds = sh.dataset();
    let streams = ds.stream_stats();
    let (samples, shards, dir) = (ds.samples, ds.shards_written, ds.dir().to_path_buf());
    let damaged = ds.damaged.clone();
    drop(ds);
    let ing = sh.ingest();
    TrainerStatus {
        name: cfg.name.clone(),
        model: cfg.model.kind.name().into(),
        uptime_s: started.elapsed().as_secs_f64(),
        samples,
        resumed_samples: resumed,
        gaps: streams.values().map(|s| s.gaps).sum(),
        duplicates: streams.values().map(|s| s.duplicates).sum(),
        streams,
        batches: ing.batches,
        undecodable: ing.undecodable,
        rejected: ing.rejected,
        other_preprocess: ing.other_preprocess,
        write_errors: ing.write_errors,
        last_error: ing.last_error.clone(),
        training: sh.train.status().clone(),
        dataset: dir,
        shards,
        damaged_shards: damaged,
    }
}

fn progress_line(st: &TrainerStatus) -> String {
    format!(
        "{} samples from {} streams · gaps {} · dup {} · step {} · MAE {:.4} · NLL {:.3}",
        st.samples,
        st.streams.len(),
        st.gaps,
        st.duplicates,
        st.training.steps,
        st.training.mae,
        st.training.nll,
    )
}

/// The training thread on the samples `rx` brings.
fn spawn_training(
    cfg: &OnlineConfig,
    model: Model,
    start_step: u64,
    train: &Arc<TrainState>,
    session: &zenoh::Session,
    rx: mpsc::Receiver<SampleBatch>,
    stop: &Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<()>> {
    let (cfg, train, session, stop) = (cfg.clone(), train.clone(), session.clone(), stop.clone());
    Ok(std::thread::Builder::new()
        .name("train".into())
        .spawn(move || {
            crate::flush_denormals();
            let r = crate::online::train_loop(&cfg, model, start_step, &train, &session, rx, &stop);
            if let Err(e) = r {
                train.status().error = Some(format!("{e:#}"));
            }
        })?)
}

/// Runs the trainer until `stop` is set (or `idle_exit`); returns the final status.
pub fn run(sc: &ServeConfig, stop: Arc<AtomicBool>) -> Result<TrainerStatus> {
    let cfg = &sc.online;
    sc.validate()?;
    std::fs::create_dir_all(cfg.out.join("checkpoints"))
        .with_context(|| format!("{}: cannot create", cfg.out.display()))?;
    let (mut dataset, old) = Dataset::open(&cfg.out.join("data"))?;
    dataset.max_shard_samples = sc.shard_samples.max(1);
    let resumed = dataset.samples;
    let (model, info, ckpt_bytes) = resume_model(cfg)?;
    let start_step = info.step;
    let train = Arc::new(TrainState::default());
    *train.status() = TrainStatus {
        enabled: cfg.train,
        steps: start_step,
        checkpoint_step: start_step,
        ..Default::default()
    };
    let latest = CheckpointInfo {
        name: cfg.name.clone(),
        ..info
    };
    *train.latest.lock().unwrap_or_else(|e| e.into_inner()) = ckpt_bytes.map(|b| (b, latest));
    train.held.store(resumed, Ordering::Relaxed);
    let shared = Arc::new(Shared {
        dataset: Mutex::new(dataset),
        ingest: Mutex::new(IngestState::default()),
        train: train.clone(),
    });
    let session = wire::session::open(&sc.endpoints)?;
    let (tx, rx) = mpsc::channel::<SampleBatch>();
    for b in old.into_iter().filter(|b| trainable(cfg, b)) {
        let _ = tx.send(b);
    }
    let (sh, c) = (shared.clone(), cfg.clone());
    let samples = session
        .declare_subscriber(keys::SAMPLES_ALL)
        .callback(move |sample| on_batch(&c, &sh, &tx, &sample))
        .wait()
        .map_err(zerr)?;
    let _queryables = declare_queryables(&session, cfg, &shared)?;
    let train_stop = Arc::new(AtomicBool::new(false));
    let trainer_thread = spawn_training(cfg, model, start_step, &train, &session, rx, &train_stop)?;
    let status_pub = session
        .declare_publisher(keys::TRAINER_STATUS)
        .encoding(Encoding::APPLICATION_JSON)
        .wait()
        .map_err(zerr)?;
    let bar = if sc.progress {
        let b = indicatif::ProgressBar::new_spinner();
        b.enable_steady_tick(Duration::from_millis(200));
        b
    } else {
        indicatif::ProgressBar::hidden()
    };
    let started = Instant::now();
    let mut last_status = Instant::now() - Duration::from_secs(2);
    loop {
        std::thread::sleep(Duration::from_millis(50));
        if let Err(e) = shared.dataset().tick() {
            shared.error(format!("flushing the dataset: {e:#}"));
        }
        let stopping = stop.load(Ordering::Relaxed) || idle(sc, &shared);
        if last_status.elapsed() >= Duration::from_secs(1) || stopping {
            last_status = Instant::now();
            let st = status(cfg, &shared, started, resumed);
            bar.set_message(progress_line(&st));
            let text = serde_json::to_vec_pretty(&st)?;
            let _ = status_pub.put(text.clone()).wait();
            let _ = write_atomic(&cfg.out.join("status.json"), &text);
        }
        if stopping {
            break;
        }
    }
    drop(samples);
    train_stop.store(true, Ordering::Relaxed);
    let _ = trainer_thread.join();
    shared.dataset().close()?;
    bar.finish_and_clear();
    let st = status(cfg, &shared, started, resumed);
    write_atomic(
        &cfg.out.join("status.json"),
        &serde_json::to_vec_pretty(&st)?,
    )?;
    let _ = status_pub.put(serde_json::to_vec(&st)?).wait();
    Ok(st)
}

/// No sample for `idle_exit` (after at least one) and training caught up.
fn idle(sc: &ServeConfig, sh: &Shared) -> bool {
    let Some(limit) = sc.idle_exit else {
        return false;
    };
    let last = sh.ingest().last_sample;
    let tr = sh.train.status();
    last.is_some_and(|t| t.elapsed() >= limit) && (!sc.online.train || tr.owed == 0 || tr.done)
}
