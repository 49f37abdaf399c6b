//! What Paddock's tests share.
//!
//! - [`shared`]: a file of `../shared` beside the project. Outside CI a test
//!   whose data is missing skips with a message naming the file; under CI
//!   (`CI` set) it fails with that message, so a parity test can never pass
//!   by not running.
//! - [`python`], [`chromium`]: the same rule for the tools `.ci/run` installs.
//! - [`tmpdir`], [`serial`], [`wait`], [`paddock`]: temp folders removed on
//!   drop, one-at-a-time sections for tests that race processes on 2 cores,
//!   a child with a time limit, the `paddock` binary.
//! - [`processes`]: the machine's processes, their parents and CPUs.

pub mod netns;

pub use tempfile::TempDir;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

/// How far any state variable of a rollout may be from f1tenth_gym's at
/// any step (`../shared/reference` rollouts; measured worst: see
/// arena/tests/f1tenth_gym_parity.rs).
pub const ROLLOUT_TOLERANCE: f64 = 1e-12;

/// Writes `ca.pem`, `server.pem` and `server.key` into `dir`: a CA and a
/// server certificate it signed for the hub's two addresses of
/// [`netns::Hosts`] and loopback. False where openssl cannot.
pub fn certificates(dir: &Path) -> bool {
    let sh = format!(
        "set -e; cd {d}; \
         openssl req -x509 -newkey rsa:2048 -nodes -keyout ca.key -out ca.pem -days 2 -subj /CN=paddock-test-ca; \
         openssl req -newkey rsa:2048 -nodes -keyout server.key -out server.csr -subj /CN=league; \
         printf 'subjectAltName=IP:10.77.1.1,IP:10.77.2.1,IP:127.0.0.1\\n' > san.ext; \
         openssl x509 -req -in server.csr -CA ca.pem -CAkey ca.key -CAcreateserial -out server.pem -days 2 -extfile san.ext",
        d = dir.display()
    );
    Command::new("sh")
        .args(["-c", &sh])
        .output()
        .is_ok_and(|o| o.status.success())
}

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Whether the tests run under CI.
pub fn under_ci() -> bool {
    std::env::var_os("CI").is_some()
}

/// Fails under CI; outside CI says the test skips. The same message.
pub fn missing<T>(what: &str) -> Option<T> {
    assert!(!under_ci(), "CI: {what}");
    eprintln!("SKIP: {what}");
    None
}

/// `../shared/<rel>` beside the project, if it is there (see the module doc).
pub fn shared(rel: &str) -> Option<PathBuf> {
    let p = root().join("../shared").join(rel);
    if p.exists() {
        return Some(p.canonicalize().unwrap_or(p));
    }
    missing(&format!(
        "{} is missing (../shared must sit beside the project)",
        Path::new("../shared").join(rel).display()
    ))
}

/// `python3` if it imports `modules` (see the module doc).
pub fn python(modules: &[&str]) -> Option<&'static str> {
    let ok = Command::new("python3")
        .arg("-c")
        .arg(format!("import {}", modules.join(", ")))
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some("python3");
    }
    missing(&format!(
        "python3 cannot import {modules:?} (pip install eclipse-zenoh numpy mcap mcap-ros2-support rosbags websocket-client; .ci/run does)"
    ))
}

/// Debian's Chromium, if installed (see the module doc).
pub fn chromium() -> Option<&'static str> {
    for c in ["/usr/bin/chromium", "/usr/bin/chromium-browser"] {
        if Path::new(c).exists() {
            return Some(c);
        }
    }
    missing("chromium is not installed (apt-get install chromium; .ci/run does)")
}

/// A fresh temporary folder, removed when dropped (kept when
/// `PADDOCK_KEEP_TMP` is set, to read a failed run's logs).
pub fn tmpdir(name: &str) -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix(&format!("paddock-{name}-"))
        .disable_cleanup(std::env::var_os("PADDOCK_KEEP_TMP").is_some())
        .tempdir()
        .expect("a temporary folder")
}

/// Holds a lock so that tests racing real processes run one at a time: on
/// a 2-core machine several arenas with their agents at once could miss
/// lockstep deadlines. One lock per test binary.
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// Waits for a child, killing it and failing past `limit`.
pub fn wait(mut child: Child, limit: Duration) -> Output {
    let start = Instant::now();
    while child.try_wait().expect("try_wait").is_none() {
        if start.elapsed() > limit {
            let _ = child.kill();
            let o = child.wait_with_output().expect("output");
            panic!(
                "process did not end within {limit:?}; stderr:\n{}",
                String::from_utf8_lossy(&o.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    child.wait_with_output().expect("output")
}

/// The `paddock` binary that cargo built for this test run (the root
/// package's integration tests have it next to their own binary).
pub fn paddock() -> PathBuf {
    let exe = std::env::current_exe().expect("the test binary");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>");
    dir.join(format!("paddock{}", std::env::consts::EXE_SUFFIX))
}

/// A loopback TCP port nobody listens on now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

/// A process of this machine, as `/proc` shows it.
#[derive(Debug, Clone)]
pub struct Process {
    pub pid: u32,
    pub ppid: u32,
    pub args: Vec<String>,
    /// Its `Cpus_allowed_list` (`0-1`, `1`, ...).
    pub cpus: String,
}

/// Every process of this machine that `/proc` shows now (those that end
/// while it reads are left out).
pub fn processes() -> Vec<Process> {
    let mut found = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let (Ok(cmd), Ok(status)) = (
            std::fs::read(e.path().join("cmdline")),
            std::fs::read_to_string(e.path().join("status")),
        ) else {
            continue;
        };
        let field = |name: &str| {
            status
                .lines()
                .find_map(|l| l.strip_prefix(name))
                .map(|v| v.trim().to_string())
        };
        let (Some(ppid), Some(cpus)) = (field("PPid:"), field("Cpus_allowed_list:")) else {
            continue;
        };
        found.push(Process {
            pid,
            ppid: ppid.parse().unwrap_or(0),
            args: cmd
                .split(|b| *b == 0)
                .filter(|a| !a.is_empty())
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect(),
            cpus,
        });
    }
    found
}

/// `paddock ARGS`: (success, stdout, stderr).
pub fn run(args: &[&str]) -> (bool, String, String) {
    let o = Command::new(paddock())
        .args(args)
        .output()
        .expect("paddock");
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// `paddock sim scan --map MAP --pose X,Y,YAW [--car X,Y,YAW]...`: the
/// scan's ranges (the other cars' footprints shorten the beams they block).
pub fn sim_scan(map: &str, pose: &[f64], cars: &[Vec<f64>]) -> Vec<f64> {
    let xyz = |p: &[f64]| format!("{},{},{}", p[0], p[1], p[2]);
    let mut cmd = Command::new(paddock());
    cmd.args(["sim", "scan", "--map", map, "--pose", &xyz(pose)]);
    for c in cars {
        cmd.args(["--car", &xyz(c)]);
    }
    let o = cmd.output().expect("paddock sim scan");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("sim scan's JSON");
    serde_json::from_value(v["ranges"].clone()).expect("ranges")
}

/// How many beams of two scans agree within 1 mm.
pub fn beams_matching(a: &[f64], b: &[f64]) -> usize {
    a.iter()
        .zip(b)
        .filter(|(x, y)| (*x - *y).abs() < 1e-3)
        .count()
}
