//! Races over real Zenoh on loopback with real processes: the arena
//! (`paddock race`), agent processes (Rust and Python), a killed agent, bad
//! drive commands, and the MCAP log read by independent decoders.

use serde_json::Value;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use zenoh::Wait;

fn results(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).expect("results.json"))
        .unwrap()
}

fn car<'a>(r: &'a Value, name: &str) -> &'a Value {
    r["cars"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["car"] == name)
        .unwrap()
}

/// One lap of paddock_esses with these agents, arena listening on `port`.
fn one_lap_race(agents: &str, port: u16, out: &Path) -> Child {
    race(
        &[
            "--agents",
            agents,
            "--laps",
            "1",
            "--track",
            "paddock_esses",
            "--port",
            &port.to_string(),
        ],
        out,
    )
}

fn race(args: &[&str], out: &Path) -> Child {
    Command::new(testkit::paddock())
        .arg("race")
        .args(args)
        .args(["--quiet", "--out", out.to_str().unwrap()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn the_default_race_finishes_with_every_lap_counted() {
    let _serial = testkit::serial();
    let tmp = testkit::tmpdir("default");
    let out = tmp.path().to_path_buf();
    let o = testkit::wait(race(&[], &out), Duration::from_secs(240));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = results(&out);
    assert_eq!(r["mode"], "lockstep");
    assert_eq!(r["laps"], 3);
    let cars = r["cars"].as_array().unwrap();
    assert_eq!(cars.len(), 3);
    for c in cars {
        assert_eq!(c["finished"], true, "{c}");
        assert_eq!(c["lap_times"].as_array().unwrap().len(), 3, "{c}");
        assert_eq!(c["agent"], "ftg");
        for key in [
            "position",
            "total_time",
            "collisions",
            "mean_abs_steer_rate",
            "abs_mean_steer_rate",
            "missed_deadlines",
            "rejected_commands",
        ] {
            assert!(c[key].is_number(), "{key} missing in {c}");
        }
    }
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("pos") && stdout.contains("car1"),
        "{stdout}"
    );
    assert!(out.join("race.mcap").metadata().unwrap().len() > 1000);
    // The log holds each lap event once, scans at 10 Hz and odometry at
    // 25 Hz of the 100 Hz race, and every drive command.
    let path = out.join("race.mcap");
    let bytes = wire::log::read(&path).unwrap();
    let (mut laps, mut scans, mut odoms, mut drives) = (0, 0, 0, 0);
    for m in wire::log::messages(&path, &bytes).unwrap() {
        let m = m.unwrap();
        match m.channel.topic.as_str() {
            "/events" => {
                let ev: wire::json::RaceEvent = serde_json::from_slice(&m.data).unwrap();
                laps += matches!(ev, wire::json::RaceEvent::Lap { .. }) as usize;
            }
            "/car1/scan" => scans += 1,
            "/car1/odom" => odoms += 1,
            "/car1/drive" => drives += 1,
            _ => {}
        }
    }
    assert_eq!(laps, 9, "each lap event once");
    let ticks = (cars[0]["total_time"].as_f64().unwrap() * 100.0).round() as i64;
    assert!(
        (drives as i64 - ticks).abs() <= 1,
        "{drives} drives, {ticks} ticks"
    );
    assert!(
        (scans as i64 - ticks / 10).abs() <= 1,
        "{scans} scans, {ticks} ticks"
    );
    assert!(
        (odoms as i64 - ticks / 4).abs() <= 1,
        "{odoms} odometry, {ticks} ticks"
    );
}

#[test]
fn a_python_agent_completes_a_lockstep_race() {
    let _serial = testkit::serial();
    let Some(py) = testkit::python(&["zenoh", "numpy"]) else {
        return;
    };
    let tmp = testkit::tmpdir("python");
    let out = tmp.path().to_path_buf();
    let port = testkit::free_port();
    let arena = one_lap_race("external", port, &out);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/python/ftg_agent.py");
    let agent = Command::new(py)
        .arg(script)
        .args([
            "--race",
            "paddock",
            "--car",
            "car1",
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let o = testkit::wait(arena, Duration::from_secs(120));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let a = testkit::wait(agent, Duration::from_secs(30));
    let r = results(&out);
    let c = car(&r, "car1");
    assert_eq!(c["finished"], true, "{c}");
    assert_eq!(c["agent"], "external");
    assert_eq!(c["lap_times"].as_array().unwrap().len(), 1);
    // The agent answered (nearly) every tick within the deadline.
    let ticks: Value = serde_json::from_slice(&a.stdout).unwrap_or(Value::Null);
    assert!(ticks["ticks"].as_u64().unwrap_or(0) > 1000, "{ticks}");
    assert!(c["missed_deadlines"].as_u64().unwrap() < 20, "{c}");
}

#[test]
fn killing_an_agent_retires_its_car_and_the_race_still_ends() {
    let _serial = testkit::serial();
    let tmp = testkit::tmpdir("kill");
    let out = tmp.path().to_path_buf();
    let port = testkit::free_port();
    let arena = one_lap_race("ftg,external", port, &out);
    let mut victim = Command::new(testkit::paddock())
        .args([
            "agent",
            "ftg",
            "--race",
            "paddock",
            "--car",
            "car2",
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Let the race run a while, then kill the external agent.
    let session = zenoh::open(client(port)).wait().unwrap();
    let status = session
        .declare_subscriber("paddock/paddock/status")
        .wait()
        .unwrap();
    let start = Instant::now();
    loop {
        let s = status.recv_timeout(Duration::from_secs(1)).unwrap();
        if let Some(s) = s {
            let v: Value = serde_json::from_slice(&s.payload().to_bytes()).unwrap();
            if v["time"].as_f64().unwrap() > 3.0 {
                break;
            }
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the race never got going"
        );
    }
    victim.kill().unwrap();
    victim.wait().unwrap();
    let o = testkit::wait(arena, Duration::from_secs(120));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = results(&out);
    let killed = car(&r, "car2");
    assert_eq!(killed["retired"], true, "{killed}");
    assert_eq!(killed["finished"], false);
    assert!(killed["total_time"].as_f64().unwrap() >= 3.0);
    assert_eq!(car(&r, "car1")["finished"], true);
}

/// A client session to the arena on `port`: it waits for the arena to
/// listen and retries every 50 ms (a one-lap race is over in 2 s).
fn client(port: u16) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"peer\"".to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("connect/endpoints", format!("[\"tcp/127.0.0.1:{port}\"]")),
        ("connect/timeout_ms", "-1".into()),
        (
            "connect/retry",
            "{period_init_ms: 50, period_max_ms: 200}".into(),
        ),
    ] {
        c.insert_json5(k, &v).unwrap();
    }
    c
}

#[test]
fn garbage_and_nan_drive_commands_are_counted_and_ignored_and_the_log_decodes() {
    let Some(py) = testkit::python(&["mcap", "mcap_ros2", "rosbags"]) else {
        return;
    };
    let _serial = testkit::serial();
    let tmp = testkit::tmpdir("garbage");
    let out = tmp.path().to_path_buf();
    let port = testkit::free_port();
    let arena = race(
        &[
            "--agents",
            "ftg",
            "--laps",
            "1",
            "--track",
            "paddock_esses",
            "--noise-std",
            "0",
            "--port",
            &port.to_string(),
        ],
        &out,
    );
    let session = zenoh::open(client(port)).wait().unwrap();
    let scans = session
        .declare_subscriber("paddock/paddock/car1/scan")
        .wait()
        .unwrap();
    // Wait until the race runs.
    let first = scans
        .recv_timeout(Duration::from_secs(60))
        .unwrap()
        .expect("no scan within 60 s");
    let scan = wire::LaserScan::decode(&first.payload().to_bytes()).unwrap();
    let drive = session
        .declare_publisher("paddock/paddock/car1/drive")
        .wait()
        .unwrap();
    let nan = |steer: f32, speed: f32, stamp: wire::Time| {
        wire::AckermannDriveStamped {
            header: wire::Header {
                stamp,
                frame_id: "car1".into(),
            },
            steering_angle: steer,
            speed,
            ..Default::default()
        }
        .encode()
    };
    for i in 0..5u8 {
        drive.put(vec![0xde, 0xad, i]).wait().unwrap(); // undecodable
        drive
            .put(nan(f32::NAN, 3.0, scan.header.stamp))
            .wait()
            .unwrap();
        drive
            .put(nan(0.1, f32::INFINITY, scan.header.stamp))
            .wait()
            .unwrap();
        drive
            .put(nan(
                0.0,
                2.0,
                wire::Time {
                    sec: 9999,
                    nanosec: 0,
                },
            ))
            .wait()
            .unwrap(); // wrong stamp
    }
    drop(drive);
    let o = testkit::wait(arena, Duration::from_secs(120));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = results(&out);
    let c = car(&r, "car1");
    assert_eq!(c["finished"], true, "{c}");
    let rejected = c["rejected_commands"].as_u64().unwrap();
    let missed = c["missed_deadlines"].as_u64().unwrap();
    assert!(
        rejected >= 20 && rejected <= 20 + missed,
        "rejected {rejected}, missed {missed}"
    );
    assert_eq!(c["collisions"], 0);

    // The log: read by the `mcap` package, decoded by two independent decoders.
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_mcap.py");
    let o = Command::new(py)
        .arg(script)
        .arg(out.join("race.mcap"))
        .arg("car1")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    let counts = &v["counts"];
    let ticks = (c["total_time"].as_f64().unwrap() * 100.0).round() as u64;
    // The default log rates: scans at 10 Hz, odometry at 25 Hz of the 100 Hz race.
    for (topic, every) in [("/car1/scan", 10), ("/car1/odom", 4)] {
        let n = counts[topic].as_u64().unwrap();
        assert!(
            n.abs_diff(ticks / every) <= 1,
            "{topic}: {n} messages for {ticks} ticks"
        );
    }
    assert!(counts["/car1/drive"].as_u64().unwrap() + missed >= ticks - 1);
    assert_eq!(counts["/map"], 1);
    assert!(counts["/events"].as_u64().unwrap() >= 3);
    assert!(counts["/status"].as_u64().unwrap() >= 1);
    assert_eq!(v["schemas"]["/car1/scan"], "sensor_msgs/msg/LaserScan");
    assert_eq!(v["schemas"]["/map"], "nav_msgs/msg/OccupancyGrid");
    // The car's transforms and outline at 10 Hz (decoded above by their
    // own schemas, as Foxglove reads them).
    for (topic, ty) in [
        ("/tf", "tf2_msgs/msg/TFMessage"),
        ("/footprints", "visualization_msgs/msg/MarkerArray"),
    ] {
        let n = counts[topic].as_u64().unwrap();
        assert!(
            n.abs_diff(ticks / 10) <= 1,
            "{topic}: {n} for {ticks} ticks"
        );
        assert_eq!(v["schemas"][topic], ty);
    }
    assert!(v["map"]["walls"].as_u64().unwrap() > 0);
    // Both decoders agree, and the ranges are the arena's: the scan at the
    // logged pose, recomputed by `paddock sim scan`.
    let ranges: Vec<f64> = serde_json::from_value(v["scan"]["ranges"].clone()).unwrap();
    let other: Vec<f64> = serde_json::from_value(v["scan_rosbags"].clone()).unwrap();
    assert_eq!(ranges, other);
    assert_eq!(v["scan"]["stamp"], v["odom"]["stamp"]);
    let pose: Vec<f64> = serde_json::from_value(v["odom"]["pose"].clone()).unwrap();
    let map = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs/tracks/paddock_esses/paddock_esses_map.yaml");
    let want = testkit::sim_scan(map.to_str().unwrap(), &pose, &[]);
    assert_eq!(ranges.len(), 1080);
    let close = testkit::beams_matching(&ranges, &want);
    assert!(
        close >= 1075,
        "{close} of 1080 beams match the arena's scan"
    );
}

#[test]
fn ftg_drives_spielberg_like_the_paper() {
    let _serial = testkit::serial();
    let Some(shared) = testkit::shared("tracks/Spielberg/Spielberg_map.yaml") else {
        return;
    };
    let tmp = testkit::tmpdir("spielberg");
    let out = tmp.path().to_path_buf();
    let track = shared.to_str().unwrap();
    let o = testkit::wait(
        race(
            &[
                "--agents",
                "ftg",
                "--laps",
                "2",
                "--track",
                track,
                "--noise-std",
                "0",
                "--mode",
                "lockstep",
            ],
            &out,
        ),
        Duration::from_secs(300),
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = results(&out);
    let c = car(&r, "car1");
    assert_eq!(c["collisions"], 0, "{c}");
    let laps: Vec<f64> = serde_json::from_value(c["lap_times"].clone()).unwrap();
    assert_eq!(laps.len(), 2);
    for lap in laps {
        assert!((lap - 71.2).abs() <= 0.03 * 71.2, "lap {lap} s vs 71.2 s");
    }
}

#[test]
fn bench_loop_prints_its_figures() {
    let _serial = testkit::serial();
    let o = Command::new(testkit::paddock())
        .args(["bench", "loop", "--agents", "2", "--ticks", "300"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["agents"], 2);
    assert_eq!(v["ticks"], 300);
    // Plausible on any machine that runs the suite, loaded or not (here:
    // round trip p50 about 150 us, FTG 13 us, 1,500 ticks/s): a figure
    // outside these is a broken timer or unit, not a slow machine.
    let f = |k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} missing: {v}"));
    let (p50, p99, policy, tps) = (
        f("round_trip_us_p50"),
        f("round_trip_us_p99"),
        f("policy_us_p50"),
        f("ticks_per_second"),
    );
    assert!((5.0..200_000.0).contains(&p50), "round_trip_us_p50: {v}");
    assert!(p99 >= p50 && p99 < 5e6, "round_trip_us_p99: {v}");
    assert!((0.5..50_000.0).contains(&policy), "policy_us_p50: {v}");
    // A round trip holds the agent's compute.
    assert!(
        p50 >= policy,
        "round trip {p50} us under the policy's {policy} us: {v}"
    );
    assert!((1.0..200_000.0).contains(&tps), "ticks_per_second: {v}");
    // Its floor, in the same run: a bare ping-pong with the loop's payloads.
    let pp = &v["ping_pong"];
    let g = |k: &str| {
        pp[k]
            .as_f64()
            .unwrap_or_else(|| panic!("ping_pong.{k} missing: {v}"))
    };
    assert_eq!(pp["rounds"], 300, "{v}");
    assert_eq!(pp["lost"], 0, "{v}");
    // Odometry and 1,080 f32 ranges out, a drive back.
    assert!(g("bytes_out") > 4320.0 && g("bytes_back") < 200.0, "{v}");
    assert!((5.0..200_000.0).contains(&g("round_trip_us_p50")), "{v}");
    assert!(g("round_trip_us_p99") >= g("round_trip_us_p50"), "{v}");
    let over = f("round_trip_over_floor_p50");
    assert!(
        (over - p50 / (g("round_trip_us_p50") + policy)).abs() < 1e-9,
        "round_trip_over_floor_p50: {v}"
    );
}

#[test]
fn bench_realtime_counts_late_ticks_of_concurrent_races() {
    let _serial = testkit::serial();
    let o = Command::new(testkit::paddock())
        .args([
            "bench",
            "realtime",
            "--races",
            "2",
            "--cars",
            "1",
            "--seconds",
            "2",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    // Two races of 2 s at 100 Hz.
    assert_eq!(v["ticks"], 400, "{v}");
    let per: Vec<(u64, u64)> = serde_json::from_value(v["per_race"].clone()).unwrap();
    assert_eq!(per.len(), 2, "{v}");
    assert!(per.iter().all(|&(t, late)| t == 200 && late <= t), "{v}");
    let late: u64 = per.iter().map(|r| r.1).sum();
    assert_eq!(v["late_ticks"], late, "{v}");
    let share = v["late_share"].as_f64().unwrap();
    assert!((share - late as f64 / 400.0).abs() < 1e-12, "{v}");
    // Real time: each command's round trip from the scan it answers, a
    // drive for most ticks.
    let (p50, p99) = (
        v["round_trip_us_p50"].as_f64().unwrap(),
        v["round_trip_us_p99"].as_f64().unwrap(),
    );
    assert!((5.0..20_000.0).contains(&p50) && p99 >= p50, "{v}");
    // Real time holds the rate: 200 ticks in about 2 s.
    let tps = v["ticks_per_second"].as_f64().unwrap();
    assert!((50.0..=101.0).contains(&tps), "{v}");
}

#[test]
fn agents_in_process_race_the_same_race_as_agent_processes() {
    let _serial = testkit::serial();
    let tmp = testkit::tmpdir("in-process");
    let run = |extra: &[&str], dir: &str| {
        let out = tmp.path().join(dir);
        let mut args = vec![
            "--agents",
            "ftg,ftg",
            "--laps",
            "1",
            "--track",
            "paddock_esses",
        ];
        args.extend(extra);
        let o = testkit::wait(race(&args, &out), Duration::from_secs(120));
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        results(&out)
    };
    let (procs, threads) = (run(&[], "procs"), run(&["--agents-in-process"], "threads"));
    let ticks = threads["timing"]["ticks"].as_u64().unwrap();
    assert_eq!(procs["sim_time"], threads["sim_time"]);
    for name in ["car1", "car2"] {
        let (mut a, mut b) = (car(&procs, name).clone(), car(&threads, name).clone());
        assert_eq!(b["finished"], true, "{b}");
        // The agent's own report comes from its thread as from its process.
        let st = &b["agent_stats"];
        assert!(
            st["ticks"].as_u64().unwrap() + 1 >= b["scans"].as_u64().unwrap(),
            "{st}"
        );
        assert!(st["policy_us_p50"].as_f64().unwrap() > 0.0, "{st}");
        assert!(b["scans"].as_u64().unwrap() <= ticks);
        // Everything else is the same race, to the bit: timings apart.
        for c in [&mut a, &mut b] {
            let m = c.as_object_mut().unwrap();
            m.remove("agent_stats");
            m.remove("command_age_ms");
        }
        assert_eq!(a, b, "{name}");
    }
}

#[test]
fn ctrl_c_ends_the_race_cleanly_and_keeps_the_log() {
    for extra in [None, Some("--agents-in-process")] {
        ctrl_c_ends_the_race(extra);
    }
}

fn ctrl_c_ends_the_race(extra: Option<&str>) {
    let _serial = testkit::serial();
    let tmp = testkit::tmpdir("ctrlc");
    let out = tmp.path().to_path_buf();
    let mut args = vec!["--agents", "ftg", "--laps", "5"];
    args.extend(extra);
    let child = race(&args, &out);
    // Wait until the race has started writing its log.
    let start = Instant::now();
    while out
        .join("race.mcap")
        .metadata()
        .map(|m| m.len())
        .unwrap_or(0)
        < 100_000
    {
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the race never started"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .unwrap()
        .success());
    let o = testkit::wait(child, Duration::from_secs(30));
    assert!(
        o.status.success(),
        "{extra:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let r = results(&out);
    let c = car(&r, "car1");
    assert_eq!(c["finished"], false);
    assert!(r["sim_time"].as_f64().unwrap() > 0.0);
    // The log was finished properly: its footer magic is in place.
    let log = std::fs::read(out.join("race.mcap")).unwrap();
    assert_eq!(&log[log.len() - 8..], b"\x89MCAP0\r\n");
}

#[test]
fn a_realtime_race_ticks_on_the_wall_clock() {
    let _serial = testkit::serial();
    let tmp = testkit::tmpdir("realtime");
    let out = tmp.path().to_path_buf();
    let started = Instant::now();
    let o = testkit::wait(
        race(
            &["--agents", "ftg", "--mode", "realtime", "--time-limit", "2"],
            &out,
        ),
        Duration::from_secs(60),
    );
    let wall = started.elapsed().as_secs_f64();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = results(&out);
    assert_eq!(r["mode"], "realtime");
    assert!((r["sim_time"].as_f64().unwrap() - 2.0).abs() < 0.02, "{r}");
    // Two sim seconds take at least two wall seconds (plus start-up).
    assert!(wall >= 2.0, "{wall} s");
    let c = car(&r, "car1");
    assert!(
        c["progress_m"].as_f64().unwrap() > 3.0,
        "the car did not drive: {c}"
    );
    // What a busy machine cannot change: a scan each tick of the 2 s, and
    // at most one command taken per scan (late ones are the machine's).
    let (scans, commands) = (
        c["scans"].as_u64().unwrap(),
        c["commands"].as_u64().unwrap(),
    );
    assert!((199..=201).contains(&scans), "{c}");
    assert!(commands >= 1 && commands <= scans, "{c}");
}
