//! `paddock view`: the live page of the races on Zenoh, or a race log's replay.

use crate::common::stop_flag;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use view::server::{check_addr, Source, ViewOptions};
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
    /// Also serve the Foxglove WebSocket protocol at ADDR (default
    /// 127.0.0.1:8765): each car's scan, odometry and drive, the map, /tf
    /// and the footprints, with a race log's topics and ROS 2 types.
    #[arg(long, num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    foxglove: Option<String>,
    /// No page: only the Foxglove server (with --foxglove).
    #[arg(long, requires = "foxglove")]
    no_page: bool,
}

pub fn view(a: ViewArgs) -> Result<()> {
    check_addr("--listen", &a.listen)?;
    if let Some(f) = &a.foxglove {
        check_addr("--foxglove", f)?;
    }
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
        listen: (!a.no_page).then_some(a.listen),
        foxglove: a.foxglove,
        source,
        stop: stop_flag()?,
    };
    view::serve(o, |ready| {
        if let Some(url) = &ready.page {
            println!("view: {url}");
        }
        if let Some(url) = &ready.foxglove {
            println!("foxglove: {url}");
        }
    })
}
