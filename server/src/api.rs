//! The HTTP API (`shared/spec/api.md`, `docs/telemetry.md`) as
//! `fn app(state) -> Router`, so tests drive it with `oneshot`.
//!
//! Every refusal is `{"error": ...}` with a 4xx code: malformed JSON 400,
//! unknown field or bad value 422 (naming the field, nothing changed), body
//! over 16 KiB 413, missing or wrong token 401, lease held by another 409.

use std::time::Instant;

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, FromRequest, FromRequestParts, Request, State};
use axum::http::request::Parts;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde_json::{Value, json};

use crate::lease::Holder;
use crate::patch::FieldError;
use crate::state::{AppState, OpError};
use crate::telemetry::frame_value;

/// Largest request body accepted, bytes.
pub const BODY_LIMIT: usize = 16 * 1024;

/// A refusal, rendered as `{"error": ...}`.
#[derive(Debug)]
pub enum ApiError {
    /// 400: the body is not JSON.
    BadJson(String),
    /// 413: the body is over [`BODY_LIMIT`].
    TooLarge,
    /// 401: missing or wrong token.
    Unauthorized,
    /// 403: refused origin.
    Forbidden(String),
    /// 404.
    NotFound(String),
    /// 405.
    MethodNotAllowed,
    /// 422: per-field reasons.
    Fields(Vec<FieldError>),
    /// An operation refused.
    Op(OpError),
}

impl From<OpError> for ApiError {
    fn from(e: OpError) -> Self {
        match e {
            OpError::Fields(f) => ApiError::Fields(f),
            other => ApiError::Op(other),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let (status, body) = match self {
            ApiError::BadJson(why) => (
                StatusCode::BAD_REQUEST,
                json!({"error": format!("malformed JSON: {why}")}),
            ),
            ApiError::TooLarge => (
                StatusCode::PAYLOAD_TOO_LARGE,
                json!({"error": format!("request body over the {BODY_LIMIT}-byte limit")}),
            ),
            ApiError::Unauthorized => (
                StatusCode::UNAUTHORIZED,
                json!({"error": "missing or wrong operator token: send Authorization: Bearer <token>"}),
            ),
            ApiError::Forbidden(why) => (StatusCode::FORBIDDEN, json!({"error": why})),
            ApiError::NotFound(what) => (StatusCode::NOT_FOUND, json!({"error": what})),
            ApiError::MethodNotAllowed => (
                StatusCode::METHOD_NOT_ALLOWED,
                json!({"error": "method not allowed on this path"}),
            ),
            ApiError::Fields(errors) => fields_body(&errors),
            ApiError::Op(OpError::Fields(errors)) => fields_body(&errors),
            ApiError::Op(OpError::Lease(busy)) => (
                StatusCode::CONFLICT,
                json!({"error": busy.to_string(), "lease": {"holder": busy.holder, "expires_in_s": busy.expires_in_s}}),
            ),
            ApiError::Op(OpError::Refused(why)) => (
                StatusCode::CONFLICT,
                json!({"error": format!("reset refused: {why}"), "reason": why}),
            ),
            ApiError::Op(OpError::Unavailable(why)) => {
                (StatusCode::SERVICE_UNAVAILABLE, json!({"error": why}))
            }
            ApiError::Op(OpError::NotHere(why)) => (StatusCode::NOT_FOUND, json!({"error": why})),
        };
        (status, Json(body)).into_response()
    }
}

fn fields_body(errors: &[FieldError]) -> (StatusCode, Value) {
    let first = errors.first();
    (
        StatusCode::UNPROCESSABLE_ENTITY,
        json!({
            "error": errors.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("; "),
            "field": first.map(|e| e.field.as_str()),
            "errors": errors,
        }),
    )
}

/// A JSON body, with axum's rejections mapped to our codes (400, 413).
pub struct JsonBody(pub Value);

impl<S: Send + Sync> FromRequest<S> for JsonBody {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        let bytes = Bytes::from_request(req, state)
            .await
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

/// Whether `headers` carry the operator token (always true without one).
pub fn token_ok(state: &AppState, headers: &HeaderMap) -> bool {
    let Some(token) = &state.token else {
        return true;
    };
    headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .is_some_and(|given| constant_time_eq(given.trim().as_bytes(), token.as_bytes()))
}

/// Compare without leaking where the first difference is.
pub fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// An authorised REST operator (token checked), named by `X-Operator`.
pub struct Operator(pub Holder);

impl FromRequestParts<AppState> for Operator {
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut Parts,
        state: &AppState,
    ) -> Result<Self, Self::Rejection> {
        if !token_ok(state, &parts.headers) {
            state
                .metrics
                .http_client_errors
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            return Err(ApiError::Unauthorized);
        }
        Ok(Operator(rest_holder(&parts.headers)))
    }
}

fn rest_holder(headers: &HeaderMap) -> Holder {
    let name = headers
        .get("x-operator")
        .and_then(|v| v.to_str().ok())
        .map(|s| s.trim())
        .filter(|s| !s.is_empty() && s.len() <= 64)
        .unwrap_or("rest");
    Holder::Rest(name.to_string())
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
        .route("/api/{*rest}", axum::routing::any(api_not_found))
        .route("/metrics", get(metrics))
        .route("/ws", get(crate::ws::upgrade));
    // The simulator's test hooks exist only in a build with it.
    #[cfg(feature = "sim")]
    let api = api
        .route("/api/sim/vehicle/kill", post(kill_vehicle))
        .route("/api/sim/panic", post(sim_panic));
    let api = api.method_not_allowed_fallback(|| async { ApiError::MethodNotAllowed });
    api.fallback(crate::web::serve)
        .layer(DefaultBodyLimit::max(BODY_LIMIT))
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
        "estop": crate::control::estopped(&snap.out),
    }))
}

async fn get_state(State(s): State<AppState>, headers: HeaderMap) -> Json<Value> {
    let who = rest_holder(&headers);
    let settings = *s.settings.lock().await;
    let snap = s.snapshot.load_full();
    Json(json!({
        "estop": crate::control::estopped(&snap.out),
        "state": snap.out.state,
        "reason": snap.out.reason.to_string(),
        "mode": settings.mode,
        "gains": s.gains_json(&settings.gains),
        "lease": s.lease.view(Some(&who), Instant::now()),
        "sim_human": s.sim.as_ref().map(|sim| sim.human().as_str()),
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
    let figures = crate::metrics::LinkFigures {
        arm_up: snap.arm.up,
        arm_frames: snap.arm.frames,
        arm_errors: snap.arm.errors,
        vehicle_up: snap.vehicle.up,
        vehicle_frames: snap.vehicle.frames,
        vehicle_errors: snap.vehicle.errors,
        vehicle_dropped: snap.vehicle.dropped,
        estop: crate::control::estopped(&snap.out),
        state: snap.out.state as u8,
    };
    drop(snap);
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        s.metrics.render(&figures),
    )
}
