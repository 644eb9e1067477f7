//! The HTTP API (`shared/spec/api.md`, `docs/telemetry.md`) as
//! `fn app(state) -> Router`, so tests drive it with `oneshot`.
//!
//! Every refusal is `{"error": ...}` with a 4xx code: malformed JSON 400,
//! unknown field or bad value 422 (naming the field, nothing changed), body
//! over 16 KiB 413, body too slow 408, missing or wrong token 401, lease held
//! by another 409; and from [`crate::http::auth::guard`] in front of every route:
//! foreign `Host` 421, foreign `Origin` 403, state change not declared JSON
//! 415, a method other than GET/HEAD on a static path 405.

use std::time::Instant;

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, FromRequest, Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::IntoResponse;
use axum::routing::{get, post};
use axum::{Json, Router};
use serde_json::{Value, json};

use crate::http::auth::{Operator, rest_holder};
pub use crate::http::error::{ApiError, BODY_LIMIT};
use crate::http::state::AppState;
use crate::http::telemetry::frame_value;

/// A JSON body, with axum's rejections mapped to our codes (400, 413).
pub struct JsonBody(pub Value);

impl<S: Send + Sync> FromRequest<S> for JsonBody {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        // A client that declares a small body and then trickles it is cut
        // off, so it cannot hold a connection (and a task) for ever.
        let read = tokio::time::timeout(crate::http::BODY_TIMEOUT, Bytes::from_request(req, state));
        let bytes =
            read.await
                .map_err(|_| ApiError::BodyTimeout)?
                .map_err(|e: BytesRejection| {
                    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
                        ApiError::TooLarge
                    } else {
                        ApiError::BadJson(e.body_text())
                    }
                })?;
        if bytes.len() > BODY_LIMIT {
            return Err(ApiError::TooLarge);
        }
        serde_json::from_slice(&bytes)
            .map(JsonBody)
            .map_err(|e| ApiError::BadJson(e.to_string()))
    }
}

/// The whole HTTP surface.
pub fn app(state: AppState) -> Router {
    let api = Router::new()
        .route("/api/health", get(health))
        .route("/api/state", get(get_state))
        .route("/api/estop", post(estop))
        .route("/api/estop/reset", post(reset))
        .route("/api/mode", get(get_mode).put(put_mode))
        .route("/api/gains", get(get_gains).put(put_gains))
        .route(
            "/api/lease",
            get(get_lease).post(take_lease).delete(drop_lease),
        )
        .route("/api/scene", get(scene))
        .route("/api/record", get(get_record).post(post_record))
        .route("/api/whatif", post(post_whatif))
        .route("/api/{*rest}", axum::routing::any(api_not_found))
        .route("/metrics", get(metrics))
        .route("/api/video", get(crate::http::video::get_status))
        .route("/ws", get(crate::http::ws::upgrade))
        .route("/ws/video", get(crate::http::video::upgrade));
    // The simulator's test hooks exist only in a build with it.
    #[cfg(feature = "sim")]
    let api = api
        .route("/api/sim/vehicle/kill", post(kill_vehicle))
        .route("/api/sim/panic", post(sim_panic));
    let api = api.method_not_allowed_fallback(|| async { ApiError::MethodNotAllowed });
    api.fallback(crate::http::web::serve)
        .layer(DefaultBodyLimit::max(BODY_LIMIT))
        .layer(axum::middleware::from_fn_with_state(
            state.access.clone(),
            crate::http::auth::guard,
        ))
        .with_state(state)
}

async fn api_not_found() -> ApiError {
    ApiError::NotFound("no such API route".into())
}

async fn health(State(s): State<AppState>) -> Json<Value> {
    let snap = s.snapshot.load();
    let up = |b: bool| if b { "up" } else { "down" };
    let ok = snap.arm.up && snap.vehicle.up;
    let hz = if snap.stats.hz > 0.0 {
        snap.stats.hz
    } else {
        s.rate_hz
    };
    Json(json!({
        "status": if ok { "ok" } else { "degraded" },
        "arm_link": up(snap.arm.up),
        "vehicle_link": up(snap.vehicle.up),
        "loop_hz": hz,
        "state": snap.out.state,
        "estop": crate::core::control::estop_latched(&snap, &s.flags),
        "estop_udp": s.estop_udp.get().map(|a| a.to_string()),
    }))
}

async fn get_state(State(s): State<AppState>, headers: HeaderMap) -> Json<Value> {
    let who = rest_holder(&headers);
    let settings = *s.settings.lock().await;
    let snap = s.snapshot.load_full();
    Json(json!({
        "estop": crate::core::control::estop_latched(&snap, &s.flags),
        "state": snap.out.state,
        "reason": snap.out.reason.to_string(),
        "mode": settings.mode,
        "gains": s.gains_json(&settings.gains),
        "lease": s.lease.view(Some(&who), Instant::now()),
        // No simulated hand holds anything when the dashboard is the handle.
        "sim_human": s.sim.as_ref()
            .filter(|_| s.input == crate::config::InputDevice::Arm)
            .map(|sim| sim.human().as_str()),
        "input": s.input.as_str(),
        "telemetry": frame_value(&s, Some(&who)),
    }))
}

/// Anyone may stop: no token, no lease.
async fn estop(State(s): State<AppState>) -> Json<Value> {
    s.estop();
    Json(json!({"estop": true}))
}

async fn reset(
    State(s): State<AppState>,
    Operator(who): Operator,
) -> Result<Json<Value>, ApiError> {
    s.reset(&who).await?;
    Ok(Json(json!({"estop": false})))
}

async fn get_mode(State(s): State<AppState>) -> Json<Value> {
    Json(json!(s.settings.lock().await.mode))
}

async fn put_mode(
    State(s): State<AppState>,
    Operator(who): Operator,
    JsonBody(patch): JsonBody,
) -> Result<Json<Value>, ApiError> {
    let mode = s.set_mode(&who, &patch).await?;
    Ok(Json(json!(mode)))
}

async fn get_gains(State(s): State<AppState>) -> Json<Value> {
    let g = s.settings.lock().await.gains;
    Json(s.gains_json(&g))
}

async fn put_gains(
    State(s): State<AppState>,
    Operator(who): Operator,
    JsonBody(patch): JsonBody,
) -> Result<Json<Value>, ApiError> {
    let g = s.set_gains(&who, &patch).await?;
    Ok(Json(s.gains_json(&g)))
}

async fn get_lease(State(s): State<AppState>, headers: HeaderMap) -> Json<Value> {
    Json(json!(
        s.lease.view(Some(&rest_holder(&headers)), Instant::now())
    ))
}

async fn take_lease(
    State(s): State<AppState>,
    Operator(who): Operator,
) -> Result<Json<Value>, ApiError> {
    s.acquire(&who)?;
    Ok(Json(json!(s.lease.view(Some(&who), Instant::now()))))
}

async fn drop_lease(State(s): State<AppState>, Operator(who): Operator) -> Json<Value> {
    s.release(&who);
    Json(json!(s.lease.view(Some(&who), Instant::now())))
}

/// Predict candidate gains (`{"gains": {...partial...}}`): the operator's
/// token (it costs CPU), no lease (it changes nothing); 503 with
/// `Retry-After` when the worker's queue is full.
async fn post_whatif(
    State(s): State<AppState>,
    Operator(_): Operator,
    JsonBody(body): JsonBody,
) -> Result<Json<Value>, ApiError> {
    let field = |name: &str, reason: &str| {
        ApiError::Op(crate::http::error::OpError::Fields(vec![
            control_core::GainError {
                field: name.into(),
                reason: reason.into(),
            },
        ]))
    };
    let obj = body
        .as_object()
        .ok_or_else(|| field("gains", "the body must be {\"gains\": {...}}"))?;
    if let Some(k) = obj.keys().find(|k| *k != "gains") {
        return Err(field(k, "unknown field"));
    }
    let patch = obj
        .get("gains")
        .filter(|g| g.is_object())
        .ok_or_else(|| field("gains", "must be a (partial) gain object"))?;
    Ok(Json(s.whatif(patch).await?))
}

async fn get_record(State(s): State<AppState>) -> Json<Value> {
    Json(json!(s.record.view()))
}

/// Start or stop recording (`{"on": true|false}`); the operator's token, no lease (it drives nothing).
async fn post_record(
    State(s): State<AppState>,
    Operator(who): Operator,
    JsonBody(body): JsonBody,
) -> Result<Json<Value>, ApiError> {
    let field = |reason: &str| {
        ApiError::Op(crate::http::error::OpError::Fields(vec![
            control_core::GainError {
                field: "on".into(),
                reason: reason.into(),
            },
        ]))
    };
    let obj = body
        .as_object()
        .ok_or_else(|| field("the body must be {\"on\": true|false}"))?;
    if let Some(k) = obj.keys().find(|k| *k != "on") {
        return Err(ApiError::Op(crate::http::error::OpError::Fields(vec![
            control_core::GainError {
                field: k.clone(),
                reason: "unknown field".into(),
            },
        ])));
    }
    let on = obj
        .get("on")
        .and_then(Value::as_bool)
        .ok_or_else(|| field("must be true or false"))?;
    s.record.request(on);
    tracing::info!(%who, on, "recording requested");
    // The writer acts within 100 ms; answer with what it did.
    let until = Instant::now() + std::time::Duration::from_secs(2);
    // `on` in the view is whether a file is open: after a stop, once it is closed.
    while s.record.view().on != on && s.record.view().warning.is_none() && Instant::now() < until {
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    Ok(Json(json!(s.record.view())))
}

async fn scene(State(s): State<AppState>) -> Result<Json<Value>, ApiError> {
    s.sim
        .as_ref()
        .map(|sim| Json(sim.scene().clone()))
        .ok_or_else(|| ApiError::NotFound("no scene: the gateway is not simulated".into()))
}

/// Test hook (`--sim` only): silence the simulated car's UDP endpoint.
#[cfg(feature = "sim")]
async fn kill_vehicle(
    State(s): State<AppState>,
    Operator(_): Operator,
) -> Result<Json<Value>, ApiError> {
    let sim = s
        .sim
        .as_ref()
        .ok_or_else(|| ApiError::NotFound("only in --sim".into()))?;
    sim.kill_vehicle();
    tracing::warn!("simulated car endpoint killed on request");
    Ok(Json(json!({"vehicle_endpoint": "killed"})))
}

/// Test hook (`--sim` only): a panic on another thread, to show the panic
/// hook zeroing the car and the arm and ending the process.
#[cfg(feature = "sim")]
async fn sim_panic(
    State(s): State<AppState>,
    Operator(_): Operator,
) -> Result<Json<Value>, ApiError> {
    if s.sim.is_none() {
        return Err(ApiError::NotFound("only in --sim".into()));
    }
    let _ = std::thread::Builder::new()
        .name("sim-panic".into())
        .spawn(|| {
            std::thread::sleep(std::time::Duration::from_millis(50));
            panic!("panic requested through POST /api/sim/panic");
        });
    Ok(Json(json!({"panic": "in 50 ms"})))
}

async fn metrics(State(s): State<AppState>) -> impl IntoResponse {
    let snap = s.snapshot.load_full();
    let figures = crate::core::metrics::LinkFigures {
        arm: snap.arm,
        vehicle: snap.vehicle,
        estop: crate::core::control::estop_latched(&snap, &s.flags),
        state: snap.out.state as u8,
    };
    drop(snap);
    let mut text = s.metrics.render(&figures);
    s.video.render_metrics(&mut text);
    s.whatif.render_metrics(&mut text);
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        text,
    )
}
