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
//! `paddock trainer` datasets (`paddock_msgs/msg/SampleBatch` messages, see
//! [`crate::ingest`]) are read too: each stream in sequence order, each
//! sample once; batches of another preprocessing than the model's are
//! skipped and counted.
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
use wire::keys::topic::Leaf;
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
    /// Appends the rows of a sample batch (`[bins, v, omega]`; a NaN FTG
    /// steering becomes phi*); `start` begins a new stream at its first row,
    /// and a stamp jump inside the batch starts one too. Rows with a
    /// non-finite input or label are skipped (the next row starts a stream);
    /// returns how many.
    pub fn push_batch(&mut self, b: &wire::SampleBatch, start: bool) -> usize {
        let from = self.len();
        let mut x = Vec::with_capacity(self.width);
        let mut skipped = 0;
        let mut next_start = start;
        for i in 0..b.len() {
            x.clear();
            x.extend_from_slice(b.row(i));
            x.push(b.v[i]);
            x.push(b.omega[i]);
            let finite = x.iter().all(|v| v.is_finite())
                && b.steer[i].is_finite()
                && b.phi_star[i].is_finite()
                && b.d_star[i].is_finite();
            if !finite {
                skipped += 1;
                next_start = true;
                continue;
            }
            let g = if b.ftg_steer[i].is_finite() {
                b.ftg_steer[i]
            } else {
                b.phi_star[i]
            };
            self.push(
                &x,
                b.phi_star[i],
                b.d_star[i],
                g,
                b.steer[i],
                b.stamp_ns[i],
                next_start,
            );
            next_start = false;
        }
        self.mark_jumps(from);
        skipped
    }

    /// Starts a new stream where the stamps of rows `from..` go back or jump
    /// by more than [`GAP_FACTOR`] times their median step.
    pub fn mark_jumps(&mut self, from: usize) {
        let n = self.len();
        if n < from + 2 {
            return;
        }
        let mut steps: Vec<u64> = self.stamp_ns[from..]
            .windows(2)
            .map(|w| w[1].saturating_sub(w[0]))
            .collect();
        steps.sort_unstable();
        let median = steps[steps.len() / 2].max(1) as f64;
        for i in from + 1..n {
            let dt = self.stamp_ns[i].saturating_sub(self.stamp_ns[i - 1]) as f64;
            if dt > GAP_FACTOR * median || self.stamp_ns[i] <= self.stamp_ns[i - 1] {
                self.starts[i] = true;
            }
        }
    }

    /// Drops the oldest `n` rows (a full replay buffer's purge).
    pub fn purge_front(&mut self, n: usize) {
        let n = n.min(self.len());
        self.x.drain(..n * self.width);
        for v in [
            &mut self.steer,
            &mut self.phi_star,
            &mut self.d_star,
            &mut self.ftg_steer,
        ] {
            v.drain(..n);
        }
        self.stamp_ns.drain(..n);
        self.starts.drain(..n);
        if let Some(f) = self.starts.first_mut() {
            *f = true;
        }
    }

    /// Row indices i with a pair (i-1, i) in the same stream.
    pub fn pairs(&self) -> Vec<usize> {
        (1..self.len()).filter(|&i| !self.starts[i]).collect()
    }
}

/// One message of interest: log time, order in the file, kind, payload.
type Logged = (u64, usize, Leaf, Vec<u8>);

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
    /// Sample batches of another preprocessing or bin count, skipped.
    pub other_preprocess: usize,
    /// The file ended early (a killed writer); what came before was kept.
    pub truncated: Option<String>,
}

/// A file's messages of interest: ROS messages grouped by stream (the car,
/// or "" for a one-car bag) and sample batches grouped by their stream.
#[derive(Default)]
struct Gathered {
    by_stream: BTreeMap<String, Vec<Logged>>,
    batches: BTreeMap<String, Vec<wire::SampleBatch>>,
}

fn gather(
    path: &Path,
    bytes: &[u8],
    topics: &Topics,
    pre: PreprocessConfig,
    report: &mut ReadReport,
) -> Result<Gathered> {
    let mut g = Gathered::default();
    for (order, m) in wire::log::messages(path, bytes)?.enumerate() {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                report.truncated = Some(e.to_string());
                break;
            }
        };
        if m.channel.schema.as_ref().map(|s| s.name.as_str()) == Some(wire::samples::SAMPLE_BATCH) {
            match wire::SampleBatch::decode(&m.data) {
                Ok(b) if b.bins as usize == pre.bins && b.preprocess == pre.kind.name() => {
                    g.batches.entry(b.stream.clone()).or_default().push(b)
                }
                Ok(_) => report.other_preprocess += 1,
                Err(_) => report.undecodable += 1,
            }
            continue;
        }
        let topic = m.channel.topic.as_str();
        let (name, kind) = if topic == topics.scan {
            ("", Leaf::Scan)
        } else if topic == topics.odom {
            ("", Leaf::Odom)
        } else if topic == topics.drive {
            ("", Leaf::Drive)
        } else if let Some(car_leaf) = wire::keys::topic::parse(topic) {
            car_leaf
        } else {
            continue;
        };
        g.by_stream.entry(name.to_string()).or_default().push((
            m.log_time,
            order,
            kind,
            m.data.into_owned(),
        ));
    }
    Ok(g)
}

/// Labels one stream's scans: each scan takes the latest odometry and the
/// first drive after it.
struct Labeller {
    pre: Preprocessor,
    ftg: agents::ftg::Ftg,
    feats: Features,
    x: Vec<f32>,
    bins: usize,
}

impl Labeller {
    fn new(pre: PreprocessConfig) -> Self {
        Self {
            pre: Preprocessor::new(pre),
            ftg: agents::ftg::Ftg::new(Default::default()),
            feats: Features::default(),
            x: Vec::new(),
            bins: pre.bins,
        }
    }

    fn stream(&mut self, mut msgs: Vec<Logged>, report: &mut ReadReport) -> Samples {
        msgs.sort_by_key(|m| (m.0, m.1));
        let mut odom: Option<(f32, f32)> = None;
        let mut pending: Option<Pending> = None;
        let mut s = Samples::new(self.bins + 2);
        for (t, _, kind, data) in msgs {
            match kind {
                Leaf::Odom => match Odometry::decode(&data) {
                    Ok(o) => odom = Some((o.linear[0] as f32, o.angular[2] as f32)),
                    Err(_) => report.undecodable += 1,
                },
                Leaf::Scan => match LaserScan::decode(&data) {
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
                Leaf::Drive => {
                    let Ok(d) = AckermannDriveStamped::decode(&data) else {
                        report.undecodable += 1;
                        continue;
                    };
                    if let Some(p) = pending.take() {
                        self.label(p, d.steering_angle, &mut s, report);
                    }
                }
            }
        }
        s
    }

    fn label(&mut self, p: Pending, steer: f32, s: &mut Samples, report: &mut ReadReport) {
        if !steer.is_finite() {
            return;
        }
        let sc = &p.scan;
        if self
            .pre
            .features(
                &sc.ranges,
                sc.angle_min,
                sc.angle_increment,
                &mut self.feats,
            )
            .is_err()
        {
            report.undecodable += 1;
            return;
        }
        let (v, w) = p.odom.unwrap_or((0.0, 0.0));
        model_input(&self.feats, v, w, &mut self.x);
        let g = self.ftg.compute(&sc.ranges).steer as f32;
        s.push(
            &self.x,
            self.feats.phi_star,
            self.feats.d_star,
            g,
            steer,
            p.stamp_ns,
            false,
        );
    }
}

/// A trainer dataset's stream: its batches in sequence order, each sample
/// once; a missing number breaks the stream.
fn batch_stream(mut bs: Vec<wire::SampleBatch>, bins: usize) -> Samples {
    bs.sort_by_key(|b| b.first_seq);
    let mut s = Samples::new(bins + 2);
    let mut end = 0u64;
    for b in &bs {
        if b.end_seq() <= end {
            continue;
        }
        let b = if b.first_seq < end {
            b.slice(end, b.end_seq())
        } else {
            b.clone()
        };
        s.push_batch(&b, b.first_seq != end || s.is_empty());
        end = b.end_seq();
    }
    s.mark_jumps(0);
    s
}

/// Reads one MCAP file into samples with the given preprocessing.
pub fn read_mcap(
    path: &Path,
    topics: &Topics,
    pre: PreprocessConfig,
) -> Result<(Samples, ReadReport)> {
    let bytes = wire::log::read(path)?;
    let mut report = ReadReport {
        file: path.display().to_string(),
        ..Default::default()
    };
    let g = gather(path, &bytes, topics, pre, &mut report)?;
    let mut out = Samples::new(pre.bins + 2);
    let file_stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("log");
    let mut labeller = Labeller::new(pre);
    for (name, msgs) in g.by_stream {
        let mut s = labeller.stream(msgs, &mut report);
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
    for (name, bs) in g.batches {
        let mut s = batch_stream(bs, pre.bins);
        s.streams = vec![name];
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

/// The `.mcap` files a list of paths names (folders: every `.mcap` inside,
/// sorted; a trainer's output folder: the shards in its `data/`).
pub fn mcap_files(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let in_folder = |p: &Path| -> Result<Vec<PathBuf>> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(p)
            .with_context(|| format!("{}: cannot list", p.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|f| f.extension().is_some_and(|e| e == "mcap"))
            .collect();
        v.sort();
        Ok(v)
    };
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut v = in_folder(p)?;
            let shards = p.join("data");
            if v.is_empty() && shards.is_dir() {
                // `paddock trainer --out DIR` keeps its shards in DIR/data.
                v = in_folder(&shards)?;
                if !v.is_empty() {
                    tracing::info!(
                        "{}: reading the shards in {}",
                        p.display(),
                        shards.display()
                    );
                }
            }
            anyhow::ensure!(
                !v.is_empty(),
                "{}: no .mcap files in this folder{}",
                p.display(),
                if shards.is_dir() {
                    format!(" nor in {}", shards.display())
                } else {
                    " (a trainer's shards are in its --out folder's data/)".into()
                }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trainer_folder_is_read_through_its_data_folder() {
        let dir = tempfile::tempdir().unwrap();
        let e = mcap_files(&[dir.path().to_path_buf()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("no .mcap files") && e.contains("data/"), "{e}");
        std::fs::create_dir(dir.path().join("data")).unwrap();
        let e = mcap_files(&[dir.path().to_path_buf()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("nor in") && e.contains("data"), "{e}");
        for f in ["b.mcap", "a.mcap", "notes.txt"] {
            std::fs::write(dir.path().join("data").join(f), b"").unwrap();
        }
        let files = mcap_files(&[dir.path().to_path_buf()]).unwrap();
        let names: Vec<_> = files.iter().map(|f| f.file_name().unwrap()).collect();
        assert_eq!(names, ["a.mcap", "b.mcap"]);
    }
}
