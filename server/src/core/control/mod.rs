//! The control loop: its own OS thread, absolute deadlines, one
//! `Controller::step` per tick, nothing that can wait on I/O.
//!
//! Each tick reads like ros2_control's read → update → write:
//! `drain_commands` (a bounded channel from the API) → `read_inputs` (the
//! e-stop flag, the newest arm and car samples, link health) →
//! `controller.step` with the measured `dt` → `write_outputs` (duties and the
//! car command to the drivers) → `emit_events` → `record` (a copy of the tick
//! into the recorder's bounded queue, while recording) → `publish` (a snapshot).
//! [`TimingStats`] records each timing figure once. Nothing on this path
//! allocates: the channel is a preallocated ring, snapshots go into
//! preallocated buffers, histograms are preallocated.
//!
//! # Locks
//! The loop takes no lock of its own, but the hardware drivers' handles are
//! mutex-guarded: per tick, `latest()` and `health()` of each link and the
//! vehicle's `send()` each lock that link's state mutex once, and the arm's
//! `send_pwm()` locks its one-slot outbox. Each is held only to copy a few
//! hundred bytes. The drivers' I/O threads hold the same mutexes only to
//! update counters and store a decoded sample, never across a system call, so
//! the longest the loop can wait is one such update (microseconds), and it
//! can never wait on I/O. The snapshot goes out through `ArcSwap`
//! (lock-free); counters are atomics.

//!
//! # Layout
//! - here: the loop's types (commands, events, flags, params) and [`ControlLoop`].
//! - `tick`: one tick, read → update → write → events → record → publish.
//! - `pacer`: absolute deadlines, sleep then spin.
//! - `timing`: the loop's self-measurement, recorded once, read three ways.
//! - `publish`: the snapshot and its preallocated buffers.
//! - `threads`: priorities, CPU affinity and the runtime's threads.

mod pacer;
mod publish;
mod threads;
mod tick;
mod timing;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use arc_swap::ArcSwap;
use control_core::{Controller, GainError, Gains, Mode, Outputs, ResetRefusal, State};
use tokio::sync::oneshot;

use crate::core::devices::{ArmPort, VehiclePort};
use crate::core::metrics::Metrics;

pub use crate::core::events::{Link, LoopEvent};
pub use pacer::{Pacer, Wake};
pub use publish::{Publisher, Snapshot};
use threads::tune_thread;
pub use threads::*;
use tick::Ticker;
pub use timing::{LoopReport, LoopStats, STATS_WINDOW, TimingStats};

thread_local! {
    static ON_LOOP_THREAD: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Whether the caller runs on the control loop's thread (allocation tests
/// count what happens there; a const thread-local, so asking never allocates).
pub fn on_loop_thread() -> bool {
    ON_LOOP_THREAD.with(std::cell::Cell::get)
}

/// How many commands the API may queue for the loop.
pub const COMMAND_QUEUE: usize = 64;
/// How many loop events may wait for the telemetry task.
pub const EVENT_QUEUE: usize = 256;

/// A request from the API to the loop.
#[derive(Debug)]
pub enum Command {
    /// Release the e-stop; the supervisor's answer comes back.
    Reset(oneshot::Sender<Result<(), ResetRefusal>>),
    /// Replace the gains (already merged and validated by the API).
    SetGains(Gains, oneshot::Sender<Result<(), Vec<GainError>>>),
    /// Replace the mode.
    SetMode(Mode, oneshot::Sender<()>),
}

/// Loop timing parameters.
#[derive(Clone, Copy, Debug)]
pub struct LoopParams {
    /// Rate, Hz.
    pub rate_hz: f64,
    /// Spin margin before each deadline.
    pub spin: Duration,
    /// Ask for `SCHED_FIFO`.
    pub realtime: bool,
    /// Its priority.
    pub priority: i32,
    /// Longest `dt` given to the control law, s.
    pub max_dt_s: f64,
    /// CPU to pin the loop to, if any.
    pub cpu: Option<usize>,
}

/// Flags shared with the loop.
#[derive(Debug, Default)]
pub struct LoopFlags {
    /// Latch the e-stop at the next tick.
    pub estop: AtomicBool,
    /// E-stop requests made so far, counted after `estop` is set: a
    /// snapshot that has seen fewer is older than a request, so the stop is
    /// reported latched from the moment it is asked for
    /// ([`Snapshot::estop_requests_seen`]).
    pub estop_requests: std::sync::atomic::AtomicU64,
    /// End the loop (it then zeroes the outputs).
    pub stop: AtomicBool,
    /// Clear the whole-run figures of the [`LoopReport`] (benchmarks start their window).
    pub restart_report: AtomicBool,
}

/// Everything the loop thread owns.
pub struct ControlLoop {
    /// The control law.
    pub controller: Controller,
    /// Arm link.
    pub arm: Box<dyn ArmPort>,
    /// Vehicle link.
    pub vehicle: Box<dyn VehiclePort>,
    /// Timing.
    pub params: LoopParams,
    /// Flags.
    pub flags: Arc<LoopFlags>,
    /// Counters for `/metrics`.
    pub metrics: Arc<Metrics>,
    /// Where snapshots go.
    pub snapshot: Arc<ArcSwap<Snapshot>>,
    /// Commands from the API.
    pub commands: Receiver<Command>,
    /// Events for the telemetry task.
    pub events: SyncSender<LoopEvent>,
    /// Time zero of `t`.
    pub epoch: Instant,
    /// The recorder's queue, if recording is configured at all.
    pub record: Option<crate::core::record::Tap>,
}

impl ControlLoop {
    /// Start the loop on its own thread named `control-loop`.
    pub fn spawn(self) -> std::io::Result<JoinHandle<LoopReport>> {
        std::thread::Builder::new()
            .name("control-loop".into())
            .spawn(move || self.run())
    }

    fn run(self) -> LoopReport {
        ON_LOOP_THREAD.with(|c| c.set(true));
        tune_thread(&self.params);
        let period = Duration::from_secs_f64(1.0 / self.params.rate_hz);
        let mut pacer = Pacer::new(period, self.params.spin);
        let mut ticker = Ticker::new(self);
        while !ticker.stopping() {
            let wake = pacer.wait();
            if !ticker.tick(&wake) {
                break;
            }
            ticker.timing.end(&wake, Instant::now());
        }
        ticker.shut_down()
    }
}

/// What a published [`Outputs`] says about the e-stop.
pub fn estopped(out: &Outputs) -> bool {
    out.state == State::EStopped
}

/// Whether the e-stop is latched or requested and about to be: true from
/// the moment [`LoopFlags::estop_requests`] counts a request the snapshot has
/// not seen.
pub fn estop_latched(snap: &Snapshot, flags: &LoopFlags) -> bool {
    estopped(&snap.out) || flags.estop_requests.load(Ordering::Acquire) > snap.estop_requests_seen
}
