//! The ROS 2 messages the node reads and writes, field for field as ROS 2 Jazzy defines them
//! (`builtin_interfaces`, `std_msgs`, `geometry_msgs`, `sensor_msgs`, `vision_msgs` 4.x), and
//! their CDR encoding.
//!
//! A DDS sample of a ROS 2 message is classic CDR (XCDR1) of its fields in declaration order:
//! a 4-byte encapsulation header (`00 01 00 00` = CDR little-endian), then each primitive
//! aligned to its own size (8 for `float64`), counted from the end of that header; a string
//! is a `u32` length that includes the terminating NUL, then the bytes and the NUL; a
//! sequence (`T[]`) is a `u32` count, then the elements; a fixed array (`float64[36]`) has no
//! count. Nested messages add no alignment of their own. The serde derives below give that
//! layout through RustDDS's CDR serializer, which is what `ros2-client` puts on the wire:
//! [`to_cdr`] and [`from_cdr`] are exactly that path, so the tests of the known bytes test the
//! wire.
//!
//! `uint8[]` fields (`Image::data`) go through `serialize_bytes` (one copy, not one call per
//! byte); the encoding is the same as a sequence of octets.

use serde::{Deserialize, Serialize};

use ros2_client::dds::rustdds;
use rustdds::no_key::{DeserializerAdapter, SerializerAdapter};
use rustdds::{CDRDeserializerAdapter, CDRSerializerAdapter, RepresentationIdentifier};

/// `builtin_interfaces/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, `[0, 1e9)`.
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch.
    pub fn as_nanos(self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }

    /// From nanoseconds since the epoch.
    pub fn from_nanos(ns: i64) -> Time {
        Time {
            sec: ns.div_euclid(1_000_000_000) as i32,
            nanosec: ns.rem_euclid(1_000_000_000) as u32,
        }
    }

    /// The wall clock now.
    pub fn now() -> Time {
        let d = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        Time::from_nanos(d.as_nanos() as i64)
    }
}

/// `std_msgs/Header`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Acquisition time.
    pub stamp: Time,
    /// Coordinate frame (for images: the optical frame of the camera).
    pub frame_id: String,
}

/// `sensor_msgs/Image`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Image {
    /// Stamp and optical frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`rgb8`, `bgr8`, `mono8`, `16UC1`, `32FC1`, …).
    pub encoding: String,
    /// Non-zero when multi-byte pixels are big-endian.
    pub is_bigendian: u8,
    /// Row length in bytes (at least `width × bytes per pixel`; more = padding).
    pub step: u32,
    /// `step × height` bytes.
    #[serde(with = "octets")]
    pub data: Vec<u8>,
}

/// `sensor_msgs/RegionOfInterest`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    /// Leftmost column.
    pub x_offset: u32,
    /// Topmost row.
    pub y_offset: u32,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Whether a rectified sub-window is meant.
    pub do_rectify: bool,
}

/// `sensor_msgs/CameraInfo`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// Stamp and optical frame.
    pub header: Header,
    /// Rows of the calibrated image.
    pub height: u32,
    /// Columns of the calibrated image.
    pub width: u32,
    /// `plumb_bob`, `rational_polynomial`, …
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Intrinsic matrix, row-major: `[fx 0 cx; 0 fy cy; 0 0 1]`.
    pub k: [f64; 9],
    /// Rectification rotation, row-major.
    pub r: [f64; 9],
    /// Projection matrix, row-major 3×4.
    pub p: [f64; 12],
    /// Horizontal binning (0 or 1 = none).
    pub binning_x: u32,
    /// Vertical binning (0 or 1 = none).
    pub binning_y: u32,
    /// Region of interest (all zero = the full image).
    pub roi: RegionOfInterest,
}

/// `geometry_msgs/Point`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/Quaternion`.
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
    /// The identity rotation (ROS's default is `w = 1`).
    fn default() -> Self {
        Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `geometry_msgs/Pose`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/PoseWithCovariance`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// Pose.
    pub pose: Pose,
    /// Row-major 6×6 covariance of (x, y, z, rot x, rot y, rot z).
    #[serde(with = "array36")]
    pub covariance: [f64; 36],
}

impl Default for PoseWithCovariance {
    fn default() -> Self {
        PoseWithCovariance {
            pose: Pose::default(),
            covariance: [0.0; 36],
        }
    }
}

/// `geometry_msgs/Vector3`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `vision_msgs/Point2D`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Point2D {
    /// x (pixels: column).
    pub x: f64,
    /// y (pixels: row).
    pub y: f64,
}

/// `vision_msgs/Pose2D`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose2D {
    /// Position.
    pub position: Point2D,
    /// Rotation, radians, counter-clockwise.
    pub theta: f64,
}

/// `vision_msgs/BoundingBox2D`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BoundingBox2D {
    /// Centre (pixels) and rotation.
    pub center: Pose2D,
    /// Width, pixels.
    pub size_x: f64,
    /// Height, pixels.
    pub size_y: f64,
}

/// `vision_msgs/BoundingBox3D`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BoundingBox3D {
    /// Centre and orientation, metres.
    pub center: Pose,
    /// Size, metres.
    pub size: Vector3,
}

/// `vision_msgs/ObjectHypothesis`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ObjectHypothesis {
    /// Class.
    pub class_id: String,
    /// Score.
    pub score: f64,
}

/// `vision_msgs/ObjectHypothesisWithPose`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ObjectHypothesisWithPose {
    /// Class and score.
    pub hypothesis: ObjectHypothesis,
    /// Pose of the object, if known (identity pose, zero covariance otherwise).
    pub pose: PoseWithCovariance,
}

/// `vision_msgs/Detection2D`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Detection2D {
    /// Stamp and frame of the image.
    pub header: Header,
    /// Class hypotheses.
    pub results: Vec<ObjectHypothesisWithPose>,
    /// Box.
    pub bbox: BoundingBox2D,
    /// Detection id (may be empty).
    pub id: String,
}

/// `vision_msgs/Detection2DArray`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Detection2DArray {
    /// Stamp and frame of the image.
    pub header: Header,
    /// Detections.
    pub detections: Vec<Detection2D>,
}

/// `vision_msgs/Detection3D`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Detection3D {
    /// Stamp and frame of the image.
    pub header: Header,
    /// Class hypotheses, with the 3D pose.
    pub results: Vec<ObjectHypothesisWithPose>,
    /// 3D box.
    pub bbox: BoundingBox3D,
    /// Detection id (may be empty).
    pub id: String,
}

/// `vision_msgs/Detection3DArray`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Detection3DArray {
    /// Stamp and frame of the image.
    pub header: Header,
    /// Detections.
    pub detections: Vec<Detection3D>,
}

/// `builtin_interfaces/Duration`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Duration {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, `[0, 1e9)`.
    pub nanosec: u32,
}

/// `std_msgs/ColorRGBA`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ColorRGBA {
    /// Red, `[0, 1]`.
    pub r: f32,
    /// Green.
    pub g: f32,
    /// Blue.
    pub b: f32,
    /// Opacity.
    pub a: f32,
}

/// `sensor_msgs/CompressedImage` (a marker's texture; the node leaves it empty).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Stamp and frame.
    pub header: Header,
    /// `jpeg`, `png`, ….
    pub format: String,
    /// The compressed bytes.
    #[serde(with = "octets")]
    pub data: Vec<u8>,
}

/// `visualization_msgs/UVCoordinate`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UVCoordinate {
    /// u, `[0, 1]`.
    pub u: f32,
    /// v, `[0, 1]`.
    pub v: f32,
}

/// `visualization_msgs/MeshFile` (an embedded mesh; the node leaves it empty).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MeshFile {
    /// File name (its extension names the format).
    pub filename: String,
    /// The file's bytes.
    #[serde(with = "octets")]
    pub data: Vec<u8>,
}

/// `visualization_msgs/Marker`, with the fields of ROS 2 Humble and later (textures and
/// embedded meshes, which the node leaves empty).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    /// Stamp and frame.
    pub header: Header,
    /// Namespace; with `id`, the marker's key.
    pub ns: String,
    /// Id within the namespace.
    pub id: i32,
    /// [`Marker::CUBE`], [`Marker::LINE_LIST`], [`Marker::TEXT_VIEW_FACING`], ….
    #[serde(rename = "type")]
    pub kind: i32,
    /// [`Marker::ADD`], [`Marker::DELETE`], [`Marker::DELETEALL`].
    pub action: i32,
    /// Pose in `header.frame_id`.
    pub pose: Pose,
    /// Size, metres (a line list's width in x; a text's height in z).
    pub scale: Vector3,
    /// Colour.
    pub color: ColorRGBA,
    /// How long the marker stays (0 = until replaced or deleted).
    pub lifetime: Duration,
    /// Re-transform every frame.
    pub frame_locked: bool,
    /// Vertices (line lists: two per segment), in the marker's pose.
    pub points: Vec<Point>,
    /// Per-vertex colours (empty = `color`).
    pub colors: Vec<ColorRGBA>,
    /// Texture URI (empty).
    pub texture_resource: String,
    /// Embedded texture (empty).
    pub texture: CompressedImage,
    /// Texture coordinates per vertex (empty).
    pub uv_coordinates: Vec<UVCoordinate>,
    /// Text of a text marker.
    pub text: String,
    /// Mesh URI (empty).
    pub mesh_resource: String,
    /// Embedded mesh (empty).
    pub mesh_file: MeshFile,
    /// Use the mesh's own materials.
    pub mesh_use_embedded_materials: bool,
}

impl Marker {
    /// A box with the marker's pose and scale.
    pub const CUBE: i32 = 1;
    /// Line segments: `points` in pairs.
    pub const LINE_LIST: i32 = 5;
    /// Text that faces the viewer.
    pub const TEXT_VIEW_FACING: i32 = 9;
    /// Add or replace.
    pub const ADD: i32 = 0;
    /// Delete `(ns, id)`.
    pub const DELETE: i32 = 2;
    /// Delete every marker of the topic (as a first marker: clears the last frame's).
    pub const DELETEALL: i32 = 3;
}

/// `visualization_msgs/MarkerArray`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MarkerArray {
    /// Markers, applied in order.
    pub markers: Vec<Marker>,
}

/// A ROS 2 message type: its package and name, as DDS type names are built from them
/// (`vision_msgs::msg::dds_::Detection2DArray_`).
pub trait RosMessage {
    /// Package.
    const PACKAGE: &'static str;
    /// Type name.
    const NAME: &'static str;
}

macro_rules! ros_message {
    ($t:ty, $pkg:literal, $name:literal) => {
        impl RosMessage for $t {
            const PACKAGE: &'static str = $pkg;
            const NAME: &'static str = $name;
        }
    };
}
ros_message!(Image, "sensor_msgs", "Image");
ros_message!(CameraInfo, "sensor_msgs", "CameraInfo");
ros_message!(Detection2DArray, "vision_msgs", "Detection2DArray");
ros_message!(Detection3DArray, "vision_msgs", "Detection3DArray");
ros_message!(MarkerArray, "visualization_msgs", "MarkerArray");

/// Why a CDR sample could not be encoded or decoded.
#[derive(Debug, thiserror::Error)]
#[error("CDR: {0}")]
pub struct CdrError(String);

/// Encapsulation header of CDR little-endian (`CDR_LE`): representation id `00 01`, options
/// `00 00`.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A message as the serialized payload of a DDS sample: the `CDR_LE` encapsulation header,
/// then the body as RustDDS's CDR serializer (the one `ros2-client` publishes with) writes it.
pub fn to_cdr<T: Serialize>(msg: &T) -> Result<Vec<u8>, CdrError> {
    let body = CDRSerializerAdapter::<T>::to_bytes(msg).map_err(|e| CdrError(e.to_string()))?;
    let mut out = Vec::with_capacity(4 + body.len());
    out.extend_from_slice(&CDR_LE_HEADER);
    out.extend_from_slice(&body);
    Ok(out)
}

/// The inverse of [`to_cdr`]: a payload with its encapsulation header (little- or
/// big-endian CDR) into a message.
pub fn from_cdr<T: serde::de::DeserializeOwned>(payload: &[u8]) -> Result<T, CdrError> {
    if payload.len() < 4 {
        return Err(CdrError(
            "payload shorter than its encapsulation header".into(),
        ));
    }
    let rep =
        RepresentationIdentifier::from_bytes(&payload[..2]).map_err(|e| CdrError(e.to_string()))?;
    CDRDeserializerAdapter::<T>::from_bytes(&payload[4..], rep).map_err(|e| CdrError(e.to_string()))
}

/// `uint8[]` through `serialize_bytes` / `deserialize_byte_buf`.
mod octets {
    use serde::de::{Deserializer, SeqAccess, Visitor};
    use serde::Serializer;

    pub fn serialize<S: Serializer>(v: &[u8], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(v)
    }

    struct V;

    impl<'de> Visitor<'de> for V {
        type Value = Vec<u8>;

        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("a byte sequence")
        }

        fn visit_bytes<E: serde::de::Error>(self, v: &[u8]) -> Result<Vec<u8>, E> {
            Ok(v.to_vec())
        }

        fn visit_byte_buf<E: serde::de::Error>(self, v: Vec<u8>) -> Result<Vec<u8>, E> {
            Ok(v)
        }

        fn visit_seq<A: SeqAccess<'de>>(self, mut a: A) -> Result<Vec<u8>, A::Error> {
            let mut out = Vec::with_capacity(a.size_hint().unwrap_or(0).min(1 << 20));
            while let Some(b) = a.next_element::<u8>()? {
                out.push(b);
            }
            Ok(out)
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
        d.deserialize_byte_buf(V)
    }
}

/// `float64[36]`: serde's own array impls stop at 32 elements. A fixed array has no length
/// prefix in CDR, so it is a tuple of 36.
mod array36 {
    use serde::de::{Deserializer, SeqAccess, Visitor};
    use serde::ser::{SerializeTuple, Serializer};

    pub fn serialize<S: Serializer>(v: &[f64; 36], s: S) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(36)?;
        for x in v {
            t.serialize_element(x)?;
        }
        t.end()
    }

    struct V;

    impl<'de> Visitor<'de> for V {
        type Value = [f64; 36];

        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("36 float64")
        }

        fn visit_seq<A: SeqAccess<'de>>(self, mut a: A) -> Result<[f64; 36], A::Error> {
            let mut out = [0.0; 36];
            for (i, x) in out.iter_mut().enumerate() {
                *x = a
                    .next_element()?
                    .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
            }
            Ok(out)
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 36], D::Error> {
        d.deserialize_tuple(36, V)
    }
}
