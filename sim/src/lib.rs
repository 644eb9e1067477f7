//! Simulated hardware for the teleoperation gateway.
//!
//! # Layout
//! - [`plant`]: the seam between physics and protocol emulators.
//! - [`emu`]: the arm firmware, Roboclaw and car endpoints speaking the real protocols.

pub mod emu;
pub mod plant;
