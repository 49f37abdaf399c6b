//! Race configs (TOML, documented in `configs/races/default.toml`).

use arena::{CollisionPolicy, Integrator, LidarConfig, VehicleParams};
use bounds::{Fields, Invalid};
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

/// A car's agent parameters as the agent will read them.
pub fn car_params(c: &CarConfig) -> Result<agents::PolicyParams, Invalid> {
    finite_floats(&Fields::new(format!("cars: {}: params", c.name)), &c.params)?;
    agents::PolicyParams::deserialize(toml::Value::Table(c.params.clone())).map_err(|e| {
        Invalid::config(format!(
            "cars: {}: params: {}",
            c.name,
            one_line(&e.to_string())
        ))
    })
}

/// Every float in a table (and its tables) is finite: JSON, which the
/// agents read their parameters as, has no NaN or infinity.
fn finite_floats(f: &Fields, t: &toml::Table) -> Result<(), Invalid> {
    for (k, v) in t {
        match v {
            toml::Value::Float(x) => f.finite(k, *x)?,
            toml::Value::Table(inner) => finite_floats(&f.nested(k), inner)?,
            _ => {}
        }
    }
    Ok(())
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
    /// Start pose `[x, y, yaw]`: where the start/finish line is and which
    /// way the cars race. A map without a centerline has one extracted
    /// through it (default `[0, 0, 0]`, as f1tenth_gym_ros starts).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start: Option<[f64; 3]>,
    pub laps: u32,
    pub time_limit: f64,
    pub mode: Mode,
    pub rate_hz: f64,
    pub integrator: Integrator,
    pub seed: u64,
    pub collision: CollisionPolicy,
    /// Retire a car that has driven this far (m) backwards from the
    /// farthest point it reached (unset: never; a wrong-way event and
    /// `wrong_way_m` in the results either way).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wrong_way_retire_m: Option<f64>,
    /// Lockstep: wall time to wait for each car's command a tick.
    pub deadline_ms: f64,
    /// Consecutive missed deadlines after which a car retires.
    pub max_missed: u32,
    /// Wall seconds to wait for every agent before the start.
    pub start_timeout_s: f64,
    pub lidar: LidarConfig,
    /// What `race.mcap` keeps.
    pub log: LogConfig,
    /// Vehicle overrides for every car.
    pub vehicle: toml::Table,
    pub cars: Vec<CarConfig>,
}

/// How much of a race `race.mcap` keeps. Scans are 85 % of a full-rate
/// log (1,080 noisy floats, 100 times a second: about 23 MB a car-minute);
/// at the default rates a log is about 2.5 MB a car-minute and still has
/// every drive command, event and status sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LogConfig {
    /// Scans logged per sim second (every tick when at least the race's rate).
    pub scan_hz: f64,
    /// Odometry logged per sim second.
    pub odom_hz: f64,
    /// Every scan and odometry of every tick (what `paddock collect` keeps).
    pub full: bool,
}

impl Default for LogConfig {
    fn default() -> Self {
        Self {
            scan_hz: 10.0,
            odom_hz: 25.0,
            full: false,
        }
    }
}

impl LogConfig {
    pub const FULL: Self = Self {
        scan_hz: 10_000.0,
        odom_hz: 10_000.0,
        full: true,
    };

    /// | field | range |
    /// |---|---|
    /// | scan_hz, odom_hz | (0, 10000] |
    pub fn validate(&self, f: &Fields) -> Result<(), Invalid> {
        f.positive("scan_hz", self.scan_hz, 10_000.0)?;
        f.positive("odom_hz", self.odom_hz, 10_000.0)?;
        Ok(())
    }

    /// Ticks between two logged (scan, odometry) at `rate_hz` ticks a second.
    pub fn every(&self, rate_hz: f64) -> (u64, u64) {
        if self.full {
            return (1, 1);
        }
        let every = |hz: f64| ((rate_hz / hz).round() as u64).max(1);
        (every(self.scan_hz), every(self.odom_hz))
    }
}

impl Default for RaceConfig {
    fn default() -> Self {
        Self {
            name: "paddock".into(),
            track: arena::builtin::DEFAULT_TRACK.into(),
            start: None,
            laps: 3,
            time_limit: 600.0,
            mode: Mode::Lockstep,
            rate_hz: 100.0,
            integrator: Integrator::Rk4,
            seed: 0,
            collision: CollisionPolicy::Respawn,
            wrong_way_retire_m: None,
            deadline_ms: 100.0,
            max_missed: 100,
            start_timeout_s: 30.0,
            lidar: LidarConfig::default(),
            log: LogConfig::default(),
            vehicle: toml::Table::new(),
            cars: (1..=3)
                .map(|i| CarConfig::new(format!("car{i}"), Driver::Ftg))
                .collect(),
        }
    }
}

/// The most cars a race takes.
pub const MAX_CARS: usize = 64;

/// Reads a TOML config into its struct; errors name the file.
pub fn load_toml<T: serde::de::DeserializeOwned>(path: &Path, what: &str) -> Result<T, Invalid> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Invalid::config(format!("cannot read: {e}")).in_file(path))?;
    toml::from_str(&text).map_err(|e| {
        Invalid::config(format!("invalid {what}: {}", one_line(&e.to_string()))).in_file(path)
    })
}

/// A start pose: finite, within the track extent limit.
pub fn check_start(f: &Fields, [x, y, yaw]: [f64; 3]) -> Result<(), Invalid> {
    let extent = arena::limits::Limits::get().extent_m;
    f.float("start[0] (x)", x, -extent, extent)?;
    f.float("start[1] (y)", y, -extent, extent)?;
    f.float("start[2] (yaw)", yaw, -100.0, 100.0)?;
    Ok(())
}

/// A multi-line parser message as one line.
pub fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// A name that is one chunk of a key expression.
pub fn check_name(f: &Fields, field: &str, name: &str) -> Result<(), Invalid> {
    if wire::keys::valid_name(name) {
        Ok(())
    } else {
        Err(f.invalid(
            field,
            format!("{name:?}"),
            "a name of letters, digits, '_', '-', '.'",
        ))
    }
}

impl RaceConfig {
    /// The race's track, with its start pose applied.
    /// Its start grid is checked here, before anything starts: a start
    /// pose off the map or in a wall is refused naming `start`.
    pub fn load_track(&self) -> Result<arena::Track, Invalid> {
        let track = arena::resolve_track_at(&self.track, self.start)
            .map_err(|e| Invalid::config(format!("track: {e}")))?;
        let specs = self.car_specs()?;
        let (length, width) = specs.iter().fold((0.0f64, 0.0f64), |(l, w), c| {
            (l.max(c.params.length), w.max(c.params.width))
        });
        if let Err(e) = track.start_grid(specs.len().max(1), length, width) {
            return Err(match self.start {
                Some([x, y, yaw]) => Fields::new("").invalid(
                    "start",
                    format!("[{x}, {y}, {yaw}]"),
                    format!(
                        "a pose on {}'s track, the grid clear of walls ({e})",
                        self.track
                    ),
                ),
                None => Invalid::config(format!("track: {e}")),
            });
        }
        Ok(track)
    }

    /// Reads and checks a race config.
    pub fn load(path: &Path) -> Result<Self, Invalid> {
        let c: Self = load_toml(path, "race config")?;
        c.validate().map_err(|e| e.in_file(path))?;
        Ok(c)
    }

    /// Every field in its range (documented in `configs/races/default.toml`):
    ///
    /// | field | range |
    /// |---|---|
    /// | laps | [1, 10000] |
    /// | time_limit | (0, 1e6] s |
    /// | rate_hz | [1, 10000] |
    /// | deadline_ms | (0, 60000] |
    /// | max_missed | [1, 1000000] |
    /// | start_timeout_s | [0, 3600] |
    /// | cars | 1 to 64, unique names |
    /// | lidar, vehicle, cars.vehicle | [`arena::LidarConfig::validate`], [`arena::VehicleParams::validate`] |
    /// | cars.params | [`agents::PolicyParams::validate`] |
    pub fn validate(&self) -> Result<(), Invalid> {
        let f = Fields::new("");
        check_name(&f, "name", &self.name)?;
        if let Some(start) = self.start {
            check_start(&f, start)?;
        }
        f.int("laps", self.laps, 1, 10_000)?;
        f.positive("time_limit", self.time_limit, 1e6)?;
        f.float("rate_hz", self.rate_hz, 1.0, 10_000.0)?;
        f.positive("deadline_ms", self.deadline_ms, 60_000.0)?;
        if let Some(m) = self.wrong_way_retire_m {
            f.float("wrong_way_retire_m", m, 1.0, 1e6)?;
        }
        f.int("max_missed", self.max_missed, 1, 1_000_000)?;
        f.float("start_timeout_s", self.start_timeout_s, 0.0, 3600.0)?;
        self.lidar.validate(&f.nested("lidar"))?;
        self.log.validate(&f.nested("log"))?;
        f.int("cars", self.cars.len(), 1, MAX_CARS)
            .map_err(|_| f.invalid("cars", self.cars.len(), format!("1 to {MAX_CARS} cars")))?;
        let mut names = std::collections::HashSet::new();
        for (i, c) in self.cars.iter().enumerate() {
            let at = format!("cars[{i}]");
            check_name(&f.nested(&at), "name", &c.name)?;
            if !names.insert(&c.name) {
                return Err(f.invalid(
                    &format!("{at}.name"),
                    format!("{:?}", c.name),
                    "a name no other car has",
                ));
            }
            self.vehicle_params(c)?
                .validate(&f.nested(&format!("{at}.vehicle")))?;
            if let Some(kind) = c.agent.kind() {
                car_params(c)?
                    .validate(kind, false)
                    .map_err(|e| e.under(&format!("{at}.params")))?;
            }
        }
        Ok(())
    }

    /// Step length in nanoseconds (stamps are integer multiples of it).
    pub fn dt_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }

    /// The car's vehicle parameters: defaults, then race, then car overrides.
    pub fn vehicle_params(&self, car: &CarConfig) -> Result<VehicleParams, Invalid> {
        let mut table = toml::Table::try_from(VehicleParams::default())
            .map_err(|e| Invalid::config(e.to_string()))?;
        for (k, v) in self.vehicle.iter().chain(car.vehicle.iter()) {
            table.insert(k.clone(), v.clone());
        }
        VehicleParams::deserialize(table).map_err(|e| {
            Invalid::config(format!(
                "vehicle overrides of car {}: {}",
                car.name,
                one_line(&e.to_string())
            ))
        })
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
            wrong_way_retire_m: self.wrong_way_retire_m,
        }
    }

    /// The simulator's cars.
    pub fn car_specs(&self) -> Result<Vec<arena::CarSpec>, Invalid> {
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
        assert_eq!(
            bad("laps = 0"),
            "laps = 0: expected an integer in [1, 10000]"
        );
        assert!(bad("mode = \"warp\"").contains("lockstep"));
        let e = bad("[[cars]]\nname = \"a\"\nagent = \"pinp\"");
        assert!(
            e.contains("cars[0].params: a pinp agent needs weights (params.weights"),
            "{e}"
        );
        assert_eq!(
            bad("rate_hz = 1e12"),
            "rate_hz = 1000000000000: expected a number in [1, 10000]"
        );
        assert!(bad("start_timeout_s = -1").starts_with("start_timeout_s = -1"));
        assert!(bad("start_timeout_s = nan").starts_with("start_timeout_s = NaN"));
        assert!(
            bad("deadline_ms = 1e30").starts_with("deadline_ms = 1000000000000000000000000000000")
        );
        assert!(bad("[lidar]\nbeams = 0").starts_with("lidar.beams = 0"));
        // The LiDAR model: a name it knows, and no mount offset with f1tenth_gym's.
        let e = bad("[lidar]\nmodel = \"warp\"");
        assert!(
            e.contains("warp") && e.contains("exact") && e.contains("gym"),
            "{e}"
        );
        assert!(bad("[lidar]\nmodel = \"gym\"\nmount_offset = 0.1")
            .starts_with("lidar.mount_offset = 0.1: expected 0 with model = \"gym\""));
        let e = bad("collision = \"bounce\"");
        assert!(e.contains("bounce") && e.contains("gym"), "{e}");
        assert!(bad("[vehicle]\nm = 0").starts_with("cars[0].vehicle.m = 0"));
        let e = bad("[[cars]]\nname = \"a\"\nagent = \"ftg\"\nparams = { bubble = -3 }");
        assert!(
            e.contains("cars[0].params: bubble: invalid value: integer `-3`"),
            "{e}"
        );
        let e =
            bad("[[cars]]\nname = \"a\"\nagent = \"ftg\"\n[[cars]]\nname = \"a\"\nagent = \"ftg\"");
        assert!(e.contains("a name no other car has"), "{e}");
        // The start pose, the log rates, the wrong-way rule.
        assert!(bad("start = [1e9, 0.0, 0.0]").starts_with("start[0] (x) = 1000000000"));
        assert!(bad("start = [0.0, nan, 0.0]").starts_with("start[1] (y) = NaN"));
        assert!(bad("start = [0.0, 0.0]").contains("start"));
        assert!(bad("[log]\nscan_hz = 0").starts_with("log.scan_hz = 0"));
        assert!(bad("[log]\nodom_hz = -25").starts_with("log.odom_hz = -25"));
        assert!(bad("[log]\nscan_hz = inf").starts_with("log.scan_hz = inf"));
        assert!(bad("wrong_way_retire_m = 0.5").starts_with("wrong_way_retire_m = 0.5"));
        let ok: RaceConfig =
            toml::from_str("start = [1.0, 2.0, 3.1]\nwrong_way_retire_m = 50\n[log]\nfull = true")
                .unwrap();
        ok.validate().unwrap();
        assert_eq!(ok.log.every(ok.rate_hz), (1, 1));
        assert_eq!(RaceConfig::default().log.every(100.0), (10, 4));
    }
}
