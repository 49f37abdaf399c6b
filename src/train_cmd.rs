//! `paddock collect`, `paddock train`, `paddock trainer`, `paddock model predict`.

use crate::common::{choice, stop_flag, ZenohArgs};
use agents::models::{ControlPrior, Model, ModelConfig, ModelKind};
use agents::preprocess::Preprocess;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use std::time::Duration;
use trainer::dataset::Topics;
use trainer::offline::TrainConfig;
use trainer::online::OnlineConfig;
use trainer::server::ServeConfig;
use wire::session::{Endpoints, Mode as SessionMode, DEFAULT_TRAINER};

#[derive(Args, Clone)]
pub struct CollectArgs {
    /// Comma-separated tracks (built-in names, map yamls, centerline csvs or track folders).
    #[arg(long, value_delimiter = ',', required = true)]
    pub tracks: Vec<String>,
    #[arg(long, default_value_t = 2)]
    pub laps: u32,
    #[arg(long)]
    pub out: PathBuf,
    /// FTG cars per track (they share the grid).
    #[arg(long, default_value_t = 1)]
    pub cars: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Sim seconds after which a run stops even if the laps are not done.
    #[arg(long, default_value_t = 600.0)]
    pub time_limit: f64,
    #[arg(long)]
    pub quiet: bool,
}

pub fn collect(a: CollectArgs) -> Result<()> {
    let c = race::collect::CollectConfig {
        tracks: a.tracks,
        laps: a.laps,
        out: a.out,
        cars: a.cars,
        seed: a.seed,
        time_limit: a.time_limit,
    };
    race::collect::collect(&c, a.quiet)?;
    Ok(())
}

#[derive(Args, Clone)]
pub struct TrainArgs {
    /// pinp, attnp, resmlp or prior.
    #[arg(long, value_parser = choice::<ModelKind>())]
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
    #[arg(long, default_value = "paper", value_parser = choice::<Preprocess>())]
    pub preprocess: Preprocess,
    /// The PI-AttNP's control prior: ftg (the expert's steering: what the
    /// published training code computes, and what the paper's figures need;
    /// docs/learned.md), max-gap-angle (the paper's text: g = phi*) or learned
    /// (needs --prior-weights).
    #[arg(long, default_value = "ftg", value_parser = choice::<ControlPrior>())]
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
    /// Train through candle's autograd instead of the step written out by
    /// hand (the same losses and gradients, about 3x slower; the reference
    /// for a changed architecture).
    #[arg(long)]
    pub autograd: bool,
    #[arg(long)]
    pub quiet: bool,
}

impl From<&TrainArgs> for TrainConfig {
    fn from(a: &TrainArgs) -> Self {
        Self {
            steps: a.steps,
            batch: a.batch,
            lr: a.lr,
            seed: a.seed,
            val_split: a.val_split,
            eval_every: a.eval_every,
            preprocess: a.preprocess,
            control_prior: a.control_prior,
            prior_weights: a.prior_weights.clone(),
            init: a.init.clone(),
            topics: Topics {
                scan: a.scan_topic.clone(),
                odom: a.odom_topic.clone(),
                drive: a.drive_topic.clone(),
            },
            autograd: a.autograd,
            ..TrainConfig::new(a.model, a.data.clone(), a.out.clone())
        }
    }
}

pub fn train(a: TrainArgs) -> Result<()> {
    let bar = race::progress::bar(a.steps as u64, a.quiet, &format!("train {}", a.model));
    let s = trainer::offline::run(&TrainConfig::from(&a), &bar)?;
    trainer::offline::print_summary(&[s]);
    println!("weights: {}", a.out.join("weights.safetensors").display());
    Ok(())
}

#[derive(Args)]
pub struct TrainerArgs {
    /// pinp, attnp or resmlp.
    #[arg(long, value_parser = choice::<ModelKind>())]
    pub model: ModelKind,
    /// With neither --listen nor --connect, it listens on tcp/127.0.0.1:7447.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Zenoh mode of the trainer's session: router (default: the hub the
    /// other hosts connect to), peer or client.
    #[arg(long, default_value = "router", value_parser = choice::<SessionMode>())]
    pub mode: SessionMode,
    /// Output folder: data/ shards, checkpoints/, status.json. A folder of an
    /// earlier run is resumed.
    #[arg(long)]
    pub out: PathBuf,
    /// The weights' name on paddock/models/<name> (default: the model kind).
    #[arg(long)]
    pub name: Option<String>,
    /// Collect only (train offline later with `paddock train --data DIR/data`).
    #[arg(long)]
    pub no_train: bool,
    /// Adam steps per --every new samples.
    #[arg(long, default_value_t = 1)]
    pub steps: usize,
    /// New samples per round of --steps steps (the paper: one step every 50 scans).
    #[arg(long, default_value_t = 50)]
    pub every: usize,
    #[arg(long, default_value_t = 100)]
    pub batch: usize,
    /// Replay buffer size in samples.
    #[arg(long, default_value_t = 500_000)]
    pub replay: usize,
    /// Samples purged (the oldest) when the replay buffer is full.
    #[arg(long, default_value_t = 20_000)]
    pub purge: usize,
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Stop training after this many steps (collection goes on).
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// A checkpoint every this many steps (and at exit).
    #[arg(long, default_value_t = 100)]
    pub checkpoint_every: u64,
    /// Samples per dataset shard.
    #[arg(long, default_value_t = 200_000)]
    pub shard_samples: u64,
    /// reference or paper: must match the recording agents' --record-preprocess.
    #[arg(long, default_value = "paper", value_parser = choice::<Preprocess>())]
    pub preprocess: Preprocess,
    /// The PI-AttNP's control prior: ftg (FTG's steering, recorded with each
    /// sample; the default, as `paddock train`) or max-gap-angle.
    #[arg(long, default_value = "ftg", value_parser = choice::<ControlPrior>())]
    pub control_prior: ControlPrior,
    /// Exit when no sample has arrived for this many seconds (after the
    /// first one) and no training step is owed.
    #[arg(long)]
    pub idle_exit: Option<f64>,
    #[arg(long)]
    pub quiet: bool,
}

impl TrainerArgs {
    fn config(&self) -> Result<ServeConfig> {
        anyhow::ensure!(
            self.model != ModelKind::Prior,
            "the trainer trains pinp, attnp or resmlp (train the prior MLP offline with `paddock train --model prior`)"
        );
        anyhow::ensure!(
            self.control_prior != ControlPrior::Learned,
            "--control-prior learned needs a prior MLP: use max-gap-angle or ftg online"
        );
        anyhow::ensure!(self.lr.is_finite() && self.lr > 0.0, "--lr must be > 0");
        let mut mc = ModelConfig::new(self.model);
        mc.preprocess.kind = self.preprocess;
        mc.control_prior = self.control_prior;
        let mut e = Endpoints::from(&self.zenoh).with_mode(self.mode).for_bulk();
        if e.listen.is_empty() && e.connect.is_empty() {
            e.listen = vec![DEFAULT_TRAINER.to_string()];
        }
        Ok(ServeConfig {
            online: OnlineConfig {
                name: self
                    .name
                    .clone()
                    .unwrap_or_else(|| self.model.name().into()),
                train: !self.no_train,
                steps: self.steps,
                every: self.every,
                batch: self.batch,
                replay: self.replay,
                purge: self.purge,
                lr: self.lr,
                seed: self.seed,
                max_steps: self.max_steps,
                checkpoint_every: self.checkpoint_every.max(1),
                ..OnlineConfig::new(mc, self.out.clone())
            },
            endpoints: e,
            shard_samples: self.shard_samples,
            idle_exit: self.idle_exit.map(|s| Duration::from_secs_f64(s.max(0.0))),
            progress: !self.quiet,
        })
    }
}

pub fn trainer(a: TrainerArgs) -> Result<()> {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let cfg = a.config()?;
    let stop = stop_flag()?;
    let o = &cfg.online;
    eprintln!(
        "trainer {}: {} into {} (weights on {})",
        o.name,
        o.model.kind.label(),
        o.out.display(),
        wire::keys::model(&o.name)
    );
    let st = trainer::server::run(&cfg, stop)?;
    println!("{}", serde_json::to_string(&st)?);
    Ok(())
}

#[derive(Args)]
pub struct PredictArgs {
    /// pinp, attnp, resmlp or prior (required for a .pth).
    #[arg(long, value_parser = choice::<ModelKind>())]
    kind: Option<ModelKind>,
    #[arg(long)]
    weights: PathBuf,
    /// The learned prior, for PI-AttNP cases that give prior_input instead of pred_control.
    #[arg(long)]
    prior_weights: Option<PathBuf>,
    /// JSON: a list of cases, or {"cases": [..]}, or the reference parity
    /// file (its entry for --kind is used).
    #[arg(long)]
    cases: PathBuf,
}

pub fn predict(a: PredictArgs) -> Result<()> {
    use agents::models::predict::{load_cases, predict_all};
    let model = Model::load(&a.weights, a.kind)?;
    let prior = a
        .prior_weights
        .as_ref()
        .map(|p| Model::load(p, Some(ModelKind::Prior)))
        .transpose()?;
    let cases = load_cases(&a.cases, model.config.kind)?;
    let out = predict_all(&model, prior.as_ref(), &cases)?;
    println!("{}", serde_json::to_string(&out)?);
    Ok(())
}
