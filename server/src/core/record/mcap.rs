//! One open MCAP file: its channels, and each item as ROS 2 messages (CDR).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Instant;

use control_core::{Gains, Mode, State};
use ros_msgs::teleop::{Grip, MotorDuty, SpeedLimit};
use ros_msgs::{
    AckermannDriveStamped, CdrWriter, CompressedImage, Header, Imu, JointState, LaserScan, Log,
    Message, Range, Time, TwistStamped, WrenchStamped,
};
use serde::Serialize;

use crate::config::SensorConfig;
use drivers::video::{VideoFrame, unix_ns_now};

use super::tap::Tick;
use super::{Context, Status};
use crate::core::events::LoopEvent;

/// The recording's camera topic (image_transport's name for JPEG frames).
pub const IMAGE_TOPIC: &str = "/camera/image_raw/compressed";
/// The camera frames' `frame_id`.
const CAMERA_FRAME: &str = "camera";
/// The file under the MCAP writer: `flush` (which the writer calls when it
/// closes a chunk) also syncs the data to the disk and notes the size.
pub(super) struct SyncFile {
    pub(super) file: File,
    pub(super) bytes: Arc<Status>,
}

impl Write for SyncFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.file.write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()?;
        self.file.sync_data()?;
        let len = self.file.metadata()?.len();
        self.bytes.bytes.store(len, Ordering::Relaxed);
        Ok(())
    }
}

impl Seek for SyncFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.file.seek(pos)
    }
}

pub(super) type Mcap = mcap::Writer<BufWriter<SyncFile>>;

/// Channel ids of one file.
pub(super) struct Channels {
    pub(super) joints: u16,
    pub(super) grip: u16,
    pub(super) forces: [u16; 5],
    pub(super) duty: u16,
    pub(super) cmd: u16,
    pub(super) imu: u16,
    pub(super) ranges: Vec<u16>,
    pub(super) wheel: u16,
    pub(super) log: u16,
    pub(super) image: u16,
    pub(super) speed_limit: u16,
    pub(super) scan: u16,
}

/// The names of the force channels, in [`Channels::forces`] order.
pub const FORCE_TOPICS: [&str; 5] = [
    "/arm/force/acceleration",
    "/arm/force/obstacle",
    "/arm/force/home",
    "/arm/force/total",
    "/arm/force/clamped",
];

/// The joint names in `/arm/joint_states`.
pub const JOINTS: [&str; 3] = ["joint1", "joint2", "joint3"];

fn add<M: Message>(
    w: &mut Mcap,
    schemas: &mut BTreeMap<&'static str, u16>,
    topic: &str,
) -> mcap::McapResult<u16> {
    let schema = match schemas.get(M::NAME) {
        Some(id) => *id,
        None => {
            let id = w.add_schema(M::NAME, "ros2msg", M::definition().as_bytes())?;
            schemas.insert(M::NAME, id);
            id
        }
    };
    w.add_channel(schema, topic, "cdr", &BTreeMap::new())
}

/// One open file.
pub(super) struct Session {
    pub(super) mcap: Mcap,
    pub(super) ch: Channels,
    pub(super) path: PathBuf,
    pub(super) opened: Instant,
    pub(super) last_flush: Instant,
    pub(super) seq: u32,
    pub(super) cdr: CdrWriter,
    pub(super) joints: JointState,
    pub(super) last_grip: Option<Option<bool>>,
    pub(super) last_car_frames: Option<u64>,
    pub(super) last_state: Option<State>,
    pub(super) last_governor_active: Option<bool>,
}

impl Session {
    pub(super) fn create(
        file: File,
        path: PathBuf,
        ctx: &Context,
        st: &Arc<Status>,
    ) -> mcap::McapResult<Self> {
        let sink = BufWriter::with_capacity(
            256 * 1024,
            SyncFile {
                file,
                bytes: st.clone(),
            },
        );
        let mut mcap = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("teleop-gateway ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            // Explicit: the crate's default is one zstd worker per core.
            .compression_threads(ctx.config.compression_threads)
            // Chunks close on the flush timer; this cap only bounds memory.
            .chunk_size(Some(8 << 20))
            .create(sink)?;
        let mut schemas = BTreeMap::new();
        let m = &mut mcap;
        let sc = &mut schemas;
        let mut forces = [0; 5];
        for (slot, topic) in forces.iter_mut().zip(FORCE_TOPICS) {
            *slot = add::<WrenchStamped>(m, sc, topic)?;
        }
        let ranges = (0..ctx.sensors.len())
            .map(|i| add::<Range>(m, sc, &format!("/vehicle/range/{i}")))
            .collect::<Result<Vec<_>, _>>()?;
        let ch = Channels {
            joints: add::<JointState>(m, sc, "/arm/joint_states")?,
            grip: add::<Grip>(m, sc, "/arm/grip")?,
            forces,
            duty: add::<MotorDuty>(m, sc, "/arm/duty")?,
            cmd: add::<AckermannDriveStamped>(m, sc, "/vehicle/cmd")?,
            imu: add::<Imu>(m, sc, "/vehicle/imu")?,
            ranges,
            wheel: add::<TwistStamped>(m, sc, "/vehicle/wheel_speed")?,
            log: add::<Log>(m, sc, "/rosout")?,
            image: add::<CompressedImage>(m, sc, IMAGE_TOPIC)?,
            speed_limit: add::<SpeedLimit>(m, sc, "/vehicle/speed_limit")?,
            scan: add::<LaserScan>(m, sc, "/vehicle/scan")?,
        };
        let now = Instant::now();
        let mut s = Self {
            mcap,
            ch,
            path,
            opened: now,
            last_flush: now,
            seq: 0,
            cdr: CdrWriter::new(),
            joints: JointState {
                header: Header {
                    stamp: Time::default(),
                    frame_id: "phantom".into(),
                },
                name: JOINTS.iter().map(|s| s.to_string()).collect(),
                ..JointState::default()
            },
            last_grip: None,
            last_car_frames: None,
            last_state: None,
            last_governor_active: None,
        };
        let unix = unix_ns_now();
        s.mcap.write_metadata(&mcap::records::Metadata {
            name: "config".into(),
            metadata: BTreeMap::from([("toml".into(), ctx.config_toml.clone())]),
        })?;
        s.mcap.attach(&mcap::Attachment {
            log_time: unix,
            create_time: unix,
            name: "gateway.toml".into(),
            media_type: "application/toml".into(),
            data: std::borrow::Cow::Borrowed(ctx.config_toml.as_bytes()),
        })?;
        s.settings(unix, &ctx.gains, &ctx.mode)?;
        s.mcap.flush()?;
        Ok(s)
    }

    pub(super) fn settings(&mut self, ns: u64, gains: &Gains, mode: &Mode) -> mcap::McapResult<()> {
        let mut meta = BTreeMap::from([("unix_ns".to_string(), ns.to_string())]);
        for (section, v) in [
            ("gains", serde_json::to_value(gains)),
            ("mode", serde_json::to_value(mode)),
        ] {
            meta.insert(
                section.to_string(),
                v.map(|v| v.to_string()).unwrap_or_default(),
            );
        }
        self.mcap.write_metadata(&mcap::records::Metadata {
            name: "settings".into(),
            metadata: meta,
        })
    }

    pub(super) fn put<M: Message>(
        &mut self,
        channel: u16,
        ns: u64,
        msg: &M,
    ) -> mcap::McapResult<()> {
        self.seq = self.seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.seq,
            log_time: ns,
            publish_time: ns,
        };
        let bytes = msg.encode(&mut self.cdr);
        self.mcap.write_to_known_channel(&header, bytes)
    }

    /// A camera frame: logged when it arrived, published when it was taken.
    pub(super) fn image(&mut self, f: &VideoFrame) -> mcap::McapResult<()> {
        self.seq = self.seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: self.ch.image,
            sequence: self.seq,
            log_time: f.received_unix_ns,
            publish_time: f.capture_unix_ns,
        };
        // The JPEG is copied once, into the CDR buffer the writer reuses.
        self.cdr.begin();
        Header {
            stamp: Time::from_nanos(f.capture_unix_ns),
            frame_id: CAMERA_FRAME.into(),
        }
        .write(&mut self.cdr);
        self.cdr.string("jpeg");
        self.cdr.u8_seq(&f.jpeg);
        self.mcap.write_to_known_channel(&header, self.cdr.bytes())
    }

    pub(super) fn log(&mut self, ns: u64, level: u8, msg: String) -> mcap::McapResult<()> {
        let log = Log {
            stamp: Time::from_nanos(ns),
            level,
            name: "teleop_gateway".into(),
            msg,
            ..Log::default()
        };
        self.put(self.ch.log, ns, &log)
    }

    pub(super) fn tick(
        &mut self,
        ns: u64,
        k: &Tick,
        sensors: &[SensorConfig],
    ) -> mcap::McapResult<u64> {
        let mut n = 0;
        let header = |frame: &str| Header {
            stamp: Time::from_nanos(ns),
            frame_id: frame.into(),
        };
        let (inp, out) = (&k.inputs, &k.out);
        self.joints.header.stamp = Time::from_nanos(ns);
        let js = &mut self.joints;
        for (v, src) in [
            (&mut js.position, &inp.q),
            (&mut js.velocity, &inp.qd),
            (&mut js.effort, &out.tau),
        ] {
            v.clear();
            v.extend_from_slice(src);
        }
        let js = std::mem::take(&mut self.joints);
        let r = self.put(self.ch.joints, ns, &js);
        self.joints = js;
        r?;
        n += 1;
        if self.last_grip != Some(inp.grip) {
            self.last_grip = Some(inp.grip);
            let g = Grip {
                header: header("phantom"),
                state: Grip::state_of(inp.grip),
            };
            self.put(self.ch.grip, ns, &g)?;
            n += 1;
        }
        let f = &out.forces;
        let sum = std::array::from_fn(|i| f.accel[i] + f.obstacle[i] + f.home[i]);
        for (i, v) in [f.accel, f.obstacle, f.home, sum, f.total]
            .into_iter()
            .enumerate()
        {
            let w = WrenchStamped {
                header: header("phantom"),
                force: v.into(),
                ..WrenchStamped::default()
            };
            self.put(self.ch.forces[i], ns, &w)?;
            n += 1;
        }
        let duty = MotorDuty {
            header: header("phantom"),
            duty: out.pwm,
            saturated: out.pwm_saturated,
            enabled: !matches!(out.state, State::EStopped | State::Fault),
            force_clamped: f.clamped,
        };
        self.put(self.ch.duty, ns, &duty)?;
        let cmd = AckermannDriveStamped {
            header: header("base_link"),
            drive: ros_msgs::AckermannDrive {
                speed: out.command.v as f32,
                steering_angle: out.command.steer as f32,
                ..Default::default()
            },
        };
        self.put(self.ch.cmd, ns, &cmd)?;
        n += 2;
        // The governor's limit every tick it applies, and once when it stops applying.
        let active = out.governor.is_some();
        if active || self.last_governor_active == Some(true) {
            let limit = match out.governor {
                Some(g) => SpeedLimit {
                    header: header("base_link"),
                    active: true,
                    limit: g.limit,
                    sensor: i8::try_from(g.sensor).unwrap_or(i8::MAX),
                    distance: g.distance,
                },
                None => SpeedLimit {
                    header: header("base_link"),
                    active: false,
                    limit: f64::INFINITY,
                    sensor: -1,
                    distance: f64::INFINITY,
                },
            };
            self.put(self.ch.speed_limit, ns, &limit)?;
            n += 1;
        }
        self.last_governor_active = Some(active);
        if self.last_car_frames != Some(k.car_frames) && k.car_frames > 0 {
            self.last_car_frames = Some(k.car_frames);
            let imu = Imu {
                header: header("base_link"),
                // Orientation unknown (REP 145: covariance element 0 is −1).
                orientation_covariance: [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                angular_velocity: inp.gyro.into(),
                linear_acceleration: inp.acc.into(),
                ..Imu::default()
            };
            self.put(self.ch.imu, ns, &imu)?;
            n += 1;
            for i in 0..inp.n_ranges.min(self.ch.ranges.len()) {
                let max = sensors.get(i).map_or(4.0, |s| s.max_range) as f32;
                let r = inp.ranges[i] as f32;
                let range = Range {
                    header: header(&format!("range_{i}")),
                    radiation_type: Range::ULTRASOUND,
                    field_of_view: 0.26,
                    min_range: 0.02,
                    max_range: max,
                    // Beyond the sensor's reach: +inf, as REP 117 says.
                    range: if r > max { f32::INFINITY } else { r },
                };
                self.put(self.ch.ranges[i], ns, &range)?;
                n += 1;
            }
            if let Some(v) = k.wheel_speed {
                let tw = TwistStamped {
                    header: header("base_link"),
                    linear: [v, 0.0, 0.0].into(),
                    ..TwistStamped::default()
                };
                self.put(self.ch.wheel, ns, &tw)?;
                n += 1;
            }
        }
        if inp.estop {
            self.log(ns, Log::WARN, "e-stop requested".into())?;
            n += 1;
        }
        if let Some(answer) = out.reset {
            let msg = match answer {
                Ok(()) => "reset accepted".to_string(),
                Err(why) => format!("reset refused: {why:?}"),
            };
            self.log(ns, Log::INFO, msg)?;
            n += 1;
        }
        if self.last_state.is_none() {
            self.last_state = Some(out.state);
            self.log(
                ns,
                Log::INFO,
                format!("state {:?} ({})", out.state, out.reason),
            )?;
            n += 1;
        }
        Ok(n)
    }

    pub(super) fn event(&mut self, ns: u64, e: &LoopEvent) -> mcap::McapResult<()> {
        match e {
            LoopEvent::State { state, reason, .. } => {
                self.last_state = Some(*state);
                let level = match state {
                    State::EStopped | State::Fault => Log::WARN,
                    _ => Log::INFO,
                };
                self.log(ns, level, format!("state {state:?} ({reason})"))
            }
            LoopEvent::Link { link, up, .. } => {
                let (level, what) = if *up {
                    (Log::INFO, "up")
                } else {
                    (Log::WARN, "down")
                };
                self.log(ns, level, format!("{} link {what}", link.name()))
            }
        }
    }
}

pub(super) fn json<T: Serialize>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}
