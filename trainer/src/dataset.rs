//! Driving datasets: per-tick learned-controller features and the expert's
//! command, read from MCAP logs.
//!
//! Any MCAP with `sensor_msgs/msg/LaserScan`, `nav_msgs/msg/Odometry` and
//! `ackermann_msgs/msg/AckermannDriveStamped` CDR messages works: our race
//! logs and `paddock collect` output (one stream per car, topics
//! `/<car>/scan`, `/<car>/odom`, `/<car>/drive`) and rosbag2 recordings of a
//! real car (one stream; topics `/scan`, `/ego_racecar/odom`, `/drive` by
//! default, configurable in [`Topics`]).
//!
//! Pairing, in log-time order: each scan takes the latest odometry logged
//! at or before it, and the first drive command logged after it and before
//! the next scan is its label (a scan with no command is dropped). A stream
//! breaks (no context/target pair across it) where stamps jump by more than
//! [`GAP_FACTOR`] times the median step.

use agents::preprocess::{model_input, Features, PreprocessConfig, Preprocessor};
use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use wire::{AckermannDriveStamped, LaserScan, Odometry};

pub const GAP_FACTOR: f64 = 3.0;

/// Topic names of a single-car recording.
#[derive(Debug, Clone)]
pub struct Topics {
    pub scan: String,
    pub odom: String,
    pub drive: String,
}

impl Default for Topics {
    fn default() -> Self {
        Self {
            scan: "/scan".into(),
            odom: "/ego_racecar/odom".into(),
            drive: "/drive".into(),
        }
    }
}

/// Samples in flat arrays, one row per tick.
#[derive(Debug, Clone, Default)]
pub struct Samples {
    /// Row width: bins + 2 (`[bins, v, omega]`).
    pub width: usize,
    pub x: Vec<f32>,
    pub steer: Vec<f32>,
    pub phi_star: Vec<f32>,
    pub d_star: Vec<f32>,
    /// The FTG expert's steering on the raw scan (the `ftg` control prior).
    pub ftg_steer: Vec<f32>,
    pub stamp_ns: Vec<u64>,
    /// Row i starts a stream (no pair (i-1, i)).
    pub starts: Vec<bool>,
    /// Names of the streams, in order of their first row.
    pub streams: Vec<String>,
}

impl Samples {
    pub fn new(width: usize) -> Self {
        Self {
            width,
            ..Self::default()
        }
    }
    pub fn len(&self) -> usize {
        self.steer.len()
    }
    pub fn is_empty(&self) -> bool {
        self.steer.is_empty()
    }
    pub fn row(&self, i: usize) -> &[f32] {
        &self.x[i * self.width..(i + 1) * self.width]
    }
    /// v and omega of row i.
    pub fn velocities(&self, i: usize) -> (f32, f32) {
        let r = self.row(i);
        (r[self.width - 2], r[self.width - 1])
    }
    /// Appends one tick; `start` begins a new stream.
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        x: &[f32],
        phi_star: f32,
        d_star: f32,
        ftg_steer: f32,
        steer: f32,
        stamp_ns: u64,
        start: bool,
    ) {
        assert_eq!(x.len(), self.width, "sample width");
        self.x.extend_from_slice(x);
        self.phi_star.push(phi_star);
        self.d_star.push(d_star);
        self.ftg_steer.push(ftg_steer);
        self.steer.push(steer);
        self.stamp_ns.push(stamp_ns);
        self.starts.push(start || self.starts.is_empty());
    }
    pub fn append(&mut self, other: &Samples) {
        assert_eq!(self.width, other.width);
        self.x.extend_from_slice(&other.x);
        self.steer.extend_from_slice(&other.steer);
        self.phi_star.extend_from_slice(&other.phi_star);
        self.d_star.extend_from_slice(&other.d_star);
        self.ftg_steer.extend_from_slice(&other.ftg_steer);
        self.stamp_ns.extend_from_slice(&other.stamp_ns);
        let mut s = other.starts.clone();
        if let Some(f) = s.first_mut() {
            *f = true;
        }
        self.starts.extend(s);
        self.streams.extend(other.streams.iter().cloned());
    }
    /// Row indices i with a pair (i-1, i) in the same stream.
    pub fn pairs(&self) -> Vec<usize> {
        (1..self.len()).filter(|&i| !self.starts[i]).collect()
    }
}

/// One message of interest: log time, order in the file, kind (0 scan,
/// 1 odom, 2 drive), payload.
type Logged = (u64, usize, u8, Vec<u8>);

struct Pending {
    scan: LaserScan,
    odom: Option<(f32, f32)>,
    stamp_ns: u64,
}

/// What reading a file found.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ReadReport {
    pub file: String,
    pub streams: usize,
    pub samples: usize,
    pub undecodable: usize,
    pub unlabelled_scans: usize,
    /// The file ended early (a killed writer); what came before was kept.
    pub truncated: Option<String>,
}

/// Reads one MCAP file into samples with the given preprocessing.
pub fn read_mcap(
    path: &Path,
    topics: &Topics,
    pre: PreprocessConfig,
) -> Result<(Samples, ReadReport)> {
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
    let mut report = ReadReport {
        file: path.display().to_string(),
        ..Default::default()
    };
    anyhow::ensure!(
        bytes.starts_with(mcap::MAGIC),
        "{}: not an MCAP file (no MCAP magic at the start)",
        path.display()
    );
    let opts = enumset::enum_set!(mcap::read::Options::IgnoreEndMagic);
    let stream = mcap::MessageStream::new_with_options(&bytes, opts)
        .with_context(|| format!("{}: not an MCAP file", path.display()))?;
    // Messages of interest, grouped by stream name: (log time, order, kind, data).
    let mut by_stream: BTreeMap<String, Vec<Logged>> = BTreeMap::new();
    for (order, m) in stream.enumerate() {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                report.truncated = Some(e.to_string());
                break;
            }
        };
        let topic = m.channel.topic.as_str();
        let (name, kind) = if topic == topics.scan {
            ("", 0)
        } else if topic == topics.odom {
            ("", 1)
        } else if topic == topics.drive {
            ("", 2)
        } else if let Some(car) = topic
            .strip_prefix('/')
            .and_then(|t| t.strip_suffix("/scan"))
        {
            (car, 0)
        } else if let Some(car) = topic
            .strip_prefix('/')
            .and_then(|t| t.strip_suffix("/odom"))
        {
            (car, 1)
        } else if let Some(car) = topic
            .strip_prefix('/')
            .and_then(|t| t.strip_suffix("/drive"))
        {
            (car, 2)
        } else {
            continue;
        };
        if name.contains('/') {
            continue;
        }
        by_stream.entry(name.to_string()).or_default().push((
            m.log_time,
            order,
            kind,
            m.data.into_owned(),
        ));
    }
    let mut pp = Preprocessor::new(pre);
    let mut ftg = agents::ftg::Ftg::new(Default::default());
    let mut feats = Features::default();
    let mut x = Vec::new();
    let mut out = Samples::new(pre.bins + 2);
    let file_stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("log");
    for (name, mut msgs) in by_stream {
        msgs.sort_by_key(|m| (m.0, m.1));
        let mut odom: Option<(f32, f32)> = None;
        let mut pending: Option<Pending> = None;
        let mut s = Samples::new(pre.bins + 2);
        for (t, _, kind, data) in msgs {
            match kind {
                1 => match Odometry::decode(&data) {
                    Ok(o) => odom = Some((o.linear[0] as f32, o.angular[2] as f32)),
                    Err(_) => report.undecodable += 1,
                },
                0 => match LaserScan::decode(&data) {
                    Ok(scan) => {
                        if pending.is_some() {
                            report.unlabelled_scans += 1;
                        }
                        pending = Some(Pending {
                            scan,
                            odom,
                            stamp_ns: t,
                        });
                    }
                    Err(_) => report.undecodable += 1,
                },
                _ => {
                    let Ok(d) = AckermannDriveStamped::decode(&data) else {
                        report.undecodable += 1;
                        continue;
                    };
                    let Some(p) = pending.take() else { continue };
                    if !d.steering_angle.is_finite() {
                        continue;
                    }
                    let sc = &p.scan;
                    if pp
                        .features(&sc.ranges, sc.angle_min, sc.angle_increment, &mut feats)
                        .is_err()
                    {
                        report.undecodable += 1;
                        continue;
                    }
                    let (v, w) = p.odom.unwrap_or((0.0, 0.0));
                    model_input(&feats, v, w, &mut x);
                    let g = ftg.compute(&sc.ranges).steer as f32;
                    s.push(
                        &x,
                        feats.phi_star,
                        feats.d_star,
                        g,
                        d.steering_angle,
                        p.stamp_ns,
                        false,
                    );
                }
            }
        }
        if s.is_empty() {
            continue;
        }
        mark_gaps(&mut s);
        s.streams = vec![if name.is_empty() {
            file_stem.to_string()
        } else {
            format!("{file_stem}/{name}")
        }];
        report.streams += 1;
        out.append(&s);
    }
    report.samples = out.len();
    Ok((out, report))
}

/// Starts a new stream where the stamps jump.
fn mark_gaps(s: &mut Samples) {
    let mut steps: Vec<u64> = s
        .stamp_ns
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]))
        .collect();
    if steps.is_empty() {
        return;
    }
    steps.sort_unstable();
    let median = steps[steps.len() / 2].max(1) as f64;
    for i in 1..s.len() {
        let dt = s.stamp_ns[i].saturating_sub(s.stamp_ns[i - 1]) as f64;
        if dt > GAP_FACTOR * median || s.stamp_ns[i] < s.stamp_ns[i - 1] {
            s.starts[i] = true;
        }
    }
}

/// The `.mcap` files a list of paths names (folders: every `.mcap` inside, sorted).
pub fn mcap_files(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut v: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("{}: cannot list", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|e| e == "mcap"))
                .collect();
            v.sort();
            anyhow::ensure!(
                !v.is_empty(),
                "{}: no .mcap files in this folder",
                p.display()
            );
            out.extend(v);
        } else if p.exists() {
            out.push(p.clone());
        } else {
            anyhow::bail!("{}: no such file or folder", p.display());
        }
    }
    Ok(out)
}

/// Reads every file; a file that cannot be read is an error naming it.
pub fn load(
    paths: &[PathBuf],
    topics: &Topics,
    pre: PreprocessConfig,
) -> Result<(Samples, Vec<ReadReport>)> {
    let mut all = Samples::new(pre.bins + 2);
    let mut reports = Vec::new();
    for f in mcap_files(paths)? {
        let (s, r) = read_mcap(&f, topics, pre)?;
        all.append(&s);
        reports.push(r);
    }
    anyhow::ensure!(
        !all.is_empty(),
        "{}: no labelled scans found (need LaserScan, Odometry and AckermannDriveStamped topics: {:?}, {:?}, {:?} or /<car>/scan, /<car>/odom, /<car>/drive)",
        reports.iter().map(|r| r.file.as_str()).collect::<Vec<_>>().join(", "),
        topics.scan,
        topics.odom,
        topics.drive
    );
    Ok((all, reports))
}
