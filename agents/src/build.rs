//! From a kind and its parameters to a running policy: FTG or a learned
//! controller (our `.safetensors` or the paper's `.pth`), optionally behind
//! the CBF filter, optionally following a trainer's weights.
//!
//! The parameters are what `paddock agent --params JSON` and a race
//! config's `[cars.params]` hold: `weights`, `prior_weights`, `cbf`,
//! `cbf_params`, `sample_z`, `speed`, and for FTG its own fields
//! ([`FtgConfig`]).

use crate::cbf::{CbfConfig, CbfFilter};
use crate::ftg::{Ftg, FtgConfig, SpeedConfig};
use crate::headway::{Headway, HeadwayConfig};
use crate::learned::{CbfFiltered, LearnedPolicy};
use crate::models::{Model, ModelKind};
use crate::Policy;
use anyhow::{bail, Result};
use bounds::Invalid;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The policies Paddock ships.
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
pub enum Kind {
    /// The paper's Follow-the-Gap expert.
    Ftg,
    /// PI-AttNP.
    Pinp,
    Attnp,
    Resmlp,
}

impl Kind {
    pub fn name(self) -> &'static str {
        self.into()
    }
    /// The learned model it runs (None for FTG).
    pub fn model(self) -> Option<ModelKind> {
        match self {
            Self::Ftg => None,
            Self::Pinp => Some(ModelKind::Pinp),
            Self::Attnp => Some(ModelKind::Attnp),
            Self::Resmlp => Some(ModelKind::Resmlp),
        }
    }
}

/// The `cbf` parameter: a switch (`true` is the paper's filter) or a
/// filter's name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CbfSwitch {
    #[default]
    Off,
    On,
    Named(CbfFilter),
}

impl CbfSwitch {
    pub fn is_off(&self) -> bool {
        *self == Self::Off
    }
}

impl From<bool> for CbfSwitch {
    fn from(on: bool) -> Self {
        if on {
            Self::On
        } else {
            Self::Off
        }
    }
}

impl Serialize for CbfSwitch {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Off => s.serialize_bool(false),
            Self::On => s.serialize_bool(true),
            Self::Named(f) => s.serialize_str(f.name()),
        }
    }
}

impl<'de> Deserialize<'de> for CbfSwitch {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = CbfSwitch;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("true, false, \"paper\" or \"footprint\"")
            }
            fn visit_bool<E: serde::de::Error>(self, b: bool) -> Result<CbfSwitch, E> {
                Ok(b.into())
            }
            fn visit_str<E: serde::de::Error>(self, t: &str) -> Result<CbfSwitch, E> {
                match t {
                    "paper" => Ok(CbfSwitch::Named(CbfFilter::Paper)),
                    "footprint" => Ok(CbfSwitch::Named(CbfFilter::Footprint)),
                    _ => Err(E::invalid_value(serde::de::Unexpected::Str(t), &self)),
                }
            }
        }
        d.deserialize_any(V)
    }
}

/// A policy's parameters.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PolicyParams {
    /// Our `.safetensors` or a published `.pth` (learned kinds).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<PathBuf>,
    /// The learned control prior's weights (PI-AttNP with the `learned` prior).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prior_weights: Option<PathBuf>,
    /// Filter the steering: `true` or `"paper"` (the paper's CBF-QP),
    /// `"footprint"` ([`crate::footprint`]), `false` (none).
    #[serde(default, skip_serializing_if = "CbfSwitch::is_off")]
    pub cbf: CbfSwitch,
    /// The [`CbfConfig`] fields (d_safe, alpha, solver, sectors, ...); implies `cbf`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cbf_params: Option<serde_json::Value>,
    /// Sample z from the latent prior each tick instead of its mean.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub sample_z: bool,
    /// The speed rule on the steering (every kind).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed: Option<SpeedConfig>,
    /// A time gap to what is ahead ([`HeadwayConfig`]; every kind).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub headway: Option<HeadwayConfig>,
    /// FTG's own fields ([`FtgConfig`]); nothing else for learned kinds.
    #[serde(flatten)]
    pub rest: serde_json::Map<String, serde_json::Value>,
}

impl PolicyParams {
    /// Parses `--params` JSON.
    pub fn from_json(text: &str) -> Result<Self, Invalid> {
        serde_path_to_error::deserialize(&mut serde_json::Deserializer::from_str(text))
            .map_err(|e| Invalid::config(format!("{} (in --params {text})", named(&e))))
    }

    /// The CBF configuration, when the CBF is on, checked.
    pub fn cbf_config(&self) -> Result<Option<CbfConfig>, Invalid> {
        if self.cbf.is_off() && self.cbf_params.is_none() {
            return Ok(None);
        }
        let mut config: CbfConfig = match &self.cbf_params {
            Some(v) => serde_path_to_error::deserialize(v.clone())
                .map_err(|e| Invalid::config(format!("cbf_params.{}", named(&e))))?,
            None => CbfConfig::default(),
        };
        if let CbfSwitch::Named(filter) = self.cbf {
            let given = self.cbf_params.as_ref().and_then(|v| v.get("filter"));
            if given.is_some() && config.filter != filter {
                return Err(Invalid::config(format!(
                    "cbf = {:?} and cbf_params.filter = {:?} disagree: give one",
                    filter.name(),
                    config.filter.name()
                )));
            }
            config.filter = filter;
        }
        config.validate(&bounds::Fields::new("cbf_params"))?;
        Ok(Some(config))
    }

    /// FTG's configuration from the parameters, checked.
    pub fn ftg_config(&self) -> Result<FtgConfig, Invalid> {
        let mut config: FtgConfig =
            serde_path_to_error::deserialize(serde_json::Value::Object(self.rest.clone()))
                .map_err(|e| Invalid::config(format!("{} (FTG parameters)", named(&e))))?;
        if let Some(s) = self.speed {
            config.speed = s;
        }
        config.validate(&bounds::Fields::new(""))?;
        Ok(config)
    }

    /// Whether these parameters make a `kind` policy: every field in its
    /// range, no unknown key, the weights files there (`following`: the
    /// weights may come from a trainer). What [`build`] checks before it
    /// loads anything.
    pub fn validate(&self, kind: Kind, following: bool) -> Result<(), Invalid> {
        if let Some(s) = &self.speed {
            s.validate(&bounds::Fields::new("speed"))?;
        }
        if let Some(h) = &self.headway {
            h.validate(&bounds::Fields::new("headway"))?;
        }
        self.cbf_config()?;
        if kind.model().is_none() {
            return self.ftg_config().map(|_| ());
        }
        if !self.rest.is_empty() {
            let keys: Vec<&String> = self.rest.keys().collect();
            return Err(Invalid::config(format!(
                "unknown keys {keys:?} for a {kind} agent (weights, prior_weights, cbf, cbf_params, sample_z, speed, headway)"
            )));
        }
        if self.weights.is_none() && !following {
            return Err(Invalid::config(format!(
                "a {kind} agent needs weights (params.weights, or --weights): a .safetensors of ours or a published .pth"
            )));
        }
        for (field, p) in [
            ("weights", &self.weights),
            ("prior_weights", &self.prior_weights),
        ] {
            if let Some(p) = p.as_ref().filter(|p| !p.is_file()) {
                return Err(Invalid::config(format!(
                    "{field}: {}: no such file",
                    p.display()
                )));
            }
        }
        Ok(())
    }
}

/// A parse error led by the path of the field it is about (`speed.fast:
/// invalid type: null, ...`), so that every refusal names its field.
fn named(e: &serde_path_to_error::Error<serde_json::Error>) -> String {
    let path = e.path().to_string();
    let inner = e.inner().to_string();
    if path == "." {
        inner
    } else {
        format!("{path}: {inner}")
    }
}

/// Where a learned agent's weights come from when it follows a trainer.
pub struct Follow<'a> {
    pub session: &'a zenoh::Session,
    pub name: &'a str,
    /// How long to wait at start for the first weights (without `weights`).
    pub wait: std::time::Duration,
}

/// The policy of kind `kind` as `params` describe it.
pub fn build_policy(kind: Kind, params: &PolicyParams) -> Result<Box<dyn Policy>> {
    build(kind, params, None)
}

/// [`build_policy`], the learned policy optionally following a trainer's weights.
pub fn build(kind: Kind, p: &PolicyParams, follow: Option<Follow>) -> Result<Box<dyn Policy>> {
    if kind.model().is_none() && follow.is_some() {
        bail!("--follow-weights needs a learned agent (pinp, attnp or resmlp), not ftg");
    }
    p.validate(kind, follow.is_some())?;
    let mut speed = p.speed.unwrap_or_default();
    let policy: Box<dyn Policy> = match kind.model() {
        None => {
            let config = p.ftg_config()?;
            speed = config.speed;
            Box::new(Ftg::new(config))
        }
        Some(model_kind) => learned(model_kind, p, speed, follow)?,
    };
    let policy = match p.cbf_config()? {
        Some(config) => Box::new(CbfFiltered::new(policy, config, speed)),
        None => policy,
    };
    Ok(match p.headway {
        Some(h) if h.headway > 0.0 => Box::new(Headway::new(policy, h)),
        _ => policy,
    })
}

fn learned(
    kind: ModelKind,
    p: &PolicyParams,
    speed: SpeedConfig,
    follow: Option<Follow>,
) -> Result<Box<dyn Policy>> {
    let (model, step) = match (&p.weights, &follow) {
        (Some(w), _) => (Model::load(w, Some(kind))?, 0),
        (None, Some(f)) => {
            eprintln!("waiting for weights on {}", wire::keys::model(f.name));
            let (m, info) = crate::follow::fetch_initial(f.session, f.name, kind, f.wait)?;
            eprintln!("{}: starting on step {}", f.name, info.step);
            (m, info.step)
        }
        (None, None) => unreachable!("validate: a learned agent has weights or follows"),
    };
    let prior = p
        .prior_weights
        .as_ref()
        .map(|pw| Model::load(pw, Some(ModelKind::Prior)))
        .transpose()?;
    let mut lp = LearnedPolicy::new(model, prior)?;
    lp.sample_z = p.sample_z;
    lp.speed = speed;
    Ok(match follow {
        Some(f) => Box::new(crate::follow::FollowWeights::new(
            lp,
            f.session.clone(),
            f.name,
            step,
        )?),
        None => Box::new(lp),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_parse_and_params_are_checked() {
        assert_eq!("pinp".parse::<Kind>().unwrap(), Kind::Pinp);
        assert!("mpc".parse::<Kind>().is_err());
        let p = PolicyParams::from_json(r#"{"max_range": 5.0, "cbf": true}"#).unwrap();
        assert!(build_policy(Kind::Ftg, &p).is_ok());
        let bad = PolicyParams::from_json(r#"{"max_rnge": 5.0}"#).unwrap();
        let e = build_policy(Kind::Ftg, &bad).err().unwrap();
        assert!(format!("{e:#}").contains("max_rnge"), "{e:#}");
        let e = build_policy(Kind::Pinp, &PolicyParams::default())
            .err()
            .unwrap();
        assert!(e.to_string().contains("--weights"), "{e}");
        assert!(PolicyParams::from_json(r#"{"max_range": 1e400}"#).is_err());
        let p = PolicyParams::from_json(r#"{"bubble": 100000}"#).unwrap();
        let e = build_policy(Kind::Ftg, &p).err().unwrap();
        assert_eq!(
            e.to_string(),
            "bubble = 100000: expected an integer in [0, 8192]"
        );
        let e = PolicyParams::from_json(r#"{"cbf_params": {"alpha": -1}}"#)
            .unwrap()
            .cbf_config()
            .unwrap_err();
        assert!(e.to_string().starts_with("cbf_params.alpha = -1"), "{e}");
        let e = PolicyParams::from_json(r#"{"weights": "no/such.pth"}"#)
            .unwrap()
            .validate(Kind::Attnp, false)
            .unwrap_err();
        assert!(e.to_string().contains("no/such.pth: no such file"), "{e}");
        let e = build_policy(
            Kind::Resmlp,
            &PolicyParams::from_json(r#"{"weights": "w.pth", "bubble": 3}"#).unwrap(),
        )
        .err()
        .unwrap();
        assert!(e.to_string().contains("unknown keys"), "{e}");
    }

    #[test]
    fn cbf_names_a_filter_or_switches_the_papers() {
        let filter = |json: &str| {
            PolicyParams::from_json(json)
                .unwrap()
                .cbf_config()
                .unwrap()
                .map(|c| c.filter)
        };
        assert_eq!(filter(r#"{"cbf": true}"#), Some(CbfFilter::Paper));
        assert_eq!(filter(r#"{"cbf": "paper"}"#), Some(CbfFilter::Paper));
        assert_eq!(
            filter(r#"{"cbf": "footprint"}"#),
            Some(CbfFilter::Footprint)
        );
        assert_eq!(filter(r#"{"cbf": false}"#), None);
        assert_eq!(filter(r#"{}"#), None);
        assert_eq!(
            filter(r#"{"cbf_params": {"filter": "footprint", "footprint": {"horizon": 0.3}}}"#),
            Some(CbfFilter::Footprint)
        );
        // Round trip: a named filter stays named.
        let p = PolicyParams::from_json(r#"{"cbf": "footprint"}"#).unwrap();
        let back = serde_json::to_string(&p).unwrap();
        assert_eq!(PolicyParams::from_json(&back).unwrap(), p, "{back}");
        // Refusals name the field.
        let e = PolicyParams::from_json(r#"{"cbf": "strong"}"#).unwrap_err();
        assert!(e.to_string().starts_with("cbf: invalid value"), "{e}");
        let e =
            PolicyParams::from_json(r#"{"cbf": "footprint", "cbf_params": {"filter": "paper"}}"#)
                .unwrap()
                .cbf_config()
                .unwrap_err();
        assert!(e.to_string().contains("cbf_params.filter"), "{e}");
        let p = PolicyParams::from_json(r#"{"headway": {"headway": 0.3}}"#).unwrap();
        assert_eq!(p.headway.map(|h| h.headway), Some(0.3));
        assert!(build_policy(Kind::Ftg, &p).is_ok());
        let e = build_policy(
            Kind::Ftg,
            &PolicyParams::from_json(r#"{"headway": {"headway": -1}}"#).unwrap(),
        )
        .err()
        .unwrap();
        assert!(e.to_string().starts_with("headway.headway = -1"), "{e}");
        let e = PolicyParams::from_json(r#"{"cbf_params": {"footprint": {"horizon": 0}}}"#)
            .unwrap()
            .cbf_config()
            .unwrap_err();
        assert!(
            e.to_string()
                .starts_with("cbf_params.footprint.horizon = 0"),
            "{e}"
        );
    }
}
