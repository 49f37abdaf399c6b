//! Datasets from a rosbag2-style MCAP (a real car's topics: `/scan`,
//! `/ego_racecar/odom`, `/drive`), written here with the mcap crate, and
//! from a file cut short as a killed recorder leaves it.

use agents::preprocess::PreprocessConfig;
use std::collections::BTreeMap;
use trainer::dataset::{read_mcap, Topics};
use wire::{msgs, AckermannDriveStamped, Header, LaserScan, Odometry, Time};

fn write_bag(path: &std::path::Path, ticks: u64, finish: bool) {
    let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::Writer::with_options(f, mcap::WriteOptions::new().profile("ros2")).unwrap();
    let mut chans = BTreeMap::new();
    for (topic, ty) in [
        ("/scan", msgs::LASER_SCAN),
        ("/ego_racecar/odom", msgs::ODOMETRY),
        ("/drive", msgs::ACKERMANN_DRIVE_STAMPED),
        ("/tf", msgs::ODOMETRY),
    ] {
        let s = w
            .add_schema(
                ty,
                "ros2msg",
                wire::definitions::definition(ty).unwrap().as_bytes(),
            )
            .unwrap();
        chans.insert(
            topic,
            w.add_channel(s, topic, "cdr", &BTreeMap::new()).unwrap(),
        );
    }
    let mut put = |topic: &str, t: u64, data: &[u8]| {
        let h = mcap::records::MessageHeader {
            channel_id: chans[topic],
            sequence: 0,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&h, data).unwrap();
    };
    for k in 0..ticks {
        // A real car's rates: odometry, then the scan, the command 2 ms later.
        let t = 1_000_000_000 + k * 25_000_000;
        let stamp = Time::from_tick(k, 25_000_000);
        let odom = Odometry {
            linear: [2.0 + k as f64 * 0.01, 0.0, 0.0],
            angular: [0.0, 0.0, 0.1],
            ..Default::default()
        };
        put("/ego_racecar/odom", t, &odom.encode());
        let scan = LaserScan {
            header: Header {
                stamp,
                frame_id: "laser".into(),
            },
            angle_min: -2.35,
            angle_max: 2.35,
            angle_increment: 4.7 / 1079.0,
            range_max: 30.0,
            ranges: (0..1080).map(|i| 1.0 + (i as f32 / 1080.0) * 4.0).collect(),
            ..Default::default()
        };
        put("/scan", t + 1, &scan.encode());
        let drive = AckermannDriveStamped {
            steering_angle: 0.01 * k as f32,
            speed: 3.0,
            ..Default::default()
        };
        put("/drive", t + 2_000_000, &drive.encode());
    }
    if finish {
        w.finish().unwrap();
    } else {
        w.flush().unwrap();
        std::mem::forget(w); // a killed recorder: no summary, no footer
    }
}

#[test]
fn a_rosbag2_recording_becomes_labelled_samples() {
    let tmp = testkit::tmpdir("ds");
    let dir = tmp.path();
    let bag = dir.join("car.mcap");
    write_bag(&bag, 40, true);
    let (s, r) = read_mcap(&bag, &Topics::default(), PreprocessConfig::default()).unwrap();
    assert_eq!((s.len(), r.streams, r.undecodable), (40, 1, 0));
    assert_eq!(s.width, 258);
    // Labels are the commands that followed each scan, in order.
    for (k, y) in s.steer.iter().enumerate() {
        assert!((y - 0.01 * k as f32).abs() < 1e-6);
    }
    // v and omega come from the odometry logged before each scan.
    let (v, w) = s.velocities(10);
    assert!((v - 2.1).abs() < 1e-5 && (w - 0.1).abs() < 1e-6, "{v} {w}");
    // Ranges rise to the left: the widest bin is on the left.
    assert!(s.phi_star[0] > 0.0);
    assert_eq!(s.pairs().len(), 39);
}

#[test]
fn a_recording_cut_short_keeps_what_it_holds() {
    let tmp = testkit::tmpdir("ds-cut");
    let dir = tmp.path();
    let bag = dir.join("cut.mcap");
    write_bag(&bag, 30, false);
    let (s, _) = read_mcap(&bag, &Topics::default(), PreprocessConfig::default()).unwrap();
    assert_eq!(s.len(), 30);
}

#[test]
fn the_same_seed_trains_the_same_model() {
    use agents::models::{Model, ModelConfig, ModelKind};
    use trainer::train::Trainer;
    let tmp = testkit::tmpdir("ds-seed");
    let dir = tmp.path();
    let bag = dir.join("seed.mcap");
    write_bag(&bag, 20, true);
    let (s, _) = read_mcap(&bag, &Topics::default(), PreprocessConfig::default()).unwrap();
    let run = |seed: u64| {
        let m = Model::new_seeded(ModelConfig::new(ModelKind::Attnp), seed).unwrap();
        let mut t = Trainer::new(m, None, 1e-3, seed).unwrap();
        let rows: Vec<usize> = (0..s.len()).collect();
        let c = t.candidates(&s, &rows);
        (0..3)
            .map(|_| t.step(&s, &c, 8).unwrap().loss)
            .collect::<Vec<f64>>()
    };
    assert_eq!(run(1), run(1));
    assert_ne!(run(1), run(2));
}
