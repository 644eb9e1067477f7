//! The `teleop-gateway`: a 1 kHz control loop between the haptic arm and the
//! car, a REST + WebSocket API, and the dashboard.
//!
//! # Layout
//! - [`cli`], [`config`]: the command line and `gateway.toml`.
//! - [`devices`]: what the loop needs from a link, the real drivers behind it
//!   ([`devices::hardware`]) and, with the `sim` feature, the simulator (`devices::sim`).
//! - [`control`]: the loop thread, its pacing, snapshots and self-measurement.
//! - [`state`]: what the handlers share, and the operations (e-stop, reset, gains, mode).
//! - [`api`], [`ws`], [`web`]: the HTTP surface; [`error`]: its refusals, one
//!   mapping for REST and WebSocket; [`auth`]: token and origin checks;
//!   [`telemetry`]: the frames and events; [`http`]: the accept loop, its
//!   timeouts and connection cap.
//! - [`lease`]: one operator at a time; [`patch`]: partial gain/mode updates.
//! - [`metrics`]: counters and the Prometheus text; [`safety`]: zero on panic
//!   and the signal thread; [`estop`]: the e-stop over UDP (`server.estop_udp`).
//! - [`record`]: the MCAP session recorder's thread and the loop's tap into it.
//! - [`video`]: the camera's newest frame, `/ws/video` and `/api/video`.
//! - [`whatif`]: predictions of candidate gains on the simulator (`POST /api/whatif`).
//! - [`gateway`]: start and stop it all.

pub mod api;
pub mod auth;
pub mod cli;
pub mod config;
pub mod control;
pub mod devices;
pub mod error;
pub mod estop;
pub mod gateway;
pub mod http;
pub mod lease;
pub mod metrics;
pub mod patch;
pub mod record;
pub mod safety;
pub mod state;
pub mod telemetry;
pub mod video;
pub mod web;
pub mod whatif;
pub mod ws;
