//! The control loop: its own OS thread, absolute deadlines, one
//! `Controller::step` per tick, nothing that can wait on I/O or a lock.
//!
//! Each tick: take commands from the API (a bounded channel plus an e-stop
//! flag), read the newest arm and car samples, step the control law with the
//! measured `dt`, hand the duties and the car command to the drivers, publish
//! a snapshot. Nothing on this path allocates: the channel is a preallocated
//! ring, snapshots go into preallocated buffers, histograms are preallocated.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use arc_swap::ArcSwap;
use control_core::{
    Controller, GainError, Gains, Inputs, Mode, Outputs, Reason, ResetRefusal, State,
    VehicleCommand,
};
use hdrhistogram::Histogram;
use tokio::sync::oneshot;

use crate::devices::{ArmLink, LinkHealth, VehicleLink};
use crate::metrics::Metrics;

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

/// Something the telemetry side turns into a `{"type":"event"}`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LoopEvent {
    /// The supervisor changed state.
    State {
        /// Loop time, s.
        t: f64,
        /// New state.
        state: State,
        /// Why.
        reason: Reason,
    },
    /// A link went down or came back.
    Link {
        /// Loop time, s.
        t: f64,
        /// Which link.
        link: Link,
        /// Up now.
        up: bool,
    },
}

/// Which link.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Link {
    /// The arm's serial link.
    Arm,
    /// The car's UDP link.
    Vehicle,
}

impl Link {
    /// Its name in the API.
    pub fn name(self) -> &'static str {
        match self {
            Link::Arm => "arm",
            Link::Vehicle => "vehicle",
        }
    }
}

/// Live figures of the loop, refreshed once a second.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoopStats {
    /// Ticks per second over the last window.
    pub hz: f64,
    /// 99th percentile lateness over the last window, µs.
    pub lateness_p99_us: f64,
    /// Worst lateness over the last window, µs.
    pub lateness_max_us: f64,
    /// 99th percentile compute time over the last window, µs.
    pub compute_p99_us: f64,
    /// Overruns since start.
    pub overruns: u64,
    /// Missed (skipped) deadlines since start.
    pub missed: u64,
}

/// What the loop publishes every tick.
#[derive(Clone, Copy, Debug)]
pub struct Snapshot {
    /// Seconds since the gateway started.
    pub t: f64,
    /// Tick counter.
    pub tick: u64,
    /// What the tick read.
    pub inputs: Inputs,
    /// What it decided.
    pub out: Outputs,
    /// Gains in force.
    pub gains: Gains,
    /// Mode in force.
    pub mode: Mode,
    /// Arm link.
    pub arm: LinkHealth,
    /// Vehicle link.
    pub vehicle: LinkHealth,
    /// Wheel speed reported by the car, m/s.
    pub wheel_speed: Option<f64>,
    /// Loop figures.
    pub stats: LoopStats,
}

impl Snapshot {
    /// The snapshot before the first tick: links down, nothing commanded.
    pub fn initial(ctl: &Controller) -> Self {
        let inputs = Inputs {
            arm_link_up: false,
            vehicle_link_up: false,
            ..Inputs::default()
        };
        let mut probe = ctl.clone();
        let out = probe.step(&inputs, 0.0);
        Self {
            t: 0.0,
            tick: 0,
            inputs,
            out,
            gains: *ctl.gains(),
            mode: *ctl.mode(),
            arm: LinkHealth {
                age_s: f64::INFINITY,
                ..LinkHealth::default()
            },
            vehicle: LinkHealth {
                age_s: f64::INFINITY,
                ..LinkHealth::default()
            },
            wheel_speed: None,
            stats: LoopStats::default(),
        }
    }
}

/// Publishes snapshots into an `ArcSwap` without allocating: it recycles a
/// few buffers and writes only into one no reader holds.
pub struct Publisher {
    shared: Arc<ArcSwap<Snapshot>>,
    spare: Vec<Arc<Snapshot>>,
}

impl Publisher {
    /// Buffers kept besides the published one.
    const SPARES: usize = 4;

    /// A publisher for `shared`, allocating its buffers now.
    pub fn new(shared: Arc<ArcSwap<Snapshot>>) -> Self {
        let first = **shared.load();
        let spare = (0..Self::SPARES).map(|_| Arc::new(first)).collect();
        Self { shared, spare }
    }

    /// Publish `snap`; false when every buffer was still being read (skipped).
    pub fn publish(&mut self, snap: &Snapshot) -> bool {
        let Some(i) = self
            .spare
            .iter_mut()
            .position(|a| Arc::get_mut(a).is_some())
        else {
            return false;
        };
        let mut buf = self.spare.swap_remove(i);
        if let Some(slot) = Arc::get_mut(&mut buf) {
            *slot = *snap;
        }
        let old = self.shared.swap(buf);
        // Length stays at SPARES, within the capacity allocated in `new`.
        self.spare.push(old);
        true
    }
}

/// Absolute-deadline pacing: sleep until `spin` before the deadline, then spin.
#[derive(Debug)]
pub struct Pacer {
    period: Duration,
    spin: Duration,
    next: Instant,
}

/// One wake-up of the pacer.
#[derive(Clone, Copy, Debug)]
pub struct Wake {
    /// The deadline this tick is for.
    pub deadline: Instant,
    /// When the thread actually resumed.
    pub woke: Instant,
    /// `woke − deadline`.
    pub late: Duration,
    /// Deadlines skipped because the thread woke more than a period late.
    pub missed: u64,
    /// The next deadline.
    pub next: Instant,
}

impl Pacer {
    /// A pacer whose first deadline is one period from now.
    pub fn new(period: Duration, spin: Duration) -> Self {
        Self {
            period,
            spin,
            next: Instant::now() + period,
        }
    }

    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// Wait for the next deadline. After a stall the deadlines that passed are
    /// skipped and counted, never run back to back.
    pub fn wait(&mut self) -> Wake {
        let deadline = self.next;
        let now = Instant::now();
        if let Some(sleep) = deadline.checked_duration_since(now + self.spin) {
            std::thread::sleep(sleep);
        }
        let mut woke = Instant::now();
        while woke < deadline {
            std::hint::spin_loop();
            woke = Instant::now();
        }
        let late = woke - deadline;
        let period_ns = self.period.as_nanos().max(1);
        let missed = (late.as_nanos() / period_ns) as u64;
        // Stay on the original grid: the next deadline is the first one still ahead.
        self.next = deadline + self.period * (missed as u32 + 1);
        Wake {
            deadline,
            woke,
            late,
            missed,
            next: self.next,
        }
    }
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
    /// End the loop (it then zeroes the outputs).
    pub stop: AtomicBool,
    /// Clear the whole-run figures of the [`LoopReport`] (benchmarks start their window).
    pub restart_report: AtomicBool,
}

/// Whole-run histograms, handed back when the loop ends (benchmarks read them).
pub struct LoopReport {
    /// Lateness of every tick, ns.
    pub lateness_ns: Histogram<u64>,
    /// Compute time of every tick, ns.
    pub compute_ns: Histogram<u64>,
    /// Ticks run.
    pub ticks: u64,
    /// Deadlines skipped.
    pub missed: u64,
    /// Ticks that ran past the next deadline.
    pub overruns: u64,
}

fn histogram() -> Histogram<u64> {
    // 1 ns … 10 s at 3 significant figures, allocated once.
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("static histogram bounds are valid")
}

/// Everything the loop thread owns.
pub struct ControlLoop {
    /// The control law.
    pub controller: Controller,
    /// Arm link.
    pub arm: Box<dyn ArmLink>,
    /// Vehicle link.
    pub vehicle: Box<dyn VehicleLink>,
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
}

impl ControlLoop {
    /// Start the loop on its own thread named `control-loop`.
    pub fn spawn(self) -> std::io::Result<JoinHandle<LoopReport>> {
        std::thread::Builder::new()
            .name("control-loop".into())
            .spawn(move || self.run())
    }

    fn run(mut self) -> LoopReport {
        ON_LOOP_THREAD.with(|c| c.set(true));
        tune_thread(&self.params);
        let period = Duration::from_secs_f64(1.0 / self.params.rate_hz);
        let mut pacer = Pacer::new(period, self.params.spin);
        let mut publisher = Publisher::new(self.snapshot.clone());
        let mut snap = **self.snapshot.load();
        let mut inputs = snap.inputs;
        let mut report = LoopReport {
            lateness_ns: histogram(),
            compute_ns: histogram(),
            ticks: 0,
            missed: 0,
            overruns: 0,
        };
        let mut window_late = histogram();
        let mut window_compute = histogram();
        let mut window_start = Instant::now();
        let mut window_ticks = 0u64;
        let mut last_wake: Option<Instant> = None;
        let mut pending_reset: Option<oneshot::Sender<Result<(), ResetRefusal>>> = None;
        let mut prev_state = snap.out.state;
        let (mut prev_arm_up, mut prev_vehicle_up) = (false, false);
        let mut wheel_speed = None;

        while !self.flags.stop.load(Ordering::Relaxed) && !crate::safety::halted() {
            let wake = pacer.wait();
            if self.flags.restart_report.swap(false, Ordering::Relaxed) {
                report.lateness_ns.reset();
                report.compute_ns.reset();
                report.ticks = 0;
                report.missed = 0;
                report.overruns = 0;
            }
            let late_ns = wake.late.as_nanos() as u64;
            self.metrics.lateness.record_ns(late_ns);
            report.lateness_ns.saturating_record(late_ns.max(1));
            window_late.saturating_record(late_ns.max(1));
            if wake.missed > 0 {
                report.missed += wake.missed;
                self.metrics
                    .missed
                    .fetch_add(wake.missed, Ordering::Relaxed);
            }
            let dt = last_wake
                .map(|l| (wake.woke - l).as_secs_f64())
                .unwrap_or(period.as_secs_f64())
                .min(self.params.max_dt_s);
            last_wake = Some(wake.woke);

            // Commands: at most one reset per tick, so its answer is this tick's.
            while pending_reset.is_none() {
                match self.commands.try_recv() {
                    Ok(Command::Reset(tx)) => pending_reset = Some(tx),
                    Ok(Command::SetGains(g, tx)) => {
                        let _ = tx.send(self.controller.set_gains(g));
                    }
                    Ok(Command::SetMode(m, tx)) => {
                        self.controller.set_mode(m);
                        let _ = tx.send(());
                    }
                    Err(_) => break,
                }
            }
            inputs.estop = self.flags.estop.swap(false, Ordering::AcqRel);
            // A reset meeting an e-stop in the same tick waits for the next one,
            // so it is judged against the latched stop, never before it.
            let reset_reply = if inputs.estop {
                None
            } else {
                pending_reset.take()
            };
            inputs.reset = reset_reply.is_some();

            if let Some(a) = self.arm.latest() {
                inputs.q = a.q;
                inputs.qd = a.qd;
                inputs.grip = a.grip;
            }
            let arm = self.arm.health();
            inputs.arm_link_up = arm.up;
            if let Some(c) = self.vehicle.latest() {
                inputs.acc = c.acc;
                inputs.gyro = c.gyro;
                inputs.ranges = c.ranges;
                inputs.n_ranges = c.n_ranges;
                wheel_speed = c.wheel_speed;
            }
            let vehicle = self.vehicle.health();
            inputs.vehicle_link_up = vehicle.up;

            let out = self.controller.step(&inputs, dt);
            if crate::safety::halted() {
                break;
            }
            let stopped = out.state == State::EStopped;
            let motors = !matches!(out.state, State::EStopped | State::Fault);
            self.vehicle.send(out.command, stopped);
            self.arm.send_pwm(out.pwm, motors);

            if let (Some(tx), Some(answer)) = (reset_reply, out.reset) {
                let _ = tx.send(answer);
            }
            inputs.reset = false;
            inputs.estop = false;

            let t = (wake.woke - self.epoch).as_secs_f64();
            if out.state != prev_state {
                prev_state = out.state;
                self.event(LoopEvent::State {
                    t,
                    state: out.state,
                    reason: out.reason,
                });
            }
            if arm.up != prev_arm_up {
                prev_arm_up = arm.up;
                self.event(LoopEvent::Link {
                    t,
                    link: Link::Arm,
                    up: arm.up,
                });
            }
            if vehicle.up != prev_vehicle_up {
                prev_vehicle_up = vehicle.up;
                self.event(LoopEvent::Link {
                    t,
                    link: Link::Vehicle,
                    up: vehicle.up,
                });
            }

            report.ticks += 1;
            window_ticks += 1;
            self.metrics.ticks.fetch_add(1, Ordering::Relaxed);
            let window = wake.woke - window_start;
            if window >= Duration::from_secs(1) {
                snap.stats = LoopStats {
                    hz: window_ticks as f64 / window.as_secs_f64(),
                    lateness_p99_us: window_late.value_at_quantile(0.99) as f64 / 1e3,
                    lateness_max_us: window_late.max() as f64 / 1e3,
                    compute_p99_us: window_compute.value_at_quantile(0.99) as f64 / 1e3,
                    overruns: report.overruns,
                    missed: report.missed,
                };
                window_late.reset();
                window_compute.reset();
                window_ticks = 0;
                window_start = wake.woke;
            }
            snap.t = t;
            snap.tick = report.ticks;
            snap.inputs = inputs;
            snap.out = out;
            snap.gains = *self.controller.gains();
            snap.mode = *self.controller.mode();
            snap.arm = arm;
            snap.vehicle = vehicle;
            snap.wheel_speed = wheel_speed;
            if !publisher.publish(&snap) {
                self.metrics
                    .snapshots_skipped
                    .fetch_add(1, Ordering::Relaxed);
            }

            let done = Instant::now();
            let compute_ns = (done - wake.woke).as_nanos() as u64;
            self.metrics.compute.record_ns(compute_ns);
            report.compute_ns.saturating_record(compute_ns.max(1));
            window_compute.saturating_record(compute_ns.max(1));
            if done > wake.next {
                report.overruns += 1;
                self.metrics.overruns.fetch_add(1, Ordering::Relaxed);
            }
        }
        // Leaving, for whatever reason: the safe answer is zero, said a few times.
        for _ in 0..3 {
            self.vehicle.send(VehicleCommand::ZERO, true);
            self.arm.send_pwm([0.0; 3], false);
            std::thread::sleep(Duration::from_millis(2));
        }
        report
    }

    fn event(&self, e: LoopEvent) {
        match self.events.try_send(e) {
            Ok(()) | Err(TrySendError::Disconnected(_)) => {}
            // Nobody is draining events fast enough: telemetry still shows the state.
            Err(TrySendError::Full(_)) => {}
        }
    }
}

/// Lower the timer slack and, when asked, switch to `SCHED_FIFO` (warning if refused).
fn tune_thread(params: &LoopParams) {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: prctl with PR_SET_TIMERSLACK only changes this thread's timer slack.
        unsafe {
            libc::prctl(libc::PR_SET_TIMERSLACK, 1usize, 0usize, 0usize, 0usize);
        }
        if let Some(cpu) = params.cpu {
            // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET and
            // sched_setaffinity act on it and on this thread only.
            let rc = unsafe {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
            };
            if rc == 0 {
                tracing::info!(cpu, "control loop pinned");
            } else {
                tracing::warn!(cpu, error = %std::io::Error::last_os_error(), "cannot pin the control loop");
            }
        }
        if params.realtime {
            let param = libc::sched_param {
                sched_priority: params.priority,
            };
            // SAFETY: valid pointer to a local sched_param; acts on the calling thread.
            let rc = unsafe {
                libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param)
            };
            if rc == 0 {
                tracing::info!(priority = params.priority, "control loop runs SCHED_FIFO");
            } else {
                tracing::warn!(
                    error = %std::io::Error::from_raw_os_error(rc),
                    "SCHED_FIFO refused; the control loop runs with normal priority"
                );
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    if params.realtime {
        tracing::warn!("realtime scheduling is only supported on Linux");
    }
}

/// Keep the calling thread off the control loop's CPU (when it is pinned),
/// so that the async side's socket work, and the kernel's network processing
/// it triggers on its CPU, never delays the loop. For the runtime's threads.
pub fn avoid_loop_cpu(loop_cpu: Option<usize>) {
    #[cfg(target_os = "linux")]
    if let Some(cpu) = loop_cpu {
        let n = std::thread::available_parallelism().map_or(1, |n| n.get());
        if n < 2 {
            return;
        }
        // SAFETY: a zeroed cpu_set_t is a valid empty set; this thread only.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            for c in (0..n).filter(|&c| c != cpu) {
                libc::CPU_SET(c, &mut set);
            }
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = loop_cpu;
}

/// What a published [`Outputs`] says about the e-stop.
pub fn estopped(out: &Outputs) -> bool {
    out.state == State::EStopped
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn pacer_skips_missed_deadlines_instead_of_bursting() {
        let period = Duration::from_millis(1);
        let mut p = Pacer::new(period, Duration::from_micros(100));
        let first = p.wait();
        // A 5.5 ms stall: five deadlines pass.
        std::thread::sleep(Duration::from_micros(5_500));
        let after = p.wait();
        assert!(after.missed >= 4, "missed {}", after.missed);
        // The next deadline is in the future, on the original grid.
        assert!(after.next > Instant::now() - Duration::from_micros(50));
        let steps = (after.next - first.deadline).as_nanos() % period.as_nanos();
        assert_eq!(steps, 0);
        let next = p.wait();
        assert_eq!(next.deadline, after.next);
    }

    #[test]
    fn publisher_never_overwrites_a_buffer_being_read() {
        let ctl = Controller::new(control_core::Config::default());
        let shared = Arc::new(ArcSwap::from_pointee(Snapshot::initial(&ctl)));
        let mut p = Publisher::new(shared.clone());
        let mut held = Vec::new();
        let mut snap = **shared.load();
        for tick in 1..=20 {
            snap.tick = tick;
            if p.publish(&snap) {
                held.push(shared.load_full());
            }
        }
        // Every buffer we hold keeps the tick it was published with.
        let ticks: Vec<u64> = held.iter().map(|s| s.tick).collect();
        let mut sorted = ticks.clone();
        sorted.dedup();
        assert_eq!(ticks, sorted);
        assert!(ticks.len() <= Publisher::SPARES + 1);
        drop(held);
        snap.tick = 99;
        assert!(p.publish(&snap));
        assert_eq!(shared.load().tick, 99);
    }
}
