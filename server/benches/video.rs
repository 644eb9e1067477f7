//! Camera latency, capture → display, in real headless Chromium: the
//! release `teleop-gateway --sim` (field timing) renders its camera with a
//! frame counter drawn in; each dashboard page (`/?videolog`) logs, per
//! frame it painted, the counter read back from its canvas, the capture
//! time from the frame's header and its own display time (same clock: one
//! machine). Per resolution, with 1 and then 5 pages watching; plus the
//! camera off. Beside each phase: the loop's per-second p99 lateness from
//! the telemetry and each viewer's bytes per second from `/api/video`.
//!
//! As root the bench runs itself inside a private network namespace with only
//! loopback, and adds the camera as a ROS 2 camera driver (`--sim-vehicle ros2`:
//! CompressedImage over DDS to the gateway's subscription).
//!
//! ```text
//! cargo bench -p server --bench video                 # 10 s per phase
//! TELEOP_VIDEO_S=30 cargo bench -p server --bench video
//! ```
//!
//! Without Chromium it says so and exits.

use std::time::{Duration, Instant};

use anyhow::{Context, Result, ensure};
use e2e::cdp::{Browser, Page};
use e2e::gateway::{Gateway, TempConfig, WAIT};
use serde_json::Value;

/// The binary cargo built for this bench.
const GATEWAY: &str = env!("CARGO_BIN_EXE_teleop-gateway");

struct Phase {
    name: String,
    latencies_ms: Vec<f64>,
    arrival_ms: Vec<f64>,
    unreadable: u64,
    mismatched: u64,
    fps_per_viewer: f64,
    kbps_per_viewer: f64,
    loop_p99_us: Vec<f64>,
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// The gateway `--sim` with `extra` arguments and `[video]` as given, field
/// timing, config file kept until dropped.
async fn gateway(extra: &[&str], video: &str) -> Result<(Gateway, TempConfig)> {
    // The pages behind the slow link reach the gateway under another port of 127.0.0.1.
    let cfg = TempConfig::write(&format!(
        "[server]\nallowed_hosts = [\"127.0.0.1\"]\n[video]\n{video}\n"
    ))?;
    let path = cfg.path();
    let mut args = vec!["--sim", "--config", &path];
    args.extend_from_slice(extra);
    let gw = Gateway::start_field(GATEWAY, &args).await?;
    Ok((gw, cfg))
}

/// Who watches in a phase.
#[derive(Clone, Copy)]
struct Viewers {
    /// Dashboard pages, each in a window of its own.
    pages: usize,
    /// Rust clients acknowledging each frame at once.
    network: usize,
    /// The pages' link, bytes per second back (`None`: loopback).
    link: Option<f64>,
    /// Whether a frame's id is the counter drawn in it (the simulator's
    /// camera straight into the gateway; over ROS 2 the id is a count).
    ids_are_counters: bool,
}

const PAGE: Viewers = Viewers {
    pages: 1,
    network: 0,
    link: None,
    ids_are_counters: true,
};

/// The loop's p99 lateness of the last second, µs.
async fn loop_p99(gw: &Gateway) -> Result<f64> {
    let s = gw.get("/api/state").await?;
    s["telemetry"]["loop"]["lateness_p99_us"]
        .as_f64()
        .context("no loop figures in /api/state")
}

/// A viewer that is not a browser: it acknowledges each frame as it arrives
/// (another machine's screen, as far as the gateway can tell).
fn network_viewer(addr: std::net::SocketAddr) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let Ok(mut v) = e2e::video::Viewer::connect(addr, "").await else {
            return;
        };
        while let Ok(Some(b)) = v.next_frame(WAIT).await {
            let seq = server::video::decode_header(&b).map_or(0, |(h, _)| h.seq);
            if v.shown(seq).await.is_err() {
                break;
            }
        }
    })
}

async fn phase(
    exe: &std::path::Path,
    gw: &Gateway,
    name: &str,
    who: Viewers,
    secs: f64,
) -> Result<Phase> {
    let (browsers, others, link_bytes_per_s) = (who.pages, who.network, who.link);
    let browser = Browser::launch(exe).await?;
    let page_addr = match link_bytes_per_s {
        Some(rate) => e2e::video::slow_link(gw.addr(), rate).await?,
        None => gw.addr(),
    };
    let network: Vec<_> = (0..others).map(|_| network_viewer(gw.addr())).collect();
    let mut pages: Vec<Page> = Vec::new();
    for _ in 0..browsers.max(1) {
        // Each viewer a window of its own: a background tab paints nothing and so asks for nothing.
        let page = browser.new_window().await?;
        page.set_viewport(1400, 1000, 1.0).await?;
        page.navigate(&format!("http://{page_addr}/?videolog"))
            .await?;
        pages.push(page);
    }
    let video = gw.get("/api/video").await?;
    let camera = video["camera"] == true;
    if camera {
        for p in &pages {
            p.wait_for(
                "window.dashboard && window.dashboard.video.log.length > 5",
                WAIT,
            )
            .await?;
        }
    }
    // Warm, then measure from a clean log.
    tokio::time::sleep(Duration::from_secs(2)).await;
    for p in &pages {
        p.eval("window.dashboard.video.log.length = 0").await?;
    }
    let t0 = Instant::now();
    let mut loop_p99_us = Vec::new();
    let mut rates = Vec::new();
    while t0.elapsed().as_secs_f64() < secs {
        tokio::time::sleep(Duration::from_secs(1)).await;
        loop_p99_us.push(loop_p99(gw).await?);
        let v = gw.get("/api/video").await?;
        for w in v["viewers"].as_array().into_iter().flatten() {
            rates.push((
                w["fps"].as_f64().unwrap_or(0.0),
                w["bytes_per_s"].as_f64().unwrap_or(0.0),
            ));
        }
    }
    let mut latencies_ms = Vec::new();
    let mut arrival_ms = Vec::new();
    let (mut unreadable, mut mismatched) = (0, 0);
    for p in &pages {
        let log = p.eval("JSON.stringify(window.dashboard.video.log)").await?;
        let log: Vec<Value> = serde_json::from_str(log.as_str().unwrap_or("[]"))?;
        let mut last_counter = None;
        for f in log {
            // "Wrong": not the frame its header named, or (over ROS 2) not newer than the last.
            match f["counter"].as_u64() {
                None => unreadable += 1,
                Some(c) if who.ids_are_counters && Some(c) != f["id"].as_u64() => mismatched += 1,
                Some(c) if last_counter.is_some_and(|l| c <= l) => mismatched += 1,
                Some(_) => {}
            }
            last_counter = f["counter"].as_u64().or(last_counter);
            let capture_ms = f["capture_us"].as_f64().unwrap_or(f64::NAN) / 1000.0;
            latencies_ms.push(f["shown_ms"].as_f64().unwrap_or(f64::NAN) - capture_ms);
            arrival_ms.push(f["received_ms"].as_f64().unwrap_or(f64::NAN) - capture_ms);
        }
    }
    for n in network {
        n.abort();
    }
    latencies_ms.sort_by(f64::total_cmp);
    arrival_ms.sort_by(f64::total_cmp);
    loop_p99_us.sort_by(f64::total_cmp);
    let n = rates.len().max(1) as f64;
    let errors = browser.page_errors();
    ensure!(errors.is_empty(), "page errors: {errors:?}");
    Ok(Phase {
        name: name.into(),
        latencies_ms,
        arrival_ms,
        unreadable,
        mismatched,
        fps_per_viewer: rates.iter().map(|r| r.0).sum::<f64>() / n,
        kbps_per_viewer: rates.iter().map(|r| r.1).sum::<f64>() / n / 1e3,
        loop_p99_us,
    })
}

async fn run(exe: &std::path::Path, secs: f64, ros2: bool) -> Result<()> {
    let mut phases = Vec::new();
    {
        let (gw, _cfg) = gateway(&[], "sim_resolution = \"off\"").await?;
        eprintln!("camera off, 1 page, {secs} s ...");
        phases.push(phase(exe, &gw, "camera off, 1 page", PAGE, secs).await?);
    }
    for (res, fps) in [("320x240", 15), ("640x480", 30)] {
        let video = format!("sim_resolution = \"{res}\"\nsim_fps = {fps}");
        let (gw, _cfg) = gateway(&[], &video).await?;
        for (who, what) in [
            (PAGE, "1 viewer (the page)"),
            (
                Viewers { network: 4, ..PAGE },
                "5 viewers: the page + 4 network viewers",
            ),
            (
                Viewers { pages: 5, ..PAGE },
                "5 viewers: 5 pages on this machine",
            ),
            // The whole page (telemetry too, about 100 kB/s of it) over 2 Mbit/s.
            (
                Viewers {
                    link: Some(250_000.0),
                    ..PAGE
                },
                "1 viewer over a 2 Mbit/s link",
            ),
        ] {
            eprintln!("{res} @ {fps} fps, {what}, {secs} s ...");
            let name = format!("{res} @ {fps} fps, {what}");
            phases.push(phase(exe, &gw, &name, who, secs).await?);
        }
        // The camera as a ROS 2 camera driver, CompressedImage over DDS on
        // loopback (inside this bench's private network namespace).
        if ros2 {
            let (gw, _cfg) = gateway(&["--sim-vehicle", "ros2"], &video).await?;
            eprintln!("{res} @ {fps} fps over ROS 2, 1 page, {secs} s ...");
            let name = format!("{res} @ {fps} fps over ROS 2 (DDS), 1 viewer (the page)");
            let who = Viewers {
                ids_are_counters: false,
                ..PAGE
            };
            phases.push(phase(exe, &gw, &name, who, secs).await?);
        }
    }
    println!(
        "Capture → display in headless Chromium, release gateway --sim, field timing, {secs} s per phase:\n"
    );
    println!(
        "| phase | frames shown | p50 ms | p99 ms | max ms | of which capture → arrival, p50 ms | counter unreadable / wrong | fps per viewer | kB/s per viewer | loop p99 per 1 s window, µs: median / worst |"
    );
    println!("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |");
    for p in &phases {
        let l = &p.latencies_ms;
        let shown = if l.is_empty() {
            "—".to_string()
        } else {
            l.len().to_string()
        };
        let ms = |q: f64| {
            if l.is_empty() {
                "—".to_string()
            } else {
                format!("{:.1}", quantile(l, q))
            }
        };
        println!(
            "| {} | {} | {} | {} | {} | {} | {} / {} | {:.1} | {:.0} | {:.0} / {:.0} |",
            p.name,
            shown,
            ms(0.5),
            ms(0.99),
            ms(1.0),
            if p.arrival_ms.is_empty() {
                "—".to_string()
            } else {
                format!("{:.1}", quantile(&p.arrival_ms, 0.5))
            },
            p.unreadable,
            p.mismatched,
            p.fps_per_viewer,
            p.kbps_per_viewer,
            quantile(&p.loop_p99_us, 0.5),
            quantile(&p.loop_p99_us, 1.0),
        );
    }
    Ok(())
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> Result<()> {
    // `cargo test --benches` runs this without `--bench`; only measure under `cargo bench`.
    if !std::env::args().any(|a| a == "--bench") {
        return Ok(());
    }
    let Some(exe) = Browser::find() else {
        eprintln!("chromium not found: video latency not measured");
        return Ok(());
    };
    // DDS discovery is multicast: as root, run the whole bench again inside a
    // private network namespace with only loopback, where the ROS 2 phases may run.
    const IN_NETNS: &str = "TELEOP_TEST_IN_NETNS";
    let in_netns = std::env::var_os(IN_NETNS).is_some();
    if !in_netns && is_root() {
        let script = "ip link set lo up && ip link set lo multicast on && \
                      ip route add 224.0.0.0/4 dev lo && exec \"$0\" \"$@\"";
        let status = std::process::Command::new("unshare")
            .args(["--net", "--", "sh", "-c", script])
            .arg(std::env::current_exe()?)
            .args(std::env::args().skip(1))
            .env(IN_NETNS, "1")
            .status()
            .context("unshare")?;
        std::process::exit(status.code().unwrap_or(1));
    }
    if !in_netns {
        eprintln!("not root: the ROS 2 phases need a private network namespace and are skipped");
    }
    let secs: f64 = std::env::var("TELEOP_VIDEO_S")
        .ok()
        .map(|s| s.parse().context("TELEOP_VIDEO_S"))
        .transpose()?
        .unwrap_or(10.0);
    run(&exe, secs, in_netns).await
}

/// Whether this process runs as root (from `/proc`, no libc call).
fn is_root() -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("Uid:"))
                .map(|l| l.split_whitespace().nth(1) == Some("0"))
        })
        .unwrap_or(false)
}
