//! ROS 2 message types with their `ros2msg` definitions and a CDR codec.
//!
//! One module for every place the gateway speaks ROS 2: the MCAP recorder
//! writes these (so Foxglove, rerun and `ros2 bag` decode them), and the
//! ROS 2 vehicle link can send and receive the same types. The definitions
//! are the standard ones (ROS 2 Humble), flattened the way `ros2 bag` stores
//! them in MCAP: the type's own text, then each dependency after a line of
//! `=` and `MSG: pkg/Type`. Types that no standard message fits live in
//! [`teleop`] under the `teleop_msgs` package.
//!
//! # Layout
//! - [`cdr`]: the plain CDR (XCDR1, little-endian) writer and reader.
//! - here: the [`Message`] trait and the standard types.
//! - [`teleop`]: the project's own types.
#![forbid(unsafe_code)]

pub mod cdr;
pub mod nav;
pub mod teleop;

pub use cdr::{CdrError, CdrReader, CdrWriter};
pub use nav::{
    Bool, Covariance6, Odometry, Point, Pose, PoseWithCovariance, Twist, TwistWithCovariance,
};
use serde::{Deserialize, Serialize};

/// A message type: its name, its definition, its CDR body.
pub trait Message: Sized {
    /// The type's name as MCAP and ROS 2 spell it, `pkg/msg/Type`.
    const NAME: &'static str;
    /// The type's own `.msg` text.
    const BODY: &'static str;
    /// Every type it uses, transitively, each once: `(pkg/Type, .msg text)`.
    const DEPS: &'static [(&'static str, &'static str)] = &[];

    /// The flattened `ros2msg` definition (MCAP schema data).
    fn definition() -> String {
        let mut s = String::from(Self::BODY);
        for (name, body) in Self::DEPS {
            s.push_str(&"=".repeat(80));
            s.push_str("\nMSG: ");
            s.push_str(name);
            s.push('\n');
            s.push_str(body);
        }
        s
    }

    /// Append the fields (no header) to `w`.
    fn write(&self, w: &mut CdrWriter);

    /// Read the fields (no header) from `r`.
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError>;

    /// A whole CDR message into `w` (cleared first); its bytes.
    fn encode<'w>(&self, w: &'w mut CdrWriter) -> &'w [u8] {
        w.begin();
        self.write(w);
        w.bytes()
    }

    /// Decode a whole CDR message.
    fn decode(bytes: &[u8]) -> Result<Self, CdrError> {
        Self::read(&mut CdrReader::new(bytes)?)
    }
}

const TIME: (&str, &str) = ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n");
const HEADER: (&str, &str) = (
    "std_msgs/Header",
    "builtin_interfaces/Time stamp\nstring frame_id\n",
);
const VECTOR3: (&str, &str) = ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n");
const QUATERNION: (&str, &str) = (
    "geometry_msgs/Quaternion",
    "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
);
const WRENCH: (&str, &str) = (
    "geometry_msgs/Wrench",
    "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n",
);
const TWIST: (&str, &str) = (
    "geometry_msgs/Twist",
    "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
);
const ACKERMANN_DRIVE: (&str, &str) = (
    "ackermann_msgs/AckermannDrive",
    "float32 steering_angle\nfloat32 steering_angle_velocity\nfloat32 speed\nfloat32 acceleration\nfloat32 jerk\n",
);

/// `builtin_interfaces/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// From nanoseconds since the Unix epoch (saturating past 2038).
    pub fn from_nanos(ns: u64) -> Self {
        Self {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// The time `t` seconds after the epoch the stamps count from (negative: 0).
    pub fn from_secs_f64(t: f64) -> Self {
        let t = t.max(0.0);
        let sec = t.floor();
        Self {
            sec: sec.min(f64::from(i32::MAX)) as i32,
            nanosec: (((t - sec) * 1e9) as u32).min(999_999_999),
        }
    }

    /// Nanoseconds since the Unix epoch (0 before it).
    pub fn nanos(&self) -> u64 {
        u64::try_from(self.sec).unwrap_or(0) * 1_000_000_000 + u64::from(self.nanosec)
    }
}

impl Message for Time {
    const NAME: &'static str = "builtin_interfaces/msg/Time";
    const BODY: &'static str = TIME.1;
    fn write(&self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            sec: r.i32()?,
            nanosec: r.u32()?,
        })
    }
}

/// `std_msgs/Header`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    /// When the data was taken.
    pub stamp: Time,
    /// The frame the data is in.
    pub frame_id: String,
}

impl Message for Header {
    const NAME: &'static str = "std_msgs/msg/Header";
    const BODY: &'static str = HEADER.1;
    const DEPS: &'static [(&'static str, &'static str)] = &[TIME];
    fn write(&self, w: &mut CdrWriter) {
        self.stamp.write(w);
        w.string(&self.frame_id);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            stamp: Time::read(r)?,
            frame_id: r.string()?,
        })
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

impl From<[f64; 3]> for Vector3 {
    fn from([x, y, z]: [f64; 3]) -> Self {
        Self { x, y, z }
    }
}

impl Message for Vector3 {
    const NAME: &'static str = "geometry_msgs/msg/Vector3";
    const BODY: &'static str = VECTOR3.1;
    fn write(&self, w: &mut CdrWriter) {
        w.f64(self.x);
        w.f64(self.y);
        w.f64(self.z);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            x: r.f64()?,
            y: r.f64()?,
            z: r.f64()?,
        })
    }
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
    /// The identity.
    fn default() -> Self {
        Self {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }
    }
}

impl Message for Quaternion {
    const NAME: &'static str = "geometry_msgs/msg/Quaternion";
    const BODY: &'static str = QUATERNION.1;
    fn write(&self, w: &mut CdrWriter) {
        for v in [self.x, self.y, self.z, self.w] {
            w.f64(v);
        }
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            x: r.f64()?,
            y: r.f64()?,
            z: r.f64()?,
            w: r.f64()?,
        })
    }
}

/// `sensor_msgs/JointState`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct JointState {
    /// Stamp and frame.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Angles, rad.
    pub position: Vec<f64>,
    /// Rates, rad/s.
    pub velocity: Vec<f64>,
    /// Torques, N·m.
    pub effort: Vec<f64>,
}

impl Message for JointState {
    const NAME: &'static str = "sensor_msgs/msg/JointState";
    const BODY: &'static str = "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n";
    const DEPS: &'static [(&'static str, &'static str)] = &[HEADER, TIME];
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.string_seq(&self.name);
        w.f64_seq(&self.position);
        w.f64_seq(&self.velocity);
        w.f64_seq(&self.effort);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            name: r.string_seq()?,
            position: r.f64_seq()?,
            velocity: r.f64_seq()?,
            effort: r.f64_seq()?,
        })
    }
}

/// `sensor_msgs/Imu`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Imu {
    /// Stamp and frame.
    pub header: Header,
    /// Orientation (unknown: covariance element 0 is −1).
    pub orientation: Quaternion,
    /// Row-major 3×3.
    pub orientation_covariance: [f64; 9],
    /// Gyro, rad/s.
    pub angular_velocity: Vector3,
    /// Row-major 3×3 (0: unknown).
    pub angular_velocity_covariance: [f64; 9],
    /// Accelerometer, m/s².
    pub linear_acceleration: Vector3,
    /// Row-major 3×3 (0: unknown).
    pub linear_acceleration_covariance: [f64; 9],
}

fn read9(r: &mut CdrReader<'_>) -> Result<[f64; 9], CdrError> {
    let mut a = [0.0; 9];
    for v in &mut a {
        *v = r.f64()?;
    }
    Ok(a)
}

impl Message for Imu {
    const NAME: &'static str = "sensor_msgs/msg/Imu";
    const BODY: &'static str = "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n";
    const DEPS: &'static [(&'static str, &'static str)] = &[HEADER, TIME, QUATERNION, VECTOR3];
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        self.orientation.write(w);
        self.orientation_covariance.iter().for_each(|v| w.f64(*v));
        self.angular_velocity.write(w);
        self.angular_velocity_covariance
            .iter()
            .for_each(|v| w.f64(*v));
        self.linear_acceleration.write(w);
        self.linear_acceleration_covariance
            .iter()
            .for_each(|v| w.f64(*v));
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            orientation: Quaternion::read(r)?,
            orientation_covariance: read9(r)?,
            angular_velocity: Vector3::read(r)?,
            angular_velocity_covariance: read9(r)?,
            linear_acceleration: Vector3::read(r)?,
            linear_acceleration_covariance: read9(r)?,
        })
    }
}

/// `sensor_msgs/Range`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Range {
    /// Stamp and frame.
    pub header: Header,
    /// [`Range::ULTRASOUND`] or [`Range::INFRARED`].
    pub radiation_type: u8,
    /// Cone width, rad.
    pub field_of_view: f32,
    /// Shortest range measured, m.
    pub min_range: f32,
    /// Longest range measured, m.
    pub max_range: f32,
    /// The range, m (+inf: nothing in range).
    pub range: f32,
}

impl Range {
    /// An ultrasonic ranger.
    pub const ULTRASOUND: u8 = 0;
    /// An infrared ranger.
    pub const INFRARED: u8 = 1;
}

impl Message for Range {
    const NAME: &'static str = "sensor_msgs/msg/Range";
    const BODY: &'static str = "uint8 ULTRASOUND=0\nuint8 INFRARED=1\nstd_msgs/Header header\nuint8 radiation_type\nfloat32 field_of_view\nfloat32 min_range\nfloat32 max_range\nfloat32 range\n";
    const DEPS: &'static [(&'static str, &'static str)] = &[HEADER, TIME];
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.u8(self.radiation_type);
        w.f32(self.field_of_view);
        w.f32(self.min_range);
        w.f32(self.max_range);
        w.f32(self.range);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            radiation_type: r.u8()?,
            field_of_view: r.f32()?,
            min_range: r.f32()?,
            max_range: r.f32()?,
            range: r.f32()?,
        })
    }
}

/// `sensor_msgs/LaserScan`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LaserScan {
    /// Stamp and frame.
    pub header: Header,
    /// First ray's angle, rad.
    pub angle_min: f32,
    /// Last ray's angle, rad.
    pub angle_max: f32,
    /// Between rays, rad.
    pub angle_increment: f32,
    /// Between measurements, s.
    pub time_increment: f32,
    /// Between scans, s.
    pub scan_time: f32,
    /// Shortest valid range, m.
    pub range_min: f32,
    /// Longest valid range, m.
    pub range_max: f32,
    /// Ranges, m.
    pub ranges: Vec<f32>,
    /// Intensities (may be empty).
    pub intensities: Vec<f32>,
}

impl Message for LaserScan {
    const NAME: &'static str = "sensor_msgs/msg/LaserScan";
    const BODY: &'static str = "std_msgs/Header header\nfloat32 angle_min\nfloat32 angle_max\nfloat32 angle_increment\nfloat32 time_increment\nfloat32 scan_time\nfloat32 range_min\nfloat32 range_max\nfloat32[] ranges\nfloat32[] intensities\n";
    const DEPS: &'static [(&'static str, &'static str)] = &[HEADER, TIME];
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        for v in [
            self.angle_min,
            self.angle_max,
            self.angle_increment,
            self.time_increment,
            self.scan_time,
            self.range_min,
            self.range_max,
        ] {
            w.f32(v);
        }
        w.f32_seq(&self.ranges);
        w.f32_seq(&self.intensities);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            angle_min: r.f32()?,
            angle_max: r.f32()?,
            angle_increment: r.f32()?,
            time_increment: r.f32()?,
            scan_time: r.f32()?,
            range_min: r.f32()?,
            range_max: r.f32()?,
            ranges: r.f32_seq()?,
            intensities: r.f32_seq()?,
        })
    }
}

/// `sensor_msgs/CompressedImage`: one JPEG (or PNG) frame of a camera.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Capture time and the camera's optical frame.
    pub header: Header,
    /// `"jpeg"`, `"png"`, or image_transport's `"bgr8; jpeg compressed bgr8"`.
    pub format: String,
    /// The compressed image.
    pub data: Bytes,
}

impl Message for CompressedImage {
    const NAME: &'static str = "sensor_msgs/msg/CompressedImage";
    const BODY: &'static str = "std_msgs/Header header\nstring format\nuint8[] data\n";
    const DEPS: &'static [(&'static str, &'static str)] = &[HEADER, TIME];
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.string(&self.format);
        w.u8_seq(&self.data.0);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            format: r.string()?,
            data: Bytes(r.u8_seq()?.to_vec()),
        })
    }
}

/// A `uint8[]` that serde moves as one byte string (a length and the bytes
/// in CDR), not element by element: a camera frame is 10⁴–10⁵ of them.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Bytes(pub Vec<u8>);

impl Serialize for Bytes {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(&self.0)
    }
}

impl<'de> Deserialize<'de> for Bytes {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Bytes;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a byte sequence")
            }
            fn visit_bytes<E: serde::de::Error>(self, v: &[u8]) -> Result<Bytes, E> {
                Ok(Bytes(v.to_vec()))
            }
            fn visit_byte_buf<E: serde::de::Error>(self, v: Vec<u8>) -> Result<Bytes, E> {
                Ok(Bytes(v))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut a: A) -> Result<Bytes, A::Error> {
                let mut v = Vec::with_capacity(a.size_hint().unwrap_or(0).min(1 << 20));
                while let Some(b) = a.next_element()? {
                    v.push(b);
                }
                Ok(Bytes(v))
            }
        }
        d.deserialize_byte_buf(V)
    }
}

/// `geometry_msgs/WrenchStamped` (force and torque).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WrenchStamped {
    /// Stamp and frame.
    pub header: Header,
    /// Force, N.
    pub force: Vector3,
    /// Torque, N·m.
    pub torque: Vector3,
}

impl Message for WrenchStamped {
    const NAME: &'static str = "geometry_msgs/msg/WrenchStamped";
    const BODY: &'static str = "std_msgs/Header header\ngeometry_msgs/Wrench wrench\n";
    const DEPS: &'static [(&'static str, &'static str)] = &[HEADER, TIME, WRENCH, VECTOR3];
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        self.force.write(w);
        self.torque.write(w);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            force: Vector3::read(r)?,
            torque: Vector3::read(r)?,
        })
    }
}

/// `geometry_msgs/TwistStamped` (linear and angular velocity).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TwistStamped {
    /// Stamp and frame.
    pub header: Header,
    /// Linear velocity, m/s.
    pub linear: Vector3,
    /// Angular velocity, rad/s.
    pub angular: Vector3,
}

impl Message for TwistStamped {
    const NAME: &'static str = "geometry_msgs/msg/TwistStamped";
    const BODY: &'static str = "std_msgs/Header header\ngeometry_msgs/Twist twist\n";
    const DEPS: &'static [(&'static str, &'static str)] = &[HEADER, TIME, TWIST, VECTOR3];
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        self.linear.write(w);
        self.angular.write(w);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            linear: Vector3::read(r)?,
            angular: Vector3::read(r)?,
        })
    }
}

/// `ackermann_msgs/AckermannDrive`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AckermannDrive {
    /// Steering angle, rad (left positive).
    pub steering_angle: f32,
    /// Steering rate, rad/s (0: as fast as possible).
    pub steering_angle_velocity: f32,
    /// Speed, m/s.
    pub speed: f32,
    /// Acceleration, m/s² (0: as fast as possible).
    pub acceleration: f32,
    /// Jerk, m/s³ (0: as fast as possible).
    pub jerk: f32,
}

/// `ackermann_msgs/AckermannDriveStamped`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AckermannDriveStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The command.
    pub drive: AckermannDrive,
}

impl Message for AckermannDriveStamped {
    const NAME: &'static str = "ackermann_msgs/msg/AckermannDriveStamped";
    const BODY: &'static str = "std_msgs/Header header\nackermann_msgs/AckermannDrive drive\n";
    const DEPS: &'static [(&'static str, &'static str)] = &[HEADER, TIME, ACKERMANN_DRIVE];
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        let d = &self.drive;
        for v in [
            d.steering_angle,
            d.steering_angle_velocity,
            d.speed,
            d.acceleration,
            d.jerk,
        ] {
            w.f32(v);
        }
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            header: Header::read(r)?,
            drive: AckermannDrive {
                steering_angle: r.f32()?,
                steering_angle_velocity: r.f32()?,
                speed: r.f32()?,
                acceleration: r.f32()?,
                jerk: r.f32()?,
            },
        })
    }
}

/// `rcl_interfaces/Log` (what `/rosout` carries).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Log {
    /// When.
    pub stamp: Time,
    /// [`Log::INFO`], [`Log::WARN`], …
    pub level: u8,
    /// The logger's name.
    pub name: String,
    /// The message.
    pub msg: String,
    /// Source file.
    pub file: String,
    /// Function.
    pub function: String,
    /// Line.
    pub line: u32,
}

impl Log {
    /// Debug.
    pub const DEBUG: u8 = 10;
    /// Information.
    pub const INFO: u8 = 20;
    /// A warning.
    pub const WARN: u8 = 30;
    /// An error.
    pub const ERROR: u8 = 40;
    /// A fatal error.
    pub const FATAL: u8 = 50;
}

impl Message for Log {
    const NAME: &'static str = "rcl_interfaces/msg/Log";
    const BODY: &'static str = "byte DEBUG=10\nbyte INFO=20\nbyte WARN=30\nbyte ERROR=40\nbyte FATAL=50\nbuiltin_interfaces/Time stamp\nuint8 level\nstring name\nstring msg\nstring file\nstring function\nuint32 line\n";
    const DEPS: &'static [(&'static str, &'static str)] = &[TIME];
    fn write(&self, w: &mut CdrWriter) {
        self.stamp.write(w);
        w.u8(self.level);
        w.string(&self.name);
        w.string(&self.msg);
        w.string(&self.file);
        w.string(&self.function);
        w.u32(self.line);
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            stamp: Time::read(r)?,
            level: r.u8()?,
            name: r.string()?,
            msg: r.string()?,
            file: r.string()?,
            function: r.string()?,
            line: r.u32()?,
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn header() -> Header {
        Header {
            stamp: Time {
                sec: 1_800_000_000,
                nanosec: 123_456_789,
            },
            frame_id: "phantom".into(),
        }
    }

    fn round_trip<M: Message + PartialEq + std::fmt::Debug>(m: &M) {
        let mut w = CdrWriter::new();
        let bytes = m.encode(&mut w).to_vec();
        assert_eq!(&M::decode(&bytes).unwrap(), m);
        // Every strict prefix is an error, never a panic or a wrong value.
        for cut in 0..bytes.len() {
            assert!(
                M::decode(&bytes[..cut]).is_err(),
                "{} cut at {cut}",
                M::NAME
            );
        }
    }

    #[test]
    fn every_type_round_trips_and_refuses_every_truncation() {
        round_trip(&CompressedImage {
            header: header(),
            format: "jpeg".into(),
            data: Bytes(vec![0xFF, 0xD8, 0, 1, 2, 0xFF, 0xD9]),
        });
        round_trip(&JointState {
            header: header(),
            name: vec!["j1".into(), "j2".into()],
            position: vec![0.1, -0.2],
            velocity: vec![1.0, 2.0],
            effort: vec![],
        });
        round_trip(&Imu {
            header: header(),
            linear_acceleration: [0.1, 0.2, 9.8].into(),
            ..Imu::default()
        });
        round_trip(&Range {
            header: header(),
            radiation_type: Range::ULTRASOUND,
            field_of_view: 0.3,
            min_range: 0.02,
            max_range: 4.0,
            range: 1.5,
        });
        round_trip(&LaserScan {
            header: header(),
            ranges: vec![1.0, 2.0, 3.0],
            ..LaserScan::default()
        });
        round_trip(&WrenchStamped {
            header: header(),
            force: [1.0, 2.0, 3.0].into(),
            ..WrenchStamped::default()
        });
        round_trip(&TwistStamped {
            header: header(),
            linear: [0.5, 0.0, 0.0].into(),
            ..TwistStamped::default()
        });
        round_trip(&AckermannDriveStamped {
            header: header(),
            drive: AckermannDrive {
                speed: 0.7,
                steering_angle: -0.1,
                ..AckermannDrive::default()
            },
        });
        round_trip(&Log {
            stamp: header().stamp,
            level: Log::WARN,
            name: "gateway".into(),
            msg: "e-stop".into(),
            ..Log::default()
        });
    }

    /// Bytes written by hand from the CDR rules, not by this encoder.
    #[test]
    fn joint_state_bytes_match_the_wire_layout() {
        let m = JointState {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "a".into(),
            },
            name: vec![],
            position: vec![1.0],
            velocity: vec![],
            effort: vec![],
        };
        let mut w = CdrWriter::new();
        let mut want = vec![0, 1, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 2, 0, 0, 0, b'a', 0];
        want.extend_from_slice(&[0, 0, 0, 0, 0, 0]); // pad to 4, then name = []
        want.extend_from_slice(&[1, 0, 0, 0]); // position count
        want.extend_from_slice(&1.0f64.to_le_bytes()); // offset 24: aligned to 8
        want.extend_from_slice(&[0, 0, 0, 0, 0, 0, 0, 0]); // velocity, effort = []
        assert_eq!(m.encode(&mut w), want.as_slice());
    }

    #[test]
    fn definitions_name_each_dependency_once() {
        let d = WrenchStamped::definition();
        assert!(d.starts_with("std_msgs/Header header\n"));
        for dep in [
            "MSG: std_msgs/Header\n",
            "MSG: builtin_interfaces/Time\n",
            "MSG: geometry_msgs/Wrench\n",
            "MSG: geometry_msgs/Vector3\n",
        ] {
            assert_eq!(d.matches(dep).count(), 1, "{dep} in {d}");
        }
    }
}
