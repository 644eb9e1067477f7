//! The `teleop-gateway`: a 1 kHz control loop between the haptic arm and the
//! car, a REST + WebSocket API, and the dashboard.
//!
//! # Layout
//! Three layers whose imports only go down (`server/tests/layers.rs`):
//!
//! ```text
//!   gateway      start and stop it all (the only module naming both layers)
//!     │    \
//!     │     http      routes, auth, /ws, /ws/video, the dashboard, the accept loop
//!     │    /
//!   core          the loop, devices, recorder, video hub, what-if, safety, metrics
//!     │
//!   config, cli, patch   gateway.toml, the command line, partial gain/mode updates
//! ```
//!
//! - [`cli`], [`config`]: the command line and `gateway.toml`; [`patch`]:
//!   partial gain/mode updates (of `[gains]` and of the API).
//! - [`core`]: the loop side, no HTTP.
//! - [`http`]: the HTTP side.
//! - [`gateway`]: start and stop it all.

pub mod cli;
pub mod config;
pub mod core;
pub mod gateway;
pub mod http;
pub mod patch;

// The paths the binary, tests and benches have used since before the layers.
pub use crate::core::{control, devices, estop, lease, metrics, record, safety, video, whatif};
pub use crate::http::{api, auth, error, state, telemetry, web, ws};
