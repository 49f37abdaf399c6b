//! The report reads an online trainer's metrics.csv (7 columns) and an
//! offline run's (5 columns) alike: both entrants' curves are drawn.

use tournament::summary::{EntrantSummary, Summary};

#[test]
fn online_and_offline_training_curves_both_appear_in_the_report() {
    let dir = testkit::tmpdir("report-curves");
    let online = dir.path().join("online");
    let offline = dir.path().join("offline");
    std::fs::create_dir_all(&online).unwrap();
    std::fs::create_dir_all(&offline).unwrap();
    let mut text = String::from("step,split,loss,mae,nll,replay_rows,new_samples\n");
    for s in 1..=20 {
        text += &format!(
            "{s},train,0.5,{},-1.2,{},{}\n",
            0.1 / s as f64,
            100 * s,
            50 * s
        );
    }
    std::fs::write(online.join("metrics.csv"), text).unwrap();
    let mut text = String::from("step,split,loss,mae,nll\n");
    for s in 1..=20 {
        text += &format!(
            "{s},train,0.4,{},-1.1\n{s},val,0.4,0.2,-1.0\n",
            0.2 / s as f64
        );
    }
    std::fs::write(offline.join("metrics.csv"), text).unwrap();
    let entrant = |name: &str, dir: &std::path::Path| EntrantSummary {
        name: name.into(),
        car: name.into(),
        agent: "pinp".into(),
        training: Some(dir.to_path_buf()),
        ..Default::default()
    };
    let mut s = Summary {
        name: "curves".into(),
        entrants: vec![
            entrant("online-run", &online),
            entrant("offline-run", &offline),
        ],
        ..Default::default()
    };
    s.standings = tournament::summary::standings(&s.entrants);
    tournament::report::write(&s, dir.path()).unwrap();
    let html = std::fs::read_to_string(dir.path().join("index.html")).unwrap();
    let curves = html
        .split("Training curves")
        .nth(1)
        .expect("a training-curves figure");
    assert!(
        curves.contains("online-run") && curves.contains("offline-run"),
        "{curves}"
    );
    let back = Summary::load(&dir.path().join("results.json")).unwrap();
    assert_eq!(back.entrants[0].training.as_deref(), Some(online.as_path()));
}
