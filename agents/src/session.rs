//! Zenoh sessions as Paddock opens them: peer mode, explicit endpoints, no
//! multicast scouting unless asked, so one laptop needs no router and no
//! configuration, and a wider network is one `--connect` away.

use anyhow::Result;
use zenoh::Wait;

/// Where a process listens and what it connects to.
#[derive(Debug, Clone, Default)]
pub struct Endpoints {
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// "peer" (default), "client" or "router".
    pub mode: Option<String>,
}

pub fn config(e: &Endpoints) -> Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|err| anyhow::anyhow!("zenoh config {k}: {err}"))
    };
    set(
        &mut c,
        "mode",
        format!("{:?}", e.mode.as_deref().unwrap_or("peer")),
    )?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(
        &mut c,
        "listen/endpoints",
        serde_json::to_string(&e.listen)?,
    )?;
    set(
        &mut c,
        "connect/endpoints",
        serde_json::to_string(&e.connect)?,
    )?;
    // Keep retrying a connect endpoint that is not up yet.
    set(&mut c, "connect/timeout_ms", "-1".into())?;
    set(&mut c, "connect/exit_on_failure", "false".into())?;
    Ok(c)
}

pub fn open(e: &Endpoints) -> Result<zenoh::Session> {
    zenoh::open(config(e)?)
        .wait()
        .map_err(|err| anyhow::anyhow!("opening the zenoh session ({e:?}): {err}"))
}
