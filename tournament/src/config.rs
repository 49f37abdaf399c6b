//! Tournament configs (TOML, documented in `configs/tournaments/example.toml`).

use bounds::{Fields, Invalid};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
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
    /// A league team's own agent, on its own host, joining through
    /// `paddock serve`'s router (`team = "NAME"`; its car is named after
    /// the team).
    Remote,
}

impl EntrantAgent {
    /// The car's driver in each race.
    pub fn driver(self) -> race::Driver {
        match self {
            Self::Ftg => race::Driver::Ftg,
            Self::Pinp => race::Driver::Pinp,
            Self::Attnp => race::Driver::Attnp,
            Self::Resmlp => race::Driver::Resmlp,
            Self::Command | Self::Remote => race::Driver::External,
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
    /// For `remote`: the team (as `paddock teams add` named it).
    #[serde(default)]
    pub team: Option<String>,
}

impl Entrant {
    pub fn new(name: &str, agent: EntrantAgent, params: toml::Table) -> Self {
        Self {
            name: name.into(),
            agent,
            params,
            command: Vec::new(),
            training: None,
            team: None,
        }
    }

    /// Its car's name in every race: a remote team's is the team's name (the
    /// router's access rules name it, and cannot change between races).
    pub fn car(&self) -> String {
        match (&self.team, self.agent) {
            (Some(team), EntrantAgent::Remote) => team.clone(),
            _ => car_name(&self.name),
        }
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
    /// Every race's LiDAR model: `exact` or `gym` (f1tenth_gym's ray
    /// marching; default: the arena's, exact).
    #[serde(default)]
    pub lidar_model: Option<arena::LidarModel>,
    /// Seconds a race waits for its agents to join.
    #[serde(default = "default_start_timeout")]
    pub start_timeout_s: f64,
    /// What a collision does in every race (default: respawn).
    #[serde(default)]
    pub collision: arena::CollisionPolicy,
    /// What every race's `race.mcap` keeps (a race config's `[log]`).
    #[serde(default)]
    pub log: race::config::LogConfig,
    /// Start poses `[x, y, yaw]` by track (as written in `tracks`): where
    /// the start/finish line is and which way the cars race there.
    #[serde(default)]
    pub starts: BTreeMap<String, [f64; 3]>,
    /// Every race's mode (default: the race config's, lockstep).
    #[serde(default)]
    pub mode: Option<race::Mode>,
    /// Lockstep: how long a tick waits for the commands (ms; default the
    /// race config's). Across sites it must exceed the round trip.
    #[serde(default)]
    pub deadline_ms: Option<f64>,
    /// Spread the races over `paddock worker` hosts (`league::coordinator`).
    #[serde(default)]
    pub workers: Option<WorkersConfig>,
}

/// `[workers]`: where the coordinator meets its workers and how many it
/// waits for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorkersConfig {
    /// Zenoh endpoints the coordinator connects to (a router the workers
    /// also reach).
    pub connect: Vec<String>,
    /// Endpoints it listens on for the workers (default, with no `connect`
    /// either: tcp/127.0.0.1:7448, this host's workers).
    pub listen: Vec<String>,
    /// Workers (besides this host) present before the first race is
    /// handed out: [0, 64].
    pub min: i64,
    /// Races this host runs itself beside the workers (default: `--jobs`;
    /// 0: none): [0, 64].
    pub local_slots: Option<i64>,
    /// Seconds a worker's token may be gone (its link lost) before its races
    /// go to others: [0, 600].
    pub grace_s: f64,
    /// A folder of `paddock teams add NAME --role worker`: the coordinator
    /// then runs a Zenoh router on `listen` with their credentials and the
    /// generated access control (docs/workers.md, Security).
    pub teams: Option<PathBuf>,
    /// The router's TLS certificate and key (PEM), for quic/ and tls/
    /// listeners.
    pub tls_cert: Option<PathBuf>,
    pub tls_key: Option<PathBuf>,
}

impl Default for WorkersConfig {
    fn default() -> Self {
        Self {
            connect: Vec::new(),
            listen: Vec::new(),
            min: 1,
            local_slots: None,
            grace_s: 3.0,
            teams: None,
            tls_cert: None,
            tls_key: None,
        }
    }
}

impl WorkersConfig {
    /// The ranges of the table's doc.
    pub fn validate(&self, f: &Fields) -> Result<(), Invalid> {
        f.int("min", self.min, 0, 64)?;
        if let Some(n) = self.local_slots {
            f.int("local_slots", n, 0, 64)?;
        }
        f.float("grace_s", self.grace_s, 0.0, 600.0)?;
        if self.teams.is_some() && self.listen.is_empty() {
            return Err(f.invalid("listen", "[]", "an endpoint to listen on, with teams"));
        }
        if self.tls_cert.is_some() != self.tls_key.is_some() {
            return Err(f.invalid(
                "tls_cert",
                format!("{:?}", self.tls_cert),
                "tls_cert and tls_key together",
            ));
        }
        // Beyond loopback, only workers with credentials get in.
        if self.teams.is_none() {
            if let Some((i, e)) = self.listen.iter().enumerate().find(|(_, e)| !loopback(e)) {
                return Err(f.invalid(
                    &format!("listen[{i}]"),
                    e,
                    "a loopback endpoint, or `teams` (workers with credentials and access control: docs/workers.md)",
                ));
            }
        }
        let secure = |e: &String| e.starts_with("quic/") || e.starts_with("tls/");
        if self.teams.is_some() && self.tls_cert.is_none() && self.listen.iter().any(secure) {
            return Err(f.invalid(
                "tls_cert",
                "none",
                "a certificate for the quic/ or tls/ listener",
            ));
        }
        for (k, eps) in [("connect", &self.connect), ("listen", &self.listen)] {
            for (i, e) in eps.iter().enumerate() {
                if !e.contains('/') {
                    return Err(f.invalid(
                        &format!("{k}[{i}]"),
                        e,
                        "an endpoint, e.g. tcp/HOST:7448",
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Whether endpoint `proto/host:port` listens on loopback only.
fn loopback(endpoint: &str) -> bool {
    let addr = endpoint.split_once('/').map_or(endpoint, |(_, a)| a);
    let host = addr.rsplit_once(':').map_or(addr, |(h, _)| h);
    host.starts_with("127.") || matches!(host, "localhost" | "[::1]" | "::1")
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

/// Whether `program` names a file, or one on the PATH.
fn program_exists(program: &str) -> bool {
    if program.contains('/') {
        return Path::new(program).is_file();
    }
    std::env::var_os("PATH")
        .is_some_and(|paths| std::env::split_paths(&paths).any(|d| d.join(program).is_file()))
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
    /// Reads and checks a tournament config, and what it names: every
    /// track loads, every command entrant's program is there.
    pub fn load(path: &Path) -> Result<Self, Invalid> {
        let c: Self = race::config::load_toml(path, "tournament config")?;
        c.validate().map_err(|e| e.in_file(path))?;
        c.check_files().map_err(|e| e.in_file(path))?;
        Ok(c)
    }

    /// Every track loads and every command entrant's program exists.
    pub fn check_files(&self) -> Result<(), Invalid> {
        for (i, t) in self.tracks.iter().enumerate() {
            let start = self.starts.get(t).copied();
            let track = arena::resolve_track_at(t, start)
                .map_err(|e| Invalid::config(format!("tracks[{i}]: {e}")))?;
            // The pole car's place: a start off the map or in a wall is
            // refused here, before any race starts.
            let body = arena::VehicleParams::default();
            if let (Some([x, y, yaw]), Err(e)) =
                (start, track.start_grid(1, body.length, body.width))
            {
                return Err(bounds::Fields::new("").invalid(
                    &format!("starts.{t:?}"),
                    format!("[{x}, {y}, {yaw}]"),
                    format!("a pose on the track clear of walls ({e})"),
                ));
            }
        }
        for (i, e) in self.entrants.iter().enumerate() {
            if let Some(program) = e.command.first() {
                if !program_exists(program) {
                    return Err(Invalid::config(format!(
                        "entrants[{i}]: {}: command {program:?}: no such program",
                        e.name
                    )));
                }
            }
        }
        Ok(())
    }

    /// Every field in its range (documented in `configs/tournaments/example.toml`):
    ///
    /// | field | range |
    /// |---|---|
    /// | tracks | 1 to 100 |
    /// | entrants | 1 to 64, distinct car names |
    /// | time_limit | (0, 1e6] s |
    /// | start_timeout_s | [0, 3600] s |
    /// | noise_std | [0, 10] m |
    /// | time_trial.laps, head_to_head.laps | [1, 10000] |
    /// | head_to_head.rounds | [0, 1000] |
    /// | workers.min, workers.local_slots | [0, 64] |
    /// | workers.grace_s | [0, 600] s |
    /// | entrants.params | [`agents::PolicyParams::validate`] |
    pub fn validate(&self) -> Result<(), Invalid> {
        let f = Fields::new("");
        if self.entrants.is_empty() || self.tracks.is_empty() {
            return Err(Invalid::config(
                "a tournament needs at least one entrant and one track",
            ));
        }
        f.int("tracks", self.tracks.len(), 1, 100)?;
        f.int("entrants", self.entrants.len(), 1, race::config::MAX_CARS)?;
        if self.time_trial.is_none() && self.head_to_head.is_none() {
            return Err(Invalid::config(
                "no events: add [time_trial] and/or [head_to_head]",
            ));
        }
        f.positive("time_limit", self.time_limit, 1e6)?;
        f.float("start_timeout_s", self.start_timeout_s, 0.0, 3600.0)?;
        self.log.validate(&f.nested("log"))?;
        for (t, &start) in &self.starts {
            if !self.tracks.contains(t) {
                return Err(f.invalid(
                    &format!("starts.{t:?}"),
                    format!("{start:?}"),
                    "a start for a track that is in `tracks`",
                ));
            }
            race::config::check_start(&f.nested(&format!("starts.{t:?}")), start)?;
        }
        if let Some(n) = self.noise_std {
            f.float("noise_std", n, 0.0, 10.0)?;
        }
        if let Some(d) = self.deadline_ms {
            f.positive("deadline_ms", d, 60_000.0)?;
        }
        if let Some(t) = &self.time_trial {
            f.int("time_trial.laps", t.laps, 1, 10_000)?;
        }
        if let Some(h) = &self.head_to_head {
            f.int("head_to_head.laps", h.laps, 1, 10_000)?;
            f.int("head_to_head.rounds", h.rounds, 0, 1000)?;
        }
        if let Some(w) = &self.workers {
            w.validate(&f.nested("workers"))?;
        }
        let mut names = std::collections::HashSet::new();
        for (i, e) in self.entrants.iter().enumerate() {
            if !names.insert(e.car()) {
                return Err(Invalid::config(format!(
                    "entrants: {:?} is used twice (car names must differ)",
                    e.name
                )));
            }
            let at = format!("entrants[{i}]");
            match (&e.team, e.agent) {
                (None, EntrantAgent::Remote) => {
                    return Err(Invalid::config(format!(
                        "{at}: {}: agent = \"remote\" needs team = \"NAME\"",
                        e.name
                    )))
                }
                (Some(t), EntrantAgent::Remote) if !wire::keys::valid_name(t) => {
                    return Err(Invalid::config(format!(
                        "{at}.team = {t:?}: not a name a key can hold (letters, digits, '_', '-', '.')"
                    )))
                }
                (Some(_), a) if a != EntrantAgent::Remote => {
                    return Err(Invalid::config(format!(
                        "{at}: {}: team = ... is for agent = \"remote\"",
                        e.name
                    )))
                }
                _ => {}
            }
            if e.agent == EntrantAgent::Command && e.command.is_empty() {
                return Err(Invalid::config(format!(
                    "{at}: {}: agent = \"command\" needs command = [...]",
                    e.name
                )));
            }
            if let Some(kind) = e.agent.driver().kind() {
                let car = race::CarConfig {
                    params: e.params.clone(),
                    ..race::CarConfig::new(e.car(), e.agent.driver())
                };
                race::config::car_params(&car)?
                    .validate(kind, false)
                    .map_err(|err| err.under(&format!("{at}.params")))?;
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

    #[test]
    fn a_time_limit_out_of_range_is_refused_before_any_race() {
        let bad = |t: &str| {
            toml::from_str::<TournamentConfig>(t)
                .unwrap()
                .validate()
                .unwrap_err()
                .to_string()
        };
        let cfg = |v: &str| {
            format!("tracks = [\"t\"]\ntime_limit = {v}\n[time_trial]\n[[entrants]]\nname = \"a\"\nagent = \"ftg\"")
        };
        for v in ["-1000", "-5", "0", "nan", "inf", "1e30"] {
            let e = bad(&cfg(v));
            assert!(
                e.contains("time_limit") && e.contains("(0, 1000000]"),
                "{v}: {e}"
            );
        }
        toml::from_str::<TournamentConfig>(&cfg("120"))
            .unwrap()
            .validate()
            .unwrap();
        // A start for a track the tournament does not race, a start out of
        // range, log rates out of range.
        let with = |extra: &str| format!("{}\n{extra}", cfg("120"));
        let e = bad(&with("[starts]\nelsewhere = [0.0, 0.0, 0.0]"));
        assert!(
            e.contains("starts.\"elsewhere\"") && e.contains("in `tracks`"),
            "{e}"
        );
        let e = bad(&with("[starts]\nt = [0.0, 5000.0, 0.0]"));
        assert!(e.contains("starts.\"t\".start[1] (y) = 5000"), "{e}");
        let e = bad(&with("[log]\nscan_hz = 0"));
        assert!(e.contains("log.scan_hz = 0"), "{e}");
        // Every race's LiDAR model and rule: names they know.
        for (field, value) in [("lidar_model", "warp"), ("collision", "bounce")] {
            let e = toml::from_str::<TournamentConfig>(&format!(
                "{field} = \"{value}\"\n{}",
                cfg("120")
            ))
            .unwrap_err()
            .to_string();
            assert!(e.contains(value) && e.contains("gym"), "{e}");
        }
        toml::from_str::<TournamentConfig>(&format!(
            "lidar_model = \"gym\"\ncollision = \"gym\"\n{}",
            cfg("120")
        ))
        .unwrap()
        .validate()
        .unwrap();
        // Every race's deadline and mode, and a remote entrant's team.
        let e = bad(&cfg("120\ndeadline_ms = 0"));
        assert!(e.contains("deadline_ms = 0"), "{e}");
        let remote = |team: &str| {
            format!("tracks = [\"t\"]\n[time_trial]\n[[entrants]]\nname = \"a\"\nagent = \"remote\"\n{team}")
        };
        assert!(bad(&remote("")).contains("needs team"));
        assert!(bad(&remote("team = \"a b\"")).contains("not a name"));
        assert!(toml::from_str::<TournamentConfig>(&cfg("120\nmode = \"sometimes\"")).is_err());
    }
}
