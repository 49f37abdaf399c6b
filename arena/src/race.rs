//! A race in-process: N cars on one track, stepped one tick at a time.
//!
//! Each [`Race::step`] takes one (steer, speed) command per car and, in this
//! order: advances every racing car's physics, detects collisions (footprint
//! against walls and against other cars; one event per contact, however long
//! it lasts) and applies the race's collision policy, updates progress and
//! laps, and scans every racing car's LiDAR from its new pose. Finished and
//! retired cars leave the track: they are no longer simulated, seen or hit.
//!
//! Under the `gym` rule walls are f1tenth_gym's instead: no footprint test;
//! each car's scan of the tick (walls and noise, before the other cars are
//! cast in) goes through the time-to-collision test of [`crate::ttc`], and a
//! car it fires on is stopped the way f1tenth_gym stops it (speed, yaw, yaw
//! rate and slip to 0) and may drive off. Car-to-car contacts are counted,
//! as f1tenth_gym flags them, and change nothing.

use crate::centerline::Projection;
use crate::collision::{footprint_hits_wall, footprints_overlap, Footprint};
use crate::gym_scan::GymScan;
use crate::lidar::{Lidar, LidarConfig, LidarModel};
use crate::scan_rng::ScanRng;
use crate::track::Track;
use crate::ttc::Ttc;
use crate::vehicle::{Integrator, State, Vehicle, VehicleParams};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// What happens to a car after a collision.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    Serialize,
    Deserialize,
    strum::EnumString,
    strum::Display,
    strum::VariantNames,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase")]
pub enum CollisionPolicy {
    /// Put back on the centerline at the nearest point behind the contact,
    /// heading along the track, at rest. In a car-to-car contact the car
    /// behind (less progress) is put back; the car ahead drives on.
    #[default]
    Respawn,
    /// Brought to rest where it is; it may drive on when commanded.
    Stop,
    /// Out of the race.
    Retire,
    /// f1tenth_gym's: the time-to-collision test on the scan, then speed,
    /// yaw, yaw rate and slip set to 0 (see [`crate::ttc`]); the car may
    /// drive off. Car-to-car contacts are counted only.
    Gym,
}

/// Race-wide settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RaceSettings {
    pub laps: u32,
    /// Sim seconds after which the race ends whatever the cars have done.
    pub time_limit: f64,
    pub dt: f64,
    pub integrator: Integrator,
    pub seed: u64,
    pub collision: CollisionPolicy,
    pub lidar: LidarConfig,
    /// Retire a car once it has driven this far (m) backwards along the
    /// centerline from the farthest point it reached (None: never).
    pub wrong_way_retire_m: Option<f64>,
}

/// Metres driven backwards from its farthest point after which a car is
/// going the wrong way (an [`Event::WrongWay`]; respawns move a car back
/// less than this).
pub const WRONG_WAY_M: f64 = 10.0;

impl Default for RaceSettings {
    fn default() -> Self {
        Self {
            laps: 3,
            time_limit: 600.0,
            dt: 0.01,
            integrator: Integrator::Rk4,
            seed: 0,
            collision: CollisionPolicy::Respawn,
            lidar: LidarConfig::default(),
            wrong_way_retire_m: None,
        }
    }
}

/// One car of a race.
#[derive(Debug, Clone, PartialEq)]
pub struct CarSpec {
    pub name: String,
    pub params: VehicleParams,
}

impl CarSpec {
    pub fn new(name: impl Into<String>) -> Self {
        Self {
            name: name.into(),
            params: VehicleParams::default(),
        }
    }
}

/// A drive command: target steering angle (rad) and speed (m/s).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Command {
    pub steer: f64,
    pub speed: f64,
}

/// What a car's odometry reports.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Odometry {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    /// Speed of the centre of gravity (m/s) and its body-frame components.
    pub v: f64,
    pub vx: f64,
    pub vy: f64,
    pub yaw_rate: f64,
    pub slip: f64,
    pub steer: f64,
}

impl Odometry {
    fn of(s: &State) -> Self {
        Self {
            x: s.x,
            y: s.y,
            yaw: s.yaw,
            v: s.v,
            vx: s.v * s.slip.cos(),
            vy: s.v * s.slip.sin(),
            yaw_rate: s.yaw_rate,
            slip: s.slip,
            steer: s.steer,
        }
    }
}

/// What a car collided with.
#[derive(Debug, Clone, PartialEq)]
pub enum Obstacle {
    Wall,
    Car(usize),
}

/// Something that happened to a car during a tick.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    Lap {
        car: usize,
        lap: u32,
        lap_time: f64,
        time: f64,
    },
    Collision {
        car: usize,
        with: Obstacle,
        x: f64,
        y: f64,
        time: f64,
    },
    Finish {
        car: usize,
        position: usize,
        total_time: f64,
        time: f64,
    },
    Retire {
        car: usize,
        reason: String,
        time: f64,
    },
    /// The car has driven [`WRONG_WAY_M`] backwards from the farthest
    /// point it reached (once, until it is back within a metre of it).
    WrongWay {
        car: usize,
        distance: f64,
        time: f64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CarStatus {
    Racing,
    Finished,
    Retired,
}

/// A car's result.
#[derive(Debug, Clone, PartialEq)]
pub struct CarResult {
    pub car: String,
    pub finished: bool,
    pub retired: bool,
    pub position: usize,
    pub laps: u32,
    pub lap_times: Vec<f64>,
    /// Time to finish, or the sim time the car stopped racing.
    pub total_time: f64,
    pub collisions: u32,
    /// Mean of |d steer / dt| of the commanded steering (rad/s).
    pub mean_abs_steer_rate: f64,
    /// |mean of the signed d steer / dt| (the paper's table figure, rad/s).
    pub abs_mean_steer_rate: f64,
    /// Distance covered along the centerline (m), from the start slot.
    pub progress: f64,
    pub rejected_commands: u32,
    /// Why the car retired (None if it did not).
    pub retire_reason: Option<String>,
    /// The farthest it drove backwards from its farthest point (m).
    pub wrong_way_m: f64,
    /// The longest time it stayed within [`STAY_RADIUS`] of one point
    /// (pinned against a wall, or stopped), and that point.
    pub longest_stay: Stay,
}

/// A stretch of time a car spent near one point.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Stay {
    pub seconds: f64,
    pub x: f64,
    pub y: f64,
    /// When it began (sim s).
    pub from: f64,
}

/// How far a car may move and still count as staying (m).
pub const STAY_RADIUS: f64 = 0.25;

struct CarRuntime {
    spec: CarSpec,
    vehicle: Vehicle,
    /// The car's LiDAR noise stream ([`crate::noise`]).
    rng: ScanRng,
    status: CarStatus,
    scan: Vec<f32>,
    proj: Projection,
    /// Signed distance along the centerline since the line (negative on the grid).
    progress: f64,
    start_progress: f64,
    /// The farthest progress reached, the largest backwards distance from
    /// it, and whether a wrong-way event is out for this time.
    best_progress: f64,
    wrong_way_m: f64,
    wrong_way: bool,
    /// The stay going on (its anchor point and start), the longest so far.
    stay: Stay,
    longest_stay: Stay,
    retire_reason: Option<String>,
    laps: u32,
    lap_start: f64,
    lap_times: Vec<f64>,
    end_time: Option<f64>,
    collisions: u32,
    /// In contact with a wall after the last tick (under `gym`: the
    /// time-to-collision test fired on its scan).
    wall_contact: bool,
    /// The `gym` rule's per-beam constants for this car's body.
    ttc: Option<Ttc>,
    last_cmd: Command,
    prev_steer: Option<f64>,
    rate_abs_sum: f64,
    rate_sum: f64,
    rate_n: u64,
    rejected: u32,
}

/// A race: the track, the cars and the clock.
pub struct Race {
    track: Arc<Track>,
    settings: RaceSettings,
    lidar: Lidar,
    cars: Vec<CarRuntime>,
    /// `car_contact[i * n + j]` while cars i and j overlap.
    car_contact: Vec<bool>,
    time: f64,
    ticks: u64,
    finish_order: usize,
    events: Vec<Event>,
    footprints: Vec<Footprint>,
    /// f1tenth_gym's scanner of the map, when the `gym` rule or the `gym`
    /// LiDAR model needs it, and the buffers a scan goes through.
    gym: Option<GymScan>,
    gym_ranges: Vec<f64>,
    noise: Vec<f32>,
    /// Threads the cars' exact scans are spread over ([`Race::set_scan_threads`]).
    scan_pool: Option<Arc<rayon::ThreadPool>>,
}

impl Race {
    /// Puts the cars on the start grid and takes the first scans.
    pub fn new(
        track: Arc<Track>,
        settings: RaceSettings,
        cars: Vec<CarSpec>,
    ) -> Result<Self, crate::LoadError> {
        let (length, width) = cars.iter().fold((0.0f64, 0.0f64), |(l, w), c| {
            (l.max(c.params.length), w.max(c.params.width))
        });
        let grid = track.start_grid(cars.len(), length, width)?;
        // A given start pose is taken as it is (f1tenth_gym_ros's reset: its
        // yaw unwrapped; the first step wraps it once, as f1tenth_gym does).
        let exact_pole = track.start.is_some();
        let lidar = Lidar::new(settings.lidar);
        let n = cars.len();
        let cars = cars
            .into_iter()
            .zip(grid)
            .enumerate()
            .map(|(i, (spec, slot))| {
                let proj = track.centerline.project(slot.x, slot.y);
                let progress = track.centerline.delta(0.0, proj.s);
                let ttc = (settings.collision == CollisionPolicy::Gym).then(|| {
                    Ttc::new(
                        settings.lidar.beams,
                        settings.lidar.angle_min(),
                        settings.lidar.angle_increment(),
                        &spec.params,
                    )
                });
                CarRuntime {
                    vehicle: Vehicle::new(
                        spec.params,
                        State::at_pose(
                            slot.x,
                            slot.y,
                            if exact_pole && i == 0 {
                                slot.yaw
                            } else {
                                slot.yaw.rem_euclid(2.0 * std::f64::consts::PI)
                            },
                        ),
                    ),
                    spec,
                    rng: ScanRng::seed_from_u64(
                        settings
                            .seed
                            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                            .wrapping_add(i as u64),
                    ),
                    status: CarStatus::Racing,
                    scan: Vec::new(),
                    proj,
                    progress,
                    start_progress: progress,
                    best_progress: progress,
                    wrong_way_m: 0.0,
                    wrong_way: false,
                    stay: Stay {
                        x: slot.x,
                        y: slot.y,
                        ..Stay::default()
                    },
                    longest_stay: Stay::default(),
                    retire_reason: None,
                    laps: 0,
                    lap_start: 0.0,
                    lap_times: Vec::new(),
                    end_time: None,
                    collisions: 0,
                    wall_contact: false,
                    ttc,
                    last_cmd: Command::default(),
                    prev_steer: None,
                    rate_abs_sum: 0.0,
                    rate_sum: 0.0,
                    rate_n: 0,
                    rejected: 0,
                }
            })
            .collect();
        let mut race = Self {
            track,
            settings,
            lidar,
            cars,
            car_contact: vec![false; n * n],
            time: 0.0,
            ticks: 0,
            finish_order: 0,
            events: Vec::new(),
            footprints: Vec::with_capacity(n),
            gym: None,
            gym_ranges: Vec::new(),
            noise: Vec::new(),
            scan_pool: None,
        };
        if race.settings.collision == CollisionPolicy::Gym
            || race.settings.lidar.model == LidarModel::Gym
        {
            race.gym = Some(GymScan::new(&race.track.map));
        }
        race.scan_all();
        Ok(race)
    }

    pub fn track(&self) -> &Track {
        &self.track
    }
    pub fn settings(&self) -> &RaceSettings {
        &self.settings
    }
    pub fn time(&self) -> f64 {
        self.time
    }
    pub fn ticks(&self) -> u64 {
        self.ticks
    }
    pub fn car_count(&self) -> usize {
        self.cars.len()
    }
    pub fn car_name(&self, car: usize) -> &str {
        &self.cars[car].spec.name
    }
    pub fn status(&self, car: usize) -> CarStatus {
        self.cars[car].status
    }
    /// The latest scan of a car (from its pose after the last tick).
    pub fn scan(&self, car: usize) -> &[f32] {
        &self.cars[car].scan
    }
    pub fn odometry(&self, car: usize) -> Odometry {
        Odometry::of(&self.cars[car].vehicle.state)
    }
    pub fn state(&self, car: usize) -> State {
        self.cars[car].vehicle.state
    }
    /// Whether the car was in contact with a wall after the last tick
    /// (under `gym`: the time-to-collision test fired on its scan).
    pub fn in_collision(&self, car: usize) -> bool {
        self.cars[car].wall_contact
    }
    /// The command in force for a car (the last valid one, clamped).
    pub fn command(&self, car: usize) -> Command {
        self.cars[car].last_cmd
    }
    pub fn laps(&self, car: usize) -> u32 {
        self.cars[car].laps
    }
    /// Signed distance along the centerline since the start line.
    pub fn progress(&self, car: usize) -> f64 {
        self.cars[car].progress
    }
    /// Index of the centerline segment nearest the car (a search hint).
    pub fn segment(&self, car: usize) -> usize {
        self.cars[car].proj.segment
    }
    /// Whether every car has finished or retired, or the time limit is reached.
    pub fn is_over(&self) -> bool {
        self.time >= self.settings.time_limit - 1e-9
            || self.cars.iter().all(|c| c.status != CarStatus::Racing)
    }

    /// Takes a car out of the race (for example when its agent is gone).
    pub fn retire(&mut self, car: usize, reason: &str) {
        if self.cars[car].status == CarStatus::Racing {
            self.cars[car].status = CarStatus::Retired;
            self.cars[car].end_time = Some(self.time);
            self.cars[car].retire_reason = Some(reason.to_string());
            self.events.push(Event::Retire {
                car,
                reason: reason.to_string(),
                time: self.time,
            });
        }
    }

    /// Counts a command the caller refused (undecodable, non-finite, ...).
    pub fn count_rejected(&mut self, car: usize) {
        self.cars[car].rejected += 1;
    }

    /// Advances the race one tick. `commands[i]` drives car i; a non-finite
    /// command is rejected (counted) and the car keeps its previous one.
    /// Returns the events of this tick.
    pub fn step(&mut self, commands: &[Command]) -> Vec<Event> {
        assert_eq!(commands.len(), self.cars.len(), "one command per car");
        let dt = self.settings.dt;
        for (car, cmd) in self.cars.iter_mut().zip(commands) {
            if car.status != CarStatus::Racing {
                continue;
            }
            let cmd = if cmd.steer.is_finite() && cmd.speed.is_finite() {
                let p = &car.spec.params;
                Command {
                    steer: cmd.steer.clamp(p.s_min, p.s_max),
                    speed: cmd.speed.clamp(p.v_min, p.v_max),
                }
            } else {
                car.rejected += 1;
                car.last_cmd
            };
            car.last_cmd = cmd;
            if let Some(prev) = car.prev_steer {
                let rate = (cmd.steer - prev) / dt;
                car.rate_abs_sum += rate.abs();
                car.rate_sum += rate;
                car.rate_n += 1;
            }
            car.prev_steer = Some(cmd.steer);
            car.vehicle
                .step(cmd.steer, cmd.speed, dt, self.settings.integrator);
        }
        self.ticks += 1;
        self.time = self.ticks as f64 * dt;
        for i in 0..self.cars.len() {
            let st = self.cars[i].vehicle.state;
            if self.cars[i].status == CarStatus::Racing
                && ![st.x, st.y, st.v, st.yaw, st.yaw_rate, st.slip]
                    .iter()
                    .all(|v| v.is_finite())
            {
                self.retire(i, "vehicle state diverged (non-finite)");
            }
        }
        self.update_progress();
        self.check_wrong_way();
        self.track_stays();
        self.collide();
        self.count_laps();
        if self.time >= self.settings.time_limit - 1e-9 {
            for c in self
                .cars
                .iter_mut()
                .filter(|c| c.status == CarStatus::Racing)
            {
                c.end_time = Some(self.time);
            }
        }
        self.scan_all();
        std::mem::take(&mut self.events)
    }

    fn update_progress(&mut self) {
        let cl = &self.track.centerline;
        for car in self
            .cars
            .iter_mut()
            .filter(|c| c.status == CarStatus::Racing)
        {
            let s = car.vehicle.state;
            let proj = cl.project_near(s.x, s.y, car.proj.segment, 8, 3.0);
            car.progress += cl.delta(car.proj.s, proj.s);
            car.proj = proj;
        }
    }

    /// Each racing car's stay near one point: a new one starts when it
    /// moves more than [`STAY_RADIUS`] from the current one's anchor.
    fn track_stays(&mut self) {
        let now = self.time;
        for car in self
            .cars
            .iter_mut()
            .filter(|c| c.status == CarStatus::Racing)
        {
            let s = car.vehicle.state;
            if (s.x - car.stay.x).hypot(s.y - car.stay.y) > STAY_RADIUS {
                car.stay = Stay {
                    seconds: 0.0,
                    x: s.x,
                    y: s.y,
                    from: now,
                };
            }
            car.stay.seconds = now - car.stay.from;
            if car.stay.seconds > car.longest_stay.seconds {
                car.longest_stay = car.stay;
            }
        }
    }

    /// Wrong-way events, and the retirement rule when set.
    fn check_wrong_way(&mut self) {
        for i in 0..self.cars.len() {
            let car = &mut self.cars[i];
            if car.status != CarStatus::Racing {
                continue;
            }
            car.best_progress = car.best_progress.max(car.progress);
            let back = car.best_progress - car.progress;
            car.wrong_way_m = car.wrong_way_m.max(back);
            if back >= WRONG_WAY_M && !car.wrong_way {
                car.wrong_way = true;
                self.events.push(Event::WrongWay {
                    car: i,
                    distance: back,
                    time: self.time,
                });
            } else if back < 1.0 {
                car.wrong_way = false;
            }
            if self.settings.wrong_way_retire_m.is_some_and(|m| back >= m) {
                self.retire(i, &format!("wrong way ({back:.0} m backwards)"));
            }
        }
    }

    /// Car `i`'s outline at its pose.
    pub fn footprint(&self, i: usize) -> Footprint {
        let c = &self.cars[i];
        let s = c.vehicle.state;
        Footprint {
            x: s.x,
            y: s.y,
            yaw: s.yaw,
            length: c.spec.params.length,
            width: c.spec.params.width,
        }
    }

    fn collide(&mut self) {
        let n = self.cars.len();
        let policy = self.settings.collision;
        // Walls (under `gym`, on the scan: see `scan_all`).
        for i in 0..n {
            if self.cars[i].status != CarStatus::Racing || policy == CollisionPolicy::Gym {
                continue;
            }
            let fp = self.footprint(i);
            let hit = footprint_hits_wall(&self.track.map, fp.x, fp.y, fp.yaw, fp.length, fp.width);
            if hit && !self.cars[i].wall_contact {
                self.cars[i].collisions += 1;
                self.events.push(Event::Collision {
                    car: i,
                    with: Obstacle::Wall,
                    x: fp.x,
                    y: fp.y,
                    time: self.time,
                });
                self.cars[i].wall_contact = true;
                self.respond(i);
            } else if !hit {
                self.cars[i].wall_contact = false;
            }
        }
        // Other cars.
        for i in 0..n {
            for j in i + 1..n {
                let racing = self.cars[i].status == CarStatus::Racing
                    && self.cars[j].status == CarStatus::Racing;
                let touching = racing && footprints_overlap(&self.footprint(i), &self.footprint(j));
                let was = self.car_contact[i * n + j];
                self.car_contact[i * n + j] = touching;
                if !touching || was {
                    continue;
                }
                for (a, b) in [(i, j), (j, i)] {
                    let fp = self.footprint(a);
                    self.cars[a].collisions += 1;
                    self.events.push(Event::Collision {
                        car: a,
                        with: Obstacle::Car(b),
                        x: fp.x,
                        y: fp.y,
                        time: self.time,
                    });
                }
                match policy {
                    // f1tenth_gym flags car-to-car contacts and changes nothing.
                    CollisionPolicy::Gym => {}
                    CollisionPolicy::Respawn => {
                        let behind = if self.cars[i].progress < self.cars[j].progress {
                            i
                        } else {
                            j
                        };
                        self.respawn(behind);
                        self.car_contact[i * n + j] = false;
                    }
                    _ => {
                        self.respond(i);
                        self.respond(j);
                    }
                }
            }
        }
    }

    fn respond(&mut self, i: usize) {
        match self.settings.collision {
            CollisionPolicy::Respawn => self.respawn(i),
            CollisionPolicy::Stop => {
                let st = &mut self.cars[i].vehicle.state;
                st.v = 0.0;
                st.yaw_rate = 0.0;
                st.slip = 0.0;
            }
            CollisionPolicy::Retire => self.retire(i, "collision"),
            CollisionPolicy::Gym => self.cars[i].vehicle.stop_as_f1tenth_gym(),
        }
    }

    /// Puts car i at rest on the centerline at the nearest point behind it
    /// whose footprint is clear of walls and other cars.
    fn respawn(&mut self, i: usize) {
        let cl = &self.track.centerline;
        let st = self.cars[i].vehicle.state;
        let proj = cl.project_near(st.x, st.y, self.cars[i].proj.segment, 8, 3.0);
        let fp = self.footprint(i);
        // Nearest centerline vertex at or behind the contact, then further
        // back in 0.25 m steps until the footprint is clear.
        let mut s = cl.wrap(proj.s - 0.05);
        for _ in 0..400 {
            let (x, y, yaw, _) = cl.sample(s);
            let cand = Footprint { x, y, yaw, ..fp };
            let clear_wall = !footprint_hits_wall(&self.track.map, x, y, yaw, fp.length, fp.width);
            let clear_cars = (0..self.cars.len())
                .filter(|&j| j != i && self.cars[j].status == CarStatus::Racing)
                .all(|j| !footprints_overlap(&cand, &self.footprint(j)));
            if clear_wall && clear_cars {
                let car = &mut self.cars[i];
                car.vehicle.reset(State::at_pose(
                    x,
                    y,
                    yaw.rem_euclid(2.0 * std::f64::consts::PI),
                ));
                let new_proj = cl.project_near(x, y, proj.segment, 8, 3.0);
                car.progress += cl.delta(car.proj.s, new_proj.s);
                car.proj = new_proj;
                car.wall_contact = false;
                return;
            }
            s = cl.wrap(s - 0.25);
        }
        // Nowhere clear within 100 m: the car cannot go on.
        self.retire(i, "no clear respawn point");
    }

    fn count_laps(&mut self) {
        let length = self.track.centerline.length();
        let target = self.settings.laps;
        for i in 0..self.cars.len() {
            let car = &mut self.cars[i];
            if car.status != CarStatus::Racing {
                continue;
            }
            // A lap counts when the car's net progress passes the next
            // multiple of the loop length: crossing the line forwards after
            // covering the loop. Backing over the line lowers progress, and a
            // lap once counted is never counted again.
            while car.progress >= (car.laps + 1) as f64 * length {
                car.laps += 1;
                let lap_time = self.time - car.lap_start;
                car.lap_start = self.time;
                car.lap_times.push(lap_time);
                self.events.push(Event::Lap {
                    car: i,
                    lap: car.laps,
                    lap_time,
                    time: self.time,
                });
                if car.laps >= target {
                    car.status = CarStatus::Finished;
                    car.end_time = Some(self.time);
                    self.finish_order += 1;
                    self.events.push(Event::Finish {
                        car: i,
                        position: self.finish_order,
                        total_time: self.time,
                        time: self.time,
                    });
                    break;
                }
            }
        }
    }

    /// Spreads the cars' exact scans (walls, noise, other cars) over
    /// `threads` threads: the stepping thread, which scans its share
    /// itself, and `threads - 1` of a pool of the race's own; 1 (the
    /// default): the stepping thread alone. Each car draws from its own
    /// generator, so the scans are the same whatever the count. The `gym`
    /// rule and LiDAR model scan on the stepping thread. (On the 2-vCPU
    /// machines Paddock is measured on, two busy threads run 1.4x to 1.65x
    /// one, not 2x, docs/arena.md: `bench sim --cars 4 --threads 2` holds
    /// about 6,500 to 8,000 steps/s where one thread gives 6,500 to 12,900
    /// as the host's speed moves; the stepping thread sleeping while a pool
    /// of two scanned, as before, measured the same, 7,000 to 7,700.)
    pub fn set_scan_threads(&mut self, threads: usize) -> Result<(), String> {
        self.scan_pool = if threads > 1 {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads - 1)
                .thread_name(|i| format!("paddock-scan-{i}"))
                .build()
                .map_err(|e| format!("starting {threads} scan threads: {e}"))?;
            Some(Arc::new(pool))
        } else {
            None
        };
        Ok(())
    }

    fn scan_all(&mut self) {
        self.footprints.clear();
        for i in 0..self.cars.len() {
            if self.cars[i].status == CarStatus::Racing {
                let fp = self.footprint(i);
                self.footprints.push(fp);
            }
        }
        if let (Some(pool), None) = (&self.scan_pool, &self.gym) {
            if self.footprints.len() > 1 {
                let (lidar, map, footprints) = (&self.lidar, &self.track.map, &self.footprints);
                let mut racing: Vec<(usize, &mut CarRuntime)> = self
                    .cars
                    .iter_mut()
                    .filter(|c| c.status == CarStatus::Racing)
                    .enumerate()
                    .collect();
                let scan = move |k: usize, car: &mut CarRuntime| {
                    let s = car.vehicle.state;
                    let pose = [s.x, s.y, s.yaw];
                    lidar.scan_walls(map, pose, &mut car.rng, &mut car.scan);
                    lidar.add_cars_but(pose, footprints, k, &mut car.scan);
                };
                // The stepping thread scans its share itself while the
                // pool's threads take the rest.
                let threads = pool.current_num_threads() + 1;
                let own = racing.len().div_ceil(threads);
                pool.in_place_scope(|scope| {
                    for (k, car) in racing.drain(own..) {
                        scope.spawn(move |_| scan(k, car));
                    }
                    for (k, car) in racing {
                        scan(k, car);
                    }
                });
                return;
            }
        }
        let mut racing_index = 0;
        for i in 0..self.cars.len() {
            let car = &mut self.cars[i];
            if car.status != CarStatus::Racing {
                continue;
            }
            let s = car.vehicle.state;
            let pose = [s.x, s.y, s.yaw];
            let cfg = &self.lidar.config;
            let Some(gym) = &self.gym else {
                self.lidar
                    .scan_walls(&self.track.map, pose, &mut car.rng, &mut car.scan);
                self.lidar
                    .add_cars_but(pose, &self.footprints, racing_index, &mut car.scan);
                racing_index += 1;
                continue;
            };
            // f1tenth_gym's scan of the walls, one noise sample a beam for it
            // and for the scan the agent gets (the same draws as the exact
            // path makes), then its collision test on it.
            gym.scan(
                pose,
                cfg.beams,
                cfg.fov,
                cfg.max_range,
                &mut self.gym_ranges,
            );
            self.lidar.draw_noise(&mut car.rng, &mut self.noise);
            let max_range = cfg.max_range as f32;
            match cfg.model {
                LidarModel::Gym => {
                    car.scan.clear();
                    car.scan.extend(self.gym_ranges.iter().map(|&r| r as f32));
                }
                LidarModel::Exact => self.lidar.cast_walls(&self.track.map, pose, &mut car.scan),
            }
            for (k, e) in self.noise.iter().enumerate() {
                car.scan[k] = (car.scan[k] + e).clamp(0.0, max_range);
                self.gym_ranges[k] += *e as f64;
            }
            if let Some(ttc) = &car.ttc {
                let hit = ttc.collides(&self.gym_ranges, s.v);
                if hit && !car.wall_contact {
                    car.collisions += 1;
                    self.events.push(Event::Collision {
                        car: i,
                        with: Obstacle::Wall,
                        x: s.x,
                        y: s.y,
                        time: self.time,
                    });
                }
                if hit {
                    car.vehicle.stop_as_f1tenth_gym();
                }
                car.wall_contact = hit;
            }
            self.lidar
                .add_cars_but(pose, &self.footprints, racing_index, &mut car.scan);
            racing_index += 1;
        }
    }

    /// Car indices from first to last: finished cars by finishing order, then
    /// racing cars by progress, then retired cars by progress.
    pub fn standings(&self) -> Vec<usize> {
        let mut idx: Vec<usize> = (0..self.cars.len()).collect();
        let key = |i: usize| {
            let c = &self.cars[i];
            let class = match c.status {
                CarStatus::Finished => 0,
                CarStatus::Racing => 1,
                CarStatus::Retired => 2,
            };
            (class, c.end_time.unwrap_or(f64::INFINITY), -c.progress)
        };
        idx.sort_by(|&a, &b| {
            let (ka, kb) = (key(a), key(b));
            ka.0.cmp(&kb.0)
                .then(if ka.0 == 0 {
                    ka.1.total_cmp(&kb.1)
                } else {
                    std::cmp::Ordering::Equal
                })
                .then(ka.2.total_cmp(&kb.2))
                .then(a.cmp(&b))
        });
        idx
    }

    /// Per-car results, in car order.
    pub fn results(&self) -> Vec<CarResult> {
        let standings = self.standings();
        self.cars
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let n = c.rate_n.max(1) as f64;
                CarResult {
                    car: c.spec.name.clone(),
                    finished: c.status == CarStatus::Finished,
                    retired: c.status == CarStatus::Retired,
                    position: standings.iter().position(|&k| k == i).unwrap_or(i) + 1,
                    laps: c.laps,
                    lap_times: c.lap_times.clone(),
                    total_time: c.end_time.unwrap_or(self.time),
                    collisions: c.collisions,
                    mean_abs_steer_rate: c.rate_abs_sum / n,
                    abs_mean_steer_rate: (c.rate_sum / n).abs(),
                    progress: c.progress - c.start_progress,
                    rejected_commands: c.rejected,
                    retire_reason: c.retire_reason.clone(),
                    wrong_way_m: c.wrong_way_m,
                    longest_stay: c.longest_stay,
                }
            })
            .collect()
    }
}
