//! Zenoh sessions as every Paddock process opens them: peer mode, explicit
//! endpoints, no multicast scouting, so one laptop needs no router and no
//! configuration, and a wider network is one `--connect` away.
//!
//! A Zenoh config file (Zenoh's own JSON5: a league team's credentials, TLS,
//! a router's address) is the base of every session of a process when
//! `ZENOH_CONFIG` names one (`paddock --zenoh-config FILE` sets it). Then
//! Paddock's own flags go on top: the mode and endpoints only where a flag
//! gives them, the transport and retry settings always.

use anyhow::Result;
use zenoh::Wait;

/// Where `paddock trainer` listens when given no endpoint, and where
/// recording agents look for it when given none: one laptop needs no flags.
pub const DEFAULT_TRAINER: &str = "tcp/127.0.0.1:7447";

/// The environment variable naming the Zenoh config file every session of
/// the process starts from (Zenoh's own name for it).
pub const CONFIG_ENV: &str = "ZENOH_CONFIG";

/// Zenoh's runtime threads as Paddock runs them (Zenoh's own
/// `ZENOH_RUNTIME`): the `acc`, `net` and `app` runtimes handed over to
/// `rx`. With Zenoh's default a link's socket is registered with the runtime
/// that opened it (`acc` for an accepted link, `net` for a connected one)
/// while its reader runs on `rx`, so every message that arrives wakes two
/// threads; and a QUIC link's own tasks (quinn's endpoint and connection
/// drivers) run where the session was opened, on `app`, a third. Handed
/// over, the socket and quinn's tasks are where the link's reader runs
/// (docs/protocol.md has the figures).
pub const RUNTIME: &str = "(acc: (handover: rx), net: (handover: rx), app: (handover: rx))";

/// Sets `ZENOH_RUNTIME` to [`RUNTIME`] unless it is set (a user's own
/// stays, once [`check_runtime`] takes it: Zenoh panics at its first use
/// on one it cannot read). Zenoh reads it once, at its first use, and the
/// processes Paddock starts inherit it: call it first thing in `main`,
/// before any thread starts.
pub fn default_runtime() -> Result<()> {
    match std::env::var("ZENOH_RUNTIME") {
        Ok(v) => check_runtime(&v).map_err(|e| anyhow::anyhow!("ZENOH_RUNTIME={v:?}: {e}")),
        Err(std::env::VarError::NotPresent) => {
            std::env::set_var("ZENOH_RUNTIME", RUNTIME);
            Ok(())
        }
        Err(e) => anyhow::bail!("ZENOH_RUNTIME: {e}"),
    }
}

/// Zenoh's runtime settings, one per runtime, as `zenoh-runtime` reads
/// `ZENOH_RUNTIME` (RON, its own options).
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RuntimeSettings {
    #[serde(default)]
    app: Option<zenoh_runtime::RuntimeParam>,
    #[serde(default)]
    acc: Option<zenoh_runtime::RuntimeParam>,
    #[serde(default)]
    tx: Option<zenoh_runtime::RuntimeParam>,
    #[serde(default)]
    rx: Option<zenoh_runtime::RuntimeParam>,
    #[serde(default)]
    net: Option<zenoh_runtime::RuntimeParam>,
}

/// Whether Zenoh can run with `ZENOH_RUNTIME=v`: it parses, and every
/// runtime it names has at least one worker and one blocking thread.
pub fn check_runtime(v: &str) -> Result<()> {
    let s: RuntimeSettings = ron::Options::default()
        .with_default_extension(ron::extensions::Extensions::IMPLICIT_SOME)
        .from_str(v)
        .map_err(|e| anyhow::anyhow!("not Zenoh's runtime settings ({e})"))?;
    for (name, p) in [
        ("app", s.app),
        ("acc", s.acc),
        ("tx", s.tx),
        ("rx", s.rx),
        ("net", s.net),
    ] {
        if let Some(p) = p {
            anyhow::ensure!(
                p.worker_threads >= 1,
                "{name}: worker_threads must be at least 1"
            );
            anyhow::ensure!(
                p.max_blocking_threads >= 1,
                "{name}: max_blocking_threads must be at least 1"
            );
        }
    }
    Ok(())
}

/// The Zenoh config file in effect (`ZENOH_CONFIG`), if any.
pub fn config_file() -> Option<std::path::PathBuf> {
    std::env::var_os(CONFIG_ENV)
        .filter(|v| !v.is_empty())
        .map(Into::into)
}

/// Reads a Zenoh config file; an error names the file and what Zenoh said.
pub fn load_config(path: &std::path::Path) -> Result<zenoh::Config> {
    if !path.is_file() {
        anyhow::bail!("{}: no such Zenoh config file", path.display());
    }
    zenoh::Config::from_file(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// The role of a session in the Zenoh network.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    strum::EnumString,
    strum::Display,
    strum::VariantNames,
)]
#[strum(serialize_all = "lowercase")]
pub enum Mode {
    #[default]
    Peer,
    Client,
    Router,
}

/// Where a process listens and what it connects to.
#[derive(Debug, Clone, Default)]
pub struct Endpoints {
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// None: peer, or the config file's mode.
    pub mode: Option<Mode>,
    /// The Zenoh config file to start from (None: `ZENOH_CONFIG`'s, if set).
    pub config_file: Option<std::path::PathBuf>,
    /// A session for large messages (sample batches, weights): Zenoh's
    /// low-latency transport cannot fragment a message larger than one
    /// batch (64 KiB), so bulk sessions use the default transport.
    pub bulk: bool,
    /// Open without waiting for the connect endpoints (they are retried in
    /// the background): a process that waits for peers which may come
    /// later, or never (a worker before its coordinator).
    pub background_connect: bool,
    /// The link lease (ms; Zenoh's default 10 s): a peer not heard from for
    /// this long is gone (its tokens with it).
    pub lease_ms: Option<u64>,
}

impl Endpoints {
    pub fn new(listen: Vec<String>, connect: Vec<String>) -> Self {
        Self {
            listen,
            connect,
            ..Self::default()
        }
    }
    /// Only connects (a second session beside a driving one).
    pub fn connecting(connect: Vec<String>) -> Self {
        Self::new(Vec::new(), connect)
    }
    pub fn with_mode(mut self, mode: Mode) -> Self {
        self.mode = Some(mode);
        self
    }
    /// Starts from this Zenoh config file instead of `ZENOH_CONFIG`'s.
    pub fn with_config_file(mut self, path: std::path::PathBuf) -> Self {
        self.config_file = Some(path);
        self
    }
    /// [`Endpoints::background_connect`].
    pub fn connect_in_background(mut self) -> Self {
        self.background_connect = true;
        self
    }
    /// [`Endpoints::lease_ms`].
    pub fn with_lease_ms(mut self, ms: u64) -> Self {
        self.lease_ms = Some(ms);
        self
    }
    /// Zenoh's default transport, for messages larger than 64 KiB.
    pub fn for_bulk(mut self) -> Self {
        self.bulk = true;
        self
    }
}

/// The session's config: `e`'s config file, else `ZENOH_CONFIG`'s (if set),
/// with `e` on top.
pub fn config(e: &Endpoints) -> Result<zenoh::Config> {
    match e.config_file.clone().or_else(config_file) {
        Some(path) => config_on(load_config(&path)?, e, true),
        None => config_on(zenoh::Config::default(), e, false),
    }
}

/// `e` on top of `base`; `from_file`: only what `e` gives replaces the
/// file's mode, endpoints and scouting.
pub fn config_on(mut c: zenoh::Config, e: &Endpoints, from_file: bool) -> Result<zenoh::Config> {
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|err| anyhow::anyhow!("zenoh config {k}: {err}"))
    };
    if !from_file || e.mode.is_some() {
        let mode = e.mode.unwrap_or_default();
        set(&mut c, "mode", format!("{:?}", mode.to_string()))?;
    }
    if !from_file {
        set(&mut c, "scouting/multicast/enabled", "false".into())?;
    }
    if !from_file || !e.listen.is_empty() {
        set(
            &mut c,
            "listen/endpoints",
            serde_json::to_string(&e.listen)?,
        )?;
    }
    if !from_file || !e.connect.is_empty() {
        set(
            &mut c,
            "connect/endpoints",
            serde_json::to_string(&e.connect)?,
        )?;
    }
    // Zenoh's low-latency unicast transport (no TX queue, no QoS lanes) cuts
    // the lockstep round trip by about a quarter (bench loop: 200 -> 150 us
    // p50). Peers with the default transport still connect to it.
    // PADDOCK_ZENOH_LOWLATENCY=0 turns it off.
    if !e.bulk
        && std::env::var("PADDOCK_ZENOH_LOWLATENCY")
            .map(|v| v != "0")
            .unwrap_or(true)
    {
        set(&mut c, "transport/unicast/lowlatency", "true".into())?;
        set(&mut c, "transport/unicast/qos/enabled", "false".into())?;
    }
    // Keep retrying a connect endpoint that is not up yet, soon: an agent
    // started just before its arena joins within 100 ms of it listening.
    if let Some(ms) = e.lease_ms {
        set(&mut c, "transport/link/tx/lease", ms.to_string())?;
    }
    let timeout = if e.background_connect { "500" } else { "-1" };
    set(&mut c, "connect/timeout_ms", timeout.into())?;
    set(
        &mut c,
        "connect/retry",
        "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}".into(),
    )?;
    set(&mut c, "connect/exit_on_failure", "false".into())?;
    Ok(c)
}

pub fn open(e: &Endpoints) -> Result<zenoh::Session> {
    zenoh::open(config(e)?)
        .wait()
        .map_err(|err| anyhow::anyhow!("opening the zenoh session ({e:?}): {err}"))
}

/// A process was asked to stop (SIGINT, SIGTERM) before its Zenoh session
/// opened: [`open_unless`]'s error. `paddock` ends at once on it, without
/// waiting for Zenoh's runtime to wind down the open still going on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stopped;

impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("stopped (SIGINT or SIGTERM) before its Zenoh session opened")
    }
}

impl std::error::Error for Stopped {}

/// [`open`], given up with [`Stopped`] as soon as `stop` is set (checked
/// every 50 ms). Zenoh's open blocks while a client's router is unreachable
/// (a league server not up yet), which must not leave a process deaf to
/// Ctrl-C and SIGTERM. The open goes on in its own thread; a session it
/// makes after the stop is dropped (closed) there.
pub fn open_unless(e: &Endpoints, stop: &std::sync::atomic::AtomicBool) -> Result<zenoh::Session> {
    use std::sync::mpsc::RecvTimeoutError;
    let config = config(e)?;
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::Builder::new()
        .name("zenoh-open".into())
        .spawn(move || {
            let _ = tx.send(zenoh::open(config).wait());
        })?;
    loop {
        match rx.recv_timeout(std::time::Duration::from_millis(50)) {
            Ok(r) => {
                return r.map_err(|err| anyhow::anyhow!("opening the zenoh session ({e:?}): {err}"))
            }
            Err(RecvTimeoutError::Timeout) => {
                if stop.load(std::sync::atomic::Ordering::Relaxed) {
                    return Err(Stopped.into());
                }
            }
            Err(RecvTimeoutError::Disconnected) => {
                anyhow::bail!("opening the zenoh session ({e:?}): its thread ended")
            }
        }
    }
}

/// Exact keys declared as resources of a session's routing tables
/// ([`declare_receiving_keys`]); undeclared when dropped.
pub struct ReceivingKeys {
    session: zenoh::Session,
    keys: Vec<zenoh::key_expr::KeyExpr<'static>>,
}

impl Drop for ReceivingKeys {
    fn drop(&mut self) {
        for k in self.keys.drain(..) {
            // A closed session has undeclared them already.
            let _ = self.session.undeclare(k).wait();
        }
    }
}

/// Declares each key (an exact key, no wildcard) as a resource of
/// `session`'s routing tables, for as long as the returned value lives.
///
/// Zenoh caches a sample's route on the resource its key names, and a
/// remote peer's put names its key as a string, which finds a resource only
/// if this side declared one for it: a subscriber on a wildcard
/// (`paddock/<race>/*/drive`) is a resource of its own, not of the keys it
/// matches. Without one, every arriving sample recomputes its route (a walk
/// of the tables, `Resource::get_matches`): in `bench loop --agents 4`,
/// about 7 % of the arena's CPU. A process declares here the exact keys it
/// receives on (the arena each car's drive, an agent its scan).
/// Zenoh counts declarations, so two holders of one key on one session
/// (an in-process agent's and its arena's) keep it until both are dropped.
pub fn declare_receiving_keys(
    session: &zenoh::Session,
    keys: impl IntoIterator<Item = String>,
) -> Result<ReceivingKeys> {
    let mut held = ReceivingKeys {
        session: session.clone(),
        keys: Vec::new(),
    };
    for k in keys {
        let ke = session
            .declare_keyexpr(k.clone())
            .wait()
            .map_err(|e| anyhow::anyhow!("declaring the key {k}: {e}"))?;
        held.keys.push(ke);
    }
    Ok(held)
}

/// Zenoh's errors as anyhow errors.
pub fn zerr(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

/// A loopback TCP port nobody listens on now.
pub fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// `tcp/127.0.0.1:<a free port>`.
pub fn loopback_endpoint() -> Result<String> {
    Ok(format!("tcp/127.0.0.1:{}", free_port()?))
}

/// This host's name in stream keys: `PADDOCK_HOST` if set, else the system
/// host name, reduced to the characters a key chunk may hold.
pub fn host_name() -> String {
    let raw = std::env::var("PADDOCK_HOST")
        .ok()
        .filter(|s| !s.trim().is_empty())
        .or_else(|| std::fs::read_to_string("/proc/sys/kernel/hostname").ok())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .or_else(|| std::env::var("COMPUTERNAME").ok())
        .unwrap_or_default();
    let s: String = raw
        .trim()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if s.is_empty() {
        "host".into()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zenoh_runtime_settings_are_checked_as_zenoh_reads_them() {
        for good in [
            RUNTIME,
            "()",
            "(rx: (worker_threads: 1))",
            "(app: (worker_threads: 2), tx: (max_blocking_threads: 1))",
        ] {
            check_runtime(good).unwrap_or_else(|e| panic!("{good}: {e}"));
        }
        for (bad, want) in [
            ("garbage(", "not Zenoh's runtime settings"),
            ("(rx: (handover: nowhere))", "not Zenoh's runtime settings"),
            (
                "(disk: (worker_threads: 1))",
                "not Zenoh's runtime settings",
            ),
            (
                "(rx: (worker_threads: 0))",
                "rx: worker_threads must be at least 1",
            ),
            (
                "(net: (max_blocking_threads: 0))",
                "net: max_blocking_threads",
            ),
        ] {
            let e = check_runtime(bad).unwrap_err().to_string();
            assert!(e.contains(want), "{bad}: {e}");
        }
    }
}
