//! The ends of the recorder's queues: `try_send` of plain values, never a wait.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};

use control_core::{Gains, Inputs, Mode, Outputs};
use ros_msgs::LaserScan;

use drivers::video::{VideoFrame, unix_ns_now};

use super::Status;
use crate::core::events::LoopEvent;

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

/// The loop's end of the recorder: never blocks, never allocates.
#[derive(Clone, Debug)]
pub struct Tap {
    pub(super) tx: SyncSender<Item>,
    pub(super) status: Arc<Status>,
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
pub(super) const VIDEO_QUEUE: usize = 8;

/// The camera's end of the recorder: at most `record.video_hz` frames a
/// second (by capture time), handed over without waiting.
#[derive(Debug)]
pub struct VideoTap {
    pub(super) tx: SyncSender<VideoFrame>,
    pub(super) status: Arc<Status>,
    pub(super) period_ns: u64,
    /// Capture time from which the next frame may be recorded, ns.
    pub(super) next_ns: AtomicU64,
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
pub(super) const SCAN_QUEUE: usize = 16;

/// The ROS 2 link's end of the recorder: each scan as the car sent it, handed
/// over without waiting (from the link's thread).
#[derive(Debug)]
pub struct ScanTap {
    pub(super) tx: SyncSender<(u64, LaserScan)>,
    pub(super) status: Arc<Status>,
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
