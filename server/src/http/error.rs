//! Refusals: [`ApiError`] (an HTTP request was refused), with the one
//! mapping of the core's [`OpError`] (an operation the REST and WebSocket
//! sides share was refused) to a status and a JSON body, used by both sides.

use axum::Json;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use control_core::GainError;
use serde_json::{Value, json};

pub use crate::core::ops::OpError;

/// Largest request body accepted, bytes.
pub const BODY_LIMIT: usize = 16 * 1024;

/// The status and `{"error": ...}` body of a refused operation: REST sends
/// both, the WebSocket sends the body tagged `{"type":"error","of":...}`.
pub fn op_error(e: &OpError) -> (StatusCode, Value) {
    match e {
        OpError::Fields(errors) => fields_body(errors),
        OpError::Lease(busy) => (
            StatusCode::CONFLICT,
            json!({"error": busy.to_string(), "lease": {"holder": busy.holder, "expires_in_s": busy.expires_in_s}}),
        ),
        OpError::Refused(why) => (
            StatusCode::CONFLICT,
            json!({"error": format!("reset refused: {why}"), "reason": why}),
        ),
        OpError::Unavailable(why) => (StatusCode::SERVICE_UNAVAILABLE, json!({"error": why})),
        OpError::Busy { why, retry_after_s } => (
            StatusCode::SERVICE_UNAVAILABLE,
            json!({"error": why, "retry_after_s": retry_after_s}),
        ),
        OpError::NotHere(why) => (StatusCode::NOT_FOUND, json!({"error": why})),
        OpError::NotImplemented(why) => (StatusCode::NOT_IMPLEMENTED, json!({"error": why})),
    }
}

/// 422 naming every bad field, the first as `field`.
fn fields_body(errors: &[GainError]) -> (StatusCode, Value) {
    let list: Vec<Value> = errors
        .iter()
        .map(|e| json!({"field": e.field, "reason": e.reason}))
        .collect();
    (
        StatusCode::UNPROCESSABLE_ENTITY,
        json!({
            "error": errors.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("; "),
            "field": errors.first().map(|e| e.field.as_str()),
            "errors": list,
        }),
    )
}

/// An HTTP request refused, rendered as `{"error": ...}`.
#[derive(Debug)]
pub enum ApiError {
    /// 400: the body is not JSON.
    BadJson(String),
    /// 400: a query parameter out of range, explained.
    BadRequest(String),
    /// 413: the body is over [`BODY_LIMIT`].
    TooLarge,
    /// 408: the body did not arrive in time.
    BodyTimeout,
    /// 415: a state-changing request whose body is not declared JSON.
    NotJson,
    /// 401: missing or wrong token.
    Unauthorized,
    /// 403: refused origin.
    Forbidden(String),
    /// 421: a `Host` this gateway does not answer to.
    WrongHost(String),
    /// 404.
    NotFound(String),
    /// 405.
    MethodNotAllowed,
    /// 429: too many wrong tokens from this address; try again after this long.
    TooManyAttempts(std::time::Duration),
    /// An operation refused.
    Op(OpError),
}

impl From<OpError> for ApiError {
    fn from(e: OpError) -> Self {
        ApiError::Op(e)
    }
}

impl ApiError {
    /// Its status and body.
    pub fn parts(&self) -> (StatusCode, Value) {
        match self {
            ApiError::BadJson(why) => (
                StatusCode::BAD_REQUEST,
                json!({"error": format!("malformed JSON: {why}")}),
            ),
            ApiError::BadRequest(why) => (StatusCode::BAD_REQUEST, json!({"error": why})),
            ApiError::TooLarge => (
                StatusCode::PAYLOAD_TOO_LARGE,
                json!({"error": format!("request body over the {BODY_LIMIT}-byte limit")}),
            ),
            ApiError::BodyTimeout => (
                StatusCode::REQUEST_TIMEOUT,
                json!({"error": "the request body did not arrive in time"}),
            ),
            ApiError::NotJson => (
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                json!({"error": "send the request with Content-Type: application/json"}),
            ),
            ApiError::Unauthorized => (
                StatusCode::UNAUTHORIZED,
                json!({"error": "missing or wrong operator token: send Authorization: Bearer <token>"}),
            ),
            ApiError::Forbidden(why) => (StatusCode::FORBIDDEN, json!({"error": why})),
            ApiError::WrongHost(why) => (StatusCode::MISDIRECTED_REQUEST, json!({"error": why})),
            ApiError::NotFound(what) => (StatusCode::NOT_FOUND, json!({"error": what})),
            ApiError::MethodNotAllowed => (
                StatusCode::METHOD_NOT_ALLOWED,
                json!({"error": "method not allowed on this path"}),
            ),
            ApiError::TooManyAttempts(wait) => (
                StatusCode::TOO_MANY_REQUESTS,
                json!({"error": format!(
                    "too many wrong operator tokens from this address; try again in {} s",
                    retry_after_s(*wait)
                )}),
            ),
            ApiError::Op(e) => op_error(e),
        }
    }

    /// The `Retry-After` to send with it, s.
    pub fn retry_after_s(&self) -> Option<u64> {
        match self {
            ApiError::Op(OpError::Busy { retry_after_s, .. }) => Some(*retry_after_s),
            ApiError::TooManyAttempts(wait) => Some(retry_after_s(*wait)),
            _ => None,
        }
    }
}

/// Whole seconds for `Retry-After`, rounded up (at least 1).
pub fn retry_after_s(wait: std::time::Duration) -> u64 {
    wait.as_secs() + u64::from(wait.subsec_nanos() > 0).max(u64::from(wait.is_zero()))
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let (status, body) = self.parts();
        let mut response = (status, Json(body)).into_response();
        if let Some(s) = self.retry_after_s() {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from(s));
        }
        response
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_errors_name_the_first_and_list_all() {
        let e = OpError::Fields(vec![
            GainError {
                field: "kp".into(),
                reason: "too big".into(),
            },
            GainError {
                field: "kd".into(),
                reason: "not a number".into(),
            },
        ]);
        let (status, body) = op_error(&e);
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
        assert_eq!(body["field"], "kp");
        assert_eq!(body["errors"][1]["reason"], "not a number");
        assert_eq!(body["error"], "kp: too big; kd: not a number");
    }

    #[test]
    fn a_busy_worker_is_503_with_retry_after() {
        let e = ApiError::Op(OpError::Busy {
            why: "busy",
            retry_after_s: 1,
        });
        let r = e.into_response();
        assert_eq!(r.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert_eq!(
            r.headers()
                .get(header::RETRY_AFTER)
                .and_then(|v| v.to_str().ok()),
            Some("1")
        );
    }
}
