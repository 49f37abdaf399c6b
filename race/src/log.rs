//! `race.mcap`: scans and odometry (at the rates of the race's `[log]`,
//! every tick with `full`) and every drive on ros2msg/cdr channels
//! (`/<car>/scan`, `/<car>/odom`, `/<car>/drive`) carrying the full message
//! definitions, the map once as `nav_msgs/msg/OccupancyGrid` on `/map`,
//! each car's `/tf` and `/footprints` at 10 Hz (so a Foxglove 3D panel
//! places the scans and outlines the cars),
//! status and events as JSON on `/status` and `/events`. Chunked, zstd,
//! and a chunk is closed at least every second so a killed arena leaves a
//! file readable up to its last chunk (see [`wire::log`]).

use anyhow::Result;
use arena::Track;
use std::path::Path;
use wire::json::RaceEvent;
use wire::keys::topic;
use wire::log::{McapWriter, Schema, WriterOptions};
use wire::{msgs, scene};

/// A race log being written, or none (every write a no-op).
pub struct RaceLog {
    writer: Option<McapWriter>,
}

impl RaceLog {
    pub fn create(path: &Path) -> Result<Self> {
        Ok(Self {
            writer: Some(McapWriter::create(path, WriterOptions::default())?),
        })
    }

    /// No log (benchmarks time the loop alone).
    pub fn off() -> Self {
        Self { writer: None }
    }

    fn write(&mut self, topic: &str, schema: Schema, t_ns: u64, data: &[u8]) -> Result<()> {
        match self.writer.as_mut() {
            Some(w) => w.write(topic, schema, t_ns, data),
            None => Ok(()),
        }
    }

    pub fn odom(&mut self, car: &str, t_ns: u64, cdr: &[u8]) -> Result<()> {
        self.write(&topic::odom(car), Schema::ros2(msgs::ODOMETRY), t_ns, cdr)
    }

    pub fn scan(&mut self, car: &str, t_ns: u64, cdr: &[u8]) -> Result<()> {
        self.write(&topic::scan(car), Schema::ros2(msgs::LASER_SCAN), t_ns, cdr)
    }

    pub fn drive(&mut self, car: &str, t_ns: u64, cdr: &[u8]) -> Result<()> {
        let schema = Schema::ros2(msgs::ACKERMANN_DRIVE_STAMPED);
        self.write(&topic::drive(car), schema, t_ns, cdr)
    }

    /// Where a car is, for 3D panels: its `/tf` (`map` → car → `<car>/laser`)
    /// and its outline and name on `/footprints`, one car per message.
    pub fn place(
        &mut self,
        stamp: wire::Time,
        car: &scene::CarPlace,
        laser_offset: f64,
    ) -> Result<()> {
        if self.writer.is_none() {
            return Ok(());
        }
        let t_ns = stamp.as_nanos();
        let cars = std::slice::from_ref(car);
        let tf = scene::transforms(cars, stamp, laser_offset).encode();
        self.write(topic::TF, Schema::ros2(scene::TF_MESSAGE), t_ns, &tf)?;
        let marks = scene::footprints(cars, stamp).encode();
        self.write(
            topic::FOOTPRINTS,
            Schema::ros2(scene::MARKER_ARRAY),
            t_ns,
            &marks,
        )
    }

    /// A status sample's JSON.
    pub fn status(&mut self, t_ns: u64, json: &[u8]) -> Result<()> {
        self.write(topic::STATUS, Schema::Json, t_ns, json)
    }

    /// An event's JSON.
    pub fn event(&mut self, t_ns: u64, json: &[u8]) -> Result<()> {
        self.write(topic::EVENTS, Schema::Json, t_ns, json)
    }

    /// The track's map, once, on `/map`.
    pub fn map(&mut self, track: &Track) -> Result<()> {
        if self.writer.is_none() {
            return Ok(());
        }
        let grid = occupancy_grid(track);
        let schema = Schema::ros2(msgs::OCCUPANCY_GRID);
        self.write(topic::MAP, schema, 0, &grid.encode())
    }

    pub fn finish(self) -> Result<()> {
        match self.writer {
            Some(w) => w.finish(),
            None => Ok(()),
        }
    }
}

/// The track's walls as a ROS occupancy grid (100 wall, 0 free).
pub fn occupancy_grid(track: &Track) -> msgs::OccupancyGrid {
    let info = track.map.info;
    msgs::OccupancyGrid {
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
    }
}

/// Points in the plane (m).
pub type Points = Vec<(f64, f64)>;

/// A car's driven line (every `every`-th odometry) and where it collided,
/// read from a race log.
pub fn driven_line(path: &Path, car: &str, every: usize) -> Result<(Points, Points)> {
    let bytes = wire::log::read(path)?;
    let odom_topic = topic::odom(car);
    let (mut line, mut hits) = (Vec::new(), Vec::new());
    let mut k = 0usize;
    for m in wire::log::messages(path, &bytes)? {
        let Ok(m) = m else { break };
        if m.channel.topic == odom_topic {
            if k.is_multiple_of(every.max(1)) {
                if let Ok(o) = wire::Odometry::decode(&m.data) {
                    line.push((o.position[0], o.position[1]));
                }
            }
            k += 1;
        } else if m.channel.topic == topic::EVENTS {
            if let Ok(RaceEvent::Collision { car: c, x, y, .. }) =
                serde_json::from_slice::<RaceEvent>(&m.data)
            {
                if c == car {
                    hits.push((x, y));
                }
            }
        }
    }
    Ok((line, hits))
}
