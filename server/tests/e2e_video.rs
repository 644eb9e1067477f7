//! The camera in the dashboard, in a real headless Chromium against the real
//! gateway (`--sim`): the simulated car renders its forward view with a
//! frame counter drawn in, the page shows each frame it is sent, and reads
//! the counter back from the pixels it displayed.
//!
//! Checks: every displayed frame is the one its header names (the counter
//! read from the canvas equals the frame's number), frames are displayed in
//! order, each has a capture time before its display time, the overlays
//! (frame age, speed and steering) are on the picture, `/api/video` sees the
//! page as a viewer with its bytes per second; and with the camera off the
//! panel says "no camera" while the rest of the dashboard keeps working.
//!
//! Without Chromium the test says so loudly and passes; under `CI=true` a
//! missing browser fails it.
#![allow(clippy::unwrap_used)]

use anyhow::{Context, Result, ensure};
use e2e::cdp::{Browser, in_browser};
use e2e::gateway::{Gateway, TempConfig, WAIT};
use serde_json::Value;

/// The binary cargo built for these tests.
const GATEWAY: &str = env!("CARGO_BIN_EXE_teleop-gateway");

fn text_of(id: &str) -> String {
    format!("(document.getElementById('{id}') || {{}}).textContent")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_camera_in_headless_chromium() {
    in_browser(|exe| async move { shows_each_frame(&exe).await }).await;
}

async fn shows_each_frame(exe: &std::path::Path) -> Result<()> {
    let cfg = TempConfig::write("[video]\nsim_resolution = \"320x240\"\nsim_fps = 15\n")?;
    let gw = Gateway::start(GATEWAY, &["--sim", "--config", &cfg.path()]).await?;
    let browser = Browser::launch(exe).await?;
    let page = browser.new_page().await?;
    page.set_viewport(1400, 1000, 1.0).await?;
    page.navigate(&format!("http://{}/?videolog", gw.addr()))
        .await?;
    page.wait_for(
        "window.dashboard && window.dashboard.video.log.length >= 40",
        WAIT * 2,
    )
    .await
    .context("the page never displayed 40 camera frames")?;
    let log = page
        .eval("JSON.stringify(window.dashboard.video.log)")
        .await?;
    let log: Vec<Value> = serde_json::from_str(log.as_str().unwrap_or("[]"))?;
    let counters = page.eval("window.dashboard.video.counters").await?;
    println!("frames on the page: {counters}");

    let num = |v: &Value, k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    let mut latencies = Vec::new();
    for pair in log.windows(2) {
        ensure!(
            num(&pair[1], "seq") > num(&pair[0], "seq"),
            "frames displayed out of order: {pair:?}"
        );
    }
    for f in &log {
        // The picture on the canvas is the frame the header named.
        ensure!(
            f["counter"].as_u64() == f["id"].as_u64(),
            "displayed counter {} for frame {}",
            f["counter"],
            f["id"]
        );
        let capture_ms = num(f, "capture_us") / 1000.0;
        let shown_ms = num(f, "shown_ms");
        // The browser's clock (`performance.timeOrigin + now()`, coarsened)
        // and the gateway's agree to a millisecond or so: 5 ms of slack.
        ensure!(
            capture_ms <= num(f, "received_ms") + 5.0 && num(f, "received_ms") <= shown_ms,
            "capture, arrival and display out of order: {f}"
        );
        latencies.push(shown_ms - capture_ms);
    }
    latencies.sort_by(f64::total_cmp);
    println!(
        "capture → display over {} frames: p50 {:.1} ms, max {:.1} ms (figures: cargo bench -p server --bench video)",
        latencies.len(),
        latencies[latencies.len() / 2],
        latencies[latencies.len() - 1]
    );

    // The overlays: the frame's age in a corner, the drive, and the panel not "no camera".
    let age = page
        .wait_for(
            &format!("{}.match(/^age \\d+ ms$/) && {0}", text_of("video-age")),
            WAIT,
        )
        .await?;
    let drive = page.eval(&text_of("video-drive")).await?;
    ensure!(
        drive
            .as_str()
            .is_some_and(|d| d.starts_with("v ") && d.contains("steer")),
        "drive overlay: {drive}"
    );
    let none_hidden = page
        .eval("document.querySelector('#video-box .video-none').hidden")
        .await?;
    ensure!(
        none_hidden == true,
        "the panel says no camera while frames come"
    );
    let stats = page
        .wait_for(
            &format!("{}.includes('fps') && {0}", text_of("video-stats")),
            WAIT,
        )
        .await?;
    println!("overlay {age}, {drive}; stats {stats}");

    // The gateway counts the page as a viewer, with its bytes per second.
    let v = gw.get("/api/video").await?;
    let viewers = v["viewers"].as_array().cloned().unwrap_or_default();
    ensure!(viewers.len() == 1, "{v}");
    ensure!(
        viewers[0]["bytes_per_s"].as_f64().is_some_and(|b| b > 0.0),
        "{v}"
    );
    ensure!(v["source"] == "sim camera 320x240 @ 15 fps", "{v}");
    let errors = browser.page_errors();
    ensure!(
        errors.is_empty(),
        "JavaScript errors on the page: {errors:#?}"
    );
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_camera_the_panel_says_so_and_the_rest_works() {
    in_browser(|exe| async move { no_camera(&exe).await }).await;
}

async fn no_camera(exe: &std::path::Path) -> Result<()> {
    let cfg = TempConfig::write("[video]\nsim_resolution = \"off\"\n")?;
    let gw = Gateway::start(GATEWAY, &["--sim", "--config", &cfg.path()]).await?;
    let browser = Browser::launch(exe).await?;
    let page = browser.new_page().await?;
    page.navigate(&format!("http://{}/", gw.addr())).await?;
    page.wait_for(&format!("{} === 'live'", text_of("st-ws")), WAIT)
        .await?;
    let t0 = page
        .wait_for(&format!("{} !== '' && {0}", text_of("ro-t")), WAIT)
        .await?;
    page.wait_for(&format!("{} !== {}", text_of("ro-t"), t0), WAIT)
        .await
        .context("telemetry stopped moving without a camera")?;
    let none = page
        .wait_for(
            "(() => { const n = document.querySelector('#video-box .video-none'); \
             return !n.hidden && n.textContent; })()",
            WAIT,
        )
        .await?;
    ensure!(none == "no camera", "panel says {none}");
    let v = gw.get("/api/video").await?;
    ensure!(v["camera"] == false && v["frames"] == 0, "{v}");
    let errors = browser.page_errors();
    ensure!(
        errors.is_empty(),
        "JavaScript errors on the page: {errors:#?}"
    );
    Ok(())
}

/// A `/ws/video` viewer that upgrades and then never reads nor acknowledges
/// (a tiny receive buffer, so what the gateway sends piles up at once).
fn silent_viewer(addr: std::net::SocketAddr) -> std::net::TcpStream {
    use std::io::{Read as _, Write as _};
    let sock = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    sock.connect(&addr.into()).unwrap();
    let mut s: std::net::TcpStream = sock.into();
    write!(
        s,
        "GET /ws/video HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    .unwrap();
    let mut head = [0u8; 12];
    s.read_exact(&mut head).unwrap();
    assert_eq!(&head, b"HTTP/1.1 101", "{}", String::from_utf8_lossy(&head));
    s
}

fn video_metric(m: &str, name: &str) -> f64 {
    m.lines()
        .find_map(|l| l.strip_prefix(name).and_then(|r| r.strip_prefix(' ')))
        .and_then(|v| v.parse().ok())
        .unwrap_or(f64::NAN)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn viewers_that_never_acknowledge_cannot_keep_the_operator_from_the_camera() {
    let token = "correct-horse-battery-staple";
    let gw = Gateway::start(GATEWAY, &["--sim", "--sim-human", "idle", "--token", token])
        .await
        .unwrap();
    let addr = gw.addr();
    // Every slot (8) taken by a viewer without the token that never reads.
    let silent: Vec<_> = (0..8).map(|_| silent_viewer(addr)).collect();
    let deadline = std::time::Instant::now() + WAIT;
    while gw.get("/api/video").await.unwrap()["viewers"]
        .as_array()
        .map_or(0, Vec::len)
        < 8
    {
        assert!(
            std::time::Instant::now() < deadline,
            "the eight never connected"
        );
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    // Another without the token: come back later.
    let refused = e2e::video::Viewer::connect(addr, "").await;
    assert!(refused.is_err(), "a ninth token-less viewer got a slot");
    // The operator: a slot at once, the oldest token-less viewer makes room.
    let mut op = e2e::video::Viewer::connect(addr, &format!("?token={token}"))
        .await
        .expect("the operator's viewer was refused");
    let frame = op.next_frame(WAIT).await.unwrap();
    assert!(frame.is_some(), "the operator's viewer got no frame");
    // The silent ones acknowledged nothing: closed within 5 s (and a little).
    let deadline = std::time::Instant::now() + 3 * WAIT;
    loop {
        let (_, m) = gw.request("GET", "/metrics", &[], None).await.unwrap();
        let m = m.as_str().unwrap().to_string();
        let (evicted, timed_out) = (
            video_metric(&m, "teleop_video_viewers_evicted_total"),
            video_metric(&m, "teleop_video_viewers_ack_timeouts_total"),
        );
        if evicted >= 1.0 && timed_out >= 7.0 {
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "evicted {evicted}, timed out {timed_out}"
        );
        tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    }
    // With the slots free again, a token-less viewer is welcome.
    assert!(e2e::video::Viewer::connect(addr, "").await.is_ok());
    drop(silent);
}
