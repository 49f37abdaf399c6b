//! `paddock router`: a Zenoh router, nothing else (no zenohd needed).
//!
//! `paddock race --connect EP` starts one on loopback as the host's gateway
//! to the wider network: the arena and the recording agents connect to it,
//! and only it holds links that leave the host. A link that dies then stalls
//! no lockstep process: Zenoh closes a dead TCP link with SO_LINGER (10 s),
//! and that close blocks a worker of the closing process's Zenoh runtime,
//! which a lockstep agent cannot afford (measured: 6-8 s of missed deadlines
//! after a 15 s outage, gone with the gateway).

use anyhow::{Context, Result};
use clap::Args;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

#[derive(Args)]
pub struct RouterArgs {
    /// Endpoints to listen on (e.g. tcp/0.0.0.0:7447).
    #[arg(long, required = true)]
    pub listen: Vec<String>,
    /// Routers or peers to connect to.
    #[arg(long)]
    pub connect: Vec<String>,
}

pub fn run(a: RouterArgs) -> Result<()> {
    let _session = open(&a.listen, &a.connect)?;
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::Relaxed))
        .context("installing the Ctrl-C handler")?;
    eprintln!(
        "router: listening on {:?}, connected to {:?}",
        a.listen, a.connect
    );
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(100));
    }
    Ok(())
}

pub fn open(listen: &[String], connect: &[String]) -> Result<zenoh::Session> {
    agents::session::open(&agents::session::Endpoints {
        listen: listen.to_vec(),
        connect: connect.to_vec(),
        mode: Some("router".into()),
        bulk: true,
    })
}
