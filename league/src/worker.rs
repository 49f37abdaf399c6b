//! `paddock worker`: a host that lends `slots` race slots to every
//! tournament it can see ([`crate::work`] for the protocol).
//!
//! 1. Declares its token (name, host, slots, version) and watches the
//!    tournaments' tokens.
//! 2. Each slot, in a loop: asks a tournament present for a race (a claim),
//!    runs the race it is given as a local race (`tournament::runner::
//!    run_race`: the arena and its built-in agents as processes on this
//!    host, in `DIR/<tournament>/<lease>/`; a race with a remote team
//!    joins the coordinator's router with this worker's credentials, as
//!    `<race>.<name>`), offers its folder's files
//!    ([`crate::transfer`]), reports, and deletes its copy once the
//!    coordinator answered (accepted, or ignored: the lease was lost and the
//!    race ran elsewhere). A coordinator gone before it answers leaves the
//!    files where they are, named in the log.
//! 3. The first SIGINT or SIGTERM: no new claims; the races held finish and
//!    are reported, then it ends (at once when it holds none, its session
//!    still opening included). The second: the races held are killed and
//!    given back (reported `released`) at once.

use crate::transfer::{self, FileServer};
use crate::work::{self, Claim, ClaimReply, Job, Outcome, Report, ReportReply, WorkerInfo};
use anyhow::Result;
use bounds::{Fields, Invalid};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tournament::runner::{run_race, RunOptions};
use wire::session::Endpoints;
use zenoh::sample::SampleKind;
use zenoh::Wait;

/// How long a claim waits for the coordinator's answer.
const CLAIM_TIMEOUT: Duration = Duration::from_secs(5);
/// How long a report waits (the coordinator fetches the files first).
const REPORT_TIMEOUT: Duration = Duration::from_secs(300);

pub struct WorkerOptions {
    pub name: String,
    pub slots: usize,
    pub dir: PathBuf,
    /// The `paddock` binary the races run as.
    pub exe: PathBuf,
    pub endpoints: Endpoints,
    /// Slot w's thread is pinned to the w-th CPU this process may run on
    /// (round the list) before it claims a race, and its races inherit it
    /// (`race::local::pin_this_thread`).
    pub pin: bool,
    /// Set by the first signal.
    pub stop: Arc<AtomicBool>,
    /// Set by the second.
    pub abort: Arc<AtomicBool>,
    /// The version it announces (the build's; tests name another).
    pub version: String,
}

/// What it did, printed when it ends.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct WorkerSummary {
    pub worker: String,
    /// Reports the coordinators accepted.
    pub accepted: usize,
    /// Reports they ignored (the lease was lost).
    pub ignored: usize,
    /// Races given back unrun or half run.
    pub released: usize,
    /// Races whose coordinator left before answering: their folders.
    pub kept: Vec<PathBuf>,
}

/// The flags' ranges: a name a key can hold, 1 to 256 slots, a folder it
/// can write.
pub fn check(o: &WorkerOptions) -> Result<(), Invalid> {
    let f = Fields::new("");
    if !wire::keys::valid_name(&o.name) {
        return Err(f.invalid(
            "--name",
            &o.name,
            "letters, digits, '_', '-', '.' (a key chunk)",
        ));
    }
    f.int("--slots", o.slots, 1, 256)?;
    let probe = o.dir.join(".paddock-worker-probe");
    std::fs::create_dir_all(&o.dir)
        .and_then(|_| std::fs::write(&probe, b"ok"))
        .map_err(|e| Invalid::config(format!("--dir {}: cannot write ({e})", o.dir.display())))?;
    let _ = std::fs::remove_file(probe);
    Ok(())
}

/// A tournament as this worker sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Seen {
    Open,
    Done,
    Refused,
}

struct Shared<'a> {
    o: &'a WorkerOptions,
    session: zenoh::Session,
    tournaments: Mutex<BTreeMap<String, Seen>>,
    summary: Mutex<WorkerSummary>,
    /// Reports still being sent (their races are done; the slots are free).
    reporting: std::sync::atomic::AtomicUsize,
}

fn log(o: &WorkerOptions, msg: impl std::fmt::Display) {
    eprintln!("worker {}: {msg}", o.name);
}

/// Opens the session, again every 0.5 s while it cannot: a client (a
/// worker's credentials) gives up opening when no router answers, and a
/// worker may start before its coordinator. A wrong password looks the
/// same from here: such a worker never gets a session.
fn open(o: &WorkerOptions) -> Result<zenoh::Session> {
    let mut said = false;
    loop {
        match wire::session::open_unless(&o.endpoints, &o.stop) {
            Ok(s) => return Ok(s),
            Err(e) if e.is::<wire::session::Stopped>() => return Err(e),
            Err(e) => {
                if !said {
                    log(o, format_args!("no session yet, trying every 0.5 s: {e:#}"));
                    said = true;
                }
                let t = Instant::now();
                while t.elapsed() < Duration::from_millis(500) {
                    if o.stop.load(Ordering::Relaxed) {
                        return Err(wire::session::Stopped.into());
                    }
                    std::thread::sleep(Duration::from_millis(50));
                }
            }
        }
    }
}

/// Runs until stopped (see the module's doc).
pub fn run(o: &WorkerOptions) -> Result<WorkerSummary> {
    check(o)?;
    let session = open(o)?;
    let info = WorkerInfo {
        name: o.name.clone(),
        host: wire::session::host_name(),
        slots: o.slots,
        version: o.version.clone(),
    };
    let _token = session
        .liveliness()
        .declare_token(work::worker_token(&info))
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let tokens = session
        .liveliness()
        .declare_subscriber(work::TOURNAMENT_TOKENS)
        .history(true)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    log(
        o,
        format_args!(
            "{} slots on {}, paddock {}",
            o.slots, info.host, info.version
        ),
    );
    let sh = Shared {
        o,
        session: session.clone(),
        tournaments: Mutex::default(),
        summary: Mutex::new(WorkerSummary {
            worker: o.name.clone(),
            ..Default::default()
        }),
        reporting: Default::default(),
    };
    std::thread::scope(|sc| {
        let sh = &sh;
        let slots: Vec<_> = (0..o.slots)
            .map(|w| {
                sc.spawn(move || {
                    if o.pin {
                        match race::local::pin_this_thread(w) {
                            Ok(cpu) => log(o, format_args!("slot {w}: its races on CPU {cpu}")),
                            Err(e) => log(o, format_args!("slot {w}: races not pinned: {e}")),
                        }
                    }
                    slot(sh, sc)
                })
            })
            .collect();
        while !slots.iter().all(|h| h.is_finished()) || sh.reporting.load(Ordering::SeqCst) > 0 {
            while let Ok(Some(s)) = tokens.recv_timeout(Duration::from_millis(100)) {
                let Some(t) = work::parse_tournament_token(s.key_expr().as_str()) else {
                    continue;
                };
                let mut m = sh.tournaments.lock().unwrap_or_else(|e| e.into_inner());
                if s.kind() == SampleKind::Put {
                    m.entry(t).or_insert(Seen::Open);
                } else {
                    m.remove(&t);
                }
            }
        }
    });
    let summary = sh.summary.into_inner().unwrap_or_else(|e| e.into_inner());
    // A client session whose router is gone took 8 s to close (its token
    // undeclared into a dead link, its connector retrying): it winds down
    // in the background; a worker ending now waits 0.5 s for it at most.
    let (done, wait) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        drop((tokens, _token, sh.session));
        let _ = session.close().wait();
        let _ = done.send(());
    });
    let _ = wait.recv_timeout(Duration::from_millis(500));
    Ok(summary)
}

/// One slot's loop: claim, run, until stopped; each race's report is sent
/// beside the next race (the coordinator fetches the files meanwhile).
fn slot<'s, 'e>(sh: &'s Shared<'e>, sc: &'s std::thread::Scope<'s, 'e>) {
    let o = sh.o;
    let mut turn = 0usize;
    while !o.stop.load(Ordering::Relaxed) {
        let open: Vec<String> = {
            let m = sh.tournaments.lock().unwrap_or_else(|e| e.into_inner());
            m.iter()
                .filter(|(_, s)| **s == Seen::Open)
                .map(|(t, _)| t.clone())
                .collect()
        };
        if open.is_empty() {
            std::thread::sleep(Duration::from_millis(200));
            continue;
        }
        turn += 1;
        let t = &open[turn % open.len()];
        match claim(sh, t) {
            Some(ClaimReply::Race(job)) => {
                let ran = run_job(sh, &job);
                sh.reporting.fetch_add(1, Ordering::SeqCst);
                sc.spawn(move || {
                    report(sh, &job, ran);
                    sh.reporting.fetch_sub(1, Ordering::SeqCst);
                });
            }
            Some(ClaimReply::Done) => mark(sh, t, Seen::Done),
            Some(ClaimReply::Refused { reason }) => {
                log(
                    o,
                    format_args!("tournament {t} refused this worker: {reason}"),
                );
                mark(sh, t, Seen::Refused);
            }
            Some(ClaimReply::Wait) | None => std::thread::sleep(Duration::from_millis(300)),
        }
    }
}

fn mark(sh: &Shared, t: &str, s: Seen) {
    let mut m = sh.tournaments.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(v) = m.get_mut(t) {
        *v = s;
    }
}

fn claim(sh: &Shared, t: &str) -> Option<ClaimReply> {
    let body = serde_json::to_vec(&Claim {
        worker: sh.o.name.clone(),
        version: sh.o.version.clone(),
    })
    .ok()?;
    let replies = sh
        .session
        .get(work::claim_key(t, &sh.o.name))
        .payload(body)
        .timeout(CLAIM_TIMEOUT)
        .wait()
        .ok()?;
    while let Some(r) = next_reply(&replies, &sh.o.stop) {
        if let Ok(s) = r.result() {
            if let Ok(c) = serde_json::from_slice(&s.payload().to_bytes()) {
                return Some(c);
            }
        }
    }
    None
}

/// The next reply, None when there are no more or `stop` is set (checked
/// every 50 ms: a claim must not hold a stopping worker for its timeout).
fn next_reply(
    replies: &zenoh::handlers::FifoChannelHandler<zenoh::query::Reply>,
    stop: &AtomicBool,
) -> Option<zenoh::query::Reply> {
    loop {
        match replies.recv_timeout(Duration::from_millis(50)) {
            Ok(Some(r)) => return Some(r),
            Ok(None) if !stop.load(Ordering::Relaxed) => continue,
            _ => return None,
        }
    }
}

/// A race run here: its folders, how it went, its files.
struct Ran {
    out: PathBuf,
    race_dir: PathBuf,
    outcome: Outcome,
    files: Vec<crate::work::FileMeta>,
}

/// Runs a race it was given.
fn run_job(sh: &Shared, job: &Job) -> Ran {
    let o = sh.o;
    let out = o.dir.join(&job.tournament).join(job.lease.to_string());
    log(
        o,
        format_args!(
            "race {} of {} (lease {})",
            job.race.name, job.tournament, job.lease
        ),
    );
    let mut ro = RunOptions {
        exe: o.exe.clone(),
        out: out.clone(),
        jobs: 1,
        quiet: true,
        abort: Some(o.abort.clone()),
        ..Default::default()
    };
    // A race with a remote team: its processes join the coordinator's
    // router as this worker, under the key name its access control opens.
    let remote = crate::coordinator::has_remote(&job.config, &job.race);
    if remote {
        ro.zenoh_config = o.endpoints.config_file.clone();
        ro.key_suffix = Some(o.name.clone());
    }
    let res = if remote && ro.zenoh_config.is_none() {
        Err(anyhow::anyhow!(
            "a race with a remote team needs this worker's credentials (--credentials)"
        ))
    } else {
        run_race(&job.config, job.index, &job.race, &ro)
    };
    let race_dir = out.join("races").join(&job.race.name);
    let (outcome, files) = if o.abort.load(Ordering::Relaxed) {
        (Outcome::Released, Vec::new())
    } else {
        let outcome = match &res {
            Ok(_) => Outcome::Ran,
            Err(e) => Outcome::Failed {
                error: format!("{e:#}"),
            },
        };
        (outcome, transfer::offer(&race_dir).unwrap_or_default())
    };
    Ran {
        out,
        race_dir,
        outcome,
        files,
    }
}

/// Serves a race's files, reports it, and cleans up once answered.
fn report(sh: &Shared, job: &Job, ran: Ran) {
    let o = sh.o;
    let Ran {
        out,
        race_dir,
        outcome,
        files,
    } = ran;
    let server = match FileServer::start(
        &sh.session,
        &work::files_key(&o.name, &job.tournament, job.lease),
        &race_dir,
        &files,
    ) {
        Ok(s) => s,
        Err(e) => {
            log(
                o,
                format_args!("cannot serve the files of {}: {e:#}", job.race.name),
            );
            return;
        }
    };
    let report = Report {
        worker: o.name.clone(),
        index: job.index,
        lease: job.lease,
        outcome: outcome.clone(),
        files,
    };
    let reply = send_report(sh, &job.tournament, &report);
    drop(server);
    let mut s = sh.summary.lock().unwrap_or_else(|e| e.into_inner());
    if outcome == Outcome::Released {
        s.released += 1;
    }
    match reply {
        Some(r) => {
            match &r {
                ReportReply::Accepted if outcome != Outcome::Released => s.accepted += 1,
                ReportReply::Accepted => {}
                ReportReply::Ignored { reason } => {
                    s.ignored += 1;
                    log(o, format_args!("{} not counted: {reason}", job.race.name));
                }
            }
            let _ = std::fs::remove_dir_all(&out);
            // The tournament's folder, once its last race here is gone.
            let _ = std::fs::remove_dir(o.dir.join(&job.tournament));
            log(o, format_args!("{} reported: {r:?}", job.race.name));
        }
        // Given back unrun: nothing to keep (the coordinator takes the race
        // back when this worker's token goes, if it did not hear).
        None if outcome == Outcome::Released => {
            let _ = std::fs::remove_dir_all(&out);
        }
        None => {
            log(
                o,
                format_args!(
                    "{}: its coordinator left before taking it; kept in {}",
                    job.race.name,
                    out.display()
                ),
            );
            s.kept.push(out);
        }
    }
}

/// Reports until the coordinator answers, or its tournament is gone.
fn send_report(sh: &Shared, t: &str, report: &Report) -> Option<ReportReply> {
    let body = serde_json::to_vec(report).ok()?;
    let start = Instant::now();
    // Giving a race back is one ask, quick, and not cut short by the
    // second signal that asked for it.
    let released = report.outcome == Outcome::Released;
    let never = AtomicBool::new(false);
    let (timeout, interrupt) = if released {
        (Duration::from_secs(1), &never)
    } else {
        (REPORT_TIMEOUT, &*sh.o.abort)
    };
    loop {
        if let Ok(replies) = sh
            .session
            .get(work::report_key(t, &sh.o.name))
            .payload(body.clone())
            .timeout(timeout)
            .wait()
        {
            while let Some(r) = next_reply(&replies, interrupt) {
                if let Ok(s) = r.result() {
                    if let Ok(rep) = serde_json::from_slice(&s.payload().to_bytes()) {
                        return Some(rep);
                    }
                }
            }
        }
        let present = sh
            .tournaments
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .contains_key(t);
        if (!present && start.elapsed() > Duration::from_secs(10))
            || sh.o.abort.load(Ordering::Relaxed)
        {
            return None;
        }
        std::thread::sleep(Duration::from_millis(500));
    }
}

/// The default slots: half the cores (a race is an arena and its agents).
pub fn default_slots() -> usize {
    (std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(2)
        / 2)
    .max(1)
}

/// The folder a worker's races go under by default.
pub fn default_dir() -> PathBuf {
    Path::new("runs").join("worker")
}
