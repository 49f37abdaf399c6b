//! Every load error names the file and what was wrong.

use arena::{CarSpec, Race, RaceSettings, Track};
use std::path::Path;
use std::sync::Arc;

const SQUARE: &str = "# x_m, y_m, w_tr_right_m, w_tr_left_m\n0,0,1.1,1.1\n10,0,1.1,1.1\n10,10,1.1,1.1\n0,10,1.1,1.1\n";

fn write_png(path: &Path, w: u32, h: u32, value: u8) {
    image::GrayImage::from_pixel(w, h, image::Luma([value]))
        .save(path)
        .unwrap();
}

fn err(path: &Path) -> String {
    Track::load(path).map(|_| ()).unwrap_err().to_string()
}

#[test]
fn missing_image_names_the_yaml_and_the_field() {
    let tmp = testkit::tmpdir("missing-image");
    let d = tmp.path();
    std::fs::write(
        d.join("t_map.yaml"),
        "image: nowhere.png\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\n",
    )
    .unwrap();
    std::fs::write(d.join("t_centerline.csv"), SQUARE).unwrap();
    let msg = err(&d.join("t_map.yaml"));
    assert!(
        msg.contains("t_map.yaml") && msg.contains("`image`") && msg.contains("nowhere.png"),
        "{msg}"
    );
}

#[test]
fn bad_yaml_keys_name_the_field() {
    let tmp = testkit::tmpdir("bad-key");
    let d = tmp.path();
    write_png(&d.join("t_map.png"), 10, 10, 255);
    std::fs::write(d.join("t_centerline.csv"), SQUARE).unwrap();
    for (yaml, field) in [
        (
            "image: t_map.png\nresolution: fast\norigin: [0, 0, 0]\n",
            "resolution",
        ),
        (
            "image: t_map.png\nresolution: -1\norigin: [0, 0, 0]\n",
            "resolution",
        ),
        ("image: t_map.png\norigin: [0, 0, 0]\n", "resolution"),
        (
            "image: t_map.png\nresolution: 0.05\norigin: [0, 0]\n",
            "origin",
        ),
        (
            "image: t_map.png\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 2\n",
            "negate",
        ),
        (
            "image: t_map.png\nresolution: 0.05\norigin: [0, 0, 0]\noccupied_thresh: 7\n",
            "occupied_thresh",
        ),
        ("resolution: 0.05\norigin: [0, 0, 0]\n", "image"),
    ] {
        std::fs::write(d.join("t_map.yaml"), yaml).unwrap();
        let msg = err(&d.join("t_map.yaml"));
        assert!(
            msg.contains("t_map.yaml") && msg.contains(&format!("`{field}`")),
            "{yaml:?} gave {msg}"
        );
    }
}

#[test]
fn a_centerline_of_two_points_is_refused() {
    let tmp = testkit::tmpdir("short");
    let d = tmp.path();
    std::fs::write(
        d.join("t_centerline.csv"),
        "# x_m, y_m, w_tr_right_m, w_tr_left_m\n0,0,1,1\n5,0,1,1\n",
    )
    .unwrap();
    let msg = err(&d.join("t_centerline.csv"));
    assert!(
        msg.contains("t_centerline.csv") && msg.contains("2 points") && msg.contains("at least 3"),
        "{msg}"
    );
}

#[test]
fn a_map_without_its_centerline_says_which_file_is_missing() {
    let tmp = testkit::tmpdir("no-centerline");
    let d = tmp.path();
    write_png(&d.join("t_map.png"), 10, 10, 255);
    std::fs::write(
        d.join("t_map.yaml"),
        "image: t_map.png\nresolution: 0.05\norigin: [0, 0, 0]\n",
    )
    .unwrap();
    let msg = err(&d.join("t_map.yaml"));
    assert!(msg.contains("t_centerline.csv"), "{msg}");
}

#[test]
fn a_start_pose_inside_a_wall_is_refused() {
    let tmp = testkit::tmpdir("start-in-wall");
    let d = tmp.path();
    // A map that is all wall around the centerline's start.
    write_png(&d.join("t_map.png"), 400, 400, 0);
    std::fs::write(
        d.join("t_map.yaml"),
        "image: t_map.png\nresolution: 0.05\norigin: [-5, -5, 0]\n",
    )
    .unwrap();
    std::fs::write(d.join("t_centerline.csv"), SQUARE).unwrap();
    let track = Arc::new(Track::load(&d.join("t_map.yaml")).unwrap());
    let msg = Race::new(track, RaceSettings::default(), vec![CarSpec::new("a")])
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("start pose 1") && msg.contains("inside a wall"),
        "{msg}"
    );
}

#[test]
fn a_centerline_alone_is_a_track_with_walls_from_its_widths() {
    let tmp = testkit::tmpdir("centerline-only");
    let d = tmp.path();
    std::fs::write(d.join("t_centerline.csv"), SQUARE).unwrap();
    let track = Track::load(&d.join("t_centerline.csv")).unwrap();
    // On the centerline: free; 1.5 m off it: wall.
    assert!(!track.footprint_hits_wall(5.0, 0.0, 0.0, 0.58, 0.31));
    assert!(track.footprint_hits_wall(5.0, 1.5, 0.0, 0.58, 0.31));
    assert!(track.footprint_hits_wall(5.0, -1.5, 0.0, 0.58, 0.31));
    assert!((track.centerline.length() - 40.0).abs() < 1e-9);
}
