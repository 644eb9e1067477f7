//! The arm's serial adapter: threads that own the port and feed an [`ArmSession`], and a non-blocking handle.
//!
//! ```text
//!  control loop (1 kHz)         ArmLink threads (this file)                       Teensy
//!  ───────────────────          ─────────────────────────────                     ──────
//!  latest() ─┐                  reader: read (5 ms timeout) ─► handle_input ◄───── Sample
//!  health() ─┼─► Mutex<ArmSession>                                                HelloAck
//!  firmware()┘        ▲         writer: wait for send() or poll_timeout,
//!  send() ──► Slot ───┴──────────────── set_command ─► poll_transmit ─► write ───► Command
//!                                                                                  Hello
//!                               port gone? port_closed, retry open every 200 ms
//! ```
//!
//! All protocol logic (handshake, Hello retries, sequence filter, joint
//! decoding, the write-once command, last words) is in [`super::session`]; this
//! file only moves bytes and reads the clock. The writer is a thread of its own
//! so that a command goes out as soon as [`ArmLink::send`] queues it rather
//! than after the reader's next read returns.
//!
//! No handle method waits on I/O: they copy values out of the session mutex,
//! which the threads hold only while the session handles one read or produces
//! one frame (microseconds). Dropping the handle runs the session's `close`:
//! one disabling command, and the port stays open until the firmware echoes it
//! or [`LAST_WORDS_TIMEOUT`](super::session::LAST_WORDS_TIMEOUT) (50 ms) passes.

use super::HelloAck;
use super::joints::JointConfig;
use super::session::{ArmSession, ArmSessionConfig};
use crate::health::{LinkHealth, Received};
use crate::session::Session as _;
use crate::slot::{Slot, lock};
use serialport::{ClearBuffer, SerialPort, TTYPort};
use std::io::{self, Read, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

pub use super::session::ArmReading;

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

impl ArmLinkConfig {
    fn session(&self) -> ArmSessionConfig {
        ArmSessionConfig {
            silence_timeout: self.silence_timeout,
            hello_interval: self.hello_interval,
            joints: self.joints,
        }
    }
}

/// What the user wants the motors to do.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Wanted {
    duty: [f64; 3],
    enable: bool,
}

struct Shared {
    session: Mutex<ArmSession>,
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
            session: Mutex::new(ArmSession::new(config.session())),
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
        lock(&self.shared.session).latest(Instant::now())
    }

    /// Queue duties (−1…1, clamped; NaN → 0) for the next write; a newer call replaces an unsent one.
    pub fn send(&self, duty: [f64; 3], enable: bool) {
        self.shared.outbox.put(Wanted { duty, enable });
    }

    /// Health snapshot.
    pub fn health(&self) -> LinkHealth {
        lock(&self.shared.session).health(Instant::now())
    }

    /// What the firmware said in its last HelloAck.
    pub fn firmware(&self) -> Option<HelloAck> {
        lock(&self.shared.session).firmware()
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
                serve(sh, port);
                lock(&sh.session).port_closed();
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
    // Stopped with no port open: nothing to say.
    lock(&sh.session).close(Instant::now());
}

/// One open port: reader here, writer on its own thread, until either fails or the writer has said its last words.
fn serve(sh: &Arc<Shared>, mut port: TTYPort) {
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
    lock(&sh.session).port_opened(Instant::now());
    let dead = Arc::new(AtomicBool::new(false));
    let writer = {
        let (sh, dead) = (Arc::clone(sh), Arc::clone(&dead));
        thread::Builder::new()
            .name("arm-link-tx".into())
            .spawn(move || writer_main(&mut wport, &sh, &dead))
    };
    let writer = match writer {
        Ok(w) => w,
        Err(e) => {
            tracing::warn!(error = %e, "cannot start arm writer thread");
            return;
        }
    };
    let mut buf = [0u8; 1024];
    // On stop the writer sends the last words and sets `dead` once they are
    // echoed (or timed out); reading goes on until then so the echo can be seen.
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
        lock(&sh.session).handle_input(Instant::now(), &buf[..n]);
    }
    dead.store(true, Ordering::SeqCst);
    sh.outbox.wake();
    let _ = writer.join();
}

/// Longest the writer sleeps without a reason, so it notices `dead` and `stop`.
const IDLE_WAIT: Duration = Duration::from_millis(20);

fn writer_main(port: &mut TTYPort, sh: &Shared, dead: &AtomicBool) {
    let mut out = Vec::with_capacity(64);
    loop {
        let stopping = sh.stop.load(Ordering::SeqCst);
        if dead.load(Ordering::SeqCst) {
            return;
        }
        if stopping {
            lock(&sh.session).close(Instant::now());
        }
        // Write everything the session has for now, one frame at a time.
        while lock(&sh.session)
            .poll_transmit(Instant::now(), &mut out)
            .is_some()
        {
            let ok = port.write_all(&out);
            lock(&sh.session).on_write(ok.is_ok());
            if let Err(e) = ok {
                tracing::debug!(error = %e, "arm port write failed");
                // A full buffer times out and costs one frame; anything else means the port is gone.
                if e.kind() != io::ErrorKind::TimedOut {
                    dead.store(true, Ordering::SeqCst);
                    return;
                }
            }
        }
        let (wake, done) = {
            let mut s = lock(&sh.session);
            let now = Instant::now();
            (s.poll_timeout(now), s.close_status(now).is_done())
        };
        if stopping {
            // Closing a port can discard what is still in flight: push the last words out.
            let _ = port.flush();
            if done {
                dead.store(true, Ordering::SeqCst);
                return;
            }
            // Waiting for the echo, which the reader sees.
            thread::sleep(Duration::from_millis(1));
            continue;
        }
        let wait = wake.map_or(IDLE_WAIT, |t| {
            t.saturating_duration_since(Instant::now())
                .clamp(Duration::from_micros(100), IDLE_WAIT)
        });
        if let Some(w) = sh.outbox.take_timeout(wait) {
            lock(&sh.session).set_command(Instant::now(), w.duty, w.enable);
        }
    }
}
