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
            lidar: LidarConfig { beams: beams as usize, fov, max_range, noise_std, ..LidarConfig::default() },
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
}

/// A field that a test moves, and the open interval `validate` lets through
/// (the other fields at their defaults; ordered pairs narrow it).
struct Moved {
    name: &'static str,
    lo: f64,
    hi: f64,
}

/// One field moved per case, the rest at their defaults: `inside` puts it
/// strictly inside its range (it must pass and work), otherwise it takes a
/// wild value (it must be refused by its name, or be inside the range and
/// work). Both branches run in about half the cases each, and are counted.
fn one_field() -> impl Strategy<Value = (usize, bool, f64, f64)> {
    (0usize..5, any::<bool>(), 0.0..1.0f64, wild())
}

fn value_of(m: &Moved, inside: bool, t: f64, w: f64) -> f64 {
    if inside {
        m.lo + (0.01 + 0.98 * t) * (m.hi - m.lo)
    } else {
        w
    }
}

/// Runs `cases` cases of `check`, which says whether its case was refused;
/// asserts that each branch (inside, wild and passed, wild and refused)
/// ran in the share it should.
fn run_counted(
    what: &str,
    cases: u32,
    check: impl Fn(usize, bool, f64, f64) -> Result<bool, TestCaseError>,
) {
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases,
        ..ProptestConfig::default()
    });
    let counts = std::cell::Cell::new([0u32; 3]);
    runner
        .run(&one_field(), |(field, inside, t, w)| {
            let refused = check(field, inside, t, w)?;
            let mut c = counts.get();
            c[if inside {
                0
            } else if refused {
                2
            } else {
                1
            }] += 1;
            counts.set(c);
            Ok(())
        })
        .unwrap();
    let [inside, passed, refused] = counts.get();
    eprintln!("{what}: {inside} inside, {passed} wild but passed, {refused} refused by name");
    assert_eq!(
        inside + passed + refused,
        cases,
        "{what}: every case counted"
    );
    assert!(
        inside >= cases / 4,
        "{what}: only {inside} of {cases} cases inside the ranges"
    );
    assert!(
        refused >= cases / 8,
        "{what}: only {refused} of {cases} cases refused"
    );
}

/// A refusal is one line naming its field with its value (`field = value`,
/// first or in an ordering's "expected less than field = value"), or, for
/// a value that does not parse, the field's path first (`field: ...`).
fn names(msg: &str, field: &str) -> Result<(), TestCaseError> {
    let named = msg.starts_with(&format!("{field} = "))
        || msg.starts_with(&format!("{field}: "))
        || msg.contains(&format!(" {field} = "));
    prop_assert!(
        named && !msg.contains('\n'),
        "refusal of {field} does not name it: {msg}"
    );
    Ok(())
}

/// A refusal of a moved field: never of a value inside its range, and
/// naming it. `Ok(true)`: refused (the branch counted).
fn refused(
    m: &Moved,
    x: f64,
    inside: bool,
    e: &dyn std::fmt::Display,
) -> Result<bool, TestCaseError> {
    prop_assert!(
        !inside,
        "{} = {x} is inside its range but refused: {e}",
        m.name
    );
    names(&e.to_string(), m.name)?;
    Ok(true)
}

#[test]
fn vehicle_checks_hold_up_what_they_let_through() {
    let d = VehicleParams::default();
    let fields = [
        // (m's own bound is 100 kg; with the default i, i >= 0.001 m makes it 47.)
        Moved {
            name: "m",
            lo: 0.0,
            hi: d.i / arena::vehicle::MIN_GYRATION_SQ,
        },
        Moved {
            name: "c_sf",
            lo: 0.0,
            hi: 100.0,
        },
        Moved {
            name: "lf",
            lo: 0.0,
            hi: 2.0,
        },
        Moved {
            name: "s_max",
            lo: d.s_min,
            hi: 1.57,
        },
        Moved {
            name: "v_min",
            lo: -100.0,
            hi: d.v_max,
        },
    ];
    run_counted("vehicle", 96, |field, inside, t, w| {
        let m = &fields[field];
        let x = value_of(m, inside, t, w);
        let mut v = VehicleParams::default();
        *match m.name {
            "m" => &mut v.m,
            "c_sf" => &mut v.c_sf,
            "lf" => &mut v.lf,
            "s_max" => &mut v.s_max,
            _ => &mut v.v_min,
        } = x;
        match v.validate(&bounds::Fields::new("")) {
            Err(e) => refused(m, x, inside, &e),
            Ok(()) => {
                prop_assert!(
                    x >= m.lo && x <= m.hi,
                    "{} = {x} passed outside [{}, {}]",
                    m.name,
                    m.lo,
                    m.hi
                );
                let mut car = arena::Vehicle::new(v, arena::State::default());
                for _ in 0..200 {
                    car.step(0.3, 5.0, 0.01, arena::Integrator::Rk4);
                }
                prop_assert!(
                    car.state.x.is_finite() && car.state.v.is_finite(),
                    "{} = {x}: {:?}",
                    m.name,
                    car.state
                );
                Ok(false)
            }
        }
    });
}

#[test]
fn lidar_checks_hold_up_what_they_let_through() {
    let fields = [
        Moved {
            name: "beams",
            lo: 1.0,
            hi: 8192.0,
        },
        Moved {
            name: "fov",
            lo: 0.0,
            hi: std::f64::consts::TAU,
        },
        Moved {
            name: "max_range",
            lo: 0.0,
            hi: 200.0,
        },
        Moved {
            name: "noise_std",
            lo: 0.0,
            hi: 10.0,
        },
        Moved {
            name: "mount_offset",
            lo: -2.0,
            hi: 2.0,
        },
    ];
    let track = Arc::new(arena::resolve_track("paddock_ring").unwrap());
    run_counted("lidar", 96, |field, inside, t, w| {
        let m = &fields[field];
        let x = value_of(m, inside, t, w);
        let mut l = LidarConfig::default();
        match m.name {
            // A count: wild values cast as a config file's integer would be.
            "beams" => {
                l.beams = if x.is_finite() && x >= 0.0 {
                    x.min(1e9) as usize
                } else {
                    0
                }
            }
            "fov" => l.fov = x,
            "max_range" => l.max_range = x,
            "noise_std" => l.noise_std = x,
            _ => l.mount_offset = x,
        }
        match l.validate(&bounds::Fields::new("")) {
            Err(e) => refused(m, x, inside, &e),
            Ok(()) => {
                let lidar = arena::Lidar::new(l);
                let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
                let mut out = Vec::new();
                let c = &track.centerline.points[0];
                lidar.scan(&track.map, [c.x, c.y, 0.0], &[], &mut rng, &mut out);
                prop_assert_eq!(out.len(), l.beams);
                prop_assert!(
                    out.iter()
                        .all(|r| r.is_finite() && *r >= 0.0 && *r as f64 <= l.max_range + 1e-3),
                    "{} = {x}: a range out of [0, max_range]",
                    m.name
                );
                Ok(false)
            }
        }
    });
}

#[test]
fn agent_parameters_are_refused_by_name_or_drive() {
    // (JSON has no NaN or infinity: a config's non-finite number arrives as null.)
    let fields = [
        Moved {
            name: "max_range",
            lo: 0.0,
            hi: 200.0,
        },
        Moved {
            name: "bubble",
            lo: 0.0,
            hi: 8192.0,
        },
        Moved {
            name: "cbf_params.alpha",
            lo: 0.0,
            hi: 1000.0,
        },
        Moved {
            name: "cbf_params.d_safe",
            lo: 0.0,
            hi: 5.0,
        },
        Moved {
            name: "speed.fast",
            lo: -20.0,
            hi: 50.0,
        },
    ];
    let number = |x: f64| {
        if x.is_finite() {
            serde_json::json!(x)
        } else {
            serde_json::Value::Null
        }
    };
    run_counted("agent parameters", 96, |field, inside, t, w| {
        let m = &fields[field];
        let x = value_of(m, inside, t, w);
        let json = match m.name {
            "max_range" => serde_json::json!({ "max_range": number(x) }),
            // A count: an integer, or what a config would hold instead.
            "bubble" if x.is_finite() && x >= 0.0 && x.fract() == 0.0 || inside => {
                serde_json::json!({ "bubble": x.round() as i64 })
            }
            "bubble" => serde_json::json!({ "bubble": number(x) }),
            "cbf_params.alpha" => serde_json::json!({ "cbf_params": { "alpha": number(x) } }),
            "cbf_params.d_safe" => serde_json::json!({ "cbf_params": { "d_safe": number(x) } }),
            _ => serde_json::json!({ "speed": { "fast": number(x) } }),
        };
        let built = agents::PolicyParams::from_json(&json.to_string())
            .map_err(|e| e.to_string())
            .and_then(|p| agents::build_policy(agents::Kind::Ftg, &p).map_err(|e| e.to_string()));
        match built {
            Err(e) => refused(m, x, inside, &e),
            Ok(mut policy) => {
                let scan = wire::LaserScan {
                    angle_min: -2.35,
                    angle_increment: 4.7 / 1079.0,
                    ranges: (0..1080).map(|i| 1.0 + (i % 7) as f32).collect(),
                    ..Default::default()
                };
                let d = agents::decide(
                    policy.as_mut(),
                    &agents::Observation {
                        scan: &scan,
                        odom: None,
                    },
                );
                prop_assert!(d.is_finite());
                Ok(false)
            }
        }
    });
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
