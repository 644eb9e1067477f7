//! Session recording: one MCAP file per session, written on its own thread.
//!
//! The loop hands each tick to a [`Tap`]: a `try_send` into a bounded,
//! preallocated channel of plain `Copy` values, so the loop never waits and
//! never allocates for it; what does not fit is dropped and counted. The
//! writer thread ([`spawn`]) turns them into ROS 2 messages (`ros-msgs`, CDR)
//! in an MCAP file, closes the chunk and syncs the file every
//! `record.flush_s` (so a `kill -9` or a power cut loses at most that much),
//! and rotates the file by size and duration. Any write error stops the
//! recording (never the driving): the [`Status`] carries the warning, and the
//! telemetry task turns it into an event. Topics and types: `docs/recording.md`.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use control_core::{Gains, Inputs, Mode, Outputs, State};
use ros_msgs::teleop::{Grip, MotorDuty, SpeedLimit};
use ros_msgs::{
    AckermannDriveStamped, CdrWriter, CompressedImage, Header, Imu, JointState, LaserScan, Log,
    Message, Range, Time, TwistStamped, WrenchStamped,
};
use serde::Serialize;

use crate::config::{RecordConfig, SensorConfig};
use drivers::video::{VideoFrame, unix_ns_now};

/// The recording's camera topic (image_transport's name for JPEG frames).
pub const IMAGE_TOPIC: &str = "/camera/image_raw/compressed";
/// The camera frames' `frame_id`.
const CAMERA_FRAME: &str = "camera";
use crate::core::control::LoopEvent;

/// One tick as the recorder needs it (a plain copy of the loop's values).
#[derive(Clone, Copy, Debug)]
pub struct Tick {
    /// Loop time, s.
    pub t: f64,
    /// What the tick read.
    pub inputs: Inputs,
    /// What it decided.
    pub out: Outputs,
    /// Measured wheel speed, m/s.
    pub wheel_speed: Option<f64>,
    /// Valid frames from the car so far (a change means new telemetry).
    pub car_frames: u64,
}

/// What the loop hands the recorder.
#[derive(Clone, Copy, Debug)]
// Boxing the tick would allocate on the loop; the queue's slots are preallocated instead.
#[allow(clippy::large_enum_variant)]
pub enum Item {
    /// One tick.
    Tick(Tick),
    /// The loop applied new gains.
    Gains(f64, Gains),
    /// The loop applied a new mode.
    Mode(f64, Mode),
    /// A state or link event.
    Event(LoopEvent),
}

/// What the dashboard and `/api/record` show.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct StatusView {
    /// A file is open (after a stop, false once it is closed).
    pub on: bool,
    /// The file being written.
    pub file: Option<String>,
    /// Its size at the last flush, bytes.
    pub bytes: u64,
    /// How long it has been written, s.
    pub duration_s: f64,
    /// Ticks and events the queue dropped since start.
    pub dropped: u64,
    /// Messages written since start.
    pub messages: u64,
    /// Files started since start.
    pub files: u64,
    /// Camera frames written since start.
    pub video_frames: u64,
    /// Camera frames the video queue dropped since start.
    pub video_dropped: u64,
    /// Why recording stopped by itself (disk full, unwritable directory), if it did.
    pub warning: Option<String>,
}

/// The recorder's state, shared by the loop (which only reads `active`), the writer and the API.
#[derive(Debug, Default)]
pub struct Status {
    want: AtomicBool,
    /// The loop queues ticks.
    active: AtomicBool,
    /// A file is open (still true while a stopping writer drains and closes it).
    open: AtomicBool,
    dropped: AtomicU64,
    messages: AtomicU64,
    bytes: AtomicU64,
    files: AtomicU64,
    video_frames: AtomicU64,
    video_dropped: AtomicU64,
    changes: AtomicU64,
    detail: Mutex<Detail>,
}

#[derive(Debug, Default)]
struct Detail {
    file: Option<PathBuf>,
    started: Option<Instant>,
    warning: Option<String>,
    /// The last change, for the event the telemetry task sends.
    last: Option<(bool, String)>,
}

impl Status {
    /// Ask the writer to start (`true`) or stop recording; it acts within 100 ms.
    pub fn request(&self, on: bool) {
        if on {
            lock(&self.detail).warning = None;
        }
        self.want.store(on, Ordering::Release);
    }

    /// Whether a file is being written (what the loop checks each tick).
    pub fn active(&self) -> bool {
        self.active.load(Ordering::Acquire)
    }

    /// The figures shown.
    pub fn view(&self) -> StatusView {
        let d = lock(&self.detail);
        StatusView {
            on: self.open.load(Ordering::Acquire),
            file: d.file.as_ref().map(|p| p.display().to_string()),
            bytes: self.bytes.load(Ordering::Relaxed),
            duration_s: d.started.map_or(0.0, |s| s.elapsed().as_secs_f64()),
            dropped: self.dropped.load(Ordering::Relaxed),
            messages: self.messages.load(Ordering::Relaxed),
            files: self.files.load(Ordering::Relaxed),
            video_frames: self.video_frames.load(Ordering::Relaxed),
            video_dropped: self.video_dropped.load(Ordering::Relaxed),
            warning: d.warning.clone(),
        }
    }

    /// A counter that moves at every start, stop and failure, and what the last one was
    /// (`(warning, detail)`): the telemetry task sends it as an event.
    pub fn last_change(&self) -> (u64, Option<(bool, String)>) {
        (
            self.changes.load(Ordering::Acquire),
            lock(&self.detail).last.clone(),
        )
    }

    fn changed(&self, warning: bool, detail: String) {
        if warning {
            tracing::warn!("{detail}");
        } else {
            tracing::info!("{detail}");
        }
        lock(&self.detail).last = Some((warning, detail));
        self.changes.fetch_add(1, Ordering::AcqRel);
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The loop's end of the recorder: never blocks, never allocates.
#[derive(Clone, Debug)]
pub struct Tap {
    tx: SyncSender<Item>,
    status: Arc<Status>,
}

impl Tap {
    /// Whether a file is being written (skip building items when not).
    pub fn active(&self) -> bool {
        self.status.active()
    }

    /// Queue `item` if recording; count it as dropped if the queue is full.
    pub fn push(&self, item: Item) {
        if !self.status.active() {
            return;
        }
        match self.tx.try_send(item) {
            Ok(()) | Err(TrySendError::Disconnected(_)) => {}
            Err(TrySendError::Full(_)) => {
                self.status.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// Frames the writer's video queue holds before the camera's are dropped (and counted).
const VIDEO_QUEUE: usize = 8;

/// The camera's end of the recorder: at most `record.video_hz` frames a
/// second (by capture time), handed over without waiting.
#[derive(Debug)]
pub struct VideoTap {
    tx: SyncSender<VideoFrame>,
    status: Arc<Status>,
    period_ns: u64,
    /// Capture time from which the next frame may be recorded, ns.
    next_ns: AtomicU64,
}

impl VideoTap {
    /// The configured rate, Hz (0: frames are not recorded).
    pub fn rate_hz(&self) -> f64 {
        if self.period_ns == 0 {
            0.0
        } else {
            1e9 / self.period_ns as f64
        }
    }

    /// Queue `frame` if recording and its turn has come; count it as dropped if the queue is full.
    pub fn offer(&self, frame: &VideoFrame) {
        if self.period_ns == 0 || !self.status.active() {
            return;
        }
        let t = frame.capture_unix_ns;
        let next = self.next_ns.load(Ordering::Relaxed);
        if t < next && next - t < 10 * self.period_ns {
            return;
        }
        // The next slot is one period on from this one's, not from now, so the average rate
        // is the configured one; a clock step (or a long gap) restarts the schedule.
        let after = if t >= next && t - next < self.period_ns {
            next + self.period_ns
        } else {
            t + self.period_ns
        };
        self.next_ns.store(after, Ordering::Relaxed);
        match self.tx.try_send(frame.clone()) {
            Ok(()) | Err(TrySendError::Disconnected(_)) => {}
            Err(TrySendError::Full(_)) => {
                self.status.video_dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// Lidar scans the writer's scan queue holds before new ones are dropped (and counted).
const SCAN_QUEUE: usize = 16;

/// The ROS 2 link's end of the recorder: each scan as the car sent it, handed
/// over without waiting (from the link's thread).
#[derive(Debug)]
pub struct ScanTap {
    tx: SyncSender<(u64, LaserScan)>,
    status: Arc<Status>,
}

impl ScanTap {
    /// Queue `scan` if recording; count it as dropped if the queue is full.
    pub fn offer(&self, scan: &LaserScan) {
        if !self.status.active() {
            return;
        }
        match self.tx.try_send((unix_ns_now(), scan.clone())) {
            Ok(()) | Err(TrySendError::Disconnected(_)) => {}
            Err(TrySendError::Full(_)) => {
                self.status.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// What the writer needs to know besides the ticks.
#[derive(Clone, Debug)]
pub struct Context {
    /// `[record]`.
    pub config: RecordConfig,
    /// The car's range sensors (frames and limits of the `Range` messages).
    pub sensors: Vec<SensorConfig>,
    /// The whole configuration, TOML, token redacted (metadata and attachment).
    pub config_toml: String,
    /// Gains at start.
    pub gains: Gains,
    /// Mode at start.
    pub mode: Mode,
    /// Unix time of loop time zero, ns.
    pub epoch_unix_ns: u64,
}

/// A running recorder.
pub struct Recorder {
    /// The loop's end.
    pub tap: Tap,
    /// Shared state.
    pub status: Arc<Status>,
    /// The writer thread (ends when every [`Tap`] is dropped).
    pub thread: JoinHandle<()>,
    /// The camera's end.
    pub video: VideoTap,
    /// The lidar's end (used by the ROS 2 link).
    pub scan: ScanTap,
}

/// Start the writer thread; it records at once when `record.dir` is set.
pub fn spawn(ctx: Context) -> std::io::Result<Recorder> {
    let period_ns = if ctx.config.video_hz > 0.0 {
        (1e9 / ctx.config.video_hz) as u64
    } else {
        0
    };
    let (tx, rx) = sync_channel(ctx.config.queue);
    let (video_tx, video_rx) = sync_channel(VIDEO_QUEUE);
    let (scan_tx, scan_rx) = sync_channel(SCAN_QUEUE);
    let status = Arc::new(Status::default());
    status
        .want
        .store(ctx.config.dir.is_some(), Ordering::Release);
    let st = status.clone();
    let thread = std::thread::Builder::new()
        .name("recorder".into())
        .spawn(move || Writer::new(ctx, rx, (video_rx, scan_rx), st).run())?;
    Ok(Recorder {
        tap: Tap {
            tx,
            status: status.clone(),
        },
        status: status.clone(),
        thread,
        video: VideoTap {
            tx: video_tx,
            status: status.clone(),
            period_ns,
            next_ns: AtomicU64::new(0),
        },
        scan: ScanTap {
            tx: scan_tx,
            status,
        },
    })
}

/// The file under the MCAP writer: `flush` (which the writer calls when it
/// closes a chunk) also syncs the data to the disk and notes the size.
struct SyncFile {
    file: File,
    bytes: Arc<Status>,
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

type Mcap = mcap::Writer<BufWriter<SyncFile>>;

/// Channel ids of one file.
struct Channels {
    joints: u16,
    grip: u16,
    forces: [u16; 5],
    duty: u16,
    cmd: u16,
    imu: u16,
    ranges: Vec<u16>,
    wheel: u16,
    log: u16,
    image: u16,
    speed_limit: u16,
    scan: u16,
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
struct Session {
    mcap: Mcap,
    ch: Channels,
    path: PathBuf,
    opened: Instant,
    last_flush: Instant,
    seq: u32,
    cdr: CdrWriter,
    joints: JointState,
    last_grip: Option<Option<bool>>,
    last_car_frames: Option<u64>,
    last_state: Option<State>,
    last_governor_active: Option<bool>,
}

impl Session {
    fn create(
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

    fn settings(&mut self, ns: u64, gains: &Gains, mode: &Mode) -> mcap::McapResult<()> {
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

    fn put<M: Message>(&mut self, channel: u16, ns: u64, msg: &M) -> mcap::McapResult<()> {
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
    fn image(&mut self, f: &VideoFrame) -> mcap::McapResult<()> {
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

    fn log(&mut self, ns: u64, level: u8, msg: String) -> mcap::McapResult<()> {
        let log = Log {
            stamp: Time::from_nanos(ns),
            level,
            name: "teleop_gateway".into(),
            msg,
            ..Log::default()
        };
        self.put(self.ch.log, ns, &log)
    }

    fn tick(&mut self, ns: u64, k: &Tick, sensors: &[SensorConfig]) -> mcap::McapResult<u64> {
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

    fn event(&mut self, ns: u64, e: &LoopEvent) -> mcap::McapResult<()> {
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

/// Unix time of loop time zero, ns, for a loop whose epoch is `epoch`.
pub fn epoch_unix_ns(epoch: Instant) -> u64 {
    unix_ns_now().saturating_sub(u64::try_from(epoch.elapsed().as_nanos()).unwrap_or(0))
}

/// `teleop-YYYYMMDDTHHMMSSZ.mcap` for a Unix time in ns.
pub fn file_name(unix_ns: u64) -> String {
    let secs = unix_ns / 1_000_000_000;
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "teleop-{y:04}{m:02}{d:02}T{:02}{:02}{:02}Z.mcap",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// A new file in `dir` named by the time now (`-1`, `-2`… if taken); never overwrites.
fn create_file(dir: &Path) -> std::io::Result<(File, PathBuf)> {
    std::fs::create_dir_all(dir)?;
    let base = file_name(unix_ns_now());
    let stem = base.trim_end_matches(".mcap").to_string();
    for n in 0..1000 {
        let name = if n == 0 {
            base.clone()
        } else {
            format!("{stem}-{n}.mcap")
        };
        let path = dir.join(name);
        match File::options().write(true).create_new(true).open(&path) {
            Ok(f) => return Ok((f, path)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
    Err(std::io::Error::other("a thousand files of the same second"))
}

/// The writer thread.
struct Writer {
    ctx: Context,
    rx: Receiver<Item>,
    video_rx: Receiver<VideoFrame>,
    scan_rx: Receiver<(u64, LaserScan)>,
    st: Arc<Status>,
    session: Option<Session>,
    flush_every: Duration,
}

impl Writer {
    fn new(
        ctx: Context,
        rx: Receiver<Item>,
        (video_rx, scan_rx): (Receiver<VideoFrame>, Receiver<(u64, LaserScan)>),
        st: Arc<Status>,
    ) -> Self {
        let flush_every = Duration::from_secs_f64(ctx.config.flush_s);
        Self {
            ctx,
            rx,
            video_rx,
            scan_rx,
            st,
            session: None,
            flush_every,
        }
    }

    fn run(mut self) {
        loop {
            match self.rx.recv_timeout(Duration::from_millis(100)) {
                Ok(item) => self.write(item),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            while let Ok(frame) = self.video_rx.try_recv() {
                self.write_video(&frame);
            }
            while let Ok((at, scan)) = self.scan_rx.try_recv() {
                self.write_scan(at, &scan);
            }
            self.housekeeping();
        }
        self.stop("recording stopped: the gateway is stopping");
    }

    fn ns(&self, t: f64) -> u64 {
        self.ctx.epoch_unix_ns + (t.max(0.0) * 1e9) as u64
    }

    /// Start or stop as asked, flush and rotate on time.
    fn housekeeping(&mut self) {
        let want = self.st.want.load(Ordering::Acquire);
        match (&self.session, want) {
            (None, true) => self.start(),
            (Some(_), false) => self.stop("recording stopped"),
            _ => {}
        }
        let Some(s) = &mut self.session else { return };
        if s.last_flush.elapsed() < self.flush_every {
            return;
        }
        s.last_flush = Instant::now();
        if let Err(e) = s.mcap.flush() {
            return self.fail(&e);
        }
        let c = &self.ctx.config;
        let big = self.st.bytes.load(Ordering::Relaxed) as f64 >= c.rotate_mb * 1e6;
        if big || s.opened.elapsed().as_secs_f64() >= c.rotate_s {
            self.rotate();
        }
    }

    fn start(&mut self) {
        let Some(dir) = self.ctx.config.dir.clone() else {
            self.st.want.store(false, Ordering::Release);
            lock(&self.st.detail).warning =
                Some("no recording directory: set record.dir or --record DIR".into());
            self.st.changed(true, "cannot record: no directory".into());
            return;
        };
        let opened = create_file(&dir)
            .map_err(mcap::McapError::from)
            .and_then(|(f, p)| Session::create(f, p, &self.ctx, &self.st));
        match opened {
            Ok(s) => {
                let path = s.path.display().to_string();
                {
                    let mut d = lock(&self.st.detail);
                    d.file = Some(s.path.clone());
                    d.started = Some(s.opened);
                    d.warning = None;
                }
                self.session = Some(s);
                self.st.files.fetch_add(1, Ordering::Relaxed);
                self.st.open.store(true, Ordering::Release);
                self.st.active.store(true, Ordering::Release);
                self.st.changed(false, format!("recording to {path}"));
            }
            Err(e) => {
                let msg = format!("cannot record into {}: {}", dir.display(), describe(&e));
                self.give_up(msg);
            }
        }
    }

    /// Close the file (summary and footer), draining what the loop queued first.
    fn stop(&mut self, why: &str) {
        self.st.active.store(false, Ordering::Release);
        while let Ok(item) = self.rx.try_recv() {
            self.write(item);
        }
        if let Some(mut s) = self.session.take() {
            let path = s.path.display().to_string();
            match s.mcap.finish() {
                Ok(_) => self.st.changed(false, format!("{why}: {path} closed")),
                Err(e) => {
                    let msg = format!("closing {path}: {}", describe(&e));
                    self.give_up(msg);
                }
            }
        }
        lock(&self.st.detail).started = None;
        self.st.open.store(false, Ordering::Release);
    }

    /// The next file of the same session.
    fn rotate(&mut self) {
        if let Some(mut s) = self.session.take()
            && let Err(e) = s.mcap.finish()
        {
            let msg = format!(
                "recording stopped: closing {} failed: {}",
                s.path.display(),
                describe(&e)
            );
            return self.give_up(msg);
        }
        self.start();
    }

    fn write(&mut self, item: Item) {
        if let Item::Gains(_, g) = item {
            self.ctx.gains = g;
        }
        if let Item::Mode(_, m) = item {
            self.ctx.mode = m;
        }
        let ns = match item {
            Item::Tick(k) => self.ns(k.t),
            Item::Gains(t, _) | Item::Mode(t, _) => self.ns(t),
            Item::Event(LoopEvent::State { t, .. } | LoopEvent::Link { t, .. }) => self.ns(t),
        };
        let sensors = &self.ctx.sensors;
        let Some(s) = &mut self.session else { return };
        let r = match &item {
            Item::Tick(k) => s.tick(ns, k, sensors),
            Item::Gains(_, g) => s
                .log(ns, Log::INFO, format!("gains changed: {}", json(g)))
                .and_then(|()| s.settings(ns, g, &self.ctx.mode))
                .map(|()| 2),
            Item::Mode(_, m) => s
                .log(ns, Log::INFO, format!("mode changed: {}", json(m)))
                .and_then(|()| s.settings(ns, &self.ctx.gains, m))
                .map(|()| 2),
            Item::Event(e) => s.event(ns, e).map(|()| 1),
        };
        match r {
            Ok(n) => {
                self.st.messages.fetch_add(n, Ordering::Relaxed);
            }
            Err(e) => self.fail(&e),
        }
    }

    fn write_scan(&mut self, at_ns: u64, scan: &LaserScan) {
        let Some(s) = &mut self.session else { return };
        s.seq = s.seq.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: s.ch.scan,
            sequence: s.seq,
            log_time: at_ns,
            publish_time: scan.header.stamp.nanos(),
        };
        let bytes = scan.encode(&mut s.cdr);
        match s.mcap.write_to_known_channel(&header, bytes) {
            Ok(()) => {
                self.st.messages.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => self.fail(&e),
        }
    }

    fn write_video(&mut self, f: &VideoFrame) {
        let Some(s) = &mut self.session else { return };
        match s.image(f) {
            Ok(()) => {
                self.st.messages.fetch_add(1, Ordering::Relaxed);
                self.st.video_frames.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => self.fail(&e),
        }
    }

    /// A write failed: stop recording (the file is readable up to its last flush).
    fn fail(&mut self, e: &mcap::McapError) {
        let path = self
            .session
            .take()
            .map(|s| {
                let p = s.path.display().to_string();
                // Dropping the writer tries to finish the file; that fails
                // the same way and is ignored.
                drop(s);
                p
            })
            .unwrap_or_default();
        self.give_up(format!(
            "recording stopped: writing {path} failed: {}",
            describe(e)
        ));
    }

    fn give_up(&mut self, msg: String) {
        self.st.active.store(false, Ordering::Release);
        self.st.open.store(false, Ordering::Release);
        self.st.want.store(false, Ordering::Release);
        // What the loop queued meanwhile has nowhere to go.
        while self.rx.try_recv().is_ok() {}
        {
            let mut d = lock(&self.st.detail);
            d.warning = Some(msg.clone());
            d.started = None;
        }
        self.st.changed(true, msg);
    }
}

/// An error with its causes (the crate's own message leaves out the OS's).
fn describe(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        s.push_str(": ");
        s.push_str(&c.to_string());
        cause = c.source();
    }
    s
}

fn json<T: Serialize>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn file_names_are_utc_start_times() {
        // 2026-12-16T02:44:35Z.
        assert_eq!(
            file_name(1_797_389_075 * 1_000_000_000),
            "teleop-20261216T024435Z.mcap"
        );
        assert_eq!(file_name(0), "teleop-19700101T000000Z.mcap");
        // A leap day.
        assert_eq!(
            file_name(951_782_400 * 1_000_000_000),
            "teleop-20000229T000000Z.mcap"
        );
    }

    fn ctx(dir: Option<PathBuf>) -> Context {
        Context {
            config: RecordConfig {
                dir,
                flush_s: 0.05,
                queue: 64,
                ..RecordConfig::default()
            },
            sensors: crate::config::Config::default().vehicle.sensors,
            config_toml: crate::config::Config::default().to_toml_redacted(),
            gains: Gains::default(),
            mode: Mode::default(),
            epoch_unix_ns: unix_ns_now(),
        }
    }

    fn wait_for(what: &str, f: impl Fn() -> bool) {
        let until = Instant::now() + Duration::from_secs(10);
        while !f() {
            assert!(Instant::now() < until, "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    #[test]
    fn a_full_disk_is_an_error_that_says_so() {
        // /dev/full accepts the open and fails every write with ENOSPC.
        let file = File::options().write(true).open("/dev/full").unwrap();
        let st = Arc::new(Status::default());
        let c = ctx(None);
        let err = Session::create(file, "/dev/full".into(), &c, &st)
            .err()
            .map(|e| describe(&e))
            .unwrap_or_default();
        assert!(err.contains("No space left"), "{err}");
    }

    #[test]
    fn an_unwritable_directory_stops_recording_with_a_warning_and_nothing_else() {
        let tmp = std::env::temp_dir().join(format!("rec-notdir-{}", std::process::id()));
        std::fs::write(&tmp, b"a file, not a directory").unwrap();
        let rec = spawn(ctx(Some(tmp.join("sub")))).unwrap();
        wait_for("the warning", || rec.status.view().warning.is_some());
        let v = rec.status.view();
        assert!(!v.on);
        assert!(v.warning.unwrap().contains("cannot record into"));
        // The tap keeps working (and drops nothing: it is not recording).
        rec.tap.push(Item::Gains(0.0, Gains::default()));
        assert_eq!(rec.status.view().dropped, 0);
        let (n, last) = rec.status.last_change();
        assert!(n >= 1 && last.is_some_and(|(warn, _)| warn));
        std::fs::remove_file(&tmp).unwrap();
    }

    #[test]
    fn start_stop_and_a_full_queue_counts_drops() {
        let dir = std::env::temp_dir().join(format!("rec-ok-{}", std::process::id()));
        let rec = spawn(ctx(Some(dir.clone()))).unwrap();
        wait_for("recording", || rec.status.active());
        let tick = idle_tick(1);
        // Far more than the queue holds, faster than any disk: some are dropped.
        for _ in 0..20_000 {
            rec.tap.push(Item::Tick(tick));
        }
        wait_for("messages", || rec.status.view().messages > 0);
        assert!(rec.status.view().dropped > 0);
        rec.status.request(false);
        wait_for("stopped", || {
            !rec.status.active() && rec.status.view().file.is_some()
        });
        let file = rec.status.view().file.unwrap();
        assert!(std::fs::metadata(&file).unwrap().len() > 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn files_rotate_by_size_and_each_closes_complete() {
        let dir = std::env::temp_dir().join(format!("rec-rotate-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut c = ctx(Some(dir.clone()));
        // A few kB per file (the configuration refuses less than 1 MB; the
        // writer does not care).
        c.config.rotate_mb = 0.02;
        let rec = spawn(c).unwrap();
        wait_for("recording", || rec.status.active());
        let mut tick = idle_tick(0);
        let until = Instant::now() + Duration::from_secs(10);
        while rec.status.view().files < 3 {
            assert!(Instant::now() < until, "{:?}", rec.status.view());
            tick.t += 0.001;
            tick.car_frames += 1;
            rec.tap.push(Item::Tick(tick));
            std::thread::sleep(Duration::from_micros(200));
        }
        rec.status.request(false);
        wait_for("closed", || !rec.status.view().on);
        let mut files: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        files.sort();
        assert!(files.len() >= 3, "{files:?}");
        // The rotated files were finished: each ends with the MCAP magic.
        for f in &files[..files.len() - 1] {
            let bytes = std::fs::read(f).unwrap();
            assert!(bytes.ends_with(b"\x89MCAP0\r\n"), "{f:?} not closed");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_governors_limit_is_recorded_while_it_applies_and_once_after() {
        let dir = std::env::temp_dir().join(format!("rec-governor-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let rec = spawn(ctx(Some(dir.clone()))).unwrap();
        wait_for("recording", || rec.status.active());
        let mut tick = idle_tick(0);
        let limited = Some(control_core::Governor {
            limit: 0.5,
            sensor: 0,
            distance: 0.9,
        });
        // 3 ticks free, 5 limited, 4 free again: 5 active records and one that says it ended.
        for i in 0..12 {
            tick.t = f64::from(i) * 0.001;
            tick.out.governor = if (3..8).contains(&i) { limited } else { None };
            rec.tap.push(Item::Tick(tick));
        }
        wait_for("written", || rec.status.view().messages > 12);
        rec.status.request(false);
        wait_for("closed", || !rec.status.view().on);
        let file = rec.status.view().file.unwrap();
        let bytes = std::fs::read(&file).unwrap();
        let limits: Vec<SpeedLimit> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| m.unwrap())
            .filter(|m| m.channel.topic == "/vehicle/speed_limit")
            .map(|m| SpeedLimit::decode(&m.data).unwrap())
            .collect();
        assert_eq!(limits.len(), 6, "{limits:?}");
        assert!(
            limits[..5]
                .iter()
                .all(|l| l.active && l.limit == 0.5 && l.sensor == 0 && l.distance == 0.9)
        );
        assert!(!limits[5].active && limits[5].limit.is_infinite() && limits[5].sensor == -1);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// A tick of a controller at rest, after `car_frames` frames from the car.
    fn idle_tick(car_frames: u64) -> Tick {
        Tick {
            t: 0.0,
            inputs: Inputs::default(),
            out: Controller::new(control_core::Config::default()).step(&Inputs::default(), 0.001),
            wheel_speed: None,
            car_frames,
        }
    }

    use control_core::Controller;
}
