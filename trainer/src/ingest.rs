//! Ingest: sample batches from many streams into an MCAP dataset, exactly
//! once.
//!
//! Each stream (`<host>/<race>/<car>`) numbers its samples 0, 1, 2, ...
//! [`Ranges`] keeps the numbers the dataset holds; a batch's rows already
//! held are dropped as duplicates, the rest are written. A stream's gaps are
//! the numbers below its highest one that the dataset lacks. Acknowledgements
//! report only what was flushed to disk, so an agent forgets a batch only
//! once a killed trainer would still have it.
//!
//! The dataset is a folder of shards `shard-00000.mcap`, ... Each holds
//! `paddock_msgs/msg/SampleBatch` messages on `/samples/<host>/<race>/<car>`,
//! zstd chunks flushed at least every [`FLUSH_EVERY`]; a shard cut short by a
//! kill is read up to its last whole chunk. `paddock train --data DIR/data`
//! reads the same files.

use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use wire::json::{DamagedShard, StreamStats};
use wire::log::{McapWriter, Schema, WriterOptions};
use wire::samples::{SampleBatch, SAMPLE_BATCH, SAMPLE_BATCH_DEF};

pub const FLUSH_EVERY: Duration = Duration::from_millis(100);

/// Sorted, disjoint, non-adjacent half-open ranges of sequence numbers.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Ranges(Vec<[u64; 2]>);

impl Ranges {
    pub fn as_slice(&self) -> &[[u64; 2]] {
        &self.0
    }
    /// Numbers held.
    pub fn count(&self) -> u64 {
        self.0.iter().map(|r| r[1] - r[0]).sum()
    }
    /// One past the highest number held (0 when empty).
    pub fn end(&self) -> u64 {
        self.0.last().map_or(0, |r| r[1])
    }
    /// Numbers below `end()` not held.
    pub fn gaps(&self) -> u64 {
        self.end() - self.count()
    }
    /// The parts of `[lo, hi)` not held yet, in order.
    pub fn missing(&self, lo: u64, hi: u64) -> Vec<[u64; 2]> {
        let mut out = Vec::new();
        let mut at = lo;
        for r in &self.0 {
            if r[1] <= at {
                continue;
            }
            if r[0] >= hi {
                break;
            }
            if r[0] > at {
                out.push([at, r[0].min(hi)]);
            }
            at = at.max(r[1]);
            if at >= hi {
                break;
            }
        }
        if at < hi {
            out.push([at, hi]);
        }
        out
    }
    /// Adds `[lo, hi)`, merging neighbours.
    pub fn insert(&mut self, lo: u64, hi: u64) {
        if lo >= hi {
            return;
        }
        let (mut lo, mut hi) = (lo, hi);
        let mut out = Vec::with_capacity(self.0.len() + 1);
        let mut placed = false;
        for &r in &self.0 {
            if r[1] < lo {
                out.push(r);
            } else if r[0] > hi {
                if !placed {
                    out.push([lo, hi]);
                    placed = true;
                }
                out.push(r);
            } else {
                lo = lo.min(r[0]);
                hi = hi.max(r[1]);
            }
        }
        if !placed {
            out.push([lo, hi]);
        }
        self.0 = out;
    }
}

#[derive(Default)]
struct Stream {
    /// Flushed to disk: what acknowledgements report.
    flushed: Ranges,
    /// Written since the last flush.
    pending: Vec<[u64; 2]>,
    /// flushed + pending.
    all: Ranges,
    duplicates: u64,
    batches: u64,
}

/// The dataset folder being written.
pub struct Dataset {
    dir: PathBuf,
    writer: Option<McapWriter>,
    shard: usize,
    shard_samples: u64,
    /// Samples after which a new shard starts.
    pub max_shard_samples: u64,
    streams: BTreeMap<String, Stream>,
    last_flush: Instant,
    pub undecodable: u64,
    pub samples: u64,
    pub shards_written: usize,
    /// Shards found damaged at open, and what was done with them.
    pub damaged: Vec<DamagedShard>,
}

/// What one batch did.
#[derive(Debug, Clone, Default)]
pub struct Ingested {
    /// The rows that were new (possibly several pieces), as batches.
    pub new: Vec<SampleBatch>,
    pub duplicates: u64,
}

impl Dataset {
    /// Opens `dir` (creating it); resumes from the shards already there:
    /// their batches come back to rebuild the training buffer, and new data
    /// goes to a new shard.
    pub fn open(dir: &Path) -> Result<(Self, Vec<SampleBatch>)> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        let mut ds = Self {
            dir: dir.to_path_buf(),
            writer: None,
            shard: 0,
            shard_samples: 0,
            max_shard_samples: 200_000,
            streams: BTreeMap::new(),
            last_flush: Instant::now(),
            undecodable: 0,
            samples: 0,
            shards_written: 0,
            damaged: Vec::new(),
        };
        let mut old = Vec::new();
        for (i, path) in shards(dir)? {
            ds.shard = ds.shard.max(i + 1);
            let Some(batches) = ds.readable(&path)? else {
                continue;
            };
            for b in batches {
                let st = ds.streams.entry(b.stream.clone()).or_default();
                for [lo, hi] in st.all.missing(b.first_seq, b.end_seq()) {
                    st.all.insert(lo, hi);
                    st.flushed.insert(lo, hi);
                    ds.samples += hi - lo;
                    old.push(b.slice(lo, hi));
                }
            }
        }
        Ok((ds, old))
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// A shard's batches; a shard left unfinished (a kill) is repaired
    /// first, one that is not MCAP at all is set aside as `<file>.damaged`;
    /// both are noted in [`Dataset::damaged`].
    fn readable(&mut self, path: &Path) -> Result<Option<Vec<SampleBatch>>> {
        let bytes = wire::log::read(path)?;
        if wire::log::is_finished(&bytes) {
            return Ok(Some(read_batches(path)?.0));
        }
        let note = |action: &str, reason: String, kept: u64, lost: u64| DamagedShard {
            file: path.to_path_buf(),
            action: action.into(),
            reason,
            kept_batches: kept,
            lost_bytes: lost,
        };
        let repaired = if wire::log::is_mcap(&bytes) {
            wire::log::repair(path)
        } else {
            Err(anyhow::anyhow!("not an MCAP file ({} bytes)", bytes.len()))
        };
        let r = match repaired {
            Ok(r) => r,
            Err(e) => {
                let aside = path.with_extension("mcap.damaged");
                std::fs::rename(path, &aside)
                    .with_context(|| format!("{}: cannot set it aside", path.display()))?;
                let why = format!("{e:#}; moved to {}", aside.display());
                tracing::warn!("{}: {why}", path.display());
                self.damaged
                    .push(note("set aside", why, 0, bytes.len() as u64));
                return Ok(None);
            }
        };
        let batches = read_batches(path)?.0;
        let why = r
            .cut
            .clone()
            .unwrap_or_else(|| "no summary (the writer was stopped)".into());
        tracing::warn!(
            "{}: repaired, {} batches kept: {why}",
            path.display(),
            batches.len()
        );
        let lost = r.bytes_in.saturating_sub(r.bytes_out.min(r.bytes_in));
        self.damaged
            .push(note("repaired", why, batches.len() as u64, lost));
        Ok(Some(batches))
    }

    /// The shard being written (a new one when none is open).
    fn writer(&mut self) -> Result<&mut McapWriter> {
        if self.writer.is_none() {
            let path = self.dir.join(format!("shard-{:05}.mcap", self.shard));
            // Flushed by the dataset's own clock, which also moves acks.
            let opts = WriterOptions {
                chunk_size: 4 << 20,
                flush_every: None,
                buffer: 1 << 20,
            };
            self.writer = Some(McapWriter::create(&path, opts)?);
            self.shard += 1;
            self.shard_samples = 0;
            self.shards_written += 1;
        }
        Ok(self.writer.as_mut().expect("just opened"))
    }

    /// Writes the new rows of a batch; drops the rows already held.
    /// `encoded`: the batch's CDR as received, written as it is when every
    /// row is new (else the new pieces are encoded anew).
    pub fn ingest(&mut self, b: SampleBatch, encoded: Option<&[u8]>) -> Result<Ingested> {
        let st = self.streams.entry(b.stream.clone()).or_default();
        st.batches += 1;
        let missing = st.all.missing(b.first_seq, b.end_seq());
        let new_count: u64 = missing.iter().map(|r| r[1] - r[0]).sum();
        let dup = b.len() as u64 - new_count;
        st.duplicates += dup;
        let mut out = Ingested {
            new: Vec::new(),
            duplicates: dup,
        };
        let pieces: Vec<SampleBatch> = if dup == 0 {
            match encoded {
                Some(bytes) => self.write(&b, bytes)?,
                None => self.write(&b, &b.encode())?,
            }
            vec![b]
        } else {
            let mut v = Vec::with_capacity(missing.len());
            for &[lo, hi] in &missing {
                let piece = b.slice(lo, hi);
                self.write(&piece, &piece.encode())?;
                v.push(piece);
            }
            v
        };
        for (&[lo, hi], piece) in missing.iter().zip(pieces) {
            let st = self.streams.get_mut(&piece.stream).expect("entry above");
            st.all.insert(lo, hi);
            st.pending.push([lo, hi]);
            self.samples += hi - lo;
            self.shard_samples += hi - lo;
            out.new.push(piece);
        }
        if self.shard_samples >= self.max_shard_samples {
            self.rotate()?;
        } else if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.flush()?;
        }
        Ok(out)
    }

    /// Writes `bytes`, the CDR of `b`, to b's channel.
    fn write(&mut self, b: &SampleBatch, bytes: &[u8]) -> Result<()> {
        let topic = wire::keys::topic::samples(&b.stream);
        let t = b.stamp_ns.first().copied().unwrap_or(0);
        let schema = Schema::Ros2 {
            name: SAMPLE_BATCH,
            definition: SAMPLE_BATCH_DEF,
        };
        self.writer()?.write(&topic, schema, t, bytes)
    }

    /// Flushes the current chunk to the file; what was pending becomes
    /// acknowledgeable.
    pub fn flush(&mut self) -> Result<()> {
        if let Some(w) = self.writer.as_mut() {
            w.flush()?;
        }
        for st in self.streams.values_mut() {
            for [lo, hi] in st.pending.drain(..) {
                st.flushed.insert(lo, hi);
            }
        }
        self.last_flush = Instant::now();
        Ok(())
    }

    /// Flushes if the last flush is older than [`FLUSH_EVERY`].
    pub fn tick(&mut self) -> Result<()> {
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            self.flush()?;
        }
        Ok(())
    }

    fn rotate(&mut self) -> Result<()> {
        self.flush()?;
        if let Some(w) = self.writer.take() {
            w.finish()?;
        }
        Ok(())
    }

    /// Finishes the current shard (its summary and indexes).
    pub fn close(&mut self) -> Result<()> {
        self.rotate()
    }

    /// The flushed ranges of a stream (empty for an unknown one).
    pub fn acks(&self, stream: &str) -> Vec<[u64; 2]> {
        self.streams
            .get(stream)
            .map(|s| s.flushed.as_slice().to_vec())
            .unwrap_or_default()
    }

    pub fn stream_stats(&self) -> BTreeMap<String, StreamStats> {
        self.streams
            .iter()
            .map(|(k, s)| {
                (
                    k.clone(),
                    StreamStats {
                        held: s.all.count(),
                        end: s.all.end(),
                        gaps: s.all.gaps(),
                        duplicates: s.duplicates,
                        batches: s.batches,
                    },
                )
            })
            .collect()
    }
}

impl Drop for Dataset {
    fn drop(&mut self) {
        let _ = self.close();
    }
}

/// The shards of a dataset folder with their numbers, in order.
pub fn shards(dir: &Path) -> Result<Vec<(usize, PathBuf)>> {
    let mut out = Vec::new();
    let Ok(rd) = std::fs::read_dir(dir) else {
        return Ok(out);
    };
    for e in rd.flatten() {
        let p = e.path();
        let Some(n) = p
            .file_name()
            .and_then(|s| s.to_str())
            .and_then(|s| s.strip_prefix("shard-"))
            .and_then(|s| s.strip_suffix(".mcap"))
            .and_then(|s| s.parse::<usize>().ok())
        else {
            continue;
        };
        out.push((n, p));
    }
    out.sort();
    Ok(out)
}

/// Every SampleBatch of an MCAP file, and a note if the file ends early.
pub fn read_batches(path: &Path) -> Result<(Vec<SampleBatch>, Option<String>)> {
    let bytes = wire::log::read(path)?;
    if bytes.is_empty() {
        return Ok((Vec::new(), Some("empty file".into())));
    }
    let stream = wire::log::messages(path, &bytes)?;
    let mut out = Vec::new();
    let mut truncated = None;
    for m in stream {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                truncated = Some(e.to_string());
                break;
            }
        };
        if m.channel.schema.as_ref().map(|s| s.name.as_str()) != Some(SAMPLE_BATCH) {
            continue;
        }
        if let Ok(b) = SampleBatch::decode(&m.data) {
            out.push(b);
        }
    }
    Ok((out, truncated))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_merge_and_name_what_is_missing() {
        let mut r = Ranges::default();
        r.insert(10, 20);
        r.insert(0, 5);
        assert_eq!(r.missing(0, 25), vec![[5, 10], [20, 25]]);
        assert_eq!(r.gaps(), 5);
        r.insert(5, 10);
        assert_eq!(r.as_slice(), &[[0, 20]]);
        r.insert(30, 40);
        r.insert(18, 31);
        assert_eq!(r.as_slice(), &[[0, 40]]);
        assert_eq!(r.count(), 40);
        assert_eq!(r.gaps(), 0);
        assert!(r.missing(3, 39).is_empty());
    }

    fn batch(stream: &str, first: u64, n: usize) -> SampleBatch {
        let mut b = SampleBatch::new(stream, "paper", 4, first);
        for i in 0..n {
            let s = first + i as u64;
            b.push(
                s * 10_000_000,
                &[s as f32; 4],
                1.0,
                0.0,
                0.1,
                0.5,
                0.0,
                0.01 * s as f32,
                2.0,
            );
        }
        b
    }

    #[test]
    fn duplicates_are_dropped_and_a_restart_resumes() {
        let dir = std::env::temp_dir().join(format!("paddock-ingest-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        {
            let (mut ds, old) = Dataset::open(&dir).unwrap();
            assert!(old.is_empty());
            assert_eq!(
                ds.ingest(batch("h/r/c", 0, 50), None).unwrap().duplicates,
                0
            );
            assert_eq!(
                ds.ingest(batch("h/r/c", 100, 50), None).unwrap().duplicates,
                0
            );
            // A resend overlapping both what is held and the gap.
            let i = ds.ingest(batch("h/r/c", 25, 50), None).unwrap();
            assert_eq!(i.duplicates, 25);
            assert_eq!(i.new[0].first_seq, 50);
            assert_eq!(ds.stream_stats()["h/r/c"].gaps, 25);
            assert!(ds.acks("h/r/c").is_empty() || ds.acks("h/r/c")[0][0] == 0);
            ds.flush().unwrap();
            assert_eq!(ds.acks("h/r/c"), vec![[0, 75], [100, 150]]);
            // No close: as if killed after the flush.
            std::mem::forget(ds);
        }
        let (mut ds, old) = Dataset::open(&dir).unwrap();
        assert_eq!(old.iter().map(|b| b.len()).sum::<usize>(), 125);
        assert_eq!(ds.acks("h/r/c"), vec![[0, 75], [100, 150]]);
        assert_eq!(
            ds.ingest(batch("h/r/c", 0, 150), None).unwrap().duplicates,
            125
        );
        assert_eq!(ds.stream_stats()["h/r/c"].gaps, 0);
        ds.close().unwrap();
        assert_eq!(shards(&dir).unwrap().len(), 2);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
