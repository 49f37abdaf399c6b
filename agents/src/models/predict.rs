//! Batch-1 prediction on cases in the layout of
//! `../shared/reference/reference_model_parity.json` (`paddock model
//! predict` and the parity tests).

use super::{Model, ModelKind, Net};
use anyhow::{bail, Context, Result};
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Default, Deserialize)]
pub struct Case {
    pub context_x: Option<Vec<f32>>,
    pub context_y: Option<Vec<f32>>,
    pub target_x: Option<Vec<Vec<f32>>>,
    /// The PI-AttNP's control prior at each target.
    pub pred_control: Option<Vec<f32>>,
    /// The learned prior's input; the control prior is then
    /// `[context_y, prior(prior_input)]`.
    pub prior_input: Option<Vec<f32>>,
    /// The Res-MLP's input.
    pub x: Option<Vec<f32>>,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct Prediction {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub y_mu: Option<Vec<f32>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub y_sigma: Option<Vec<f32>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub z_mu: Option<Vec<f32>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub z_sigma: Option<Vec<f32>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub prior_output: Option<Vec<f32>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mu: Option<Vec<f32>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub std: Option<Vec<f32>>,
}

fn field<'a, T>(v: &'a Option<T>, name: &str) -> Result<&'a T> {
    v.as_ref()
        .with_context(|| format!("the case has no {name:?}"))
}

fn row(v: &[f32], width: usize, name: &str) -> Result<Tensor> {
    anyhow::ensure!(
        v.len() == width,
        "{name:?} has {} values, the model wants {width}",
        v.len()
    );
    Ok(Tensor::from_slice(v, (1, 1, width), &Device::Cpu)?)
}

fn flat(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.flatten_all()?.to_vec1()?)
}

/// The learned prior on one input.
pub fn prior_output(prior: &Model, input: &[f32]) -> Result<f32> {
    let Net::Prior(p) = &prior.net else {
        bail!("the prior weights hold a {} model", prior.config.kind);
    };
    Ok(flat(&p.forward(&row(input, 4, "prior_input")?)?)?[0])
}

/// Predicts one case; z is the latent prior's mean.
pub fn predict(model: &Model, prior: Option<&Model>, case: &Case) -> Result<Prediction> {
    let width = model.config.bins() + 2;
    match &model.net {
        Net::Np(np) => {
            let cx = row(field(&case.context_x, "context_x")?, width, "context_x")?;
            let cy = row(field(&case.context_y, "context_y")?, 1, "context_y")?;
            let tx: Vec<Tensor> = field(&case.target_x, "target_x")?
                .iter()
                .map(|t| row(t, width, "target_x"))
                .collect::<Result<_>>()?;
            let nt = tx.len();
            anyhow::ensure!(nt > 0, "\"target_x\" is empty");
            let tx = Tensor::cat(&tx, 1)?;
            let mut out = Prediction::default();
            let control = if model.config.kind == ModelKind::Pinp {
                let pc = match (&case.pred_control, &case.prior_input, prior) {
                    (Some(pc), _, _) => pc.clone(),
                    (None, Some(pi), Some(p)) => {
                        let g = prior_output(p, pi)?;
                        out.prior_output = Some(vec![g]);
                        let mut pc = vec![case.context_y.as_ref().unwrap()[0]; nt - 1];
                        pc.push(g);
                        pc
                    }
                    _ => bail!(
                        "a PI-AttNP case needs \"pred_control\", or \"prior_input\" and --prior-weights"
                    ),
                };
                anyhow::ensure!(
                    pc.len() == nt,
                    "\"pred_control\" has {} values for {nt} targets",
                    pc.len()
                );
                Some(Tensor::from_slice(&pc, (1, nt, 1), &Device::Cpu)?)
            } else {
                None
            };
            let o = np.forward(&cx, &cy, &tx, control.as_ref(), None)?;
            out.y_mu = Some(flat(&o.y_mu)?);
            out.y_sigma = Some(flat(&o.y_sigma)?);
            out.z_mu = Some(flat(&o.prior.mu)?);
            out.z_sigma = Some(flat(&o.prior.sigma)?);
            Ok(out)
        }
        Net::ResMlp(m) => {
            let (mu, std) = m.forward(&row(field(&case.x, "x")?, width, "x")?)?;
            Ok(Prediction {
                mu: Some(flat(&mu)?),
                std: Some(flat(&std)?),
                ..Default::default()
            })
        }
        Net::Prior(_) => {
            let input = case.prior_input.as_ref().or(case.x.as_ref());
            let g = prior_output(model, field(&input.cloned(), "prior_input")?)?;
            Ok(Prediction {
                prior_output: Some(vec![g]),
                ..Default::default()
            })
        }
    }
}

/// The cases of a JSON file: a list of cases, `{"cases": [..]}`, or the
/// reference parity file (its entry for `kind`).
pub fn load_cases(path: &std::path::Path, kind: ModelKind) -> Result<Vec<Case>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
    let list = match &v {
        serde_json::Value::Array(_) => v.clone(),
        serde_json::Value::Object(o) if o.contains_key("cases") => o["cases"].clone(),
        serde_json::Value::Object(o) if o.contains_key(kind.name()) => o[kind.name()].clone(),
        _ => bail!(
            "{}: expected a list of cases, {{\"cases\": [..]}} or a {:?} entry",
            path.display(),
            kind.name()
        ),
    };
    serde_json::from_value(list).with_context(|| format!("{}: malformed case", path.display()))
}

/// What `paddock model predict` prints.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Predictions {
    pub cases: Vec<Prediction>,
}

/// Every case through the model.
pub fn predict_all(model: &Model, prior: Option<&Model>, cases: &[Case]) -> Result<Predictions> {
    let cases = cases
        .iter()
        .enumerate()
        .map(|(i, c)| predict(model, prior, c).with_context(|| format!("case {i}")))
        .collect::<Result<_>>()?;
    Ok(Predictions { cases })
}
