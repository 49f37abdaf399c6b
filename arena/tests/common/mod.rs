#![allow(dead_code)]
use std::path::PathBuf;

/// A built-in track's map yaml.
pub fn builtin(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join(format!("../configs/tracks/{name}/{name}_map.yaml"))
}

/// `../shared` beside the project: None (skip) outside CI when it is
/// absent, a failure naming the file under CI.
pub fn shared() -> Option<PathBuf> {
    testkit::shared("reference/f1tenth_gym_reference.json")?;
    testkit::shared("")
}

/// A ring of radius 10 m round the origin, 8 m wide (4 m each side).
pub fn ring_centerline() -> arena::centerline::Centerline {
    let pts = (0..120)
        .map(|i| {
            let a = i as f64 / 120.0 * std::f64::consts::TAU;
            arena::centerline::CenterPoint {
                x: 10.0 * a.cos(),
                y: 10.0 * a.sin(),
                w_right: 4.0,
                w_left: 4.0,
            }
        })
        .collect();
    arena::centerline::Centerline::new(std::path::Path::new("wide"), pts).unwrap()
}
