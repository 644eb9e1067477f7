//! Gateway benchmarks: loop lateness (beside an empty loop with the same
//! pacing), telemetry fan-out CPU, the camera's cost to the loop (off, and
//! 640×480 at 30 fps to 5 viewers), and e-stop latency to the wire; the
//! loop and the e-stop again with 20 clients that post `/api/whatif` and
//! hang up, over and over (issue 19 F), and with the same clients posting
//! a body the endpoint refuses at once (422): the same connections, no
//! prediction, so what the predictions add is the difference.
//!
//! ```text
//! cargo bench -p server --bench gateway              # 10 s per loop run
//! cargo bench -p server --bench gateway -- --secs 60 # the issue's 60 s runs
//! cargo bench -p server --bench gateway -- --clients 50 --estops 300 --whatif-clients 20
//! cargo bench -p server --bench gateway -- --realtime   # both loops SCHED_FIFO (needs root)
//! cargo bench -p server --bench gateway -- --whatif-only # only the what-if clients' runs
//! ```
//!
//! Everything runs in this process on the simulator through the real
//! drivers (`server::devices::sim`), as `teleop-gateway --sim` does. The gateway's
//! async side runs on its own runtime whose threads are named `gateway-io`,
//! the WebSocket clients on another (`bench-client`), so the fan-out's CPU is
//! read per thread from `/proc/self/task`.

#[path = "../common/mod.rs"]
mod common;
mod estops;

use common::http;
use common::thread_cpu;
use estops::*;

use std::io::{Read as _, Write as _};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, bail};
use hdrhistogram::Histogram;
use server::cli::SimHuman;
use server::config::Config;
use server::control::{LoopReport, Pacer};
use server::devices::sim::SimRig;
use server::gateway::Running;

struct Args {
    cpu: i32,
    realtime: bool,
    secs: f64,
    clients: usize,
    estops: usize,
    whatif_clients: usize,
    whatif_only: bool,
}

fn args() -> Args {
    let mut a = Args {
        cpu: -1,
        realtime: false,
        secs: 10.0,
        clients: 50,
        estops: 200,
        whatif_clients: 20,
        whatif_only: false,
    };
    let argv: Vec<String> = std::env::args().collect();
    let mut i = 1;
    while i < argv.len() {
        let next = argv.get(i + 1).and_then(|v| v.parse::<f64>().ok());
        match (argv[i].as_str(), next) {
            ("--secs", Some(v)) => a.secs = v.max(1.0),
            ("--clients", Some(v)) => a.clients = v as usize,
            ("--estops", Some(v)) => a.estops = (v as usize).max(10),
            ("--whatif-clients", Some(v)) => a.whatif_clients = (v as usize).max(1),
            ("--cpu", Some(v)) => a.cpu = v as i32,
            ("--realtime", _) => {
                a.realtime = true;
                i += 1;
                continue;
            }
            ("--whatif-only", _) => {
                a.whatif_only = true;
                i += 1;
                continue;
            }
            _ => {
                i += 1;
                continue;
            }
        }
        i += 2;
    }
    a
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds")
}

static REALTIME: AtomicBool = AtomicBool::new(false);
static CPU: std::sync::atomic::AtomicI32 = std::sync::atomic::AtomicI32::new(-1);

/// The same pacing as the control loop, doing nothing, on its own thread.
fn empty_loop(secs: f64) -> std::thread::JoinHandle<LoopReport> {
    let period = Duration::from_micros(1000);
    let mut pacer = Pacer::new(period, Duration::from_micros(100));
    let mut report = LoopReport {
        lateness_ns: histogram(),
        compute_ns: histogram(),
        ticks: 0,
        missed: 0,
        overruns: 0,
    };
    let end = Instant::now() + Duration::from_secs_f64(secs);
    std::thread::Builder::new()
        .name("empty-loop".into())
        .spawn(move || {
            // SAFETY: only this thread's timer slack, as the control loop does.
            unsafe {
                libc::prctl(libc::PR_SET_TIMERSLACK, 1usize, 0usize, 0usize, 0usize);
            }
            if REALTIME.load(Ordering::Relaxed) {
                let param = libc::sched_param { sched_priority: 50 };
                // SAFETY: valid pointer to a local; acts on this thread.
                let rc = unsafe {
                    libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param)
                };
                if rc != 0 {
                    eprintln!("empty loop: SCHED_FIFO refused ({rc})");
                }
            }
            while Instant::now() < end {
                let w = pacer.wait();
                report
                    .lateness_ns
                    .saturating_record((w.late.as_nanos() as u64).max(1));
                report.missed += w.missed;
                report.ticks += 1;
            }
            report
        })
        .expect("spawn")
}

/// The simulated camera of a run: `None` off, else `(resolution, fps)`.
type Video = Option<(&'static str, f64)>;

fn config(video: Video) -> Config {
    let mut config = Config::default();
    match video {
        None => config.video.sim_resolution = "off".into(),
        Some((res, fps)) => {
            config.video.sim_resolution = res.into();
            config.video.sim_fps = fps;
        }
    }
    config.control.realtime = REALTIME.load(Ordering::Relaxed);
    config.control.cpu = CPU.load(Ordering::Relaxed);
    server::devices::sim::align_sensors(&mut config);
    config
}

fn start(
    rt: &tokio::runtime::Runtime,
    human: SimHuman,
    via: impl FnOnce(SocketAddr) -> Result<SocketAddr>,
    video: Video,
) -> Result<(Running, Arc<SimRig>)> {
    let config = config(video);
    let (devices, rig) = server::devices::sim::start_via(&config, human, None, via)?;
    let g = rt.block_on(server::gateway::serve_loopback(
        devices,
        rig.clone(),
        config,
    ))?;
    Ok((g, rig))
}

struct LoopRun {
    report: LoopReport,
    whatif: Option<Flood>,
    beside: LoopReport,
    io_cpu: f64,
    loop_cpu: f64,
    camera_cpu: f64,
    video_frames: u64,
    video_bytes: u64,
    wall: f64,
    frames: u64,
    built: u64,
    sent: u64,
    dropped: u64,
}

/// A `/ws/video` viewer that acknowledges each frame at once, counting frames and bytes.
async fn video_viewer(
    addr: SocketAddr,
    frames: Arc<AtomicU64>,
    bytes: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
) {
    use futures_util::{SinkExt as _, StreamExt as _};
    use tokio_tungstenite::tungstenite::Message;
    let Ok((mut ws, _)) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws/video")).await
    else {
        return;
    };
    while let Some(Ok(msg)) = ws.next().await {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        if let Message::Binary(b) = msg {
            frames.fetch_add(1, Ordering::Relaxed);
            bytes.fetch_add(b.len() as u64, Ordering::Relaxed);
            if ws.send(Message::text(r#"{"type":"shown"}"#)).await.is_err() {
                break;
            }
        }
    }
}

/// What the abandoning what-if clients of a run did, and what it cost.
struct Flood {
    /// Requests written (and hung up on).
    posted: u64,
    /// The worker's counters over the run.
    counts: server::whatif::Counts,
    /// CPU of the `whatif` worker thread, s.
    cpu_s: f64,
}

/// The runtime of a run's clients: one thread, off the loop's CPU.
fn client_runtime() -> Result<tokio::runtime::Runtime> {
    let loop_cpu = usize::try_from(CPU.load(Ordering::Relaxed)).ok();
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("bench-client")
        .on_thread_start(move || server::control::avoid_loop_cpu(loop_cpu))
        .enable_all()
        .build()?)
}

/// The what-if clients of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Hangups {
    /// None.
    Off,
    /// `n` clients post a prediction and hang up.
    Whatif(usize),
    /// `n` clients post a body refused at once (422) and hang up: the same
    /// connections and parsing without a prediction.
    Refused(usize),
}

impl Hangups {
    fn label(self) -> String {
        match self {
            Hangups::Off => "no what-if clients".into(),
            Hangups::Whatif(n) => format!("{n} clients posting /api/whatif and hanging up"),
            Hangups::Refused(n) => {
                format!("{n} clients posting a refused (422) /api/whatif and hanging up")
            }
        }
    }
}

/// The clients `h` says on `rt`: each posts `/api/whatif` and hangs up at
/// once, then again 5 ms later, until `stop`; `None` for none, else what
/// they posted, counted.
fn abandon_whatifs(
    rt: &tokio::runtime::Runtime,
    addr: SocketAddr,
    h: Hangups,
    stop: &Arc<AtomicBool>,
) -> Option<Arc<AtomicU64>> {
    use tokio::io::AsyncWriteExt as _;
    let (n, body) = match h {
        Hangups::Off => return None,
        Hangups::Whatif(n) => (n, r#"{"gains": {"kd": 0.5}}"#),
        Hangups::Refused(n) => (n, r#"{"gains": {"kd": "x"}}"#),
    };
    let posted = Arc::new(AtomicU64::new(0));
    let req = format!(
        "POST /api/whatif HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    for _ in 0..n {
        let (posted, stop, req) = (posted.clone(), stop.clone(), req.clone());
        rt.spawn(async move {
            while !stop.load(Ordering::Relaxed) {
                if let Ok(mut s) = tokio::net::TcpStream::connect(addr).await
                    && s.write_all(req.as_bytes()).await.is_ok()
                {
                    posted.fetch_add(1, Ordering::Relaxed);
                }
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
        });
    }
    Some(posted)
}

fn counts_since(a: server::whatif::Counts, b: server::whatif::Counts) -> server::whatif::Counts {
    server::whatif::Counts {
        accepted: a.accepted - b.accepted,
        refused: a.refused - b.refused,
        started: a.started - b.started,
        completed: a.completed - b.completed,
        cancelled: a.cancelled - b.cancelled,
    }
}

fn gateway_loop(
    rt: &tokio::runtime::Runtime,
    secs: f64,
    clients: usize,
    video: Video,
    viewers: usize,
    whatif: Hangups,
) -> Result<LoopRun> {
    let (g, _rig) = start(rt, SimHuman::Script, Ok, video)?;
    let addr = g.addr;
    let client_rt = client_runtime()?;
    let frames = Arc::new(AtomicU64::new(0));
    let stop = Arc::new(AtomicBool::new(false));
    for _ in 0..clients {
        let (frames, stop) = (frames.clone(), stop.clone());
        client_rt.spawn(async move {
            use futures_util::StreamExt as _;
            let Ok((mut ws, _)) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws")).await
            else {
                return;
            };
            while let Some(Ok(msg)) = ws.next().await {
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                if msg.is_text() {
                    frames.fetch_add(1, Ordering::Relaxed);
                }
            }
        });
    }
    let (video_frames, video_bytes) = (Arc::new(AtomicU64::new(0)), Arc::new(AtomicU64::new(0)));
    for _ in 0..viewers {
        client_rt.spawn(video_viewer(
            addr,
            video_frames.clone(),
            video_bytes.clone(),
            stop.clone(),
        ));
    }
    let posted = abandon_whatifs(&client_rt, addr, whatif, &stop);
    // Let the links come up and the clients connect.
    std::thread::sleep(Duration::from_millis(500));
    let (posted0, counts0, whatif0) = (
        posted.as_ref().map_or(0, |p| p.load(Ordering::Relaxed)),
        g.shared.whatif.counts(),
        thread_cpu("whatif"),
    );
    let frames0 = frames.load(Ordering::Relaxed);
    let (vf0, vb0) = (
        video_frames.load(Ordering::Relaxed),
        video_bytes.load(Ordering::Relaxed),
    );
    let m = &g.shared.metrics;
    let (built0, sent0, dropped0) = (
        m.telemetry_frames.load(Ordering::Relaxed),
        m.ws_frames_sent.load(Ordering::Relaxed),
        m.ws_frames_dropped.load(Ordering::Relaxed),
    );
    g.shared.flags.restart_report.store(true, Ordering::Relaxed);
    let (io0, loop0, cam0, t0) = (
        thread_cpu("gateway-io"),
        thread_cpu("control-loop"),
        thread_cpu("camera"),
        Instant::now(),
    );
    // The empty loop runs at the same time, so both see the same machine.
    let beside = empty_loop(secs);
    std::thread::sleep(Duration::from_secs_f64(secs));
    let (io1, loop1, cam1, wall) = (
        thread_cpu("gateway-io"),
        thread_cpu("control-loop"),
        thread_cpu("camera"),
        t0.elapsed().as_secs_f64(),
    );
    let vf = video_frames.load(Ordering::Relaxed) - vf0;
    let vb = video_bytes.load(Ordering::Relaxed) - vb0;
    let got = frames.load(Ordering::Relaxed) - frames0;
    let built = m.telemetry_frames.load(Ordering::Relaxed) - built0;
    let sent = m.ws_frames_sent.load(Ordering::Relaxed) - sent0;
    let dropped = m.ws_frames_dropped.load(Ordering::Relaxed) - dropped0;
    let whatif = posted.map(|p| Flood {
        posted: p.load(Ordering::Relaxed) - posted0,
        counts: counts_since(g.shared.whatif.counts(), counts0),
        cpu_s: thread_cpu("whatif") - whatif0,
    });
    let beside = beside
        .join()
        .map_err(|_| anyhow::anyhow!("empty loop panicked"))?;
    stop.store(true, Ordering::Relaxed);
    let report = rt.block_on(g.stop()).context("loop report")?;
    client_rt.shutdown_timeout(Duration::from_secs(1));
    Ok(LoopRun {
        report,
        whatif,
        beside,
        io_cpu: io1 - io0,
        loop_cpu: loop1 - loop0,
        camera_cpu: cam1 - cam0,
        video_frames: vf,
        video_bytes: vb,
        wall,
        frames: got,
        built,
        sent,
        dropped,
    })
}

/// The lateness tables' head row and rule.
const LATENESS_HEADER: &str = "| run | ticks | p50 | p99 | p99.9 | max | missed | overruns |\n\
                               | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |";

/// How the loops were scheduled, for the tables' titles.
fn scheduling(realtime: bool) -> &'static str {
    if realtime {
        "SCHED_FIFO 50"
    } else {
        "normal scheduling"
    }
}

fn us(h: &Histogram<u64>, q: f64) -> f64 {
    h.value_at_quantile(q) as f64 / 1e3
}

fn main() -> Result<()> {
    let a = args();
    REALTIME.store(a.realtime, Ordering::Relaxed);
    CPU.store(a.cpu, Ordering::Relaxed);
    let loop_cpu = usize::try_from(a.cpu).ok();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("gateway-io")
        .on_thread_start(move || server::control::avoid_loop_cpu(loop_cpu))
        .enable_all()
        .build()?;
    if a.whatif_only {
        eprintln!("gateway, no clients, camera off, {} s ...", a.secs);
        let idle = gateway_loop(&rt, a.secs, 0, None, 0, Hangups::Off)?;
        eprintln!("e-stop latency, {} stops ...", a.estops);
        let off = estop_latency(&rt, a.estops, Hangups::Off)?;
        return hangups(&rt, &a, &idle, &off);
    }
    eprintln!("empty loop, {} s ...", a.secs);
    let empty = empty_loop(a.secs)
        .join()
        .map_err(|_| anyhow::anyhow!("empty loop panicked"))?;
    eprintln!("gateway, no clients, camera off, {} s ...", a.secs);
    let idle = gateway_loop(&rt, a.secs, 0, None, 0, Hangups::Off)?;
    eprintln!(
        "gateway, {} clients, camera off, {} s ...",
        a.clients, a.secs
    );
    let busy = gateway_loop(&rt, a.secs, a.clients, None, 0, Hangups::Off)?;
    const VIEWERS: usize = 5;
    eprintln!(
        "gateway, camera 640x480 @ 30 fps, {VIEWERS} video viewers, {} s ...",
        a.secs
    );
    let video = gateway_loop(
        &rt,
        a.secs,
        0,
        Some(("640x480", 30.0)),
        VIEWERS,
        Hangups::Off,
    )?;
    eprintln!("e-stop latency, {} stops ...", a.estops);
    let off = estop_latency(&rt, a.estops, Hangups::Off)?;
    let (estop, command_rate) = (&off.latency, off.command_rate);

    println!(
        "Loop lateness at 1 kHz, µs ({} s each, {}):\n",
        a.secs,
        scheduling(a.realtime)
    );
    println!("{LATENESS_HEADER}");
    println!("{}", empty.lateness_row("empty loop alone"));
    println!("{}", idle.report.lateness_row("gateway --sim, no clients"));
    println!("{}", idle.beside.lateness_row("  empty loop beside it"));
    println!(
        "{}",
        busy.report
            .lateness_row(&format!("gateway --sim, {} WS clients", a.clients))
    );
    println!("{}", busy.beside.lateness_row("  empty loop beside it"));
    println!(
        "{}",
        video.report.lateness_row(&format!(
            "gateway --sim, camera 640×480 @ 30 fps, {VIEWERS} video viewers"
        ))
    );
    println!("{}", video.beside.lateness_row("  empty loop beside it"));
    let p99 = |r: &LoopReport| us(&r.lateness_ns, 0.99);
    println!(
        "\np99 ratio gateway / empty loop run beside it: {:.2} idle (camera off), {:.2} with clients, \
         {:.2} with the camera and {VIEWERS} viewers",
        p99(&idle.report) / p99(&idle.beside),
        p99(&busy.report) / p99(&busy.beside),
        p99(&video.report) / p99(&video.beside)
    );
    println!(
        "camera: render + encode thread {:.1} % of one core (nice 10); the {VIEWERS} viewers got {:.1} frames/s \
         and {:.0} kB/s each; gateway-io {:.1} % of a core",
        100.0 * video.camera_cpu / video.wall,
        video.video_frames as f64 / video.wall / VIEWERS as f64,
        video.video_bytes as f64 / video.wall / VIEWERS as f64 / 1e3,
        100.0 * video.io_cpu / video.wall
    );
    println!(
        "compute per tick: p50 {:.1} µs, p99 {:.1} µs, max {:.0} µs (with clients)",
        us(&busy.report.compute_ns, 0.5),
        us(&busy.report.compute_ns, 0.99),
        busy.report.compute_ns.max() as f64 / 1e3
    );
    let core = |cpu: f64, wall: f64| 100.0 * cpu / wall;
    println!(
        "\nCPU, % of one core: gateway-io {:.1} % idle, {:.1} % with {} clients \
         (fan-out ≈ {:.1} %); control-loop thread {:.1} % (sleep + spin)",
        core(idle.io_cpu, idle.wall),
        core(busy.io_cpu, busy.wall),
        a.clients,
        core(busy.io_cpu, busy.wall) - core(idle.io_cpu, idle.wall),
        core(busy.loop_cpu, busy.wall)
    );
    println!(
        "telemetry: {} frames built ({:.1} Hz), {} messages sent to {} clients, {} dropped; \
         the clients read {} messages",
        busy.built,
        busy.built as f64 / busy.wall,
        busy.sent,
        a.clients,
        busy.dropped,
        busy.frames
    );
    println!(
        "\nE-stop, HTTP request written → e-stop command on the vehicle socket ({} stops): \
         p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
        estop.len(),
        us(estop, 0.5),
        us(estop, 0.99),
        estop.max() as f64 / 1e3
    );
    println!(
        "commands reaching the simulated car: {command_rate:.0} per second (vehicle.command_rate_hz = 1000)"
    );
    hangups(&rt, &a, &idle, &off)
}

/// The loop and the e-stop with what-if clients that post and hang up
/// (and with the same clients refused at once), beside `idle` and `off`,
/// the runs without them; printed as two tables.
fn hangups(rt: &tokio::runtime::Runtime, a: &Args, idle: &LoopRun, off: &Estops) -> Result<()> {
    let (flooded, refused) = (
        Hangups::Whatif(a.whatif_clients),
        Hangups::Refused(a.whatif_clients),
    );
    let mut floods = Vec::new();
    for h in [flooded, refused] {
        eprintln!("gateway, {}, {} s ...", h.label(), a.secs);
        floods.push((h, gateway_loop(rt, a.secs, 0, None, 0, h)?));
    }
    let mut stops = Vec::new();
    for h in [flooded, refused] {
        eprintln!("e-stop latency, {} stops, {} ...", a.estops, h.label());
        stops.push((h, estop_latency(rt, a.estops, h)?));
    }
    println!(
        "\nWhat-if clients that hang up: loop lateness at 1 kHz, µs ({} s each, {}):\n",
        a.secs,
        scheduling(a.realtime)
    );
    println!("{LATENESS_HEADER}");
    println!("{}", idle.report.lateness_row("gateway --sim, no clients"));
    println!("{}", idle.beside.lateness_row("  empty loop beside it"));
    for (h, run) in &floods {
        println!(
            "{}",
            run.report
                .lateness_row(&format!("gateway --sim, {}", h.label()))
        );
        println!("{}", run.beside.lateness_row("  empty loop beside it"));
    }
    println!(
        "\nE-stop, HTTP request written → e-stop command on the vehicle socket, µs; \
         the loop's missed ticks over the stops:\n"
    );
    println!("| run | stops | p50 | p99 | max | missed | ticks |");
    println!("| --- | ---: | ---: | ---: | ---: | ---: | ---: |");
    for (h, e) in std::iter::once((Hangups::Off, off)).chain(stops.iter().map(|(h, e)| (*h, e))) {
        let l = &e.latency;
        println!(
            "| {} | {} | {:.0} | {:.0} | {:.0} | {} | {} |",
            h.label(),
            l.len(),
            us(l, 0.5),
            us(l, 0.99),
            l.max() as f64 / 1e3,
            e.missed,
            e.ticks
        );
    }
    println!();
    let runs = floods
        .iter()
        .map(|(h, r)| (format!("{}, loop run", h.label()), &r.whatif, r.wall))
        .chain(
            stops
                .iter()
                .map(|(h, e)| (format!("{}, e-stop run", h.label()), &e.whatif, f64::NAN)),
        );
    for (what, f, wall) in runs {
        let Some(f) = f else { continue };
        let c = f.counts;
        println!(
            "what-if, {what}: {} posted and hung up on, {} queued, {} refused (503), {} started, \
             {} answered, {} cancelled; the worker used {:.3} s of CPU{}",
            f.posted,
            c.accepted,
            c.refused,
            c.started,
            c.completed,
            c.cancelled,
            f.cpu_s,
            if wall.is_finite() {
                format!(" ({:.1} % of one core)", 100.0 * f.cpu_s / wall)
            } else {
                String::new()
            }
        );
    }
    Ok(())
}
