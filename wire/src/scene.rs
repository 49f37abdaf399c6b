//! Where the cars are, as ROS 2 tools draw it: `tf2_msgs/msg/TFMessage`
//! (`map` → `<car>` → `<car>/laser`, so a 3D panel places each scan) and
//! `visualization_msgs/msg/MarkerArray` (each car's footprint as a closed
//! LINE_STRIP and its name as TEXT_VIEW_FACING). Encode only: race logs
//! carry them (`/tf`, `/footprints`) and the viewer sends them to Foxglove;
//! Paddock never reads them back. The layouts are ROS 2
//! Humble's, field for field; the fields Paddock does not use (textures,
//! meshes, per-point colours) are written empty.

use crate::cdr::CdrWriter;
use crate::msgs::{dep, Header, Time, HEADER_DEF, POINT_DEF, POSE_DEF, QUATERNION_DEF, TIME_DEF};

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

/// The `ros2msg` text of [`TF_MESSAGE`] and [`MARKER_ARRAY`].
pub(crate) fn definition(type_name: &str) -> Option<String> {
    let header = || dep("std_msgs/Header", HEADER_DEF) + &dep("builtin_interfaces/Time", TIME_DEF);
    Some(match type_name {
        TF_MESSAGE => format!(
            "geometry_msgs/TransformStamped[] transforms\n{}{}{}{}{}",
            dep(
                "geometry_msgs/TransformStamped",
                "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"
            ),
            header(),
            dep(
                "geometry_msgs/Transform",
                "Vector3 translation\nQuaternion rotation\n"
            ),
            dep("geometry_msgs/Vector3", POINT_DEF),
            dep("geometry_msgs/Quaternion", QUATERNION_DEF),
        ),
        MARKER_ARRAY => format!(
            "Marker[] markers\n{}{}{}{}{}{}{}{}{}{}{}",
            dep("visualization_msgs/Marker", MARKER_DEF),
            header(),
            dep("geometry_msgs/Pose", POSE_DEF),
            dep("geometry_msgs/Point", POINT_DEF),
            dep("geometry_msgs/Quaternion", QUATERNION_DEF),
            dep("geometry_msgs/Vector3", POINT_DEF),
            dep(
                "std_msgs/ColorRGBA",
                "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n"
            ),
            dep("builtin_interfaces/Duration", TIME_DEF),
            dep(
                "sensor_msgs/CompressedImage",
                "std_msgs/Header header\nstring format\nuint8[] data\n"
            ),
            dep("visualization_msgs/UVCoordinate", "float32 u\nfloat32 v\n"),
            dep(
                "visualization_msgs/MeshFile",
                "string filename\nuint8[] data\n"
            ),
        ),
        _ => return None,
    })
}

const MARKER_DEF: &str = "int32 ARROW=0
int32 CUBE=1
int32 SPHERE=2
int32 CYLINDER=3
int32 LINE_STRIP=4
int32 LINE_LIST=5
int32 CUBE_LIST=6
int32 SPHERE_LIST=7
int32 POINTS=8
int32 TEXT_VIEW_FACING=9
int32 MESH_RESOURCE=10
int32 TRIANGLE_LIST=11
int32 ADD=0
int32 MODIFY=0
int32 DELETE=2
int32 DELETEALL=3
std_msgs/Header header
string ns
int32 id
int32 type
int32 action
geometry_msgs/Pose pose
geometry_msgs/Vector3 scale
std_msgs/ColorRGBA color
builtin_interfaces/Duration lifetime
bool frame_locked
geometry_msgs/Point[] points
std_msgs/ColorRGBA[] colors
string texture_resource
sensor_msgs/CompressedImage texture
UVCoordinate[] uv_coordinates
string text
string mesh_resource
MeshFile mesh_file
bool mesh_use_embedded_materials
";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn definitions_name_every_type_they_use() {
        for t in [TF_MESSAGE, MARKER_ARRAY] {
            let d = crate::msgs::definition(t).unwrap();
            for used in ["std_msgs/Header", "builtin_interfaces/Time"] {
                assert!(d.contains(&format!("MSG: {used}\n")), "{t} lacks {used}");
            }
        }
        let d = crate::msgs::definition(MARKER_ARRAY).unwrap();
        for used in [
            "visualization_msgs/Marker",
            "std_msgs/ColorRGBA",
            "builtin_interfaces/Duration",
            "sensor_msgs/CompressedImage",
            "visualization_msgs/UVCoordinate",
            "visualization_msgs/MeshFile",
        ] {
            assert!(
                d.contains(&format!("MSG: {used}\n")),
                "MarkerArray lacks {used}"
            );
        }
    }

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
