//! The Attentive Neural Process (AttNP) and its physics-informed variant
//! (PI-AttNP: the decoder also gets a control prior), with the published
//! architecture and parameter names (`../shared/reference/README.md`):
//!
//! - `vel_encoder`: Linear(2,32), ReLU, Linear(32,32) on `[v, omega] / 5`;
//!   `x_emb = [bins, vel_emb]`;
//! - `combined_encoder` on `[y, x_emb]` of each context point, then 4-head
//!   self-attention over the context, residual, LayerNorm;
//! - deterministic path: `query_proj(x_emb_t)` attends (one head, scores /
//!   sqrt(R)) over the self-attended context (keys = values);
//! - latent path: `latent_encoder` on `[y, x_emb]`, mean over points,
//!   `penultimate_layer`, then `mu_layer` / `log_sigma_layer`;
//!   sigma = 0.1 + 0.9 sigmoid;
//! - `decoder` on `[det, z, x_emb_t, (prior)]` -> mean, log-sigma;
//!   sigma = 0.1 + 0.9 softplus.

use super::layers::{dense, layer_norm, linear, softplus, Linear, Mlp};
use candle_core::{Result, Tensor, D};
use candle_nn::{Module, VarBuilder};

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NpConfig {
    pub bins: usize,
    pub vel_embed: usize,
    pub vel_hidden: usize,
    /// R: the width of representations, attention and latent.
    pub hidden: usize,
    pub heads: usize,
    pub vel_max: f64,
}

impl Default for NpConfig {
    fn default() -> Self {
        Self {
            bins: 256,
            vel_embed: 32,
            vel_hidden: 32,
            hidden: 128,
            heads: 4,
            vel_max: 5.0,
        }
    }
}

/// Multi-head self-attention as `torch.nn.MultiheadAttention` (q, k, v
/// stacked in `in_proj_weight`), then residual and LayerNorm.
pub(crate) struct SelfAttention {
    pub(crate) in_w: Tensor,
    pub(crate) in_b: Tensor,
    pub(crate) out: Linear,
    pub(crate) ln_w: Tensor,
    pub(crate) ln_b: Tensor,
    pub(crate) heads: usize,
}

impl SelfAttention {
    fn new(vb: VarBuilder, e: usize, heads: usize) -> Result<Self> {
        let a = vb.pp("attn");
        let bound = (6.0 / (2 * e) as f64).sqrt(); // xavier_uniform, as torch
        let init = candle_nn::Init::Uniform {
            lo: -bound,
            up: bound,
        };
        Ok(Self {
            // Kept transposed, [in, 3 out], as every linear weight.
            in_w: a.get_with_hints((e, 3 * e), "in_proj_weight", init)?,
            in_b: a.get_with_hints(3 * e, "in_proj_bias", candle_nn::Init::Const(0.0))?,
            out: linear(e, e, a.pp("out_proj"))?,
            ln_w: vb
                .pp("ln")
                .get_with_hints(e, "weight", candle_nn::Init::Const(1.0))?,
            ln_b: vb
                .pp("ln")
                .get_with_hints(e, "bias", candle_nn::Init::Const(0.0))?,
            heads,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, n, e) = x.dims3()?;
        if n == 1 {
            // A softmax over one key is exactly 1: the output is the value.
            // (q and k get zero gradient either way, as in torch.)
            let v = dense(
                &Linear {
                    w: self.in_w.narrow(1, 2 * e, e)?,
                    b: self.in_b.narrow(0, 2 * e, e)?,
                },
                x,
            )?;
            let o = dense(&self.out, &v)?;
            return layer_norm(&(x + o)?, &self.ln_w, &self.ln_b);
        }
        let (h, d) = (self.heads, e / self.heads);
        let qkv = dense(
            &Linear {
                w: self.in_w.clone(),
                b: self.in_b.clone(),
            },
            x,
        )?;
        let split = |i: usize| -> Result<Tensor> {
            qkv.narrow(2, i * e, e)?
                .reshape((b, n, h, d))?
                .transpose(1, 2)?
                .contiguous()
        };
        let (q, k, v) = (split(0)?, split(1)?, split(2)?);
        let att = (q.matmul(&k.t()?)? / (d as f64).sqrt())?;
        let att = candle_nn::ops::softmax(&att, D::Minus1)?;
        let o = att.matmul(&v)?.transpose(1, 2)?.reshape((b, n, e))?;
        let o = dense(&self.out, &o)?;
        layer_norm(&(x + o)?, &self.ln_w, &self.ln_b)
    }
}

/// The latent path: an MLP per point, mean over points, then the Gaussian.
pub(crate) struct LatentEncoder {
    pub(crate) mlp: Mlp,
    pub(crate) penultimate: Linear,
    pub(crate) mu: Linear,
    pub(crate) log_sigma: Linear,
}

pub struct AttNp {
    pub config: NpConfig,
    /// Whether the decoder takes a control prior (PI-AttNP).
    pub with_prior: bool,
    pub(crate) vel: Mlp,
    pub(crate) combined: Mlp,
    pub(crate) self_attn: SelfAttention,
    pub(crate) query: Linear,
    pub(crate) latent: LatentEncoder,
    pub(crate) decoder: Mlp,
}

/// The latent Gaussian, `[B, R]` each.
pub struct Latent {
    pub mu: Tensor,
    pub sigma: Tensor,
}

/// What one forward pass gives: the predictive Gaussian at each target
/// (`[B, T, 1]` each) and the latent prior from the context.
pub struct NpOutput {
    pub y_mu: Tensor,
    pub y_sigma: Tensor,
    pub prior: Latent,
}

impl AttNp {
    pub fn new(vb: VarBuilder, config: NpConfig, with_prior: bool) -> Result<Self> {
        let c = config;
        let r = c.hidden;
        let x_emb = c.bins + c.vel_embed;
        let lat = vb.pp("latent_encoder");
        Ok(Self {
            config,
            with_prior,
            vel: Mlp::new(vb.pp("vel_encoder"), 2, c.vel_hidden, c.vel_embed)?,
            combined: Mlp::new(vb.pp("combined_encoder"), 1 + x_emb, r, r)?,
            self_attn: SelfAttention::new(vb.pp("self_attn"), r, c.heads)?,
            query: linear(x_emb, r, vb.pp("query_proj"))?,
            latent: LatentEncoder {
                mlp: Mlp::new(lat.clone(), 1 + x_emb, r, r)?,
                penultimate: linear(r, r, lat.pp("penultimate_layer"))?,
                mu: linear(r, r, lat.pp("mu_layer"))?,
                log_sigma: linear(r, r, lat.pp("log_sigma_layer"))?,
            },
            decoder: Mlp::new(
                vb.pp("decoder"),
                2 * r + x_emb + usize::from(with_prior),
                r,
                2,
            )?,
        })
    }

    /// `[bins, v, omega]` -> `[bins, vel_emb]`.
    fn embed(&self, x: &Tensor) -> Result<Tensor> {
        let bins = self.config.bins;
        let gap = x.narrow(D::Minus1, 0, bins)?;
        let vel = (x.narrow(D::Minus1, bins, 2)? / self.config.vel_max)?;
        Tensor::cat(&[gap, self.vel.forward(&vel)?], D::Minus1)
    }

    fn latent(&self, x_emb: &Tensor, y: &Tensor) -> Result<Latent> {
        let h = self
            .latent
            .mlp
            .forward(&Tensor::cat(&[y, x_emb], D::Minus1)?)?;
        let h = dense(&self.latent.penultimate, &h.mean(1)?)?;
        let mu = dense(&self.latent.mu, &h)?;
        let s = candle_nn::ops::sigmoid(&dense(&self.latent.log_sigma, &h)?)?;
        Ok(Latent {
            mu,
            sigma: ((s * 0.9)? + 0.1)?,
        })
    }

    /// The latent prior from a context alone (`[B, C, 258]`, `[B, C, 1]`).
    pub fn prior(&self, context_x: &Tensor, context_y: &Tensor) -> Result<Latent> {
        self.latent(&self.embed(context_x)?, context_y)
    }

    /// One pass. `z`: a latent sample `[B, R]`, or None for the prior mean.
    /// `control_prior` `[B, T, 1]` is required for the PI-AttNP.
    pub fn forward(
        &self,
        context_x: &Tensor,
        context_y: &Tensor,
        target_x: &Tensor,
        control_prior: Option<&Tensor>,
        z: Option<&Tensor>,
    ) -> Result<NpOutput> {
        let cx = self.embed(context_x)?;
        let tx = self.embed(target_x)?;
        let prior = self.latent(&cx, context_y)?;
        let (_, t, _) = tx.dims3()?;
        let z = z.unwrap_or(&prior.mu);
        let (b, r) = z.dims2()?;
        let z = z.unsqueeze(1)?.broadcast_as((b, t, r))?;
        let rep = self
            .combined
            .forward(&Tensor::cat(&[context_y, &cx], D::Minus1)?)?;
        let rep = self.self_attn.forward(&rep)?;
        let det = if rep.dim(1)? == 1 {
            // One context point: its attention weight is exactly 1.
            rep.broadcast_as((b, t, rep.dim(2)?))?
        } else {
            let q = dense(&self.query, &tx)?;
            let scores = (q.matmul(&rep.t()?)? / (self.config.hidden as f64).sqrt())?;
            let w = candle_nn::ops::softmax(&scores, D::Minus1)?;
            w.matmul(&rep)?
        };
        let mut parts = vec![det, z, tx];
        if self.with_prior {
            let p = control_prior.ok_or_else(|| {
                candle_core::Error::Msg("the PI-AttNP needs a control prior".into())
            })?;
            parts.push(p.clone());
        }
        let out = self
            .decoder
            .forward(&Tensor::cat(&parts, D::Minus1)?.contiguous()?)?;
        let y_mu = out.narrow(D::Minus1, 0, 1)?;
        let y_sigma = ((softplus(&out.narrow(D::Minus1, 1, 1)?)? * 0.9)? + 0.1)?;
        Ok(NpOutput {
            y_mu,
            y_sigma,
            prior,
        })
    }

    /// The posterior from the targets with their labels.
    pub fn posterior(&self, target_x: &Tensor, target_y: &Tensor) -> Result<Latent> {
        self.latent(&self.embed(target_x)?, target_y)
    }
}
