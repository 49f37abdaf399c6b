//! Tournaments over `paddock worker` hosts (docs/workers.md): real
//! processes, the coordinator on host C and workers on hosts A and B of
//! network namespaces (`testkit::netns`), or on loopback where hosts do not
//! matter.

use serde_json::Value;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use testkit::netns::Hosts;

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_default()).unwrap_or(Value::Null)
}

fn tail(p: &Path) -> String {
    let s = std::fs::read_to_string(p).unwrap_or_default();
    s.lines().rev().take(15).collect::<Vec<_>>().join("\n")
}

/// A lockstep tournament on built-in tracks: per track, `tt` time trials
/// and `field` field races of three FTG entrants, one lap each.
fn config(name: &str, tracks: &[&str], field: usize, workers: &str) -> String {
    let tracks: Vec<String> = tracks.iter().map(|t| format!("{t:?}")).collect();
    format!(
        r#"name = "{name}"
tracks = [{}]
time_limit = 120
seed = 7
[time_trial]
laps = 1
[head_to_head]
laps = 1
format = "field"
rounds = {field}
[[entrants]]
name = "FTG"
agent = "ftg"
[[entrants]]
name = "FTG narrow"
agent = "ftg"
params = {{ max_steer = 0.3 }}
[[entrants]]
name = "FTG+CBF"
agent = "ftg"
params = {{ cbf = true }}
{workers}"#,
        tracks.join(", ")
    )
}

/// What must be equal between two runs of one seed: everything a car did.
fn driving(summary: &Value) -> Vec<Value> {
    let mut rows: Vec<Value> = summary["rows"]
        .as_array()
        .unwrap_or(&Vec::new())
        .iter()
        .map(|r| {
            let mut o = serde_json::Map::new();
            for k in [
                "race",
                "entrant",
                "grid",
                "laps_completed",
                "lap_times",
                "finished",
                "position",
                "collisions",
                "car_contacts",
                "overtakes",
                "abs_mean_steer_rate",
                "mean_abs_steer_rate",
                "dnf_reason",
            ] {
                o.insert(k.into(), r[k].clone());
            }
            Value::Object(o)
        })
        .collect();
    rows.sort_by_key(|r| format!("{}/{}", r["race"], r["entrant"]));
    rows
}

fn ran_on(summary: &Value) -> serde_json::Map<String, Value> {
    summary["provenance"]["ran_on"]
        .as_object()
        .cloned()
        .unwrap_or_default()
}

fn count_on(summary: &Value, worker: &str) -> usize {
    ran_on(summary).values().filter(|w| *w == worker).count()
}

/// A worker on a host of [`Hosts`]: `paddock worker` with its team file
/// (its name is the file's user), one slot.
fn worker_args(dir: &Path, name: &str, folder: &str) -> Vec<String> {
    let creds = dir.join(format!("teams/{name}.json5"));
    let folder = dir.join(folder);
    [
        "worker",
        "--credentials",
        creds.to_str().unwrap(),
        "--slots",
        "1",
        "--dir",
        folder.to_str().unwrap(),
    ]
    .map(String::from)
    .to_vec()
}

fn spawn_worker(hosts: &mut Hosts, host: usize, dir: &Path, name: &str, folder: &str) -> usize {
    let args = worker_args(dir, name, folder);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    hosts.spawn(host, &args, &dir.join(format!("{folder}.log")))
}

/// `paddock teams add NAME --role ROLE --server SERVER [--ca CA] --dir
/// TEAMS`, which must succeed.
fn add_team(teams: &Path, name: &str, role: &str, server: &str, ca: Option<&Path>) {
    let teams = teams.to_str().unwrap();
    let mut args = vec!["teams", "add", name, "--role", role, "--server", server];
    if let Some(ca) = ca {
        args.extend(["--ca", ca.to_str().unwrap()]);
    }
    args.extend(["--dir", teams]);
    let (ok, _, err) = testkit::run(&args);
    assert!(ok, "{err}");
}

/// The hub's certificates and the workers wa (host A) and wb (host B) as
/// teams with the worker role, reaching the coordinator over QUIC; the
/// `[workers]` table's first lines (the coordinator listens beyond
/// loopback, so with credentials and access control). None where openssl
/// cannot make certificates.
fn secure_workers(dir: &Path) -> Option<String> {
    if !testkit::certificates(dir) {
        return testkit::missing(
            "openssl cannot make the test's certificates (apt install openssl)",
        );
    }
    let d = |f: &str| dir.join(f).to_str().unwrap().to_string();
    for (name, hub) in [("wa", "10.77.1.1"), ("wb", "10.77.2.1")] {
        let server = format!("quic/{hub}:7448");
        add_team(
            &dir.join("teams"),
            name,
            "worker",
            &server,
            Some(&dir.join("ca.pem")),
        );
    }
    Some(format!(
        "[workers]\nlisten = [\"quic/0.0.0.0:7448\"]\nteams = {:?}\ntls_cert = {:?}\ntls_key = {:?}\n",
        d("teams"),
        d("server.pem"),
        d("server.key")
    ))
}

/// The bytes of every file under `dir`.
fn walk_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|r| {
            r.flatten()
                .map(|e| {
                    let p = e.path();
                    if p.is_dir() {
                        walk_bytes(&p)
                    } else {
                        e.metadata().map(|m| m.len()).unwrap_or(0)
                    }
                })
                .sum()
        })
        .unwrap_or(0)
}

/// `paddock tournament DIR/CFG --out DIR/OUT --quiet` on host C, logging
/// to `DIR/LOG.out` and `.err`; its index.
fn spawn_coordinator(hosts: &mut Hosts, dir: &Path, cfg: &str, out: &str, log: &str) -> usize {
    let d = |f: &str| dir.join(f).to_str().unwrap().to_string();
    hosts.spawn(
        2,
        &["tournament", &d(cfg), "--out", &d(out), "--quiet"],
        &dir.join(format!("{log}.log")),
    )
}

/// Waits for the coordinator `k` (logging to `DIR/LOG.err`), and asserts
/// that it ended, and ended well; `also`: another log to show if not.
fn coordinator_succeeds(
    hosts: &mut Hosts,
    k: usize,
    dir: &Path,
    log: &str,
    limit: Duration,
    also: &str,
) {
    let err = || {
        format!(
            "{}\n{also}: {}",
            tail(&dir.join(format!("{log}.err"))),
            tail(&dir.join(format!("{also}.err")))
        )
    };
    assert!(
        hosts.wait(k, limit),
        "the tournament did not end: {}",
        err()
    );
    assert!(hosts.children[k].wait().unwrap().success(), "{}", err());
}

/// A one-track tournament `name` on loopback (one field race beside the
/// time trials), its coordinator listening on a free TCP port for `min`
/// workers and no local slots, written to `cfg`; the endpoint.
fn loopback_tournament(cfg: &Path, name: &str, min: u32) -> String {
    let listen = format!("tcp/127.0.0.1:{}", testkit::free_port());
    let table = format!("[workers]\nlisten = [{listen:?}]\nmin = {min}\nlocal_slots = 0\n");
    std::fs::write(cfg, config(name, &["paddock_ring"], 1, &table)).unwrap();
    listen
}

/// `paddock worker --name NAME --slots 1 --connect LISTEN --dir DIR/NAME`,
/// its output in `DIR/NAME.out` and `.err`.
fn loopback_worker(dir: &Path, name: &str, listen: &str) -> Command {
    let mut c = paddock();
    c.args([
        "worker",
        "--name",
        name,
        "--slots",
        "1",
        "--connect",
        listen,
        "--dir",
    ])
    .arg(dir.join(name))
    .stdout(std::fs::File::create(dir.join(format!("{name}.out"))).unwrap())
    .stderr(std::fs::File::create(dir.join(format!("{name}.err"))).unwrap());
    c
}

/// Waits until `log` holds `needle`.
fn wait_for(log: &Path, needle: &str, limit: Duration) -> bool {
    let start = Instant::now();
    while start.elapsed() < limit {
        if std::fs::read_to_string(log).is_ok_and(|s| s.contains(needle)) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    false
}

#[test]
fn twelve_races_over_two_worker_hosts_give_the_rows_of_a_local_run() {
    let _serial = testkit::serial();
    let Some(mut hosts) = Hosts::or_skip("W") else {
        return;
    };
    let tmp = testkit::tmpdir("workers");
    let dir = tmp.path();
    let d = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let tracks = ["paddock_ring", "paddock_esses"];
    let Some(workers) = secure_workers(dir) else {
        return;
    };
    // 2 tracks x (3 time trials + 3 field races) = 12 races.
    std::fs::write(
        dir.join("spread.toml"),
        config(
            "spread",
            &tracks,
            3,
            &format!("{workers}min = 2\nlocal_slots = 0\n"),
        ),
    )
    .unwrap();
    std::fs::write(dir.join("local.toml"), config("spread", &tracks, 3, "")).unwrap();
    let a = spawn_worker(&mut hosts, 0, dir, "wa", "wa");
    let b = spawn_worker(&mut hosts, 1, dir, "wb", "wb");
    let started = Instant::now();
    let coord = spawn_coordinator(&mut hosts, dir, "spread.toml", "spread", "coord");
    coordinator_succeeds(
        &mut hosts,
        coord,
        dir,
        "coord",
        Duration::from_secs(600),
        "wa",
    );
    let spread_s = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let (ok, _, err) = testkit::run(&[
        "tournament",
        &d("local.toml"),
        "--out",
        &d("local"),
        "--jobs",
        "2",
        "--quiet",
    ]);
    let local_s = started.elapsed().as_secs_f64();
    assert!(ok, "{err}");
    println!("12 races: two workers {spread_s:.1} s, --jobs 2 locally {local_s:.1} s");

    let spread = read_json(&dir.join("spread/results.json"));
    let local = read_json(&dir.join("local/results.json"));
    assert_eq!(spread["races"].as_array().map(Vec::len), Some(12));
    assert_eq!(driving(&spread), driving(&local));
    assert_eq!(spread["standings"], local["standings"]);
    // Each race ran once, on a worker, and each worker ran at least 3.
    assert_eq!(ran_on(&spread).len(), 12, "{}", spread["provenance"]);
    let (on_a, on_b) = (count_on(&spread, "wa"), count_on(&spread, "wb"));
    assert!(on_a >= 3 && on_b >= 3, "wa {on_a}, wb {on_b}");
    assert_eq!(on_a + on_b, 12);
    // Every race's files are where a local run puts them, whole.
    for r in spread["races"].as_array().unwrap() {
        let name = r["name"].as_str().unwrap();
        let race = dir.join("spread/races").join(name);
        let res = read_json(&race.join("results.json"));
        assert_eq!(
            res["cars"].as_array().map(Vec::len),
            r["grid"].as_array().map(Vec::len)
        );
        let here = std::fs::metadata(race.join("race.mcap")).unwrap().len();
        let there = std::fs::metadata(dir.join("local/races").join(name).join("race.mcap"))
            .unwrap()
            .len();
        assert!(
            here > 1000 && here.abs_diff(there) < here / 10,
            "{name}: {here} {there}"
        );
    }
    let bytes: u64 = walk_bytes(&dir.join("spread/races"));
    println!("files sent per race: {} bytes on average", bytes / 12);
    let report = std::fs::read_to_string(dir.join("spread/results.md")).unwrap();
    assert!(report.contains("\"ran_on\""), "the report's provenance");
    // The workers deleted their copies; a signal ends an idle worker.
    for (k, w) in [(a, "wa"), (b, "wb")] {
        let pid = hosts.children[k].id().to_string();
        Command::new("kill").args(["-INT", &pid]).status().unwrap();
        assert!(hosts.wait(k, Duration::from_secs(2)), "{w} did not end");
        let left: Vec<_> = std::fs::read_dir(dir.join(w))
            .map(|r| r.flatten().map(|e| e.path()).collect())
            .unwrap_or_default();
        assert!(left.is_empty(), "{w} kept {left:?}");
        let out = read_json(&dir.join(format!("{w}.out")));
        assert_eq!(
            out["accepted"].as_u64(),
            Some(count_on(&spread, w) as u64),
            "{out}"
        );
    }
}

#[test]
fn a_remote_team_races_on_a_worker_host_through_the_coordinators_router_and_a_spy_gets_nothing() {
    let _serial = testkit::serial();
    let Some(mut hosts) = Hosts::or_skip("R") else {
        return;
    };
    let Some(py) = testkit::python(&["zenoh"]) else {
        return;
    };
    let tmp = testkit::tmpdir("wremote");
    let dir = tmp.path();
    let d = |f: &str| dir.join(f).to_str().unwrap().to_string();
    // wa (worker, host A), wb (worker, host B: the spy) and red (a racer,
    // host B), all over QUIC to the coordinator on C.
    let Some(workers) = secure_workers(dir) else {
        return;
    };
    let (teams, ca) = (dir.join("teams"), dir.join("ca.pem"));
    add_team(&teams, "red", "racer", "quic/10.77.2.1:7448", Some(&ca));
    // Red's time trial, FTG's, and a field of both: red in two races of
    // three, on a worker with two slots (so never in two at once).
    std::fs::write(
        dir.join("remote.toml"),
        format!(
            r#"name = "remote"
tracks = ["paddock_ring"]
time_limit = 120
seed = 7
start_timeout_s = 40
[time_trial]
laps = 1
[head_to_head]
laps = 1
format = "field"
rounds = 1
[[entrants]]
name = "red"
agent = "remote"
team = "red"
[[entrants]]
name = "FTG"
agent = "ftg"
{workers}min = 1
local_slots = 0
"#
        ),
    )
    .unwrap();
    let mut wa = worker_args(dir, "wa", "wa");
    wa[4] = "2".into();
    let wa: Vec<&str> = wa.iter().map(String::as_str).collect();
    let a = hosts.spawn(0, &wa, &dir.join("wa.log"));
    let red = hosts.spawn(
        1,
        &[
            "agent",
            "ftg",
            "--team",
            "red",
            "--credentials",
            &d("teams/red.json5"),
            "--follow-league",
        ],
        &dir.join("red.log"),
    );
    let spy_py = testkit::root().join("tests/python/worker_spy.py");
    let spy = hosts.spawn_program(
        1,
        py,
        &[
            spy_py.to_str().unwrap(),
            "--credentials",
            &d("teams/wb.json5"),
            "--victim",
            "wa",
            "--seconds",
            "45",
            "--out",
            &d("spy.json"),
        ],
        &dir.join("spy.log"),
    );
    let coord = spawn_coordinator(&mut hosts, dir, "remote.toml", "out", "coord");
    coordinator_succeeds(
        &mut hosts,
        coord,
        dir,
        "coord",
        Duration::from_secs(400),
        "wa",
    );
    // The league's end reaches red's agent: it ends by itself.
    assert!(
        hosts.wait(red, Duration::from_secs(20)),
        "red's agent did not end: {}",
        tail(&dir.join("red.err"))
    );
    let summary = read_json(&dir.join("out/results.json"));
    assert_eq!(summary["races"].as_array().map(Vec::len), Some(3));
    assert_eq!(count_on(&summary, "wa"), 3, "{}", summary["provenance"]);
    let rows = summary["rows"].as_array().unwrap();
    let reds: Vec<&Value> = rows.iter().filter(|r| r["entrant"] == "red").collect();
    assert_eq!(reds.len(), 2);
    for r in reds
        .iter()
        .copied()
        .chain(rows.iter().filter(|r| r["entrant"] == "FTG"))
    {
        // Each car lapped, the spy's drives notwithstanding.
        assert_eq!(r["laps_completed"], 1, "{r}");
        assert_eq!(r["collisions"], 0, "{r}");
        assert!(r["dnf_reason"].is_null(), "{r}");
    }
    // Red drove races named for the worker that ran them.
    let red_log = std::fs::read_to_string(dir.join("red.err")).unwrap_or_default();
    assert_eq!(red_log.matches(".wa (").count(), 2, "{red_log}");
    // The spy saw both races announced and got nothing of theirs.
    assert!(
        hosts.wait(spy, Duration::from_secs(60)),
        "the spy did not end"
    );
    let spy = read_json(&dir.join("spy.json"));
    assert!(
        spy["races"].as_array().is_some_and(|r| r.len() == 2),
        "{spy}"
    );
    assert!(spy["drives_sent"].as_u64().unwrap_or(0) > 100, "{spy}");
    assert_eq!(spy["received"], 0, "{spy}");
    assert_eq!(spy["stamped_drives_sent"], 0, "{spy}");
    let pid = hosts.children[a].id().to_string();
    Command::new("kill").args(["-INT", &pid]).status().unwrap();
    assert!(hosts.wait(a, Duration::from_secs(2)), "wa did not end");
}

#[test]
fn a_killed_worker_and_a_worker_cut_off_for_10_s_lose_their_races_to_the_other() {
    let _serial = testkit::serial();
    let Some(mut hosts) = Hosts::or_skip("K") else {
        return;
    };
    let tmp = testkit::tmpdir("killed");
    let dir = tmp.path();
    let Some(workers) = secure_workers(dir) else {
        return;
    };
    let workers = format!("{workers}min = 2\nlocal_slots = 0\ngrace_s = 1.0\n");
    for (name, field) in [("killed", 1), ("cut", 1)] {
        std::fs::write(
            dir.join(format!("{name}.toml")),
            config(name, &["paddock_ring", "paddock_esses"], field, &workers),
        )
        .unwrap();
    }

    // kill -9 of worker A while it runs a race.
    let a = spawn_worker(&mut hosts, 0, dir, "wa", "wa");
    let b = spawn_worker(&mut hosts, 1, dir, "wb", "wb");
    let coord = spawn_coordinator(&mut hosts, dir, "killed.toml", "killed", "coord");
    assert!(
        wait_for(
            &dir.join("wa.err"),
            "worker wa: race ",
            Duration::from_secs(60)
        ),
        "wa never got a race: {}",
        tail(&dir.join("coord.err"))
    );
    std::thread::sleep(Duration::from_millis(500));
    let _ = hosts.children[a].kill();
    let killed = Instant::now();
    let wa_err = std::fs::read_to_string(dir.join("wa.err")).unwrap();
    let lost = wa_err
        .lines()
        .filter_map(|l| l.strip_prefix("worker wa: race "))
        .next_back()
        .and_then(|l| l.split(' ').next())
        .unwrap()
        .to_string();
    assert!(
        wait_for(
            &dir.join("wb.err"),
            &format!("worker wb: race {lost} "),
            Duration::from_secs(120)
        ),
        "{lost} did not go to wb: {}",
        tail(&dir.join("coord.err"))
    );
    println!(
        "from wa's death to {lost} restarting on wb: {:.2} s (grace 1 s)",
        killed.elapsed().as_secs_f64()
    );
    coordinator_succeeds(
        &mut hosts,
        coord,
        dir,
        "coord",
        Duration::from_secs(600),
        "wb",
    );
    let s = read_json(&dir.join("killed/results.json"));
    let on = ran_on(&s);
    assert_eq!(on.len(), 8, "{on:?}");
    assert_eq!(on[&lost], "wb", "{on:?}");
    assert_eq!(driving(&s).len(), 6 + 2 * 3);
    assert!(
        s["failed"].as_array().unwrap().is_empty(),
        "{}",
        s["failed"]
    );
    for r in s["rows"].as_array().unwrap() {
        assert_eq!(r["finished"], true, "{r}");
    }

    // Worker B's link down for 10 s mid-race, then back: its race is
    // reported once, by it or (re-run) by A, never both, never neither.
    let pid = hosts.children[b].id().to_string();
    Command::new("kill").args(["-INT", &pid]).status().unwrap();
    assert!(hosts.wait(b, Duration::from_secs(2)), "wb did not end");
    let a = spawn_worker(&mut hosts, 0, dir, "wa", "wa2");
    let b = spawn_worker(&mut hosts, 1, dir, "wb", "wb2");
    let coord = spawn_coordinator(&mut hosts, dir, "cut.toml", "cut", "cut");
    assert!(
        wait_for(
            &dir.join("wb2.err"),
            "worker wb: race ",
            Duration::from_secs(60)
        ),
        "wb never got a race: {}",
        tail(&dir.join("cut.err"))
    );
    let wb_race = std::fs::read_to_string(dir.join("wb2.err"))
        .unwrap()
        .lines()
        .filter_map(|l| l.strip_prefix("worker wb: race "))
        .next_back()
        .and_then(|l| l.split(' ').next())
        .unwrap()
        .to_string();
    hosts.link(1, false);
    let cut = Instant::now();
    if wait_for(
        &dir.join("wa2.err"),
        &format!("worker wa: race {wb_race} "),
        Duration::from_secs(10),
    ) {
        println!(
            "from wb's link going to {wb_race} restarting on wa: {:.2} s (lease 2 s, grace 1 s)",
            cut.elapsed().as_secs_f64()
        );
    }
    std::thread::sleep(Duration::from_secs(10).saturating_sub(cut.elapsed()));
    hosts.link(1, true);
    coordinator_succeeds(
        &mut hosts,
        coord,
        dir,
        "cut",
        Duration::from_secs(600),
        "wa2",
    );
    let s = read_json(&dir.join("cut/results.json"));
    assert_eq!(ran_on(&s).len(), 8, "{}", s["provenance"]);
    let rows = driving(&s);
    assert_eq!(rows.len(), 6 + 2 * 3);
    let mut names: Vec<String> = rows
        .iter()
        .map(|r| format!("{}/{}", r["race"], r["entrant"]))
        .collect();
    names.dedup();
    assert_eq!(names.len(), rows.len(), "a race counted twice");
    for r in s["rows"].as_array().unwrap() {
        assert_eq!(r["finished"], true, "{r}\n{}", tail(&dir.join("cut.err")));
    }
    for k in [a, b] {
        let pid = hosts.children[k].id().to_string();
        Command::new("kill").args(["-INT", &pid]).status().unwrap();
    }
    let coord_log = std::fs::read_to_string(dir.join("cut.err")).unwrap();
    println!("coordinator, the cut run:\n{coord_log}");
}

fn paddock() -> Command {
    Command::new(testkit::paddock())
}

fn stops_within_a_second(what: &str, mut child: Child, sig: &str) {
    std::thread::sleep(Duration::from_millis(1500));
    assert!(child.try_wait().unwrap().is_none(), "{what}: ended unasked");
    Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap();
    let asked = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if asked.elapsed() > Duration::from_secs(1) {
            let _ = child.kill();
            panic!("{what} still running 1 s after {sig}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// An idle worker (its coordinator not there: its session still connecting)
/// and a coordinator waiting for workers end within 1 s of SIGINT or
/// SIGTERM.
#[test]
fn a_waiting_worker_and_coordinator_stop_within_a_second_of_sigint_or_sigterm() {
    let tmp = testkit::tmpdir("wstop");
    let nobody = format!("tcp/127.0.0.1:{}", testkit::free_port());
    let cfg = tmp.path().join("t.toml");
    loopback_tournament(&cfg, "waits", 3);
    // A worker's client config (client mode: its open gives up and is
    // tried again every 0.5 s while no router answers).
    let teams = tmp.path().join("teams");
    add_team(&teams, "lab", "worker", &nobody, None);
    let creds = teams.join("lab.json5");
    for sig in ["-INT", "-TERM"] {
        let w = paddock()
            .args(["worker", "--connect", &nobody, "--dir"])
            .arg(tmp.path().join("w"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        stops_within_a_second("paddock worker", w, sig);
        let w = paddock()
            .args(["worker", "--credentials"])
            .arg(&creds)
            .arg("--dir")
            .arg(tmp.path().join("w"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        stops_within_a_second("paddock worker --credentials", w, sig);
        let c = paddock()
            .arg("tournament")
            .arg(&cfg)
            .arg("--out")
            .arg(tmp.path().join("out"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        stops_within_a_second("paddock tournament --workers", c, sig);
    }
}

/// One line naming what is wrong, exit code 2, nothing started.
#[test]
fn bad_worker_settings_are_refused_with_one_line_and_exit_code_2() {
    let tmp = testkit::tmpdir("wbad");
    let code = |args: &[&str]| {
        let o = paddock().args(args).output().unwrap();
        (
            o.status.code(),
            String::from_utf8_lossy(&o.stderr).to_string(),
        )
    };
    for (table, field) in [
        ("min = 65", "workers.min"),
        ("min = -1", "workers.min"),
        ("local_slots = 65", "workers.local_slots"),
        ("grace_s = -1.0", "workers.grace_s"),
        ("listen = [\"nowhere\"]", "workers.listen[0]"),
        // Beyond loopback without credentials: anyone could claim races.
        ("listen = [\"tcp/0.0.0.0:7448\"]", "workers.listen[0]"),
        ("teams = \"t\"", "workers.listen"),
        ("tls_cert = \"c.pem\"", "workers.tls_cert"),
    ] {
        let cfg = tmp.path().join("bad.toml");
        std::fs::write(
            &cfg,
            config(
                "bad",
                &["paddock_ring"],
                1,
                &format!("[workers]\n{table}\n"),
            ),
        )
        .unwrap();
        let (c, err) = code(&["tournament", cfg.to_str().unwrap()]);
        assert_eq!(c, Some(2), "{table}: {err}");
        assert!(
            err.contains(field) && err.trim().lines().count() == 1,
            "{table}: {err}"
        );
    }
    // A remote team on workers: only through the coordinator's router, and
    // only a team of its folder with the racer role.
    let remote = "[[entrants]]\nname = \"red\"\nagent = \"remote\"\nteam = \"red\"\n";
    let teams = tmp.path().join("teams");
    add_team(&teams, "lab", "worker", "tcp/127.0.0.1:7448", None);
    for (table, needle) in [
        (String::new(), "needs [workers] teams"),
        (
            format!("listen = [\"tcp/127.0.0.1:7448\"]\nteams = {:?}\n", teams),
            "entrants[3].team = \"red\": no such team",
        ),
    ] {
        let cfg = tmp.path().join("remote.toml");
        let text = config("bad", &["paddock_ring"], 1, "");
        std::fs::write(&cfg, format!("{text}{remote}[workers]\n{table}")).unwrap();
        let (c, err) = code(&["tournament", cfg.to_str().unwrap()]);
        assert_eq!(c, Some(2), "{table}: {err}");
        assert!(
            err.contains(needle) && err.trim().lines().count() == 1,
            "{table}: {err}"
        );
    }
    let dir = tmp.path().join("w");
    let d = dir.to_str().unwrap();
    for (args, needle) in [
        (vec!["worker", "--slots", "0", "--dir", d], "--slots"),
        (vec!["worker", "--slots", "257", "--dir", d], "--slots"),
        (vec!["worker", "--slots", "x", "--dir", d], "--slots"),
        (vec!["worker", "--dir", "/proc/paddock-worker"], "--dir"),
        (vec!["worker", "--name", "a/b", "--dir", d], "--name"),
    ] {
        let (c, err) = code(&args);
        assert_eq!(c, Some(2), "{args:?}: {err}");
        assert!(
            err.contains(needle) && err.trim().lines().count() == 1,
            "{args:?}: {err}"
        );
    }
}

/// A worker of another Paddock version is left out (the coordinator names
/// both versions) and the tournament goes on with the others.
/// A worker of another version is left out; the good one, pinned
/// (`--pin`), runs every race, each race's processes on its slot's CPU.
#[test]
fn a_worker_of_another_version_is_left_out_and_the_tournament_goes_on() {
    let _serial = testkit::serial();
    let tmp = testkit::tmpdir("wversion");
    let dir = tmp.path();
    let cfg = dir.join("t.toml");
    let listen = loopback_tournament(&cfg, "versions", 1);
    let spawn = |name: &str, version: Option<&str>| {
        let mut c = loopback_worker(dir, name, &listen);
        match version {
            Some(v) => c.env("PADDOCK_WORKER_VERSION", v),
            None => c.arg("--pin"),
        };
        c.spawn().unwrap()
    };
    let mut old = spawn("old", Some("0.0.1"));
    let mut good = spawn("good", None);
    let mut tournament = paddock()
        .arg("tournament")
        .arg(&cfg)
        .arg("--out")
        .arg(dir.join("out"))
        .arg("--quiet")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // While it runs: the CPUs of the good worker's race processes (its
    // children) and of their agents (theirs).
    let mut cpus = std::collections::BTreeMap::new();
    let start = Instant::now();
    while tournament.try_wait().unwrap().is_none() && start.elapsed() < Duration::from_secs(300) {
        let all = testkit::processes();
        let races: Vec<u32> = all
            .iter()
            .filter(|p| p.ppid == good.id() && p.args.iter().any(|a| a == "race"))
            .map(|p| p.pid)
            .collect();
        for p in &all {
            if races.contains(&p.pid) || races.contains(&p.ppid) {
                cpus.insert(p.pid, p.cpus.clone());
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let o = testkit::wait(tournament, Duration::from_secs(10));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let version = env!("CARGO_PKG_VERSION");
    assert!(
        err.contains("worker old on")
            && err.contains("runs paddock 0.0.1")
            && err.contains(&format!("this coordinator {version}: left out")),
        "{err}"
    );
    let s = read_json(&dir.join("out/results.json"));
    assert_eq!(count_on(&s, "good"), 4, "{}", s["provenance"]);
    for c in [&mut old, &mut good] {
        Command::new("kill")
            .args(["-INT", &c.id().to_string()])
            .status()
            .unwrap();
        let _ = c.wait();
    }
    let good_err = std::fs::read_to_string(dir.join("good.err")).unwrap();
    let cpu = good_err
        .lines()
        .find_map(|l| l.strip_prefix("worker good: slot 0: its races on CPU "))
        .unwrap_or_else(|| panic!("not pinned: {good_err}"));
    assert!(cpus.len() >= 2, "a race and its agent seen: {cpus:?}");
    assert!(
        cpus.values().all(|c| c == cpu),
        "all on CPU {cpu}: {cpus:?}"
    );
    let old_err = std::fs::read_to_string(dir.join("old.err")).unwrap();
    assert!(
        old_err.contains(&format!(
            "refused this worker: this worker runs paddock 0.0.1, the coordinator {version}"
        )),
        "{old_err}"
    );
}

/// Over QUIC, with credentials and the generated access control: a worker
/// with a wrong password, a worker claiming under another's name, a team
/// without the worker role, and a client that is not the coordinator
/// handing out races of its own: none of them gets or gives a race; the
/// real worker runs every one.
#[test]
fn only_a_worker_with_its_credentials_gets_races_and_only_the_coordinator_gives_them() {
    let _serial = testkit::serial();
    let tmp = testkit::tmpdir("wsecure");
    let dir = tmp.path();
    let d = |f: &str| dir.join(f).to_str().unwrap().to_string();
    if !testkit::certificates(dir) {
        testkit::missing::<()>("openssl cannot make the test's certificates (apt install openssl)");
        return;
    }
    let server = format!("quic/127.0.0.1:{}", testkit::free_port());
    for (team, role) in [("wa", "worker"), ("wb", "worker"), ("rogue", "racer")] {
        add_team(
            &dir.join("teams"),
            team,
            role,
            &server,
            Some(&dir.join("ca.pem")),
        );
    }
    let mut wrong = read_json(&dir.join("teams/wa.json5"));
    wrong["transport"]["auth"]["usrpwd"]["password"] = "0".repeat(32).into();
    std::fs::write(dir.join("wrong.json5"), wrong.to_string()).unwrap();
    let workers = format!(
        "[workers]\nlisten = [{server:?}]\nteams = {:?}\ntls_cert = {:?}\ntls_key = {:?}\nmin = 1\nlocal_slots = 0\n",
        d("teams"),
        d("server.pem"),
        d("server.key")
    );
    std::fs::write(
        dir.join("secure.toml"),
        config("secure", &["paddock_ring"], 1, &workers),
    )
    .unwrap();
    std::fs::write(
        dir.join("rogue.toml"),
        config(
            "rogue",
            &["paddock_ring"],
            1,
            &format!("[workers]\nconnect = [{server:?}]\nmin = 1\nlocal_slots = 0\n"),
        ),
    )
    .unwrap();
    let spawn = |args: &[&str], log: &str| {
        paddock()
            .args(args)
            .stdout(std::fs::File::create(dir.join(format!("{log}.out"))).unwrap())
            .stderr(std::fs::File::create(dir.join(format!("{log}.err"))).unwrap())
            .spawn()
            .unwrap()
    };
    let coord = spawn(
        &[
            "tournament",
            &d("secure.toml"),
            "--out",
            &d("out"),
            "--quiet",
        ],
        "coord",
    );
    std::thread::sleep(Duration::from_secs(2));
    let mut others = [
        spawn(
            &[
                "worker",
                "--credentials",
                &d("wrong.json5"),
                "--dir",
                &d("w-wrong"),
            ],
            "wrong",
        ),
        spawn(
            &[
                "worker",
                "--credentials",
                &d("teams/wb.json5"),
                "--name",
                "wa",
                "--dir",
                &d("w-imp"),
            ],
            "impostor",
        ),
        spawn(
            &[
                "worker",
                "--credentials",
                &d("teams/rogue.json5"),
                "--dir",
                &d("w-rogue"),
            ],
            "rogue",
        ),
        spawn(
            &[
                "--zenoh-config",
                &d("teams/rogue.json5"),
                "tournament",
                &d("rogue.toml"),
                "--out",
                &d("rogue-out"),
                "--quiet",
            ],
            "rogue-coord",
        ),
        spawn(
            &[
                "--zenoh-config",
                &d("teams/wb.json5"),
                "tournament",
                &d("rogue.toml"),
                "--out",
                &d("rogue-out2"),
                "--quiet",
            ],
            "worker-coord",
        ),
    ];
    // A worker with valid credentials turned hostile (Python, as any Zenoh
    // client could): reports races it does not hold, claims and asks files
    // under wa's name, announces a tournament of its own.
    let attack = testkit::python(&["zenoh"]).map(|py| {
        let script = testkit::root().join("tests/python/worker_peer.py");
        Command::new(py)
            .arg(script)
            .args([
                "--credentials",
                &d("teams/wb.json5"),
                "--me",
                "wb",
                "--victim",
                "wa",
            ])
            .args(["--seconds", "12", "--out", &d("attack.json")])
            .stderr(std::fs::File::create(dir.join("attack.err")).unwrap())
            .spawn()
            .unwrap()
    });
    // Nobody may start the tournament but wa, which is not there yet.
    std::thread::sleep(Duration::from_secs(4));
    let coord_err = std::fs::read_to_string(dir.join("coord.err")).unwrap_or_default();
    assert!(!coord_err.contains("joined"), "{coord_err}");
    let mut wa = spawn(
        &[
            "worker",
            "--credentials",
            &d("teams/wa.json5"),
            "--dir",
            &d("w-wa"),
        ],
        "wa",
    );
    let o = testkit::wait(coord, Duration::from_secs(300));
    let coord_err = std::fs::read_to_string(dir.join("coord.err")).unwrap_or_default();
    assert!(o.status.success(), "{coord_err}");
    let s = read_json(&dir.join("out/results.json"));
    assert_eq!(count_on(&s, "wa"), 4, "{}\n{coord_err}", s["provenance"]);
    for c in others.iter_mut().chain([&mut wa]) {
        Command::new("kill")
            .args(["-INT", &c.id().to_string()])
            .status()
            .unwrap();
        let _ = c.wait();
    }
    for who in ["wrong", "impostor", "rogue"] {
        let err = std::fs::read_to_string(dir.join(format!("{who}.err"))).unwrap_or_default();
        assert!(!err.contains(": race "), "{who} got a race: {err}");
    }
    // The wrong password never got a session (it kept trying).
    let wrong = std::fs::read_to_string(dir.join("wrong.err")).unwrap_or_default();
    assert!(
        wrong.contains("no session yet") && !wrong.contains("slots on"),
        "{wrong}"
    );
    // wa never saw the other tournaments: every race it ran is the real one's.
    let wa_err = std::fs::read_to_string(dir.join("wa.err")).unwrap();
    let runs: Vec<&str> = wa_err.lines().filter(|l| l.contains(": race ")).collect();
    assert_eq!(runs.len(), 4, "{wa_err}");
    assert!(runs.iter().all(|l| l.contains(" of secure-")), "{wa_err}");
    if let Some(child) = attack {
        testkit::wait(child, Duration::from_secs(60));
        let a = read_json(&dir.join("attack.json"));
        let n = |k: &str| a[k].as_u64().unwrap_or_else(|| panic!("{k}: {a}"));
        assert!(n("report_ignored") > 0 && n("report_accepted") == 0, "{a}");
        assert_eq!(n("report_other"), 0, "{a}");
        for k in [
            "victim_claim_replies",
            "victim_file_replies",
            "fake_claims_received",
        ] {
            assert_eq!(n(k), 0, "{k}: {a}");
        }
    }
    for who in ["rogue-coord", "worker-coord"] {
        let err = std::fs::read_to_string(dir.join(format!("{who}.err"))).unwrap_or_default();
        assert!(!err.contains("joined"), "{who} met a worker: {err}");
    }
}

/// The first SIGINT lets a worker finish and report the race it holds,
/// then it ends; a second gives the race back at once, and another worker
/// runs it. Every race is reported once.
#[test]
fn one_signal_finishes_the_race_held_and_a_second_gives_it_back() {
    let _serial = testkit::serial();
    let tmp = testkit::tmpdir("wsignals");
    let dir = tmp.path();
    let cfg = dir.join("t.toml");
    let listen = loopback_tournament(&cfg, "signals", 1);
    let spawn = |name: &str| loopback_worker(dir, name, &listen).spawn().unwrap();
    let held = |name: &str| {
        let log = dir.join(format!("{name}.err"));
        assert!(
            wait_for(
                &log,
                &format!("worker {name}: race "),
                Duration::from_secs(60)
            ),
            "{name} got no race"
        );
        std::fs::read_to_string(&log)
            .unwrap()
            .lines()
            .find_map(|l| {
                l.strip_prefix(&format!("worker {name}: race "))
                    .map(String::from)
            })
            .and_then(|l| l.split(' ').next().map(String::from))
            .unwrap()
    };
    let kill = |c: &Child, sig: &str| {
        Command::new("kill")
            .args([sig, &c.id().to_string()])
            .status()
            .unwrap();
    };
    let coord = paddock()
        .arg("tournament")
        .arg(&cfg)
        .arg("--out")
        .arg(dir.join("out"))
        .arg("--quiet")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("coord.err")).unwrap())
        .spawn()
        .unwrap();
    // One signal: the race goes on to its end and is reported.
    let a = spawn("a");
    let on_a = held("a");
    kill(&a, "-INT");
    let out = testkit::wait(a, Duration::from_secs(120));
    assert!(out.status.success());
    let sa = read_json(&dir.join("a.out"));
    assert_eq!(
        (sa["accepted"].as_u64(), sa["released"].as_u64()),
        (Some(1), Some(0)),
        "{sa}"
    );
    // Two: the race is given back at once.
    let b = spawn("b");
    let on_b = held("b");
    kill(&b, "-INT");
    std::thread::sleep(Duration::from_millis(300));
    kill(&b, "-INT");
    let asked = Instant::now();
    let out = testkit::wait(b, Duration::from_secs(30));
    let took = asked.elapsed();
    assert!(out.status.success());
    assert!(
        took < Duration::from_secs(3),
        "b took {took:?} to give its race back"
    );
    let sb = read_json(&dir.join("b.out"));
    assert_eq!(
        (sb["accepted"].as_u64(), sb["released"].as_u64()),
        (Some(0), Some(1)),
        "{sb}"
    );
    let mut c = spawn("c");
    let o = testkit::wait(coord, Duration::from_secs(300));
    let coord_err = std::fs::read_to_string(dir.join("coord.err")).unwrap_or_default();
    assert!(o.status.success(), "{coord_err}");
    assert!(
        coord_err.contains(&format!("b gave {on_b} back")),
        "{coord_err}"
    );
    let s = read_json(&dir.join("out/results.json"));
    let on = ran_on(&s);
    assert_eq!(on.len(), 4, "{on:?}");
    assert_eq!(on[&on_a], "a");
    assert_eq!(on[&on_b], "c", "{on:?}");
    assert_eq!(count_on(&s, "c"), 3, "{on:?}");
    kill(&c, "-INT");
    let _ = c.wait();
}
