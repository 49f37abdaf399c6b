use arena::{Lidar, LidarConfig, OccupancyMap};
use std::time::Instant;
fn main() {
    let map = OccupancyMap::load(std::path::Path::new(
        "../shared/tracks/Spielberg/Spielberg_map.yaml",
    ))
    .unwrap();
    let text = std::fs::read_to_string("../shared/reference/f1tenth_gym_reference.json").unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let poses: Vec<[f64; 3]> = serde_json::from_value(v["scans"][0]["poses"].clone()).unwrap();
    let lidar = Lidar::new(LidarConfig {
        noise_std: 0.0,
        ..Default::default()
    });
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
    let mut out = Vec::new();
    let t = Instant::now();
    let reps = 200;
    for _ in 0..reps {
        for p in &poses {
            lidar.scan(&map, *p, &[], &mut rng, &mut out);
        }
    }
    println!(
        "{:.1} us/scan",
        t.elapsed().as_secs_f64() * 1e6 / (reps * poses.len()) as f64
    );
    // Same pose repeatedly (hot cache).
    let t = Instant::now();
    for _ in 0..2000 {
        lidar.scan(&map, poses[3], &[], &mut rng, &mut out);
    }
    println!(
        "{:.1} us/scan same pose",
        t.elapsed().as_secs_f64() * 1e6 / 2000.0
    );
    let lidar = Lidar::new(LidarConfig {
        noise_std: 0.01,
        ..Default::default()
    });
    let t = Instant::now();
    for _ in 0..2000 {
        lidar.scan(&map, poses[3], &[], &mut rng, &mut out);
    }
    println!(
        "{:.1} us/scan same pose with noise",
        t.elapsed().as_secs_f64() * 1e6 / 2000.0
    );
}
