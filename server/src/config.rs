//! The configuration file (`gateway.toml`): every key, its default, its check.
//!
//! Unknown keys are refused by serde (`deny_unknown_fields`, so a typo is
//! never silently ignored); values are checked by [`Config::validate`], which
//! names the key (`control.rate_hz`). `docs/config.md` documents each key.

use std::net::SocketAddr;
use std::path::Path;

use control_core::params::{ArmGeometry, MAX_SENSORS};
use control_core::{GainError, Gains, Mode};
use serde::{Deserialize, Serialize};

use crate::core::patch;

/// The whole file.
#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// HTTP, WebSocket, auth.
    pub server: ServerConfig,
    /// The control loop's timing.
    pub control: ControlConfig,
    /// The haptic arm and its serial link.
    pub arm: ArmConfig,
    /// The car and its UDP link.
    pub vehicle: VehicleConfig,
    /// Initial gains (a partial gain object; missing keys keep their defaults).
    pub gains: toml::Table,
    /// Initial mode (a partial mode object).
    pub mode: toml::Table,
    /// Session recording (MCAP).
    pub record: RecordConfig,
    /// Camera video.
    pub video: VideoConfig,
}

/// `[video]`: the camera's frames (`docs/video.md`).
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct VideoConfig {
    /// Larger frames from the car are refused (and counted), KiB.
    pub max_frame_kb: usize,
    /// Video viewers (`/ws/video`) served at once.
    pub max_viewers: usize,
    /// The simulated car's camera in `--sim`: `"WxH"` (`"320x240"`, `"640x480"`), or `"off"`.
    pub sim_resolution: String,
    /// Its frame rate, Hz.
    pub sim_fps: f64,
    /// Its JPEG quality, 1–100.
    pub sim_quality: u8,
}

impl Default for VideoConfig {
    fn default() -> Self {
        Self {
            max_frame_kb: 2048,
            max_viewers: 8,
            sim_resolution: "320x240".into(),
            sim_fps: 15.0,
            sim_quality: 75,
        }
    }
}

impl VideoConfig {
    /// `sim_resolution` as `(width, height)`; `None` for `"off"` (or anything unreadable).
    pub fn sim_size(&self) -> Option<(u32, u32)> {
        let (w, h) = self.sim_resolution.split_once(['x', 'X'])?;
        Some((w.trim().parse().ok()?, h.trim().parse().ok()?))
    }

    fn validate(&self) -> Result<(), ConfigError> {
        if !(16..=65_536).contains(&self.max_frame_kb) {
            return Err(bad("video.max_frame_kb", "must be within [16, 65536]"));
        }
        if !(1..=64).contains(&self.max_viewers) {
            return Err(bad("video.max_viewers", "must be within [1, 64]"));
        }
        if self.sim_resolution != "off" {
            let Some((w, h)) = self.sim_size() else {
                return Err(bad(
                    "video.sim_resolution",
                    "must be \"WxH\" (\"320x240\", \"640x480\") or \"off\"",
                ));
            };
            if w % 16 != 0 || h % 16 != 0 || !(160..=1280).contains(&w) || !(112..=960).contains(&h)
            {
                return Err(bad(
                    "video.sim_resolution",
                    "width within [160, 1280] and height within [112, 960], each a multiple of 16",
                ));
            }
        }
        check_range("video.sim_fps", self.sim_fps, 1.0, 60.0)?;
        if !(1..=100).contains(&self.sim_quality) {
            return Err(bad("video.sim_quality", "must be within [1, 100]"));
        }
        Ok(())
    }
}

/// `[record]`: one MCAP file per session (`docs/recording.md`).
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordConfig {
    /// Directory the files go into; recording is off without one (`--record DIR` sets it).
    pub dir: Option<std::path::PathBuf>,
    /// Start a new file past this size, MB.
    pub rotate_mb: f64,
    /// Start a new file past this duration, s.
    pub rotate_s: f64,
    /// Close the chunk and sync the file this often, s: what a `kill -9` or a power cut can lose.
    pub flush_s: f64,
    /// Loop ticks the writer's queue holds before it drops (and counts) them.
    pub queue: usize,
    /// zstd worker threads; 0 compresses on the writer thread itself.
    pub compression_threads: u32,
    /// Camera frames recorded per second at most (by capture time); 0 records none.
    pub video_hz: f64,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            dir: None,
            rotate_mb: 512.0,
            rotate_s: 3600.0,
            flush_s: 1.0,
            queue: 2048,
            compression_threads: 0,
            video_hz: 5.0,
        }
    }
}

impl Config {
    /// The whole configuration as TOML, the operator token blanked (for the recording).
    pub fn to_toml_redacted(&self) -> String {
        let mut c = self.clone();
        if !c.server.token.is_empty() {
            c.server.token = "(redacted)".into();
        }
        toml::to_string(&c).unwrap_or_else(|e| format!("# not serialisable: {e}"))
    }
}

/// `[server]`.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    /// Listen address.
    pub bind: SocketAddr,
    /// Operator token; empty means none (then only a loopback bind is allowed).
    pub token: String,
    /// Extra origins allowed to command the gateway and open `/ws` besides its own.
    pub allowed_origins: Vec<String>,
    /// Extra `Host` names the gateway answers to besides its bound address
    /// and localhost (`name` for any port, `name:port` for one).
    pub allowed_hosts: Vec<String>,
    /// Telemetry broadcast rate, Hz.
    pub telemetry_hz: f64,
    /// Frames buffered per WebSocket client before it starts losing them.
    pub ws_buffer_frames: usize,
    /// How long an operator lease lasts without a command, s.
    pub lease_timeout_s: f64,
    /// A UDP address whose datagrams starting with `ESTOP` latch the
    /// e-stop (none by default); see `server::estop`.
    pub estop_udp: Option<SocketAddr>,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            bind: SocketAddr::from(([127, 0, 0, 1], 8080)),
            token: String::new(),
            allowed_origins: Vec::new(),
            allowed_hosts: Vec::new(),
            telemetry_hz: 50.0,
            ws_buffer_frames: 8,
            lease_timeout_s: 10.0,
            estop_udp: None,
        }
    }
}

/// `[control]`.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// Loop rate, Hz.
    pub rate_hz: f64,
    /// How long before each deadline the loop stops sleeping and spins, µs.
    pub spin_us: u64,
    /// Ask for `SCHED_FIFO` (on by default; needs CAP_SYS_NICE or root, and
    /// falls back to normal scheduling with a one-line warning when refused).
    pub realtime: bool,
    /// `SCHED_FIFO` priority, 1–99.
    pub realtime_priority: i32,
    /// `SCHED_FIFO` priority of the async runtime's threads (HTTP, WebSocket,
    /// the REST e-stop's handler) while `realtime` is on, 0–44 (below the
    /// e-stop threads' 45); 0 leaves them at normal priority.
    pub io_priority: i32,
    /// While `realtime` is on, hold `/dev/cpu_dma_latency` at 0 µs: keep
    /// the CPUs out of deep idle states, from which waking a real-time
    /// thread takes up to milliseconds (a VM's halted vCPU, a laptop's C6).
    /// Costs power; `false` lets the CPUs sleep.
    pub keep_cpus_awake: bool,
    /// Longest `dt` handed to the control law, s; a longer stall is clipped to it.
    pub max_dt_s: f64,
    /// Pin the loop thread to this CPU (Linux); `-1` leaves it to the scheduler.
    pub cpu: i32,
    /// Over this vehicle round trip time-domain passivity runs even with
    /// `mode.feedback.passivity` off, ms.
    pub passivity_rtt_ms: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            rate_hz: 1000.0,
            spin_us: 100,
            realtime: true,
            realtime_priority: 50,
            io_priority: 10,
            keep_cpus_awake: true,
            max_dt_s: 0.02,
            cpu: -1,
            passivity_rtt_ms: control_core::controller::DEFAULT_PASSIVITY_RTT_S * 1e3,
        }
    }
}

/// `[arm]`.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmConfig {
    /// Serial port of the arm's Teensy.
    pub port: String,
    /// Baud rate.
    pub baud: u32,
    /// The link counts as down when no valid frame arrived for this long, ms.
    pub link_timeout_ms: u64,
    /// Upper arm length `a`, m.
    pub a: f64,
    /// Forearm length `b`, m.
    pub b: f64,
    /// Home pose (zero velocity), rad.
    pub q_home: [f64; 3],
    /// Cartesian force limit, N.
    pub force_limit: f64,
    /// Joint angle at zero encoder counts, rad.
    pub joint_offset: [f64; 3],
    /// Encoder counts per motor revolution (after ×4 quadrature).
    pub counts_per_rev: [f64; 3],
    /// Capstan ratio joint/motor; a negative one flips the joint's direction.
    pub gear: [f64; 3],
    /// Grip sensor raw value (0–1023) at or above which the handle is held.
    pub grip_held_above: u16,
    /// Grip sensor raw value at or below which the handle is released.
    pub grip_released_below: u16,
    /// Sign of the steering mapping, +1 or −1 (`control_core::MappingSigns`).
    pub steer_sign: f64,
    /// Sign of the speed mapping, +1 or −1.
    pub speed_sign: f64,
    /// `[min, max]` of each joint angle, rad; a reading outside is a `Fault`.
    pub joint_limits_rad: [[f64; 2]; 3],
    /// Fastest plausible joint speed, rad/s; a faster reported rate is a `Fault`.
    pub max_joint_speed_rad_s: f64,
    /// What drives the motors: the Teensy's own H-bridges, or Roboclaws on their own port.
    pub motors: Motors,
    /// `[arm.roboclaw]`: the Roboclaws, when `motors = "roboclaw"`.
    pub roboclaw: RoboclawKeys,
}

/// `[arm] motors`.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Motors {
    /// The Teensy applies the duties (PWM and direction pins).
    #[default]
    Teensy,
    /// Roboclaws on their own serial port apply them; the Teensy only streams encoders and grip.
    Roboclaw,
}

/// `[arm.roboclaw]`.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RoboclawKeys {
    /// Serial port of the Roboclaws (one line, multi-drop).
    pub port: String,
    /// Baud rate, as set on the Roboclaws (packet serial).
    pub baud: u32,
    /// Packet-serial addresses of the Roboclaws on the line.
    pub addresses: Vec<u8>,
    /// Address of the Roboclaw driving each joint.
    pub joint_address: [u8; 3],
    /// Its motor channel driving each joint, `"m1"` or `"m2"`.
    pub joint_motor: [String; 3],
    /// +1, or −1 when the motor turns its joint the other way.
    pub joint_sign: [i8; 3],
    /// The Roboclaws' own serial timeout, set at start, ms (100 ms steps).
    pub serial_timeout_ms: u64,
    /// How often each Roboclaw's status is read, ms.
    pub status_period_ms: u64,
}

impl Default for RoboclawKeys {
    /// Joints 1 and 2 on 0x80 M1/M2, joint 3 on 0x81 M1, 115200 baud.
    fn default() -> Self {
        Self {
            port: "/dev/ttyUSB0".into(),
            baud: 115_200,
            addresses: vec![0x80, 0x81],
            joint_address: [0x80, 0x80, 0x81],
            joint_motor: ["m1".into(), "m2".into(), "m1".into()],
            joint_sign: [1, 1, 1],
            serial_timeout_ms: 200,
            status_period_ms: 100,
        }
    }
}

impl RoboclawKeys {
    /// The driver's settings for the port at `path` (checked by [`Config::validate`]).
    pub fn motors_config(
        &self,
        path: impl Into<std::path::PathBuf>,
    ) -> drivers::roboclaw::motors::MotorsConfig {
        use drivers::roboclaw::motors::{Channel, JointMotor, MotorsConfig};
        let mut c = MotorsConfig::new(path);
        c.baud = self.baud;
        for i in 0..3 {
            c.joints[i] = JointMotor {
                address: self.joint_address[i],
                channel: if self.joint_motor[i].eq_ignore_ascii_case("m2") {
                    Channel::M2
                } else {
                    Channel::M1
                },
                sign: self.joint_sign[i],
            };
        }
        c.serial_timeout = std::time::Duration::from_millis(self.serial_timeout_ms);
        c.status_period = std::time::Duration::from_millis(self.status_period_ms);
        c
    }

    fn validate(&self) -> Result<(), ConfigError> {
        if self.port.is_empty() {
            return Err(bad("arm.roboclaw.port", "must not be empty"));
        }
        if self.baud == 0 {
            return Err(bad("arm.roboclaw.baud", "must be positive"));
        }
        if self.addresses.is_empty() {
            return Err(bad(
                "arm.roboclaw.addresses",
                "must name at least one Roboclaw",
            ));
        }
        for (i, a) in self.addresses.iter().enumerate() {
            if !(0x80..=0x87).contains(a) {
                return Err(bad(
                    "arm.roboclaw.addresses",
                    format!("{a:#04x} is outside 0x80..=0x87"),
                ));
            }
            if self.addresses[..i].contains(a) {
                return Err(bad(
                    "arm.roboclaw.addresses",
                    format!("{a:#04x} is listed twice"),
                ));
            }
            if !self.joint_address.contains(a) {
                return Err(bad(
                    "arm.roboclaw.addresses",
                    format!("{a:#04x} drives no joint (joint_address)"),
                ));
            }
        }
        for (i, a) in self.joint_address.iter().enumerate() {
            if !self.addresses.contains(a) {
                return Err(bad(
                    "arm.roboclaw.joint_address",
                    format!("joint {i}: {a:#04x} is not in addresses"),
                ));
            }
        }
        for (i, m) in self.joint_motor.iter().enumerate() {
            if !m.eq_ignore_ascii_case("m1") && !m.eq_ignore_ascii_case("m2") {
                return Err(bad(
                    "arm.roboclaw.joint_motor",
                    format!("joint {i}: must be \"m1\" or \"m2\", got {m:?}"),
                ));
            }
        }
        if !(100..=25_500).contains(&self.serial_timeout_ms) {
            return Err(bad(
                "arm.roboclaw.serial_timeout_ms",
                "must be within [100, 25500]",
            ));
        }
        if !(10..=10_000).contains(&self.status_period_ms) {
            return Err(bad(
                "arm.roboclaw.status_period_ms",
                "must be within [10, 10000]",
            ));
        }
        // The mapping as the driver sees it: a motor driving two joints, a zero sign.
        self.motors_config(&self.port)
            .validate()
            .map_err(|e| bad("arm.roboclaw.joint_motor", e))
    }
}

impl ArmConfig {
    /// The plausibility limits these keys describe.
    pub fn limits(&self) -> control_core::plausibility::ArmLimits {
        control_core::plausibility::ArmLimits {
            joint_limits_rad: self.joint_limits_rad,
            max_joint_speed: self.max_joint_speed_rad_s,
        }
    }

    /// The mapping signs these keys describe.
    pub fn signs(&self) -> control_core::MappingSigns {
        control_core::MappingSigns {
            steer: self.steer_sign,
            speed: self.speed_sign,
        }
    }
}

impl Default for ArmConfig {
    fn default() -> Self {
        let g = ArmGeometry::default();
        let c = control_core::Config::default();
        let p = control_core::params::Phantom15::cavusoglu();
        let limits = control_core::plausibility::ArmLimits::default();
        Self {
            port: "/dev/ttyACM0".into(),
            baud: 115_200,
            link_timeout_ms: 50,
            a: g.a,
            b: g.b,
            q_home: c.q_home,
            force_limit: c.force_limit,
            joint_offset: [0.0; 3],
            counts_per_rev: [f64::from(p.counts_per_rev); 3],
            gear: p.gear,
            grip_held_above: 600,
            grip_released_below: 400,
            steer_sign: c.signs.steer,
            speed_sign: c.signs.speed,
            joint_limits_rad: limits.joint_limits_rad,
            max_joint_speed_rad_s: limits.max_joint_speed,
            motors: Motors::Teensy,
            roboclaw: RoboclawKeys::default(),
        }
    }
}

/// One range sensor on the car.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// Direction of the sensor's axis from the car's forward axis, rad, left positive.
    pub bearing: f64,
    /// Obstacle warning threshold, m (initial `obstacle_threshold_m` of this sensor).
    pub threshold: f64,
    /// Longest distance it reports, m (shown by the dashboard).
    #[serde(default = "default_max_range")]
    pub max_range: f64,
}

fn default_max_range() -> f64 {
    4.0
}

/// `[vehicle]`.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleConfig {
    /// The car's UDP address.
    pub address: SocketAddr,
    /// Local UDP address to send from.
    pub local: SocketAddr,
    /// The link counts as down when no valid telemetry arrived for this long, ms.
    pub link_timeout_ms: u64,
    /// Commands sent to the car per second (the e-stop waits at most one period).
    pub command_rate_hz: f64,
    /// Heartbeats sent per second.
    pub heartbeat_rate_hz: f64,
    /// What the accelerometer reads at rest on level ground, m/s².
    pub accel_at_rest: [f64; 3],
    /// The range sensors, in the order the car reports them.
    pub sensors: Vec<SensorConfig>,
    /// The pre-shared key of the authenticated link (`teleop-gateway keygen FILE` writes one; mode 0600).
    pub key_file: Option<std::path::PathBuf>,
    /// Run the link with the well-known all-zero key: anyone on the network can drive the car. Bench only.
    pub insecure: bool,
    /// Link id, the same on the car (MAVLink's link id: tells two links sharing a key apart).
    pub link_id: u8,
    /// Which link reaches the car: our UDP protocol, or ROS 2 (`[vehicle.ros2]`).
    pub link: VehicleLinkKind,
    /// Braking deceleration the car surely reaches, m/s² (the speed governor's).
    pub brake_decel_m_s2: f64,
    /// Distance the governor keeps from an obstacle, m.
    pub stop_margin_m: f64,
    /// The ESC's and drivetrain's lag, ms, added to the command period and the link's age.
    pub esc_lag_ms: u64,
    /// Closing speed at which the `ttc` obstacle law reads as `distance`, m/s.
    pub ttc_ref_speed_m_s: f64,
    /// The ROS 2 link (`link = "ros2"`).
    pub ros2: Ros2Config,
}

/// `vehicle.link`.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum VehicleLinkKind {
    /// The authenticated UDP protocol (`docs/protocols/vehicle.md`).
    #[default]
    Udp,
    /// ROS 2 over DDS: a car running ROS 2 (F1TENTH's topics).
    Ros2,
}

/// Delivery of one ROS 2 topic (`[vehicle.ros2.qos]`).
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum Ros2Delivery {
    /// Lost samples stay lost; nothing waits (sensor data).
    BestEffort,
    /// Lost samples are resent (commands).
    Reliable,
}

/// `[vehicle.ros2.qos]`: delivery per topic, as the F1TENTH stack uses them.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Qos {
    /// The drive topic.
    pub drive: Ros2Delivery,
    /// The e-stop topic (always transient local).
    pub estop: Ros2Delivery,
    /// The IMU.
    pub imu: Ros2Delivery,
    /// The lidar.
    pub scan: Ros2Delivery,
    /// Odometry.
    pub odom: Ros2Delivery,
    /// The range topics.
    pub ranges: Ros2Delivery,
    /// The camera.
    pub camera: Ros2Delivery,
}

impl Default for Ros2Qos {
    fn default() -> Self {
        use Ros2Delivery::{BestEffort, Reliable};
        Self {
            drive: Reliable,
            estop: Reliable,
            imu: BestEffort,
            scan: BestEffort,
            odom: BestEffort,
            ranges: BestEffort,
            camera: BestEffort,
        }
    }
}

/// `[vehicle.ros2]`: the ROS 2 link's domain, topics, frames and limits.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Config {
    /// DDS domain (the car's `ROS_DOMAIN_ID`).
    pub domain_id: u16,
    /// Local addresses DDS may use for discovery and data (empty: every interface).
    pub interfaces: Vec<std::net::IpAddr>,
    /// The gateway's node name.
    pub node_name: String,
    /// `ackermann_msgs/msg/AckermannDriveStamped` out.
    pub drive_topic: String,
    /// `std_msgs/msg/Bool` out, true while e-stopped.
    pub estop_topic: String,
    /// `sensor_msgs/msg/Imu` in; its freshness is the link's.
    pub imu_topic: String,
    /// `sensor_msgs/msg/LaserScan` in ("" : no lidar).
    pub scan_topic: String,
    /// `nav_msgs/msg/Odometry` in, for the wheel speed ("" : none).
    pub odom_topic: String,
    /// `sensor_msgs/msg/Range` in, one per `[[vehicle.sensors]]` entry, in order (may be fewer).
    pub range_topics: Vec<String>,
    /// `frame_id` put on drive messages.
    pub drive_frame_id: String,
    /// Accepted IMU `frame_id` ("" : any).
    pub imu_frame_id: String,
    /// Accepted scan `frame_id` ("" : any).
    pub scan_frame_id: String,
    /// Accepted odometry `child_frame_id` ("" : any).
    pub odom_child_frame_id: String,
    /// Accepted `frame_id` per range topic (empty list: any).
    pub range_frame_ids: Vec<String>,
    /// Lidar returns within each sensor's bearing ± this count as that sensor's, degrees (0: lidar unused).
    pub lidar_sector_deg: f64,
    /// A scan, range or odometry message older than this no longer counts, ms.
    pub sensor_timeout_ms: u64,
    /// Most IMU messages per second taken; beyond is a flood, refused.
    pub imu_max_hz: f64,
    /// Most scans per second taken.
    pub scan_max_hz: f64,
    /// Most odometry or range messages per second taken, per topic.
    pub other_max_hz: f64,
    /// Delivery per topic.
    pub qos: Ros2Qos,
    /// `sensor_msgs/CompressedImage` (JPEG) in, from the car's camera; `""` for none.
    pub camera_topic: String,
    /// The car's DDS participant, as the 24 hex digits of its GUID prefix:
    /// only its writers are accepted ("" : each topic accepts the first
    /// writer it hears, and another one while it is live is a Fault).
    pub car_participant: String,
    /// Topics (of those above) on which more than one writer is expected:
    /// every writer is accepted, each under a rate limit of its own, and none
    /// is a Fault. Empty by default: a second writer anywhere is a Fault.
    pub shared_topics: Vec<String>,
}

impl Default for Ros2Config {
    fn default() -> Self {
        Self {
            domain_id: 0,
            interfaces: Vec::new(),
            node_name: "teleop_gateway".into(),
            drive_topic: "/drive".into(),
            estop_topic: "/teleop/estop".into(),
            imu_topic: "/sensors/imu/raw".into(),
            scan_topic: "/scan".into(),
            odom_topic: "/odom".into(),
            range_topics: Vec::new(),
            drive_frame_id: "base_link".into(),
            imu_frame_id: String::new(),
            scan_frame_id: String::new(),
            odom_child_frame_id: String::new(),
            range_frame_ids: Vec::new(),
            lidar_sector_deg: 15.0,
            sensor_timeout_ms: 300,
            imu_max_hz: 1000.0,
            scan_max_hz: 50.0,
            other_max_hz: 200.0,
            qos: Ros2Qos::default(),
            camera_topic: "/camera/image_raw/compressed".into(),
            car_participant: String::new(),
            shared_topics: Vec::new(),
        }
    }
}

impl Ros2Config {
    /// [`Self::car_participant`] as bytes (`None` when empty or not 24 hex digits).
    pub fn car_participant_prefix(&self) -> Option<[u8; 12]> {
        let t = self.car_participant.trim();
        if t.len() != 24 || !t.bytes().all(|b| b.is_ascii_hexdigit()) {
            return None;
        }
        let mut out = [0u8; 12];
        for (i, o) in out.iter_mut().enumerate() {
            *o = u8::from_str_radix(&t[2 * i..2 * i + 2], 16).ok()?;
        }
        Some(out)
    }

    /// The link's topics of [`Self::shared_topics`].
    pub fn shared(&self) -> Vec<control_core::VehicleTopic> {
        use control_core::VehicleTopic as T;
        let mut out = Vec::new();
        for t in &self.shared_topics {
            if *t == self.imu_topic {
                out.push(T::Imu);
            }
            if *t == self.scan_topic {
                out.push(T::Scan);
            }
            if *t == self.odom_topic {
                out.push(T::Odom);
            }
            if *t == self.drive_topic {
                out.push(T::Drive);
            }
            if *t == self.estop_topic {
                out.push(T::Estop);
            }
            for (i, r) in self.range_topics.iter().enumerate() {
                if t == r {
                    out.push(T::Range(u8::try_from(i).unwrap_or(u8::MAX)));
                }
            }
        }
        out
    }
}

/// A ROS 2 topic name as this link takes it: absolute, `/`-separated words
/// of letters, digits and `_`, none starting with a digit.
fn valid_topic(t: &str) -> bool {
    t.strip_prefix('/').is_some_and(|rest| {
        !rest.is_empty()
            && rest.split('/').all(|w| {
                !w.is_empty()
                    && !w.starts_with(|c: char| c.is_ascii_digit())
                    && w.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
            })
    })
}

impl Default for VehicleConfig {
    fn default() -> Self {
        use std::f64::consts::{FRAC_PI_2, PI};
        let sensors = [0.0, FRAC_PI_2, -FRAC_PI_2, PI]
            .into_iter()
            .map(|bearing| SensorConfig {
                bearing,
                threshold: 0.5,
                max_range: default_max_range(),
            })
            .collect();
        Self {
            address: SocketAddr::from(([192, 168, 4, 1], 4210)),
            local: SocketAddr::from(([0, 0, 0, 0], 0)),
            link_timeout_ms: 200,
            command_rate_hz: 1000.0,
            heartbeat_rate_hz: 10.0,
            accel_at_rest: control_core::Config::default().accel_at_rest,
            sensors,
            key_file: None,
            insecure: false,
            link_id: 0,
            link: VehicleLinkKind::Udp,
            brake_decel_m_s2: 2.0,
            stop_margin_m: 0.3,
            esc_lag_ms: 250,
            ttc_ref_speed_m_s: 0.5,
            ros2: Ros2Config::default(),
        }
    }
}

/// A configuration that failed to load: which key and why.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read {path}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not TOML, an unknown key, or a value of the wrong type (toml names the key).
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// toml's message, naming the key and line.
        message: String,
    },
    /// A value outside its range.
    #[error("config key `{key}`: {reason}")]
    Value {
        /// Dotted key, e.g. `control.rate_hz`.
        key: String,
        /// Why.
        reason: String,
    },
}

/// Largest configuration or scene file read, bytes (a `gateway.toml` is a
/// few KiB): `--config /dev/zero` must not read forever.
pub const MAX_FILE_BYTES: u64 = 1 << 20;

/// Read a regular file of at most `max` bytes whole. Devices, FIFOs and
/// directories are refused before they are opened (reading `/dev/zero` or
/// `/dev/urandom` never ends), and a bigger file is refused, not truncated.
pub fn read_small_file(path: &Path, max: u64) -> std::io::Result<String> {
    use std::io::{Error, ErrorKind, Read as _};
    let not_regular = || {
        Error::new(
            ErrorKind::InvalidInput,
            "not a regular file (devices, FIFOs and directories are refused)",
        )
    };
    let too_big = || Error::new(ErrorKind::InvalidInput, format!("larger than {max} bytes"));
    // stat first: opening a FIFO would block until someone writes to it.
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(not_regular());
    }
    if meta.len() > max {
        return Err(too_big());
    }
    let file = std::fs::File::open(path)?;
    // The path may have been swapped between the stat and the open.
    if !file.metadata()?.is_file() {
        return Err(not_regular());
    }
    let mut text = String::new();
    file.take(max + 1).read_to_string(&mut text)?;
    if text.len() as u64 > max {
        return Err(too_big());
    }
    Ok(text)
}

#[cfg(target_os = "linux")]
fn check_cpu(cpu: usize) -> Result<(), ConfigError> {
    let allowed = allowed_cpus().map_err(|e| {
        bad(
            "control.cpu",
            format!("cannot read this process's CPUs to check it: {e}"),
        )
    })?;
    if allowed.contains(&cpu) {
        return Ok(());
    }
    let list: Vec<String> = allowed.iter().map(usize::to_string).collect();
    Err(bad(
        "control.cpu",
        format!(
            "CPU {cpu} does not exist or this process may not run on it (allowed: {}); \
             use one of those, or -1 for no pinning",
            list.join(", ")
        ),
    ))
}

#[cfg(not(target_os = "linux"))]
fn check_cpu(_cpu: usize) -> Result<(), ConfigError> {
    Err(bad(
        "control.cpu",
        "pinning is only supported on Linux; use -1",
    ))
}

/// The CPUs this process may run on (its affinity mask), in order.
#[cfg(target_os = "linux")]
pub fn allowed_cpus() -> std::io::Result<Vec<usize>> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; sched_getaffinity
    // fills it for this process, CPU_ISSET only reads it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok((0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect())
    }
}

fn bad(key: &str, reason: impl Into<String>) -> ConfigError {
    ConfigError::Value {
        key: key.to_string(),
        reason: reason.into(),
    }
}

fn check_range(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if !v.is_finite() || v < lo || v > hi {
        return Err(bad(key, format!("must be within [{lo}, {hi}], got {v}")));
    }
    Ok(())
}

impl Config {
    /// Read, parse and check a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = read_small_file(path, MAX_FILE_BYTES).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text).map_err(|e| match e {
            ConfigError::Parse { message, .. } => ConfigError::Parse {
                path: path.display().to_string(),
                message,
            },
            other => other,
        })
    }

    /// Parse and check TOML text.
    pub fn parse(text: &str) -> Result<Self, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: "config".into(),
            message: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Check what depends on this machine, not only on the file: the loop's
    /// CPU (`control.cpu`) must be one this process may run on.
    pub fn check_host(&self) -> Result<(), ConfigError> {
        let Ok(cpu) = usize::try_from(self.control.cpu) else {
            return Ok(());
        };
        check_cpu(cpu)
    }

    /// Check every value, naming the first bad key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let s = &self.server;
        check_range("server.telemetry_hz", s.telemetry_hz, 0.5, 500.0)?;
        if !(1..=1024).contains(&s.ws_buffer_frames) {
            return Err(bad("server.ws_buffer_frames", "must be within [1, 1024]"));
        }
        check_range("server.lease_timeout_s", s.lease_timeout_s, 0.5, 3600.0)?;
        let c = &self.control;
        check_range("control.rate_hz", c.rate_hz, 10.0, 10_000.0)?;
        let period_us = 1e6 / c.rate_hz;
        if c.spin_us as f64 >= period_us {
            return Err(bad(
                "control.spin_us",
                format!("must be shorter than the period ({period_us:.0} µs)"),
            ));
        }
        if !(1..=99).contains(&c.realtime_priority) {
            return Err(bad("control.realtime_priority", "must be within [1, 99]"));
        }
        // Below the threads that carry a stop, so HTTP work never delays one.
        if !(0..crate::core::control::ESTOP_PRIORITY).contains(&c.io_priority) {
            return Err(bad(
                "control.io_priority",
                format!(
                    "must be within [0, {}] (below the e-stop threads)",
                    crate::core::control::ESTOP_PRIORITY - 1
                ),
            ));
        }
        check_range("control.max_dt_s", c.max_dt_s, 1.0 / c.rate_hz, 1.0)?;
        check_range(
            "control.passivity_rtt_ms",
            c.passivity_rtt_ms,
            0.0,
            10_000.0,
        )?;
        if !(-1..=1023).contains(&c.cpu) {
            return Err(bad("control.cpu", "must be a CPU number, or -1 for none"));
        }
        let a = &self.arm;
        if a.port.is_empty() {
            return Err(bad("arm.port", "must not be empty"));
        }
        if a.baud == 0 {
            return Err(bad("arm.baud", "must be positive"));
        }
        if !(1..=10_000).contains(&a.link_timeout_ms) {
            return Err(bad("arm.link_timeout_ms", "must be within [1, 10000]"));
        }
        if a.motors == Motors::Roboclaw {
            a.roboclaw.validate()?;
        }
        check_range("arm.a", a.a, 0.01, 2.0)?;
        check_range("arm.b", a.b, 0.01, 2.0)?;
        for (i, q) in a.q_home.iter().enumerate() {
            check_range(
                &format!("arm.q_home[{i}]"),
                *q,
                -std::f64::consts::PI,
                std::f64::consts::PI,
            )?;
        }
        check_range("arm.force_limit", a.force_limit, 0.0, 50.0)?;
        for (key, sign) in [
            ("arm.steer_sign", a.steer_sign),
            ("arm.speed_sign", a.speed_sign),
        ] {
            if sign.abs() != 1.0 {
                return Err(bad(key, "must be 1 or -1"));
            }
        }
        for i in 0..3 {
            let pi = std::f64::consts::PI;
            check_range(
                &format!("arm.joint_offset[{i}]"),
                a.joint_offset[i],
                -pi,
                pi,
            )?;
            check_range(
                &format!("arm.counts_per_rev[{i}]"),
                a.counts_per_rev[i],
                1.0,
                1e7,
            )?;
            if !a.gear[i].is_finite() || a.gear[i].abs() < 0.01 || a.gear[i].abs() > 1000.0 {
                return Err(bad(
                    &format!("arm.gear[{i}]"),
                    format!(
                        "must be within ±[0.01, 1000] (negative flips the joint), got {}",
                        a.gear[i]
                    ),
                ));
            }
        }
        for (i, [lo, hi]) in a.joint_limits_rad.iter().enumerate() {
            let key = format!("arm.joint_limits_rad[{i}]");
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(bad(
                    &key,
                    format!("must be [min, max] with min < max, got [{lo}, {hi}]"),
                ));
            }
            if !(*lo..=*hi).contains(&a.q_home[i]) {
                return Err(bad(
                    &format!("arm.q_home[{i}]"),
                    format!("must lie inside {key} = [{lo}, {hi}], got {}", a.q_home[i]),
                ));
            }
        }
        check_range(
            "arm.max_joint_speed_rad_s",
            a.max_joint_speed_rad_s,
            0.1,
            1000.0,
        )?;
        if a.grip_held_above > 1023 || a.grip_released_below >= a.grip_held_above {
            return Err(bad(
                "arm.grip_released_below",
                "must be below arm.grip_held_above, both within 0–1023",
            ));
        }
        let v = &self.vehicle;
        if !(1..=10_000).contains(&v.link_timeout_ms) {
            return Err(bad("vehicle.link_timeout_ms", "must be within [1, 10000]"));
        }
        check_range("vehicle.command_rate_hz", v.command_rate_hz, 1.0, 2000.0)?;
        check_range("vehicle.heartbeat_rate_hz", v.heartbeat_rate_hz, 0.1, 100.0)?;
        for (i, x) in v.accel_at_rest.iter().enumerate() {
            check_range(&format!("vehicle.accel_at_rest[{i}]"), *x, -50.0, 50.0)?;
        }
        if v.sensors.is_empty() {
            return Err(bad(
                "vehicle.sensors",
                "at least one range sensor is needed: without one the obstacle force and warning \
                 would silently never act",
            ));
        }
        if v.sensors.len() > MAX_SENSORS {
            return Err(bad(
                "vehicle.sensors",
                format!("at most {MAX_SENSORS} sensors, got {}", v.sensors.len()),
            ));
        }
        let (lo, hi) = gain_range("obstacle_threshold_m");
        for (i, sensor) in v.sensors.iter().enumerate() {
            let pi = std::f64::consts::PI;
            check_range(
                &format!("vehicle.sensors[{i}].bearing"),
                sensor.bearing,
                -pi,
                pi,
            )?;
            check_range(
                &format!("vehicle.sensors[{i}].threshold"),
                sensor.threshold,
                lo,
                hi,
            )?;
            check_range(
                &format!("vehicle.sensors[{i}].max_range"),
                sensor.max_range,
                0.01,
                100.0,
            )?;
        }
        let r = &self.record;
        check_range("record.rotate_mb", r.rotate_mb, 1.0, 1e6)?;
        check_range("record.rotate_s", r.rotate_s, 10.0, 86_400.0)?;
        check_range("record.flush_s", r.flush_s, 0.05, 10.0)?;
        if !(64..=65_536).contains(&r.queue) {
            return Err(bad("record.queue", "must be within [64, 65536]"));
        }
        if r.compression_threads > 16 {
            return Err(bad("record.compression_threads", "must be within [0, 16]"));
        }
        check_range("vehicle.brake_decel_m_s2", v.brake_decel_m_s2, 0.1, 50.0)?;
        check_range("vehicle.stop_margin_m", v.stop_margin_m, 0.0, 10.0)?;
        if v.esc_lag_ms > 5_000 {
            return Err(bad("vehicle.esc_lag_ms", "must be within [0, 5000]"));
        }
        check_range("vehicle.ttc_ref_speed_m_s", v.ttc_ref_speed_m_s, 0.05, 10.0)?;
        self.validate_ros2()?;
        self.video.validate()?;
        check_range("record.video_hz", self.record.video_hz, 0.0, 60.0)?;
        self.initial_gains()?;
        self.initial_mode(Mode::default())?;
        Ok(())
    }

    fn validate_ros2(&self) -> Result<(), ConfigError> {
        let r = &self.vehicle.ros2;
        if r.domain_id > 232 {
            return Err(bad("vehicle.ros2.domain_id", "must be within [0, 232]"));
        }
        let required = [
            ("vehicle.ros2.drive_topic", &r.drive_topic),
            ("vehicle.ros2.estop_topic", &r.estop_topic),
            ("vehicle.ros2.imu_topic", &r.imu_topic),
        ];
        let optional = [
            ("vehicle.ros2.scan_topic", &r.scan_topic),
            ("vehicle.ros2.odom_topic", &r.odom_topic),
            ("vehicle.ros2.camera_topic", &r.camera_topic),
        ];
        let named = required
            .into_iter()
            .chain(optional.into_iter().filter(|(_, t)| !t.is_empty()));
        for (key, t) in named {
            if !valid_topic(t) {
                return Err(bad(
                    key,
                    format!("{t:?} is not an absolute ROS 2 topic name (/word/word)"),
                ));
            }
        }
        for (i, t) in r.range_topics.iter().enumerate() {
            if !valid_topic(t) {
                return Err(bad(
                    &format!("vehicle.ros2.range_topics[{i}]"),
                    format!("{t:?} is not an absolute ROS 2 topic name"),
                ));
            }
        }
        if r.range_topics.len() > self.vehicle.sensors.len() {
            return Err(bad(
                "vehicle.ros2.range_topics",
                "one topic per [[vehicle.sensors]] entry at most, in the same order",
            ));
        }
        if !r.range_frame_ids.is_empty() && r.range_frame_ids.len() != r.range_topics.len() {
            return Err(bad(
                "vehicle.ros2.range_frame_ids",
                "empty, or one per range topic",
            ));
        }
        if r.node_name.is_empty()
            || !r
                .node_name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_')
        {
            return Err(bad("vehicle.ros2.node_name", "letters, digits and _ only"));
        }
        check_range(
            "vehicle.ros2.lidar_sector_deg",
            r.lidar_sector_deg,
            0.0,
            180.0,
        )?;
        if !(1..=10_000).contains(&r.sensor_timeout_ms) {
            return Err(bad(
                "vehicle.ros2.sensor_timeout_ms",
                "must be within [1, 10000]",
            ));
        }
        if !r.car_participant.is_empty() && r.car_participant_prefix().is_none() {
            return Err(bad(
                "vehicle.ros2.car_participant",
                "the 24 hex digits of the car participant's GUID prefix, or empty",
            ));
        }
        let ours = [
            &r.drive_topic,
            &r.estop_topic,
            &r.imu_topic,
            &r.scan_topic,
            &r.odom_topic,
            &r.camera_topic,
        ];
        for (i, t) in r.shared_topics.iter().enumerate() {
            if t.is_empty() || !(ours.contains(&t) || r.range_topics.contains(t)) {
                return Err(bad(
                    &format!("vehicle.ros2.shared_topics[{i}]"),
                    format!("{t:?} is not one of the link's topics"),
                ));
            }
        }
        check_range("vehicle.ros2.imu_max_hz", r.imu_max_hz, 1.0, 100_000.0)?;
        check_range("vehicle.ros2.scan_max_hz", r.scan_max_hz, 1.0, 10_000.0)?;
        check_range("vehicle.ros2.other_max_hz", r.other_max_hz, 1.0, 100_000.0)?;
        if self.vehicle.link == VehicleLinkKind::Ros2
            && r.scan_topic.is_empty()
            && r.range_topics.len() < self.vehicle.sensors.len()
        {
            return Err(bad(
                "vehicle.ros2.range_topics",
                "with no scan_topic every [[vehicle.sensors]] entry needs a range topic: \
                 a sensor with no source would always read as missing",
            ));
        }
        Ok(())
    }

    /// The control law's fixed configuration.
    pub fn core_config(&self) -> control_core::Config {
        let mut core = control_core::Config {
            geometry: ArmGeometry {
                a: self.arm.a,
                b: self.arm.b,
            },
            q_home: self.arm.q_home,
            signs: self.arm.signs(),
            force_limit: self.arm.force_limit,
            arm_limits: self.arm.limits(),
            accel_at_rest: self.vehicle.accel_at_rest,
            n_sensors: self.vehicle.sensors.len(),
            passivity_rtt_s: self.control.passivity_rtt_ms * 1e-3,
            governor: control_core::GovernorParams {
                brake_decel: self.vehicle.brake_decel_m_s2,
                margin: self.vehicle.stop_margin_m,
                latency_s: 1.0 / self.vehicle.command_rate_hz
                    + self.vehicle.esc_lag_ms as f64 / 1000.0,
                ttc_ref_speed: self.vehicle.ttc_ref_speed_m_s,
            },
            ..control_core::Config::default()
        };
        for (slot, sensor) in core.sensors.iter_mut().zip(&self.vehicle.sensors) {
            slot.bearing = sensor.bearing;
        }
        core
    }

    /// Default gains, then the sensors' thresholds, then `[gains]`.
    pub fn initial_gains(&self) -> Result<Gains, ConfigError> {
        let mut gains = Gains::default();
        for (slot, sensor) in gains
            .obstacle_threshold_m
            .iter_mut()
            .zip(&self.vehicle.sensors)
        {
            *slot = sensor.threshold;
        }
        let patch = toml_to_json(&self.gains);
        patch::gains(&gains, self.vehicle.sensors.len(), &patch)
            .map_err(|errors| field_error("gains", &errors))
    }

    /// `base` (the run mode's default), then `[mode]`.
    pub fn initial_mode(&self, base: Mode) -> Result<Mode, ConfigError> {
        let patch = toml_to_json(&self.mode);
        patch::mode(&base, &patch).map_err(|errors| field_error("mode", &errors))
    }
}

fn field_error(section: &str, errors: &[GainError]) -> ConfigError {
    match errors.first() {
        Some(e) => bad(&format!("{section}.{}", e.field), e.reason.clone()),
        None => bad(section, "invalid"),
    }
}

fn gain_range(name: &str) -> (f64, f64) {
    Gains::RANGES
        .iter()
        .find(|(n, _, _)| *n == name)
        .map(|&(_, lo, hi)| (lo, hi))
        .unwrap_or((0.0, f64::MAX))
}

fn toml_to_json(table: &toml::Table) -> serde_json::Value {
    fn conv(v: &toml::Value) -> serde_json::Value {
        match v {
            toml::Value::String(s) => serde_json::Value::String(s.clone()),
            toml::Value::Integer(i) => serde_json::Value::from(*i),
            toml::Value::Float(f) => serde_json::Number::from_f64(*f)
                .map(serde_json::Value::Number)
                // NaN/inf: a string, so the patch refuses it as "not a number".
                .unwrap_or_else(|| serde_json::Value::String(f.to_string())),
            toml::Value::Boolean(b) => serde_json::Value::Bool(*b),
            toml::Value::Datetime(d) => serde_json::Value::String(d.to_string()),
            toml::Value::Array(a) => serde_json::Value::Array(a.iter().map(conv).collect()),
            toml::Value::Table(t) => {
                serde_json::Value::Object(t.iter().map(|(k, v)| (k.clone(), conv(v))).collect())
            }
        }
    }
    serde_json::Value::Object(table.iter().map(|(k, v)| (k.clone(), conv(v))).collect())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn a_ros2_car_needs_only_its_link_and_topic_names() {
        let c = Config::parse(
            "[vehicle]\nlink = \"ros2\"\n[vehicle.ros2]\ndrive_topic = \"/ackermann_cmd\"\n\
             imu_topic = \"/imu\"\n[vehicle.ros2.qos]\nimu = \"reliable\"\n",
        )
        .unwrap();
        assert_eq!(c.vehicle.link, VehicleLinkKind::Ros2);
        assert_eq!(c.vehicle.ros2.drive_topic, "/ackermann_cmd");
        assert_eq!(c.vehicle.ros2.scan_topic, "/scan");
        assert_eq!(c.vehicle.ros2.qos.imu, Ros2Delivery::Reliable);
        assert_eq!(Config::default().vehicle.link, VehicleLinkKind::Udp);
    }

    #[test]
    fn bad_ros2_keys_are_refused_naming_the_key() {
        for (text, key) in [
            (
                "[vehicle.ros2]\ndrive_topic = \"drive\"\n",
                "vehicle.ros2.drive_topic",
            ),
            (
                "[vehicle.ros2]\nimu_topic = \"/a//b\"\n",
                "vehicle.ros2.imu_topic",
            ),
            (
                "[vehicle.ros2]\ndomain_id = 300\n",
                "vehicle.ros2.domain_id",
            ),
            (
                "[vehicle.ros2]\nrange_topics = [\"/a\", \"/b\", \"/c\", \"/d\", \"/e\"]\n",
                "vehicle.ros2.range_topics",
            ),
            (
                "[vehicle]\nlink = \"ros2\"\n[vehicle.ros2]\nscan_topic = \"\"\n",
                "vehicle.ros2.range_topics",
            ),
            (
                "[vehicle.ros2]\nlidar_sector_deg = -1.0\n",
                "vehicle.ros2.lidar_sector_deg",
            ),
        ] {
            let e = Config::parse(text).unwrap_err();
            assert!(
                matches!(&e, ConfigError::Value { key: k, .. } if k == key),
                "{text}: {e}"
            );
        }
        assert!(Config::parse("[vehicle]\nlink = \"mavlink\"\n").is_err());
    }

    #[test]
    fn no_range_sensor_is_refused_naming_the_key() {
        let e = Config::parse("[vehicle]\nsensors = []\n").unwrap_err();
        assert!(
            matches!(&e, ConfigError::Value { key, .. } if key == "vehicle.sensors"),
            "{e}"
        );
    }

    #[test]
    fn only_small_regular_files_are_read() {
        let err = |p: &str, max| read_small_file(Path::new(p), max).unwrap_err().to_string();
        assert!(err("/dev/zero", MAX_FILE_BYTES).contains("not a regular file"));
        assert!(err("/", MAX_FILE_BYTES).contains("not a regular file"));
        let path = std::env::temp_dir().join(format!("config-cap-{}.toml", std::process::id()));
        std::fs::write(&path, "0123456789").unwrap();
        assert_eq!(read_small_file(&path, 10).unwrap(), "0123456789");
        assert!(
            read_small_file(&path, 9)
                .unwrap_err()
                .to_string()
                .contains("larger than 9 bytes")
        );
        let _ = std::fs::remove_file(path);
    }

    #[test]
    fn the_loop_cpu_must_be_one_this_process_runs_on() {
        let mut c = Config::default();
        assert!(c.check_host().is_ok(), "-1: no pinning");
        let allowed = allowed_cpus().unwrap();
        c.control.cpu = i32::try_from(allowed[0]).unwrap();
        assert!(c.check_host().is_ok());
        let missing = (0..1024).find(|n| !allowed.contains(n)).unwrap();
        c.control.cpu = i32::try_from(missing).unwrap();
        assert!(
            c.check_host()
                .unwrap_err()
                .to_string()
                .contains("control.cpu")
        );
    }

    #[test]
    fn roboclaw_keys_are_checked_only_when_roboclaws_drive_the_motors() {
        let c = Config::parse("[arm]\nmotors = \"roboclaw\"\n").unwrap();
        assert_eq!(c.arm.motors, Motors::Roboclaw);
        let m = c.arm.roboclaw.motors_config("/dev/x");
        assert_eq!(m.joints[1].address, 0x80);
        assert_eq!(m.joints[1].channel, drivers::roboclaw::motors::Channel::M2);
        let key = |toml: &str| match Config::parse(toml).unwrap_err() {
            ConfigError::Value { key, reason } => format!("{key}: {reason}"),
            e => e.to_string(),
        };
        let rc = "[arm]\nmotors = \"roboclaw\"\n[arm.roboclaw]\n";
        assert!(key(&format!("{rc}addresses = [0x80, 0x88]\n")).contains("0x88 is outside"));
        assert!(
            key(&format!("{rc}addresses = [0x80]\n")).contains("joint 2: 0x81 is not in addresses")
        );
        assert!(
            key(&format!("{rc}joint_motor = [\"m1\", \"m1\", \"m1\"]\n")).contains("both on 0x80")
        );
        assert!(key(&format!("{rc}joint_motor = [\"m1\", \"m3\", \"m1\"]\n")).contains("joint 1"));
        assert!(key(&format!("{rc}joint_sign = [1, 0, 1]\n")).contains("sign"));
        assert!(key(&format!("{rc}serial_timeout_ms = 50\n")).contains("serial_timeout_ms"));
        // With the Teensy driving, the [arm.roboclaw] keys are not in use and not checked.
        assert!(Config::parse("[arm.roboclaw]\naddresses = [0x90]\n").is_ok());
    }

    #[test]
    fn empty_file_gives_the_documented_defaults() {
        let c = Config::parse("").unwrap();
        assert_eq!(c.control.rate_hz, 1000.0);
        assert_eq!(c.server.telemetry_hz, 50.0);
        assert_eq!(c.vehicle.sensors.len(), 4);
        assert_eq!(c.initial_gains().unwrap(), Gains::default());
        assert_eq!(
            c.core_config().arm_limits,
            control_core::plausibility::ArmLimits::default()
        );
    }

    #[test]
    fn arm_limits_come_through() {
        let c = Config::parse(
            "[arm]\njoint_limits_rad = [[-1.0, 1.0], [-0.5, 0.5], [-0.25, 2.0]]\nmax_joint_speed_rad_s = 20.0\n",
        )
        .unwrap();
        let l = c.core_config().arm_limits;
        assert_eq!(l.joint_limits_rad[2], [-0.25, 2.0]);
        assert_eq!(l.max_joint_speed, 20.0);
    }

    #[test]
    fn unknown_key_is_refused_by_name() {
        let e = Config::parse("[control]\nrate = 500\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("rate"), "{e}");
        let e = Config::parse("[nonsense]\n").unwrap_err().to_string();
        assert!(e.contains("nonsense"), "{e}");
    }

    #[test]
    fn bad_values_name_their_key() {
        let cases = [
            ("[control]\nrate_hz = 0.0\n", "control.rate_hz"),
            ("[control]\nspin_us = 5000\n", "control.spin_us"),
            ("[server]\ntelemetry_hz = -1.0\n", "server.telemetry_hz"),
            ("[gains]\nkp = -3.0\n", "gains.kp"),
            ("[gains]\nkp = nan\n", "gains.kp"),
            ("[gains]\nwhat = 1.0\n", "gains.what"),
            ("[mode]\ndrive = \"fast\"\n", "mode.drive"),
            ("[arm]\nsteer_sign = 0.5\n", "arm.steer_sign"),
            ("[arm]\nspeed_sign = 0\n", "arm.speed_sign"),
            (
                "[arm]\njoint_limits_rad = [[1.0, -1.0], [-1.0, 1.0], [-1.0, 1.0]]\n",
                "arm.joint_limits_rad[0]",
            ),
            (
                "[arm]\njoint_limits_rad = [[-1.0, 1.0], [0.5, 1.0], [-1.0, 1.0]]\n",
                "arm.q_home[1]",
            ),
            (
                "[arm]\nmax_joint_speed_rad_s = 0.0\n",
                "arm.max_joint_speed_rad_s",
            ),
            (
                "[[vehicle.sensors]]\nbearing = 0.0\nthreshold = 9.0\n",
                "vehicle.sensors[0].threshold",
            ),
        ];
        for (text, key) in cases {
            let e = Config::parse(text).unwrap_err().to_string();
            assert!(e.contains(key), "{text:?} → {e}");
        }
    }

    #[test]
    fn video_keys_are_checked_naming_the_key() {
        let c = Config::parse("[video]\nsim_resolution = \"640x480\"\nsim_fps = 30\n").unwrap();
        assert_eq!(c.video.sim_size(), Some((640, 480)));
        assert_eq!(
            Config::parse("[video]\nsim_resolution = \"off\"\n")
                .unwrap()
                .video
                .sim_size(),
            None
        );
        assert_eq!(Config::parse("").unwrap().record.video_hz, 5.0);
        for (text, key) in [
            (
                "[video]\nsim_resolution = \"320\"\n",
                "video.sim_resolution",
            ),
            (
                "[video]\nsim_resolution = \"330x240\"\n",
                "video.sim_resolution",
            ),
            (
                "[video]\nsim_resolution = \"4096x4096\"\n",
                "video.sim_resolution",
            ),
            ("[video]\nsim_fps = 0.0\n", "video.sim_fps"),
            ("[video]\nsim_fps = nan\n", "video.sim_fps"),
            ("[video]\nsim_quality = 0\n", "video.sim_quality"),
            ("[video]\nmax_viewers = 0\n", "video.max_viewers"),
            ("[video]\nmax_frame_kb = 1\n", "video.max_frame_kb"),
            ("[record]\nvideo_hz = -1.0\n", "record.video_hz"),
            (
                "[vehicle.ros2]\ncamera_topic = \"camera\"\n",
                "vehicle.ros2.camera_topic",
            ),
        ] {
            let e = Config::parse(text).unwrap_err().to_string();
            assert!(e.contains(key), "{text:?} → {e}");
        }
    }

    #[test]
    fn sample_file_in_docs_parses() {
        let text = include_str!("../../docs/gateway.toml");
        let c = Config::parse(text).unwrap();
        assert_eq!(c.control.rate_hz, 1000.0);
        // Its [arm.roboclaw] block is valid once in use.
        let rc = text.replace("motors = \"teensy\"", "motors = \"roboclaw\"");
        assert_eq!(Config::parse(&rc).unwrap().arm.motors, Motors::Roboclaw);
    }

    #[test]
    fn the_runtimes_priority_stays_below_the_estop_threads_and_only_with_realtime() {
        let io = |text: &str| crate::core::control::io_priority(&Config::parse(text).unwrap());
        assert_eq!(io(""), Some(10));
        assert_eq!(io("[control]\nio_priority = 0\n"), None);
        assert_eq!(io("[control]\nrealtime = false\n"), None);
        assert_eq!(io("[control]\nio_priority = 44\n"), Some(44));
        // A loop set below the e-stop threads keeps them, and then this, below it.
        assert_eq!(
            io("[control]\nrealtime_priority = 20\nio_priority = 30\n"),
            Some(18)
        );
        assert_eq!(io("[control]\nrealtime_priority = 2\n"), None);
        for bad in ["45", "99", "-1"] {
            let e = Config::parse(&format!("[control]\nio_priority = {bad}\n")).unwrap_err();
            assert!(e.to_string().contains("control.io_priority"), "{e}");
        }
    }

    #[test]
    fn the_passivity_round_trip_threshold_comes_through_and_is_checked() {
        let c = Config::parse("[control]\npassivity_rtt_ms = 150.0\n").unwrap();
        assert!((c.core_config().passivity_rtt_s - 0.15).abs() < 1e-12);
        assert_eq!(
            Config::parse("").unwrap().core_config().passivity_rtt_s,
            0.02
        );
        let e = Config::parse("[control]\npassivity_rtt_ms = -1.0\n").unwrap_err();
        assert!(e.to_string().contains("control.passivity_rtt_ms"), "{e}");
    }

    #[test]
    fn gains_and_sensor_thresholds_come_through() {
        let c = Config::parse(
            "[gains]\nkp = 20.0\n[[vehicle.sensors]]\nbearing = 0.0\nthreshold = 0.8\n",
        )
        .unwrap();
        let g = c.initial_gains().unwrap();
        assert_eq!(g.kp, 20.0);
        assert_eq!(g.obstacle_threshold_m[0], 0.8);
        assert_eq!(c.core_config().n_sensors, 1);
    }
}
