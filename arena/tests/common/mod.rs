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
