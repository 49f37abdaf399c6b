//! A league across three hosts (network namespaces, see `testkit::netns`):
//! `paddock serve` on C (the router with TLS, usrpwd and the generated
//! access control, the arena, a built-in FTG entrant), team red's Rust FTG
//! agent on A, team blue's Python agent on B, each one process for the
//! whole league (`--follow-league`). Beside them, on B, the attacks of a
//! hostile team and of outsiders, each asserted to fail.

use serde_json::Value;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};
use testkit::netns::Hosts;

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_default()).unwrap_or(Value::Null)
}

fn tail(p: &Path) -> String {
    let s = std::fs::read_to_string(p).unwrap_or_default();
    s.lines().rev().take(12).collect::<Vec<_>>().join("\n")
}

fn paddock_ok(args: &[&str]) {
    let (ok, _, err) = testkit::run(args);
    assert!(ok, "paddock {args:?}: {err}");
}

#[test]
fn a_league_of_two_remote_teams_runs_over_quic_and_every_attack_fails() {
    let _serial = testkit::serial();
    let Some(py) = testkit::python(&["zenoh", "numpy"]) else {
        return;
    };
    let Some(mut hosts) = Hosts::or_skip("L") else {
        return;
    };
    let tmp = testkit::tmpdir("league");
    let dir = tmp.path().to_path_buf();
    if !testkit::certificates(&dir) {
        testkit::missing::<()>("openssl cannot make the test's certificates (apt install openssl)");
        return;
    }
    let d = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let teams = d("teams");
    let ca = d("ca.pem");
    // Every team reaches the hub over QUIC (TLS 1.3 inside), the league's
    // transport: zenoh-link-tls is unsound (eclipse-zenoh/zenoh#2557,
    // docs/teams.md); it lost or garbled blue's Python link in about one run
    // of four, and red's Rust one in CI (2026-12-18, its car retired "agent
    // left" at its first scan). The server still listens on tls/ too: a
    // wrong password there and a plain TCP client of it are refused.
    for (team, server, roles) in [
        ("red", "quic/10.77.1.1:7447", vec![]),
        ("blue", "quic/10.77.2.1:7447", vec![]),
        (
            "watch",
            "quic/10.77.2.1:7447",
            vec!["spectator", "follower"],
        ),
        ("rec", "quic/10.77.2.1:7447", vec!["recorder"]),
    ] {
        let mut args = vec!["teams", "add", team, "--server", server, "--ca", &ca];
        for r in &roles {
            args.extend(["--role", r]);
        }
        args.extend(["--dir", &teams]);
        paddock_ok(&args);
    }
    // Outsiders: blue's file with a wrong password (over TLS), with no
    // credentials (over QUIC), and a plain-TCP client of the TLS port.
    let blue: Value = read_json(&dir.join("teams/blue.json5"));
    let mut wrong = blue.clone();
    wrong["transport"]["auth"]["usrpwd"]["password"] = "0".repeat(32).into();
    wrong["connect"]["endpoints"] = serde_json::json!(["tls/10.77.2.1:7447"]);
    let mut none = blue.clone();
    none["transport"].as_object_mut().unwrap().remove("auth");
    let mut plain = blue.clone();
    plain["connect"]["endpoints"] = serde_json::json!(["tcp/10.77.2.1:7447"]);
    for (name, v) in [("wrong", &wrong), ("none", &none), ("plain", &plain)] {
        std::fs::write(dir.join(format!("{name}.json5")), v.to_string()).unwrap();
    }
    std::fs::write(
        dir.join("league.toml"),
        r#"name = "league"
tracks = ["paddock_ring"]
start_timeout_s = 40
time_limit = 200
[head_to_head]
laps = 2
format = "field"
rounds = 2
[[entrants]]
name = "Red"
agent = "remote"
team = "red"
[[entrants]]
name = "Blue"
agent = "remote"
team = "blue"
[[entrants]]
name = "House FTG"
agent = "ftg"
"#,
    )
    .unwrap();
    let out = dir.join("out");
    let serve = hosts.spawn(
        2,
        &[
            "serve",
            &d("league.toml"),
            "--listen",
            "tls/0.0.0.0:7447",
            "--listen",
            "quic/0.0.0.0:7447",
            "--tls-cert",
            &d("server.pem"),
            "--tls-key",
            &d("server.key"),
            "--teams",
            &teams,
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ],
        &dir.join("serve.log"),
    );
    let red = hosts.spawn(
        0,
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
    let agent_py = testkit::root().join("examples/python/ftg_agent.py");
    let peer = testkit::root().join("tests/python/league_peer.py");
    let (agent_py, peer) = (agent_py.to_str().unwrap(), peer.to_str().unwrap());
    let blue_agent = hosts.spawn_program(
        1,
        py,
        &[
            agent_py,
            "--team",
            "blue",
            "--credentials",
            &d("teams/blue.json5"),
            "--follow-league",
        ],
        &dir.join("blue.log"),
    );
    // Blue attacks through the first race; a spectator watches the league.
    let attack = hosts.spawn_program(
        1,
        py,
        &[
            peer,
            "attack",
            "--credentials",
            &d("teams/blue.json5"),
            "--team",
            "blue",
            "--victim",
            "red",
            "--seconds",
            "12",
            "--out",
            &d("attack.json"),
        ],
        &dir.join("attack.log"),
    );
    let watch = hosts.spawn_program(
        1,
        py,
        &[
            peer,
            "watch",
            "--credentials",
            &d("teams/watch.json5"),
            "--seconds",
            "25",
            "--out",
            &d("watch.json"),
        ],
        &dir.join("watch.log"),
    );
    // The server's own view of every sample stream (its own credentials,
    // which see everything): what a trainer there would receive.
    let local = out.join("server/local.json5");
    let start = Instant::now();
    while !local.exists() && start.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(100));
    }
    let server_watch = hosts.spawn_program(
        2,
        py,
        &[
            peer,
            "watch",
            "--credentials",
            local.to_str().unwrap(),
            "--seconds",
            "25",
            "--out",
            &d("server_watch.json"),
        ],
        &dir.join("server_watch.log"),
    );
    let record = hosts.spawn_program(
        1,
        py,
        &[
            peer,
            "record",
            "--credentials",
            &d("teams/rec.json5"),
            "--team",
            "rec",
            "--seconds",
            "10",
            "--out",
            &d("record.json"),
        ],
        &dir.join("record.log"),
    );
    let mut intruders = Vec::new();
    for name in ["wrong", "none", "plain"] {
        intruders.push((
            name,
            hosts.spawn_program(
                1,
                py,
                &[
                    peer,
                    "intrude",
                    "--config",
                    &d(&format!("{name}.json5")),
                    "--seconds",
                    "5",
                    "--out",
                    &d(&format!("{name}.out.json")),
                ],
                &dir.join(format!("{name}.log")),
            ),
        ));
    }

    assert!(
        hosts.wait(serve, Duration::from_secs(300)),
        "the league did not end: {}",
        tail(&dir.join("serve.err"))
    );
    assert!(
        hosts.children[serve].wait().unwrap().success(),
        "{}",
        tail(&dir.join("serve.err"))
    );
    for (k, what) in [
        (red, "red"),
        (blue_agent, "blue"),
        (attack, "attack"),
        (watch, "watch"),
        (server_watch, "server_watch"),
        (record, "record"),
    ] {
        assert!(
            hosts.wait(k, Duration::from_secs(60)),
            "{what} did not end: {}",
            tail(&dir.join(format!("{what}.err")))
        );
    }

    // Blue's subscriber on paddock/** saw its own scans and odometry and the
    // public keys, not one of red's, and none of its own fakes came back.
    let a = read_json(&dir.join("attack.json"));
    let got = &a["received"];
    assert!(a["sent"]["victim_drive"].as_u64().unwrap() > 1000, "{a}");
    assert!(got["own_scan"].as_u64().unwrap_or(0) > 1000, "{a}");
    assert!(got["status"].as_u64().unwrap_or(0) > 10, "{a}");
    assert!(got["next"].as_u64().unwrap_or(0) > 0, "{a}");
    for k in [
        "other_scan",
        "other_odom",
        "other_drive",
        "paddock/samples/**",
    ] {
        assert!(got.get(k).is_none(), "blue received {k}: {a}");
    }
    assert_eq!(a["marked_received"], 0, "{a}");
    // Nobody else received blue's fake status, events, weights or samples;
    // a follower's query of paddock/models/** got no answer from blue's
    // queryable.
    for f in ["watch.json", "server_watch.json"] {
        let w = read_json(&dir.join(f));
        assert_eq!(w["marked_received"], 0, "{f}: {w}");
        assert_eq!(w["model_replies"], 0, "{f}: {w}");
        assert!(
            w["received"]["status"].as_u64().unwrap_or(0) > 10,
            "{f}: {w}"
        );
    }
    let w = read_json(&dir.join("watch.json"));
    assert!(
        w["received"]["other_odom"].as_u64().unwrap_or(0) > 100,
        "{w}"
    );
    assert!(w["received"].get("other_scan").is_none(), "{w}");
    // The recorder's own stream arrived; its puts on another host's stream
    // and blue's on any stream did not.
    let s = read_json(&dir.join("server_watch.json"));
    let by_host = &s["samples_by_host"];
    assert!(by_host["rec"].as_u64().unwrap_or(0) > 50, "{s}");
    assert!(
        by_host.get("hostA").is_none() && by_host.get("blue").is_none(),
        "{s}"
    );
    // Red never saw blue's fakes (it would have logged ignoring an end
    // stamped 0 s); blue's own agent, the same identity as the attacker,
    // should not either, and the line is shown if a car fails below.
    let red_err = std::fs::read_to_string(dir.join("red.err")).unwrap_or_default();
    assert!(
        !red_err.contains("ATTACK"),
        "red saw blue's fakes: {red_err}"
    );
    // Every car of both races finished; each scan was answered by one
    // command or counted as a missed deadline (how many a stall of the
    // machine costs is not asserted), and nothing was rejected but the late
    // answers of missed ticks: nothing of blue's on red's key reached the
    // arena.
    let mut races = 0;
    for e in std::fs::read_dir(out.join("races")).unwrap() {
        let r = read_json(&e.unwrap().path().join("results.json"));
        races += 1;
        let cars = r["cars"].as_array().unwrap();
        assert_eq!(cars.len(), 3, "{r}");
        for c in cars {
            assert!(
                c["finished"] == true,
                "{c}\nblue: {}\nattack: {a}",
                tail(&dir.join("blue.err"))
            );
            answered_or_missed(c);
        }
    }
    assert_eq!(races, 2);
    let report = std::fs::read_to_string(out.join("results.md")).unwrap();
    for team in ["Red", "Blue", "House FTG"] {
        assert!(report.contains(team), "{report}");
    }
    let red_out = std::fs::read_to_string(dir.join("red.out")).unwrap();
    assert_eq!(
        red_out.lines().count(),
        2,
        "red drove both races: {red_out}"
    );

    // Outsiders: no session, or one that receives nothing.
    for (name, k) in intruders {
        assert!(hosts.wait(k, Duration::from_secs(30)), "{name}");
        let r = read_json(&dir.join(format!("{name}.out.json")));
        assert!(
            r["opened"] == false || r["received"] == 0,
            "{name}: {r}\n{}",
            tail(&dir.join(format!("{name}.err")))
        );
        assert_eq!(r["received"], 0, "{name}: {r}");
    }
}

/// What one league of [`latency_league`] left: each car's results, the
/// race's timing, and what the flooder (if any) sent.
struct LatencyRun {
    cars: Vec<Value>,
    timing: Value,
    flood: Value,
    /// The last lines of the agents' stderr, for failure messages.
    logs: String,
}

/// A one-race league of red (A) and blue (B), both Rust FTG agents, each
/// reaching the hub through a proxy in its own host that delays every chunk
/// `delay_ms` (± 20 %) each way; `flood`: blue also floods its own drive at
/// 20 kHz for 10 s.
fn latency_league(
    hosts: &mut Hosts,
    dir: &Path,
    link: &str,
    mode: &str,
    delay_ms: u64,
    peer: Option<&str>,
    time_limit: f64,
) -> LatencyRun {
    let name = format!("{link}{mode}{delay_ms}{}", peer.unwrap_or(""));
    let d = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let port = testkit::free_port();
    for (host, team, hub) in [(0, "red", "10.77.1.1:7447"), (1, "blue", "10.77.2.1:7447")] {
        let delay = Duration::from_millis(delay_ms);
        match link {
            "quic" => hosts.udp_delay_proxy(host, port, hub, delay, 0.2),
            _ => hosts.delay_proxy(host, port, hub, delay, 0.2),
        }
        let mut c = read_json(&dir.join(format!("teams/{team}.json5")));
        c["connect"]["endpoints"] = serde_json::json!([format!("{link}/127.0.0.1:{port}")]);
        std::fs::write(dir.join(format!("{team}-{name}.json5")), c.to_string()).unwrap();
    }
    let league = dir.join(format!("{name}.toml"));
    std::fs::write(
        &league,
        format!(
            r#"name = "{name}"
tracks = ["paddock_ring"]
start_timeout_s = 40
time_limit = {time_limit}
mode = "{mode}"
[head_to_head]
laps = 1
format = "field"
rounds = 1
[[entrants]]
name = "Red"
agent = "remote"
team = "red"
[[entrants]]
name = "Blue"
agent = "remote"
team = "blue"
"#
        ),
    )
    .unwrap();
    let out = dir.join(format!("out-{name}"));
    let serve = hosts.spawn(
        2,
        &[
            "serve",
            league.to_str().unwrap(),
            "--listen",
            "tls/0.0.0.0:7447",
            "--listen",
            "quic/0.0.0.0:7447",
            "--tls-cert",
            &d("server.pem"),
            "--tls-key",
            &d("server.key"),
            "--teams",
            &d("teams"),
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ],
        &dir.join(format!("serve-{name}.log")),
    );
    let mut agents = Vec::new();
    for (host, team) in [(0, "red"), (1, "blue")] {
        agents.push(hosts.spawn(
            host,
            &[
                "agent",
                "ftg",
                "--team",
                team,
                "--credentials",
                &d(&format!("{team}-{name}.json5")),
                "--follow-league",
            ],
            &dir.join(format!("{team}-{name}.log")),
        ));
    }
    // Blue's hostile side: `flood` (its own drive at 20 kHz for 10 s) or
    // `attack` (red's keys and the public ones, see league_peer.py).
    let flooder = peer.map(|what| {
        let script = testkit::root().join("tests/python/league_peer.py");
        let creds = d(&format!("blue-{name}.json5"));
        let out = d(&format!("{what}-{name}.json"));
        let mut args = vec![script.to_str().unwrap().to_string(), what.to_string()];
        args.extend(
            ["--credentials", &creds, "--team", "blue", "--victim", "red"].map(String::from),
        );
        args.extend(["--rate", "20000", "--seconds", "10", "--out", &out].map(String::from));
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        hosts.spawn_program(1, "python3", &args, &dir.join(format!("{what}-{name}.log")))
    });
    assert!(
        hosts.wait(serve, Duration::from_secs(240)),
        "{name}: the league did not end: {}",
        tail(&dir.join(format!("serve-{name}.err")))
    );
    let logs = || {
        ["red", "blue", peer.unwrap_or("none"), "serve"]
            .iter()
            .map(|w| format!("{w}: {}", tail(&dir.join(format!("{w}-{name}.err")))))
            .collect::<Vec<_>>()
            .join("\n")
    };
    for k in agents.into_iter().chain(flooder) {
        assert!(
            hosts.wait(k, Duration::from_secs(60)),
            "{name}: a team did not end\n{}",
            logs()
        );
    }
    let race = std::fs::read_dir(out.join("races"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let r = read_json(&race.join("results.json"));
    assert!(
        r["cars"].is_array(),
        "{name}: {}",
        tail(&dir.join(format!("serve-{name}.err")))
    );
    LatencyRun {
        cars: r["cars"].as_array().unwrap().clone(),
        timing: r["timing"].clone(),
        flood: read_json(&dir.join(format!("{}-{name}.json", peer.unwrap_or("none")))),
        logs: format!("{}\narena: {}", logs(), tail(&race.join("race.log"))),
    }
}

/// Hosts, certificates and the two teams, for the latency cases.
fn latency_setup(tag: &str) -> Option<(Hosts, testkit::TempDir)> {
    testkit::python(&["zenoh"])?;
    let hosts = Hosts::or_skip(tag)?;
    let tmp = testkit::tmpdir("latency");
    if !testkit::certificates(tmp.path()) {
        return testkit::missing(
            "openssl cannot make the test's certificates (apt install openssl)",
        );
    }
    let teams = tmp.path().join("teams");
    let ca = tmp.path().join("ca.pem");
    for (team, server) in [
        ("red", "quic/10.77.1.1:7447"),
        ("blue", "quic/10.77.2.1:7447"),
    ] {
        paddock_ok(&[
            "teams",
            "add",
            team,
            "--server",
            server,
            "--ca",
            ca.to_str().unwrap(),
            "--dir",
            teams.to_str().unwrap(),
        ]);
    }
    Some((hosts, tmp))
}

/// A lockstep car's accounting, which a busy machine cannot change: every
/// scan answered by one command or counted as a missed deadline, and no
/// command rejected but the late answers of missed ticks.
fn answered_or_missed(c: &Value) {
    let n = |k: &str| c[k].as_u64().unwrap_or_else(|| panic!("{k} missing: {c}"));
    let (scans, commands, missed, rejected) = (
        n("scans"),
        n("commands"),
        n("missed_deadlines"),
        n("rejected_commands"),
    );
    assert_eq!(commands + missed, scans, "{c}");
    assert!(rejected <= missed, "{c}");
}

fn car<'a>(run: &'a LatencyRun, name: &str) -> &'a Value {
    run.cars.iter().find(|c| c["car"] == name).unwrap()
}

#[test]
fn across_delayed_links_lockstep_at_5_ms_and_realtime_at_25_ms_finish_and_a_flood_is_refused() {
    let _serial = testkit::serial();
    let Some((mut hosts, tmp)) = latency_setup("T") else {
        return;
    };
    let dir = tmp.path();
    // Lockstep, 5 ms (± 20 %) each way: every tick waits for both teams'
    // commands across their links, and none misses its deadline.
    let lock = latency_league(&mut hosts, dir, "quic", "lockstep", 5, None, 120.0);
    for c in &lock.cars {
        assert!(c["finished"] == true, "{c}");
        answered_or_missed(c);
    }
    // Real time at 100 Hz, 25 ms each way, blue flooding its own drive at
    // 20 kHz for 10 s: both finish, the flood is
    // counted as rejected, and each command's age shows the round trip.
    let rt = latency_league(
        &mut hosts,
        dir,
        "quic",
        "realtime",
        25,
        Some("flood"),
        120.0,
    );
    // (How many ticks a second the race kept under the flood is the
    // machine's: printed, not asserted.)
    println!("real time under the flood: {}", rt.timing);
    let sent = rt.flood["sent"].as_u64().unwrap_or(0);
    assert!(
        sent > 1_000,
        "the flood: {}\n{:?}\n{}",
        rt.flood,
        rt.cars,
        rt.logs
    );
    let (red, blue) = (car(&rt, "red"), car(&rt, "blue"));
    for c in [red, blue] {
        assert!(c["finished"] == true, "{c}\n{}", rt.logs);
        let age = &c["command_age_ms"];
        // Out and back, 25 ms each way (-20 %), plus the agent's compute.
        assert!(age["p50"].as_f64().unwrap() >= 40.0, "{c}");
    }
    // What of the flood reached the arena was refused and counted (Zenoh
    // drops part of a flood on the way: puts are sent with drop congestion
    // control; 33,841 and over 100,000 of 200,000 arrived in two runs), and
    // no more than blue sent plus its own agent's superseded answers.
    let rejected = blue["rejected_commands"].as_u64().unwrap();
    assert!(
        rejected > 100 && rejected <= sent + blue["scans"].as_u64().unwrap(),
        "{blue}\n{}",
        rt.flood
    );
    // Every one of red's answers reached the arena and nothing else did on
    // its key: each scan's answer was taken or, when the jitter landed two
    // answers in one tick, superseded (counted as rejected). A few may be
    // in flight at the end. Three in four are taken in their own tick but
    // in the ticks that started late: a tick the machine delays (this VM
    // wakes a sleeping thread over 1 ms late in a few per cent of 10 ms
    // periods when idle, and in a quarter to a third of them under this
    // test's load, flood or not) gathers two answers. (Blue's flood fills
    // only blue's own queue at the arena: race::inbox.)
    let (scans, taken, rejected) = (
        red["scans"].as_u64().unwrap(),
        red["commands"].as_u64().unwrap(),
        red["rejected_commands"].as_u64().unwrap(),
    );
    let late = rt.timing["late_ticks"].as_u64().unwrap();
    assert!(
        taken + rejected <= scans
            && taken + rejected + 10 >= scans
            && taken * 4 >= scans.saturating_sub(late) * 3,
        "{red}\n{}",
        rt.timing
    );
}

/// The latency table of docs/teams.md (a measurement, not a check: run
/// with `cargo test --test league -- --ignored --nocapture`): 10 s of sim
/// time per case, both teams behind delaying proxies.
#[test]
#[ignore]
fn latency_table() {
    let _serial = testkit::serial();
    let Some((mut hosts, tmp)) = latency_setup("M") else {
        return;
    };
    println!("| link | mode | delay each way | ticks/s | missed deadlines | command age p50 / p99 / max (ms) |");
    println!("|---|---|---|---|---|---|");
    for (link, mode) in [
        ("tls", "lockstep"),
        ("quic", "lockstep"),
        ("quic", "realtime"),
    ] {
        for delay in [0, 5, 25] {
            let r = latency_league(&mut hosts, tmp.path(), link, mode, delay, None, 10.0);
            let missed: u64 = r
                .cars
                .iter()
                .map(|c| c["missed_deadlines"].as_u64().unwrap_or(0))
                .sum();
            let age = |k: &str| {
                r.cars
                    .iter()
                    .map(|c| c["command_age_ms"][k].as_f64().unwrap_or(f64::NAN))
                    .fold(f64::NAN, f64::max)
            };
            println!(
                "| {link} | {mode} | {delay} ms ± 20 % | {:.0} | {missed} | {:.0} / {:.0} / {:.0} |",
                r.timing["ticks_per_second"].as_f64().unwrap_or(f64::NAN),
                age("p50"),
                age("p99"),
                age("max")
            );
        }
    }
}

#[test]
fn red_drives_the_same_line_with_and_without_blues_attack() {
    let _serial = testkit::serial();
    let Some((mut hosts, tmp)) = latency_setup("S") else {
        return;
    };
    // The same lockstep league twice (deterministic: seeded noise, FTG on
    // both sides), once with blue attacking red's keys throughout.
    let plain = latency_league(&mut hosts, tmp.path(), "quic", "lockstep", 0, None, 120.0);
    let attacked = latency_league(
        &mut hosts,
        tmp.path(),
        "quic",
        "lockstep",
        0,
        Some("attack"),
        120.0,
    );
    // One fake command a scan of blue's: how many is the lockstep's pace
    // (over QUIC with the attack's puts, 314 in 10 s in one run, against
    // over 1,000 over TLS), so only that it ran throughout is asserted.
    println!("attacked: {}", attacked.timing);
    assert!(
        attacked.flood["sent"]["victim_drive"].as_u64().unwrap_or(0) > 100,
        "the attack did not run: {}\n{}",
        attacked.flood,
        attacked.logs
    );
    let (a, b) = (car(&plain, "red"), car(&attacked, "red"));
    assert!(a["finished"] == true, "{a}");
    for k in [
        "lap_times",
        "progress_m",
        "mean_abs_steer_rate",
        "abs_mean_steer_rate",
        "collisions",
        "scans",
        "commands",
        "rejected_commands",
    ] {
        assert_eq!(a[k], b[k], "red's {k} with and without the attack");
    }
}

#[test]
fn with_mutual_tls_only_a_team_with_its_certificate_gets_in() {
    let _serial = testkit::serial();
    let Some(py) = testkit::python(&["zenoh"]) else {
        return;
    };
    let tmp = testkit::tmpdir("mtls");
    let dir = tmp.path();
    // A CA, the server's certificate for loopback, and red's client one.
    let sh = format!(
        "set -e; cd {d}; \
         openssl req -x509 -newkey rsa:2048 -nodes -keyout ca.key -out ca.pem -days 2 -subj /CN=paddock-test-ca; \
         openssl req -newkey rsa:2048 -nodes -keyout server.key -out server.csr -subj /CN=league; \
         printf 'subjectAltName=IP:127.0.0.1\\n' > san.ext; \
         openssl x509 -req -in server.csr -CA ca.pem -CAkey ca.key -CAcreateserial -out server.pem -days 2 -extfile san.ext; \
         openssl req -newkey rsa:2048 -nodes -keyout red.key -out red.csr -subj /CN=red; \
         printf 'extendedKeyUsage=clientAuth\\n' > client.ext; \
         openssl x509 -req -in red.csr -CA ca.pem -CAkey ca.key -CAcreateserial -out red.pem -days 2 -extfile client.ext",
        d = dir.display()
    );
    if !Command::new("sh")
        .args(["-c", &sh])
        .output()
        .is_ok_and(|o| o.status.success())
    {
        testkit::missing::<()>("openssl cannot make the test's certificates (apt install openssl)");
        return;
    }
    let d = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let server = format!("quic/127.0.0.1:{}", testkit::free_port());
    let teams = d("teams");
    paddock_ok(&[
        "teams",
        "add",
        "red",
        "--server",
        &server,
        "--ca",
        &d("ca.pem"),
        "--cert",
        &d("red.pem"),
        "--key",
        &d("red.key"),
        "--dir",
        &teams,
    ]);
    paddock_ok(&[
        "teams",
        "add",
        "blue",
        "--server",
        &server,
        "--ca",
        &d("ca.pem"),
        "--dir",
        &teams,
    ]);
    // Red's own file without its certificate: the password alone is not enough.
    let mut bare = read_json(&dir.join("teams/red.json5"));
    assert!(bare["transport"]["link"]["tls"]["connect_certificate_base64"].is_string());
    let tls = bare["transport"]["link"]["tls"].as_object_mut().unwrap();
    tls.remove("connect_certificate_base64");
    tls.remove("connect_private_key_base64");
    std::fs::write(dir.join("bare.json5"), bare.to_string()).unwrap();
    std::fs::write(
        dir.join("league.toml"),
        "name = \"mtls\"\ntracks = [\"paddock_ring\"]\nstart_timeout_s = 30\n[time_trial]\nlaps = 1\n\
         [[entrants]]\nname = \"Red\"\nagent = \"remote\"\nteam = \"red\"\n",
    )
    .unwrap();
    let out = dir.join("out");
    let spawn = |args: &[&str], log: &str| {
        Command::new(testkit::paddock())
            .args(args)
            .stdout(std::fs::File::create(dir.join(format!("{log}.out"))).unwrap())
            .stderr(std::fs::File::create(dir.join(format!("{log}.err"))).unwrap())
            .spawn()
            .unwrap()
    };
    let serve = spawn(
        &[
            "serve",
            &d("league.toml"),
            "--listen",
            &server,
            "--tls-cert",
            &d("server.pem"),
            "--tls-key",
            &d("server.key"),
            "--tls-client-ca",
            &d("ca.pem"),
            "--teams",
            &teams,
            "--out",
            out.to_str().unwrap(),
            "--quiet",
            // The league's other layout, the arena a client of the router
            // (the other tests run the default, the arena in the router).
            "--arena-process",
        ],
        "serve",
    );
    let peer = testkit::root().join("tests/python/league_peer.py");
    let intruders: Vec<_> = ["blue", "bare"]
        .iter()
        .map(|who| {
            let config = if *who == "blue" {
                d("teams/blue.json5")
            } else {
                d("bare.json5")
            };
            let child = Command::new(py)
                .arg(&peer)
                .args(["intrude", "--config", &config, "--seconds", "5", "--out"])
                .arg(dir.join(format!("{who}.json")))
                .stderr(std::fs::File::create(dir.join(format!("{who}.err"))).unwrap())
                .spawn()
                .unwrap();
            (*who, child)
        })
        .collect();
    let red = spawn(
        &[
            "agent",
            "ftg",
            "--team",
            "red",
            "--credentials",
            &d("teams/red.json5"),
            "--follow-league",
        ],
        "red",
    );
    let status = testkit::wait(serve, Duration::from_secs(180));
    assert!(status.status.success(), "{}", tail(&dir.join("serve.err")));
    testkit::wait(red, Duration::from_secs(30));
    let race = std::fs::read_dir(out.join("races"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let r = read_json(&race.join("results.json"));
    assert_eq!(
        r["cars"][0]["finished"],
        true,
        "{r}\n{}",
        tail(&dir.join("red.err"))
    );
    for (who, child) in intruders {
        testkit::wait(child, Duration::from_secs(30));
        let v = read_json(&dir.join(format!("{who}.json")));
        assert!(
            v["opened"] == false || v["received"] == 0,
            "{who}: {v}\n{}",
            tail(&dir.join(format!("{who}.err")))
        );
        assert_eq!(v["received"], 0, "{who}: {v}");
    }
}
