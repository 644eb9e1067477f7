//! The haptic teleoperation control law, as pure functions and plain data.
//!
//! No I/O, no clocks, no threads: every function is a function of its
//! arguments, time included (`dt`). Equation numbers refer to
//! `shared/spec/control-law.md`.
//!
//! # Layout
//! - [`params`]: the PHANToM 1.5 model, motors, range sensors (spec §6).
//! - [`kinematics`]: `x(q)`, `J(q)`, cylindrical coordinates (spec §2).
//! - [`mapping`]: handle pose → speed and steering (spec §3).
//! - [`forces`]: feed-forward, acceleration, obstacle and home terms, clamp, PWM (spec §4).
//! - [`passivity`]: time-domain passivity for the car-derived terms under link delay.
//! - [`estimator`]: dead-reckoning from the IMU with bounded drift (spec §1).
//! - [`gains`]: live gains with safe ranges, and the mode switches.
//! - [`plausibility`]: joint ranges and speeds an arm reading must stay within.
//! - [`supervisor`]: the safety state machine.
//! - [`controller`]: one tick of all of the above.

pub mod controller;
pub mod estimator;
pub mod forces;
pub mod gains;
pub mod kinematics;
pub mod mapping;
pub mod params;
pub mod passivity;
pub mod plausibility;
pub mod supervisor;

pub use controller::{
    Config, Controller, Governor, GovernorParams, Inputs, ObstacleWarning, Outputs,
};
pub use gains::{Drive, Feedback, GainError, Gains, GripMode, Mapping, Mode, ObstacleLaw};
pub use mapping::{MappingSigns, VehicleCommand};
pub use supervisor::{
    ArmMotorFault, Input, MotorFault, Reason, ResetRefusal, State, VehicleIntrusion, VehicleTopic,
    WriterGuid,
};
