//! Collisions as f1tenth_gym counts them (`../shared/reference/
//! f1tenth_gym_collisions.json`: 48 rollouts on the six shared tracks, each
//! driving into a wall): a race under the `gym` rule, started exactly at the
//! rollout's start, stepped by its commands. The first colliding step must be
//! within 2 steps of f1tenth_gym's in at least 90 % of the rollouts, and
//! every position before it within 1e-6 m.

mod common;

use arena::{CarSpec, CollisionPolicy, Command, LidarConfig, Race, RaceSettings, Track};
use serde_json::Value;
use std::sync::Arc;

/// One rollout compared: (track, f1tenth_gym's first colliding step, ours,
/// the worst position error before the earlier of them).
fn compare(shared: &std::path::Path, r: &Value) -> (String, usize, Option<usize>, f64) {
    let track = r["track"].as_str().unwrap().to_string();
    let start: [f64; 3] = serde_json::from_value(r["start"].clone()).unwrap();
    let commands: Vec<[f64; 2]> = serde_json::from_value(r["commands"].clone()).unwrap();
    let states: Vec<[f64; 7]> = serde_json::from_value(r["states"].clone()).unwrap();
    let flags: Vec<u8> = serde_json::from_value(r["collisions"].clone()).unwrap();
    assert!(!commands.is_empty() && commands.len() == states.len() && states.len() == flags.len());
    let theirs = flags
        .iter()
        .position(|&c| c == 1)
        .expect("every reference rollout hits a wall");
    let map = shared.join(format!("tracks/{track}/{track}_map.yaml"));
    let t = Track::load_at(&map, Some(start)).unwrap();
    let settings = RaceSettings {
        laps: u32::MAX,
        time_limit: f64::MAX,
        collision: CollisionPolicy::Gym,
        lidar: LidarConfig {
            noise_std: 0.0,
            ..LidarConfig::default()
        },
        ..RaceSettings::default()
    };
    let mut race = Race::new(Arc::new(t), settings, vec![CarSpec::new("car")]).unwrap();
    let first = race.state(0);
    assert_eq!(
        [first.x, first.y, first.yaw],
        start,
        "{track}: the exact start"
    );
    let mut ours = None;
    let mut worst: f64 = 0.0;
    for (k, (c, want)) in commands.iter().zip(&states).enumerate() {
        race.step(&[Command {
            steer: c[0],
            speed: c[1],
        }]);
        if k < theirs && ours.is_none() {
            let s = race.state(0);
            worst = worst.max((s.x - want[0]).hypot(s.y - want[1]));
        }
        if race.in_collision(0) && ours.is_none() {
            ours = Some(k);
        }
        if ours.is_some() && k >= theirs {
            break;
        }
    }
    (track, theirs, ours, worst)
}

#[test]
fn first_collisions_match_f1tenth_gym_on_the_six_shared_tracks() {
    let Some(shared) = common::shared() else {
        return;
    };
    let Some(file) = testkit::shared("reference/f1tenth_gym_collisions.json") else {
        return;
    };
    let reference: Value = serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap();
    let rollouts = reference["rollouts"].as_array().unwrap();
    assert_eq!(rollouts.len(), 48);
    let results: Vec<_> = rollouts.iter().map(|r| compare(&shared, r)).collect();
    let tracks: std::collections::BTreeSet<&str> = results.iter().map(|r| r.0.as_str()).collect();
    assert_eq!(tracks.len(), 6, "{tracks:?}");
    let mut within = 0;
    let mut worst_step = 0i64;
    let mut worst_position: f64 = 0.0;
    for (track, theirs, ours, position) in &results {
        let off = ours.map_or(i64::MAX, |o| o as i64 - *theirs as i64);
        eprintln!(
            "{track}: f1tenth_gym's first collision at step {theirs}, ours {ours:?} ({off:+}), positions before it within {position:.1e} m"
        );
        within += usize::from(off.abs() <= 2);
        if off.abs() > worst_step.abs() {
            worst_step = off;
        }
        worst_position = worst_position.max(*position);
    }
    let share = within as f64 / results.len() as f64;
    eprintln!(
        "first collision within 2 steps of f1tenth_gym's in {within} of {} rollouts ({:.1} %); worst {worst_step:+} steps; positions before it within {worst_position:.1e} m",
        results.len(),
        share * 100.0
    );
    assert!(
        worst_position <= 1e-6,
        "a position before the first collision is {worst_position} m off"
    );
    assert!(
        share >= 0.9,
        "only {within} of 48 first collisions within 2 steps"
    );
}

/// After a collision the car stands still facing +x (f1tenth_gym's quirk),
/// and drives off again when commanded.
#[test]
fn a_car_stopped_by_the_gym_rule_faces_east_and_drives_off() {
    // A ring of radius 10 m, 8 m wide; the car at (-10, 0) heading south.
    let mut track = Track::from_centerline("ring", common::ring_centerline()).unwrap();
    track
        .start_at([-10.0, 0.0, -std::f64::consts::FRAC_PI_2])
        .unwrap();
    let settings = RaceSettings {
        collision: CollisionPolicy::Gym,
        lidar: LidarConfig {
            noise_std: 0.0,
            ..LidarConfig::default()
        },
        ..RaceSettings::default()
    };
    let mut race = Race::new(Arc::new(track), settings, vec![CarSpec::new("car")]).unwrap();
    // Right at 5 m/s (a 3.3 m radius): into the outer wall (x = -14 m).
    let mut hit = None;
    for k in 0..1000 {
        let ev = race.step(&[Command {
            steer: -0.1,
            speed: 5.0,
        }]);
        if race.in_collision(0) {
            let s = race.state(0);
            assert_eq!((s.v, s.yaw, s.yaw_rate, s.slip), (0.0, 0.0, 0.0, 0.0));
            assert!(s.x < -12.5, "{s:?}");
            let walls = ev
                .iter()
                .filter(|e| matches!(e, arena::Event::Collision { .. }))
                .count();
            assert_eq!(walls, 1, "one collision event: {ev:?}");
            hit = Some(k);
            break;
        }
    }
    assert!(hit.is_some(), "never hit the wall");
    assert_eq!(race.results()[0].collisions, 1);
    let before = race.state(0);
    // Turned to face +x, away from the wall, it drives off east and ends
    // clear, still racing. While its rear is within the test's rectangle of
    // the wall, each tick it moves fires the test again (f1tenth_gym's own
    // behaviour: pinned facing a wall); each run of colliding ticks is one
    // collision.
    let (mut runs, mut was) = (1, true);
    for _ in 0..100 {
        race.step(&[Command {
            steer: 0.0,
            speed: 1.0,
        }]);
        let now = race.in_collision(0);
        runs += usize::from(now && !was);
        was = now;
    }
    let after = race.state(0);
    assert!(after.x > before.x + 0.3, "{before:?} then {after:?}");
    assert!(!race.in_collision(0));
    assert_eq!(race.status(0), arena::race::CarStatus::Racing);
    assert_eq!(race.results()[0].collisions as usize, runs);
}
