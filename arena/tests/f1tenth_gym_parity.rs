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
            model: arena::LidarModel::Exact,
        });
        let mut diffs = Vec::new();
        let (poses, scans) = (
            entry["poses"].as_array().unwrap(),
            entry["scans"].as_array().unwrap(),
        );
        assert!(!poses.is_empty() && poses.len() == scans.len(), "{track}");
        for (pose, scan) in poses.iter().zip(scans) {
            let p: Vec<f64> = serde_json::from_value(pose.clone()).unwrap();
            let want: Vec<f64> = serde_json::from_value(scan.clone()).unwrap();
            lidar.scan(&map, [p[0], p[1], p[2]], &[], &mut rng, &mut out);
            assert_eq!((out.len(), want.len()), (1080, 1080), "{track}");
            diffs.extend(out.iter().zip(&want).map(|(a, b)| (*a as f64 - b).abs()));
        }
        assert_eq!(diffs.len(), 1080 * poses.len());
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

/// The exact caster (sphere tracing plus cell steps, vectorised) against a
/// plain f64 grid traversal, beam by beam, on the fixture's poses of the six
/// real maps, whose walls run along diagonals of single pixels. Before the
/// corner check (a cell step past a corner reads the side cell too), 9 of
/// these 77,760 beams slipped between two wall pixels touching at a corner
/// (0.04 % of beams along the centerlines, read up to 27 m long).
#[test]
fn the_exact_caster_is_a_plain_grid_traversal_on_the_six_shared_tracks() {
    let Some(reference) = reference() else { return };
    let shared = common::shared().unwrap();
    let cfg = LidarConfig {
        noise_std: 0.0,
        ..LidarConfig::default()
    };
    let lidar = Lidar::new(cfg);
    let mut out = Vec::new();
    let (mut beams, mut off) = (0usize, 0usize);
    for entry in reference["scans"].as_array().unwrap() {
        let track = entry["track"].as_str().unwrap();
        let map =
            OccupancyMap::load(&shared.join(format!("tracks/{track}/{track}_map.yaml"))).unwrap();
        for pose in entry["poses"].as_array().unwrap().iter().take(12) {
            let p: Vec<f64> = serde_json::from_value(pose.clone()).unwrap();
            lidar.cast_walls(&map, [p[0], p[1], p[2]], &mut out);
            for (i, &r) in out.iter().enumerate() {
                let a = p[2] + cfg.angle_min() + i as f64 * cfg.angle_increment();
                let slow = map.cast_reference(p[0], p[1], a.cos(), a.sin(), cfg.max_range);
                beams += 1;
                if (r as f64 - slow).abs() > 1e-3 {
                    off += 1;
                    eprintln!("{track} pose {p:?} beam {i}: {r} against {slow}");
                }
            }
        }
    }
    eprintln!("exact caster: {off} of {beams} beams off the plain traversal by more than 1 mm");
    assert!(beams >= 6 * 12 * 1080);
    assert_eq!(off, 0, "{off} of {beams} beams off the plain traversal");
}

/// f1tenth_gym's own ray marching (what its collision test reads) on the
/// same poses: its ranges, not the exact ones, to the fixture's rounding
/// (4 decimals: 5e-5 m).
#[test]
fn the_gym_scan_is_f1tenth_gyms_scan() {
    const ROUNDING: f64 = 5e-5 + 1e-9;
    let Some(reference) = reference() else { return };
    let shared = common::shared().unwrap();
    let mut out = Vec::new();
    let entries = reference["scans"].as_array().unwrap();
    assert_eq!(entries.len(), 6);
    let mut all = Vec::new();
    for entry in entries {
        let track = entry["track"].as_str().unwrap();
        let map =
            OccupancyMap::load(&shared.join(format!("tracks/{track}/{track}_map.yaml"))).unwrap();
        let gym = arena::gym_scan::GymScan::new(&map);
        let (poses, scans) = (
            entry["poses"].as_array().unwrap(),
            entry["scans"].as_array().unwrap(),
        );
        assert!(!poses.is_empty() && poses.len() == scans.len(), "{track}");
        let mut diffs = Vec::new();
        for (pose, scan) in poses.iter().zip(scans) {
            let p: Vec<f64> = serde_json::from_value(pose.clone()).unwrap();
            let want: Vec<f64> = serde_json::from_value(scan.clone()).unwrap();
            gym.scan([p[0], p[1], p[2]], 1080, 4.7, 30.0, &mut out);
            assert_eq!((out.len(), want.len()), (1080, 1080), "{track}");
            diffs.extend(out.iter().zip(&want).map(|(a, b)| (a - b).abs()));
        }
        diffs.sort_by(f64::total_cmp);
        let exact = diffs.iter().filter(|d| **d <= ROUNDING).count() as f64 / diffs.len() as f64;
        eprintln!(
            "{track}: {:.3} % of beams within the fixture's rounding, p99 {:.2e}, worst {:.2e}",
            exact * 100.0,
            diffs[diffs.len() * 99 / 100],
            diffs[diffs.len() - 1]
        );
        all.extend(diffs);
    }
    all.sort_by(f64::total_cmp);
    let exact = all.iter().filter(|d| **d <= ROUNDING).count() as f64 / all.len() as f64;
    let over = all.iter().filter(|d| **d > 0.01).count();
    eprintln!(
        "all: {:.3} % of {} beams equal f1tenth_gym's to its rounding, {over} off by more than 1 cm, worst {:.3} m",
        exact * 100.0,
        all.len(),
        all[all.len() - 1]
    );
    assert!(
        exact >= 0.99,
        "{:.3} % of beams equal f1tenth_gym's",
        exact * 100.0
    );
}

#[test]
fn rollouts_match_f1tenth_gym_with_rk4_and_euler() {
    let Some(reference) = reference() else { return };
    let rollouts = reference["rollouts"].as_array().unwrap();
    assert!(!rollouts.is_empty());
    let mut integrators = std::collections::BTreeSet::new();
    let mut overall: f64 = 0.0;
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
        assert!(!states.is_empty() && states.len() == commands.len());
        // Every state variable at every step, to the parity tolerance.
        let mut worst: f64 = 0.0;
        for (k, (cmd, want)) in commands.iter().zip(&states).enumerate() {
            car.step(cmd[0], cmd[1], dt, integrator);
            let s = car.state;
            let got = [s.x, s.y, s.steer, s.v, s.yaw, s.yaw_rate, s.slip];
            for (j, (a, b)) in got.iter().zip(want).enumerate() {
                let d = (a - b).abs();
                assert!(
                    d <= testkit::ROLLOUT_TOLERANCE,
                    "seed {} {integrator:?} step {k} state {j}: {a} vs f1tenth_gym's {b}",
                    r["seed"]
                );
                worst = worst.max(d);
            }
        }
        eprintln!(
            "seed {} {:?}: {} steps, worst state error {worst:.2e}",
            r["seed"],
            integrator,
            states.len()
        );
        overall = overall.max(worst);
    }
    eprintln!(
        "{} rollouts: worst state error {overall:.2e} (tolerance {:.0e})",
        rollouts.len(),
        testkit::ROLLOUT_TOLERANCE
    );
    assert_eq!(
        integrators.into_iter().collect::<Vec<_>>(),
        ["euler", "rk4"]
    );
}
