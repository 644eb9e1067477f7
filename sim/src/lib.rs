//! Simulated hardware for the teleoperation gateway.
//!
//! # Layout
//! - [`plant`]: the seam between physics and protocol emulators.
//! - [`emu`]: the arm firmware, Roboclaw and car endpoints speaking the real protocols.
//! - [`arm`]: PHANToM 1.5 rigid-body dynamics, motors, hard stops, encoders.
//! - [`scene`]: walls and boxes from TOML or JSON, ray casting.
//! - [`car`]: kinematic bicycle, ESC and servo lags, IMU, ultrasonic sensors, failsafe.
//! - [`human`]: the hand (spring-damper, grip) and its scripts: paper, idle, external.
//! - [`simulation`]: arm + hand + car + `control_core::Controller` in virtual time.
//! - [`letgo`]: what a release does, measured; trials that play a hand input and let go
//!   (the gateway's what-if, `teleop-sim replay`).
//! - [`delay`]: a link that delivers late (telemetry and commands), with jitter.
//! - [`camera`]: the car's forward camera, ray-cast and JPEG-encoded, with a
//!   machine-readable frame counter.
//! - [`rc`]: an RC transmitter's scripted throttle (the paper's §IV run).
//!
//! This library is the physics and the protocol emulators only, what the
//! gateway's `--sim` links. The paper's experiments, figures and SVG plots
//! live with the `teleop-sim` binary (`src/bin/teleop-sim/`).

pub mod arm;
pub mod camera;
pub mod car;
pub mod delay;
pub mod emu;
pub mod human;
pub mod letgo;
pub mod lidar;
pub mod plant;
pub mod rc;
pub mod scene;
pub mod simulation;
