//! The ROS 2 messages ms3l publishes and takes, field for field as their `.msg` files (Kilted):
//! serde serialises them, in declaration order, to the CDR that rclpy and rclcpp read. Fixed-size
//! arrays (`float64[9]`) are [`Fixed`], written without a length as CDR wants; `uint8[]` is
//! [`serde_bytes`], one length and a block copy instead of one call per byte.

use serde::de::{self, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A ROS 2 message type: its package and name, and its definition as rosbag2 and Foxglove read
/// it (`ros2msg`: the type's own `.msg` text, then each type it uses after a separator line).
pub trait RosMessage: Serialize {
    /// `sensor_msgs`.
    const PACKAGE: &'static str;
    /// `Image`.
    const NAME: &'static str;
    /// The `.msg` text (fields only, full type names).
    const TEXT: &'static str;
    /// Every message type this one uses, directly or not, as `pkg/Name`.
    const USES: &'static [&'static str];

    /// `sensor_msgs/msg/Image`, the name `ros2 topic` and rosbag2 show.
    fn ros_name() -> String {
        format!("{}/msg/{}", Self::PACKAGE, Self::NAME)
    }

    /// `sensor_msgs::msg::dds_::Image_`, the type name on the DDS wire.
    fn dds_name() -> String {
        format!("{}::msg::dds_::{}_", Self::PACKAGE, Self::NAME)
    }

    /// The `ros2msg` schema: this type's text, then each used type's after a separator.
    fn schema() -> String {
        let mut s = Self::TEXT.to_string();
        for used in Self::USES {
            s.push_str("\n================================================================================\n");
            s.push_str(&format!("MSG: {used}\n"));
            s.push_str(text_of(used));
        }
        s
    }
}

/// The `.msg` text of a type used inside another.
fn text_of(name: &str) -> &'static str {
    match name {
        "builtin_interfaces/Time" => Time::TEXT,
        "std_msgs/Header" => Header::TEXT,
        "geometry_msgs/Vector3" => Vector3::TEXT,
        "geometry_msgs/Point" => Point::TEXT,
        "geometry_msgs/Quaternion" => Quaternion::TEXT,
        "geometry_msgs/Pose" => Pose::TEXT,
        "geometry_msgs/Twist" => Twist::TEXT,
        "geometry_msgs/PoseWithCovariance" => PoseWithCovariance::TEXT,
        "geometry_msgs/TwistWithCovariance" => TwistWithCovariance::TEXT,
        "geometry_msgs/Transform" => Transform::TEXT,
        "geometry_msgs/TransformStamped" => TransformStamped::TEXT,
        "sensor_msgs/RegionOfInterest" => RegionOfInterest::TEXT,
        "diagnostic_msgs/DiagnosticStatus" => DiagnosticStatus::TEXT,
        "diagnostic_msgs/KeyValue" => KeyValue::TEXT,
        _ => "",
    }
}

macro_rules! ros_message {
    ($ty:ident, $pkg:literal, $text:literal, [$($uses:literal),*]) => {
        impl RosMessage for $ty {
            const PACKAGE: &'static str = $pkg;
            const NAME: &'static str = stringify!($ty);
            const TEXT: &'static str = $text;
            const USES: &'static [&'static str] = &[$($uses),*];
        }
    };
}

/// `N` values written one after the other (a CDR array: no length).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fixed<const N: usize>(pub [f64; N]);

impl<const N: usize> Default for Fixed<N> {
    fn default() -> Self {
        Self([0.0; N])
    }
}

impl<const N: usize> Serialize for Fixed<N> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeTuple;
        let mut t = s.serialize_tuple(N)?;
        for v in &self.0 {
            t.serialize_element(v)?;
        }
        t.end()
    }
}

impl<'de, const N: usize> Deserialize<'de> for Fixed<N> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V<const N: usize>;
        impl<'de, const N: usize> Visitor<'de> for V<N> {
            type Value = Fixed<N>;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "{N} float64 values")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Fixed<N>, A::Error> {
                let mut out = [0.0; N];
                for (i, slot) in out.iter_mut().enumerate() {
                    *slot =
                        seq.next_element()?.ok_or_else(|| de::Error::invalid_length(i, &self))?;
                }
                Ok(Fixed(out))
            }
        }
        d.deserialize_tuple(N, V::<N>)
    }
}

/// `builtin_interfaces/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}
ros_message!(Time, "builtin_interfaces", "int32 sec\nuint32 nanosec\n", []);

impl Time {
    /// From nanoseconds (saturating at the limits of `sec`).
    pub fn from_ns(ns: i128) -> Self {
        let sec = ns.div_euclid(1_000_000_000).clamp(i32::MIN as i128, i32::MAX as i128) as i32;
        Self { sec, nanosec: ns.rem_euclid(1_000_000_000) as u32 }
    }

    /// Nanoseconds.
    pub fn ns(&self) -> i128 {
        self.sec as i128 * 1_000_000_000 + self.nanosec as i128
    }
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// When the data was born, in ROS time.
    pub stamp: Time,
    /// The frame the data is expressed in.
    pub frame_id: String,
}
ros_message!(
    Header,
    "std_msgs",
    "builtin_interfaces/Time stamp\nstring frame_id\n",
    ["builtin_interfaces/Time"]
);

/// `sensor_msgs/Image`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Image {
    /// Stamp and optical frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// `rgb8`, `bgr8`, `mono8`, `32FC1`, `16UC1`.
    pub encoding: String,
    /// 0: little-endian pixels.
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    /// The pixels, `height` rows of `step` bytes.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}
ros_message!(
    Image,
    "sensor_msgs",
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n",
    ["std_msgs/Header", "builtin_interfaces/Time"]
);

/// `sensor_msgs/RegionOfInterest`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RegionOfInterest {
    /// Leftmost column.
    pub x_offset: u32,
    /// Top row.
    pub y_offset: u32,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// The region is to be rectified.
    pub do_rectify: bool,
}
ros_message!(
    RegionOfInterest,
    "sensor_msgs",
    "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n",
    []
);

/// `sensor_msgs/CameraInfo`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    /// The image's stamp and optical frame.
    pub header: Header,
    /// Rows of the image it describes.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// `plumb_bob` (with `d` empty: no distortion, the image is rectified).
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Intrinsics, 3×3 row-major.
    pub k: Fixed<9>,
    /// Rectification rotation, 3×3 row-major.
    pub r: Fixed<9>,
    /// Projection, 3×4 row-major.
    pub p: Fixed<12>,
    /// Binning (0 = none).
    pub binning_x: u32,
    /// Binning (0 = none).
    pub binning_y: u32,
    /// The whole image.
    pub roi: RegionOfInterest,
}
ros_message!(
    CameraInfo,
    "sensor_msgs",
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\nsensor_msgs/RegionOfInterest roi\n",
    ["std_msgs/Header", "builtin_interfaces/Time", "sensor_msgs/RegionOfInterest"]
);

/// `sensor_msgs/Range`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Range {
    /// Stamp and the sensor's frame.
    pub header: Header,
    /// [`Range::ULTRASOUND`].
    pub radiation_type: u8,
    /// Full opening angle of the beam (rad).
    pub field_of_view: f32,
    /// Closest range reported (m).
    pub min_range: f32,
    /// Farthest range reported (m).
    pub max_range: f32,
    /// The range (m); +inf for no echo (REP 117), NaN for a sensor fault.
    pub range: f32,
    /// Variance of the range (m²); 0 = unknown.
    pub variance: f32,
}
ros_message!(
    Range,
    "sensor_msgs",
    "uint8 ULTRASOUND=0\nuint8 INFRARED=1\nstd_msgs/Header header\nuint8 radiation_type\nfloat32 field_of_view\nfloat32 min_range\nfloat32 max_range\nfloat32 range\nfloat32 variance\n",
    ["std_msgs/Header", "builtin_interfaces/Time"]
);

impl Range {
    /// `radiation_type` of a sonar.
    pub const ULTRASOUND: u8 = 0;
}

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
ros_message!(Vector3, "geometry_msgs", "float64 x\nfloat64 y\nfloat64 z\n", []);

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
ros_message!(Point, "geometry_msgs", "float64 x\nfloat64 y\nfloat64 z\n", []);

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
ros_message!(Quaternion, "geometry_msgs", "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n", []);

impl Default for Quaternion {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Quaternion {
    /// No rotation.
    pub const IDENTITY: Self = Self { x: 0.0, y: 0.0, z: 0.0, w: 1.0 };

    /// A rotation of `yaw` (rad, CCW) about z.
    pub fn yaw(yaw: f64) -> Self {
        Self { x: 0.0, y: 0.0, z: (yaw / 2.0).sin(), w: (yaw / 2.0).cos() }
    }

    /// Roll about x, then pitch about y, then yaw about z (the ROS `setRPY` convention).
    pub fn rpy(roll: f64, pitch: f64, yaw: f64) -> Self {
        let (sr, cr) = (roll / 2.0).sin_cos();
        let (sp, cp) = (pitch / 2.0).sin_cos();
        let (sy, cy) = (yaw / 2.0).sin_cos();
        Self {
            x: sr * cp * cy - cr * sp * sy,
            y: cr * sp * cy + sr * cp * sy,
            z: cr * cp * sy - sr * sp * cy,
            w: cr * cp * cy + sr * sp * sy,
        }
    }
}

/// `geometry_msgs/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position (m).
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}
ros_message!(
    Pose,
    "geometry_msgs",
    "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    ["geometry_msgs/Point", "geometry_msgs/Quaternion"]
);

/// `geometry_msgs/Twist`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// Linear velocity (m/s); x forward.
    pub linear: Vector3,
    /// Angular velocity (rad/s); z CCW.
    pub angular: Vector3,
}
ros_message!(
    Twist,
    "geometry_msgs",
    "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
    ["geometry_msgs/Vector3"]
);

/// `geometry_msgs/TwistStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The velocity.
    pub twist: Twist,
}
ros_message!(
    TwistStamped,
    "geometry_msgs",
    "std_msgs/Header header\ngeometry_msgs/Twist twist\n",
    ["std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/Twist", "geometry_msgs/Vector3"]
);

/// `geometry_msgs/PoseWithCovariance`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// The pose.
    pub pose: Pose,
    /// 6×6 row-major (x, y, z, roll, pitch, yaw).
    pub covariance: Fixed<36>,
}
ros_message!(
    PoseWithCovariance,
    "geometry_msgs",
    "geometry_msgs/Pose pose\nfloat64[36] covariance\n",
    ["geometry_msgs/Pose", "geometry_msgs/Point", "geometry_msgs/Quaternion"]
);

/// `geometry_msgs/TwistWithCovariance`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    /// The velocity.
    pub twist: Twist,
    /// 6×6 row-major.
    pub covariance: Fixed<36>,
}
ros_message!(
    TwistWithCovariance,
    "geometry_msgs",
    "geometry_msgs/Twist twist\nfloat64[36] covariance\n",
    ["geometry_msgs/Twist", "geometry_msgs/Vector3"]
);

/// `nav_msgs/Odometry`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    /// Stamp and the pose's frame (`odom`).
    pub header: Header,
    /// The twist's frame (`base_link`).
    pub child_frame_id: String,
    /// Pose in `odom`.
    pub pose: PoseWithCovariance,
    /// Velocity in `base_link`.
    pub twist: TwistWithCovariance,
}
ros_message!(
    Odometry,
    "nav_msgs",
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
    [
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "geometry_msgs/PoseWithCovariance",
        "geometry_msgs/Pose",
        "geometry_msgs/Point",
        "geometry_msgs/Quaternion",
        "geometry_msgs/TwistWithCovariance",
        "geometry_msgs/Twist",
        "geometry_msgs/Vector3"
    ]
);

/// `geometry_msgs/Transform`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    /// Translation (m).
    pub translation: Vector3,
    /// Rotation.
    pub rotation: Quaternion,
}
ros_message!(
    Transform,
    "geometry_msgs",
    "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
    ["geometry_msgs/Vector3", "geometry_msgs/Quaternion"]
);

/// `geometry_msgs/TransformStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    /// Stamp and the parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// Child in parent.
    pub transform: Transform,
}
ros_message!(
    TransformStamped,
    "geometry_msgs",
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n",
    [
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "geometry_msgs/Transform",
        "geometry_msgs/Vector3",
        "geometry_msgs/Quaternion"
    ]
);

/// `tf2_msgs/TFMessage` (`/tf`, `/tf_static`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TFMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}
ros_message!(
    TFMessage,
    "tf2_msgs",
    "geometry_msgs/TransformStamped[] transforms\n",
    [
        "geometry_msgs/TransformStamped",
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "geometry_msgs/Transform",
        "geometry_msgs/Vector3",
        "geometry_msgs/Quaternion"
    ]
);

/// `rosgraph_msgs/Clock` (`/clock`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Clock {
    /// Simulated time.
    pub clock: Time,
}
ros_message!(
    Clock,
    "rosgraph_msgs",
    "builtin_interfaces/Time clock\n",
    ["builtin_interfaces/Time"]
);

/// `diagnostic_msgs/KeyValue`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    /// Name.
    pub key: String,
    /// Value, as text.
    pub value: String,
}
ros_message!(KeyValue, "diagnostic_msgs", "string key\nstring value\n", []);

/// `diagnostic_msgs/DiagnosticStatus`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    /// [`DiagnosticStatus::OK`] … [`DiagnosticStatus::STALE`].
    pub level: u8,
    /// The component.
    pub name: String,
    /// One line for a person.
    pub message: String,
    /// The hardware it runs on.
    pub hardware_id: String,
    /// The numbers.
    pub values: Vec<KeyValue>,
}
ros_message!(
    DiagnosticStatus,
    "diagnostic_msgs",
    "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\nstring name\nstring message\nstring hardware_id\ndiagnostic_msgs/KeyValue[] values\n",
    ["diagnostic_msgs/KeyValue"]
);

impl DiagnosticStatus {
    /// All is well.
    pub const OK: u8 = 0;
    /// Degraded (drops, no model).
    pub const WARN: u8 = 1;
    /// Not working.
    pub const ERROR: u8 = 2;
    /// No data.
    pub const STALE: u8 = 3;
}

/// `diagnostic_msgs/DiagnosticArray` (`/diagnostics`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticArray {
    /// Stamp.
    pub header: Header,
    /// One entry per component.
    pub status: Vec<DiagnosticStatus>,
}
ros_message!(
    DiagnosticArray,
    "diagnostic_msgs",
    "std_msgs/Header header\ndiagnostic_msgs/DiagnosticStatus[] status\n",
    [
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "diagnostic_msgs/DiagnosticStatus",
        "diagnostic_msgs/KeyValue"
    ]
);

/// `std_msgs/Bool`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Bool {
    /// The value.
    pub data: bool,
}
ros_message!(Bool, "std_msgs", "bool data\n", []);

/// `std_msgs/String`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RosString {
    /// The text.
    pub data: String,
}

impl RosMessage for RosString {
    const PACKAGE: &'static str = "std_msgs";
    const NAME: &'static str = "String";
    const TEXT: &'static str = "string data\n";
    const USES: &'static [&'static str] = &[];
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_ros_2_conventions() {
        assert_eq!(Image::ros_name(), "sensor_msgs/msg/Image");
        assert_eq!(Image::dds_name(), "sensor_msgs::msg::dds_::Image_");
        assert_eq!(RosString::dds_name(), "std_msgs::msg::dds_::String_");
        assert_eq!(TFMessage::ros_name(), "tf2_msgs/msg/TFMessage");
    }

    #[test]
    fn a_schema_carries_every_type_it_uses_once() {
        let s = Odometry::schema();
        assert!(s.starts_with("std_msgs/Header header\n"), "{s}");
        for used in Odometry::USES {
            assert_eq!(s.matches(&format!("MSG: {used}\n")).count(), 1, "{used}");
            assert!(!text_of(used).is_empty(), "{used} has no text");
        }
        // Every type named in a text is in the closure.
        for ty in [Odometry::TEXT, PoseWithCovariance::TEXT, Pose::TEXT, TwistWithCovariance::TEXT]
        {
            for line in ty.lines() {
                let name = line.split(' ').next().unwrap().trim_end_matches("[]");
                if name.contains('/') {
                    assert!(Odometry::USES.contains(&name), "{name}");
                }
            }
        }
    }

    #[test]
    fn quaternions_of_a_yaw_and_of_rpy_agree() {
        let a = Quaternion::yaw(0.7);
        let b = Quaternion::rpy(0.0, 0.0, 0.7);
        assert!((a.z - b.z).abs() < 1e-12 && (a.w - b.w).abs() < 1e-12);
        let n = |q: Quaternion| (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
        assert!((n(Quaternion::rpy(0.3, -1.2, 2.0)) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn time_splits_nanoseconds_into_seconds_and_a_remainder() {
        let t = Time::from_ns(1_500_000_007);
        assert_eq!((t.sec, t.nanosec), (1, 500_000_007));
        assert_eq!(t.ns(), 1_500_000_007);
        let n = Time::from_ns(-1);
        assert_eq!((n.sec, n.nanosec), (-1, 999_999_999));
    }
}
