//! The HTTP side of `paddock view` (tiny_http): one page, and what it asks.
//!
//! | path | what |
//! |---|---|
//! | `/` | the page (self-contained: nothing from the internet) |
//! | `/mode` | `{"mode": "live"}` or `{"mode": "replay"}` |
//! | `/stream?car=C` | live: a [`Frame`](crate::frame::Frame) every 50 ms as server-sent events, with car C's LiDAR |
//! | `/state?car=C` | live: one frame |
//! | `/map.json`, `/map.png` | the map being shown (404 until there is one) |
//! | `/replay.json` | replay: the whole timeline |
//! | `/replay/scan?car=C` | replay: car C's scans |

use crate::frame::MapView;
use crate::live::Live;
use crate::replay::Replay;
use anyhow::{Context, Result};
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tiny_http::{Header, Request, Response, Server};
use wire::session::Endpoints;

const PAGE: &str = include_str!("page.html");
/// Frames a second sent to each live page.
pub const FRAME_HZ: f64 = 20.0;

/// What the viewer shows.
pub enum Source {
    /// Races on Zenoh, optionally only the one named.
    Live {
        endpoints: Endpoints,
        race: Option<String>,
    },
    /// A race log.
    Replay(PathBuf),
}

pub struct ViewOptions {
    /// Where the page is served, `HOST:PORT` (None: no page, only Foxglove).
    pub listen: Option<String>,
    /// Where the Foxglove WebSocket server listens, `HOST:PORT` (live only).
    pub foxglove: Option<String>,
    pub source: Source,
    pub stop: Arc<AtomicBool>,
}

enum Shown {
    Live(Arc<Live>),
    Replay(Arc<Replay>),
}

/// What [`serve`] serves, once its ports are open.
#[derive(Debug, Clone, Default)]
pub struct Ready {
    /// The page's URL.
    pub page: Option<String>,
    /// The Foxglove server's URL (`ws://HOST:PORT`).
    pub foxglove: Option<String>,
}

/// Serves the page (and Foxglove) until `stop` is set; `ready` gets the
/// URLs once the ports are open.
pub fn serve(o: ViewOptions, ready: impl FnOnce(&Ready)) -> Result<()> {
    if let (Source::Replay(p), Some(_)) = (&o.source, &o.foxglove) {
        anyhow::bail!(
            "--foxglove serves live races; open {} in Foxglove itself (same topics and types)",
            p.display()
        );
    }
    // The source first: a log that cannot be read is an error before any
    // port is opened.
    let shown = match &o.source {
        Source::Live { endpoints, race } => {
            if let Some(r) = race {
                anyhow::ensure!(
                    wire::keys::valid_name(r),
                    "--race {r:?}: not a race name (letters, digits, '_', '-', '.')"
                );
            }
            Shown::Live(Arc::new(Live::open(endpoints, race.clone())?))
        }
        Source::Replay(path) => Shown::Replay(Arc::new(crate::replay::load(path)?)),
    };
    let server = match &o.listen {
        Some(l) => Some(Server::http(l).map_err(|e| anyhow::anyhow!("--listen {l}: {e}"))?),
        None => None,
    };
    let foxglove = match (&shown, &o.foxglove, &o.source) {
        (Shown::Live(l), Some(addr), Source::Live { race, .. }) => Some(
            crate::foxglove::Foxglove::start(l.session(), addr, race.clone())?,
        ),
        _ => None,
    };
    if let Shown::Replay(r) = &shown {
        if let Some(n) = &r.note {
            tracing::warn!("{n}");
        }
    }
    ready(&Ready {
        page: o.listen.as_ref().map(|l| format!("http://{l}/")),
        foxglove: foxglove.as_ref().zip(o.foxglove.as_ref()).map(|(f, a)| {
            let host = a.rsplit_once(':').map_or("127.0.0.1", |(h, _)| h);
            format!("ws://{host}:{}", f.port)
        }),
    });
    while !o.stop.load(Ordering::Relaxed) {
        let Some(server) = &server else {
            std::thread::sleep(Duration::from_millis(200));
            continue;
        };
        let Ok(Some(req)) = server.recv_timeout(Duration::from_millis(200)) else {
            continue;
        };
        if let Err(e) = answer(req, &shown, &o.stop) {
            tracing::debug!("a request: {e:#}");
        }
    }
    drop(foxglove);
    Ok(())
}

fn header(name: &str, value: &str) -> Header {
    Header::from_bytes(name.as_bytes(), value.as_bytes()).expect("a valid header")
}

fn json<T: serde::Serialize>(v: &T) -> Result<Response<std::io::Cursor<Vec<u8>>>> {
    Ok(Response::from_data(serde_json::to_vec(v)?)
        .with_header(header("Content-Type", "application/json"))
        .with_header(header("Cache-Control", "no-store")))
}

fn not_found(what: &str) -> Response<std::io::Cursor<Vec<u8>>> {
    Response::from_string(what).with_status_code(404)
}

/// The value of `name` in a query string (names are key chunks: no escapes).
fn query<'a>(url: &'a str, name: &str) -> Option<&'a str> {
    url.split_once('?')?
        .1
        .split('&')
        .filter_map(|kv| kv.split_once('='))
        .find(|(k, _)| *k == name)
        .map(|(_, v)| v)
        .filter(|v| wire::keys::valid_name(v))
}

fn map_of(shown: &Shown) -> Option<Arc<MapView>> {
    match shown {
        Shown::Live(l) => l.map(),
        Shown::Replay(r) => r.map.clone().map(Arc::new),
    }
}

fn answer(req: Request, shown: &Shown, stop: &Arc<AtomicBool>) -> Result<()> {
    let url = req.url().to_string();
    let path = url.split('?').next().unwrap_or("");
    let car = query(&url, "car").map(String::from);
    match (path, shown) {
        ("/", _) | ("/index.html", _) => req.respond(
            Response::from_string(PAGE)
                .with_header(header("Content-Type", "text/html; charset=utf-8")),
        )?,
        ("/mode", _) => {
            let mode = if matches!(shown, Shown::Live(_)) {
                "live"
            } else {
                "replay"
            };
            req.respond(json(&serde_json::json!({ "mode": mode }))?)?
        }
        ("/map.json", _) => match map_of(shown) {
            Some(m) => req.respond(json(&*m)?)?,
            None => req.respond(not_found("no map yet"))?,
        },
        ("/map.png", _) => match map_of(shown) {
            Some(m) => req.respond(
                Response::from_data(m.png.clone()).with_header(header("Content-Type", "image/png")),
            )?,
            None => req.respond(not_found("no map yet"))?,
        },
        ("/state", Shown::Live(l)) => req.respond(json(&l.frame(car.as_deref()))?)?,
        ("/stream", Shown::Live(l)) => {
            let (l, stop) = (l.clone(), stop.clone());
            std::thread::spawn(move || stream(req, &l, car.as_deref(), &stop));
        }
        ("/replay.json", Shown::Replay(r)) => req.respond(json(&**r)?)?,
        ("/replay/scan", Shown::Replay(r)) => {
            let scans = car.as_deref().map(|c| r.scans_of(c)).unwrap_or_default();
            req.respond(json(&scans)?)?
        }
        _ => req.respond(not_found("not here"))?,
    }
    Ok(())
}

/// Server-sent events: a frame every 1/[`FRAME_HZ`] s until the page goes.
fn stream(req: Request, live: &Live, car: Option<&str>, stop: &AtomicBool) {
    let mut w = req.into_writer();
    let head = "HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-store\r\nConnection: keep-alive\r\n\r\n";
    if w.write_all(head.as_bytes())
        .and_then(|_| w.flush())
        .is_err()
    {
        return;
    }
    let period = Duration::from_secs_f64(1.0 / FRAME_HZ);
    while !stop.load(Ordering::Relaxed) {
        let started = std::time::Instant::now();
        let Ok(frame) = serde_json::to_string(&live.frame(car)) else {
            return;
        };
        if write!(w, "data: {frame}\n\n")
            .and_then(|_| w.flush())
            .is_err()
        {
            return;
        }
        std::thread::sleep(period.saturating_sub(started.elapsed()));
    }
}

/// The one line for a bad address given to `flag` (`--listen`, `--view`,
/// `--foxglove`).
pub fn check_addr(flag: &str, addr: &str) -> Result<()> {
    addr.parse::<std::net::SocketAddr>()
        .map(|_| ())
        .with_context(|| format!("{flag} {addr:?}: expected HOST:PORT, e.g. 127.0.0.1:8080"))
}
