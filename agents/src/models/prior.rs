//! The learned control prior of the published PI-AttNP node: an MLP on
//! `[phi*/3, d*, v/5, omega/5]` -> steering. Linear(4,64), LayerNorm, ReLU,
//! twice more Linear(64,64), LayerNorm, ReLU, then Linear(64,1), tanh, times
//! max_steer. Parameter names `fc1..fc4`, `ln1..ln3` as published.

use super::layers::{dense, layer_norm, linear, norm_params, Linear};
use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PriorConfig {
    pub hidden: usize,
    pub max_steer: f64,
}

impl Default for PriorConfig {
    fn default() -> Self {
        Self {
            hidden: 64,
            max_steer: 0.6981,
        }
    }
}

pub struct PriorMlp {
    pub config: PriorConfig,
    pub(crate) layers: Vec<(Linear, (Tensor, Tensor))>,
    pub(crate) head: Linear,
}

impl PriorMlp {
    pub fn new(vb: VarBuilder, config: PriorConfig) -> Result<Self> {
        let h = config.hidden;
        let layers = (1..=3)
            .map(|i| {
                let input = if i == 1 { 4 } else { h };
                Ok((
                    linear(input, h, vb.pp(format!("fc{i}")))?,
                    norm_params(vb.pp(format!("ln{i}")), h)?,
                ))
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            config,
            layers,
            head: linear(h, 1, vb.pp("fc4"))?,
        })
    }

    /// `[.., 4]` -> `[.., 1]` steering.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (fc, (w, b)) in &self.layers {
            h = layer_norm(&dense(fc, &h)?, w, b)?.relu()?;
        }
        dense(&self.head, &h)?.tanh()? * self.config.max_steer
    }
}
