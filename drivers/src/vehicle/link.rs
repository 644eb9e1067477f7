//! The gateway's end of the vehicle link: a UDP socket on its own thread, and a non-blocking handle.
//!
//! ```text
//!  control loop                VehicleLink thread                          car
//!  ────────────                ──────────────────                          ───
//!  send(cmd) ──► Mutex<wanted> ──► every 1/command_rate: Command ────────► :port
//!                                  (stale for command_stale_after → zero + HOLD)
//!                                  every 1/heartbeat_rate: Heartbeat ────►
//!  latest()  ◄── Mutex<latest> ◄── recv: magic, version, CRC, length,    ◄── Telemetry, Heartbeat
//!  health()  ◄── HealthTracker       source address, session/seq checks
//! ```
//!
//! The link is up while valid datagrams from the car keep arriving within
//! `silence_timeout` (default 100 ms) and goes up again on the first valid one
//! after a silence. Anything dropped is counted by reason in [`LinkHealth`].
//! Dropping the handle sends three e-stop commands before the socket closes.

use super::{
    Body, CarCommand, Header, Heartbeat, MAX_PACKET, Packet, PacketError, PeerFilter, Telemetry,
    decode, encode, new_session_id,
};
use crate::health::{HealthTracker, LinkHealth, Received, SeqVerdict};
use crate::slot::lock;
use control_core::VehicleCommand;
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

/// How to reach the car.
#[derive(Clone, Debug, PartialEq)]
pub struct VehicleLinkConfig {
    /// The car's address; datagrams from anywhere else are dropped as foreign.
    pub car: SocketAddr,
    /// Local address to bind (port 0: any free port).
    pub bind: SocketAddr,
    /// Commands sent per second.
    pub command_rate_hz: f64,
    /// Heartbeats sent per second.
    pub heartbeat_rate_hz: f64,
    /// No valid datagram from the car for this long: link down.
    pub silence_timeout: Duration,
    /// A command not refreshed by `send` for this long is replaced by zero with `CMD_HOLD`.
    pub command_stale_after: Duration,
}

impl VehicleLinkConfig {
    /// Defaults for a car at `car`: 100 Hz commands, 10 Hz heartbeats, 100 ms silence timeout.
    pub fn new(car: SocketAddr) -> Self {
        let bind = if car.is_ipv4() {
            SocketAddr::from(([0, 0, 0, 0], 0))
        } else {
            SocketAddr::from(([0u16; 8], 0))
        };
        Self {
            car,
            bind,
            command_rate_hz: 100.0,
            heartbeat_rate_hz: 10.0,
            silence_timeout: Duration::from_millis(100),
            command_stale_after: Duration::from_millis(100),
        }
    }
}

/// The newest telemetry with the car's own timestamp.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CarReading {
    /// Sensor values.
    pub telemetry: Telemetry,
    /// The car's clock when it sent them, µs.
    pub car_time_us: u64,
}

struct State {
    tracker: HealthTracker,
    latest: Option<(CarReading, Instant)>,
    wanted: Option<(CarCommand, Instant)>,
    rtt: Option<Duration>,
    last_sent: Option<CarCommand>,
}

struct Shared {
    state: Mutex<State>,
    stop: AtomicBool,
}

/// Handle to the vehicle link; every method returns at once.
pub struct VehicleLink {
    shared: Arc<Shared>,
    local: SocketAddr,
    thread: Option<JoinHandle<()>>,
}

impl VehicleLink {
    /// Bind the socket and start the thread.
    pub fn spawn(config: VehicleLinkConfig) -> io::Result<Self> {
        let socket = UdpSocket::bind(config.bind)?;
        let local = socket.local_addr()?;
        // Paced by park_timeout (a precise futex wait), not SO_RCVTIMEO, whose
        // timeout is rounded up to the kernel tick (4–10 ms): see `run`.
        socket.set_nonblocking(true)?;
        let mut tracker = HealthTracker::new(config.silence_timeout);
        tracker.set_connected(true);
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                tracker,
                latest: None,
                wanted: None,
                rtt: None,
                last_sent: None,
            }),
            stop: AtomicBool::new(false),
        });
        let sh = Arc::clone(&shared);
        let thread = thread::Builder::new()
            .name("vehicle-link".into())
            .spawn(move || run(&config, &socket, &sh))?;
        Ok(Self {
            shared,
            local,
            thread: Some(thread),
        })
    }

    /// The local address the socket is bound to.
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// Set the command to send (resent at the command rate until replaced or stale).
    /// Non-finite values and e-stop become a zero command; values are clamped to the protocol limits.
    pub fn send(&self, cmd: VehicleCommand, estop: bool) {
        let c = if estop || !cmd.v.is_finite() || !cmd.steer.is_finite() {
            CarCommand {
                flags: if estop {
                    super::CMD_ESTOP
                } else {
                    super::CMD_HOLD
                },
                ..CarCommand::ESTOP
            }
        } else {
            CarCommand {
                speed: cmd.v.clamp(-super::MAX_SPEED, super::MAX_SPEED) as f32,
                steer: cmd.steer.clamp(-super::MAX_STEER, super::MAX_STEER) as f32,
                flags: 0,
            }
        };
        lock(&self.shared.state).wanted = Some((c, Instant::now()));
        if estop && let Some(t) = &self.thread {
            // Do not wait for the next command period: send the stop now.
            t.thread().unpark();
        }
    }

    /// The newest telemetry and how old it is (`None` before the first).
    pub fn latest(&self) -> Option<Received<CarReading>> {
        lock(&self.shared.state).latest.map(|(value, at)| Received {
            value,
            at,
            age: at.elapsed(),
        })
    }

    /// Health snapshot.
    pub fn health(&self) -> LinkHealth {
        lock(&self.shared.state).tracker.snapshot(Instant::now())
    }

    /// Round-trip time of the last echoed heartbeat.
    pub fn rtt(&self) -> Option<Duration> {
        lock(&self.shared.state).rtt
    }

    /// The last command put on the wire (what the car was told).
    pub fn last_sent(&self) -> Option<CarCommand> {
        lock(&self.shared.state).last_sent
    }
}

impl Drop for VehicleLink {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Outgoing side: our session, our sequence numbers, our clock.
struct Sender {
    session: u32,
    seq: u32,
    epoch: Instant,
    buf: Vec<u8>,
}

impl Sender {
    fn header(&mut self, now: Instant) -> Header {
        self.seq = self.seq.wrapping_add(1);
        Header {
            session: self.session,
            seq: self.seq,
            time_us: now.duration_since(self.epoch).as_micros() as u64,
        }
    }

    fn send(&mut self, sock: &UdpSocket, to: SocketAddr, body: Body, sh: &Shared, now: Instant) {
        let p = Packet {
            header: self.header(now),
            body,
        };
        encode(&p, &mut self.buf);
        let ok = sock.send_to(&self.buf, to).is_ok();
        let mut st = lock(&sh.state);
        let c = st.tracker.counters_mut();
        if ok {
            c.sent += 1;
        } else {
            c.send_errors += 1;
        }
        if let (true, Body::Command(cmd)) = (ok, body) {
            st.last_sent = Some(cmd);
        }
    }
}

fn period(rate_hz: f64) -> Duration {
    Duration::from_secs_f64(1.0 / rate_hz.clamp(0.1, 10_000.0))
}

fn run(cfg: &VehicleLinkConfig, sock: &UdpSocket, sh: &Shared) {
    let cmd_period = period(cfg.command_rate_hz);
    let hb_period = period(cfg.heartbeat_rate_hz);
    let mut tx = Sender {
        session: new_session_id(),
        seq: 0,
        epoch: Instant::now(),
        buf: Vec::with_capacity(MAX_PACKET),
    };
    let mut peer = PeerFilter::default();
    let mut echo = Heartbeat::default();
    let mut next_cmd = Instant::now();
    let mut next_hb = Instant::now();
    let mut buf = [0u8; 2048];
    let mut idle = false;
    let mut last_estop = false;
    while !sh.stop.load(Ordering::SeqCst) {
        let now = Instant::now();
        // A fresh e-stop goes out at once (send() unparks this thread for it).
        let estop_now = lock(&sh.state)
            .wanted
            .is_some_and(|(c, _)| c.flags & super::CMD_ESTOP != 0);
        if estop_now && !last_estop {
            next_cmd = now;
        }
        last_estop = estop_now;
        if now >= next_cmd {
            let cmd = {
                let st = lock(&sh.state);
                match st.wanted {
                    Some((c, at))
                        if now.saturating_duration_since(at) <= cfg.command_stale_after =>
                    {
                        c
                    }
                    // Nothing fresh from the control loop: tell the car to stand still.
                    _ => CarCommand {
                        flags: super::CMD_HOLD,
                        ..CarCommand::ESTOP
                    },
                }
            };
            tx.send(sock, cfg.car, Body::Command(cmd), sh, now);
            next_cmd += cmd_period;
            if next_cmd <= now {
                next_cmd = now + cmd_period; // after a stall: skip, do not burst
            }
        }
        if now >= next_hb {
            tx.send(sock, cfg.car, Body::Heartbeat(echo), sh, now);
            next_hb += hb_period;
            if next_hb <= now {
                next_hb = now + hb_period;
            }
        }
        if idle {
            // Nothing queued: sleep to the next send, at most 1 ms so telemetry
            // is read within a millisecond whatever the command rate.
            let wait = next_cmd
                .min(next_hb)
                .saturating_duration_since(Instant::now())
                .min(Duration::from_millis(1));
            thread::park_timeout(wait);
        }
        let (n, from) = match sock.recv_from(&mut buf) {
            Ok(r) => {
                idle = false;
                r
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                idle = true;
                continue;
            }
            Err(e) => {
                idle = true;
                // e.g. ICMP port unreachable reported on the socket: the car is not there.
                tracing::debug!(error = %e, "vehicle recv");
                continue;
            }
        };
        let now = Instant::now();
        let mut st = lock(&sh.state);
        if from != cfg.car {
            st.tracker.counters_mut().foreign += 1;
            continue;
        }
        let p = match decode(&buf[..n]) {
            Ok(p) => p,
            Err(e) => {
                let c = st.tracker.counters_mut();
                match e {
                    PacketError::Truncated => c.framing_errors += 1,
                    PacketError::Foreign | PacketError::Version(_) => c.foreign += 1,
                    PacketError::Crc => c.crc_errors += 1,
                    PacketError::Malformed => c.malformed += 1,
                }
                continue;
            }
        };
        if matches!(p.body, Body::Command(_)) {
            // Only the car sends to us; a command coming back is someone else's traffic.
            st.tracker.counters_mut().foreign += 1;
            continue;
        }
        match peer.check(&p.header) {
            SeqVerdict::Stale => {
                st.tracker.counters_mut().stale += 1;
                continue;
            }
            SeqVerdict::Accept { lost } => st.tracker.counters_mut().lost += u64::from(lost),
        }
        st.tracker.on_frame(now);
        match p.body {
            Body::Telemetry(t) => {
                st.latest = Some((
                    CarReading {
                        telemetry: t,
                        car_time_us: p.header.time_us,
                    },
                    now,
                ));
            }
            Body::Heartbeat(h) => {
                echo = Heartbeat {
                    echo_session: p.header.session,
                    echo_seq: p.header.seq,
                    echo_time_us: p.header.time_us,
                };
                if h.echo_session == tx.session {
                    let sent = tx.epoch + Duration::from_micros(h.echo_time_us);
                    st.rtt = Some(now.saturating_duration_since(sent));
                }
            }
            Body::Command(_) => {}
        }
    }
    // Last words: the car brakes now instead of waiting for its own failsafe.
    for _ in 0..3 {
        tx.send(
            sock,
            cfg.car,
            Body::Command(CarCommand::ESTOP),
            sh,
            Instant::now(),
        );
    }
}
