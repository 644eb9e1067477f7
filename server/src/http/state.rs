//! What the HTTP handlers share: the core's [`Operations`] and the parts
//! only the HTTP side has, each a sub-state a handler or extractor takes
//! through axum's [`FromRef`] when it needs nothing else.

use std::net::SocketAddr;
use std::ops::Deref;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

use axum::extract::FromRef;
use axum::extract::ws::Utf8Bytes;
use serde_json::Value;
use tokio::sync::broadcast;

use crate::core::devices::ScanSource;
use crate::core::lease::Holder;
pub use crate::core::ops::{EventSink, HAND_TIMEOUT, HandTarget, LetGo, Operations, Settings};
use crate::core::video::VideoHub;
use crate::http::auth::Access;

/// A frame for every WebSocket client, serialised once.
#[derive(Clone, Debug)]
pub enum Outgoing {
    /// Telemetry in two versions: for the lease holder and for everyone else.
    Telemetry {
        /// Who holds the lease (gets `yours`).
        holder: Option<Holder>,
        /// The frame with `"lease": {"yours": true}`.
        yours: Utf8Bytes,
        /// The frame for everyone else.
        others: Utf8Bytes,
    },
    /// An event, the same for all.
    Event(Utf8Bytes),
}

/// The core's events as `/ws` frames: serialised once, into the fan-out.
pub fn event_sink(outgoing: broadcast::Sender<Outgoing>) -> EventSink {
    Box::new(move |v: Value| {
        let _ = outgoing.send(Outgoing::Event(Utf8Bytes::from(v.to_string())));
    })
}

/// Link rates computed by the telemetry task.
#[derive(Clone, Copy, Debug, Default)]
pub struct Rates {
    /// Arm frames per second.
    pub arm: f64,
    /// Vehicle frames per second.
    pub vehicle: f64,
}

/// What a frame is built from besides the loop's snapshot.
pub struct TelemetrySource {
    /// Configured telemetry rate, Hz.
    pub hz: f64,
    /// Link lengths (the handle's tip from its joints).
    pub geometry: control_core::params::ArmGeometry,
    /// Link rates, as the task last measured them.
    pub rates: Mutex<Rates>,
    /// The car's lidar, if its link has one (read at the telemetry rate).
    pub scan: Option<ScanSource>,
}

/// The WebSocket clients' numbers and caps (`/ws` and `/ws/video` share the numbering).
#[derive(Debug)]
pub struct Clients {
    next: AtomicU64,
    /// `/ws` clients served at once.
    pub max_ws: u64,
    /// Frames each `/ws` client may have queued before it loses some.
    pub ws_buffer_frames: usize,
    /// `/ws/video` viewers served at once.
    pub max_video_viewers: usize,
}

impl Clients {
    /// Numbering from 1.
    pub fn new(max_ws: u64, ws_buffer_frames: usize, max_video_viewers: usize) -> Self {
        Self {
            next: AtomicU64::new(1),
            max_ws,
            ws_buffer_frames,
            max_video_viewers,
        }
    }

    /// A fresh client number.
    pub fn next_id(&self) -> u64 {
        self.next.fetch_add(1, Ordering::Relaxed)
    }
}

/// Everything the handlers share. It dereferences to the core's
/// [`Operations`]: handlers call `state.estop()` or read `state.snapshot`
/// without naming the layer they come from.
pub struct Shared {
    /// The loop and the operations on it.
    pub ops: Arc<Operations>,
    /// Token, origin and `Host` rules.
    pub access: Access,
    /// WebSocket numbering and caps.
    pub clients: Arc<Clients>,
    /// Fan-out to WebSocket clients.
    pub outgoing: broadcast::Sender<Outgoing>,
    /// What the telemetry frame is built from besides the snapshot.
    pub telemetry: TelemetrySource,
    /// The camera's newest frame and its viewers.
    pub video: Arc<VideoHub>,
    /// Where `server.estop_udp` listens, once bound.
    pub estop_udp: OnceLock<SocketAddr>,
}

impl Deref for Shared {
    type Target = Operations;

    fn deref(&self) -> &Operations {
        &self.ops
    }
}

/// The gateway's shared state, as handed to axum.
pub type AppState = Arc<Shared>;

impl FromRef<AppState> for Access {
    fn from_ref(s: &AppState) -> Self {
        s.access.clone()
    }
}

/// What `/ws/video` and `/api/video` need: the hub and the viewer cap.
#[derive(Clone)]
pub struct Viewers {
    /// The camera's hub.
    pub hub: Arc<VideoHub>,
    /// Numbering and the cap.
    pub clients: Arc<Clients>,
}

impl FromRef<AppState> for Viewers {
    fn from_ref(s: &AppState) -> Self {
        Self {
            hub: s.video.clone(),
            clients: s.clients.clone(),
        }
    }
}
