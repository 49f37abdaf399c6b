//! Dense layers over one flat parameter vector, for the training steps
//! written out by hand ([`crate::np_gradient`], [`crate::resmlp_gradient`]):
//!
//! ```text
//! forward      Y = X W + b                   W: [in, out], row-major
//! weight_grad  dW = X^T dY,  db = sum_rows dY
//! input_grad   dX[:, c0..c1] = dY W[c0..c1]^T
//! LayerNorm    y = (x - mean) / sqrt(var + 1e-5) w + b   (biased var, as torch)
//!              dx = rstd (dxhat - mean(dxhat) - xhat mean(dxhat xhat)),  dxhat = dy w
//! Adam         m = b1 m + (1 - b1) g;  v = b2 v + (1 - b2) g^2
//!              theta -= lr (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)
//! ```
//!
//! Every product is `gemm`'s (one thread, no copy: transposes are strides).
//! [`Params`] reads the layers' values from a candle model by name and
//! writes them back; Adam is candle's AdamW with weight decay 0, element
//! for element.

// Index loops over rows and columns read as the equations do.
#![allow(clippy::needless_range_loop)]

use agents::models::Model;
use anyhow::{Context, Result};
use candle_core::{Device, Tensor};

/// A dense layer inside the flat parameter vector: weight `[inputs, outputs]`
/// (row-major, as the model keeps it) at `w`, bias `[outputs]` at `b`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Layer {
    pub w: usize,
    pub b: usize,
    pub i: usize,
    pub o: usize,
}

/// Where a layer's values live in the model: a whole `[in, out]` weight, or
/// the value columns `2r..3r` of torch's stacked `in_proj_weight`.
#[derive(Debug, Clone)]
pub(crate) enum Source {
    Whole(String),
    InProjValue { weight: String, bias: String },
    Norm(String),
}

/// A layer as read from the model: where, inputs, outputs, weight, bias.
pub(crate) type Spec = (Source, usize, usize, Vec<f32>, Vec<f32>);

/// `dst (+)= a b`, each matrix given as (slice, row stride, column stride).
#[allow(clippy::too_many_arguments)]
pub(crate) fn gemm(
    m: usize,
    k: usize,
    n: usize,
    dst: &mut [f32],
    dst_rs: usize,
    acc: bool,
    (a, a_rs, a_cs): (&[f32], usize, usize),
    (b, b_rs, b_cs): (&[f32], usize, usize),
) {
    if m == 0 || n == 0 {
        return;
    }
    let last = |rs: usize, cs: usize, r: usize, c: usize| (r - 1) * rs + (c - 1) * cs;
    assert!(dst.len() > last(dst_rs, 1, m, n), "gemm: dst too short");
    if k == 0 {
        if !acc {
            for r in 0..m {
                dst[r * dst_rs..r * dst_rs + n].fill(0.0);
            }
        }
        return;
    }
    assert!(a.len() > last(a_rs, a_cs, m, k), "gemm: lhs too short");
    assert!(b.len() > last(b_rs, b_cs, k, n), "gemm: rhs too short");
    // SAFETY: every element the product touches is inside its slice (the
    // asserts above bound the last one; strides are positive), and `dst`
    // is borrowed mutably, so it aliases neither input.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_rs as isize,
            acc,
            a.as_ptr(),
            a_cs as isize,
            a_rs as isize,
            b.as_ptr(),
            b_cs as isize,
            b_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

/// `y[rows, o] = x[rows, i] w + bias` (x with row stride `x_rs`).
pub(crate) fn forward(l: Layer, th: &[f32], rows: usize, x: &[f32], x_rs: usize, y: &mut [f32]) {
    let (w, b) = (&th[l.w..l.w + l.i * l.o], &th[l.b..l.b + l.o]);
    gemm(rows, l.i, l.o, y, l.o, false, (x, x_rs, 1), (w, l.o, 1));
    for r in y[..rows * l.o].chunks_exact_mut(l.o) {
        for (v, bb) in r.iter_mut().zip(b) {
            *v += bb;
        }
    }
}

/// The layer's weight and bias gradients from its input `x` and the
/// gradient `dy` of its output: `dW = x^T dy`, `db = sum_rows dy`.
pub(crate) fn weight_grad(
    l: Layer,
    g: &mut [f32],
    rows: usize,
    x: &[f32],
    x_rs: usize,
    dy: &[f32],
) {
    // The bias sits right after the weight.
    debug_assert_eq!(l.b, l.w + l.i * l.o);
    let (gw, gb) = g[l.w..l.b + l.o].split_at_mut(l.i * l.o);
    gemm(l.i, rows, l.o, gw, l.o, false, (x, 1, x_rs), (dy, l.o, 1));
    gb.fill(0.0);
    for r in dy[..rows * l.o].chunks_exact(l.o) {
        for (s, v) in gb.iter_mut().zip(r) {
            *s += v;
        }
    }
}

/// `dx[rows, c1 - c0] (+)= dy w[c0..c1]^T`: the gradient of the layer's
/// inputs `c0..c1`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn input_grad(
    l: Layer,
    th: &[f32],
    rows: usize,
    dy: &[f32],
    (c0, c1): (usize, usize),
    dx: &mut [f32],
    dx_rs: usize,
    acc: bool,
) {
    let w = &th[l.w + c0 * l.o..l.w + c1 * l.o];
    gemm(
        rows,
        l.o,
        c1 - c0,
        dx,
        dx_rs,
        acc,
        (dy, l.o, 1),
        (w, 1, l.o),
    );
}

pub(crate) fn relu(x: &mut [f32]) {
    x.iter_mut().for_each(|v| *v = v.max(0.0));
}

/// Zeroes the gradient where the ReLU's output `y` was 0.
pub(crate) fn relu_back(y: &[f32], d: &mut [f32]) {
    for (d, y) in d.iter_mut().zip(y) {
        if *y <= 0.0 {
            *d = 0.0;
        }
    }
}

pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

pub(crate) fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

pub(crate) fn sized(v: &mut Vec<f32>, n: usize) {
    v.clear();
    v.resize(n, 0.0);
}

/// `0.5 ln(2 pi)`.
pub(crate) const HALF_LOG_2PI: f32 = 0.918_938_5;

/// Adam's settings (candle's AdamW with weight decay 0).
#[derive(Debug, Clone, Copy)]
pub struct Adam {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

/// The parameters with their gradients and Adam's moments, and where each
/// layer came from in the model.
pub(crate) struct Params {
    pub theta: Vec<f32>,
    pub grad: Vec<f32>,
    m: Vec<f32>,
    v: Vec<f32>,
    adam: Adam,
    t: i32,
    pub layers: Vec<(Source, Layer)>,
}

/// A variable's values, flat.
pub(crate) fn read_var(model: &Model, name: &str) -> Result<Vec<f32>> {
    let vars = model
        .varmap
        .data()
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let v = vars
        .get(name)
        .with_context(|| format!("{name}: not in the model"))?;
    Ok(v.as_tensor().flatten_all()?.to_vec1::<f32>()?)
}

/// A dense layer's spec: `NAME.weight` `[i, o]` and `NAME.bias` `[o]`.
pub(crate) fn dense_spec(model: &Model, name: &str, i: usize, o: usize) -> Result<Spec> {
    let (w, b) = (
        read_var(model, &format!("{name}.weight"))?,
        read_var(model, &format!("{name}.bias"))?,
    );
    Ok((Source::Whole(name.into()), i, o, w, b))
}

/// A LayerNorm's spec, as a layer of one input: `w` holds its r weights.
pub(crate) fn norm_spec(model: &Model, name: &str, r: usize) -> Result<Spec> {
    let (w, b) = (
        read_var(model, &format!("{name}.weight"))?,
        read_var(model, &format!("{name}.bias"))?,
    );
    Ok((Source::Norm(name.into()), 1, r, w, b))
}

impl Params {
    /// The layers of `specs`, in order, each weight followed by its bias.
    pub fn new(specs: Vec<Spec>, adam: Adam) -> Result<Self> {
        let mut theta = Vec::new();
        let mut layers = Vec::new();
        for (src, i, o, w, b) in specs {
            anyhow::ensure!(
                w.len() == i * o && b.len() == o,
                "{src:?}: {} and {} values, expected {i} x {o} and {o}",
                w.len(),
                b.len()
            );
            let l = Layer {
                w: theta.len(),
                b: theta.len() + i * o,
                i,
                o,
            };
            theta.extend(w);
            theta.extend(b);
            layers.push((src, l));
        }
        let n = theta.len();
        Ok(Self {
            theta,
            grad: vec![0.0; n],
            m: vec![0.0; n],
            v: vec![0.0; n],
            adam,
            t: 0,
            layers,
        })
    }

    pub fn layer(&self, k: usize) -> Layer {
        self.layers[k].1
    }

    /// One Adam update from `grad`, as candle's AdamW (weight decay 0).
    pub fn adam(&mut self) {
        self.t += 1;
        let Adam {
            lr,
            beta1,
            beta2,
            eps,
        } = self.adam;
        let scale_m = (1.0 / (1.0 - (beta1 as f64).powi(self.t))) as f32;
        let scale_v = (1.0 / (1.0 - (beta2 as f64).powi(self.t))) as f32;
        for (((th, g), m), v) in self
            .theta
            .iter_mut()
            .zip(&self.grad)
            .zip(self.m.iter_mut())
            .zip(self.v.iter_mut())
        {
            *m = *m * beta1 + g * (1.0 - beta1);
            *v = *v * beta2 + (g * g) * (1.0 - beta2);
            let step = (*m * scale_m) / ((*v * scale_v).sqrt() + eps);
            *th -= step * lr;
        }
    }

    /// Each trained variable's gradient, named and shaped as the model's
    /// (`in_proj_weight`: the value columns alone, `[r, r]`, and its bias's
    /// last r values).
    pub fn gradients(&self) -> Vec<(String, Vec<f32>)> {
        let mut out = Vec::new();
        for (src, l) in &self.layers {
            let (w, b) = (
                self.grad[l.w..l.w + l.i * l.o].to_vec(),
                self.grad[l.b..l.b + l.o].to_vec(),
            );
            let (wn, bn) = match src {
                Source::Whole(n) | Source::Norm(n) => (format!("{n}.weight"), format!("{n}.bias")),
                Source::InProjValue { weight, bias } => (weight.clone(), bias.clone()),
            };
            out.push((wn, w));
            out.push((bn, b));
        }
        out
    }

    /// Writes the trained values into the model's variables.
    pub fn write_back(&self, model: &Model) -> Result<()> {
        let vars = model
            .varmap
            .data()
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        let dev = &Device::Cpu;
        let var = |n: &str| {
            vars.get(n)
                .with_context(|| format!("{n}: not in the model"))
        };
        for (src, l) in &self.layers {
            let (w, b) = (
                &self.theta[l.w..l.w + l.i * l.o],
                &self.theta[l.b..l.b + l.o],
            );
            match src {
                Source::Whole(n) => {
                    var(&format!("{n}.weight"))?.set(&Tensor::from_slice(w, (l.i, l.o), dev)?)?;
                    var(&format!("{n}.bias"))?.set(&Tensor::from_slice(b, l.o, dev)?)?;
                }
                Source::Norm(n) => {
                    var(&format!("{n}.weight"))?.set(&Tensor::from_slice(w, l.o, dev)?)?;
                    var(&format!("{n}.bias"))?.set(&Tensor::from_slice(b, l.o, dev)?)?;
                }
                Source::InProjValue { weight, bias } => {
                    let r = l.o;
                    let (wv, bv) = (var(weight)?, var(bias)?);
                    let mut full = wv.as_tensor().flatten_all()?.to_vec1::<f32>()?;
                    for i in 0..r {
                        full[i * 3 * r + 2 * r..(i + 1) * 3 * r]
                            .copy_from_slice(&w[i * r..(i + 1) * r]);
                    }
                    wv.set(&Tensor::from_vec(full, (r, 3 * r), dev)?)?;
                    let mut fb = bv.as_tensor().to_vec1::<f32>()?;
                    fb[2 * r..].copy_from_slice(b);
                    bv.set(&Tensor::from_vec(fb, 3 * r, dev)?)?;
                }
            }
        }
        Ok(())
    }
}

/// LayerNorm of `rows` rows of `x` (width `ln.o`, row stride `x_rs`):
/// keeps `xhat` and `rstd` for the backward pass, writes `y` (row stride
/// `y_rs`).
#[allow(clippy::too_many_arguments)]
pub(crate) fn norm_forward(
    ln: Layer,
    th: &[f32],
    rows: usize,
    (x, x_rs): (&[f32], usize),
    xhat: &mut Vec<f32>,
    rstd: &mut Vec<f32>,
    (y, y_rs): (&mut [f32], usize),
) {
    let r = ln.o;
    let (w, b) = (&th[ln.w..ln.w + r], &th[ln.b..ln.b + r]);
    sized(xhat, rows * r);
    sized(rstd, rows);
    for s in 0..rows {
        let xs = &x[s * x_rs..s * x_rs + r];
        let mean = xs.iter().sum::<f32>() / r as f32;
        let xh = &mut xhat[s * r..(s + 1) * r];
        for (h, v) in xh.iter_mut().zip(xs) {
            *h = v - mean;
        }
        let var = xh.iter().map(|v| v * v).sum::<f32>() / r as f32;
        let rs = 1.0 / (var + 1e-5).sqrt();
        rstd[s] = rs;
        let ys = &mut y[s * y_rs..s * y_rs + r];
        for c in 0..r {
            xh[c] *= rs;
            ys[c] = xh[c] * w[c] + b[c];
        }
    }
}

/// The LayerNorm's gradients: its weight and bias into `g`, its input's
/// into `dx` (added when `acc`); `dy` with row stride `dy_rs`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn norm_backward(
    ln: Layer,
    th: &[f32],
    g: &mut [f32],
    rows: usize,
    (xhat, rstd): (&[f32], &[f32]),
    (dy, dy_rs): (&[f32], usize),
    dx: &mut [f32],
    acc: bool,
) {
    let r = ln.o;
    let w = &th[ln.w..ln.w + r];
    let (gw, gb) = g[ln.w..ln.b + r].split_at_mut(r);
    gw.fill(0.0);
    gb.fill(0.0);
    for s in 0..rows {
        let xh = &xhat[s * r..(s + 1) * r];
        let d = &dy[s * dy_rs..s * dy_rs + r];
        let (mut m1, mut m2) = (0f32, 0f32);
        for c in 0..r {
            gw[c] += d[c] * xh[c];
            gb[c] += d[c];
            let dxh = d[c] * w[c];
            m1 += dxh;
            m2 += dxh * xh[c];
        }
        let (m1, m2) = (m1 / r as f32, m2 / r as f32);
        let out = &mut dx[s * r..(s + 1) * r];
        for c in 0..r {
            let v = rstd[s] * (d[c] * w[c] - m1 - xh[c] * m2);
            out[c] = if acc { out[c] + v } else { v };
        }
    }
}
