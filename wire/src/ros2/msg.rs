//! The ROS 2 messages the fleet publishes and takes, field for field in the
//! order Jazzy defines them, and their encoding on rmw_zenoh: the
//! encapsulation header `00 01 00 00`, then little-endian plain CDR (OMG CDR,
//! via the `cdr-encoding` crate; alignment counts from after the header).

use serde::de::{self, DeserializeOwned, SeqAccess, Visitor};
use serde::ser::SerializeTuple;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::Ros2Error;

/// A message type of ROS 2.
pub trait RosMessage: Serialize + DeserializeOwned {
    /// `package/msg/Type`.
    const TYPE: &'static str;
    /// Its type hash (REP 2011, RIHS01), as rosbags computes it from Jazzy's
    /// definitions (`tests/ros2/fixtures.py`).
    const HASH: &'static str;
}

const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// The payload rmw_zenoh carries for `m`.
pub fn encode<M: RosMessage>(m: &M) -> Vec<u8> {
    let body = cdr_encoding::to_vec::<M, byteorder::LittleEndian>(m)
        .expect("a message of plain fields always serialises");
    let mut out = Vec::with_capacity(CDR_LE.len() + body.len());
    out.extend_from_slice(&CDR_LE);
    out.extend_from_slice(&body);
    out
}

/// The message in a payload rmw_zenoh carried; big-endian CDR (which no
/// rmw_zenoh host we know of sends) is refused, as is anything shorter.
pub fn decode<M: RosMessage>(payload: &[u8]) -> Result<M, Ros2Error> {
    match payload {
        [0x00, 0x01, _, _, body @ ..] => {
            cdr_encoding::from_bytes::<M, byteorder::LittleEndian>(body)
                .map(|(m, _)| m)
                .map_err(|e| Ros2Error::Cdr {
                    ty: M::TYPE,
                    why: e.to_string(),
                })
        }
        other => Err(Ros2Error::Encapsulation(
            other.iter().take(4).copied().collect(),
        )),
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds past them.
    pub nanosec: u32,
}

impl Time {
    /// `t` seconds (non-negative; rounded to the nanosecond).
    pub fn from_secs(t: f64) -> Time {
        Time::from_nanos((t.max(0.0) * 1e9).round() as i64)
    }

    /// `ns` nanoseconds (non-negative), e.g. since the Unix epoch.
    pub fn from_nanos(ns: i64) -> Time {
        let ns = ns.max(0);
        Time {
            sec: (ns / 1_000_000_000) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// In seconds.
    pub fn secs(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }
}

/// `builtin_interfaces/msg/Duration`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Duration {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds past them.
    pub nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// When.
    pub stamp: Time,
    /// The frame the data is in.
    pub frame_id: String,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Point`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

impl Point {
    /// A point on the ground plane.
    pub fn planar(x: f64, y: f64) -> Point {
        Point { x, y, z: 0.0 }
    }
}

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

impl Quaternion {
    /// A turn by `theta` about z (REP 103: counter-clockwise seen from above).
    pub fn yaw(theta: f64) -> Quaternion {
        let (s, c) = (theta / 2.0).sin_cos();
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }
    }
}

impl Default for Quaternion {
    fn default() -> Quaternion {
        Quaternion::yaw(0.0)
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Where.
    pub position: Point,
    /// Which way.
    pub orientation: Quaternion,
}

impl Pose {
    /// A pose on the ground plane, heading `theta`.
    pub fn planar(x: f64, y: f64, theta: f64) -> Pose {
        Pose {
            position: Point::planar(x, y),
            orientation: Quaternion::yaw(theta),
        }
    }
}

/// `geometry_msgs/msg/Twist`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// m/s; a wheeled base takes `x`, forward.
    pub linear: Vector3,
    /// rad/s; a wheeled base takes `z`, counter-clockwise.
    pub angular: Vector3,
}

impl Twist {
    /// A unicycle's velocity: `v` forward, `w` about z.
    pub fn unicycle(v: f64, w: f64) -> Twist {
        Twist {
            linear: Vector3 {
                x: v,
                ..Vector3::default()
            },
            angular: Vector3 {
                z: w,
                ..Vector3::default()
            },
        }
    }
}

/// `geometry_msgs/msg/TwistStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistStamped {
    /// When, and in which frame.
    pub header: Header,
    /// The velocity.
    pub twist: Twist,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseStamped {
    /// When, and in which frame.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}

/// A 6x6 covariance in row-major order (x, y, z, rotations about x, y, z),
/// CDR's fixed array of 36 doubles (serde's own arrays stop at 32).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Covariance(pub [f64; 36]);

impl Default for Covariance {
    fn default() -> Covariance {
        Covariance([0.0; 36])
    }
}

impl Serialize for Covariance {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(36)?;
        for x in &self.0 {
            t.serialize_element(x)?;
        }
        t.end()
    }
}

impl<'de> Deserialize<'de> for Covariance {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Covariance, D::Error> {
        struct Thirty6;
        impl<'de> Visitor<'de> for Thirty6 {
            type Value = Covariance;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("36 doubles")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Covariance, A::Error> {
                let mut c = [0.0; 36];
                for (i, x) in c.iter_mut().enumerate() {
                    *x = seq
                        .next_element()?
                        .ok_or_else(|| de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance(c))
            }
        }
        d.deserialize_tuple(36, Thirty6)
    }
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// The pose.
    pub pose: Pose,
    /// Its covariance.
    pub covariance: Covariance,
}

/// `geometry_msgs/msg/PoseWithCovarianceStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovarianceStamped {
    /// When, and in which frame.
    pub header: Header,
    /// The pose and its covariance.
    pub pose: PoseWithCovariance,
}

/// `geometry_msgs/msg/Transform`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    /// The child frame's origin in the parent's.
    pub translation: Vector3,
    /// The child frame's orientation in the parent's.
    pub rotation: Quaternion,
}

/// `geometry_msgs/msg/TransformStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    /// When, and the parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// Where the child frame is.
    pub transform: Transform,
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

/// `std_msgs/msg/ColorRGBA`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ColorRgba {
    /// Red, 0 to 1.
    pub r: f32,
    /// Green.
    pub g: f32,
    /// Blue.
    pub b: f32,
    /// Opacity.
    pub a: f32,
}

/// `sensor_msgs/msg/CompressedImage`, a marker's texture (unused: empty).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    /// When, and in which frame.
    pub header: Header,
    /// `jpeg` or `png`.
    pub format: String,
    /// The image.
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

/// `visualization_msgs/msg/MeshFile`, a marker's embedded mesh (unused: empty).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MeshFile {
    /// Its name.
    pub filename: String,
    /// Its bytes.
    pub data: Vec<u8>,
}

/// `visualization_msgs/msg/Marker` as Jazzy defines it (with the texture and
/// mesh fields Iron added).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    /// When, and the frame of `pose` and `points`.
    pub header: Header,
    /// With `id`, which marker this is.
    pub ns: String,
    /// With `ns`, which marker this is.
    pub id: i32,
    /// [`Marker::CYLINDER`] and the like.
    #[serde(rename = "type")]
    pub kind: i32,
    /// [`Marker::ADD`] or [`Marker::DELETEALL`].
    pub action: i32,
    /// Where.
    pub pose: Pose,
    /// Its size (m); a line's width is `x`.
    pub scale: Vector3,
    /// Its colour.
    pub color: ColorRgba,
    /// How long it stays without an update (0: until replaced).
    pub lifetime: Duration,
    /// Whether it moves with its frame after it is drawn.
    pub frame_locked: bool,
    /// A line list's ends, two a line.
    pub points: Vec<Point>,
    /// A colour per point, or none.
    pub colors: Vec<ColorRgba>,
    /// Unused.
    pub texture_resource: String,
    /// Unused.
    pub texture: CompressedImage,
    /// Unused.
    pub uv_coordinates: Vec<UvCoordinate>,
    /// A text marker's text.
    pub text: String,
    /// Unused.
    pub mesh_resource: String,
    /// Unused.
    pub mesh_file: MeshFile,
    /// Unused.
    pub mesh_use_embedded_materials: bool,
}

impl Marker {
    /// An arrow.
    pub const ARROW: i32 = 0;
    /// A sphere (an ellipsoid with its scale).
    pub const SPHERE: i32 = 2;
    /// An upright cylinder.
    pub const CYLINDER: i32 = 3;
    /// Lines, two points each.
    pub const LINE_LIST: i32 = 5;
    /// Text that faces the viewer.
    pub const TEXT_VIEW_FACING: i32 = 9;
    /// Add or replace.
    pub const ADD: i32 = 0;
    /// Remove every marker of the topic.
    pub const DELETEALL: i32 = 3;
}

/// `visualization_msgs/msg/MarkerArray`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MarkerArray {
    /// The markers.
    pub markers: Vec<Marker>,
}

/// `rosgraph_msgs/msg/Clock`: the simulation's time, for nodes run with
/// `use_sim_time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Clock {
    /// Now.
    pub clock: Time,
}

macro_rules! ros_message {
    ($($t:ty => $name:literal, $hash:literal;)*) => {
        $(impl RosMessage for $t {
            const TYPE: &'static str = $name;
            const HASH: &'static str = $hash;
        })*
    };
}

ros_message! {
    Twist => "geometry_msgs/msg/Twist",
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a";
    TwistStamped => "geometry_msgs/msg/TwistStamped",
        "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64";
    PoseStamped => "geometry_msgs/msg/PoseStamped",
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8";
    PoseWithCovarianceStamped => "geometry_msgs/msg/PoseWithCovarianceStamped",
        "RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e";
    TfMessage => "tf2_msgs/msg/TFMessage",
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087";
    MarkerArray => "visualization_msgs/msg/MarkerArray",
        "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf";
    Clock => "rosgraph_msgs/msg/Clock",
        "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564";
}
