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
use crate::metrics::Metrics;
use crate::np_gradient::NpStep;
use crate::resmlp_gradient::ResMlpStep;
use agents::models::{gaussian_log_prob, kl_normal, ControlPrior, Model, ModelKind, Net};
use anyhow::{bail, Context, Result};
use candle_core::{Device, Tensor, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub struct Trainer {
    model: Model,
    opt: AdamW,
    /// The step by hand ([`crate::np_gradient`], [`crate::resmlp_gradient`]);
    /// the model's variables are stale while it trains (`stale`) until
    /// written back.
    hand: Option<Hand>,
    stale: bool,
    rng: ChaCha8Rng,
    /// The learned control prior (PI-AttNP with `learned`).
    prior: Option<agents::models::fast::FastPrior>,
    pub steps: u64,
    /// The candle path's loss between [`Self::step_gradients`] and its update.
    pending: Option<Tensor>,
}

fn scalar(t: &Tensor) -> Result<f64> {
    Ok(t.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?)
}

/// A training step written out by hand, for the kinds that have one.
enum Hand {
    Np(Box<NpStep>),
    ResMlp(Box<ResMlpStep>),
}

impl Hand {
    fn params(&mut self) -> &mut crate::dense::Params {
        match self {
            Hand::Np(s) => s.params(),
            Hand::ResMlp(s) => s.params(),
        }
    }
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
        let opt = AdamW::new(model.varmap.all_vars(), params.clone())?;
        let adam = crate::dense::Adam {
            lr: params.lr as f32,
            beta1: params.beta1 as f32,
            beta2: params.beta2 as f32,
            eps: params.eps as f32,
        };
        let hand = match NpStep::new(&model, adam)? {
            Some(s) => Some(Hand::Np(Box::new(s))),
            None => ResMlpStep::new(&model, adam)?.map(|s| Hand::ResMlp(Box::new(s))),
        };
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
            hand,
            stale: false,
            rng: ChaCha8Rng::seed_from_u64(seed),
            prior,
            steps: 0,
            pending: None,
        })
    }

    /// The model with its trained weights.
    pub fn model(&mut self) -> Result<&Model> {
        if self.stale {
            if let Some(h) = &mut self.hand {
                h.params().write_back(&self.model)?;
            }
            self.stale = false;
        }
        Ok(&self.model)
    }

    /// Trains through candle's autograd from now on, the step by hand off
    /// (the reference the tests compare it with; `paddock train --autograd`).
    pub fn use_autograd(&mut self) -> Result<()> {
        self.model()?;
        self.hand = None;
        Ok(())
    }

    /// The hand-written step's gradients, as [`Self::step_gradients`] filled them.
    #[cfg(test)]
    pub(crate) fn hand_gradients(&mut self) -> Option<Vec<(String, Vec<f32>)>> {
        self.hand.as_mut().map(|h| h.params().gradients())
    }

    /// The candle path's loss of the last [`Self::step_gradients`].
    #[cfg(test)]
    pub(crate) fn pending_loss(&self) -> Option<&Tensor> {
        self.pending.as_ref()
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
        let m = self.step_gradients(data, candidates, batch)?;
        match &mut self.hand {
            Some(h) => {
                h.params().adam();
                self.stale = true;
            }
            None => {
                let loss = self.pending.take().context("no loss to step on")?;
                self.opt.backward_step(&loss)?;
            }
        }
        self.steps += 1;
        Ok(m)
    }

    /// A step's batch, forward pass and gradient, without the update (the
    /// candle path keeps its loss for the update; the hand-written one its
    /// gradients). The same draws from the generator either way: the batch's
    /// rows, then z's noise.
    pub(crate) fn step_gradients(
        &mut self,
        data: &Samples,
        candidates: &[usize],
        batch: usize,
    ) -> Result<Metrics> {
        anyhow::ensure!(!candidates.is_empty(), "no training samples");
        let idx: Vec<usize> = (0..batch)
            .map(|_| candidates[self.rng.random_range(0..candidates.len())])
            .collect();
        match self.hand {
            Some(Hand::Np(_)) => return self.np_gradients(data, &idx),
            Some(Hand::ResMlp(_)) => return self.resmlp_gradients(data, &idx),
            None => {}
        }
        let bt = self.batch(data, &idx)?;
        let (loss, m) = self.evaluate_batch(&bt, true)?;
        self.ensure_finite(&m)?;
        self.pending = Some(loss);
        Ok(m)
    }

    fn ensure_finite(&self, m: &Metrics) -> Result<()> {
        anyhow::ensure!(
            m.loss.is_finite(),
            "the loss is not finite at step {}",
            self.steps + 1
        );
        Ok(())
    }

    /// The hand-written step's forward and backward on rows `idx`.
    fn np_gradients(&mut self, data: &Samples, idx: &[usize]) -> Result<Metrics> {
        let (b, w) = (idx.len(), data.width);
        let pinp = self.model.config.kind == ModelKind::Pinp;
        let mut x = Vec::with_capacity(2 * b * w);
        let mut y = Vec::with_capacity(2 * b);
        let mut pc = Vec::with_capacity(if pinp { 2 * b } else { 0 });
        for &i in idx {
            x.extend_from_slice(data.row(i - 1));
            x.extend_from_slice(data.row(i));
            y.extend([data.steer[i - 1], data.steer[i]]);
            if pinp {
                let g = self.control_prior(data, i);
                pc.extend([data.steer[i - 1], g]);
            }
        }
        let r = self.model.config.np.hidden;
        let eps: Vec<f32> = (0..b * r)
            .map(|_| rand_distr::Distribution::sample(&rand_distr::StandardNormal, &mut self.rng))
            .collect();
        let m = match &mut self.hand {
            Some(Hand::Np(np)) => np.forward(&x, &y, pinp.then_some(&pc[..]), &eps)?,
            _ => bail!("no hand-written NP step"),
        };
        self.hand_backward(m)
    }

    /// The hand-written step's backward pass after a finite loss.
    fn hand_backward(&mut self, m: Metrics) -> Result<Metrics> {
        self.ensure_finite(&m)?;
        match &mut self.hand {
            Some(Hand::Np(s)) => s.backward(),
            Some(Hand::ResMlp(s)) => s.backward(),
            None => bail!("no hand-written step"),
        }
        Ok(m)
    }

    /// The hand-written Res-MLP step's forward and backward on rows `idx`.
    fn resmlp_gradients(&mut self, data: &Samples, idx: &[usize]) -> Result<Metrics> {
        let mut x = Vec::with_capacity(idx.len() * data.width);
        let mut y = Vec::with_capacity(idx.len());
        for &i in idx {
            x.extend_from_slice(data.row(i));
            y.push(data.steer[i]);
        }
        let m = match &mut self.hand {
            Some(Hand::ResMlp(h)) => h.forward(&x, &y)?,
            _ => bail!("no hand-written Res-MLP step"),
        };
        self.hand_backward(m)
    }

    /// Metrics over (up to `max`) rows, in batches, without training.
    pub fn evaluate(
        &mut self,
        data: &Samples,
        candidates: &[usize],
        batch: usize,
        max: usize,
    ) -> Result<Metrics> {
        self.model()?;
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

#[cfg(test)]
mod tests {
    use crate::dataset::Samples;
    use crate::train::Trainer;
    use agents::models::{ControlPrior, Model, ModelConfig, ModelKind};
    use rand::{Rng, SeedableRng};

    /// 80 rows in two streams: random bins, speeds and steering.
    fn samples() -> Samples {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut s = Samples::new(258);
        for k in 0..80 {
            let mut x: Vec<f32> = (0..256).map(|_| rng.random_range(0.0..1.0)).collect();
            x.extend([rng.random_range(0.5..4.0), rng.random_range(-1.0..1.0)]);
            let steer = rng.random_range(-0.4..0.4);
            let ftg = steer + rng.random_range(-0.05..0.05);
            s.push(&x, 0.1, 0.5, ftg, steer, k, k == 40);
        }
        s
    }

    fn trainer(kind: ModelKind, seed: u64) -> Trainer {
        let mut c = ModelConfig::new(kind);
        c.control_prior = ControlPrior::Ftg;
        Trainer::new(Model::new_seeded(c, seed).unwrap(), None, 1e-3, seed).unwrap()
    }

    fn close(name: &str, hand: &[f32], candle: &[f32]) {
        assert_eq!(hand.len(), candle.len(), "{name}: lengths");
        let scale = candle.iter().fold(0f32, |m, v| m.max(v.abs()));
        let worst = hand
            .iter()
            .zip(candle)
            .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(
            worst <= 1e-4 * scale + 1e-7,
            "{name}: the gradients differ by {worst:e} (largest {scale:e})"
        );
    }

    #[test]
    fn the_hand_written_gradients_are_candles_autograd() {
        let data = samples();
        for kind in [ModelKind::Pinp, ModelKind::Attnp, ModelKind::Resmlp] {
            let (mut hand, mut reference) = (trainer(kind, 3), trainer(kind, 3));
            reference.use_autograd().unwrap();
            let rows: Vec<usize> = (0..data.len()).collect();
            let cand = hand.candidates(&data, &rows);
            let a = hand.step_gradients(&data, &cand, 16).unwrap();
            let b = reference.step_gradients(&data, &cand, 16).unwrap();
            for (x, y, what) in [
                (a.loss, b.loss, "loss"),
                (a.mae, b.mae, "mae"),
                (a.nll, b.nll, "nll"),
            ] {
                assert!(
                    (x - y).abs() <= 1e-5 * y.abs().max(1.0),
                    "{kind}: {what} {x} against {y}"
                );
            }
            let grads = reference.pending_loss().unwrap().backward().unwrap();
            let mut theirs = |name: &str| -> Option<Vec<f32>> {
                let vars = reference.model().unwrap().varmap.data().lock().unwrap();
                let g = grads.get(vars[name].as_tensor())?;
                Some(g.flatten_all().unwrap().to_vec1().unwrap())
            };
            let ours = hand.hand_gradients().unwrap();
            let r = 128;
            for (name, g) in &ours {
                let c = theirs(name).unwrap_or_else(|| panic!("{kind} {name}: no candle gradient"));
                if name.ends_with("in_proj_weight") {
                    // The value columns are our layer; q and k get zero from candle.
                    let v: Vec<f32> = (0..r)
                        .flat_map(|i| c[i * 3 * r + 2 * r..(i + 1) * 3 * r].to_vec())
                        .collect();
                    let qk_zero =
                        (0..r).all(|i| c[i * 3 * r..i * 3 * r + 2 * r].iter().all(|x| *x == 0.0));
                    assert!(qk_zero, "{kind}: q and k have a gradient");
                    close(name, g, &v);
                } else if name.ends_with("in_proj_bias") {
                    assert!(c[..2 * r].iter().all(|x| *x == 0.0));
                    close(name, g, &c[2 * r..]);
                } else {
                    close(name, g, &c);
                }
            }
            // Every variable candle trains, we train (query_proj gets none).
            let vars = reference.model().unwrap().varmap.data().lock().unwrap();
            for (name, var) in vars.iter() {
                let trained = grads.get(var.as_tensor()).is_some();
                assert_eq!(
                    trained,
                    ours.iter().any(|(n, _)| n == name),
                    "{kind} {name}"
                );
            }
        }
    }

    #[test]
    fn hand_written_steps_follow_candles_loss_curve_and_weights() {
        for kind in [ModelKind::Pinp, ModelKind::Resmlp] {
            steps_follow_candle(kind);
        }
    }

    fn steps_follow_candle(kind: ModelKind) {
        let data = samples();
        let (mut hand, mut reference) = (trainer(kind, 5), trainer(kind, 5));
        reference.use_autograd().unwrap();
        let rows: Vec<usize> = (0..data.len()).collect();
        let cand = hand.candidates(&data, &rows);
        for step in 0..30 {
            let (a, b) = (
                hand.step(&data, &cand, 16).unwrap(),
                reference.step(&data, &cand, 16).unwrap(),
            );
            assert!(
                (a.loss - b.loss).abs() <= 1e-4 * b.loss.abs().max(1.0),
                "{kind} step {step}: loss {} against {}",
                a.loss,
                b.loss
            );
        }
        // The trained weights, written back into the model, are candle's.
        let (ma, mb) = (hand.model().unwrap(), reference.model().unwrap());
        let (va, vb) = (
            ma.varmap.data().lock().unwrap(),
            mb.varmap.data().lock().unwrap(),
        );
        for (name, a) in va.iter() {
            let a: Vec<f32> = a.as_tensor().flatten_all().unwrap().to_vec1().unwrap();
            let b: Vec<f32> = vb[name]
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            let worst = a
                .iter()
                .zip(&b)
                .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
            assert!(
                worst < 1e-4,
                "{kind} {name}: {worst:e} apart after 30 steps"
            );
        }
        // And they moved from the start (30 steps of lr 1e-3).
        let mut fresh = trainer(kind, 5);
        let f = fresh.model().unwrap().varmap.data().lock().unwrap();
        let last = match kind {
            ModelKind::Resmlp => "mean_head.weight",
            _ => "decoder.out.weight",
        };
        let values = |v: &candle_core::Var| -> Vec<f32> {
            v.as_tensor().flatten_all().unwrap().to_vec1().unwrap()
        };
        let (w0, w1) = (values(&f[last]), values(&va[last]));
        assert!(w0.iter().zip(&w1).any(|(a, b)| (a - b).abs() > 1e-3));
    }
}
