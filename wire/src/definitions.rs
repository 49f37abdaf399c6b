//! The `ros2msg` text of each ROS 2 type Paddock writes, as MCAP schemas,
//! rosbag2 and Foxglove carry it: the type's own fields, then, after a line
//! of `=` and `MSG: <name>`, the fields of every type it uses, each once.

use crate::msgs::{ACKERMANN_DRIVE_STAMPED, LASER_SCAN, OCCUPANCY_GRID, ODOMETRY};
use crate::scene::{MARKER_ARRAY, TF_MESSAGE};

const SEP: &str =
    "================================================================================\n";

const HEADER_DEF: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const TIME_DEF: &str = "int32 sec\nuint32 nanosec\n";
const POSE_DEF: &str = "Point position\nQuaternion orientation\n";
const POINT_DEF: &str = "float64 x\nfloat64 y\nfloat64 z\n";
const QUATERNION_DEF: &str = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";

fn dep(name: &str, def: &str) -> String {
    format!("{SEP}MSG: {name}\n{def}")
}

/// The `ros2msg` schema text of a type: its definition followed by those of
/// every type it uses, as rosbag2 and Foxglove expect.
pub fn definition(type_name: &str) -> Option<String> {
    let header = || dep("std_msgs/Header", HEADER_DEF) + &dep("builtin_interfaces/Time", TIME_DEF);
    Some(match type_name {
        LASER_SCAN => format!(
            "std_msgs/Header header\nfloat32 angle_min\nfloat32 angle_max\nfloat32 angle_increment\nfloat32 time_increment\nfloat32 scan_time\nfloat32 range_min\nfloat32 range_max\nfloat32[] ranges\nfloat32[] intensities\n{}",
            header()
        ),
        ODOMETRY => format!(
            "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n{}{}{}{}{}{}{}{}",
            header(),
            dep("geometry_msgs/PoseWithCovariance", "Pose pose\nfloat64[36] covariance\n"),
            dep("geometry_msgs/Pose", POSE_DEF),
            dep("geometry_msgs/Point", POINT_DEF),
            dep("geometry_msgs/Quaternion", QUATERNION_DEF),
            dep("geometry_msgs/TwistWithCovariance", "Twist twist\nfloat64[36] covariance\n"),
            dep("geometry_msgs/Twist", "Vector3 linear\nVector3 angular\n"),
            dep("geometry_msgs/Vector3", POINT_DEF),
        ),
        ACKERMANN_DRIVE_STAMPED => format!(
            "std_msgs/Header header\nAckermannDrive drive\n{}{}",
            header(),
            dep(
                "ackermann_msgs/AckermannDrive",
                "float32 steering_angle\nfloat32 steering_angle_velocity\nfloat32 speed\nfloat32 acceleration\nfloat32 jerk\n"
            ),
        ),
        OCCUPANCY_GRID => format!(
            "std_msgs/Header header\nMapMetaData info\nint8[] data\n{}{}{}{}{}",
            header(),
            dep(
                "nav_msgs/MapMetaData",
                "builtin_interfaces/Time map_load_time\nfloat32 resolution\nuint32 width\nuint32 height\ngeometry_msgs/Pose origin\n"
            ),
            dep("geometry_msgs/Pose", POSE_DEF),
            dep("geometry_msgs/Point", POINT_DEF),
            dep("geometry_msgs/Quaternion", QUATERNION_DEF),
        ),
        TF_MESSAGE | MARKER_ARRAY => return scene_definition(type_name),
        _ => return None,
    })
}

/// The `ros2msg` text of [`TF_MESSAGE`] and [`MARKER_ARRAY`].
fn scene_definition(type_name: &str) -> Option<String> {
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
            let d = definition(t).unwrap();
            for used in ["std_msgs/Header", "builtin_interfaces/Time"] {
                assert!(d.contains(&format!("MSG: {used}\n")), "{t} lacks {used}");
            }
        }
        let d = definition(MARKER_ARRAY).unwrap();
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
}
