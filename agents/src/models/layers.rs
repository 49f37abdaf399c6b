//! Small building blocks shared by the models, written with differentiable
//! candle ops (candle's fused LayerNorm has no backward pass).

use candle_core::{Result, Tensor, D};
use candle_nn::{linear, Linear, Module, VarBuilder};

/// `to_hidden`, ReLU, `out`: the published MLP with one hidden layer.
pub struct Mlp {
    pub to_hidden: Linear,
    pub out: Linear,
}

impl Mlp {
    pub fn new(vb: VarBuilder, input: usize, hidden: usize, output: usize) -> Result<Self> {
        Self::named(vb, input, hidden, output, "to_hidden", "out")
    }

    /// Same, with other layer names (torch Sequential: "0", "2").
    pub fn named(
        vb: VarBuilder,
        input: usize,
        hidden: usize,
        output: usize,
        first: &str,
        second: &str,
    ) -> Result<Self> {
        Ok(Self {
            to_hidden: linear(input, hidden, vb.pp(first))?,
            out: linear(hidden, output, vb.pp(second))?,
        })
    }
}

impl Module for Mlp {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.out.forward(&self.to_hidden.forward(x)?.relu()?)
    }
}

/// LayerNorm over the last dimension, eps 1e-5 (torch's default).
pub fn layer_norm(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    candle_nn::ops::layer_norm_slow(x, w, b, 1e-5)
}

/// A LayerNorm's weight (ones) and bias (zeros) under `vb`.
pub fn norm_params(vb: VarBuilder, n: usize) -> Result<(Tensor, Tensor)> {
    Ok((
        vb.get_with_hints(n, "weight", candle_nn::Init::Const(1.0))?,
        vb.get_with_hints(n, "bias", candle_nn::Init::Const(0.0))?,
    ))
}

/// log(1 + e^x), computed without overflow.
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?
}

/// Mean over the last dimension of a Gaussian log density.
pub fn gaussian_log_prob(y: &Tensor, mu: &Tensor, sigma: &Tensor) -> Result<Tensor> {
    let z = ((y - mu)? / sigma)?;
    let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
    ((z.sqr()? * -0.5)? - sigma.log()?)? - half_log_2pi
}

/// KL(N(mq, sq) || N(mp, sp)) summed over the last dimension.
pub fn kl_normal(mq: &Tensor, sq: &Tensor, mp: &Tensor, sp: &Tensor) -> Result<Tensor> {
    let var_ratio = (sq / sp)?.sqr()?;
    let t1 = ((mq - mp)? / sp)?.sqr()?;
    let kl = (((var_ratio + t1)? - 1.0)? - var_ratio_log(sq, sp)?)? * 0.5;
    kl?.sum(D::Minus1)
}

fn var_ratio_log(sq: &Tensor, sp: &Tensor) -> Result<Tensor> {
    (sq.log()? - sp.log()?)? * 2.0
}
