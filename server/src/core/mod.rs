//! The loop side: everything that runs the car, and nothing that knows
//! HTTP exists (no axum, hyper or tower here; `server/tests/layers.rs`
//! keeps it so). The HTTP side talks to it through [`ops::Operations`],
//! the snapshot, the video hub, the recorder's status and the counters.
//!
//! # Layout
//! - [`control`]: the loop thread, its pacing, snapshots and self-measurement;
//!   [`events`]: what it reports when a state or a link changes.
//! - [`devices`]: what the loop needs from a link ([`devices::ArmPort`],
//!   [`devices::VehiclePort`]), the real drivers behind it and, with the
//!   `sim` feature, the simulator.
//! - [`ops`]: the operations on the loop (e-stop, reset, gains, mode, hand,
//!   what-if) under the operator [`lease`], with their events.
//! - [`record`]: the MCAP session recorder and the loop's tap into it.
//! - [`video`]: the camera's newest frame and the viewers' slots.
//! - [`whatif`]: predictions of candidate gains on the simulator.
//! - [`safety`]: zero on panic and the signal thread; [`estop`]: the
//!   e-stop over UDP (`server.estop_udp`).
//! - [`metrics`]: counters and the Prometheus text.

pub mod control;
pub mod devices;
pub mod estop;
pub mod events;
pub mod lease;
pub mod metrics;
pub mod ops;
pub mod record;
pub mod safety;
pub mod video;
pub mod whatif;
