//! Web hardening (issue 10 §C, §D, §E, §G), each attack reproduced the way
//! it was found: through `app()` with `oneshot`, and against the real bound
//! server on loopback.
//!
//! The loop runs on the real drivers configured for absent hardware (both
//! links down) except where a reset must be acceptable, which uses the
//! simulator.
#![allow(clippy::unwrap_used)]

mod common;
use common::{call, ws_request, ws_status};

use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::time::Duration;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use control_core::Drive;
use futures_util::{SinkExt as _, StreamExt as _};
use server::config::Config;
use server::gateway::Running;
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite;
use tower::ServiceExt as _;

/// Generous: this box is shared; only "never" is a failure.
const WAIT: Duration = Duration::from_secs(10);

async fn gateway() -> Running {
    common::gateway(None).await
}

fn req(method: &str, uri: &str, headers: &[(&str, &str)], body: &str) -> Request<Body> {
    let mut r = Request::builder().method(method).uri(uri);
    for (k, v) in headers {
        r = r.header(*k, *v);
    }
    r.body(Body::from(body.to_string())).unwrap()
}

const JSON: (&str, &str) = ("content-type", "application/json");
const FORM: (&str, &str) = ("content-type", "application/x-www-form-urlencoded");
const EVIL: (&str, &str) = ("origin", "http://evil.example");

fn latched(g: &Running) -> bool {
    server::control::estopped(&g.shared.snapshot.load().out)
}

async fn wait_latched(g: &Running) {
    let deadline = std::time::Instant::now() + WAIT;
    while !latched(g) {
        assert!(
            std::time::Instant::now() < deadline,
            "the e-stop never latched"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

#[tokio::test]
async fn a_foreign_page_cannot_reset_take_the_lease_or_change_the_mode() {
    let g = gateway().await;
    assert_eq!(
        call(&g, req("POST", "/api/estop", &[], "")).await.0,
        StatusCode::OK
    );
    wait_latched(&g).await;
    // The campaign's form POST, and its variations.
    for (headers, want) in [
        (vec![EVIL, FORM], StatusCode::FORBIDDEN),
        (vec![EVIL, JSON], StatusCode::FORBIDDEN),
        (vec![EVIL], StatusCode::FORBIDDEN),
        (vec![FORM], StatusCode::UNSUPPORTED_MEDIA_TYPE),
        (
            vec![("content-type", "text/plain")],
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
        ),
        (vec![], StatusCode::UNSUPPORTED_MEDIA_TYPE),
    ] {
        let (status, v) = call(&g, req("POST", "/api/estop/reset", &headers, "a=1")).await;
        assert_eq!(status, want, "{headers:?}: {v}");
        assert!(v["error"].is_string(), "{v}");
    }
    let mode_before = g.shared.settings.lock().await.mode;
    for (method, uri, body) in [
        ("PUT", "/api/mode", r#"{"drive": "full"}"#),
        ("PUT", "/api/gains", r#"{"kp": 99.0}"#),
        ("POST", "/api/lease", ""),
        ("POST", "/api/sim/vehicle/kill", ""),
        ("POST", "/api/sim/panic", ""),
    ] {
        let (status, v) = call(&g, req(method, uri, &[EVIL, JSON], body)).await;
        assert_eq!(status, StatusCode::FORBIDDEN, "{method} {uri}: {v}");
        let (status, _) = call(&g, req(method, uri, &[FORM], body)).await;
        assert_eq!(status, StatusCode::UNSUPPORTED_MEDIA_TYPE, "{method} {uri}");
    }
    // Nothing changed: still latched, same mode, no lease taken.
    tokio::time::sleep(Duration::from_millis(20)).await;
    assert!(latched(&g));
    assert_eq!(g.shared.settings.lock().await.mode.drive, mode_before.drive);
    assert!(!g.shared.lease.view(None, std::time::Instant::now()).held);
    // The gateway's own page (Origin = its Host) and a CLI (no Origin) still command.
    let host = g.addr.to_string();
    let own = format!("http://{host}");
    let (status, v) = call(
        &g,
        req(
            "PUT",
            "/api/mode",
            &[JSON, ("origin", &own), ("host", &host)],
            r#"{"drive": "steer_only"}"#,
        ),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{v}");
    let (status, v) = call(
        &g,
        req(
            "PUT",
            "/api/mode",
            &[("content-type", "application/json; charset=utf-8")],
            r#"{"drive": "full"}"#,
        ),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{v}");
    g.stop().await;
}

#[tokio::test]
async fn a_foreign_host_is_refused_on_every_route() {
    let g = gateway().await;
    let port = g.addr.port();
    let evil = format!("evil.example:{port}");
    let (status, v) = call(
        &g,
        req(
            "PUT",
            "/api/mode",
            &[JSON, ("host", &evil)],
            r#"{"drive": "full"}"#,
        ),
    )
    .await;
    assert_eq!(status, StatusCode::MISDIRECTED_REQUEST, "{v}");
    assert!(v["error"].as_str().unwrap().contains("Host"), "{v}");
    assert_eq!(g.shared.settings.lock().await.mode.drive, Drive::Disabled);
    for uri in ["/api/state", "/metrics", "/", "/ws"] {
        let (status, _) = call(&g, req("GET", uri, &[("host", &evil)], "")).await;
        assert_eq!(status, StatusCode::MISDIRECTED_REQUEST, "{uri}");
    }
    for own in [
        format!("127.0.0.1:{port}"),
        format!("localhost:{port}"),
        format!("[::1]:{port}"),
    ] {
        let (status, _) = call(&g, req("GET", "/api/state", &[("host", &own)], "")).await;
        assert_eq!(status, StatusCode::OK, "{own}");
    }
    g.stop().await;
}

#[tokio::test]
async fn the_estop_is_accepted_from_anywhere_in_any_form() {
    let g = gateway().await;
    let (status, v) = call(
        &g,
        req(
            "POST",
            "/api/estop",
            &[EVIL, FORM, ("host", "evil.example")],
            "x=1",
        ),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{v}");
    wait_latched(&g).await;
    g.stop().await;
}

#[tokio::test]
async fn static_paths_answer_only_get_and_head() {
    let g = gateway().await;
    for method in ["GET", "HEAD"] {
        assert_eq!(call(&g, req(method, "/", &[], "")).await.0, StatusCode::OK);
    }
    for method in ["DELETE", "POST", "PUT", "FOO"] {
        for uri in ["/", "/index.html", "/js/main.js", "/nothing"] {
            let (status, _) = call(&g, req(method, uri, &[JSON], "")).await;
            assert_eq!(status, StatusCode::METHOD_NOT_ALLOWED, "{method} {uri}");
        }
    }
    g.stop().await;
}

#[tokio::test]
async fn a_body_declared_too_large_or_of_unknown_length_is_413_unread() {
    let g = gateway().await;
    let (status, v) = call(
        &g,
        req(
            "PUT",
            "/api/gains",
            &[JSON, ("content-length", "1000000000000")],
            "",
        ),
    )
    .await;
    assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE, "{v}");
    let (status, _) = call(
        &g,
        req(
            "PUT",
            "/api/gains",
            &[JSON, ("transfer-encoding", "chunked")],
            "",
        ),
    )
    .await;
    assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE);
    g.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_operators_racing_on_a_free_lease_exactly_one_wins() {
    let g = gateway().await;
    let app = server::api::app(g.shared.clone());
    for round in 0..40 {
        let put = |who: &str, drive: &str| {
            let r = req(
                "PUT",
                "/api/mode",
                &[JSON, ("x-operator", who)],
                &format!(r#"{{"drive": "{drive}"}}"#),
            );
            let app = app.clone();
            tokio::spawn(async move { app.oneshot(r).await.unwrap().status() })
        };
        let (a, b) = (put("alice", "full"), put("bob", "steer_only"));
        let (a, b) = (a.await.unwrap(), b.await.unwrap());
        let oks = [a, b].iter().filter(|s| **s == StatusCode::OK).count();
        assert_eq!(oks, 1, "round {round}: alice {a}, bob {b}");
        let (winner, drive) = if a == StatusCode::OK {
            assert_eq!(b, StatusCode::CONFLICT);
            ("rest:alice", Drive::Full)
        } else {
            assert_eq!(a, StatusCode::CONFLICT);
            ("rest:bob", Drive::SteerOnly)
        };
        // The lease and the mode in force are the same operator's.
        let view = g.shared.lease.view(None, std::time::Instant::now());
        assert_eq!(view.holder.as_deref(), Some(winner), "round {round}");
        assert_eq!(g.shared.settings.lock().await.mode.drive, drive);
        let name = winner.trim_start_matches("rest:");
        let (status, _) = call(
            &g,
            req("DELETE", "/api/lease", &[JSON, ("x-operator", name)], ""),
        )
        .await;
        assert_eq!(status, StatusCode::OK);
    }
    g.stop().await;
}

/// One raw HTTP/1.1 exchange on a fresh connection: the status line's code.
async fn raw(addr: SocketAddr, request: &str) -> u16 {
    let mut s = TcpStream::connect(addr).await.unwrap();
    s.write_all(request.as_bytes()).await.unwrap();
    let mut buf = Vec::new();
    let mut chunk = [0u8; 1024];
    let head = tokio::time::timeout(WAIT, async {
        loop {
            let n = s.read(&mut chunk).await.unwrap();
            assert!(n > 0, "closed without an answer");
            buf.extend_from_slice(&chunk[..n]);
            if buf.windows(4).any(|w| w == b"\r\n\r\n") {
                break String::from_utf8_lossy(&buf).to_string();
            }
        }
    })
    .await
    .expect("no answer");
    head.split_whitespace().nth(1).unwrap().parse().unwrap()
}

#[tokio::test]
async fn the_real_server_refuses_huge_bodies_at_once() {
    let g = gateway().await;
    let addr = g.addr;
    let huge = format!(
        "PUT /api/gains HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\n\
         Content-Length: 1000000000000\r\n\r\n"
    );
    assert_eq!(raw(addr, &huge).await, 413);
    let chunked = format!(
        "PUT /api/gains HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\n\
         Transfer-Encoding: chunked\r\n\r\nFFFFFFFFFF\r\n{{"
    );
    assert_eq!(raw(addr, &chunked).await, 413);
    let foreign = format!(
        "POST /api/estop/reset HTTP/1.1\r\nHost: {addr}\r\nOrigin: http://evil.example\r\n\
         Content-Type: application/x-www-form-urlencoded\r\nContent-Length: 0\r\n\r\n"
    );
    assert_eq!(raw(addr, &foreign).await, 403);
    g.stop().await;
}

#[tokio::test]
async fn a_rebound_websocket_upgrade_is_refused() {
    let g = gateway().await;
    let addr = g.addr;
    let evil_host = format!("evil.example:{}", addr.port());
    let evil = Some("http://evil.example");
    // DNS rebinding: Host and Origin both the attacker's name.
    assert_eq!(
        ws_status(ws_request(
            addr,
            "/ws",
            &evil_host,
            Some(&format!("http://{evil_host}"))
        ))
        .await,
        421
    );
    assert_eq!(
        ws_status(ws_request(addr, "/ws", &evil_host, None)).await,
        421
    );
    // Our Host, a foreign page.
    assert_eq!(
        ws_status(ws_request(addr, "/ws", &addr.to_string(), evil)).await,
        403
    );
    // Our own page.
    let own = format!("http://{addr}");
    assert_eq!(
        ws_status(ws_request(addr, "/ws", &addr.to_string(), Some(&own))).await,
        101
    );
    g.stop().await;
}

#[tokio::test]
async fn a_websocket_protocol_error_gets_a_close_code_before_the_tcp_close() {
    let g = gateway().await;
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws", g.addr))
        .await
        .unwrap();
    let big = "x".repeat(server::ws::MESSAGE_LIMIT + 1);
    ws.send(tungstenite::Message::text(big)).await.unwrap();
    let code = tokio::time::timeout(WAIT, async {
        while let Some(m) = ws.next().await {
            match m {
                Ok(tungstenite::Message::Close(Some(f))) => return Some(u16::from(f.code)),
                Ok(_) => continue,
                Err(_) => return None,
            }
        }
        None
    })
    .await
    .unwrap();
    assert_eq!(code, Some(1009), "no close frame with the code");
    g.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_1500_slow_connections_open_a_fresh_estop_is_answered() {
    let g = gateway().await;
    let addr = g.addr;
    let mut slow = Vec::with_capacity(1500);
    for i in 0..1500 {
        let mut s = TcpStream::connect(addr).await.unwrap();
        // Half of them trickle a request head, half say nothing at all.
        if i % 2 == 0 {
            s.write_all(format!("GET / HTTP/1.1\r\nHost: {addr}\r\nX-Slow: ").as_bytes())
                .await
                .unwrap();
        }
        slow.push(s);
    }
    let estop = format!(
        "POST /api/estop HTTP/1.1\r\nHost: {addr}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
    );
    assert_eq!(raw(addr, &estop).await, 200);
    wait_latched(&g).await;
    // The server still answers everything else too.
    let state = format!("GET /api/health HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    assert_eq!(raw(addr, &state).await, 200);
    drop(slow);
    g.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_forged_reset_cannot_release_a_latched_estop_that_a_real_one_can() {
    let mut config = Config::default();
    server::devices::sim::align_sensors(&mut config);
    let (devices, rig) =
        server::devices::sim::start(&config, server::cli::SimHuman::Idle, None).unwrap();
    let g = server::gateway::serve_loopback(devices, rig, config)
        .await
        .unwrap();
    let addr = g.addr;
    let deadline = std::time::Instant::now() + WAIT;
    while !(g.shared.snapshot.load().arm.up && g.shared.snapshot.load().vehicle.up) {
        assert!(std::time::Instant::now() < deadline, "links never came up");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    g.shared.estop();
    wait_latched(&g).await;
    let forged = format!(
        "POST /api/estop/reset HTTP/1.1\r\nHost: {addr}\r\nOrigin: http://evil.example\r\n\
         Content-Type: application/x-www-form-urlencoded\r\nContent-Length: 3\r\n\r\na=1"
    );
    for _ in 0..20 {
        assert_eq!(raw(addr, &forged).await, 403);
    }
    tokio::time::sleep(Duration::from_millis(20)).await;
    assert!(latched(&g), "a forged reset released the e-stop");
    // The operator's own reset (a CLI: JSON, no Origin) is judged by the
    // supervisor: the idle handle rests at home, so it is accepted.
    let real = format!(
        "POST /api/estop/reset HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\n\
         Content-Length: 0\r\nConnection: close\r\n\r\n"
    );
    let deadline = std::time::Instant::now() + WAIT;
    while !g.shared.snapshot.load().out.at_home {
        assert!(
            std::time::Instant::now() < deadline,
            "the idle handle never came home"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(raw(addr, &real).await, 200);
    assert!(!latched(&g));
    let refused = g.shared.metrics.http_client_errors.load(Ordering::Relaxed);
    assert!(refused >= 20, "{refused}");
    g.stop().await;
}

/// The server layer alone, with short limits, on a trivial app.
async fn small_server(
    limits: server::http::Limits,
) -> (
    SocketAddr,
    std::sync::Arc<server::metrics::Metrics>,
    tokio::sync::watch::Sender<bool>,
) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let app = axum::Router::new().route("/", axum::routing::get(|| async { "ok" }));
    let metrics = std::sync::Arc::new(server::metrics::Metrics::default());
    let (stop, stop_rx) = tokio::sync::watch::channel(false);
    tokio::spawn(server::http::serve(
        listener,
        app,
        limits,
        metrics.clone(),
        stop_rx,
    ));
    (addr, metrics, stop)
}

/// Read until the peer closes; what it sent.
async fn until_closed(s: &mut TcpStream) -> String {
    let mut out = Vec::new();
    tokio::time::timeout(WAIT, s.read_to_end(&mut out))
        .await
        .expect("the server kept the connection open")
        .ok();
    String::from_utf8_lossy(&out).to_string()
}

#[tokio::test]
async fn slow_heads_and_idle_keep_alives_are_closed_and_the_cap_evicts_the_stalest() {
    let limits = server::http::Limits {
        header_timeout: Duration::from_millis(300),
        max_connections: 4,
        ..server::http::Limits::default()
    };
    let (addr, metrics, stop) = small_server(limits).await;
    // A kept-alive connection: one answer, then closed once idle.
    let mut idle = TcpStream::connect(addr).await.unwrap();
    idle.write_all(format!("GET / HTTP/1.1\r\nHost: {addr}\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let seen = until_closed(&mut idle).await;
    assert!(seen.starts_with("HTTP/1.1 200"), "{seen}");
    // A head that never ends, and a connection that says nothing: closed.
    let mut trickle = TcpStream::connect(addr).await.unwrap();
    trickle
        .write_all(format!("GET / HTTP/1.1\r\nHost: {addr}\r\nX-Slow: a").as_bytes())
        .await
        .unwrap();
    let mut silent = TcpStream::connect(addr).await.unwrap();
    until_closed(&mut trickle).await;
    until_closed(&mut silent).await;
    // The cap: four held; a fifth is served and the one of the four that
    // has gone longest without a request is closed (counted).
    let mut held = Vec::new();
    for _ in 0..4 {
        held.push(TcpStream::connect(addr).await.unwrap());
        // Accepted in this order, so the first is the stalest.
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let mut fifth = TcpStream::connect(addr).await.unwrap();
    fifth
        .write_all(
            format!("GET / HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").as_bytes(),
        )
        .await
        .unwrap();
    let got = until_closed(&mut fifth).await;
    assert!(got.starts_with("HTTP/1.1 200"), "{got}");
    let first = until_closed(&mut held[0]).await;
    assert!(first.is_empty(), "{first}");
    assert_eq!(metrics.http_connections_evicted.load(Ordering::Relaxed), 1);
    // The other three were not touched.
    for s in &mut held[1..] {
        let mut b = [0u8; 1];
        assert!(
            tokio::time::timeout(Duration::from_millis(50), s.read(&mut b))
                .await
                .is_err(),
            "a connection newer than the stalest was closed"
        );
    }
    drop(held);
    stop.send(true).unwrap();
}

#[tokio::test]
async fn every_answer_forbids_framing_and_limits_what_the_page_may_load() {
    let g = gateway().await;
    let app = server::api::app(g.shared.clone());
    let bound = g.addr.to_string();
    let host = ("host", bound.as_str());
    for (method, uri, headers) in [
        ("GET", "/", vec![host]),
        ("GET", "/js/main.js", vec![host]),
        ("GET", "/api/state", vec![host]),
        ("GET", "/api/nonexistent", vec![host]),
        ("GET", "/ws", vec![host]),
        ("POST", "/api/estop/reset", vec![host, EVIL, JSON]),
        ("GET", "/", vec![("host", "evil.example")]),
    ] {
        let r = app
            .clone()
            .oneshot(req(method, uri, &headers, ""))
            .await
            .unwrap();
        let h = r.headers();
        let what = format!("{method} {uri} {headers:?} → {}", r.status());
        assert_eq!(h["x-frame-options"], "DENY", "{what}");
        let csp = h["content-security-policy"].to_str().unwrap();
        for part in [
            "frame-ancestors 'none'",
            "default-src 'self'",
            "connect-src 'self'",
        ] {
            assert!(csp.contains(part), "{what}: {csp}");
        }
        assert!(!csp.contains("evil"), "{what}: {csp}");
        assert_eq!(h["x-content-type-options"], "nosniff", "{what}");
    }
    let r = app
        .clone()
        .oneshot(req("GET", "/", &[host], ""))
        .await
        .unwrap();
    let csp = r.headers()["content-security-policy"].to_str().unwrap();
    assert!(
        csp.ends_with(&format!("connect-src 'self' ws://{bound} wss://{bound}")),
        "{csp}"
    );
    g.stop().await;
}
