//! The simulator's state as the protocol's messages: each car's odometry
//! and scan as ROS 2 messages, the simulator's events as [`RaceEvent`]s,
//! and drive commands as the simulator's commands.

use arena::race::Obstacle;
use arena::{Command, Event, LidarConfig, Race};
use wire::json::RaceEvent;
use wire::{Drive, Header, LaserScan, Odometry, Time};

/// Car `i`'s odometry message at `stamp` (frame `map`, child the car's name).
pub fn odom_message(race: &Race, i: usize, stamp: Time) -> Odometry {
    let od = race.odometry(i);
    Odometry {
        header: Header {
            stamp,
            frame_id: "map".into(),
        },
        child_frame_id: race.car_name(i).to_string(),
        position: [od.x, od.y, 0.0],
        orientation: Odometry::quaternion_from_yaw(od.yaw),
        linear: [od.vx, od.vy, 0.0],
        angular: [0.0, 0.0, od.yaw_rate],
        ..Default::default()
    }
}

/// Car `i`'s latest scan as a LaserScan at `stamp` (frame `<car>/laser`).
pub fn scan_message(
    race: &Race,
    lidar: &LidarConfig,
    i: usize,
    stamp: Time,
    dt_ns: u64,
) -> LaserScan {
    LaserScan {
        header: Header {
            stamp,
            frame_id: format!("{}/laser", race.car_name(i)),
        },
        angle_min: lidar.angle_min() as f32,
        angle_max: (lidar.angle_min() + lidar.fov) as f32,
        angle_increment: lidar.angle_increment() as f32,
        time_increment: 0.0,
        scan_time: (dt_ns as f64 * 1e-9) as f32,
        range_min: 0.0,
        range_max: lidar.max_range as f32,
        ranges: race.scan(i).to_vec(),
        intensities: Vec::new(),
    }
}

/// A simulator event with the cars named.
pub fn race_event(ev: &Event, names: &[String]) -> RaceEvent {
    match ev {
        Event::Lap {
            car,
            lap,
            lap_time,
            time,
        } => RaceEvent::Lap {
            car: names[*car].clone(),
            lap: *lap,
            lap_time: *lap_time,
            time: *time,
        },
        Event::Collision {
            car,
            with,
            x,
            y,
            time,
        } => RaceEvent::Collision {
            car: names[*car].clone(),
            with: match with {
                Obstacle::Wall => "wall".into(),
                Obstacle::Car(j) => names[*j].clone(),
            },
            x: *x,
            y: *y,
            time: *time,
        },
        Event::Finish {
            car,
            position,
            total_time,
            time,
        } => RaceEvent::Finish {
            car: names[*car].clone(),
            position: *position,
            total_time: *total_time,
            time: *time,
        },
        Event::Retire { car, reason, time } => RaceEvent::Retire {
            car: names[*car].clone(),
            reason: reason.clone(),
            time: *time,
        },
        Event::WrongWay {
            car,
            distance,
            time,
        } => RaceEvent::WrongWay {
            car: names[*car].clone(),
            distance: *distance,
            time: *time,
        },
    }
}

/// A drive command as the simulator takes it.
pub fn command(d: Drive) -> Command {
    Command {
        steer: d.steer,
        speed: d.speed,
    }
}
