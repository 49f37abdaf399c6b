//! `paddock tournament CONFIG --workers`: one schedule, its races spread over
//! the `paddock worker` hosts present and this host's own slots
//! ([`crate::work`] for the protocol).
//!
//! The coordinator keeps one queue of the schedule's races. A race leaves it
//! on a lease: to a local slot (run here as `paddock tournament` would) or
//! to a worker that claimed it; the lease lives while the worker's token
//! does. A worker whose token is gone for longer than `grace_s` (killed,
//! unplugged, its link lost) loses its leases, and those races go back to
//! the front of the queue, to run again from the start elsewhere. A report
//! is taken only on the lease the race is out on: its files are fetched
//! into a staging folder, checked, and moved to `out/races/<race>/` where a
//! local run writes them; a report on a revoked lease is ignored, so each
//! race is counted once. The rows come from each race's `results.json` as
//! in a local run, so the same seed gives the same rows; the provenance
//! says where each race ran.
//!
//! Remote teams (`agent = "remote"`) race on workers too, through the
//! coordinator's router (`[workers] teams`): a race with a remote team run
//! on worker `W` has the key name `<race>.W`, which `W`'s access control
//! opens ([`crate::access`]); its processes join the router with `W`'s
//! credentials, the coordinator announces it on `paddock/league/next` as
//! `paddock serve` does, and no two races with the same team run at once
//! (a team's agent drives one race after another).

use crate::access::Role;
use crate::teams;
use crate::transfer;
use crate::work::{self, Claim, ClaimReply, Job, Outcome, Report, ReportReply, WorkerInfo};
use anyhow::Result;
use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tournament::config::{EntrantAgent, WorkersConfig};
use tournament::runner::{rows_of, run_race, Row, RunOptions};
use tournament::schedule::{schedule, Scheduled};
use tournament::summary::{summarise, Provenance};
use tournament::{Summary, TournamentConfig};
use wire::json::RaceResults;
use wire::session::Endpoints;
use zenoh::sample::SampleKind;
use zenoh::Wait;

/// The coordinator's default listener when `[workers]` names none.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7448";
/// Where the local slots' races are said to run.
pub const LOCAL: &str = "local";

pub struct CoordinatorOptions {
    /// `out`, `exe`, `quiet`; `jobs` is the local slots unless
    /// `[workers] local_slots` says otherwise.
    pub run: RunOptions,
    pub workers: WorkersConfig,
    /// The coordinator's own Zenoh config file (`--zenoh-config`), if any;
    /// its local races do not use it.
    pub config_file: Option<std::path::PathBuf>,
    /// SIGINT, SIGTERM: the tournament ends at once (races held by
    /// workers are abandoned; no report is written).
    pub stop: Arc<AtomicBool>,
}

#[derive(Debug, Clone)]
struct Lease {
    id: u64,
    worker: String,
}

#[derive(Debug, Clone)]
struct Present {
    info: WorkerInfo,
    /// When its token went (None: it is there).
    gone_since: Option<Instant>,
}

#[derive(Default)]
struct State {
    pending: VecDeque<usize>,
    /// Each race's remote teams (none: missing).
    teams: Vec<Vec<String>>,
    leases: BTreeMap<usize, Lease>,
    next_lease: u64,
    rows: Vec<Option<Vec<Row>>>,
    ran_on: BTreeMap<usize, String>,
    workers: BTreeMap<String, Present>,
    started: bool,
    /// Races handed out again after their worker went.
    reissued: usize,
}

impl State {
    fn done(&self) -> bool {
        self.rows.iter().all(Option::is_some)
    }

    fn teams_of(&self, i: usize) -> &[String] {
        self.teams.get(i).map(Vec::as_slice).unwrap_or_default()
    }

    /// The next race on a new lease for `worker`: the first in the queue
    /// none of whose remote teams races now.
    fn lease(&mut self, worker: &str) -> Option<(usize, u64)> {
        if !self.started {
            return None;
        }
        let busy: Vec<&String> = self.leases.keys().flat_map(|&i| self.teams_of(i)).collect();
        let at = self
            .pending
            .iter()
            .position(|&i| self.teams_of(i).iter().all(|t| !busy.contains(&t)))?;
        let i = self.pending.remove(at)?;
        self.next_lease += 1;
        self.leases.insert(
            i,
            Lease {
                id: self.next_lease,
                worker: worker.to_string(),
            },
        );
        Some((i, self.next_lease))
    }

    fn holds(&self, i: usize, lease: u64, worker: &str) -> bool {
        self.leases
            .get(&i)
            .is_some_and(|l| l.id == lease && l.worker == worker)
            && self.rows.get(i).is_some_and(Option::is_none)
    }

    /// Back to the front of the queue: every race `worker` holds.
    fn revoke(&mut self, worker: &str) -> Vec<usize> {
        let lost: Vec<usize> = self
            .leases
            .iter()
            .filter(|(_, l)| l.worker == worker)
            .map(|(&i, _)| i)
            .collect();
        for &i in lost.iter().rev() {
            self.leases.remove(&i);
            self.pending.push_front(i);
        }
        self.reissued += lost.len();
        lost
    }
}

struct Ctx<'a> {
    c: &'a TournamentConfig,
    races: &'a [Scheduled],
    o: &'a CoordinatorOptions,
    tid: String,
    session: zenoh::Session,
    state: Mutex<State>,
    bar: indicatif::ProgressBar,
    /// With remote teams: the races' announcements, each remote car's team
    /// and the client config of this host's own race processes.
    remote: Option<Remote>,
}

struct Remote {
    announcer: crate::serve::Announcer,
    teams_of: BTreeMap<String, String>,
    local: PathBuf,
}

impl Ctx<'_> {
    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A line of the log: above the progress bar, or on stderr when none
    /// shows (quiet, or not a terminal).
    fn say(&self, msg: String) {
        if self.bar.is_hidden() {
            eprintln!("{msg}");
        } else {
            self.bar.println(msg);
        }
    }

    fn progress(&self) {
        let s = self.lock();
        let running: Vec<String> = s
            .leases
            .iter()
            .map(|(&i, l)| format!("{}@{}", self.races[i].name, l.worker))
            .collect();
        self.bar.set_message(running.join(" "));
        self.bar
            .set_position(s.rows.iter().filter(|r| r.is_some()).count() as u64);
    }
}

/// The checks before a tournament goes to workers: with `teams`, a worker
/// among them and the TLS files there; remote teams only with `teams`
/// (their router), each a racer there, and every race's key name distinct
/// from every other's, as each worker would run it.
pub fn check(c: &TournamentConfig, w: &WorkersConfig) -> Result<(), bounds::Invalid> {
    use bounds::Invalid;
    let remote = c.entrants.iter().find(|e| e.agent == EntrantAgent::Remote);
    let Some(dir) = &w.teams else {
        if let Some(e) = remote {
            return Err(Invalid::config(format!(
                "entrant {:?}: agent = \"remote\" on workers needs [workers] teams \
                 (the coordinator's router, which remote teams and workers reach)",
                e.name
            )));
        }
        return tls_files(w);
    };
    let roster =
        teams::roster(dir).map_err(|e| Invalid::config(format!("workers.teams: {e:#}")))?;
    let workers: Vec<&String> = roster
        .iter()
        .filter(|(_, r)| r.contains(&Role::Worker))
        .map(|(n, _)| n)
        .collect();
    if workers.is_empty() {
        return Err(Invalid::config(format!(
            "workers.teams: {}: no team with the worker role (paddock teams add NAME --role worker)",
            dir.display()
        )));
    }
    crate::serve::check_remote_teams(c, &roster, dir)?;
    // A worker's rules name its races' keys: no two may be equal. (The
    // schedule's race names hold no '.' after the tournament's name, so
    // none is today; this guards the rule should they change.)
    let mut seen: BTreeMap<String, String> = BTreeMap::new();
    let (races, remote) = race_keys(c).map_err(|e| Invalid::config(format!("{e:#}")))?;
    let mut names: Vec<(String, String)> = races
        .iter()
        .map(|k| (k.clone(), format!("race {k}")))
        .collect();
    for k in &remote {
        for wk in &workers {
            names.push((
                crate::access::worker_race_key(k, wk),
                format!("race {k} on worker {wk}"),
            ));
        }
    }
    for (key, what) in names {
        if let Some(other) = seen.insert(key.clone(), what.clone()) {
            return Err(Invalid::config(format!(
                "the key name {key:?} would be both {other}'s and {what}'s \
                 (a worker's access control could not tell them apart): rename the worker or the tournament"
            )));
        }
    }
    tls_files(w)
}

fn tls_files(w: &WorkersConfig) -> Result<(), bounds::Invalid> {
    for (k, p) in [("tls_cert", &w.tls_cert), ("tls_key", &w.tls_key)] {
        if let Some(p) = p.as_ref().filter(|p| !p.is_file()) {
            return Err(bounds::Invalid::config(format!(
                "workers.{k}: {}: no such file",
                p.display()
            )));
        }
    }
    Ok(())
}

/// Every race's plain key name, and those of the races with a remote team.
fn race_keys(c: &TournamentConfig) -> Result<(Vec<String>, Vec<String>)> {
    let (mut all, mut remote) = (Vec::new(), Vec::new());
    for s in schedule(c) {
        let key = tournament::runner::race_config(c, &s)?.name;
        if has_remote(c, &s) {
            remote.push(key.clone());
        }
        all.push(key);
    }
    Ok((all, remote))
}

/// Whether a remote team races in `s`.
pub fn has_remote(c: &TournamentConfig, s: &Scheduled) -> bool {
    s.grid.iter().any(|&e| {
        c.entrants
            .get(e)
            .is_some_and(|e| e.agent == EntrantAgent::Remote)
    })
}

/// The coordinator's session: a router of its own with the workers'
/// credentials and access control (`[workers] teams`), or a peer.
fn open_session(
    c: &TournamentConfig,
    o: &CoordinatorOptions,
) -> Result<(zenoh::Session, Option<crate::serve::Server>)> {
    let w = &o.workers;
    if let Some(dir) = &w.teams {
        let roster = teams::roster(dir)?;
        let so = crate::serve::ServeOptions {
            league: PathBuf::from(&c.name),
            teams: dir.clone(),
            listen: w.listen.clone(),
            tls: match (&w.tls_cert, &w.tls_key) {
                (Some(cert), Some(key)) => Some(crate::serve::TlsFiles {
                    cert: cert.clone(),
                    key: key.clone(),
                    client_ca: None,
                }),
                _ => None,
            },
            run: o.run.clone(),
            link_lease_ms: Some(work::LINK_LEASE_MS),
            worker_races: race_keys(c)?.1,
            arena_in_router: false,
        };
        let srv = crate::serve::open(&roster, &so, &o.run.out.join("server"))?;
        return Ok((srv.router.clone(), Some(srv)));
    }
    let mut endpoints = Endpoints::new(w.listen.clone(), w.connect.clone())
        .for_bulk()
        .connect_in_background()
        .with_lease_ms(work::LINK_LEASE_MS);
    match &o.config_file {
        Some(f) => endpoints = endpoints.with_config_file(f.clone()),
        None if w.listen.is_empty() && w.connect.is_empty() => {
            endpoints.listen = vec![DEFAULT_LISTEN.to_string()];
        }
        None => {}
    }
    Ok((wire::session::open_unless(&endpoints, &o.stop)?, None))
}

/// Runs the tournament over the workers (and the local slots) and writes
/// its report to `o.run.out`.
pub fn run(c: &TournamentConfig, config_text: &str, o: &CoordinatorOptions) -> Result<Summary> {
    check(c, &o.workers)?;
    std::fs::create_dir_all(&o.run.out)?;
    let started = Instant::now();
    let races = schedule(c);
    let w = &o.workers;
    let (session, router) = open_session(c, o)?;
    let remote = match &router {
        Some(srv) if races.iter().any(|s| has_remote(c, s)) => Some(Remote {
            announcer: crate::serve::Announcer::start(&srv.router, None)?,
            teams_of: crate::serve::teams_of(c),
            local: srv.local.clone(),
        }),
        _ => None,
    };
    let tid = format!(
        "{}-{:08x}",
        tournament::config::car_name(&c.name),
        rand::random::<u32>()
    );
    // What a worker runs: the config without its [workers] table.
    let job_config = TournamentConfig {
        workers: None,
        ..c.clone()
    };
    let local_slots = w
        .local_slots
        .map(|n| n.max(0) as usize)
        .unwrap_or(o.run.jobs.max(1));
    let ctx = Ctx {
        c,
        races: &races,
        o,
        tid: tid.clone(),
        session: session.clone(),
        state: Mutex::new(State {
            pending: (0..races.len()).collect(),
            teams: races
                .iter()
                // (Only a remote entrant has a team.)
                .map(|s| {
                    s.grid
                        .iter()
                        .filter_map(|&e| c.entrants[e].team.clone())
                        .collect()
                })
                .collect(),
            rows: vec![None; races.len()],
            started: w.min <= 0,
            ..Default::default()
        }),
        bar: race::progress::bar(races.len() as u64, o.run.quiet, "races"),
        remote,
    };
    let ctx = &ctx;
    let zerr = |e: zenoh::Error| anyhow::anyhow!("{e}");
    let workers = session
        .liveliness()
        .declare_subscriber(work::WORKER_TOKENS)
        .history(true)
        .wait()
        .map_err(zerr)?;
    let claims = session
        .declare_queryable(format!("paddock/tournaments/{tid}/claim/*"))
        .wait()
        .map_err(zerr)?;
    let reports = session
        .declare_queryable(format!("paddock/tournaments/{tid}/report/*"))
        .wait()
        .map_err(zerr)?;
    let token = session
        .liveliness()
        .declare_token(work::tournament_token(&tid))
        .wait()
        .map_err(zerr)?;
    ctx.say(format!(
        "tournament {tid}: {} races; waiting for {} worker(s), {local_slots} local slot(s)",
        races.len(),
        w.min.max(0)
    ));
    let stopped = std::thread::scope(|sc| {
        for w in 0..local_slots {
            sc.spawn(move || {
                // `--pin`: each local slot's races on a CPU of its own.
                if ctx.o.run.pin {
                    match race::local::pin_this_thread(w) {
                        Ok(cpu) => ctx.say(format!("local slot {w}: its races on CPU {cpu}")),
                        Err(e) => ctx.say(format!("local slot {w}: races not pinned: {e}")),
                    }
                }
                local_slot(ctx)
            });
        }
        sc.spawn(|| {
            while !ctx.o.stop.load(Ordering::Relaxed) && !ctx.lock().done() {
                if let Ok(Some(q)) = claims.recv_timeout(Duration::from_millis(100)) {
                    answer_claim(ctx, &job_config, q);
                }
            }
        });
        loop {
            if o.stop.load(Ordering::Relaxed) {
                break true;
            }
            while let Ok(Some(s)) = workers.try_recv() {
                worker_token(ctx, &s);
            }
            while let Ok(Some(q)) = reports.try_recv() {
                // Fetching takes a while: each report on its own thread.
                sc.spawn(|| take_report(ctx, q));
            }
            supervise(ctx);
            ctx.progress();
            if ctx.lock().done() {
                break false;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    });
    // No claim or report is answered from here on: undeclared at once, a
    // worker's query ends with no reply instead of waiting out its timeout
    // while the end is announced.
    drop((claims, reports, token));
    ctx.bar.finish_and_clear();
    if let (Some(r), false) = (&ctx.remote, stopped) {
        // Every remote team's agent sees the end.
        r.announcer.set(wire::json::LeagueAnnouncement {
            league: c.name.clone(),
            done: true,
            ..Default::default()
        });
        std::thread::sleep(Duration::from_secs(3));
    }
    let _ = std::fs::remove_dir_all(o.run.out.join(".incoming"));
    if stopped {
        anyhow::bail!("stopped before the tournament ended (no report written)");
    }
    let s = ctx.lock();
    let rows: Vec<Row> = s.rows.iter().flatten().flatten().cloned().collect();
    let mut summary = summarise(c, &races, &rows);
    let mut p = Provenance::here(
        config_text,
        c.seed,
        started.elapsed().as_secs_f64(),
        local_slots,
    );
    p.ran_on = s
        .ran_on
        .iter()
        .map(|(&i, w)| (races[i].name.clone(), w.clone()))
        .collect();
    summary.provenance = p;
    drop(s);
    tournament::report::write(&summary, &o.run.out)?;
    Ok(summary)
}

/// A local slot: takes races from the queue until none is left.
fn local_slot(ctx: &Ctx) {
    let mut ro = ctx.o.run.clone();
    ro.before_race = None;
    // A stop kills the races running here.
    ro.abort = Some(ctx.o.stop.clone());
    loop {
        if ctx.o.stop.load(Ordering::Relaxed) {
            return;
        }
        let next = ctx.lock().lease(LOCAL);
        let Some((i, lease)) = next else {
            if ctx.lock().done() {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
            continue;
        };
        let s = &ctx.races[i];
        let res = match (&ctx.remote, has_remote(ctx.c, s)) {
            // Its processes meet the remote teams at the router.
            (Some(r), true) => {
                let ro = RunOptions {
                    zenoh_config: Some(r.local.clone()),
                    ..ro.clone()
                };
                announce(ctx, i, None);
                run_race(ctx.c, i, s, &ro)
            }
            _ => run_race(ctx.c, i, s, &ro),
        };
        if let Err(e) = &res {
            ctx.say(format!("{}: {e:#}", ctx.races[i].name));
        }
        let rows = rows_of(ctx.c, &ctx.races[i], &res);
        let mut s = ctx.lock();
        if s.holds(i, lease, LOCAL) {
            s.rows[i] = Some(rows);
            s.ran_on.insert(i, LOCAL.to_string());
            s.leases.remove(&i);
        }
    }
}

/// Announces race `i` about to start on `worker` (None: here) if a remote
/// team races in it.
fn announce(ctx: &Ctx, i: usize, worker: Option<&str>) {
    let Some(r) = &ctx.remote else { return };
    let s = &ctx.races[i];
    if !has_remote(ctx.c, s) {
        return;
    }
    match tournament::runner::race_config(ctx.c, s) {
        Ok(mut rc) => {
            if let Some(w) = worker {
                rc.name = crate::access::worker_race_key(&rc.name, w);
            }
            r.announcer.put(
                i,
                crate::serve::announcement(ctx.c, &r.teams_of, ctx.races.len(), i, s, &rc),
            );
        }
        Err(e) => tracing::warn!("{}: {e:#}", s.name),
    }
}

/// A worker's token came or went.
fn worker_token(ctx: &Ctx, s: &zenoh::sample::Sample) {
    let Some(info) = work::parse_worker_token(s.key_expr().as_str()) else {
        return;
    };
    let mut st = ctx.lock();
    if s.kind() == SampleKind::Put {
        if info.version != work::VERSION {
            ctx.say(format!(
                "worker {} on {} runs paddock {}, this coordinator {}: left out",
                info.name,
                info.host,
                info.version,
                work::VERSION
            ));
        } else if !st.workers.contains_key(&info.name) {
            ctx.say(format!(
                "worker {} joined ({} slots on {})",
                info.name, info.slots, info.host
            ));
        }
        st.workers.insert(
            info.name.clone(),
            Present {
                info,
                gone_since: None,
            },
        );
    } else if let Some(p) = st.workers.get_mut(&info.name) {
        p.gone_since.get_or_insert_with(Instant::now);
    }
}

/// Starts the tournament once enough workers are there; takes back the
/// races of workers gone past the grace period.
fn supervise(ctx: &Ctx) {
    let grace = Duration::from_secs_f64(ctx.o.workers.grace_s);
    let mut st = ctx.lock();
    if let Some(r) = &ctx.remote {
        // A race no longer out is no longer announced.
        r.announcer.retain(|i| st.leases.contains_key(&i));
    }
    let present = st
        .workers
        .values()
        .filter(|p| p.gone_since.is_none() && p.info.version == work::VERSION)
        .count();
    if !st.started && present as i64 >= ctx.o.workers.min {
        st.started = true;
        ctx.say(format!("{present} worker(s) present: the races start"));
    }
    let gone: Vec<String> = st
        .workers
        .iter()
        .filter(|(_, p)| p.gone_since.is_some_and(|t| t.elapsed() >= grace))
        .map(|(n, _)| n.clone())
        .collect();
    for name in gone {
        st.workers.remove(&name);
        let lost = st.revoke(&name);
        let names: Vec<&str> = lost.iter().map(|&i| ctx.races[i].name.as_str()).collect();
        ctx.say(format!(
            "worker {name} gone for {:.1} s{}",
            grace.as_secs_f64(),
            if names.is_empty() {
                String::new()
            } else {
                format!(": {} handed out again", names.join(", "))
            }
        ));
    }
}

fn reply_json<T: serde::Serialize>(q: &zenoh::query::Query, v: &T) {
    let body = serde_json::to_vec(v).unwrap_or_default();
    let _ = q.reply(q.key_expr().clone(), body).wait();
}

/// A worker asks for a race.
fn answer_claim(ctx: &Ctx, config: &TournamentConfig, q: zenoh::query::Query) {
    let key = q.key_expr().as_str().to_string();
    let asker = work::asker(&key).unwrap_or("").to_string();
    let claim: Option<Claim> = q
        .payload()
        .and_then(|p| serde_json::from_slice(&p.to_bytes()).ok());
    let Some(claim) = claim.filter(|c| c.worker == asker) else {
        return reply_json(
            &q,
            &ClaimReply::Refused {
                reason: "a claim names its worker in its key and its body".into(),
            },
        );
    };
    if claim.version != work::VERSION {
        return reply_json(
            &q,
            &ClaimReply::Refused {
                reason: format!(
                    "this worker runs paddock {}, the coordinator {}",
                    claim.version,
                    work::VERSION
                ),
            },
        );
    }
    let mut st = ctx.lock();
    if st
        .workers
        .get(&asker)
        .is_none_or(|p| p.gone_since.is_some())
    {
        // Its token is not (yet, or any more) there: no lease to tie.
        return reply_json(&q, &ClaimReply::Wait);
    }
    if st.done() {
        return reply_json(&q, &ClaimReply::Done);
    }
    let Some((i, lease)) = st.lease(&asker) else {
        return reply_json(&q, &ClaimReply::Wait);
    };
    drop(st);
    ctx.say(format!("{} -> {asker} (lease {lease})", ctx.races[i].name));
    announce(ctx, i, Some(&asker));
    reply_json(
        &q,
        &ClaimReply::Race(Box::new(Job {
            tournament: ctx.tid.clone(),
            index: i,
            lease,
            config: config.clone(),
            race: ctx.races[i].clone(),
        })),
    );
}

/// A worker reports a race: fetch, check, count once, answer.
fn take_report(ctx: &Ctx, q: zenoh::query::Query) {
    let key = q.key_expr().as_str().to_string();
    let asker = work::asker(&key).unwrap_or("").to_string();
    let report: Option<Report> = q
        .payload()
        .and_then(|p| serde_json::from_slice(&p.to_bytes()).ok());
    let ignored = |reason: String| ReportReply::Ignored { reason };
    let Some(r) = report.filter(|r| r.worker == asker && r.index < ctx.races.len()) else {
        return reply_json(&q, &ignored("not a report of this worker's".into()));
    };
    let name = ctx.races[r.index].name.clone();
    if !ctx.lock().holds(r.index, r.lease, &asker) {
        return reply_json(
            &q,
            &ignored(format!("lease {} of {name} is not {asker}'s", r.lease)),
        );
    }
    if r.outcome == Outcome::Released {
        let mut st = ctx.lock();
        if st.holds(r.index, r.lease, &asker) {
            st.leases.remove(&r.index);
            st.pending.push_front(r.index);
        }
        drop(st);
        ctx.say(format!("{asker} gave {name} back"));
        return reply_json(&q, &ReportReply::Accepted);
    }
    let staging = ctx.o.run.out.join(".incoming").join(r.lease.to_string());
    let fetched = transfer::fetch(
        &ctx.session,
        &work::files_key(&asker, &ctx.tid, r.lease),
        &r.files,
        &staging,
        Duration::from_secs(10),
        Some(&ctx.o.stop),
    );
    let res: Result<RaceResults> = match (&fetched, &r.outcome) {
        (Err(e), _) => {
            let _ = std::fs::remove_dir_all(&staging);
            // Not counted: the lease stands until the worker reports again
            // or goes.
            ctx.say(format!("{name} from {asker}: {e:#}"));
            return reply_json(&q, &ignored(format!("fetching the files: {e:#}")));
        }
        (Ok(_), Outcome::Failed { error }) => Err(anyhow::anyhow!("{error}")),
        (Ok(_), _) => RaceResults::load(&staging.join("results.json")),
    };
    let rows = rows_of(ctx.c, &ctx.races[r.index], &res);
    let dest = ctx.o.run.out.join("races").join(&name);
    let mut st = ctx.lock();
    if !st.holds(r.index, r.lease, &asker) {
        drop(st);
        let _ = std::fs::remove_dir_all(&staging);
        return reply_json(
            &q,
            &ignored(format!("{name}: the lease went while fetching")),
        );
    }
    let _ = std::fs::remove_dir_all(&dest);
    let moved = std::fs::create_dir_all(dest.parent().unwrap_or(&dest))
        .and_then(|_| std::fs::rename(&staging, &dest));
    if let Err(e) = moved {
        drop(st);
        ctx.say(format!(
            "{name}: cannot move its files to {}: {e}",
            dest.display()
        ));
        return reply_json(
            &q,
            &ignored(format!("the coordinator could not write: {e}")),
        );
    }
    st.rows[r.index] = Some(rows);
    st.ran_on.insert(r.index, asker.clone());
    st.leases.remove(&r.index);
    drop(st);
    if let Err(e) = &res {
        ctx.say(format!("{name} on {asker}: {e:#}"));
    }
    if let Ok(f) = &fetched {
        tracing::info!(
            "{name} from {asker}: {} bytes, {} chunks again",
            f.bytes,
            f.retried
        );
    }
    reply_json(&q, &ReportReply::Accepted);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_race_is_counted_on_its_current_lease_only_and_a_lost_worker_gives_its_races_back() {
        let mut s = State {
            pending: (0..3).collect(),
            rows: vec![None; 3],
            ..Default::default()
        };
        assert_eq!(s.lease("a"), None, "nothing before the start");
        s.started = true;
        let (i, la) = s.lease("a").unwrap();
        let (j, lb) = s.lease("b").unwrap();
        assert_eq!((i, j), (0, 1));
        assert!(s.holds(0, la, "a") && !s.holds(0, la, "b") && !s.holds(0, lb, "a"));
        // a goes: race 0 back to the front, on a new lease for b.
        assert_eq!(s.revoke("a"), vec![0]);
        assert!(!s.holds(0, la, "a"), "a's late report is not counted");
        let (k, lb2) = s.lease("b").unwrap();
        assert_eq!(k, 0);
        assert!(s.holds(0, lb2, "b") && lb2 > lb);
        s.rows[0] = Some(Vec::new());
        assert!(!s.holds(0, lb2, "b"), "reported once");
        assert_eq!(s.reissued, 1);
        assert!(!s.done());
    }

    #[test]
    fn a_remote_team_races_in_one_race_at_a_time() {
        let t = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let mut s = State {
            pending: (0..4).collect(),
            teams: vec![t(&["red"]), t(&["red", "blue"]), t(&[]), t(&["blue"])],
            rows: vec![None; 4],
            started: true,
            ..Default::default()
        };
        let (a, _) = s.lease("wa").unwrap();
        assert_eq!(a, 0);
        // Race 1 has red too: the next free one is 2, then 3 (blue).
        assert_eq!(s.lease("wb").unwrap().0, 2);
        assert_eq!(s.lease("wc").unwrap().0, 3);
        assert_eq!(s.lease("wd"), None, "red and blue are both racing");
        s.leases.remove(&0);
        assert_eq!(s.lease("wd"), None, "blue still is");
        s.leases.remove(&3);
        assert_eq!(s.lease("wd").unwrap().0, 1);
        assert!(s.pending.is_empty());
    }
}
