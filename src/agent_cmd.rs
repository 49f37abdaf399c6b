//! `paddock agent KIND`: builds a policy (FTG or a learned controller, with
//! or without the CBF filter) and drives one car with it.

use agents::cbf::CbfConfig;
use agents::ftg::{Ftg, FtgConfig, SpeedConfig};
use agents::learned::{CbfFiltered, LearnedPolicy};
use agents::models::{Model, ModelKind};
use agents::Policy;
use anyhow::{bail, Context, Result};
use clap::Args;
use serde::Deserialize;
use std::path::PathBuf;

pub const KINDS: [&str; 4] = ["ftg", "pinp", "attnp", "resmlp"];

#[derive(Args, Clone, Default)]
pub struct PolicyArgs {
    /// Weights: our .safetensors, or a published .pth.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// The learned control prior's weights (PI-AttNP with `learned` prior).
    #[arg(long)]
    pub prior_weights: Option<PathBuf>,
    /// Filter the steering through the CBF-QP.
    #[arg(long)]
    pub cbf: bool,
    /// CBF parameters as JSON (the CbfConfig fields: d_safe, alpha, solver, sectors, ...).
    #[arg(long)]
    pub cbf_params: Option<String>,
    /// Sample z from the latent prior each tick instead of its mean.
    #[arg(long)]
    pub sample_z: bool,
    /// Policy parameters as JSON (ftg: the FtgConfig fields; any kind may
    /// also set weights, prior_weights, cbf, cbf_params, sample_z).
    #[arg(long)]
    pub params: Option<String>,
}

/// What `--params` may hold besides FTG's own fields.
#[derive(Deserialize, Default)]
struct Params {
    weights: Option<PathBuf>,
    prior_weights: Option<PathBuf>,
    #[serde(default)]
    cbf: bool,
    cbf_params: Option<serde_json::Value>,
    #[serde(default)]
    sample_z: bool,
    speed: Option<SpeedConfig>,
    #[serde(flatten)]
    rest: serde_json::Map<String, serde_json::Value>,
}

/// Where a learned agent's weights come from when it follows a trainer.
pub struct Follow<'a> {
    pub session: &'a zenoh::Session,
    pub name: &'a str,
    /// How long to wait at start for the first weights (without --weights).
    pub wait: std::time::Duration,
}

/// The policy of kind `kind` as the flags and `--params` describe it.
pub fn build_policy(kind: &str, a: &PolicyArgs) -> Result<Box<dyn Policy>> {
    build(kind, a, None)
}

/// `build_policy`, the learned policy optionally following a trainer's weights.
fn build(kind: &str, a: &PolicyArgs, follow: Option<Follow>) -> Result<Box<dyn Policy>> {
    let p: Params = match &a.params {
        Some(s) => serde_json::from_str(s).with_context(|| format!("--params {s}"))?,
        None => Params::default(),
    };
    let weights = a.weights.clone().or(p.weights);
    let prior_weights = a.prior_weights.clone().or(p.prior_weights);
    let cbf_json = a
        .cbf_params
        .as_deref()
        .map(serde_json::from_str::<serde_json::Value>)
        .transpose()
        .context("--cbf-params")?
        .or(p.cbf_params);
    let cbf = a.cbf || p.cbf || cbf_json.is_some();
    let mut speed = p.speed.unwrap_or_default();
    let policy: Box<dyn Policy> = match kind {
        "ftg" if follow.is_some() => {
            bail!("--follow-weights needs a learned agent (pinp, attnp or resmlp), not ftg")
        }
        "ftg" => {
            let mut config: FtgConfig = serde_json::from_value(serde_json::Value::Object(p.rest))
                .context("--params: FTG parameters")?;
            if let Some(s) = p.speed {
                config.speed = s;
            }
            speed = config.speed;
            Box::new(Ftg::new(config))
        }
        "pinp" | "attnp" | "resmlp" => {
            if !p.rest.is_empty() {
                let keys: Vec<&String> = p.rest.keys().collect();
                bail!("--params: unknown keys {keys:?} for a {kind} agent");
            }
            let kind: ModelKind = kind.parse().map_err(anyhow::Error::msg)?;
            let (model, step) = match (weights, &follow) {
                (Some(w), _) => (Model::load(&w, Some(kind))?, 0),
                (None, Some(f)) => {
                    eprintln!("waiting for weights on {}", wire::keys::model(f.name));
                    let (m, info) = agents::follow::fetch_initial(f.session, f.name, kind, f.wait)?;
                    eprintln!("{}: starting on step {}", f.name, info.step);
                    (m, info.step)
                }
                (None, None) => bail!(
                    "a {kind} agent needs --weights (a .safetensors of ours or a published .pth)"
                ),
            };
            let prior = prior_weights
                .map(|pw| Model::load(&pw, Some(ModelKind::Prior)))
                .transpose()?;
            let mut lp = LearnedPolicy::new(model, prior)?;
            lp.sample_z = a.sample_z || p.sample_z;
            lp.speed = speed;
            match follow {
                Some(f) => Box::new(agents::follow::FollowWeights::new(
                    lp,
                    f.session.clone(),
                    f.name,
                    step,
                )?),
                None => Box::new(lp),
            }
        }
        other => bail!(
            "unknown agent kind {other:?} (available: {})",
            KINDS.join(", ")
        ),
    };
    if !cbf {
        return Ok(policy);
    }
    let config: CbfConfig = match cbf_json {
        Some(v) => serde_json::from_value(v).context("--cbf-params")?,
        None => CbfConfig::default(),
    };
    anyhow::ensure!(
        config.d_safe.is_finite() && config.alpha > 0.0 && config.wheelbase > 0.0,
        "--cbf-params: need d_safe finite, alpha > 0, wheelbase > 0"
    );
    Ok(Box::new(CbfFiltered::new(policy, config, speed)))
}

/// Recording and weight following: the agent's link to a trainer.
#[derive(Args, Clone, Default)]
pub struct LearnArgs {
    /// Publish every tick's sample on paddock/samples/<host>/<race>/<car>
    /// for a `paddock trainer`.
    #[arg(long)]
    pub record: bool,
    /// Samples per published batch.
    #[arg(long, default_value_t = 50)]
    pub record_batch: usize,
    /// Unacknowledged samples kept for resending after a link drops.
    #[arg(long, default_value_t = 100_000)]
    pub record_buffer: usize,
    /// The preprocessing of the recorded bins (reference or paper; the
    /// trainer's --preprocess must match).
    #[arg(long, default_value = "paper")]
    pub record_preprocess: agents::preprocess::Preprocess,
    /// Seconds the end of a run waits for the trainer to acknowledge the
    /// last samples.
    #[arg(long, default_value_t = 30.0)]
    pub record_flush_timeout: f64,
    /// Follow the trainer's weights of this name: fetch the latest at start
    /// (with --weights, start on those) and swap in each announced update.
    #[arg(long)]
    pub follow_weights: Option<String>,
    /// Seconds to wait at start for the first followed weights.
    #[arg(long, default_value_t = 120.0)]
    pub follow_wait: f64,
    /// Zenoh endpoints of the wider network (a router, a trainer) that
    /// recording and weight following use, on a session of their own;
    /// default: the agent's --connect endpoints, else tcp/127.0.0.1:7447
    /// (a trainer on this machine).
    #[arg(long)]
    pub join: Vec<String>,
    /// This host's name in the stream keys (default: $PADDOCK_HOST or the
    /// system host name).
    #[arg(long)]
    pub host: Option<String>,
}

#[derive(Args)]
pub struct AgentArgs {
    /// The policy: ftg, pinp, attnp or resmlp.
    pub kind: String,
    #[arg(long)]
    pub race: String,
    #[arg(long)]
    pub car: String,
    #[arg(long)]
    pub connect: Vec<String>,
    #[arg(long)]
    pub listen: Vec<String>,
    #[command(flatten)]
    pub policy: PolicyArgs,
    #[command(flatten)]
    pub learn: LearnArgs,
}

pub fn run(a: AgentArgs) -> Result<()> {
    // One compute thread: an agent shares its host with the arena and others.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let endpoints = agents::session::Endpoints {
        listen: a.listen,
        connect: a.connect,
        mode: None,
        bulk: false,
    };
    let l = &a.learn;
    let wide = if l.record || l.follow_weights.is_some() {
        // Its own session, connect only (the agent's --listen ports are
        // taken by the driving session): --join, else --connect, else a
        // trainer on this machine.
        let connect = if !l.join.is_empty() {
            l.join.clone()
        } else if !endpoints.connect.is_empty() {
            endpoints.connect.clone()
        } else {
            vec![agents::session::DEFAULT_TRAINER.to_string()]
        };
        let e = agents::session::Endpoints {
            listen: Vec::new(),
            connect,
            mode: None,
            bulk: true,
        };
        Some(agents::session::open(&e)?)
    } else {
        None
    };
    let follow = match (&l.follow_weights, &wide) {
        (Some(name), Some(session)) => {
            anyhow::ensure!(
                wire::keys::valid_name(name),
                "--follow-weights {name:?}: use [A-Za-z0-9_.-]"
            );
            Some(Follow {
                session,
                name,
                wait: std::time::Duration::from_secs_f64(l.follow_wait.max(0.0)),
            })
        }
        _ => None,
    };
    let mut policy = build(&a.kind, &a.policy, follow)?;
    if let (true, Some(session)) = (l.record, &wide) {
        let host = l.host.clone().unwrap_or_else(agents::session::host_name);
        anyhow::ensure!(
            wire::keys::valid_name(&host),
            "--host {host:?}: use [A-Za-z0-9_.-]"
        );
        let mut rc = agents::record::RecordConfig::new(format!("{host}/{}/{}", a.race, a.car));
        rc.batch = l.record_batch;
        rc.buffer_samples = l.record_buffer.max(l.record_batch);
        rc.preprocess.kind = l.record_preprocess;
        rc.flush_timeout = std::time::Duration::from_secs_f64(l.record_flush_timeout.max(0.0));
        policy = Box::new(agents::record::Recording::new(policy, session.clone(), rc)?);
    }
    agents::runtime::run_cli(&endpoints, &a.race, &a.car, policy)
}
