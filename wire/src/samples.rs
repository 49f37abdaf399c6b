//! Driving samples on the wire: what a recording agent saw and did, batched.
//!
//! `paddock_msgs/msg/SampleBatch`, CDR, on `paddock/samples/<host>/<race>/<car>`
//! (see `docs/protocol.md`). Columnar: one array per field, `count` rows, and
//! the distance bins row-major in `distances` (`count * bins`). Sample `i` of
//! a batch has the sequence number `first_seq + i` in its stream; a stream's
//! numbers start at 0 and go up by one per tick, so a receiver can drop
//! duplicates and name every gap.

use crate::cdr::{CdrError, CdrReader, CdrWriter};

pub const SAMPLE_BATCH: &str = "paddock_msgs/msg/SampleBatch";

/// The `ros2msg` definition of [`SAMPLE_BATCH`].
pub const SAMPLE_BATCH_DEF: &str = "\
# One batch of driving samples of one stream (host/race/car).
string stream
# How the distance bins were made: reference or paper (agents::preprocess).
string preprocess
# Distance bins per sample.
uint32 bins
# Sequence number of the first sample; sample i has first_seq + i.
uint64 first_seq
# Per sample: the scan's sim stamp (ns), v and omega from the odometry,
# phi* and d* of the bins, FTG's steering on the raw scan (NaN when the
# recorder has none), and the command sent.
uint64[] stamp_ns
float32[] v
float32[] omega
float32[] phi_star
float32[] d_star
float32[] ftg_steer
float32[] steer
float32[] speed
# count * bins distance bins, row-major, normalised by the preprocessing.
float32[] distances
# CRC-32 (IEEE, as zlib.crc32) of every byte of the message before this
# field, from the encapsulation header to the padding that aligns it.
uint32 checksum
";

#[derive(Debug, Clone, PartialEq, Default)]
pub struct SampleBatch {
    pub stream: String,
    pub preprocess: String,
    pub bins: u32,
    pub first_seq: u64,
    pub stamp_ns: Vec<u64>,
    pub v: Vec<f32>,
    pub omega: Vec<f32>,
    pub phi_star: Vec<f32>,
    pub d_star: Vec<f32>,
    pub ftg_steer: Vec<f32>,
    pub steer: Vec<f32>,
    pub speed: Vec<f32>,
    pub distances: Vec<f32>,
}

/// What is wrong with a decoded batch.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BatchError {
    #[error("{0}")]
    Cdr(#[from] CdrError),
    #[error("field {field} has {got} values, expected {want}")]
    Length {
        field: &'static str,
        got: usize,
        want: usize,
    },
    #[error("bins must be 1..=4096, got {0}")]
    Bins(u32),
    #[error("stream {0:?} is not <host>/<race>/<car>")]
    Stream(String),
    #[error("the batch is empty")]
    Empty,
    #[error("checksum mismatch: the batch was damaged on the way")]
    Checksum,
}

impl SampleBatch {
    pub fn new(stream: &str, preprocess: &str, bins: u32, first_seq: u64) -> Self {
        Self {
            stream: stream.into(),
            preprocess: preprocess.into(),
            bins,
            first_seq,
            ..Default::default()
        }
    }

    pub fn len(&self) -> usize {
        self.stamp_ns.len()
    }
    pub fn is_empty(&self) -> bool {
        self.stamp_ns.is_empty()
    }
    /// One past the last sample's sequence number.
    pub fn end_seq(&self) -> u64 {
        self.first_seq + self.len() as u64
    }
    /// Row i's distance bins.
    pub fn row(&self, i: usize) -> &[f32] {
        let b = self.bins as usize;
        &self.distances[i * b..(i + 1) * b]
    }

    /// Appends one sample; `distances` must hold `bins` values.
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        stamp_ns: u64,
        distances: &[f32],
        v: f32,
        omega: f32,
        phi_star: f32,
        d_star: f32,
        ftg_steer: f32,
        steer: f32,
        speed: f32,
    ) {
        debug_assert_eq!(distances.len(), self.bins as usize);
        self.stamp_ns.push(stamp_ns);
        self.distances.extend_from_slice(distances);
        self.v.push(v);
        self.omega.push(omega);
        self.phi_star.push(phi_star);
        self.d_star.push(d_star);
        self.ftg_steer.push(ftg_steer);
        self.steer.push(steer);
        self.speed.push(speed);
    }

    /// Rows `[lo, hi)` (sequence numbers, within the batch) as a batch of
    /// their own.
    pub fn slice(&self, lo: u64, hi: u64) -> SampleBatch {
        let (i, j) = (
            (lo - self.first_seq) as usize,
            (hi - self.first_seq) as usize,
        );
        let bins = self.bins as usize;
        SampleBatch {
            stream: self.stream.clone(),
            preprocess: self.preprocess.clone(),
            bins: self.bins,
            first_seq: lo,
            stamp_ns: self.stamp_ns[i..j].to_vec(),
            v: self.v[i..j].to_vec(),
            omega: self.omega[i..j].to_vec(),
            phi_star: self.phi_star[i..j].to_vec(),
            d_star: self.d_star[i..j].to_vec(),
            ftg_steer: self.ftg_steer[i..j].to_vec(),
            steer: self.steer[i..j].to_vec(),
            speed: self.speed[i..j].to_vec(),
            distances: self.distances[i * bins..j * bins].to_vec(),
        }
    }

    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(64 + self.distances.len() * 4 + self.len() * 40);
        w.string(&self.stream);
        w.string(&self.preprocess);
        w.u32(self.bins);
        w.u64(self.first_seq);
        w.u64_seq(&self.stamp_ns);
        for f in [
            &self.v,
            &self.omega,
            &self.phi_star,
            &self.d_star,
            &self.ftg_steer,
            &self.steer,
            &self.speed,
            &self.distances,
        ] {
            w.f32_seq(f);
        }
        w.checksum();
        w.finish()
    }

    /// Decodes and checks a batch: every column `count` long, `distances`
    /// `count * bins`, a `<host>/<race>/<car>` stream name, at least one row.
    pub fn decode(bytes: &[u8]) -> Result<Self, BatchError> {
        let mut r = CdrReader::new(bytes)?;
        let b = Self {
            stream: r.string()?,
            preprocess: r.string()?,
            bins: r.u32()?,
            first_seq: r.u64()?,
            stamp_ns: r.u64_seq()?,
            v: r.f32_seq()?,
            omega: r.f32_seq()?,
            phi_star: r.f32_seq()?,
            d_star: r.f32_seq()?,
            ftg_steer: r.f32_seq()?,
            steer: r.f32_seq()?,
            speed: r.f32_seq()?,
            distances: r.f32_seq()?,
        };
        if !r.checksum()? {
            return Err(BatchError::Checksum);
        }
        b.check()?;
        Ok(b)
    }

    pub fn check(&self) -> Result<(), BatchError> {
        if self.bins == 0 || self.bins > 4096 {
            return Err(BatchError::Bins(self.bins));
        }
        let parts: Vec<&str> = self.stream.split('/').collect();
        if parts.len() != 3 || !parts.iter().all(|p| crate::keys::valid_name(p)) {
            return Err(BatchError::Stream(self.stream.clone()));
        }
        let n = self.len();
        if n == 0 {
            return Err(BatchError::Empty);
        }
        for (field, got) in [
            ("v", self.v.len()),
            ("omega", self.omega.len()),
            ("phi_star", self.phi_star.len()),
            ("d_star", self.d_star.len()),
            ("ftg_steer", self.ftg_steer.len()),
            ("steer", self.steer.len()),
            ("speed", self.speed.len()),
        ] {
            if got != n {
                return Err(BatchError::Length {
                    field,
                    got,
                    want: n,
                });
            }
        }
        let want = n * self.bins as usize;
        if self.distances.len() != want {
            return Err(BatchError::Length {
                field: "distances",
                got: self.distances.len(),
                want,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch() -> SampleBatch {
        let mut b = SampleBatch::new("hostA/race1/car1", "reference", 3, 100);
        b.push(7, &[0.1, 0.2, 0.3], 1.0, 0.1, 0.5, 0.9, 0.05, 0.04, 3.0);
        b.push(8, &[0.4, 0.5, 0.6], 1.1, 0.2, 0.6, 0.8, f32::NAN, 0.03, 3.1);
        b
    }

    #[test]
    fn round_trips_with_u64_alignment() {
        let b = batch();
        let bytes = b.encode();
        let d = SampleBatch::decode(&bytes).unwrap();
        assert_eq!(d.stream, b.stream);
        assert_eq!(d.first_seq, 100);
        assert_eq!(d.end_seq(), 102);
        assert_eq!(d.stamp_ns, vec![7, 8]);
        assert_eq!(d.row(1), &[0.4, 0.5, 0.6]);
        assert!(d.ftg_steer[1].is_nan());
        // first_seq sits at an 8-aligned offset after the header.
        let at = bytes
            .windows(8)
            .position(|w| w == 100u64.to_le_bytes())
            .unwrap();
        assert_eq!((at - 4) % 8, 0);
    }

    #[test]
    fn a_slice_keeps_its_rows_and_numbers() {
        let s = batch().slice(101, 102);
        assert_eq!((s.first_seq, s.end_seq()), (101, 102));
        assert_eq!(s.row(0), &[0.4, 0.5, 0.6]);
        assert_eq!(s.stamp_ns, vec![8]);
        s.check().unwrap();
    }

    #[test]
    fn a_damaged_byte_fails_the_checksum() {
        let mut bytes = batch().encode();
        let k = bytes.len() - 12;
        bytes[k] ^= 0x40;
        assert_eq!(
            SampleBatch::decode(&bytes).unwrap_err(),
            BatchError::Checksum
        );
        // The checksum is zlib's CRC-32 of the bytes before it.
        let good = batch().encode();
        let n = good.len();
        let crc = u32::from_le_bytes(good[n - 4..].try_into().unwrap());
        assert_eq!(crc, crc32fast::hash(&good[..n - 4]));
    }

    #[test]
    fn inconsistent_batches_are_errors_naming_the_field() {
        let mut b = batch();
        b.steer.pop();
        let e = SampleBatch::decode(&b.encode()).unwrap_err();
        assert!(e.to_string().contains("steer"), "{e}");
        let mut b = batch();
        b.distances.push(1.0);
        assert!(SampleBatch::decode(&b.encode()).is_err());
        let mut b = batch();
        b.stream = "no-slashes".into();
        assert!(SampleBatch::decode(&b.encode()).is_err());
        let bytes = batch().encode();
        for cut in [0, 5, 20, bytes.len() - 1] {
            assert!(SampleBatch::decode(&bytes[..cut]).is_err());
        }
    }
}
