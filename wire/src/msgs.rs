//! The ROS 2 messages Paddock exchanges, with their full field layout, CDR
//! encoding and decoding (the `ros2msg` text that MCAP logs carry of them
//! is [`crate::definitions`]).

use crate::cdr::{CdrError, CdrReader, CdrWriter};

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, PartialOrd, Ord)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// The stamp of tick `tick` of a clock stepping `dt_ns` nanoseconds:
    /// integer arithmetic, so a stamp is exactly reproducible and echoable.
    pub fn from_tick(tick: u64, dt_ns: u64) -> Self {
        let ns = tick * dt_ns;
        Self {
            sec: (ns / 1_000_000_000) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }
    pub fn from_secs(t: f64) -> Self {
        let ns = (t * 1e9).round().max(0.0) as u64;
        Self {
            sec: (ns / 1_000_000_000) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }
    pub fn as_secs(&self) -> f64 {
        self.sec as f64 + self.nanosec as f64 * 1e-9
    }
    pub fn as_nanos(&self) -> u64 {
        self.sec.max(0) as u64 * 1_000_000_000 + self.nanosec as u64
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl Header {
    /// The stamp of a message's CDR bytes whose first field is its header
    /// (every message Paddock exchanges), without decoding the rest.
    pub fn stamp_of(cdr: &[u8]) -> Result<Time, CdrError> {
        let mut r = CdrReader::new(cdr)?;
        Ok(Time {
            sec: r.i32()?,
            nanosec: r.u32()?,
        })
    }

    pub(crate) fn write(&self, w: &mut CdrWriter) {
        w.i32(self.stamp.sec);
        w.u32(self.stamp.nanosec);
        w.string(&self.frame_id);
    }
    fn read(r: &mut CdrReader) -> Result<Self, CdrError> {
        let sec = r.i32()?;
        let nanosec = r.u32()?;
        Ok(Self {
            stamp: Time { sec, nanosec },
            frame_id: r.string()?,
        })
    }
}

/// `sensor_msgs/msg/LaserScan`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LaserScan {
    pub header: Header,
    pub angle_min: f32,
    pub angle_max: f32,
    pub angle_increment: f32,
    pub time_increment: f32,
    pub scan_time: f32,
    pub range_min: f32,
    pub range_max: f32,
    pub ranges: Vec<f32>,
    pub intensities: Vec<f32>,
}

impl LaserScan {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(64 + 4 * (self.ranges.len() + self.intensities.len()));
        self.header.write(&mut w);
        for v in [
            self.angle_min,
            self.angle_max,
            self.angle_increment,
            self.time_increment,
            self.scan_time,
            self.range_min,
            self.range_max,
        ] {
            w.f32(v);
        }
        w.f32_seq(&self.ranges);
        w.f32_seq(&self.intensities);
        w.finish()
    }
    pub fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(bytes)?;
        Ok(Self {
            header: Header::read(&mut r)?,
            angle_min: r.f32()?,
            angle_max: r.f32()?,
            angle_increment: r.f32()?,
            time_increment: r.f32()?,
            scan_time: r.f32()?,
            range_min: r.f32()?,
            range_max: r.f32()?,
            ranges: r.f32_seq()?,
            intensities: r.f32_seq()?,
        })
    }
}

/// `nav_msgs/msg/Odometry` (pose with covariance, twist with covariance).
#[derive(Debug, Clone, PartialEq)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    /// position x, y, z
    pub position: [f64; 3],
    /// orientation quaternion x, y, z, w
    pub orientation: [f64; 4],
    pub pose_covariance: [f64; 36],
    /// linear x, y, z (body frame)
    pub linear: [f64; 3],
    /// angular x, y, z
    pub angular: [f64; 3],
    pub twist_covariance: [f64; 36],
}

impl Default for Odometry {
    fn default() -> Self {
        Self {
            header: Header::default(),
            child_frame_id: String::new(),
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
            pose_covariance: [0.0; 36],
            linear: [0.0; 3],
            angular: [0.0; 3],
            twist_covariance: [0.0; 36],
        }
    }
}

impl Odometry {
    /// Yaw of the orientation quaternion.
    pub fn yaw(&self) -> f64 {
        let [x, y, z, w] = self.orientation;
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }
    /// A planar orientation quaternion.
    pub fn quaternion_from_yaw(yaw: f64) -> [f64; 4] {
        [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()]
    }
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(720);
        self.header.write(&mut w);
        w.string(&self.child_frame_id);
        for v in self
            .position
            .iter()
            .chain(&self.orientation)
            .chain(&self.pose_covariance)
        {
            w.f64(*v);
        }
        for v in self
            .linear
            .iter()
            .chain(&self.angular)
            .chain(&self.twist_covariance)
        {
            w.f64(*v);
        }
        w.finish()
    }
    pub fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(bytes)?;
        let header = Header::read(&mut r)?;
        let child_frame_id = r.string()?;
        let mut o = Self {
            header,
            child_frame_id,
            ..Self::default()
        };
        for v in o
            .position
            .iter_mut()
            .chain(o.orientation.iter_mut())
            .chain(o.pose_covariance.iter_mut())
        {
            *v = r.f64()?;
        }
        for v in o
            .linear
            .iter_mut()
            .chain(o.angular.iter_mut())
            .chain(o.twist_covariance.iter_mut())
        {
            *v = r.f64()?;
        }
        Ok(o)
    }
}

/// A drive command: steering angle (rad, left positive) and speed (m/s).
/// What a policy decides, what an agent sends (as an
/// [`AckermannDriveStamped`]) and what the arena applies.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Drive {
    pub steer: f64,
    pub speed: f64,
}

impl Drive {
    pub fn is_finite(&self) -> bool {
        self.steer.is_finite() && self.speed.is_finite()
    }
}

/// `ackermann_msgs/msg/AckermannDriveStamped`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct AckermannDriveStamped {
    pub header: Header,
    pub steering_angle: f32,
    pub steering_angle_velocity: f32,
    pub speed: f32,
    pub acceleration: f32,
    pub jerk: f32,
}

impl AckermannDriveStamped {
    /// The message carrying `drive`, stamped `stamp`, from frame `frame_id`.
    pub fn new(stamp: Time, frame_id: &str, drive: Drive) -> Self {
        Self {
            header: Header {
                stamp,
                frame_id: frame_id.to_string(),
            },
            steering_angle: drive.steer as f32,
            speed: drive.speed as f32,
            ..Default::default()
        }
    }
    /// The steering and speed it carries.
    pub fn drive(&self) -> Drive {
        Drive {
            steer: self.steering_angle as f64,
            speed: self.speed as f64,
        }
    }
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(48);
        self.header.write(&mut w);
        for v in [
            self.steering_angle,
            self.steering_angle_velocity,
            self.speed,
            self.acceleration,
            self.jerk,
        ] {
            w.f32(v);
        }
        w.finish()
    }
    pub fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(bytes)?;
        Ok(Self {
            header: Header::read(&mut r)?,
            steering_angle: r.f32()?,
            steering_angle_velocity: r.f32()?,
            speed: r.f32()?,
            acceleration: r.f32()?,
            jerk: r.f32()?,
        })
    }
}

/// `nav_msgs/msg/OccupancyGrid`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct OccupancyGrid {
    pub header: Header,
    pub map_load_time: Time,
    pub resolution: f32,
    pub width: u32,
    pub height: u32,
    pub origin_position: [f64; 3],
    pub origin_orientation: [f64; 4],
    /// Row-major from the origin (row 0 at the bottom); 100 wall, 0 free.
    pub data: Vec<i8>,
}

impl OccupancyGrid {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(96 + self.data.len());
        self.header.write(&mut w);
        w.i32(self.map_load_time.sec);
        w.u32(self.map_load_time.nanosec);
        w.f32(self.resolution);
        w.u32(self.width);
        w.u32(self.height);
        for v in self.origin_position.iter().chain(&self.origin_orientation) {
            w.f64(*v);
        }
        w.i8_seq(&self.data);
        w.finish()
    }
    pub fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(bytes)?;
        let header = Header::read(&mut r)?;
        let map_load_time = Time {
            sec: r.i32()?,
            nanosec: r.u32()?,
        };
        let mut g = Self {
            header,
            map_load_time,
            resolution: r.f32()?,
            width: r.u32()?,
            height: r.u32()?,
            ..Self::default()
        };
        for v in g
            .origin_position
            .iter_mut()
            .chain(g.origin_orientation.iter_mut())
        {
            *v = r.f64()?;
        }
        g.data = r.i8_seq()?;
        Ok(g)
    }
}

/// ROS 2 type names.
pub const LASER_SCAN: &str = "sensor_msgs/msg/LaserScan";
pub const ODOMETRY: &str = "nav_msgs/msg/Odometry";
pub const ACKERMANN_DRIVE_STAMPED: &str = "ackermann_msgs/msg/AckermannDriveStamped";
pub const OCCUPANCY_GRID: &str = "nav_msgs/msg/OccupancyGrid";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn laser_scan_round_trips_and_has_ros2_layout() {
        let s = LaserScan {
            header: Header {
                stamp: Time { sec: 3, nanosec: 5 },
                frame_id: "ego".into(),
            },
            angle_min: -2.35,
            angle_max: 2.35,
            angle_increment: 0.01,
            range_max: 30.0,
            ranges: vec![1.0, 2.0, 3.5],
            ..Default::default()
        };
        let b = s.encode();
        assert_eq!(&b[..4], &[0, 1, 0, 0]);
        // stamp, then frame_id length 4 ("ego\0"), then angle_min at offset 16.
        assert_eq!(&b[4..8], &3i32.to_le_bytes());
        assert_eq!(&b[12..16], &4u32.to_le_bytes());
        assert_eq!(&b[16..20], b"ego\0");
        assert_eq!(&b[20..24], &(-2.35f32).to_le_bytes());
        assert_eq!(LaserScan::decode(&b).unwrap(), s);
    }

    #[test]
    fn odometry_and_drive_round_trip() {
        let o = Odometry {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "map".into(),
            },
            child_frame_id: "car1".into(),
            position: [1.0, 2.0, 0.0],
            orientation: Odometry::quaternion_from_yaw(0.7),
            linear: [3.0, 0.1, 0.0],
            angular: [0.0, 0.0, 0.2],
            ..Default::default()
        };
        let d = Odometry::decode(&o.encode()).unwrap();
        assert_eq!(d, o);
        assert!((d.yaw() - 0.7).abs() < 1e-12);
        let a = AckermannDriveStamped {
            header: o.header.clone(),
            steering_angle: 0.1,
            speed: 4.0,
            ..Default::default()
        };
        assert_eq!(AckermannDriveStamped::decode(&a.encode()).unwrap(), a);
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        for bytes in [
            &b""[..],
            b"\x00\x01\x00\x00",
            b"\x01\x00\x00\x00abcd",
            &[0, 1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 255, 255, 255, 255],
        ] {
            assert!(AckermannDriveStamped::decode(bytes).is_err());
            assert!(LaserScan::decode(bytes).is_err());
            assert!(Odometry::decode(bytes).is_err());
        }
        assert!(Header::stamp_of(b"\x00\x01\x00\x00\x01").is_err());
    }

    #[test]
    fn a_stamp_is_read_without_decoding_the_message() {
        let stamp = Time::from_tick(1234, 10_000_000);
        let o = Odometry {
            header: Header {
                stamp,
                frame_id: "map".into(),
            },
            ..Default::default()
        };
        assert_eq!(Header::stamp_of(&o.encode()).unwrap(), stamp);
    }
}
