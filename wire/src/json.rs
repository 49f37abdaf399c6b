//! The JSON every Paddock process writes and reads, one typed struct each:
//!
//! | struct | where | written by | read by |
//! |---|---|---|---|
//! | [`Poses`] | `paddock/<race>/poses` | arena, 30 Hz | viewers |
//! | [`RaceStatus`] | `paddock/<race>/status`, `/status` in `race.mcap` | arena, 10 Hz | spectators, viewers |
//! | [`MapPart`] | attachment of each `paddock/<race>/map` reply | arena | viewers |
//! | [`RaceEvent`] | `paddock/<race>/events`, `/events` in `race.mcap` | arena | agents, reports, viewers |
//! | [`RaceResults`] | `results.json` of a race | arena, `paddock sim race` | tournaments, benches, tests |
//! | [`AgentStats`] | the last line an agent prints | agent | the race that started it |
//! | [`Acks`] | `paddock/trainer/acks/<stream>` replies | trainer | recorders |
//! | [`CheckpointInfo`] | `paddock/models/<name>` attachment and `/updated` | trainer | followers |
//! | [`TrainerStatus`] | `paddock/trainer/status`, `DIR/status.json` | trainer | benches, tests, people |
//!
//! Floats that may be undefined (a mean of nothing) are written as `null`
//! and read back as NaN ([`nan_as_null`]).

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Serde for `f64` fields that may be NaN: non-finite values are written as
/// `null` (JSON has no NaN) and `null` reads back as NaN.
pub mod nan_as_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// One car in a [`RaceStatus`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CarStatus {
    pub car: String,
    pub laps: u32,
    pub lap_times: Vec<f64>,
    pub collisions: u32,
    pub position: usize,
    /// Metres along the centerline since the start.
    pub progress: f64,
    pub finished: bool,
    pub retired: bool,
    pub missed_deadlines: u64,
    pub rejected_commands: u32,
    /// The drive command in force (steering angle rad, speed m/s).
    #[serde(default)]
    pub command: crate::Drive,
}

/// One car in [`Poses`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CarPose {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    /// Speed (m/s).
    pub v: f64,
    /// The drive command in force.
    pub steer: f64,
    pub speed: f64,
}

/// `paddock/<race>/poses`, 30 Hz of wall time (a lockstep race at
/// thousands of ticks a second, decimated): every racing car's pose, for
/// viewers, which then need no per-tick odometry.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Poses {
    /// Sim seconds.
    pub time: f64,
    pub cars: BTreeMap<String, CarPose>,
}

/// `paddock/<race>/status`, 10 Hz of wall time.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RaceStatus {
    /// Sim seconds.
    pub time: f64,
    pub tick: u64,
    pub real_time_factor: f64,
    pub cars: Vec<CarStatus>,
}

/// The attachment of one reply to `paddock/<race>/map`: the replies'
/// payloads, in `part` order, are the map as a PNG (0 wall, 255 free, the
/// top row the highest y, as a map_server image).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapPart {
    pub part: usize,
    pub parts: usize,
    pub track: String,
    pub width: usize,
    pub height: usize,
    /// Metres per pixel.
    pub resolution: f64,
    /// World pose `[x, y, yaw]` of the bottom-left pixel's corner.
    pub origin: [f64; 3],
}

impl MapPart {
    /// The largest payload of one reply (Zenoh's low-latency transport
    /// sends no message over 64 KiB).
    pub const MAX_BYTES: usize = 48 * 1024;
}

/// One sample on `paddock/<race>/events`, tagged by `"event"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "lowercase")]
pub enum RaceEvent {
    /// The race starts with the cars whose agents joined.
    Start {
        time: f64,
        race: String,
        track: String,
        cars: Vec<String>,
        mode: String,
    },
    Lap {
        car: String,
        lap: u32,
        lap_time: f64,
        time: f64,
    },
    /// `with` is `"wall"` or the other car's name.
    Collision {
        car: String,
        with: String,
        x: f64,
        y: f64,
        time: f64,
    },
    Finish {
        car: String,
        position: usize,
        total_time: f64,
        time: f64,
    },
    Retire {
        car: String,
        reason: String,
        time: f64,
    },
    /// The car has driven `distance` m backwards from the farthest point it
    /// reached.
    #[serde(rename = "wrong_way")]
    WrongWay {
        car: String,
        distance: f64,
        time: f64,
    },
    /// The race is over: `all cars done`, `time limit` or `stopped`.
    End { time: f64, reason: String },
}

impl RaceEvent {
    /// Sim seconds.
    pub fn time(&self) -> f64 {
        match self {
            Self::Start { time, .. }
            | Self::Lap { time, .. }
            | Self::Collision { time, .. }
            | Self::Finish { time, .. }
            | Self::Retire { time, .. }
            | Self::WrongWay { time, .. }
            | Self::End { time, .. } => *time,
        }
    }

    /// The car the event is about (None for start and end).
    pub fn car(&self) -> Option<&str> {
        match self {
            Self::Lap { car, .. }
            | Self::Collision { car, .. }
            | Self::Finish { car, .. }
            | Self::Retire { car, .. }
            | Self::WrongWay { car, .. } => Some(car),
            Self::Start { .. } | Self::End { .. } => None,
        }
    }
}

/// The loop's own figures in a race's results.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    pub ticks: u64,
    pub ticks_per_second: f64,
    pub real_time_factor: f64,
    /// From a car's scan publish to the arrival of the drive command that
    /// answers it (in real time, a command echoing that scan's stamp).
    #[serde(with = "nan_as_null")]
    pub round_trip_us_p50: f64,
    #[serde(with = "nan_as_null")]
    pub round_trip_us_p99: f64,
    /// Real time: ticks that started more than 1 ms after their due time.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub late_ticks: Option<u64>,
}

/// `paddock/league/next`: what a league server is about to race (or is
/// racing), so that each team's one process joins its races one after
/// another; `done` when the league is over.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LeagueAnnouncement {
    pub league: String,
    /// The race's key name (`paddock/<race>/...`); empty when done.
    pub race: String,
    /// 1-based, of `races`.
    pub index: usize,
    pub races: usize,
    pub track: String,
    pub laps: u32,
    /// lockstep or realtime.
    pub mode: String,
    /// The grid, in order: each car and, for a remote entrant, its team.
    pub cars: Vec<AnnouncedCar>,
    /// Seconds the arena waits for every agent once it is up.
    pub start_timeout_s: f64,
    /// Unix time (s) by which an agent must have joined.
    pub start_deadline_unix_s: f64,
    pub done: bool,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AnnouncedCar {
    pub car: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub team: Option<String>,
}

impl LeagueAnnouncement {
    /// The car of `team` in this race, if it races.
    pub fn car_of(&self, team: &str) -> Option<&str> {
        self.cars
            .iter()
            .find(|c| c.team.as_deref() == Some(team))
            .map(|c| c.car.as_str())
    }
}

/// Median, 99th percentile and maximum of a set of figures.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl Spread {
    /// None for no figures.
    pub fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() {
            return None;
        }
        let mut v = values.to_vec();
        Some(Self {
            p50: crate::stats::percentile(&mut v, 0.5),
            p99: crate::stats::percentile(&mut v, 0.99),
            max: v.iter().cloned().fold(f64::MIN, f64::max),
        })
    }

    /// The same of counted integers, each times `scale` (ns to ms: 1e-6).
    pub fn of_counts(c: &crate::stats::Counts, scale: f64) -> Option<Self> {
        let at = |q| c.percentile(q).map(|v| v as f64 * scale);
        Some(Self {
            p50: at(0.5)?,
            p99: at(0.99)?,
            max: c.max()? as f64 * scale,
        })
    }
}

/// One car of a race's `results.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CarResult {
    pub car: String,
    /// Who drove it: `ftg`, `pinp`, `attnp`, `resmlp`, `external`, `pursuit`.
    pub agent: String,
    pub finished: bool,
    pub retired: bool,
    pub position: usize,
    pub laps_completed: u32,
    pub lap_times: Vec<f64>,
    /// Time to finish, or the sim time the car stopped racing.
    pub total_time: f64,
    pub collisions: u32,
    /// Mean of |d steer / dt| of the commanded steering (rad/s).
    pub mean_abs_steer_rate: f64,
    /// |mean of the signed d steer / dt| (the paper's table figure, rad/s).
    pub abs_mean_steer_rate: f64,
    pub missed_deadlines: u64,
    /// Commands that did not take effect: undecodable, non-finite, stale,
    /// a second for one tick (lockstep) or superseded within one (real time).
    pub rejected_commands: u32,
    /// Ticks the arena sent the car a scan (while it raced).
    pub scans: u64,
    /// Commands the arena took, at most one a tick: with no missed deadline
    /// a lockstep car's `commands` equals its `scans`.
    pub commands: u64,
    /// How old the taken commands were (ms of sim time from the scan each
    /// answers to the tick it took effect): 0 in lockstep, the loop's
    /// latency in real time.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command_age_ms: Option<Spread>,
    /// Metres along the centerline from the start slot.
    pub progress_m: f64,
    pub overtakes: u32,
    pub car_contacts: u32,
    /// Why the car retired (`agent never joined`, `collision`, `wrong way
    /// (...)`, ...), if it did.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub retire_reason: Option<String>,
    /// The farthest it drove backwards from its farthest point (m).
    #[serde(default)]
    pub wrong_way_m: f64,
    /// The longest time the car stayed within 0.25 m of one point (pinned
    /// against a wall, or stopped), where, and from when.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub longest_stay: Option<StayJson>,
    /// What the car's agent process reported, when the race started it.
    pub agent_stats: Option<AgentStats>,
}

/// [`CarResult::longest_stay`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StayJson {
    pub seconds: f64,
    pub x: f64,
    pub y: f64,
    pub from_s: f64,
}

/// A race's `results.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RaceResults {
    pub race: String,
    pub track: String,
    pub laps: u32,
    /// `lockstep`, `realtime` or `in-process`.
    pub mode: String,
    pub sim_time: f64,
    pub cars: Vec<CarResult>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timing: Option<Timing>,
}

impl RaceResults {
    pub fn car(&self, name: &str) -> Option<&CarResult> {
        self.cars.iter().find(|c| c.car == name)
    }
    pub fn car_mut(&mut self, name: &str) -> Option<&mut CarResult> {
        self.cars.iter_mut().find(|c| c.car == name)
    }
    pub fn load(path: &std::path::Path) -> anyhow::Result<Self> {
        read_file(path)
    }
    pub fn save(&self, path: &std::path::Path) -> anyhow::Result<()> {
        write_file(path, self)
    }
}

/// What a recording agent did (`AgentStats::policy.record`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RecordStats {
    pub stream: String,
    /// Samples recorded (the stream's next sequence number).
    pub samples: u64,
    pub batches: u64,
    pub resent_batches: u64,
    pub resent_samples: u64,
    pub acked_samples: u64,
    /// Dropped from a full buffer before the trainer had them.
    pub dropped_samples: u64,
    /// Still unacknowledged when the recorder stopped.
    pub unacked_samples: u64,
    pub ack_replies: u64,
    /// Ticks not recorded (a scan the preprocessing refused).
    pub skipped_ticks: u64,
    pub publish_errors: u64,
}

/// What a weight-following agent did (`AgentStats::policy.follow`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FollowStats {
    pub name: String,
    pub updates: u64,
    /// The checkpoint step driving at the end.
    pub step: u64,
    pub fetch_errors: u64,
    pub last_error: Option<String>,
}

/// What a policy reports about itself; each layer (model, CBF filter,
/// recorder, follower) fills its own fields.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PolicyReport {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// Ticks the model failed on (FTG steering sent instead).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub errors: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub last_error: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cbf_changed: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cbf_ticks: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cbf_infeasible: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub record: Option<RecordStats>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub follow: Option<FollowStats>,
}

/// The counters an agent prints (one JSON line on stdout) when it stops.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AgentStats {
    pub ticks: u64,
    pub undecodable: u64,
    #[serde(with = "nan_as_null")]
    pub policy_us_p50: f64,
    #[serde(with = "nan_as_null")]
    pub policy_us_p99: f64,
    pub policy: PolicyReport,
}

impl AgentStats {
    /// The last line of `stdout` that parses as stats.
    pub fn from_output(stdout: &str) -> Option<Self> {
        stdout
            .lines()
            .rev()
            .find_map(|l| serde_json::from_str(l.trim()).ok())
    }
}

/// The trainer's answer on `paddock/trainer/acks/<stream>`: half-open
/// sequence ranges `[lo, hi)` it holds, flushed to its dataset.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Acks {
    pub stream: String,
    pub ranges: Vec<[u64; 2]>,
}

impl Acks {
    /// Whether `[lo, hi)` is inside one held range.
    pub fn covers(&self, lo: u64, hi: u64) -> bool {
        self.ranges.iter().any(|r| r[0] <= lo && hi <= r[1])
    }
    /// Samples held.
    pub fn count(&self) -> u64 {
        self.ranges.iter().map(|r| r[1] - r[0]).sum()
    }
}

/// Training metrics: means over the last training batches.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainingFigures {
    #[serde(with = "nan_as_null", default = "nan")]
    pub loss: f64,
    #[serde(with = "nan_as_null", default = "nan")]
    pub mae: f64,
    #[serde(with = "nan_as_null", default = "nan")]
    pub nll: f64,
    #[serde(default)]
    pub replay_rows: usize,
}

fn nan() -> f64 {
    f64::NAN
}

/// What the trainer attaches to a checkpoint reply and announcement.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CheckpointInfo {
    pub name: String,
    pub step: u64,
    pub samples: u64,
    pub metrics: TrainingFigures,
}

/// One stream's counters in the trainer's dataset.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct StreamStats {
    /// Samples the dataset holds (written, flushed or not).
    pub held: u64,
    /// One past the highest sequence number held.
    pub end: u64,
    pub gaps: u64,
    /// Samples that arrived again and were dropped.
    pub duplicates: u64,
    pub batches: u64,
}

/// The online training's state.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainStatus {
    pub enabled: bool,
    pub steps: u64,
    /// Steps earned by the samples so far and not yet taken.
    pub owed: u64,
    pub replay_rows: usize,
    pub purged: u64,
    /// Means over the last 50 steps' training batches.
    #[serde(with = "nan_as_null")]
    pub loss: f64,
    #[serde(with = "nan_as_null")]
    pub mae: f64,
    #[serde(with = "nan_as_null")]
    pub nll: f64,
    pub steps_per_second: f64,
    pub checkpoint_step: u64,
    /// Steps skipped because the loss was not finite.
    pub failed_steps: u64,
    /// Received rows with a non-finite value, kept out of the replay buffer.
    pub nonfinite_rows: u64,
    /// The last failed step's error.
    pub error: Option<String>,
    /// `--max-steps` reached.
    pub done: bool,
}

/// A dataset shard found damaged when the trainer started (a kill, a full
/// disk, a copy cut short).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DamagedShard {
    pub file: PathBuf,
    /// `repaired`: rewritten with every message up to the damage;
    /// `set aside`: unreadable, renamed to `<file>.damaged`.
    pub action: String,
    pub reason: String,
    /// Sample batches kept from it.
    pub kept_batches: u64,
    /// Bytes of the file that could not be read.
    pub lost_bytes: u64,
}

/// `paddock/trainer/status` (1 Hz) and `DIR/status.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainerStatus {
    pub name: String,
    pub model: String,
    pub uptime_s: f64,
    pub samples: u64,
    /// Samples found in the dataset at start (a resumed run).
    pub resumed_samples: u64,
    pub gaps: u64,
    pub duplicates: u64,
    pub streams: BTreeMap<String, StreamStats>,
    pub batches: u64,
    pub undecodable: u64,
    /// Batches whose stream name differs from their key's.
    pub rejected: u64,
    /// Samples of another preprocessing than the model's (kept, not trained on).
    pub other_preprocess: u64,
    pub write_errors: u64,
    pub last_error: Option<String>,
    pub training: TrainStatus,
    pub dataset: PathBuf,
    pub shards: usize,
    /// Shards that were damaged at start, and what was done with them.
    pub damaged_shards: Vec<DamagedShard>,
}

/// Reads a JSON file into its struct; errors name the file.
pub fn read_file<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> anyhow::Result<T> {
    use anyhow::Context;
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: malformed", path.display()))
}

/// Writes a struct as pretty JSON.
pub fn write_file<T: Serialize>(path: &std::path::Path, value: &T) -> anyhow::Result<()> {
    use anyhow::Context;
    std::fs::write(path, serde_json::to_string_pretty(value)?)
        .with_context(|| format!("{}: cannot write", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_are_tagged_as_the_protocol_says() {
        let e = RaceEvent::Collision {
            car: "car1".into(),
            with: "wall".into(),
            x: 1.0,
            y: 2.0,
            time: 3.5,
        };
        let v: serde_json::Value = serde_json::to_value(&e).unwrap();
        assert_eq!(v["event"], "collision");
        assert_eq!(v["with"], "wall");
        let back: RaceEvent = serde_json::from_value(v).unwrap();
        assert_eq!(back, e);
        let end: RaceEvent =
            serde_json::from_str(r#"{"event":"end","time":1.0,"reason":"stopped"}"#).unwrap();
        assert_eq!(end.car(), None);
        assert!(serde_json::from_str::<RaceEvent>(r#"{"event":"teleport"}"#).is_err());
    }

    #[test]
    fn undefined_figures_round_trip_as_null() {
        let info = CheckpointInfo {
            name: "pinp".into(),
            step: 3,
            samples: 10,
            metrics: TrainingFigures {
                loss: f64::NAN,
                mae: 0.5,
                nll: f64::NAN,
                replay_rows: 7,
            },
        };
        let text = serde_json::to_string(&info).unwrap();
        assert!(text.contains("\"loss\":null"), "{text}");
        let back: CheckpointInfo = serde_json::from_str(&text).unwrap();
        assert!(back.metrics.loss.is_nan() && back.metrics.mae == 0.5 && back.step == 3);
    }

    #[test]
    fn results_read_what_older_agents_printed() {
        // An agent's stats line with only some fields, after other output.
        let s = AgentStats::from_output("{\"ticks\": 5}\nnot json\n").unwrap();
        assert_eq!(s.ticks, 5);
        let r: RaceResults = serde_json::from_str(
            r#"{"race":"r","track":"t","laps":1,"mode":"lockstep","sim_time":2.0,
                "cars":[{"car":"car1","agent":"ftg","lap_times":[1.5]}]}"#,
        )
        .unwrap();
        assert_eq!(r.car("car1").unwrap().lap_times, vec![1.5]);
        assert!(r.car("car2").is_none() && r.timing.is_none());
    }
}
