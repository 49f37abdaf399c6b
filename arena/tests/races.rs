//! Races in-process on the built-in tracks: laps, collisions, respawn,
//! cars seen by the LiDAR, determinism.

mod common;

use arena::collision::Footprint;
use arena::pursuit::PurePursuit;
use arena::race::Obstacle;
use arena::{
    CarSpec, CollisionPolicy, Command, Event, Lidar, LidarConfig, Race, RaceSettings, Track,
    VehicleParams,
};
use std::sync::Arc;

fn track(name: &str) -> Arc<Track> {
    Arc::new(Track::load(&common::builtin(name)).unwrap())
}

fn pursuit_command(race: &Race, car: usize, driver: &PurePursuit) -> Command {
    let cl = &race.track().centerline;
    let st = race.state(car);
    let s = cl.project_near(st.x, st.y, race.segment(car), 8, 3.0).s;
    driver.command(cl, &VehicleParams::default(), &st, s)
}

#[test]
fn three_laps_count_three_and_reversing_over_the_line_never_counts() {
    let t = track("paddock_ring");
    let settings = RaceSettings {
        laps: 3,
        ..Default::default()
    };
    let mut race = Race::new(t, settings, vec![CarSpec::new("a")]).unwrap();
    let driver = PurePursuit {
        max_speed: 4.0,
        ..Default::default()
    };
    let mut laps = Vec::new();
    let step = |race: &mut Race, cmd: Command, laps: &mut Vec<u32>| {
        for ev in race.step(&[cmd]) {
            if let Event::Lap { lap, .. } = ev {
                laps.push(lap);
            }
        }
    };
    // Off the grid and over the line: the start is behind it, no lap yet.
    while race.progress(0) < 3.0 {
        let cmd = pursuit_command(&race, 0, &driver);
        step(&mut race, cmd, &mut laps);
    }
    assert_eq!(race.laps(0), 0);
    // Back over the line and forwards again, twice: still no lap.
    for _ in 0..2 {
        while race.progress(0) > -2.0 {
            step(
                &mut race,
                Command {
                    steer: 0.0,
                    speed: -1.5,
                },
                &mut laps,
            );
        }
        while race.progress(0) < 2.0 {
            let cmd = pursuit_command(&race, 0, &driver);
            step(&mut race, cmd, &mut laps);
        }
    }
    assert_eq!(race.laps(0), 0, "reversing over the line counted a lap");
    // A full lap, then back over the line and over it again: one lap.
    while race.laps(0) < 1 {
        let cmd = pursuit_command(&race, 0, &driver);
        step(&mut race, cmd, &mut laps);
    }
    let length = race.track().centerline.length();
    while race.progress(0) > length - 2.0 {
        step(
            &mut race,
            Command {
                steer: 0.0,
                speed: -1.5,
            },
            &mut laps,
        );
    }
    assert_eq!(race.laps(0), 1);
    while !race.is_over() {
        let cmd = pursuit_command(&race, 0, &driver);
        step(&mut race, cmd, &mut laps);
    }
    assert_eq!(laps, [1, 2, 3]);
    let r = &race.results()[0];
    assert!(r.finished && r.laps == 3 && r.lap_times.len() == 3, "{r:?}");
    assert_eq!(r.collisions, 0);
    // Each lap covers the loop at <= 4 m/s.
    assert!(
        r.lap_times.iter().all(|&t| t > length / 4.0),
        "{:?}",
        r.lap_times
    );
}

/// Drives car 0 into the outside wall of the first straight.
fn crash(policy: CollisionPolicy, ticks: usize) -> (Race, Vec<Event>) {
    let settings = RaceSettings {
        collision: policy,
        ..Default::default()
    };
    let mut race = Race::new(track("paddock_ring"), settings, vec![CarSpec::new("a")]).unwrap();
    let mut events = Vec::new();
    for _ in 0..ticks {
        events.extend(race.step(&[Command {
            steer: 0.4,
            speed: 3.0,
        }]));
    }
    (race, events)
}

fn collisions(events: &[Event]) -> usize {
    events
        .iter()
        .filter(|e| {
            matches!(
                e,
                Event::Collision {
                    with: Obstacle::Wall,
                    ..
                }
            )
        })
        .count()
}

#[test]
fn one_crash_is_one_collision_event() {
    // `stop` leaves the car against the wall, pushing into it: every
    // separate contact (ticks of footprint overlap in a row) is one event,
    // however long it lasts.
    let settings = RaceSettings {
        collision: CollisionPolicy::Stop,
        ..Default::default()
    };
    let mut race = Race::new(track("paddock_ring"), settings, vec![CarSpec::new("a")]).unwrap();
    let (mut events, mut contacts, mut longest, mut run) = (0, 0, 0, 0);
    for tick in 0..400 {
        // Into the wall, then creeping along it.
        let cmd = if tick < 60 {
            Command {
                steer: 0.4,
                speed: 3.0,
            }
        } else {
            Command {
                steer: 0.4,
                speed: 0.3,
            }
        };
        events += collisions(&race.step(&[cmd]));
        let st = race.state(0);
        if race
            .track()
            .footprint_hits_wall(st.x, st.y, st.yaw, 0.58, 0.31)
        {
            run += 1;
            if run == 1 {
                contacts += 1;
            }
            longest = longest.max(run);
        } else {
            run = 0;
        }
    }
    assert!(longest >= 40, "the longest contact lasted {longest} ticks");
    assert!(contacts >= 1);
    assert_eq!(events, contacts, "{events} events for {contacts} contacts");
    assert_eq!(race.results()[0].collisions as usize, contacts);
    // `retire` ends the car's race at the crash.
    let (race, events) = crash(CollisionPolicy::Retire, 300);
    assert_eq!(collisions(&events), 1);
    assert!(race.results()[0].retired);
    assert!(events.iter().any(|e| matches!(e, Event::Retire { .. })));
}

#[test]
fn respawn_lands_on_track_facing_forward() {
    let settings = RaceSettings::default();
    let mut race = Race::new(track("paddock_ring"), settings, vec![CarSpec::new("a")]).unwrap();
    let mut crash_at = None;
    for _ in 0..500 {
        let before = race.progress(0);
        for ev in race.step(&[Command {
            steer: 0.4,
            speed: 3.0,
        }]) {
            if let Event::Collision {
                with: Obstacle::Wall,
                ..
            } = ev
            {
                crash_at = Some(before);
            }
        }
        if crash_at.is_some() {
            break;
        }
    }
    let crash_progress = crash_at.expect("the car never hit the wall");
    let st = race.state(0);
    let cl = &race.track().centerline;
    let proj = cl.project(st.x, st.y);
    assert!(
        proj.distance < 1e-6,
        "respawned {} m off the centerline",
        proj.distance
    );
    let (_, _, heading, _) = cl.sample(proj.s);
    let dyaw = (st.yaw - heading + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
        - std::f64::consts::PI;
    assert!(
        dyaw.abs() < 0.05,
        "heading off the track direction by {dyaw} rad"
    );
    assert_eq!((st.v, st.yaw_rate, st.slip), (0.0, 0.0, 0.0));
    assert!(
        race.progress(0) <= crash_progress + 0.01,
        "respawned ahead of the contact"
    );
    assert!(!race
        .track()
        .footprint_hits_wall(st.x, st.y, st.yaw, 0.58, 0.31));
    // And it drives on from there.
    let driver = PurePursuit::default();
    for _ in 0..300 {
        let cmd = pursuit_command(&race, 0, &driver);
        race.step(&[cmd]);
    }
    assert_eq!(race.results()[0].collisions, 1);
    assert!(race.progress(0) > crash_progress);
}

#[test]
fn a_car_two_metres_ahead_shortens_the_forward_beam() {
    let t = track("paddock_ring");
    let (x, y, yaw, _) = t.centerline.sample(0.0);
    let lidar = Lidar::new(LidarConfig {
        noise_std: 0.0,
        ..Default::default()
    });
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
    let mut clear = Vec::new();
    lidar.scan(&t.map, [x, y, yaw], &[], &mut rng, &mut clear);
    let ahead = Footprint {
        x: x + 2.0 * yaw.cos(),
        y: y + 2.0 * yaw.sin(),
        yaw,
        length: 0.58,
        width: 0.31,
    };
    let mut seen = Vec::new();
    lidar.scan(&t.map, [x, y, yaw], &[ahead], &mut rng, &mut seen);
    for i in [539, 540] {
        assert!(
            (seen[i] as f64 - (2.0 - 0.29)).abs() < 0.01,
            "beam {i}: {} m",
            seen[i]
        );
        assert!(
            clear[i] > 3.0,
            "beam {i} already short without the car: {}",
            clear[i]
        );
    }
    // Beams well to the side do not see it.
    assert_eq!(seen[200], clear[200]);
    assert_eq!(seen[880], clear[880]);
}

fn race_run(seed: u64) -> (Vec<arena::CarResult>, Vec<Vec<f32>>) {
    race_run_on(seed, 1)
}

/// The race with its cars' scans spread over `threads` threads.
fn race_run_on(seed: u64, threads: usize) -> (Vec<arena::CarResult>, Vec<Vec<f32>>) {
    let settings = RaceSettings {
        laps: 1,
        seed,
        ..Default::default()
    };
    let specs = (0..3).map(|i| CarSpec::new(format!("car{i}"))).collect();
    let mut race = Race::new(track("paddock_esses"), settings, specs).unwrap();
    race.set_scan_threads(threads).unwrap();
    let drivers: Vec<PurePursuit> = (0..3)
        .map(|i| PurePursuit {
            max_speed: 4.0 + i as f64,
            ..Default::default()
        })
        .collect();
    let mut scans = Vec::new();
    while !race.is_over() {
        let cmds: Vec<Command> = (0..3)
            .map(|i| pursuit_command(&race, i, &drivers[i]))
            .collect();
        race.step(&cmds);
        if race.ticks().is_multiple_of(500) {
            scans.extend((0..3).map(|i| race.scan(i).to_vec()));
        }
    }
    (race.results(), scans)
}

#[test]
fn same_config_and_seed_give_bit_identical_results() {
    let (r1, s1) = race_run(7);
    let (r2, s2) = race_run(7);
    assert_eq!(r1, r2);
    assert_eq!(s1, s2);
    assert!(r1.iter().all(|r| r.laps == 1), "{r1:?}");
    // The seed matters: the noise differs.
    let (_, s3) = race_run(8);
    assert_ne!(s1, s3);
    // Scanned on three threads (each car draws from its own generator):
    // the same race to the bit.
    let (r4, s4) = race_run_on(7, 3);
    assert_eq!(r1, r4);
    assert_eq!(s1, s4);
}

#[test]
fn four_cars_start_two_abreast_clear_of_walls_and_each_other() {
    let t = track("paddock_ring");
    let grid = t.start_grid(4, 0.58, 0.31).unwrap();
    for (i, a) in grid.iter().enumerate() {
        assert!(!t.footprint_hits_wall(a.x, a.y, a.yaw, 0.58, 0.31));
        assert!(
            t.centerline.delta(0.0, a.s) < 0.0,
            "slot {i} is not behind the line"
        );
        for b in &grid[i + 1..] {
            let fa = Footprint {
                x: a.x,
                y: a.y,
                yaw: a.yaw,
                length: 0.58,
                width: 0.31,
            };
            let fb = Footprint {
                x: b.x,
                y: b.y,
                yaw: b.yaw,
                length: 0.58,
                width: 0.31,
            };
            assert!(!arena::collision::footprints_overlap(&fa, &fb));
        }
    }
    // Two abreast: the first two slots are on opposite sides.
    let lat = |s: &arena::track::GridSlot| t.centerline.project(s.x, s.y).lateral;
    assert!(lat(&grid[0]) * lat(&grid[1]) < 0.0);
}

/// A wide ring (radius 10 m, 8 m wide): room to turn round.
fn wide_ring() -> Arc<Track> {
    Arc::new(Track::from_centerline("wide", common::ring_centerline()).unwrap())
}

#[test]
fn driving_the_wrong_way_is_an_event_and_retires_the_car_past_the_set_distance() {
    let t = wide_ring();
    let settings = RaceSettings {
        laps: 1,
        time_limit: 120.0,
        wrong_way_retire_m: Some(30.0),
        ..Default::default()
    };
    let mut race = Race::new(t.clone(), settings, vec![CarSpec::new("a")]).unwrap();
    // Follow the loop the other way round.
    let p0 = t.centerline.points[0];
    let (_, _, heading, _) = t.centerline.sample(0.0);
    let back = t
        .centerline
        .starting_at(
            std::path::Path::new("wide"),
            [p0.x, p0.y, heading + std::f64::consts::PI],
        )
        .unwrap();
    let driver = PurePursuit {
        max_speed: 2.0,
        ..Default::default()
    };
    let mut wrong_way = vec![];
    let mut retired = None;
    while !race.is_over() {
        let st = race.state(0);
        let s = back.project(st.x, st.y).s;
        let cmd = driver.command(&back, &VehicleParams::default(), &st, s);
        for ev in race.step(&[cmd]) {
            match ev {
                Event::WrongWay { distance, .. } => wrong_way.push(distance),
                Event::Retire { reason, .. } => retired = Some(reason),
                _ => {}
            }
        }
    }
    assert_eq!(
        wrong_way.len(),
        1,
        "one event while it keeps going: {wrong_way:?}"
    );
    assert!((10.0..10.5).contains(&wrong_way[0]), "{wrong_way:?}");
    let reason = retired.expect("retired");
    assert!(reason.starts_with("wrong way"), "{reason}");
    let r = &race.results()[0];
    assert!(r.retired && r.retire_reason.as_deref() == Some(reason.as_str()));
    assert!(r.wrong_way_m >= 30.0 && r.wrong_way_m < 31.0, "{r:?}");
    assert!(r.progress < -25.0, "{r:?}");
}

#[test]
fn a_forward_lap_never_counts_as_the_wrong_way() {
    let t = wide_ring();
    let settings = RaceSettings {
        laps: 2,
        wrong_way_retire_m: Some(10.0),
        ..Default::default()
    };
    let mut race = Race::new(t.clone(), settings, vec![CarSpec::new("a")]).unwrap();
    let driver = PurePursuit::default();
    while !race.is_over() {
        let cmd = pursuit_command(&race, 0, &driver);
        for ev in race.step(&[cmd]) {
            assert!(
                !matches!(ev, Event::WrongWay { .. } | Event::Retire { .. }),
                "{ev:?}"
            );
        }
    }
    let r = &race.results()[0];
    assert!(r.finished && r.wrong_way_m < 1.0, "{r:?}");
}

/// A start pose puts the pole car exactly there, as f1tenth_gym_ros does;
/// the others line up behind it along the track, and it laps from there.
#[test]
fn the_pole_car_starts_exactly_at_the_start_pose() {
    // The paper's track from f1tenth_gym_ros's (0, 0, 0).
    let icra = arena::resolve_track_at("icra2025", Some([0.0, 0.0, 0.0])).unwrap();
    let race = Race::new(
        Arc::new(icra),
        RaceSettings::default(),
        vec![CarSpec::new("pole")],
    )
    .unwrap();
    let o = race.odometry(0);
    assert_eq!((o.x, o.y, o.yaw, o.v), (0.0, 0.0, 0.0, 0.0));
    // Off the centerline, heading off the track's direction, yaw negative.
    let t = wide_ring();
    let (cx, cy, heading, _) = t.centerline.sample(30.0);
    let start = [
        cx - heading.sin() * 0.7,
        cy + heading.cos() * 0.7,
        heading - 0.4 - 2.0 * std::f64::consts::PI,
    ];
    let mut track = (*t).clone();
    track.start_at(start).unwrap();
    let track = Arc::new(track);
    let settings = RaceSettings {
        laps: 1,
        ..Default::default()
    };
    let cars = vec![CarSpec::new("a"), CarSpec::new("b"), CarSpec::new("c")];
    let race = Race::new(track.clone(), settings, cars).unwrap();
    let o = race.odometry(0);
    for (got, want) in [o.x, o.y, o.yaw].iter().zip(start) {
        assert!((got - want).abs() <= 1e-9, "{got} vs {want}");
    }
    // The line is the cross-section through the start: progress 0 there.
    assert!(race.progress(0).abs() < 1e-9, "{}", race.progress(0));
    // The others behind, one after another, heading along the track.
    let (p1, p2) = (race.progress(1), race.progress(2));
    assert!(p1 < -0.5 && p2 < p1 - 0.5, "{p1} {p2}");
    for car in 1..3 {
        let st = race.state(car);
        let s = track.centerline.project(st.x, st.y).s;
        let (_, _, h, _) = track.centerline.sample(s);
        assert!((h - st.yaw).sin().abs() < 1e-6 && (h - st.yaw).cos() > 0.0);
    }
}

#[test]
fn a_start_pose_in_a_wall_or_off_the_map_is_refused() {
    let t = wide_ring();
    for start in [
        [1e4, 1e4, 0.0],
        [
            t.centerline.points[0].x + 6.0,
            t.centerline.points[0].y,
            0.0,
        ],
    ] {
        let mut track = (*t).clone();
        track.start_at(start).unwrap();
        let e = Race::new(
            Arc::new(track),
            RaceSettings::default(),
            vec![CarSpec::new("a")],
        )
        .err()
        .expect("refused");
        assert!(
            e.to_string().contains("inside a wall or off the map"),
            "{e}"
        );
    }
}

#[test]
fn the_longest_stay_is_where_a_car_waited_and_driving_is_no_stay() {
    let t = wide_ring();
    let settings = RaceSettings {
        laps: 1,
        ..Default::default()
    };
    let mut race = Race::new(t.clone(), settings.clone(), vec![CarSpec::new("a")]).unwrap();
    let start = race.state(0);
    let driver = PurePursuit::default();
    // 2 s at rest on the grid, then a lap.
    for _ in 0..200 {
        race.step(&[Command {
            steer: 0.0,
            speed: 0.0,
        }]);
    }
    while !race.is_over() {
        let cmd = pursuit_command(&race, 0, &driver);
        race.step(&[cmd]);
    }
    let r = &race.results()[0];
    assert!(r.finished, "{r:?}");
    let s = r.longest_stay;
    // The wait, plus the moment it takes to leave the 0.25 m circle.
    assert!(s.seconds >= 2.0 && s.seconds < 2.6, "{s:?}");
    assert_eq!((s.x, s.y, s.from), (start.x, start.y, 0.0));
    // Without the wait, the longest stay is the start's moment alone.
    let mut race = Race::new(t, settings, vec![CarSpec::new("a")]).unwrap();
    while !race.is_over() {
        let cmd = pursuit_command(&race, 0, &driver);
        race.step(&[cmd]);
    }
    let s = race.results()[0].longest_stay;
    assert!(s.seconds < 0.6, "{s:?}");
}
