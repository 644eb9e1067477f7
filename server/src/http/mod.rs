//! The HTTP side: the routes, who may call them, and the accept loop that
//! serves them. It drives the loop only through `crate::core`'s types.
//!
//! # Layout
//! - [`api`]: `fn app(state) -> Router`, the REST routes; [`error`]: their
//!   refusals, one mapping for REST and WebSocket.
//! - [`auth`]: token, origin and `Host` checks and the gate in front of
//!   every route; [`admission`]: the one WebSocket upgrade check.
//! - [`ws`]: `/ws` (telemetry out, commands in); [`video`]: `/ws/video`
//!   and `/api/video`; [`telemetry`]: the frames and events they send.
//! - [`state`]: what the handlers share, in `FromRef` parts.
//! - [`web`]: the dashboard's files.
//! - [`accept`]: the accept loop, its timeouts and its connection caps
//!   (per source and in all).

pub mod accept;
pub mod admission;
pub mod api;
pub mod auth;
pub mod error;
pub mod state;
pub mod telemetry;
pub mod video;
pub mod web;
pub mod ws;

pub use accept::{BODY_TIMEOUT, FD_HEADROOM, Limits, raise_nofile_limit, serve};
