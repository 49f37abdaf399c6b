//! `paddock race`: the arena in this process and one agent process per car
//! (`external` cars wait for an agent the user starts), over Zenoh on
//! loopback, peer mode with explicit endpoints: no router, no config.
//!
//! With a Zenoh config file in effect (`--zenoh-config`, `ZENOH_CONFIG`: a
//! league server's, whose router is the meeting point), the arena opens no
//! port of its own: it and its agents (which inherit the file) all join the
//! network the file describes.
//!
//! With `in_process` (`--agents-in-process`), the built-in agents are
//! threads of this process on the arena's own session
//! ([`agents::launch::run_in_process`]): Zenoh delivers locally, in the
//! publishing thread, so a tick costs no socket and wakes no thread; the
//! same agent runtime, keys and messages, the same race.
//!
//! With `on_router` (`paddock serve`'s races), the arena runs on the
//! router's own session in the caller's process, so that a team's agent is
//! one hop from it (its link to the router) instead of two, and the agent
//! processes join the router through its client config.
//!
//! With `connect`, the race also joins a wider network through a gateway
//! `paddock router` on loopback: the arena and the recorders connect to it,
//! and only it holds the links that leave this host (a dead link's blocking
//! close then stalls no lockstep process; `docs/distributed.md`).

use crate::arena::{self, ArenaOptions};
use crate::config::RaceConfig;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use wire::json::{AgentStats, RaceResults};
use wire::session::{loopback_endpoint, Endpoints, DEFAULT_TRAINER};

pub struct LocalOptions {
    /// The `paddock` binary that agent processes run.
    pub exe: PathBuf,
    pub out: PathBuf,
    /// Loopback port the arena listens on (None: a free one).
    pub port: Option<u16>,
    /// More endpoints for the arena to listen on (agents on other hosts).
    pub listen: Vec<String>,
    /// A wider Zenoh network, reached through a gateway router.
    pub connect: Vec<String>,
    /// Every agent records its samples for a trainer.
    pub record: bool,
    /// This host's name in recorded stream keys.
    pub host: String,
    pub quiet: bool,
    /// Built-in agents run as threads of this process on the arena's
    /// session instead of as processes (`--agents-in-process`; not with
    /// `record`): the same races, without a socket a tick.
    pub in_process: bool,
    pub stop: Arc<AtomicBool>,
    /// Race on a router's own session instead of a session of the race's
    /// own (`paddock serve`'s races: the arena one hop from each team).
    pub on_router: Option<OnRouter>,
}

/// A Zenoh router in this process that a race runs on: the arena on its
/// session, each agent process joining it through `config`.
#[derive(Clone)]
pub struct OnRouter {
    pub session: zenoh::Session,
    /// The client config (a Zenoh config file) that reaches the router.
    pub config: PathBuf,
}

/// The CPUs this process may run on (its affinity), in order.
pub fn allowed_cpus() -> std::io::Result<Vec<usize>> {
    // SAFETY: `cpu_set_t` is plain data; the call gets its size and a
    // valid pointer, and pid 0 is the calling thread.
    unsafe {
        let mut allowed: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut allowed) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok((0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &allowed))
            .collect())
    }
}

/// `--pin N` of a command: pins this (the main) thread, so every thread
/// and process the command starts after, to the `w`-th CPU this process
/// may run on; `w` past the list is refused, naming the list.
pub fn pin_command(w: usize) -> Result<usize> {
    let cpus = allowed_cpus().context("reading this process's CPUs")?;
    if w >= cpus.len() {
        return Err(bounds::Invalid::config(format!(
            "--pin {w}: this process may run on {} CPU(s) ({}); give 0 to {}",
            cpus.len(),
            cpus.iter()
                .map(|c| c.to_string())
                .collect::<Vec<_>>()
                .join(", "),
            cpus.len().saturating_sub(1)
        ))
        .into());
    }
    pin_this_thread(w).context("pinning to a CPU")
}

/// Pins the calling thread to the `w`-th CPU this process may run on
/// (round the list) and returns that CPU: the threads and processes it
/// starts after, and theirs, inherit it. Why: a lockstep race is a chain of
/// wake-ups with nothing to run side by side; on one vCPU none crosses to
/// another (docs/protocol.md, "One race on one CPU"). `paddock race --pin`,
/// `paddock bench loop --pin` and `paddock tournament --pin`'s workers.
pub fn pin_this_thread(w: usize) -> std::io::Result<usize> {
    let cpus = allowed_cpus()?;
    let Some(&cpu) = cpus.get(w % cpus.len().max(1)) else {
        return Err(std::io::Error::other("no CPU to run on"));
    };
    // SAFETY: as in `allowed_cpus`.
    unsafe {
        let mut one: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut one);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &one) != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(cpu)
}

/// Makes `cmd`'s process end when this thread's process does: on Linux,
/// the kernel sends it SIGTERM when its parent dies (even by kill -9), and
/// Paddock's processes end cleanly on SIGTERM. Call it on every child:
/// agents, gateway routers, races of a tournament, command entrants.
pub fn die_with_parent(cmd: &mut Command) -> &mut Command {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        let parent = std::process::id() as libc::pid_t;
        // SAFETY: prctl, getppid, getpid and kill are async-signal-safe; the
        // closure reads only a copied integer.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The parent may have died before prctl: then go now.
                if libc::getppid() != parent {
                    libc::kill(libc::getpid(), libc::SIGTERM);
                }
                Ok(())
            });
        }
    }
    cmd
}

/// A child process and the last line it wrote to stderr.
struct Entry {
    name: String,
    child: Child,
    last_line: Arc<Mutex<String>>,
}

/// Child processes, killed when dropped. A child's stderr, when piped, is
/// passed on to ours line by line, its last line kept for error messages.
pub struct Children(Vec<Entry>);

impl Children {
    pub fn new() -> Self {
        Self(Vec::new())
    }

    pub fn push(&mut self, name: &str, mut child: Child) {
        let last_line = Arc::new(Mutex::new(String::new()));
        if let Some(err) = child.stderr.take() {
            let last = last_line.clone();
            std::thread::spawn(move || {
                for line in
                    std::io::BufRead::lines(std::io::BufReader::new(err)).map_while(Result::ok)
                {
                    eprintln!("{line}");
                    if !line.trim().is_empty() {
                        *last.lock().unwrap_or_else(|e| e.into_inner()) = line;
                    }
                }
            });
        }
        self.0.push(Entry {
            name: name.to_string(),
            child,
            last_line,
        });
    }

    /// The first child that has exited unsuccessfully, said in one line.
    pub fn failure(&mut self) -> Option<String> {
        for e in &mut self.0 {
            if let Ok(Some(status)) = e.child.try_wait() {
                if !status.success() {
                    // Its last words may still be on their way.
                    std::thread::sleep(Duration::from_millis(100));
                    let last = e
                        .last_line
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .clone();
                    return Some(format!("the agent of {} exited ({status}): {last}", e.name));
                }
            }
        }
        None
    }

    /// Waits (up to `limit` in all) for every child to end and returns what
    /// each printed last on stdout as its stats.
    pub fn collect_stats(&mut self, limit: Duration) -> Vec<(String, Option<AgentStats>)> {
        let start = Instant::now();
        let mut out = Vec::new();
        for e in &mut self.0 {
            while e.child.try_wait().ok().flatten().is_none() && start.elapsed() < limit {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = e.child.kill();
            let mut text = String::new();
            if let Some(mut so) = e.child.stdout.take() {
                let _ = std::io::Read::read_to_string(&mut so, &mut text);
            }
            out.push((e.name.clone(), AgentStats::from_output(&text)));
        }
        out
    }
}

impl Default for Children {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for e in &mut self.0 {
            let _ = e.child.kill();
            let _ = e.child.wait();
        }
    }
}

/// Starts `paddock router` on a loopback endpoint, connected to `connect`.
fn gateway(exe: &Path, connect: &[String]) -> Result<(String, Child)> {
    let gw = loopback_endpoint()?;
    let mut cmd = Command::new(exe);
    die_with_parent(&mut cmd);
    cmd.args(["router", "--listen", &gw]);
    for e in connect {
        cmd.args(["--connect", e]);
    }
    let child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .context("starting the gateway router")?;
    Ok((gw, child))
}

/// The command line of car `car`'s agent process.
fn agent_command(
    cfg: &RaceConfig,
    car: &crate::config::CarConfig,
    kind: agents::Kind,
    endpoint: Option<&str>,
    o: &LocalOptions,
    wide: &[String],
) -> Result<Command> {
    let mut cmd = Command::new(&o.exe);
    die_with_parent(&mut cmd);
    cmd.args([
        "agent",
        kind.name(),
        "--race",
        &cfg.name,
        "--car",
        &car.name,
    ]);
    if let Some(e) = endpoint {
        cmd.args(["--connect", e]);
    }
    if let Some(r) = &o.on_router {
        cmd.env(wire::session::CONFIG_ENV, &r.config);
    }
    if !car.params.is_empty() {
        cmd.args(["--params", &serde_json::to_string(&car.params)?]);
    }
    if o.record {
        cmd.args(["--record", "--host", &o.host]);
        if wide.is_empty() {
            cmd.args(["--join", DEFAULT_TRAINER]);
        }
        for e in wide {
            cmd.args(["--join", e]);
        }
    }
    Ok(cmd)
}

/// Runs the race with its agents; writes `out/results.json` (with each
/// agent's own stats) and `out/race.mcap`.
pub fn run_local(cfg: &RaceConfig, o: &LocalOptions) -> Result<RaceResults> {
    let prepared = arena::Prepared::new(cfg)?;
    std::fs::create_dir_all(&o.out)
        .with_context(|| format!("{}: cannot create", o.out.display()))?;
    let port = match o.port {
        Some(p) => p,
        None => wire::session::free_port()?,
    };
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let via_file = o.on_router.is_some() || wire::session::config_file().is_some();
    let mut gateways = Children::new();
    let wide: Vec<String> = if o.connect.is_empty() {
        Vec::new()
    } else {
        let (gw, child) = gateway(&o.exe, &o.connect)?;
        gateways.push("gateway", child);
        vec![gw]
    };
    let mut listen = if via_file {
        Vec::new()
    } else {
        vec![endpoint.clone()]
    };
    listen.extend(o.listen.iter().cloned());
    let endpoints = Endpoints::new(listen, wide.clone());
    // Built-in agents as threads on the arena's own session (not with
    // recording, whose agents need their own second session).
    let threaded = o.in_process && !o.record;
    let session = match &o.on_router {
        Some(r) => Some(r.session.clone()),
        None if threaded => Some(wire::session::open(&endpoints)?),
        None => None,
    };
    let mut threads = agents::launch::InProcess::default();
    let mut children = Children::new();
    for car in &cfg.cars {
        let Some(kind) = car.agent.kind() else {
            if !o.quiet {
                eprintln!(
                    "{}: waiting for an external agent on race {:?} (connect to {endpoint})",
                    car.name, cfg.name
                );
            }
            continue;
        };
        if let Some(session) = session.as_ref().filter(|_| threaded) {
            let params =
                agents::build::PolicyParams::from_json(&serde_json::to_string(&car.params)?)
                    .with_context(|| format!("{}: the agent's params", car.name))?;
            threads
                .spawn(session, kind, params, &cfg.name, &car.name)
                .context("starting an agent thread")?;
            continue;
        }
        let child = agent_command(cfg, car, kind, (!via_file).then_some(&*endpoint), o, &wide)?
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("starting the agent of {}", car.name))?;
        children.push(&car.name, child);
    }
    // An agent that cannot start (its parameters, its weights) fails the
    // race at once, with its error, instead of the start timeout.
    let children = Arc::new(Mutex::new(children));
    let watched = children.clone();
    let thread_failure = threads.failures();
    let opts = ArenaOptions {
        endpoints,
        out: o.out.clone(),
        progress: !o.quiet,
        stop: o.stop.clone(),
        log: true,
        startup_check: Some(Arc::new(move || {
            thread_failure().or_else(|| watched.lock().unwrap_or_else(|e| e.into_inner()).failure())
        })),
        session: session.clone(),
    };
    let raced = arena::run(&prepared, &opts);
    // The agent threads end with the race (or at once when it failed).
    let thread_stats = threads.finish();
    let mut results = raced?;
    for (car, stats) in thread_stats {
        if let Some(c) = results.car_mut(&car) {
            c.agent_stats = stats;
        }
    }
    // Each agent's own report (compute per tick, CBF changes) joins its car.
    // Recording agents wait for the trainer's last acknowledgements.
    let limit = Duration::from_secs(if o.record { 45 } else { 5 });
    let stats = children
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .collect_stats(limit);
    for (car, stats) in stats {
        if let Some(c) = results.car_mut(&car) {
            c.agent_stats = stats;
        }
    }
    drop(opts);
    drop(children);
    drop(gateways);
    results.save(&o.out.join("results.json"))?;
    Ok(results)
}
