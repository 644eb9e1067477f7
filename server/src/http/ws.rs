//! `/ws`: telemetry out, commands in.
//!
//! Each client gets the shared broadcast (a bounded ring: a client that
//! falls behind skips to the newest frames and its loss is counted) and a
//! small reply queue. Its sending and receiving run as two futures joined by
//! `select!`; a send stuck for [`SEND_TIMEOUT`] closes the client. Nothing a
//! client does can hold the loop or another client.

use std::sync::atomic::Ordering;
use std::time::Duration;

use axum::extract::ws::{CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::response::Response;
use futures_util::{SinkExt, StreamExt};
use serde::Deserialize;
use serde_json::{Value, json};
use tokio::sync::{broadcast, mpsc};

use crate::core::lease::Holder;
use crate::http::admission::{Admission, Credential, Room};
use crate::http::auth::TokenRefusal;
use crate::http::error::{ApiError, OpError};
use crate::http::state::{AppState, HandTarget, Outgoing};

/// Largest message accepted from a client, bytes.
pub const MESSAGE_LIMIT: usize = 64 * 1024;
/// A client whose socket accepts nothing for this long is dropped.
pub const SEND_TIMEOUT: Duration = Duration::from_secs(10);
/// Most `hand` messages one client may send per second, sustained (the
/// page sends 30): a flood from one client must not crowd the lease, the
/// hand's lock and the runtime that every client shares. Beyond it they are
/// dropped, which is safe: a hand that hears too little lets go.
pub const HAND_RATE_HZ: f64 = 60.0;
/// How many `hand` messages may come at once (a page's timers bunch up after a stall).
const HAND_BURST: f64 = 30.0;
/// How long a closing client's writer gets to flush the last reply and the close frame.
const CLOSE_GRACE: Duration = Duration::from_millis(200);

/// The close code for a WebSocket read error (RFC 6455 §7.4.1): 1009 for a
/// message or frame over [`MESSAGE_LIMIT`], 1007 for text that is not
/// UTF-8, 1002 for any other protocol violation. axum's error is opaque, so
/// the kind is read from tungstenite's message.
fn close_code(e: &axum::Error) -> (u16, &'static str) {
    let why = e.to_string();
    if why.contains("too long") || why.contains("Space limit") {
        (1009, "message too big")
    } else if why.contains("UTF-8") || why.contains("utf-8") {
        (1007, "invalid UTF-8")
    } else {
        (1002, "protocol error")
    }
}

/// `?token=` on the upgrade (read by [`Admission`]; parsed here first so
/// that a malformed query is refused as before the admission).
#[derive(Deserialize)]
pub struct WsQuery {
    #[expect(dead_code, reason = "read by `Admission`, from the same query")]
    token: Option<String>,
}

/// `/ws`'s own cap: upgraded sockets have left the HTTP connection cap.
pub struct WsRoom;

impl Room<AppState> for WsRoom {
    fn check(state: &AppState) -> Result<(), ApiError> {
        if state.metrics.ws_clients.load(Ordering::Relaxed) >= state.clients.max_ws {
            return Err(ApiError::Op(OpError::Unavailable(
                "too many WebSocket clients; try again later",
            )));
        }
        Ok(())
    }
}

/// The upgrade: admitted by Origin, the cap and the optional `?token=`.
pub async fn upgrade(
    State(state): State<AppState>,
    Query(_): Query<WsQuery>,
    ws: WebSocketUpgrade,
    admitted: Admission<WsRoom>,
) -> Response {
    // No token: read-only until an `auth` message; a wrong one was refused.
    let authed = admitted.credential != Credential::Absent;
    let peer = admitted.peer;
    ws.max_message_size(MESSAGE_LIMIT)
        .max_frame_size(MESSAGE_LIMIT)
        .on_upgrade(move |socket| client(socket, state, authed, peer))
}

#[derive(Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
enum ClientMsg {
    Auth { token: String },
    Estop,
    Reset,
    SetGains { gains: Value },
    SetMode { mode: Value },
    Hand { target: [f64; 3], grip: bool },
    Lease { action: LeaseAction },
    Ping { id: serde_json::Number },
}

#[derive(Deserialize)]
#[serde(rename_all = "snake_case")]
enum LeaseAction {
    Acquire,
    Release,
}

/// A JSON value as a text message (`/ws` and `/ws/video`).
pub(crate) fn text(v: Value) -> Message {
    Message::Text(Utf8Bytes::from(v.to_string()))
}

/// A refused operation as `{"type":"error","of":...}`: the REST body, tagged.
fn op_error(of: &str, e: &OpError) -> Value {
    let (_, mut body) = crate::http::error::op_error(e);
    if let Some(obj) = body.as_object_mut() {
        obj.insert("type".into(), json!("error"));
        obj.insert("of".into(), json!(of));
    }
    body
}

struct Session {
    state: AppState,
    me: Holder,
    authed: bool,
    /// The client's address, for the wrong-token backoff.
    peer: Option<std::net::IpAddr>,
    /// This client's allowance of `hand` messages.
    hand_rate: Bucket,
}

/// A token bucket: `rate` per second, at most `burst` at once.
struct Bucket {
    tokens: f64,
    at: std::time::Instant,
    /// When the client was last told it is over the rate (once a second at most).
    warned: Option<std::time::Instant>,
}

impl Bucket {
    fn new(now: std::time::Instant) -> Self {
        Self {
            tokens: HAND_BURST,
            at: now,
            warned: None,
        }
    }

    /// Whether one more message fits at `now`.
    fn take(&mut self, now: std::time::Instant) -> bool {
        let dt = now.saturating_duration_since(self.at).as_secs_f64();
        self.at = now;
        self.tokens = (self.tokens + dt * HAND_RATE_HZ).min(HAND_BURST);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }

    /// Whether to say so this time (at most once a second, so the refusal is no flood of its own).
    fn warn(&mut self, now: std::time::Instant) -> bool {
        let due = self
            .warned
            .is_none_or(|w| now.saturating_duration_since(w) >= Duration::from_secs(1));
        if due {
            self.warned = Some(now);
        }
        due
    }
}

impl Session {
    /// Handle one client message; the reply, if any, and whether to close.
    async fn handle(&mut self, raw: &str) -> (Option<Value>, bool) {
        let msg: ClientMsg = match serde_json::from_str(raw) {
            Ok(m) => m,
            Err(e) => {
                return (
                    Some(
                        json!({"type": "error", "of": null, "error": format!("bad message: {e}")}),
                    ),
                    false,
                );
            }
        };
        if let ClientMsg::Auth { token } = &msg {
            return match self.state.access.verify_token(self.peer, Some(token)) {
                Err(TokenRefusal::Wrong) => (
                    Some(json!({"type": "error", "of": "auth", "error": "wrong operator token"})),
                    true,
                ),
                Err(TokenRefusal::Throttled(wait)) => (
                    Some(json!({"type": "error", "of": "auth",
                        "error": "too many wrong operator tokens from this address",
                        "retry_after_s": crate::http::error::retry_after_s(wait)})),
                    true,
                ),
                Ok(()) => {
                    self.authed = true;
                    (Some(json!({"type": "ack", "of": "auth"})), false)
                }
            };
        }
        if let ClientMsg::Ping { id } = msg {
            // Anyone may measure the round trip; it commands nothing. The
            // pong queues behind this client's telemetry, as a reply would.
            return (Some(json!({"type": "pong", "id": id})), false);
        }
        if let ClientMsg::Estop = msg {
            // Anyone may stop.
            self.state.estop();
            return (
                Some(json!({"type": "ack", "of": "estop", "estop": true})),
                false,
            );
        }
        if let ClientMsg::Hand { .. } = msg {
            let now = std::time::Instant::now();
            if !self.hand_rate.take(now) {
                self.state
                    .metrics
                    .ws_hand_dropped
                    .fetch_add(1, Ordering::Relaxed);
                let say = self.hand_rate.warn(now).then(|| {
                    json!({"type": "error", "of": "hand", "error": format!(
                        "too many hand messages: at most {HAND_RATE_HZ} per second; the rest are dropped")})
                });
                return (say, false);
            }
        }
        let of = match &msg {
            ClientMsg::Reset => "reset",
            ClientMsg::SetGains { .. } => "set_gains",
            ClientMsg::SetMode { .. } => "set_mode",
            ClientMsg::Hand { .. } => "hand",
            ClientMsg::Lease { .. } => "lease",
            ClientMsg::Auth { .. } | ClientMsg::Estop | ClientMsg::Ping { .. } => "",
        };
        if !self.authed {
            return (
                Some(json!({"type": "error", "of": of,
                    "error": "not authorised: send {\"type\":\"auth\",\"token\":...} first"})),
                false,
            );
        }
        let s = &self.state;
        let reply = match msg {
            ClientMsg::Reset => s
                .reset(&self.me)
                .await
                .map(|()| json!({"type": "ack", "of": of, "estop": false})),
            ClientMsg::SetGains { gains } => s
                .set_gains(&self.me, &gains)
                .await
                .map(|g| json!({"type": "ack", "of": of, "gains": s.gains_json(&g)})),
            ClientMsg::SetMode { mode } => s
                .set_mode(&self.me, &mode)
                .await
                .map(|m| json!({"type": "ack", "of": of, "mode": m})),
            // Hand targets stream at the input rate: no ack unless refused.
            ClientMsg::Hand { target, grip } => match s.hand(&self.me, HandTarget { target, grip })
            {
                Ok(()) => return (None, false),
                Err(e) => Err(e),
            },
            ClientMsg::Lease {
                action: LeaseAction::Acquire,
            } => s
                .acquire(&self.me)
                .map(|()| json!({"type": "ack", "of": of, "lease": {"held": true, "yours": true}})),
            ClientMsg::Lease {
                action: LeaseAction::Release,
            } => {
                s.release(&self.me);
                Ok(json!({"type": "ack", "of": of, "lease": {"yours": false}}))
            }
            ClientMsg::Auth { .. } | ClientMsg::Estop | ClientMsg::Ping { .. } => {
                return (None, false);
            }
        };
        (Some(reply.unwrap_or_else(|e| op_error(of, &e))), false)
    }
}

async fn client(socket: WebSocket, state: AppState, authed: bool, peer: Option<std::net::IpAddr>) {
    let id = state.clients.next_id();
    let me = Holder::Ws(id);
    let metrics = state.metrics.clone();
    metrics.ws_clients.fetch_add(1, Ordering::Relaxed);
    tracing::debug!(client = id, "websocket client connected");

    let (mut sink, mut stream) = socket.split();
    let mut frames = state.outgoing.subscribe();
    // This client's own bounded queue: when its socket does not drain, new
    // frames are dropped here (and counted) instead of piling up anywhere.
    let (out_tx, mut out_rx) = mpsc::channel::<Message>(state.clients.ws_buffer_frames);

    let forwarding = async {
        loop {
            let msg = match frames.recv().await {
                Ok(Outgoing::Telemetry {
                    holder,
                    yours,
                    others,
                }) => {
                    let mine = holder.as_ref() == Some(&me);
                    Message::Text(if mine { yours } else { others })
                }
                Ok(Outgoing::Event(e)) => Message::Text(e),
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    metrics.ws_frames_dropped.fetch_add(n, Ordering::Relaxed);
                    continue;
                }
                Err(broadcast::error::RecvError::Closed) => break,
            };
            match out_tx.try_send(msg) {
                Ok(()) => {}
                Err(mpsc::error::TrySendError::Full(_)) => {
                    metrics.ws_frames_dropped.fetch_add(1, Ordering::Relaxed);
                }
                Err(mpsc::error::TrySendError::Closed(_)) => break,
            }
        }
    };

    let writing = async {
        while let Some(msg) = out_rx.recv().await {
            let close = matches!(msg, Message::Close(_));
            match tokio::time::timeout(SEND_TIMEOUT, sink.send(msg)).await {
                Ok(Ok(())) if !close => {
                    metrics.ws_frames_sent.fetch_add(1, Ordering::Relaxed);
                }
                Ok(Ok(())) => break,
                Ok(Err(_)) => break,
                Err(_) => {
                    tracing::info!(
                        client = id,
                        "websocket client accepted nothing for {SEND_TIMEOUT:?}; dropped"
                    );
                    break;
                }
            }
        }
    };

    let receiving = async {
        let mut session = Session {
            state: state.clone(),
            me: me.clone(),
            authed,
            peer,
            hand_rate: Bucket::new(std::time::Instant::now()),
        };
        while let Some(read) = stream.next().await {
            let msg = match read {
                Ok(msg) => msg,
                Err(e) => {
                    // Say why before the TCP connection goes, as RFC 6455 asks.
                    let (code, reason) = close_code(&e);
                    tracing::debug!(client = id, error = %e, code, "websocket protocol error");
                    let _ = out_tx.try_send(Message::Close(Some(CloseFrame {
                        code,
                        reason: Utf8Bytes::from_static(reason),
                    })));
                    tokio::time::sleep(CLOSE_GRACE).await;
                    break;
                }
            };
            let (reply, close) = match msg {
                Message::Text(t) => session.handle(t.as_str()).await,
                Message::Binary(_) => (
                    Some(
                        json!({"type": "error", "of": null, "error": "binary messages are not understood; send JSON text"}),
                    ),
                    false,
                ),
                Message::Close(_) => break,
                Message::Ping(_) | Message::Pong(_) => (None, false),
            };
            if let Some(r) = reply {
                // A client that does not read loses replies like frames.
                let _ = out_tx.try_send(text(r));
            }
            if close {
                let _ = out_tx.try_send(Message::Close(Some(CloseFrame {
                    code: 1008,
                    reason: Utf8Bytes::from_static("wrong operator token"),
                })));
                // Let the writer flush the reply and the close frame.
                tokio::time::sleep(CLOSE_GRACE).await;
                break;
            }
        }
    };

    tokio::select! {
        () = forwarding => {}
        () = writing => {}
        () = receiving => {}
    }
    // A browser that went away cannot let go of the simulated handle itself.
    state.hand_dead_man(Some(&me), std::time::Instant::now());
    state.release(&me);
    metrics.ws_clients.fetch_sub(1, Ordering::Relaxed);
    tracing::debug!(client = id, "websocket client gone");
}

#[cfg(test)]
mod tests {
    use std::time::{Duration, Instant};

    use super::*;

    #[test]
    fn the_hand_bucket_allows_a_burst_then_the_rate_and_warns_once_a_second() {
        let t0 = Instant::now();
        let mut b = Bucket::new(t0);
        let burst = (0..100).filter(|_| b.take(t0)).count();
        assert_eq!(burst as f64, HAND_BURST);
        // One second later: the rate's worth more (capped at the burst).
        let t1 = t0 + Duration::from_secs(1);
        let more = (0..100).filter(|_| b.take(t1)).count();
        assert_eq!(more as f64, HAND_RATE_HZ.min(HAND_BURST));
        // At the page's 30 Hz nothing is ever dropped.
        let mut b = Bucket::new(t0);
        assert!((1..=300).all(|i| b.take(t0 + Duration::from_millis(33 * i))));
        assert!(b.warn(t1));
        assert!(!b.warn(t1 + Duration::from_millis(500)));
        assert!(b.warn(t1 + Duration::from_secs(1)));
        // A clock that goes back adds nothing.
        let mut b = Bucket::new(t1);
        let n = (0..100).filter(|_| b.take(t0)).count();
        assert_eq!(n as f64, HAND_BURST);
    }
}
