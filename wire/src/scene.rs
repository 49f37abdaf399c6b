//! Where the cars are, as ROS 2 tools draw it: `tf2_msgs/msg/TFMessage`
//! (`map` → `<car>` → `<car>/laser`, so a 3D panel places each scan) and
//! `visualization_msgs/msg/MarkerArray` (each car's footprint as a closed
//! LINE_STRIP and its name as TEXT_VIEW_FACING). Encode only: race logs
//! carry them (`/tf`, `/footprints`) and the viewer sends them to Foxglove;
//! Paddock never reads them back. The layouts are ROS 2
//! Humble's, field for field; the fields Paddock does not use (textures,
//! meshes, per-point colours) are written empty.

use crate::cdr::CdrWriter;
use crate::msgs::{Header, Time};

pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";
pub const MARKER_ARRAY: &str = "visualization_msgs/msg/MarkerArray";

/// `geometry_msgs/msg/TransformStamped`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Transform {
    pub header: Header,
    pub child_frame_id: String,
    pub translation: [f64; 3],
    /// x, y, z, w.
    pub rotation: [f64; 4],
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TfMessage {
    pub transforms: Vec<Transform>,
}

impl TfMessage {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(16 + 96 * self.transforms.len());
        w.u32(self.transforms.len() as u32);
        for t in &self.transforms {
            t.header.write(&mut w);
            w.string(&t.child_frame_id);
            for v in t.translation.iter().chain(&t.rotation) {
                w.f64(*v);
            }
        }
        w.finish()
    }
}

/// `visualization_msgs/msg/Marker` types Paddock draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MarkerType {
    LineStrip = 4,
    TextViewFacing = 9,
}

/// One `visualization_msgs/msg/Marker` (action ADD, no lifetime).
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    pub header: Header,
    pub ns: String,
    pub id: i32,
    pub kind: MarkerType,
    pub position: [f64; 3],
    /// x, y, z, w.
    pub orientation: [f64; 4],
    pub scale: [f64; 3],
    /// r, g, b, a in [0, 1].
    pub color: [f32; 4],
    pub points: Vec<[f64; 3]>,
    pub text: String,
}

/// `visualization_msgs/msg/MarkerArray`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MarkerArray {
    pub markers: Vec<Marker>,
}

impl MarkerArray {
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(64 + 400 * self.markers.len());
        w.u32(self.markers.len() as u32);
        for m in &self.markers {
            m.write(&mut w);
        }
        w.finish()
    }
}

impl Marker {
    fn write(&self, w: &mut CdrWriter) {
        const ADD: i32 = 0;
        self.header.write(w);
        w.string(&self.ns);
        w.i32(self.id);
        w.i32(self.kind as i32);
        w.i32(ADD);
        for v in self.position.iter().chain(&self.orientation) {
            w.f64(*v);
        }
        for v in &self.scale {
            w.f64(*v);
        }
        for v in &self.color {
            w.f32(*v);
        }
        // lifetime 0 (forever), frame_locked false
        w.i32(0);
        w.u32(0);
        w.u8(0);
        w.u32(self.points.len() as u32);
        for p in &self.points {
            for v in p {
                w.f64(*v);
            }
        }
        w.u32(0); // colors
        w.string(""); // texture_resource
        Header::default().write(w); // texture: header, format, data
        w.string("");
        w.u32(0);
        w.u32(0); // uv_coordinates
        w.string(&self.text);
        w.string(""); // mesh_resource
        w.string(""); // mesh_file: filename, data
        w.u32(0);
        w.u8(0); // mesh_use_embedded_materials
    }
}

/// A car where it is: what [`transforms`] and [`footprints`] draw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CarPlace<'a> {
    pub car: &'a str,
    /// The car's place in the race's order (its colour and marker ids).
    pub index: usize,
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    /// Outline (m).
    pub length: f64,
    pub width: f64,
}

/// The page's car colours, in race order.
const COLORS: [[f32; 3]; 8] = [
    [0.89, 0.10, 0.11],
    [0.22, 0.49, 0.72],
    [0.30, 0.69, 0.29],
    [0.60, 0.31, 0.64],
    [1.00, 0.50, 0.00],
    [0.65, 0.34, 0.16],
    [0.97, 0.51, 0.75],
    [0.40, 0.40, 0.40],
];

/// `map` → each car (its pose) → `<car>/laser` (`laser_offset` m ahead of
/// the car's origin, the LiDAR's mount).
pub fn transforms(cars: &[CarPlace], stamp: Time, laser_offset: f64) -> TfMessage {
    let header = |frame: &str| Header {
        stamp,
        frame_id: frame.to_string(),
    };
    let mut transforms = Vec::with_capacity(2 * cars.len());
    for c in cars {
        transforms.push(Transform {
            header: header("map"),
            child_frame_id: c.car.to_string(),
            translation: [c.x, c.y, 0.0],
            rotation: crate::msgs::Odometry::quaternion_from_yaw(c.yaw),
        });
        transforms.push(Transform {
            header: header(c.car),
            child_frame_id: format!("{}/laser", c.car),
            translation: [laser_offset, 0.0, 0.0],
            rotation: [0.0, 0.0, 0.0, 1.0],
        });
    }
    TfMessage { transforms }
}

/// Each car's outline (a closed LINE_STRIP, id 2i) and name (a
/// TEXT_VIEW_FACING, id 2i + 1), in frame `map`, in its colour.
pub fn footprints(cars: &[CarPlace], stamp: Time) -> MarkerArray {
    let mut markers = Vec::with_capacity(2 * cars.len());
    for c in cars {
        let [r, g, b] = COLORS[c.index % COLORS.len()];
        let (cos, sin) = (c.yaw.cos(), c.yaw.sin());
        let corner = |l: f64, w: f64| [c.x + l * cos - w * sin, c.y + l * sin + w * cos, 0.0];
        let (l, w) = (c.length / 2.0, c.width / 2.0);
        let header = Header {
            stamp,
            frame_id: "map".into(),
        };
        let id = 2 * c.index as i32;
        markers.push(Marker {
            header: header.clone(),
            ns: "footprint".into(),
            id,
            kind: MarkerType::LineStrip,
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
            scale: [0.04, 0.0, 0.0],
            color: [r, g, b, 1.0],
            points: vec![
                corner(l, w),
                corner(l, -w),
                corner(-l, -w),
                corner(-l, w),
                corner(l, w),
            ],
            text: String::new(),
        });
        markers.push(Marker {
            header,
            ns: "name".into(),
            id: id + 1,
            kind: MarkerType::TextViewFacing,
            position: [c.x, c.y, 0.5],
            orientation: [0.0, 0.0, 0.0, 1.0],
            scale: [0.0, 0.0, 0.3],
            color: [r, g, b, 1.0],
            points: Vec::new(),
            text: c.car.to_string(),
        });
    }
    MarkerArray { markers }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_transform_has_the_ros2_layout() {
        let tf = TfMessage {
            transforms: vec![Transform {
                header: Header {
                    frame_id: "map".into(),
                    ..Default::default()
                },
                child_frame_id: "car1".into(),
                translation: [1.0, 2.0, 0.0],
                rotation: [0.0, 0.0, 0.0, 1.0],
            }],
        };
        let b = tf.encode();
        // count 1, stamp, "map\0", "car1\0" (to byte 29 of the body),
        // padding to 32, then 7 f64; offsets below include the 4-byte header.
        assert_eq!(&b[4..8], &1u32.to_le_bytes());
        assert_eq!(&b[16..20], &4u32.to_le_bytes());
        assert_eq!(&b[24..28], &5u32.to_le_bytes());
        assert_eq!(&b[36..44], &1.0f64.to_le_bytes());
        assert_eq!(b.len(), 36 + 7 * 8);
    }
}
