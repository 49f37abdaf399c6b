//! `paddock bench ...`: speed measurements, each printed as one JSON
//! object (its struct here), reference runs in the same process where a
//! ratio is reported.
//!
//! - [`sim`]: the simulator alone, one thread;
//! - [`lockstep`]: the arena's loop with real agent processes over Zenoh;
//! - [`pingpong`]: the loop's floor, a bare Zenoh ping-pong with its traffic;
//! - [`realtime`]: concurrent real-time races, their late ticks;
//! - [`policy`]: one policy's compute per tick on simulated scans;
//! - [`ingest`]: a trainer's ingest against a bare Zenoh subscriber.

pub mod ingest;
pub mod lockstep;
pub mod pingpong;
pub mod policy;
pub mod realtime;
pub mod sim;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use wire::json::TrainerStatus;

/// Starts a quiet `paddock trainer --model pinp` child listening on `ep`,
/// writing to `dir`; `train`: online training on.
fn spawn_trainer(exe: &Path, ep: &str, dir: &Path, train: bool) -> anyhow::Result<Child> {
    let mut cmd = Command::new(exe);
    crate::local::die_with_parent(&mut cmd);
    cmd.args([
        "trainer", "--model", "pinp", "--listen", ep, "--quiet", "--out",
    ])
    .arg(dir)
    .stdout(Stdio::null())
    .stderr(Stdio::null());
    if !train {
        cmd.arg("--no-train");
    }
    Ok(cmd.spawn()?)
}

/// Stops a `paddock trainer` child with SIGINT (it saves and writes its
/// final status) and returns that status (default if unreadable).
fn stop_trainer(child: &mut Child, dir: &Path) -> TrainerStatus {
    let _ = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
    let _ = child.wait();
    wire::json::read_file(&dir.join("status.json")).unwrap_or_default()
}

/// A fresh temporary folder for a bench run (removed by the caller).
fn scratch(what: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("paddock-bench-{what}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}
