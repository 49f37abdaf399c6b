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

/// The policy of kind `kind` as the flags and `--params` describe it.
pub fn build_policy(kind: &str, a: &PolicyArgs) -> Result<Box<dyn Policy>> {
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
            let Some(w) = weights else {
                bail!(
                    "a {kind} agent needs --weights (a .safetensors of ours or a published .pth)"
                );
            };
            let model = Model::load(&w, Some(kind))?;
            let prior = prior_weights
                .map(|pw| Model::load(&pw, Some(ModelKind::Prior)))
                .transpose()?;
            let mut lp = LearnedPolicy::new(model, prior)?;
            lp.sample_z = a.sample_z || p.sample_z;
            lp.speed = speed;
            Box::new(lp)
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
    };
    let policy = build_policy(&a.kind, &a.policy)?;
    agents::runtime::run_cli(&endpoints, &a.race, &a.car, policy)
}
