//! Batch-1 inference plans compiled from the candle models, for the agents'
//! per-tick compute.
//!
//! candle pays an allocation and a dispatch per tensor op, about 1.5 us each
//! at batch 1: some 127 us a PI-AttNP tick, against a 50 us budget. These
//! plans copy the same weights into plain row-major buffers and evaluate the
//! same equations with fused loops (AVX2+FMA when the CPU has it). They
//! are specialised to what the agents run, which makes parts of the network
//! drop out exactly:
//! - one context point (N_C = 1): a softmax over one score is exactly 1, so
//!   self-attention is `out_proj(v_proj(r))` and the cross-attention's
//!   output is the self-attended context itself (`query_proj` and the q, k
//!   projections do not change the result);
//! - only the target at step k is decoded (each target decodes on its own).
//!
//! The parity tests check every plan against the candle forward and the
//! published outputs to 1e-5.

use super::attnp::AttNp;
use super::layers::Linear;
use super::layers::Mlp;
use super::prior::PriorMlp;
use super::resmlp::ResMlp;
use anyhow::Result;
use candle_core::Tensor;

/// A dense layer `y = W x + b`, W row-major `[out][in]`.
#[derive(Clone)]
struct Dense {
    w: Vec<f32>,
    b: Vec<f32>,
    inputs: usize,
}

fn tensor_vec(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.flatten_all()?.to_vec1()?)
}

impl Dense {
    fn from(l: &Linear) -> Result<Self> {
        let inputs = l.w.dims2()?.0;
        Ok(Self {
            w: tensor_vec(&l.w.t()?.contiguous()?)?,
            b: tensor_vec(&l.b)?,
            inputs,
        })
    }
    /// Outputs `r0..r1` of a stacked weight (e.g. v of torch's in_proj).
    fn rows(w: &Tensor, b: &Tensor, r0: usize, r1: usize) -> Result<Self> {
        Self::from(&Linear {
            w: w.narrow(1, r0, r1 - r0)?,
            b: b.narrow(0, r0, r1 - r0)?,
        })
    }
    fn outputs(&self) -> usize {
        self.b.len()
    }
    /// The layer's inputs `c0..c1` alone: `W[:, c0..c1]`, its bias kept or zero.
    fn columns(&self, c0: usize, c1: usize, bias: bool) -> Self {
        let w = (0..self.outputs())
            .flat_map(|o| {
                self.w[o * self.inputs + c0..o * self.inputs + c1]
                    .iter()
                    .copied()
            })
            .collect();
        Self {
            w,
            b: if bias {
                self.b.clone()
            } else {
                vec![0.0; self.outputs()]
            },
            inputs: c1 - c0,
        }
    }
    fn apply(&self, x: &[f32], y: &mut Vec<f32>) {
        debug_assert_eq!(x.len(), self.inputs);
        y.clear();
        y.resize(self.outputs(), 0.0);
        matvec(&self.w, &self.b, x, y);
    }
}

fn matvec(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            unsafe { matvec_fma(w, b, x, y) };
            return;
        }
    }
    matvec_portable(w, b, x, y)
}

#[inline(always)]
fn dot<const FMA: bool>(a: &[f32], x: &[f32]) -> f32 {
    let mut acc = [0f32; 16];
    let ca = a.chunks_exact(16);
    let cx = x.chunks_exact(16);
    let (ra, rx) = (ca.remainder(), cx.remainder());
    for (p, q) in ca.zip(cx) {
        for j in 0..16 {
            acc[j] = if FMA {
                p[j].mul_add(q[j], acc[j])
            } else {
                acc[j] + p[j] * q[j]
            };
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (p, q) in ra.iter().zip(rx) {
        s += p * q;
    }
    s
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn matvec_fma(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32]) {
    let n = x.len();
    for (o, yo) in y.iter_mut().enumerate() {
        *yo = b[o] + dot::<true>(&w[o * n..(o + 1) * n], x);
    }
}

fn matvec_portable(w: &[f32], b: &[f32], x: &[f32], y: &mut [f32]) {
    let n = x.len();
    for (o, yo) in y.iter_mut().enumerate() {
        *yo = b[o] + dot::<false>(&w[o * n..(o + 1) * n], x);
    }
}

#[derive(Clone)]
struct Norm {
    w: Vec<f32>,
    b: Vec<f32>,
}

impl Norm {
    fn from((w, b): &(Tensor, Tensor)) -> Result<Self> {
        Ok(Self {
            w: tensor_vec(w)?,
            b: tensor_vec(b)?,
        })
    }
    /// In place, eps 1e-5, as torch (biased variance).
    fn apply(&self, x: &mut [f32]) {
        let n = x.len() as f32;
        let mean = x.iter().sum::<f32>() / n;
        let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
        let inv = 1.0 / (var + 1e-5).sqrt();
        for ((v, w), b) in x.iter_mut().zip(&self.w).zip(&self.b) {
            *v = (*v - mean) * inv * w + b;
        }
    }
}

fn relu(x: &mut [f32]) {
    x.iter_mut().for_each(|v| *v = v.max(0.0));
}

fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

#[derive(Clone)]
struct FastMlp(Dense, Dense);

impl FastMlp {
    fn from(m: &Mlp) -> Result<Self> {
        Ok(Self(Dense::from(&m.to_hidden)?, Dense::from(&m.out)?))
    }
    fn apply(&self, x: &[f32], hidden: &mut Vec<f32>, y: &mut Vec<f32>) {
        self.0.apply(x, hidden);
        relu(hidden);
        self.1.apply(hidden, y);
    }
}

/// Scratch buffers of the plans.
#[derive(Default, Clone)]
struct Scratch {
    a: Vec<f32>,
    b: Vec<f32>,
    c: Vec<f32>,
    h: Vec<f32>,
}

/// `[bins, v, omega]` -> `[bins, vel_emb]` into `out`.
fn embed(vel: &FastMlp, bins: usize, vel_max: f32, x: &[f32], s: &mut Scratch, out: &mut Vec<f32>) {
    let v = [x[bins] / vel_max, x[bins + 1] / vel_max];
    vel.apply(&v, &mut s.h, &mut s.c);
    out.clear();
    out.extend_from_slice(&x[..bins]);
    out.extend_from_slice(&s.c);
}

/// The AttNP / PI-AttNP for one context point and one target.
#[derive(Clone)]
pub struct FastNp {
    bins: usize,
    vel_max: f32,
    with_prior: bool,
    vel: FastMlp,
    combined: FastMlp,
    v_proj: Dense,
    out_proj: Dense,
    ln: Norm,
    latent: FastMlp,
    penultimate: Dense,
    mu: Dense,
    log_sigma: Dense,
    decoder: FastMlp,
    /// The decoder's first layer split by its input `[rep, z, x_emb_t,
    /// prior]`: the parts the context alone decides are computed once the
    /// context is known ([`FastNp::prepare`]).
    dec_rep: Dense,
    dec_z: Dense,
    dec_tx: Dense,
    /// Its column for the control prior (empty without one).
    dec_prior: Vec<f32>,
    s: Scratch,
    cx: Vec<f32>,
    tx: Vec<f32>,
    rep: Vec<f32>,
    z: Vec<f32>,
    ctx: Prepared,
}

/// What [`FastNp::prepare`] computed from one context point.
#[derive(Clone, Default)]
pub struct Prepared {
    /// The latent prior's mean and (when asked) sigma.
    pub mu: Vec<f32>,
    pub sigma: Vec<f32>,
    /// `W_rep rep + b` and `W_z mu` of the decoder's first layer.
    base: Vec<f32>,
    z_mu: Vec<f32>,
}

/// The latent prior's mean and std, for sampling.
pub struct LatentOut<'a> {
    pub mu: &'a [f32],
    pub sigma: Vec<f32>,
}

impl FastNp {
    pub fn from(np: &AttNp) -> Result<Self> {
        let e = np.config.hidden;
        let x_emb = np.config.bins + np.config.vel_embed;
        let sa = &np.self_attn;
        let dec0 = Dense::from(&np.decoder.to_hidden)?;
        Ok(Self {
            bins: np.config.bins,
            vel_max: np.config.vel_max as f32,
            with_prior: np.with_prior,
            vel: FastMlp::from(&np.vel)?,
            combined: FastMlp::from(&np.combined)?,
            v_proj: Dense::rows(&sa.in_w, &sa.in_b, 2 * e, 3 * e)?,
            out_proj: Dense::from(&sa.out)?,
            ln: Norm::from(&(sa.ln_w.clone(), sa.ln_b.clone()))?,
            latent: FastMlp::from(&np.latent.mlp)?,
            penultimate: Dense::from(&np.latent.penultimate)?,
            mu: Dense::from(&np.latent.mu)?,
            log_sigma: Dense::from(&np.latent.log_sigma)?,
            decoder: FastMlp::from(&np.decoder)?,
            dec_rep: dec0.columns(0, e, true),
            dec_z: dec0.columns(e, 2 * e, false),
            dec_tx: dec0.columns(2 * e, 2 * e + x_emb, false),
            dec_prior: if np.with_prior {
                dec0.columns(2 * e + x_emb, 2 * e + x_emb + 1, false).w
            } else {
                Vec::new()
            },
            s: Scratch::default(),
            cx: Vec::new(),
            tx: Vec::new(),
            rep: Vec::new(),
            z: Vec::new(),
            ctx: Prepared::default(),
        })
    }

    /// Everything of a tick that depends on its context point alone (the
    /// previous tick's input and the steering sent for it): the latent
    /// prior, the deterministic representation, and their part of the
    /// decoder's first layer. An agent computes it once its command is out
    /// ([`crate::runtime::Policy::after_send`]), so that a scan waits only
    /// for [`Self::decode_prepared`].
    pub fn prepare(&mut self, context_x: &[f32], context_y: f32, with_sigma: bool) -> &Prepared {
        let sigma = self.prior(context_x, context_y, with_sigma).sigma;
        self.representation(context_y);
        let mut ctx = std::mem::take(&mut self.ctx);
        ctx.mu.clone_from(&self.z);
        ctx.sigma = sigma;
        self.dec_rep.apply(&self.rep, &mut ctx.base);
        self.dec_z.apply(&ctx.mu, &mut ctx.z_mu);
        self.ctx = ctx;
        &self.ctx
    }

    /// The last [`Self::prepare`]'s latent prior.
    pub fn prepared(&self) -> &Prepared {
        &self.ctx
    }

    /// [`Self::decode`] for the context of the last [`Self::prepare`]:
    /// the target's embedding, its part (and the prior's, and a sampled z's)
    /// of the decoder's first layer, then the rest of the decoder.
    pub fn decode_prepared(
        &mut self,
        target_x: &[f32],
        control_prior: f32,
        z: Option<&[f32]>,
    ) -> (f32, f32) {
        let s = &mut self.s;
        embed(
            &self.vel,
            self.bins,
            self.vel_max,
            target_x,
            s,
            &mut self.tx,
        );
        self.dec_tx.apply(&self.tx, &mut s.h);
        let zpart = match z {
            Some(z) => {
                self.dec_z.apply(z, &mut s.c);
                &s.c
            }
            None => &self.ctx.z_mu,
        };
        for (o, h) in s.h.iter_mut().enumerate() {
            *h += self.ctx.base[o] + zpart[o];
            if let Some(w) = self.dec_prior.get(o) {
                *h += w * control_prior;
            }
        }
        relu(&mut s.h);
        self.decoder.1.apply(&s.h, &mut s.b);
        (s.b[0], 0.1 + 0.9 * softplus(s.b[1]))
    }

    /// The deterministic path: the combined encoder, then self-attention
    /// over the one context point, into `rep`.
    fn representation(&mut self, context_y: f32) {
        let s = &mut self.s;
        s.a.clear();
        s.a.push(context_y);
        s.a.extend_from_slice(&self.cx);
        self.combined.apply(&s.a, &mut s.h, &mut s.b); // r
        self.v_proj.apply(&s.b, &mut s.c);
        self.out_proj.apply(&s.c, &mut self.rep);
        for (o, r) in self.rep.iter_mut().zip(&s.b) {
            *o += r;
        }
        self.ln.apply(&mut self.rep);
    }

    /// The latent prior from the context point `(x, y)`; its mean stays in
    /// the plan for [`FastNp::decode`].
    pub fn prior(&mut self, context_x: &[f32], context_y: f32, with_sigma: bool) -> LatentOut<'_> {
        let s = &mut self.s;
        embed(
            &self.vel,
            self.bins,
            self.vel_max,
            context_x,
            s,
            &mut self.cx,
        );
        // [y, x_emb]
        s.a.clear();
        s.a.push(context_y);
        s.a.extend_from_slice(&self.cx);
        self.latent.apply(&s.a, &mut s.h, &mut s.b); // mean over one point: itself
        self.penultimate.apply(&s.b, &mut s.c);
        self.mu.apply(&s.c, &mut self.z);
        let sigma = if with_sigma {
            self.log_sigma.apply(&s.c, &mut s.b);
            s.b.iter().map(|&v| 0.1 + 0.9 * sigmoid(v)).collect()
        } else {
            Vec::new()
        };
        LatentOut { mu: &self.z, sigma }
    }

    /// The predictive (mean, std) at `target_x` after [`FastNp::prior`] on
    /// the same context; `z` overrides the prior mean.
    pub fn decode(
        &mut self,
        context_y: f32,
        target_x: &[f32],
        control_prior: f32,
        z: Option<&[f32]>,
    ) -> (f32, f32) {
        // Deterministic path: combined encoder, self-attention over one point.
        self.representation(context_y);
        let s = &mut self.s;
        // Decoder on [det, z, x_emb_t, (prior)].
        embed(
            &self.vel,
            self.bins,
            self.vel_max,
            target_x,
            s,
            &mut self.tx,
        );
        s.a.clear();
        s.a.extend_from_slice(&self.rep);
        s.a.extend_from_slice(z.unwrap_or(&self.z));
        s.a.extend_from_slice(&self.tx);
        if self.with_prior {
            s.a.push(control_prior);
        }
        self.decoder.apply(&s.a, &mut s.h, &mut s.b);
        (s.b[0], 0.1 + 0.9 * softplus(s.b[1]))
    }
}

/// The Res-MLP for one input.
#[derive(Clone)]
pub struct FastResMlp {
    bins: usize,
    vel_max: f32,
    max_steer: f32,
    hidden: usize,
    vel: FastMlp,
    input_proj: Dense,
    input_norm: Norm,
    blocks: Vec<(Norm, Dense, Dense)>,
    final_norm: Norm,
    mean: Dense,
    log_std: Dense,
    s: Scratch,
    x: Vec<f32>,
    g: Vec<f32>,
}

fn gelu_erf(x: f32) -> f32 {
    0.5 * x * (1.0 + erf(x / std::f32::consts::SQRT_2))
}

/// erf from the Chebyshev fit of erfc in Numerical Recipes (fractional
/// error < 1.2e-7), evaluated in f64.
pub fn erf(x: f32) -> f32 {
    let x = x as f64;
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let r = t
        * (-z * z - 1.26551223
            + t * (1.00002368
                + t * (0.37409196
                    + t * (0.09678418
                        + t * (-0.18628806
                            + t * (0.27886807
                                + t * (-1.13520398
                                    + t * (1.48851587 + t * (-0.82215223 + t * 0.17087277)))))))))
            .exp();
    (if x >= 0.0 { 1.0 - r } else { r - 1.0 }) as f32
}

impl FastResMlp {
    pub fn from(m: &ResMlp) -> Result<Self> {
        let c = m.config;
        Ok(Self {
            bins: c.bins,
            vel_max: c.vel_max as f32,
            max_steer: c.max_steer as f32,
            hidden: c.hidden,
            vel: FastMlp::from(&m.vel)?,
            input_proj: Dense::from(&m.input_proj)?,
            input_norm: Norm::from(&m.input_norm)?,
            blocks: m
                .blocks
                .iter()
                .map(|b| {
                    Ok((
                        Norm::from(&b.norm)?,
                        Dense::from(&b.fc1)?,
                        Dense::from(&b.fc2)?,
                    ))
                })
                .collect::<Result<_>>()?,
            final_norm: Norm::from(&m.final_norm)?,
            mean: Dense::from(&m.mean_head)?,
            log_std: Dense::from(&m.log_std_head)?,
            s: Scratch::default(),
            x: Vec::new(),
            g: Vec::new(),
        })
    }

    /// (mean, std) for `[bins, v, omega]`.
    pub fn predict(&mut self, x: &[f32]) -> (f32, f32) {
        let s = &mut self.s;
        let mut emb = std::mem::take(&mut s.a);
        embed(&self.vel, self.bins, self.vel_max, x, s, &mut emb);
        self.input_proj.apply(&emb, &mut self.x);
        s.a = emb;
        self.input_norm.apply(&mut self.x);
        let h = self.hidden;
        for (norm, fc1, fc2) in &self.blocks {
            s.b.clone_from(&self.x);
            norm.apply(&mut s.b);
            fc1.apply(&s.b, &mut s.c);
            self.g.clear();
            self.g.extend((0..h).map(|i| s.c[i] * gelu_erf(s.c[h + i])));
            fc2.apply(&self.g, &mut s.b);
            for (o, d) in self.x.iter_mut().zip(&s.b) {
                *o += 0.1 * d;
            }
        }
        self.final_norm.apply(&mut self.x);
        self.mean.apply(&self.x, &mut s.b);
        let mu = s.b[0].tanh() * self.max_steer;
        self.log_std.apply(&self.x, &mut s.b);
        let std = (softplus(s.b[0]) + 0.001).clamp(0.001, 0.5);
        (mu, std)
    }
}

/// The learned prior MLP.
#[derive(Clone)]
pub struct FastPrior {
    layers: Vec<(Dense, Norm)>,
    head: Dense,
    max_steer: f32,
    s: Scratch,
}

impl FastPrior {
    pub fn from(p: &PriorMlp) -> Result<Self> {
        Ok(Self {
            layers: p
                .layers
                .iter()
                .map(|(fc, n)| Ok((Dense::from(fc)?, Norm::from(n)?)))
                .collect::<Result<_>>()?,
            head: Dense::from(&p.head)?,
            max_steer: p.config.max_steer as f32,
            s: Scratch::default(),
        })
    }

    pub fn predict(&mut self, input: &[f32; 4]) -> f32 {
        let s = &mut self.s;
        s.a.clear();
        s.a.extend_from_slice(input);
        for (fc, norm) in &self.layers {
            fc.apply(&s.a, &mut s.b);
            norm.apply(&mut s.b);
            relu(&mut s.b);
            std::mem::swap(&mut s.a, &mut s.b);
        }
        self.head.apply(&s.a, &mut s.b);
        s.b[0].tanh() * self.max_steer
    }
}
