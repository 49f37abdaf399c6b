//! The live side: every race seen on Zenoh, kept up to date by subscriber
//! callbacks that only overwrite the latest poses and status. The viewer
//! takes the arena's `poses` (30 Hz of wall time, whatever the race's tick
//! rate), status and events, and one car's scans while its page shows
//! them: never every tick's odometry, so a lockstep race at thousands of
//! ticks a second sends it 30 small samples a second.
//! The viewer never publishes, and the arena's publishers drop rather than
//! wait for it: it cannot slow a race.
//!
//! Which race: `--race NAME`, or else the one whose status came last; when
//! it ends, the next race that publishes a status (a tournament's or a
//! league's next race).

use crate::frame::{BoardRow, CarView, Frame, MapView, ScanView, Ticker};
use anyhow::Result;
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use wire::json::{CarPose, MapPart, Poses, RaceEvent, RaceStatus};
use wire::session::{open, zerr, Endpoints};
use wire::{keys, LaserScan};
use zenoh::sample::Sample;
use zenoh::Wait;

/// Positions kept per car for its trail, one every [`TRAIL_STEP_S`].
const TRAIL_POINTS: usize = 30;
const TRAIL_STEP_S: f64 = 0.1;
/// Ticker lines kept per race.
const TICKER_LINES: usize = 40;
/// A scan subscription nobody asked for this long is dropped.
const SCAN_IDLE: Duration = Duration::from_secs(2);

#[derive(Debug, Default)]
struct CarLive {
    pose: CarPose,
    trail: VecDeque<[f64; 2]>,
    trail_t: f64,
    scan: Option<(Instant, ScanView)>,
}

impl CarLive {
    fn pose(&mut self, t: f64, q: &CarPose) {
        self.pose = *q;
        if self.trail.is_empty() || t - self.trail_t >= TRAIL_STEP_S || t < self.trail_t {
            self.trail.push_back([q.x, q.y]);
            self.trail_t = t;
            while self.trail.len() > TRAIL_POINTS {
                self.trail.pop_front();
            }
        }
    }
}

#[derive(Debug)]
struct RaceView {
    track: Option<String>,
    status: Option<RaceStatus>,
    seen: Instant,
    ended: bool,
    time: f64,
    cars: BTreeMap<String, CarLive>,
    ticker: VecDeque<Ticker>,
    positions: HashMap<String, usize>,
    map: Option<Arc<MapView>>,
    map_asked: Option<Instant>,
}

impl RaceView {
    fn new() -> Self {
        Self {
            track: None,
            status: None,
            seen: Instant::now(),
            ended: false,
            time: 0.0,
            cars: BTreeMap::new(),
            ticker: VecDeque::new(),
            positions: HashMap::new(),
            map: None,
            map_asked: None,
        }
    }

    fn say(&mut self, time: f64, text: String) {
        self.ticker.push_back(Ticker { time, text });
        while self.ticker.len() > TICKER_LINES {
            self.ticker.pop_front();
        }
    }

    fn status(&mut self, st: RaceStatus) {
        // Overtakes: a racing car that moved up the order past another.
        let racing: Vec<&wire::json::CarStatus> = st
            .cars
            .iter()
            .filter(|c| !c.finished && !c.retired)
            .collect();
        let mut lines = Vec::new();
        for a in &racing {
            let Some(&before) = self.positions.get(&a.car) else {
                continue;
            };
            if a.position >= before {
                continue;
            }
            for b in &racing {
                let was_ahead = self.positions.get(&b.car).is_some_and(|&p| p < before);
                if b.car != a.car && was_ahead && b.position > a.position {
                    lines.push(format!("{} overtakes {} (P{})", a.car, b.car, a.position));
                }
            }
        }
        for l in lines {
            self.say(st.time, l);
        }
        self.positions = st
            .cars
            .iter()
            .map(|c| (c.car.clone(), c.position))
            .collect();
        self.time = self.time.max(st.time);
        self.seen = Instant::now();
        self.status = Some(st);
    }

    fn event(&mut self, ev: RaceEvent) {
        if let RaceEvent::Start { track, time, .. } = &ev {
            // A new race under a name already seen: start afresh.
            let map = self.map.take().filter(|m| &m.track == track);
            *self = Self::new();
            self.map = map;
            self.track = Some(track.clone());
            self.time = *time;
        }
        if let RaceEvent::End { .. } = ev {
            self.ended = true;
        }
        if let Some(text) = crate::frame::ticker_text(&ev) {
            self.say(ev.time(), text);
        }
    }

    fn frame(&self, race: &str, selected: Option<&str>) -> Frame {
        let cars = self
            .cars
            .iter()
            .map(|(name, c)| CarView {
                car: name.clone(),
                pose: c.pose,
                trail: c.trail.iter().copied().collect(),
            })
            .collect();
        let scan = selected
            .and_then(|s| self.cars.get(s))
            .and_then(|c| c.scan.as_ref())
            .map(|(_, s)| s.clone());
        Frame {
            race: Some(race.to_string()),
            track: self
                .track
                .clone()
                .or_else(|| self.map.as_ref().map(|m| m.track.clone())),
            waiting: None,
            time: self.time,
            rtf: self.status.as_ref().map_or(0.0, |s| s.real_time_factor),
            map_version: self.map.as_ref().map_or(0, |m| m.version),
            races: Vec::new(),
            cars,
            board: self.status.as_ref().map(board).unwrap_or_default(),
            events: self.ticker.iter().cloned().collect(),
            scan,
        }
    }
}

/// The leaderboard of a status sample, in position order.
fn board(st: &RaceStatus) -> Vec<BoardRow> {
    let mut cars: Vec<&wire::json::CarStatus> = st.cars.iter().collect();
    cars.sort_by_key(|c| c.position);
    let lead = cars.first().map_or(0.0, |c| c.progress);
    cars.iter()
        .enumerate()
        .map(|(i, c)| BoardRow {
            pos: c.position,
            car: c.car.clone(),
            laps: c.laps,
            last: c.lap_times.last().copied(),
            best: c.lap_times.iter().copied().reduce(f64::min),
            gap: if i == 0 {
                "-".into()
            } else {
                format!("+{:.1} m", lead - c.progress)
            },
            collisions: c.collisions,
            state: if c.finished {
                "finished"
            } else if c.retired {
                "retired"
            } else {
                "racing"
            }
            .into(),
        })
        .collect()
}

struct World {
    races: HashMap<String, RaceView>,
    /// `--race`: only this one.
    fixed: Option<String>,
    current: Option<String>,
    maps: u64,
    connect: String,
}

impl World {
    fn race(&mut self, name: &str) -> &mut RaceView {
        self.races
            .entry(name.to_string())
            .or_insert_with(RaceView::new)
    }

    /// Follows `--race`, else the race whose status came last; an ended race
    /// gives way to one that published after it.
    fn choose(&mut self) {
        if let Some(f) = &self.fixed {
            self.current = Some(f.clone());
            return;
        }
        let newest = self
            .races
            .iter()
            .filter(|(_, r)| r.status.is_some())
            .max_by_key(|(_, r)| r.seen)
            .map(|(n, r)| (n.clone(), r.seen));
        let keep = self
            .current
            .as_ref()
            .and_then(|c| self.races.get(c))
            .is_some_and(|r| {
                let fresh = r.seen.elapsed() < Duration::from_secs(5);
                let newer_elsewhere = newest.as_ref().is_some_and(|(_, t)| *t > r.seen);
                !newer_elsewhere || (!r.ended && fresh)
            });
        if !keep {
            self.current = newest.map(|(n, _)| n);
        }
    }
}

/// A car's scan subscription and when a page last asked for it.
type ScanWatch = (Instant, zenoh::pubsub::Subscriber<()>);

/// The viewer's Zenoh session and what it has seen.
pub struct Live {
    world: Arc<Mutex<World>>,
    session: zenoh::Session,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    scans: Mutex<HashMap<(String, String), ScanWatch>>,
}

fn lock(w: &Mutex<World>) -> MutexGuard<'_, World> {
    w.lock().unwrap_or_else(|e| e.into_inner())
}

/// `paddock/<race>/<leaf>` or `paddock/<race>/<car>/<leaf>`: the race (and
/// car), skipping the trainer's and the models' keys.
fn race_of(key: &str) -> Option<(&str, Option<&str>)> {
    let parts: Vec<&str> = key.split('/').collect();
    let race = *parts.get(1)?;
    if parts[0] != keys::ROOT || matches!(race, "trainer" | "models" | "samples") {
        return None;
    }
    match parts.len() {
        3 => Some((race, None)),
        4 => Some((race, Some(parts[2]))),
        _ => None,
    }
}

impl Live {
    /// Connects and subscribes to every race's status, events and poses.
    pub fn open(endpoints: &Endpoints, race: Option<String>) -> Result<Self> {
        let session = open(endpoints)?;
        let world = Arc::new(Mutex::new(World {
            races: HashMap::new(),
            fixed: race,
            current: None,
            maps: 0,
            connect: endpoints.connect.join(", "),
        }));
        let sub = |key: &str, f: fn(&mut World, &str, Option<&str>, &Sample)| {
            let w = world.clone();
            session
                .declare_subscriber(key.to_string())
                .callback(move |s| {
                    let k = s.key_expr().as_str().to_string();
                    if let Some((race, car)) = race_of(&k) {
                        f(&mut lock(&w), race, car, &s);
                    }
                })
                .wait()
                .map_err(zerr)
        };
        let subscribers = vec![
            sub("paddock/*/status", |w, race, _, s| {
                if let Ok(st) = serde_json::from_slice::<RaceStatus>(&s.payload().to_bytes()) {
                    w.race(race).status(st);
                }
            })?,
            sub("paddock/*/events", |w, race, _, s| {
                if let Ok(ev) = serde_json::from_slice::<RaceEvent>(&s.payload().to_bytes()) {
                    w.race(race).event(ev);
                }
            })?,
            sub("paddock/*/poses", |w, race, _, s| {
                let Ok(p) = serde_json::from_slice::<Poses>(&s.payload().to_bytes()) else {
                    return;
                };
                let r = w.race(race);
                r.time = r.time.max(p.time);
                for (car, q) in p.cars {
                    r.cars.entry(car).or_default().pose(p.time, &q);
                }
            })?,
        ];
        Ok(Self {
            world,
            session,
            _subscribers: subscribers,
            scans: Mutex::new(HashMap::new()),
        })
    }

    /// The viewer's Zenoh session (the Foxglove bridge subscribes on it too).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// The frame of the race followed now, with `car`'s LiDAR when asked
    /// (its scans are subscribed to while somebody asks for them).
    pub fn frame(&self, car: Option<&str>) -> Frame {
        let (race, races, waiting, needs_map) = {
            let mut w = lock(&self.world);
            w.choose();
            let races: Vec<String> = {
                let mut v: Vec<(&String, &RaceView)> = w
                    .races
                    .iter()
                    .filter(|(_, r)| {
                        r.status.is_some() && r.seen.elapsed() < Duration::from_secs(60)
                    })
                    .collect();
                v.sort_by_key(|(_, r)| std::cmp::Reverse(r.seen));
                v.into_iter().map(|(n, _)| n.clone()).collect()
            };
            let race = w.current.clone();
            let waiting = match (&race, race.as_ref().and_then(|r| w.races.get(r))) {
                (None, _) => Some(format!(
                    "waiting for a race: nothing on paddock/*/status yet (connected to {})",
                    w.connect
                )),
                (Some(r), v) if v.is_none_or(|v| v.status.is_none()) => Some(format!(
                    "waiting for race {r}: nothing on paddock/{r}/status yet (connected to {})",
                    w.connect
                )),
                _ => None,
            };
            let needs_map = race.as_ref().and_then(|r| w.races.get(r)).is_some_and(|v| {
                v.map.is_none()
                    && v.map_asked
                        .is_none_or(|t| t.elapsed() > Duration::from_secs(2))
            });
            (race, races, waiting, needs_map)
        };
        let Some(race) = race else {
            return Frame {
                waiting,
                races,
                ..Frame::default()
            };
        };
        if needs_map {
            self.fetch_map(&race);
        }
        if let Some(car) = car {
            self.want_scan(&race, car);
        }
        let w = lock(&self.world);
        let mut f = match w.races.get(&race) {
            Some(v) => v.frame(&race, car),
            None => Frame {
                race: Some(race.clone()),
                ..Frame::default()
            },
        };
        f.waiting = waiting;
        f.races = races;
        f
    }

    /// The followed race's map, once fetched.
    pub fn map(&self) -> Option<Arc<MapView>> {
        let w = lock(&self.world);
        w.current
            .as_ref()
            .and_then(|r| w.races.get(r))
            .and_then(|v| v.map.clone())
    }

    /// Asks the arena for its map, in a thread of its own.
    fn fetch_map(&self, race: &str) {
        lock(&self.world).race(race).map_asked = Some(Instant::now());
        let (session, world, race) = (self.session.clone(), self.world.clone(), race.to_string());
        std::thread::spawn(move || {
            let map = fetch_map(&session, &race);
            let mut w = lock(&world);
            match map {
                Ok((png, part)) => {
                    w.maps += 1;
                    let version = w.maps;
                    match MapView::from_png(version, &part.track, png, part.resolution, part.origin)
                    {
                        Ok(m) => w.race(&race).map = Some(Arc::new(m)),
                        Err(e) => tracing::warn!("the map of race {race}: {e:#}"),
                    }
                }
                Err(e) => tracing::debug!("the map of race {race}: {e:#}"),
            }
        });
    }

    /// Keeps a subscription to `race`/`car`'s scans while it is asked for.
    fn want_scan(&self, race: &str, car: &str) {
        let mut scans = self.scans.lock().unwrap_or_else(|e| e.into_inner());
        scans.retain(|_, (asked, _)| asked.elapsed() < SCAN_IDLE);
        let key = (race.to_string(), car.to_string());
        if let Some((asked, _)) = scans.get_mut(&key) {
            *asked = Instant::now();
            return;
        }
        let w = self.world.clone();
        let (r, c) = key.clone();
        let sub = self
            .session
            .declare_subscriber(keys::scan(race, car))
            .callback(move |s| {
                let mut w = lock(&w);
                let car = w.race(&r).cars.entry(c.clone()).or_default();
                // One decode per page frame at most.
                if car
                    .scan
                    .as_ref()
                    .is_some_and(|(t, _)| t.elapsed() < Duration::from_millis(30))
                {
                    return;
                }
                if let Ok(scan) = LaserScan::decode(&s.payload().to_bytes()) {
                    car.scan = Some((Instant::now(), decimated(&c, &scan)));
                }
            })
            .wait();
        match sub {
            Ok(sub) => {
                scans.insert(key, (Instant::now(), sub));
            }
            Err(e) => tracing::warn!("subscribing to {car}'s scans: {e}"),
        }
    }
}

/// Every second beam of a scan (540 of 1,080: the page draws them as rays).
pub fn decimated(car: &str, s: &LaserScan) -> ScanView {
    ScanView {
        car: car.to_string(),
        angle_min: s.angle_min as f64,
        angle_increment: 2.0 * s.angle_increment as f64,
        ranges: s.ranges.iter().step_by(2).copied().collect(),
    }
}

/// The arena's map: its parts, in order, joined.
pub(crate) fn fetch_map(session: &zenoh::Session, race: &str) -> Result<(Vec<u8>, MapPart)> {
    let replies = session
        .get(keys::map(race))
        .timeout(Duration::from_secs(5))
        .wait()
        .map_err(zerr)?;
    let mut parts: Vec<(MapPart, Vec<u8>)> = Vec::new();
    while let Ok(reply) = replies.recv() {
        let Ok(sample) = reply.result() else { continue };
        let Some(att) = sample.attachment() else {
            continue;
        };
        if let Ok(part) = serde_json::from_slice::<MapPart>(&att.to_bytes()) {
            parts.push((part, sample.payload().to_bytes().to_vec()));
        }
    }
    parts.sort_by_key(|(p, _)| p.part);
    let first = parts
        .first()
        .map(|(p, _)| p.clone())
        .ok_or_else(|| anyhow::anyhow!("no reply on {}", keys::map(race)))?;
    anyhow::ensure!(
        parts.len() == first.parts && parts.iter().enumerate().all(|(i, (p, _))| p.part == i),
        "{} of {} parts of the map",
        parts.len(),
        first.parts
    );
    Ok((parts.into_iter().flat_map(|(_, b)| b).collect(), first))
}
