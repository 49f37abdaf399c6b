//! The learned controllers in candle: AttNP and PI-AttNP ([`attnp`]),
//! Res-MLP ([`resmlp`]) and the learned control prior ([`prior`]), and their
//! checkpoints.
//!
//! A checkpoint is either
//! - ours: `*.safetensors` whose metadata key `paddock` holds the
//!   [`ModelConfig`] as JSON (one self-describing file, served as is over
//!   Zenoh), or
//! - the paper's published PyTorch state dict (`*.pth`, zip pickle), read
//!   with candle's pickle loader; its config is the published one.
//!
//! Parameter names are the published ones in both, so a `.pth` converts to
//! safetensors by loading and saving.

pub mod attnp;
pub mod fast;
mod layers;
pub mod predict;
pub mod prior;
pub mod resmlp;

pub use layers::{gaussian_log_prob, kl_normal};

use crate::preprocess::{Preprocess, PreprocessConfig};
use anyhow::{bail, Context, Result};
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Hash,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::Display,
    strum::IntoStaticStr,
    strum::VariantNames,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase")]
pub enum ModelKind {
    /// PI-AttNP: the AttNP with a control prior in its decoder.
    Pinp,
    Attnp,
    Resmlp,
    /// The learned control prior MLP.
    Prior,
}

impl ModelKind {
    pub fn name(self) -> &'static str {
        self.into()
    }
    /// A label as the paper's tables print it.
    pub fn label(self) -> &'static str {
        match self {
            Self::Pinp => "PI-AttNP",
            Self::Attnp => "AttNP",
            Self::Resmlp => "Res-MLP",
            Self::Prior => "prior MLP",
        }
    }
    pub fn is_np(self) -> bool {
        matches!(self, Self::Pinp | Self::Attnp)
    }
}

/// The PI-AttNP's control prior g.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::Display,
    strum::VariantNames,
)]
#[serde(rename_all = "kebab-case")]
#[strum(serialize_all = "kebab-case")]
pub enum ControlPrior {
    /// The paper: g = phi*, the angle of the widest bin.
    #[default]
    MaxGapAngle,
    /// The published node: the prior MLP on `[phi*/3, d*, v/5, omega/5]`.
    Learned,
    /// The FTG expert's own steering on the raw scan, as the published
    /// training code's `compute_control_prior` (without its added noise).
    Ftg,
}

/// Everything needed to rebuild a model and feed it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    pub kind: ModelKind,
    #[serde(default)]
    pub np: attnp::NpConfig,
    #[serde(default)]
    pub resmlp: resmlp::ResMlpConfig,
    #[serde(default)]
    pub prior: prior::PriorConfig,
    #[serde(default)]
    pub preprocess: PreprocessConfig,
    #[serde(default)]
    pub control_prior: ControlPrior,
}

impl ModelConfig {
    pub fn new(kind: ModelKind) -> Self {
        Self {
            kind,
            np: Default::default(),
            resmlp: Default::default(),
            prior: Default::default(),
            preprocess: Default::default(),
            control_prior: Default::default(),
        }
    }
    /// The published models' config: reference preprocessing, learned prior.
    pub fn published(kind: ModelKind) -> Self {
        Self {
            preprocess: PreprocessConfig {
                kind: Preprocess::Reference,
                ..Default::default()
            },
            control_prior: ControlPrior::Learned,
            ..Self::new(kind)
        }
    }
    /// Number of distance bins the network reads.
    pub fn bins(&self) -> usize {
        match self.kind {
            ModelKind::Resmlp => self.resmlp.bins,
            _ => self.np.bins,
        }
    }
}

pub enum Net {
    Np(attnp::AttNp),
    ResMlp(resmlp::ResMlp),
    Prior(prior::PriorMlp),
}

/// A model with its trainable variables.
pub struct Model {
    pub config: ModelConfig,
    pub varmap: VarMap,
    pub net: Net,
}

/// Creates the variables in a VarMap, with initial values drawn from a
/// seeded generator in creation order.
struct SeededInit {
    varmap: VarMap,
    rng: std::sync::Mutex<rand_chacha::ChaCha8Rng>,
}

impl candle_nn::var_builder::SimpleBackend for SeededInit {
    fn get(
        &self,
        s: candle_core::Shape,
        name: &str,
        h: candle_nn::Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        use rand::Rng;
        use rand_distr::Distribution;
        if self.contains_tensor(name) {
            return self.varmap.get(s, name, h, dtype, dev);
        }
        let n = s.elem_count();
        let mut rng = self.rng.lock().unwrap_or_else(|e| e.into_inner());
        let values: Vec<f32> = match h {
            candle_nn::Init::Const(v) => vec![v as f32; n],
            candle_nn::Init::Uniform { lo, up } => {
                (0..n).map(|_| rng.random_range(lo..up) as f32).collect()
            }
            candle_nn::Init::Randn { mean, stdev } => {
                let d = rand_distr::Normal::new(mean, stdev)
                    .map_err(|e| candle_core::Error::Msg(format!("{name}: {e}")))?;
                (0..n).map(|_| d.sample(&mut *rng) as f32).collect()
            }
            other => return self.varmap.get(s, name, other, dtype, dev), // unused by our models
        };
        let t = self
            .varmap
            .get(s.clone(), name, candle_nn::Init::Const(0.0), dtype, dev)?;
        let data = self.varmap.data().lock().unwrap_or_else(|e| e.into_inner());
        data[name].set(&Tensor::from_vec(values, s, dev)?.to_dtype(dtype)?)?;
        Ok(t)
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("{name}: variables are created with a shape")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.varmap
            .data()
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .contains_key(name)
    }
}

/// The metadata key of our safetensors checkpoints.
const META_KEY: &str = "paddock";

impl Model {
    /// A freshly initialised model (seed 0).
    pub fn new(config: ModelConfig) -> Result<Self> {
        Self::new_seeded(config, 0)
    }

    /// A freshly initialised model whose initial weights follow `seed`
    /// (candle's own initialisers draw from an unseeded generator).
    pub fn new_seeded(config: ModelConfig, seed: u64) -> Result<Self> {
        anyhow::ensure!(
            config.bins() == config.preprocess.bins,
            "the model reads {} bins but the preprocessing makes {}",
            config.bins(),
            config.preprocess.bins
        );
        let varmap = VarMap::new();
        let backend = SeededInit {
            varmap: varmap.clone(),
            rng: std::sync::Mutex::new(rand::SeedableRng::seed_from_u64(seed)),
        };
        let vb = VarBuilder::from_backend(Box::new(backend), DType::F32, Device::Cpu);
        let net = match config.kind {
            ModelKind::Pinp | ModelKind::Attnp => Net::Np(attnp::AttNp::new(
                vb,
                config.np,
                config.kind == ModelKind::Pinp,
            )?),
            ModelKind::Resmlp => Net::ResMlp(resmlp::ResMlp::new(vb, config.resmlp)?),
            ModelKind::Prior => Net::Prior(prior::PriorMlp::new(vb, config.prior)?),
        };
        Ok(Self {
            config,
            varmap,
            net,
        })
    }

    /// Loads a checkpoint: ours (`.safetensors`) or a published `.pth`
    /// (which needs `kind`). A given `kind` must match the checkpoint's.
    pub fn load(path: &Path, kind: Option<ModelKind>) -> Result<Self> {
        let is_pth = path
            .extension()
            .is_some_and(|e| e == "pth" || e == "pt" || e == "bin");
        if is_pth {
            let Some(kind) = kind else {
                bail!(
                    "{}: a PyTorch state dict does not say what model it is: give --kind",
                    path.display()
                );
            };
            let tensors = candle_core::pickle::read_all(path).with_context(|| {
                format!("{}: not a readable PyTorch state dict", path.display())
            })?;
            let tensors: HashMap<String, Tensor> = tensors.into_iter().collect();
            let mut m = Self::new(ModelConfig::published(kind))?;
            m.set_tensors(tensors).with_context(|| {
                format!("{}: not a published {kind} state dict", path.display())
            })?;
            Ok(m)
        } else {
            let bytes =
                std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
            Self::from_bytes(&bytes, kind).with_context(|| format!("{}", path.display()))
        }
    }

    /// A safetensors checkpoint of ours from memory.
    pub fn from_bytes(bytes: &[u8], kind: Option<ModelKind>) -> Result<Self> {
        let (_, meta) =
            safetensors::SafeTensors::read_metadata(bytes).context("not a safetensors file")?;
        let json = meta
            .metadata()
            .as_ref()
            .and_then(|m| m.get(META_KEY))
            .context("no paddock model config in the safetensors metadata")?;
        let config: ModelConfig =
            serde_json::from_str(json).context("the model config in the metadata")?;
        if let Some(k) = kind {
            anyhow::ensure!(
                k == config.kind,
                "the checkpoint holds a {} model, not {k}",
                config.kind
            );
        }
        let tensors = candle_core::safetensors::load_buffer(bytes, &Device::Cpu)?;
        let mut m = Self::new(config)?;
        m.set_tensors(tensors)?;
        Ok(m)
    }

    /// Replaces every variable's value; the names and shapes must match.
    fn set_tensors(&mut self, tensors: HashMap<String, Tensor>) -> Result<()> {
        let vars = self.varmap.data().lock().unwrap_or_else(|e| e.into_inner());
        let mut missing: Vec<&String> = vars.keys().filter(|k| !tensors.contains_key(*k)).collect();
        let mut unexpected: Vec<&String> =
            tensors.keys().filter(|k| !vars.contains_key(*k)).collect();
        missing.sort();
        unexpected.sort();
        if !missing.is_empty() || !unexpected.is_empty() {
            bail!("parameters missing: {missing:?}; unexpected: {unexpected:?}");
        }
        for (name, var) in vars.iter() {
            let mut t = tensors[name].to_dtype(DType::F32)?;
            if layers::is_transposed(name, t.rank()) {
                t = t.t()?.contiguous()?;
            }
            anyhow::ensure!(
                t.dims() == var.dims(),
                "{name}: shape {:?}, the model wants {:?} (transposed: linear weights are kept [in, out])",
                tensors[name].dims(),
                var.dims()
            );
            var.set(&t)?;
        }
        Ok(())
    }

    /// The checkpoint as safetensors bytes, config in the metadata.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let vars = self.varmap.data().lock().unwrap_or_else(|e| e.into_inner());
        let mut tensors: Vec<(String, Tensor)> = vars
            .iter()
            .map(|(k, v)| {
                let t = v.as_tensor();
                let t = if layers::is_transposed(k, t.rank()) {
                    t.t()?.contiguous()?
                } else {
                    t.clone()
                };
                Ok((k.clone(), t))
            })
            .collect::<Result<_>>()?;
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        let meta = HashMap::from([(META_KEY.to_string(), serde_json::to_string(&self.config)?)]);
        Ok(safetensors::serialize(tensors, Some(meta))?)
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        let bytes = self.to_bytes()?;
        let tmp = path.with_extension("safetensors.tmp");
        std::fs::write(&tmp, bytes).with_context(|| format!("{}: cannot write", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("{}: cannot write", path.display()))?;
        Ok(())
    }

    pub fn parameter_count(&self) -> usize {
        self.varmap.all_vars().iter().map(|v| v.elem_count()).sum()
    }
}
