//! Everything in one process, in virtual time, with the real control law in
//! the loop: arm → [`Controller::step`] → PWM → arm; command → car; car IMU
//! and ranges → controller.
//!
//! One tick of length `dt` at time `t`:
//! 1. sense: encoder counts and the grip reading go through the gateway's
//!    own `drivers::arm::JointDecoder` (counts → `q`, low-passed difference
//!    → `q̇`, grip hysteresis), as if they had crossed the serial link; the
//!    car's IMU sample and ranges are read as the vehicle link delivers them;
//! 2. `Controller::step` → duties and the vehicle command;
//! 3. the car receives the command (time-stamped `t`);
//!
//! With a [`LinkDelay`] the car's readings reach the controller, and its
//! commands reach the car, that much later ([`DelayLine`]); with an
//! [`RcThrottle`] the car's speed comes from the transmitter, not the handle.
//! 4. the arm, with the hand acting inside its step, and the car advance by `dt`.
//!
//! No clocks, threads or I/O: the same configuration and seed give the same
//! samples, bit for bit.

use control_core::forces::ForceTerms;
use control_core::params::{MAX_SENSORS, RangeSensor};
use control_core::passivity::PassivityReport;
use control_core::{
    Config, Controller, GainError, Gains, Inputs, MappingSigns, Mode, State, VehicleCommand,
};
use drivers::arm::joints::{JointConfig, JointDecoder};
use drivers::arm::{STATUS_ENABLED, STATUS_GRIP_ABSENT};

use crate::arm::{Arm, ArmParams};
use crate::car::{Car, CarParams, CarTruth};
use crate::delay::{DelayLine, LinkDelay};
use crate::human::{HandParams, HandTarget, Human, Script};
use crate::plant::{ArmPlant, CarPlant};
use crate::rc::RcThrottle;
use crate::scene::Scene;

/// Grip-sensor reading while the hand holds the handle (10-bit FSR divider).
pub const GRIP_HELD_RAW: u16 = 780;
/// Grip-sensor reading with the handle let go.
pub const GRIP_RELEASED_RAW: u16 = 12;

/// The arm with a hand on it: what the arm firmware emulator drives.
#[derive(Clone, Debug)]
pub struct HeldArm {
    arm: Arm,
    human: Human,
    t: f64,
    grip_connected: bool,
    target: HandTarget,
}

impl HeldArm {
    /// The arm at the human's home pose, at rest.
    pub fn new(params: ArmParams, human: Human) -> Self {
        let target = human.script.at(0.0);
        Self {
            arm: Arm::new(params, human.q_home),
            human,
            t: 0.0,
            grip_connected: true,
            target,
        }
    }

    /// The arm.
    pub fn arm(&self) -> &Arm {
        &self.arm
    }

    /// The arm, to place it.
    pub fn arm_mut(&mut self) -> &mut Arm {
        &mut self.arm
    }

    /// The human.
    pub fn human(&self) -> &Human {
        &self.human
    }

    /// Time since the start, s (the script's clock).
    pub fn time(&self) -> f64 {
        self.t
    }

    /// The hand's target as of the last step.
    pub fn target(&self) -> HandTarget {
        self.target
    }

    /// Plug or unplug the grip sensor (unplugged reads `None`).
    pub fn set_grip_sensor_connected(&mut self, connected: bool) {
        self.grip_connected = connected;
    }
}

impl ArmPlant for HeldArm {
    fn step(&mut self, duty: [f64; 3], dt: f64) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let (hand, _) = self.human.force(self.arm.geometry(), self.t);
        self.arm.step(duty, dt, hand.as_ref());
        self.t += dt;
        self.target = self.human.script.at(self.t);
    }

    fn encoder_counts(&self) -> [i32; 3] {
        self.arm.encoder_counts()
    }

    fn grip_raw(&self) -> Option<u16> {
        self.grip_connected.then_some(if self.target.grip {
            GRIP_HELD_RAW
        } else {
            GRIP_RELEASED_RAW
        })
    }
}

/// How the controller learns the joint state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Sensing {
    /// The true `q` and `q̇` (as the paper's simulation had).
    Ideal,
    /// Quantised encoder angles and the decoder's low-passed difference for `q̇`.
    Encoders {
        /// Cut-off of the rate filter, Hz (the drivers' default is 50).
        cutoff_hz: f64,
    },
}

/// Everything a [`Simulation`] is made of.
#[derive(Clone, Debug)]
pub struct SimConfig {
    /// Tick, s.
    pub dt: f64,
    /// Seeds the car's IMU and range noise.
    pub seed: u64,
    /// The world.
    pub scene: Scene,
    /// The car.
    pub car: CarParams,
    /// The arm.
    pub arm: ArmParams,
    /// The hand's stiffness.
    pub hand: HandParams,
    /// Who holds the handle.
    pub script: Script,
    /// Controller gains.
    pub gains: Gains,
    /// Controller mode.
    pub mode: Mode,
    /// The mapping signs of the controller (control-core's `Config::signs`,
    /// spec §3). The scripted hand drives with the same signs: the
    /// simulation sets them on the script, so forward stays forward.
    pub signs: MappingSigns,
    /// Joint sensing.
    pub sensing: Sensing,
    /// Cartesian force clamp, N (control-core's `Config::force_limit`).
    pub force_limit: f64,
    /// Before t = 0 the car stands still this long while the accelerometer
    /// is averaged into the controller's `accel_at_rest` (spec §4: "one
    /// measured at rest"), s; 0 keeps the nominal (0, 0, g).
    pub imu_calibration_s: f64,
    /// Latency of the vehicle link, each way (telemetry and commands).
    pub link_delay: LinkDelay,
    /// An RC transmitter drives the car's speed; the handle's speed
    /// command is then ignored (use with `Drive::SteerOnly`).
    pub rc_throttle: Option<RcThrottle>,
}

impl Default for SimConfig {
    /// 1 kHz, the indoor scene, default car, arm and gains, full drive, idle hand.
    fn default() -> Self {
        Self {
            dt: 0.001,
            seed: 1,
            scene: Scene::indoor(),
            car: CarParams::default(),
            arm: ArmParams::default(),
            hand: HandParams::default(),
            script: Script::Idle,
            gains: Gains::default(),
            mode: Mode {
                drive: control_core::Drive::Full,
                ..Mode::default()
            },
            signs: Config::default().signs,
            sensing: Sensing::Encoders {
                cutoff_hz: JointConfig::default().rate_cutoff_hz,
            },
            force_limit: Config::default().force_limit,
            imu_calibration_s: 0.5,
            link_delay: LinkDelay::default(),
            rc_throttle: None,
        }
    }
}

/// Why a simulation could not be built (or a trial was stopped).
#[derive(Debug)]
pub enum SimError {
    /// A gain is out of its safe range.
    Gains(Vec<GainError>),
    /// The car has more sensors than the controller can take.
    TooManySensors(usize),
    /// `dt` must be finite and positive.
    BadDt(f64),
    /// Each mapping sign must be exactly +1 or −1.
    BadSigns(MappingSigns),
    /// A trial was given no hand input to play.
    NoInput,
    /// Link latencies must be finite and non-negative.
    BadDelay(LinkDelay),
    /// The RC throttle's script must be finite, its stop after its start.
    BadThrottle(RcThrottle),
    /// The caller stopped the run before its end (`letgo::Trial::run_unless`).
    Stopped,
}

impl std::fmt::Display for SimError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SimError::Gains(errors) => {
                let all: Vec<String> = errors.iter().map(ToString::to_string).collect();
                write!(f, "bad gains: {}", all.join("; "))
            }
            SimError::TooManySensors(n) => {
                write!(
                    f,
                    "{n} range sensors; the controller takes at most {MAX_SENSORS}"
                )
            }
            SimError::BadDt(dt) => write!(f, "dt must be finite and positive, got {dt}"),
            SimError::BadSigns(s) => write!(
                f,
                "mapping signs must be +1 or -1, got steer {} and speed {}",
                s.steer, s.speed
            ),
            SimError::NoInput => write!(f, "no hand input to play"),
            SimError::BadDelay(d) => write!(
                f,
                "link delay and jitter must be finite and >= 0, got {} s and {} s",
                d.delay_s, d.jitter_s
            ),
            SimError::BadThrottle(r) => write!(f, "bad RC throttle script: {r:?}"),
            SimError::Stopped => write!(f, "stopped before the end"),
        }
    }
}

impl std::error::Error for SimError {}

/// What one tick saw and did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Time at the start of the tick, s.
    pub t: f64,
    /// True joint angles, rad.
    pub q: [f64; 3],
    /// True joint rates, rad/s.
    pub qd: [f64; 3],
    /// What the controller was told `q̇` is, rad/s.
    pub qd_sensed: [f64; 3],
    /// The hand's target.
    pub target: HandTarget,
    /// Supervisor state.
    pub state: State,
    /// The command sent to the car.
    pub command: VehicleCommand,
    /// The haptic force terms, N.
    pub forces: ForceTerms,
    /// What the passivity controller did to the car-derived terms.
    pub passivity: PassivityReport,
    /// Motor duties.
    pub pwm: [f64; 3],
    /// The handle is inside the home dead band.
    pub at_home: bool,
    /// The car's true state after the tick.
    pub car: CarTruth,
    /// The dead-reckoned pose `[x, y, θ]`.
    pub estimate: [f64; 3],
    /// Accelerometer, body frame, m/s².
    pub acc: [f64; 3],
    /// Gyro, body frame, rad/s.
    pub gyro: [f64; 3],
    /// Ranges, m; the first `n_ranges` are real.
    pub ranges: [f64; MAX_SENSORS],
    /// How many ranges.
    pub n_ranges: usize,
}

/// The whole rig in virtual time.
#[derive(Clone, Debug)]
pub struct Simulation {
    dt: f64,
    t: f64,
    arm: HeldArm,
    car: Car,
    controller: Controller,
    sensing: Sensing,
    decoder: JointDecoder,
    seq: u16,
    telemetry: DelayLine<Telemetry>,
    commands: DelayLine<VehicleCommand>,
    /// The newest car reading the controller has.
    received: Telemetry,
    rc_throttle: Option<RcThrottle>,
}

/// One car reading as the vehicle link carries it.
#[derive(Clone, Copy, Debug)]
struct Telemetry {
    acc: [f64; 3],
    gyro: [f64; 3],
    ranges: [f64; MAX_SENSORS],
    n_ranges: usize,
}

impl Telemetry {
    fn read(car: &mut Car) -> Self {
        let (acc, gyro) = car.imu();
        let mut ranges = [f64::MAX; MAX_SENSORS];
        let n_ranges = car.ranges(&mut ranges);
        Self {
            acc,
            gyro,
            ranges,
            n_ranges,
        }
    }
}

impl Simulation {
    /// Build the rig; gains are validated by the controller's own rules.
    pub fn new(cfg: SimConfig) -> Result<Self, SimError> {
        if !(cfg.dt.is_finite() && cfg.dt > 0.0) {
            return Err(SimError::BadDt(cfg.dt));
        }
        if !cfg.signs.is_valid() {
            return Err(SimError::BadSigns(cfg.signs));
        }
        if !cfg.link_delay.is_valid() {
            return Err(SimError::BadDelay(cfg.link_delay));
        }
        if let Some(rc) = cfg.rc_throttle.filter(|rc| !rc.is_valid()) {
            return Err(SimError::BadThrottle(rc));
        }
        let n = cfg.car.sensors.len();
        if n > MAX_SENSORS {
            return Err(SimError::TooManySensors(n));
        }
        let mut config = Config {
            arm: cfg.arm.model,
            force_limit: cfg.force_limit,
            n_sensors: n,
            signs: cfg.signs,
            ..Config::default()
        };
        config.geometry.a = cfg.arm.model.l1;
        config.geometry.b = cfg.arm.model.l2;
        for (slot, s) in config.sensors.iter_mut().zip(&cfg.car.sensors) {
            *slot = RangeSensor { bearing: s.bearing };
        }
        let mut car = Car::new(cfg.car, cfg.scene, cfg.seed);
        if cfg.imu_calibration_s > 0.0 {
            // Stand still, commands absent (the failsafe holds the car), and
            // average the accelerometer: bias and gravity together.
            let n = (cfg.imu_calibration_s / cfg.dt).ceil().max(1.0) as u32;
            let mut sum = [0.0; 3];
            for i in 0..n {
                car.step(cfg.dt * (f64::from(i) - f64::from(n)), cfg.dt);
                let (acc, _) = car.imu();
                for k in 0..3 {
                    sum[k] += acc[k];
                }
            }
            config.accel_at_rest = sum.map(|s| s / f64::from(n));
        }
        let mut controller = Controller::new(config);
        controller.set_gains(cfg.gains).map_err(SimError::Gains)?;
        controller.set_mode(cfg.mode);
        let m = &cfg.arm.model;
        let cutoff = match cfg.sensing {
            Sensing::Encoders { cutoff_hz } => cutoff_hz,
            Sensing::Ideal => JointConfig::default().rate_cutoff_hz,
        };
        let decoder = JointDecoder::new(JointConfig {
            counts_per_rev: [f64::from(m.counts_per_rev); 3],
            gear: m.gear,
            rate_cutoff_hz: cutoff,
            ..JointConfig::default()
        });
        let mut script = cfg.script;
        script.set_signs(cfg.signs);
        if let Script::Demo(demo) = &mut script {
            // The demo's human watches this car.
            demo.attach(car.probe());
        }
        let human = Human {
            params: cfg.hand,
            script,
            q_home: config.q_home,
        };
        // Until the first delayed reading arrives: the car at rest as
        // calibrated, nothing in range (reading the car here would draw its noise).
        let received = Telemetry {
            acc: config.accel_at_rest,
            gyro: [0.0; 3],
            ranges: [f64::MAX; MAX_SENSORS],
            n_ranges: n,
        };
        let up = LinkDelay {
            seed: cfg.seed.wrapping_add(0x5eed),
            ..cfg.link_delay
        };
        Ok(Self {
            dt: cfg.dt,
            t: 0.0,
            arm: HeldArm::new(cfg.arm, human),
            telemetry: DelayLine::new(up),
            commands: DelayLine::new(cfg.link_delay),
            received,
            rc_throttle: cfg.rc_throttle,
            car,
            controller,
            sensing: cfg.sensing,
            decoder,
            seq: 0,
        })
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// The tick, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The arm with its hand.
    pub fn arm(&self) -> &HeldArm {
        &self.arm
    }

    /// The arm with its hand, to place it or unplug the grip sensor.
    pub fn arm_mut(&mut self) -> &mut HeldArm {
        &mut self.arm
    }

    /// The car.
    pub fn car(&self) -> &Car {
        &self.car
    }

    /// The controller.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// The controller, to change gains or mode between ticks.
    pub fn controller_mut(&mut self) -> &mut Controller {
        &mut self.controller
    }

    /// What the gateway would decode from the firmware's sample now.
    fn sense_joints(&mut self) -> ([f64; 3], [f64; 3], Option<bool>) {
        let raw = self.arm.grip_raw();
        let sample = drivers::arm::Sample {
            seq: self.seq,
            // The firmware's µs clock, wrapping like the real one.
            time_us: ((self.t * 1e6).round() as u64 & u64::from(u32::MAX)) as u32,
            counts: self.arm.encoder_counts(),
            grip: raw.unwrap_or(0),
            status: STATUS_ENABLED | if raw.is_none() { STATUS_GRIP_ABSENT } else { 0 },
            cmd_seq: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let decoded = self.decoder.update(&sample);
        match self.sensing {
            Sensing::Ideal => (self.arm.arm().q(), self.arm.arm().qd(), decoded.grip),
            Sensing::Encoders { .. } => (decoded.q, decoded.qd, decoded.grip),
        }
    }

    /// One tick.
    pub fn step(&mut self) -> Sample {
        let t = self.t;
        let dt = self.dt;
        let (q_sensed, qd_sensed, grip) = self.sense_joints();
        let now = Telemetry::read(&mut self.car);
        let Telemetry {
            acc,
            gyro,
            ranges,
            n_ranges,
        } = now;
        // Without latency the line would queue the reading and hand it
        // straight back: skip the round trip (most runs, and the let-go bench).
        if self.telemetry.is_wire() {
            self.received = now;
        } else {
            self.telemetry.send(t, now);
            if let Some((_, seen)) = self.telemetry.latest(t) {
                self.received = seen;
            }
        }
        let inputs = Inputs {
            q: q_sensed,
            qd: qd_sensed,
            grip,
            acc: self.received.acc,
            gyro: self.received.gyro,
            ranges: self.received.ranges,
            ..Inputs::default()
        };
        let out = self.controller.step(&inputs, dt);
        let mut command = out.command;
        if let Some(rc) = &self.rc_throttle {
            command.v = rc.at(t);
        }
        if self.commands.is_wire() {
            self.car.command(command, t);
        } else {
            self.commands.send(t, command);
            for (at, c) in self.commands.receive(t) {
                self.car.command(c, at);
            }
        }
        let arm = self.arm.arm();
        let (q, qd) = (arm.q(), arm.qd());
        let target = self.arm.target();
        self.arm.step(out.pwm, dt);
        self.t += dt;
        self.car.step(self.t, dt);
        Sample {
            t,
            q,
            qd,
            qd_sensed,
            target,
            state: out.state,
            command,
            forces: out.forces,
            passivity: out.passivity,
            pwm: out.pwm,
            at_home: out.at_home,
            car: self.car.truth(),
            estimate: out.estimate.pose,
            acc,
            gyro,
            ranges,
            n_ranges,
        }
    }

    /// Run for `secs` of simulated time, handing each sample to `each`.
    pub fn run(&mut self, secs: f64, mut each: impl FnMut(&Sample)) {
        let n = (secs / self.dt).round().max(0.0) as u64;
        for _ in 0..n {
            let s = self.step();
            each(&s);
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::human::PaperScript;
    use control_core::{Feedback, GripMode};

    fn paper(release_at: f64) -> SimConfig {
        SimConfig {
            script: Script::Paper(PaperScript {
                release_at,
                ..PaperScript::default()
            }),
            ..SimConfig::default()
        }
    }

    #[test]
    fn the_hand_drives_the_car_forward_and_turning() {
        let mut sim = Simulation::new(paper(100.0)).unwrap();
        let mut states = Vec::new();
        sim.run(5.0, |s| states.push(s.state));
        assert!(
            states.iter().all(|&s| s == State::Driving),
            "armed from the start"
        );
        let car = sim.car().truth();
        assert!(car.pose[0] > 1.0, "forward: {:?}", car.pose);
        assert!(car.pose[2].abs() > 0.1, "turned: {:?}", car.pose);
        assert!(car.v > 0.3);
    }

    #[test]
    fn release_with_grip_sensor_stops_the_car() {
        let mut cfg = paper(3.0);
        cfg.mode.grip = GripMode::Sensor;
        let mut sim = Simulation::new(cfg).unwrap();
        let mut last = None;
        sim.run(8.0, |s| last = Some(*s));
        let last = last.unwrap();
        assert_eq!(last.state, State::Homing);
        assert_eq!(last.car.v, 0.0);
        assert!(last.at_home, "handle home: {:?}", last.q);
    }

    #[test]
    fn same_seed_same_samples_bit_for_bit() {
        let run = |seed| {
            let mut cfg = paper(1.0);
            cfg.seed = seed;
            let mut sim = Simulation::new(cfg).unwrap();
            let mut out = Vec::new();
            sim.run(2.0, |s| out.push(*s));
            out
        };
        let a = run(9);
        let b = run(9);
        assert!(
            a.iter()
                .zip(&b)
                .all(|(x, y)| format!("{x:?}") == format!("{y:?}"))
        );
        assert_eq!(a, b);
        assert_ne!(a, run(10));
    }

    #[test]
    fn stiffest_gains_stay_stable_and_converge_at_1khz() {
        // Pure PD homing after release (eq 21) at the paper's stiffest gains
        // and beyond, up to the top of the safe ranges: the energy
        // ½q̇ᵀHq̇ + ½K_p|x − x0|² must not grow and must die out.
        for (kp, kd) in [(100.0, 5.0), (500.0, 5.0), (500.0, 50.0), (100.0, 0.0)] {
            let mut cfg = paper(1.5);
            cfg.gains.kp = kp;
            cfg.gains.kd = kd;
            cfg.gains.accel = [5.0, 5.0, 0.0];
            cfg.gains.obstacle_k = 60.0;
            cfg.mode.feedback = Feedback::default();
            cfg.mode.grip = GripMode::Sensor;
            let mut sim = Simulation::new(cfg).unwrap();
            let dynamics = *sim.arm().arm().dynamics();
            let geom = *sim.arm().arm().geometry();
            let x0 = control_core::kinematics::forward(&geom, &nalgebra::Vector3::zeros());
            let mut energy = Vec::new();
            sim.run(5.0, |s| {
                assert!(s.q.iter().chain(&s.qd).all(|v| v.is_finite()));
                let q = nalgebra::Vector3::from(s.q);
                let qd = nalgebra::Vector3::from(s.qd);
                let x = control_core::kinematics::forward(&geom, &q);
                energy.push(dynamics.kinetic(&q, &qd) + 0.5 * kp * (x - x0).norm_squared());
            });
            let released = &energy[1501..];
            let peak = released.iter().cloned().fold(0.0, f64::max);
            // Bounded: never above what it had just after release (plus the
            // tiny work gravity compensation error can do) ...
            assert!(
                peak <= released[0] * 1.05 + 1e-6,
                "kp {kp} kd {kd}: grew to {peak}"
            );
            // ... and converging.
            let end = *energy.last().unwrap();
            assert!(
                end < 0.01 * released[0] + 1e-6,
                "kp {kp} kd {kd}: {end} of {}",
                released[0]
            );
        }
    }

    #[test]
    fn held_arm_follows_an_external_hand_and_reports_its_grip() {
        use crate::human::ExternalHand;
        let hand = ExternalHand::default();
        let human = Human {
            params: HandParams::default(),
            script: Script::External(hand.clone()),
            q_home: [0.0; 3],
        };
        let mut arm = HeldArm::new(ArmParams::default(), human);
        assert_eq!(arm.grip_raw(), Some(GRIP_RELEASED_RAW));
        assert!(hand.set([0.2, 0.0, -0.15], true));
        // Motors off (duty 0): gravity pulls, the hand holds it near the target.
        for _ in 0..2000 {
            arm.step([0.0; 3], 0.001);
        }
        let q = arm.arm().q();
        assert!(
            (q[0] - 0.2).abs() < 0.02 && (q[2] + 0.15).abs() < 0.05,
            "{q:?}"
        );
        assert_eq!(arm.grip_raw(), Some(GRIP_HELD_RAW));
        let counts = arm.encoder_counts();
        assert!(counts[0] > 0 && counts[2] < 0);
        arm.set_grip_sensor_connected(false);
        assert_eq!(arm.grip_raw(), None);
        // Let go with the motors off: the arm falls under gravity, no hand force.
        hand.set([0.2, 0.0, -0.15], false);
        arm.step([0.0; 3], 0.001);
        assert_eq!(arm.arm().tau_hand(), [0.0; 3]);
    }

    #[test]
    fn lost_grip_signal_homes_the_handle_and_stops_the_car() {
        let mut sim = Simulation::new(paper(100.0)).unwrap();
        sim.run(3.0, |_| {});
        assert!(sim.car().truth().v > 0.3);
        sim.arm_mut().set_grip_sensor_connected(false);
        let mut last = None;
        sim.run(3.0, |s| last = Some(*s));
        let last = last.unwrap();
        assert_eq!(last.state, State::Homing);
        assert_eq!(last.command, VehicleCommand::ZERO);
        assert_eq!(last.car.v, 0.0);
    }

    #[test]
    fn bad_configs_are_refused() {
        let mut cfg = SimConfig::default();
        cfg.gains.kp = f64::NAN;
        assert!(matches!(Simulation::new(cfg), Err(SimError::Gains(_))));
        let cfg = SimConfig {
            dt: 0.0,
            ..SimConfig::default()
        };
        assert!(matches!(Simulation::new(cfg), Err(SimError::BadDt(_))));
        let cfg = SimConfig {
            signs: MappingSigns {
                steer: 0.0,
                speed: 1.0,
            },
            ..SimConfig::default()
        };
        assert!(matches!(Simulation::new(cfg), Err(SimError::BadSigns(_))));
        let mut cfg = SimConfig::default();
        cfg.car.sensors = vec![cfg.car.sensors[0]; MAX_SENSORS + 1];
        assert!(matches!(
            Simulation::new(cfg),
            Err(SimError::TooManySensors(9))
        ));
    }

    #[test]
    fn every_script_drives_forward_under_either_sign_convention() {
        use crate::human::{Demo, ExternalHand};
        for signs in [MappingSigns::PAPER, MappingSigns::CONSISTENT_WITH_R] {
            // The dashboard's part for an external hand: forward is
            // Δθ3 = signs.speed·amp.
            let external = ExternalHand::default();
            assert!(external.set([0.0, 0.0, signs.speed * 0.15], true));
            let scripts = [
                ("paper", Script::Paper(PaperScript::default())),
                ("looping", Script::Paper(PaperScript::demo())),
                ("demo", Script::Demo(Demo::default())),
                ("external", Script::External(external)),
                ("idle", Script::Idle),
            ];
            for (name, script) in scripts {
                let cfg = SimConfig {
                    script,
                    signs,
                    ..SimConfig::default()
                };
                let mut sim = Simulation::new(cfg).unwrap();
                let (mut v_min, mut v_max) = (0.0f64, 0.0f64);
                sim.run(3.0, |s| {
                    v_min = v_min.min(s.car.v);
                    v_max = v_max.max(s.car.v);
                });
                let x = sim.car().truth().pose[0];
                if name == "idle" {
                    assert!(v_min == 0.0 && v_max == 0.0, "{signs:?} idle moved");
                } else {
                    assert!(
                        v_max > 0.3 && v_min > -0.01 && x > 0.2,
                        "{signs:?} {name}: v {v_min}..{v_max}, x {x}"
                    );
                }
            }
        }
    }

    #[test]
    fn looping_demo_rearms_every_cycle_and_stays_in_the_room() {
        let script = PaperScript::demo();
        let cycle = script.release_at + script.rest;
        let cfg = SimConfig {
            script: Script::Paper(script),
            ..SimConfig::default()
        };
        let mut sim = Simulation::new(cfg).unwrap();
        let mut driving_in_cycle = [false; 4];
        let mut max_speed_in_cycle = [0.0f64; 4];
        sim.run(4.0 * cycle, |s| {
            let k = ((s.t / cycle) as usize).min(3);
            driving_in_cycle[k] |= s.state == State::Driving;
            max_speed_in_cycle[k] = max_speed_in_cycle[k].max(s.car.v.abs());
        });
        assert_eq!(driving_in_cycle, [true; 4], "re-armed each cycle");
        assert!(
            max_speed_in_cycle.iter().all(|&v| v > 0.3),
            "{max_speed_in_cycle:?}"
        );
        let car = sim.car().truth();
        assert_eq!(car.collisions, 0);
        // Forward, back, forward, back: it ends near where it started.
        assert!(car.pose[0].hypot(car.pose[1]) < 4.0, "{:?}", car.pose);
    }

    #[test]
    fn watching_demo_brings_the_car_back_toward_its_start() {
        use crate::human::Demo;
        let demo = Demo::default();
        let cycle = demo.paper.release_at + demo.paper.rest;
        let cfg = SimConfig {
            script: Script::Demo(demo),
            ..SimConfig::default()
        };
        let mut sim = Simulation::new(cfg).unwrap();
        let mut farthest = 0.0f64;
        let mut armed = 0;
        let mut was = State::Disarmed;
        sim.run(6.0 * cycle, |s| {
            farthest = farthest.max(s.car.pose[0].hypot(s.car.pose[1]));
            if s.state == State::Driving && was != State::Driving {
                armed += 1;
            }
            was = s.state;
        });
        assert_eq!(armed, 6, "one drive per cycle");
        assert!(farthest < 5.0, "wandered {farthest} m away");
        assert_eq!(sim.car().truth().collisions, 0);
    }
}
