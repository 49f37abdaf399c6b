//! Centerlines extracted from the six real tracks' maps with their CSV
//! hidden, against the published centerlines: the loop's length, its mean
//! distance to the published line, and the Follow-the-Gap lap on each; and
//! the two shared maps that never had a centerline.

use agents::ftg::Ftg;
use arena::{CarSpec, Race, RaceSettings, Track};
use std::sync::Arc;

const TRACKS: [&str; 6] = [
    "Catalunya",
    "Hockenheim",
    "Monza",
    "Silverstone",
    "Sochi",
    "Spielberg",
];

/// FTG alone on `track` from its start grid, for one lap or `time_limit`.
fn ftg_race(track: Track, time_limit: f64) -> Race {
    let settings = RaceSettings {
        laps: 1,
        time_limit,
        ..Default::default()
    };
    let mut race = Race::new(Arc::new(track), settings, vec![CarSpec::new("ftg")]).unwrap();
    let mut ftg = Ftg::new(Default::default());
    while !race.is_over() {
        let drive = ftg.compute(race.scan(0)).drive();
        race.step(&[race::messages::command(drive)]);
    }
    race
}

/// FTG's first lap time (s) on `track` from its start grid.
fn ftg_lap(track: Track) -> f64 {
    let race = ftg_race(track, 300.0);
    let r = &race.results()[0];
    assert_eq!(r.laps, 1, "{} did not lap: {r:?}", race.track().name);
    r.lap_times[0]
}

#[test]
fn the_six_real_tracks_without_their_csv_give_their_centerline_and_lap() {
    let Some(root) = testkit::shared("tracks") else {
        return;
    };
    let tmp = testkit::tmpdir("extract");
    println!("| track | published m | extracted m | length diff | mean dist m | max dist m | FTG lap published s | FTG lap extracted s | lap diff |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let mut failures = vec![];
    for name in TRACKS {
        let dir = root.join(name);
        let published = Track::load(&dir.join(format!("{name}_map.yaml"))).unwrap();
        // The same map in a folder of its own, without the CSV.
        let d = tmp.path().join(name);
        std::fs::create_dir_all(&d).unwrap();
        for f in [format!("{name}_map.yaml"), format!("{name}_map.png")] {
            std::fs::copy(dir.join(&f), d.join(&f)).unwrap();
        }
        // The start where f1tenth_gym puts it: the first waypoint, facing the second.
        let (a, b) = (
            published.centerline.points[0],
            published.centerline.points[1],
        );
        let start = [a.x, a.y, (b.y - a.y).atan2(b.x - a.x)];
        let t0 = std::time::Instant::now();
        let extracted = Track::load_at(&d.join(format!("{name}_map.yaml")), Some(start))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let took = t0.elapsed().as_secs_f64();
        let (lp, le) = (published.centerline.length(), extracted.centerline.length());
        let dists: Vec<f64> = extracted
            .centerline
            .points
            .iter()
            .map(|p| published.centerline.project(p.x, p.y).distance)
            .collect();
        let mean = dists.iter().sum::<f64>() / dists.len() as f64;
        let max = dists.iter().cloned().fold(0.0, f64::max);
        let (tp, te) = (ftg_lap(published), ftg_lap(extracted));
        println!(
            "| {name} | {lp:.1} | {le:.1} | {:+.2} % | {mean:.3} | {max:.2} | {tp:.2} | {te:.2} | {:+.2} % | ({took:.2} s)",
            100.0 * (le - lp) / lp,
            100.0 * (te - tp) / tp
        );
        if (le - lp).abs() > 0.02 * lp {
            failures.push(format!("{name}: length {le:.1} m vs {lp:.1} m"));
        }
        if mean > 0.15 {
            failures.push(format!("{name}: mean distance {mean:.3} m"));
        }
        if (te - tp).abs() > 0.01 * tp {
            failures.push(format!("{name}: FTG lap {te:.2} s vs {tp:.2} s"));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn levine_and_icra2025_from_shared_maps_load_and_race() {
    let Some(maps) = testkit::shared("maps") else {
        return;
    };
    // No centerline beside these maps, no start given: x = 0, y = 0, yaw = 0.
    let load = |name: &str| {
        Track::load(&maps.join(name).join(format!("{name}.yaml")))
            .unwrap_or_else(|e| panic!("{name}: {e}"))
    };
    // icra2025: the paper's track; FTG laps it.
    let t = load("icra2025");
    let length = t.centerline.length();
    let lap = ftg_lap(t);
    println!("icra2025: centerline {length:.1} m, FTG lap {lap:.2} s");
    assert!((100.0..130.0).contains(&length) && (25.0..60.0).contains(&lap));
    // levine: the corridor loop round the building's core (about 64 m). Its
    // unknown space is grey 216, which f1tenth_gym (and Paddock's physics)
    // treats as free: FTG leaves the building by the open east corridor,
    // so the race is over the time limit, with the car's progress reported.
    let t = load("levine");
    let length = t.centerline.length();
    assert!((60.0..68.0).contains(&length), "{length}");
    let race = ftg_race(t, 30.0);
    let r = &race.results()[0];
    println!("levine: centerline {length:.1} m, FTG in 30 s: {r:?}");
    assert!(
        race.time() >= 30.0 - 1e-9 && r.progress.abs() > 20.0,
        "{r:?}"
    );
}
