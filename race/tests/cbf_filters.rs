//! The footprint filter on a scan the simulator records: FTG drives
//! icra2025 (0.9 to 1.2 m wide) from (0, 0, 0) for a while, then a command
//! that turns hard into the wall is held for 0.5 s of simulated driving.
//! Unfiltered, the car hits the wall; filtered every tick (the scan of that
//! tick, the command it is given, what the car was sent last), it does not.

use agents::cbf::{Cbf, CbfConfig, CbfFilter};
use agents::ftg::{Ftg, SpeedConfig};
use arena::{CarSpec, CollisionPolicy, Command, LidarConfig, Race, RaceSettings};
use std::sync::Arc;

const TICKS_PER_S: usize = 100;

/// A race on icra2025 after `seconds` of FTG from (0, 0, 0), no noise.
fn recorded(seconds: f64) -> Race {
    let track = arena::builtin::resolve_track_at("icra2025", Some([0.0, 0.0, 0.0])).unwrap();
    let settings = RaceSettings {
        laps: u32::MAX,
        time_limit: f64::MAX,
        collision: CollisionPolicy::Stop,
        lidar: LidarConfig {
            noise_std: 0.0,
            ..LidarConfig::default()
        },
        ..RaceSettings::default()
    };
    let mut race = Race::new(Arc::new(track), settings, vec![CarSpec::new("car")]).unwrap();
    let mut ftg = Ftg::new(Default::default());
    for _ in 0..(seconds * TICKS_PER_S as f64).round() as usize {
        let d = ftg.compute(race.scan(0)).drive();
        race.step(&[Command {
            steer: d.steer,
            speed: d.speed,
        }]);
        assert!(!race.in_collision(0), "FTG itself touched a wall");
    }
    race
}

/// Drives 0.5 s from `race`, each tick's command from `command(race)`;
/// the tick of the first wall contact.
fn drive(mut race: Race, mut command: impl FnMut(&Race) -> Command) -> Option<usize> {
    (0..TICKS_PER_S / 2).find(|_| {
        let c = command(&race);
        race.step(&[c]);
        race.in_collision(0)
    })
}

#[test]
fn the_footprint_filter_keeps_a_car_off_the_wall_that_the_raw_command_hits() {
    let lidar = LidarConfig::default();
    let (a0, inc) = (lidar.angle_min() as f32, lidar.angle_increment() as f32);
    let speed = SpeedConfig::default();
    // 3 s in: on the south straight at speed, walls ~0.5 m either side.
    let at = 3.0;
    let start = recorded(at);
    let v0 = start.odometry(0).vx;
    assert!(v0 > 3.0, "the car is at speed ({v0} m/s)");
    let raw = 0.6; // hard left
    let raw_command = Command {
        steer: raw,
        speed: speed.speed(raw),
    };
    let unfiltered = drive(recorded(at), |_| raw_command);
    let hit = unfiltered.expect("held, the raw command hits the wall within 0.5 s");

    let mut cbf = Cbf::new(CbfConfig {
        filter: CbfFilter::Footprint,
        ..CbfConfig::default()
    });
    cbf.speed = speed;
    cbf.sent(start.command(0).steer);
    let mut changed_first = None;
    let filtered = drive(recorded(at), |race| {
        let v = race.odometry(0).vx;
        let f = cbf.filter(race.scan(0), a0, inc, v, raw);
        changed_first.get_or_insert(f.changed);
        cbf.sent(f.steer);
        Command {
            steer: f.steer,
            speed: speed.speed(f.steer),
        }
    });
    assert_eq!(
        filtered, None,
        "filtered, the car touched the wall (unfiltered: tick {hit})"
    );
    assert!(cbf.changed > 0 && cbf.ticks == (TICKS_PER_S / 2) as u64);
    eprintln!(
        "from {v0:.2} m/s: raw {raw} held hits the wall at tick {hit}; filtered: no contact in 0.5 s, {} of {} commands changed (the first: {:?})",
        cbf.changed, cbf.ticks, changed_first
    );
}
