//! The standard ROS 2 messages the bridge speaks, as serde structs: CDR
//! has no field tags, so every field is in the order of its `.msg` file
//! (ros2/common_interfaces, jazzy; humble's are the same), and each type
//! carries its ROS 2 type name ([`Typed::TYPE`]).
//!
//! ros2-client ships none of these; the structs are written from the
//! `.msg` definitions, and a Cyclone DDS peer reads them in the tests.

use ros2_client::Message;
use serde::{Deserialize, Serialize};

/// A message type with its ROS 2 package and name
/// (`sensor_msgs/JointState` → DDS `sensor_msgs::msg::dds_::JointState_`).
pub trait Typed: Message {
    /// `(package, type)`.
    const TYPE: (&'static str, &'static str);
}

macro_rules! typed {
    ($t:ty, $pkg:literal, $name:literal) => {
        impl Message for $t {}
        impl Typed for $t {
            const TYPE: (&'static str, &'static str) = ($pkg, $name);
        }
    };
}

/// `builtin_interfaces/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds past `sec`, `0..1e9`.
    pub nanosec: u32,
}

impl Time {
    /// `t` seconds, rounded to the nanosecond; 0 for a negative or
    /// non-finite `t`.
    pub fn from_secs(t: f64) -> Self {
        let ns = if t.is_finite() && t > 0.0 {
            (t * 1e9).round().min(i32::MAX as f64 * 1e9) as u64
        } else {
            0
        };
        Self {
            sec: (ns / 1_000_000_000) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// In seconds.
    pub fn secs(self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }
}

/// `builtin_interfaces/Duration` (a marker's lifetime).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Duration {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds past `sec`.
    pub nanosec: u32,
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Time of the data (the run's clock, see the crate docs).
    pub stamp: Time,
    /// Frame the data is in.
    pub frame_id: String,
}

/// `sensor_msgs/JointState`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// Stamp and frame.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions (m or rad).
    pub position: Vec<f64>,
    /// Velocities (m/s or rad/s).
    pub velocity: Vec<f64>,
    /// Efforts (empty: not measured).
    pub effort: Vec<f64>,
}
typed!(JointState, "sensor_msgs", "JointState");

/// `geometry_msgs/Point`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// x (m).
    pub x: f64,
    /// y (m).
    pub y: f64,
    /// z (m).
    pub z: f64,
}

impl From<[f64; 3]> for Point {
    fn from(p: [f64; 3]) -> Self {
        Self {
            x: p[0],
            y: p[1],
            z: p[2],
        }
    }
}

/// `geometry_msgs/PointStamped`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The point.
    pub point: Point,
}
typed!(PointStamped, "geometry_msgs", "PointStamped");

/// `geometry_msgs/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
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

impl Quaternion {
    /// No rotation.
    pub const IDENTITY: Self = Self {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    };
}

/// `geometry_msgs/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

impl Pose {
    /// At `p`, not rotated.
    pub fn at(p: Point) -> Self {
        Self {
            position: p,
            orientation: Quaternion::IDENTITY,
        }
    }
}

/// `geometry_msgs/PoseStamped`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}

/// `nav_msgs/Path`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Path {
    /// Stamp and frame.
    pub header: Header,
    /// The poses, first to last.
    pub poses: Vec<PoseStamped>,
}
typed!(Path, "nav_msgs", "Path");

/// `geometry_msgs/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `std_msgs/ColorRGBA`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ColorRGBA {
    /// Red, 0–1.
    pub r: f32,
    /// Green, 0–1.
    pub g: f32,
    /// Blue, 0–1.
    pub b: f32,
    /// Opacity, 0–1.
    pub a: f32,
}

/// `sensor_msgs/CompressedImage` (a marker's texture; unused, empty).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Stamp and frame.
    pub header: Header,
    /// `jpeg`, `png`, …
    pub format: String,
    /// The image.
    pub data: Vec<u8>,
}

/// `visualization_msgs/UVCoordinate`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UVCoordinate {
    /// u.
    pub u: f32,
    /// v.
    pub v: f32,
}

/// `visualization_msgs/MeshFile` (unused, empty).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MeshFile {
    /// File name.
    pub filename: String,
    /// File contents.
    pub data: Vec<u8>,
}

/// `visualization_msgs/Marker` (the jazzy definition, with texture and
/// mesh file fields).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    /// Stamp and frame.
    pub header: Header,
    /// Namespace: with `id`, what a later marker replaces.
    pub ns: String,
    /// Id within the namespace.
    pub id: i32,
    /// Shape ([`Marker::SPHERE`], [`Marker::LINE_STRIP`], …).
    pub r#type: i32,
    /// [`Marker::ADD`] (add or modify), delete, …
    pub action: i32,
    /// Pose of the shape.
    pub pose: Pose,
    /// Size (a line strip: `x` is the line width).
    pub scale: Vector3,
    /// Colour.
    pub color: ColorRGBA,
    /// How long the marker lives (0: until replaced).
    pub lifetime: Duration,
    /// Re-transform with the frame every redraw.
    pub frame_locked: bool,
    /// A line strip's points.
    pub points: Vec<Point>,
    /// Per-point colours (empty: `color`).
    pub colors: Vec<ColorRGBA>,
    /// Texture resource URI (unused).
    pub texture_resource: String,
    /// Texture (unused).
    pub texture: CompressedImage,
    /// Texture coordinates (unused).
    pub uv_coordinates: Vec<UVCoordinate>,
    /// Text of a text marker.
    pub text: String,
    /// Mesh resource URI (unused).
    pub mesh_resource: String,
    /// Mesh file (unused).
    pub mesh_file: MeshFile,
    /// Use the mesh's materials (unused).
    pub mesh_use_embedded_materials: bool,
}

impl Marker {
    /// `type`: a sphere.
    pub const SPHERE: i32 = 2;
    /// `type`: a line strip through `points`.
    pub const LINE_STRIP: i32 = 4;
    /// `action`: add or modify.
    pub const ADD: i32 = 0;
}

/// `visualization_msgs/MarkerArray`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarkerArray {
    /// The markers.
    pub markers: Vec<Marker>,
}
typed!(MarkerArray, "visualization_msgs", "MarkerArray");

/// `diagnostic_msgs/KeyValue`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    /// Key.
    pub key: String,
    /// Value.
    pub value: String,
}

/// `diagnostic_msgs/DiagnosticStatus`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    /// [`DiagnosticStatus::OK`], `WARN`, `ERROR` or `STALE`.
    pub level: u8,
    /// What is reported on (`sprout/<instance>/plant`, …).
    pub name: String,
    /// One line of text.
    pub message: String,
    /// The hardware (the instance).
    pub hardware_id: String,
    /// Figures.
    pub values: Vec<KeyValue>,
}

impl DiagnosticStatus {
    /// Level OK.
    pub const OK: u8 = 0;
    /// Level WARN.
    pub const WARN: u8 = 1;
    /// Level ERROR.
    pub const ERROR: u8 = 2;
    /// Level STALE (nothing heard lately).
    pub const STALE: u8 = 3;
}

/// `diagnostic_msgs/DiagnosticArray`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticArray {
    /// Stamp and frame.
    pub header: Header,
    /// One status per part.
    pub status: Vec<DiagnosticStatus>,
}
typed!(DiagnosticArray, "diagnostic_msgs", "DiagnosticArray");
