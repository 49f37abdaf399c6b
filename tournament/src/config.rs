//! Tournament configs (TOML, documented in `configs/tournaments/example.toml`).

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Who an entrant is.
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
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase")]
pub enum EntrantAgent {
    Ftg,
    Pinp,
    Attnp,
    Resmlp,
    /// A program in any language that joins each race as an external agent.
    Command,
}

impl EntrantAgent {
    /// The car's driver in each race.
    pub fn driver(self) -> race::Driver {
        match self {
            Self::Ftg => race::Driver::Ftg,
            Self::Pinp => race::Driver::Pinp,
            Self::Attnp => race::Driver::Attnp,
            Self::Resmlp => race::Driver::Resmlp,
            Self::Command => race::Driver::External,
        }
    }
    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// A competitor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Entrant {
    /// Display name (any text); its car is named after it.
    pub name: String,
    pub agent: EntrantAgent,
    /// Agent parameters, as a race config's car `params` (weights, cbf, ...).
    #[serde(default)]
    pub params: toml::Table,
    /// For `command`: the program and its arguments; `{race}`, `{car}` and
    /// `{endpoint}` are replaced for each race.
    #[serde(default)]
    pub command: Vec<String>,
    /// A training run's `metrics.csv` (or its folder) for the report's curves.
    #[serde(default)]
    pub training: Option<PathBuf>,
}

impl Entrant {
    pub fn new(name: &str, agent: EntrantAgent, params: toml::Table) -> Self {
        Self {
            name: name.into(),
            agent,
            params,
            command: Vec::new(),
            training: None,
        }
    }

    /// Its car's name in every race.
    pub fn car(&self) -> String {
        car_name(&self.name)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TimeTrial {
    pub laps: u32,
}

impl Default for TimeTrial {
    fn default() -> Self {
        Self { laps: 5 }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Format {
    /// Every pair of entrants, each pair from both grid orders.
    RoundRobin,
    /// All entrants in one race, the grid rotated each round.
    Field,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HeadToHead {
    pub laps: u32,
    pub format: Format,
    /// Field: races per track (grid rotated by one each); 0 = one per entrant.
    pub rounds: usize,
}

impl Default for HeadToHead {
    fn default() -> Self {
        Self {
            laps: 3,
            format: Format::RoundRobin,
            rounds: 0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TournamentConfig {
    #[serde(default = "default_name")]
    pub name: String,
    #[serde(default)]
    pub seed: u64,
    pub tracks: Vec<String>,
    pub entrants: Vec<Entrant>,
    #[serde(default)]
    pub time_trial: Option<TimeTrial>,
    #[serde(default)]
    pub head_to_head: Option<HeadToHead>,
    /// Sim seconds per race before it is called.
    #[serde(default = "default_time_limit")]
    pub time_limit: f64,
    /// LiDAR noise std (m) for every race (default: the arena's).
    #[serde(default)]
    pub noise_std: Option<f64>,
    /// Seconds a race waits for its agents to join.
    #[serde(default = "default_start_timeout")]
    pub start_timeout_s: f64,
}

fn default_name() -> String {
    "tournament".into()
}
fn default_time_limit() -> f64 {
    600.0
}
fn default_start_timeout() -> f64 {
    20.0
}

/// A car name from a display name: [A-Za-z0-9_.-] only.
pub fn car_name(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "_.-".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() {
        "car".into()
    } else {
        s
    }
}

impl TournamentConfig {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let c: Self = toml::from_str(&text)
            .with_context(|| format!("{}: invalid tournament config", path.display()))?;
        c.validate()
            .with_context(|| format!("{}", path.display()))?;
        Ok(c)
    }

    pub fn validate(&self) -> Result<()> {
        if self.entrants.is_empty() || self.tracks.is_empty() {
            bail!("a tournament needs at least one entrant and one track");
        }
        if self.time_trial.is_none() && self.head_to_head.is_none() {
            bail!("no events: add [time_trial] and/or [head_to_head]");
        }
        let mut names = std::collections::HashSet::new();
        for e in &self.entrants {
            if !names.insert(e.car()) {
                bail!(
                    "entrants: {:?} is used twice (car names must differ)",
                    e.name
                );
            }
            match e.agent {
                EntrantAgent::Command if e.command.is_empty() => bail!(
                    "entrants: {}: agent = \"command\" needs command = [...]",
                    e.name
                ),
                EntrantAgent::Command | EntrantAgent::Ftg => {}
                a if !e.params.contains_key("weights") => {
                    bail!("entrants: {}: a {a} entrant needs params.weights", e.name)
                }
                _ => {}
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_example_loads_and_mistakes_name_the_entrant() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/tournaments/example.toml");
        let c = TournamentConfig::load(&p).unwrap();
        assert_eq!(c.entrants.len(), 3);
        assert_eq!(c.entrants[2].car(), "Python_FTG");
        let bad = |t: &str| {
            toml::from_str::<TournamentConfig>(t)
                .map_err(|e| e.to_string())
                .and_then(|c| c.validate().map_err(|e| e.to_string()))
                .unwrap_err()
        };
        let head = "tracks = [\"t\"]\n[time_trial]\n";
        assert!(bad(&format!(
            "{head}[[entrants]]\nname = \"a\"\nagent = \"pinp\""
        ))
        .contains("params.weights"));
        assert!(bad(&format!(
            "{head}[[entrants]]\nname = \"a\"\nagent = \"command\""
        ))
        .contains("command = [...]"));
        assert!(bad(&format!("{head}[[entrants]]\nname = \"a b\"\nagent = \"ftg\"\n[[entrants]]\nname = \"a_b\"\nagent = \"ftg\"")).contains("twice"));
        assert!(bad(&format!(
            "{head}[[entrants]]\nname = \"a\"\nagent = \"mpc\""
        ))
        .contains("unknown variant"));
        assert!(
            bad("tracks = [\"t\"]\n[[entrants]]\nname = \"a\"\nagent = \"ftg\"")
                .contains("no events")
        );
    }
}
