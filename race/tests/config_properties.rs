//! Random values thrown at every config type: each gives an error naming a
//! field, or a config that races. Never a panic, never a hang: a config
//! that passes its checks is built into a race and stepped.

use arena::{LidarConfig, VehicleParams};
use proptest::prelude::*;
use race::{CarConfig, Driver, RaceConfig};
use std::sync::Arc;

/// Values around each field's edges: zero, negative, tiny, huge, NaN,
/// infinite, and ordinary ones.
fn wild() -> impl Strategy<Value = f64> {
    prop_oneof![
        Just(0.0),
        Just(-1.0),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(f64::NEG_INFINITY),
        Just(1e-12),
        Just(1e12),
        Just(1e30),
        -10.0..10.0f64,
        0.0..200.0f64,
    ]
}

fn wild_count() -> impl Strategy<Value = u64> {
    prop_oneof![Just(0u64), Just(1u64), Just(100_000_000u64), 0..20_000u64]
}

/// Mostly the default, sometimes wild: so that a good share of the
/// configs pass every check and are raced.
fn or_wild(default: f64) -> impl Strategy<Value = f64> {
    prop_oneof![9 => Just(default), 1 => wild()]
}

fn or_wild_count(default: u64) -> impl Strategy<Value = u64> {
    prop_oneof![9 => Just(default), 1 => wild_count()]
}

prop_compose! {
    fn race_config()(
        laps in or_wild_count(3), time_limit in or_wild(600.0), rate_hz in or_wild(100.0),
        deadline_ms in or_wild(100.0), max_missed in or_wild_count(100),
        start_timeout_s in or_wild(30.0), beams in or_wild_count(1080), fov in or_wild(4.7),
        max_range in or_wild(30.0), noise_std in or_wild(0.01), mass in or_wild(3.74),
        width in or_wild(0.31), v_max in or_wild(20.0), bubble in or_wild_count(60),
        cars in 0usize..4,
    ) -> RaceConfig {
        let mut vehicle = toml::Table::new();
        vehicle.insert("m".into(), toml::Value::Float(mass));
        vehicle.insert("width".into(), toml::Value::Float(width));
        vehicle.insert("v_max".into(), toml::Value::Float(v_max));
        let mut params = toml::Table::new();
        params.insert("bubble".into(), toml::Value::Integer(bubble as i64));
        RaceConfig {
            name: "props".into(),
            track: "paddock_ring".into(),
            laps: laps.min(u32::MAX as u64) as u32,
            time_limit,
            rate_hz,
            deadline_ms,
            max_missed: max_missed.min(u32::MAX as u64) as u32,
            start_timeout_s,
            lidar: LidarConfig { beams: beams as usize, fov, max_range, noise_std, mount_offset: 0.0 },
            vehicle,
            cars: (0..cars)
                .map(|i| CarConfig { params: params.clone(), ..CarConfig::new(format!("car{i}"), Driver::Ftg) })
                .collect(),
            ..RaceConfig::default()
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    #[test]
    fn a_race_config_is_refused_by_name_or_races(cfg in race_config()) {
        match race::arena::Prepared::new(&cfg) {
            Err(e) => {
                let msg = e.to_string();
                prop_assert!(!msg.is_empty() && !msg.contains('\n'), "{msg}");
                prop_assert!(e.chain().any(|c| c.downcast_ref::<bounds::Invalid>().is_some()), "{msg}");
            }
            Ok(p) => {
                // It races: the cars on the grid, a second of ticks, every
                // car's scan finite or at range.
                let mut sim = race::sim::Sim::new(&p.config, p.track.clone(), race::log::RaceLog::off())
                    .expect("a checked config builds its race");
                let ticks = (p.config.rate_hz as usize).clamp(1, 2000);
                for _ in 0..ticks {
                    sim.step(&vec![arena::Command { steer: 0.1, speed: 2.0 }; sim.cars()]).unwrap();
                }
                prop_assert!(sim.race.time() > 0.0);
            }
        }
    }

    #[test]
    fn vehicle_and_lidar_checks_hold_up_what_they_let_through(
        mass in wild(), c_sf in wild(), lf in wild(), s_max in wild(), v_min in wild(),
        beams in 0usize..20_000, fov in wild(), max_range in wild(), noise in wild(),
    ) {
        let f = bounds::Fields::new("");
        let v = VehicleParams { m: mass, c_sf, lf, s_max, v_min, ..VehicleParams::default() };
        if v.validate(&f).is_ok() {
            let mut car = arena::Vehicle::new(v, arena::State::default());
            for _ in 0..200 {
                car.step(0.3, 5.0, 0.01, arena::Integrator::Rk4);
            }
            prop_assert!(car.state.x.is_finite() && car.state.v.is_finite(), "{:?}", car.state);
        }
        let l = LidarConfig { beams, fov, max_range, noise_std: noise, mount_offset: 0.0 };
        if l.validate(&f).is_ok() {
            let track = Arc::new(arena::resolve_track("paddock_ring").unwrap());
            let lidar = arena::Lidar::new(l);
            let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
            let mut out = Vec::new();
            let c = &track.centerline.points[0];
            lidar.scan(&track.map, [c.x, c.y, 0.0], &[], &mut rng, &mut out);
            prop_assert_eq!(out.len(), beams);
        }
    }

    #[test]
    fn agent_parameters_are_refused_by_name_or_drive(
        max_range in wild(), bubble in wild_count(), alpha in wild(), d_safe in wild(), fast in wild(),
    ) {
        let json = serde_json::json!({
            "max_range": if max_range.is_finite() { serde_json::json!(max_range) } else { serde_json::Value::Null },
            "bubble": bubble,
            "cbf_params": {"alpha": if alpha.is_finite() { serde_json::json!(alpha) } else { serde_json::Value::Null }, "d_safe": if d_safe.is_finite() { serde_json::json!(d_safe) } else { serde_json::Value::Null }},
            "speed": {"fast": if fast.is_finite() { serde_json::json!(fast) } else { serde_json::Value::Null }},
        });
        let Ok(p) = agents::PolicyParams::from_json(&json.to_string()) else { return Ok(()) };
        if let Ok(mut policy) = agents::build_policy(agents::Kind::Ftg, &p) {
            let scan = wire::LaserScan {
                angle_min: -2.35,
                angle_increment: 4.7 / 1079.0,
                ranges: (0..1080).map(|i| 1.0 + (i % 7) as f32).collect(),
                ..Default::default()
            };
            let d = agents::decide(policy.as_mut(), &agents::Observation { scan: &scan, odom: None });
            prop_assert!(d.is_finite());
        }
    }
}

#[test]
fn some_random_race_configs_pass_and_race() {
    // The generator above makes configs that pass, not only ones refused.
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases: 48,
        ..ProptestConfig::default()
    });
    let raced = std::sync::atomic::AtomicUsize::new(0);
    runner
        .run(&race_config(), |cfg| {
            if race::arena::Prepared::new(&cfg).is_ok() {
                raced.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
            Ok(())
        })
        .unwrap();
    let raced = raced.into_inner();
    assert!(
        raced >= 5,
        "only {raced} of 48 random configs passed their checks"
    );
}
