//! Runs a tournament's races: each a real `paddock race` process (arena and
//! agent processes over Zenoh on loopback; with a league server's router,
//! `RunOptions::router`, the arena a thread of this process on the
//! router's session instead) plus any command entrants, up to `jobs` at
//! once; each race's outcome as one [`Row`] per entrant. An entrant that
//! crashes, never joins or whose race fails gets a DNF row with the
//! reason, and the tournament goes on.

use crate::config::{EntrantAgent, TournamentConfig};
use crate::schedule::{schedule, Event, Scheduled};
use anyhow::{bail, Context, Result};
use race::{CarConfig, RaceConfig};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use wire::json::{CarResult, RaceResults};

/// Called before each race starts: its place in the schedule and config.
pub type BeforeRace = std::sync::Arc<dyn Fn(usize, &Scheduled, &RaceConfig) + Send + Sync>;

/// How the races run.
#[derive(Clone, Default)]
pub struct RunOptions {
    /// The `paddock` binary.
    pub exe: PathBuf,
    /// Races land in `out/races/<race>/`.
    pub out: PathBuf,
    /// Races at once.
    pub jobs: usize,
    pub quiet: bool,
    /// A league server's announcement of each race.
    pub before_race: Option<BeforeRace>,
    /// The Zenoh config file every race process (and its agents) starts
    /// from (`--zenoh-config`): a league server's, whose router they meet at.
    pub zenoh_config: Option<PathBuf>,
    /// Set: the races running end at once, as failed ("aborted"), their
    /// results and logs written (a race process is asked to stop, SIGTERM,
    /// and killed only if it has not within 10 s); a race not started yet
    /// is not started ("aborted before it started").
    pub abort: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
    /// Set: each race's key name is `<name>.<suffix>` (a worker's races
    /// with remote teams: its name, which its access control grants).
    pub key_suffix: Option<String>,
    /// Each race's built-in agents run as threads of its race process
    /// (`paddock race --agents-in-process`) instead of as processes.
    pub agents_in_process: bool,
    /// Each of the `jobs` workers runs its races on a CPU of its own: the
    /// worker's thread is pinned to it before it starts any race, and the
    /// race process, its agents and command entrants inherit it
    /// ([`race::local::pin_this_thread`]).
    pub pin: bool,
    /// A league server's router: each race's arena runs in this process on
    /// the router's own session (one hop from each team instead of two),
    /// its agent processes joining the router through `zenoh_config`.
    pub router: Option<zenoh::Session>,
}

/// One entrant's row of one race.
#[derive(Debug, Clone, Serialize, Deserialize, Default, PartialEq)]
#[serde(default)]
pub struct Row {
    pub race: String,
    pub event: Event,
    pub track: String,
    pub entrant: String,
    pub grid: usize,
    pub laps: u32,
    pub laps_completed: u32,
    pub lap_times: Vec<f64>,
    pub finished: bool,
    pub dnf: bool,
    pub dnf_reason: Option<String>,
    /// The race itself failed (it could not start or crashed), not the car.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub race_failed: bool,
    pub position: usize,
    pub collisions: u32,
    pub car_contacts: u32,
    pub overtakes: u32,
    pub abs_mean_steer_rate: f64,
    pub mean_abs_steer_rate: f64,
    pub missed_deadlines: u64,
    pub cbf_changed: Option<u64>,
    pub compute_us_p50: Option<f64>,
    pub compute_us_p99: Option<f64>,
    /// The longest time the car stayed near one point, and where.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub longest_stay: Option<wire::json::StayJson>,
}

impl Row {
    /// What the car's results say.
    fn fill(&mut self, x: &CarResult, cars: usize) {
        self.laps_completed = x.laps_completed;
        self.lap_times = x.lap_times.clone();
        self.finished = x.finished;
        self.dnf = !x.finished;
        if self.dnf {
            self.dnf_reason = Some(dnf_reason(x, self.laps));
        }
        self.position = if x.position == 0 { cars } else { x.position };
        self.collisions = x.collisions;
        self.car_contacts = x.car_contacts;
        self.overtakes = x.overtakes;
        self.abs_mean_steer_rate = x.abs_mean_steer_rate;
        self.mean_abs_steer_rate = x.mean_abs_steer_rate;
        self.missed_deadlines = x.missed_deadlines;
        self.longest_stay = x.longest_stay;
        if let Some(st) = &x.agent_stats {
            self.compute_us_p50 = Some(st.policy_us_p50);
            self.compute_us_p99 = Some(st.policy_us_p99);
            self.cbf_changed = st.policy.cbf_changed;
        }
    }
}

/// What stopped a car that did not finish: never joined, wrong way, crash,
/// its agent, or the time limit (and how far it got).
pub fn dnf_reason(x: &CarResult, laps: u32) -> String {
    let wrong_way = x.wrong_way_m >= arena::race::WRONG_WAY_M;
    match x.retire_reason.as_deref() {
        Some(r) if r.contains("never joined") => "never joined".into(),
        Some(r) if r.starts_with("wrong way") => r.into(),
        Some(r @ ("collision" | "no clear respawn point")) => format!("crash ({r})"),
        Some(r) if r.contains("diverged") => format!("crash ({r})"),
        Some(r) => format!("retired: {r}"),
        None if wrong_way && x.progress_m < 0.0 => {
            format!("wrong way (time limit, {:.0} m backwards)", -x.progress_m)
        }
        None if x.retired => "retired".into(),
        None => format!(
            "time limit ({} of {laps} laps, {:.0} m{})",
            x.laps_completed,
            x.progress_m,
            if wrong_way {
                ", drove the wrong way"
            } else {
                ""
            }
        ),
    }
}

/// The race config of one scheduled race.
pub fn race_config(c: &TournamentConfig, s: &Scheduled) -> Result<RaceConfig> {
    let mut rc = RaceConfig {
        name: crate::config::car_name(&format!("{}-{}", c.name, s.name)),
        track: s.track.clone(),
        start: c.starts.get(&s.track).copied(),
        collision: c.collision,
        log: c.log,
        laps: s.laps,
        time_limit: c.time_limit,
        seed: c.seed,
        start_timeout_s: c.start_timeout_s,
        cars: s
            .grid
            .iter()
            .map(|&e| {
                let en = &c.entrants[e];
                CarConfig {
                    params: en.params.clone(),
                    ..CarConfig::new(en.car(), en.agent.driver())
                }
            })
            .collect(),
        ..RaceConfig::default()
    };
    if let Some(n) = c.noise_std {
        rc.lidar.noise_std = n;
    }
    if let Some(m) = c.lidar_model {
        rc.lidar.model = m;
    }
    if let Some(m) = c.mode {
        rc.mode = m;
    }
    if let Some(d) = c.deadline_ms {
        rc.deadline_ms = d;
    }
    rc.validate()?;
    Ok(rc)
}

/// Starts each command entrant of the race.
fn start_commands(
    c: &TournamentConfig,
    s: &Scheduled,
    rc: &RaceConfig,
    endpoint: &str,
    dir: &Path,
) -> Result<Vec<Child>> {
    let mut out = Vec::new();
    for en in s.grid.iter().map(|&e| &c.entrants[e]) {
        if en.agent != EntrantAgent::Command {
            continue;
        }
        let args: Vec<String> = en
            .command
            .iter()
            .map(|a| {
                a.replace("{race}", &rc.name)
                    .replace("{car}", &en.car())
                    .replace("{endpoint}", endpoint)
            })
            .collect();
        let elog = std::fs::File::create(dir.join(format!("{}.log", en.car())))?;
        match race::local::die_with_parent(&mut Command::new(&args[0]))
            .args(&args[1..])
            .stdout(Stdio::null())
            .stderr(elog)
            .spawn()
        {
            Ok(ch) => out.push(ch),
            Err(e) => tracing::warn!("{}: cannot start {:?}: {e}", en.name, args[0]),
        }
    }
    Ok(out)
}

/// Runs one race as `paddock race` (plus any command entrants); its
/// results, or why it failed.
pub fn run_race(
    c: &TournamentConfig,
    i: usize,
    s: &Scheduled,
    o: &RunOptions,
) -> Result<RaceResults> {
    let aborted = || {
        o.abort
            .as_ref()
            .is_some_and(|a| a.load(std::sync::atomic::Ordering::Relaxed))
    };
    if aborted() {
        bail!("aborted before it started");
    }
    let dir = o.out.join("races").join(&s.name);
    std::fs::create_dir_all(&dir)?;
    let mut rc = race_config(c, s)?;
    if let Some(x) = &o.key_suffix {
        rc.name = format!("{}.{x}", rc.name);
    }
    if let Some(f) = &o.before_race {
        f(i, s, &rc);
    }
    let cfg_path = dir.join("race.toml");
    std::fs::write(&cfg_path, toml::to_string(&rc)?)?;
    let port = wire::session::free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut race = match &o.router {
        Some(router) => Running::on_router(router, &cfg_path, &dir, o)?,
        None => Running::process(&cfg_path, port, &dir, o)?,
    };
    let externals = start_commands(c, s, &rc, &endpoint, &dir)?;
    let limit = Duration::from_secs_f64(c.time_limit * 4.0 + c.start_timeout_s + 120.0);
    let start = Instant::now();
    let ended = loop {
        if race.ended()? {
            break Ok(());
        }
        if start.elapsed() > limit {
            break Err(format!("the race did not end within {limit:?}"));
        }
        if aborted() {
            break Err("aborted".to_string());
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    if ended.is_err() {
        race.kill();
    }
    // The command entrants end with their race, whichever way it ended.
    for mut ch in externals {
        let _ = ch.kill();
        let _ = ch.wait();
    }
    ended.map_err(anyhow::Error::msg)?;
    race.results(&dir)
}

/// A race under way: a `paddock race` process, or (a league server's) an
/// arena on the router's session in a thread of this process.
enum Running {
    Process(Child),
    Thread {
        stop: Arc<AtomicBool>,
        handle: Option<std::thread::JoinHandle<Result<RaceResults>>>,
    },
}

impl Running {
    /// `paddock race race.toml` on a loopback port of its own, its output
    /// in `dir/race.log`.
    fn process(cfg_path: &Path, port: u16, dir: &Path, o: &RunOptions) -> Result<Self> {
        let log = std::fs::File::create(dir.join("race.log"))?;
        let mut cmd = Command::new(&o.exe);
        if let Some(f) = &o.zenoh_config {
            cmd.arg("--zenoh-config").arg(f);
        }
        let child = race::local::die_with_parent(&mut cmd)
            .arg("race")
            .arg(cfg_path)
            .args(["--quiet", "--port", &port.to_string(), "--out"])
            .arg(dir)
            .args(o.agents_in_process.then_some("--agents-in-process"))
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .context("starting paddock race")?;
        Ok(Self::Process(child))
    }

    /// The race of `race.toml` (read back, so checked as `paddock race`
    /// checks it) on `router`'s session in a thread of this process; what
    /// that thread logs goes to `dir/race.log` (what Zenoh's own threads
    /// log for it, to this process's log).
    fn on_router(
        router: &zenoh::Session,
        cfg_path: &Path,
        dir: &Path,
        o: &RunOptions,
    ) -> Result<Self> {
        let cfg = RaceConfig::load(cfg_path)?;
        let config = o
            .zenoh_config
            .clone()
            .context("a race on a router needs the router's client config")?;
        let log = std::fs::File::create(dir.join("race.log"))?;
        let stop = Arc::new(AtomicBool::new(false));
        let lo = race::local::LocalOptions {
            exe: o.exe.clone(),
            out: dir.to_path_buf(),
            port: None,
            listen: Vec::new(),
            connect: Vec::new(),
            record: false,
            host: String::new(),
            quiet: true,
            in_process: o.agents_in_process,
            stop: stop.clone(),
            on_router: Some(race::local::OnRouter {
                session: router.clone(),
                config,
            }),
        };
        let handle = std::thread::Builder::new()
            .name("arena".into())
            .spawn(move || {
                let to_log = tracing_subscriber::fmt()
                    .with_ansi(false)
                    .with_writer(Mutex::new(log))
                    .finish();
                let _log = tracing::subscriber::set_default(to_log);
                let raced = race::local::run_local(&cfg, &lo);
                if let Err(e) = &raced {
                    tracing::error!("{e:#}");
                }
                raced
            })?;
        Ok(Self::Thread {
            stop,
            handle: Some(handle),
        })
    }

    fn ended(&mut self) -> Result<bool> {
        Ok(match self {
            Self::Process(child) => child.try_wait()?.is_some(),
            Self::Thread { handle, .. } => handle.as_ref().is_none_or(|h| h.is_finished()),
        })
    }

    /// Ends it: the race stopped (its results and log written: SIGTERM to
    /// the process, the stop flag to the thread), waited for at most 10 s;
    /// a process still running then is killed.
    fn kill(&mut self) {
        match self {
            Self::Process(child) => {
                // SAFETY: kill(2) on our own child's pid, not yet waited for.
                unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
                let t = Instant::now();
                while matches!(child.try_wait(), Ok(None)) && t.elapsed() < Duration::from_secs(10)
                {
                    std::thread::sleep(Duration::from_millis(20));
                }
                let _ = child.kill();
                let _ = child.wait();
            }
            Self::Thread { stop, handle } => {
                stop.store(true, std::sync::atomic::Ordering::Relaxed);
                let t = Instant::now();
                while handle.as_ref().is_some_and(|h| !h.is_finished())
                    && t.elapsed() < Duration::from_secs(10)
                {
                    std::thread::sleep(Duration::from_millis(20));
                }
                if handle.as_ref().is_some_and(|h| !h.is_finished()) {
                    tracing::warn!("a race on the router did not stop within 10 s: left running");
                    handle.take();
                }
            }
        }
    }

    /// The results of a race that ended by itself.
    fn results(self, dir: &Path) -> Result<RaceResults> {
        match self {
            Self::Process(mut child) => {
                let status = child.wait()?;
                if !status.success() {
                    let log = std::fs::read_to_string(dir.join("race.log")).unwrap_or_default();
                    let last = log
                        .lines()
                        .rev()
                        .find(|l| !l.trim().is_empty())
                        .unwrap_or("");
                    bail!("paddock race failed: {last}");
                }
                RaceResults::load(&dir.join("results.json"))
            }
            Self::Thread { handle, .. } => {
                let handle = handle.context("the race on the router was left running")?;
                match handle.join() {
                    Ok(raced) => raced.context("the race failed"),
                    Err(panic) => {
                        let why = panic
                            .downcast_ref::<String>()
                            .map(String::as_str)
                            .or_else(|| panic.downcast_ref::<&str>().copied())
                            .unwrap_or("");
                        bail!("the race panicked: {why}")
                    }
                }
            }
        }
    }
}

/// One row per entrant of a race's outcome.
pub fn rows_of(c: &TournamentConfig, s: &Scheduled, res: &Result<RaceResults>) -> Vec<Row> {
    s.grid
        .iter()
        .enumerate()
        .map(|(g, &e)| {
            let en = &c.entrants[e];
            let mut row = Row {
                race: s.name.clone(),
                event: s.event,
                track: s.track.clone(),
                entrant: en.name.clone(),
                grid: g + 1,
                laps: s.laps,
                position: s.grid.len(),
                dnf: true,
                ..Default::default()
            };
            match res {
                Err(e) => {
                    row.dnf_reason = Some(format!("{e:#}"));
                    row.race_failed = true;
                }
                Ok(r) => match r.car(&en.car()) {
                    Some(x) => row.fill(x, s.grid.len()),
                    None => row.dnf_reason = Some("not in the results".into()),
                },
            }
            row
        })
        .collect()
}

/// Runs every race of `races` on `o.jobs` workers; the rows in schedule order.
pub fn run_schedule(c: &TournamentConfig, races: &[Scheduled], o: &RunOptions) -> Vec<Row> {
    let order: Vec<(usize, usize)> = (0..races.len()).map(|i| (0, i)).collect();
    let q = Queued {
        config: c,
        races,
        run: o,
    };
    run_schedules(&[q], &order, o.jobs)
        .pop()
        .unwrap_or_default()
}

/// One tournament's races in a queue shared with others ([`run_schedules`]).
pub struct Queued<'a> {
    pub config: &'a TournamentConfig,
    pub races: &'a [Scheduled],
    pub run: &'a RunOptions,
}

/// Runs the races of several tournaments from one queue on `jobs` workers,
/// taking them in `order` (pairs of (tournament, race) indices: every race
/// once), so that no worker idles between one tournament and the next; the
/// rows of each tournament in its schedule's order.
pub fn run_schedules(queued: &[Queued], order: &[(usize, usize)], jobs: usize) -> Vec<Vec<Row>> {
    let quiet = queued.iter().all(|q| q.run.quiet);
    let bar = race::progress::bar(order.len() as u64, quiet, "races");
    let next = Mutex::new(0usize);
    let running: Mutex<BTreeMap<usize, String>> = Mutex::default();
    let results: Mutex<Vec<Vec<Option<Vec<Row>>>>> =
        Mutex::new(queued.iter().map(|q| vec![None; q.races.len()]).collect());
    let lock = |m: &'_ Mutex<BTreeMap<usize, String>>| {
        let r = m.lock().unwrap_or_else(|e| e.into_inner());
        r.values().cloned().collect::<Vec<_>>().join(" ")
    };
    let pin = queued.iter().any(|q| q.run.pin);
    std::thread::scope(|sc| {
        for w in 0..jobs.max(1) {
            let (next, running, results, bar, lock) = (&next, &running, &results, &bar, &lock);
            sc.spawn(move || {
                if pin {
                    if let Err(e) = race::local::pin_this_thread(w) {
                        bar.println(format!("races not pinned to a CPU: {e}"));
                    }
                }
                loop {
                    let k = {
                        let mut n = next.lock().unwrap_or_else(|e| e.into_inner());
                        *n += 1;
                        *n - 1
                    };
                    let Some(&(t, i)) = order.get(k) else { break };
                    let (q, s) = (&queued[t], &queued[t].races[i]);
                    running
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .insert(k, s.name.clone());
                    bar.set_message(lock(running));
                    let res = run_race(q.config, i, s, q.run);
                    if let Err(e) = &res {
                        bar.println(format!("{}: {e:#}", s.name));
                    }
                    results.lock().unwrap_or_else(|e| e.into_inner())[t][i] =
                        Some(rows_of(q.config, s, &res));
                    running.lock().unwrap_or_else(|e| e.into_inner()).remove(&k);
                    bar.set_message(lock(running));
                    bar.inc(1);
                }
            });
        }
    });
    bar.finish_and_clear();
    results
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .map(|rs| rs.into_iter().flatten().flatten().collect())
        .collect()
}

/// Schedules and runs a tournament's races.
pub fn run_races(c: &TournamentConfig, o: &RunOptions) -> (Vec<Scheduled>, Vec<Row>) {
    let races = schedule(c);
    let rows = run_schedule(c, &races, o);
    (races, rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Entrant, TimeTrial};

    #[test]
    fn a_pinned_worker_and_the_processes_it_starts_run_on_one_cpu_each_worker_its_own() {
        let cpus = std::thread::available_parallelism().unwrap().get();
        let seen: Vec<(usize, String)> = (0..2)
            .map(|w| {
                std::thread::spawn(move || {
                    let cpu = race::local::pin_this_thread(w).unwrap();
                    // A process started from the pinned thread, as a race is.
                    let out = std::process::Command::new("grep")
                        .args(["Cpus_allowed_list", "/proc/self/status"])
                        .output()
                        .unwrap();
                    (cpu, String::from_utf8_lossy(&out.stdout).trim().to_string())
                })
                .join()
                .unwrap()
            })
            .collect();
        for (cpu, status) in &seen {
            assert!(
                status.ends_with(&format!("\t{cpu}")),
                "pinned to {cpu}: {status}"
            );
        }
        if cpus > 1 {
            assert_ne!(seen[0].0, seen[1].0, "two workers, two CPUs: {seen:?}");
        }
        // This thread was not pinned: it may still run anywhere it could.
        let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
        let size = std::mem::size_of::<libc::cpu_set_t>();
        assert_eq!(unsafe { libc::sched_getaffinity(0, size, &mut set) }, 0);
        assert_eq!(unsafe { libc::CPU_COUNT(&set) } as usize, cpus);
    }

    #[test]
    fn a_failed_race_gives_dnf_rows_with_the_reason_and_results_fill_rows() {
        let c = TournamentConfig {
            mode: None,
            deadline_ms: None,
            workers: None,
            name: "t".into(),
            seed: 0,
            tracks: vec!["paddock_ring".into()],
            entrants: vec![
                Entrant::new("A car", EntrantAgent::Ftg, Default::default()),
                Entrant::new("B", EntrantAgent::Ftg, Default::default()),
            ],
            time_trial: Some(TimeTrial { laps: 2 }),
            head_to_head: None,
            time_limit: 100.0,
            noise_std: Some(0.01),
            lidar_model: None,
            start_timeout_s: 5.0,
            collision: Default::default(),
            log: Default::default(),
            starts: Default::default(),
        };
        let s = Scheduled {
            name: "h".into(),
            event: Event::HeadToHead,
            track: "paddock_ring".into(),
            laps: 2,
            grid: vec![1, 0],
        };
        let rc = race_config(&c, &s).unwrap();
        assert_eq!(rc.cars[0].name, "B");
        assert_eq!(rc.cars[1].name, "A_car");
        assert_eq!(rc.lidar.noise_std, 0.01);
        let rows = rows_of(&c, &s, &Err(anyhow::anyhow!("boom")));
        assert!(rows
            .iter()
            .all(|r| r.dnf && r.dnf_reason.as_deref() == Some("boom")));
        assert_eq!(rows[0].entrant, "B");
        let results = RaceResults {
            cars: vec![CarResult {
                car: "A_car".into(),
                finished: true,
                position: 1,
                laps_completed: 2,
                lap_times: vec![10.0, 9.0],
                ..Default::default()
            }],
            ..Default::default()
        };
        let rows = rows_of(&c, &s, &Ok(results));
        assert_eq!(rows[0].dnf_reason.as_deref(), Some("not in the results"));
        assert!(rows[1].finished && !rows[1].dnf && rows[1].position == 1 && rows[1].grid == 2);
    }

    #[test]
    fn dnf_reasons_tell_never_joined_wrong_way_crash_and_time_limit_apart() {
        let car = |retire: Option<&str>, progress_m: f64, wrong_way_m: f64| CarResult {
            retired: retire.is_some(),
            retire_reason: retire.map(String::from),
            progress_m,
            wrong_way_m,
            laps_completed: 1,
            ..Default::default()
        };
        let r = |c: CarResult| dnf_reason(&c, 5);
        assert_eq!(r(car(Some("agent never joined"), 0.0, 0.0)), "never joined");
        assert_eq!(
            r(car(Some("wrong way (50 m backwards)"), -40.0, 50.0)),
            "wrong way (50 m backwards)"
        );
        assert_eq!(r(car(Some("collision"), 3.0, 0.0)), "crash (collision)");
        assert_eq!(
            r(car(None, -1000.0, 1050.0)),
            "wrong way (time limit, 1000 m backwards)"
        );
        assert_eq!(r(car(None, 120.0, 0.0)), "time limit (1 of 5 laps, 120 m)");
        assert_eq!(
            r(car(None, 120.0, 30.0)),
            "time limit (1 of 5 laps, 120 m, drove the wrong way)"
        );
        assert_eq!(
            r(car(Some("missed 100 deadlines in a row"), 3.0, 0.0)),
            "retired: missed 100 deadlines in a row"
        );
    }
}
