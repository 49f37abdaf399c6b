//! The AttNP / PI-AttNP training step written out by hand: the ELBO of
//! [`crate::train`] (one context point, two targets), its gradient by
//! reverse-mode differentiation, and Adam, over flat `f32` buffers and
//! `gemm`'s matrix products.
//!
//! ```text
//! e_j   = V2 relu(V1 [v, omega]_j / 5)                 j = 0 (k-1), 1 (k)
//! u_j   = [y_j, bins_j, e_j]
//! h_j   = L2 relu(L1 u_j)                              latent MLP, per point
//! post  = Gauss(mean(h_0, h_1)),  prior = Gauss(h_0)   the context is target 0
//! Gauss(h): g = P h;  mu = M g;  sigma = 0.1 + 0.9 sigmoid(S g)
//! det   = LN(r + O (Vv r)),  r = C2 relu(C1 u_0)        self-attention over one
//!                                                      point: out_proj(v_proj(r))
//! z     = mu_post + sigma_post * eps
//! o_j   = D2 relu(D1 [det, z, bins_j, e_j, (prior_j)])
//! mu_j  = o_j0,  s_j = 0.1 + 0.9 softplus(o_j1)
//! loss  = -1/(2B) sum_bj log N(y_j | mu_j, s_j) + 1/B sum_b KL(post || prior)
//! ```
//!
//! Why by hand: candle pays an allocation, a dispatch and often a strided
//! copy per tensor op, forward and backward, and accumulates gradients with
//! fresh tensors; at batch 100 that is three quarters of a step, the
//! matrix products a quarter. Written out, the step is its products (about
//! 100 M multiply-adds) plus a few linear passes, and the structure of the
//! one-point context makes work drop out exactly: the context's latent MLP
//! is target 0's (computed once), `det` and `z` are the same for both
//! targets (their part of the decoder's first layer is computed once a
//! sample), and no gradient is formed for the data inputs (only the 32
//! columns of the velocity embedding). Attention's q and k projections and
//! `query_proj` get no gradient, as in candle (a softmax over one key is 1).
//!
//! The candle model ([`agents::models::attnp::AttNp`]) stays the definition: the
//! tests compare this loss and every gradient with candle's autograd, and
//! the weights are written back into the model's variables before anything
//! reads them (`dense::Params::write_back`, from [`crate::train::Trainer::model`]).

// Index loops over rows and columns read as the equations do.
#![allow(clippy::needless_range_loop)]

use crate::dense::{
    dense_spec, forward, gemm, input_grad, norm_backward, norm_forward, norm_spec, read_var, relu,
    relu_back, sigmoid, sized, softplus, weight_grad, Adam, Layer, Params, Source, Spec,
    HALF_LOG_2PI,
};
use crate::metrics::Metrics;
use agents::models::{Model, Net};
use anyhow::Result;

/// The parameters, gradients, moments and every activation of a step.
pub struct NpStep {
    p: Params,
    bins: usize,
    vel_max: f32,
    with_prior: bool,
    r: usize,
    a: Acts,
}

/// The layers by role (indices into `layers`).
#[derive(Debug, Clone, Copy)]
struct Roles {
    vel1: Layer,
    vel2: Layer,
    comb1: Layer,
    comb2: Layer,
    val: Layer,
    out: Layer,
    /// LayerNorm: weight at `w`, bias at `b`, `i = o = r`.
    ln: Layer,
    lat1: Layer,
    lat2: Layer,
    pen: Layer,
    mu: Layer,
    ls: Layer,
    dec1: Layer,
    dec2: Layer,
}

/// Activations (forward) and their gradients (backward), resized per batch.
#[derive(Default)]
struct Acts {
    batch: usize,
    vin: Vec<f32>,
    vh: Vec<f32>,
    e: Vec<f32>,
    /// `[y, bins, e]` per point (2B rows): the latent MLP's input, and the
    /// combined encoder's for the even rows (the context).
    u: Vec<f32>,
    lh: Vec<f32>,
    h: Vec<f32>,
    /// Rows 0..B the posterior's mean of h, B..2B the prior's h_0.
    hm: Vec<f32>,
    g: Vec<f32>,
    mu: Vec<f32>,
    la: Vec<f32>,
    sig: Vec<f32>,
    ch: Vec<f32>,
    rep: Vec<f32>,
    val: Vec<f32>,
    xsum: Vec<f32>,
    xhat: Vec<f32>,
    rstd: Vec<f32>,
    /// `[det, z]` per sample.
    dz: Vec<f32>,
    s: Vec<f32>,
    /// `[bins, e, (prior)]` per point.
    din: Vec<f32>,
    dh: Vec<f32>,
    o: Vec<f32>,
    y: Vec<f32>,
    eps: Vec<f32>,
    // Gradients.
    g_o: Vec<f32>,
    g_dh: Vec<f32>,
    g_s: Vec<f32>,
    g_dz: Vec<f32>,
    g_e: Vec<f32>,
    g_e2: Vec<f32>,
    g_mu: Vec<f32>,
    g_la: Vec<f32>,
    g_g: Vec<f32>,
    g_hm: Vec<f32>,
    g_h: Vec<f32>,
    g_lh: Vec<f32>,
    g_x: Vec<f32>,
    g_val: Vec<f32>,
    g_rep: Vec<f32>,
    g_ch: Vec<f32>,
    g_vh: Vec<f32>,
}

impl NpStep {
    /// The step for an NP model (None for the other kinds).
    pub fn new(model: &Model, adam: Adam) -> Result<Option<Self>> {
        let Net::Np(np) = &model.net else {
            return Ok(None);
        };
        let c = np.config;
        let (r, bins, ve) = (c.hidden, c.bins, c.vel_embed);
        let xin = 1 + bins + ve;
        let prior = usize::from(np.with_prior);
        let dense = |name: &str, i: usize, o: usize| dense_spec(model, name, i, o);
        let value = || -> Result<Spec> {
            let (w, b) = (
                read_var(model, "self_attn.attn.in_proj_weight")?,
                read_var(model, "self_attn.attn.in_proj_bias")?,
            );
            anyhow::ensure!(
                w.len() == r * 3 * r && b.len() == 3 * r,
                "in_proj: not [r, 3r]"
            );
            let wv = (0..r)
                .flat_map(|i| w[i * 3 * r + 2 * r..(i + 1) * 3 * r].iter().copied())
                .collect();
            let src = Source::InProjValue {
                weight: "self_attn.attn.in_proj_weight".into(),
                bias: "self_attn.attn.in_proj_bias".into(),
            };
            Ok((src, r, r, wv, b[2 * r..].to_vec()))
        };
        // In the order of [`Roles`].
        let specs = vec![
            dense("vel_encoder.to_hidden", 2, c.vel_hidden)?,
            dense("vel_encoder.out", c.vel_hidden, ve)?,
            dense("combined_encoder.to_hidden", xin, r)?,
            dense("combined_encoder.out", r, r)?,
            value()?,
            dense("self_attn.attn.out_proj", r, r)?,
            norm_spec(model, "self_attn.ln", r)?,
            dense("latent_encoder.to_hidden", xin, r)?,
            dense("latent_encoder.out", r, r)?,
            dense("latent_encoder.penultimate_layer", r, r)?,
            dense("latent_encoder.mu_layer", r, r)?,
            dense("latent_encoder.log_sigma_layer", r, r)?,
            dense("decoder.to_hidden", 2 * r + bins + ve + prior, r)?,
            dense("decoder.out", r, 2)?,
        ];
        Ok(Some(Self {
            p: Params::new(specs, adam)?,
            bins,
            vel_max: c.vel_max as f32,
            with_prior: np.with_prior,
            r,
            a: Acts::default(),
        }))
    }

    fn roles(&self) -> Roles {
        let l = |k: usize| self.p.layer(k);
        Roles {
            vel1: l(0),
            vel2: l(1),
            comb1: l(2),
            comb2: l(3),
            val: l(4),
            out: l(5),
            ln: l(6),
            lat1: l(7),
            lat2: l(8),
            pen: l(9),
            mu: l(10),
            ls: l(11),
            dec1: l(12),
            dec2: l(13),
        }
    }

    /// The forward pass on a batch: `x` the 2B points' rows (`[bins, v,
    /// omega]`, sample b's k-1 then k), `y` their steering, `prior` their
    /// control prior (PI-AttNP), `eps` the B x R standard normal draws of z.
    pub fn forward(
        &mut self,
        x: &[f32],
        y: &[f32],
        prior: Option<&[f32]>,
        eps: &[f32],
    ) -> Result<Metrics> {
        let (r, bins) = (self.r, self.bins);
        let w = bins + 2;
        let n = y.len();
        anyhow::ensure!(n.is_multiple_of(2) && n > 0, "a batch is pairs of points");
        let b = n / 2;
        anyhow::ensure!(x.len() == n * w, "{} values for {n} rows of {w}", x.len());
        anyhow::ensure!(eps.len() == b * r, "{} draws for {b} x {r}", eps.len());
        anyhow::ensure!(
            prior.is_some() == self.with_prior && prior.is_none_or(|p| p.len() == n),
            "the control prior: one value a point for the PI-AttNP, none for the AttNP"
        );
        let ro = self.roles();
        let th = &self.p.theta;
        let a = &mut self.a;
        a.batch = b;
        let ve = ro.vel2.o;
        let xin = 1 + bins + ve;
        let dn = bins + ve + usize::from(self.with_prior);
        sized(&mut a.vin, n * 2);
        for (k, v) in a.vin.chunks_exact_mut(2).enumerate() {
            v[0] = x[k * w + bins] / self.vel_max;
            v[1] = x[k * w + bins + 1] / self.vel_max;
        }
        sized(&mut a.vh, n * ro.vel1.o);
        forward(ro.vel1, th, n, &a.vin, 2, &mut a.vh);
        relu(&mut a.vh);
        sized(&mut a.e, n * ve);
        forward(ro.vel2, th, n, &a.vh, ro.vel1.o, &mut a.e);
        sized(&mut a.u, n * xin);
        sized(&mut a.din, n * dn);
        for k in 0..n {
            let (u, d) = (
                &mut a.u[k * xin..(k + 1) * xin],
                &mut a.din[k * dn..(k + 1) * dn],
            );
            u[0] = y[k];
            u[1..1 + bins].copy_from_slice(&x[k * w..k * w + bins]);
            u[1 + bins..].copy_from_slice(&a.e[k * ve..(k + 1) * ve]);
            d[..bins + ve].copy_from_slice(&u[1..]);
            if let Some(p) = prior {
                d[bins + ve] = p[k];
            }
        }
        // The latent path: both points once; the prior is point 0's.
        sized(&mut a.lh, n * r);
        forward(ro.lat1, th, n, &a.u, xin, &mut a.lh);
        relu(&mut a.lh);
        sized(&mut a.h, n * r);
        forward(ro.lat2, th, n, &a.lh, r, &mut a.h);
        sized(&mut a.hm, 2 * b * r);
        for s in 0..b {
            for c in 0..r {
                let (h0, h1) = (a.h[2 * s * r + c], a.h[(2 * s + 1) * r + c]);
                a.hm[s * r + c] = (h0 + h1) / 2.0;
                a.hm[(b + s) * r + c] = h0;
            }
        }
        for v in [&mut a.g, &mut a.mu, &mut a.la, &mut a.sig] {
            sized(v, 2 * b * r);
        }
        forward(ro.pen, th, 2 * b, &a.hm, r, &mut a.g);
        forward(ro.mu, th, 2 * b, &a.g, r, &mut a.mu);
        forward(ro.ls, th, 2 * b, &a.g, r, &mut a.la);
        for (s, l) in a.sig.iter_mut().zip(&a.la) {
            *s = 0.1 + 0.9 * sigmoid(*l);
        }
        // The deterministic path on the context (the even rows of u).
        sized(&mut a.ch, b * r);
        forward(ro.comb1, th, b, &a.u, 2 * xin, &mut a.ch);
        relu(&mut a.ch);
        sized(&mut a.rep, b * r);
        forward(ro.comb2, th, b, &a.ch, r, &mut a.rep);
        sized(&mut a.val, b * r);
        forward(ro.val, th, b, &a.rep, r, &mut a.val);
        // x = rep + out_proj(v); det = LN(x) into [det, z].
        sized(&mut a.xsum, b * r);
        forward(ro.out, th, b, &a.val, r, &mut a.xsum);
        for (x, p) in a.xsum.iter_mut().zip(&a.rep) {
            *x += p;
        }
        sized(&mut a.dz, b * 2 * r);
        norm_forward(
            ro.ln,
            th,
            b,
            (&a.xsum, r),
            &mut a.xhat,
            &mut a.rstd,
            (&mut a.dz, 2 * r),
        );
        for s in 0..b {
            for c in 0..r {
                a.dz[s * 2 * r + r + c] = a.mu[s * r + c] + a.sig[s * r + c] * eps[s * r + c];
            }
        }
        a.eps.clear();
        a.eps.extend_from_slice(eps);
        // The decoder: [det, z] once a sample, the rest per point.
        let d1 = ro.dec1;
        let shared = Layer {
            w: d1.w,
            b: d1.b,
            i: 2 * r,
            o: d1.o,
        };
        sized(&mut a.s, b * r);
        forward(shared, th, b, &a.dz, 2 * r, &mut a.s);
        let own = Layer {
            w: d1.w + 2 * r * d1.o,
            b: d1.b,
            i: dn,
            o: d1.o,
        };
        sized(&mut a.dh, n * r);
        gemm(
            n,
            dn,
            r,
            &mut a.dh,
            r,
            false,
            (&a.din, dn, 1),
            (&th[own.w..own.w + dn * r], r, 1),
        );
        for k in 0..n {
            let row = &mut a.dh[k * r..(k + 1) * r];
            for (v, s) in row.iter_mut().zip(&a.s[(k / 2) * r..(k / 2 + 1) * r]) {
                *v = (*v + s).max(0.0);
            }
        }
        sized(&mut a.o, n * 2);
        forward(ro.dec2, th, n, &a.dh, r, &mut a.o);
        a.y.clear();
        a.y.extend_from_slice(y);
        // The loss and the metrics at target k.
        let (mut lp_sum, mut mae, mut nll) = (0f64, 0f64, 0f64);
        for k in 0..n {
            let (m, s) = (a.o[2 * k], 0.1 + 0.9 * softplus(a.o[2 * k + 1]));
            let z = (y[k] - m) / s;
            let lp = -0.5 * z * z - s.ln() - HALF_LOG_2PI;
            lp_sum += lp as f64;
            if k % 2 == 1 {
                mae += (y[k] - m).abs() as f64;
                nll -= lp as f64;
            }
        }
        let mut kl = 0f64;
        for s in 0..b {
            for c in 0..r {
                let (mq, sq) = (a.mu[s * r + c], a.sig[s * r + c]);
                let (mp, sp) = (a.mu[(b + s) * r + c], a.sig[(b + s) * r + c]);
                let rho = sq / sp;
                let d = (mq - mp) / sp;
                kl += (0.5 * (rho * rho + d * d - 1.0 - 2.0 * (sq.ln() - sp.ln()))) as f64;
            }
        }
        let bf = b as f64;
        Ok(Metrics {
            loss: -lp_sum / (2.0 * bf) + kl / bf,
            mae: mae / bf,
            nll: nll / bf,
        })
    }

    /// The gradient of the last forward pass's loss into `grad`.
    pub fn backward(&mut self) {
        let (r, bins) = (self.r, self.bins);
        let ro = self.roles();
        let th = &self.p.theta;
        let g = &mut self.p.grad;
        let a = &mut self.a;
        let b = a.batch;
        let n = 2 * b;
        let ve = ro.vel2.o;
        let xin = 1 + bins + ve;
        let dn = bins + ve + usize::from(self.with_prior);
        let inv2b = 1.0 / (2.0 * b as f32);
        let invb = 1.0 / b as f32;
        // d loss / d decoder output.
        sized(&mut a.g_o, n * 2);
        for k in 0..n {
            let (m, o1) = (a.o[2 * k], a.o[2 * k + 1]);
            let s = 0.1 + 0.9 * softplus(o1);
            let u = (a.y[k] - m) / s;
            a.g_o[2 * k] = -inv2b * u / s;
            a.g_o[2 * k + 1] = -inv2b * (u * u - 1.0) / s * 0.9 * sigmoid(o1);
        }
        weight_grad(ro.dec2, g, n, &a.dh, r, &a.g_o);
        sized(&mut a.g_dh, n * r);
        input_grad(ro.dec2, th, n, &a.g_o, (0, r), &mut a.g_dh, r, false);
        relu_back(&a.dh, &mut a.g_dh);
        // The decoder's first layer: its own rows per point, [det, z] per sample.
        let d1 = ro.dec1;
        {
            let (gw, _) = g.split_at_mut(d1.b);
            gemm(
                dn,
                n,
                r,
                &mut gw[d1.w + 2 * r * r..],
                r,
                false,
                (&a.din, 1, dn),
                (&a.g_dh, r, 1),
            );
        }
        sized(&mut a.g_s, b * r);
        for k in 0..n {
            for c in 0..r {
                a.g_s[(k / 2) * r + c] += a.g_dh[k * r + c];
            }
        }
        {
            let (gw, gb) = g.split_at_mut(d1.b);
            gemm(
                2 * r,
                b,
                r,
                &mut gw[d1.w..d1.w + 2 * r * r],
                r,
                false,
                (&a.dz, 1, 2 * r),
                (&a.g_s, r, 1),
            );
            gb[..r].fill(0.0);
            for row in a.g_s.chunks_exact(r) {
                for (s, v) in gb[..r].iter_mut().zip(row) {
                    *s += v;
                }
            }
        }
        sized(&mut a.g_dz, b * 2 * r);
        input_grad(d1, th, b, &a.g_s, (0, 2 * r), &mut a.g_dz, 2 * r, false);
        // The velocity embedding's gradient from the decoder, per point.
        sized(&mut a.g_e, n * ve);
        input_grad(
            d1,
            th,
            n,
            &a.g_dh,
            (2 * r + bins, 2 * r + bins + ve),
            &mut a.g_e,
            ve,
            false,
        );
        // The latent Gaussians: KL, then z = mu + sigma eps (posterior).
        sized(&mut a.g_mu, 2 * b * r);
        sized(&mut a.g_la, 2 * b * r);
        for s in 0..b {
            for c in 0..r {
                let (q, p) = (s * r + c, (b + s) * r + c);
                let (mq, sq, mp, sp) = (a.mu[q], a.sig[q], a.mu[p], a.sig[p]);
                let rho = sq / sp;
                let d = (mq - mp) / sp;
                let dz = a.g_dz[s * 2 * r + r + c];
                a.g_mu[q] = invb * d / sp + dz;
                a.g_mu[p] = -invb * d / sp;
                let g_sq = invb * (rho / sp - 1.0 / sq) + dz * a.eps[q];
                let g_sp = invb * (1.0 - rho * rho - d * d) / sp;
                // sigma = 0.1 + 0.9 sigmoid(la): d sigma / d la = 0.9 s (1 - s).
                let (sgq, sgp) = (sigmoid(a.la[q]), sigmoid(a.la[p]));
                a.g_la[q] = g_sq * 0.9 * sgq * (1.0 - sgq);
                a.g_la[p] = g_sp * 0.9 * sgp * (1.0 - sgp);
            }
        }
        weight_grad(ro.mu, g, 2 * b, &a.g, r, &a.g_mu);
        weight_grad(ro.ls, g, 2 * b, &a.g, r, &a.g_la);
        sized(&mut a.g_g, 2 * b * r);
        input_grad(ro.mu, th, 2 * b, &a.g_mu, (0, r), &mut a.g_g, r, false);
        input_grad(ro.ls, th, 2 * b, &a.g_la, (0, r), &mut a.g_g, r, true);
        weight_grad(ro.pen, g, 2 * b, &a.hm, r, &a.g_g);
        sized(&mut a.g_hm, 2 * b * r);
        input_grad(ro.pen, th, 2 * b, &a.g_g, (0, r), &mut a.g_hm, r, false);
        sized(&mut a.g_h, n * r);
        for s in 0..b {
            for c in 0..r {
                let (post, prior) = (a.g_hm[s * r + c], a.g_hm[(b + s) * r + c]);
                a.g_h[2 * s * r + c] = post / 2.0 + prior;
                a.g_h[(2 * s + 1) * r + c] = post / 2.0;
            }
        }
        weight_grad(ro.lat2, g, n, &a.lh, r, &a.g_h);
        sized(&mut a.g_lh, n * r);
        input_grad(ro.lat2, th, n, &a.g_h, (0, r), &mut a.g_lh, r, false);
        relu_back(&a.lh, &mut a.g_lh);
        weight_grad(ro.lat1, g, n, &a.u, xin, &a.g_lh);
        input_grad(
            ro.lat1,
            th,
            n,
            &a.g_lh,
            (1 + bins, xin),
            &mut a.g_e,
            ve,
            true,
        );
        // The deterministic path: LayerNorm, out_proj, v_proj, combined.
        sized(&mut a.g_x, b * r);
        norm_backward(
            ro.ln,
            th,
            g,
            b,
            (&a.xhat, &a.rstd),
            (&a.g_dz, 2 * r),
            &mut a.g_x,
            false,
        );
        weight_grad(ro.out, g, b, &a.val, r, &a.g_x);
        sized(&mut a.g_val, b * r);
        input_grad(ro.out, th, b, &a.g_x, (0, r), &mut a.g_val, r, false);
        weight_grad(ro.val, g, b, &a.rep, r, &a.g_val);
        sized(&mut a.g_rep, b * r);
        a.g_rep.copy_from_slice(&a.g_x);
        input_grad(ro.val, th, b, &a.g_val, (0, r), &mut a.g_rep, r, true);
        weight_grad(ro.comb2, g, b, &a.ch, r, &a.g_rep);
        sized(&mut a.g_ch, b * r);
        input_grad(ro.comb2, th, b, &a.g_rep, (0, r), &mut a.g_ch, r, false);
        relu_back(&a.ch, &mut a.g_ch);
        weight_grad(ro.comb1, g, b, &a.u, 2 * xin, &a.g_ch);
        sized(&mut a.g_e2, b * ve);
        input_grad(
            ro.comb1,
            th,
            b,
            &a.g_ch,
            (1 + bins, xin),
            &mut a.g_e2,
            ve,
            false,
        );
        for s in 0..b {
            for c in 0..ve {
                a.g_e[2 * s * ve + c] += a.g_e2[s * ve + c];
            }
        }
        // The velocity encoder.
        let vh = ro.vel1.o;
        weight_grad(ro.vel2, g, n, &a.vh, vh, &a.g_e);
        sized(&mut a.g_vh, n * vh);
        input_grad(ro.vel2, th, n, &a.g_e, (0, vh), &mut a.g_vh, vh, false);
        relu_back(&a.vh, &mut a.g_vh);
        weight_grad(ro.vel1, g, n, &a.vin, 2, &a.g_vh);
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
