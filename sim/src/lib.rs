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
//! - [`experiments`]: the let-go experiment of the paper's §III.C and its measurements.
//! - [`figures`]: the paper's Figs 4–11, the convergence sweep and the summary table.
//! - [`svg`]: hand-written SVG line plots and heat maps.

pub mod arm;
pub mod car;
pub mod emu;
pub mod experiments;
pub mod figures;
pub mod human;
pub mod plant;
pub mod scene;
pub mod simulation;
pub mod svg;
