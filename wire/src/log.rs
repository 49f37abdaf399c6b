//! MCAP files, written and read one way for race logs, `paddock collect`
//! output and the trainer's dataset shards.
//!
//! Writing: zstd chunks, the `ros2` profile, one schema per message type
//! (`ros2msg` text from [`crate::definitions::definition`], or JSON channels with no
//! schema), one channel per topic, message log and publish time the sim
//! time. With `flush_every` set, a chunk is closed at least that often so a
//! killed writer leaves a file readable up to its last closed chunk.
//!
//! Reading: [`messages`] checks the magic and reads up to a missing end, so
//! a file cut short by a kill yields what it holds.

use anyhow::{Context, Result};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// What a channel's messages are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Schema<'a> {
    /// UTF-8 JSON, no schema.
    Json,
    /// CDR of a ROS 2 message type with this `ros2msg` definition.
    Ros2 { name: &'a str, definition: &'a str },
}

impl<'a> Schema<'a> {
    /// A ROS 2 type Paddock knows ([`crate::definitions::definition`]).
    pub fn ros2(name: &'a str) -> Schema<'a> {
        Schema::Ros2 {
            name,
            definition: "",
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub struct WriterOptions {
    /// Uncompressed bytes after which a chunk is closed.
    pub chunk_size: u64,
    /// Close a chunk at least this often (None: only when full or flushed).
    pub flush_every: Option<Duration>,
    /// The file's write buffer.
    pub buffer: usize,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            chunk_size: 1 << 20,
            flush_every: Some(Duration::from_secs(1)),
            buffer: 1 << 16,
        }
    }
}

/// An MCAP file being written.
pub struct McapWriter {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, u16>,
    sequence: u32,
    flush_every: Option<Duration>,
    last_flush: Instant,
}

impl McapWriter {
    pub fn create(path: &Path, options: WriterOptions) -> Result<Self> {
        let file =
            File::create(path).with_context(|| format!("{}: cannot create", path.display()))?;
        // Chunks are built in memory and written whole: a killed writer
        // leaves complete chunks only, which `repair` turns into a whole file.
        let opts = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(options.chunk_size))
            .disable_seeking(true)
            .profile("ros2");
        let writer =
            mcap::Writer::with_options(BufWriter::with_capacity(options.buffer, file), opts)
                .with_context(|| format!("{}: cannot start the MCAP file", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequence: 0,
            flush_every: options.flush_every,
            last_flush: Instant::now(),
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn channel(&mut self, topic: &str, schema: Schema) -> Result<u16> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let id = match schema {
            Schema::Json => self
                .writer
                .add_channel(0, topic, "json", &BTreeMap::new())?,
            Schema::Ros2 { name, definition } => {
                let schema_id = match self.schemas.get(name) {
                    Some(&s) => s,
                    None => {
                        let known;
                        let def = if definition.is_empty() {
                            known = crate::definitions::definition(name)
                                .with_context(|| format!("no ros2msg definition of {name}"))?;
                            known.as_str()
                        } else {
                            definition
                        };
                        let s = self.writer.add_schema(name, "ros2msg", def.as_bytes())?;
                        self.schemas.insert(name.to_string(), s);
                        s
                    }
                };
                self.writer
                    .add_channel(schema_id, topic, "cdr", &BTreeMap::new())?
            }
        };
        self.channels.insert(topic.to_string(), id);
        Ok(id)
    }

    /// Writes one message at `t_ns` (its log and publish time).
    pub fn write(&mut self, topic: &str, schema: Schema, t_ns: u64, data: &[u8]) -> Result<()> {
        let channel_id = self.channel(topic, schema)?;
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: t_ns,
            publish_time: t_ns,
        };
        self.writer.write_to_known_channel(&header, data)?;
        if self
            .flush_every
            .is_some_and(|every| self.last_flush.elapsed() >= every)
        {
            self.flush()?;
        }
        Ok(())
    }

    /// Closes the current chunk and writes it to the file.
    pub fn flush(&mut self) -> Result<()> {
        self.writer
            .flush()
            .with_context(|| format!("{}: cannot write", self.path.display()))?;
        self.last_flush = Instant::now();
        Ok(())
    }

    /// Writes the summary and the end magic.
    pub fn finish(mut self) -> Result<()> {
        self.writer
            .finish()
            .with_context(|| format!("{}: cannot finish", self.path.display()))?;
        Ok(())
    }
}

/// The messages of an MCAP file's bytes, read up to a missing end (a killed
/// writer); an error naming the file if it is not MCAP.
pub fn messages<'a>(path: &Path, bytes: &'a [u8]) -> Result<mcap::MessageStream<'a>> {
    anyhow::ensure!(
        bytes.starts_with(mcap::MAGIC),
        "{}: not an MCAP file (no MCAP magic at the start)",
        path.display()
    );
    let opts = enumset::enum_set!(mcap::read::Options::IgnoreEndMagic);
    mcap::MessageStream::new_with_options(bytes, opts)
        .with_context(|| format!("{}: not an MCAP file", path.display()))
}

/// A file's bytes, for [`messages`].
pub fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))
}

/// Whether bytes start as an MCAP file does (its magic and more).
pub fn is_mcap(bytes: &[u8]) -> bool {
    bytes.len() > mcap::MAGIC.len() && bytes.starts_with(mcap::MAGIC)
}

/// Whether MCAP bytes end as a finished file does (summary, footer, magic).
pub fn is_finished(bytes: &[u8]) -> bool {
    bytes.len() > 2 * mcap::MAGIC.len()
        && bytes.starts_with(mcap::MAGIC)
        && bytes.ends_with(mcap::MAGIC)
}

/// What [`repair`] did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Repaired {
    pub messages: u64,
    pub bytes_in: u64,
    pub bytes_out: u64,
    /// Why the reading stopped early (None: the file read to its end).
    pub cut: Option<String>,
}

/// Rewrites an MCAP file that a killed writer left without its end (or cut
/// short) as a finished one: every message up to the first damaged record,
/// with its schema and channel, then the summary, footer and magic, so that
/// every standard reader opens it. Written beside, then renamed over `path`.
pub fn repair(path: &Path) -> Result<Repaired> {
    let tmp = path.with_extension("mcap.repairing");
    let r = rewrite(path, &tmp);
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r
}

fn rewrite(path: &Path, tmp: &Path) -> Result<Repaired> {
    let bytes = read(path)?;
    let mut out = McapWriter::create(
        tmp,
        WriterOptions {
            flush_every: None,
            ..WriterOptions::default()
        },
    )?;
    let mut r = Repaired {
        bytes_in: bytes.len() as u64,
        ..Repaired::default()
    };
    for m in messages(path, &bytes)? {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                r.cut = Some(e.to_string());
                break;
            }
        };
        let schema = match (&m.channel.schema, m.channel.message_encoding.as_str()) {
            (_, "json") => Schema::Json,
            (Some(s), _) if s.encoding == "ros2msg" => Schema::Ros2 {
                name: &s.name,
                definition: std::str::from_utf8(&s.data).unwrap_or(""),
            },
            _ => continue,
        };
        out.write(&m.channel.topic, schema, m.log_time, &m.data)?;
        r.messages += 1;
    }
    out.finish()?;
    std::fs::rename(tmp, path).with_context(|| {
        format!(
            "{}: cannot replace it with the repaired file",
            path.display()
        )
    })?;
    r.bytes_out = std::fs::metadata(path)?.len();
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn what_is_written_reads_back_even_without_the_end() {
        let dir = std::env::temp_dir().join(format!("wire-log-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.mcap");
        let mut w = McapWriter::create(&path, WriterOptions::default()).unwrap();
        let drive = crate::AckermannDriveStamped::default().encode();
        w.write(
            "/car1/drive",
            Schema::ros2(crate::msgs::ACKERMANN_DRIVE_STAMPED),
            5,
            &drive,
        )
        .unwrap();
        w.write("/events", Schema::Json, 6, b"{}").unwrap();
        w.flush().unwrap();
        // As if killed: the file holds the flushed chunk and no summary.
        std::mem::forget(w);
        let bytes = read(&path).unwrap();
        let got: Vec<_> = messages(&path, &bytes)
            .unwrap()
            .map_while(|m| m.ok())
            .map(|m| (m.channel.topic.clone(), m.log_time))
            .collect();
        assert_eq!(
            got,
            vec![("/car1/drive".to_string(), 5), ("/events".to_string(), 6)]
        );
        let e = messages(&path, b"not mcap").err().unwrap().to_string();
        assert!(e.contains("not an MCAP file"), "{e}");
        // Repaired: the same messages, and now a finished file.
        assert!(!is_finished(&bytes));
        let r = repair(&path).unwrap();
        assert_eq!((r.messages, r.cut.as_deref()), (2, None));
        let fixed = read(&path).unwrap();
        assert!(is_finished(&fixed));
        let summary = mcap::Summary::read(&fixed).unwrap().expect("a summary");
        assert_eq!(summary.stats.map(|s| s.message_count), Some(2));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
