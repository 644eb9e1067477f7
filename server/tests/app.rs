//! The HTTP surface through `oneshot`: validation, auth, lease, errors.
//!
//! The control loop runs for real on the real drivers, configured for
//! hardware that is not there (a serial port that does not exist, a UDP port
//! nobody answers): both links down, which is all these paths need, since
//! they are about what the API accepts.
#![allow(clippy::unwrap_used)]

mod common;
use common::{call, gateway};

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use control_core::Drive;
use serde_json::{Value, json};
use tower::ServiceExt as _;

fn req(method: &str, uri: &str, body: &str) -> Request<Body> {
    Request::builder()
        .method(method)
        .uri(uri)
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from(body.to_string()))
        .unwrap()
}

fn with(mut r: Request<Body>, name: &'static str, value: &str) -> Request<Body> {
    r.headers_mut().insert(name, value.parse().unwrap());
    r
}

#[tokio::test]
async fn malformed_json_is_400_and_changes_nothing() {
    let g = gateway(None).await;
    let (_, before) = call(&g, req("GET", "/api/gains", "")).await;
    for body in ["{", "kp=3", "", "{\"kp\": 1e999}"] {
        let (status, v) = call(&g, req("PUT", "/api/gains", body)).await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{body:?} → {v}");
        assert!(
            v["error"].as_str().unwrap().contains("malformed JSON"),
            "{v}"
        );
    }
    let (_, after) = call(&g, req("PUT", "/api/mode", "[1,")).await;
    assert!(after["error"].is_string());
    let (_, after) = call(&g, req("GET", "/api/gains", "")).await;
    assert_eq!(before, after);
    g.stop().await;
}

#[tokio::test]
async fn bad_gain_is_422_naming_the_field_and_nothing_changes() {
    let g = gateway(None).await;
    let (_, before) = call(&g, req("GET", "/api/gains", "")).await;
    let cases = [
        (json!({"kp": -1.0}), "kp"),
        (json!({"kd": "NaN"}), "kd"),
        (json!({"kp": 20.0, "steer_max": 3.0}), "steer_max"),
        (json!({"accel": [1.0, 2.0]}), "accel"),
        (json!({"accel": [1.0, 2.0, 99.0]}), "accel[2]"),
        (
            json!({"obstacle_threshold_m": 0.0}),
            "obstacle_threshold_m[0]",
        ),
        (json!({"stiffness": 3.0}), "stiffness"),
        (json!([1, 2, 3]), ""),
    ];
    for (body, field) in cases {
        let (status, v) = call(&g, req("PUT", "/api/gains", &body.to_string())).await;
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body} → {v}");
        assert_eq!(v["field"], field, "{body} → {v}");
        assert!(v["error"].as_str().unwrap().contains(field), "{v}");
    }
    let (_, after) = call(&g, req("GET", "/api/gains", "")).await;
    assert_eq!(before, after, "a refused update changed the gains");

    // A good partial update merges and answers the whole set.
    let (status, v) = call(&g, req("PUT", "/api/gains", r#"{"kp": 42.0}"#)).await;
    assert_eq!(status, StatusCode::OK, "{v}");
    assert_eq!(v["kp"], 42.0);
    assert_eq!(v["kd"], before["kd"]);
    // ... and the loop runs with it.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(2);
    while g.shared.snapshot.load().gains.kp != 42.0 {
        assert!(
            std::time::Instant::now() < deadline,
            "loop never took the gains"
        );
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    }
    g.stop().await;
}

#[tokio::test]
async fn mode_updates_validate_by_field() {
    let g = gateway(None).await;
    let (status, v) = call(&g, req("PUT", "/api/mode", r#"{"drive": "warp"}"#)).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(v["field"], "drive");
    let (status, v) = call(
        &g,
        req("PUT", "/api/mode", r#"{"feedback": {"smell": true}}"#),
    )
    .await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(v["field"], "feedback.smell");
    let (status, v) = call(
        &g,
        req(
            "PUT",
            "/api/mode",
            r#"{"drive": "steer_only", "feedback": {"obstacle": false}}"#,
        ),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{v}");
    assert_eq!(v["drive"], "steer_only");
    assert_eq!(v["feedback"]["obstacle"], false);
    assert_eq!(v["feedback"]["homing"], true);
    let (_, v) = call(&g, req("GET", "/api/mode", "")).await;
    assert_eq!(v["drive"], "steer_only");
    assert_eq!(g.shared.settings.lock().await.mode.drive, Drive::SteerOnly);
    g.stop().await;
}

#[tokio::test]
async fn body_over_16_kib_is_413() {
    let g = gateway(None).await;
    let big = format!("{{\"kp\": 1.0, \"pad\": \"{}\"}}", "x".repeat(17 * 1024));
    let (status, v) = call(&g, req("PUT", "/api/gains", &big)).await;
    assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE, "{v}");
    assert!(v["error"].is_string());
    g.stop().await;
}

#[tokio::test]
async fn token_guards_every_change_except_estop() {
    let g = gateway(Some("s3cret")).await;
    for (method, uri, body) in [
        ("PUT", "/api/gains", r#"{"kp": 10.0}"#),
        ("PUT", "/api/mode", r#"{"drive": "full"}"#),
        ("POST", "/api/estop/reset", ""),
        ("POST", "/api/lease", ""),
    ] {
        let (status, v) = call(&g, req(method, uri, body)).await;
        assert_eq!(status, StatusCode::UNAUTHORIZED, "{method} {uri}: {v}");
        assert!(v["error"].is_string());
        // A wrong token is refused; after the first, this address waits out its backoff.
        let wrong = with(req(method, uri, body), "authorization", "Bearer nope");
        let status = call(&g, wrong).await.0;
        assert!(
            [StatusCode::UNAUTHORIZED, StatusCode::TOO_MANY_REQUESTS].contains(&status),
            "{method} {uri}: {status}"
        );
    }
    // One wrong guess so far: the next try may come 100 ms later.
    tokio::time::sleep(std::time::Duration::from_millis(150)).await;
    // Auth comes before parsing: garbage without a token is still 401.
    assert_eq!(
        call(&g, req("PUT", "/api/gains", "{")).await.0,
        StatusCode::UNAUTHORIZED
    );
    let ok = with(
        req("PUT", "/api/gains", r#"{"kp": 10.0}"#),
        "authorization",
        "Bearer s3cret",
    );
    assert_eq!(call(&g, ok).await.0, StatusCode::OK);
    // Anyone may stop; reading needs no token.
    let (status, v) = call(&g, req("POST", "/api/estop", "")).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(v, json!({"estop": true}));
    assert_eq!(
        call(&g, req("GET", "/api/state", "")).await.0,
        StatusCode::OK
    );
    g.stop().await;
}

#[tokio::test]
async fn reset_is_refused_with_a_reason_while_links_are_down() {
    let g = gateway(None).await;
    call(&g, req("POST", "/api/estop", "")).await;
    let (status, v) = call(&g, req("POST", "/api/estop/reset", "")).await;
    assert_eq!(status, StatusCode::CONFLICT, "{v}");
    assert!(v["error"].as_str().unwrap().contains("link is down"), "{v}");
    let (_, state) = call(&g, req("GET", "/api/state", "")).await;
    assert_eq!(state["estop"], true);
    assert_eq!(state["state"], "EStopped");
    assert_eq!(state["sim_human"], serde_json::Value::Null, "not simulated");
    g.stop().await;
}

#[tokio::test]
async fn one_operator_at_a_time() {
    let g = gateway(None).await;
    let alice = |r| with(r, "x-operator", "alice");
    let bob = |r| with(r, "x-operator", "bob");
    assert_eq!(
        call(&g, alice(req("PUT", "/api/gains", r#"{"kp": 11.0}"#)))
            .await
            .0,
        StatusCode::OK
    );
    let (status, v) = call(&g, bob(req("PUT", "/api/gains", r#"{"kp": 12.0}"#))).await;
    assert_eq!(status, StatusCode::CONFLICT, "{v}");
    assert_eq!(v["lease"]["holder"], "rest:alice");
    // Bob sees who holds it; bob may still stop.
    let (_, view) = call(&g, bob(req("GET", "/api/lease", ""))).await;
    assert_eq!(view["held"], true);
    assert_eq!(view["yours"], false);
    assert_eq!(
        call(&g, bob(req("POST", "/api/estop", ""))).await.0,
        StatusCode::OK
    );
    // Released, bob gets it.
    call(&g, alice(req("DELETE", "/api/lease", ""))).await;
    let (status, v) = call(&g, bob(req("PUT", "/api/gains", r#"{"kp": 12.0}"#))).await;
    assert_eq!(status, StatusCode::OK, "{v}");
    assert_eq!(v["kp"], 12.0);
    g.stop().await;
}

#[tokio::test]
async fn health_state_metrics_and_unknown_routes() {
    let g = gateway(None).await;
    let (status, h) = call(&g, req("GET", "/api/health", "")).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(h["status"], "degraded");
    assert_eq!(h["arm_link"], "down");
    assert_eq!(h["vehicle_link"], "down");
    assert!(h["loop_hz"].as_f64().unwrap() > 0.0);
    let (_, s) = call(&g, req("GET", "/api/state", "")).await;
    for key in ["estop", "mode", "gains", "telemetry"] {
        assert!(!s[key].is_null(), "state lacks {key}: {s}");
    }
    assert_eq!(s["telemetry"]["type"], "telemetry");
    assert_eq!(s["telemetry"]["state"], "Fault");
    assert_eq!(s["telemetry"]["ranges"].as_array().unwrap().len(), 4);
    let (status, v) = call(&g, req("GET", "/api/nothing", "")).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert!(v["error"].is_string());
    let (status, v) = call(&g, req("GET", "/api/estop", "")).await;
    assert_eq!(status, StatusCode::METHOD_NOT_ALLOWED);
    assert!(v["error"].is_string());
    let (status, v) = call(&g, req("GET", "/api/scene", "")).await;
    assert_eq!(status, StatusCode::NOT_FOUND, "{v}");
    // Let the loop tick, then the metrics show it.
    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    let (status, Value::String(text)) = call(&g, req("GET", "/metrics", "")).await else {
        panic!("metrics not text");
    };
    assert_eq!(status, StatusCode::OK);
    for name in [
        "teleop_loop_lateness_seconds_bucket",
        "teleop_loop_compute_seconds_count",
        "teleop_loop_overruns_total",
        "teleop_loop_missed_ticks_total",
        "teleop_link_rx_dropped_total{link=\"arm\",reason=\"crc\"} 0",
        "teleop_link_send_errors_total{link=\"vehicle\"}",
        "teleop_ws_clients",
        "teleop_link_up{link=\"vehicle\"} 0",
    ] {
        assert!(text.contains(name), "metrics lack {name}");
    }
    let ticks: f64 = text
        .lines()
        .find_map(|l| l.strip_prefix("teleop_loop_ticks_total "))
        .unwrap()
        .parse()
        .unwrap();
    assert!(ticks > 10.0, "{ticks} ticks");
    // The dashboard (or its placeholder) is at /.
    let res = server::api::app(g.shared.clone())
        .oneshot(req("GET", "/", ""))
        .await
        .unwrap();
    assert_eq!(res.status(), StatusCode::OK);
    assert!(
        res.headers()[header::CONTENT_TYPE]
            .to_str()
            .unwrap()
            .starts_with("text/html")
    );
    g.stop().await;
}

#[tokio::test]
async fn stop_zeroes_and_ends_the_loop() {
    let g = gateway(None).await;
    assert!(g.loop_alive());
    tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    let report = g.stop().await.unwrap();
    assert!(report.ticks > 0);
}

#[test]
fn non_loopback_bind_needs_a_token() {
    let any: std::net::SocketAddr = "0.0.0.0:8080".parse().unwrap();
    let e = server::gateway::check_bind(&any, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("token"), "{e}");
    assert!(server::gateway::check_bind(&any, Some("")).is_err());
    let e = server::gateway::check_bind(&any, Some("a"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("at least 16 characters"), "{e}");
    assert!(server::gateway::check_bind(&any, Some(&"t".repeat(15))).is_err());
    assert!(server::gateway::check_bind(&any, Some(&"t".repeat(16))).is_ok());
    // On loopback anyone on the host is the operator anyway: any token will do.
    assert!(server::gateway::check_bind(&"127.0.0.1:0".parse().unwrap(), Some("a")).is_ok());
    assert!(server::gateway::check_bind(&"127.0.0.1:0".parse().unwrap(), None).is_ok());
    assert!(server::gateway::check_bind(&"[::1]:0".parse().unwrap(), None).is_ok());
}
