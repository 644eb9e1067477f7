//! `/ws/video` against the real bound server: latest frame wins, per viewer.
//!
//! The gateway runs on the real drivers configured for absent hardware
//! (links down, no camera); these tests hand its video hub real JPEGs that
//! the simulator's camera renders, with the frame counter drawn into them,
//! and read them back over a real WebSocket on loopback.
#![cfg(feature = "sim")]
#![allow(clippy::unwrap_used)]

mod common;
use common::{ws_request, ws_status};

use std::sync::Arc;
use std::time::{Duration, Instant};

use drivers::video::{VideoError, VideoFrame};
use e2e::video::{Viewer, counter_in};
use server::gateway::Running;
use server::video::{Header, decode_header};
use sim::camera::{Camera, CameraParams};
use sim::scene::Scene;
use tokio_tungstenite::tungstenite::Message;

/// Generous: this box is shared; only "never" is a failure.
const WAIT: Duration = Duration::from_secs(10);

/// Renders the indoor scene's view with `counter` drawn in, as JPEG.
struct Renderer {
    camera: Camera,
    segments: Vec<sim::scene::Segment>,
    walls: usize,
    pose: [f64; 3],
}

impl Renderer {
    fn new(width: u32, height: u32) -> Self {
        let scene = Scene::indoor();
        Self {
            camera: Camera::new(CameraParams {
                width,
                height,
                ..CameraParams::default()
            })
            .unwrap(),
            segments: scene.segments(),
            walls: scene.walls.len(),
            pose: scene.start,
        }
    }

    fn frame(&mut self, counter: u32) -> VideoFrame {
        let jpeg = self
            .camera
            .capture(&self.segments, self.walls, self.pose, counter)
            .unwrap()
            .to_vec();
        let now = unix_ns();
        VideoFrame::checked(u64::from(counter), now, now, None, &jpeg, 1 << 20).unwrap()
    }
}

/// Publishes to the hub at 30 frames a second from a thread of its own
/// until dropped: ten frames rendered once (a debug build renders 640×480
/// slower than that), numbered 0–9 in picture and header, stamped as sent.
struct Publisher {
    stop: Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Publisher {
    fn start(hub: Arc<server::video::VideoHub>, width: u32, height: u32) -> Self {
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut cam = Renderer::new(width, height);
            let frames: Vec<VideoFrame> = (0..10).map(|c| cam.frame(c)).collect();
            for f in frames.iter().cycle() {
                if flag.load(std::sync::atomic::Ordering::Relaxed) {
                    break;
                }
                let mut f = f.clone();
                f.capture_unix_ns = unix_ns();
                f.received_unix_ns = f.capture_unix_ns;
                hub.publish(f);
                std::thread::sleep(Duration::from_millis(33));
            }
        });
        Self {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for Publisher {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

async fn viewer(g: &Running) -> Viewer {
    Viewer::connect(g.addr, "").await.unwrap()
}

async fn viewer_with_window(g: &Running, window: u32) -> Viewer {
    Viewer::connect(g.addr, &format!("?window={window}"))
        .await
        .unwrap()
}

/// The next frame's header and JPEG (status texts are skipped), or `None` within `within`.
async fn next_frame(ws: &mut Viewer, within: Duration) -> Option<(Header, Vec<u8>)> {
    let b = ws.next_frame(within).await.unwrap()?;
    let (h, jpeg) = decode_header(&b).expect("a TVF1 header");
    Some((h, jpeg.to_vec()))
}

async fn shown(ws: &mut Viewer, seq: u64) {
    ws.shown(seq).await.unwrap();
}

#[tokio::test]
async fn a_viewer_with_no_credit_left_gets_nothing_and_then_the_newest_frame() {
    let g = common::gateway(None).await;
    let hub = g.shared.video.clone();
    let mut cam = Renderer::new(320, 240);
    let mut ws = viewer_with_window(&g, 2).await;

    // With ?window=2, two frames may be unacknowledged.
    hub.publish(cam.frame(100));
    let (a, jpeg) = next_frame(&mut ws, WAIT).await.expect("the first frame");
    assert_eq!(
        (a.seq, a.id, a.width, a.height, a.skipped),
        (1, 100, 320, 240, 0)
    );
    assert_eq!(
        counter_in(&jpeg),
        Some(100),
        "the frame is the one its header says"
    );
    hub.publish(cam.frame(101));
    let (b, _) = next_frame(&mut ws, WAIT).await.expect("the second frame");
    assert_eq!(b.seq, 2);

    // With none acknowledged, three more come and go unsent.
    for c in 102..105 {
        hub.publish(cam.frame(c));
    }
    assert!(
        next_frame(&mut ws, Duration::from_millis(400))
            .await
            .is_none(),
        "a viewer without credit was sent a frame"
    );

    // One acknowledgement: the newest, not the oldest unsent, with the skipped counted.
    shown(&mut ws, 1).await;
    let (c, jpeg) = next_frame(&mut ws, WAIT)
        .await
        .expect("a frame after the ack");
    assert_eq!((c.seq, c.id, c.skipped), (5, 104, 2));
    assert_eq!(counter_in(&jpeg), Some(104));
    assert!(c.capture_unix_us <= c.sent_unix_us);
    g.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_viewer_gets_fewer_frames_not_older_ones() {
    let g = common::gateway(None).await;
    let hub = g.shared.video.clone();
    // 30 frames a second for the whole test, from a thread of its own.
    let camera = Publisher::start(hub.clone(), 320, 240);
    let mut fast = viewer(&g).await;
    let mut slow = viewer(&g).await;
    let fast_task = tokio::spawn(async move {
        let mut got = Vec::new();
        let until = Instant::now() + Duration::from_secs(3);
        while Instant::now() < until {
            let Some((h, _)) = next_frame(&mut fast, WAIT).await else {
                break;
            };
            shown(&mut fast, h.seq).await;
            got.push(h);
        }
        got
    });
    // The slow one takes 300 ms per frame. Frame i goes out on the credit that
    // the acknowledgement of frame i − WINDOW gave back, so it is at least as
    // new as the newest frame at the time of that acknowledgement.
    let window = server::video::DEFAULT_WINDOW as usize;
    let mut slow_got = Vec::new();
    let mut newest_at_ack = Vec::new();
    let until = Instant::now() + Duration::from_secs(3);
    while Instant::now() < until {
        let (h, jpeg) = next_frame(&mut slow, WAIT)
            .await
            .expect("frames keep coming");
        let i = slow_got.len();
        if i >= window {
            let newest = newest_at_ack[i - window];
            assert!(
                h.seq >= newest,
                "frame {} sent on the credit of an ack when {newest} was the newest",
                h.seq
            );
        }
        assert_eq!(counter_in(&jpeg).map(u64::from), Some(h.id));
        slow_got.push(h);
        tokio::time::sleep(Duration::from_millis(300)).await;
        newest_at_ack.push(hub.frames());
        shown(&mut slow, h.seq).await;
    }
    let fast_got = fast_task.await.unwrap();
    drop(camera);

    assert!(
        slow_got.len() * 2 < fast_got.len(),
        "slow {} frames, fast {}",
        slow_got.len(),
        fast_got.len()
    );
    let skipped: u64 = slow_got.iter().map(|h| u64::from(h.skipped)).sum();
    assert!(skipped > 0, "the slow viewer skipped nothing");
    for w in slow_got.windows(2).chain(fast_got.windows(2)) {
        assert_eq!(
            w[1].seq,
            w[0].seq + 1 + u64::from(w[1].skipped),
            "skips counted exactly"
        );
    }
    g.stop().await;
}

#[tokio::test]
async fn api_video_shows_the_source_and_each_viewer_s_bytes() {
    let g = common::gateway(None).await;
    let hub = g.shared.video.clone();
    let (s, v) = common::call(&g, get("/api/video")).await;
    assert_eq!(s, 200);
    assert_eq!(v["camera"], false, "{v}");
    assert_eq!(v["frames"], 0);

    let mut ws = viewer(&g).await;
    let mut cam = Renderer::new(640, 480);
    let mut bytes = 0;
    for c in 0..3 {
        hub.publish(cam.frame(c));
        let (h, jpeg) = next_frame(&mut ws, WAIT).await.unwrap();
        bytes += jpeg.len() + server::video::HEADER_LEN;
        shown(&mut ws, h.seq).await;
    }
    // Viewer figures are refreshed every second.
    let deadline = Instant::now() + WAIT;
    let v = loop {
        let (_, v) = common::call(&g, get("/api/video")).await;
        if v["viewers"][0]["frames"] == 3 {
            break v;
        }
        assert!(Instant::now() < deadline, "viewer figures never came: {v}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(v["camera"], true);
    assert_eq!(
        (v["width"].as_u64(), v["height"].as_u64()),
        (Some(640), Some(480))
    );
    assert_eq!(v["frames"], 3);
    assert_eq!(v["viewers"][0]["bytes"].as_u64(), Some(bytes as u64));

    // A refusal changes nothing but the counter.
    hub.offer(Err(VideoError::NotJpeg("format \"png\"".into())));
    let (_, v) = common::call(&g, get("/api/video")).await;
    assert_eq!(
        (v["frames"].as_u64(), v["refused"].as_u64()),
        (Some(3), Some(1))
    );
    let (_, m) = common::call(&g, get("/metrics")).await;
    let m = m.as_str().unwrap().to_string();
    assert!(m.contains("teleop_video_refused_total 1"), "{m}");
    assert!(m.contains("teleop_video_sent_frames_total 3"), "{m}");
    assert!(m.contains("teleop_video_viewers 1"), "{m}");
    g.stop().await;
}

#[tokio::test]
async fn a_viewer_may_widen_its_window_mid_stream() {
    let g = common::gateway(None).await;
    let hub = g.shared.video.clone();
    let mut cam = Renderer::new(320, 240);
    let mut ws = viewer(&g).await;
    hub.publish(cam.frame(1));
    let (a, _) = next_frame(&mut ws, WAIT).await.expect("the first frame");
    // One frame of credit, spent: nothing more until it is given back…
    hub.publish(cam.frame(2));
    assert!(
        next_frame(&mut ws, Duration::from_millis(300))
            .await
            .is_none()
    );
    // …or the window widened: the newest comes at once, and then no more.
    ws.send_text(r#"{"type":"window","frames":2}"#.into())
        .await
        .unwrap();
    let (b, _) = next_frame(&mut ws, WAIT)
        .await
        .expect("a frame on the wider window");
    assert_eq!((a.id, b.id), (1, 2));
    hub.publish(cam.frame(3));
    assert!(
        next_frame(&mut ws, Duration::from_millis(300))
            .await
            .is_none()
    );
    // A window out of range is refused; the stream goes on as it was.
    ws.send_text(r#"{"type":"window","frames":9}"#.into())
        .await
        .unwrap();
    loop {
        match ws.next_message(WAIT).await.unwrap() {
            Some(Message::Text(t)) if t.contains("\"error\"") => break,
            Some(_) => {}
            None => panic!("no answer to a bad window"),
        }
    }
    shown(&mut ws, a.seq).await;
    let (c, _) = next_frame(&mut ws, WAIT)
        .await
        .expect("a frame after an ack");
    assert_eq!(c.id, 3);
    g.stop().await;
}

#[tokio::test]
async fn a_frame_left_by_a_camera_long_silent_is_not_shown_to_a_new_viewer() {
    let g = common::gateway(None).await;
    let hub = g.shared.video.clone();
    let mut cam = Renderer::new(320, 240);
    let mut old = cam.frame(1);
    old.received_unix_ns -= 10_000_000_000;
    old.capture_unix_ns -= 10_000_000_000;
    hub.publish(old);
    let mut ws = viewer(&g).await;
    assert!(
        next_frame(&mut ws, Duration::from_millis(300))
            .await
            .is_none(),
        "a 10 s old frame was sent to a new viewer"
    );
    hub.publish(cam.frame(2));
    let (h, _) = next_frame(&mut ws, WAIT).await.expect("a fresh frame");
    assert_eq!(h.id, 2);
    g.stop().await;
}

#[tokio::test]
async fn bad_messages_get_an_answer_and_the_stream_goes_on() {
    let g = common::gateway(None).await;
    let hub = g.shared.video.clone();
    let mut cam = Renderer::new(320, 240);
    let mut ws = viewer(&g).await;
    ws.send_text("{not json".into()).await.unwrap();
    ws.send_text(r#"{"type":"more"}"#.into()).await.unwrap();
    let mut errors = 0;
    while errors < 2 {
        match ws.next_message(WAIT).await.unwrap() {
            Some(Message::Text(t)) if t.contains("\"error\"") => errors += 1,
            Some(_) => {}
            None => panic!("no answer to a bad message"),
        }
    }
    hub.publish(cam.frame(7));
    let (h, _) = next_frame(&mut ws, WAIT)
        .await
        .expect("frames after bad messages");
    assert_eq!(h.id, 7);
    // Anything over 1 KiB closes with 1009.
    ws.send_text("x".repeat(2048)).await.unwrap();
    let mut code = None;
    while let Ok(Some(m)) = ws.next_message(WAIT).await {
        if let Message::Close(Some(f)) = m {
            code = Some(u16::from(f.code));
            break;
        }
    }
    assert_eq!(code, Some(1009));
    g.stop().await;
}

fn get(uri: &str) -> axum::http::Request<axum::body::Body> {
    axum::http::Request::get(uri)
        .body(axum::body::Body::empty())
        .unwrap()
}

#[tokio::test]
async fn the_upgrade_follows_the_rules_of_ws() {
    let g = common::gateway(Some("s3cret")).await;
    let (addr, own_host) = (g.addr, g.addr.to_string());
    let code = |path: &'static str, host: String, origin: Option<&'static str>| async move {
        ws_status(ws_request(addr, path, &host, origin)).await
    };
    let evil_host = format!("evil.example:{}", addr.port());
    assert_eq!(code("/ws/video", evil_host, None).await, 421);
    assert_eq!(
        code("/ws/video", own_host.clone(), Some("http://evil.example")).await,
        403
    );
    assert_eq!(
        code("/ws/video?token=nope", own_host.clone(), None).await,
        401
    );
    for bad in [
        "/ws/video?window=0",
        "/ws/video?window=5",
        "/ws/video?window=lots",
    ] {
        assert_eq!(code(bad, own_host.clone(), None).await, 400, "{bad}");
    }
    // One wrong token: this address may try again 100 ms later.
    tokio::time::sleep(Duration::from_millis(150)).await;
    let own_page = format!("http://{addr}");
    assert_eq!(
        ws_status(ws_request(
            addr,
            "/ws/video?token=s3cret",
            &own_host,
            Some(&own_page)
        ))
        .await,
        101
    );
    // Viewing, like telemetry, needs no token.
    assert_eq!(
        code("/ws/video?window=4", own_host.clone(), None).await,
        101
    );

    // The viewer cap: the ninth of eight is told to come back later.
    let mut open = Vec::new();
    for _ in 0..8 {
        open.push(viewer(&g).await);
    }
    let deadline = Instant::now() + WAIT;
    while g.shared.video.status(true)["viewers"]
        .as_array()
        .map_or(0, Vec::len)
        < 8
    {
        assert!(Instant::now() < deadline);
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(code("/ws/video", own_host, None).await, 503);
    drop(open);
    g.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_a_link_slower_than_the_camera_frames_are_skipped_not_queued() {
    let g = common::gateway(None).await;
    let hub = g.shared.video.clone();
    // 640×480 at 30 fps is about 0.5 MB/s; the link carries 60 kB/s.
    let camera = Publisher::start(hub.clone(), 640, 480);
    let via = e2e::video::slow_link(g.addr, 60_000.0).await.unwrap();
    let mut v = Viewer::connect_via(via, g.addr).await.unwrap();
    // How far behind the newest frame each arriving frame is, in frames.
    let mut behind = Vec::new();
    let mut skipped = 0;
    let until = Instant::now() + Duration::from_secs(4);
    while Instant::now() < until {
        let (h, jpeg) = next_frame(&mut v, WAIT)
            .await
            .expect("frames over the slow link");
        behind.push(hub.frames().saturating_sub(h.seq));
        skipped += u64::from(h.skipped);
        assert_eq!(counter_in(&jpeg).map(u64::from), Some(h.id));
        shown(&mut v, h.seq).await;
    }
    drop(camera);
    let produced = hub.frames();
    println!(
        "{} of {produced} frames over the slow link, {skipped} skipped; frames behind the newest on arrival: {behind:?}",
        behind.len()
    );
    assert!(
        skipped > 0 && behind.len() < produced as usize / 2,
        "fewer frames"
    );
    // A queue behind TCP would fall further behind with every frame (by
    // now about 100 frames); with one frame of credit it stays bounded.
    // (A frame in flight at 60 kB/s is about 0.25 s: some 6 frames of this camera.)
    // Medians: one scheduling stall of this shared machine is one late sample, not a trend.
    let median = |s: &[u64]| {
        let mut v = s.to_vec();
        v.sort_unstable();
        v.get(v.len() / 2).copied().unwrap_or(0)
    };
    let early = median(&behind[..behind.len() / 2]);
    let late = median(&behind[behind.len() * 3 / 4..]);
    assert!(late <= early + 6, "falling behind: {behind:?}");
    let worst = behind.iter().max().copied().unwrap_or(0);
    assert!(
        worst <= 60,
        "a frame arrived {worst} frames behind the newest: {behind:?}"
    );
    g.stop().await;
}
