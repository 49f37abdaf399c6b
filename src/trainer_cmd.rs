//! `paddock trainer`: collects every host's recorded samples into a dataset,
//! trains online and serves the weights (see `trainer::server` and
//! docs/distributed.md).

use agents::models::{ControlPrior, ModelConfig, ModelKind};
use agents::preprocess::Preprocess;
use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[derive(Args)]
pub struct TrainerArgs {
    /// pinp, attnp or resmlp.
    #[arg(long)]
    pub model: ModelKind,
    /// Zenoh endpoints to listen on (e.g. tcp/0.0.0.0:7447); with neither
    /// --listen nor --connect, tcp/127.0.0.1:7447.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to (e.g. a router elsewhere).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Zenoh mode of the trainer's session: router (default: the hub the
    /// other hosts connect to), peer or client.
    #[arg(long, default_value = "router")]
    pub mode: String,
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
    #[arg(long, default_value = "paper")]
    pub preprocess: Preprocess,
    /// The PI-AttNP's control prior: max-gap-angle, ftg (FTG's steering,
    /// recorded with each sample).
    #[arg(long, default_value = "max-gap-angle")]
    pub control_prior: ControlPrior,
    /// Exit when no sample has arrived for this many seconds (after the
    /// first one) and no training step is owed.
    #[arg(long)]
    pub idle_exit: Option<f64>,
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(a: TrainerArgs) -> Result<()> {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    anyhow::ensure!(
        a.model != ModelKind::Prior,
        "the trainer trains pinp, attnp or resmlp (train the prior MLP offline with `paddock train --model prior`)"
    );
    anyhow::ensure!(
        a.control_prior != ControlPrior::Learned,
        "--control-prior learned needs a prior MLP: use max-gap-angle or ftg online"
    );
    anyhow::ensure!(
        ["router", "peer", "client"].contains(&a.mode.as_str()),
        "--mode {:?}: use router, peer or client",
        a.mode
    );
    anyhow::ensure!(a.lr.is_finite() && a.lr > 0.0, "--lr must be > 0");
    let mut mc = ModelConfig::new(a.model);
    mc.preprocess.kind = a.preprocess;
    mc.control_prior = a.control_prior;
    let mut cfg = trainer::server::ServeConfig::new(mc, a.out.clone());
    if let Some(n) = a.name {
        cfg.name = n;
    }
    let listen = if a.listen.is_empty() && a.connect.is_empty() {
        vec![agents::session::DEFAULT_TRAINER.to_string()]
    } else {
        a.listen
    };
    cfg.endpoints = agents::session::Endpoints {
        listen,
        connect: a.connect,
        mode: Some(a.mode),
        bulk: true,
    };
    cfg.train = !a.no_train;
    cfg.steps = a.steps;
    cfg.every = a.every;
    cfg.batch = a.batch;
    cfg.replay = a.replay;
    cfg.purge = a.purge;
    cfg.lr = a.lr;
    cfg.seed = a.seed;
    cfg.max_steps = a.max_steps;
    cfg.checkpoint_every = a.checkpoint_every.max(1);
    cfg.shard_samples = a.shard_samples;
    cfg.idle_exit = a.idle_exit.map(|s| Duration::from_secs_f64(s.max(0.0)));
    cfg.progress = !a.quiet;
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))
        .context("installing the Ctrl-C handler")?;
    eprintln!(
        "trainer {}: {} into {} (weights on {})",
        cfg.name,
        cfg.model.kind.label(),
        cfg.out.display(),
        wire::keys::model(&cfg.name)
    );
    let st = trainer::server::run(&cfg, stop)?;
    println!("{}", serde_json::to_string(&st)?);
    Ok(())
}
