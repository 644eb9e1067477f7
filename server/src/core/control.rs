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

use crate::core::devices::{ArmPort, PortStatus, VehiclePort};
use crate::core::metrics::Metrics;
use crate::core::record::Item;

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
    pub arm: PortStatus,
    /// Vehicle link.
    pub vehicle: PortStatus,
    /// Wheel speed reported by the car, m/s.
    pub wheel_speed: Option<f64>,
    /// Loop figures.
    pub stats: LoopStats,
    /// [`LoopFlags::estop_requests`] as this tick read it, before taking the flag.
    pub estop_requests_seen: u64,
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
            arm: PortStatus {
                age_s: f64::INFINITY,
                ..PortStatus::default()
            },
            vehicle: PortStatus {
                age_s: f64::INFINITY,
                ..PortStatus::default()
            },
            wheel_speed: None,
            stats: LoopStats::default(),
            estop_requests_seen: 0,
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

impl Wake {
    /// The pacer's arithmetic, without a clock: a thread that was due at
    /// `deadline` and resumed at `woke` is `late` by the difference; every
    /// whole period of lateness is a deadline skipped (never run back to
    /// back), and the next deadline stays on the original grid.
    pub fn settle(deadline: Instant, woke: Instant, period: Duration) -> Self {
        let late = woke.saturating_duration_since(deadline);
        let missed = (late.as_nanos() / period.as_nanos().max(1)) as u64;
        let steps = u32::try_from(missed.saturating_add(1)).unwrap_or(u32::MAX);
        Self {
            deadline,
            woke,
            late,
            missed,
            next: deadline + period.saturating_mul(steps),
        }
    }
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

    /// Wait for the next deadline; see [`Wake::settle`] for what is reported.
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
        let wake = Wake::settle(deadline, woke, self.period);
        self.next = wake.next;
        wake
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

impl LoopReport {
    /// The lateness figures as one Markdown table row, µs (`docs/benchmarks.md`'s
    /// columns: ticks, p50, p99, p99.9, max, missed, overruns).
    pub fn lateness_row(&self, name: &str) -> String {
        let h = &self.lateness_ns;
        let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
        format!(
            "| {name} | {} | {:.1} | {:.1} | {:.1} | {:.0} | {} | {} |",
            self.ticks,
            us(0.5),
            us(0.99),
            us(0.999),
            h.max() as f64 / 1e3,
            self.missed,
            self.overruns
        )
    }

    fn new() -> Self {
        Self {
            lateness_ns: histogram(),
            compute_ns: histogram(),
            ticks: 0,
            missed: 0,
            overruns: 0,
        }
    }

    fn clear(&mut self) {
        self.lateness_ns.reset();
        self.compute_ns.reset();
        self.ticks = 0;
        self.missed = 0;
        self.overruns = 0;
    }
}

fn histogram() -> Histogram<u64> {
    // 1 ns … 10 s at 3 significant figures, allocated once.
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("static histogram bounds are valid")
}

/// How long the live figures of [`LoopStats`] are gathered before they are shown.
pub const STATS_WINDOW: Duration = Duration::from_secs(1);

/// The loop's self-measurement. Each figure is recorded once, here, and
/// feeds its three readers: `/metrics` (atomics), the whole-run
/// [`LoopReport`] and the [`STATS_WINDOW`] behind [`LoopStats`].
pub struct TimingStats {
    metrics: Arc<Metrics>,
    run: LoopReport,
    window_late: Histogram<u64>,
    window_compute: Histogram<u64>,
    window_start: Option<Instant>,
    window_ticks: u64,
}

impl TimingStats {
    /// Empty figures reporting to `metrics`; allocates its histograms now.
    pub fn new(metrics: Arc<Metrics>) -> Self {
        Self {
            metrics,
            run: LoopReport::new(),
            window_late: histogram(),
            window_compute: histogram(),
            window_start: None,
            window_ticks: 0,
        }
    }

    /// A tick began: its lateness and the deadlines skipped before it.
    pub fn begin(&mut self, wake: &Wake) {
        let late_ns = u64::try_from(wake.late.as_nanos()).unwrap_or(u64::MAX);
        self.metrics.lateness.record_ns(late_ns);
        self.run.lateness_ns.saturating_record(late_ns.max(1));
        self.window_late.saturating_record(late_ns.max(1));
        if wake.missed > 0 {
            self.run.missed += wake.missed;
            self.metrics
                .missed
                .fetch_add(wake.missed, Ordering::Relaxed);
        }
        self.run.ticks += 1;
        self.window_ticks += 1;
        self.metrics.ticks.fetch_add(1, Ordering::Relaxed);
        self.window_start.get_or_insert(wake.woke);
    }

    /// The tick's work ended at `done`: its compute time, and an overrun if
    /// it ran past the next deadline.
    pub fn end(&mut self, wake: &Wake, done: Instant) {
        let ns =
            u64::try_from(done.saturating_duration_since(wake.woke).as_nanos()).unwrap_or(u64::MAX);
        self.metrics.compute.record_ns(ns);
        self.run.compute_ns.saturating_record(ns.max(1));
        self.window_compute.saturating_record(ns.max(1));
        if done > wake.next {
            self.run.overruns += 1;
            self.metrics.overruns.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Ticks counted since start (or since the report was restarted).
    pub fn ticks(&self) -> u64 {
        self.run.ticks
    }

    /// The window's figures once [`STATS_WINDOW`] has passed at `now`
    /// (a new window starts then), else `None`.
    pub fn window(&mut self, now: Instant) -> Option<LoopStats> {
        let span = now.saturating_duration_since(self.window_start?);
        if span < STATS_WINDOW {
            return None;
        }
        let us = |ns: u64| ns as f64 / 1e3;
        let stats = LoopStats {
            hz: self.window_ticks as f64 / span.as_secs_f64(),
            lateness_p99_us: us(self.window_late.value_at_quantile(0.99)),
            lateness_max_us: us(self.window_late.max()),
            compute_p99_us: us(self.window_compute.value_at_quantile(0.99)),
            overruns: self.run.overruns,
            missed: self.run.missed,
        };
        self.window_late.reset();
        self.window_compute.reset();
        self.window_ticks = 0;
        self.window_start = Some(now);
        Some(stats)
    }

    /// Clear the whole-run report (not `/metrics`, not the window).
    pub fn restart_report(&mut self) {
        self.run.clear();
    }

    /// The whole-run report.
    pub fn into_report(self) -> LoopReport {
        self.run
    }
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

type ResetReply = oneshot::Sender<Result<(), ResetRefusal>>;

/// The loop's state between ticks, and the tick itself:
/// `drain_commands → read_inputs → controller.step → write_outputs →
/// emit_events → publish` (ros2_control's read → update → write). The time
/// comes in as a [`Wake`], so a test ticks it by hand.
struct Ticker {
    lp: ControlLoop,
    publisher: Publisher,
    timing: TimingStats,
    snap: Snapshot,
    inputs: Inputs,
    /// A reset taken off the queue and not yet answered.
    pending_reset: Option<ResetReply>,
    last_wake: Option<Instant>,
    prev_state: State,
    prev_arm_up: bool,
    prev_vehicle_up: bool,
    wheel_speed: Option<f64>,
    /// Loop time of the last tick, s (stamps the gain and mode changes it applies).
    t_last: f64,
    /// See [`Snapshot::estop_requests_seen`].
    estop_requests_seen: u64,
}

/// What `read_inputs` found besides the controller's inputs.
struct Read {
    arm: PortStatus,
    vehicle: PortStatus,
    /// The reset this tick answers.
    reset: Option<ResetReply>,
}

impl Ticker {
    fn new(lp: ControlLoop) -> Self {
        let publisher = Publisher::new(lp.snapshot.clone());
        let timing = TimingStats::new(lp.metrics.clone());
        let snap = **lp.snapshot.load();
        Self {
            lp,
            publisher,
            timing,
            inputs: snap.inputs,
            prev_state: snap.out.state,
            snap,
            pending_reset: None,
            last_wake: None,
            prev_arm_up: false,
            prev_vehicle_up: false,
            wheel_speed: None,
            t_last: 0.0,
            estop_requests_seen: 0,
        }
    }

    fn stopping(&self) -> bool {
        self.lp.flags.stop.load(Ordering::Relaxed) || crate::core::safety::halted()
    }

    /// One tick at `wake`; false when the process is halting (nothing written).
    fn tick(&mut self, wake: &Wake) -> bool {
        if self.lp.flags.restart_report.swap(false, Ordering::Relaxed) {
            self.timing.restart_report();
        }
        self.timing.begin(wake);
        let dt = self.dt(wake.woke);
        self.drain_commands();
        let mut read = self.read_inputs();
        let out = self.lp.controller.step(&self.inputs, dt);
        if crate::core::safety::halted() {
            // The panic hook has zeroed the links; nothing may overwrite that.
            return false;
        }
        self.write_outputs(&out);
        if let (Some(tx), Some(answer)) = (read.reset.take(), out.reset) {
            let _ = tx.send(answer);
        }
        let t = wake
            .woke
            .saturating_duration_since(self.lp.epoch)
            .as_secs_f64();
        self.t_last = t;
        self.emit_events(t, &out, &read);
        if self
            .lp
            .record
            .as_ref()
            .is_some_and(crate::core::record::Tap::active)
        {
            self.record(Item::Tick(crate::core::record::Tick {
                t,
                inputs: self.inputs,
                out,
                wheel_speed: self.wheel_speed,
                car_frames: read.vehicle.frames,
            }));
        }
        self.publish(t, wake.woke, out, &read);
        true
    }

    /// Hand `item` to the recorder (a `try_send`: never waits, never allocates).
    fn record(&self, item: Item) {
        if let Some(tap) = &self.lp.record {
            tap.push(item);
        }
    }

    /// The measured tick interval, capped at `max_dt_s` (the period at first).
    fn dt(&mut self, woke: Instant) -> f64 {
        let period = 1.0 / self.lp.params.rate_hz;
        let dt = self
            .last_wake
            .map_or(period, |l| woke.saturating_duration_since(l).as_secs_f64());
        self.last_wake = Some(woke);
        dt.min(self.lp.params.max_dt_s)
    }

    /// Apply gain and mode changes; take at most one reset per tick, so its
    /// answer is this tick's (commands behind it wait for the next tick).
    fn drain_commands(&mut self) {
        while self.pending_reset.is_none() {
            match self.lp.commands.try_recv() {
                Ok(Command::Reset(tx)) => self.pending_reset = Some(tx),
                Ok(Command::SetGains(g, tx)) => {
                    let r = self.lp.controller.set_gains(g);
                    if r.is_ok() {
                        self.record(Item::Gains(self.t_last, g));
                    }
                    let _ = tx.send(r);
                }
                Ok(Command::SetMode(m, tx)) => {
                    self.lp.controller.set_mode(m);
                    self.record(Item::Mode(self.t_last, m));
                    let _ = tx.send(());
                }
                Err(_) => break,
            }
        }
    }

    /// The e-stop flag, the pending reset, the newest samples and link health.
    fn read_inputs(&mut self) -> Read {
        // The count first: every request it includes has set the flag already.
        self.estop_requests_seen = self.lp.flags.estop_requests.load(Ordering::Acquire);
        let inputs = &mut self.inputs;
        inputs.estop = self.lp.flags.estop.swap(false, Ordering::AcqRel);
        // A reset meeting an e-stop in the same tick waits for the next one,
        // so it is judged against the latched stop, never before it.
        let reset = if inputs.estop {
            None
        } else {
            self.pending_reset.take()
        };
        inputs.reset = reset.is_some();
        if let Some(a) = self.lp.arm.latest() {
            inputs.q = a.q;
            inputs.qd = a.qd;
            inputs.step_rate = a.step_rate;
            inputs.grip = a.grip;
        }
        let arm = self.lp.arm.health();
        inputs.arm_link_up = arm.up;
        inputs.arm_clock_stalled = arm.clock_stalled;
        inputs.arm_motor_fault = self.lp.arm.motor_fault();
        inputs.vehicle_intrusion = self.lp.vehicle.intrusion();
        if let Some(c) = self.lp.vehicle.latest() {
            inputs.acc = c.acc;
            inputs.gyro = c.gyro;
            inputs.ranges = c.ranges;
            inputs.n_ranges = c.n_ranges;
            self.wheel_speed = c.wheel_speed;
        }
        let vehicle = self.lp.vehicle.health();
        inputs.vehicle_link_up = vehicle.up;
        inputs.vehicle_rtt_s = vehicle.rtt_s;
        // The governor's latency allowance; a link that never spoke is down anyway.
        inputs.vehicle_age_s = if vehicle.age_s.is_finite() {
            vehicle.age_s
        } else {
            0.0
        };
        Read {
            arm,
            vehicle,
            reset,
        }
    }

    /// The car's command (flagged as an e-stop while latched) and the motor
    /// duties (disabled while stopped or faulted).
    fn write_outputs(&mut self, out: &Outputs) {
        // A request made since this tick read its inputs has already sent
        // zero through the stopper (it counts itself first): never overwrite
        // that stop with this tick's older decision.
        let stopped = out.state == State::EStopped
            || self.lp.flags.estop_requests.load(Ordering::Acquire) > self.estop_requests_seen;
        let motors = !matches!(out.state, State::EStopped | State::Fault);
        self.lp.vehicle.send(out.command, stopped);
        self.lp.arm.send_pwm(out.pwm, motors);
    }

    /// One event per change of state or link, never one per tick.
    fn emit_events(&mut self, t: f64, out: &Outputs, read: &Read) {
        if out.state != self.prev_state {
            self.prev_state = out.state;
            self.event(LoopEvent::State {
                t,
                state: out.state,
                reason: out.reason,
            });
        }
        if read.arm.up != self.prev_arm_up {
            self.prev_arm_up = read.arm.up;
            self.event(LoopEvent::Link {
                t,
                link: Link::Arm,
                up: read.arm.up,
            });
        }
        if read.vehicle.up != self.prev_vehicle_up {
            self.prev_vehicle_up = read.vehicle.up;
            self.event(LoopEvent::Link {
                t,
                link: Link::Vehicle,
                up: read.vehicle.up,
            });
        }
    }

    fn event(&self, e: LoopEvent) {
        self.record(Item::Event(e));
        match self.lp.events.try_send(e) {
            Ok(()) | Err(TrySendError::Disconnected(_)) => {}
            // Nobody is draining events fast enough: telemetry still shows the state.
            Err(TrySendError::Full(_)) => {}
        }
    }

    /// The snapshot of this tick, into a buffer no reader holds.
    fn publish(&mut self, t: f64, woke: Instant, out: Outputs, read: &Read) {
        if let Some(stats) = self.timing.window(woke) {
            self.snap.stats = stats;
        }
        let snap = &mut self.snap;
        snap.t = t;
        snap.tick = self.timing.ticks();
        // The one-tick requests are spent: the snapshot shows what is held.
        snap.inputs = Inputs {
            reset: false,
            estop: false,
            ..self.inputs
        };
        snap.out = out;
        snap.gains = *self.lp.controller.gains();
        snap.mode = *self.lp.controller.mode();
        snap.arm = read.arm;
        snap.vehicle = read.vehicle;
        snap.wheel_speed = self.wheel_speed;
        snap.estop_requests_seen = self.estop_requests_seen;
        if !self.publisher.publish(snap) {
            self.lp
                .metrics
                .snapshots_skipped
                .fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Leaving, for whatever reason: the safe answer is zero, said a few times.
    fn shut_down(mut self) -> LoopReport {
        for _ in 0..3 {
            self.lp.vehicle.send(VehicleCommand::ZERO, true);
            self.lp.arm.send_pwm([0.0; 3], false);
            std::thread::sleep(Duration::from_millis(2));
        }
        self.timing.into_report()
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
            match drivers::rt::try_set_fifo(params.priority) {
                Ok(()) => {
                    tracing::info!(priority = params.priority, "control loop runs SCHED_FIFO");
                }
                Err(e) => tracing::warn!(
                    error = %e,
                    "SCHED_FIFO refused; the control loop runs with normal priority"
                ),
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    if params.realtime {
        tracing::warn!("realtime scheduling is only supported on Linux");
    }
}

/// The e-stop threads' and the signal thread's `SCHED_FIFO` priorities
/// (kept in `config`, beside the `control.io_priority` they bound).
pub use crate::config::{ESTOP_PRIORITY, SIGNAL_PRIORITY};

/// `SCHED_FIFO` priority of the async runtime's threads, `None` for normal:
/// `control.io_priority` while the loop is real-time, kept below the
/// threads that carry a stop (and so below the loop).
///
/// Why at all: the REST and WebSocket e-stops are handled on a runtime
/// thread, which sends the stop to the car itself; at normal priority its
/// wake-up waits behind whatever else runs (issue 24: REST → car p99 0.7 ms
/// beside the car and arm, 1.9 ms with four busy processes; 0.40 and 0.46 ms
/// at `SCHED_FIFO` 10). Why so low: the loop (50) and the e-stop threads
/// (45) must preempt HTTP work, whatever a client sends.
pub fn io_priority(config: &crate::config::Config) -> Option<i32> {
    let c = &config.control;
    if !c.realtime || c.io_priority <= 0 {
        return None;
    }
    let cap = ESTOP_PRIORITY.min(c.realtime_priority - 1) - 1;
    (cap >= 1).then(|| c.io_priority.min(cap))
}

/// What every thread of the async runtime runs first: off the loop's CPU
/// ([`avoid_loop_cpu`]) and, with `io_priority`, `SCHED_FIFO` at it. The
/// threads such a thread starts begin at normal priority
/// (`SCHED_RESET_ON_FORK`): only the runtime's own threads are raised.
pub fn io_thread_start(loop_cpu: Option<usize>, io_priority: Option<i32>) {
    avoid_loop_cpu(loop_cpu);
    if let Some(p) = io_priority
        && !drivers::rt::set_fifo_not_inherited(p)
    {
        static WARNED: AtomicBool = AtomicBool::new(false);
        if !WARNED.swap(true, Ordering::Relaxed) {
            tracing::warn!(
                priority = p,
                "SCHED_FIFO refused; the async runtime (HTTP, WebSocket, the REST e-stop) runs with normal priority"
            );
        }
    }
}

/// Ask the kernel to keep every CPU out of idle states deeper than 0 µs of
/// exit latency, for as long as the returned file stays open (the PM QoS
/// interface cyclictest uses); `None` where that is not allowed or not there.
pub fn hold_cpus_awake() -> Option<std::fs::File> {
    use std::io::Write as _;
    let opened = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .and_then(|mut f| f.write_all(&0i32.to_ne_bytes()).map(|()| f));
    match opened {
        Ok(f) => {
            tracing::info!(
                "CPUs kept out of deep idle states while the gateway runs (control.keep_cpus_awake)"
            );
            Some(f)
        }
        Err(e) => {
            tracing::debug!(error = %e, "cannot hold /dev/cpu_dma_latency; CPUs may idle");
            None
        }
    }
}

/// Keep the calling thread off the control loop's CPU (when it is pinned),
/// so that the async side's socket work, and the kernel's network processing
/// it triggers on its CPU, never delays the loop. For the runtime's threads.
pub fn avoid_loop_cpu(loop_cpu: Option<usize>) {
    #[cfg(target_os = "linux")]
    if let Some(cpu) = loop_cpu.filter(|&c| c < libc::CPU_SETSIZE as usize) {
        // SAFETY: a zeroed cpu_set_t is a valid empty set; sched_getaffinity
        // fills it and sched_setaffinity reads it, for this thread only.
        unsafe {
            // The CPUs this thread may use now (a cpuset may allow 4–7 only),
            // less the loop's; left as it is if that would leave none.
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            let size = std::mem::size_of::<libc::cpu_set_t>();
            if libc::sched_getaffinity(0, size, &mut set) != 0 || !libc::CPU_ISSET(cpu, &set) {
                return;
            }
            libc::CPU_CLR(cpu, &mut set);
            if libc::CPU_COUNT(&set) > 0 {
                libc::sched_setaffinity(0, size, &set);
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = loop_cpu;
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

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use std::sync::Mutex;
    use std::sync::mpsc::sync_channel;

    use super::*;
    use crate::core::devices::{ArmSample, CarSample};

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn wake_on_time_is_not_late_and_the_next_deadline_is_one_period_on() {
        let t0 = Instant::now();
        let w = Wake::settle(t0, t0, MS);
        assert_eq!((w.late, w.missed, w.next), (Duration::ZERO, 0, t0 + MS));
        // Late by less than a period: nothing skipped.
        let w = Wake::settle(t0, t0 + MS * 3 / 4, MS);
        assert_eq!((w.late, w.missed, w.next), (MS * 3 / 4, 0, t0 + MS));
    }

    #[test]
    fn wake_after_a_stall_skips_missed_deadlines_instead_of_bursting() {
        let t0 = Instant::now();
        // A 5.5 ms stall: five deadlines passed while the thread slept.
        let woke = t0 + Duration::from_micros(5_500);
        let w = Wake::settle(t0, woke, MS);
        assert_eq!(w.missed, 5);
        assert_eq!(w.late, Duration::from_micros(5_500));
        // The next deadline is the first one still ahead, on the original grid.
        assert_eq!(w.next, t0 + 6 * MS);
        assert!(w.next > woke && w.next - woke <= MS);
        // A clock that reads earlier than the deadline is not "late".
        let w = Wake::settle(t0 + MS, t0, MS);
        assert_eq!((w.late, w.missed, w.next), (Duration::ZERO, 0, t0 + 2 * MS));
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

    /// What the fake links were last told.
    #[derive(Debug, Default)]
    struct Wire {
        car: Option<(VehicleCommand, bool)>,
        motors: Option<([f64; 3], bool)>,
    }

    /// An arm at home, gripped, link up; records what it is sent.
    struct FakeArm(Arc<Mutex<Wire>>);

    impl ArmPort for FakeArm {
        fn latest(&mut self) -> Option<ArmSample> {
            Some(ArmSample {
                q: control_core::Config::default().q_home,
                qd: [0.0; 3],
                step_rate: [0.0; 3],
                grip: Some(false),
            })
        }
        fn health(&mut self) -> PortStatus {
            PortStatus {
                up: true,
                age_s: 0.0,
                ..PortStatus::default()
            }
        }
        fn send_pwm(&mut self, pwm: [f64; 3], enable: bool) {
            self.0.lock().unwrap().motors = Some((pwm, enable));
        }
    }

    /// A car at rest with nothing near any sensor, link up unless told otherwise.
    struct FakeCar(Arc<Mutex<Wire>>, Arc<AtomicBool>);

    impl VehiclePort for FakeCar {
        fn latest(&mut self) -> Option<CarSample> {
            Some(CarSample {
                n_ranges: control_core::params::MAX_SENSORS,
                ..CarSample::default()
            })
        }
        fn health(&mut self) -> PortStatus {
            PortStatus {
                up: self.1.load(Ordering::Relaxed),
                age_s: 0.0,
                ..PortStatus::default()
            }
        }
        fn send(&mut self, cmd: VehicleCommand, estop: bool) {
            self.0.lock().unwrap().car = Some((cmd, estop));
        }
    }

    /// A loop on fake links, ticked by hand at 1 kHz of virtual time.
    struct Rig {
        ticker: Ticker,
        commands: SyncSender<Command>,
        events: Receiver<LoopEvent>,
        flags: Arc<LoopFlags>,
        wire: Arc<Mutex<Wire>>,
        car_up: Arc<AtomicBool>,
        now: Instant,
    }

    impl Rig {
        fn new() -> Self {
            let controller = Controller::new(control_core::Config::default());
            let snapshot = Arc::new(ArcSwap::from_pointee(Snapshot::initial(&controller)));
            let (commands, rx) = sync_channel(COMMAND_QUEUE);
            let (ev_tx, events) = sync_channel(EVENT_QUEUE);
            let flags = Arc::new(LoopFlags::default());
            let wire = Arc::new(Mutex::new(Wire::default()));
            let car_up = Arc::new(AtomicBool::new(true));
            let now = Instant::now();
            let lp = ControlLoop {
                controller,
                arm: Box::new(FakeArm(wire.clone())),
                vehicle: Box::new(FakeCar(wire.clone(), car_up.clone())),
                params: LoopParams {
                    rate_hz: 1000.0,
                    spin: Duration::ZERO,
                    realtime: false,
                    priority: 0,
                    max_dt_s: 0.01,
                    cpu: None,
                },
                flags: flags.clone(),
                metrics: Arc::new(Metrics::default()),
                snapshot,
                commands: rx,
                events: ev_tx,
                epoch: now,
                record: None,
            };
            Self {
                ticker: Ticker::new(lp),
                commands,
                events,
                flags,
                wire,
                car_up,
                now,
            }
        }

        /// One tick one period after the last; what it published.
        fn tick(&mut self) -> Snapshot {
            self.now += MS;
            let wake = Wake::settle(self.now, self.now, MS);
            assert!(self.ticker.tick(&wake));
            **self.ticker.lp.snapshot.load()
        }

        fn reset(&self) -> oneshot::Receiver<Result<(), ResetRefusal>> {
            let (tx, rx) = oneshot::channel();
            self.commands.try_send(Command::Reset(tx)).unwrap();
            rx
        }

        fn estop(&self) {
            self.flags.estop.store(true, Ordering::Release);
        }
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn avoiding_the_loop_cpu_keeps_the_other_allowed_cpus_only() {
        // On a thread of its own: its affinity is changed for good.
        std::thread::spawn(|| {
            let allowed = || {
                // SAFETY: a zeroed cpu_set_t filled by sched_getaffinity for this thread.
                unsafe {
                    let mut set: libc::cpu_set_t = std::mem::zeroed();
                    libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set);
                    (0..libc::CPU_SETSIZE as usize)
                        .filter(|&c| libc::CPU_ISSET(c, &set))
                        .collect::<Vec<_>>()
                }
            };
            let before = allowed();
            let Some(&loop_cpu) = before.first() else {
                return;
            };
            avoid_loop_cpu(Some(loop_cpu));
            let after = allowed();
            if before.len() < 2 {
                assert_eq!(after, before, "the only CPU must stay");
            } else {
                assert_eq!(after, before[1..].to_vec());
            }
            // A CPU this thread may not use anyway changes nothing.
            avoid_loop_cpu(Some(libc::CPU_SETSIZE as usize - 1));
            assert_eq!(allowed(), after);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn a_requested_estop_is_reported_before_the_loop_latches_it() {
        let mut rig = Rig::new();
        let snap = rig.tick();
        assert!(!estop_latched(&snap, &rig.flags));
        // What `Shared::estop` does, with no tick in between.
        rig.flags.estop.store(true, Ordering::Release);
        rig.flags.estop_requests.fetch_add(1, Ordering::AcqRel);
        assert!(estop_latched(&rig.ticker.lp.snapshot.load(), &rig.flags));
        let snap = rig.tick();
        assert!(estopped(&snap.out));
        assert_eq!(snap.estop_requests_seen, 1);
        assert!(estop_latched(&snap, &rig.flags));
    }

    #[test]
    fn a_request_made_during_a_tick_is_never_overwritten_by_its_older_command() {
        let mut rig = Rig::new();
        let mut out = rig.tick().out;
        out.state = State::Driving;
        out.command = VehicleCommand { v: 1.0, steer: 0.1 };
        rig.ticker.write_outputs(&out);
        assert_eq!(rig.wire.lock().unwrap().car, Some((out.command, false)));
        // A request after this tick read its inputs (its stopper has sent zero):
        rig.flags.estop.store(true, Ordering::Release);
        rig.flags.estop_requests.fetch_add(1, Ordering::AcqRel);
        rig.ticker.write_outputs(&out);
        assert_eq!(rig.wire.lock().unwrap().car.map(|(_, e)| e), Some(true));
    }

    #[test]
    fn one_reset_per_tick_and_commands_behind_it_wait() {
        let mut rig = Rig::new();
        rig.estop();
        assert_eq!(rig.tick().out.state, State::EStopped);
        let mut first = rig.reset();
        let mut second = rig.reset();
        let (mode_tx, mut mode_rx) = oneshot::channel();
        let feedback_off = Mode {
            feedback: control_core::Feedback {
                obstacle: false,
                ..Mode::default().feedback
            },
            ..Mode::default()
        };
        rig.commands
            .try_send(Command::SetMode(feedback_off, mode_tx))
            .unwrap();

        let snap = rig.tick();
        assert_eq!(first.try_recv().unwrap(), Ok(()));
        assert_eq!(
            (snap.out.state, snap.out.reason),
            (State::Disarmed, Reason::ResetAccepted)
        );
        assert!(
            second.try_recv().is_err(),
            "a second reset in the same tick"
        );
        assert!(
            mode_rx.try_recv().is_err(),
            "a command behind the second reset"
        );
        assert!(snap.mode.feedback.obstacle);

        // The second reset gets the next tick: nothing latched, a harmless yes.
        rig.tick();
        assert_eq!(second.try_recv().unwrap(), Ok(()));
        assert!(mode_rx.try_recv().is_err());
        let snap = rig.tick();
        assert!(mode_rx.try_recv().is_ok());
        assert!(!snap.mode.feedback.obstacle);
    }

    #[test]
    fn a_reset_meeting_an_estop_waits_a_tick_and_meets_the_latched_stop() {
        let mut rig = Rig::new();
        rig.tick();
        let mut reply = rig.reset();
        rig.estop();
        let snap = rig.tick();
        assert_eq!(snap.out.state, State::EStopped);
        assert!(reply.try_recv().is_err(), "judged in the e-stop's own tick");
        assert!(
            !snap.inputs.reset && !snap.inputs.estop,
            "one-tick requests are spent"
        );
        // The car was told to stop and the motors are off while latched.
        {
            let wire = rig.wire.lock().unwrap();
            assert_eq!(wire.car, Some((snap.out.command, true)));
            assert_eq!(wire.motors.map(|m| m.1), Some(false));
        }
        // Next tick: judged against the latched stop, with the links up and
        // the handle home, so accepted (in the same tick it would have been
        // refused as EStopRequested).
        let snap = rig.tick();
        assert_eq!(reply.try_recv().unwrap(), Ok(()));
        assert_eq!(snap.out.state, State::Disarmed);
        assert_eq!(rig.wire.lock().unwrap().car.map(|c| c.1), Some(false));
    }

    #[test]
    fn a_refused_reset_is_answered_in_its_own_tick_with_the_reason() {
        let mut rig = Rig::new();
        rig.estop();
        rig.tick();
        rig.car_up.store(false, Ordering::Relaxed);
        let mut reply = rig.reset();
        let snap = rig.tick();
        assert_eq!(
            reply.try_recv().unwrap(),
            Err(ResetRefusal::VehicleLinkDown)
        );
        assert_eq!(snap.out.state, State::EStopped);
    }

    #[test]
    fn events_fire_once_per_change_never_per_tick() {
        let mut rig = Rig::new();
        for _ in 0..5 {
            rig.tick();
        }
        let first: Vec<LoopEvent> = rig.events.try_iter().collect();
        let links: Vec<_> = first
            .iter()
            .filter_map(|e| match e {
                LoopEvent::Link { link, up, .. } => Some((*link, *up)),
                LoopEvent::State { .. } => None,
            })
            .collect();
        assert_eq!(links, [(Link::Arm, true), (Link::Vehicle, true)]);
        rig.estop();
        for _ in 0..5 {
            rig.tick();
        }
        let states: Vec<_> = rig
            .events
            .try_iter()
            .filter_map(|e| match e {
                LoopEvent::State { state, t, .. } => Some((state, t)),
                LoopEvent::Link { .. } => None,
            })
            .collect();
        assert_eq!(states.len(), 1, "{states:?}");
        assert_eq!(states[0].0, State::EStopped);
        // Loop time of the tick that latched: the sixth, 6 ms after the epoch.
        assert!((states[0].1 - 0.006).abs() < 1e-9, "{states:?}");
    }

    #[test]
    fn timing_is_recorded_once_and_read_three_ways() {
        let metrics = Arc::new(Metrics::default());
        let mut timing = TimingStats::new(metrics.clone());
        let t0 = Instant::now();
        // 1001 ticks over one second of virtual time, one 2.5 ms late (two
        // deadlines skipped) and one whose work ran past the next deadline.
        let mut deadline = t0;
        let mut stats = None;
        for i in 0..=1000u32 {
            let late = if i == 500 {
                Duration::from_micros(2_500)
            } else {
                Duration::ZERO
            };
            let wake = Wake::settle(deadline, deadline + late, MS);
            timing.begin(&wake);
            let work = if i == 700 {
                MS * 2
            } else {
                Duration::from_micros(10)
            };
            timing.end(&wake, wake.woke + work);
            if let Some(s) = timing.window(wake.woke) {
                stats = Some(s);
            }
            deadline = if i == 500 { wake.next } else { deadline + MS };
        }
        let stats = stats.unwrap();
        assert_eq!((stats.missed, stats.overruns), (2, 1));
        assert!((stats.lateness_max_us - 2_500.0).abs() < 5.0, "{stats:?}");
        assert!(stats.hz > 900.0 && stats.hz < 1100.0, "{stats:?}");
        assert_eq!(metrics.ticks.load(Ordering::Relaxed), 1001);
        assert_eq!(metrics.missed.load(Ordering::Relaxed), 2);
        assert_eq!(metrics.overruns.load(Ordering::Relaxed), 1);
        let report = timing.into_report();
        assert_eq!((report.ticks, report.missed, report.overruns), (1001, 2, 1));
        assert_eq!(report.lateness_ns.len(), 1001);
        assert_eq!(report.compute_ns.len(), 1001);
    }

    #[test]
    fn the_runtimes_priority_stays_below_the_estop_threads_and_only_with_realtime() {
        let io = |text: &str| io_priority(&crate::config::Config::parse(text).unwrap());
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
            let e = crate::config::Config::parse(&format!("[control]\nio_priority = {bad}\n"))
                .unwrap_err();
            assert!(e.to_string().contains("control.io_priority"), "{e}");
        }
    }
}
