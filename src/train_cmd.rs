//! `paddock train`: imitation training on MCAP driving data.

use agents::models::{ControlPrior, Model, ModelConfig, ModelKind};
use agents::preprocess::Preprocess;
use anyhow::{Context, Result};
use clap::Args;
use std::io::Write;
use std::path::PathBuf;
use trainer::dataset::{self, Topics};
use trainer::plot::{curves_svg, Curve};
use trainer::train::{split, Metrics, Trainer};

#[derive(Args, Clone)]
pub struct TrainArgs {
    /// pinp, attnp, resmlp or prior.
    #[arg(long)]
    pub model: ModelKind,
    /// MCAP files or folders of them (race logs, `paddock collect` output, rosbag2 recordings).
    #[arg(long, num_args = 1.., required = true)]
    pub data: Vec<PathBuf>,
    #[arg(long, default_value_t = 2000)]
    pub steps: usize,
    #[arg(long, default_value_t = 100)]
    pub batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Held-out fraction: the last part of each driving stream.
    #[arg(long, default_value_t = 0.1)]
    pub val_split: f64,
    /// Held-out metrics every this many steps.
    #[arg(long, default_value_t = 50)]
    pub eval_every: usize,
    /// reference (the published node's bins) or paper (equal bins, true angles).
    #[arg(long, default_value = "paper")]
    pub preprocess: Preprocess,
    /// The PI-AttNP's control prior: max-gap-angle (the paper), learned (needs
    /// --prior-weights) or ftg (the expert's steering, as the published training code).
    #[arg(long, default_value = "max-gap-angle")]
    pub control_prior: ControlPrior,
    #[arg(long)]
    pub prior_weights: Option<PathBuf>,
    /// Start from these weights instead of a fresh initialisation.
    #[arg(long)]
    pub init: Option<PathBuf>,
    #[arg(long, default_value = "/scan")]
    pub scan_topic: String,
    #[arg(long, default_value = "/ego_racecar/odom")]
    pub odom_topic: String,
    #[arg(long, default_value = "/drive")]
    pub drive_topic: String,
    #[arg(long)]
    pub quiet: bool,
}

/// The paper-style summary of a run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Summary {
    pub model: String,
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub samples: usize,
    pub train_rows: usize,
    pub val_rows: usize,
    pub lowest_train_mae: f64,
    pub final_train_mae: f64,
    pub lowest_train_nll: f64,
    pub final_train_nll: f64,
    pub final_val_mae: f64,
    pub final_val_nll: f64,
    /// Wall time of the whole run (data, training, held-out metrics, files).
    pub seconds: f64,
    /// Wall time of the training steps alone.
    pub train_seconds: f64,
    pub steps_per_second: f64,
    pub weights: PathBuf,
}

pub fn run(a: &TrainArgs) -> Result<Summary> {
    // One compute thread: at batch 100 gemm's thread pool costs more than
    // it gives (measured: 200 steps in 3.2 s on one thread, 4.8 s on two).
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    trainer::flush_denormals();
    anyhow::ensure!(
        a.steps > 0 && a.batch > 0,
        "--steps and --batch must be at least 1"
    );
    anyhow::ensure!(a.lr.is_finite() && a.lr > 0.0, "--lr must be > 0");
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("{}: cannot create", a.out.display()))?;
    let model = match &a.init {
        Some(w) => Model::load(w, Some(a.model))?,
        None => {
            let mut c = ModelConfig::new(a.model);
            c.preprocess.kind = a.preprocess;
            c.control_prior = a.control_prior;
            Model::new_seeded(c, a.seed)?
        }
    };
    let prior = a
        .prior_weights
        .as_ref()
        .map(|p| Model::load(p, Some(ModelKind::Prior)))
        .transpose()?;
    let topics = Topics {
        scan: a.scan_topic.clone(),
        odom: a.odom_topic.clone(),
        drive: a.drive_topic.clone(),
    };
    let (data, reports) = dataset::load(&a.data, &topics, model.config.preprocess)?;
    for r in &reports {
        if let Some(t) = &r.truncated {
            eprintln!(
                "warning: {}: read up to a damaged end ({t}); kept {} samples",
                r.file, r.samples
            );
        }
    }
    let (train_rows, val_rows) = split(&data, a.val_split);
    let mut t = Trainer::new(model, prior.as_ref(), a.lr, a.seed)?;
    let cand = t.candidates(&data, &train_rows);
    let val = t.candidates(&data, &val_rows);
    anyhow::ensure!(!cand.is_empty(), "no training samples after the split");
    let mut csv = std::io::BufWriter::new(std::fs::File::create(a.out.join("metrics.csv"))?);
    writeln!(csv, "step,split,loss,mae,nll")?;
    let bar = crate::progress::bar(a.steps as u64, a.quiet, &format!("train {}", a.model));
    let started = std::time::Instant::now();
    let mut train_curve = Vec::new();
    let mut val_curve = Vec::new();
    let mut last = Metrics::default();
    let mut train_seconds = 0.0;
    let mut last_val = Metrics {
        loss: f64::NAN,
        mae: f64::NAN,
        nll: f64::NAN,
    };
    for step in 1..=a.steps {
        let t0 = std::time::Instant::now();
        last = t.step(&data, &cand, a.batch)?;
        train_seconds += t0.elapsed().as_secs_f64();
        writeln!(csv, "{step},train,{},{},{}", last.loss, last.mae, last.nll)?;
        train_curve.push((step as f64, last));
        if !val.is_empty() && (step % a.eval_every.max(1) == 0 || step == a.steps) {
            last_val = t.evaluate(&data, &val, 500, 1000)?;
            writeln!(
                csv,
                "{step},val,{},{},{}",
                last_val.loss, last_val.mae, last_val.nll
            )?;
            val_curve.push((step as f64, last_val));
        }
        bar.set_position(step as u64);
        if step % 10 == 0 {
            bar.set_message(format!("loss {:.4} mae {:.4}", last.loss, last.mae));
        }
    }
    bar.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    csv.flush()?;
    let weights = a.out.join("weights.safetensors");
    t.model.save(&weights)?;
    let curve = |c: &[(f64, Metrics)], f: fn(&Metrics) -> f64, label: &str| Curve {
        label: label.into(),
        points: c.iter().map(|(s, m)| (*s, f(m))).collect(),
    };
    let svg = curves_svg(
        a.model.label(),
        &[
            curve(&train_curve, |m| m.mae, "train"),
            curve(&val_curve, |m| m.mae, "held out"),
        ],
        &[
            curve(&train_curve, |m| m.nll, "train"),
            curve(&val_curve, |m| m.nll, "held out"),
        ],
    )?;
    std::fs::write(a.out.join("curves.svg"), svg)?;
    let min = |f: fn(&Metrics) -> f64| {
        train_curve
            .iter()
            .map(|(_, m)| f(m))
            .filter(|v| v.is_finite())
            .fold(f64::NAN, f64::min)
    };
    let s = Summary {
        model: a.model.name().into(),
        steps: a.steps,
        batch: a.batch,
        lr: a.lr,
        samples: data.len(),
        train_rows: cand.len(),
        val_rows: val.len(),
        lowest_train_mae: min(|m| m.mae),
        final_train_mae: last.mae,
        lowest_train_nll: min(|m| m.nll),
        final_train_nll: last.nll,
        final_val_mae: last_val.mae,
        final_val_nll: last_val.nll,
        seconds,
        train_seconds,
        steps_per_second: a.steps as f64 / train_seconds,
        weights,
    };
    std::fs::write(
        a.out.join("summary.json"),
        serde_json::to_string_pretty(&s)?,
    )?;
    Ok(s)
}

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
