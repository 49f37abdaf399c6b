//! Distributed collection and training across three hosts, built on this one
//! machine with Linux network namespaces and veth pairs (`ip netns`, root):
//!
//! ```text
//!  host A 10.77.1.2 ──veth── 10.77.1.1 ┐
//!                                      host C: trainer (Zenoh router), later
//!  host B 10.77.2.2 ──veth── 10.77.2.1 ┘        a --follow-weights PI-AttNP
//! ```
//!
//! A and B each run `paddock race --record --connect <C>` with two FTG cars
//! on different tracks; C runs `paddock trainer`. Mid-collection B's link
//! goes down for 12 s (past Zenoh's lease: the sessions across it close and
//! reconnect) and comes back. Every address is inside the
//! namespaces. Skips with a message where `ip netns` is not permitted.

use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_default()).unwrap_or(Value::Null)
}

fn wait_for(limit: Duration, mut f: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < limit {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    false
}

fn log_tail(p: &Path) -> String {
    let s = std::fs::read_to_string(p).unwrap_or_default();
    s.lines().rev().take(15).collect::<Vec<_>>().join("\n")
}

#[test]
fn three_hosts_collect_train_and_follow_through_a_link_outage() {
    let _serial = testkit::serial();
    let Some(mut hosts) = testkit::netns::Hosts::or_skip("") else {
        return;
    };
    let tmp = testkit::tmpdir("netns");
    let dir = tmp.path().to_path_buf();
    let tdir = dir.join("trainer");
    let td = tdir.to_str().unwrap();

    // Host C: the trainer, a Zenoh router listening on both links.
    let trainer = hosts.spawn(
        2,
        &[
            "trainer",
            "--model",
            "pinp",
            "--control-prior",
            "ftg",
            "--listen",
            "tcp/0.0.0.0:7447",
            "--out",
            td,
            "--checkpoint-every",
            "10",
            "--quiet",
        ],
        &dir.join("trainer.log"),
    );
    std::thread::sleep(Duration::from_millis(500));
    // Hosts A and B: two FTG cars each, recording, on different tracks.
    let mut races = Vec::new();
    for (i, track, laps, host) in [
        (0, "paddock_ring", "8", "hostA"),
        (1, "paddock_esses", "12", "hostB"),
    ] {
        let out = dir.join(host);
        let connect = format!("tcp/10.77.{}.1:7447", i + 1);
        let k = hosts.spawn(
            i,
            &[
                "race",
                "--track",
                track,
                "--laps",
                laps,
                "--agents",
                "ftg,ftg",
                "--record",
                "--connect",
                &connect,
                "--host",
                host,
                "--out",
                out.to_str().unwrap(),
                "--quiet",
            ],
            &dir.join(format!("{host}.log")),
        );
        races.push((k, out, host));
    }
    // The first checkpoint, then host C's learner joins a race of its own:
    // it drives over loopback and follows the weights on a session to the
    // trainer (--join).
    assert!(
        wait_for(Duration::from_secs(90), || tdir
            .join("checkpoints/latest.json")
            .exists()),
        "no checkpoint: {}",
        log_tail(&dir.join("trainer.err"))
    );
    let learn_out = dir.join("hostC");
    let learn_race = hosts.spawn(
        2,
        &[
            "race",
            "--track",
            "paddock_hairpins",
            "--laps",
            "2",
            "--agents",
            "external",
            "--name",
            "learn",
            "--port",
            "7450",
            "--out",
            learn_out.to_str().unwrap(),
            "--quiet",
        ],
        &dir.join("hostC.log"),
    );
    let learner = hosts.spawn(
        2,
        &[
            "agent",
            "pinp",
            "--follow-weights",
            "pinp",
            "--race",
            "learn",
            "--car",
            "car1",
            "--connect",
            "tcp/127.0.0.1:7450",
            "--join",
            "tcp/127.0.0.1:7447",
        ],
        &dir.join("learner.log"),
    );
    // Host B's link goes down for a while, mid-collection, and comes back.
    std::thread::sleep(Duration::from_secs(2));
    hosts.link(1, false);
    // 12 s: past Zenoh's 10 s lease, so the sessions across the link are
    // closed and must reconnect (PADDOCK_TEST_OUTAGE_S sets another length).
    let outage: f64 = std::env::var("PADDOCK_TEST_OUTAGE_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(12.0);
    std::thread::sleep(Duration::from_secs_f64(outage));
    hosts.link(1, true);

    for (k, out, host) in &races {
        assert!(
            hosts.wait(*k, Duration::from_secs(240)),
            "{host}'s race did not end: {}",
            log_tail(&dir.join(format!("{host}.err")))
        );
        assert!(out.join("results.json").exists(), "{host}: no results.json");
    }
    assert!(
        hosts.wait(learn_race, Duration::from_secs(120)),
        "the learner's race did not end"
    );
    assert!(
        hosts.wait(learner, Duration::from_secs(30)),
        "the learner did not end"
    );

    // What each agent says it sent, against what the trainer holds.
    let mut sent: BTreeMap<String, Value> = BTreeMap::new();
    for (_, out, host) in &races {
        let r = read_json(&out.join("results.json"));
        for c in r["cars"].as_array().unwrap() {
            let rec = &c["agent_stats"]["policy"]["record"];
            assert!(
                rec.is_object(),
                "{host}/{}: no record stats in {c}",
                c["car"]
            );
            // Eight processes share two cores here: how many deadlines a
            // stall costs is the scheduler's (printed, not asserted);
            // `paddock bench loop --record` measures what recording itself
            // costs. Counted: the agent answered, and the arena took at
            // most one command per scan.
            let (missed, ticks, scans, commands) = (
                c["missed_deadlines"].as_u64().unwrap(),
                c["agent_stats"]["ticks"].as_u64().unwrap(),
                c["scans"].as_u64().unwrap(),
                c["commands"].as_u64().unwrap(),
            );
            println!(
                "{host}/{}: {ticks} ticks, {missed} missed deadlines",
                c["car"].as_str().unwrap()
            );
            assert!(
                ticks > 0 && commands > 0 && commands <= scans,
                "{host}/{}: {ticks} agent ticks, {commands} commands for {scans} scans",
                c["car"]
            );
            sent.insert(rec["stream"].as_str().unwrap().to_string(), rec.clone());
        }
    }
    assert_eq!(sent.len(), 4, "{sent:?}");
    let status_path = tdir.join("status.json");
    let caught_up = wait_for(Duration::from_secs(60), || {
        let st = read_json(&status_path);
        sent.iter()
            .all(|(s, r)| st["streams"][s]["held"] == r["samples"])
    });
    let _ = Command::new("kill")
        .args(["-INT", &hosts.children[trainer].id().to_string()])
        .status();
    assert!(
        hosts.wait(trainer, Duration::from_secs(60)),
        "the trainer did not stop on SIGINT"
    );
    let st = read_json(&status_path);
    println!("stream                         sent  received(held)  duplicates dropped  gaps  resent batches/samples  unacked");
    for (s, r) in &sent {
        let t = &st["streams"][s];
        println!(
            "{s:<30} {:>6} {:>8} {:>10} {:>6} {:>8}/{:<8} {:>6}",
            r["samples"],
            t["held"],
            t["duplicates"],
            t["gaps"],
            r["resent_batches"],
            r["resent_samples"],
            r["unacked_samples"]
        );
    }
    println!(
        "trainer: {} samples, {} steps, checkpoint {}, MAE {}, batches refused as damaged/undecodable {}",
        st["samples"], st["training"]["steps"], st["training"]["checkpoint_step"], st["training"]["mae"], st["undecodable"]
    );
    assert!(
        caught_up,
        "the trainer does not hold every sent sample: {st}"
    );
    for (s, r) in &sent {
        let t = &st["streams"][s];
        assert!(
            r["samples"].as_u64().unwrap() > 1000,
            "{s}: too few samples {r}"
        );
        assert_eq!(t["held"], r["samples"], "{s}");
        assert_eq!(t["end"], r["samples"], "{s}");
        assert_eq!(t["gaps"], 0, "{s}");
        assert_eq!(r["unacked_samples"], 0, "{s}: {r}");
        assert_eq!(r["dropped_samples"], 0, "{s}: {r}");
    }
    // Exactly once on disk: every sequence number of every stream once.
    let mut seen: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for (_, p) in trainer::ingest::shards(&tdir.join("data")).unwrap() {
        let (batches, _) = trainer::ingest::read_batches(&p).unwrap();
        for b in batches {
            seen.entry(b.stream.clone())
                .or_default()
                .extend(b.first_seq..b.end_seq());
        }
    }
    for (s, r) in &sent {
        let mut v = seen.remove(s).unwrap_or_default();
        v.sort_unstable();
        let n = r["samples"].as_u64().unwrap();
        assert_eq!(
            v.len() as u64,
            n,
            "{s}: the dataset has {} rows for {n} sent",
            v.len()
        );
        assert!(
            v.iter().enumerate().all(|(i, &x)| x == i as u64),
            "{s}: not 0..{n} once each"
        );
    }
    assert!(
        st["training"]["steps"].as_u64().unwrap() >= 10,
        "the trainer took no steps: {st}"
    );
    assert_eq!(st["training"]["failed_steps"], 0, "{st}");
    // The learner swapped in at least one update and kept driving.
    let out = std::fs::read_to_string(dir.join("learner.out")).unwrap();
    let stats: Value = out
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .unwrap_or_else(|| {
            panic!(
                "learner printed no stats: {}",
                log_tail(&dir.join("learner.err"))
            )
        });
    let follow = &stats["policy"]["follow"];
    println!(
        "learner: {} ticks, {} weight updates, last step {}",
        stats["ticks"], follow["updates"], follow["step"]
    );
    assert!(
        follow["updates"].as_u64().unwrap() >= 1,
        "no weight update reached the learner: {stats}"
    );
    let r = read_json(&learn_out.join("results.json"));
    let c = &r["cars"][0];
    assert!(
        c["laps_completed"].as_u64().unwrap_or(0) >= 1 || c["finished"] == true,
        "the learner did not keep driving: {c}"
    );
    let (scans, commands) = (
        c["scans"].as_u64().unwrap(),
        c["commands"].as_u64().unwrap(),
    );
    assert!(commands > 0 && commands <= scans, "{c}");
}

/// A recorder in Python (examples/python/record_samples.py) reaches a
/// trainer on loopback: the trainer decodes its batches (layout and CRC), and
/// acknowledges every sample; the dataset holds them once each. A trainer
/// restarted on the same folder resumes: it knows the samples it has (the
/// same batches sent again are duplicates) and its last checkpoint.
#[test]
fn a_python_recorder_streams_to_the_trainer() {
    let _serial = testkit::serial();
    if testkit::python(&["zenoh", "numpy"]).is_none() {
        return;
    }
    let tmp = testkit::tmpdir("pyrec");
    let dir = tmp.path().to_path_buf();
    let port = testkit::free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let run = |expect_steps: u64| -> Value {
        let mut trainer = Command::new(testkit::paddock())
            .args([
                "trainer",
                "--model",
                "resmlp",
                "--mode",
                "peer",
                "--listen",
                &ep,
                "--quiet",
                "--idle-exit",
                "2",
                "--out",
            ])
            .arg(&dir)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(500));
        let script =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/python/record_samples.py");
        let out = Command::new("python3")
            .arg(&script)
            .args([
                "--connect",
                &ep,
                "--stream",
                "pyhost/race1/car1",
                "--samples",
                "420",
            ])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        let r: Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(r["acked"], 420, "{r}");
        let start = Instant::now();
        while trainer.try_wait().unwrap().is_none() && start.elapsed() < Duration::from_secs(30) {
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = trainer.kill();
        let o = trainer.wait_with_output().unwrap();
        let st: Value =
            serde_json::from_slice(&o.stdout).expect("the trainer's final status on stdout");
        let s = &st["streams"]["pyhost/race1/car1"];
        assert_eq!(s["held"], 420, "{st}");
        assert_eq!(s["gaps"], 0, "{st}");
        assert_eq!(st["undecodable"], 0, "{st}");
        assert_eq!(st["training"]["steps"], expect_steps, "{st}");
        st
    };
    // The 420 rows train the Res-MLP: 420 / 50 = 8 steps.
    let first = run(8);
    assert_eq!(first["duplicates"], 0, "{first}");
    assert_eq!(first["training"]["checkpoint_step"], 8, "{first}");
    // Restarted: all 420 again are duplicates, nothing new to train on, and
    // the step count goes on from the checkpoint.
    let second = run(8);
    assert_eq!(second["resumed_samples"], 420, "{second}");
    assert_eq!(second["duplicates"], 420, "{second}");
    assert_eq!(second["samples"], 420, "{second}");
    let (batches, _) =
        trainer::ingest::read_batches(&trainer::ingest::shards(&dir.join("data")).unwrap()[0].1)
            .unwrap();
    assert_eq!(batches.iter().map(|b| b.len()).sum::<usize>(), 420);
}
