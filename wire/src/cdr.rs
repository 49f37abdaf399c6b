//! CDR (XCDR1, little-endian) as ROS 2 writes it: a 4-byte encapsulation
//! header `00 01 00 00`, then fields each aligned to its own size (at most 8)
//! counted from the end of the header; strings are a u32 length including the
//! NUL, the bytes and the NUL; sequences a u32 count and the elements.

/// The encapsulation header of little-endian plain CDR.
pub const HEADER_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CdrError {
    #[error("message too short: needed {needed} bytes at offset {at}, have {len}")]
    Truncated {
        at: usize,
        needed: usize,
        len: usize,
    },
    #[error("unsupported CDR encapsulation {0:02x?} (expected little-endian CDR 00 01)")]
    Encapsulation([u8; 2]),
    #[error("string is not valid UTF-8 or not NUL-terminated")]
    BadString,
    #[error("sequence length {0} is larger than the message")]
    BadLength(u32),
}

pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    pub fn new() -> Self {
        Self::with_capacity(64)
    }
    pub fn with_capacity(n: usize) -> Self {
        let mut buf = Vec::with_capacity(n + 4);
        buf.extend_from_slice(&HEADER_LE);
        Self { buf }
    }
    fn align(&mut self, n: usize) {
        let pos = self.buf.len() - 4;
        let pad = (n - pos % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub fn i8(&mut self, v: i8) {
        self.buf.push(v as u8);
    }
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn u64(&mut self, v: u64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    /// A sequence of u64: the count, then the elements aligned to 8.
    pub fn u64_seq(&mut self, v: &[u64]) {
        self.u32(v.len() as u32);
        if !v.is_empty() {
            self.align(8);
        }
        for &x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
    }
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }
    pub fn f32_seq(&mut self, v: &[f32]) {
        self.u32(v.len() as u32);
        for &x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
    }
    pub fn i8_seq(&mut self, v: &[i8]) {
        self.u32(v.len() as u32);
        self.buf.extend(v.iter().map(|&x| x as u8));
    }
    /// Appends a u32 CRC-32 (IEEE) of every byte written so far (after
    /// aligning to 4).
    pub fn checksum(&mut self) {
        self.align(4);
        let c = crc32fast::hash(&self.buf);
        self.buf.extend_from_slice(&c.to_le_bytes());
    }
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

pub struct CdrReader<'a> {
    header: &'a [u8],
    data: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    pub fn new(bytes: &'a [u8]) -> Result<Self, CdrError> {
        if bytes.len() < 4 {
            return Err(CdrError::Truncated {
                at: 0,
                needed: 4,
                len: bytes.len(),
            });
        }
        if bytes[0] != 0x00 || bytes[1] != 0x01 {
            return Err(CdrError::Encapsulation([bytes[0], bytes[1]]));
        }
        Ok(Self {
            header: &bytes[..4],
            data: &bytes[4..],
            pos: 0,
        })
    }
    fn align(&mut self, n: usize) {
        self.pos += (n - self.pos % n) % n;
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8], CdrError> {
        if self.pos + n > self.data.len() {
            return Err(CdrError::Truncated {
                at: self.pos + 4,
                needed: n,
                len: self.data.len() + 4,
            });
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    pub fn u8(&mut self) -> Result<u8, CdrError> {
        Ok(self.take(1)?[0])
    }
    /// Reads the u32 that [`CdrWriter::checksum`] wrote; whether it matches
    /// the bytes before it.
    pub fn checksum(&mut self) -> Result<bool, CdrError> {
        self.align(4);
        let end = self.pos;
        let got = u32::from_le_bytes(self.take(4)?.try_into().unwrap());
        let mut h = crc32fast::Hasher::new();
        h.update(self.header);
        h.update(&self.data[..end]);
        Ok(h.finalize() == got)
    }
    pub fn u32(&mut self) -> Result<u32, CdrError> {
        self.align(4);
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }
    pub fn i32(&mut self) -> Result<i32, CdrError> {
        self.align(4);
        Ok(i32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }
    pub fn f32(&mut self) -> Result<f32, CdrError> {
        self.align(4);
        Ok(f32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        self.align(8);
        Ok(f64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }
    pub fn u64(&mut self) -> Result<u64, CdrError> {
        self.align(8);
        Ok(u64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }
    pub fn u64_seq(&mut self) -> Result<Vec<u64>, CdrError> {
        let n = self.u32()?;
        if n == 0 {
            return Ok(Vec::new());
        }
        self.align(8);
        if n as usize * 8 > self.data.len().saturating_sub(self.pos) {
            return Err(CdrError::BadLength(n));
        }
        let bytes = self.take(n as usize * 8)?;
        Ok(bytes
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().unwrap()))
            .collect())
    }
    pub fn string(&mut self) -> Result<String, CdrError> {
        let n = self.u32()? as usize;
        if n == 0 {
            return Ok(String::new());
        }
        let bytes = self.take(n)?;
        if bytes[n - 1] != 0 {
            return Err(CdrError::BadString);
        }
        String::from_utf8(bytes[..n - 1].to_vec()).map_err(|_| CdrError::BadString)
    }
    pub fn f32_seq(&mut self) -> Result<Vec<f32>, CdrError> {
        let n = self.u32()?;
        if n as usize * 4 > self.data.len().saturating_sub(self.pos) {
            return Err(CdrError::BadLength(n));
        }
        let bytes = self.take(n as usize * 4)?;
        Ok(bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect())
    }
    pub fn i8_seq(&mut self) -> Result<Vec<i8>, CdrError> {
        let n = self.u32()?;
        if n as usize > self.data.len().saturating_sub(self.pos) {
            return Err(CdrError::BadLength(n));
        }
        Ok(self.take(n as usize)?.iter().map(|&b| b as i8).collect())
    }
}
