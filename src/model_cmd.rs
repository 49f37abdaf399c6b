//! `paddock model ...`: run a checkpoint on given inputs.

use agents::models::predict::{predict, Case};
use agents::models::{Model, ModelKind};
use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct PredictArgs {
    /// pinp, attnp, resmlp or prior (required for a .pth).
    #[arg(long)]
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

pub fn predict_cmd(a: PredictArgs) -> Result<()> {
    let model = Model::load(&a.weights, a.kind)?;
    let prior = a
        .prior_weights
        .as_ref()
        .map(|p| Model::load(p, Some(ModelKind::Prior)))
        .transpose()?;
    let text = std::fs::read_to_string(&a.cases)
        .with_context(|| format!("{}: cannot read", a.cases.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", a.cases.display()))?;
    let kind = model.config.kind;
    let list = match &v {
        serde_json::Value::Array(_) => v.clone(),
        serde_json::Value::Object(o) if o.contains_key("cases") => o["cases"].clone(),
        serde_json::Value::Object(o) if o.contains_key(kind.name()) => o[kind.name()].clone(),
        _ => anyhow::bail!(
            "{}: expected a list of cases, {{\"cases\": [..]}} or a {:?} entry",
            a.cases.display(),
            kind.name()
        ),
    };
    let cases: Vec<Case> = serde_json::from_value(list)
        .with_context(|| format!("{}: malformed case", a.cases.display()))?;
    let out = cases
        .iter()
        .enumerate()
        .map(|(i, c)| predict(&model, prior.as_ref(), c).with_context(|| format!("case {i}")))
        .collect::<Result<Vec<_>>>()?;
    println!("{}", serde_json::json!({ "cases": out }));
    Ok(())
}
