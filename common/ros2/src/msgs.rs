//! The ROS 2 Jazzy messages the bridge speaks, field for field in their `.msg` order (CDR
//! has no field names: the order is the format). Positions in metres, in the frame the
//! header's `frame_id` names.

use serde::{Deserialize, Serialize};

/// A ROS 2 message type: its names and its type hash in Jazzy.
pub trait RosMessage: Serialize + for<'de> Deserialize<'de> {
    /// `package/msg/Name`.
    const TYPE: &'static str;
    /// The DDS-style name rmw_zenoh puts in key expressions (`package::msg::dds_::Name_`).
    const DDS_TYPE: &'static str;
    /// The type hash (REP-2011, `RIHS01_` + 64 hex digits) of the Jazzy definition: a key
    /// expression with another hash reaches no ROS 2 node.
    const TYPE_HASH: &'static str;
}

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds, in [0, 10⁹).
    pub nanosec: u32,
}

impl Time {
    /// The time `t_s` seconds after the clock's zero (negative and non-finite times are
    /// 0; beyond `i32::MAX` s, the largest).
    pub fn from_secs(t_s: f64) -> Self {
        if !(t_s.is_finite() && t_s > 0.0) {
            return Self::default();
        }
        let sec = t_s.floor().min(f64::from(i32::MAX));
        let nanosec = ((t_s - sec) * 1e9).round().clamp(0.0, 999_999_999.0) as u32;
        Self { sec: sec as i32, nanosec }
    }
}

/// `builtin_interfaces/msg/Duration`.
pub type Duration = Time;

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// When the data holds.
    pub stamp: Time,
    /// The frame its positions are in.
    pub frame_id: String,
}

/// `geometry_msgs/msg/Point` (m).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// x (m).
    pub x: f64,
    /// y (m).
    pub y: f64,
    /// z (m).
    pub z: f64,
}

/// `geometry_msgs/msg/Vector3`.
pub type Vector3 = Point;

/// `geometry_msgs/msg/Quaternion`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Default for Quaternion {
    /// No rotation.
    fn default() -> Self {
        Self { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Where (m).
    pub position: Point,
    /// Which way.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Time and frame.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}

/// `nav_msgs/msg/Path`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Path {
    /// Time and frame of the path.
    pub header: Header,
    /// The poses, each stamped with when it is reached.
    pub poses: Vec<PoseStamped>,
}

/// `std_msgs/msg/ColorRGBA`, each channel in [0, 1].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ColorRgba {
    /// Red.
    pub r: f32,
    /// Green.
    pub g: f32,
    /// Blue.
    pub b: f32,
    /// Opacity.
    pub a: f32,
}

/// `sensor_msgs/msg/CompressedImage` (a marker's texture; empty here).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Time and frame.
    pub header: Header,
    /// `jpeg`, `png`, ...
    pub format: String,
    /// The encoded image.
    pub data: Vec<u8>,
}

/// `visualization_msgs/msg/UVCoordinate`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UvCoordinate {
    /// u.
    pub u: f32,
    /// v.
    pub v: f32,
}

/// `visualization_msgs/msg/MeshFile` (a marker's embedded mesh; empty here).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MeshFile {
    /// The file's name.
    pub filename: String,
    /// Its bytes.
    pub data: Vec<u8>,
}

/// `visualization_msgs/msg/Marker` (Jazzy: with texture and mesh file fields).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    /// Time and frame.
    pub header: Header,
    /// Namespace: with `id`, what identifies the marker.
    pub ns: String,
    /// Id within the namespace.
    pub id: i32,
    /// Shape ([`Marker::SPHERE`], [`Marker::LINE_STRIP`], ...).
    #[serde(rename = "type")]
    pub kind: i32,
    /// [`Marker::ADD`] or [`Marker::DELETE`] / [`Marker::DELETE_ALL`].
    pub action: i32,
    /// Pose of the shape.
    pub pose: Pose,
    /// Size (m): diameters for a sphere, `x` the line width of a strip.
    pub scale: Vector3,
    /// Colour of the whole marker.
    pub color: ColorRgba,
    /// How long it stays without an update (0: for ever).
    pub lifetime: Duration,
    /// Whether it follows its frame.
    pub frame_locked: bool,
    /// Points of a line strip or list (m).
    pub points: Vec<Point>,
    /// Per-point colours (empty: `color`).
    pub colors: Vec<ColorRgba>,
    /// Texture URI (unused).
    pub texture_resource: String,
    /// Texture (unused).
    pub texture: CompressedImage,
    /// Texture coordinates (unused).
    pub uv_coordinates: Vec<UvCoordinate>,
    /// Text of a text marker.
    pub text: String,
    /// Mesh URI (unused).
    pub mesh_resource: String,
    /// Embedded mesh (unused).
    pub mesh_file: MeshFile,
    /// Whether a mesh uses its own materials.
    pub mesh_use_embedded_materials: bool,
}

impl Marker {
    /// A sphere.
    pub const SPHERE: i32 = 2;
    /// A line through `points`.
    pub const LINE_STRIP: i32 = 4;
    /// Text facing the viewer.
    pub const TEXT_VIEW_FACING: i32 = 9;
    /// Add or replace.
    pub const ADD: i32 = 0;
    /// Remove this marker.
    pub const DELETE: i32 = 2;
    /// Remove every marker of the topic.
    pub const DELETE_ALL: i32 = 3;
}

/// `visualization_msgs/msg/MarkerArray`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MarkerArray {
    /// The markers.
    pub markers: Vec<Marker>,
}

// The hashes of the Jazzy definitions (rosbags' `Typestore.hash_rihs01` on its ROS2_JAZZY
// store computes the same, and CI checks them against it: scripts/check_ros2.py).
impl RosMessage for PoseStamped {
    const TYPE: &'static str = "geometry_msgs/msg/PoseStamped";
    const DDS_TYPE: &'static str = "geometry_msgs::msg::dds_::PoseStamped_";
    const TYPE_HASH: &'static str = "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8";
}

impl RosMessage for Path {
    const TYPE: &'static str = "nav_msgs/msg/Path";
    const DDS_TYPE: &'static str = "nav_msgs::msg::dds_::Path_";
    const TYPE_HASH: &'static str = "RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b";
}

impl RosMessage for MarkerArray {
    const TYPE: &'static str = "visualization_msgs/msg/MarkerArray";
    const DDS_TYPE: &'static str = "visualization_msgs::msg::dds_::MarkerArray_";
    const TYPE_HASH: &'static str = "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf";
}
