//! The arm's serial adapter: an I/O thread that owns the port, and a non-blocking handle.
//!
//! ```text
//!  control loop (1 kHz)             ArmLink I/O threads                 Teensy
//!  ───────────────────              ──────────────────────              ──────
//!  latest() ──► Mutex<latest> ◄──── reader: read ─► Decoder ─► joints ◄── Sample
//!  send()   ──► Slot<command> ────► writer: seq++ ─► encode ─► write ──► Command
//!  health() ──► HealthTracker                 Hello every 100 ms while down
//!                                   port gone? close, retry open every 200 ms
//! ```
//!
//! No handle method waits on I/O: they copy values out of a mutex that the
//! I/O threads hold only while they copy values in. A command is written once;
//! the link never repeats a stale command, so a stalled control loop lets the
//! firmware's 50 ms watchdog zero the motors. Dropping the handle sends one
//! disabling command before closing the port.

use super::joints::{JointConfig, JointDecoder, JointState};
use super::{Command, Decoder, Hello, HelloAck, Message, PROTOCOL_VERSION, Sample, encode};
use crate::health::{HealthTracker, LinkHealth, Received, SeqFilter, SeqVerdict};
use crate::slot::{Slot, lock};
use serialport::{ClearBuffer, SerialPort, TTYPort};
use std::io::{self, Read, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

/// How to reach the arm controller.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmLinkConfig {
    /// Serial port path (prefer a stable name such as `/dev/serial/by-id/...`).
    pub path: PathBuf,
    /// Baud rate (a Teensy's USB CDC ignores it; a real UART needs ≥ 460800 for 1 kHz).
    pub baud: u32,
    /// How long one read waits for bytes; bounds how fast the thread notices a stop.
    pub read_timeout: Duration,
    /// No valid sample for this long: link down.
    pub silence_timeout: Duration,
    /// Wait between attempts to reopen a missing port.
    pub reconnect_interval: Duration,
    /// Wait between Hello frames while the link is down.
    pub hello_interval: Duration,
    /// Counts → joint angles, grip thresholds.
    pub joints: JointConfig,
}

impl ArmLinkConfig {
    /// Defaults for the port at `path`: 115200 baud, 50 ms silence timeout.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            baud: 115_200,
            read_timeout: Duration::from_millis(5),
            silence_timeout: Duration::from_millis(50),
            reconnect_interval: Duration::from_millis(200),
            hello_interval: Duration::from_millis(100),
            joints: JointConfig::default(),
        }
    }
}

/// The newest sample, raw and decoded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmReading {
    /// The frame as the firmware sent it.
    pub sample: Sample,
    /// Joint angles, rates and grip decoded from it (and its predecessors).
    pub joints: JointState,
}

/// What the user wants the motors to do.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Wanted {
    duty: [f64; 3],
    enable: bool,
}

struct State {
    tracker: HealthTracker,
    latest: Option<(ArmReading, Instant)>,
    firmware: Option<HelloAck>,
    /// Set when the HelloAck of the current session matched our version.
    session_ok: bool,
}

struct Shared {
    state: Mutex<State>,
    outbox: Slot<Wanted>,
    stop: AtomicBool,
}

/// Handle to the arm link; every method returns at once.
pub struct ArmLink {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl ArmLink {
    /// Start the I/O thread; it opens the port (and keeps reopening it) by itself.
    pub fn spawn(config: ArmLinkConfig) -> io::Result<Self> {
        let shared = Arc::new(Shared {
            state: Mutex::new(State {
                tracker: HealthTracker::new(config.silence_timeout),
                latest: None,
                firmware: None,
                session_ok: false,
            }),
            outbox: Slot::new(),
            stop: AtomicBool::new(false),
        });
        let sh = Arc::clone(&shared);
        let thread = thread::Builder::new()
            .name("arm-link".into())
            .spawn(move || io_main(&config, &sh))?;
        Ok(Self {
            shared,
            thread: Some(thread),
        })
    }

    /// The newest sample and how old it is (`None` before the first).
    pub fn latest(&self) -> Option<Received<ArmReading>> {
        let st = lock(&self.shared.state);
        st.latest.map(|(value, at)| Received {
            value,
            at,
            age: at.elapsed(),
        })
    }

    /// Queue duties (−1…1, clamped; NaN → 0) for the next write; a newer call replaces an unsent one.
    pub fn send(&self, duty: [f64; 3], enable: bool) {
        self.shared.outbox.put(Wanted { duty, enable });
    }

    /// Health snapshot.
    pub fn health(&self) -> LinkHealth {
        lock(&self.shared.state).tracker.snapshot(Instant::now())
    }

    /// What the firmware said in its last HelloAck.
    pub fn firmware(&self) -> Option<HelloAck> {
        lock(&self.shared.state).firmware
    }
}

impl Drop for ArmLink {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.outbox.wake();
        if let Some(t) = self.thread.take() {
            // The thread never panics on data; a panic here is a bug already reported.
            let _ = t.join();
        }
    }
}

fn sleep_unless_stopped(sh: &Shared, d: Duration) {
    let end = Instant::now() + d;
    while !sh.stop.load(Ordering::SeqCst) {
        let now = Instant::now();
        if now >= end {
            break;
        }
        thread::sleep((end - now).min(Duration::from_millis(10)));
    }
}

fn io_main(cfg: &ArmLinkConfig, sh: &Arc<Shared>) {
    let mut logged_missing = false;
    while !sh.stop.load(Ordering::SeqCst) {
        let path = cfg.path.to_string_lossy().into_owned();
        match serialport::new(path, cfg.baud)
            .timeout(cfg.read_timeout)
            .open_native()
        {
            Ok(port) => {
                tracing::info!(path = %cfg.path.display(), "arm port open");
                logged_missing = false;
                session(cfg, sh, port);
                let mut st = lock(&sh.state);
                st.session_ok = false;
                st.tracker.set_connected(false);
                drop(st);
                tracing::warn!(path = %cfg.path.display(), "arm port closed");
                // A device that opens and fails at once must not make this a busy loop.
                sleep_unless_stopped(sh, cfg.reconnect_interval.min(Duration::from_millis(50)));
            }
            Err(e) => {
                if !logged_missing {
                    tracing::warn!(path = %cfg.path.display(), error = %e, "arm port unavailable; retrying");
                    logged_missing = true;
                }
                sleep_unless_stopped(sh, cfg.reconnect_interval);
            }
        }
    }
}

/// One open port: reader here, writer on its own thread, until either fails or stop.
fn session(cfg: &ArmLinkConfig, sh: &Arc<Shared>, mut port: TTYPort) {
    // Bytes queued before we opened are stale; so is any command from the last session.
    let _ = port.clear(ClearBuffer::Input);
    sh.outbox.clear();
    let mut wport = match port.try_clone_native() {
        Ok(p) => p,
        Err(e) => {
            tracing::warn!(error = %e, "cannot clone arm port");
            return;
        }
    };
    let _ = wport.set_timeout(Duration::from_millis(20));
    let dead = Arc::new(AtomicBool::new(false));
    let writer = {
        let (sh, dead, hello_every) = (Arc::clone(sh), Arc::clone(&dead), cfg.hello_interval);
        thread::Builder::new()
            .name("arm-link-tx".into())
            .spawn(move || writer_main(&mut wport, &sh, &dead, hello_every))
    };
    let writer = match writer {
        Ok(w) => w,
        Err(e) => {
            tracing::warn!(error = %e, "cannot start arm writer thread");
            return;
        }
    };

    let mut decoder = Decoder::new();
    let mut joints = JointDecoder::new(cfg.joints);
    let mut seq = SeqFilter::default();
    let mut seen = decoder.stats();
    let mut buf = [0u8; 1024];
    let mut frames: Vec<Message> = Vec::with_capacity(64);
    // On stop the writer sends its last command and then sets `dead`; reading
    // goes on until then so that command's echo can be seen.
    while !dead.load(Ordering::SeqCst) {
        let n = match port.read(&mut buf) {
            Ok(0) => break, // EOF: the device went away
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
                ) =>
            {
                continue;
            }
            Err(e) => {
                tracing::debug!(error = %e, "arm port read failed");
                break;
            }
        };
        let now = Instant::now();
        frames.clear();
        decoder.decode(&buf[..n], |m| frames.push(m));
        let mut st = lock(&sh.state);
        let stats = decoder.stats();
        let c = st.tracker.counters_mut();
        c.crc_errors += stats.crc_errors - seen.crc_errors;
        c.framing_errors += stats.framing_errors - seen.framing_errors;
        c.malformed += stats.malformed - seen.malformed;
        seen = stats;
        for m in frames.drain(..) {
            match m {
                Message::HelloAck(ack) => {
                    st.firmware = Some(ack);
                    let ok = ack.version == PROTOCOL_VERSION;
                    st.tracker.counters_mut().version_mismatch = !ok;
                    st.session_ok = ok;
                    st.tracker.set_connected(ok);
                    seq.reset();
                    joints.reset();
                }
                Message::Sample(s) if st.session_ok => match seq.check_bits(u32::from(s.seq), 16) {
                    SeqVerdict::Accept { lost } => {
                        st.tracker.counters_mut().lost += u64::from(lost);
                        let j = joints.update(&s);
                        st.latest = Some((
                            ArmReading {
                                sample: s,
                                joints: j,
                            },
                            now,
                        ));
                        st.tracker.on_frame(now);
                    }
                    SeqVerdict::Stale => st.tracker.counters_mut().stale += 1,
                },
                // Samples before the handshake, or frames meant for the firmware.
                _ => st.tracker.counters_mut().foreign += 1,
            }
        }
    }
    dead.store(true, Ordering::SeqCst);
    sh.outbox.wake();
    let _ = writer.join();
}

fn writer_main(port: &mut TTYPort, sh: &Shared, dead: &AtomicBool, hello_every: Duration) {
    let mut seq: u16 = 0;
    let mut next_hello = Instant::now();
    let mut out = Vec::with_capacity(64);
    loop {
        let stopping = sh.stop.load(Ordering::SeqCst);
        if !stopping && dead.load(Ordering::SeqCst) {
            return;
        }
        let now = Instant::now();
        let (up, session_ok) = {
            let st = lock(&sh.state);
            (st.tracker.is_up(now), st.session_ok)
        };
        out.clear();
        if stopping {
            if session_ok {
                // Last words: motors off now, rather than after the watchdog. Keep
                // the port open until the firmware echoes it (or 50 ms), because
                // closing a port can discard what is still in flight.
                seq = seq.wrapping_add(1);
                encode(
                    &Message::Command(Command::from_duty(seq, [0.0; 3], false)),
                    &mut out,
                );
                let _ = port.write_all(&out);
                let _ = port.flush();
                let end = Instant::now() + Duration::from_millis(50);
                while Instant::now() < end && !dead.load(Ordering::SeqCst) {
                    let echoed = lock(&sh.state)
                        .latest
                        .is_some_and(|(r, _)| r.sample.cmd_seq == seq);
                    if echoed {
                        break;
                    }
                    thread::sleep(Duration::from_millis(1));
                }
            }
            dead.store(true, Ordering::SeqCst);
            return;
        }
        if !up && now >= next_hello {
            encode(
                &Message::Hello(Hello {
                    version: PROTOCOL_VERSION,
                }),
                &mut out,
            );
            next_hello = now + hello_every;
        }
        if !out.is_empty() && !write(port, sh, &out) {
            dead.store(true, Ordering::SeqCst);
            return;
        }
        let wait = if up {
            Duration::from_millis(20)
        } else {
            next_hello.saturating_duration_since(now)
        };
        let Some(w) = sh.outbox.take_timeout(wait.max(Duration::from_millis(1))) else {
            continue;
        };
        if !lock(&sh.state).session_ok {
            continue; // no session yet: a command would be ignored (and is stale by the time there is one)
        }
        seq = seq.wrapping_add(1);
        out.clear();
        encode(
            &Message::Command(Command::from_duty(seq, w.duty, w.enable)),
            &mut out,
        );
        if !write(port, sh, &out) {
            dead.store(true, Ordering::SeqCst);
            return;
        }
    }
}

/// Write one frame; false when the port is gone.
fn write(port: &mut TTYPort, sh: &Shared, frame: &[u8]) -> bool {
    match port.write_all(frame) {
        Ok(()) => {
            lock(&sh.state).tracker.counters_mut().sent += 1;
            true
        }
        Err(e) => {
            lock(&sh.state).tracker.counters_mut().send_errors += 1;
            // A full buffer times out and costs one frame; anything else means the port is gone.
            e.kind() == io::ErrorKind::TimedOut
        }
    }
}
