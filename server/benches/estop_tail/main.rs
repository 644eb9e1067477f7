//! The e-stop's tail (issue 24): from a stop asked for to the first
//! `ESTOP`-flagged command a car process receives, on loopback, with the
//! machine busy.
//!
//! ```text
//! cargo bench -p server --bench estop_tail                       # 500 stops per path and N
//! cargo bench -p server --bench estop_tail -- --stops 100 --busy 0,4
//! cargo bench -p server --bench estop_tail -- --io-priority 0    # the runtime at normal priority
//! cargo bench -p server --bench estop_tail -- --no-idle          # CPUs kept out of idle states by the bench too
//! cargo bench -p server --bench estop_tail -- --cpus-may-idle    # the gateway with control.keep_cpus_awake = false
//! cargo bench -p server --bench estop_tail -- --dump stops.txt   # every stop, for py/estop_hops.py
//! ```
//!
//! Every piece is a process of its own, as on a ground station:
//!
//! - the real release `teleop-gateway` on hardware settings (1 kHz loop,
//!   `control.realtime` as shipped, `server.estop_udp` on), its arm the
//!   firmware emulator (`sim::emu::firmware` on a pty, 1 kHz) and its car
//!   (`drivers::vehicle::car::CarSession` on a UDP socket, 1 kHz): this
//!   binary run again as those two helpers (`ESTOP_TAIL_ROLE=arm|car`);
//! - "the Python way" (`benches/py/python_gateway.py`): an aiohttp gateway
//!   with a 100 Hz loop sending its own car (a second car process) the
//!   authenticated commands, whose `POST /api/estop` sets a flag and sends
//!   the stop from the handler;
//! - N CPU-busy processes (`sh -c 'while :; do :; done'`, normal priority)
//!   for N in `--busy` (0, 2, 4).
//!
//! Three paths are measured, in alternating blocks of `--block` stops in one
//! run (and the N interleaved block by block too), so all see the same machine: `POST /api/estop` to our gateway, an
//! `ESTOP` datagram to its `server.estop_udp`, and `POST /api/estop` to the
//! Python way. Each stop starts from released and flowing (reset, then a
//! plain command seen at the car), waits a random 0–10 ms, and is timed from
//! `CLOCK_REALTIME` just before the client's `connect` (REST) or `send` (UDP)
//! to the car socket's kernel receive timestamp (`SO_TIMESTAMPNS`) of the
//! first `ESTOP`-flagged authentic command: the car's own scheduling is not
//! in the figure. Beside each N, an empty `SCHED_FIFO` 50 loop at 1 kHz (the
//! control loop's pacing) measures how late this machine wakes a real-time
//! thread: its own limit.
//!
//! The client (this process's main thread) and the threads that read the
//! cars' reports run `SCHED_FIFO` 1 when allowed, so that the busy processes
//! do not delay the client between its timestamp and its request: what is
//! measured is the gateway, not the client. Without root (no `SCHED_FIFO`)
//! the bench says so and runs everything at normal priority; the gateway
//! then falls back to normal priority too, as it does in the field.

#![allow(clippy::unwrap_used)]

#[path = "../common/mod.rs"]
mod common;
mod peers;
mod procs;

use common::{get_body as get, http};
use peers::{arm_main, car_main};
use procs::*;

use std::io::{BufRead as _, BufReader, Read as _, Write as _};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, bail};
use drivers::session::Session as _;
use hdrhistogram::Histogram;
use server::control::{LoopReport, Pacer};

/// The binary cargo built for this bench.
const GATEWAY: &str = env!("CARGO_BIN_EXE_teleop-gateway");
/// Which helper this process is (unset: the bench itself).
const ROLE: &str = "ESTOP_TAIL_ROLE";
/// The key file a car helper loads.
const KEY: &str = "ESTOP_TAIL_KEY";
/// How long any one step may take before the bench gives up.
const WAIT: Duration = Duration::from_secs(10);

struct Args {
    stops: usize,
    block: usize,
    busy: Vec<usize>,
    io_priority: Option<i32>,
    python: bool,
    /// Where to write every stop: `path N t0_monotonic_ns latency_ns`.
    dump: Option<PathBuf>,
    /// Hold `/dev/cpu_dma_latency` at 0 for the run, as cyclictest does.
    no_idle: bool,
    /// The gateway with `control.keep_cpus_awake = false`.
    cpus_may_idle: bool,
}

fn args() -> Args {
    let mut a = Args {
        stops: 500,
        block: 50,
        busy: vec![0, 2, 4],
        io_priority: None,
        python: true,
        dump: None,
        no_idle: false,
        cpus_may_idle: false,
    };
    let argv: Vec<String> = std::env::args().skip(1).collect();
    let mut it = argv.iter();
    while let Some(arg) = it.next() {
        match arg.as_str() {
            "--stops" => a.stops = it.next().and_then(|v| v.parse().ok()).unwrap_or(a.stops),
            "--block" => a.block = it.next().and_then(|v| v.parse().ok()).unwrap_or(a.block),
            "--busy" => {
                if let Some(v) = it.next() {
                    a.busy = v.split(',').filter_map(|n| n.trim().parse().ok()).collect();
                }
            }
            "--io-priority" => a.io_priority = it.next().and_then(|v| v.parse().ok()),
            "--no-python" => a.python = false,
            "--dump" => a.dump = it.next().map(PathBuf::from),
            "--no-idle" => a.no_idle = true,
            "--cpus-may-idle" => a.cpus_may_idle = true,
            // `cargo bench` passes `--bench`; anything else is ignored too.
            _ => {}
        }
    }
    a.block = a.block.clamp(1, a.stops.max(1));
    a
}

fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid bounds")
}

/// `CLOCK_REALTIME` in ns: the clock `SO_TIMESTAMPNS` stamps with.
fn realtime_ns() -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a local timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_REALTIME, &mut ts) };
    ts.tv_sec * 1_000_000_000 + ts.tv_nsec
}

/// `CLOCK_MONOTONIC` in ns: the clock `perf sched record -k CLOCK_MONOTONIC` stamps with.
fn monotonic_ns() -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a local timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec * 1_000_000_000 + ts.tv_nsec
}

/// `SCHED_FIFO` at `priority` for the calling thread; false where refused.
fn fifo(priority: i32) -> bool {
    drivers::rt::set_fifo(priority)
}

fn main() -> Result<()> {
    match std::env::var(ROLE).as_deref() {
        Ok("car") => car_main(),
        Ok("arm") => arm_main(),
        _ => bench_main(),
    }
}

// ─── the client ────────────────────────────────────────────────────────────

/// Where a stop is asked for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Path3 {
    /// `POST /api/estop` to our gateway.
    Rest,
    /// `ESTOP` to our `server.estop_udp`.
    Udp,
    /// `POST /api/estop` to the Python way.
    Python,
}

impl Path3 {
    fn label(self) -> &'static str {
        match self {
            Self::Rest => "ours, `POST /api/estop`",
            Self::Udp => "ours, `ESTOP` datagram to `server.estop_udp`",
            Self::Python => "the Python way, `POST /api/estop`",
        }
    }
}

struct Target {
    http: SocketAddr,
    car: CarEvents,
}

/// xorshift64*: the random wait before each stop (no phase lock with any loop).
struct Jitter(u64);

impl Jitter {
    fn next(&mut self, max: Duration) -> Duration {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let r = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d);
        Duration::from_nanos(r % (max.as_nanos() as u64).max(1))
    }
}

/// One stop on `path`: released and flowing first, then timed; ns.
fn one_stop(
    path: Path3,
    t: &Target,
    udp: &UdpSocket,
    estop_udp: SocketAddr,
    jitter: &mut Jitter,
) -> Result<(i64, i64)> {
    t.car.drain();
    let end = Instant::now() + WAIT;
    loop {
        match http(t.http, "POST", "/api/estop/reset")? {
            200 => break,
            // Refused while a link is down (a stalled helper): try again.
            code if Instant::now() < end => {
                let _ = code;
                std::thread::sleep(Duration::from_millis(20));
            }
            code => bail!("reset refused ({code}) on {path:?}"),
        }
    }
    t.car.until_driving()?;
    std::thread::sleep(jitter.next(Duration::from_millis(10)));
    t.car.drain();
    if t.car.estop.get() != Some(false) {
        bail!("the car is not driving before the stop on {path:?}");
    }
    // Made before the clock starts and written in one call (one segment),
    // as a client sends a request; `write!` would write it piece by piece.
    let req = format!(
        "POST /api/estop HTTP/1.1\r\nHost: {}\r\nConnection: close\r\nContent-Length: 0\r\n\r\n",
        t.http
    );
    let mut conn = None;
    let t0 = realtime_ns();
    let t0_mono = monotonic_ns();
    match path {
        Path3::Rest | Path3::Python => {
            let mut s = TcpStream::connect(t.http)?;
            s.set_nodelay(true)?;
            s.write_all(req.as_bytes())?;
            conn = Some(s);
        }
        Path3::Udp => {
            udp.send_to(b"ESTOP", estop_udp)?;
        }
    }
    let at = t.car.next(true)?;
    if let Some(mut s) = conn {
        s.set_read_timeout(Some(WAIT))?;
        let mut sink = Vec::new();
        let _ = s.read_to_end(&mut sink);
    }
    // The estop_udp answers `OK`: read it so the socket's queue stays empty.
    let mut buf = [0u8; 16];
    while udp.recv_from(&mut buf).is_ok() {}
    Ok((t0_mono, at - t0))
}

// ─── the empty loop ────────────────────────────────────────────────────────

/// The control loop's pacing (1 kHz, sleep to 100 µs before, then spin)
/// doing nothing at `SCHED_FIFO` 50, until `stop`: each tick's lateness
/// goes to the report of the phase `phase` names (none while it is out of
/// range, between blocks).
fn empty_loop(
    stop: Arc<AtomicBool>,
    phase: Arc<AtomicUsize>,
    phases: usize,
) -> std::thread::JoinHandle<(Vec<LoopReport>, bool)> {
    std::thread::Builder::new()
        .name("empty-loop".into())
        .spawn(move || {
            // SAFETY: only this thread's timer slack, as the control loop does.
            unsafe {
                libc::prctl(libc::PR_SET_TIMERSLACK, 1usize, 0usize, 0usize, 0usize);
            }
            let rt = fifo(50);
            let mut pacer = Pacer::new(Duration::from_millis(1), Duration::from_micros(100));
            let mut reports: Vec<LoopReport> = (0..phases)
                .map(|_| LoopReport {
                    lateness_ns: histogram(),
                    compute_ns: histogram(),
                    ticks: 0,
                    missed: 0,
                    overruns: 0,
                })
                .collect();
            while !stop.load(Ordering::Relaxed) {
                let w = pacer.wait();
                if let Some(r) = reports.get_mut(phase.load(Ordering::Relaxed)) {
                    r.lateness_ns
                        .saturating_record((w.late.as_nanos() as u64).max(1));
                    r.missed += w.missed;
                    r.ticks += 1;
                }
            }
            (reports, rt)
        })
        .expect("spawn")
}

// ─── the bench ─────────────────────────────────────────────────────────────

struct Phase {
    busy: usize,
    stops: Vec<(Path3, Histogram<u64>)>,
    empty: LoopReport,
    gateway_missed: Option<u64>,
}

fn metric(addr: SocketAddr, name: &str) -> Option<u64> {
    let text = get(addr, "/metrics").ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' '))
        .and_then(|v| v.trim().parse::<f64>().ok())
        .map(|v| v as u64)
}

fn bench_main() -> Result<()> {
    let a = args();
    let rt = fifo(1);
    if !rt {
        eprintln!(
            "estop_tail: SCHED_FIFO refused (run as root for the real-time figures); \
             everything runs at normal priority, the gateway's loop and e-stop threads too"
        );
    }
    // An idle CPU of a VM halts, and the host takes its time to run it
    // again when a thread is woken there: the empty loop's lateness at N = 0
    // shows it. Real-time test tools keep the CPUs out of idle states while
    // they measure (cyclictest writes 0 here by default); the request holds
    // while the file is open, i.e. for this process's life.
    let _no_idle = if a.no_idle {
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")
            .context("--no-idle: /dev/cpu_dma_latency (root)")?;
        f.write_all(&0i32.to_ne_bytes())?;
        Some(f)
    } else {
        None
    };
    let dir = std::env::temp_dir().join(format!("estop-tail-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let key = dir.join("vehicle.key");
    drivers::vehicle::auth::Key::write_new(&key)?;

    let (ours_tx, ours_rx) = channel();
    let (_car_a, car_a) = helper("car", "car", &dir, &key, Some(ours_tx))?;
    let (_arm, pty) = helper("arm", "arm", &dir, &key, None)?;
    let mut io = String::new();
    if let Some(p) = a.io_priority {
        io = format!("io_priority = {p}\n");
    }
    if a.cpus_may_idle {
        io.push_str("keep_cpus_awake = false\n");
    }
    let config = dir.join("gateway.toml");
    std::fs::write(
        &config,
        format!(
            "[server]\nestop_udp = \"127.0.0.1:0\"\n[control]\n{io}[arm]\nport = {:?}\n\
             [vehicle]\naddress = \"{car_a}\"\nlocal = \"127.0.0.1:0\"\nkey_file = {:?}\n\
             [mode]\ndrive = \"full\"\ngrip = \"always_held\"\n",
            pty,
            key.display().to_string(),
        ),
    )?;
    let mut cmd = Command::new(GATEWAY);
    cmd.args(["--bind", "127.0.0.1:0", "--config"]).arg(&config);
    let gw_log = dir.join("gateway.log");
    let (gw, ours) = start(cmd, "listening on http://", &gw_log, None)?;
    let ours: SocketAddr = ours.parse()?;
    let health: serde_json::Value = serde_json::from_str(&get(ours, "/api/health")?)?;
    let estop_udp: SocketAddr = health["estop_udp"]
        .as_str()
        .context("no estop_udp in /api/health")?
        .parse()?;
    let ours = Target {
        http: ours,
        car: CarEvents::new(ours_rx),
    };

    let mut paths = vec![Path3::Rest, Path3::Udp];
    let mut py_procs = Vec::new();
    let mut theirs = None;
    if a.python {
        let py = python();
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/py/python_gateway.py");
        let ok = child(&mut Command::new(&py))
            .args(["-c", "import aiohttp"])
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if ok {
            let (tx, rx) = channel();
            let (car_b, car_b_addr) = helper("car", "python-car", &dir, &key, Some(tx))?;
            let mut cmd = Command::new(&py);
            cmd.arg(&script)
                .args(["--car", &car_b_addr, "--key"])
                .arg(&key);
            let (pg, addr) = start(cmd, "listening on http://", &dir.join("python.log"), None)?;
            py_procs.push(car_b);
            py_procs.push(pg);
            theirs = Some(Target {
                http: addr.parse()?,
                car: CarEvents::new(rx),
            });
            paths.push(Path3::Python);
        } else {
            eprintln!(
                "estop_tail: {} has no aiohttp (pip install aiohttp, or set TELEOP_PYTHON): \
                 the Python way is left out",
                py.display()
            );
        }
    }

    let udp = UdpSocket::bind("127.0.0.1:0")?;
    udp.set_nonblocking(true)?;
    let mut jitter = Jitter(0x9e37_79b9_7f4a_7c15 ^ realtime_ns() as u64);
    // Links up and driving before the first stop.
    let end = Instant::now() + WAIT;
    while http(ours.http, "POST", "/api/estop/reset")? != 200 {
        if Instant::now() > end {
            bail!(
                "our gateway never came up; its log:\n{}",
                std::fs::read_to_string(&gw_log).unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    eprintln!(
        "gateway {} (pid {}, estop_udp {estop_udp}), python way {:?}; io_priority {:?}; \
         client SCHED_FIFO 1: {rt}; CPUs kept out of idle states: {}",
        ours.http,
        gw.child.id(),
        theirs.as_ref().map(|t| t.http),
        a.io_priority,
        a.no_idle,
    );

    let mut dump = match &a.dump {
        Some(path) => Some(std::io::BufWriter::new(std::fs::File::create(path)?)),
        None => None,
    };
    let missed_name = "teleop_loop_missed_ticks_total";
    // The N of the phases interleave block by block (N = 0, 2, 4, 0, 2, …),
    // as the paths do within a block: a noisy minute on a shared machine
    // then lands on every N and every path alike.
    // Warm-up, not recorded: every process past its start (page faults,
    // first connections, the Python way's first requests).
    for p in &paths {
        let t = match p {
            Path3::Python => theirs.as_ref().context("no python")?,
            _ => &ours,
        };
        for _ in 0..20 {
            one_stop(*p, t, &udp, estop_udp, &mut jitter)?;
        }
    }
    let stop = Arc::new(AtomicBool::new(false));
    let current = Arc::new(AtomicUsize::new(usize::MAX));
    let empty = empty_loop(stop.clone(), current.clone(), a.busy.len());
    let mut stops: Vec<Vec<(Path3, Histogram<u64>)>> = a
        .busy
        .iter()
        .map(|_| paths.iter().map(|&p| (p, histogram())).collect())
        .collect();
    let mut missed: Vec<Option<u64>> = vec![Some(0); a.busy.len()];
    let t_run = Instant::now();
    let mut done = 0;
    while done < a.stops {
        let k = a.block.min(a.stops - done);
        for (i, &n) in a.busy.iter().enumerate() {
            let busy = busy(n)?;
            // The busy processes running before the block's first stop.
            std::thread::sleep(Duration::from_millis(200));
            current.store(i, Ordering::Relaxed);
            let missed0 = metric(ours.http, missed_name);
            for (p, h) in &mut stops[i] {
                let t = match p {
                    Path3::Python => theirs.as_ref().context("no python")?,
                    _ => &ours,
                };
                for _ in 0..k {
                    let (t0, ns) = one_stop(*p, t, &udp, estop_udp, &mut jitter)
                        .with_context(|| format!("{p:?}, busy {n}"))?;
                    h.saturating_record(ns.max(1) as u64);
                    if let Some(d) = &mut dump {
                        writeln!(d, "{p:?} {n} {t0} {ns}")?;
                    }
                }
            }
            current.store(usize::MAX, Ordering::Relaxed);
            missed[i] = match (missed[i], missed0, metric(ours.http, missed_name)) {
                (Some(m), Some(a), Some(b)) => Some(m + b.saturating_sub(a)),
                _ => None,
            };
            drop(busy);
        }
        done += k;
        eprintln!(
            "{done} of {} stops per path and N, {:.0} s",
            a.stops,
            t_run.elapsed().as_secs_f64()
        );
    }
    stop.store(true, Ordering::Relaxed);
    let (reports, loop_rt) = empty.join().map_err(|_| anyhow::anyhow!("empty loop"))?;
    if !loop_rt {
        eprintln!("the empty loop ran at normal priority (SCHED_FIFO refused)");
    }
    let phases: Vec<Phase> = a
        .busy
        .iter()
        .zip(stops)
        .zip(reports)
        .zip(missed)
        .map(|(((&busy, stops), empty), gateway_missed)| Phase {
            busy,
            stops,
            empty,
            gateway_missed,
        })
        .collect();
    for p in &phases {
        print_phase(p);
    }
    drop(py_procs);
    drop(gw);
    if let Some(mut d) = dump {
        d.flush()?;
    }
    print_summary(&phases);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

fn us(ns: u64) -> String {
    if ns >= 1_000_000 {
        format!("{:.2} ms", ns as f64 / 1e6)
    } else {
        format!("{:.0} µs", ns as f64 / 1e3)
    }
}

fn print_phase(p: &Phase) {
    println!("\nN = {} busy processes", p.busy);
    println!("| path | stops | p50 | p99 | max |");
    println!("| --- | ---: | ---: | ---: | ---: |");
    for (path, h) in &p.stops {
        println!(
            "| {} | {} | {} | {} | {} |",
            path.label(),
            h.len(),
            us(h.value_at_quantile(0.5)),
            us(h.value_at_quantile(0.99)),
            us(h.max())
        );
    }
    let l = &p.empty.lateness_ns;
    println!(
        "| empty `SCHED_FIFO` 50 loop, lateness ({} ticks, {} missed) | — | {} | {} | {} |",
        p.empty.ticks,
        p.empty.missed,
        us(l.value_at_quantile(0.5)),
        us(l.value_at_quantile(0.99)),
        us(l.max())
    );
    if let Some(m) = p.gateway_missed {
        println!("(the gateway's loop missed {m} ticks over these stops)");
    }
    if l.value_at_quantile(0.99) > 200_000 {
        println!(
            "(the machine itself woke a real-time thread {} late at p99: these figures measure it)",
            us(l.value_at_quantile(0.99))
        );
    }
}

fn print_summary(phases: &[Phase]) {
    println!("\n| N busy | path | p50 | p99 | max | empty loop p99 / max |");
    println!("| ---: | --- | ---: | ---: | ---: | ---: |");
    for p in phases {
        let l = &p.empty.lateness_ns;
        for (path, h) in &p.stops {
            println!(
                "| {} | {} | {} | {} | {} | {} / {} |",
                p.busy,
                path.label(),
                us(h.value_at_quantile(0.5)),
                us(h.value_at_quantile(0.99)),
                us(h.max()),
                us(l.value_at_quantile(0.99)),
                us(l.max())
            );
        }
    }
    let p99 = |p: &Phase, path: Path3| {
        p.stops
            .iter()
            .find(|(q, _)| *q == path)
            .map(|(_, h)| h.value_at_quantile(0.99) as f64)
    };
    for p in phases {
        if let (Some(o), Some(py)) = (p99(p, Path3::Rest), p99(p, Path3::Python)) {
            println!(
                "N = {}: ours / the Python way at p99: {:.2} (target ≤ 0.5)",
                p.busy,
                o / py
            );
        }
    }
    let first = phases.iter().find(|p| p.busy == 0);
    for p in phases.iter().filter(|p| p.busy > 0) {
        for path in [Path3::Rest, Path3::Udp] {
            if let (Some(f), Some(base)) = (p99(p, path), first.and_then(|f| p99(f, path))) {
                println!(
                    "{path:?}: p99 at N = {} / at N = 0: {:.2} (target ≤ 1.5)",
                    p.busy,
                    f / base
                );
            }
        }
    }
}
