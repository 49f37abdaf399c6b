//! What every tick of a race does, whoever drives the cars: the arena
//! process (agents over Zenoh) and `paddock collect` (FTG in-process) share
//! it.
//!
//! A tick: for each racing car, its odometry then its scan at the tick's
//! stamp (tick x dt, exact nanoseconds), logged at the log's rates; the cars' commands (the
//! caller gets them), their drive messages logged; one physics step; the
//! step's events named, logged, and handed back as JSON for publishing.

use crate::config::RaceConfig;
use crate::log::RaceLog;
use crate::messages::{odom_message, race_event, scan_message};
use anyhow::Result;
use arena::race::CarStatus;
use arena::{Command, Event, Race, Track};
use std::sync::Arc;
use wire::{LaserScan, Time};

/// The rate of `/tf` and `/footprints` in a race log (sim time): enough
/// for a 3D panel to place each scan and outline each car; a tournament's
/// logs stay small (issue 13's budget).
pub const PLACE_HZ: f64 = 10.0;

/// A race's simulator, its names and its log.
pub struct Sim {
    pub race: Race,
    pub names: Vec<String>,
    pub track: Arc<Track>,
    lidar: arena::LidarConfig,
    dt_ns: u64,
    log: RaceLog,
    /// Ticks between logged scans, and between logged odometry.
    log_every: (u64, u64),
    /// Ticks between logged `/tf` and `/footprints` ([`PLACE_HZ`], even in
    /// a full log: a 3D panel needs no more); None: not logged.
    place_every: Option<u64>,
}

/// One car's observation of a tick, encoded.
pub struct Observed {
    pub odom: Vec<u8>,
    pub scan: LaserScan,
    pub scan_cdr: Vec<u8>,
}

impl Sim {
    /// The cars on the start grid; the map is logged.
    pub fn new(cfg: &RaceConfig, track: Arc<Track>, mut log: RaceLog) -> Result<Self> {
        let race = Race::new(track.clone(), cfg.settings(), cfg.car_specs()?)?;
        log.map(&track)?;
        Ok(Self {
            names: cfg.cars.iter().map(|c| c.name.clone()).collect(),
            race,
            track,
            lidar: cfg.lidar,
            dt_ns: cfg.dt_ns(),
            log,
            log_every: cfg.log.every(cfg.rate_hz),
            place_every: Some(((cfg.rate_hz / PLACE_HZ).round() as u64).max(1)),
        })
    }

    pub fn cars(&self) -> usize {
        self.names.len()
    }

    pub fn racing(&self, i: usize) -> bool {
        self.race.status(i) == CarStatus::Racing
    }

    /// No `/tf` or `/footprints` in the log (a dataset, not a race to watch).
    pub fn without_places(mut self) -> Self {
        self.place_every = None;
        self
    }

    /// This tick's stamp.
    pub fn stamp(&self) -> Time {
        Time::from_tick(self.race.ticks(), self.dt_ns)
    }

    pub fn dt_ns(&self) -> u64 {
        self.dt_ns
    }

    /// Car `i`'s odometry and scan at this tick, logged at the log's rates.
    pub fn observe(&mut self, i: usize) -> Result<Observed> {
        let stamp = self.stamp();
        let t_ns = stamp.as_nanos();
        let tick = self.race.ticks();
        let odom = odom_message(&self.race, i, stamp).encode();
        if tick.is_multiple_of(self.log_every.1) {
            self.log.odom(&self.names[i], t_ns, &odom)?;
        }
        if self.place_every.is_some_and(|n| tick.is_multiple_of(n)) {
            let f = self.race.footprint(i);
            let place = wire::scene::CarPlace {
                car: &self.names[i],
                index: i,
                x: f.x,
                y: f.y,
                yaw: f.yaw,
                length: f.length,
                width: f.width,
            };
            self.log.place(stamp, &place, self.lidar.mount_offset)?;
        }
        let scan = scan_message(&self.race, &self.lidar, i, stamp, self.dt_ns);
        let scan_cdr = scan.encode();
        if tick.is_multiple_of(self.log_every.0) {
            self.log.scan(&self.names[i], t_ns, &scan_cdr)?;
        }
        Ok(Observed {
            odom,
            scan,
            scan_cdr,
        })
    }

    /// Logs car `i`'s drive message (its CDR) at this tick.
    pub fn log_drive(&mut self, i: usize, cdr: &[u8]) -> Result<()> {
        let t_ns = self.stamp().as_nanos();
        self.log.drive(&self.names[i], t_ns, cdr)
    }

    /// Logs a status sample at this tick.
    pub fn log_status(&mut self, json: &[u8]) -> Result<()> {
        let t_ns = self.stamp().as_nanos();
        self.log.status(t_ns, json)
    }

    /// Logs an event's JSON at this tick.
    pub fn log_event(&mut self, json: &[u8]) -> Result<()> {
        let t_ns = self.stamp().as_nanos();
        self.log.event(t_ns, json)
    }

    /// Takes a car out (its agent left, never came, ...); the event is
    /// among the next step's.
    pub fn retire(&mut self, i: usize, reason: &str) {
        self.race.retire(i, reason);
    }

    /// One physics step with these commands; each event with its JSON,
    /// logged at the tick's stamp.
    pub fn step(&mut self, commands: &[Command]) -> Result<Vec<(Event, String)>> {
        let t_ns = self.stamp().as_nanos();
        let events = self.race.step(commands);
        let mut out = Vec::with_capacity(events.len());
        for ev in events {
            let json = serde_json::to_string(&race_event(&ev, &self.names))?;
            self.log.event(t_ns, json.as_bytes())?;
            out.push((ev, json));
        }
        Ok(out)
    }

    /// Finishes the log.
    pub fn finish(self) -> Result<Race> {
        self.log.finish()?;
        Ok(self.race)
    }
}
