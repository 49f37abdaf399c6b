//! Offline imitation training (`paddock train`): a model trained on MCAP
//! driving data, with the held-out split evaluated as it goes; writes
//! `weights.safetensors`, `metrics.csv` ([`crate::metrics`]), `curves.svg`
//! and `summary.json` ([`Summary`]).

use crate::dataset::{self, Topics};
use crate::metrics::{Layout, Metrics, MetricsRow, MetricsWriter, Split};
use crate::plot::{curves_svg, Curve};
use crate::train::{split, Trainer};
use agents::models::{ControlPrior, Model, ModelConfig, ModelKind};
use agents::preprocess::Preprocess;
use anyhow::{Context, Result};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// What `paddock train` is asked to do.
#[derive(Debug, Clone)]
pub struct TrainConfig {
    pub model: ModelKind,
    /// MCAP files or folders of them (race logs, `paddock collect` output,
    /// rosbag2 recordings, a trainer's `data/` shards).
    pub data: Vec<PathBuf>,
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub out: PathBuf,
    pub seed: u64,
    /// Held-out fraction: the last part of each driving stream.
    pub val_split: f64,
    /// Held-out metrics every this many steps.
    pub eval_every: usize,
    pub preprocess: Preprocess,
    pub control_prior: ControlPrior,
    pub prior_weights: Option<PathBuf>,
    /// Start from these weights instead of a fresh initialisation.
    pub init: Option<PathBuf>,
    pub topics: Topics,
    /// Train through candle's autograd instead of the step written out by
    /// hand (the reference; slower; what a changed architecture needs until
    /// its hand-written step follows, see trainer/src/np_gradient.rs).
    pub autograd: bool,
}

impl TrainConfig {
    /// steps [1, 1e7], batch [1, 100000], lr (0, 1], val_split [0, 0.9],
    /// eval_every [1, 1e7].
    pub fn validate(&self) -> Result<(), bounds::Invalid> {
        let f = bounds::Fields::new("");
        f.int("steps", self.steps, 1, 10_000_000)?;
        f.int("batch", self.batch, 1, 100_000)?;
        f.positive("lr", self.lr, 1.0)?;
        f.float("val_split", self.val_split, 0.0, 0.9)?;
        f.int("eval_every", self.eval_every, 1, 10_000_000)
    }

    /// The paper's settings: 2000 steps, batch 100, Adam 1e-3.
    pub fn new(model: ModelKind, data: Vec<PathBuf>, out: PathBuf) -> Self {
        Self {
            model,
            data,
            steps: 2000,
            batch: 100,
            lr: 1e-3,
            out,
            seed: 0,
            val_split: 0.1,
            eval_every: 50,
            preprocess: Preprocess::Paper,
            control_prior: ControlPrior::Ftg,
            prior_weights: None,
            init: None,
            topics: Topics::default(),
            autograd: false,
        }
    }
}

/// The paper-style summary of a run (`summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub model: String,
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub samples: usize,
    pub train_rows: usize,
    pub val_rows: usize,
    #[serde(with = "wire::json::nan_as_null")]
    pub lowest_train_mae: f64,
    #[serde(with = "wire::json::nan_as_null")]
    pub final_train_mae: f64,
    #[serde(with = "wire::json::nan_as_null")]
    pub lowest_train_nll: f64,
    #[serde(with = "wire::json::nan_as_null")]
    pub final_train_nll: f64,
    /// The untrained model's held-out MAE (step 0; NaN without held-out rows).
    #[serde(default = "nan", with = "wire::json::nan_as_null")]
    pub initial_val_mae: f64,
    #[serde(with = "wire::json::nan_as_null")]
    pub final_val_mae: f64,
    #[serde(with = "wire::json::nan_as_null")]
    pub final_val_nll: f64,
    /// Wall time of the whole run (data, training, held-out metrics, files).
    pub seconds: f64,
    /// Wall time of the training steps alone.
    pub train_seconds: f64,
    pub steps_per_second: f64,
    pub weights: PathBuf,
}

fn nan() -> f64 {
    f64::NAN
}

/// The model to train: `init`'s weights, or a seeded fresh one.
fn initial_model(c: &TrainConfig) -> Result<Model> {
    match &c.init {
        Some(w) => Model::load(w, Some(c.model)),
        None => {
            let mut mc = ModelConfig::new(c.model);
            mc.preprocess.kind = c.preprocess;
            mc.control_prior = c.control_prior;
            Model::new_seeded(mc, c.seed)
        }
    }
}

/// Each step's metrics, for the curves and the summary.
#[derive(Default)]
struct Curves {
    train: Vec<(f64, Metrics)>,
    val: Vec<(f64, Metrics)>,
    train_seconds: f64,
}

impl Curves {
    fn last_val(&self) -> Metrics {
        self.val.last().map(|v| v.1).unwrap_or(Metrics {
            loss: f64::NAN,
            mae: f64::NAN,
            nll: f64::NAN,
        })
    }

    /// The lowest finite value of a training metric.
    fn lowest(&self, f: fn(&Metrics) -> f64) -> f64 {
        self.train
            .iter()
            .map(|(_, m)| f(m))
            .filter(|v| v.is_finite())
            .fold(f64::NAN, f64::min)
    }

    fn svg(&self, title: &str) -> Result<String> {
        let curve = |c: &[(f64, Metrics)], f: fn(&Metrics) -> f64, label: &str| Curve {
            label: label.into(),
            points: c.iter().map(|(s, m)| (*s, f(m))).collect(),
        };
        curves_svg(
            title,
            &[
                curve(&self.train, |m| m.mae, "train"),
                curve(&self.val, |m| m.mae, "held out"),
            ],
            &[
                curve(&self.train, |m| m.nll, "train"),
                curve(&self.val, |m| m.nll, "held out"),
            ],
        )
    }
}

fn row(step: usize, split: Split, m: &Metrics) -> MetricsRow {
    MetricsRow {
        step: step as u64,
        split,
        loss: m.loss,
        mae: m.mae,
        nll: m.nll,
        replay_rows: None,
        new_samples: None,
    }
}

/// Trains `steps` steps, evaluating the held-out rows every `eval_every`.
fn train_steps(
    c: &TrainConfig,
    t: &mut Trainer,
    data: &crate::dataset::Samples,
    (cand, val): (&[usize], &[usize]),
    bar: &ProgressBar,
) -> Result<Curves> {
    let mut csv = MetricsWriter::open(&c.out.join("metrics.csv"), Layout::Offline, false)?;
    let mut curves = Curves::default();
    bar.set_length(c.steps as u64);
    // The untrained start on the held-out rows: the row every later one is
    // judged against (evaluation draws nothing from the training RNG).
    if !val.is_empty() {
        let v = t.evaluate(data, val, 500, 1000)?;
        csv.write(&row(0, Split::Val, &v))?;
        curves.val.push((0.0, v));
    }
    for step in 1..=c.steps {
        let t0 = std::time::Instant::now();
        let m = t.step(data, cand, c.batch)?;
        curves.train_seconds += t0.elapsed().as_secs_f64();
        csv.write(&row(step, Split::Train, &m))?;
        curves.train.push((step as f64, m));
        if !val.is_empty() && (step % c.eval_every.max(1) == 0 || step == c.steps) {
            let v = t.evaluate(data, val, 500, 1000)?;
            csv.write(&row(step, Split::Val, &v))?;
            curves.val.push((step as f64, v));
        }
        bar.set_position(step as u64);
        if step % 10 == 0 {
            bar.set_message(format!("loss {:.4} mae {:.4}", m.loss, m.mae));
        }
    }
    bar.finish_and_clear();
    csv.flush()?;
    Ok(curves)
}

/// Trains as `c` says and writes the run's files to `c.out`; `bar` shows
/// the steps (pass a hidden one for none).
pub fn run(c: &TrainConfig, bar: &ProgressBar) -> Result<Summary> {
    // One compute thread: at batch 100 gemm's thread pool costs more than
    // it gives (measured: 200 steps in 3.2 s on one thread, 4.8 s on two).
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    crate::flush_denormals();
    c.validate()?;
    std::fs::create_dir_all(&c.out)
        .with_context(|| format!("{}: cannot create", c.out.display()))?;
    let model = initial_model(c)?;
    let prior = c
        .prior_weights
        .as_ref()
        .map(|p| Model::load(p, Some(ModelKind::Prior)))
        .transpose()?;
    let (data, reports) = dataset::load(&c.data, &c.topics, model.config.preprocess)?;
    for r in &reports {
        if let Some(t) = &r.truncated {
            eprintln!(
                "warning: {}: read up to a damaged end ({t}); kept {} samples",
                r.file, r.samples
            );
        }
    }
    let (train_rows, val_rows) = split(&data, c.val_split);
    let mut t = Trainer::new(model, prior.as_ref(), c.lr, c.seed)?;
    if c.autograd {
        t.use_autograd()?;
    }
    let cand = t.candidates(&data, &train_rows);
    let val = t.candidates(&data, &val_rows);
    anyhow::ensure!(!cand.is_empty(), "no training samples after the split");
    let started = std::time::Instant::now();
    let curves = train_steps(c, &mut t, &data, (&cand, &val), bar)?;
    let seconds = started.elapsed().as_secs_f64();
    let weights = c.out.join("weights.safetensors");
    t.model()?.save(&weights)?;
    std::fs::write(c.out.join("curves.svg"), curves.svg(c.model.label())?)?;
    let last = curves.train.last().map(|x| x.1).unwrap_or_default();
    let last_val = curves.last_val();
    let s = Summary {
        model: c.model.name().into(),
        steps: c.steps,
        batch: c.batch,
        lr: c.lr,
        samples: data.len(),
        train_rows: cand.len(),
        val_rows: val.len(),
        lowest_train_mae: curves.lowest(|m| m.mae),
        final_train_mae: last.mae,
        lowest_train_nll: curves.lowest(|m| m.nll),
        final_train_nll: last.nll,
        initial_val_mae: curves.val.first().map_or(f64::NAN, |v| v.1.mae),
        final_val_mae: last_val.mae,
        final_val_nll: last_val.nll,
        seconds,
        train_seconds: curves.train_seconds,
        steps_per_second: c.steps as f64 / curves.train_seconds,
        weights,
    };
    wire::json::write_file(&c.out.join("summary.json"), &s)?;
    Ok(s)
}

impl Summary {
    pub fn load(dir: &Path) -> Result<Self> {
        wire::json::read_file(&dir.join("summary.json"))
    }
}

/// The table `paddock train` and `paddock reproduce` print.
pub fn print_summary(s: &[Summary]) {
    println!(
        "{:<10} {:>6} {:>9} {:>12} {:>12} {:>12} {:>12} {:>10} {:>10} {:>8}",
        "model",
        "steps",
        "samples",
        "lowest MAE",
        "final MAE",
        "lowest NLL",
        "final NLL",
        "val MAE",
        "val NLL",
        "train s"
    );
    for r in s {
        println!(
            "{:<10} {:>6} {:>9} {:>12.5} {:>12.5} {:>12.5} {:>12.5} {:>10.5} {:>10.5} {:>8.1}",
            r.model,
            r.steps,
            r.samples,
            r.lowest_train_mae,
            r.final_train_mae,
            r.lowest_train_nll,
            r.final_train_nll,
            r.final_val_mae,
            r.final_val_nll,
            r.train_seconds
        );
    }
}
