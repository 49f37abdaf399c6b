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

/// A map yaml `t.yaml` for the image `t.png` beside it, origin at -5, -5.
fn map_yaml(d: &Path) -> std::path::PathBuf {
    let p = d.join("t.yaml");
    std::fs::write(&p, "image: t.png\nresolution: 0.05\norigin: [-5, -5, 0]\n").unwrap();
    p
}

/// One line, naming the map and what is wrong.
fn one_line_naming(msg: &str, file: &str, what: &str) {
    assert!(!msg.contains('\n'), "one line: {msg}");
    assert!(msg.contains(file) && msg.contains(what), "{msg}");
}

#[test]
fn a_map_without_a_closed_corridor_round_the_start_is_one_clear_error() {
    let tmp = testkit::tmpdir("no-loop");
    let d = tmp.path();
    // All free: nothing bounds a loop.
    write_png(&d.join("t.png"), 200, 200, 255);
    one_line_naming(&err(&map_yaml(d)), "t.yaml", "no closed corridor");
    // A straight corridor with closed ends: a dead end both ways.
    let mut img = image::GrayImage::from_pixel(200, 200, image::Luma([0u8]));
    for x in 20..180 {
        for y in 90..110 {
            img.put_pixel(x, y, image::Luma([255]));
        }
    }
    img.save(d.join("t.png")).unwrap();
    one_line_naming(&err(&map_yaml(d)), "t.yaml", "no closed corridor");
}

#[test]
fn a_start_in_a_wall_or_off_the_map_and_an_empty_image_are_one_clear_error_each() {
    let tmp = testkit::tmpdir("bad-start");
    let d = tmp.path();
    write_png(&d.join("t.png"), 200, 200, 0);
    one_line_naming(
        &err(&map_yaml(d)),
        "t.yaml",
        "start pose (0, 0, 0) is inside a wall",
    );
    let msg = Track::load_at(&map_yaml(d), Some([50.0, 0.0, 0.0]))
        .map(|_| ())
        .unwrap_err()
        .to_string();
    one_line_naming(&msg, "t.yaml", "is off the map");
    std::fs::write(d.join("t.png"), b"").unwrap();
    one_line_naming(&err(&map_yaml(d)), "t.yaml", "cannot decode t.png");
}

#[test]
fn the_shipped_icra2025_centerline_is_what_the_extractor_gives() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/tracks/icra2025");
    let map = arena::OccupancyMap::load(&dir.join("icra2025_map.yaml")).unwrap();
    let extracted =
        arena::extract::extract(&map, [0.0, 0.0, 0.0], &dir.join("icra2025_map.yaml")).unwrap();
    let shipped = std::fs::read_to_string(dir.join("icra2025_centerline.csv")).unwrap();
    assert_eq!(
        shipped,
        extracted.to_csv(),
        "re-run the command in configs/tracks/icra2025/README.md"
    );
    let t = arena::resolve_track("icra2025").unwrap();
    assert!(
        (t.centerline.length() - 116.1).abs() < 0.5,
        "{}",
        t.centerline.length()
    );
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
