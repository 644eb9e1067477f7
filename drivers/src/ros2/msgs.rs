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
//!  sensor_msgs/msg/CompressedImage            C→G  /camera/image_raw/compressed  best effort (own participant)
//! ```
//!
//! Field order is the wire order; fixed-size arrays (`double[9]`,
//! `double[36]`) have no length on the wire, sequences (`float32[]`) a `u32`
//! count. The DDS type names (`sensor_msgs::msg::dds_::Imu_`) are in
//! [`TYPE_NAMES`]. The types themselves are the workspace's one definition,
//! `ros_msgs` (the recorder writes the same ones); this module adds their
//! DDS names and the CDR encapsulation the link puts on the wire.

pub use ros_msgs::{
    AckermannDrive, AckermannDriveStamped, Bool, Bytes, CompressedImage, Covariance6, Header, Imu,
    LaserScan, Odometry, Point, Pose, PoseWithCovariance, Quaternion, Range, Time, Twist,
    TwistWithCovariance, Vector3,
};

/// `(package, name)` of each type, as ROS 2 names it (`package/msg/Name`);
/// DDS sees `package::msg::dds_::Name_`.
pub const TYPE_NAMES: [(&str, &str); 7] = [
    ("ackermann_msgs", "AckermannDriveStamped"),
    ("std_msgs", "Bool"),
    ("sensor_msgs", "Imu"),
    ("sensor_msgs", "LaserScan"),
    ("nav_msgs", "Odometry"),
    ("sensor_msgs", "Range"),
    ("sensor_msgs", "CompressedImage"),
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
pub fn to_cdr<T: serde::Serialize>(m: &T) -> Result<Vec<u8>, CdrError> {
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
