//! End-to-end: the real `teleop-gateway --sim` (simulated arm on a pty and
//! car on loopback UDP, reached through the real drivers), spoken to over
//! real HTTP and WebSocket connections.
//!
//! Tests assert behaviour; the only timing figures are loose counts and
//! generous bounds against hangs. The gateways run with relaxed timing
//! ([`e2e::gateway::Timing`]) except in the link-failure test, and no test
//! asks twice for what it asserts.
#![allow(clippy::unwrap_used)]

use std::io::Write as _;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use e2e::gateway::{Gateway, WAIT, Ws};
use serde_json::{Value, json};

/// The binary cargo built for these tests.
const GATEWAY: &str = env!("CARGO_BIN_EXE_teleop-gateway");

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// Take the lease and hold the simulated hand at `target` (joint offsets
/// from home), streaming it as the dashboard does.
async fn hand(ws: &mut Ws, target: [f64; 3], grip: bool) {
    ws.hold(target, grip).await.unwrap();
}

/// The Δθ3 offset that asks for forward speed, `amount` rad from home: its
/// sign is the mapping's speed sign (`v = signs.speed·β·Δθ3`), read from
/// the telemetry, so the tests hold under either convention.
async fn forward(ws: &mut Ws, amount: f64) -> [f64; 3] {
    let f = ws.next_of("telemetry").await.unwrap();
    let sign = num(&f["home"]["signs"]["speed"]);
    assert!(sign.abs() == 1.0, "telemetry lacks home.signs: {f}");
    [0.0, 0.0, sign * amount]
}

/// The handle inside the home dead band and at rest (every joint slower
/// than 0.05 rad/s).
fn settled_home(f: &Value) -> bool {
    f["home"]["at_home"] == true
        && f["qd"]
            .as_array()
            .is_some_and(|qd| qd.iter().all(|w| num(w).abs() < 0.05))
}

/// Grip at home so the supervisor arms, wait for `Driving`, then hold the
/// handle `amount` rad forward.
async fn arm_and_push(ws: &mut Ws, amount: f64) {
    hand(ws, [0.0, 0.0, 0.0], true).await;
    ws.until("Driving", |f| f["state"] == "Driving")
        .await
        .unwrap();
    let ahead = forward(ws, amount).await;
    hand(ws, ahead, true).await;
}

#[tokio::test]
async fn health_shows_both_links_up_and_telemetry_flows_at_its_rate() {
    let gw = Gateway::start(GATEWAY, &["--sim", "--sim-human", "idle"])
        .await
        .unwrap();
    // Links come up once the drivers have said hello to the emulators.
    let deadline = Instant::now() + WAIT;
    let health = loop {
        let h = gw.get("/api/health").await.unwrap();
        if h["status"] == "ok" || Instant::now() > deadline {
            break h;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert_eq!(health["status"], "ok", "{health}\n{}", gw.log());
    assert_eq!(health["arm_link"], "up");
    assert_eq!(health["vehicle_link"], "up");
    assert!(num(&health["loop_hz"]) > 100.0, "{health}");

    // Telemetry at the default 50 Hz: count frames for 2 s (loosely).
    let mut ws = gw.ws("").await.unwrap();
    let first = ws.next_of("telemetry").await.unwrap();
    for key in [
        "t", "seq", "q", "x", "v", "steer", "force", "pose", "imu", "ranges", "grip", "estop",
        "mode", "state", "links", "loop", "lease",
    ] {
        assert!(first.get(key).is_some(), "telemetry lacks {key}: {first}");
    }
    assert_eq!(first["links"]["arm"]["up"], true);
    assert!(
        first["true_pose"].is_array(),
        "--sim gives the ground truth"
    );
    let start = Instant::now();
    let mut frames = 0;
    while start.elapsed() < Duration::from_secs(2) {
        if ws.next().await.unwrap().unwrap()["type"] == "telemetry" {
            frames += 1;
        }
    }
    assert!(
        (40..=160).contains(&frames),
        "{frames} frames in 2 s at 50 Hz"
    );
    // The scene of the simulated world.
    let scene = gw.get("/api/scene").await.unwrap();
    assert!(
        scene["walls"].as_array().is_some_and(|w| !w.is_empty()),
        "{scene}"
    );
}

#[tokio::test]
async fn estop_stops_the_car_and_reset_waits_for_the_handle_at_home() {
    let gw = Gateway::start(GATEWAY, &["--sim", "--sim-human", "browser"])
        .await
        .unwrap();
    let mut ws = gw.ws("").await.unwrap();
    let mut watch = gw.ws("").await.unwrap();
    // Grip at home: the supervisor arms; push the throttle: the car drives.
    arm_and_push(&mut ws, 0.25).await;
    let moving = ws
        .until("the car moving", |f| f64::abs(num(&f["true_speed"])) > 0.3)
        .await
        .unwrap();
    assert!(num(&moving["v"]) > 0.0, "{moving}");

    // Anyone may e-stop, over REST, without the lease.
    let (status, body) = gw.request("POST", "/api/estop", &[], None).await.unwrap();
    assert_eq!((status, body), (200, json!({"estop": true})));
    let stopped = watch
        .until("the e-stop latched", |f| f["estop"] == true)
        .await
        .unwrap();
    assert_eq!(
        num(&stopped["v"]),
        0.0,
        "command zero once latched: {stopped}"
    );
    assert_eq!(stopped["state"], "EStopped");
    let still = watch
        .until("the simulated car at rest", |f| {
            num(&f["true_speed"]) == 0.0
        })
        .await
        .unwrap();
    assert_eq!(num(&still["v"]), 0.0);
    let event = watch.event("estop").await.unwrap();
    assert_eq!(event["state"], "EStopped", "{event}");

    // The hand still holds the handle away from home: reset refused, with the reason.
    ws.until("handle off home", |f| f["home"]["at_home"] == false)
        .await
        .unwrap();
    ws.send(&json!({"type": "reset"})).await.unwrap();
    let refused = ws.reply("reset").await.unwrap();
    assert_eq!(
        refused["type"], "error",
        "a reset off home was accepted: {refused}"
    );
    assert!(
        refused["error"]
            .as_str()
            .unwrap_or("")
            .contains("away from home"),
        "{refused}"
    );
    let (status, body) = gw
        .request("POST", "/api/estop/reset", &[], None)
        .await
        .unwrap();
    // REST is another operator while the WebSocket holds the lease.
    assert_eq!(status, 409, "{body}");
    assert_eq!(gw.get("/api/state").await.unwrap()["estop"], true);

    // Home again, and settled there (a handle still swinging through the dead
    // band could be outside it at the tick the reset is checked): the reset
    // is accepted and the car stays at zero until re-armed.
    hand(&mut ws, [0.0, 0.0, 0.0], true).await;
    ws.until("handle home and at rest", settled_home)
        .await
        .unwrap();
    ws.send(&json!({"type": "reset"})).await.unwrap();
    let ok = ws.reply("reset").await.unwrap();
    assert_eq!(ok["type"], "ack", "{ok}");
    let after = ws.until("released", |f| f["estop"] == false).await.unwrap();
    assert!(f64::abs(num(&after["v"])) < 1e-9, "{after}");
}

/// The dead-man of `--sim-human browser`: a client grips and drives the car
/// forward, then closes its socket (then, the next times, drops the
/// connection without a close frame, or goes silent instead); the gateway lets go of the simulated grip and sends the hand
/// home, the supervisor goes `Homing`, the command is zero and the car stops.
#[tokio::test]
async fn the_simulated_hand_lets_go_when_its_client_closes_or_falls_silent() {
    let gw = Gateway::start(GATEWAY, &["--sim", "--sim-human", "browser"])
        .await
        .unwrap();
    let state = gw.get("/api/state").await.unwrap();
    assert_eq!(state["sim_human"], "browser", "{state}");
    // Every `hand` event, collected by a client that reads all the time.
    let let_gos = std::sync::Arc::new(std::sync::Mutex::new(Vec::<Value>::new()));
    let mut collector = gw.ws("").await.unwrap();
    let sink = let_gos.clone();
    let collecting = tokio::spawn(async move {
        while let Ok(Some(v)) = collector.next().await {
            if v["type"] == "event" && v["kind"] == "hand" {
                sink.lock().unwrap().push(v);
            }
        }
    });
    let seen = || let_gos.lock().unwrap().len();
    // "dropped": the TCP connection ends without a close frame (a crashed
    // browser); the gateway sees the socket close all the same.
    for how in ["closed", "dropped", "silent"] {
        let before = seen();
        let mut ws = gw.ws("").await.unwrap();
        arm_and_push(&mut ws, 0.25).await;
        let moving = ws
            .until("the car moving forward", |f| num(&f["true_speed"]) > 0.3)
            .await
            .unwrap();
        assert!(num(&moving["v"]) > 0.0, "{moving}");
        assert_eq!(moving["grip"], true);
        assert_eq!(
            seen(),
            before,
            "{how}: the hand was let go while the test still streamed: {:?}",
            let_gos.lock().unwrap()
        );

        // Another client watches what follows.
        let mut watch = gw.ws("").await.unwrap();
        let quiet = Instant::now();
        let silent_ws = match how {
            "closed" => {
                ws.close().await.unwrap();
                None
            }
            "dropped" => {
                drop(ws);
                None
            }
            _ => {
                ws.go_silent();
                Some(ws)
            }
        };
        let deadline = Instant::now() + WAIT;
        while seen() == before {
            assert!(
                Instant::now() < deadline,
                "{how}: no hand event\n{}",
                gw.log()
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let let_go = let_gos.lock().unwrap()[before].clone();
        let why = if how == "dropped" { "closed" } else { how };
        assert_eq!(let_go["why"], why, "{let_go}");
        assert_eq!(let_go["grip"], false, "{let_go}");
        if how == "silent" {
            assert!(
                quiet.elapsed() >= Duration::from_millis(450),
                "let go before the hand had been silent for 0.5 s"
            );
        }
        let homing = watch
            .until("grip released and Homing", |f| {
                f["grip"] == false && f["state"] == "Homing"
            })
            .await
            .unwrap();
        assert_eq!(num(&homing["v"]), 0.0, "zero command once let go: {homing}");
        let still = watch
            .until("the simulated car at rest", |f| {
                num(&f["true_speed"]) == 0.0
            })
            .await
            .unwrap();
        assert_eq!(num(&still["v"]), 0.0, "{still}");
        assert_eq!(still["state"], "Homing", "{still}");
        // The hand was sent home: the homing spring brings the handle there.
        watch
            .until("the handle back home", |f| f["home"]["at_home"] == true)
            .await
            .unwrap();
        drop(silent_ws);
    }
    collecting.abort();
}

#[tokio::test]
async fn bad_gains_are_refused_by_field_and_change_nothing() {
    let gw = Gateway::start(GATEWAY, &["--sim", "--sim-human", "idle"])
        .await
        .unwrap();
    let before = gw.get("/api/gains").await.unwrap();
    for (body, field) in [
        (r#"{"kp": -5}"#, "kp"),
        (r#"{"kd": 1, "alpha": 99}"#, "alpha"),
        (r#"{"accel": [1, 2, "x"]}"#, "accel[2]"),
        (r#"{"frobnicate": 1}"#, "frobnicate"),
    ] {
        let (status, v) = gw
            .request("PUT", "/api/gains", &[], Some(body))
            .await
            .unwrap();
        assert_eq!(status, 422, "{body} → {v}");
        assert_eq!(v["field"], field, "{body} → {v}");
        assert!(v["error"].is_string());
    }
    let (status, v) = gw
        .request("PUT", "/api/gains", &[], Some("{not json"))
        .await
        .unwrap();
    assert_eq!(status, 400, "{v}");
    let big = format!("{{\"kp\": \"{}\"}}", "9".repeat(20_000));
    let (status, _) = gw
        .request("PUT", "/api/gains", &[], Some(&big))
        .await
        .unwrap();
    assert_eq!(status, 413);
    assert_eq!(
        gw.get("/api/gains").await.unwrap(),
        before,
        "a refused change leaked"
    );
    // And the loop kept the old gains too.
    let state = gw.get("/api/state").await.unwrap();
    assert_eq!(state["gains"], before);

    // Over the WebSocket the same rules, as an error reply naming the field.
    // A message over 64 KiB closes that socket (and only that one).
    let mut big = gw.ws("").await.unwrap();
    let pad = "x".repeat(70 * 1024);
    let _ = big
        .send(&json!({"type": "set_gains", "gains": {"pad": pad}}))
        .await;
    let deadline = Instant::now() + WAIT;
    loop {
        match big.next().await {
            Ok(None) | Err(_) => break,
            Ok(Some(_)) => assert!(
                Instant::now() < deadline,
                "an oversized message was accepted"
            ),
        }
    }
    let mut ws = gw.ws("").await.unwrap();
    ws.send(&json!({"type": "set_gains", "gains": {"v_max": -1}}))
        .await
        .unwrap();
    let e = ws.reply("set_gains").await.unwrap();
    assert_eq!(
        (e["type"].as_str(), e["field"].as_str()),
        (Some("error"), Some("v_max")),
        "{e}"
    );
    ws.send(&json!({"type": "set_gains", "gains": {"v_max": 1.5}}))
        .await
        .unwrap();
    let ok = ws.reply("set_gains").await.unwrap();
    assert_eq!(ok["gains"]["v_max"], 1.5, "{ok}");
    let event = ws.event("gains").await.unwrap();
    assert!(
        event["detail"].as_str().unwrap().contains("v_max"),
        "{event}"
    );
}

#[tokio::test]
async fn auth_rules_with_a_token() {
    let gw = Gateway::start(
        GATEWAY,
        &["--sim", "--sim-human", "idle", "--token", "hunter2"],
    )
    .await
    .unwrap();
    let bearer = [("Authorization", "Bearer hunter2")];
    let wrong = [("Authorization", "Bearer hunter3")];
    let body = Some(r#"{"kp": 20}"#);
    assert_eq!(
        gw.request("PUT", "/api/gains", &[], body).await.unwrap().0,
        401
    );
    assert_eq!(
        gw.request("PUT", "/api/gains", &wrong, body)
            .await
            .unwrap()
            .0,
        401
    );
    assert_eq!(
        gw.request("PUT", "/api/mode", &[], Some(r#"{"drive":"disabled"}"#))
            .await
            .unwrap()
            .0,
        401
    );
    assert_eq!(
        gw.request("POST", "/api/estop/reset", &[], None)
            .await
            .unwrap()
            .0,
        401
    );
    // One wrong guess so far: this address may try again 100 ms later.
    tokio::time::sleep(Duration::from_millis(150)).await;
    let (status, v) = gw
        .request("PUT", "/api/gains", &bearer, body)
        .await
        .unwrap();
    assert_eq!(status, 200, "{v}");
    // Reading is open, stopping is open.
    assert_eq!(
        gw.request("GET", "/api/state", &[], None).await.unwrap().0,
        200
    );
    assert_eq!(
        gw.request("POST", "/api/estop", &[], None).await.unwrap().0,
        200
    );
    gw.request("DELETE", "/api/lease", &bearer, None)
        .await
        .unwrap();

    // WebSocket: read-only without the token; commands refused, e-stop allowed.
    let mut ro = gw.ws("").await.unwrap();
    ro.next_of("telemetry").await.unwrap();
    ro.send(&json!({"type": "set_gains", "gains": {"kp": 30}}))
        .await
        .unwrap();
    let e = ro.reply("set_gains").await.unwrap();
    assert_eq!(e["type"], "error");
    assert!(e["error"].as_str().unwrap().contains("auth"), "{e}");
    ro.send(&json!({"type": "estop"})).await.unwrap();
    assert_eq!(ro.reply("estop").await.unwrap()["type"], "ack");
    // Ping needs no token and takes no lease: the pong echoes the id.
    ro.send(&json!({"type": "ping", "id": 41})).await.unwrap();
    assert_eq!(
        ro.next_of("pong").await.unwrap(),
        json!({"type": "pong", "id": 41})
    );
    ro.send(&json!({"type": "ping", "id": "x"})).await.unwrap();
    let e = ro.next_of("error").await.unwrap();
    assert!(e["error"].as_str().unwrap().contains("bad message"), "{e}");
    assert_eq!(gw.get("/api/lease").await.unwrap()["held"], false);
    // The token in the first message...
    ro.send(&json!({"type": "auth", "token": "hunter2"}))
        .await
        .unwrap();
    assert_eq!(ro.reply("auth").await.unwrap()["type"], "ack");
    ro.send(&json!({"type": "set_gains", "gains": {"kp": 30}}))
        .await
        .unwrap();
    assert_eq!(ro.reply("set_gains").await.unwrap()["type"], "ack");
    drop(ro);
    // ... or in the query; a wrong one is refused at the upgrade or closes the socket.
    let mut q = gw.ws("?token=hunter2").await.unwrap();
    q.send(&json!({"type": "lease", "action": "acquire"}))
        .await
        .unwrap();
    assert_eq!(q.reply("lease").await.unwrap()["type"], "ack");
    assert!(
        gw.ws("?token=nope").await.is_err(),
        "a wrong token must not upgrade"
    );
    // The second wrong guess in a row: 200 ms before the next is judged.
    tokio::time::sleep(Duration::from_millis(250)).await;
    let mut bad = gw.ws("").await.unwrap();
    bad.send(&json!({"type": "auth", "token": "nope"}))
        .await
        .unwrap();
    assert_eq!(bad.reply("auth").await.unwrap()["type"], "error");
    let deadline = Instant::now() + WAIT;
    loop {
        match bad.next().await {
            Ok(None) | Err(_) => break,
            Ok(Some(_)) => assert!(
                Instant::now() < deadline,
                "a wrong token must close the socket"
            ),
        }
    }

    // Origin: the gateway's own is fine, a foreign one is refused.
    let own = format!("http://{}", gw.addr());
    assert!(
        Ws::connect(gw.addr(), "", &[("Origin", &own)])
            .await
            .is_ok()
    );
    assert!(
        Ws::connect(gw.addr(), "", &[("Origin", "http://evil.example")])
            .await
            .is_err()
    );
}

#[tokio::test]
async fn a_non_loopback_bind_without_a_token_refuses_to_start() {
    let exe = GATEWAY;
    let out = tokio::process::Command::new(exe)
        .args(["--sim", "--bind", "0.0.0.0:0"])
        .env_remove("TELEOP_TOKEN")
        .output()
        .await
        .unwrap();
    assert!(!out.status.success());
    assert!(out.stdout.is_empty(), "it must not claim to listen");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("token"), "{err}");
}

#[tokio::test]
async fn a_short_token_on_a_network_bind_is_refused_and_token_prints_a_long_one() {
    let out = tokio::process::Command::new(GATEWAY)
        .args(["--sim", "--bind", "0.0.0.0:0", "--token", "a"])
        .output()
        .await
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(out.stdout.is_empty(), "it must not claim to listen");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("at least 16 characters"), "{err}");
    let mut seen = std::collections::HashSet::new();
    for _ in 0..2 {
        let out = tokio::process::Command::new(GATEWAY)
            .arg("token")
            .output()
            .await
            .unwrap();
        assert!(out.status.success(), "{out:?}");
        let t = String::from_utf8(out.stdout).unwrap().trim().to_string();
        assert!(
            t.len() >= 32 && t.chars().all(|c| c.is_ascii_hexdigit()),
            "{t}"
        );
        assert!(seen.insert(t), "the same token twice");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn wrong_tokens_are_throttled_per_address_on_rest_and_websocket() {
    let token = "correct-horse-battery-staple";
    let gw = Gateway::start(GATEWAY, &["--sim", "--sim-human", "idle", "--token", token])
        .await
        .unwrap();
    // PUT /api/mode with this Authorization: status and body.
    let put_mode = async |auth: &str| {
        gw.request(
            "PUT",
            "/api/mode",
            &[
                ("Content-Type", "application/json"),
                ("Authorization", auth),
            ],
            Some(r#"{"drive":"full"}"#),
        )
        .await
        .unwrap()
    };
    let guess = |n: usize| format!("Bearer guess-{n:04}");
    // A burst of guesses: the first is judged (401), the rest wait (429 with Retry-After).
    let mut codes = Vec::new();
    let mut retry_after = None;
    for n in 0..20 {
        let (code, body) = put_mode(&guess(n)).await;
        if code == 429 {
            assert!(
                body["error"].as_str().unwrap().contains("too many"),
                "{body}"
            );
            retry_after = Some(());
        }
        codes.push(code);
    }
    assert_eq!(codes[0], 401, "{codes:?}");
    let judged = codes.iter().filter(|&&c| c == 401).count();
    assert!(judged <= 2, "{judged} of 20 guesses judged: {codes:?}");
    assert!(retry_after.is_some(), "{codes:?}");
    // Three more judged guesses, each after the backoff ran out: the backoff
    // is then 0.8–1.6 s, so the checks below fall inside it even on a loaded
    // machine (at 0.1–0.2 s the right token could arrive after it), and the
    // 3 s wait at the end outlasts it.
    for judged_again in 0..3 {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
        while put_mode(&guess(100 + judged_again)).await.0 != 401 {
            assert!(
                tokio::time::Instant::now() < deadline,
                "the backoff never ended"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
    // The raw answer carries Retry-After.
    let mut s = tokio::net::TcpStream::connect(gw.addr()).await.unwrap();
    let req = format!(
        "PUT /api/mode HTTP/1.1\r\nHost: {}\r\nContent-Type: application/json\r\n\
         Authorization: Bearer nope\r\nContent-Length: 2\r\nConnection: close\r\n\r\n{{}}",
        gw.addr()
    );
    tokio::io::AsyncWriteExt::write_all(&mut s, req.as_bytes())
        .await
        .unwrap();
    let mut head = String::new();
    tokio::io::AsyncReadExt::read_to_string(&mut s, &mut head)
        .await
        .unwrap();
    assert!(head.starts_with("HTTP/1.1 429"), "{head}");
    assert!(
        head.to_ascii_lowercase().contains("retry-after: "),
        "{head}"
    );
    // The WebSocket: `?token=` and the auth message are throttled alike.
    let err = Ws::connect(gw.addr(), "?token=guess", &[]).await;
    assert!(err.is_err(), "a wrong token opened /ws while throttled");
    // Even the right token waits out the backoff: the guesser learns nothing.
    let right = format!("Bearer {token}");
    assert_eq!(put_mode(&right).await.0, 429);
    // The e-stop is never throttled.
    let (code, _) = gw.request("POST", "/api/estop", &[], None).await.unwrap();
    assert_eq!(code, 200);
    let (_, metrics) = gw.request("GET", "/metrics", &[], None).await.unwrap();
    let m = metrics.as_str().unwrap();
    assert!(metric(m, "teleop_auth_failures_total") >= 1.0, "{m}");
    assert!(metric(m, "teleop_auth_throttled_total") >= 18.0, "{m}");
    // Once the wait is over the right token works and clears the record.
    tokio::time::sleep(std::time::Duration::from_secs(3)).await;
    let (code, v) = put_mode(&right).await;
    assert_eq!(code, 200, "{v}");
}

/// Open `/ws` and never read a byte, with a tiny receive buffer.
fn silent_client(addr: SocketAddr) -> std::net::TcpStream {
    let sock = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    sock.connect(&addr.into()).unwrap();
    let mut s: std::net::TcpStream = sock.into();
    write!(
        s,
        "GET /ws HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    .unwrap();
    s
}

fn metric(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(name).and_then(|r| r.strip_prefix(' ')))
        .and_then(|v| v.parse().ok())
        .unwrap_or(f64::NAN)
}

#[tokio::test]
async fn a_client_that_never_reads_does_not_stop_the_others() {
    // A fast stream fills the silent client's socket within seconds.
    let dir = std::env::temp_dir().join(format!("teleop-e2e-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = dir.join("fast.toml");
    std::fs::write(
        &cfg,
        "[server]\ntelemetry_hz = 250.0\nws_buffer_frames = 4\n",
    )
    .unwrap();
    let gw = Gateway::start(
        GATEWAY,
        &[
            "--sim",
            "--sim-human",
            "idle",
            "--config",
            cfg.to_str().unwrap(),
        ],
    )
    .await
    .unwrap();
    let silent: Vec<_> = (0..3).map(|_| silent_client(gw.addr())).collect();
    let mut ws = gw.ws("").await.unwrap();
    // Until the server has lost frames to the silent clients, the reader keeps up.
    let deadline = Instant::now() + WAIT;
    let mut dropped = 0.0;
    while Instant::now() < deadline {
        for _ in 0..50 {
            ws.next_of("telemetry").await.unwrap();
        }
        let (_, Value::String(m)) = gw.request("GET", "/metrics", &[], None).await.unwrap() else {
            panic!("metrics not text")
        };
        dropped = metric(&m, "teleop_ws_frames_dropped_total");
        if dropped > 0.0 {
            break;
        }
    }
    assert!(
        dropped > 0.0,
        "the silent clients never lost a frame\n{}",
        gw.log()
    );
    // After the loss, the reading client still gets the stream at its rate.
    let start = Instant::now();
    let mut after = 0;
    while start.elapsed() < Duration::from_secs(1) {
        ws.next_of("telemetry").await.unwrap();
        after += 1;
    }
    assert!(
        after >= 50,
        "{after} frames in 1 s at 250 Hz next to silent clients"
    );
    let health = gw.get("/api/health").await.unwrap();
    assert!(
        num(&health["loop_hz"]) > 250.0,
        "the loop was slowed: {health}"
    );
    drop(silent);
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test]
async fn killing_the_car_endpoint_faults_and_commands_zero() {
    // A link-failure test: the shipped timing, not the relaxed one.
    let gw = Gateway::start_field(GATEWAY, &["--sim", "--sim-human", "browser"])
        .await
        .unwrap();
    let mut ws = gw.ws("").await.unwrap();
    arm_and_push(&mut ws, 0.2).await;
    ws.until("a command", |f| num(&f["v"]) > 0.05)
        .await
        .unwrap();

    let (status, v) = gw
        .request("POST", "/api/sim/vehicle/kill", &[], None)
        .await
        .unwrap();
    assert_eq!(status, 200, "{v}");
    let fault = ws
        .until("the vehicle link down", |f| {
            f["links"]["vehicle"]["up"] == false
        })
        .await
        .unwrap();
    let fault = if fault["state"] == "Fault" {
        fault
    } else {
        ws.until("Fault", |f| f["state"] == "Fault").await.unwrap()
    };
    assert_eq!(num(&fault["v"]), 0.0, "{fault}");
    assert_eq!(num(&fault["steer"]), 0.0, "{fault}");
    assert!(
        fault["reason"].as_str().unwrap().contains("vehicle"),
        "{fault}"
    );
    let event = ws.link_event("link_down", "vehicle").await.unwrap();
    assert_eq!(event["link"], "vehicle", "{event}");
    let health = gw.get("/api/health").await.unwrap();
    assert_eq!(
        (health["status"].as_str(), health["vehicle_link"].as_str()),
        (Some("degraded"), Some("down"))
    );
    // Reset is refused while the link is down.
    ws.send(&json!({"type": "reset"})).await.unwrap();
    let _ = ws.reply("reset").await.unwrap();
    gw.request("POST", "/api/estop", &[], None).await.unwrap();
    ws.until("latched", |f| f["estop"] == true).await.unwrap();
    ws.send(&json!({"type": "reset"})).await.unwrap();
    let refused = ws.reply("reset").await.unwrap();
    assert!(
        refused["error"].as_str().unwrap().contains("vehicle link"),
        "{refused}"
    );
}

#[tokio::test]
async fn sigterm_ends_the_process_cleanly() {
    let mut gw = Gateway::start(GATEWAY, &["--sim", "--sim-human", "script"])
        .await
        .unwrap();
    gw.get("/api/health").await.unwrap();
    let status = gw.terminate().await.unwrap();
    assert!(status.success(), "{status}");
}

#[tokio::test]
async fn a_panic_elsewhere_zeroes_the_outputs_and_ends_the_process() {
    let mut gw = Gateway::start(GATEWAY, &["--sim", "--sim-human", "script"])
        .await
        .unwrap();
    let (status, v) = gw
        .request("POST", "/api/sim/panic", &[], None)
        .await
        .unwrap();
    assert_eq!(status, 200, "{v}");
    let status = gw.wait().await.unwrap();
    assert_eq!(status.code(), Some(101), "{status}");
    tokio::time::sleep(Duration::from_millis(100)).await;
    let log = gw.log();
    assert!(log.contains("commanded to zero"), "{log}");
}

#[tokio::test]
async fn sim_scene_picks_the_world_and_a_bad_one_refuses_to_start() {
    let gw = Gateway::start(
        GATEWAY,
        &["--sim", "--sim-human", "idle", "--sim-scene", "obstacle"],
    )
    .await
    .unwrap();
    let scene = gw.get("/api/scene").await.unwrap();
    assert_eq!(scene["name"], "obstacle", "{scene}");
    let state = gw.get("/api/state").await.unwrap();
    assert_eq!(state["sim_human"], "idle", "{state}");
    drop(gw);
    let exe = GATEWAY;
    let out = tokio::process::Command::new(exe)
        .args([
            "--sim",
            "--bind",
            "127.0.0.1:0",
            "--sim-scene",
            "/nonexistent/scene.toml",
        ])
        .output()
        .await
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(out.stdout.is_empty());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--sim-scene"), "{err}");
}

/// Raise this process's descriptor limit to its hard limit (the test holds thousands of sockets).
fn raise_nofile() -> u64 {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit/setrlimit on a local struct; this process only.
    unsafe {
        libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim);
        lim.rlim_cur = lim.rlim_max;
        libc::setrlimit(libc::RLIMIT_NOFILE, &lim);
    }
    lim.rlim_cur
}

/// A TCP connection to `to` from the loopback address `from`.
async fn connect_from(
    from: std::net::Ipv4Addr,
    to: SocketAddr,
) -> std::io::Result<tokio::net::TcpStream> {
    let s = tokio::net::TcpSocket::new_v4()?;
    s.bind(SocketAddr::from((from, 0)))?;
    s.connect(to).await
}

/// `POST /api/estop` on a fresh connection from `from`; its status, within `WAIT`.
async fn estop_from(from: std::net::Ipv4Addr, to: SocketAddr) -> Option<u16> {
    use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
    let attempt = async {
        let mut s = connect_from(from, to).await.ok()?;
        let req = format!(
            "POST /api/estop HTTP/1.1\r\nHost: {to}\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
        );
        s.write_all(req.as_bytes()).await.ok()?;
        let mut head = [0u8; 12];
        s.read_exact(&mut head).await.ok()?;
        std::str::from_utf8(&head[9..12]).ok()?.parse().ok()
    };
    tokio::time::timeout(WAIT, attempt).await.ok().flatten()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_connections_over_every_cap_never_keep_a_fresh_estop_out() {
    use std::net::Ipv4Addr;
    let nofile = raise_nofile();
    // 18 attacking addresses of 260 idle connections each: over the
    // per-address cap (256) for each, over the global one (4096) in all.
    let (sources, per_source) = (18u8, 260usize);
    if nofile < 5000 {
        eprintln!("RLIMIT_NOFILE {nofile}: too few descriptors for this test here; skipped");
        return;
    }
    let gw = Gateway::start(GATEWAY, &["--sim", "--sim-human", "idle"])
        .await
        .unwrap();
    let addr = gw.addr();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let mut attackers = Vec::new();
    for i in 0..sources {
        let from = Ipv4Addr::new(127, 0, 1, i + 1);
        let stop = stop.clone();
        // Each keeps its connections open and replaces every one the gateway closes.
        attackers.push(tokio::spawn(async move {
            let mut held = Vec::with_capacity(per_source);
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                held.retain(|s: &tokio::net::TcpStream| {
                    let mut b = [0u8; 1];
                    !matches!(s.try_read(&mut b), Ok(0))
                });
                while held.len() < per_source {
                    match connect_from(from, addr).await {
                        Ok(s) => held.push(s),
                        Err(_) => break,
                    }
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }));
    }
    // Let the flood reach every cap (4,680 connections: slow on a busy machine).
    let deadline = Instant::now() + 6 * WAIT;
    loop {
        let (_, m) = gw.request("GET", "/metrics", &[], None).await.unwrap();
        if metric(m.as_str().unwrap(), "teleop_http_connections_evicted_total") >= 100.0 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "the flood never reached a cap: {m}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // Fresh e-stops from an attacking address and from one of its own: every one answered.
    let mut answered = 0;
    for n in 0..20 {
        let from = if n % 2 == 0 {
            Ipv4Addr::new(127, 0, 1, 1)
        } else {
            Ipv4Addr::new(127, 0, 2, 1)
        };
        assert_eq!(
            estop_from(from, addr).await,
            Some(200),
            "e-stop {n} from {from} not answered"
        );
        answered += 1;
    }
    assert_eq!(answered, 20);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for a in attackers {
        let _ = a.await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_estop_datagram_latches_and_nothing_sent_there_releases_it() {
    let cfg = e2e::gateway::TempConfig::write("[server]\nestop_udp = \"127.0.0.1:0\"\n").unwrap();
    let gw = Gateway::start(
        GATEWAY,
        &["--sim", "--sim-human", "idle", "--config", &cfg.path()],
    )
    .await
    .unwrap();
    let health = gw.get("/api/health").await.unwrap();
    let at: SocketAddr = health["estop_udp"]
        .as_str()
        .expect("no estop_udp in /api/health")
        .parse()
        .unwrap();
    assert_eq!(health["estop"], false, "{health}");
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(WAIT)).unwrap();
    // Noise changes nothing.
    for junk in [&b"hello"[..], b"", b"RESET", b"estop"] {
        sock.send_to(junk, at).unwrap();
    }
    // A flood of junk: the thread takes a bounded share, the rest waits or
    // is dropped by the kernel; the HTTP side keeps answering.
    for _ in 0..20_000 {
        let _ = sock.send_to(b"junk", at);
    }
    assert_eq!(gw.get("/api/health").await.unwrap()["estop"], false);
    // A stop behind the flood is taken (sent again until answered: the
    // kernel may have dropped one in a full buffer).
    let mut buf = [0u8; 16];
    sock.set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let mut answered = None;
    for _ in 0..100 {
        sock.send_to(b"ESTOP\n", at).unwrap();
        if let Ok((n, _)) = sock.recv_from(&mut buf) {
            answered = Some(buf[..n].to_vec());
            break;
        }
    }
    assert_eq!(answered.as_deref(), Some(&b"OK\n"[..]));
    assert_eq!(gw.get("/api/health").await.unwrap()["estop"], true);
    // Nothing on the datagram port can release it; only a reset can.
    for word in [&b"RESET"[..], b"ESTOP RESET", b"{\"type\":\"reset\"}"] {
        sock.send_to(word, at).unwrap();
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(gw.get("/api/state").await.unwrap()["estop"], true);
    let (_, m) = gw.request("GET", "/metrics", &[], None).await.unwrap();
    let m = m.as_str().unwrap();
    assert!(metric(m, "teleop_estop_udp_latched_total") >= 2.0, "{m}");
    assert!(metric(m, "teleop_estop_udp_ignored_total") >= 4.0, "{m}");
}

#[tokio::test]
async fn sigterm_at_any_moment_of_start_up_ends_the_process() {
    // The signal thread takes SIGTERM from the first instruction on: while
    // starting it must end the process as the default action would, never
    // leave it deaf to the service manager.
    for delay_ms in [0u64, 2, 10, 40, 150] {
        let mut child = tokio::process::Command::new(GATEWAY)
            .args(["--sim", "--sim-human", "idle", "--bind", "127.0.0.1:0"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        tokio::time::sleep(Duration::from_millis(delay_ms)).await;
        let pid = child.id().unwrap();
        let _ = std::process::Command::new("kill")
            .args(["-TERM", &pid.to_string()])
            .status();
        let status = tokio::time::timeout(WAIT, child.wait())
            .await
            .unwrap_or_else(|_| panic!("SIGTERM {delay_ms} ms after start left it running"))
            .unwrap();
        // 0: stopped cleanly after starting; 143 (128 + 15): still starting;
        // killed by it: before main took the signal at all.
        use std::os::unix::process::ExitStatusExt as _;
        assert!(
            status.success() || status.code() == Some(143) || status.signal() == Some(15),
            "{delay_ms} ms: {status:?}"
        );
    }
}

#[tokio::test]
async fn sigterm_to_a_thread_that_waits_with_signals_unblocked_still_stops_cleanly() {
    // The serial port's reader waits in ppoll with an empty signal mask:
    // a SIGTERM the kernel hands to that thread must still reach the signal
    // thread (latch, zero, a clean exit), not kill the process outright.
    let mut gw = Gateway::start(GATEWAY, &["--sim", "--sim-human", "idle"])
        .await
        .unwrap();
    gw.get("/api/health").await.unwrap();
    let pid = gw.pid().unwrap();
    let tid = std::fs::read_dir(format!("/proc/{pid}/task"))
        .unwrap()
        .filter_map(Result::ok)
        .find(|t| {
            std::fs::read_to_string(t.path().join("comm")).is_ok_and(|c| c.trim() == "arm-link")
        })
        .and_then(|t| t.file_name().to_str()?.parse::<libc::pid_t>().ok())
        .expect("an arm-link thread");
    let pid = libc::pid_t::try_from(pid).unwrap();
    // SAFETY: tgkill to a thread of our own child process.
    let rc = unsafe { libc::syscall(libc::SYS_tgkill, pid, tid, libc::SIGTERM) };
    assert_eq!(rc, 0, "tgkill: {}", std::io::Error::last_os_error());
    let status = gw.wait().await.unwrap();
    assert!(status.success(), "{status:?}\n{}", gw.log());
    assert!(
        gw.log().contains("stopping: commanding zero"),
        "{}",
        gw.log()
    );
}
