//! `paddock serve`: a league for teams on other hosts.
//!
//! 1. The server's files, in `<out>/server/`: `credentials.txt` (the teams'
//!    and the server's own user, Zenoh's usrpwd dictionary, 0600),
//!    `router.json5` (the router's whole Zenoh config: listeners, TLS, the
//!    dictionary, and the `access_control` of [`crate::access`]), and
//!    `local.json5` (the client config of the server's own processes).
//! 2. A Zenoh router in this process, from `router.json5`: the only entry
//!    point for remote processes (they connect in client mode, scouting
//!    off, so no link goes around it), plus a loopback listener for the
//!    server's own processes.
//! 3. The league's races one after another as a tournament's (same
//!    schedule, results, logs, report), every process of a race started
//!    with `--zenoh-config local.json5`, so that arena and built-in agents
//!    meet remote agents at the router. A remote entrant is an external car
//!    named after its team. With `arena_in_router` (`paddock serve`'s
//!    default since 2026-12-19), each race's arena runs in this process on
//!    the router's own session, one hop from each team; without it
//!    (`--arena-process`) a process, a client of the router, two hops
//!    ([`bench_secure_loop`] measures both).
//! 4. Before each race, and while it runs, [`LeagueAnnouncement`] on
//!    `paddock/league/next` twice a second: race, track, laps, the grid
//!    and the start deadline. A team's agent that does not join within the
//!    race's start timeout leaves its car a DNF ("never joined"), and the
//!    league goes on. At the end, `done` for a few seconds.

use crate::access::{access_control, Role, SERVER_USER};
use crate::teams::{self, ClientConfig, Credentials};
use anyhow::{Context, Result};
use bounds::Invalid;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use tournament::config::{EntrantAgent, TournamentConfig};
use tournament::runner::RunOptions;
use tournament::Summary;
use wire::json::{AnnouncedCar, LeagueAnnouncement};
use zenoh::Wait;

/// The router's TLS files (`--tls-cert`, `--tls-key`, `--tls-client-ca`).
#[derive(Debug, Clone)]
pub struct TlsFiles {
    pub cert: PathBuf,
    pub key: PathBuf,
    /// With it, mutual TLS: a client must show a certificate this CA signed.
    pub client_ca: Option<PathBuf>,
}

pub struct ServeOptions {
    /// The league file, for error messages.
    pub league: PathBuf,
    /// The teams folder (`paddock teams add --dir`).
    pub teams: PathBuf,
    /// Endpoints remote teams reach (e.g. `quic/0.0.0.0:7447`).
    pub listen: Vec<String>,
    pub tls: Option<TlsFiles>,
    /// The races: `exe`, `out`, `quiet` (jobs is 1: a team's one process
    /// drives its races one after another).
    pub run: RunOptions,
    /// The router's link lease (ms; None: Zenoh's 10 s).
    pub link_lease_ms: Option<u64>,
    /// The plain key names of the races that workers may run for remote
    /// teams (`crate::access::worker_race_key`); empty for a league.
    pub worker_races: Vec<String>,
    /// Each race's arena in this process on the router's own session
    /// (`paddock serve`'s default); false: a process, a client of the router.
    pub arena_in_router: bool,
}

/// What `paddock serve` checks before anything starts: every remote
/// entrant's team exists and may race, the TLS files are there, every
/// listener is an endpoint (a `quic/` or `tls/` one needs the certificate).
pub fn check(
    c: &TournamentConfig,
    o: &ServeOptions,
) -> Result<BTreeMap<String, Vec<Role>>, Invalid> {
    let roster = teams::roster(&o.teams).map_err(|e| Invalid::config(format!("{e:#}")))?;
    check_remote_teams(c, &roster, &o.teams).map_err(|e| e.in_file(&o.league))?;
    if let Some(t) = &o.tls {
        for (flag, p) in [("--tls-cert", Some(&t.cert)), ("--tls-key", Some(&t.key))]
            .into_iter()
            .chain([("--tls-client-ca", t.client_ca.as_ref())])
        {
            if let Some(p) = p {
                if !p.is_file() {
                    return Err(Invalid::config(format!(
                        "{flag} {}: no such file",
                        p.display()
                    )));
                }
            }
        }
    }
    if o.listen.is_empty() {
        return Err(Invalid::config(
            "paddock serve needs --listen EP (e.g. quic/0.0.0.0:7447)",
        ));
    }
    for l in &o.listen {
        teams::check_endpoint("--listen", l)?;
        if !l.starts_with("tcp/") && o.tls.is_none() {
            return Err(Invalid::config(format!(
                "--listen {l}: needs --tls-cert and --tls-key"
            )));
        }
    }
    Ok(roster)
}

/// Every remote entrant's team is in `roster` (the teams of `dir`) with the
/// racer role.
pub fn check_remote_teams(
    c: &TournamentConfig,
    roster: &BTreeMap<String, Vec<Role>>,
    dir: &Path,
) -> Result<(), Invalid> {
    for (i, e) in c.entrants.iter().enumerate() {
        if e.agent != EntrantAgent::Remote {
            continue;
        }
        let team = e.team.as_deref().unwrap_or_default();
        match roster.get(team) {
            None => {
                return Err(Invalid::config(format!(
                "entrants[{i}].team = {team:?}: no such team in {} (paddock teams add {team} ...)",
                Credentials::path(dir).display()
            )))
            }
            Some(roles) if !roles.contains(&Role::Racer) => {
                return Err(Invalid::config(format!(
                    "entrants[{i}].team = {team:?}: the team has no racer role"
                )))
            }
            _ => {}
        }
    }
    Ok(())
}

/// The router's Zenoh config.
pub fn router_config(
    roster: &BTreeMap<String, Vec<Role>>,
    worker_races: &[String],
    listen: &[String],
    dictionary: &Path,
    tls: Option<&TlsFiles>,
) -> Value {
    let mut link = json!({});
    if let Some(t) = tls {
        link = json!({"tls": {
            "listen_certificate": t.cert,
            "listen_private_key": t.key,
            "enable_mtls": t.client_ca.is_some(),
        }});
        if let Some(ca) = &t.client_ca {
            link["tls"]["root_ca_certificate"] = json!(ca);
        }
    }
    json!({
        "mode": "router",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": false}, "gossip": {"enabled": false}},
        "transport": {
            "auth": {"usrpwd": {"dictionary_file": dictionary}},
            "link": link,
        },
        "access_control": access_control(roster, worker_races),
    })
}

/// The server's files and its router, open.
pub struct Server {
    pub dir: PathBuf,
    /// The client config of the server's own processes.
    pub local: PathBuf,
    pub router: zenoh::Session,
}

/// Writes the server's files into `dir` and opens the router.
pub fn open(roster: &BTreeMap<String, Vec<Role>>, o: &ServeOptions, dir: &Path) -> Result<Server> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let dir = dir.canonicalize()?;
    let mut creds = Credentials::load(&o.teams)?;
    let password = teams::new_password();
    creds.users.insert(SERVER_USER.into(), password.clone());
    creds.save(&dir)?;
    let internal = wire::session::loopback_endpoint()?;
    let mut listen = o.listen.clone();
    listen.push(internal.clone());
    // Absolute paths: router.json5 reads the same from any folder.
    let abs = |p: &PathBuf| p.canonicalize().unwrap_or_else(|_| p.clone());
    let tls = o.tls.as_ref().map(|t| TlsFiles {
        cert: abs(&t.cert),
        key: abs(&t.key),
        client_ca: t.client_ca.as_ref().map(abs),
    });
    let mut cfg = router_config(
        roster,
        &o.worker_races,
        &listen,
        &Credentials::path(&dir),
        tls.as_ref(),
    );
    if let Some(ms) = o.link_lease_ms {
        cfg["transport"]["link"]["tx"] = json!({ "lease": ms });
    }
    let router_file = dir.join("router.json5");
    teams::write_private(&router_file, &serde_json::to_vec_pretty(&cfg)?)?;
    let local = dir.join("local.json5");
    ClientConfig::new(&internal, SERVER_USER, &password, None).save(&local)?;
    let zc = wire::session::load_config(&router_file)?;
    let router = zenoh::open(zc)
        .wait()
        .map_err(|e| anyhow::anyhow!("opening the league router ({listen:?}): {e}"))?;
    Ok(Server { dir, local, router })
}

fn unix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Puts the current announcements on `paddock/league/next` every 500 ms
/// until dropped: a league's one race, or a tournament on workers' races
/// with remote teams running at once (each follower takes those of its
/// team).
pub(crate) struct Announcer {
    now: Arc<Mutex<BTreeMap<usize, LeagueAnnouncement>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Announcer {
    pub(crate) fn start(
        session: &zenoh::Session,
        first: Option<LeagueAnnouncement>,
    ) -> Result<Self> {
        let publisher = session
            .declare_publisher(wire::keys::LEAGUE_NEXT)
            .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
            .wait()
            .map_err(wire::session::zerr)?;
        let now: Arc<Mutex<BTreeMap<usize, LeagueAnnouncement>>> =
            Arc::new(Mutex::new(first.into_iter().map(|a| (0, a)).collect()));
        let stop = Arc::new(AtomicBool::new(false));
        let (n, s) = (now.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                let all: Vec<Vec<u8>> = {
                    let a = n.lock().unwrap_or_else(|e| e.into_inner());
                    a.values()
                        .map(|a| serde_json::to_vec(a).unwrap_or_default())
                        .collect()
                };
                for json in all {
                    if let Err(e) = publisher.put(json).wait() {
                        tracing::warn!("announcing: {e}");
                    }
                }
                std::thread::sleep(Duration::from_millis(500));
            }
        });
        Ok(Self {
            now,
            stop,
            thread: Some(thread),
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<usize, LeagueAnnouncement>> {
        self.now.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The one announcement from now on.
    pub(crate) fn set(&self, a: LeagueAnnouncement) {
        let mut m = self.lock();
        m.clear();
        m.insert(0, a);
    }

    /// Race `i`'s announcement, beside the others.
    pub(crate) fn put(&self, i: usize, a: LeagueAnnouncement) {
        self.lock().insert(i, a);
    }

    /// Keeps the announcements of the races `keep` says.
    pub(crate) fn retain(&self, keep: impl Fn(usize) -> bool) {
        self.lock().retain(|&i, _| keep(i));
    }
}

impl Drop for Announcer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Each remote entrant's car and its team.
pub(crate) fn teams_of(c: &TournamentConfig) -> BTreeMap<String, String> {
    c.entrants
        .iter()
        .filter(|e| e.agent == EntrantAgent::Remote)
        .filter_map(|e| Some((e.car(), e.team.clone()?)))
        .collect()
}

/// The announcement of race `i` (0-based) about to start as `rc` (its key
/// name, the grid with each remote car's team, the start deadline).
pub(crate) fn announcement(
    c: &TournamentConfig,
    teams_of: &BTreeMap<String, String>,
    races: usize,
    i: usize,
    s: &tournament::schedule::Scheduled,
    rc: &race::config::RaceConfig,
) -> LeagueAnnouncement {
    LeagueAnnouncement {
        league: c.name.clone(),
        races,
        race: rc.name.clone(),
        index: i + 1,
        track: s.track.clone(),
        laps: s.laps,
        mode: rc.mode.to_string(),
        cars: rc
            .cars
            .iter()
            .map(|car| AnnouncedCar {
                car: car.name.clone(),
                team: teams_of.get(&car.name).cloned(),
            })
            .collect(),
        start_timeout_s: c.start_timeout_s,
        // The arena is up within a few seconds, then waits this long.
        start_deadline_unix_s: unix_now() + 5.0 + c.start_timeout_s,
        done: false,
    }
}

/// Runs the league: the router, the announcements, the races, the report.
pub fn serve(c: &TournamentConfig, config_text: &str, o: &ServeOptions) -> Result<Summary> {
    let roster = check(c, o)?;
    let server = open(&roster, o, &o.run.out.join("server"))?;
    let teams_of = teams_of(c);
    let races = tournament::schedule::schedule(c).len();
    let base = LeagueAnnouncement {
        league: c.name.clone(),
        races,
        ..Default::default()
    };
    let announcer = Arc::new(Announcer::start(&server.router, Some(base))?);
    let a = announcer.clone();
    let cc = c.clone();
    let routes = RaceRoutes::new(&server.router);
    let before: tournament::runner::BeforeRace = Arc::new(move |i, s, rc| {
        routes.race(&rc.name, rc.cars.iter().map(|c| c.name.as_str()));
        a.set(announcement(&cc, &teams_of, races, i, s, rc))
    });
    // Every process of the races joins through the router as the server.
    let run = RunOptions {
        jobs: 1,
        before_race: Some(before),
        zenoh_config: Some(server.local.clone()),
        router: o.arena_in_router.then(|| server.router.clone()),
        ..o.run.clone()
    };
    let summary = tournament::run_tournament(c, config_text, &run);
    announcer.set(LeagueAnnouncement {
        league: c.name.clone(),
        done: true,
        ..Default::default()
    });
    // Long enough for every follower to see the end.
    std::thread::sleep(Duration::from_secs(3));
    drop(announcer);
    drop(server);
    summary
}

/// The car keys of the race running, declared on the router's own session,
/// so that the router takes every scan, odometry and drive it forwards on a
/// cached route, its access control's decision cached with it
/// ([`wire::session::declare_receiving_keys`]). Without, each one is
/// matched against the router's tables again (`bench loop --secure`).
pub(crate) struct RaceRoutes {
    router: zenoh::Session,
    held: Mutex<Option<wire::session::ReceivingKeys>>,
}

impl RaceRoutes {
    pub(crate) fn new(router: &zenoh::Session) -> Self {
        Self {
            router: router.clone(),
            held: Mutex::new(None),
        }
    }

    /// Race `race`'s cars' keys from now on (the last race's undeclared).
    pub(crate) fn race<'a>(&self, race: &str, cars: impl Iterator<Item = &'a str>) {
        let keys = cars.flat_map(|c| wire::keys::car_streams(race, c));
        let mut held = self.held.lock().unwrap_or_else(|e| e.into_inner());
        *held = None;
        // Only a speed-up: a key that cannot be declared is routed as before.
        match wire::session::declare_receiving_keys(&self.router, keys) {
            Ok(k) => *held = Some(k),
            Err(e) => tracing::warn!("{e}"),
        }
    }
}

/// `paddock bench loop --secure`: the lockstep loop as a league runs it
/// (each agent a team connecting over QUIC with its password to the router
/// and its access control, the arena in the router's process on the
/// router's own session, as `paddock serve` runs it: one hop each way;
/// on loopback) beside the plain loop (agents straight to the arena's
/// port), the same with the arena a process of its own, a client of the
/// router (`paddock serve --arena-process`: two hops each way, the
/// league's way until 2026-12-19), and the league's loop with every team on
/// `tls/` for the record, in interleaved rounds.
///
/// The league's transport is `quic/`: zenoh-link-tls shares one rustls
/// connection between its reader and writer unsoundly
/// (eclipse-zenoh/zenoh#2557), and a team's `tls/` link was lost in lockstep
/// leagues (one league test of four to five, the agent's token gone, its car
/// retired "agent left"), in real time within seconds.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SecureLoopBench {
    /// The league's transport the `secure` rounds ran on.
    pub transport: &'static str,
    pub plain: Vec<race::bench::lockstep::LoopBench>,
    /// As the league runs: the arena in the router's process.
    pub secure: Vec<race::bench::lockstep::LoopBench>,
    /// The arena a process, a client of the router.
    pub secure_arena_process: Vec<race::bench::lockstep::LoopBench>,
    /// The league's loop with every team on `tls/` instead.
    pub secure_tls: Vec<race::bench::lockstep::LoopBench>,
    /// Medians over the rounds of secure / plain.
    pub round_trip_p50_ratio: f64,
    pub round_trip_p99_ratio: f64,
    pub ticks_per_second_ratio: f64,
    /// Median round trip p99s (µs).
    pub secure_round_trip_us_p99: f64,
    pub plain_round_trip_us_p99: f64,
    /// Medians over the rounds of secure_arena_process / plain.
    pub arena_process_round_trip_p50_ratio: f64,
    pub arena_process_round_trip_p99_ratio: f64,
    pub arena_process_ticks_per_second_ratio: f64,
    pub arena_process_round_trip_us_p99: f64,
    /// Medians over the rounds of secure_tls / plain.
    pub tls_round_trip_p50_ratio: f64,
    pub tls_round_trip_p99_ratio: f64,
    pub tls_round_trip_us_p99: f64,
}

/// A CA and a certificate for 127.0.0.1 signed by it, as PEM files in
/// `dir`: (ca, cert, key).
fn loopback_certificates(dir: &Path) -> Result<(PathBuf, PathBuf, PathBuf)> {
    let ca_key = rcgen::KeyPair::generate()?;
    let mut ca = rcgen::CertificateParams::new(Vec::<String>::new())?;
    ca.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    ca.distinguished_name
        .push(rcgen::DnType::CommonName, "paddock bench CA");
    let ca = rcgen::CertifiedIssuer::self_signed(ca, ca_key)?;
    let key = rcgen::KeyPair::generate()?;
    let cert =
        rcgen::CertificateParams::new(vec!["127.0.0.1".to_string()])?.signed_by(&key, &ca)?;
    let paths = (
        dir.join("ca.pem"),
        dir.join("server.pem"),
        dir.join("server.key"),
    );
    std::fs::write(&paths.0, ca.pem())?;
    std::fs::write(&paths.1, cert.pem())?;
    teams::write_private(&paths.2, key.serialize_pem().as_bytes())?;
    Ok(paths)
}

pub fn bench_secure_loop(
    o: &race::bench::lockstep::LoopOptions,
    rounds: usize,
) -> Result<SecureLoopBench> {
    let dir = std::env::temp_dir().join(format!("paddock-bench-secure-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let (ca, cert, key) = loopback_certificates(&dir)?;
    let port = wire::session::free_port()?;
    let (server, tls_server) = (
        format!("quic/127.0.0.1:{port}"),
        format!("tls/127.0.0.1:{port}"),
    );
    let teams_dir = dir.join("teams");
    // Each car's team is named after it (the loop's cars are car1, car2, ...).
    let cars: Vec<String> = (1..=o.agents).map(|i| format!("car{i}")).collect();
    let (mut agents, mut tls_agents) = (Vec::new(), Vec::new());
    for car in &cars {
        let file = teams::add(
            &teams_dir,
            &teams::NewTeam {
                name: car,
                server: &server,
                ca: Some(&ca),
                roles: &[],
                client: None,
            },
        )?;
        // The same team reaching the router's tls/ listener.
        let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&file)?)?;
        v["connect"]["endpoints"] = serde_json::json!([tls_server]);
        let tls_file = dir.join(format!("{car}-tls.json5"));
        teams::write_private(&tls_file, v.to_string().as_bytes())?;
        agents.push(file);
        tls_agents.push(tls_file);
    }
    let so = ServeOptions {
        league: dir.join("bench"),
        teams: teams_dir.clone(),
        listen: vec![server, tls_server],
        tls: Some(TlsFiles {
            cert,
            key,
            client_ca: None,
        }),
        run: RunOptions {
            exe: o.exe.clone(),
            out: dir.clone(),
            jobs: 1,
            quiet: true,
            before_race: None,
            zenoh_config: None,
            abort: None,
            key_suffix: None,
            agents_in_process: false,
            pin: false,
            router: None,
        },
        link_lease_ms: None,
        worker_races: Vec::new(),
        arena_in_router: false,
    };
    let roster = teams::roster(&teams_dir)?;
    let srv = open(&roster, &so, &dir.join("server"))?;
    // As `serve` does before each race.
    let routes = RaceRoutes::new(&srv.router);
    routes.race(race::bench::lockstep::RACE, cars.iter().map(String::as_str));
    let secure_o = race::bench::lockstep::LoopOptions {
        network: Some(race::bench::lockstep::Network {
            arena: srv.local.clone(),
            agents,
            router: Some(srv.router.clone()),
        }),
        ..o.clone()
    };
    let mut process_o = secure_o.clone();
    if let Some(n) = &mut process_o.network {
        n.router = None;
    }
    let mut tls_o = secure_o.clone();
    if let Some(n) = &mut tls_o.network {
        n.agents = tls_agents;
    }
    let (mut plain, mut secure, mut process, mut tls) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for _ in 0..rounds.max(1) {
        plain.push(race::bench::lockstep::run(o, None)?);
        secure.push(race::bench::lockstep::run(&secure_o, None)?);
        process.push(race::bench::lockstep::run(&process_o, None)?);
        tls.push(race::bench::lockstep::run(&tls_o, None)?);
    }
    drop(srv);
    let _ = std::fs::remove_dir_all(&dir);
    let median = |f: &dyn Fn(usize) -> f64| {
        let mut v: Vec<f64> = (0..plain.len()).map(f).collect();
        wire::stats::percentile(&mut v, 0.5)
    };
    use race::bench::lockstep::LoopBench as B;
    type Figure = fn(&B) -> f64;
    let ratio = |b: &[B], f: Figure| median(&|i| f(&b[i]) / f(&plain[i]));
    let p50: Figure = |b| b.round_trip_us_p50;
    let p99: Figure = |b| b.round_trip_us_p99;
    let tps: Figure = |b| b.ticks_per_second;
    Ok(SecureLoopBench {
        transport: "quic",
        tls_round_trip_p50_ratio: ratio(&tls, p50),
        tls_round_trip_p99_ratio: ratio(&tls, p99),
        tls_round_trip_us_p99: median(&|i| tls[i].round_trip_us_p99),
        round_trip_p50_ratio: ratio(&secure, p50),
        round_trip_p99_ratio: ratio(&secure, p99),
        ticks_per_second_ratio: ratio(&secure, tps),
        secure_round_trip_us_p99: median(&|i| secure[i].round_trip_us_p99),
        plain_round_trip_us_p99: median(&|i| plain[i].round_trip_us_p99),
        arena_process_round_trip_p50_ratio: ratio(&process, p50),
        arena_process_round_trip_p99_ratio: ratio(&process, p99),
        arena_process_ticks_per_second_ratio: ratio(&process, tps),
        arena_process_round_trip_us_p99: median(&|i| process[i].round_trip_us_p99),
        plain,
        secure,
        secure_arena_process: process,
        secure_tls: tls,
    })
}
