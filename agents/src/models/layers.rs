//! Small building blocks shared by the models, written with differentiable
//! candle ops (candle's fused LayerNorm has no backward pass).

use candle_core::{Result, Tensor, D};
use candle_nn::{Module, VarBuilder};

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
        dense(&self.out, &dense(&self.to_hidden, x)?.relu()?)
    }
}

/// A linear layer `y = x W^T + b` whose weight variable is kept
/// transposed, `[in, out]`, so that neither the forward nor the backward
/// pass transposes it (candle's Linear spends a fifth of a training step
/// adding transposed, strided weight gradients). Checkpoints keep torch's
/// `[out, in]` layout: [`crate::models::Model`] transposes on load and save.
#[derive(Clone, Debug)]
pub struct Linear {
    /// `[in, out]`.
    pub w: Tensor,
    /// `[out]`.
    pub b: Tensor,
}

/// A [`Linear`] under `vb` ("weight", "bias"), initialised as torch does:
/// uniform in +-1/sqrt(in).
pub fn linear(input: usize, output: usize, vb: VarBuilder) -> Result<Linear> {
    let bound = 1.0 / (input as f64).sqrt();
    let init = candle_nn::Init::Uniform {
        lo: -bound,
        up: bound,
    };
    Ok(Linear {
        w: vb.get_with_hints((input, output), "weight", init)?,
        b: vb.get_with_hints(output, "bias", init)?,
    })
}

/// `x W^T + b` over the last dimension of `x` (any rank, made contiguous:
/// a strided input would make candle broadcast the weight over the batch).
pub fn dense(l: &Linear, x: &Tensor) -> Result<Tensor> {
    let dims = x.dims().to_vec();
    let input = *dims.last().expect("rank >= 1");
    let rows = x.elem_count() / input.max(1);
    // The bias as a rank-1 product: its gradient is then a matmul too, not
    // a strided column sum.
    let ones = Tensor::ones((rows, 1), x.dtype(), x.device())?;
    let y = (x.contiguous()?.reshape((rows, input))?.matmul(&l.w)?
        + ones.matmul(&l.b.unsqueeze(0)?)?)?;
    let mut out = dims;
    *out.last_mut().expect("rank >= 1") = l.b.dim(0)?;
    y.reshape(out)
}

/// Whether a variable is a linear weight kept transposed in memory.
pub fn is_transposed(name: &str, rank: usize) -> bool {
    rank == 2 && name.ends_with("weight")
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
