//! Hardening, tried as a hostile tester would: numbers nobody checked,
//! every way of stopping, readers that would slow a race, and failures
//! that used to pass quietly. Real processes, real files, real Zenoh; one
//! test at a time (the slow-reader test compares ticks per second).

use serde_json::Value;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use zenoh::Wait;

fn paddock() -> Command {
    Command::new(testkit::paddock())
}

/// `paddock ARGS`: (exit code, stderr).
fn code(args: &[&str]) -> (i32, String) {
    let o = paddock().args(args).output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.display().to_string()
}

fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
}

/// Sends `sig` to `child` and waits at most `within` for it to end (killed
/// and a failure otherwise, naming the case `what`): its status and
/// standard error.
fn signal_and_wait(
    child: &mut Child,
    sig: &str,
    within: Duration,
    what: &dyn std::fmt::Debug,
) -> (std::process::ExitStatus, String) {
    signal(child, sig);
    let asked = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if asked.elapsed() > within {
            let _ = child.kill();
            panic!("{what:?}: still running {within:?} after {sig}");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    (status, err)
}

/// Processes whose command line holds `needle`.
fn processes_with(needle: &str) -> usize {
    let out = Command::new("pgrep").args(["-f", needle]).output().unwrap();
    String::from_utf8_lossy(&out.stdout).lines().count()
}

#[test]
fn every_bad_number_is_one_line_exit_2_and_nothing_starts() {
    let _s = testkit::serial();
    let tmp = testkit::tmpdir("badnum");
    let d = tmp.path();
    let cases: &[(&str, &str)] = &[
        ("rate_hz = 1e12", "rate_hz = 1000000000000"),
        ("rate_hz = 1e-12", "rate_hz = 0.000000000001"),
        ("start_timeout_s = -1", "start_timeout_s = -1"),
        ("start_timeout_s = nan", "start_timeout_s = NaN"),
        ("deadline_ms = 1e30", "deadline_ms = 1"),
        ("time_limit = -5", "time_limit = -5"),
        ("laps = 0", "laps = 0"),
        ("[lidar]\nbeams = 0", "lidar.beams = 0"),
        ("[lidar]\nbeams = 100000000", "lidar.beams = 100000000"),
        ("[lidar]\nfov = -1.0", "lidar.fov = -1"),
        ("[lidar]\nmax_range = -3.0", "lidar.max_range = -3"),
        ("[lidar]\nnoise_std = -0.5", "lidar.noise_std = -0.5"),
        ("[vehicle]\nm = 0", "cars[0].vehicle.m = 0"),
    ];
    for (i, (body, want)) in cases.iter().enumerate() {
        let cfg = write(d, &format!("bad{i}.toml"), body);
        let out = d.join(format!("out{i}"));
        let started = Instant::now();
        let (c, err) = code(&["race", &cfg, "--quiet", "--out", out.to_str().unwrap()]);
        assert_eq!(c, 2, "{body}: {err}");
        let line = err.trim();
        assert!(!line.contains('\n'), "{body}: one line: {err}");
        assert!(
            line.contains(&cfg) && line.contains(want) && line.contains("expected"),
            "{body}: {err}"
        );
        assert!(!out.exists(), "{body}: nothing may start");
        assert!(
            started.elapsed() < Duration::from_secs(5),
            "{body}: refused at once"
        );
    }
    // A tournament's time limit, refused before any race starts.
    let t = write(
        d,
        "t.toml",
        "tracks = [\"paddock_ring\"]\ntime_limit = -1000\n[time_trial]\nlaps = 1\n[[entrants]]\nname = \"FTG\"\nagent = \"ftg\"\n",
    );
    let out = d.join("tour");
    let (c, err) = code(&["tournament", &t, "--quiet", "--out", out.to_str().unwrap()]);
    assert_eq!(c, 2, "{err}");
    assert!(err.contains("time_limit = -1000") && !out.exists(), "{err}");
    // Flags are checked the same way.
    let (c, err) = code(&[
        "race",
        "--laps",
        "0",
        "--quiet",
        "--out",
        d.join("f").to_str().unwrap(),
    ]);
    assert!(c == 2 && err.contains("laps = 0"), "{err}");
    let (c, err) = code(&[
        "sim",
        "scan",
        "--map",
        "paddock_ring",
        "--pose",
        "0,0,0",
        "--beams",
        "100000000",
    ]);
    assert!(c == 2 && err.contains("beams = 100000000"), "{err}");
    // The benches' own numbers, refused before anything starts.
    for (args, want) in [
        (
            &["bench", "sim", "--track", "paddock_ring", "--threads", "0"][..],
            "threads = 0",
        ),
        (
            &[
                "bench",
                "sim",
                "--track",
                "paddock_ring",
                "--threads",
                "1000",
            ][..],
            "threads = 1000",
        ),
        (&["bench", "realtime", "--races", "0"][..], "races = 0"),
        (
            &["bench", "realtime", "--races", "1000"][..],
            "races = 1000",
        ),
        (&["bench", "realtime", "--cars", "0"][..], "cars = 0"),
        (&["bench", "realtime", "--seconds", "0"][..], "seconds = 0"),
        (
            &["bench", "realtime", "--seconds", "nan"][..],
            "seconds = NaN",
        ),
    ] {
        let started = Instant::now();
        let (c, err) = code(args);
        assert!(c == 2 && err.contains(want), "{args:?}: {c} {err}");
        assert!(!err.trim().contains('\n'), "{args:?}: one line: {err}");
        assert!(
            started.elapsed() < Duration::from_secs(5),
            "{args:?}: at once"
        );
    }
}

/// A PNG that says it is `w` x `h` pixels and holds almost no data: what
/// a reader that decoded before checking the size would choke on.
fn png_header(w: u32, h: u32) -> Vec<u8> {
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut chunk = |kind: &[u8], data: &[u8]| {
        png.extend((data.len() as u32).to_be_bytes());
        let body: Vec<u8> = kind.iter().chain(data).copied().collect();
        png.extend(&body);
        png.extend(crc32fast::hash(&body).to_be_bytes());
    };
    let mut ihdr = w.to_be_bytes().to_vec();
    ihdr.extend(h.to_be_bytes());
    ihdr.extend([8, 0, 0, 0, 0]);
    chunk(b"IHDR", &ihdr);
    chunk(b"IDAT", &[0x78, 0x9c]);
    chunk(b"IEND", &[]);
    png
}

#[test]
fn maps_and_centerlines_past_the_limits_are_refused_with_the_limit_named() {
    let _s = testkit::serial();
    let tmp = testkit::tmpdir("large");
    let d = tmp.path();
    std::fs::write(d.join("big_map.png"), png_header(20_000, 20_000)).unwrap();
    let yaml = write(
        d,
        "big_map.yaml",
        "image: big_map.png\nresolution: 0.05\norigin: [0, 0, 0]\n",
    );
    write(d, "big_centerline.csv", "0,0,1,1\n10,0,1,1\n10,10,1,1\n");
    let started = Instant::now();
    let (c, err) = code(&[
        "race",
        "--track",
        &yaml,
        "--quiet",
        "--out",
        d.join("o1").to_str().unwrap(),
    ]);
    assert!(
        c != 0 && err.contains("20000 x 20000") && err.contains("PADDOCK_MAX_MAP_PIXELS"),
        "{err}"
    );
    assert!(
        started.elapsed() < Duration::from_secs(3),
        "refused before decoding"
    );
    let csv = write(
        d,
        "far_centerline.csv",
        "0,0,1,1\n1e7,0,1,1\n1e7,1e7,1,1\n0,1e7,1,1\n",
    );
    let (c, err) = code(&[
        "race",
        "--track",
        &csv,
        "--quiet",
        "--out",
        d.join("o2").to_str().unwrap(),
    ]);
    assert!(
        c != 0 && err.contains("PADDOCK_MAX_TRACK_EXTENT_M"),
        "{err}"
    );
    // A real track loads with the limits as they are.
    let (c, err) = code(&["sim", "scan", "--map", "paddock_grand", "--pose", "0,0,0"]);
    assert_eq!(c, 0, "{err}");
}

#[test]
fn sigterm_and_sighup_end_a_race_as_ctrl_c_does() {
    let _s = testkit::serial();
    for sig in ["-TERM", "-HUP"] {
        let tmp = testkit::tmpdir("sig");
        let out = tmp.path().join("race");
        let child = paddock()
            .args([
                "race",
                "--laps",
                "50",
                "--quiet",
                "--out",
                out.to_str().unwrap(),
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_secs(4));
        signal(&child, sig);
        let o = testkit::wait(child, Duration::from_secs(20));
        assert!(
            o.status.success(),
            "{sig}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let r: Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap())
                .unwrap();
        let cars = r["cars"].as_array().unwrap();
        assert_eq!(cars.len(), 3);
        assert!(
            cars.iter().all(|c| c["progress_m"].as_f64().unwrap() > 1.0),
            "{sig}: {r}"
        );
        let log = std::fs::read(out.join("race.mcap")).unwrap();
        assert!(wire::log::is_finished(&log), "{sig}: the log is finished");
    }
}

#[test]
fn after_kill_9_the_agents_go_and_the_log_is_read_back() {
    let _s = testkit::serial();
    let Some(py) = testkit::python(&["mcap"]) else {
        return;
    };
    let tmp = testkit::tmpdir("kill9");
    let out = tmp.path().join("race");
    let name = format!("k9-{}", std::process::id());
    let child = paddock()
        .args([
            "race",
            "--laps",
            "50",
            "--quiet",
            "--name",
            &name,
            "--out",
            out.to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Killed once the log holds a few closed chunks (however fast the
    // machine races): 1 MB on disk, zstd chunks of 1 MiB uncompressed.
    let log = out.join("race.mcap");
    let started = Instant::now();
    while log.metadata().map_or(0, |m| m.len()) < 1_000_000 {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "the race wrote no 1 MB of log in 120 s"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(
        processes_with(&format!("agent ftg --race {name}")),
        3,
        "three agents race"
    );
    signal(&child, "-KILL");
    let on_disk = log.metadata().unwrap().len();
    let killed = Instant::now();
    // The behaviour is a time (the parent-death signal: gone in about
    // 50 ms here); 2 s is a margin of over 5x.
    while processes_with(&format!("agent ftg --race {name}")) > 0 {
        assert!(
            killed.elapsed() < Duration::from_secs(2),
            "agents outlived their race by 2 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(testkit::wait(child, Duration::from_secs(5)));
    let read = |p: &Path| {
        Command::new(py)
            .args(["-c", "import sys\nfrom mcap.reader import make_reader\nprint(sum(1 for _ in make_reader(open(sys.argv[1], 'rb')).iter_messages()))"])
            .arg(p)
            .output()
            .unwrap()
    };
    let before = read(&log);
    assert!(
        !before.status.success(),
        "an unfinished log: the standard reader fails on it"
    );
    let o = paddock()
        .args(["log", "repair"])
        .arg(&log)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rep: Value = serde_json::from_slice(&o.stdout).unwrap();
    let after = read(&log);
    assert!(
        after.status.success(),
        "{}",
        String::from_utf8_lossy(&after.stderr)
    );
    let n: u64 = String::from_utf8_lossy(&after.stdout)
        .trim()
        .parse()
        .unwrap();
    assert_eq!(n, rep["messages"].as_u64().unwrap());
    // Every closed chunk is kept: at most the one being written is cut
    // (a chunk closes at 1 MiB uncompressed or once a second, whichever
    // first), and a megabyte of zstd chunks holds thousands of messages
    // (measured: 4,106 in 1.2 MB).
    let (bytes_in, bytes_out) = (
        rep["bytes_in"].as_u64().unwrap(),
        rep["bytes_out"].as_u64().unwrap(),
    );
    assert!(bytes_in >= on_disk, "{rep}: {on_disk} bytes at the kill");
    assert!(
        bytes_out + (1 << 20) >= bytes_in,
        "more than a chunk was cut: {rep}"
    );
    assert!(n > 1_000, "recovered {n} messages of {on_disk} bytes");
    eprintln!("kill -9 at {on_disk} bytes: {n} messages recovered, {rep}");
}

#[test]
fn an_agent_leaves_within_2_s_when_its_arena_is_killed() {
    let _s = testkit::serial();
    let tmp = testkit::tmpdir("arena-gone");
    let d = tmp.path();
    let port = testkit::free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let cfg = write(
        d,
        "r.toml",
        "name = \"gone\"\nlaps = 50\n[[cars]]\nname = \"car1\"\nagent = \"external\"\n",
    );
    let arena = paddock()
        .args([
            "arena",
            "--config",
            &cfg,
            "--listen",
            &ep,
            "--quiet",
            "--out",
            d.join("o").to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Not the arena's child: only the arena's liveliness can tell it to go.
    let agent = paddock()
        .args([
            "agent",
            "ftg",
            "--race",
            "gone",
            "--car",
            "car1",
            "--connect",
            &ep,
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Killed once the race has been on a while (its log growing).
    let log = d.join("o/race.mcap");
    let started = Instant::now();
    while log.metadata().map_or(0, |m| m.len()) < 200_000 {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "the race did not start in 120 s"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    signal(&arena, "-KILL");
    let killed = Instant::now();
    let o = testkit::wait(agent, Duration::from_secs(10));
    let took = killed.elapsed();
    // The behaviour is a time (the arena's liveliness token goes with its
    // link: the agent leaves in about 0.1 s here); 2 s is over 5x that.
    assert!(
        took < Duration::from_secs(2),
        "the agent left {took:?} after its arena died"
    );
    let stats: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(stats["ticks"].as_u64().unwrap() > 0, "{stats}");
    drop(testkit::wait(arena, Duration::from_secs(5)));
}

#[test]
fn a_slow_reader_cannot_hold_the_race_and_keeps_its_link() {
    let _s = testkit::serial();
    let tmp = testkit::tmpdir("slow");
    let port = testkit::free_port();
    let name = format!("slow{}", std::process::id());
    let mut child = paddock()
        .args([
            "race", "--agents", "ftg,ftg", "--laps", "3", "--quiet", "--name", &name,
        ])
        .args([
            "--port",
            &port.to_string(),
            "--out",
            tmp.path().to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").unwrap();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    c.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
        .unwrap();
    c.insert_json5("connect/timeout_ms", "-1").unwrap();
    let s = zenoh::open(c).wait().unwrap();
    let count = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let k = count.clone();
    let _sub = s
        .declare_subscriber(format!("paddock/{name}/**"))
        .callback(move |_| {
            k.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            std::thread::sleep(Duration::from_millis(50));
        })
        .wait()
        .unwrap();
    // While the race runs, the link to the arena stays open.
    let start = Instant::now();
    let (mut seen_peer, mut linked) = (false, true);
    while child.try_wait().unwrap().is_none() && start.elapsed() < Duration::from_secs(300) {
        let peers = s.info().peers_zid().wait().count();
        seen_peer |= peers > 0;
        if seen_peer && peers == 0 && child.try_wait().unwrap().is_none() {
            linked = false;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let got = count.load(std::sync::atomic::Ordering::Relaxed);
    assert!(
        child.wait().unwrap().success(),
        "the race did not end in 300 s"
    );
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(tmp.path().join("results.json")).unwrap())
            .unwrap();
    let ticks = (r["sim_time"].as_f64().unwrap() * 100.0).round() as usize;
    eprintln!(
        "{ticks} ticks; the 50 ms-per-sample reader read {got} samples; {}",
        r["timing"]
    );
    assert!(got > 10, "the slow reader read {got} samples");
    assert!(linked, "the slow reader's link was closed");
    for c in r["cars"].as_array().unwrap() {
        assert_eq!(c["finished"], true, "{c}");
    }
    // Counted, not timed: every tick publishes at least a scan and an
    // odometry of each car on the reader's keys (4 samples), and the
    // reader takes at most one sample per 50 ms. A race held to its pace
    // would tick at most once per sample read (plus what the buffers
    // hold); this one ticked far more often. How much it slowed is a
    // benchmark's figure: `paddock bench loop --slow-reader`.
    assert!(
        ticks >= 3 * got,
        "{ticks} ticks for {got} samples read: the reader held the race"
    );
}

#[test]
fn an_agent_that_cannot_start_fails_its_race_at_once_with_its_error() {
    let _s = testkit::serial();
    let tmp = testkit::tmpdir("agentfail");
    let d = tmp.path();
    std::fs::write(d.join("w.safetensors"), b"not weights").unwrap();
    let cfg = write(
        d,
        "r.toml",
        &format!(
            "name = \"nostart\"\nlaps = 1\n[[cars]]\nname = \"car1\"\nagent = \"resmlp\"\nparams = {{ weights = \"{}\" }}\n",
            d.join("w.safetensors").display()
        ),
    );
    let started = Instant::now();
    let (c, err) = code(&[
        "race",
        &cfg,
        "--quiet",
        "--out",
        d.join("o").to_str().unwrap(),
    ]);
    assert_ne!(c, 0, "{err}");
    assert!(
        err.contains("the agent of car1 exited") && err.contains("w.safetensors"),
        "{err}"
    );
    assert!(
        started.elapsed() < Duration::from_secs(10),
        "not the 30 s start timeout"
    );
}

#[test]
fn a_tournament_whose_races_fail_writes_its_report_and_exits_non_zero() {
    let _s = testkit::serial();
    let tmp = testkit::tmpdir("tourfail");
    let d = tmp.path();
    // A map that is all wall: it loads, but no car can start on it.
    image::GrayImage::from_pixel(200, 200, image::Luma([0u8]))
        .save(d.join("walled_map.png"))
        .unwrap();
    write(
        d,
        "walled_map.yaml",
        "image: walled_map.png\nresolution: 0.05\norigin: [-5, -5, 0]\n",
    );
    write(
        d,
        "walled_centerline.csv",
        "0,0,1,1\n3,0,1,1\n3,3,1,1\n0,3,1,1\n",
    );
    let t = write(
        d,
        "t.toml",
        &format!(
            "name = \"failing\"\ntracks = [\"{}\"]\nstart_timeout_s = 5\n[time_trial]\nlaps = 1\n[[entrants]]\nname = \"FTG\"\nagent = \"ftg\"\n",
            d.join("walled_map.yaml").display()
        ),
    );
    let out = d.join("report");
    let (c, err) = code(&[
        "tournament",
        &t,
        "--quiet",
        "--jobs",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(c, 1, "{err}");
    assert!(
        err.contains("1 of 1 races failed") && err.contains("inside a wall"),
        "{err}"
    );
    assert!(
        out.join("index.html").exists(),
        "the report is written first"
    );
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(r["failed"].as_array().unwrap().len(), 1, "{r}");
}

#[test]
fn the_trainer_starts_on_damaged_shards_repairs_what_it_can_and_says_what_it_lost() {
    let _s = testkit::serial();
    let tmp = testkit::tmpdir("shards");
    let dir = tmp.path().join("trainer");
    let data = dir.join("data");
    // Shard 0: cut to 5 bytes. Shard 1: left unfinished by a kill, after a flush.
    std::fs::create_dir_all(&data).unwrap();
    std::fs::write(data.join("shard-00000.mcap"), b"\x89MCAP").unwrap();
    {
        let (mut ds, _) = trainer::ingest::Dataset::open(&data).unwrap();
        std::fs::remove_file(data.join("shard-00000.mcap.damaged")).ok();
        let mut b = wire::SampleBatch::new("h/r/c", "paper", 256, 0);
        for i in 0..120u64 {
            b.push(
                i * 10_000_000,
                &[0.5; 256],
                1.0,
                0.0,
                0.1,
                0.5,
                0.0,
                0.0,
                2.0,
            );
        }
        ds.ingest(b, None).unwrap();
        ds.flush().unwrap();
        std::mem::forget(ds);
    }
    std::fs::write(data.join("shard-00000.mcap"), b"\x89MCAP").unwrap();
    let mut child = paddock()
        .args([
            "trainer",
            "--model",
            "pinp",
            "--no-train",
            "--quiet",
            "--listen",
        ])
        .arg(format!("tcp/127.0.0.1:{}", testkit::free_port()))
        .arg("--out")
        .arg(&dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let status = dir.join("status.json");
    let start = Instant::now();
    while !status.exists() && start.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(100));
    }
    signal(&child, "-INT");
    let _ = child.wait();
    let st: Value = serde_json::from_str(&std::fs::read_to_string(&status).unwrap()).unwrap();
    assert_eq!(st["samples"], 120, "{st}");
    let damaged = st["damaged_shards"].as_array().unwrap();
    let action = |f: &str| {
        damaged
            .iter()
            .find(|d| d["file"].as_str().unwrap().ends_with(f))
            .map(|d| d["action"].as_str().unwrap().to_string())
    };
    assert_eq!(
        action("shard-00000.mcap").as_deref(),
        Some("set aside"),
        "{st}"
    );
    assert_eq!(
        action("shard-00001.mcap").as_deref(),
        Some("repaired"),
        "{st}"
    );
    assert!(data.join("shard-00000.mcap.damaged").exists());
    assert!(wire::log::is_finished(
        &std::fs::read(data.join("shard-00001.mcap")).unwrap()
    ));
}

/// `paddock bench pong` (the far side of `bench loop`'s ping-pong), its
/// session opening towards an endpoint nobody listens on: it ends within
/// 1 s of SIGINT or SIGTERM.
#[test]
fn the_ping_pong_side_connecting_to_nobody_stops_within_a_second_of_sigint_or_sigterm() {
    let nobody = format!("tcp/127.0.0.1:{}", testkit::free_port());
    for sig in ["-INT", "-TERM"] {
        let mut child = paddock()
            .args(["bench", "pong", "--connect", &nobody])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(1500));
        assert!(child.try_wait().unwrap().is_none(), "{sig}: ended unasked");
        signal(&child, sig);
        let asked = Instant::now();
        loop {
            if child.try_wait().unwrap().is_some() {
                break;
            }
            if asked.elapsed() > Duration::from_secs(1) {
                let _ = child.kill();
                panic!("bench pong still running 1 s after {sig}");
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

/// A team's agent started while its league server is not up blocks opening
/// its session (client mode retries the router). It used to ignore SIGINT
/// and SIGTERM for good there; now it ends within 1 s of either, with or
/// without `--follow-league`.
#[test]
fn a_team_agent_still_connecting_stops_within_a_second_of_sigint_or_sigterm() {
    let tmp = testkit::tmpdir("connecting");
    let dir = tmp.path().join("teams");
    let server = format!("tcp/127.0.0.1:{}", testkit::free_port());
    let d = dir.to_str().unwrap();
    let (code, err) = code(&["teams", "add", "red", "--server", &server, "--dir", d]);
    assert_eq!(code, 0, "{err}");
    let credentials = dir.join("red.json5");
    let credentials = credentials.to_str().unwrap();
    for (extra, sig) in [
        (&["--follow-league"][..], "-INT"),
        (&["--follow-league"][..], "-TERM"),
        (&["--race", "r1"][..], "-INT"),
        (&["--race", "r1"][..], "-TERM"),
    ] {
        let mut child = paddock()
            .args([
                "agent",
                "ftg",
                "--team",
                "red",
                "--credentials",
                credentials,
            ])
            .args(extra)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // Long enough for its handlers and its open to be under way.
        std::thread::sleep(Duration::from_millis(1500));
        assert!(
            child.try_wait().unwrap().is_none(),
            "{extra:?}: the agent ended before it was asked to (the server is not up)"
        );
        let asked = Instant::now();
        let (status, err) = signal_and_wait(&mut child, sig, Duration::from_secs(1), &extra);
        assert!(err.contains("stopped"), "{extra:?} {sig}: {status} {err}");
        eprintln!(
            "{extra:?} {sig}: ended {:.0} ms after the signal ({status})",
            asked.elapsed().as_secs_f64() * 1e3
        );
    }
}

/// `paddock serve` asked to stop (SIGINT, or SIGTERM) while its first race
/// waits for a team that never joins: that race stops with its results
/// written, the second race does not start, the report covers what ran,
/// and the server exits non-zero saying so. Both layouts: the arena in the
/// server's process (the default, SIGINT) and a process of its own
/// (`--arena-process`, SIGTERM). Before, the server died at once and the
/// race's results were lost.
#[test]
fn paddock_serve_asked_to_stop_keeps_the_running_races_results_and_starts_no_other() {
    let _s = testkit::serial();
    let tmp = testkit::tmpdir("serve-stop");
    let d = tmp.path();
    let port = testkit::free_port();
    let teams = d.join("teams");
    let teams = teams.to_str().unwrap();
    let server = format!("tcp/127.0.0.1:{port}");
    let (c, err) = code(&["teams", "add", "red", "--server", &server, "--dir", teams]);
    assert_eq!(c, 0, "{err}");
    let league = d.join("league.toml");
    std::fs::write(
        &league,
        "name = \"stop\"\ntracks = [\"paddock_ring\", \"paddock_esses\"]\n\
         start_timeout_s = 120\n[time_trial]\nlaps = 1\n\
         [[entrants]]\nname = \"Red\"\nagent = \"remote\"\nteam = \"red\"\n",
    )
    .unwrap();
    for (layout, sig) in [(None, "-INT"), (Some("--arena-process"), "-TERM")] {
        let out = d.join(format!("out{sig}"));
        let mut child = paddock()
            .arg("serve")
            .arg(&league)
            .args(["--teams", teams, "--listen", &server, "--quiet", "--out"])
            .arg(&out)
            .args(layout)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // The first race's arena up and waiting for Red's agent.
        let races = out.join("races");
        let started = Instant::now();
        let first = loop {
            let dirs: Vec<_> = std::fs::read_dir(&races)
                .map(|r| r.flatten().map(|e| e.path()).collect())
                .unwrap_or_default();
            if let Some(p) = dirs.iter().find(|p| p.join("race.log").exists()) {
                break p.clone();
            }
            assert!(
                child.try_wait().unwrap().is_none(),
                "{layout:?}: serve ended before its first race"
            );
            assert!(
                started.elapsed() < Duration::from_secs(60),
                "{layout:?}: no race started"
            );
            std::thread::sleep(Duration::from_millis(100));
        };
        std::thread::sleep(Duration::from_secs(3));
        assert!(
            child.try_wait().unwrap().is_none(),
            "{layout:?}: ended unasked"
        );
        let (status, err) = signal_and_wait(&mut child, sig, Duration::from_secs(30), &layout);
        assert_eq!(status.code(), Some(1), "{layout:?} {sig}: {status} {err}");
        assert!(
            err.contains(
                "stopped (SIGINT or SIGTERM): of 2 races 0 finished, \
                 1 stopped (or failed) while running, 1 not started"
            ),
            "{layout:?} {sig}: {err}"
        );
        let results = wire::json::RaceResults::load(&first.join("results.json"))
            .unwrap_or_else(|e| panic!("{layout:?}: the stopped race's results: {e:#}"));
        assert_eq!(results.cars.len(), 1, "{results:?}");
        assert!(!results.cars[0].finished, "{results:?}");
        let dirs = std::fs::read_dir(&races).unwrap().count();
        assert_eq!(dirs, 1, "{layout:?}: the second race started");
        assert!(out.join("index.html").is_file(), "{layout:?}: no report");
    }
}
