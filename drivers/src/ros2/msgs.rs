//! The ROS 2 message types the vehicle link speaks, as rosidl defines them,
//! with serde derives laid out field for field so that plain CDR (XCDR1,
//! what every rmw puts on the wire) of the struct is the message's.
//!
//! ```text
//!  ackermann_msgs/msg/AckermannDriveStamped   G→C  /drive              reliable
//!  std_msgs/msg/Bool                          G→C  /teleop/estop       reliable
//!  sensor_msgs/msg/Imu                        C→G  /sensors/imu/raw    best effort
//!  sensor_msgs/msg/LaserScan                  C→G  /scan               best effort
//!  nav_msgs/msg/Odometry                      C→G  /odom               best effort
//!  sensor_msgs/msg/Range                      C→G  one topic per sonar best effort
//! ```
//!
//! Field order is the wire order; fixed-size arrays (`double[9]`,
//! `double[36]`) have no length on the wire, sequences (`float32[]`) a `u32`
//! count. The DDS type names (`sensor_msgs::msg::dds_::Imu_`) are in
//! [`TYPE_NAMES`]. Another copy of some of these types may exist elsewhere in
//! the workspace for recording; this module is the vehicle link's.

use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// The time `t` seconds after the epoch the stamps count from.
    pub fn from_secs_f64(t: f64) -> Self {
        let t = t.max(0.0);
        let sec = t.floor();
        Self {
            sec: sec.min(f64::from(i32::MAX)) as i32,
            nanosec: (((t - sec) * 1e9) as u32).min(999_999_999),
        }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    /// When the data was taken.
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
pub type Point = Vector3;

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
    /// The identity rotation.
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

/// `sensor_msgs/msg/Imu`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Imu {
    /// Stamp and frame.
    pub header: Header,
    /// Orientation estimate (unused by the gateway).
    pub orientation: Quaternion,
    /// Its covariance; `[0] = -1` means "no orientation".
    pub orientation_covariance: [f64; 9],
    /// Body rates, rad/s.
    pub angular_velocity: Vector3,
    /// Their covariance.
    pub angular_velocity_covariance: [f64; 9],
    /// Specific force, m/s².
    pub linear_acceleration: Vector3,
    /// Its covariance.
    pub linear_acceleration_covariance: [f64; 9],
}

/// `sensor_msgs/msg/LaserScan`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LaserScan {
    /// Stamp (of the first beam) and frame.
    pub header: Header,
    /// Bearing of the first beam, rad, left positive.
    pub angle_min: f32,
    /// Bearing of the last beam, rad.
    pub angle_max: f32,
    /// Angle between beams, rad.
    pub angle_increment: f32,
    /// Time between beams, s.
    pub time_increment: f32,
    /// Time between scans, s.
    pub scan_time: f32,
    /// Shortest valid range, m.
    pub range_min: f32,
    /// Longest valid range, m.
    pub range_max: f32,
    /// One range per beam, m (outside `[range_min, range_max]`: no return).
    pub ranges: Vec<f32>,
    /// Intensities, empty or one per beam.
    pub intensities: Vec<f32>,
}

/// `sensor_msgs/msg/Range`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Range {
    /// Stamp and frame.
    pub header: Header,
    /// 0 ultrasound, 1 infrared.
    pub radiation_type: u8,
    /// Cone width, rad.
    pub field_of_view: f32,
    /// Shortest valid range, m.
    pub min_range: f32,
    /// Longest valid range, m.
    pub max_range: f32,
    /// The reading, m (`+inf`: nothing within range).
    pub range: f32,
}

/// A 6×6 covariance, row-major (`double[36]`: serde derives stop at 32 elements).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Covariance6(pub [f64; 36]);

impl Default for Covariance6 {
    fn default() -> Self {
        Self([0.0; 36])
    }
}

impl Serialize for Covariance6 {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeTuple as _;
        let mut t = s.serialize_tuple(36)?;
        for x in &self.0 {
            t.serialize_element(x)?;
        }
        t.end()
    }
}

impl<'de> Deserialize<'de> for Covariance6 {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Covariance6;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("36 doubles")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut a: A,
            ) -> Result<Covariance6, A::Error> {
                let mut out = [0.0; 36];
                for (i, x) in out.iter_mut().enumerate() {
                    *x = a
                        .next_element()?
                        .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance6(out))
            }
        }
        d.deserialize_tuple(36, V)
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position, m.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    /// The pose.
    pub pose: Pose,
    /// Its covariance.
    pub covariance: Covariance6,
}

/// `geometry_msgs/msg/Twist`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// Linear velocity, m/s.
    pub linear: Vector3,
    /// Angular velocity, rad/s.
    pub angular: Vector3,
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    /// The twist.
    pub twist: Twist,
    /// Its covariance.
    pub covariance: Covariance6,
}

/// `nav_msgs/msg/Odometry`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    /// Stamp and the pose's frame.
    pub header: Header,
    /// The twist's frame (the car's body).
    pub child_frame_id: String,
    /// Pose in `header.frame_id`.
    pub pose: PoseWithCovariance,
    /// Twist in `child_frame_id`: `linear.x` is the forward speed.
    pub twist: TwistWithCovariance,
}

/// `ackermann_msgs/msg/AckermannDrive`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AckermannDrive {
    /// Steering angle, rad, left positive.
    pub steering_angle: f32,
    /// Steering rate limit, rad/s (0: as fast as possible).
    pub steering_angle_velocity: f32,
    /// Forward speed, m/s.
    pub speed: f32,
    /// Acceleration limit, m/s² (0: as fast as possible).
    pub acceleration: f32,
    /// Jerk limit, m/s³ (0: as fast as possible).
    pub jerk: f32,
}

/// `ackermann_msgs/msg/AckermannDriveStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AckermannDriveStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The command.
    pub drive: AckermannDrive,
}

/// `std_msgs/msg/Bool`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Bool {
    /// The value.
    pub data: bool,
}

/// `(package, name)` of each type, as ROS 2 names it (`package/msg/Name`);
/// DDS sees `package::msg::dds_::Name_`.
pub const TYPE_NAMES: [(&str, &str); 6] = [
    ("ackermann_msgs", "AckermannDriveStamped"),
    ("std_msgs", "Bool"),
    ("sensor_msgs", "Imu"),
    ("sensor_msgs", "LaserScan"),
    ("nav_msgs", "Odometry"),
    ("sensor_msgs", "Range"),
];

/// The 4-byte encapsulation header of plain CDR, little endian (XCDR1 `CDR_LE`).
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A message that is not plain little-endian CDR of its type.
#[cfg(feature = "ros2")]
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    /// No or another encapsulation header than `CDR_LE`.
    #[error("not little-endian plain CDR (encapsulation {0:02x?})")]
    Encapsulation([u8; 2]),
    /// The body does not decode as the type.
    #[error("CDR: {0}")]
    Body(String),
}

/// `m` as a serialized payload: [`CDR_LE`] then the plain CDR body (what rmw sends).
#[cfg(feature = "ros2")]
pub fn to_cdr<T: Serialize>(m: &T) -> Result<Vec<u8>, CdrError> {
    let body = ros2_client::dds::rustdds::cdr_encoding::to_vec::<T, byteorder::LittleEndian>(m)
        .map_err(|e| CdrError::Body(e.to_string()))?;
    Ok([&CDR_LE[..], &body].concat())
}

/// A serialized payload (encapsulation header first) back into a `T`.
#[cfg(feature = "ros2")]
pub fn from_cdr<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, CdrError> {
    match bytes {
        [0x00, 0x01, _, _, body @ ..] => {
            ros2_client::dds::rustdds::cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body)
                .map(|(v, _)| v)
                .map_err(|e| CdrError::Body(e.to_string()))
        }
        [a, b, ..] => Err(CdrError::Encapsulation([*a, *b])),
        _ => Err(CdrError::Encapsulation([0, 0])),
    }
}
