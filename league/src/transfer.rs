//! A race's files from the worker that ran it to the coordinator, over
//! Zenoh queries, checked twice:
//!
//! - the worker offers the flat files of the race's folder ([`offer`]: name,
//!   size, SHA-256) and answers `get <files_key>/<i>?chunk=k` with bytes
//!   `[k·CHUNK, (k+1)·CHUNK)` of file `i`, their CRC-32 in the reply's
//!   attachment ([`FileServer`]);
//! - the coordinator ([`fetch`]) asks for each chunk in turn, asks again for
//!   one that does not come within the timeout or whose CRC-32 does not
//!   match (up to [`TRIES`] times), writes the file beside its destination,
//!   and renames it into place only if its SHA-256 is the offered one (a
//!   file that does not check out is fetched again from the start, once).
//!
//! The sessions are bulk ones (Zenoh's default transport: a chunk is larger
//! than the low-latency transport's one batch). Pulling chunk by chunk keeps the memory of both sides to one chunk and
//! lets the coordinator pace the transfer.

use crate::work::FileMeta;
use anyhow::{bail, Context, Result};
use sha2::{Digest, Sha256};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use zenoh::Wait;

/// Bytes a chunk.
pub const CHUNK: u64 = 512 * 1024;
/// Asks for one chunk before the transfer fails.
pub const TRIES: usize = 5;

fn zerr(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

fn sha256_of(path: &Path) -> Result<String> {
    let mut f = std::fs::File::open(path).with_context(|| format!("{}", path.display()))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// The files of `dir` (not its folders), sorted by name, each with its size
/// and SHA-256.
pub fn offer(dir: &Path) -> Result<Vec<FileMeta>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("{}", dir.display()))? {
        let e = e?;
        if !e.file_type()?.is_file() {
            continue;
        }
        let name = e.file_name().to_string_lossy().into_owned();
        out.push(FileMeta {
            size: e.metadata()?.len(),
            sha256: sha256_of(&e.path())?,
            name,
        });
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// Chunk `k` of a file.
fn read_chunk(path: &Path, k: u64) -> Result<Vec<u8>> {
    let mut f = std::fs::File::open(path)?;
    f.seek(SeekFrom::Start(k * CHUNK))?;
    let mut buf = Vec::with_capacity(CHUNK as usize);
    f.take(CHUNK).read_to_end(&mut buf)?;
    Ok(buf)
}

/// A worker's files of one race, served while it lives.
pub struct FileServer {
    _queryable: zenoh::query::Queryable<()>,
}

impl FileServer {
    /// Serves `files` (as [`offer`] listed them) of `dir` on `key/<i>`.
    pub fn start(
        session: &zenoh::Session,
        key: &str,
        dir: &Path,
        files: &[FileMeta],
    ) -> Result<Self> {
        let paths: Vec<PathBuf> = files.iter().map(|f| dir.join(&f.name)).collect();
        let prefix = format!("{key}/");
        let queryable = session
            .declare_queryable(format!("{key}/*"))
            .callback(move |q| {
                let key = q.key_expr().as_str();
                let i: Option<usize> = key.strip_prefix(&prefix).and_then(|s| s.parse().ok());
                let k: Option<u64> = q.parameters().get("chunk").and_then(|s| s.parse().ok());
                let (Some(path), Some(k)) = (i.and_then(|i| paths.get(i)), k) else {
                    let _ = q.reply_err("no such file or chunk").wait();
                    return;
                };
                match read_chunk(path, k) {
                    Ok(bytes) => {
                        let crc = crc32fast::hash(&bytes).to_le_bytes();
                        let _ = q
                            .reply(q.key_expr().clone(), bytes)
                            .attachment(crc.to_vec())
                            .wait();
                    }
                    Err(e) => {
                        let _ = q.reply_err(format!("{}: {e}", path.display())).wait();
                    }
                }
            })
            .wait()
            .map_err(zerr)?;
        Ok(Self {
            _queryable: queryable,
        })
    }
}

/// What a fetch did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Fetched {
    pub bytes: u64,
    /// Chunks asked for again (lost, late or garbled).
    pub retried: u64,
}

/// One chunk, asked for until it comes with its CRC-32 (up to [`TRIES`]).
fn get_chunk(
    session: &zenoh::Session,
    key: &str,
    k: u64,
    timeout: Duration,
    stats: &mut Fetched,
    stop: Option<&AtomicBool>,
) -> Result<Vec<u8>> {
    let mut last = String::from("no reply");
    for attempt in 0..TRIES {
        if stop.is_some_and(|s| s.load(Ordering::Relaxed)) {
            bail!("{key}: stopped");
        }
        if attempt > 0 {
            stats.retried += 1;
            // A get that met no queryable returns at once: give the
            // routes a moment.
            std::thread::sleep(Duration::from_millis(200 * attempt as u64));
        }
        let replies = session
            .get(format!("{key}?chunk={k}"))
            .timeout(timeout)
            .wait()
            .map_err(zerr)?;
        while let Ok(r) = replies.recv() {
            match r.result() {
                Ok(s) => {
                    let bytes = s.payload().to_bytes().to_vec();
                    let crc = s.attachment().map(|a| a.to_bytes().to_vec());
                    if crc.as_deref() == Some(&crc32fast::hash(&bytes).to_le_bytes()[..]) {
                        return Ok(bytes);
                    }
                    last = format!("chunk {k}: CRC-32 mismatch");
                }
                Err(e) => {
                    last = format!(
                        "chunk {k}: {}",
                        e.payload().try_to_string().unwrap_or_default()
                    )
                }
            }
        }
    }
    bail!("{key}: {last} ({TRIES} tries)")
}

/// Fetches `files` from `key` (a [`FileServer`]'s) into `dest` (created).
pub fn fetch(
    session: &zenoh::Session,
    key: &str,
    files: &[FileMeta],
    dest: &Path,
    timeout: Duration,
    stop: Option<&AtomicBool>,
) -> Result<Fetched> {
    std::fs::create_dir_all(dest).with_context(|| format!("{}: cannot create", dest.display()))?;
    let mut stats = Fetched::default();
    for (i, f) in files.iter().enumerate() {
        if f.name.contains('/') || f.name.starts_with('.') || f.name.is_empty() {
            bail!("{:?}: not a file name", f.name);
        }
        let part = dest.join(format!(".{}.part", f.name));
        let mut ok = false;
        for _ in 0..2 {
            let mut out = std::fs::File::create(&part)
                .with_context(|| format!("{}: cannot create", part.display()))?;
            let chunks = f.size.div_ceil(CHUNK).max(1);
            for k in 0..chunks {
                let b = get_chunk(session, &format!("{key}/{i}"), k, timeout, &mut stats, stop)?;
                out.write_all(&b)?;
                stats.bytes += b.len() as u64;
            }
            out.flush()?;
            drop(out);
            if sha256_of(&part)? == f.sha256 {
                ok = true;
                break;
            }
            stats.retried += 1;
        }
        if !ok {
            let _ = std::fs::remove_file(&part);
            bail!("{}: its SHA-256 is not the one offered, twice", f.name);
        }
        std::fs::rename(&part, dest.join(&f.name))?;
    }
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicUsize;
    use std::sync::Arc;

    fn pair() -> (zenoh::Session, zenoh::Session) {
        let ep = wire::session::loopback_endpoint().unwrap();
        let open = |l: Vec<String>, c: Vec<String>| {
            wire::session::open(&wire::session::Endpoints::new(l, c).for_bulk()).unwrap()
        };
        let (a, b) = (open(vec![ep.clone()], vec![]), open(vec![], vec![ep]));
        std::thread::sleep(Duration::from_millis(300));
        (a, b)
    }

    #[test]
    fn files_arrive_whole_through_real_sessions() {
        let src = tempfile::tempdir().unwrap();
        let big: Vec<u8> = (0..(CHUNK * 2 + 12_345))
            .map(|i| (i * 7 % 251) as u8)
            .collect();
        std::fs::write(src.path().join("race.mcap"), &big).unwrap();
        std::fs::write(src.path().join("results.json"), b"{}").unwrap();
        std::fs::write(src.path().join("empty.log"), b"").unwrap();
        let files = offer(src.path()).unwrap();
        assert_eq!(files.len(), 3);
        let (a, b) = pair();
        let _srv = FileServer::start(&a, "paddock/test/files", src.path(), &files).unwrap();
        std::thread::sleep(Duration::from_millis(300));
        let dst = tempfile::tempdir().unwrap();
        let got = fetch(
            &b,
            "paddock/test/files",
            &files,
            dst.path(),
            Duration::from_secs(5),
            None,
        )
        .unwrap();
        assert_eq!(got.bytes, big.len() as u64 + 2);
        assert_eq!(std::fs::read(dst.path().join("race.mcap")).unwrap(), big);
        assert_eq!(std::fs::read(dst.path().join("empty.log")).unwrap(), b"");
        // An offer that does not match what is served fails, naming the file.
        let mut wrong = files.clone();
        wrong[2].sha256 = "0".repeat(64);
        let e = fetch(
            &b,
            "paddock/test/files",
            &wrong,
            dst.path(),
            Duration::from_secs(5),
            None,
        )
        .unwrap_err();
        assert!(format!("{e:#}").contains("results.json"), "{e:#}");
    }

    /// A server that drops the first ask for every chunk and garbles the
    /// second: the fetch asks again and gets every byte right.
    #[test]
    fn a_lost_or_garbled_chunk_is_asked_for_again() {
        let src = tempfile::tempdir().unwrap();
        let data: Vec<u8> = (0..(CHUNK + 99)).map(|i| (i % 13) as u8).collect();
        std::fs::write(src.path().join("f.bin"), &data).unwrap();
        let files = offer(src.path()).unwrap();
        let (a, b) = pair();
        let asks = Arc::new(AtomicUsize::new(0));
        let n = asks.clone();
        let path = src.path().join("f.bin");
        let _q = a
            .declare_queryable("paddock/test/flaky/*")
            .callback(move |q| {
                let k: u64 = q.parameters().get("chunk").unwrap().parse().unwrap();
                let ask = n.fetch_add(1, Ordering::SeqCst);
                let mut bytes = read_chunk(&path, k).unwrap();
                let crc = crc32fast::hash(&bytes).to_le_bytes();
                match ask % 3 {
                    0 => return, // lost
                    1 => bytes[0] ^= 0xff,
                    _ => {}
                }
                let _ = q
                    .reply(q.key_expr().clone(), bytes)
                    .attachment(crc.to_vec())
                    .wait();
            })
            .wait()
            .unwrap();
        std::thread::sleep(Duration::from_millis(300));
        let dst = tempfile::tempdir().unwrap();
        let got = fetch(
            &b,
            "paddock/test/flaky",
            &files,
            dst.path(),
            Duration::from_millis(500),
            None,
        )
        .unwrap();
        assert_eq!(std::fs::read(dst.path().join("f.bin")).unwrap(), data);
        assert_eq!(got.retried, 4, "two chunks, each asked three times");
    }
}
