//! The learned controllers as policies, and the CBF filter as a wrapper
//! around any policy.
//!
//! Each tick (the paper's Context/Target Formulation, N_C = N_T = 1):
//! context = step k-1 `[bins, v, omega]` with the steering sent at k-1;
//! targets = steps k-1 and k; the command is the predictive mean at target
//! k (z = the latent prior's mean, or a sample with `sample_z`). The
//! PI-AttNP's control prior at the targets is `[steer at k-1, g(k)]`. On the
//! first tick the context is the current step with steering 0. Res-MLP maps
//! step k alone. The steering is clipped to max_steer; speed follows the
//! paper's rule on the (filtered) steering.

use crate::cbf::{Cbf, CbfConfig};
use crate::ftg::SpeedConfig;
use crate::models::fast::{FastNp, FastPrior, FastResMlp};
use crate::models::{ControlPrior, Model, ModelKind, Net};
use crate::preprocess::{self, Features, Preprocessor};
use crate::runtime::{Drive, Observation, Policy};
use anyhow::{bail, Result};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use wire::json::PolicyReport;

/// v and omega from the odometry (0 before the first one).
pub fn velocities(obs: &Observation) -> (f32, f32) {
    obs.odom
        .map(|o| (o.linear[0] as f32, o.angular[2] as f32))
        .unwrap_or((0.0, 0.0))
}

/// A model's batch-1 plan (see [`crate::models::fast`]).
enum Plan {
    Np(Box<FastNp>),
    ResMlp(Box<FastResMlp>),
}

fn plan(model: &Model) -> Result<Plan> {
    Ok(match &model.net {
        Net::Np(np) => Plan::Np(Box::new(FastNp::from(np)?)),
        Net::ResMlp(m) => Plan::ResMlp(Box::new(FastResMlp::from(m)?)),
        Net::Prior(_) => {
            bail!("the prior MLP alone is not a controller: give pinp, attnp or resmlp weights")
        }
    })
}

/// A model's inference plan, built off the tick (see [`LearnedPolicy::swap`]).
pub struct Weights {
    config: crate::models::ModelConfig,
    plan: Plan,
}

impl Weights {
    pub fn new(model: &Model) -> Result<Self> {
        Ok(Self {
            config: model.config,
            plan: plan(model)?,
        })
    }
}

pub struct LearnedPolicy {
    config: crate::models::ModelConfig,
    plan: Plan,
    prior: Option<FastPrior>,
    rng: rand_chacha::ChaCha8Rng,
    z: Vec<f32>,
    ftg: crate::ftg::Ftg,
    pre: Preprocessor,
    features: Features,
    prev: Option<(Vec<f32>, f32)>,
    /// The NP's context (`prev`) is prepared ([`FastNp::prepare`]).
    ready: bool,
    x: Vec<f32>,
    pub sample_z: bool,
    pub speed: SpeedConfig,
    pub max_steer: f64,
    errors: u64,
    last_error: Option<String>,
}

impl LearnedPolicy {
    /// `prior` is required for a PI-AttNP whose control prior is `learned`.
    pub fn new(model: Model, prior: Option<Model>) -> Result<Self> {
        let c = model.config;
        if c.kind == ModelKind::Prior {
            bail!("the prior MLP alone is not a controller: give pinp, attnp or resmlp weights");
        }
        if c.kind == ModelKind::Pinp && c.control_prior == ControlPrior::Learned {
            match &prior {
                Some(p) if p.config.kind == ModelKind::Prior => {}
                Some(p) => bail!("--prior-weights hold a {} model, not the prior MLP", p.config.kind),
                None => bail!(
                    "this PI-AttNP uses the learned control prior: give --prior-weights (the published np_prior_weights.pth, or a `paddock train --model prior` output)"
                ),
            }
        }
        let prior = match &prior {
            Some(Model {
                net: Net::Prior(p), ..
            }) => Some(FastPrior::from(p)?),
            _ => None,
        };
        Ok(Self {
            pre: Preprocessor::new(c.preprocess),
            config: c,
            plan: plan(&model)?,
            prior,
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(0),
            z: Vec::new(),
            ftg: crate::ftg::Ftg::new(Default::default()),
            features: Features::default(),
            prev: None,
            ready: false,
            x: Vec::new(),
            sample_z: false,
            speed: SpeedConfig::default(),
            max_steer: 0.6981,
            errors: 0,
            last_error: None,
        })
    }

    pub fn kind(&self) -> ModelKind {
        self.config.kind
    }

    /// Seeds the latent sampling of `sample_z`.
    pub fn seed(&mut self, seed: u64) {
        self.rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    }

    /// Swaps in new weights of the same kind and inputs (between two ticks).
    pub fn set_model(&mut self, model: &Model) -> Result<()> {
        self.swap(Weights::new(model)?)
    }

    /// Swaps in weights prepared elsewhere (a pointer swap: no copy, no
    /// allocation on the tick).
    pub fn swap(&mut self, w: Weights) -> Result<()> {
        anyhow::ensure!(
            w.config.kind == self.config.kind
                && w.config.preprocess == self.config.preprocess
                && w.config.control_prior == self.config.control_prior,
            "new weights are a {} model with other inputs",
            w.config.kind
        );
        self.plan = w.plan;
        self.config = w.config;
        self.ready = false;
        Ok(())
    }

    fn control_prior(&mut self, ranges: &[f32], v: f32, omega: f32) -> f32 {
        match self.config.control_prior {
            ControlPrior::Ftg => self.ftg.compute(ranges).steer as f32,
            ControlPrior::MaxGapAngle => self.features.phi_star,
            ControlPrior::Learned => self
                .prior
                .as_mut()
                .expect("checked in new")
                .predict(&preprocess::prior_input(&self.features, v, omega)),
        }
    }

    /// The raw (unfiltered, unclipped) steering for this tick.
    fn steer(&mut self, obs: &Observation) -> Result<f32> {
        let scan = obs.scan;
        self.pre
            .features(
                &scan.ranges,
                scan.angle_min,
                scan.angle_increment,
                &mut self.features,
            )
            .map_err(anyhow::Error::msg)?;
        let (v, omega) = velocities(obs);
        preprocess::model_input(&self.features, v, omega, &mut self.x);
        let with_prior = self.config.kind == ModelKind::Pinp;
        let g = if with_prior {
            self.control_prior(&scan.ranges, v, omega)
        } else {
            0.0
        };
        match &mut self.plan {
            Plan::Np(np) => {
                // The context (the last tick's input and steering sent; at
                // the first tick this one's, with 0) is prepared after the
                // last command went out, unless nothing called `after_send`.
                if !self.ready {
                    let (px, py) = match &self.prev {
                        Some((x, y)) => (x.as_slice(), *y),
                        None => (self.x.as_slice(), 0.0),
                    };
                    np.prepare(px, py, self.sample_z);
                }
                self.ready = false;
                let z = if self.sample_z {
                    let lat = np.prepared();
                    self.z.clear();
                    for (m, s) in lat.mu.iter().zip(&lat.sigma) {
                        let e: f32 = StandardNormal.sample(&mut self.rng);
                        self.z.push(m + s * e);
                    }
                    Some(self.z.as_slice())
                } else {
                    None
                };
                Ok(np.decode_prepared(&self.x, g, z).0)
            }
            Plan::ResMlp(m) => Ok(m.predict(&self.x).0),
        }
    }
}

impl Policy for LearnedPolicy {
    fn act(&mut self, obs: &Observation) -> Drive {
        let steer = match self.steer(obs) {
            Ok(s) if s.is_finite() => (s as f64).clamp(-self.max_steer, self.max_steer),
            Ok(_) => {
                self.errors += 1;
                self.last_error = Some("the network returned a non-finite steering".into());
                0.0
            }
            Err(e) => {
                self.errors += 1;
                self.last_error = Some(format!("{e:#}"));
                0.0
            }
        };
        Drive {
            steer,
            speed: self.speed.speed(steer),
        }
    }

    /// The command actually sent (after any filter) becomes the next context.
    fn sent(&mut self, drive: Drive) {
        if self.features.bins.is_empty() {
            return;
        }
        let prev = self.prev.get_or_insert_with(|| (Vec::new(), 0.0));
        prev.0.clone_from(&self.x);
        prev.1 = drive.steer as f32;
        self.ready = false;
    }

    /// The next tick's context is this tick's input and the steering sent.
    fn after_send(&mut self) {
        if let (Plan::Np(np), Some((x, y)), false) = (&mut self.plan, &self.prev, self.ready) {
            np.prepare(x, *y, self.sample_z);
            self.ready = true;
        }
    }

    fn report(&self) -> PolicyReport {
        PolicyReport {
            model: Some(self.config.kind.to_string()),
            errors: Some(self.errors),
            last_error: self.last_error.clone(),
            ..PolicyReport::default()
        }
    }
}

/// Any policy with the CBF filter on its steering; the speed rule is applied
/// again to the filtered steering.
pub struct CbfFiltered {
    pub inner: Box<dyn Policy>,
    /// The filter, holding the speed rule it re-applies (`cbf.speed`).
    pub cbf: Cbf,
}

impl CbfFiltered {
    pub fn new(inner: Box<dyn Policy>, config: CbfConfig, speed: SpeedConfig) -> Self {
        let mut cbf = Cbf::new(config);
        cbf.speed = speed;
        Self { inner, cbf }
    }
}

impl Policy for CbfFiltered {
    fn act(&mut self, obs: &Observation) -> Drive {
        let raw = self.inner.act(obs);
        let (v, _) = velocities(obs);
        let s = obs.scan;
        let f = self.cbf.filter(
            &s.ranges,
            s.angle_min,
            s.angle_increment,
            v as f64,
            raw.steer,
        );
        if f.changed {
            Drive {
                steer: f.steer,
                speed: self.cbf.speed.speed(f.steer),
            }
        } else {
            raw
        }
    }

    fn sent(&mut self, drive: Drive) {
        self.cbf.sent(drive.steer);
        self.inner.sent(drive);
    }

    fn after_send(&mut self) {
        self.inner.after_send();
    }

    fn finish(&mut self) {
        self.inner.finish();
    }

    fn report(&self) -> PolicyReport {
        PolicyReport {
            cbf_changed: Some(self.cbf.changed),
            cbf_ticks: Some(self.cbf.ticks),
            cbf_infeasible: Some(self.cbf.infeasible),
            ..self.inner.report()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::ModelConfig;
    use wire::{LaserScan, Odometry};

    fn scans() -> Vec<(LaserScan, Odometry)> {
        (0..40)
            .map(|k| {
                let ranges = (0..1080)
                    .map(|i| 1.0 + ((i * 7 + k * 13) % 300) as f32 * 0.01)
                    .collect();
                let scan = LaserScan {
                    angle_min: -2.35,
                    angle_max: 2.35,
                    angle_increment: 4.7 / 1079.0,
                    range_max: 30.0,
                    ranges,
                    ..Default::default()
                };
                let odom = Odometry {
                    linear: [2.0 + k as f64 * 0.05, 0.0, 0.0],
                    angular: [0.0, 0.0, 0.1],
                    ..Default::default()
                };
                (scan, odom)
            })
            .collect()
    }

    /// Preparing the next context once the command is out (`after_send`)
    /// changes when the work is done, not what is decided: the same
    /// commands, to the bit, as a policy that prepares it in `act`; with
    /// the latent sampled too.
    #[test]
    fn the_context_prepared_after_the_send_decides_the_same() {
        for sample_z in [false, true] {
            let model = || Model::new_seeded(ModelConfig::new(ModelKind::Pinp), 3).unwrap();
            let mut early = LearnedPolicy::new(model(), None).unwrap();
            let mut late = LearnedPolicy::new(model(), None).unwrap();
            for p in [&mut early, &mut late] {
                p.sample_z = sample_z;
                p.seed(11);
            }
            for (scan, odom) in &scans() {
                let obs = Observation {
                    scan,
                    odom: Some(odom),
                };
                let a = crate::runtime::decide(&mut early, &obs);
                early.after_send();
                let b = crate::runtime::decide(&mut late, &obs);
                assert_eq!(a, b, "sample_z {sample_z}");
                assert!(a.steer.is_finite() && a.steer != 0.0, "{a:?}");
            }
        }
    }
}
