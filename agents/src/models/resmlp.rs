//! The residual-MLP baseline (Res-MLP), with the published architecture and
//! parameter names: `vel_encoder` Linear(2,32), ReLU, Linear(32,32) on
//! `[v, omega] / 5`; `input_proj` Linear(288,128) and `input_norm`; 4 gated
//! residual blocks `x + 0.1 * fc2(a * gelu(g))`, `[a, g]` = fc1(LayerNorm(x))
//! halves; `final_norm`; `mean_head` -> tanh * max_steer; `log_std_head` ->
//! softplus + 0.001 clamped to [0.001, 0.5]. GELU is the exact (erf) form.

use super::layers::{dense, layer_norm, linear, norm_params, softplus, Linear, Mlp};
use candle_core::{Result, Tensor, D};
use candle_nn::{Module, VarBuilder};

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ResMlpConfig {
    pub bins: usize,
    pub vel_embed: usize,
    pub vel_hidden: usize,
    pub hidden: usize,
    pub blocks: usize,
    pub vel_max: f64,
    pub max_steer: f64,
}

impl Default for ResMlpConfig {
    fn default() -> Self {
        Self {
            bins: 256,
            vel_embed: 32,
            vel_hidden: 32,
            hidden: 128,
            blocks: 4,
            vel_max: 5.0,
            max_steer: 0.6981,
        }
    }
}

pub(crate) struct Block {
    pub(crate) norm: (Tensor, Tensor),
    pub(crate) fc1: Linear,
    pub(crate) fc2: Linear,
}

pub struct ResMlp {
    pub config: ResMlpConfig,
    pub(crate) vel: Mlp,
    pub(crate) input_proj: Linear,
    pub(crate) input_norm: (Tensor, Tensor),
    pub(crate) blocks: Vec<Block>,
    pub(crate) final_norm: (Tensor, Tensor),
    pub(crate) mean_head: Linear,
    pub(crate) log_std_head: Linear,
}

impl ResMlp {
    pub fn new(vb: VarBuilder, config: ResMlpConfig) -> Result<Self> {
        let c = config;
        let h = c.hidden;
        let blocks = (0..c.blocks)
            .map(|i| {
                let b = vb.pp(format!("blocks.{i}"));
                Ok(Block {
                    norm: norm_params(b.pp("norm"), h)?,
                    fc1: linear(h, 2 * h, b.pp("fc1"))?,
                    fc2: linear(h, h, b.pp("fc2"))?,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            config,
            vel: Mlp::named(vb.pp("vel_encoder"), 2, c.vel_hidden, c.vel_embed, "0", "2")?,
            input_proj: linear(c.bins + c.vel_embed, h, vb.pp("input_proj"))?,
            input_norm: norm_params(vb.pp("input_norm"), h)?,
            blocks,
            final_norm: norm_params(vb.pp("final_norm"), h)?,
            mean_head: linear(h, 1, vb.pp("mean_head"))?,
            // Starts with std ~0.13, inside the [0.001, 0.5] clamp: from
            // torch's default init the std starts at softplus(~0) = 0.69,
            // clamped to 0.5, where the clamp passes no gradient.
            log_std_head: {
                let lh = vb.pp("log_std_head");
                let bound = 1.0 / (h as f64).sqrt();
                Linear {
                    w: lh.get_with_hints(
                        (h, 1),
                        "weight",
                        candle_nn::Init::Uniform {
                            lo: -bound,
                            up: bound,
                        },
                    )?,
                    b: lh.get_with_hints(1, "bias", candle_nn::Init::Const(-2.0))?,
                }
            },
        })
    }

    /// `[.., bins + 2]` -> (mean, std), each `[.., 1]`.
    pub fn forward(&self, x: &Tensor) -> Result<(Tensor, Tensor)> {
        let (mu, std) = self.forward_unclamped(x)?;
        Ok((mu, std.clamp(0.001, 0.5)?))
    }

    /// As [`ResMlp::forward`] without the std clamp, for training: a std
    /// pushed past 0.5 by the first steps' large errors would otherwise sit
    /// on the clamp, which passes no gradient, for the rest of the run.
    pub fn forward_unclamped(&self, x: &Tensor) -> Result<(Tensor, Tensor)> {
        let c = self.config;
        let gap = x.narrow(D::Minus1, 0, c.bins)?;
        let vel = (x.narrow(D::Minus1, c.bins, 2)? / c.vel_max)?;
        let emb = Tensor::cat(&[gap, self.vel.forward(&vel)?], D::Minus1)?;
        let mut h = dense(&self.input_proj, &emb)?;
        h = layer_norm(&h, &self.input_norm.0, &self.input_norm.1)?;
        for b in &self.blocks {
            let u = dense(&b.fc1, &layer_norm(&h, &b.norm.0, &b.norm.1)?)?;
            let a = u.narrow(D::Minus1, 0, c.hidden)?;
            let g = u.narrow(D::Minus1, c.hidden, c.hidden)?;
            let gated = (a * g.gelu_erf()?)?;
            h = (h + (dense(&b.fc2, &gated)? * 0.1)?)?;
        }
        h = layer_norm(&h, &self.final_norm.0, &self.final_norm.1)?;
        let mu = (dense(&self.mean_head, &h)?.tanh()? * c.max_steer)?;
        let std = (softplus(&dense(&self.log_std_head, &h)?)? + 0.001)?;
        Ok((mu, std))
    }
}
