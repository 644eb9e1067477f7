//! The gateway's end of the ROS 2 vehicle link as a sans-IO state machine:
//! decoded messages and the time in, messages to publish and the next wake-up
//! out; no DDS, no clock.
//!
//! ```text
//!  Imu ─────► checked (finite, within full scale, frame) ─► acc, gyro; keeps the link up
//!  Range[i] ► checked ─► range i  ┐  range i = nearest of both, each while fresh;
//!  LaserScan► checked ─► nearest  ┘  lidar sector i = sensor i's bearing ± half width
//!  Odometry ► checked ─► wheel speed (twist.linear.x) while fresh
//!  set_command ─► AckermannDriveStamped every command period (stale → zero);
//!                 an e-stop: zero at the next poll, and Bool(true) on the e-stop topic
//! ```
//!
//! Each topic is rate-limited (a token bucket at `max_hz`, 100 ms of burst):
//! a flood beyond it is refused as `flooded`. Every refusal is counted by
//! reason in [`LinkHealth`] and changes nothing. Up means fresh IMU data, as
//! telemetry is for the UDP link; a sensor that goes silent is reported
//! missing (`n_ranges` stops short of it), never as clear.
//!
//! # Example
//!
//! ```
//! use control_core::{VehicleCommand, WriterGuid};
//! use drivers::ros2::msgs::{Bool, Imu, Vector3};
//! use drivers::ros2::session::{Outgoing, Ros2Input, Ros2Session, Ros2SessionConfig};
//! use drivers::session::Session;
//! use std::time::{Duration, Instant};
//!
//! let t0 = Instant::now();
//! let mut s = Ros2Session::new(Ros2SessionConfig::default(), t0);
//! // At start: "not e-stopped" on the e-stop topic, then a zero drive.
//! let out: Vec<_> = std::iter::from_fn(|| s.poll_transmit(t0, &mut ())).collect();
//! assert_eq!(out.len(), 2);
//! assert_eq!(out[0], Outgoing::Estop(Bool { data: false }));
//!
//! // The car's IMU at rest keeps the link up.
//! let car = WriterGuid([1; 16]);
//! let at_rest = Imu {
//!     linear_acceleration: Vector3 { x: 0.0, y: 0.0, z: 9.81 },
//!     ..Imu::default()
//! };
//! let t1 = t0 + Duration::from_millis(1);
//! assert!(s.handle_input(t1, Ros2Input::Imu(car, &at_rest)));
//! assert!(s.health(t1).up);
//!
//! // An e-stop is published at once, not at the next command period.
//! s.set_command(t1, VehicleCommand::ZERO, true);
//! assert_eq!(s.poll_timeout(t1), Some(t1));
//! assert_eq!(s.poll_transmit(t1, &mut ()), Some(Outgoing::Estop(Bool { data: true })));
//! ```

use super::msgs::{
    AckermannDrive, AckermannDriveStamped, Bool, Header, Imu, LaserScan, Odometry, Range,
};
use super::writers::{INTRUDER_HOLD, Refusal, WriterGate};
use crate::health::{HealthTracker, LinkHealth};
use crate::session::Session;
use crate::vehicle::{MAX_ACCEL, MAX_GYRO, MAX_SPEED};
use control_core::params::MAX_SENSORS;
use control_core::{VehicleCommand, VehicleIntrusion, VehicleTopic, WriterGuid};
use std::time::{Duration, Instant};

/// How many zero drive messages [`Ros2Session::close`] sends.
pub const LAST_WORDS: u8 = 3;
/// The gap between them.
pub const LAST_WORDS_GAP: Duration = Duration::from_millis(2);
/// Most beams a scan may have (an RPLidar S2 has 3200).
pub const MAX_BEAMS: usize = 8192;
/// Body rate below which the car counts as still for the gravity check, rad/s.
const GYRO_QUIET: f64 = 0.2;
/// Largest wheel speed an odometry message may report, m/s.
const MAX_WHEEL_SPEED: f64 = MAX_SPEED;

/// Where the range sensors point, and the lidar sector around each.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sector {
    /// Bearing from the car's forward axis, rad, left positive.
    pub bearing: f64,
    /// Lidar returns within `bearing ± half_width` count for this sensor, rad
    /// (0: the lidar does not feed it).
    pub half_width: f64,
}

/// Rates, timeouts and the frames the link accepts.
#[derive(Clone, Debug, PartialEq)]
pub struct Ros2SessionConfig {
    /// Drive messages per second.
    pub command_rate_hz: f64,
    /// No valid IMU message for this long: link down.
    pub silence_timeout: Duration,
    /// A command not refreshed by `set_command` for this long is replaced by zero.
    pub command_stale_after: Duration,
    /// A scan, range or odometry message older than this no longer counts.
    pub sensor_timeout: Duration,
    /// `header.frame_id` put on drive messages.
    pub drive_frame_id: String,
    /// Accepted `frame_id` of IMU messages (empty: any).
    pub imu_frame_id: String,
    /// Accepted `frame_id` of scans (empty: any).
    pub scan_frame_id: String,
    /// Accepted `child_frame_id` of odometry (empty: any).
    pub odom_child_frame_id: String,
    /// Accepted `frame_id` of each range topic (empty: any); its length is
    /// how many range topics there are, in sensor order.
    pub range_frame_ids: Vec<String>,
    /// One per configured sensor (at most `MAX_SENSORS`).
    pub sectors: Vec<Sector>,
    /// Whether a lidar feeds the sectors.
    pub lidar: bool,
    /// Whether odometry is subscribed.
    pub odom: bool,
    /// Most IMU messages per second accepted.
    pub imu_max_hz: f64,
    /// Most scans per second accepted.
    pub scan_max_hz: f64,
    /// Most odometry or range messages per second accepted, per topic.
    pub other_max_hz: f64,
    /// What the accelerometer reads at rest, m/s² (`vehicle.accel_at_rest`):
    /// a still IMU whose gravity is far from its norm is refused.
    pub accel_at_rest: [f64; 3],
    /// Only writers of this participant (its 12-byte GUID prefix) are
    /// accepted, when set; otherwise each topic accepts the first writer it hears.
    pub car_participant: Option<[u8; 12]>,
    /// Topics on which other writers are allowed: every writer accepted,
    /// each rate-limited on its own, none a Fault.
    pub shared_topics: Vec<VehicleTopic>,
}

impl Default for Ros2SessionConfig {
    /// 100 Hz drive, 200 ms timeouts (300 ms for the 10 Hz lidar), F1TENTH's
    /// frames accepted whatever their name, four sonar bearings fed by the lidar.
    fn default() -> Self {
        use std::f64::consts::{FRAC_PI_2, PI};
        Self {
            command_rate_hz: 100.0,
            silence_timeout: Duration::from_millis(200),
            command_stale_after: Duration::from_millis(100),
            sensor_timeout: Duration::from_millis(300),
            drive_frame_id: "base_link".into(),
            imu_frame_id: String::new(),
            scan_frame_id: String::new(),
            odom_child_frame_id: String::new(),
            range_frame_ids: Vec::new(),
            sectors: [0.0, FRAC_PI_2, -FRAC_PI_2, PI]
                .into_iter()
                .map(|bearing| Sector {
                    bearing,
                    half_width: 15f64.to_radians(),
                })
                .collect(),
            lidar: true,
            odom: false,
            imu_max_hz: 1000.0,
            scan_max_hz: 50.0,
            other_max_hz: 200.0,
            accel_at_rest: [0.0, 0.0, control_core::params::G],
            car_participant: None,
            shared_topics: Vec::new(),
        }
    }
}

/// What the car reported, as the loop reads it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ros2Reading {
    /// Accelerometer, body frame, specific force, m/s².
    pub acc: [f64; 3],
    /// Gyro, body frame, rad/s.
    pub gyro: [f64; 3],
    /// Nearest obstacle per sensor, m; the first `n_ranges` are valid.
    pub ranges: [f64; MAX_SENSORS],
    /// How many leading sensors have fresh data.
    pub n_ranges: usize,
    /// Forward speed from odometry, m/s, while fresh.
    pub wheel_speed: Option<f64>,
}

/// A checked scan: beams as `(bearing, range)` with no return dropped.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Scan {
    /// Returns, `(bearing rad, range m)`, in beam order.
    pub points: Vec<(f32, f32)>,
    /// The scanner's longest range, m.
    pub range_max: f32,
}

/// A message for the adapter to publish.
#[derive(Clone, Debug, PartialEq)]
pub enum Outgoing {
    /// On the drive topic.
    Drive(AckermannDriveStamped),
    /// On the e-stop topic.
    Estop(Bool),
}

/// One thing the adapter read, from the writer it came from.
#[derive(Clone, Copy, Debug)]
pub enum Ros2Input<'a> {
    /// An IMU message.
    Imu(WriterGuid, &'a Imu),
    /// A scan.
    Scan(WriterGuid, &'a LaserScan),
    /// Odometry.
    Odom(WriterGuid, &'a Odometry),
    /// A message of range topic `.0`.
    Range(usize, WriterGuid, &'a Range),
    /// The writers discovery shows on the drive and e-stop topics besides the gateway's own.
    CommandWriters {
        /// On the drive topic.
        drive: &'a [WriterGuid],
        /// On the e-stop topic.
        estop: &'a [WriterGuid],
    },
}

/// Accelerometer and gyro of one IMU message.
type ImuValues = ([f64; 3], [f64; 3]);

/// While the e-stop is latched, `Bool(true)` is repeated this often, so no
/// forged `Bool(false)` stands for longer.
pub const ESTOP_REPEAT_LATCHED: Duration = Duration::from_millis(50);
/// While it is not, the state is repeated this often.
pub const ESTOP_REPEAT_CLEAR: Duration = Duration::from_millis(500);

/// The gateway's side of the ROS 2 link; see the module doc.
#[derive(Debug)]
pub struct Ros2Session {
    cfg: Ros2SessionConfig,
    command_period: Duration,
    tracker: HealthTracker,
    /// `(acc, gyro)` and when they arrived.
    imu: Option<(ImuValues, Instant)>,
    ranges: Vec<Option<(f64, Instant)>>,
    scan: Option<(Scan, Instant)>,
    odom: Option<(f64, Instant)>,
    imu_gate: WriterGate,
    scan_gate: WriterGate,
    odom_gate: WriterGate,
    range_gates: Vec<WriterGate>,
    /// Writers other than the gateway seen in discovery on its drive and
    /// e-stop topics, and when.
    command_intruder: Option<(VehicleIntrusion, Instant)>,
    next_estop_repeat: Instant,
    wanted: Option<(VehicleCommand, bool, Instant)>,
    next_drive: Instant,
    estop_due: bool,
    estop_sent: Option<bool>,
    last_sent: Option<AckermannDrive>,
    closing: Option<(u8, Instant)>,
    gravity_warned: bool,
}

/// The drive for what the loop asks: NaN becomes zero, an e-stop zero, the rest clamped.
pub fn drive(cmd: VehicleCommand, estop: bool) -> AckermannDrive {
    if estop || !cmd.v.is_finite() || !cmd.steer.is_finite() {
        return AckermannDrive::default();
    }
    AckermannDrive {
        speed: cmd.v.clamp(-MAX_SPEED, MAX_SPEED) as f32,
        steering_angle: cmd
            .steer
            .clamp(-crate::vehicle::MAX_STEER, crate::vehicle::MAX_STEER)
            as f32,
        ..AckermannDrive::default()
    }
}

fn finite3(v: &super::msgs::Vector3) -> Option<[f64; 3]> {
    let a = [v.x, v.y, v.z];
    a.iter().all(|x| x.is_finite()).then_some(a)
}

fn frame_ok(want: &str, got: &str) -> bool {
    want.is_empty() || want == got
}

/// Wrap an angle to (−π, π].
fn wrap(a: f64) -> f64 {
    let t = a.rem_euclid(std::f64::consts::TAU);
    if t > std::f64::consts::PI {
        t - std::f64::consts::TAU
    } else {
        t
    }
}

impl Ros2Session {
    /// A session starting at `now`.
    pub fn new(mut cfg: Ros2SessionConfig, now: Instant) -> Self {
        cfg.sectors.truncate(MAX_SENSORS);
        let n_range_topics = cfg.range_frame_ids.len();
        let mut tracker = HealthTracker::new(cfg.silence_timeout);
        // DDS has no connection: the link is "connected" once its entities exist.
        tracker.set_connected(true);
        let gate =
            |t: VehicleTopic, hz: f64| WriterGate::new(t, hz, cfg.shared_topics.contains(&t));
        let imu_gate = gate(VehicleTopic::Imu, cfg.imu_max_hz);
        let scan_gate = gate(VehicleTopic::Scan, cfg.scan_max_hz);
        let odom_gate = gate(VehicleTopic::Odom, cfg.other_max_hz);
        let range_gates = (0..n_range_topics)
            .map(|i| {
                gate(
                    VehicleTopic::Range(u8::try_from(i).unwrap_or(u8::MAX)),
                    cfg.other_max_hz,
                )
            })
            .collect();
        Self {
            command_period: Duration::from_secs_f64(1.0 / cfg.command_rate_hz.clamp(0.1, 10_000.0)),
            tracker,
            imu: None,
            ranges: vec![None; n_range_topics],
            scan: None,
            odom: None,
            imu_gate,
            scan_gate,
            odom_gate,
            range_gates,
            command_intruder: None,
            next_estop_repeat: now,
            cfg,
            wanted: None,
            next_drive: now,
            estop_due: true,
            estop_sent: None,
            last_sent: None,
            closing: None,
            gravity_warned: false,
        }
    }

    /// The configuration it runs with.
    pub fn config(&self) -> &Ros2SessionConfig {
        &self.cfg
    }

    /// How long a topic's writer must be silent before another may take its place.
    fn takeover_after(&self) -> Duration {
        self.cfg.silence_timeout.max(self.cfg.sensor_timeout)
    }

    /// Another writer on a topic of the car's lately, if any: the first of
    /// the read topics, then the drive and e-stop topics.
    pub fn intrusion(&self, now: Instant) -> Option<VehicleIntrusion> {
        std::iter::once(&self.imu_gate)
            .chain(std::iter::once(&self.scan_gate))
            .chain(std::iter::once(&self.odom_gate))
            .chain(self.range_gates.iter())
            .find_map(|g| g.intrusion(now))
            .or_else(|| {
                self.command_intruder
                    .filter(|(_, at)| now.saturating_duration_since(*at) < INTRUDER_HOLD)
                    .map(|(i, _)| i)
            })
    }

    /// What discovery shows at `now` of the writers on the drive and e-stop
    /// topics besides the gateway's own: any one is an intruder (unless the
    /// topic is shared), reported while it stays and [`INTRUDER_HOLD`] after.
    fn handle_command_writers(&mut self, now: Instant, drive: &[WriterGuid], estop: &[WriterGuid]) {
        let found = [(VehicleTopic::Drive, drive), (VehicleTopic::Estop, estop)]
            .into_iter()
            .filter(|(t, _)| !self.cfg.shared_topics.contains(t))
            .find_map(|(topic, ws)| ws.first().map(|&writer| VehicleIntrusion { topic, writer }));
        if let Some(i) = found {
            if self.command_intruder.is_none_or(|(was, _)| was != i) {
                tracing::warn!(topic = %i.topic, writer = %i.writer, "another writer on a command topic of the car's");
            }
            self.command_intruder = Some((i, now));
        }
    }

    fn count(&mut self, r: Refusal) {
        let c = self.tracker.counters_mut();
        match r {
            Refusal::Malformed => c.malformed += 1,
            Refusal::Implausible => c.implausible += 1,
            Refusal::Foreign => c.foreign += 1,
            Refusal::Flooded => c.flooded += 1,
        }
    }

    /// Count a refusal; whether the message was accepted.
    fn settle(&mut self, r: Result<(), Refusal>) -> bool {
        match r {
            Ok(()) => true,
            Err(r) => {
                self.count(r);
                false
            }
        }
    }

    /// Take in an IMU message from `writer` that arrived at `now`; whether it was accepted.
    fn handle_imu(&mut self, now: Instant, writer: WriterGuid, m: &Imu) -> bool {
        let r = self.accept_imu(now, writer, m);
        self.settle(r)
    }

    fn accept_imu(&mut self, now: Instant, writer: WriterGuid, m: &Imu) -> Result<(), Refusal> {
        let (pin, takeover) = (self.cfg.car_participant, self.takeover_after());
        self.imu_gate.admit(now, writer, pin, takeover)?;
        if !frame_ok(&self.cfg.imu_frame_id, &m.header.frame_id) {
            return Err(Refusal::Foreign);
        }
        let acc = finite3(&m.linear_acceleration).ok_or(Refusal::Implausible)?;
        let gyro = finite3(&m.angular_velocity).ok_or(Refusal::Implausible)?;
        if acc.iter().any(|a| a.abs() > MAX_ACCEL) || gyro.iter().any(|g| g.abs() > MAX_GYRO) {
            return Err(Refusal::Implausible);
        }
        // At rest (gyro quiet) the accelerometer reads gravity: an IMU driver
        // publishing g instead of m/s² reads ~1, and is not taken as m/s².
        let norm = |v: &[f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let g = norm(&self.cfg.accel_at_rest);
        if norm(&gyro) < GYRO_QUIET && (norm(&acc) - g).abs() > 0.5 * g {
            if !self.gravity_warned {
                self.gravity_warned = true;
                tracing::warn!(
                    read = norm(&acc),
                    expected = g,
                    "the IMU at rest reads gravity far from vehicle.accel_at_rest: \
                     is its driver publishing g instead of m/s²? Its messages are refused"
                );
            }
            return Err(Refusal::Implausible);
        }
        self.imu = Some(((acc, gyro), now));
        self.tracker.on_frame(now);
        Ok(())
    }

    /// Take in a scan from `writer` that arrived at `now`; whether it was accepted.
    fn handle_scan(&mut self, now: Instant, writer: WriterGuid, m: &LaserScan) -> bool {
        let r = self.accept_scan(now, writer, m);
        self.settle(r)
    }

    fn accept_scan(
        &mut self,
        now: Instant,
        writer: WriterGuid,
        m: &LaserScan,
    ) -> Result<(), Refusal> {
        let (pin, takeover) = (self.cfg.car_participant, self.takeover_after());
        self.scan_gate.admit(now, writer, pin, takeover)?;
        if !frame_ok(&self.cfg.scan_frame_id, &m.header.frame_id) {
            return Err(Refusal::Foreign);
        }
        let n = m.ranges.len();
        let params = [
            m.angle_min,
            m.angle_max,
            m.angle_increment,
            m.range_min,
            m.range_max,
        ];
        if n == 0
            || n > MAX_BEAMS
            || params.iter().any(|p| !p.is_finite())
            || m.angle_increment <= 0.0
            || m.range_min < 0.0
            || m.range_max <= m.range_min
            || (!m.intensities.is_empty() && m.intensities.len() != n)
        {
            return Err(Refusal::Malformed);
        }
        // The beams must span angle_min..angle_max: a count off by more than
        // one beam means the sizes do not belong together.
        let expected = f64::from(m.angle_max - m.angle_min) / f64::from(m.angle_increment) + 1.0;
        if (expected - n as f64).abs() > 1.5 {
            return Err(Refusal::Malformed);
        }
        // NaN and ±inf are "no return" (REP 117), as is anything out of limits.
        let points = m
            .ranges
            .iter()
            .enumerate()
            .filter(|(_, r)| r.is_finite() && **r >= m.range_min && **r <= m.range_max)
            .map(|(i, &r)| (m.angle_min + i as f32 * m.angle_increment, r))
            .collect();
        self.scan = Some((
            Scan {
                points,
                range_max: m.range_max,
            },
            now,
        ));
        Ok(())
    }

    /// Take in an odometry message from `writer` that arrived at `now`; whether it was accepted.
    fn handle_odom(&mut self, now: Instant, writer: WriterGuid, m: &Odometry) -> bool {
        let r = self.accept_odom(now, writer, m);
        self.settle(r)
    }

    fn accept_odom(
        &mut self,
        now: Instant,
        writer: WriterGuid,
        m: &Odometry,
    ) -> Result<(), Refusal> {
        let (pin, takeover) = (self.cfg.car_participant, self.takeover_after());
        self.odom_gate.admit(now, writer, pin, takeover)?;
        if !frame_ok(&self.cfg.odom_child_frame_id, &m.child_frame_id) {
            return Err(Refusal::Foreign);
        }
        let v = m.twist.twist.linear.x;
        if !v.is_finite() || v.abs() > MAX_WHEEL_SPEED {
            return Err(Refusal::Implausible);
        }
        self.odom = Some((v, now));
        Ok(())
    }

    /// Take in a message from `writer` of range topic `i` that arrived at `now`; whether it was accepted.
    fn handle_range(&mut self, now: Instant, i: usize, writer: WriterGuid, m: &Range) -> bool {
        let r = self.accept_range(now, i, writer, m);
        self.settle(r)
    }

    fn accept_range(
        &mut self,
        now: Instant,
        i: usize,
        writer: WriterGuid,
        m: &Range,
    ) -> Result<(), Refusal> {
        let (pin, takeover) = (self.cfg.car_participant, self.takeover_after());
        self.range_gates
            .get_mut(i)
            .ok_or(Refusal::Foreign)?
            .admit(now, writer, pin, takeover)?;
        let want = self.cfg.range_frame_ids.get(i).ok_or(Refusal::Foreign)?;
        if !frame_ok(want, &m.header.frame_id) {
            return Err(Refusal::Foreign);
        }
        if !m.min_range.is_finite() || !m.max_range.is_finite() || m.max_range <= m.min_range {
            return Err(Refusal::Malformed);
        }
        // REP 117: +inf nothing within range, −inf closer than min_range.
        let d = match m.range {
            r if r.is_nan() => return Err(Refusal::Implausible),
            r if r == f32::INFINITY => f64::from(m.max_range),
            r if r == f32::NEG_INFINITY => 0.0,
            r if r < 0.0 => return Err(Refusal::Implausible),
            r => f64::from(r.min(m.max_range)),
        };
        self.ranges[i] = Some((d, now));
        Ok(())
    }

    fn fresh<T: Copy>(&self, v: Option<(T, Instant)>, now: Instant) -> Option<T> {
        v.filter(|(_, at)| now.saturating_duration_since(*at) <= self.cfg.sensor_timeout)
            .map(|(x, _)| x)
    }

    /// The nearest lidar return within sector `s` of a fresh scan; the
    /// scanner's range when the sector is clear; `None` without a fresh scan.
    fn lidar_nearest(&self, s: &Sector, now: Instant) -> Option<f64> {
        if !self.cfg.lidar || s.half_width <= 0.0 {
            return None;
        }
        let (scan, at) = self.scan.as_ref()?;
        if now.saturating_duration_since(*at) > self.cfg.sensor_timeout {
            return None;
        }
        let nearest = scan
            .points
            .iter()
            .filter(|(b, _)| wrap(f64::from(*b) - s.bearing).abs() <= s.half_width)
            .map(|(_, r)| f64::from(*r))
            .fold(f64::from(scan.range_max), f64::min);
        Some(nearest)
    }

    /// The newest reading at `now` and when its IMU part arrived (`None` before the first IMU message).
    pub fn latest(&self, now: Instant) -> Option<(Ros2Reading, Instant)> {
        let ((acc, gyro), at) = self.imu?;
        let mut ranges = [f64::MAX; MAX_SENSORS];
        let mut n_ranges = 0;
        for (i, s) in self.cfg.sectors.iter().enumerate() {
            let sonar = self.ranges.get(i).and_then(|r| self.fresh(*r, now));
            let d = match (sonar, self.lidar_nearest(s, now)) {
                (Some(a), Some(b)) => a.min(b),
                (Some(a), None) | (None, Some(a)) => a,
                // Silent: not clear. The loop sees the sensor missing.
                (None, None) => break,
            };
            ranges[i] = d;
            n_ranges += 1;
        }
        Some((
            Ros2Reading {
                acc,
                gyro,
                ranges,
                n_ranges,
                wheel_speed: if self.cfg.odom {
                    self.fresh(self.odom, now)
                } else {
                    None
                },
            },
            at,
        ))
    }

    /// The newest checked scan while fresh.
    pub fn scan(&self, now: Instant) -> Option<&Scan> {
        self.scan
            .as_ref()
            .filter(|(_, at)| now.saturating_duration_since(*at) <= self.cfg.sensor_timeout)
            .map(|(s, _)| s)
    }

    /// Health at `now`: up while IMU data is fresh.
    pub fn health(&mut self, now: Instant) -> LinkHealth {
        self.tracker.snapshot(now)
    }

    /// The counters, for the adapter to count failed publishes.
    pub fn counters_mut(&mut self) -> &mut LinkHealth {
        self.tracker.counters_mut()
    }

    /// The last drive handed out by `poll_transmit` (what the car was told).
    pub fn last_sent(&self) -> Option<AckermannDrive> {
        self.last_sent
    }

    /// The command the car should follow from now on (resent until replaced or stale).
    /// A new e-stop goes out at the next `poll_transmit`, not at the next period.
    pub fn set_command(&mut self, now: Instant, cmd: VehicleCommand, estop: bool) {
        let was = self.wanted.is_some_and(|(_, e, _)| e);
        if estop && !was {
            self.estop_due = true;
        }
        if !estop && was {
            self.estop_due = true;
        }
        self.wanted = Some((cmd, estop, now));
    }

    fn estopped(&self) -> bool {
        self.closing.is_some() || self.wanted.is_some_and(|(_, e, _)| e)
    }

    fn drive_msg(&mut self, d: AckermannDrive) -> Outgoing {
        self.last_sent = Some(d);
        self.tracker.counters_mut().sent += 1;
        Outgoing::Drive(AckermannDriveStamped {
            header: Header {
                stamp: Default::default(),
                frame_id: self.cfg.drive_frame_id.clone(),
            },
            drive: d,
        })
    }

    fn estop_repeat(latched: bool) -> Duration {
        if latched {
            ESTOP_REPEAT_LATCHED
        } else {
            ESTOP_REPEAT_CLEAR
        }
    }
}

impl Session for Ros2Session {
    type Instant = Instant;
    type Input<'a> = Ros2Input<'a>;
    /// Whether the message was accepted (a refused one is counted and changes nothing).
    type Event = bool;
    /// Messages are values, not bytes: the adapter serializes them.
    type Buf = ();
    type Transmit = Outgoing;

    fn handle_input(&mut self, now: Instant, input: Ros2Input<'_>) -> bool {
        match input {
            Ros2Input::Imu(w, m) => self.handle_imu(now, w, m),
            Ros2Input::Scan(w, m) => self.handle_scan(now, w, m),
            Ros2Input::Odom(w, m) => self.handle_odom(now, w, m),
            Ros2Input::Range(i, w, m) => self.handle_range(now, i, w, m),
            Ros2Input::CommandWriters { drive, estop } => {
                self.handle_command_writers(now, drive, estop);
                true
            }
        }
    }

    /// The next message to publish at `now`, if any (call until `None`).
    /// Drive stamps are left zero for the adapter to set from the wall clock.
    fn poll_transmit(&mut self, now: Instant, _: &mut ()) -> Option<Outgoing> {
        if self.estop_due {
            let e = self.estopped();
            if self.estop_sent != Some(e) {
                self.estop_sent = Some(e);
                self.next_estop_repeat = now + Self::estop_repeat(e);
                // An e-stop drives zero now, not at the next period.
                if e {
                    self.next_drive = now;
                }
                return Some(Outgoing::Estop(Bool { data: e }));
            }
            self.estop_due = false;
        }
        // Said again and again: anyone on the domain can publish a
        // Bool(false), and it must not stand for long.
        let done = matches!(self.closing, Some((0, _)));
        if now >= self.next_estop_repeat && self.estop_sent.is_some() && !done {
            let e = self.estopped();
            self.estop_sent = Some(e);
            self.next_estop_repeat = now + Self::estop_repeat(e);
            return Some(Outgoing::Estop(Bool { data: e }));
        }
        if let Some((left, at)) = self.closing {
            if left == 0 || now < at {
                return None;
            }
            self.closing = Some((left - 1, now + LAST_WORDS_GAP));
            return Some(self.drive_msg(AckermannDrive::default()));
        }
        if now < self.next_drive {
            return None;
        }
        self.next_drive = (self.next_drive + self.command_period).max(now);
        let d = match self.wanted {
            Some((cmd, estop, at))
                if now.saturating_duration_since(at) <= self.cfg.command_stale_after =>
            {
                drive(cmd, estop)
            }
            // Nothing fresh from the loop: stand still.
            _ => AckermannDrive::default(),
        };
        Some(self.drive_msg(d))
    }

    /// When `poll_transmit` has something next (`None` once closed).
    fn poll_timeout(&self, now: Instant) -> Option<Instant> {
        if self.estop_due {
            return Some(now);
        }
        match self.closing {
            Some((0, _)) => None,
            Some((_, at)) => Some(at.min(self.next_estop_repeat)),
            None => Some(self.next_drive.min(self.next_estop_repeat)),
        }
    }

    /// Send the last words (three zero drives 2 ms apart, and the e-stop) and nothing else from now on.
    fn close(&mut self, now: Instant) {
        if self.closing.is_none() {
            self.closing = Some((LAST_WORDS, now));
            self.estop_due = true;
        }
    }

    /// Whether `close` was called and the last words are all out.
    fn is_closed(&self) -> bool {
        matches!(self.closing, Some((0, _))) && !self.estop_due
    }
}

impl crate::session::CountsSendErrors for Ros2Session {
    fn send_errors(&mut self, n: u64) {
        self.tracker.counters_mut().send_errors += n;
    }
}

#[cfg(test)]
mod tests {
    use super::super::msgs::{Twist, TwistWithCovariance, Vector3};
    use super::*;

    /// The car's writer (one GUID for every topic: the tests do not tell them apart).
    const CAR: WriterGuid = WriterGuid([1; 16]);
    /// Someone else on the domain.
    const OTHER: WriterGuid = WriterGuid([9; 16]);

    fn imu(acc: [f64; 3]) -> Imu {
        Imu {
            linear_acceleration: Vector3 {
                x: acc[0],
                y: acc[1],
                z: acc[2],
            },
            ..Imu::default()
        }
    }

    fn scan(n: usize, r: f32) -> LaserScan {
        let inc = std::f32::consts::TAU / n as f32;
        LaserScan {
            angle_min: -std::f32::consts::PI,
            angle_max: -std::f32::consts::PI + inc * (n - 1) as f32,
            angle_increment: inc,
            range_min: 0.15,
            range_max: 12.0,
            ranges: vec![r; n],
            ..LaserScan::default()
        }
    }

    fn drives(s: &mut Ros2Session, now: Instant) -> Vec<Outgoing> {
        std::iter::from_fn(|| s.poll_transmit(now, &mut ())).collect()
    }

    #[test]
    fn a_second_writer_is_refused_named_and_cannot_flood_the_car_out() {
        let t0 = Instant::now();
        let mut s = Ros2Session::new(Ros2SessionConfig::default(), t0);
        let ms = Duration::from_millis;
        // The car's scan: a wall 1 m ahead.
        assert!(s.handle_scan(t0, CAR, &scan(360, 1.0)));
        assert_eq!(s.intrusion(t0), None);
        // Another participant floods "clear road" at 10 kHz for 1 s, the car
        // keeping its 10 Hz: every foreign scan refused, every one of the car's taken.
        let mut car_taken = 0;
        for i in 1..=10_000u64 {
            let t = t0 + Duration::from_micros(100 * i);
            assert!(!s.handle_scan(t, OTHER, &scan(360, f32::INFINITY)));
            if i % 1000 == 0 {
                car_taken += u32::from(s.handle_scan(t, CAR, &scan(360, 1.0)));
            }
        }
        assert_eq!(car_taken, 10, "the flood pushed the car's scans out");
        let t1 = t0 + ms(1000);
        s.handle_imu(t1, CAR, &imu([0.0, 0.0, 9.81]));
        let (r, _) = s.latest(t1).expect("reading");
        assert!(
            (r.ranges[0] - 1.0).abs() < 1e-6,
            "front reads {}",
            r.ranges[0]
        );
        assert_eq!(s.health(t1).foreign, 10_000);
        assert_eq!(
            s.intrusion(t1),
            Some(VehicleIntrusion {
                topic: VehicleTopic::Scan,
                writer: OTHER
            })
        );
        // Reported while it lasts, and for INTRUDER_HOLD after.
        assert!(s.intrusion(t1 + INTRUDER_HOLD - ms(1)).is_some());
        assert_eq!(s.intrusion(t1 + INTRUDER_HOLD), None);
    }

    #[test]
    fn a_restarted_car_node_may_take_over_once_the_old_writer_is_silent() {
        let t0 = Instant::now();
        let mut s = Ros2Session::new(Ros2SessionConfig::default(), t0);
        let ms = Duration::from_millis;
        s.handle_imu(t0, CAR, &imu([0.0, 0.0, 9.81]));
        // While the old one is live a new one is an intruder ...
        s.handle_imu(t0 + ms(10), OTHER, &imu([0.0, 0.0, 9.81]));
        assert!(s.intrusion(t0 + ms(10)).is_some());
        // ... once it has been silent past the link timeout, the new node is the car.
        let t1 = t0 + ms(400);
        s.handle_imu(t1, OTHER, &imu([0.0, 0.0, 9.81]));
        assert!(s.health(t1).up);
        s.handle_imu(t1 + ms(1), CAR, &imu([0.0, 0.0, 9.81]));
        assert_eq!(
            s.intrusion(t1 + ms(1)).map(|i| i.writer),
            Some(CAR),
            "the old node is now the intruder"
        );
    }

    #[test]
    fn a_pinned_car_participant_admits_nobody_else_and_shared_topics_admit_all() {
        let t0 = Instant::now();
        let cfg = Ros2SessionConfig {
            car_participant: Some([1; 12]),
            ..Ros2SessionConfig::default()
        };
        let mut s = Ros2Session::new(cfg, t0);
        // Even first, a writer of another participant is refused.
        s.handle_imu(t0, OTHER, &imu([0.0, 0.0, 9.81]));
        assert!(!s.health(t0).up);
        assert_eq!(s.intrusion(t0).map(|i| i.writer), Some(OTHER));
        s.handle_imu(t0, CAR, &imu([0.0, 0.0, 9.81]));
        assert!(s.health(t0).up);

        let cfg = Ros2SessionConfig {
            shared_topics: vec![VehicleTopic::Scan],
            scan_max_hz: 10.0,
            ..Ros2SessionConfig::default()
        };
        let mut s = Ros2Session::new(cfg, t0);
        // Each writer has a bucket of its own: one flooding takes nothing from the other.
        let mut taken = [0, 0];
        for i in 0..100u64 {
            let t = t0 + Duration::from_millis(i);
            taken[0] += u32::from(s.handle_scan(t, OTHER, &scan(360, 1.0)));
            if i % 50 == 0 {
                taken[1] += u32::from(s.handle_scan(t, CAR, &scan(360, 1.0)));
            }
        }
        assert_eq!(taken[1], 2, "{taken:?}");
        assert!(taken[0] <= 3, "{taken:?}");
        assert_eq!(s.intrusion(t0 + Duration::from_millis(100)), None);
    }

    #[test]
    fn another_writer_on_the_drive_or_estop_topic_is_an_intruder() {
        let t0 = Instant::now();
        let mut s = Ros2Session::new(Ros2SessionConfig::default(), t0);
        s.handle_command_writers(t0, &[], &[]);
        assert_eq!(s.intrusion(t0), None);
        s.handle_command_writers(t0, &[], &[OTHER]);
        assert_eq!(
            s.intrusion(t0),
            Some(VehicleIntrusion {
                topic: VehicleTopic::Estop,
                writer: OTHER
            })
        );
        s.handle_command_writers(t0 + INTRUDER_HOLD, &[], &[]);
        assert_eq!(s.intrusion(t0 + INTRUDER_HOLD), None);
    }

    #[test]
    fn the_estop_state_is_repeated_fast_while_latched_and_slowly_while_clear() {
        let t0 = Instant::now();
        let mut s = Ros2Session::new(Ros2SessionConfig::default(), t0);
        let count = |s: &mut Ros2Session, from: Instant, secs: u64, want: bool| {
            let mut n = 0;
            for i in 0..secs * 1000 {
                let t = from + Duration::from_millis(i);
                s.set_command(t, VehicleCommand::ZERO, want);
                for o in std::iter::from_fn(|| s.poll_transmit(t, &mut ())) {
                    if let Outgoing::Estop(b) = o {
                        assert_eq!(b.data, want);
                        n += 1;
                    }
                }
            }
            n
        };
        let clear = count(&mut s, t0, 2, false);
        assert!((2..=20).contains(&clear), "{clear} in 2 s clear");
        let latched = count(&mut s, t0 + Duration::from_secs(2), 2, true);
        assert!(latched >= 20 * 2 - 1, "{latched} in 2 s latched");
    }

    #[test]
    fn imu_keeps_the_link_up_until_it_goes_silent() {
        let t0 = Instant::now();
        let mut s = Ros2Session::new(Ros2SessionConfig::default(), t0);
        assert!(!s.health(t0).up);
        s.handle_imu(t0, CAR, &imu([0.0, 0.0, 9.81]));
        assert!(s.health(t0).up);
        let (r, _) = s.latest(t0).expect("reading");
        assert_eq!(r.acc, [0.0, 0.0, 9.81]);
        assert!(!s.health(t0 + Duration::from_millis(201)).up);
    }

    #[test]
    fn nan_absurd_and_foreign_imu_are_refused_and_counted() {
        let t0 = Instant::now();
        let cfg = Ros2SessionConfig {
            imu_frame_id: "imu".into(),
            ..Ros2SessionConfig::default()
        };
        let mut s = Ros2Session::new(cfg, t0);
        let mut good = imu([0.0, 0.0, 9.81]);
        good.header.frame_id = "imu".into();
        let mut nan = good.clone();
        nan.angular_velocity.z = f64::NAN;
        let mut absurd = good.clone();
        absurd.linear_acceleration.x = 1e6;
        let mut foreign = good.clone();
        foreign.header.frame_id = "camera".into();
        for m in [&nan, &absurd, &foreign] {
            s.handle_imu(t0, CAR, m);
        }
        let h = s.health(t0);
        assert_eq!((h.implausible, h.foreign, h.frames), (2, 1, 0));
        assert!(s.latest(t0).is_none(), "nothing refused is acted on");
        s.handle_imu(t0, CAR, &good);
        assert_eq!(s.health(t0).frames, 1);
    }

    #[test]
    fn an_imu_publishing_g_is_not_taken_as_m_s2() {
        let t0 = Instant::now();
        let mut s = Ros2Session::new(Ros2SessionConfig::default(), t0);
        s.handle_imu(t0, CAR, &imu([0.0, 0.0, 1.0]));
        s.handle_imu(t0, CAR, &imu([0.01, -0.02, 0.98]));
        let h = s.health(t0);
        assert_eq!((h.implausible, h.frames, h.up), (2, 0, false));
        // Turning hard is not "at rest": only a still IMU is checked.
        let mut turning = imu([0.0, 0.0, 1.0]);
        turning.angular_velocity.z = 1.0;
        s.handle_imu(t0, CAR, &turning);
        assert_eq!(s.health(t0).frames, 1);
    }

    #[test]
    fn a_flood_is_refused_beyond_the_rate() {
        let t0 = Instant::now();
        let cfg = Ros2SessionConfig {
            imu_max_hz: 100.0,
            ..Ros2SessionConfig::default()
        };
        let mut s = Ros2Session::new(cfg, t0);
        // One second at 1 kHz: ten times the limit.
        for i in 0..1000 {
            s.handle_imu(t0 + Duration::from_millis(i), CAR, &imu([0.0, 0.0, 9.81]));
        }
        let h = s.health(t0 + Duration::from_millis(1000));
        assert!((100..=112).contains(&h.frames), "{h:?}");
        assert_eq!(h.frames + h.flooded, 1000);
    }

    #[test]
    fn bad_scans_are_malformed_and_change_nothing() {
        let t0 = Instant::now();
        let mut s = Ros2Session::new(Ros2SessionConfig::default(), t0);
        let mut short = scan(360, 2.0);
        short.ranges.truncate(200);
        let mut negative = scan(360, 2.0);
        negative.angle_increment = -negative.angle_increment;
        let mut intens = scan(360, 2.0);
        intens.intensities = vec![1.0; 10];
        let mut nan = scan(360, 2.0);
        nan.range_max = f32::NAN;
        for m in [&short, &negative, &intens, &nan] {
            assert!(!s.handle_scan(t0, CAR, m), "a bad scan accepted");
        }
        assert_eq!(s.health(t0).malformed, 4);
        assert!(s.scan(t0).is_none());
        s.handle_scan(t0, CAR, &scan(360, 2.0));
        assert_eq!(s.scan(t0).map(|s| s.points.len()), Some(360));
    }

    #[test]
    fn sectors_take_the_nearest_return_and_a_silent_sensor_is_missing() {
        let t0 = Instant::now();
        let cfg = Ros2SessionConfig {
            range_frame_ids: vec![String::new()],
            ..Ros2SessionConfig::default()
        };
        let mut s = Ros2Session::new(cfg, t0);
        s.handle_imu(t0, CAR, &imu([0.0, 0.0, 9.81]));
        let mut m = scan(360, 5.0);
        // A wall 0.8 m ahead, seen by the beams around bearing 0 (index 180).
        for r in &mut m.ranges[175..186] {
            *r = 0.8;
        }
        // Something at 0.3 m at 40° left: outside the front sector (±15°).
        m.ranges[220] = 0.3;
        s.handle_scan(t0, CAR, &m);
        s.handle_range(
            t0,
            0,
            CAR,
            &Range {
                min_range: 0.02,
                max_range: 4.0,
                range: 1.5,
                ..Range::default()
            },
        );
        let (r, _) = s.latest(t0).expect("reading");
        assert_eq!(r.n_ranges, 4);
        assert!(
            (r.ranges[0] - 0.8).abs() < 1e-6,
            "lidar nearer than the sonar: {r:?}"
        );
        assert!((r.ranges[1] - 5.0).abs() < 1e-6);
        // The lidar goes silent; the sonar alone is still fresh for sensor 0.
        let later = t0 + Duration::from_millis(301);
        s.handle_imu(later, CAR, &imu([0.0, 0.0, 9.81]));
        let (r, _) = s.latest(later).expect("reading");
        assert_eq!(r.n_ranges, 0, "sonar 0 stale too: nothing is clear");
    }

    #[test]
    fn odometry_gives_the_wheel_speed_while_fresh() {
        let t0 = Instant::now();
        let cfg = Ros2SessionConfig {
            odom: true,
            ..Ros2SessionConfig::default()
        };
        let mut s = Ros2Session::new(cfg, t0);
        s.handle_imu(t0, CAR, &imu([0.0, 0.0, 9.81]));
        let odom = Odometry {
            twist: TwistWithCovariance {
                twist: Twist {
                    linear: Vector3 {
                        x: 0.7,
                        ..Vector3::default()
                    },
                    ..Twist::default()
                },
                ..TwistWithCovariance::default()
            },
            ..Odometry::default()
        };
        s.handle_odom(t0, CAR, &odom);
        assert_eq!(s.latest(t0).and_then(|(r, _)| r.wheel_speed), Some(0.7));
        let later = t0 + Duration::from_millis(301);
        assert_eq!(s.latest(later).and_then(|(r, _)| r.wheel_speed), None);
    }

    #[test]
    fn drive_at_the_rate_zero_when_stale_and_estop_at_once() {
        let t0 = Instant::now();
        let mut s = Ros2Session::new(Ros2SessionConfig::default(), t0);
        // The e-stop topic starts false.
        assert_eq!(
            drives(&mut s, t0).first(),
            Some(&Outgoing::Estop(Bool { data: false }))
        );
        let cmd = VehicleCommand { v: 1.0, steer: 0.2 };
        let t1 = t0 + Duration::from_millis(10);
        s.set_command(t1, cmd, false);
        let out = drives(&mut s, t1);
        assert_eq!(out.len(), 1);
        assert!(
            matches!(&out[0], Outgoing::Drive(d) if d.drive.speed == 1.0 && d.header.frame_id == "base_link")
        );
        // Nothing more within the period.
        assert!(drives(&mut s, t1 + Duration::from_millis(5)).is_empty());
        // E-stop mid-period: Bool(true) and a zero drive at once.
        let t2 = t1 + Duration::from_millis(3);
        s.set_command(t2, cmd, true);
        let out = drives(&mut s, t2);
        assert_eq!(out[0], Outgoing::Estop(Bool { data: true }));
        assert!(matches!(&out[1], Outgoing::Drive(d) if d.drive.speed == 0.0));
        // A command left unrefreshed goes stale: zero.
        s.set_command(t2, cmd, false);
        let t3 = t2 + Duration::from_millis(150);
        let out = drives(&mut s, t3);
        assert!(
            out.iter()
                .any(|o| matches!(o, Outgoing::Drive(d) if d.drive.speed == 0.0))
        );
        // NaN never leaves.
        s.set_command(
            t3,
            VehicleCommand {
                v: f64::NAN,
                steer: 0.0,
            },
            false,
        );
        let out = drives(&mut s, t3 + Duration::from_millis(10));
        assert!(matches!(out.last(), Some(Outgoing::Drive(d)) if d.drive.speed == 0.0));
    }

    #[test]
    fn close_sends_the_last_words() {
        let t0 = Instant::now();
        let mut s = Ros2Session::new(Ros2SessionConfig::default(), t0);
        s.set_command(t0, VehicleCommand { v: 1.0, steer: 0.0 }, false);
        let _ = drives(&mut s, t0);
        s.close(t0);
        let mut out = Vec::new();
        let mut t = t0;
        while !s.is_closed() {
            out.extend(drives(&mut s, t));
            t += Duration::from_millis(1);
            assert!(t < t0 + Duration::from_millis(50), "never closed");
        }
        assert_eq!(out[0], Outgoing::Estop(Bool { data: true }));
        let zeros = out
            .iter()
            .filter(|o| matches!(o, Outgoing::Drive(d) if d.drive.speed == 0.0))
            .count();
        assert_eq!(zeros, usize::from(LAST_WORDS));
        assert!(drives(&mut s, t + Duration::from_secs(1)).is_empty());
    }
}
