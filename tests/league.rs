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

/// A CA and a server certificate for the hub's two addresses.
fn certificates(dir: &Path) -> bool {
    let sh = format!(
        "set -e; cd {d}; \
         openssl req -x509 -newkey rsa:2048 -nodes -keyout ca.key -out ca.pem -days 2 -subj /CN=paddock-test-ca; \
         openssl req -newkey rsa:2048 -nodes -keyout server.key -out server.csr -subj /CN=league; \
         printf 'subjectAltName=IP:10.77.1.1,IP:10.77.2.1\\n' > san.ext; \
         openssl x509 -req -in server.csr -CA ca.pem -CAkey ca.key -CAcreateserial -out server.pem -days 2 -extfile san.ext",
        d = dir.display()
    );
    Command::new("sh")
        .args(["-c", &sh])
        .output()
        .is_ok_and(|o| o.status.success())
}

fn paddock_ok(args: &[&str]) {
    let (ok, _, err) = testkit::run(args);
    assert!(ok, "paddock {args:?}: {err}");
}

#[test]
fn a_league_of_two_remote_teams_runs_over_tls_and_every_attack_fails() {
    let _serial = testkit::serial();
    let Some(py) = testkit::python(&["zenoh", "numpy"]) else {
        return;
    };
    let Some(mut hosts) = Hosts::new("L").or_else(|| {
        testkit::missing("`ip netns add` is not permitted here (needs root and CAP_SYS_ADMIN)")
    }) else {
        return;
    };
    let tmp = testkit::tmpdir("league");
    let dir = tmp.path().to_path_buf();
    if !certificates(&dir) {
        testkit::missing::<()>("openssl cannot make the test's certificates (apt install openssl)");
        return;
    }
    let d = |f: &str| dir.join(f).to_str().unwrap().to_string();
    let teams = d("teams");
    let ca = d("ca.pem");
    // Red reaches the hub from A, blue and the watcher from B.
    for (team, server, roles) in [
        ("red", "tls/10.77.1.1:7447", vec![]),
        ("blue", "tls/10.77.2.1:7447", vec![]),
        ("watch", "tls/10.77.2.1:7447", vec!["spectator", "follower"]),
        ("rec", "tls/10.77.2.1:7447", vec!["recorder"]),
    ] {
        let mut args = vec!["teams", "add", team, "--server", server, "--ca", &ca];
        for r in &roles {
            args.extend(["--role", r]);
        }
        args.extend(["--dir", &teams]);
        paddock_ok(&args);
    }
    // Outsiders: blue's file with a wrong password, with no credentials, and
    // a plain-TCP client of the TLS port.
    let blue: Value = read_json(&dir.join("teams/blue.json5"));
    let mut wrong = blue.clone();
    wrong["transport"]["auth"]["usrpwd"]["password"] = "0".repeat(32).into();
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

    // Every car of both races finished, with no missed deadline; the
    // arena took exactly one command per scan from red (nothing of blue's
    // on red's key reached it) and rejected none.
    let mut races = 0;
    for e in std::fs::read_dir(out.join("races")).unwrap() {
        let r = read_json(&e.unwrap().path().join("results.json"));
        races += 1;
        let cars = r["cars"].as_array().unwrap();
        assert_eq!(cars.len(), 3, "{r}");
        for c in cars {
            assert!(
                c["finished"] == true && c["missed_deadlines"] == 0,
                "{c}\nblue: {}",
                tail(&dir.join("blue.err"))
            );
            assert_eq!(c["commands"], c["scans"], "{c}");
            assert_eq!(c["rejected_commands"], 0, "{c}");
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
