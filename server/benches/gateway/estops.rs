//! The e-stop's run: a UDP tap between the gateway and its car that stamps
//! the first stop it forwards, and the stops timed through it.

use super::*;

/// A UDP tap between the gateway's vehicle link and the car endpoint: it
/// forwards both ways and timestamps the first e-stop command it sees.
pub(crate) struct Tap {
    pub(crate) front: SocketAddr,
    pub(crate) estop_at: Mutex<Option<Instant>>,
    pub(crate) armed: AtomicBool,
    pub(crate) plain_seen: AtomicBool,
    pub(crate) stop: AtomicBool,
}

pub(crate) fn tap(car: SocketAddr) -> Result<Arc<Tap>> {
    let front = UdpSocket::bind("127.0.0.1:0")?;
    let back = UdpSocket::bind("127.0.0.1:0")?;
    back.connect(car)?;
    for s in [&front, &back] {
        s.set_read_timeout(Some(Duration::from_millis(50)))?;
    }
    let t = Arc::new(Tap {
        front: front.local_addr()?,
        estop_at: Mutex::new(None),
        armed: AtomicBool::new(false),
        plain_seen: AtomicBool::new(false),
        stop: AtomicBool::new(false),
    });
    let gateway: Arc<Mutex<Option<SocketAddr>>> = Arc::default();
    let (front2, back2) = (front.try_clone()?, back.try_clone()?);
    let (t1, g1) = (t.clone(), gateway.clone());
    std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        while !t1.stop.load(Ordering::Relaxed) {
            let Ok((n, from)) = front.recv_from(&mut buf) else {
                continue;
            };
            let now = Instant::now();
            if let Ok(mut g) = g1.lock() {
                *g = Some(from);
            }
            // The tap has no key: it reads the frame without checking its tag.
            if let Ok(f) = drivers::vehicle::parse(&buf[..n])
                && let Ok(drivers::vehicle::Body::Command(c)) = f.body()
            {
                if c.flags & drivers::vehicle::CMD_ESTOP != 0 {
                    if t1.armed.load(Ordering::Acquire)
                        && let Ok(mut at) = t1.estop_at.lock()
                    {
                        at.get_or_insert(now);
                    }
                } else {
                    t1.plain_seen.store(true, Ordering::Release);
                }
            }
            let _ = back2.send(&buf[..n]);
        }
    });
    let t2 = t.clone();
    std::thread::spawn(move || {
        let mut buf = [0u8; 2048];
        while !t2.stop.load(Ordering::Relaxed) {
            let Ok(n) = back.recv(&mut buf) else { continue };
            let to = gateway.lock().ok().and_then(|g| *g);
            if let Some(to) = to {
                let _ = front2.send_to(&buf[..n], to);
            }
        }
    });
    Ok(t)
}

pub(crate) fn wait_until(what: &str, mut cond: impl FnMut() -> bool) -> Result<()> {
    let end = Instant::now() + Duration::from_secs(5);
    while !cond() {
        if Instant::now() > end {
            bail!("timed out waiting for {what}");
        }
        std::thread::sleep(Duration::from_micros(100));
    }
    Ok(())
}

/// What the e-stop run measured.
pub(crate) struct Estops {
    /// HTTP request written → e-stop command on the vehicle socket, ns.
    pub(crate) latency: Histogram<u64>,
    /// Commands per second reaching the simulated car.
    pub(crate) command_rate: f64,
    /// Ticks the loop missed over the stops.
    pub(crate) missed: u64,
    /// Ticks it ran over them.
    pub(crate) ticks: u64,
    /// The abandoning what-if clients, if any.
    pub(crate) whatif: Option<Flood>,
}

/// `n` e-stops, each from released and flowing, with the what-if clients
/// `whatif` says posting and hanging up the whole time.
pub(crate) fn estop_latency(
    rt: &tokio::runtime::Runtime,
    n: usize,
    whatif: Hangups,
) -> Result<Estops> {
    let tap_cell: Arc<Mutex<Option<Arc<Tap>>>> = Arc::default();
    let cell = tap_cell.clone();
    let (g, rig) = start(
        rt,
        SimHuman::Idle,
        move |car| {
            let t = tap(car)?;
            let front = t.front;
            *cell.lock().map_err(|_| anyhow::anyhow!("poisoned"))? = Some(t);
            Ok(front)
        },
        None,
    )?;
    let t = tap_cell
        .lock()
        .ok()
        .and_then(|g| g.clone())
        .context("tap not started")?;
    let addr = g.addr;
    wait_until("links up", || {
        let s = g.shared.snapshot.load();
        s.arm.up && s.vehicle.up
    })?;
    let commands = || rig.car_stats().map_or(0, |c| c.commands);
    let (c0, t0) = (commands(), Instant::now());
    std::thread::sleep(Duration::from_secs(1));
    let rate = (commands() - c0) as f64 / t0.elapsed().as_secs_f64();
    eprintln!("commands reaching the car: {rate:.0} per second (configured 1000)");
    let client_rt = client_runtime()?;
    let stop = Arc::new(AtomicBool::new(false));
    let posted = abandon_whatifs(&client_rt, addr, whatif, &stop);
    // The clients connected and posting before the first stop.
    std::thread::sleep(Duration::from_millis(300));
    let m = &g.shared.metrics;
    let (posted0, counts0, whatif0, missed0, ticks0) = (
        posted.as_ref().map_or(0, |p| p.load(Ordering::Relaxed)),
        g.shared.whatif.counts(),
        thread_cpu("whatif"),
        m.missed.load(Ordering::Relaxed),
        m.ticks.load(Ordering::Relaxed),
    );
    let mut h = histogram();
    for _ in 0..n {
        // Released and flowing: plain (non-e-stop) commands on the wire again.
        if http(addr, "POST", "/api/estop/reset")? != 200 {
            bail!("reset refused during the benchmark");
        }
        t.plain_seen.store(false, Ordering::Release);
        wait_until("plain commands", || t.plain_seen.load(Ordering::Acquire))?;
        if let Ok(mut at) = t.estop_at.lock() {
            *at = None;
        }
        t.armed.store(true, Ordering::Release);
        let mut s = TcpStream::connect(addr)?;
        s.set_nodelay(true)?;
        let req = format!(
            "POST /api/estop HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: 0\r\n\r\n"
        );
        let t0 = Instant::now();
        s.write_all(req.as_bytes())?;
        wait_until("the e-stop on the wire", || {
            t.estop_at.lock().map(|a| a.is_some()).unwrap_or(false)
        })?;
        let at = t
            .estop_at
            .lock()
            .ok()
            .and_then(|a| *a)
            .context("no e-stop time")?;
        h.saturating_record((at.saturating_duration_since(t0).as_nanos() as u64).max(1));
        t.armed.store(false, Ordering::Release);
        let mut sink = Vec::new();
        let _ = s.read_to_end(&mut sink);
        std::thread::sleep(Duration::from_millis(3));
    }
    let (missed, ticks) = (
        m.missed.load(Ordering::Relaxed) - missed0,
        m.ticks.load(Ordering::Relaxed) - ticks0,
    );
    let whatif = posted.map(|p| Flood {
        posted: p.load(Ordering::Relaxed) - posted0,
        counts: counts_since(g.shared.whatif.counts(), counts0),
        cpu_s: thread_cpu("whatif") - whatif0,
    });
    stop.store(true, Ordering::Relaxed);
    client_rt.shutdown_timeout(Duration::from_secs(1));
    rt.block_on(g.stop());
    t.stop.store(true, Ordering::Relaxed);
    Ok(Estops {
        latency: h,
        command_rate: rate,
        missed,
        ticks,
        whatif,
    })
}
