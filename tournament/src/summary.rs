//! A tournament's `results.json`: every number the report shows, typed.
//! [`summarise`] makes it from the rows; the report ([`crate::report`])
//! takes only a [`Summary`].

use crate::config::TournamentConfig;
use crate::elo::elo;
use crate::metrics::{metrics, Metrics};
use crate::runner::Row;
use crate::schedule::{Event, Scheduled};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use wire::json::nan_as_null;

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct HeadToHeadSummary {
    pub races: usize,
    pub wins: usize,
    #[serde(with = "nan_as_null")]
    pub mean_position: f64,
    pub overtakes: u32,
    pub car_contacts: u32,
    pub metrics: Metrics,
    pub elo: f64,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct EntrantSummary {
    pub name: String,
    /// Its car's name in every race.
    pub car: String,
    pub agent: String,
    pub params: toml::Table,
    pub time_trial: Metrics,
    pub time_trial_per_track: BTreeMap<String, Metrics>,
    pub head_to_head: HeadToHeadSummary,
    pub overall: Metrics,
    /// A training run's metrics.csv (or its folder), for the curves.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub training: Option<PathBuf>,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Standing {
    pub rank: usize,
    pub name: String,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Machine {
    pub cores: usize,
    pub cpu: Option<String>,
    pub os: String,
    pub arch: String,
}

/// Where and how the run was made.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct Provenance {
    pub paddock_version: String,
    pub commit: Option<String>,
    /// The config's text (or the pipeline's description).
    pub config: String,
    pub seed: u64,
    pub jobs: usize,
    pub wall_seconds: f64,
    pub machine: Machine,
    pub unix_time: u64,
    /// Where each race ran (`paddock tournament --workers`): race name to
    /// worker (`local`: the coordinator's own host).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub ran_on: BTreeMap<String, String>,
}

impl Provenance {
    /// This machine and commit, now.
    pub fn here(config: &str, seed: u64, wall_seconds: f64, jobs: usize) -> Self {
        let commit = std::process::Command::new("git")
            .args(["rev-parse", "HEAD"])
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
        let cpu = std::fs::read_to_string("/proc/cpuinfo").ok().and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        });
        Self {
            paddock_version: env!("CARGO_PKG_VERSION").into(),
            commit,
            config: config.into(),
            seed,
            jobs,
            wall_seconds,
            machine: Machine {
                cores: std::thread::available_parallelism()
                    .map(|n| n.get())
                    .unwrap_or(0),
                cpu,
                os: std::env::consts::OS.into(),
                arch: std::env::consts::ARCH.into(),
            },
            unix_time: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
            ran_on: BTreeMap::new(),
        }
    }
}

/// `paddock reproduce`'s tables: the paper's figures beside ours.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PaperTables {
    pub compute: Vec<ComputeRow>,
    pub training: Vec<TrainingRow>,
    pub racing: Vec<RacingRow>,
    /// Where ours and the paper's racing figures differ by more than 2x,
    /// what differs (rule, start, definition), one sentence each.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub notes: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ComputeRow {
    pub name: String,
    pub paper_ms: f64,
    pub ours_us_p50: Option<f64>,
    pub ours_us_p99: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TrainingRow {
    pub name: String,
    pub paper_mae: f64,
    pub paper_nll: f64,
    pub ours_mae: Option<f64>,
    pub ours_nll: Option<f64>,
    pub ours_val_mae: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RacingRow {
    pub name: String,
    /// The track of our figures.
    pub track: String,
    pub paper_ttf: f64,
    pub paper_collisions: f64,
    pub paper_steer_rate: f64,
    #[serde(with = "nan_as_null")]
    pub ours_lap: f64,
    pub ours_collisions: f64,
    #[serde(with = "nan_as_null")]
    pub ours_steer_rate: f64,
    #[serde(with = "nan_as_null")]
    pub ours_steer_rate_abs: f64,
    pub ours_completion: f64,
}

/// A race that failed for a reason other than a car's driving.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct FailedRace {
    pub race: String,
    pub reason: String,
}

/// A tournament's results.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct Summary {
    pub name: String,
    pub tracks: Vec<String>,
    pub standings: Vec<Standing>,
    pub entrants: Vec<EntrantSummary>,
    pub races: Vec<Scheduled>,
    pub rows: Vec<Row>,
    /// Races that failed for a reason other than a car's driving: the
    /// command line exits non-zero after writing the report.
    pub failed: Vec<FailedRace>,
    pub provenance: Provenance,
    /// `paddock reproduce`: the paper's tables beside ours.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper: Option<PaperTables>,
    /// `paddock reproduce`: the training runs.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub training: Vec<trainer::offline::Summary>,
    /// `paddock reproduce`: the collected data.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub collected: Vec<race::collect::Collected>,
}

impl Summary {
    pub fn entrant(&self, name: &str) -> Option<&EntrantSummary> {
        self.entrants.iter().find(|e| e.name == name)
    }

    pub fn load(path: &Path) -> anyhow::Result<Self> {
        wire::json::read_file(path)
    }

    /// Entrants in standings order.
    pub fn ranked(&self) -> Vec<(usize, &EntrantSummary)> {
        self.standings
            .iter()
            .filter_map(|s| self.entrant(&s.name).map(|e| (s.rank, e)))
            .collect()
    }

    /// The races of an event on a track.
    pub fn races_of(&self, event: Event, track: &str) -> impl Iterator<Item = &Scheduled> {
        let track = track.to_string();
        self.races
            .iter()
            .filter(move |r| r.event == event && r.track == track)
    }
}

/// One entrant's figures from its rows.
fn entrant_summary(
    c: &TournamentConfig,
    e: &crate::config::Entrant,
    rows: &[Row],
    elo: f64,
) -> EntrantSummary {
    let mine: Vec<&Row> = rows.iter().filter(|r| r.entrant == e.name).collect();
    let of = |ev: Event| -> Vec<&Row> { mine.iter().copied().filter(|r| r.event == ev).collect() };
    let (tt, h2h) = (of(Event::TimeTrial), of(Event::HeadToHead));
    let positions: Vec<f64> = h2h.iter().map(|r| r.position as f64).collect();
    EntrantSummary {
        name: e.name.clone(),
        car: e.car(),
        agent: e.agent.name().into(),
        params: e.params.clone(),
        time_trial: metrics(&tt),
        time_trial_per_track: c
            .tracks
            .iter()
            .map(|t| {
                let rs: Vec<&Row> = tt.iter().copied().filter(|r| &r.track == t).collect();
                (t.clone(), metrics(&rs))
            })
            .collect(),
        head_to_head: HeadToHeadSummary {
            races: h2h.len(),
            wins: h2h.iter().filter(|r| r.position == 1 && !r.dnf).count(),
            mean_position: wire::stats::mean(&positions),
            overtakes: h2h.iter().map(|r| r.overtakes).sum(),
            car_contacts: h2h.iter().map(|r| r.car_contacts).sum(),
            metrics: metrics(&h2h),
            elo,
        },
        overall: metrics(&mine),
        training: e.training.clone(),
    }
}

/// Standings: completion first, then time-trial lap time, then Elo.
pub fn standings(entrants: &[EntrantSummary]) -> Vec<Standing> {
    let key = |e: &EntrantSummary| {
        let lap = e.time_trial.lap_time_mean_s;
        (
            -e.overall.completion_rate,
            if lap.is_nan() { f64::INFINITY } else { lap },
            -e.head_to_head.elo,
        )
    };
    let mut order: Vec<&EntrantSummary> = entrants.iter().collect();
    order.sort_by(|a, b| {
        let (ka, kb) = (key(a), key(b));
        ka.0.total_cmp(&kb.0)
            .then(ka.1.total_cmp(&kb.1))
            .then(ka.2.total_cmp(&kb.2))
    });
    order
        .iter()
        .enumerate()
        .map(|(i, e)| Standing {
            rank: i + 1,
            name: e.name.clone(),
        })
        .collect()
}

/// The summary of a tournament's races and rows.
pub fn summarise(c: &TournamentConfig, races: &[Scheduled], rows: &[Row]) -> Summary {
    let names: Vec<String> = c.entrants.iter().map(|e| e.name.clone()).collect();
    let ratings = elo(&names, races, rows);
    let entrants: Vec<EntrantSummary> = c
        .entrants
        .iter()
        .map(|e| entrant_summary(c, e, rows, ratings[&e.name]))
        .collect();
    let mut failed: Vec<FailedRace> = Vec::new();
    for r in rows.iter().filter(|r| r.race_failed) {
        if failed.iter().all(|f| f.race != r.race) {
            failed.push(FailedRace {
                race: r.race.clone(),
                reason: r.dnf_reason.clone().unwrap_or_default(),
            });
        }
    }
    Summary {
        name: c.name.clone(),
        tracks: c.tracks.clone(),
        standings: standings(&entrants),
        entrants,
        races: races.to_vec(),
        rows: rows.to_vec(),
        failed,
        ..Summary::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn e(name: &str, completion: f64, lap: f64, elo: f64) -> EntrantSummary {
        let mut s = EntrantSummary {
            name: name.into(),
            ..Default::default()
        };
        s.overall.completion_rate = completion;
        s.time_trial.lap_time_mean_s = lap;
        s.head_to_head.elo = elo;
        s
    }

    #[test]
    fn standings_rank_completion_then_lap_time_then_elo() {
        let es = vec![
            e("slow", 1.0, 50.0, 1600.0),
            e("fast", 1.0, 40.0, 1400.0),
            e("crashed", 0.5, 30.0, 1700.0),
            e("none", 1.0, f64::NAN, 1500.0),
            e("fast-high", 1.0, 40.0, 1450.0),
        ];
        let order: Vec<String> = standings(&es).into_iter().map(|s| s.name).collect();
        assert_eq!(order, ["fast-high", "fast", "slow", "none", "crashed"]);
    }

    #[test]
    fn a_summary_reads_back_what_it_wrote() {
        let mut s = Summary {
            name: "t".into(),
            entrants: vec![e("a", 1.0, f64::NAN, 1500.0)],
            ..Default::default()
        };
        s.standings = standings(&s.entrants);
        let text = serde_json::to_string(&s).unwrap();
        let back: Summary = serde_json::from_str(&text).unwrap();
        assert_eq!(back.ranked()[0].1.name, "a");
        assert!(back.entrants[0].time_trial.lap_time_mean_s.is_nan());
    }
}
