//! A race log (`race.mcap`) read into the page's timeline: each car's poses
//! and drive commands, the events, the status samples' order, the map; the
//! scans per car, fetched when a car is selected. The page plays it (play,
//! pause, seek, speed). A log cut short (a killed race) plays up to where
//! it ends, and says so.

use crate::frame::{ticker_text, MapView};
use anyhow::{bail, Result};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use wire::json::{RaceEvent, RaceStatus};
use wire::keys::topic::{self, Leaf};
use wire::{AckermannDriveStamped, LaserScan, OccupancyGrid, Odometry};

/// Drive commands kept at most this often (s of sim time).
const DRIVE_STEP_S: f64 = 0.04;
/// Scans kept at most this often (s of sim time).
const SCAN_STEP_S: f64 = 0.1;

/// A car's pose rows and drive rows, as they are read.
type CarRows = (Vec<[f64; 5]>, Vec<[f64; 3]>);

/// An event as the page replays it.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayEvent {
    pub time: f64,
    /// lap, collision, finish, retire, wrong_way, start, end.
    pub kind: String,
    pub car: Option<String>,
    pub lap_time: Option<f64>,
    pub text: String,
}

/// The timeline the page plays (`/replay.json`).
#[derive(Debug, Clone, Default, Serialize)]
pub struct Replay {
    pub race: String,
    pub track: String,
    pub duration: f64,
    pub cars: Vec<String>,
    /// Per car (in `cars` order): `[t, x, y, yaw, v]` rows.
    pub poses: Vec<Vec<[f64; 5]>>,
    /// Per car: `[t, steer, speed]` rows.
    pub drives: Vec<Vec<[f64; 3]>>,
    pub events: Vec<ReplayEvent>,
    /// `[t, [[car, progress], ...]]`: the order of the cars over time.
    pub status: Vec<(f64, Vec<(String, f64)>)>,
    pub angle_min: f64,
    pub angle_increment: f64,
    /// Set when the log could not be read to its end.
    pub note: Option<String>,
    /// Per car: `[t, ranges]` (every second beam), served by `/replay/scan`.
    #[serde(skip)]
    pub scans: BTreeMap<String, Vec<(f64, Vec<f32>)>>,
    #[serde(skip)]
    pub map: Option<MapView>,
}

/// Reads `path`. Not an MCAP file: an error naming it; cut short: what
/// could be read, with a note.
pub fn load(path: &Path) -> Result<Replay> {
    let bytes = wire::log::read(path)?;
    if !wire::log::is_mcap(&bytes) {
        bail!(
            "{}: not an MCAP file (a race log is the race.mcap that paddock race writes)",
            path.display()
        );
    }
    let mut r = Replay::default();
    let mut per_car: BTreeMap<String, CarRows> = BTreeMap::new();
    let mut scan_geometry = None;
    let messages = match wire::log::messages(path, &bytes) {
        Ok(m) => m,
        Err(e) => bail!("{}: cannot read it as a race log: {e:#}", path.display()),
    };
    let mut read = 0usize;
    for m in messages {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                r.note = Some(format!(
                    "the log ends early ({e}): replaying its first {:.1} s; `paddock log repair {}` rewrites it",
                    r.duration,
                    path.display()
                ));
                break;
            }
        };
        read += 1;
        let t = m.log_time as f64 * 1e-9;
        let name = m.channel.topic.as_str();
        if name == topic::MAP {
            if let Ok(g) = OccupancyGrid::decode(&m.data) {
                r.map = MapView::from_grid(1, &r.track, &g).ok();
            }
            continue;
        }
        r.duration = r.duration.max(t);
        if name == topic::EVENTS {
            if let Ok(ev) = serde_json::from_slice::<RaceEvent>(&m.data) {
                r.event(ev);
            }
        } else if name == topic::STATUS {
            if let Ok(st) = serde_json::from_slice::<RaceStatus>(&m.data) {
                let order = st
                    .cars
                    .iter()
                    .map(|c| (c.car.clone(), c.progress))
                    .collect();
                r.status.push((st.time, order));
            }
        } else if let Some((car, leaf)) = topic::parse(name) {
            let (poses, drives) = per_car.entry(car.to_string()).or_default();
            match leaf {
                Leaf::Odom => {
                    if let Ok(o) = Odometry::decode(&m.data) {
                        let v = o.linear[0].hypot(o.linear[1]);
                        poses.push([t, o.position[0], o.position[1], o.yaw(), v]);
                    }
                }
                Leaf::Drive => {
                    if drives.last().is_none_or(|d| t - d[0] >= DRIVE_STEP_S) {
                        if let Ok(d) = AckermannDriveStamped::decode(&m.data) {
                            drives.push([t, d.steering_angle as f64, d.speed as f64]);
                        }
                    }
                }
                Leaf::Scan => {
                    let scans = r.scans.entry(car.to_string()).or_default();
                    if scans.last().is_none_or(|s| t - s.0 >= SCAN_STEP_S) {
                        if let Ok(s) = LaserScan::decode(&m.data) {
                            let d = crate::live::decimated(car, &s);
                            scan_geometry.get_or_insert((d.angle_min, d.angle_increment));
                            scans.push((t, d.ranges));
                        }
                    }
                }
            }
        }
    }
    if read == 0 {
        bail!("{}: an MCAP file with no message in it", path.display());
    }
    if let Some(m) = &mut r.map {
        m.track = r.track.clone();
    }
    (r.angle_min, r.angle_increment) = scan_geometry.unwrap_or((0.0, 0.0));
    for (car, (poses, drives)) in per_car {
        if poses.is_empty() {
            continue;
        }
        r.cars.push(car);
        r.poses.push(poses);
        r.drives.push(drives);
    }
    if r.cars.is_empty() {
        bail!("{}: no car's odometry in this log", path.display());
    }
    Ok(r)
}

impl Replay {
    fn event(&mut self, ev: RaceEvent) {
        if let RaceEvent::Start { race, track, .. } = &ev {
            (self.race, self.track) = (race.clone(), track.clone());
        }
        let kind = serde_json::to_value(&ev)
            .ok()
            .and_then(|v| v["event"].as_str().map(String::from))
            .unwrap_or_default();
        let lap_time = match &ev {
            RaceEvent::Lap { lap_time, .. } => Some(*lap_time),
            _ => None,
        };
        if let Some(text) = ticker_text(&ev) {
            self.events.push(ReplayEvent {
                time: ev.time(),
                kind,
                car: ev.car().map(String::from),
                lap_time,
                text,
            });
        }
    }

    /// The scans of one car as `[[t, ranges], ...]`.
    pub fn scans_of(&self, car: &str) -> &[(f64, Vec<f32>)] {
        self.scans.get(car).map_or(&[], |v| v.as_slice())
    }
}
