//! Race configs (TOML, documented in `configs/races/default.toml`).

use anyhow::{bail, Context, Result};
use arena::{CollisionPolicy, Integrator, LidarConfig, VehicleParams};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// How the arena's clock runs.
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
    strum::IntoStaticStr,
    strum::VariantNames,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase")]
pub enum Mode {
    /// Each tick waits (up to the deadline) for every car's command.
    #[default]
    Lockstep,
    /// Ticks on the wall clock with each car's latest command.
    Realtime,
}

impl Mode {
    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// Who drives a car.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::Display,
    strum::IntoStaticStr,
    strum::VariantNames,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase")]
pub enum Driver {
    Ftg,
    Pinp,
    Attnp,
    Resmlp,
    /// An agent the user starts (any language that speaks Zenoh).
    External,
}

impl Driver {
    pub fn name(self) -> &'static str {
        self.into()
    }
    /// The policy the race starts for this car (None: external).
    pub fn kind(self) -> Option<agents::Kind> {
        match self {
            Self::Ftg => Some(agents::Kind::Ftg),
            Self::Pinp => Some(agents::Kind::Pinp),
            Self::Attnp => Some(agents::Kind::Attnp),
            Self::Resmlp => Some(agents::Kind::Resmlp),
            Self::External => None,
        }
    }
}

/// One car: its name, who drives it, and overrides.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CarConfig {
    pub name: String,
    /// `ftg`, `pinp`, `attnp`, `resmlp`, or `external` (an agent the user starts).
    pub agent: Driver,
    /// Agent parameters: `weights`, `prior_weights`, `cbf`, `cbf_params`,
    /// `sample_z`, `speed`; for `ftg` also the FtgConfig fields.
    #[serde(default)]
    pub params: toml::Table,
    /// Vehicle parameter overrides for this car.
    #[serde(default)]
    pub vehicle: toml::Table,
}

impl CarConfig {
    pub fn new(name: impl Into<String>, agent: Driver) -> Self {
        Self {
            name: name.into(),
            agent,
            params: Default::default(),
            vehicle: Default::default(),
        }
    }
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
            track: arena::builtin::DEFAULT_TRACK.into(),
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
                .map(|i| CarConfig::new(format!("car{i}"), Driver::Ftg))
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
            if !matches!(c.agent, Driver::Ftg | Driver::External)
                && !c.params.contains_key("weights")
            {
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

    /// The settings of the simulator's race.
    pub fn settings(&self) -> arena::RaceSettings {
        arena::RaceSettings {
            laps: self.laps,
            time_limit: self.time_limit,
            dt: self.dt_ns() as f64 * 1e-9,
            integrator: self.integrator,
            seed: self.seed,
            collision: self.collision,
            lidar: self.lidar,
        }
    }

    /// The simulator's cars.
    pub fn car_specs(&self) -> Result<Vec<arena::CarSpec>> {
        self.cars
            .iter()
            .map(|c| {
                Ok(arena::CarSpec {
                    name: c.name.clone(),
                    params: self.vehicle_params(c)?,
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_configs_load_and_bad_ones_name_the_field() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/races");
        for f in ["default.toml", "external.toml", "spielberg_ftg.toml"] {
            let c = RaceConfig::load(&dir.join(f)).unwrap();
            assert!(!c.cars.is_empty());
        }
        let bad = |text: &str| {
            toml::from_str::<RaceConfig>(text)
                .map_err(|e| e.to_string())
                .and_then(|c| c.validate().map_err(|e| format!("{e:#}")))
                .unwrap_err()
        };
        assert!(bad("laps = 0").contains("laps"));
        assert!(bad("mode = \"warp\"").contains("lockstep"));
        let e = bad("[[cars]]\nname = \"a\"\nagent = \"pinp\"");
        assert!(e.contains("params.weights"), "{e}");
        let e =
            bad("[[cars]]\nname = \"a\"\nagent = \"ftg\"\n[[cars]]\nname = \"a\"\nagent = \"ftg\"");
        assert!(e.contains("twice"), "{e}");
    }
}
