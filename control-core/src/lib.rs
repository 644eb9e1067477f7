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
//!
//! # Example
//!
//! One controller, ticked at 1 kHz: it arms once the handle, held, is at
//! home, drives when the handle is pushed, and commands zero the tick an
//! e-stop is asked for.
//!
//! ```
//! use control_core::{Config, Controller, Drive, Inputs, Mode, Reason, State};
//!
//! let config = Config::default();
//! let mut c = Controller::new(config);
//! c.set_mode(Mode { drive: Drive::Full, ..Mode::default() });
//! let home = Inputs::default(); // at home, held, links up, nothing near
//! assert_eq!(c.step(&home, 0.001).state, State::Driving);
//!
//! let pushed = Inputs { q: [0.0, 0.0, config.signs.speed * 0.3], ..home };
//! let mut out = c.step(&pushed, 0.001);
//! for _ in 0..500 {
//!     out = c.step(&pushed, 0.001);
//! }
//! assert!(out.command.v > 0.0, "driving forward");
//!
//! let out = c.step(&Inputs { estop: true, ..pushed }, 0.001);
//! assert_eq!((out.state, out.reason), (State::EStopped, Reason::EStop));
//! assert_eq!(out.command.v, 0.0);
//! ```

#![forbid(unsafe_code)]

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
