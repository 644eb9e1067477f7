//! One tick: read → update → write → events → record → publish.

use std::sync::atomic::Ordering;
use std::sync::mpsc::TrySendError;
use std::time::{Duration, Instant};

use control_core::{Inputs, Outputs, ResetRefusal, State, VehicleCommand};
use tokio::sync::oneshot;

use crate::core::devices::PortStatus;
use crate::core::record::Item;

use super::*;

type ResetReply = oneshot::Sender<Result<(), ResetRefusal>>;

/// The loop's state between ticks, and the tick itself:
/// `drain_commands → read_inputs → controller.step → write_outputs →
/// emit_events → publish` (ros2_control's read → update → write). The time
/// comes in as a [`Wake`], so a test ticks it by hand.
pub(super) struct Ticker {
    lp: ControlLoop,
    publisher: Publisher,
    pub(super) timing: TimingStats,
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
    pub(super) fn new(lp: ControlLoop) -> Self {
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

    pub(super) fn stopping(&self) -> bool {
        self.lp.flags.stop.load(Ordering::Relaxed) || crate::core::safety::halted()
    }

    /// One tick at `wake`; false when the process is halting (nothing written).
    pub(super) fn tick(&mut self, wake: &Wake) -> bool {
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
    pub(super) fn shut_down(mut self) -> LoopReport {
        for _ in 0..3 {
            self.lp.vehicle.send(VehicleCommand::ZERO, true);
            self.lp.arm.send_pwm([0.0; 3], false);
            std::thread::sleep(Duration::from_millis(2));
        }
        self.timing.into_report()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use std::sync::Mutex;
    use std::sync::mpsc::sync_channel;

    use control_core::Reason;

    use super::*;
    use crate::core::devices::{ArmPort, ArmSample, CarSample, VehiclePort};

    const MS: Duration = Duration::from_millis(1);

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
            Err(ResetRefusal::Fault(control_core::Reason::VehicleLinkDown))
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
}
