//! Tournaments with real processes: an external Python agent among the
//! entrants (ranked like the others), an entrant that never joins (DNF rows,
//! the tournament goes on), and `paddock reproduce --quick` whose report
//! renders in headless Chromium with no error.

use serde_json::Value;
use std::path::Path;
use std::process::Command;

#[test]
fn a_python_entrant_is_ranked_and_a_ghost_gets_dnf_rows() {
    let _s = testkit::serial();
    if testkit::python(&["zenoh", "numpy"]).is_none() {
        return;
    }
    let tmp = testkit::tmpdir("python");
    let dir = tmp.path().to_path_buf();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/python/ftg_agent.py");
    let cfg = dir.join("t.toml");
    std::fs::write(
        &cfg,
        format!(
            r#"name = "pytest"
tracks = ["paddock_esses"]
start_timeout_s = 5
[time_trial]
laps = 1
[head_to_head]
laps = 1
format = "round-robin"
[[entrants]]
name = "FTG"
agent = "ftg"
[[entrants]]
name = "Python FTG"
agent = "command"
command = ["python3", "{}", "--race", "{{race}}", "--car", "{{car}}", "--connect", "{{endpoint}}"]
[[entrants]]
name = "Ghost"
agent = "command"
command = ["false"]
"#,
            script.display()
        ),
    )
    .unwrap();
    let out = Command::new(testkit::paddock())
        .args([
            "tournament",
            cfg.to_str().unwrap(),
            "--quiet",
            "--jobs",
            "2",
            "--out",
            dir.join("report").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report/results.json")).unwrap())
            .unwrap();
    // 3 time trials + 3 pairs x 2 grid orders.
    assert_eq!(r["races"].as_array().unwrap().len(), 9);
    let standings: Vec<&str> = r["standings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    assert_eq!(standings.len(), 3);
    assert_eq!(standings[2], "Ghost", "{standings:?}");
    let e = |n: &str| {
        r["entrants"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["name"] == n)
            .unwrap()
            .clone()
    };
    let py = e("Python FTG");
    assert_eq!(py["time_trial"]["completion_rate"], 1.0, "{py}");
    assert!(py["time_trial"]["lap_time_mean_s"].as_f64().unwrap() > 10.0);
    let ghost = e("Ghost");
    assert_eq!(ghost["overall"]["dnf"].as_u64().unwrap(), 5, "{ghost}");
    assert_eq!(ghost["overall"]["completion_rate"], 0.0);
    // FTG's agent reports its compute per tick.
    assert!(e("FTG")["overall"]["compute_us_p50"].as_f64().unwrap() > 0.0);
    // Both head-to-head orders of FTG vs Python put each in front once.
    let grids: Vec<Vec<usize>> = r["races"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|x| x["event"] == "head_to_head")
        .map(|x| serde_json::from_value(x["grid"].clone()).unwrap())
        .collect();
    assert!(
        grids.contains(&vec![0, 1]) && grids.contains(&vec![1, 0]),
        "{grids:?}"
    );
    let md = std::fs::read_to_string(dir.join("report/results.md")).unwrap();
    assert!(md.contains("| Python FTG |"), "{md}");
}

#[test]
fn reproduce_quick_writes_a_report_that_renders_in_chromium() {
    let Some(chrome) = testkit::chromium() else {
        return;
    };
    let _s = testkit::serial();
    let tmp = testkit::tmpdir("reproduce");
    let dir = tmp.path().to_path_buf();
    let out = Command::new(testkit::paddock())
        .args([
            "reproduce",
            "--quick",
            "--quiet",
            "--out",
            dir.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Logs a tournament can afford: the whole run (data, models, 21 race
    // logs, report) within 100 MB.
    let size = dir_size(&dir);
    eprintln!("reproduce --quick: {:.1} MB on disk", size as f64 / 1e6);
    assert!(size < 100_000_000, "{size} bytes");
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap()).unwrap();
    let names: Vec<&str> = r["entrants"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["name"].as_str().unwrap())
        .collect();
    for want in ["FTG", "PI-AttNP", "PI-AttNP+CBF", "AttNP", "Res-MLP"] {
        assert!(names.contains(&want), "{names:?}");
        let e = r["entrants"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["name"] == want)
            .unwrap();
        for k in [
            "lap_time_mean_s",
            "collisions_per_run",
            "steer_rate_abs_of_mean_rad_s",
            "steer_rate_mean_of_abs_rad_s",
            "completion_rate",
            "missed_deadlines",
            "compute_us_p50",
            "compute_us_p99",
        ] {
            assert!(
                e["time_trial"][k].is_number(),
                "{want}: {k} = {}",
                e["time_trial"][k]
            );
        }
        for k in ["wins", "mean_position", "overtakes", "car_contacts", "elo"] {
            assert!(e["head_to_head"][k].is_number(), "{want}: {k}");
        }
    }
    // Both filters race: the footprint one as PI-AttNP+CBF, the paper's
    // beside it.
    for name in ["PI-AttNP+CBF", tournament::reproduce::PAPER_CBF] {
        let cbf = r["entrants"]
            .as_array()
            .unwrap()
            .iter()
            .find(|e| e["name"] == name)
            .unwrap_or_else(|| panic!("{name} raced"));
        assert!(cbf["time_trial"]["cbf_changed"].is_number(), "{cbf}");
    }
    // The narrow training tracks were generated, driven and trained on.
    for seed in &tournament::reproduce::NARROW_SEEDS[..2] {
        let folder = dir.join(format!("tracks/narrow{seed}"));
        assert!(
            folder.join(format!("narrow{seed}_map.yaml")).exists(),
            "{}",
            folder.display()
        );
        assert!(dir.join(format!("data/narrow{seed}.mcap")).exists());
    }
    // The paper's rows (its five and the paper's filter) on each time-trial
    // track: icra2025 (the paper's) and paddock_grand, then icra2025 again
    // under f1tenth_gym's rule and LiDAR; a sentence for every figure 2x
    // off the paper's.
    let racing = r["paper"]["racing"].as_array().unwrap();
    let rows = tournament::reproduce::PAPER_RACING.len();
    assert_eq!(racing.len(), 3 * rows);
    assert_eq!(racing[0]["track"], "icra2025");
    assert_eq!(racing[2 * rows]["track"], tournament::reproduce::GYM_TABLE);
    assert!(racing[2 * rows..]
        .iter()
        .all(|row| row["ours_lap"].is_number() || row["ours_collisions"].is_number()));
    let notes = r["paper"]["notes"].as_array().cloned().unwrap_or_default();
    for n in &notes {
        let n = n.as_str().unwrap();
        assert!(n.contains(" on ") && n.contains("paper"), "{n}");
    }
    // Every row of the paper's track 2x off the paper's in collisions has
    // its sentence.
    for row in racing
        .iter()
        .filter(|r| r["track"] == "icra2025" || r["track"] == tournament::reproduce::GYM_TABLE)
    {
        let (ours, paper) = (
            row["ours_collisions"].as_f64().unwrap_or(f64::NAN),
            row["paper_collisions"].as_f64().unwrap(),
        );
        if ours.is_finite() && (ours == 0.0 || ours / paper > 2.0 || paper / ours > 2.0) {
            let who = format!(
                "{} on {}: ",
                row["name"].as_str().unwrap(),
                row["track"].as_str().unwrap()
            );
            assert!(
                notes.iter().any(|n| n.as_str().unwrap().starts_with(&who)
                    && n.as_str().unwrap().contains("collisions")),
                "no sentence for {who}{ours} collisions: {notes:?}"
            );
        }
    }
    // The paper's track is raced from its simulator's start: the first
    // odometry of an icra2025 time trial is (0, 0, 0).
    let race = r["races"]
        .as_array()
        .unwrap()
        .iter()
        .find(|x| x["track"] == "icra2025")
        .expect("an icra2025 race");
    let first = dir.join("races").join(race["name"].as_str().unwrap());
    let path = first.join("race.mcap");
    let bytes = wire::log::read(&path).unwrap();
    let odom = wire::log::messages(&path, &bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .find(|m| m.channel.topic.ends_with("/odom"))
        .expect("odometry in the log");
    let o = wire::Odometry::decode(&odom.data).unwrap();
    let p = o.position;
    assert!(
        p[0].abs() < 1e-9 && p[1].abs() < 1e-9,
        "{first:?}: first odometry at {p:?}"
    );
    assert_eq!(r["paper"]["training"].as_array().unwrap().len(), 3);
    let html = std::fs::read_to_string(dir.join("index.html")).unwrap();
    assert!(html.contains("<table>") && html.matches("<svg").count() >= 4);
    assert!(
        html.contains("paddock view races/"),
        "each race's replay command"
    );
    for t in ["icra2025", "paddock_grand"] {
        assert!(
            html.contains(&format!("Driven lines: {t}"))
                && html.contains(&format!("Lap times: {t}")),
            "the driven-line map and the lap plot of {t} are in the report"
        );
    }
    assert!(
        !html.contains("<script src") && !html.contains("<link"),
        "self-contained: no external resources"
    );
    let shot = dir.join("shot.png");
    let o = headless(chrome, &dir)
        .arg(format!("--screenshot={}", shot.display()))
        .arg(format!("file://{}", dir.join("index.html").display()))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let png = std::fs::read(&shot).unwrap();
    assert!(
        png.starts_with(b"\x89PNG") && png.len() > 20_000,
        "a rendered page, {} bytes",
        png.len()
    );
    // Page errors show as console messages; the machine's missing D-Bus is not the page's.
    let page_errors = |o: &std::process::Output| -> Vec<String> {
        String::from_utf8_lossy(&o.stderr)
            .lines()
            .filter(|l| {
                l.contains("CONSOLE") || l.contains("Uncaught") || l.contains("SyntaxError")
            })
            .map(String::from)
            .collect()
    };
    assert!(page_errors(&o).is_empty(), "{:?}", page_errors(&o));
    // The layout at 1280 px, measured by Chromium: a copy of the page with a
    // script that lists every element wider than the page (outside a
    // scrolling box) into the DOM that --dump-dom prints.
    let probe = dir.join("layout.html");
    std::fs::write(
        &probe,
        html.replace(
            "</body>",
            &format!("<script>{LAYOUT_PROBE}</script></body>"),
        ),
    )
    .unwrap();
    let o = headless(chrome, &dir)
        .arg("--dump-dom")
        .arg(format!("file://{}", probe.display()))
        .output()
        .unwrap();
    assert!(page_errors(&o).is_empty(), "{:?}", page_errors(&o));
    let dom = String::from_utf8_lossy(&o.stdout);
    let json = dom
        .split("<pre id=\"layout\">")
        .nth(1)
        .and_then(|r| r.split("</pre>").next())
        .unwrap_or_else(|| {
            panic!(
                "no layout result in the DOM: {}",
                &dom[..dom.len().min(500)]
            )
        });
    let layout: Value = serde_json::from_str(&json.replace("&quot;", "\"")).unwrap();
    eprintln!("layout at 1280 px: {layout}");
    assert!(layout["width"].as_f64().unwrap() > 1200.0, "{layout}");
    assert!(
        layout["scroll_width"].as_f64() <= layout["width"].as_f64(),
        "the page scrolls sideways: {layout}"
    );
    assert_eq!(layout["too_wide"], serde_json::json!([]), "{layout}");
    assert!(layout["tables"].as_u64().unwrap() >= 1, "{layout}");
}

/// Headless Chromium at 1280 px with its console on stderr and its profile
/// in `dir/chrome`.
fn headless(chrome: &str, dir: &std::path::Path) -> Command {
    let mut c = Command::new(chrome);
    c.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--enable-logging=stderr",
        "--v=0",
        "--window-size=1280,2000",
    ])
    .arg(format!("--user-data-dir={}", dir.join("chrome").display()));
    c
}

/// Bytes of every file under `dir`.
fn dir_size(dir: &std::path::Path) -> u64 {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            let m = e.metadata().unwrap();
            if m.is_dir() {
                dir_size(&e.path())
            } else {
                m.len()
            }
        })
        .sum()
}

/// Lists the elements whose right edge is past the page's, except those
/// inside a box that scrolls (tables scroll inside their div).
const LAYOUT_PROBE: &str = r#"
const width = document.documentElement.clientWidth;
const tooWide = [];
for (const el of document.body.querySelectorAll('*')) {
  let p = el.parentElement, scrolls = false;
  while (p && p !== document.body) {
    const o = getComputedStyle(p).overflowX;
    if (o === 'auto' || o === 'scroll' || o === 'hidden') { scrolls = true; break; }
    p = p.parentElement;
  }
  const r = el.getBoundingClientRect();
  if (!scrolls && r.right > width + 0.5) tooWide.push(el.tagName + ' ' + Math.round(r.right));
}
const out = document.createElement('pre');
out.id = 'layout';
out.textContent = JSON.stringify({
  width, scroll_width: document.documentElement.scrollWidth, too_wide: tooWide,
  tables: document.querySelectorAll('table').length,
});
document.body.appendChild(out);
"#;

/// A league server's way of running races (`RunOptions::router`): each
/// race's arena a thread of this process on a router's own session, its
/// built-in agents processes that join the router through its client
/// config. A race with an agent finishes, the arena's log in its race.log;
/// a race aborted while it waits for a team that never comes stops, its
/// results written, and the next race runs.
#[test]
fn races_on_a_router_in_this_process_finish_and_an_aborted_one_stops() {
    use zenoh::Wait;
    let _s = testkit::serial();
    let tmp = testkit::tmpdir("on-router");
    let dir = tmp.path();
    let ep = wire::session::loopback_endpoint().unwrap();
    let scouting = "scouting: {multicast: {enabled: false}, gossip: {enabled: false}}";
    let router = zenoh::open(
        zenoh::Config::from_json5(&format!(
            r#"{{mode: "router", listen: {{endpoints: ["{ep}"]}}, {scouting}}}"#
        ))
        .unwrap(),
    )
    .wait()
    .unwrap();
    let client = dir.join("client.json5");
    std::fs::write(
        &client,
        format!(r#"{{mode: "client", connect: {{endpoints: ["{ep}"]}}, {scouting}}}"#),
    )
    .unwrap();
    let league = dir.join("t.toml");
    std::fs::write(
        &league,
        r#"name = "onrouter"
tracks = ["paddock_ring"]
start_timeout_s = 60
[time_trial]
laps = 1
[[entrants]]
name = "FTG"
agent = "ftg"
[[entrants]]
name = "Ghost"
agent = "remote"
team = "ghost"
"#,
    )
    .unwrap();
    let c = tournament::config::TournamentConfig::load(&league).unwrap();
    let races = tournament::schedule::schedule(&c);
    assert_eq!(races.len(), 2, "a time trial each");
    let abort = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let o = tournament::runner::RunOptions {
        exe: testkit::paddock(),
        out: dir.join("out"),
        jobs: 1,
        quiet: true,
        zenoh_config: Some(client),
        router: Some(router.clone()),
        abort: Some(abort.clone()),
        ..Default::default()
    };
    // Entrant 1 is the ghost.
    let ghost = races.iter().position(|s| s.grid == [1]).unwrap();
    let ftg = 1 - ghost;
    // The ghost's race waits for an agent that never joins: aborted 3 s in,
    // once its arena is seen as a thread of this process ("arena").
    let flag = abort.clone();
    let aborter = std::thread::spawn(move || {
        std::thread::sleep(std::time::Duration::from_secs(3));
        let here = std::fs::read_dir("/proc/self/task")
            .unwrap()
            .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("comm")).ok())
            .any(|comm| comm.trim() == "arena");
        flag.store(true, std::sync::atomic::Ordering::Relaxed);
        here
    });
    let res = tournament::runner::run_race(&c, ghost, &races[ghost], &o);
    assert!(
        aborter.join().unwrap(),
        "the arena was not a thread of this process"
    );
    let e = format!("{:#}", res.expect_err("an aborted race fails"));
    assert!(e.contains("aborted"), "{e}");
    let gdir = dir.join("out/races").join(&races[ghost].name);
    assert!(
        gdir.join("results.json").is_file(),
        "the stopped race wrote no results"
    );
    abort.store(false, std::sync::atomic::Ordering::Relaxed);
    let r = tournament::runner::run_race(&c, ftg, &races[ftg], &o).unwrap();
    assert_eq!(r.cars.len(), 1);
    assert!(r.cars[0].finished, "{:?}", r.cars[0]);
    assert_eq!(r.cars[0].laps_completed, 1);
    let log = std::fs::read_to_string(
        dir.join("out/races")
            .join(&races[ftg].name)
            .join("race.log"),
    )
    .unwrap();
    assert!(!log.contains("ERROR"), "{log}");
    // The arena raced on the router's session: the router is still open.
    assert!(!router.is_closed());
}
