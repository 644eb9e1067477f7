//! The recorder and the what-if, on `--sim` in process: loop lateness at
//! 1 kHz without recording, with recording, and with recording while a
//! 20-candidate what-if sweep runs (three gateway runs in one bench run);
//! the recorder's bytes per second and CPU; the latency of one prediction
//! over HTTP and of a 20-candidate sweep. Thread CPU is read per thread
//! from `/proc/self/task`.
//!
//!     cargo bench -p server --bench record_whatif                 # 10 s per run
//!     cargo bench -p server --bench record_whatif -- --secs 30

mod common;
use common::thread_cpu;

use std::io::{Read as _, Write as _};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result};
use hdrhistogram::Histogram;
use server::cli::SimHuman;
use server::config::Config;
use server::control::LoopReport;

/// `POST /api/whatif` with `gains`; the time to the whole answer.
fn whatif(addr: SocketAddr, gains: &str) -> Result<Duration> {
    let body = format!("{{\"gains\": {gains}}}");
    let t0 = Instant::now();
    let mut s = TcpStream::connect(addr)?;
    write!(
        s,
        "POST /api/whatif HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )?;
    let mut out = String::new();
    s.read_to_string(&mut out)?;
    let took = t0.elapsed();
    anyhow::ensure!(out.starts_with("HTTP/1.1 200"), "what-if answered {out}");
    Ok(took)
}

struct Run {
    report: LoopReport,
    bytes: u64,
    recorder_cpu: f64,
    dropped: u64,
    sweeps: Vec<Duration>,
}

/// One gateway run of `secs`: recording or not, sweeping or not.
fn run(rt: &tokio::runtime::Runtime, secs: u64, record: bool, sweep: bool) -> Result<Run> {
    let dir = std::env::temp_dir().join(format!("bench-record-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut config = Config::default();
    server::devices::sim::align_sensors(&mut config);
    config.control.realtime = false;
    if record {
        config.record.dir = Some(dir.clone());
    }
    let (devices, rig) = server::devices::sim::start(&config, SimHuman::Script, None)?;
    let g = rt.block_on(server::gateway::serve_loopback(devices, rig, config))?;
    let addr = g.addr;
    std::thread::sleep(Duration::from_secs(1));
    g.shared
        .flags
        .restart_report
        .store(true, std::sync::atomic::Ordering::Relaxed);
    let cpu0 = thread_cpu("recorder");
    let t0 = Instant::now();
    let mut sweeps = Vec::new();
    while t0.elapsed() < Duration::from_secs(secs) {
        if sweep {
            let s0 = Instant::now();
            for i in 0..20 {
                whatif(addr, &format!("{{\"kp\": {}}}", 5.0 + f64::from(i)))?;
            }
            sweeps.push(s0.elapsed());
        } else {
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    let recorder_cpu = thread_cpu("recorder") - cpu0;
    let view = g.shared.record.view();
    let report = rt.block_on(g.stop()).context("the loop's report")?;
    let bytes = std::fs::read_dir(&dir)
        .map(|rd| {
            rd.flatten()
                .filter_map(|e| e.metadata().ok())
                .map(|m| m.len())
                .sum()
        })
        .unwrap_or(0);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(Run {
        report,
        bytes,
        recorder_cpu,
        dropped: view.dropped,
        sweeps,
    })
}

fn main() -> Result<()> {
    let mut secs = 10u64;
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        if a == "--secs" {
            secs = it.next().and_then(|v| v.parse().ok()).unwrap_or(secs);
        }
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    eprintln!("not recording, {secs} s ...");
    let off = run(&rt, secs, false, false)?;
    eprintln!("recording, {secs} s ...");
    let on = run(&rt, secs, true, false)?;
    eprintln!("recording + what-if sweeps, {secs} s ...");
    let busy = run(&rt, secs, true, true)?;

    println!("Loop lateness at 1 kHz, µs ({secs} s each, normal scheduling):\n");
    println!("| run | ticks | p50 | p99 | p99.9 | max | missed | overruns |");
    println!("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |");
    println!(
        "{}",
        off.report.lateness_row("gateway --sim, not recording")
    );
    println!("{}", on.report.lateness_row("gateway --sim, recording"));
    println!(
        "{}",
        busy.report
            .lateness_row("recording + 20-candidate what-if sweeps")
    );
    println!(
        "\nrecorder: {:.0} kB/s on disk (zstd), {:.1} % of one core, {} items dropped; flush every {} s",
        on.bytes as f64 / 1e3 / (secs as f64 + 1.0),
        100.0 * on.recorder_cpu / secs as f64,
        on.dropped,
        server::config::RecordConfig::default().flush_s
    );
    // One prediction, over HTTP, with nothing else running.
    let mut config = Config::default();
    server::devices::sim::align_sensors(&mut config);
    config.control.realtime = false;
    let (devices, rig) = server::devices::sim::start(&config, SimHuman::Script, None)?;
    let g = rt.block_on(server::gateway::serve_loopback(devices, rig, config))?;
    std::thread::sleep(Duration::from_secs(2));
    let mut one = Histogram::<u64>::new(3)?;
    for i in 0..20 {
        let d = whatif(g.addr, &format!("{{\"kd\": {}}}", 1.0 + f64::from(i) * 0.2))?;
        one.record(d.as_micros() as u64)?;
    }
    rt.block_on(g.stop());
    println!(
        "what-if, one prediction over HTTP (4 simulated trials): p50 {:.0} ms, max {:.0} ms",
        one.value_at_quantile(0.5) as f64 / 1e3,
        one.max() as f64 / 1e3
    );
    let sweeps: Vec<f64> = busy.sweeps.iter().map(Duration::as_secs_f64).collect();
    if let (Some(min), Some(max)) = (
        sweeps.iter().copied().reduce(f64::min),
        sweeps.iter().copied().reduce(f64::max),
    ) {
        println!(
            "what-if, 20 candidates one after another (while recording): {} sweeps, {:.2}–{:.2} s each",
            sweeps.len(),
            min,
            max
        );
    }
    Ok(())
}
