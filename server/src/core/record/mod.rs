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

//!
//! # Layout
//! - here: the [`Status`] the loop, the writer and the API share, and [`spawn`]'s parts.
//! - `tap`: the loop's, the camera's and the lidar's ends of the queues.
//! - `mcap`: one open file: its channels and the mapping of each item to ROS 2 messages.
//! - `writer`: the thread, rotation, file names.

mod mcap;
mod tap;
mod writer;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use control_core::{Gains, Mode};
use serde::Serialize;

use crate::config::{RecordConfig, SensorConfig};
use drivers::video::unix_ns_now;

pub use mcap::{FORCE_TOPICS, IMAGE_TOPIC, JOINTS};
pub use tap::{Item, ScanTap, Tap, Tick, VideoTap};
pub use writer::{file_name, spawn};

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

/// Unix time of loop time zero, ns, for a loop whose epoch is `epoch`.
pub fn epoch_unix_ns(epoch: Instant) -> u64 {
    unix_ns_now().saturating_sub(u64::try_from(epoch.elapsed().as_nanos()).unwrap_or(0))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use std::fs::File;
    use std::time::Duration;

    use control_core::Inputs;
    use ros_msgs::Message as _;
    use ros_msgs::teleop::SpeedLimit;

    use super::mcap::Session;
    use super::writer::describe;
    use super::*;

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
        let limits: Vec<SpeedLimit> = ::mcap::MessageStream::new(&bytes)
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
