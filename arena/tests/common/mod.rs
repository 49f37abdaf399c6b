#![allow(dead_code)]
use std::path::PathBuf;

/// A built-in track's map yaml.
pub fn builtin(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join(format!("../configs/tracks/{name}/{name}_map.yaml"))
}

/// `../shared` beside the project, if present.
pub fn shared() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared");
    if p.join("reference").exists() {
        Some(p)
    } else {
        eprintln!("SKIP: ../shared is absent (needed for the f1tenth_gym reference data)");
        None
    }
}
