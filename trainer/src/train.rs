//! Imitation training of the learned controllers on FTG driving data.
//!
//! - AttNP / PI-AttNP: the ELBO. Each sample is a pair of consecutive ticks
//!   (k-1, k): context `(x_{k-1}, steer_{k-1})`, targets `x_{k-1}, x_k` with
//!   labels `steer_{k-1}, steer_k`; z is drawn (reparameterised) from the
//!   posterior built on the targets; loss = -mean(log N(y_t | mu, sigma) -
//!   KL(posterior || prior from the context)), KL summed over the latent.
//!   The PI-AttNP's control prior at the targets is `[steer_{k-1}, g(k)]`.
//! - Res-MLP: the Gaussian NLL of `steer_k` given `x_k`.
//! - prior MLP: the squared error of `steer_k` given `[phi*/3, d*, v/5, omega/5]`.
//!
//! Adam (candle's AdamW with weight decay 0), the paper's settings by
//! default: 2000 steps, batch 100, lr 1e-3, batches drawn uniformly with
//! replacement, as the published node does from its replay buffer.
//!
//! Metrics, as the published code: MAE = mean |y - mu| at the last target
//! (step k); NLL = mean Gaussian NLL there, `0.5 ln(2 pi sigma^2) + (y -
//! mu)^2 / (2 sigma^2)`. On a training batch they come from the training
//! forward pass (posterior z); on the held-out split from the deployed one
//! (z = the prior mean). The published NLL divides by sigma rather than
//! sigma^2 and rescales it by a conformal quantile, so its values are not
//! comparable one to one; note also that sigma >= 0.1 bounds the NPs' true
//! NLL below by 0.5 ln(2 pi 0.01) = -1.38.

use crate::dataset::Samples;
use agents::models::{gaussian_log_prob, kl_normal, ControlPrior, Model, ModelKind, Net};
use anyhow::{bail, Result};
use candle_core::{Device, Tensor, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Metrics of one batch or split.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct Metrics {
    pub loss: f64,
    pub mae: f64,
    pub nll: f64,
}

pub struct Trainer {
    pub model: Model,
    opt: AdamW,
    rng: ChaCha8Rng,
    /// The learned control prior (PI-AttNP with `learned`).
    prior: Option<agents::models::fast::FastPrior>,
    pub steps: u64,
}

fn scalar(t: &Tensor) -> Result<f64> {
    Ok(t.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?)
}

/// One batch's tensors.
struct Batch {
    cx: Tensor,
    cy: Tensor,
    tx: Tensor,
    ty: Tensor,
    pc: Option<Tensor>,
    /// Res-MLP / prior: inputs and labels.
    x: Tensor,
    y: Tensor,
}

impl Trainer {
    pub fn new(model: Model, prior: Option<&Model>, lr: f64, seed: u64) -> Result<Self> {
        let params = ParamsAdamW {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
        };
        let opt = AdamW::new(model.varmap.all_vars(), params)?;
        let prior = match (model.config.kind, model.config.control_prior, prior) {
            (
                ModelKind::Pinp,
                ControlPrior::Learned,
                Some(Model {
                    net: Net::Prior(p), ..
                }),
            ) => Some(agents::models::fast::FastPrior::from(p)?),
            (ModelKind::Pinp, ControlPrior::Learned, _) => {
                bail!("a PI-AttNP with the learned control prior needs the prior's weights")
            }
            _ => None,
        };
        Ok(Self {
            model,
            opt,
            rng: ChaCha8Rng::seed_from_u64(seed),
            prior,
            steps: 0,
        })
    }

    /// The rows a batch is drawn from: pairs for the NPs, any row otherwise.
    pub fn candidates(&self, data: &Samples, rows: &[usize]) -> Vec<usize> {
        if self.model.config.kind.is_np() {
            let ok: std::collections::HashSet<usize> = rows.iter().copied().collect();
            rows.iter()
                .copied()
                .filter(|&i| i > 0 && !data.starts[i] && ok.contains(&(i - 1)))
                .collect()
        } else {
            rows.to_vec()
        }
    }

    fn control_prior(&mut self, data: &Samples, i: usize) -> f32 {
        if self.model.config.control_prior == ControlPrior::Ftg {
            return data.ftg_steer[i];
        }
        match &mut self.prior {
            None => data.phi_star[i],
            Some(p) => {
                let (v, w) = data.velocities(i);
                p.predict(&[data.phi_star[i] / 3.0, data.d_star[i], v / 5.0, w / 5.0])
            }
        }
    }

    fn batch(&mut self, data: &Samples, idx: &[usize]) -> Result<Batch> {
        let dev = &Device::Cpu;
        let (b, w) = (idx.len(), data.width);
        let kind = self.model.config.kind;
        let mut cx = Vec::with_capacity(b * w);
        let mut cy = Vec::with_capacity(b);
        let mut tx = Vec::with_capacity(2 * b * w);
        let mut ty = Vec::with_capacity(2 * b);
        let mut pc = Vec::with_capacity(2 * b);
        let mut x = Vec::new();
        let mut y = Vec::with_capacity(b);
        for &i in idx {
            match kind {
                ModelKind::Pinp | ModelKind::Attnp => {
                    cx.extend_from_slice(data.row(i - 1));
                    cy.push(data.steer[i - 1]);
                    tx.extend_from_slice(data.row(i - 1));
                    tx.extend_from_slice(data.row(i));
                    ty.extend([data.steer[i - 1], data.steer[i]]);
                    if kind == ModelKind::Pinp {
                        let g = self.control_prior(data, i);
                        pc.extend([data.steer[i - 1], g]);
                    }
                }
                ModelKind::Resmlp => {
                    x.extend_from_slice(data.row(i));
                    y.push(data.steer[i]);
                }
                ModelKind::Prior => {
                    let (v, om) = data.velocities(i);
                    x.extend([data.phi_star[i] / 3.0, data.d_star[i], v / 5.0, om / 5.0]);
                    y.push(data.steer[i]);
                }
            }
        }
        let t = |v: Vec<f32>, s: &[usize]| -> Result<Tensor> {
            if v.is_empty() {
                Ok(Tensor::zeros(1, candle_core::DType::F32, dev)?)
            } else {
                Ok(Tensor::from_vec(v, s, dev)?)
            }
        };
        let xw = if kind == ModelKind::Prior { 4 } else { w };
        Ok(Batch {
            cx: t(cx, &[b, 1, w])?,
            cy: t(cy, &[b, 1, 1])?,
            tx: t(tx, &[b, 2, w])?,
            ty: t(ty, &[b, 2, 1])?,
            pc: if pc.is_empty() {
                None
            } else {
                Some(Tensor::from_vec(pc, (b, 2, 1), dev)?)
            },
            x: t(x, &[b, xw])?,
            y: t(y, &[b, 1])?,
        })
    }

    /// Loss (to minimise) and metrics; `train`: posterior z (sampled) for the
    /// NPs, else the deployed forward (z = prior mean).
    fn evaluate_batch(&mut self, bt: &Batch, train: bool) -> Result<(Tensor, Metrics)> {
        let dev = &Device::Cpu;
        let (loss, mu, sigma, y) = match &self.model.net {
            Net::Np(np) => {
                let post = np.posterior(&bt.tx, &bt.ty)?;
                let (b, r) = post.mu.dims2()?;
                let z = if train {
                    let eps: Vec<f32> = (0..b * r)
                        .map(|_| {
                            rand_distr::Distribution::sample(
                                &rand_distr::StandardNormal,
                                &mut self.rng,
                            )
                        })
                        .collect();
                    let eps = Tensor::from_vec(eps, (b, r), dev)?;
                    (&post.mu + (&post.sigma * eps)?)?
                } else {
                    post.mu.clone()
                };
                let out = np.forward(&bt.cx, &bt.cy, &bt.tx, bt.pc.as_ref(), Some(&z))?;
                let log_p = gaussian_log_prob(&bt.ty, &out.y_mu, &out.y_sigma)?.sum(D::Minus1)?; // [B, 2]
                let kl = kl_normal(&post.mu, &post.sigma, &out.prior.mu, &out.prior.sigma)?; // [B]
                let elbo = log_p.broadcast_sub(&kl.unsqueeze(1)?)?;
                let loss = elbo.mean_all()?.neg()?;
                let (mu, sigma) = if train {
                    (out.y_mu, out.y_sigma)
                } else {
                    let o = np.forward(&bt.cx, &bt.cy, &bt.tx, bt.pc.as_ref(), None)?;
                    (o.y_mu, o.y_sigma)
                };
                let last = |t: &Tensor| t.narrow(1, 1, 1).and_then(|t| t.flatten_all());
                (loss, last(&mu)?, last(&sigma)?, last(&bt.ty)?)
            }
            Net::ResMlp(m) => {
                let (mu, std) = if train {
                    m.forward_unclamped(&bt.x)?
                } else {
                    m.forward(&bt.x)?
                };
                let loss = gaussian_log_prob(&bt.y, &mu, &std)?.mean_all()?.neg()?;
                (
                    loss,
                    mu.flatten_all()?,
                    std.flatten_all()?,
                    bt.y.flatten_all()?,
                )
            }
            Net::Prior(p) => {
                let out = p.forward(&bt.x)?;
                let loss = (&out - &bt.y)?.sqr()?.mean_all()?;
                let sigma = out.ones_like()?;
                (loss, out.flatten_all()?, sigma, bt.y.flatten_all()?)
            }
        };
        let mae = scalar(&(&y - &mu)?.abs()?.mean_all()?)?;
        let nll = if self.model.config.kind == ModelKind::Prior {
            f64::NAN
        } else {
            -scalar(&gaussian_log_prob(&y, &mu, &sigma)?.mean_all()?)?
        };
        let m = Metrics {
            loss: scalar(&loss)?,
            mae,
            nll,
        };
        Ok((loss, m))
    }

    /// One Adam step on a batch drawn from `candidates`.
    pub fn step(&mut self, data: &Samples, candidates: &[usize], batch: usize) -> Result<Metrics> {
        anyhow::ensure!(!candidates.is_empty(), "no training samples");
        let idx: Vec<usize> = (0..batch)
            .map(|_| candidates[self.rng.random_range(0..candidates.len())])
            .collect();
        let bt = self.batch(data, &idx)?;
        let (loss, m) = self.evaluate_batch(&bt, true)?;
        anyhow::ensure!(
            m.loss.is_finite(),
            "the loss is not finite at step {}",
            self.steps + 1
        );
        self.opt.backward_step(&loss)?;
        self.steps += 1;
        Ok(m)
    }

    /// Metrics over (up to `max`) rows, in batches, without training.
    pub fn evaluate(
        &mut self,
        data: &Samples,
        candidates: &[usize],
        batch: usize,
        max: usize,
    ) -> Result<Metrics> {
        let n = candidates.len().min(max);
        if n == 0 {
            return Ok(Metrics {
                loss: f64::NAN,
                mae: f64::NAN,
                nll: f64::NAN,
            });
        }
        let stride = candidates.len() as f64 / n as f64;
        let rows: Vec<usize> = (0..n)
            .map(|k| candidates[(k as f64 * stride) as usize])
            .collect();
        let mut sum = Metrics::default();
        for chunk in rows.chunks(batch.max(1)) {
            let bt = self.batch(data, chunk)?;
            let (_, m) = self.evaluate_batch(&bt, false)?;
            let w = chunk.len() as f64;
            sum.loss += m.loss * w;
            sum.mae += m.mae * w;
            sum.nll += m.nll * w;
        }
        let n = n as f64;
        Ok(Metrics {
            loss: sum.loss / n,
            mae: sum.mae / n,
            nll: sum.nll / n,
        })
    }
}

/// Train/validation rows: the last `val_split` of each stream is held out
/// (a contiguous tail, so no held-out tick sits between two training ones).
pub fn split(data: &Samples, val_split: f64) -> (Vec<usize>, Vec<usize>) {
    let mut train = Vec::new();
    let mut val = Vec::new();
    let mut start = 0;
    let n = data.len();
    for i in 1..=n {
        if i == n || data.starts[i] {
            let len = i - start;
            let cut = start + ((len as f64) * (1.0 - val_split.clamp(0.0, 0.9))).round() as usize;
            train.extend(start..cut);
            val.extend(cut..i);
            start = i;
        }
    }
    (train, val)
}
