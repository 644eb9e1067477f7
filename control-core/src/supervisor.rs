//! The safety supervisor: one state machine deciding, every tick, what may
//! reach the car and the motors.
//!
//! | state | car gets | motors get |
//! | --- | --- | --- |
//! | `Disarmed` | zero | PD homing (eq 21), so the handle settles at home |
//! | `Driving` | the mapped handle pose | eq 15 with the enabled terms |
//! | `Homing` | zero | PD homing (eq 21) |
//! | `EStopped` | zero (latched) | zero |
//! | `Fault` | zero | zero |
//!
//! Priorities, highest first: an e-stop request latches `EStopped`; while
//! latched only an accepted reset leaves it (to `Disarmed`). A non-finite input,
//! a stalled arm clock, an implausible arm reading, a motor controller's fault
//! or a link down is `Fault`. Drive disabled is `Disarmed`. A released handle
//! (grip off, or its signal lost) is `Homing` if it was driving, else
//! `Disarmed`. `Driving` is entered only with the handle inside the home dead
//! band, like an RC transmitter refusing to arm off-centre, and is kept while
//! the handle stays held.

use serde::Serialize;

use crate::gains::{Drive, GripMode};
use crate::plausibility::Implausible;

/// Supervisor state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub enum State {
    /// Not driving; waiting for drive to be enabled, the grip, or the handle at home.
    #[default]
    Disarmed,
    /// The handle commands the car.
    Driving,
    /// The handle was released while driving; it is being pulled home.
    Homing,
    /// Emergency stop, latched until an accepted reset.
    EStopped,
    /// A link is down, an input is not finite, the arm's clock is stalled, or its reading is implausible.
    Fault,
}

/// An input of a tick, named so a fault can say which one was bad.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(tag = "input", content = "index", rename_all = "snake_case")]
pub enum Input {
    /// Joint angle `q[i]`.
    JointAngle(u8),
    /// Joint rate `q̇[i]`.
    JointRate(u8),
    /// Accelerometer axis `i`.
    Accelerometer(u8),
    /// Gyro axis `i`.
    Gyro(u8),
    /// Range sensor `i`.
    Range(u8),
    /// The tick's `dt` (not finite, or negative).
    Dt,
}

impl std::fmt::Display for Input {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Input::JointAngle(i) => write!(f, "joint angle q[{i}]"),
            Input::JointRate(i) => write!(f, "joint rate qd[{i}]"),
            Input::Accelerometer(i) => write!(f, "accelerometer axis {i}"),
            Input::Gyro(i) => write!(f, "gyro axis {i}"),
            Input::Range(i) => write!(f, "range sensor {i}"),
            Input::Dt => write!(f, "tick dt"),
        }
    }
}

/// What a motor controller of the arm reported wrong (Roboclaw status, or its silence).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MotorFault {
    /// Its E-stop input is active (latching: until it is power-cycled).
    EStop,
    /// Motor 1 over current.
    OverCurrentM1,
    /// Motor 2 over current.
    OverCurrentM2,
    /// Over temperature.
    Temperature,
    /// Main battery voltage too high.
    BatteryHigh,
    /// Main battery voltage too low.
    BatteryLow,
    /// It stopped answering on its serial line.
    NotAnswering,
    /// The motor controllers' serial port is gone.
    PortDown,
}

impl std::fmt::Display for MotorFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            MotorFault::EStop => "E-stop input active",
            MotorFault::OverCurrentM1 => "M1 over current",
            MotorFault::OverCurrentM2 => "M2 over current",
            MotorFault::Temperature => "over temperature",
            MotorFault::BatteryHigh => "main battery too high",
            MotorFault::BatteryLow => "main battery too low",
            MotorFault::NotAnswering => "not answering",
            MotorFault::PortDown => "serial port down",
        })
    }
}

/// A fault of one of the arm's motor controllers (`address` 0 when it is not one device's).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct ArmMotorFault {
    /// Packet-serial address of the controller (0x80…0x87), or 0 for the port.
    pub address: u8,
    /// What it is.
    pub fault: MotorFault,
}

impl std::fmt::Display for ArmMotorFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.address == 0 {
            write!(f, "motor controllers: {}", self.fault)
        } else {
            write!(f, "motor controller {:#04x}: {}", self.address, self.fault)
        }
    }
}

/// A DDS writer's GUID: its participant's 12-byte prefix, then its 4-byte entity id.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct WriterGuid(pub [u8; 16]);

impl std::fmt::Display for WriterGuid {
    /// `prefix.entity` in hex, e.g. `0110a4e2b7c95d3f01000000.00001503`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for b in &self.0[..12] {
            write!(f, "{b:02x}")?;
        }
        f.write_str(".")?;
        for b in &self.0[12..] {
            write!(f, "{b:02x}")?;
        }
        Ok(())
    }
}

impl Serialize for WriterGuid {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

/// A topic of the ROS 2 vehicle link.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum VehicleTopic {
    /// The IMU.
    Imu,
    /// The lidar's scans.
    Scan,
    /// Odometry.
    Odom,
    /// Range topic N.
    Range(u8),
    /// The drive commands the gateway publishes.
    Drive,
    /// The e-stop the gateway publishes.
    Estop,
    /// The camera's compressed images.
    Camera,
}

impl std::fmt::Display for VehicleTopic {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            VehicleTopic::Imu => f.write_str("IMU"),
            VehicleTopic::Scan => f.write_str("scan"),
            VehicleTopic::Odom => f.write_str("odometry"),
            VehicleTopic::Range(i) => write!(f, "range {i}"),
            VehicleTopic::Drive => f.write_str("drive"),
            VehicleTopic::Estop => f.write_str("e-stop"),
            VehicleTopic::Camera => f.write_str("camera"),
        }
    }
}

/// Another writer on a topic of the car's that only the car (or, for the
/// drive and e-stop topics, only the gateway) may write.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct VehicleIntrusion {
    /// Which topic.
    pub topic: VehicleTopic,
    /// The intruding writer.
    pub writer: WriterGuid,
}

impl std::fmt::Display for VehicleIntrusion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "another writer on the car's {} topic: {}",
            self.topic, self.writer
        )
    }
}

/// Why the supervisor is in its state.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Reason {
    /// Nothing has happened yet.
    #[default]
    Startup,
    /// The drive mode is `disabled`.
    DriveDisabled,
    /// Waiting for the handle to come inside the home dead band.
    WaitingForHome,
    /// The handle came home while held: driving.
    Armed,
    /// The grip sensor reports the handle released.
    GripReleased,
    /// The grip sensor's signal is missing; counted as released.
    GripSignalLost,
    /// An e-stop was requested.
    EStop,
    /// The arm's serial link is down.
    ArmLinkDown,
    /// The vehicle's link is down.
    VehicleLinkDown,
    /// An input was NaN or infinite.
    NonFinite {
        /// Which one.
        input: Input,
    },
    /// The arm's samples keep coming with a time that does not advance (or
    /// goes back): they are refused, the reading is stale.
    ArmClockStalled,
    /// The arm reported a joint angle or speed the arm cannot have.
    ArmImplausible {
        /// Which joint (0…2).
        joint: u8,
        /// Which check it failed.
        check: Implausible,
    },
    /// The car stopped reporting a configured range sensor (never read as "clear road").
    SensorMissing {
        /// The first sensor missing, by index in the configuration.
        sensor: usize,
    },
    /// A motor controller of the arm reports a fault (`[arm] motors = "roboclaw"`).
    ArmMotorFault {
        /// Which controller, and what.
        fault: ArmMotorFault,
    },
    /// Someone else writes on a topic of the car's (the ROS 2 link).
    VehicleIntrusion {
        /// Which topic, and who.
        intrusion: VehicleIntrusion,
    },
    /// The e-stop was reset.
    ResetAccepted,
}

impl std::fmt::Display for Reason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Reason::Startup => write!(f, "starting up"),
            Reason::DriveDisabled => write!(f, "drive mode is disabled"),
            Reason::WaitingForHome => write!(f, "waiting for the handle to return home"),
            Reason::Armed => write!(f, "armed: the handle came home while held"),
            Reason::GripReleased => write!(f, "handle released"),
            Reason::GripSignalLost => write!(f, "grip sensor signal lost; counted as released"),
            Reason::EStop => write!(f, "emergency stop latched"),
            Reason::ArmLinkDown => write!(f, "arm link down"),
            Reason::VehicleLinkDown => write!(f, "vehicle link down"),
            Reason::NonFinite { input } => write!(f, "non-finite input: {input}"),
            Reason::ArmClockStalled => write!(
                f,
                "arm clock stalled: its samples' time does not advance, they are refused"
            ),
            Reason::ArmImplausible { joint, check } => {
                write!(f, "implausible arm reading: joint {joint} {check}")
            }
            Reason::SensorMissing { sensor } => {
                write!(f, "range sensor {sensor} not reported by the car")
            }
            Reason::ArmMotorFault { fault } => write!(f, "arm motor fault: {fault}"),
            Reason::VehicleIntrusion { intrusion } => write!(f, "{intrusion}"),
            Reason::ResetAccepted => write!(f, "e-stop reset"),
        }
    }
}

/// Why a reset of the e-stop was refused.
///
/// The faults that block it are [`Reason`]'s own (wrapped, not repeated); in
/// JSON each is just that reason, `{"kind": "arm_link_down"}`, beside
/// `{"kind": "handle_off_home"}` and `{"kind": "e_stop_requested"}`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ResetRefusal {
    /// The handle is outside the home dead band.
    HandleOffHome,
    /// An e-stop was requested in the same tick.
    EStopRequested,
    /// A fault holds: one of the reasons that put the supervisor in
    /// [`State::Fault`] (a link down, a non-finite input, a stalled clock, an
    /// implausible reading, a missing sensor, a motor fault, an intrusion).
    #[serde(untagged)]
    Fault(Reason),
}

impl std::fmt::Display for ResetRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // The refusal's words for each fault, not the fault's own: the
        // operator reads them after "reset refused: ".
        match self {
            ResetRefusal::HandleOffHome => write!(
                f,
                "the handle is away from home: bring it inside the dead band first"
            ),
            ResetRefusal::EStopRequested => write!(f, "an e-stop was requested at the same time"),
            ResetRefusal::Fault(reason) => match reason {
                Reason::ArmLinkDown => write!(f, "the arm link is down"),
                Reason::VehicleLinkDown => write!(f, "the vehicle link is down"),
                Reason::NonFinite { input } => write!(f, "an input is not finite: {input}"),
                Reason::ArmClockStalled => write!(
                    f,
                    "the arm's clock is stalled: its samples' time does not advance"
                ),
                Reason::ArmImplausible { joint, check } => {
                    write!(f, "the arm's reading is implausible: joint {joint} {check}")
                }
                Reason::SensorMissing { sensor } => {
                    write!(f, "range sensor {sensor} is not reported by the car")
                }
                Reason::ArmMotorFault { fault } => write!(f, "an arm motor fault: {fault}"),
                Reason::VehicleIntrusion { intrusion } => write!(f, "{intrusion}"),
                // The supervisor wraps faults only; any other reason says itself.
                other => write!(f, "{other}"),
            },
        }
    }
}

/// What the supervisor looks at each tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    /// An e-stop was requested this tick.
    pub estop: bool,
    /// A reset was requested this tick.
    pub reset: bool,
    /// The arm link is healthy.
    pub arm_link_up: bool,
    /// The vehicle link is healthy.
    pub vehicle_link_up: bool,
    /// The first non-finite input, if any.
    pub non_finite: Option<Input>,
    /// The arm's samples are refused for a time that does not advance.
    pub arm_clock_stalled: bool,
    /// The first arm joint whose reading is implausible, and why.
    pub arm_implausible: Option<(u8, Implausible)>,
    /// The first configured range sensor the car did not report, if any.
    pub sensor_missing: Option<usize>,
    /// A fault of the arm's motor controllers, if any.
    pub arm_motor_fault: Option<ArmMotorFault>,
    /// Another writer on a topic of the car's, if any.
    pub vehicle_intrusion: Option<VehicleIntrusion>,
    /// The drive mode.
    pub drive: Drive,
    /// The grip mode.
    pub grip_mode: GripMode,
    /// The grip sensor: held, released, or `None` when its signal is lost.
    pub grip: Option<bool>,
    /// The handle is inside the home dead band.
    pub at_home: bool,
}

/// The supervisor's answer for one tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Decision {
    /// The state for this tick.
    pub state: State,
    /// Why.
    pub reason: Reason,
    /// The answer to a reset request, when there was one.
    pub reset: Option<Result<(), ResetRefusal>>,
}

/// The state machine.
#[derive(Clone, Copy, Debug, Default)]
pub struct Supervisor {
    state: State,
    reason: Reason,
}

impl Supervisor {
    /// Current state.
    pub fn state(&self) -> State {
        self.state
    }

    /// Why the supervisor is in its state.
    pub fn reason(&self) -> Reason {
        self.reason
    }

    /// Stop driving and wait for the handle at home again; a latched e-stop or
    /// a fault is kept as it is.
    pub fn disarm(&mut self, reason: Reason) {
        if matches!(self.state, State::Driving | State::Homing) {
            self.set(State::Disarmed, reason);
        }
    }

    fn refusal(o: &Observation) -> Option<ResetRefusal> {
        if o.estop {
            Some(ResetRefusal::EStopRequested)
        } else if let Some(fault) = Self::fault(o) {
            Some(ResetRefusal::Fault(fault))
        } else if !o.at_home {
            Some(ResetRefusal::HandleOffHome)
        } else {
            None
        }
    }

    /// The first fault `o` shows, in the order they are named: the same for
    /// the state and for a refused reset.
    fn fault(o: &Observation) -> Option<Reason> {
        if let Some(input) = o.non_finite {
            Some(Reason::NonFinite { input })
        } else if o.arm_clock_stalled {
            // Named before the link: a stall refuses samples, so the link goes silent too.
            Some(Reason::ArmClockStalled)
        } else if let Some((joint, check)) = o.arm_implausible {
            Some(Reason::ArmImplausible { joint, check })
        } else if let Some(sensor) = o.sensor_missing {
            Some(Reason::SensorMissing { sensor })
        } else if let Some(fault) = o.arm_motor_fault {
            Some(Reason::ArmMotorFault { fault })
        } else if let Some(intrusion) = o.vehicle_intrusion {
            Some(Reason::VehicleIntrusion { intrusion })
        } else if !o.arm_link_up {
            Some(Reason::ArmLinkDown)
        } else if !o.vehicle_link_up {
            Some(Reason::VehicleLinkDown)
        } else {
            None
        }
    }

    /// Decide this tick's state.
    ///
    /// ```
    /// use control_core::supervisor::{Observation, Supervisor};
    /// use control_core::{Drive, GripMode, Reason, ResetRefusal, State};
    ///
    /// let ok = Observation {
    ///     estop: false, reset: false, arm_link_up: true, vehicle_link_up: true,
    ///     non_finite: None, arm_clock_stalled: false, arm_implausible: None,
    ///     sensor_missing: None, arm_motor_fault: None, vehicle_intrusion: None,
    ///     drive: Drive::Full, grip_mode: GripMode::Sensor, grip: Some(true), at_home: true,
    /// };
    /// let mut s = Supervisor::default();
    /// assert_eq!(s.step(&ok).state, State::Driving);
    /// assert_eq!(s.step(&Observation { estop: true, ..ok }).state, State::EStopped);
    /// // Latched: a reset while the car's link is down is refused, naming why.
    /// let d = s.step(&Observation { reset: true, vehicle_link_up: false, ..ok });
    /// assert_eq!(d.reset, Some(Err(ResetRefusal::Fault(Reason::VehicleLinkDown))));
    /// assert_eq!(d.state, State::EStopped);
    /// let d = s.step(&Observation { reset: true, ..ok });
    /// assert_eq!((d.state, d.reset), (State::Disarmed, Some(Ok(()))));
    /// ```
    pub fn step(&mut self, o: &Observation) -> Decision {
        let mut reset = None;
        if o.reset {
            // Resetting when nothing is latched is a harmless no-op.
            let result = match (self.state, Self::refusal(o)) {
                (State::EStopped, Some(why)) => Err(why),
                (State::EStopped, None) => {
                    // The reset tick ends disarmed; arming waits for the next tick.
                    self.set(State::Disarmed, Reason::ResetAccepted);
                    return Decision {
                        state: State::Disarmed,
                        reason: Reason::ResetAccepted,
                        reset: Some(Ok(())),
                    };
                }
                _ => Ok(()),
            };
            reset = Some(result);
        }
        let (state, reason) = self.next(o);
        self.set(state, reason);
        Decision {
            state,
            reason,
            reset,
        }
    }

    fn set(&mut self, state: State, reason: Reason) {
        self.state = state;
        self.reason = reason;
    }

    fn next(&self, o: &Observation) -> (State, Reason) {
        if o.estop {
            return (State::EStopped, Reason::EStop);
        }
        if self.state == State::EStopped {
            return (State::EStopped, self.reason);
        }
        if let Some(fault) = Self::fault(o) {
            return (State::Fault, fault);
        }
        if o.drive == Drive::Disabled {
            return (State::Disarmed, Reason::DriveDisabled);
        }
        let released = match (o.grip_mode, o.grip) {
            (GripMode::AlwaysHeld, _) | (GripMode::Sensor, Some(true)) => None,
            (GripMode::Sensor, Some(false)) => Some(Reason::GripReleased),
            (GripMode::Sensor, None) => Some(Reason::GripSignalLost),
        };
        let was_moving = matches!(self.state, State::Driving | State::Homing);
        match (released, self.state) {
            (Some(why), _) if was_moving => (State::Homing, why),
            (Some(why), _) => (State::Disarmed, why),
            (None, State::Driving) => (State::Driving, Reason::Armed),
            (None, _) if o.at_home => (State::Driving, Reason::Armed),
            (None, State::Homing) => (State::Homing, Reason::WaitingForHome),
            (None, _) => (State::Disarmed, Reason::WaitingForHome),
        }
    }
}
