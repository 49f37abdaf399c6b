//! The Res-MLP training step written out by hand: the Gaussian NLL of
//! [`crate::train`], its gradient and Adam, over `dense` (the crate's own
//! dense layers over one flat parameter vector, private).
//!
//! ```text
//! e   = V2 relu(V1 [v, omega] / 5)
//! h0  = LN_in(P [bins, e])
//! h_{k+1} = h_k + 0.1 F2_k (a * gelu(g)),  [a, g] = F1_k LN_k(h_k)   k = 0..4
//! hf  = LN_f(h_4)
//! mu  = tanh(M hf) max_steer,  s = softplus(S hf) + 0.001   (unclamped)
//! loss = -1/B sum_b log N(y_b | mu_b, s_b)
//! gelu(x) = x Phi(x),  gelu'(x) = Phi(x) + x phi(x)         (the erf form)
//! ```
//!
//! Why by hand: the network's products are about 23 M multiply-adds a
//! batch of 100, but candle's ops around them (LayerNorm in eight ops,
//! narrow, the gate) cost four times as much; see [`crate::np_gradient`].
//! The tests compare the loss and every gradient with candle's autograd.

// Index loops over rows and columns read as the equations do.
#![allow(clippy::needless_range_loop)]

use crate::dense::{
    dense_spec, forward, input_grad, norm_backward, norm_forward, norm_spec, relu, relu_back,
    sigmoid, sized, softplus, weight_grad, Adam, Layer, Params, HALF_LOG_2PI,
};
use crate::metrics::Metrics;
use agents::models::fast::erf;
use agents::models::{Model, Net};
use anyhow::Result;

fn phi_cdf(x: f32) -> f32 {
    0.5 * (1.0 + erf(x / std::f32::consts::SQRT_2))
}

/// The activations of one block.
#[derive(Default)]
struct BlockActs {
    xhat: Vec<f32>,
    rstd: Vec<f32>,
    n: Vec<f32>,
    u: Vec<f32>,
    /// Phi(g) of the gate, kept for the backward pass.
    cdf: Vec<f32>,
    gated: Vec<f32>,
}

#[derive(Default)]
struct Acts {
    batch: usize,
    vin: Vec<f32>,
    vh: Vec<f32>,
    emb: Vec<f32>,
    p: Vec<f32>,
    in_xhat: Vec<f32>,
    in_rstd: Vec<f32>,
    /// h_0 .. h_blocks, each B x H.
    h: Vec<Vec<f32>>,
    blocks: Vec<BlockActs>,
    f_xhat: Vec<f32>,
    f_rstd: Vec<f32>,
    hf: Vec<f32>,
    head_m: Vec<f32>,
    head_s: Vec<f32>,
    y: Vec<f32>,
    // Gradients.
    g_head_m: Vec<f32>,
    g_head_s: Vec<f32>,
    g_hf: Vec<f32>,
    g_h: Vec<f32>,
    g_f: Vec<f32>,
    g_gated: Vec<f32>,
    g_u: Vec<f32>,
    g_n: Vec<f32>,
    g_p: Vec<f32>,
    g_e: Vec<f32>,
    g_vh: Vec<f32>,
}

pub struct ResMlpStep {
    p: Params,
    bins: usize,
    hidden: usize,
    blocks: usize,
    vel_max: f32,
    max_steer: f32,
    a: Acts,
}

impl ResMlpStep {
    /// The step for a Res-MLP (None for the other kinds).
    pub fn new(model: &Model, adam: Adam) -> Result<Option<Self>> {
        let Net::ResMlp(m) = &model.net else {
            return Ok(None);
        };
        let c = m.config;
        let h = c.hidden;
        let dense = |name: &str, i: usize, o: usize| dense_spec(model, name, i, o);
        // Layer k: 0, 1 vel; 2 input_proj; 3 input_norm; then 3 a block;
        // then final_norm, mean_head, log_std_head.
        let mut specs = vec![
            dense("vel_encoder.0", 2, c.vel_hidden)?,
            dense("vel_encoder.2", c.vel_hidden, c.vel_embed)?,
            dense("input_proj", c.bins + c.vel_embed, h)?,
            norm_spec(model, "input_norm", h)?,
        ];
        for k in 0..c.blocks {
            specs.push(norm_spec(model, &format!("blocks.{k}.norm"), h)?);
            specs.push(dense(&format!("blocks.{k}.fc1"), h, 2 * h)?);
            specs.push(dense(&format!("blocks.{k}.fc2"), h, h)?);
        }
        specs.push(norm_spec(model, "final_norm", h)?);
        specs.push(dense("mean_head", h, 1)?);
        specs.push(dense("log_std_head", h, 1)?);
        Ok(Some(Self {
            p: Params::new(specs, adam)?,
            bins: c.bins,
            hidden: h,
            blocks: c.blocks,
            vel_max: c.vel_max as f32,
            max_steer: c.max_steer as f32,
            a: Acts::default(),
        }))
    }

    fn block(&self, k: usize) -> (Layer, Layer, Layer) {
        let at = 4 + 3 * k;
        (self.p.layer(at), self.p.layer(at + 1), self.p.layer(at + 2))
    }

    fn tail(&self) -> (Layer, Layer, Layer) {
        let at = 4 + 3 * self.blocks;
        (self.p.layer(at), self.p.layer(at + 1), self.p.layer(at + 2))
    }

    /// The forward pass on rows `x` (`[bins, v, omega]`) with labels `y`.
    pub fn forward(&mut self, x: &[f32], y: &[f32]) -> Result<Metrics> {
        let (bins, hh) = (self.bins, self.hidden);
        let w = bins + 2;
        let n = y.len();
        anyhow::ensure!(
            n > 0 && x.len() == n * w,
            "{} values for {n} rows of {w}",
            x.len()
        );
        let (vel1, vel2, proj, in_norm) = (
            self.p.layer(0),
            self.p.layer(1),
            self.p.layer(2),
            self.p.layer(3),
        );
        let blocks: Vec<_> = (0..self.blocks).map(|k| self.block(k)).collect();
        let (f_norm, mean_head, std_head) = self.tail();
        let th = &self.p.theta;
        let a = &mut self.a;
        a.batch = n;
        let ve = vel2.o;
        sized(&mut a.vin, n * 2);
        for (k, v) in a.vin.chunks_exact_mut(2).enumerate() {
            v[0] = x[k * w + bins] / self.vel_max;
            v[1] = x[k * w + bins + 1] / self.vel_max;
        }
        sized(&mut a.vh, n * vel1.o);
        forward(vel1, th, n, &a.vin, 2, &mut a.vh);
        relu(&mut a.vh);
        let mut e = vec![0.0; n * ve];
        forward(vel2, th, n, &a.vh, vel1.o, &mut e);
        sized(&mut a.emb, n * (bins + ve));
        for k in 0..n {
            let row = &mut a.emb[k * (bins + ve)..(k + 1) * (bins + ve)];
            row[..bins].copy_from_slice(&x[k * w..k * w + bins]);
            row[bins..].copy_from_slice(&e[k * ve..(k + 1) * ve]);
        }
        sized(&mut a.p, n * hh);
        forward(proj, th, n, &a.emb, bins + ve, &mut a.p);
        a.h.resize_with(self.blocks + 1, Vec::new);
        a.blocks.resize_with(self.blocks, BlockActs::default);
        sized(&mut a.h[0], n * hh);
        norm_forward(
            in_norm,
            th,
            n,
            (&a.p, hh),
            &mut a.in_xhat,
            &mut a.in_rstd,
            (&mut a.h[0], hh),
        );
        for (k, &(norm, fc1, fc2)) in blocks.iter().enumerate() {
            let (before, after) = a.h.split_at_mut(k + 1);
            let (hk, next) = (&before[k], &mut after[0]);
            let ba = &mut a.blocks[k];
            sized(&mut ba.n, n * hh);
            norm_forward(
                norm,
                th,
                n,
                (hk, hh),
                &mut ba.xhat,
                &mut ba.rstd,
                (&mut ba.n, hh),
            );
            sized(&mut ba.u, n * 2 * hh);
            forward(fc1, th, n, &ba.n, hh, &mut ba.u);
            sized(&mut ba.gated, n * hh);
            sized(&mut ba.cdf, n * hh);
            for r in 0..n {
                let u = &ba.u[r * 2 * hh..(r + 1) * 2 * hh];
                for c in 0..hh {
                    let g = u[hh + c];
                    let cdf = phi_cdf(g);
                    ba.cdf[r * hh + c] = cdf;
                    ba.gated[r * hh + c] = u[c] * g * cdf;
                }
            }
            sized(next, n * hh);
            forward(fc2, th, n, &ba.gated, hh, next);
            for (v, h) in next.iter_mut().zip(hk) {
                *v = h + 0.1 * *v;
            }
        }
        sized(&mut a.hf, n * hh);
        norm_forward(
            f_norm,
            th,
            n,
            (&a.h[self.blocks], hh),
            &mut a.f_xhat,
            &mut a.f_rstd,
            (&mut a.hf, hh),
        );
        sized(&mut a.head_m, n);
        sized(&mut a.head_s, n);
        forward(mean_head, th, n, &a.hf, hh, &mut a.head_m);
        forward(std_head, th, n, &a.hf, hh, &mut a.head_s);
        a.y.clear();
        a.y.extend_from_slice(y);
        let (mut lp_sum, mut mae) = (0f64, 0f64);
        for k in 0..n {
            let mu = a.head_m[k].tanh() * self.max_steer;
            let s = softplus(a.head_s[k]) + 0.001;
            let z = (y[k] - mu) / s;
            lp_sum += (-0.5 * z * z - s.ln() - HALF_LOG_2PI) as f64;
            mae += (y[k] - mu).abs() as f64;
        }
        let nf = n as f64;
        Ok(Metrics {
            loss: -lp_sum / nf,
            mae: mae / nf,
            nll: -lp_sum / nf,
        })
    }

    /// The gradient of the last forward pass's loss into the parameters'.
    pub fn backward(&mut self) {
        let (bins, hh) = (self.bins, self.hidden);
        let (vel1, vel2, proj, in_norm) = (
            self.p.layer(0),
            self.p.layer(1),
            self.p.layer(2),
            self.p.layer(3),
        );
        let blocks: Vec<_> = (0..self.blocks).map(|k| self.block(k)).collect();
        let (f_norm, mean_head, std_head) = self.tail();
        let th = &self.p.theta;
        let g = &mut self.p.grad;
        let a = &mut self.a;
        let n = a.batch;
        let ve = vel2.o;
        let inv = 1.0 / n as f32;
        sized(&mut a.g_head_m, n);
        sized(&mut a.g_head_s, n);
        for k in 0..n {
            let t = a.head_m[k].tanh();
            let mu = t * self.max_steer;
            let s = softplus(a.head_s[k]) + 0.001;
            let z = (a.y[k] - mu) / s;
            a.g_head_m[k] = -inv * z / s * self.max_steer * (1.0 - t * t);
            a.g_head_s[k] = -inv * (z * z - 1.0) / s * sigmoid(a.head_s[k]);
        }
        weight_grad(mean_head, g, n, &a.hf, hh, &a.g_head_m);
        weight_grad(std_head, g, n, &a.hf, hh, &a.g_head_s);
        sized(&mut a.g_hf, n * hh);
        input_grad(
            mean_head,
            th,
            n,
            &a.g_head_m,
            (0, hh),
            &mut a.g_hf,
            hh,
            false,
        );
        input_grad(std_head, th, n, &a.g_head_s, (0, hh), &mut a.g_hf, hh, true);
        sized(&mut a.g_h, n * hh);
        norm_backward(
            f_norm,
            th,
            g,
            n,
            (&a.f_xhat, &a.f_rstd),
            (&a.g_hf, hh),
            &mut a.g_h,
            false,
        );
        for (k, &(norm, fc1, fc2)) in blocks.iter().enumerate().rev() {
            let ba = &a.blocks[k];
            // h_{k+1} = h_k + 0.1 fc2(gated): g_h carries on to h_k.
            sized(&mut a.g_f, n * hh);
            for (f, h) in a.g_f.iter_mut().zip(&a.g_h) {
                *f = 0.1 * h;
            }
            weight_grad(fc2, g, n, &ba.gated, hh, &a.g_f);
            sized(&mut a.g_gated, n * hh);
            input_grad(fc2, th, n, &a.g_f, (0, hh), &mut a.g_gated, hh, false);
            sized(&mut a.g_u, n * 2 * hh);
            for r in 0..n {
                let u = &ba.u[r * 2 * hh..(r + 1) * 2 * hh];
                let gu = &mut a.g_u[r * 2 * hh..(r + 1) * 2 * hh];
                for c in 0..hh {
                    let (av, gv) = (u[c], u[hh + c]);
                    let cdf = ba.cdf[r * hh + c];
                    let pdf = (-0.5 * gv * gv).exp() * 0.398_942_3;
                    let d = a.g_gated[r * hh + c];
                    gu[c] = d * gv * cdf;
                    gu[hh + c] = d * av * (cdf + gv * pdf);
                }
            }
            weight_grad(fc1, g, n, &ba.n, hh, &a.g_u);
            sized(&mut a.g_n, n * hh);
            input_grad(fc1, th, n, &a.g_u, (0, hh), &mut a.g_n, hh, false);
            norm_backward(
                norm,
                th,
                g,
                n,
                (&ba.xhat, &ba.rstd),
                (&a.g_n, hh),
                &mut a.g_h,
                true,
            );
        }
        sized(&mut a.g_p, n * hh);
        norm_backward(
            in_norm,
            th,
            g,
            n,
            (&a.in_xhat, &a.in_rstd),
            (&a.g_h, hh),
            &mut a.g_p,
            false,
        );
        weight_grad(proj, g, n, &a.emb, bins + ve, &a.g_p);
        sized(&mut a.g_e, n * ve);
        input_grad(
            proj,
            th,
            n,
            &a.g_p,
            (bins, bins + ve),
            &mut a.g_e,
            ve,
            false,
        );
        weight_grad(vel2, g, n, &a.vh, vel1.o, &a.g_e);
        sized(&mut a.g_vh, n * vel1.o);
        input_grad(vel2, th, n, &a.g_e, (0, vel1.o), &mut a.g_vh, vel1.o, false);
        relu_back(&a.vh, &mut a.g_vh);
        weight_grad(vel1, g, n, &a.vin, 2, &a.g_vh);
    }

    /// The parameters, their gradients and Adam.
    pub(crate) fn params(&mut self) -> &mut Params {
        &mut self.p
    }

    /// Each trained variable's gradient (see `dense::Params::gradients`).
    pub fn gradients(&self) -> Vec<(String, Vec<f32>)> {
        self.p.gradients()
    }
}
