//! `paddock bench ingest`: trainer ingest over loopback. The reference is a
//! bare Zenoh subscriber in another session that only decodes and counts;
//! then a `paddock trainer` process (collection only unless `train`) takes
//! the same batches into its dataset, timed until its acknowledgements
//! (flushed to disk) cover them all.

use anyhow::Result;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use wire::json::Acks;
use wire::session::{loopback_endpoint, open, zerr, Endpoints};
use wire::SampleBatch;
use zenoh::Wait;

#[derive(Debug, Clone)]
pub struct IngestOptions {
    pub exe: PathBuf,
    pub samples: u64,
    pub bins: u32,
    pub streams: usize,
    pub batch: usize,
    pub train: bool,
}

#[derive(Debug, Serialize)]
pub struct IngestBench {
    pub samples: u64,
    pub bins: u32,
    pub streams: usize,
    pub batch: usize,
    pub message_bytes: usize,
    pub reference_subscriber_samples_per_second: f64,
    pub trainer_samples_per_second: f64,
    pub trainer_over_reference: f64,
    pub trainer_mb_per_second: f64,
    pub held: u64,
    pub gaps: u64,
    pub duplicates: u64,
    pub training: bool,
    pub steps: u64,
    pub dataset_bytes: u64,
}

fn stream_names(o: &IngestOptions) -> Vec<String> {
    (0..o.streams)
        .map(|s| format!("bench/ingest/car{s}"))
        .collect()
}

/// Batches of `bins`-bin samples shaped like real ones (bins in [0, 1]).
fn batches(o: &IngestOptions) -> Vec<SampleBatch> {
    let per_stream = o.samples / o.streams as u64;
    let mut out = Vec::new();
    let mut x: u32 = 12345;
    let mut row = vec![0f32; o.bins as usize];
    for stream in stream_names(o) {
        let mut seq = 0;
        while seq < per_stream {
            let n = (o.batch as u64).min(per_stream - seq);
            let mut b = SampleBatch::new(&stream, "paper", o.bins, seq);
            for k in 0..n {
                for v in row.iter_mut() {
                    x = x.wrapping_mul(1664525).wrapping_add(1013904223);
                    *v = (x >> 8) as f32 / 16_777_216.0;
                }
                let t = (seq + k) * 10_000_000;
                b.push(t, &row, 3.0, 0.1, 0.2, 0.8, 0.05, 0.05, 4.0);
            }
            seq += n;
            out.push(b);
        }
    }
    out
}

/// Sends the batches as fast as the link takes them (congestion control
/// Block: the receiver's pace sets the rate).
fn send_all(session: &zenoh::Session, batches: &[Vec<u8>], streams: &[String]) -> Result<()> {
    let pubs: Vec<_> = streams
        .iter()
        .map(|s| {
            session
                .declare_publisher(wire::keys::samples_of_stream(s).expect("valid"))
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait()
                .map_err(zerr)
        })
        .collect::<Result<_>>()?;
    let per = batches.len() / streams.len().max(1);
    for (i, b) in batches.iter().enumerate() {
        let p = &pubs[(i / per.max(1)).min(pubs.len() - 1)];
        p.put(b.clone()).wait().map_err(zerr)?;
    }
    Ok(())
}

/// Samples per second a bare subscriber decodes.
fn reference(encoded: &[Vec<u8>], streams: &[String], total: u64) -> Result<f64> {
    let ep = loopback_endpoint()?;
    let rx = open(&Endpoints::new(vec![ep.clone()], vec![]).for_bulk())?;
    let got = Arc::new(AtomicU64::new(0));
    let g = got.clone();
    let sub = rx
        .declare_subscriber(wire::keys::SAMPLES_ALL)
        .callback(move |s| {
            if let Ok(b) = SampleBatch::decode(&s.payload().to_bytes()) {
                g.fetch_add(b.len() as u64, Ordering::Relaxed);
            }
        })
        .wait()
        .map_err(zerr)?;
    let tx = open(&Endpoints::connecting(vec![ep]).for_bulk())?;
    std::thread::sleep(Duration::from_millis(500));
    let t0 = Instant::now();
    send_all(&tx, encoded, streams)?;
    while got.load(Ordering::Relaxed) < total && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(Duration::from_millis(1));
    }
    let rate = got.load(Ordering::Relaxed) as f64 / t0.elapsed().as_secs_f64();
    drop(sub);
    Ok(rate)
}

/// What the trainer acknowledges holding, over every stream.
fn held(tx: &zenoh::Session, streams: &[String]) -> Option<u64> {
    let mut n = None;
    for s in streams {
        let reply = tx
            .get(wire::keys::acks(s))
            .timeout(Duration::from_millis(500))
            .wait()
            .ok()
            .and_then(|r| r.recv().ok())?;
        let acks: Acks = serde_json::from_slice(&reply.result().ok()?.payload().to_bytes()).ok()?;
        *n.get_or_insert(0) += acks.count();
    }
    n
}

pub fn run(o: &IngestOptions) -> Result<IngestBench> {
    let f = bounds::Fields::new("");
    f.int("streams", o.streams, 1, 64)?;
    f.int("batch", o.batch, 1, 10_000)?;
    f.int("bins", o.bins, 1, 4096)?;
    f.int("samples", o.samples, o.streams as u64, 100_000_000)?;
    let batches = batches(o);
    let total: u64 = batches.iter().map(|b| b.len() as u64).sum();
    let streams = stream_names(o);
    let encoded: Vec<Vec<u8>> = batches.iter().map(|b| b.encode()).collect();
    let bytes: usize = encoded.iter().map(|b| b.len()).sum();
    let ref_rate = reference(&encoded, &streams, total)?;

    let ep = loopback_endpoint()?;
    let dir = super::scratch("ingest");
    let mut child = super::spawn_trainer(&o.exe, &ep, &dir, o.train)?;
    let tx = open(&Endpoints::connecting(vec![ep]).for_bulk())?;
    let w0 = Instant::now();
    while held(&tx, &streams[..1]).is_none() {
        anyhow::ensure!(w0.elapsed().as_secs() < 30, "the trainer did not answer");
        std::thread::sleep(Duration::from_millis(50));
    }
    let t0 = Instant::now();
    send_all(&tx, &encoded, &streams)?;
    let mut have = 0;
    while t0.elapsed().as_secs() < 120 {
        have = held(&tx, &streams).unwrap_or(0);
        if have >= total {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let s = t0.elapsed().as_secs_f64();
    let status = super::stop_trainer(&mut child, &dir);
    let disk = std::fs::read_dir(dir.join("data"))
        .map(|rd| {
            rd.flatten()
                .filter_map(|e| e.metadata().ok().map(|m| m.len()))
                .sum()
        })
        .unwrap_or(0);
    let _ = std::fs::remove_dir_all(&dir);
    let rate = have as f64 / s;
    Ok(IngestBench {
        samples: total,
        bins: o.bins,
        streams: o.streams,
        batch: o.batch,
        message_bytes: bytes / encoded.len().max(1),
        reference_subscriber_samples_per_second: ref_rate,
        trainer_samples_per_second: rate,
        trainer_over_reference: rate / ref_rate,
        trainer_mb_per_second: bytes as f64 / s / 1e6 * (have as f64 / total as f64),
        held: have,
        gaps: status.gaps,
        duplicates: status.duplicates,
        training: o.train,
        steps: status.training.steps,
        dataset_bytes: disk,
    })
}
