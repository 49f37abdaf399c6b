//! Race configs (TOML, documented in `configs/races/`).

use anyhow::{bail, Context, Result};
use arena::{CollisionPolicy, Integrator, LidarConfig, VehicleParams};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    #[default]
    Lockstep,
    Realtime,
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "lockstep" => Ok(Self::Lockstep),
            "realtime" => Ok(Self::Realtime),
            o => Err(format!(
                "unknown mode {o:?} (expected lockstep or realtime)"
            )),
        }
    }
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Self::Lockstep => "lockstep",
            Self::Realtime => "realtime",
        }
    }
}

/// One car: its name, who drives it, and overrides.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CarConfig {
    pub name: String,
    /// `ftg`, `pinp`, `attnp`, `resmlp`, or `external` (an agent the user starts).
    pub agent: String,
    /// Agent parameters: `weights`, `prior_weights`, `cbf`, `cbf_params`,
    /// `sample_z`, `speed`; for `ftg` also the FtgConfig fields.
    #[serde(default)]
    pub params: toml::Table,
    /// Vehicle parameter overrides for this car.
    #[serde(default)]
    pub vehicle: toml::Table,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RaceConfig {
    /// Race name: the `<race>` of every key expression.
    pub name: String,
    /// Built-in track name, map yaml, centerline csv or track folder.
    pub track: String,
    pub laps: u32,
    pub time_limit: f64,
    pub mode: Mode,
    pub rate_hz: f64,
    pub integrator: Integrator,
    pub seed: u64,
    pub collision: CollisionPolicy,
    /// Lockstep: wall time to wait for each car's command a tick.
    pub deadline_ms: f64,
    /// Consecutive missed deadlines after which a car retires.
    pub max_missed: u32,
    /// Wall seconds to wait for every agent before the start.
    pub start_timeout_s: f64,
    pub lidar: LidarConfig,
    /// Vehicle overrides for every car.
    pub vehicle: toml::Table,
    pub cars: Vec<CarConfig>,
}

impl Default for RaceConfig {
    fn default() -> Self {
        Self {
            name: "paddock".into(),
            track: crate::builtin::DEFAULT_TRACK.into(),
            laps: 3,
            time_limit: 600.0,
            mode: Mode::Lockstep,
            rate_hz: 100.0,
            integrator: Integrator::Rk4,
            seed: 0,
            collision: CollisionPolicy::Respawn,
            deadline_ms: 100.0,
            max_missed: 100,
            start_timeout_s: 30.0,
            lidar: LidarConfig::default(),
            vehicle: toml::Table::new(),
            cars: (1..=3)
                .map(|i| CarConfig {
                    name: format!("car{i}"),
                    agent: "ftg".into(),
                    params: Default::default(),
                    vehicle: Default::default(),
                })
                .collect(),
        }
    }
}

impl RaceConfig {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let c: Self = toml::from_str(&text)
            .with_context(|| format!("{}: invalid race config", path.display()))?;
        c.validate()
            .with_context(|| format!("{}", path.display()))?;
        Ok(c)
    }

    pub fn validate(&self) -> Result<()> {
        if !wire::keys::valid_name(&self.name) {
            bail!("name {:?}: use letters, digits, '_', '-', '.'", self.name);
        }
        if self.cars.is_empty() {
            bail!("cars: at least one car is needed");
        }
        if self.laps == 0 {
            bail!("laps: must be at least 1");
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            bail!("rate_hz: must be > 0");
        }
        if !(self.deadline_ms.is_finite() && self.deadline_ms > 0.0) {
            bail!("deadline_ms: must be > 0");
        }
        let mut names = std::collections::HashSet::new();
        for c in &self.cars {
            if !wire::keys::valid_name(&c.name) {
                bail!(
                    "cars: name {:?}: use letters, digits, '_', '-', '.'",
                    c.name
                );
            }
            if !names.insert(&c.name) {
                bail!("cars: name {:?} is used twice", c.name);
            }
            if c.agent != "external" && !crate::agent_cmd::KINDS.contains(&c.agent.as_str()) {
                bail!(
                    "cars: {}: unknown agent {:?} (expected {} or external)",
                    c.name,
                    c.agent,
                    crate::agent_cmd::KINDS.join(", ")
                );
            }
            if c.agent != "ftg" && c.agent != "external" && !c.params.contains_key("weights") {
                bail!(
                    "cars: {}: a {} agent needs params.weights (a .safetensors of ours or a published .pth)",
                    c.name,
                    c.agent
                );
            }
            self.vehicle_params(c)?;
        }
        Ok(())
    }

    /// Step length in nanoseconds (stamps are integer multiples of it).
    pub fn dt_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }

    /// The car's vehicle parameters: defaults, then race, then car overrides.
    pub fn vehicle_params(&self, car: &CarConfig) -> Result<VehicleParams> {
        let mut table = toml::Table::try_from(VehicleParams::default())?;
        for (k, v) in self.vehicle.iter().chain(car.vehicle.iter()) {
            table.insert(k.clone(), v.clone());
        }
        VehicleParams::deserialize(table)
            .with_context(|| format!("vehicle overrides of car {}", car.name))
    }
}
