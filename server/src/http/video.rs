//! `/ws/video` and `/api/video`: each viewer's task over the core's
//! [`VideoHub`] (the credit scheme is drawn in `crate::core::video`).

use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::Json;
use axum::body::Bytes;
use axum::extract::ws::{CloseFrame, Message, Utf8Bytes, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::response::{IntoResponse, Response};
use futures_util::{SinkExt, StreamExt};
use serde::Deserialize;
use serde_json::{Value, json};

use crate::core::video::{
    ACK_TIMEOUT, CAMERA_TIMEOUT, DEFAULT_WINDOW, MAX_WINDOW, VideoHub, ViewerFigures, ViewerSlot,
    encode, unix_us_now,
};
use crate::http::admission::{Admission, Credential};
use crate::http::error::{ApiError, OpError};
use crate::http::state::Viewers;
use crate::http::ws::text;

/// Largest message accepted from a viewer, bytes.
const MESSAGE_LIMIT: usize = 1024;
/// A viewer whose socket accepts nothing for this long is dropped.
const SEND_TIMEOUT: Duration = Duration::from_secs(10);

/// `?token=` (read by [`Admission`]) and `?window=` on the upgrade.
#[derive(Deserialize)]
pub struct VideoQuery {
    #[expect(dead_code, reason = "read by `Admission`, from the same query")]
    token: Option<String>,
    window: Option<u32>,
}

/// The `/ws/video` upgrade: the Origin, Host and token rules of `/ws`
/// (viewing, like telemetry, needs no token; a wrong one is refused).
pub async fn upgrade(
    State(viewers): State<Viewers>,
    Query(q): Query<VideoQuery>,
    ws: WebSocketUpgrade,
    admitted: Admission,
) -> Response {
    let window = q.window.unwrap_or(DEFAULT_WINDOW);
    if !(1..=MAX_WINDOW).contains(&window) {
        return ApiError::BadRequest(format!("window must be within [1, {MAX_WINDOW}] frames"))
            .into_response();
    }
    // With the operator token a viewer always gets a slot (the oldest
    // token-less viewer makes room); without one, at the cap it is refused.
    let operator = admitted.credential == Credential::Verified;
    let id = viewers.clients.next_id();
    let Some(slot) = viewers
        .hub
        .admit(id, operator, viewers.clients.max_video_viewers)
    else {
        return ApiError::Op(OpError::Unavailable(
            "too many video viewers; try again later",
        ))
        .into_response();
    };
    ws.max_message_size(MESSAGE_LIMIT)
        .max_frame_size(MESSAGE_LIMIT)
        .on_upgrade(move |socket| viewer(socket, viewers.hub, window, slot))
}

#[derive(Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
enum ViewerMsg {
    /// The browser displayed a frame: one more may come.
    /// (Its `seq` is the client's bookkeeping; credit is counted, not matched.)
    Shown,
    /// From now on allow this many frames unacknowledged (1 to [`MAX_WINDOW`]).
    Window { frames: u32 },
}

/// Per-viewer counters and their one-second rates.
#[derive(Default)]
struct Tally {
    figures: ViewerFigures,
    mark: (u64, u64),
}

impl Tally {
    fn second(&mut self) {
        let f = &mut self.figures;
        f.fps = (f.frames - self.mark.0) as f64;
        f.bytes_per_s = (f.bytes - self.mark.1) as f64;
        self.mark = (f.frames, f.bytes);
    }
}

async fn viewer(socket: WebSocket, hub: Arc<VideoHub>, mut window: u32, slot: ViewerSlot) {
    let id = slot.id();
    hub.viewer_joined(id);
    tracing::debug!(viewer = id, "video viewer connected");
    let (mut sink, mut stream) = socket.split();
    let mut newest = hub.subscribe();
    // The frame already there goes out at once.
    newest.mark_changed();
    let mut credit = window;
    // Since when the oldest frame in flight has waited for its "shown".
    let mut unacked_since: Option<Instant> = None;
    let mut last_seq: Option<u64> = None;
    let mut tally = Tally::default();
    let mut every_second = tokio::time::interval(Duration::from_secs(1));
    every_second.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);

    loop {
        let msg = tokio::select! {
            changed = newest.changed(), if credit > 0 => {
                if changed.is_err() {
                    break;
                }
                let Some(p) = newest.borrow_and_update().clone() else { continue };
                // A camera that went silent long ago left its last frame in the
                // slot: a viewer joining now is told "no camera", not shown it.
                let age_us = unix_us_now().saturating_sub(p.frame.received_unix_ns / 1000);
                if age_us > CAMERA_TIMEOUT.as_micros() as u64 {
                    continue;
                }
                let skipped = last_seq.map_or(0, |s| p.seq.saturating_sub(s + 1));
                last_seq = Some(p.seq);
                credit -= 1;
                unacked_since.get_or_insert_with(Instant::now);
                let bytes = encode(&p, u32::try_from(skipped).unwrap_or(u32::MAX), unix_us_now());
                let f = &mut tally.figures;
                f.frames += 1;
                f.bytes += bytes.len() as u64;
                f.skipped += skipped;
                hub.count_sent(bytes.len() as u64, skipped);
                Message::Binary(Bytes::from(bytes))
            }
            read = stream.next() => match read {
                Some(Ok(Message::Text(t))) => match serde_json::from_str::<ViewerMsg>(t.as_str()) {
                    Ok(ViewerMsg::Shown) => {
                        credit = (credit + 1).min(window);
                        unacked_since = (credit < window).then(Instant::now);
                        continue;
                    }
                    Ok(ViewerMsg::Window { frames }) if (1..=MAX_WINDOW).contains(&frames) => {
                        let in_flight = window - credit;
                        window = frames;
                        credit = window.saturating_sub(in_flight);
                        continue;
                    }
                    Ok(ViewerMsg::Window { frames }) => text(json!({"type": "error",
                        "error": format!("window {frames}: must be within [1, {MAX_WINDOW}] frames")})),
                    Err(e) => text(json!({"type": "error", "error": format!("bad message: {e}; send {{\"type\":\"shown\"}} after displaying a frame")})),
                },
                Some(Ok(Message::Binary(_))) => text(json!({"type": "error", "error": "binary messages are not understood"})),
                Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
                Some(Ok(Message::Close(_))) | None => break,
                Some(Err(e)) => {
                    tracing::debug!(viewer = id, error = %e, "video viewer protocol error");
                    let _ = sink.send(Message::Close(Some(CloseFrame {
                        code: 1009,
                        reason: Utf8Bytes::from_static("messages to /ws/video are small JSON"),
                    }))).await;
                    break;
                }
            },
            () = slot.evicted() => {
                tracing::info!(viewer = id, "video viewer closed to make room for the operator's");
                let _ = sink.send(Message::Close(Some(CloseFrame {
                    code: 1008,
                    reason: Utf8Bytes::from_static("slot taken by a viewer with the operator token"),
                }))).await;
                break;
            }
            _ = every_second.tick() => {
                if unacked_since.is_some_and(|t| t.elapsed() >= ACK_TIMEOUT) {
                    tracing::info!(viewer = id, "video viewer acknowledged no frame for {ACK_TIMEOUT:?}; closed");
                    hub.count_ack_timeout();
                    let _ = tokio::time::timeout(Duration::from_millis(100), sink.send(Message::Close(Some(CloseFrame {
                        code: 1008,
                        reason: Utf8Bytes::from_static("no frame acknowledged for 5 s"),
                    })))).await;
                    break;
                }
                tally.second();
                hub.viewer_figures(id, &tally.figures);
                let mut s = hub.status(false);
                s["type"] = json!("status");
                text(s)
            }
        };
        match tokio::time::timeout(SEND_TIMEOUT, sink.send(msg)).await {
            Ok(Ok(())) => {}
            Ok(Err(_)) => break,
            Err(_) => {
                tracing::info!(
                    viewer = id,
                    "video viewer accepted nothing for {SEND_TIMEOUT:?}; dropped"
                );
                break;
            }
        }
    }
    hub.viewer_left(id);
    drop(slot);
    tracing::debug!(viewer = id, "video viewer gone");
}

/// `GET /api/video`.
pub async fn get_status(State(viewers): State<Viewers>) -> Json<Value> {
    Json(viewers.hub.status(true))
}
