//! `paddock worker`: lends this host's race slots to tournaments
//! (`league::worker`).

use crate::common::{exe, ZenohArgs};
use anyhow::{Context, Result};
use clap::Args;
use league::worker::{default_dir, default_slots, WorkerOptions};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use wire::session::Endpoints;

#[derive(Args)]
pub struct WorkerArgs {
    /// Races at once (default: half the cores), 1 to 256.
    #[arg(long)]
    slots: Option<usize>,
    /// Where its races run, each in its own folder (deleted once the
    /// coordinator has its files).
    #[arg(long)]
    dir: Option<PathBuf>,
    /// Its name in the tournaments' progress and provenance (default: the
    /// host's name).
    #[arg(long)]
    name: Option<String>,
    /// A worker's Zenoh client config (`paddock teams add NAME --role
    /// worker`): the same as --zenoh-config.
    #[arg(long, value_name = "WORKER.json5")]
    credentials: Option<PathBuf>,
    /// Each slot's races on a CPU of its own (the slot's thread pinned to
    /// it, the race processes it starts inheriting it), as `paddock
    /// tournament --pin` (docs/protocol.md, "One race on one CPU").
    #[arg(long)]
    pin: bool,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

pub fn worker(a: WorkerArgs) -> Result<()> {
    // The session's config file is the worker's own: the races it runs
    // meet their agents on loopback, not through the coordinator's router.
    let file = match &a.credentials {
        Some(p) => {
            wire::session::load_config(p)
                .map_err(|e| bounds::Invalid::config(format!("--credentials: {e:#}")))?;
            Some(p.clone())
        }
        None => wire::session::config_file(),
    };
    std::env::remove_var(wire::session::CONFIG_ENV);
    let mut endpoints = Endpoints::from(&a.zenoh)
        .for_bulk()
        .connect_in_background()
        .with_lease_ms(league::work::LINK_LEASE_MS);
    if file.is_none() && endpoints.connect.is_empty() && endpoints.listen.is_empty() {
        endpoints.connect = vec![league::coordinator::DEFAULT_LISTEN.to_string()];
    }
    if let Some(f) = &file {
        endpoints = endpoints.with_config_file(f.clone());
    }
    // First signal: finish what it holds; second: give it back now.
    let (stop, abort) = (
        Arc::new(AtomicBool::new(false)),
        Arc::new(AtomicBool::new(false)),
    );
    let signals = Arc::new(AtomicUsize::new(0));
    {
        let (stop, abort, signals) = (stop.clone(), abort.clone(), signals.clone());
        ctrlc::set_handler(move || {
            if signals.fetch_add(1, Ordering::SeqCst) == 0 {
                eprintln!("stopping: the races held finish first (again: give them back now)");
                stop.store(true, Ordering::SeqCst);
            } else {
                abort.store(true, Ordering::SeqCst);
            }
        })
        .context("installing the Ctrl-C handler")?;
    }
    // With a worker's client config, its name is the config's user (the
    // coordinator's access control names it).
    let user = file
        .as_ref()
        .and_then(|f| std::fs::read_to_string(f).ok())
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| {
            v["transport"]["auth"]["usrpwd"]["user"]
                .as_str()
                .map(String::from)
        });
    let o = WorkerOptions {
        name: a.name.or(user).unwrap_or_else(wire::session::host_name),
        slots: a.slots.unwrap_or_else(default_slots),
        dir: a.dir.unwrap_or_else(default_dir),
        exe: exe()?,
        endpoints,
        pin: a.pin,
        stop,
        abort,
        version: std::env::var("PADDOCK_WORKER_VERSION")
            .unwrap_or_else(|_| league::work::VERSION.to_string()),
    };
    let summary = league::worker::run(&o)?;
    println!("{}", serde_json::to_string(&summary)?);
    Ok(())
}
