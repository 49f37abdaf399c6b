//! Parity with f1tenth_gym (v0.2.1) on the shared reference data: LiDAR scans
//! on the six real tracks and vehicle rollouts with RK4 and Euler.

mod common;

use arena::{Integrator, Lidar, LidarConfig, OccupancyMap, State, Vehicle, VehicleParams};
use serde_json::Value;

fn reference() -> Option<Value> {
    let shared = common::shared()?;
    let text =
        std::fs::read_to_string(shared.join("reference/f1tenth_gym_reference.json")).unwrap();
    Some(serde_json::from_str(&text).unwrap())
}

#[test]
fn scans_match_f1tenth_gym_on_the_six_shared_tracks() {
    let Some(reference) = reference() else { return };
    let shared = common::shared().unwrap();
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
    let mut out = Vec::new();
    let entries = reference["scans"].as_array().unwrap();
    assert_eq!(entries.len(), 6);
    for entry in entries {
        let track = entry["track"].as_str().unwrap();
        let map =
            OccupancyMap::load(&shared.join(format!("tracks/{track}/{track}_map.yaml"))).unwrap();
        let lidar = Lidar::new(LidarConfig {
            beams: entry["beams"].as_u64().unwrap() as usize,
            fov: entry["fov"].as_f64().unwrap(),
            max_range: entry["max_range"].as_f64().unwrap(),
            noise_std: 0.0,
            mount_offset: 0.0,
        });
        let mut diffs = Vec::new();
        for (pose, scan) in entry["poses"]
            .as_array()
            .unwrap()
            .iter()
            .zip(entry["scans"].as_array().unwrap())
        {
            let p: Vec<f64> = serde_json::from_value(pose.clone()).unwrap();
            let want: Vec<f64> = serde_json::from_value(scan.clone()).unwrap();
            lidar.scan(&map, [p[0], p[1], p[2]], &[], &mut rng, &mut out);
            diffs.extend(out.iter().zip(&want).map(|(a, b)| (*a as f64 - b).abs()));
        }
        diffs.sort_by(f64::total_cmp);
        let median = diffs[diffs.len() / 2];
        let p90 = diffs[diffs.len() * 9 / 10];
        let over = diffs.iter().filter(|d| **d > 0.5).count() as f64 / diffs.len() as f64;
        eprintln!(
            "{track}: median {median:.4} m, p90 {p90:.4} m, {:.3} % over 0.5 m",
            over * 100.0
        );
        assert!(median <= 0.05, "{track}: median |diff| {median}");
        assert!(p90 <= 0.12, "{track}: 90th percentile {p90}");
        assert!(
            over <= 0.01,
            "{track}: {:.2} % of beams off by more than 0.5 m",
            over * 100.0
        );
    }
}

#[test]
fn rollouts_match_f1tenth_gym_with_rk4_and_euler() {
    let Some(reference) = reference() else { return };
    let rollouts = reference["rollouts"].as_array().unwrap();
    let mut integrators = std::collections::BTreeSet::new();
    for r in rollouts {
        let integrator: Integrator = r["integrator"].as_str().unwrap().parse().unwrap();
        integrators.insert(r["integrator"].as_str().unwrap().to_string());
        let dt = r["dt"].as_f64().unwrap();
        let params = VehicleParams {
            steer_delay_steps: r["steer_delay_steps"].as_u64().unwrap() as usize,
            ..Default::default()
        };
        let mut car = Vehicle::new(params, State::default());
        let commands: Vec<[f64; 2]> = serde_json::from_value(r["commands"].clone()).unwrap();
        let states: Vec<[f64; 7]> = serde_json::from_value(r["states"].clone()).unwrap();
        let mut worst: f64 = 0.0;
        for (cmd, want) in commands.iter().zip(&states) {
            car.step(cmd[0], cmd[1], dt, integrator);
            let s = car.state;
            let got = [s.x, s.y, s.steer, s.v, s.yaw, s.yaw_rate, s.slip];
            worst = got
                .iter()
                .zip(want)
                .map(|(a, b)| (a - b).abs())
                .fold(worst, f64::max);
        }
        let last = states.last().unwrap();
        let err = (car.state.x - last[0]).hypot(car.state.y - last[1]);
        eprintln!(
            "seed {} {:?}: final position error {err:.2e} m, worst state error {worst:.2e}",
            r["seed"], integrator
        );
        assert!(
            err <= 1e-3,
            "seed {}: final position error {err}",
            r["seed"]
        );
    }
    assert_eq!(
        integrators.into_iter().collect::<Vec<_>>(),
        ["euler", "rk4"]
    );
}
