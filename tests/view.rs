//! `paddock view`: the live page of a realtime race and the replay of its
//! log, in headless Chromium driven over the DevTools protocol
//! (`tests/python/cdp.py`); the same race served to a Foxglove WebSocket
//! protocol client (`tests/python/foxglove_client.py`); and bad inputs.

use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// GET `url` (plain HTTP/1.0 on loopback), the body if it answered 200.
fn get(url: &str) -> Option<String> {
    use std::io::{Read, Write};
    let rest = url.strip_prefix("http://")?;
    let (host, path) = rest.split_once('/').unwrap_or((rest, ""));
    let mut s = std::net::TcpStream::connect(host).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(s, "GET /{path} HTTP/1.0\r\nHost: {host}\r\n\r\n").ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    let (head, body) = out.split_once("\r\n\r\n")?;
    (head.split_whitespace().nth(1) == Some("200")).then(|| body.to_string())
}

/// Waits until `f` gives something, up to `limit`.
fn until<T>(limit: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let start = Instant::now();
    while start.elapsed() < limit {
        if let Some(v) = f() {
            return Some(v);
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    None
}

/// A `paddock view` process on a free port with these arguments, killed
/// when dropped.
struct Viewer {
    child: std::process::Child,
    url: String,
}

impl Viewer {
    fn start<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Self {
        let addr = format!("127.0.0.1:{}", testkit::free_port());
        let child = Command::new(testkit::paddock())
            .args(["view", "--listen", &addr])
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        Self {
            child,
            url: format!("http://{addr}/"),
        }
    }

    /// GET a path of it, waiting up to 20 s for it to answer.
    fn get(&self, path: &str) -> Option<String> {
        until(Duration::from_secs(20), || {
            get(&format!("{}{path}", self.url))
        })
    }
}

impl Drop for Viewer {
    fn drop(&mut self) {
        self.child.kill().ok();
        self.child.wait().ok();
    }
}

/// The page at `url` in Chromium: two snapshots `interval` s apart after
/// `before` ran, console errors, a screenshot.
fn browse(url: &str, before: &str, shot: &Path) -> Value {
    let chrome = testkit::chromium().expect("chromium (checked by the caller)");
    let script = testkit::root().join("tests/python/cdp.py");
    let o = Command::new("python3")
        .arg(script)
        .args([
            chrome,
            url,
            "--wait",
            "3",
            "--interval",
            "1",
            "--before",
            before,
        ])
        .arg("--screenshot")
        .arg(shot)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "cdp.py: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

fn positions(snap: &Value) -> Vec<(String, f64, f64)> {
    snap["cars"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["car"].as_str().unwrap().to_string(),
                c["x"].as_f64().unwrap(),
                c["y"].as_f64().unwrap(),
            )
        })
        .collect()
}

/// How far the cars moved between two snapshots (the largest of them).
fn moved(a: &Value, b: &Value) -> f64 {
    positions(a)
        .iter()
        .zip(positions(b))
        .map(|(p, q)| (p.1 - q.1).hypot(p.2 - q.2))
        .fold(0.0, f64::max)
}

#[test]
fn the_live_page_follows_a_realtime_race_and_its_replay_plays() {
    let _s = testkit::serial();
    if testkit::chromium().is_none() {
        return;
    }
    let Some(py) = testkit::python(&["websocket", "mcap_ros2", "rosbags"]) else {
        return;
    };
    let tmp = testkit::tmpdir("view");
    let out = tmp.path().join("race");
    let port = testkit::free_port();
    let addr = format!("127.0.0.1:{port}");
    let foxglove = format!("127.0.0.1:{}", testkit::free_port());
    let race = Command::new(testkit::paddock())
        .args([
            "race", "--mode", "realtime", "--laps", "1", "--quiet", "--view", &addr,
        ])
        .args(["--foxglove", &foxglove, "--noise-std", "0"])
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // A Foxglove protocol client, during the race, beside the page.
    let client = {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/foxglove_client.py");
        let url = format!("ws://{foxglove}");
        std::thread::spawn(move || {
            Command::new(py)
                .arg(script)
                .args([&url, "car1", "40"])
                .output()
                .unwrap()
        })
    };
    let url = format!("http://{addr}/");
    // The page is up and the race is on (its status reaches the viewer).
    let state = until(Duration::from_secs(30), || {
        let s: Value = serde_json::from_str(&get(&format!("{url}state"))?).ok()?;
        (s["board"].as_array()?.len() == 3).then_some(s)
    })
    .expect("the viewer shows the race's leaderboard");
    assert_eq!(state["race"], "paddock");
    let page = get(&url).unwrap();
    assert!(
        !page.contains("<script src") && !page.contains("http://") && !page.contains("https://"),
        "self-contained: nothing fetched from elsewhere"
    );
    let live = browse(
        &url,
        "document.querySelector('#board tbody tr').click()",
        &tmp.path().join("live.png"),
    );
    eprintln!("live: {live}");
    assert_eq!(live["errors"], serde_json::json!([]), "console errors");
    let (a, b) = (&live["snapshots"][0], &live["snapshots"][1]);
    assert_eq!(a["mode"], "live");
    assert_eq!(positions(a).len(), 3);
    // The page follows the race: its clock advanced and the cars moved
    // (how far in a wall second is the machine's: not asserted).
    let time = |s: &Value| {
        s["time"]
            .as_f64()
            .unwrap_or_else(|| panic!("no time in {s}"))
    };
    assert!(
        time(b) > time(a),
        "the page's race time: {} then {}",
        time(a),
        time(b)
    );
    let d = moved(a, b);
    assert!(d > 0.05, "the cars moved {d} m on the page");
    let board = b["board"].as_array().unwrap();
    assert_eq!(board.len(), 3);
    assert!(board
        .iter()
        .all(|r| r[7] == "racing" && r[1].as_str().unwrap().starts_with("car")));
    assert!(b["map"].as_bool().unwrap(), "the map is drawn");
    assert_eq!(b["scan_beams"], 540, "the clicked car's LiDAR fan");
    let fox = client.join().unwrap();
    let done = testkit::wait(race, Duration::from_secs(120));
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    assert!(
        fox.status.success(),
        "{}",
        String::from_utf8_lossy(&fox.stderr)
    );
    let results: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let track = results["track"].as_str().unwrap();
    foxglove_saw_the_race(&serde_json::from_slice(&fox.stdout).unwrap(), track);

    // The replay of that race's log advances after play.
    let viewer = Viewer::start(&[out.join("race.mcap")]);
    viewer.get("mode").expect("the replay page is up");
    let replay = browse(
        &viewer.url,
        "document.getElementById('play').click()",
        &tmp.path().join("replay.png"),
    );
    drop(viewer);
    eprintln!("replay: {replay}");
    assert_eq!(replay["errors"], serde_json::json!([]), "console errors");
    let (a, b) = (&replay["snapshots"][0], &replay["snapshots"][1]);
    assert_eq!(a["mode"], "replay");
    let (ta, tb) = (a["at"].as_f64().unwrap(), b["at"].as_f64().unwrap());
    // Playing: the replay's clock went on and the cars moved with it (how
    // fast in wall time is the machine's).
    assert!(ta > 0.0 && tb > ta, "playing: {ta} s then {tb} s");
    assert!(moved(a, b) > 0.05, "the cars move in the replay");
    assert_eq!(b["board"].as_array().unwrap().len(), 3);
    // A log cut short (as a killed race leaves it) replays what it holds
    // and says so.
    let bytes = std::fs::read(out.join("race.mcap")).unwrap();
    std::fs::write(tmp.path().join("cut.mcap"), &bytes[..bytes.len() / 2]).unwrap();
    let cut = Viewer::start(&[tmp.path().join("cut.mcap")]).get("replay.json");
    let cut: Value = serde_json::from_str(&cut.expect("the cut log replays")).unwrap();
    let note = cut["note"].as_str().unwrap_or_default();
    assert!(
        note.contains("ends early") && note.contains("paddock log repair"),
        "{note}"
    );
    assert!(
        cut["duration"].as_f64().unwrap() > 5.0,
        "{}",
        cut["duration"]
    );
    // Screenshots for the docs, when asked.
    if let Some(dir) = std::env::var_os("PADDOCK_SCREENSHOTS") {
        for f in ["live.png", "replay.png"] {
            std::fs::copy(
                tmp.path().join(f),
                Path::new(&dir).join(format!("view-{f}")),
            )
            .unwrap();
        }
    }
}

/// What the Foxglove client decoded: the log's channels and ROS 2 types,
/// and a scan that `paddock sim scan` recomputes at the pose of the
/// odometry with the same stamp, the other cars where theirs put them.
fn foxglove_saw_the_race(v: &Value, track: &str) {
    eprintln!("foxglove: {}", {
        let mut short = v.clone();
        short["scan"]["ranges"] = Value::Null;
        short
    });
    assert_eq!(v["server"]["capabilities"], serde_json::json!(["time"]));
    for (topic, ty) in [
        ("/car1/scan", "sensor_msgs/msg/LaserScan"),
        ("/car1/odom", "nav_msgs/msg/Odometry"),
        ("/car1/drive", "ackermann_msgs/msg/AckermannDriveStamped"),
        ("/map", "nav_msgs/msg/OccupancyGrid"),
        ("/tf", "tf2_msgs/msg/TFMessage"),
        ("/footprints", "visualization_msgs/msg/MarkerArray"),
    ] {
        assert_eq!(
            v["channels"][topic],
            serde_json::json!(["cdr", ty, "ros2msg"]),
            "{topic}"
        );
    }
    let map = &v["map"];
    assert_eq!(map["frame"], "map");
    assert_eq!(
        map["cells"].as_u64().unwrap(),
        map["width"].as_u64().unwrap() * map["height"].as_u64().unwrap()
    );
    assert!(map["walls"].as_u64().unwrap() > 0);
    let names: Vec<&str> = v["footprints"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|m| m["text"].as_str().filter(|t| !t.is_empty()))
        .collect();
    assert_eq!(names, ["car1", "car2", "car3"]);
    assert!(v["footprints"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|m| m["ns"] == "footprint")
        .all(|m| m["points"] == 5 && m["points_rosbags"] == 5));
    let frames = v["tf_frames"].as_array().unwrap();
    assert!(frames.contains(&serde_json::json!(["map", "car1"])));
    assert!(frames.contains(&serde_json::json!(["car1", "car1/laser"])));
    let ranges: Vec<f64> = serde_json::from_value(v["scan"]["ranges"].clone()).unwrap();
    assert_eq!(ranges.len(), 1080);
    let pose: Vec<f64> = serde_json::from_value(v["pose"].clone()).unwrap();
    let others: Vec<Vec<f64>> = serde_json::from_value(v["others"].clone()).unwrap();
    assert_eq!(
        others.len(),
        2,
        "the other cars' odometry at the scan's stamp"
    );
    let want = testkit::sim_scan(track, &pose, &others);
    let close = testkit::beams_matching(&ranges, &want);
    assert!(
        close >= 1075,
        "{close} of 1080 beams match paddock sim scan"
    );
}

#[test]
fn bad_inputs_are_one_line_and_the_page_says_what_it_waits_for() {
    let _s = testkit::serial();
    let tmp = testkit::tmpdir("view-bad");
    // Not an MCAP file, an empty one, and one that is not there.
    std::fs::write(tmp.path().join("notes.mcap"), b"not a log").unwrap();
    std::fs::write(tmp.path().join("empty.mcap"), b"").unwrap();
    for (file, says) in [
        ("notes.mcap", "not an MCAP file"),
        ("empty.mcap", "not an MCAP file"),
        ("gone.mcap", "cannot read"),
    ] {
        let o = Command::new(testkit::paddock())
            .args([
                "view",
                "--listen",
                &format!("127.0.0.1:{}", testkit::free_port()),
            ])
            .arg(tmp.path().join(file))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{file}");
        let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
        assert!(
            lines.len() == 1 && lines[0].contains(file) && lines[0].contains(says),
            "{err}"
        );
    }
    // A port in use.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let o = Command::new(testkit::paddock())
        .args(["view", "--race", "nobody", "--listen", &addr])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains(&addr) && err.lines().count() == 1,
        "{err}"
    );
    // Foxglove: a port in use, and a log (which Foxglove opens itself).
    for (args, says) in [
        (
            vec!["--no-page", "--foxglove", addr.as_str()],
            addr.as_str(),
        ),
        (
            vec!["--foxglove", "127.0.0.1:0", "race.mcap"],
            "open race.mcap in Foxglove",
        ),
    ] {
        let o = Command::new(testkit::paddock())
            .args(["view", "--race", "nobody"])
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(says) && err.lines().count() == 1,
            "{args:?}: {err}"
        );
    }
    // A race nobody publishes: the page says what it waits for.
    let state = Viewer::start(&["--race", "nobody"]).get("state");
    let state: Value = serde_json::from_str(&state.expect("the viewer answers")).unwrap();
    let waiting = state["waiting"].as_str().unwrap();
    assert!(
        waiting.contains("waiting for race nobody") && waiting.contains("paddock/nobody/status"),
        "{waiting}"
    );
}
