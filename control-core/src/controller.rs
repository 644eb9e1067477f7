//! One tick of the whole control law: `Controller::step(&Inputs, dt) -> Outputs`.

use nalgebra::Vector3;
use serde::Serialize;

use crate::estimator::{Estimate, Estimator, EstimatorParams};
use crate::forces::{self, ForceTerms};
use crate::gains::{Drive, GainError, Gains, Mode, ObstacleLaw};
use crate::kinematics;
use crate::mapping::{self, MappingSigns, VehicleCommand};
use crate::params::{ArmGeometry, G, MAX_SENSORS, Phantom15, RangeSensor};
use crate::passivity::{PassivityController, PassivityParams, PassivityReport};
use crate::plausibility::ArmLimits;
use crate::supervisor::{Decision, Input, Observation, Reason, ResetRefusal, State, Supervisor};

/// Fixed configuration of a controller (not live-tunable).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Config {
    /// Link lengths used for kinematics.
    pub geometry: ArmGeometry,
    /// Arm model used for the gravity feed-forward and the motor constants.
    pub arm: Phantom15,
    /// The handle's rest pose, commanding zero velocity, rad.
    pub q_home: [f64; 3],
    /// Which way the handle drives forward and steers left.
    pub signs: MappingSigns,
    /// The car's range sensors; only the first `n_sensors` are used.
    pub sensors: [RangeSensor; MAX_SENSORS],
    /// How many range sensors the car has.
    pub n_sensors: usize,
    /// Cartesian force limit of the device, N.
    pub force_limit: f64,
    /// What the accelerometer reads at rest on level ground (removed before
    /// eq 9), m/s²: the starting value; the estimator refines it while parked.
    pub accel_at_rest: [f64; 3],
    /// Dead-reckoning tuning.
    pub estimator: EstimatorParams,
    /// Joint ranges and speed an arm reading must stay within (else `Fault`).
    pub arm_limits: ArmLimits,
    /// Over this vehicle-link round trip the passivity controller runs even
    /// with `mode.feedback.passivity` off, s (infinite: only by the flag).
    pub passivity_rtt_s: f64,
    /// Tuning of the passivity controller.
    pub passivity: PassivityParams,
    /// The speed governor's car model (`mode.governor`).
    pub governor: GovernorParams,
}

/// What the speed governor knows of the car.
///
/// ```text
///  v ≤ sqrt(2·a_brake·max(0, d − margin − |v|·t_latency)),  t_latency = latency_s + link age
/// ```
/// with `d` the nearest obstacle in the direction of travel (sensors whose
/// bearing is within ±80° of it: forward ones going forward, rear ones reversing).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GovernorParams {
    /// Braking deceleration the car is sure to reach, m/s².
    pub brake_decel: f64,
    /// Distance to keep from the obstacle, m.
    pub margin: f64,
    /// Command period plus ESC lag, s (the link's age is added each tick).
    pub latency_s: f64,
    /// The closing speed at which the `ttc` obstacle law reads as `distance`, m/s.
    pub ttc_ref_speed: f64,
}

impl Default for GovernorParams {
    /// 2 m/s² (a loaded RC car on a smooth floor), 0.3 m margin, 0.25 s (an ESC and drivetrain lag), 0.5 m/s.
    fn default() -> Self {
        Self {
            brake_decel: 2.0,
            margin: 0.3,
            latency_s: 0.25,
            ttc_ref_speed: 0.5,
        }
    }
}

/// The governor's limit this tick.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Governor {
    /// Largest speed toward the obstacle, m/s.
    pub limit: f64,
    /// The sensor that sets it.
    pub sensor: usize,
    /// Its distance, m.
    pub distance: f64,
}

/// Cosine of the widest bearing from the direction of travel a sensor may
/// have to count for the governor (80°: side sensors do not stop the car).
const GOVERNOR_COS: f64 = 0.173_648_18;

/// The governor's limit for travel in direction `dir` (+1 forward, −1 reverse)
/// at speed `v`, from the nearest sensor facing that way.
///
/// ```
/// use control_core::controller::{governor_limit, GovernorParams};
/// use control_core::params::RangeSensor;
///
/// let p = GovernorParams::default(); // 2 m/s², 0.3 m margin, 0.25 s
/// let sensors = [RangeSensor { bearing: 0.0 }, RangeSensor { bearing: std::f64::consts::PI }];
/// // A wall 1.3 m ahead, nothing behind, standing still: sqrt(2·2·1.0) = 2 m/s.
/// let g = governor_limit(&p, &sensors, &[1.3, f64::MAX], 1.0, 0.0, 0.0).unwrap();
/// assert_eq!(g.sensor, 0);
/// assert!((g.limit - 2.0).abs() < 1e-12);
/// // Reversing, nothing in reach: no limit.
/// assert!(governor_limit(&p, &sensors, &[1.3, f64::MAX], -1.0, 0.0, 0.0).is_none());
/// ```
pub fn governor_limit(
    p: &GovernorParams,
    sensors: &[RangeSensor],
    ranges: &[f64],
    dir: f64,
    v: f64,
    link_age_s: f64,
) -> Option<Governor> {
    let (sensor, distance) = sensors
        .iter()
        .zip(ranges)
        .enumerate()
        .filter(|(_, (s, _))| dir * s.bearing.cos() > GOVERNOR_COS)
        .map(|(i, (_, &d))| (i, d))
        .fold(None, |best: Option<(usize, f64)>, (i, d)| match best {
            Some((_, bd)) if bd <= d => best,
            _ => Some((i, d)),
        })?;
    let t = p.latency_s + link_age_s.max(0.0);
    let room = (distance - p.margin - v.abs() * t).max(0.0);
    let limit = (2.0 * p.brake_decel * room).sqrt();
    // Nothing within the sensor's reach (f64::MAX): no limit to show.
    limit.is_finite().then_some(Governor {
        limit,
        sensor,
        distance,
    })
}

impl Default for Config {
    /// A PHANToM 1.5 and a car with four sensors: front, left, right, rear.
    fn default() -> Self {
        use std::f64::consts::{FRAC_PI_2, PI};
        let mut sensors = [RangeSensor { bearing: 0.0 }; MAX_SENSORS];
        for (s, bearing) in sensors.iter_mut().zip([0.0, FRAC_PI_2, -FRAC_PI_2, PI]) {
            s.bearing = bearing;
        }
        Self {
            geometry: ArmGeometry::default(),
            arm: Phantom15::cavusoglu(),
            q_home: [0.0; 3],
            signs: MappingSigns::CONSISTENT_WITH_R,
            sensors,
            n_sensors: 4,
            force_limit: 8.5,
            accel_at_rest: [0.0, 0.0, G],
            estimator: EstimatorParams::default(),
            arm_limits: ArmLimits::default(),
            passivity_rtt_s: DEFAULT_PASSIVITY_RTT_S,
            passivity: PassivityParams::default(),
            governor: GovernorParams::default(),
        }
    }
}

/// Default round trip over which the passivity controller runs even with
/// its flag off, s: under the 25 ms each way that already breaks the K_d 0.5
/// release in the teleop-sim delay sweep (docs/paper-reproduction.md).
pub const DEFAULT_PASSIVITY_RTT_S: f64 = 0.02;

/// Everything one tick reads.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Inputs {
    /// Joint angles `q`, rad.
    pub q: [f64; 3],
    /// Joint rates `q̇`, rad/s.
    pub qd: [f64; 3],
    /// The slowest joint speeds, rad/s, that explain the arm's newest step by
    /// the gateway's own clock (`drivers::arm::session::ArmReading::step_rate`);
    /// checked against `max_joint_speed` like `qd` (zero: nothing to check).
    pub step_rate: [f64; 3],
    /// The arm's samples are refused for a time that does not advance (several in a row).
    pub arm_clock_stalled: bool,
    /// Grip sensor: held, released, or `None` when its signal is lost.
    pub grip: Option<bool>,
    /// Accelerometer, body frame, specific force (gravity included), m/s².
    pub acc: [f64; 3],
    /// Gyro, body frame, rad/s.
    pub gyro: [f64; 3],
    /// Range of each sensor, m; only the first `n_sensors` are read.
    pub ranges: [f64; MAX_SENSORS],
    /// How many ranges the car reported; fewer than configured is a fault.
    pub n_ranges: usize,
    /// The arm link is healthy.
    pub arm_link_up: bool,
    /// The vehicle link is healthy.
    pub vehicle_link_up: bool,
    /// A fault of the arm's motor controllers (Roboclaws), if any.
    pub arm_motor_fault: Option<crate::supervisor::ArmMotorFault>,
    /// Another writer on a topic of the car's (the ROS 2 link), if any.
    pub vehicle_intrusion: Option<crate::supervisor::VehicleIntrusion>,
    /// The vehicle link's measured round trip, s (`None`: not measured yet).
    pub vehicle_rtt_s: Option<f64>,
    /// Latch the e-stop this tick.
    pub estop: bool,
    /// Request a reset of the e-stop this tick.
    pub reset: bool,
    /// How old the vehicle's data is, s (the governor's latency allowance).
    pub vehicle_age_s: f64,
}

impl Default for Inputs {
    /// At home, at rest, links up, handle held, nothing near.
    fn default() -> Self {
        Self {
            q: [0.0; 3],
            qd: [0.0; 3],
            step_rate: [0.0; 3],
            arm_clock_stalled: false,
            grip: Some(true),
            acc: [0.0, 0.0, G],
            gyro: [0.0; 3],
            ranges: [f64::MAX; MAX_SENSORS],
            n_ranges: MAX_SENSORS,
            arm_link_up: true,
            vehicle_link_up: true,
            arm_motor_fault: None,
            vehicle_intrusion: None,
            vehicle_rtt_s: None,
            estop: false,
            reset: false,
            vehicle_age_s: 0.0,
        }
    }
}

/// An obstacle under its sensor's threshold.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ObstacleWarning {
    /// Sensor index.
    pub sensor: usize,
    /// Its distance, m.
    pub distance: f64,
    /// Its threshold, m.
    pub threshold: f64,
}

/// Everything one tick decides.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Outputs {
    /// Supervisor state.
    pub state: State,
    /// Why.
    pub reason: Reason,
    /// Answer to this tick's reset request, if any.
    #[serde(skip)]
    pub reset: Option<Result<(), ResetRefusal>>,
    /// What the car is told.
    pub command: VehicleCommand,
    /// Joint torques, N·m (eq 15 or 21).
    pub tau: [f64; 3],
    /// The feed-forward part of `tau` (eq 8).
    pub tau_ff: [f64; 3],
    /// Normalised motor duty, −1…1 (eq 16).
    pub pwm: [f64; 3],
    /// Which duties saturated.
    pub pwm_saturated: [bool; 3],
    /// Each Cartesian force term, Phantom frame, N.
    pub forces: ForceTerms,
    /// Handle position `x(q)`, m.
    pub x: [f64; 3],
    /// Handle velocity `J·q̇`, m/s.
    pub xd: [f64; 3],
    /// The handle is inside the home dead band.
    pub at_home: bool,
    /// The nearest obstacle under its threshold, if any.
    pub obstacle_warning: Option<ObstacleWarning>,
    /// Dead-reckoned car state.
    pub estimate: Estimate,
    /// What the passivity controller did to `F_a + F_c`.
    pub passivity: PassivityReport,
    /// The speed governor's limit, when an obstacle faces the direction of travel.
    pub governor: Option<Governor>,
}

/// The control law with its state: supervisor, estimator, rate limiter.
#[derive(Clone, Debug)]
pub struct Controller {
    config: Config,
    gains: Gains,
    mode: Mode,
    supervisor: Supervisor,
    estimator: Estimator,
    x_home: Vector3<f64>,
    v_cmd: f64,
    passivity: PassivityController,
}

impl Controller {
    /// A controller with default gains and mode (drive disabled).
    pub fn new(config: Config) -> Self {
        let x_home = kinematics::forward(&config.geometry, &Vector3::from(config.q_home));
        Self {
            config,
            gains: Gains::default(),
            mode: Mode::default(),
            supervisor: Supervisor::default(),
            estimator: Estimator::with_rest(config.estimator, config.accel_at_rest),
            x_home,
            v_cmd: 0.0,
            passivity: PassivityController::new(config.passivity),
        }
    }

    /// The fixed configuration.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The gains in force.
    pub fn gains(&self) -> &Gains {
        &self.gains
    }

    /// Replace the gains; refused whole, changing nothing, if any field is invalid.
    /// Allocates only to describe a refusal, so it may be called from the loop.
    ///
    /// ```
    /// use control_core::{Config, Controller, Gains};
    ///
    /// let mut c = Controller::new(Config::default());
    /// let bad = Gains { kp: f64::NAN, ..Gains::default() };
    /// let refused = c.set_gains(bad).unwrap_err();
    /// assert_eq!(refused[0].field, "kp");
    /// assert_eq!(c.gains(), &Gains::default(), "nothing changed");
    /// ```
    pub fn set_gains(&mut self, gains: Gains) -> Result<(), Vec<GainError>> {
        if !gains.is_valid() {
            return gains.validate();
        }
        self.gains = gains;
        Ok(())
    }

    /// The mode in force.
    pub fn mode(&self) -> &Mode {
        &self.mode
    }

    /// Replace the mode. Changing the mapping or the drive takes effect through
    /// the supervisor: driving resumes only from home.
    pub fn set_mode(&mut self, mode: Mode) {
        if mode.mapping != self.mode.mapping || mode.drive == Drive::Disabled {
            // A new mapping reads the handle differently: re-arm from home.
            self.supervisor.disarm(Reason::WaitingForHome);
        }
        self.mode = mode;
    }

    /// Current supervisor state.
    pub fn state(&self) -> State {
        self.supervisor.state()
    }

    /// What the accelerometer is taken to read at rest (configured, then learnt while parked).
    pub fn accel_at_rest(&self) -> [f64; 3] {
        self.estimator.rest()
    }

    /// Put the dead-reckoned pose back at the origin.
    pub fn reset_estimate(&mut self) {
        self.estimator.reset();
    }

    /// One control tick of length `dt` seconds. Allocation-free.
    ///
    /// ```
    /// use control_core::{Config, Controller, Inputs, Reason, State};
    ///
    /// let mut c = Controller::new(Config::default());
    /// // Drive is disabled until the mode says otherwise: zero to the car.
    /// let out = c.step(&Inputs::default(), 0.001);
    /// assert_eq!((out.state, out.reason), (State::Disarmed, Reason::DriveDisabled));
    /// assert_eq!(out.command.v, 0.0);
    /// // A lost link is a fault, whatever the mode.
    /// let out = c.step(&Inputs { vehicle_link_up: false, ..Inputs::default() }, 0.001);
    /// assert_eq!((out.state, out.reason), (State::Fault, Reason::VehicleLinkDown));
    /// ```
    ///
    /// Three stages: [`observe`](Self::observe) the inputs and let the
    /// supervisor decide the state; [`forces_on_handle`](Self::forces_on_handle)
    /// the forces it allows on the handle; [`command`](Self::command) the car.
    pub fn step(&mut self, inputs: &Inputs, dt: f64) -> Outputs {
        let (decision, at_home, non_finite) = self.observe(inputs, dt);
        let mut estimate = self.estimator.estimate();
        if non_finite.is_some() {
            // Nothing derived from a NaN may leave the tick.
            self.v_cmd = 0.0;
            return Outputs {
                state: decision.state,
                reason: decision.reason,
                reset: decision.reset,
                command: VehicleCommand::ZERO,
                tau: [0.0; 3],
                tau_ff: [0.0; 3],
                pwm: [0.0; 3],
                pwm_saturated: [false; 3],
                forces: ForceTerms::default(),
                x: [0.0; 3],
                xd: [0.0; 3],
                at_home,
                obstacle_warning: None,
                estimate,
                passivity: PassivityReport::default(),
                governor: None,
            };
        }
        let acc_raw = Vector3::from(inputs.acc);
        // The rest estimate before this tick's update refines it.
        let acc_body = self.estimator.body_acceleration(&acc_raw);
        if inputs.vehicle_link_up {
            estimate = self
                .estimator
                .update(&acc_raw, inputs.gyro[2], self.v_cmd, dt);
        }
        let felt = self.forces_on_handle(inputs, dt, &acc_body, decision.state);
        let (command, governor) = self.command(inputs, dt, decision.state);
        // Built whole, here: the stages hand back values, not a half-filled struct.
        Outputs {
            state: decision.state,
            reason: decision.reason,
            reset: decision.reset,
            command,
            tau: felt.tau,
            tau_ff: felt.tau_ff,
            pwm: felt.pwm,
            pwm_saturated: felt.pwm_saturated,
            forces: felt.forces,
            x: felt.x,
            xd: felt.xd,
            at_home,
            obstacle_warning: felt.obstacle_warning,
            estimate,
            passivity: felt.passivity,
            governor,
        }
    }

    /// The supervisor's decision on `inputs`, whether the handle is at home,
    /// and the first non-finite input, if any.
    fn observe(&mut self, inputs: &Inputs, dt: f64) -> (Decision, bool, Option<Input>) {
        let cfg = &self.config;
        let n = cfg.n_sensors.min(MAX_SENSORS);
        let non_finite = first_non_finite(inputs, n, dt);
        let q_ok = inputs.q.iter().all(|v| v.is_finite());
        // A stale reading is the link's (or the stalled clock's) fault, reported
        // as such; a NaN is named first.
        let arm_implausible =
            (inputs.arm_link_up && !inputs.arm_clock_stalled && non_finite.is_none())
                .then(|| {
                    cfg.arm_limits
                        .check(&inputs.q, &inputs.qd, &inputs.step_rate)
                })
                .flatten();
        let at_home = q_ok
            && mapping::at_home(
                self.mode.mapping,
                &self.gains,
                &cfg.geometry,
                &Vector3::from(inputs.q),
                &Vector3::from(cfg.q_home),
            );

        let decision: Decision = self.supervisor.step(&Observation {
            estop: inputs.estop,
            reset: inputs.reset,
            arm_link_up: inputs.arm_link_up,
            vehicle_link_up: inputs.vehicle_link_up,
            non_finite,
            arm_clock_stalled: inputs.arm_clock_stalled,
            arm_implausible,
            // Missing data on a down link is the link's fault, reported as such.
            sensor_missing: (inputs.vehicle_link_up && inputs.n_ranges < n)
                .then_some(inputs.n_ranges),
            arm_motor_fault: inputs.arm_motor_fault,
            vehicle_intrusion: inputs.vehicle_intrusion,
            drive: self.mode.drive,
            grip_mode: self.mode.grip,
            grip: inputs.grip,
            at_home,
        });

        (decision, at_home, non_finite)
    }

    /// The handle's pose and the forces on it (eq 15 while driving, the pure
    /// PD homing of eq 21 while disarmed or homing, nothing once stopped or
    /// faulted), as torques and duties; also the nearest obstacle's warning.
    fn forces_on_handle(
        &mut self,
        inputs: &Inputs,
        dt: f64,
        acc_body: &Vector3<f64>,
        state: State,
    ) -> Felt {
        let cfg = &self.config;
        let n = cfg.n_sensors.min(MAX_SENSORS);
        let ranges = &inputs.ranges[..n];
        let q = Vector3::from(inputs.q);
        let qd = Vector3::from(inputs.qd);
        let x = kinematics::forward(&cfg.geometry, &q);
        let jac = kinematics::jacobian(&cfg.geometry, &q);
        let xd = jac * qd;

        let fb = self.mode.feedback;
        let (use_home, use_accel, use_obstacle) = match state {
            State::Driving => (fb.homing, fb.acceleration, fb.obstacle),
            State::Disarmed | State::Homing => (true, false, false),
            State::EStopped | State::Fault => (false, false, false),
        };
        let motors_on = use_home || use_accel || use_obstacle;
        let zero = Vector3::zeros();
        let f_home = if use_home {
            forces::home_spring(self.gains.kp, self.gains.kd, &x, &self.x_home, &xd)
        } else {
            zero
        };
        let f_accel = if use_accel {
            forces::acceleration(&self.gains.accel, acc_body)
        } else {
            zero
        };
        let f_obstacle = if use_obstacle {
            self.obstacle_force(ranges)
        } else {
            zero
        };
        // The car-derived terms through the passivity controller (a no-op
        // unless on); reset between drives so no credit carries over.
        let slow_link = inputs
            .vehicle_rtt_s
            .is_some_and(|rtt| rtt > cfg.passivity_rtt_s);
        let f_car = f_accel + f_obstacle;
        let (f_car, passivity) = if (fb.passivity || slow_link) && (use_accel || use_obstacle) {
            let (f, alpha) = self.passivity.step(&f_car, &xd, dt);
            (f, self.passivity.report(true, alpha, &xd))
        } else {
            self.passivity.reset();
            (f_car, PassivityReport::default())
        };
        let (f_total, clamped) = forces::clamp_norm(f_home + f_car, cfg.force_limit);
        let tau_ff = if motors_on && fb.gravity {
            forces::feed_forward(&cfg.arm, self.gains.kf, &q, &qd)
        } else {
            zero
        };
        let tau = tau_ff + jac.transpose() * f_total;
        let (pwm, pwm_saturated) = forces::pwm(&tau, &cfg.arm.gear, &cfg.arm.motor);
        Felt {
            x: x.into(),
            xd: xd.into(),
            forces: ForceTerms {
                accel: f_accel.into(),
                obstacle: f_obstacle.into(),
                home: f_home.into(),
                total: f_total.into(),
                clamped,
            },
            tau: tau.into(),
            tau_ff: tau_ff.into(),
            pwm,
            pwm_saturated,
            passivity,
            obstacle_warning: self.obstacle_warning(ranges),
        }
    }

    /// The nearest obstacle under its sensor's threshold, if any.
    fn obstacle_warning(&self, ranges: &[f64]) -> Option<ObstacleWarning> {
        forces::nearest(ranges)
            .filter(|&(i, d)| d < self.gains.obstacle_threshold_m[i])
            .map(|(i, d)| ObstacleWarning {
                sensor: i,
                distance: d,
                threshold: self.gains.obstacle_threshold_m[i],
            })
    }

    /// The obstacle spring by the configured law: on the distances, or on
    /// the distances the closing speed makes them feel like (`ttc`).
    fn obstacle_force(&self, ranges: &[f64]) -> Vector3<f64> {
        let cfg = &self.config;
        let sensors = &cfg.sensors[..ranges.len()];
        match self.mode.feedback.obstacle_law {
            ObstacleLaw::Distance => forces::obstacle(
                self.gains.obstacle_k,
                &self.gains.obstacle_threshold_m,
                sensors,
                ranges,
            ),
            ObstacleLaw::Ttc => {
                let mut felt = [f64::MAX; MAX_SENSORS];
                for (i, (s, &d)) in sensors.iter().zip(ranges).enumerate() {
                    felt[i] = forces::ttc_distance(
                        d,
                        self.v_cmd * s.bearing.cos(),
                        cfg.governor.ttc_ref_speed,
                    );
                }
                forces::obstacle(
                    self.gains.obstacle_k,
                    &self.gains.obstacle_threshold_m,
                    sensors,
                    &felt[..ranges.len()],
                )
            }
        }
    }

    /// What the car is told: while driving, the handle's mapping, rate
    /// limited, then held under the speed governor's limit (also returned,
    /// when an obstacle faces the direction of travel); else zero.
    fn command(
        &mut self,
        inputs: &Inputs,
        dt: f64,
        state: State,
    ) -> (VehicleCommand, Option<Governor>) {
        if state != State::Driving {
            // Stopping is never rate limited.
            self.v_cmd = 0.0;
            return (VehicleCommand::ZERO, None);
        }
        let cfg = &self.config;
        let n = cfg.n_sensors.min(MAX_SENSORS);
        let mut target = mapping::map_handle(
            self.mode.mapping,
            cfg.signs,
            &self.gains,
            &cfg.geometry,
            &Vector3::from(inputs.q),
            &Vector3::from(cfg.q_home),
        );
        if self.mode.drive == Drive::SteerOnly {
            target.v = 0.0;
        }
        self.v_cmd = mapping::rate_limit(self.v_cmd, target.v, self.gains.v_rate, dt);
        let dir = if target.v > 0.0 {
            1.0
        } else if target.v < 0.0 {
            -1.0
        } else {
            0.0
        };
        let mut governor = None;
        if self.mode.governor && dir != 0.0 {
            governor = governor_limit(
                &cfg.governor,
                &cfg.sensors[..n],
                &inputs.ranges[..n],
                dir,
                self.v_cmd,
                inputs.vehicle_age_s,
            );
            // Only ever toward zero, and at once: stopping is never rate limited.
            if let Some(g) = governor
                && self.v_cmd * dir > g.limit
            {
                self.v_cmd = dir * g.limit;
            }
        }
        let command = VehicleCommand {
            v: self.v_cmd,
            steer: target.steer,
        };
        (command, governor)
    }
}

/// What the handle feels in one tick: its pose, the forces on it, and the
/// torques and duties that render them.
struct Felt {
    x: [f64; 3],
    xd: [f64; 3],
    forces: ForceTerms,
    tau: [f64; 3],
    tau_ff: [f64; 3],
    pwm: [f64; 3],
    pwm_saturated: [bool; 3],
    passivity: PassivityReport,
    obstacle_warning: Option<ObstacleWarning>,
}

/// The first NaN or infinite input of a tick, in a fixed order.
fn first_non_finite(inputs: &Inputs, n_sensors: usize, dt: f64) -> Option<Input> {
    let bad = |v: &f64| !v.is_finite();
    let index = |values: &[f64]| values.iter().position(bad).map(|i| i as u8);
    if !(dt.is_finite() && dt >= 0.0) {
        return Some(Input::Dt);
    }
    if let Some(i) = index(&inputs.q) {
        return Some(Input::JointAngle(i));
    }
    if let Some(i) = index(&inputs.qd) {
        return Some(Input::JointRate(i));
    }
    if !inputs.vehicle_link_up {
        // Stale vehicle data is the link's fault, reported as such.
        return None;
    }
    if let Some(i) = index(&inputs.acc) {
        return Some(Input::Accelerometer(i));
    }
    if let Some(i) = index(&inputs.gyro) {
        return Some(Input::Gyro(i));
    }
    index(&inputs.ranges[..n_sensors]).map(Input::Range)
}
