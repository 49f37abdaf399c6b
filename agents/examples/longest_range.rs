//! A new policy as a whole agent process: steer towards the longest range
//! at a speed that drops with the steering angle.
//!
//! ```sh
//! paddock race --agents external --port 7448 &
//! cargo run -p agents --example longest_range -- --race paddock --car car1 --connect tcp/127.0.0.1:7448
//! ```

use agents::{Drive, Observation, Policy};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;
use wire::session::Endpoints;

struct LongestRange;

impl Policy for LongestRange {
    fn act(&mut self, obs: &Observation) -> Drive {
        let s = obs.scan;
        // The longest of the beams within 90 degrees of the heading.
        let (mut best, mut best_range) = (0.0f32, 0.0f32);
        for (i, &r) in s.ranges.iter().enumerate() {
            let angle = s.angle_min + i as f32 * s.angle_increment;
            if angle.abs() < std::f32::consts::FRAC_PI_2 && r.is_finite() && r > best_range {
                (best, best_range) = (angle, r);
            }
        }
        let steer = (best as f64 * 0.5).clamp(-0.4, 0.4);
        Drive {
            steer,
            speed: 4.0 - 6.0 * steer.abs(),
        }
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let arg = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
            .ok_or_else(|| anyhow::anyhow!("usage: longest_range --race R --car C --connect EP"))
    };
    let endpoints = Endpoints::connecting(vec![arg("--connect")?]);
    let stats = agents::runtime::run(
        &endpoints,
        &arg("--race")?,
        &arg("--car")?,
        Box::new(LongestRange),
        Arc::new(AtomicBool::new(false)),
        Duration::from_secs(30),
    )?;
    println!("{}", serde_json::to_string(&stats)?);
    Ok(())
}
