//! Who may do what: the operator token and the browser `Origin` check.

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use axum::http::{HeaderMap, header};

use crate::error::ApiError;
use crate::lease::Holder;
use crate::state::AppState;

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

/// Whether `given` is the operator token (always true without one).
pub fn token_matches(state: &AppState, given: &str) -> bool {
    state
        .token
        .as_ref()
        .is_none_or(|t| constant_time_eq(t.as_bytes(), given.as_bytes()))
}

/// Compare without leaking where the first difference is.
pub fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Refuse a browser request from another web page: an `Origin` that is
/// neither `http(s)://<Host>` nor listed in `server.allowed_origins`. No
/// `Origin` at all is not a browser (curl, scripts): nothing to forge.
pub fn origin_allowed(state: &AppState, headers: &HeaderMap) -> Result<(), String> {
    let Some(origin) = headers.get(header::ORIGIN) else {
        return Ok(());
    };
    let origin = origin
        .to_str()
        .map_err(|_| "unreadable Origin header".to_string())?;
    let host = headers
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .unwrap_or("");
    let own = [format!("http://{host}"), format!("https://{host}")];
    if own.iter().any(|o| o == origin) || state.allowed_origins.iter().any(|o| o == origin) {
        Ok(())
    } else {
        Err(format!(
            "origin {origin} may not command this gateway (allowed: its own origin and server.allowed_origins)"
        ))
    }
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

/// The REST caller's lease identity: `X-Operator` (default `rest`).
pub fn rest_holder(headers: &HeaderMap) -> Holder {
    let name = headers
        .get("x-operator")
        .and_then(|v| v.to_str().ok())
        .map(|s| s.trim())
        .filter(|s| !s.is_empty() && s.len() <= 64)
        .unwrap_or("rest");
    Holder::Rest(name.to_string())
}
