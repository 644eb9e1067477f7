//! The car's on-board endpoint, emulated: serves `drivers::vehicle` on a UDP port and drives a [`CarPlant`].
//!
//! ```text
//!  gateway ──UDP──► bound socket (127.0.0.1:0 allowed; see local_addr)
//!                    each tick (default 200 Hz, absolute deadlines, missed ticks skipped):
//!                      drain datagrams → drivers::vehicle::car::CarSession
//!                                        (authenticated, new Command → plant.command)
//!                      plant.step(now, dt)
//!                      every 1/telemetry_rate: Telemetry → the session's gateway
//!                      whatever the session polls: Welcome, Heartbeat
//! ```
//!
//! The endpoint has no failsafe of its own: when commands stop it simply
//! stops calling `command()`, and the plant's failsafe brakes (as the real
//! car's firmware does). E-stop and hold commands reach the plant as zero.

use super::{Ticker, Worker, lock};
use crate::plant::CarPlant;
use control_core::params::MAX_SENSORS;
use drivers::session::Session as _;
use drivers::vehicle::auth::Key;
use drivers::vehicle::car::{CarLinkStats, CarSession, CarSessionConfig};
use drivers::vehicle::{CarCommand, MAX_PACKET, Telemetry};
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Most physics sub-steps after a stall.
pub const MAX_CATCHUP: u32 = 20;

/// How the emulated car endpoint behaves.
#[derive(Clone, Debug)]
pub struct CarEndpointConfig {
    /// The pre-shared key (the gateway's `vehicle.key_file`; `--sim` makes a fresh one per run).
    pub key: Key,
    /// Link id, the same as the gateway's.
    pub link_id: u8,
    /// Address to listen on.
    pub bind: SocketAddr,
    /// Physics steps per second.
    pub step_rate_hz: u32,
    /// Telemetry datagrams per second (rounded to whole steps).
    pub telemetry_rate_hz: u32,
    /// Heartbeats per second (rounded to whole steps).
    pub heartbeat_rate_hz: u32,
}

impl Default for CarEndpointConfig {
    /// Loopback, any port; 200 Hz physics, 100 Hz telemetry, 10 Hz heartbeat;
    /// link 0 with the insecure all-zero key (give it a real one, as `--sim` does).
    fn default() -> Self {
        Self {
            key: Key::insecure(),
            link_id: 0,
            bind: SocketAddr::from(([127, 0, 0, 1], 0)),
            step_rate_hz: 200,
            telemetry_rate_hz: 100,
            heartbeat_rate_hz: 10,
        }
    }
}

/// Counters of the car endpoint.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct CarStats {
    /// Valid commands handed to the plant.
    pub commands: u64,
    /// Valid heartbeats received.
    pub heartbeats: u64,
    /// Datagrams dropped (any reason: see `link`).
    pub dropped: u64,
    /// The link's counters by reason.
    pub link: CarLinkStats,
    /// Telemetry datagrams sent.
    pub telemetry_sent: u64,
    /// Physics steps taken.
    pub steps: u64,
    /// Ticks skipped after stalls.
    pub missed_ticks: u64,
    /// The last valid command received.
    pub last_command: Option<CarCommand>,
}

struct Shared {
    stats: Mutex<CarStats>,
}

/// A running car endpoint; stops when dropped.
pub struct CarEndpoint {
    shared: Arc<Shared>,
    local: SocketAddr,
    worker: Worker,
}

impl CarEndpoint {
    /// Bind and start serving `plant`.
    pub fn spawn(plant: impl CarPlant + 'static, config: CarEndpointConfig) -> io::Result<Self> {
        let sock = UdpSocket::bind(config.bind)?;
        let local = sock.local_addr()?;
        sock.set_nonblocking(true)?;
        let seed = drivers::vehicle::os_seed()?;
        let shared = Arc::new(Shared {
            stats: Mutex::new(CarStats::default()),
        });
        let sh = Arc::clone(&shared);
        let worker = Worker::spawn("car-emu", move |stop| {
            run(plant, &config, &sock, &sh, seed, stop);
        })?;
        Ok(Self {
            shared,
            local,
            worker,
        })
    }

    /// The address the endpoint listens on (give this to the gateway).
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// Counters now.
    pub fn stats(&self) -> CarStats {
        *lock(&self.shared.stats)
    }

    /// Stop the endpoint and close its socket (the car goes silent).
    pub fn stop(mut self) {
        self.worker.stop();
    }
}

fn every(step_rate: u32, rate: u32) -> u64 {
    u64::from((step_rate / rate.max(1)).max(1))
}

fn run(
    mut plant: impl CarPlant,
    cfg: &CarEndpointConfig,
    sock: &UdpSocket,
    sh: &Shared,
    seed: [u8; 32],
    stop: &AtomicBool,
) {
    let step_rate = cfg.step_rate_hz.max(1);
    let period = Duration::from_secs_f64(1.0 / f64::from(step_rate));
    let dt = period.as_secs_f64();
    let tlm_every = every(step_rate, cfg.telemetry_rate_hz);
    let mut link = CarSession::new(
        CarSessionConfig {
            link_id: cfg.link_id,
            heartbeat_rate_hz: f64::from(cfg.heartbeat_rate_hz),
        },
        cfg.key.clone(),
        seed,
        Instant::now(),
    );
    let mut estop_seen = false;
    let mut ticker = Ticker::new(period);
    let mut tick: u64 = 0;
    let mut sim_time = 0.0;
    let mut rx = [0u8; 2048];
    let mut out = Vec::with_capacity(MAX_PACKET);
    while !stop.load(Ordering::SeqCst) {
        let elapsed = ticker.wait();
        tick += u64::from(elapsed);
        let now = Instant::now();

        // Every datagram waiting; the session decides what may be acted on.
        loop {
            let (n, from) = match sock.recv_from(&mut rx) {
                Ok(r) => r,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(_) => break,
            };
            if let Some(c) = link.handle_input(now, (from, &rx[..n])) {
                estop_seen = c.flags & drivers::vehicle::CMD_ESTOP != 0;
                plant.command(c.effective(), sim_time);
            }
        }

        let steps = elapsed.min(MAX_CATCHUP);
        for _ in 0..steps {
            sim_time += dt;
            plant.step(sim_time, dt);
        }

        // A tick that skipped several periods still sends at most one telemetry.
        let crossed = |k: u64| tick / k != (tick - u64::from(elapsed)) / k;
        let mut telemetry_sent = 0;
        if crossed(tlm_every) {
            let (acc, gyro) = plant.imu();
            let mut t = Telemetry {
                acc,
                gyro,
                wheel_speed: plant.wheel_speed(),
                estop: estop_seen,
                ..Telemetry::default()
            };
            let mut ranges = [f64::MAX; MAX_SENSORS];
            t.count = plant.ranges(&mut ranges).min(MAX_SENSORS);
            t.ranges = ranges;
            if let Some(to) = link.send_telemetry(now, &t, &mut out)
                && sock.send_to(&out, to).is_ok()
            {
                telemetry_sent = 1;
            }
        }
        while let Some(to) = link.poll_transmit(now, &mut out) {
            let _ = sock.send_to(&out, to);
        }
        let mut st = lock(&sh.stats);
        let l = link.stats();
        st.commands = l.commands;
        st.heartbeats = l.heartbeats;
        st.dropped = l.dropped();
        st.link = l;
        st.last_command = link.last_command();
        st.telemetry_sent += telemetry_sent;
        st.steps += u64::from(steps);
        st.missed_ticks += u64::from(elapsed - 1);
    }
}
