//! Foxglove live: `--foxglove ADDR` serves the Foxglove WebSocket protocol
//! (subprotocol `foxglove.sdk.v1`, formerly `foxglove.websocket.v1`;
//! Foxglove's own SDK) with the channels a race
//! log holds, under the same topic names and ROS 2 types, so one Foxglove
//! layout opens a live race and its `race.mcap`:
//!
//! | topic | type | from |
//! |---|---|---|
//! | `/<car>/scan` | `sensor_msgs/msg/LaserScan` | the arena's CDR bytes, as sent |
//! | `/<car>/odom` | `nav_msgs/msg/Odometry` | the arena's CDR bytes |
//! | `/<car>/drive` | `ackermann_msgs/msg/AckermannDriveStamped` | the agent's CDR bytes |
//! | `/map` | `nav_msgs/msg/OccupancyGrid` | the arena's map, sent to each client as it subscribes |
//! | `/tf` | `tf2_msgs/msg/TFMessage` | `map` → `<car>` → `<car>/laser`, from the poses |
//! | `/footprints` | `visualization_msgs/msg/MarkerArray` | each car's outline and name, from the poses |
//!
//! Every message's log time, and the server's time (the `time`
//! capability), is the race's sim time, as in the log.
//!
//! Costs: the bridge subscribes to a car's scans, odometry or commands on
//! Zenoh only while a Foxglove client subscribes to that channel, and
//! forwards at most one message per channel every [`MIN_GAP`] of wall time
//! (a lockstep race at thousands of ticks a second is shown decimated; a
//! realtime race at 100 Hz, whole). `/tf` and `/footprints` come from the
//! arena's 30 Hz poses. Like the page, the bridge only subscribes.

use crate::frame::MapView;
use anyhow::Result;
use foxglove::websocket::{Capability, ChannelView, Client, ServerListener};
use foxglove::{
    ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServerHandle,
};
use std::collections::{BTreeMap, HashMap};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use wire::json::Poses;
use wire::keys::{self, topic};
use wire::msgs::{self, Header, Time};
use wire::scene::{self, CarPlace};
use wire::session::zerr;
use zenoh::Wait;

/// The shortest wall time between two messages forwarded on one channel.
pub const MIN_GAP: Duration = Duration::from_millis(8);
/// An F1TENTH car's outline (m), as the page draws it.
const CAR_LENGTH: f64 = 0.58;
const CAR_WIDTH: f64 = 0.31;

/// What the listener tells the bridge's worker.
enum Ask {
    Subscribe(String, Option<foxglove::SinkId>),
    Unsubscribe(String),
    Quit,
}

struct Listener(Mutex<mpsc::Sender<Ask>>);

impl ServerListener for Listener {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        let ask = Ask::Subscribe(channel.topic().to_string(), client.sink_id());
        let _ = self.0.lock().map(|tx| tx.send(ask));
    }
    fn on_unsubscribe(&self, _client: Client, channel: ChannelView) {
        let ask = Ask::Unsubscribe(channel.topic().to_string());
        let _ = self.0.lock().map(|tx| tx.send(ask));
    }
}

/// The race followed and its channels.
struct State {
    ctx: Arc<Context>,
    fixed: Option<String>,
    race: Option<String>,
    /// When the followed race last sent poses.
    seen: Instant,
    channels: HashMap<String, Arc<RawChannel>>,
    colors: BTreeMap<String, usize>,
    map: Option<Arc<MapView>>,
    /// Where the map was asked for and when.
    map_asked: Option<(String, Instant)>,
    server: Option<WebSocketServerHandle>,
}

fn lock(s: &Mutex<State>) -> MutexGuard<'_, State> {
    s.lock().unwrap_or_else(|e| e.into_inner())
}

impl State {
    /// A channel of a ROS 2 type Paddock knows, made at first use.
    fn channel(&mut self, topic: &str, type_name: &str) -> Option<Arc<RawChannel>> {
        if let Some(c) = self.channels.get(topic) {
            return Some(c.clone());
        }
        let def = wire::definitions::definition(type_name)?;
        let c = ChannelBuilder::new(topic)
            .context(&self.ctx)
            .message_encoding("cdr")
            .schema(Schema::new(type_name, "ros2msg", def.into_bytes()))
            .build_raw();
        match c {
            Ok(c) => {
                self.channels.insert(topic.to_string(), c.clone());
                Some(c)
            }
            Err(e) => {
                tracing::warn!("foxglove channel {topic}: {e}");
                None
            }
        }
    }

    /// Follows `race` if it is the one to follow: `--race`, else the race
    /// that sent poses last once the followed one has been quiet for 2 s.
    fn follows(&mut self, race: &str) -> bool {
        if let Some(f) = &self.fixed {
            if f != race {
                return false;
            }
            if self.race.is_none() {
                self.race = Some(race.to_string());
            }
            return true;
        }
        let quiet = self.seen.elapsed() > Duration::from_secs(2);
        if self.race.as_deref() != Some(race) && (self.race.is_none() || quiet) {
            self.race = Some(race.to_string());
            self.map = None;
        }
        self.race.as_deref() == Some(race)
    }

    fn poses(&mut self, race: &str, p: &Poses) {
        if !self.follows(race) {
            return;
        }
        self.seen = Instant::now();
        let stamp = Time::from_secs(p.time);
        let t_ns = stamp.as_nanos();
        for car in p.cars.keys() {
            // Advertise each car's channels as soon as the car is seen.
            for leaf in [topic::Leaf::Scan, topic::Leaf::Odom, topic::Leaf::Drive] {
                self.channel(&topic::car(car, leaf), leaf_type(leaf));
            }
            let n = self.colors.len();
            self.colors.entry(car.clone()).or_insert(n);
        }
        if let Some(s) = &self.server {
            s.broadcast_time(t_ns);
        }
        let meta = PartialMetadata::with_log_time(t_ns);
        let cars = places(p, &self.colors);
        if let Some(c) = self.channel(topic::TF, wire::scene::TF_MESSAGE) {
            if c.has_sinks() {
                // The LiDAR at the car's origin: the arena's default mount.
                c.log_with_meta(&scene::transforms(&cars, stamp, 0.0).encode(), meta);
            }
        }
        if let Some(c) = self.channel(topic::FOOTPRINTS, wire::scene::MARKER_ARRAY) {
            if c.has_sinks() {
                c.log_with_meta(&scene::footprints(&cars, stamp).encode(), meta);
            }
        }
    }
}

fn leaf_type(leaf: topic::Leaf) -> &'static str {
    match leaf {
        topic::Leaf::Scan => msgs::LASER_SCAN,
        topic::Leaf::Odom => msgs::ODOMETRY,
        topic::Leaf::Drive => msgs::ACKERMANN_DRIVE_STAMPED,
    }
}

/// Where the poses put the cars (the default car's outline: the poses do
/// not carry it), in race order.
fn places<'a>(p: &'a Poses, order: &BTreeMap<String, usize>) -> Vec<CarPlace<'a>> {
    p.cars
        .iter()
        .enumerate()
        .map(|(i, (car, q))| CarPlace {
            car,
            index: order.get(car).copied().unwrap_or(i),
            x: q.x,
            y: q.y,
            yaw: q.yaw,
            length: CAR_LENGTH,
            width: CAR_WIDTH,
        })
        .collect()
}

/// The Foxglove server and the Zenoh subscriptions feeding it; both end
/// when it is dropped.
pub struct Foxglove {
    state: Arc<Mutex<State>>,
    _poses: zenoh::pubsub::Subscriber<()>,
    worker: Option<std::thread::JoinHandle<()>>,
    quit: Option<mpsc::Sender<Ask>>,
    pub port: u16,
}

impl Foxglove {
    /// Serves Foxglove at `addr` (`HOST:PORT`) on `session`'s races
    /// (`race`: only that one).
    pub fn start(session: &zenoh::Session, addr: &str, race: Option<String>) -> Result<Self> {
        let (host, port) = addr
            .rsplit_once(':')
            .and_then(|(h, p)| Some((h.to_string(), p.parse::<u16>().ok()?)))
            .ok_or_else(|| anyhow::anyhow!("--foxglove {addr}: not HOST:PORT"))?;
        let (tx, rx) = mpsc::channel();
        let ctx = Context::new();
        let server = ctx
            .websocket_server()
            .name("paddock")
            .bind(host, port)
            .capabilities([Capability::Time])
            .listener(Arc::new(Listener(Mutex::new(tx.clone()))))
            .start_blocking()
            .map_err(|e| anyhow::anyhow!("--foxglove {addr}: {e}"))?;
        let port = server.port();
        let state = Arc::new(Mutex::new(State {
            ctx,
            fixed: race,
            race: None,
            seen: Instant::now(),
            channels: HashMap::new(),
            colors: BTreeMap::new(),
            map: None,
            map_asked: None,
            server: Some(server),
        }));
        {
            // The map channel exists from the start: a layout finds it.
            let mut s = lock(&state);
            s.channel(topic::MAP, msgs::OCCUPANCY_GRID);
            s.channel(topic::TF, wire::scene::TF_MESSAGE);
            s.channel(topic::FOOTPRINTS, wire::scene::MARKER_ARRAY);
        }
        let st = state.clone();
        let poses = session
            .declare_subscriber("paddock/*/poses")
            .callback(move |s| {
                let k = s.key_expr().as_str();
                let Some(race) = k.split('/').nth(1) else {
                    return;
                };
                if let Ok(p) = serde_json::from_slice::<Poses>(&s.payload().to_bytes()) {
                    lock(&st).poses(race, &p);
                }
            })
            .wait()
            .map_err(zerr)?;
        let (st, sess) = (state.clone(), session.clone());
        let worker = std::thread::Builder::new()
            .name("foxglove".into())
            .spawn(move || Worker::new(st, sess).run(rx))?;
        Ok(Self {
            state,
            _poses: poses,
            worker: Some(worker),
            quit: Some(tx),
            port,
        })
    }
}

impl Drop for Foxglove {
    fn drop(&mut self) {
        let server = lock(&self.state).server.take();
        if let Some(s) = server {
            s.stop().detach_all();
        }
        if let Some(q) = self.quit.take() {
            let _ = q.send(Ask::Quit);
        }
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}

/// The thread that declares and undeclares Zenoh subscriptions as Foxglove
/// clients subscribe, and fetches the map.
struct Worker {
    state: Arc<Mutex<State>>,
    session: zenoh::Session,
    /// Topic → (clients subscribed, the Zenoh subscriber).
    subs: HashMap<String, (usize, zenoh::pubsub::Subscriber<()>)>,
    /// Clients waiting for the map.
    map_sinks: Vec<Option<foxglove::SinkId>>,
    fetching: Option<mpsc::Receiver<Result<MapView>>>,
}

impl Worker {
    fn new(state: Arc<Mutex<State>>, session: zenoh::Session) -> Self {
        Self {
            state,
            session,
            subs: HashMap::new(),
            map_sinks: Vec::new(),
            fetching: None,
        }
    }

    fn run(mut self, rx: mpsc::Receiver<Ask>) {
        loop {
            match rx.recv_timeout(Duration::from_millis(100)) {
                Ok(Ask::Subscribe(t, sink)) if t == topic::MAP => self.map_sinks.push(sink),
                Ok(Ask::Subscribe(t, _)) => self.subscribe(&t),
                Ok(Ask::Unsubscribe(t)) => self.unsubscribe(&t),
                Err(mpsc::RecvTimeoutError::Timeout) => {}
                Ok(Ask::Quit) | Err(mpsc::RecvTimeoutError::Disconnected) => return,
            }
            self.map();
        }
    }

    /// Forwards `paddock/<followed race>/<car>/<leaf>` to the topic's channel.
    fn subscribe(&mut self, t: &str) {
        if let Some((n, _)) = self.subs.get_mut(t) {
            *n += 1;
            return;
        }
        let Some((car, leaf)) = topic::parse(t) else {
            return;
        };
        let Some(channel) = lock(&self.state).channel(t, leaf_type(leaf)) else {
            return;
        };
        let st = self.state.clone();
        let last = Mutex::new(Instant::now() - MIN_GAP);
        let key = format!("{}/*/{car}/{}", keys::ROOT, leaf.name());
        let sub =
            self.session
                .declare_subscriber(key)
                .callback(move |s| {
                    let race = s.key_expr().as_str().split('/').nth(1).map(str::to_string);
                    let followed = lock(&st).race.clone();
                    if race.is_none() || race != followed {
                        return;
                    }
                    let mut last = last.lock().unwrap_or_else(|e| e.into_inner());
                    if last.elapsed() < MIN_GAP {
                        return;
                    }
                    *last = Instant::now();
                    let bytes = s.payload().to_bytes();
                    match Header::stamp_of(&bytes) {
                        Ok(t) => channel
                            .log_with_meta(&bytes, PartialMetadata::with_log_time(t.as_nanos())),
                        Err(_) => channel.log(&bytes),
                    }
                })
                .wait();
        match sub {
            Ok(sub) => {
                self.subs.insert(t.to_string(), (1, sub));
            }
            Err(e) => tracing::warn!("foxglove: subscribing for {t}: {e}"),
        }
    }

    fn unsubscribe(&mut self, t: &str) {
        if let Some((n, _)) = self.subs.get_mut(t) {
            *n -= 1;
            if *n == 0 {
                self.subs.remove(t);
            }
        }
    }

    /// Fetches the followed race's map once, and sends it to every client
    /// that subscribed to `/map` (and to all of them when the race changes).
    fn map(&mut self) {
        if let Some(rx) = &self.fetching {
            match rx.try_recv() {
                Ok(Ok(m)) => {
                    let mut s = lock(&self.state);
                    s.map = Some(Arc::new(m));
                    // Everybody subscribed gets the new race's map.
                    self.map_sinks = vec![None];
                    drop(s);
                    self.fetching = None;
                }
                Ok(Err(e)) => {
                    tracing::debug!("foxglove: the map: {e:#}");
                    self.fetching = None;
                }
                Err(mpsc::TryRecvError::Empty) => {}
                Err(mpsc::TryRecvError::Disconnected) => self.fetching = None,
            }
        }
        let mut s = lock(&self.state);
        let Some(race) = s.race.clone() else { return };
        if s.map.is_none() && self.fetching.is_none() {
            let again = s
                .map_asked
                .as_ref()
                .is_none_or(|(r, t)| r != &race || t.elapsed() > Duration::from_secs(2));
            if again {
                s.map_asked = Some((race.clone(), Instant::now()));
                let (tx, rx) = mpsc::channel();
                let session = self.session.clone();
                std::thread::spawn(move || {
                    let m = crate::live::fetch_map(&session, &race).and_then(|(png, part)| {
                        MapView::from_png(0, &part.track, png, part.resolution, part.origin)
                    });
                    let _ = tx.send(m);
                });
                self.fetching = Some(rx);
            }
        }
        let Some(map) = s.map.clone() else { return };
        if self.map_sinks.is_empty() {
            return;
        }
        let Some(channel) = s.channel(topic::MAP, msgs::OCCUPANCY_GRID) else {
            return;
        };
        drop(s);
        match map.to_grid() {
            Ok(g) => {
                let bytes = g.encode();
                for sink in self.map_sinks.drain(..) {
                    channel.log_to_sink(&bytes, sink);
                }
            }
            Err(e) => tracing::warn!("foxglove: the map: {e:#}"),
        }
    }
}
