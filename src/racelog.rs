//! `race.mcap`: every scan, odom and drive on ros2msg/cdr channels carrying
//! the full message definitions, the map once as nav_msgs/msg/OccupancyGrid,
//! status and events as JSON channels. Chunked, zstd-compressed, and a chunk
//! is closed at least every `FLUSH_EVERY` so a killed arena leaves a file
//! readable up to its last chunk.

use anyhow::{Context, Result};
use arena::Track;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::time::{Duration, Instant};
use wire::msgs;

const FLUSH_EVERY: Duration = Duration::from_secs(1);

pub struct RaceLog {
    /// None: logging is off and every write is a no-op.
    writer: Option<mcap::Writer<BufWriter<File>>>,
    channels: HashMap<String, u16>,
    schemas: HashMap<&'static str, u16>,
    sequence: u32,
    last_flush: Instant,
}

impl RaceLog {
    pub fn create(path: &Path, enabled: bool) -> Result<Self> {
        let writer = if enabled {
            let file =
                File::create(path).with_context(|| format!("{}: cannot create", path.display()))?;
            let opts = mcap::WriteOptions::new()
                .compression(Some(mcap::Compression::Zstd))
                .chunk_size(Some(1 << 20))
                .profile("ros2");
            Some(mcap::Writer::with_options(BufWriter::new(file), opts)?)
        } else {
            None
        };
        Ok(Self {
            writer,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            sequence: 0,
            last_flush: Instant::now(),
        })
    }

    /// Writes one message at sim time `t_ns` (log and publish time).
    pub fn write(
        &mut self,
        topic: &str,
        type_name: &'static str,
        t_ns: u64,
        data: &[u8],
    ) -> Result<()> {
        let Some(writer) = self.writer.as_mut() else {
            return Ok(());
        };
        let channel_id = match self.channels.get(topic) {
            Some(&id) => id,
            None => {
                let id = if type_name == "json" {
                    writer.add_channel(0, topic, "json", &BTreeMap::new())?
                } else {
                    let schema = match self.schemas.get(type_name) {
                        Some(&s) => s,
                        None => {
                            let def = msgs::definition(type_name).expect("known type");
                            let s = writer.add_schema(type_name, "ros2msg", def.as_bytes())?;
                            self.schemas.insert(type_name, s);
                            s
                        }
                    };
                    writer.add_channel(schema, topic, "cdr", &BTreeMap::new())?
                };
                self.channels.insert(topic.to_string(), id);
                id
            }
        };
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: t_ns,
            publish_time: t_ns,
        };
        writer.write_to_known_channel(&header, data)?;
        if self.last_flush.elapsed() >= FLUSH_EVERY {
            writer.flush()?;
            self.last_flush = Instant::now();
        }
        Ok(())
    }

    /// The track's map, once, on `/map`.
    pub fn write_map(&mut self, track: &Track) -> Result<()> {
        let info = track.map.info;
        let grid = msgs::OccupancyGrid {
            header: wire::Header {
                stamp: Default::default(),
                frame_id: "map".into(),
            },
            map_load_time: Default::default(),
            resolution: info.resolution as f32,
            width: info.width as u32,
            height: info.height as u32,
            origin_position: [info.origin[0], info.origin[1], 0.0],
            origin_orientation: wire::Odometry::quaternion_from_yaw(info.origin[2]),
            data: track
                .map
                .walls()
                .iter()
                .map(|&w| if w { 100 } else { 0 })
                .collect(),
        };
        self.write("/map", msgs::OCCUPANCY_GRID, 0, &grid.encode())
    }

    pub fn finish(mut self) -> Result<()> {
        if let Some(w) = self.writer.as_mut() {
            w.finish()?;
        }
        Ok(())
    }
}
