//! What a tournament's coordinator and its workers say to each other, and
//! on which keys. A pull protocol with leases, on Zenoh alone:
//!
//! ```text
//! worker W                                        coordinator of tournament T
//! token  paddock/workers/W/<host>/<slots>/<ver>   token  paddock/tournaments/T
//! get    paddock/tournaments/T/claim/W   Claim  -> ClaimReply::Race(Job{lease})
//!        ... runs the race locally ...               (the lease is W's while
//!                                                     W's token lives)
//! queryable paddock/workers/W/files/T/<lease>/<i>  <- get ?chunk=k (crc32 in
//!                                                     the reply's attachment)
//! get    paddock/tournaments/T/report/W  Report -> ReportReply::Accepted
//!        ... deletes its copy                         (files written, checked
//!                                                     by SHA-256)
//! ```
//!
//! A worker's name is in every key it asks on, so a router's access control
//! can bind a worker to its own claims. A lease is identified by its number:
//! a report on a lease that was revoked (the worker's token gone past the
//! grace period, its race handed to another) is ignored, so no race is
//! counted twice.

use serde::{Deserialize, Serialize};
use tournament::schedule::Scheduled;
use tournament::TournamentConfig;

/// The Paddock version a worker and its coordinator must share.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// The link lease of the coordinator's and the workers' sessions: a worker
/// unplugged (or killed, over QUIC) is seen gone within 2 s (Zenoh's default, 10 s), its races
/// handed out again `grace_s` later.
pub const LINK_LEASE_MS: u64 = 2000;

/// Every worker's token.
pub const WORKER_TOKENS: &str = "paddock/workers/*/*/*/*";
/// Every tournament's token.
pub const TOURNAMENT_TOKENS: &str = "paddock/tournaments/*";

/// A worker's liveliness token: its name, host, slots and version.
pub fn worker_token(w: &WorkerInfo) -> String {
    format!(
        "paddock/workers/{}/{}/{}/{}",
        w.name, w.host, w.slots, w.version
    )
}

/// The worker a token's key names.
pub fn parse_worker_token(key: &str) -> Option<WorkerInfo> {
    let p: Vec<&str> = key.strip_prefix("paddock/workers/")?.split('/').collect();
    match p.as_slice() {
        [name, host, slots, version] => Some(WorkerInfo {
            name: name.to_string(),
            host: host.to_string(),
            slots: slots.parse().ok()?,
            version: version.to_string(),
        }),
        _ => None,
    }
}

pub fn tournament_token(t: &str) -> String {
    format!("paddock/tournaments/{t}")
}

/// The tournament a token's key names.
pub fn parse_tournament_token(key: &str) -> Option<String> {
    let t = key.strip_prefix("paddock/tournaments/")?;
    (!t.is_empty() && !t.contains('/')).then(|| t.to_string())
}

pub fn claim_key(t: &str, worker: &str) -> String {
    format!("paddock/tournaments/{t}/claim/{worker}")
}

pub fn report_key(t: &str, worker: &str) -> String {
    format!("paddock/tournaments/{t}/report/{worker}")
}

/// The worker a claim or report key names (its last chunk).
pub fn asker(key: &str) -> Option<&str> {
    key.rsplit('/').next().filter(|w| !w.is_empty())
}

/// Where a worker serves the files of the race it ran on `lease`.
pub fn files_key(worker: &str, t: &str, lease: u64) -> String {
    format!("paddock/workers/{worker}/files/{t}/{lease}")
}

/// A worker as its token names it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct WorkerInfo {
    pub name: String,
    pub host: String,
    pub slots: usize,
    pub version: String,
}

/// A worker's ask for a race.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Claim {
    pub worker: String,
    pub version: String,
}

/// The coordinator's answer to a claim.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClaimReply {
    /// This race is the worker's while its token lives.
    Race(Box<Job>),
    /// Nothing to hand out now (waiting for workers, or every race is out):
    /// ask again later.
    Wait,
    /// Every race is reported.
    Done,
    /// Never ask this tournament again.
    Refused { reason: String },
}

/// One race of a tournament, to run as a local race.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Job {
    pub tournament: String,
    /// The race's place in the schedule.
    pub index: usize,
    pub lease: u64,
    pub config: TournamentConfig,
    pub race: Scheduled,
}

/// How a race went on the worker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// It ran; `results.json` is among the files.
    Ran,
    /// It failed (could not start, crashed): why.
    Failed { error: String },
    /// Given back unrun (the worker was stopped twice): hand it to another.
    Released,
}

/// A file the worker offers, checked end to end.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileMeta {
    pub name: String,
    pub size: u64,
    /// Hex SHA-256 of the whole file.
    pub sha256: String,
}

/// A worker's report of the race it held.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub worker: String,
    pub index: usize,
    pub lease: u64,
    pub outcome: Outcome,
    pub files: Vec<FileMeta>,
}

/// The coordinator's answer to a report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReportReply {
    /// Written where a local run would have; the worker may delete its copy.
    Accepted,
    /// Not counted (the lease is not this worker's any more, or the race is
    /// already reported): the worker deletes its copy too.
    Ignored { reason: String },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_name_what_they_are_about_and_nothing_else_parses() {
        let w = WorkerInfo {
            name: "lab-3".into(),
            host: "gpu3".into(),
            slots: 4,
            version: VERSION.into(),
        };
        assert_eq!(parse_worker_token(&worker_token(&w)), Some(w));
        assert_eq!(parse_worker_token("paddock/workers/a/b/x/0.1.0"), None);
        assert_eq!(parse_worker_token("paddock/workers/a/b/1"), None);
        assert_eq!(
            parse_tournament_token(&tournament_token("t-1")).as_deref(),
            Some("t-1")
        );
        assert_eq!(parse_tournament_token("paddock/tournaments/t/claim"), None);
        assert_eq!(asker(&claim_key("t", "w1")), Some("w1"));
        let r = ClaimReply::Refused { reason: "x".into() };
        let back: ClaimReply = serde_json::from_str(&serde_json::to_string(&r).unwrap()).unwrap();
        assert_eq!(back, r);
    }
}
