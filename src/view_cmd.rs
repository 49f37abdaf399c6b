//! `paddock view`: the live page of the races on Zenoh, or a race log's replay.

use crate::common::stop_flag;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use view::server::{check_listen, Source, ViewOptions};
use wire::session::Endpoints;

#[derive(Args)]
pub struct ViewArgs {
    /// A race log (race.mcap) to replay; without it, the races on Zenoh, live.
    log: Option<PathBuf>,
    /// Zenoh endpoints to connect to: an arena (`paddock race` prints its
    /// endpoint), a router, a league server.
    #[arg(long, default_values_t = vec!["tcp/127.0.0.1:7447".to_string()])]
    connect: Vec<String>,
    /// Follow only this race (default: the one that published last, then
    /// the next one when it ends).
    #[arg(long)]
    race: Option<String>,
    /// Where the page is served.
    #[arg(long, default_value = "127.0.0.1:8080")]
    listen: String,
}

pub fn view(a: ViewArgs) -> Result<()> {
    check_listen(&a.listen)?;
    let source = match a.log {
        Some(p) => Source::Replay(p),
        None => Source::Live {
            // Zenoh's default transport, with its queues: the arena drops
            // what a busy viewer cannot take. (A low-latency link is written
            // to by the arena's own thread, which would then wait for it.)
            endpoints: Endpoints::connecting(a.connect).for_bulk(),
            race: a.race,
        },
    };
    let o = ViewOptions {
        listen: a.listen,
        source,
        stop: stop_flag()?,
    };
    view::serve(o, |url| {
        println!("view: {url}");
    })
}
