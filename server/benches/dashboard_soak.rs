//! Dashboard soak: the page on a live `--sim --sim-human script` gateway for
//! a while, in headless Chromium. Reports the JS heap after a forced GC and
//! the DOM size at the start and the end (fixed-size buffers: they must not
//! grow), and the cost of one redraw (charts, map, handle).
//!
//!     cargo bench -p server --bench dashboard_soak            # 60 s
//!     TELEOP_SOAK_S=600 cargo bench -p server --bench dashboard_soak
//!
//! Without Chromium it says so and exits.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use e2e::cdp::{Browser, Page};
use e2e::gateway::{Gateway, WAIT};
use serde_json::{Value, json};

/// The binary cargo built for this bench.
const GATEWAY: &str = env!("CARGO_BIN_EXE_teleop-gateway");

#[derive(Debug)]
struct Sample {
    at_s: f64,
    heap_mb: f64,
    dom_nodes: f64,
    frames: f64,
    draws: f64,
    draw_ms_total: f64,
    draw_ms_max: f64,
    /// Renderer main-thread busy time so far, s (CDP `Performance` metrics).
    task_s: f64,
    /// Of which running JavaScript, s.
    script_s: f64,
    /// Of which layout, s.
    layout_s: f64,
    /// Of which style recalculation, s.
    style_s: f64,
}

async fn sample(page: &Page, start: Instant) -> Result<Sample> {
    page.call("HeapProfiler.collectGarbage", json!({})).await?;
    let heap = page.call("Runtime.getHeapUsage", json!({})).await?;
    let v: Value = page
        .eval(
            "(() => { const s = window.dashboard.stats; \
             return [document.getElementsByTagName('*').length, s.frames, s.draws, s.drawMsTotal, s.drawMsMax]; })()",
        )
        .await?;
    let f = |i: usize| v[i].as_f64().unwrap_or(f64::NAN);
    let metrics = page.call("Performance.getMetrics", json!({})).await?;
    let metric = |name: &str| {
        metrics["metrics"]
            .as_array()
            .and_then(|m| m.iter().find(|x| x["name"] == name))
            .and_then(|x| x["value"].as_f64())
            .unwrap_or(f64::NAN)
    };
    Ok(Sample {
        at_s: start.elapsed().as_secs_f64(),
        heap_mb: heap["usedSize"].as_f64().unwrap_or(f64::NAN) / 1e6,
        dom_nodes: f(0),
        frames: f(1),
        draws: f(2),
        draw_ms_total: f(3),
        draw_ms_max: f(4),
        task_s: metric("TaskDuration"),
        script_s: metric("ScriptDuration"),
        layout_s: metric("LayoutDuration"),
        style_s: metric("RecalcStyleDuration"),
    })
}

async fn run(exe: &std::path::Path, secs: u64) -> Result<()> {
    let gw = Gateway::start(GATEWAY, &["--sim", "--sim-human", "script"]).await?;
    let browser = Browser::launch(exe).await?;
    let page = browser.new_page().await?;
    page.set_viewport(1400, 1000, 1.0).await?;
    page.call("HeapProfiler.enable", json!({})).await?;
    page.call("Performance.enable", json!({})).await?;
    page.navigate(&format!("http://{}/", gw.addr())).await?;
    page.wait_for(
        "document.getElementById('st-ws').textContent === 'live'",
        WAIT,
    )
    .await?;
    let start = Instant::now();
    // Let the charts fill their windows before the first sample, then sample
    // five more times: a leak grows steadily, warm-up levels off.
    tokio::time::sleep(Duration::from_secs(10.min(secs / 2))).await;
    let mut samples = vec![sample(&page, start).await?];
    let first_s = samples[0].at_s;
    for i in 1..=5u32 {
        let due = first_s + (secs as f64 - first_s) * f64::from(i) / 5.0;
        tokio::time::sleep(Duration::from_secs_f64(
            (due - start.elapsed().as_secs_f64()).max(0.0),
        ))
        .await;
        samples.push(sample(&page, start).await?);
    }
    let (a, b) = (&samples[0], &samples[samples.len() - 1]);
    let rate = (b.frames - a.frames) / (b.at_s - a.at_s);
    let draw_avg = (b.draw_ms_total - a.draw_ms_total) / (b.draws - a.draws);
    let draws_per_s = (b.draws - a.draws) / (b.at_s - a.at_s);
    println!("dashboard soak, {secs} s on --sim --sim-human script:");
    println!("  telemetry frames/s received   {rate:.1}");
    println!("  redraws/s                     {draws_per_s:.1}");
    println!(
        "  redraw cost, mean / max       {draw_avg:.2} ms / {:.2} ms",
        b.draw_ms_max
    );
    let span = b.at_s - a.at_s;
    println!(
        "  renderer main thread busy     {:.0} % (JavaScript {:.0} %, layout {:.0} %, style {:.0} %)",
        100.0 * (b.task_s - a.task_s) / span,
        100.0 * (b.script_s - a.script_s) / span,
        100.0 * (b.layout_s - a.layout_s) / span,
        100.0 * (b.style_s - a.style_s) / span
    );
    println!(
        "  {:>8} {:>14} {:>12}",
        "t, s", "heap (GC), MB", "DOM elements"
    );
    for s in &samples {
        println!("  {:>8.0} {:>14.2} {:>12}", s.at_s, s.heap_mb, s.dom_nodes);
    }
    let errors = browser.page_errors();
    anyhow::ensure!(errors.is_empty(), "page errors: {errors:?}");
    Ok(())
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> Result<()> {
    // `cargo test --benches` passes `--bench`-less args; only run under `cargo bench`.
    if !std::env::args().any(|a| a == "--bench") {
        return Ok(());
    }
    let Some(exe) = Browser::find() else {
        eprintln!("chromium not found: dashboard soak not run");
        return Ok(());
    };
    let secs: u64 = std::env::var("TELEOP_SOAK_S")
        .ok()
        .map(|s| s.parse().context("TELEOP_SOAK_S"))
        .transpose()?
        .unwrap_or(60);
    run(&exe, secs).await
}
