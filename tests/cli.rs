//! The `paddock` command line, run as a real process: the formats that users
//! and conformance checks rely on.

use serde_json::Value;
use std::path::Path;

fn ok(args: &[&str]) -> String {
    let (success, stdout, stderr) = testkit::run(args);
    assert!(success, "paddock {args:?} failed: {stderr}");
    stdout
}

/// A rollout's `[steer, speed]` commands as `sim rollout --commands` reads them.
fn write_commands(path: &Path, commands: &[[f64; 2]]) {
    let rows: Vec<String> = commands
        .iter()
        .map(|c| format!("{},{}", c[0], c[1]))
        .collect();
    std::fs::write(path, rows.join("\n")).unwrap();
}

fn ring_yaml() -> String {
    testkit::root()
        .join("configs/tracks/paddock_ring/paddock_ring_map.yaml")
        .display()
        .to_string()
}

#[test]
fn sim_scan_prints_ranges_for_one_pose_and_scans_for_many() {
    let track = arena::Track::load(Path::new(&ring_yaml())).unwrap();
    let (x, y, yaw, _) = track.centerline.sample(10.0);
    let pose = format!("{x},{y},{yaw}");
    let v: Value = serde_json::from_str(&ok(&[
        "sim",
        "scan",
        "--map",
        &ring_yaml(),
        "--pose",
        &pose,
    ]))
    .unwrap();
    let ranges: Vec<f64> = serde_json::from_value(v["ranges"].clone()).unwrap();
    assert_eq!(ranges.len(), 1080);
    // Every beam equals the map's plain f64 grid traversal (the exact
    // caster's own reference) to f32 rounding.
    let inc = 4.7 / 1079.0;
    for (i, r) in ranges.iter().enumerate() {
        let a = yaw - 2.35 + i as f64 * inc;
        let want = track.map.cast_reference(x, y, a.cos(), a.sin(), 30.0);
        assert!((r - want).abs() < 1e-4, "beam {i}: {r} vs {want}");
    }
    // On the centerline, the beam nearest the right-hand normal sees the
    // wall at the centerline's right width, to the map's pixel (0.05 m).
    let (_, _, _, w) = track.centerline.sample(10.0);
    let right = ((-std::f64::consts::FRAC_PI_2 + 2.35) / inc).round() as usize;
    let side = ranges[right];
    assert!(
        (side - w.w_right).abs() <= 0.05 + 1e-6,
        "right beam {side} for a {} m half-width",
        w.w_right
    );
    let tmp = testkit::tmpdir("poses");
    let dir = tmp.path().to_path_buf();
    let poses = dir.join("poses.json");
    std::fs::write(&poses, format!("[[{x},{y},{yaw}],[{x},{y},{}]]", yaw + 1.0)).unwrap();
    let v: Value = serde_json::from_str(&ok(&[
        "sim",
        "scan",
        "--map",
        &ring_yaml(),
        "--poses",
        poses.to_str().unwrap(),
        "--beams",
        "360",
        "--fov",
        "6.28",
        "--max-range",
        "10",
    ]))
    .unwrap();
    let scans = v["scans"].as_array().unwrap();
    assert_eq!(scans.len(), 2);
    assert!(scans.iter().all(|s| s.as_array().unwrap().len() == 360));
    assert!(scans[0]
        .as_array()
        .unwrap()
        .iter()
        .all(|r| r.as_f64().unwrap() <= 10.0));
    assert_ne!(scans[0], scans[1]);
    // Another car 1 m ahead shortens the forward beam to about 1 m minus
    // half its length; a bad --car is one line naming the flag.
    let ahead = format!("{},{},{yaw}", x + yaw.cos(), y + yaw.sin());
    let v: Value = serde_json::from_str(&ok(&[
        "sim",
        "scan",
        "--map",
        &ring_yaml(),
        "--pose",
        &pose,
        "--car",
        &ahead,
    ]))
    .unwrap();
    let front = v["ranges"][540].as_f64().unwrap();
    assert!(
        (0.6..0.8).contains(&front),
        "forward beam {front} with a car 1 m ahead"
    );
    let (success, _, err) = testkit::run(&[
        "sim",
        "scan",
        "--map",
        &ring_yaml(),
        "--pose",
        &pose,
        "--car",
        "1,2",
    ]);
    assert!(
        !success && err.contains("--car") && err.lines().count() == 1,
        "{err}"
    );
    // Noise on: ranges differ from the noiseless scan.
    let noisy: Value = serde_json::from_str(&ok(&[
        "sim",
        "scan",
        "--map",
        &ring_yaml(),
        "--pose",
        &pose,
        "--noise-std",
        "0.05",
    ]))
    .unwrap();
    assert_ne!(noisy["ranges"], v["ranges"]);
}

#[test]
fn sim_rollout_prints_one_state_row_per_command() {
    let Some(reference) = testkit::shared("reference/f1tenth_gym_reference.json") else {
        return;
    };
    let reference: Value =
        serde_json::from_str(&std::fs::read_to_string(reference).unwrap()).unwrap();
    let tmp = testkit::tmpdir("rollout");
    let dir = tmp.path().to_path_buf();
    let cmds = dir.join("cmds.csv");
    // f1tenth_gym's own rollouts, one of each integrator: every state of
    // every step as f1tenth_gym printed it (the library's parity figure).
    let mut integrators = Vec::new();
    for r in reference["rollouts"].as_array().unwrap() {
        let integrator = r["integrator"].as_str().unwrap();
        if integrators.contains(&integrator) {
            continue;
        }
        integrators.push(integrator);
        let commands: Vec<[f64; 2]> = serde_json::from_value(r["commands"].clone()).unwrap();
        let states: Vec<[f64; 7]> = serde_json::from_value(r["states"].clone()).unwrap();
        assert!(!states.is_empty() && states.len() == commands.len());
        write_commands(&cmds, &commands);
        let out = ok(&[
            "sim",
            "rollout",
            "--commands",
            cmds.to_str().unwrap(),
            "--integrator",
            integrator,
            "--dt",
            &r["dt"].to_string(),
        ]);
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(lines[0], "x,y,steer,v,yaw,yaw_rate,slip");
        assert_eq!(lines.len(), states.len() + 1);
        for (k, (line, want)) in lines[1..].iter().zip(&states).enumerate() {
            let got: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
            assert_eq!(got.len(), 7);
            for (j, (a, b)) in got.iter().zip(want).enumerate() {
                assert!(
                    (a - b).abs() <= testkit::ROLLOUT_TOLERANCE,
                    "{integrator} step {k} state {j}: {a} vs f1tenth_gym's {b}"
                );
            }
        }
    }
    assert_eq!(integrators.len(), 2, "{integrators:?}");
    // A malformed row is an error naming the line.
    std::fs::write(&cmds, "0.1,2\nfast,2\n").unwrap();
    let (success, _, stderr) =
        testkit::run(&["sim", "rollout", "--commands", cmds.to_str().unwrap()]);
    assert!(!success && stderr.contains("line 2"), "{stderr}");
}

/// `paddock track generate --seed 5 --length 180 [EXTRA] --out DIR`, its JSON.
fn generate(dir: &Path, extra: &[&str]) -> Value {
    let mut args = vec!["track", "generate", "--seed", "5", "--length", "180"];
    args.extend_from_slice(extra);
    args.extend(["--out", dir.to_str().unwrap()]);
    serde_json::from_str(&ok(&args)).unwrap()
}

#[test]
fn track_generate_writes_a_loadable_closed_track_of_the_requested_length() {
    let tmp = testkit::tmpdir("generate");
    let dir = tmp.path().join("gen_track");
    let v = generate(&dir, &[]);
    for f in [
        "gen_track_map.yaml",
        "gen_track_map.png",
        "gen_track_centerline.csv",
    ] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    let track = arena::Track::load(&dir.join("gen_track_map.yaml")).unwrap();
    let length = track.centerline.length();
    assert!((length - 180.0).abs() < 2.0, "length {length}");
    assert!(v["longest_straight_m"].as_f64().unwrap() >= 12.0);
    assert!(v["max_turn_in_16m_deg"].as_f64().unwrap() >= 150.0);
    // 2.2 m wide everywhere, and the same seed gives the same track.
    assert!(track
        .centerline
        .points
        .iter()
        .all(|p| p.w_left == 1.1 && p.w_right == 1.1));
    let tmp2 = testkit::tmpdir("generate2");
    let again = tmp2.path().join("gen_track");
    generate(&again, &[]);
    assert_eq!(
        std::fs::read(dir.join("gen_track_centerline.csv")).unwrap(),
        std::fs::read(again.join("gen_track_centerline.csv")).unwrap()
    );
    // Every point of the centerline is free, and so is the footprint of a car on it.
    for p in track.centerline.points.iter().step_by(10) {
        assert!(!track.footprint_hits_wall(p.x, p.y, 0.0, 0.31, 0.31));
    }
    // A width range along the track: the same shape (the same points), its
    // widths from 0.9 to 2.2 m, and the map's corridor as narrow there.
    let narrow = tmp2.path().join("narrow");
    let v = generate(&narrow, &["--width", "0.9..2.2"]);
    assert!(
        (v["min_width_m"].as_f64().unwrap() - 0.9).abs() < 0.01,
        "{v}"
    );
    assert!(
        (v["max_width_m"].as_f64().unwrap() - 2.2).abs() < 0.01,
        "{v}"
    );
    let n = arena::Track::load(&narrow.join("narrow_map.yaml")).unwrap();
    assert_eq!(n.centerline.points.len(), track.centerline.points.len());
    for (a, b) in n.centerline.points.iter().zip(&track.centerline.points) {
        assert!((a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9);
    }
    let i = n
        .centerline
        .points
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.w_left.total_cmp(&b.1.w_left))
        .unwrap()
        .0;
    let p = n.centerline.points[i];
    let clear = n.map.clearance(p.x, p.y);
    assert!(clear < 0.55, "{clear} m of room at the narrowest point");
    // Bad widths: one line naming the flag and the value, exit 2, nothing written.
    for (w, want) in [
        ("0.3", "0.3 m is outside [0.6, 5]"),
        ("2..1", "min 2 m is above max 1 m"),
        ("wide", "\"wide\" is not a number"),
    ] {
        let out = tmp2.path().join(format!("bad{}", w.len()));
        let o = std::process::Command::new(testkit::paddock())
            .args([
                "track", "generate", "--seed", "1", "--length", "100", "--width", w, "--out",
            ])
            .arg(&out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(
            err.trim().lines().count() == 1 && err.contains("--width") && err.contains(want),
            "{err}"
        );
        assert!(!out.exists());
    }
}

#[test]
fn the_shipped_tracks_are_between_100_and_450_m_and_one_is_the_default() {
    let out = ok(&["track", "list"]);
    let names: Vec<&str> = out
        .lines()
        .map(|l| l.split_whitespace().next().unwrap())
        .collect();
    assert!(names.len() >= 4, "{names:?}");
    assert_eq!(out.lines().filter(|l| l.contains("(default)")).count(), 1);
    for name in names {
        let track = arena::Track::load(
            &testkit::root().join(format!("configs/tracks/{name}/{name}_map.yaml")),
        )
        .unwrap();
        let l = track.centerline.length();
        assert!((100.0..=450.0).contains(&l), "{name}: {l} m");
    }
}

#[test]
fn bench_sim_prints_its_figures() {
    let v: Value = serde_json::from_str(&ok(&[
        "bench",
        "sim",
        "--track",
        &ring_yaml(),
        "--cars",
        "2",
        "--steps",
        "300",
    ]))
    .unwrap();
    assert_eq!(v["cars"], 2);
    assert_eq!(v["beams"], 1080);
    // 300 ticks of 0.01 s.
    assert!(
        (v["sim_seconds"].as_f64().unwrap() - 3.0).abs() < 1e-9,
        "{v}"
    );
    // Plausible on any machine that runs the suite, loaded or not (here:
    // about 9,000 steps/s, 40 us a scan, 110 us a tick): a figure outside
    // these is a broken timer or unit, not a slow machine.
    let f = |k: &str| v[k].as_f64().unwrap();
    let (sps, scan, step) = (f("steps_per_second"), f("scan_us_p50"), f("step_us_p50"));
    assert!((20.0..2e6).contains(&sps), "steps_per_second: {v}");
    assert!((0.5..50_000.0).contains(&scan), "scan_us_p50: {v}");
    assert_eq!(v["threads"], 1, "{v}");
    assert!(
        (0.2..50_000.0).contains(&f("cast_us_p50")),
        "cast_us_p50: {v}"
    );
    // f1tenth_gym's ray marching, ported in f64 and scalar, as the same
    // run's reference: slower than the vector caster on any CPU that runs
    // the suite, and the ratio is the two medians'.
    let gym = f("gym_scan_us_p50");
    assert!((0.5..500_000.0).contains(&gym), "gym_scan_us_p50: {v}");
    assert!(
        (f("cast_over_gym_scan") - f("cast_us_p50") / gym).abs() < 1e-9,
        "cast_over_gym_scan: {v}"
    );
    // A tick holds both cars' scans.
    assert!(step >= scan && step < 500_000.0, "step_us_p50: {v}");
    // The median tick is no slower than the mean one by much.
    assert!(
        sps * step / 1e6 < 2.0,
        "steps_per_second against step_us_p50: {v}"
    );
}

#[test]
fn the_demo_race_finishes_and_writes_results() {
    let tmp = testkit::tmpdir("demo");
    let dir = tmp.path().to_path_buf();
    let out = ok(&[
        "sim",
        "race",
        "--track",
        "paddock_esses",
        "--cars",
        "2",
        "--laps",
        "1",
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(out.contains("pos"), "{out}");
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap()).unwrap();
    let cars = v["cars"].as_array().unwrap();
    assert_eq!(cars.len(), 2);
    assert!(
        cars.iter()
            .all(|c| c["finished"] == true && c["lap_times"].as_array().unwrap().len() == 1),
        "{v}"
    );
    let mut positions: Vec<u64> = cars
        .iter()
        .map(|c| c["position"].as_u64().unwrap())
        .collect();
    positions.sort();
    assert_eq!(positions, [1, 2]);
}

#[test]
fn a_pinned_race_runs_its_arena_and_agent_processes_on_the_one_cpu_it_names() {
    let tmp = testkit::tmpdir("pinned");
    let out = tmp.path().join("out");
    let name = format!("pinned{}", std::process::id());
    let n = std::thread::available_parallelism().unwrap().get();
    // The second CPU where there are two: not the one a process starts on
    // by default.
    let w = n.min(2) - 1;
    let race = std::process::Command::new(testkit::paddock())
        .args(["race", "--agents", "ftg,ftg", "--track", "paddock_esses"])
        .args([
            "--laps",
            "1",
            "--name",
            &name,
            "--pin",
            &w.to_string(),
            "--out",
        ])
        .arg(&out)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let arena_pid = race.id();
    // While it runs: the CPUs of its agent processes (and of the race's).
    let mut seen = std::collections::BTreeMap::new();
    let start = std::time::Instant::now();
    while start.elapsed() < std::time::Duration::from_secs(60) {
        for p in testkit::processes() {
            let agent = p.ppid == arena_pid && p.args.iter().any(|a| a == "agent");
            if p.pid == arena_pid || agent {
                seen.insert(p.pid, p.cpus);
            }
        }
        if seen.len() >= 3 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let o = testkit::wait(race, std::time::Duration::from_secs(120));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let cpu = err
        .lines()
        .find_map(|l| l.strip_prefix("pinned to CPU "))
        .and_then(|l| l.split(':').next())
        .unwrap_or_else(|| panic!("no pinned line: {err}"))
        .to_string();
    assert_eq!(seen.len(), 3, "the race and its two agents: {seen:?}");
    assert!(
        seen.values().all(|c| *c == cpu),
        "all on CPU {cpu}: {seen:?}"
    );
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let cars = v["cars"].as_array().unwrap();
    assert!(cars.iter().all(|c| c["finished"] == true), "{v}");
}

#[test]
fn bad_input_gives_a_clear_error() {
    let (success, _, stderr) = testkit::run(&[
        "sim",
        "scan",
        "--map",
        "no/such_map.yaml",
        "--pose",
        "0,0,0",
    ]);
    assert!(!success && stderr.contains("no/such_map.yaml"), "{stderr}");
    let (success, _, stderr) =
        testkit::run(&["sim", "scan", "--map", &ring_yaml(), "--pose", "1,2"]);
    assert!(!success && stderr.contains("X,Y,YAW"), "{stderr}");
    // An unknown collision rule, a start off the map or in a wall: one
    // line naming the flag or field and the value, exit 2, nothing started.
    let tmp = testkit::tmpdir("cli-bad");
    for (args, want) in [
        (
            vec!["race", "--collision", "warp"],
            vec!["--collision", "warp", "gym"],
        ),
        (
            vec!["race", "--track", "icra2025", "--start", "100,100,0"],
            vec!["start = [100, 100, 0]", "off the map"],
        ),
        (
            vec!["race", "--track", "icra2025", "--start", "0,0.6,0"],
            vec!["start = [0, 0.6, 0]", "inside a wall"],
        ),
        (
            vec!["race", "--agents-in-process", "--record"],
            vec!["--agents-in-process with --record"],
        ),
        (vec!["race", "--pin", "9999"], vec!["--pin 9999", "CPU"]),
    ] {
        let out = tmp.path().join("out");
        let o = std::process::Command::new(testkit::paddock())
            .args(&args)
            .args(["--quiet", "--out"])
            .arg(&out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        for w in want {
            assert!(err.contains(w), "{args:?}: {err}");
        }
        assert!(!out.exists(), "{args:?}: nothing may start");
    }
}

/// `sim rollout --map --collision gym` against f1tenth_gym's own rollouts
/// into walls: the collision column's first 1 at f1tenth_gym's step, the
/// states before it as f1tenth_gym's (its fixture rounds to 1e-9).
#[test]
fn sim_rollout_on_a_map_prints_f1tenth_gyms_collisions() {
    let Some(file) = testkit::shared("reference/f1tenth_gym_collisions.json") else {
        return;
    };
    let reference: Value = serde_json::from_str(&std::fs::read_to_string(file).unwrap()).unwrap();
    let tmp = testkit::tmpdir("rollout-map");
    let cmds = tmp.path().join("cmds.csv");
    let rollouts = reference["rollouts"].as_array().unwrap();
    // The first rollout of each of two tracks.
    let picked: Vec<&Value> = ["Spielberg", "Monza"]
        .iter()
        .map(|t| rollouts.iter().find(|r| r["track"] == *t).unwrap())
        .collect();
    for r in picked {
        let track = r["track"].as_str().unwrap();
        let map = testkit::shared(&format!("tracks/{track}/{track}_map.yaml")).unwrap();
        let start: Vec<f64> = serde_json::from_value(r["start"].clone()).unwrap();
        let commands: Vec<[f64; 2]> = serde_json::from_value(r["commands"].clone()).unwrap();
        let states: Vec<[f64; 7]> = serde_json::from_value(r["states"].clone()).unwrap();
        let flags: Vec<u8> = serde_json::from_value(r["collisions"].clone()).unwrap();
        write_commands(&cmds, &commands);
        let out = ok(&[
            "sim",
            "rollout",
            "--map",
            map.to_str().unwrap(),
            "--start",
            &format!("{},{},{}", start[0], start[1], start[2]),
            "--collision",
            "gym",
            "--commands",
            cmds.to_str().unwrap(),
        ]);
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(lines[0], "x,y,steer,v,yaw,yaw_rate,slip,collision");
        assert_eq!(lines.len(), commands.len() + 1, "{track}");
        let got: Vec<Vec<f64>> = lines[1..]
            .iter()
            .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
            .collect();
        assert!(got.iter().all(|row| row.len() == 8));
        let theirs = flags.iter().position(|&c| c == 1).unwrap();
        let ours = got.iter().position(|row| row[7] == 1.0);
        assert_eq!(ours, Some(theirs), "{track}: first collision step");
        for (k, (row, want)) in got.iter().zip(&states).take(theirs + 1).enumerate() {
            for j in 0..7 {
                assert!(
                    (row[j] - want[j]).abs() < 1e-6,
                    "{track} step {k} state {j}: {} vs {}",
                    row[j],
                    want[j]
                );
            }
        }
        // At the collision f1tenth_gym zeroes speed, yaw, yaw rate and slip.
        assert_eq!(&got[theirs][3..7], &[0.0, 0.0, 0.0, 0.0]);
    }
}

#[test]
fn track_centerline_writes_the_extracted_loop_and_bad_starts_are_refused() {
    let tmp = testkit::tmpdir("cli-centerline");
    let out = tmp.path().join("icra2025_centerline.csv");
    let map = testkit::root().join("configs/tracks/icra2025/icra2025_map.yaml");
    let v: Value = serde_json::from_str(&ok(&[
        "track",
        "centerline",
        map.to_str().unwrap(),
        "--start",
        "0,0,0",
        "--out",
        out.to_str().unwrap(),
    ]))
    .unwrap();
    assert!(v["length_m"].as_f64().unwrap() > 100.0, "{v}");
    let cl = arena::centerline::Centerline::load(&out).unwrap();
    assert_eq!(cl.len() as u64, v["points"].as_u64().unwrap());
    // A start outside the track (free, but no loop round it), and starts
    // that are not X,Y,YAW.
    let (success, _, err) = testkit::run(&[
        "track",
        "centerline",
        map.to_str().unwrap(),
        "--start",
        "-1.9,-0.9,0",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        !success && err.contains("no closed corridor") && err.lines().count() == 1,
        "{err}"
    );
    for bad in ["1,2", "a,b,c", "0,0,inf"] {
        let (success, _, err) = testkit::run(&["race", "--start", bad, "--quiet"]);
        assert!(!success && err.contains("--start"), "{bad}: {err}");
    }
    for flag in ["--view", "--foxglove"] {
        let (success, _, err) = testkit::run(&["race", flag, "nowhere", "--quiet"]);
        assert!(
            !success && err.contains(&format!("{flag} \"nowhere\"")) && err.lines().count() == 1,
            "{err}"
        );
    }
}

#[test]
fn teams_are_added_listed_and_removed_with_private_files_zenoh_reads() {
    let Some(py) = testkit::python(&["zenoh"]) else {
        return;
    };
    use std::os::unix::fs::PermissionsExt;
    let tmp = testkit::tmpdir("teams");
    let dir = tmp.path().join("teams");
    let d = dir.to_str().unwrap();
    let ca = tmp.path().join("ca.pem");
    let pem = "-----BEGIN CERTIFICATE-----\nMIIBfake\n-----END CERTIFICATE-----\n";
    std::fs::write(&ca, pem).unwrap();
    let ca = ca.to_str().unwrap();
    let server = "tls/league.example.org:7447";
    for team in ["red", "blue"] {
        let (ok, out, err) = testkit::run(&[
            "teams", "add", team, "--server", server, "--ca", ca, "--dir", d,
        ]);
        assert!(ok && out.contains(&format!("{team}.json5")), "{err}");
    }
    let (ok, _, err) = testkit::run(&[
        "teams",
        "add",
        "watch",
        "--server",
        server,
        "--ca",
        ca,
        "--role",
        "spectator",
        "--role",
        "follower",
        "--dir",
        d,
    ]);
    assert!(ok, "{err}");
    let (ok, out, _) = testkit::run(&["teams", "list", "--dir", d]);
    assert!(ok);
    assert_eq!(
        out.lines().collect::<Vec<_>>(),
        ["blue\tracer", "red\tracer", "watch\tspectator,follower"]
    );
    let creds = std::fs::read_to_string(dir.join("credentials.txt")).unwrap();
    let red: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("red.json5")).unwrap()).unwrap();
    assert_eq!(red["mode"], "client");
    assert_eq!(red["connect"]["endpoints"], serde_json::json!([server]));
    let auth = &red["transport"]["auth"]["usrpwd"];
    assert_eq!(auth["user"], "red");
    let password = auth["password"].as_str().unwrap();
    assert!(password.len() == 32 && password.chars().all(|c| c.is_ascii_hexdigit()));
    assert!(
        creds.lines().any(|l| l == format!("red:{password}")),
        "{creds}"
    );
    let blue: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("blue.json5")).unwrap()).unwrap();
    assert_ne!(blue["transport"]["auth"]["usrpwd"]["password"], password);
    // The CA rides inline: the team needs no other file.
    let b64 = red["transport"]["link"]["tls"]["root_ca_certificate_base64"]
        .as_str()
        .unwrap();
    assert!(!b64.is_empty());
    for f in ["credentials.txt", "red.json5", "blue.json5", "roles.json"] {
        let mode = std::fs::metadata(dir.join(f)).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{f}");
    }
    // Zenoh's own config parser takes the file (it refuses unknown keys).
    let o = std::process::Command::new(py)
        .args([
            "-c",
            "import sys, zenoh; zenoh.Config.from_file(sys.argv[1]); print('ok')",
        ])
        .arg(dir.join("red.json5"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // Bad input: one line each, exit code 2, nothing written.
    let before = std::fs::read_to_string(dir.join("credentials.txt")).unwrap();
    let missing = tmp.path().join("nope.pem");
    for (args, says) in [
        (
            vec!["add", "red", "--server", server, "--ca", ca],
            "already",
        ),
        (
            vec!["add", "red team", "--server", server, "--ca", ca],
            "red team",
        ),
        (vec!["add", "green", "--server", "league:7447"], "--server"),
        (vec!["add", "green", "--server", server], "--ca"),
        (
            vec![
                "add",
                "green",
                "--server",
                server,
                "--ca",
                missing.to_str().unwrap(),
            ],
            "nope.pem",
        ),
        (
            vec![
                "add", "green", "--server", server, "--ca", ca, "--cert", ca, "--key", ca,
            ],
            "--key",
        ),
        (
            vec![
                "add", "green", "--server", "tcp/h:1", "--cert", ca, "--key", ca,
            ],
            "need --ca",
        ),
        (vec!["remove", "green"], "green"),
    ] {
        let o = std::process::Command::new(testkit::paddock())
            .arg("teams")
            .args(&args)
            .args(["--dir", d])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            o.status.code() == Some(2) && err.lines().count() == 1 && err.contains(says),
            "{args:?}: {:?} {err}",
            o.status
        );
    }
    assert_eq!(
        std::fs::read_to_string(dir.join("credentials.txt")).unwrap(),
        before
    );
    assert!(!dir.join("green.json5").exists());
    let (ok, _, err) = testkit::run(&["teams", "remove", "red", "--dir", d]);
    assert!(ok, "{err}");
    let (_, out, _) = testkit::run(&["teams", "list", "--dir", d]);
    assert_eq!(out.lines().next(), Some("blue\tracer"));
    assert!(!dir.join("red.json5").exists());
}

#[test]
fn serve_refuses_bad_leagues_teams_and_certificates_in_one_line_starting_nothing() {
    let tmp = testkit::tmpdir("serve-bad");
    let dir = tmp.path();
    let p = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let teams = p("teams");
    let (ok, _, err) = testkit::run(&[
        "teams",
        "add",
        "red",
        "--server",
        "tcp/127.0.0.1:7447",
        "--dir",
        &teams,
    ]);
    assert!(ok, "{err}");
    let league = |entrants: &str| {
        format!("name = \"l\"\ntracks = [\"paddock_ring\"]\n[head_to_head]\nlaps = 1\n{entrants}")
    };
    let remote = |name: &str, team: &str| {
        format!("[[entrants]]\nname = \"{name}\"\nagent = \"remote\"\nteam = \"{team}\"\n")
    };
    std::fs::write(dir.join("good.toml"), league(&remote("Red", "red"))).unwrap();
    std::fs::write(dir.join("unknown.toml"), league(&remote("Green", "green"))).unwrap();
    std::fs::write(dir.join("badname.toml"), league(&remote("Red", "red team"))).unwrap();
    std::fs::write(
        dir.join("twice.toml"),
        league(&(remote("Red", "red") + &remote("Red again", "red"))),
    )
    .unwrap();
    std::fs::write(dir.join("broken.toml"), "tracks = [\n").unwrap();
    std::fs::create_dir_all(dir.join("badteams")).unwrap();
    std::fs::write(dir.join("badteams/credentials.txt"), "nocolon\n").unwrap();
    std::fs::write(dir.join("key.pem"), "not a key").unwrap();
    let out = p("out");
    let tcp = ["--listen", "tcp/127.0.0.1:1"];
    for (args, says) in [
        (
            vec![p("unknown.toml"), "--teams".into(), teams.clone()],
            "entrants[0].team = \"green\": no such team",
        ),
        (
            vec![p("badname.toml"), "--teams".into(), teams.clone()],
            "\"red team\": not a name",
        ),
        (
            vec![p("twice.toml"), "--teams".into(), teams.clone()],
            "twice",
        ),
        (vec![p("broken.toml")], "broken.toml"),
        (
            vec![p("good.toml"), "--teams".into(), p("badteams")],
            "credentials.txt: line 1",
        ),
        (
            vec![
                p("good.toml"),
                "--teams".into(),
                teams.clone(),
                "--tls-cert".into(),
                p("nope.pem"),
                "--tls-key".into(),
                p("key.pem"),
            ],
            "--tls-cert",
        ),
        (
            vec![
                p("good.toml"),
                "--teams".into(),
                teams.clone(),
                "--listen".into(),
                "tls/127.0.0.1:1".into(),
            ],
            "needs --tls-cert",
        ),
        (
            vec![
                p("good.toml"),
                "--teams".into(),
                teams.clone(),
                "--listen".into(),
                "nowhere".into(),
            ],
            "--listen \"nowhere\": expected tls/HOST:PORT",
        ),
        (
            vec![
                p("good.toml"),
                "--teams".into(),
                teams.clone(),
                "--arena-in-router".into(),
                "--arena-process".into(),
            ],
            "'--arena-in-router' cannot be used with '--arena-process'",
        ),
    ] {
        let mut cmd = std::process::Command::new(testkit::paddock());
        cmd.arg("serve").args(&args).args(["--out", &out]);
        if !args.iter().any(|a| a == "--listen") {
            cmd.args(tcp);
        }
        let o = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            o.status.code() == Some(2) && err.lines().count() == 1 && err.contains(says),
            "{args:?}: {:?} {err}",
            o.status
        );
        assert!(!dir.join("out").exists(), "{args:?} started something");
    }
}

#[test]
fn a_zenoh_runtime_or_spin_setting_that_cannot_be_read_is_refused_in_one_line_and_a_good_one_kept()
{
    // Zenoh itself panics (or hangs, with no rx worker) at its first use
    // on these; paddock refuses them before anything starts.
    for (v, want) in [
        ("garbage(", "not Zenoh's runtime settings"),
        (
            "(rx: (worker_threads: 0))",
            "rx: worker_threads must be at least 1",
        ),
    ] {
        let o = std::process::Command::new(testkit::paddock())
            .args(["track", "list"])
            .env("ZENOH_RUNTIME", v)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{v}: {err}");
        assert!(
            err.trim().lines().count() == 1 && err.contains("ZENOH_RUNTIME") && err.contains(want),
            "{v}: {err}"
        );
        assert!(o.stdout.is_empty(), "{v}: nothing runs");
    }
    // Paddock's own spin settings (docs/protocol.md) likewise.
    for (var, v) in [
        ("PADDOCK_AGENT_SPIN_US", "abc"),
        ("PADDOCK_ARENA_SPIN_US", "10001"),
    ] {
        let o = std::process::Command::new(testkit::paddock())
            .args(["track", "list"])
            .env(var, v)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{var}={v}: {err}");
        assert!(
            err.trim().lines().count() == 1
                && err.contains(&format!("{var}=\"{v}\""))
                && err.contains("0 to 10000"),
            "{var}={v}: {err}"
        );
        assert!(o.stdout.is_empty(), "{var}={v}: nothing runs");
    }
    // A user's own settings (here Zenoh's default) are taken as they are.
    let o = std::process::Command::new(testkit::paddock())
        .args(["track", "list"])
        .env("ZENOH_RUNTIME", "()")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!o.stdout.is_empty());
}
