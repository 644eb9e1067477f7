//! The Teensy arm firmware, emulated: serves `drivers::arm` on a pseudo-terminal and drives an [`ArmPlant`].
//!
//! ```text
//!  gateway ── opens ──► /dev/pts/N (or a symlink to it) ═══ pty ═══ master ◄── this thread, 1 kHz:
//!                                                                    read Hello/Command frames
//!                                                                    watchdog: no valid command 50 ms → duty 0
//!                                                                    plant.step(duty, 1 ms)
//!                                                                    write Sample
//! ```
//!
//! The tick runs on absolute deadlines; after a stall the missed ticks are
//! counted and skipped (the plant is stepped through them in 1 ms sub-steps,
//! at most [`MAX_CATCHUP`], so physics keeps real time without a burst of frames).
//!
//! Unplugging: a pty's `/dev/pts/N` disappears when its master closes, and a
//! new pair gets a new name. So [`Firmware::unplug`] closes the pty and
//! removes the configured symlink, and [`Firmware::replug`] opens a new pair
//! and points the symlink at it: the same thing udev's `/dev/serial/by-id/…`
//! links do for a real USB device. The emulated Teensy stays powered through
//! an unplug (its encoder counts and clock continue); the gateway must say
//! Hello again.

use super::{Ticker, Worker, lock};
use crate::plant::ArmPlant;
use drivers::arm::{
    self, Command, Decoder, HelloAck, Message, PROTOCOL_VERSION, STATUS_ENABLED,
    STATUS_GRIP_ABSENT, STATUS_OVERRUN, STATUS_WATCHDOG, Sample,
};
use drivers::cobs;
use drivers::serialport::{SerialPort, TTYPort};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Most 1 ms sub-steps the plant is advanced by after a stall.
pub const MAX_CATCHUP: u32 = 20;

/// Firmware build number reported in the HelloAck.
pub const FIRMWARE_BUILD: u16 = 1;

/// How the emulated firmware behaves.
#[derive(Clone, Debug, PartialEq)]
pub struct FirmwareConfig {
    /// Tick (and sample) rate, Hz.
    pub rate_hz: u32,
    /// No valid command for this long: motors zeroed and `STATUS_WATCHDOG` reported.
    pub watchdog: Duration,
    /// Keep a symlink here pointing at the current pty (the "stable device name").
    pub link_path: Option<PathBuf>,
}

impl Default for FirmwareConfig {
    /// 1 kHz, 50 ms watchdog, no symlink.
    fn default() -> Self {
        Self {
            rate_hz: 1000,
            watchdog: Duration::from_millis(50),
            link_path: None,
        }
    }
}

/// Counters and current state of the emulated firmware.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FirmwareStats {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks skipped after stalls.
    pub missed_ticks: u64,
    /// Samples written to the line.
    pub samples_sent: u64,
    /// Samples that could not be written (nobody on the line, or no room for [`WRITE_TIMEOUT`]);
    /// their sequence numbers are used anyway, so the gateway counts them as lost.
    pub tx_dropped: u64,
    /// Valid commands received.
    pub commands: u64,
    /// Hello frames received.
    pub hellos: u64,
    /// Frames received with a bad CRC.
    pub rx_crc_errors: u64,
    /// Frames received with bad framing.
    pub rx_framing_errors: u64,
    /// Times the watchdog zeroed the motors.
    pub watchdog_trips: u64,
    /// The watchdog holds the motors at zero now.
    pub watchdog_active: bool,
    /// Motors enabled now.
    pub enabled: bool,
    /// Duties applied to the plant now.
    pub duty: [f64; 3],
    /// Sequence number of the last applied command.
    pub cmd_seq: u16,
    /// Samples whose contents were damaged on purpose ([`Firmware::corrupt_next`]).
    pub corrupted: u64,
}

struct Shared {
    port: Mutex<Option<TTYPort>>,
    pts: Mutex<Option<PathBuf>>,
    generation: AtomicU64,
    stats: Mutex<FirmwareStats>,
    corrupt: AtomicU32,
    inject: Mutex<Vec<u8>>,
}

/// A running emulated firmware; stops when dropped.
pub struct Firmware {
    shared: Arc<Shared>,
    config: FirmwareConfig,
    worker: Option<Worker>,
}

impl Firmware {
    /// Open a pty and start serving `plant` on it.
    pub fn spawn(plant: impl ArmPlant + 'static, config: FirmwareConfig) -> io::Result<Self> {
        let shared = Arc::new(Shared {
            port: Mutex::new(None),
            pts: Mutex::new(None),
            generation: AtomicU64::new(0),
            stats: Mutex::new(FirmwareStats::default()),
            corrupt: AtomicU32::new(0),
            inject: Mutex::new(Vec::new()),
        });
        let mut fw = Self {
            shared: Arc::clone(&shared),
            config: config.clone(),
            worker: None,
        };
        fw.plug()?;
        fw.worker = Some(Worker::spawn("firmware-emu", move |stop| {
            run(plant, &config, &shared, stop)
        })?);
        Ok(fw)
    }

    /// Path the gateway should open: the symlink if configured, else the current pty.
    pub fn path(&self) -> Option<PathBuf> {
        match &self.config.link_path {
            Some(p) => Some(p.clone()),
            None => lock(&self.shared.pts).clone(),
        }
    }

    /// Pull the cable: close the pty (its path disappears) and remove the symlink.
    pub fn unplug(&self) {
        let mut port = lock(&self.shared.port);
        *port = None;
        *lock(&self.shared.pts) = None;
        if let Some(link) = &self.config.link_path {
            let _ = std::fs::remove_file(link);
        }
    }

    /// Plug the cable back in: a new pty, the symlink pointed at it.
    pub fn replug(&self) -> io::Result<()> {
        self.unplug();
        self.plug()
    }

    fn plug(&self) -> io::Result<()> {
        let (mut master, slave) = TTYPort::pair().map_err(io::Error::from)?;
        let name = slave
            .name()
            .ok_or_else(|| io::Error::other("pty slave has no name"))?;
        // The gateway opens the slave by its path; we hold only the master, so
        // when the gateway closes its end our reads and writes fail fast instead of blocking.
        drop(slave);
        master
            .set_timeout(Duration::ZERO)
            .map_err(io::Error::from)?;
        let pts = PathBuf::from(name);
        if let Some(link) = &self.config.link_path {
            repoint_symlink(&pts, link)?;
        }
        *lock(&self.shared.pts) = Some(pts);
        *lock(&self.shared.port) = Some(master);
        self.shared.generation.fetch_add(1, Ordering::SeqCst);
        Ok(())
    }

    /// Damage the contents (not the framing) of the next `n` samples, so the gateway sees CRC errors.
    pub fn corrupt_next(&self, n: u32) {
        self.shared.corrupt.fetch_add(n, Ordering::SeqCst);
    }

    /// Write these raw bytes onto the line before the next sample (line noise).
    pub fn inject(&self, bytes: &[u8]) {
        lock(&self.shared.inject).extend_from_slice(bytes);
    }

    /// Counters and state now.
    pub fn stats(&self) -> FirmwareStats {
        *lock(&self.shared.stats)
    }

    /// Stop the thread and close the pty.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        if let Some(mut w) = self.worker.take() {
            w.stop();
        }
        self.unplug();
    }
}

impl Drop for Firmware {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn repoint_symlink(target: &Path, link: &Path) -> io::Result<()> {
    // Create beside it and rename over it, so the link never points nowhere mid-update.
    let tmp = link.with_extension("tmp-link");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp)?;
    std::fs::rename(&tmp, link)
}

/// Firmware state that a new session (Hello) or a replug resets.
struct Session {
    active: bool,
    seq: u16,
    last_cmd: Option<Instant>,
    started: Instant,
    cmd: Command,
}

impl Session {
    fn new(now: Instant) -> Self {
        Self {
            active: false,
            seq: 0,
            last_cmd: None,
            started: now,
            cmd: Command::from_duty(0, [0.0; 3], false),
        }
    }
}

fn run(mut plant: impl ArmPlant, cfg: &FirmwareConfig, sh: &Shared, stop: &AtomicBool) {
    let period = Duration::from_secs_f64(1.0 / f64::from(cfg.rate_hz.max(1)));
    let dt = period.as_secs_f64();
    let boot = Instant::now();
    let mut ticker = Ticker::new(period);
    let mut decoder = Decoder::new();
    let mut generation = sh.generation.load(Ordering::SeqCst);
    let mut session = Session::new(boot);
    let mut rx = [0u8; 512];
    let mut msgs = Vec::with_capacity(16);
    let mut out = Vec::with_capacity(64);
    let mut watchdog_was = false;
    let ack = HelloAck {
        version: PROTOCOL_VERSION,
        firmware: FIRMWARE_BUILD,
        rate_hz: u16::try_from(cfg.rate_hz).unwrap_or(u16::MAX),
        watchdog_ms: u16::try_from(cfg.watchdog.as_millis()).unwrap_or(u16::MAX),
    };
    let mut overrun = false;
    while !stop.load(Ordering::SeqCst) {
        let elapsed = ticker.wait();
        let now = Instant::now();
        if elapsed > 1 {
            overrun = true;
        }
        let g = sh.generation.load(Ordering::SeqCst);
        if g != generation {
            generation = g;
            decoder = Decoder::new();
            session = Session::new(now);
        }

        let mut port = lock(&sh.port);
        // Receive everything waiting (zero timeout: never blocks).
        if let Some(p) = port.as_mut() {
            loop {
                match p.read(&mut rx) {
                    Ok(n) if n > 0 => {
                        msgs.clear();
                        decoder.decode(&rx[..n], |m| msgs.push(m));
                        for m in msgs.drain(..) {
                            handle(m, &mut session, &ack, p, sh, now);
                        }
                    }
                    _ => break,
                }
            }
        }

        // The watchdog: no valid command within the window zeroes the motors.
        let last = session.last_cmd.unwrap_or(session.started);
        let watchdog = session.active && now.saturating_duration_since(last) > cfg.watchdog;
        let applied = if applied_enabled(&session, watchdog) {
            session.cmd.duty_f64()
        } else {
            [0.0; 3]
        };
        for _ in 0..elapsed.min(MAX_CATCHUP) {
            plant.step(applied, dt);
        }

        let mut st = lock(&sh.stats);
        st.ticks += 1;
        st.missed_ticks += u64::from(elapsed - 1);
        if watchdog && !watchdog_was {
            st.watchdog_trips += 1;
        }
        watchdog_was = watchdog;
        st.watchdog_active = watchdog;
        st.enabled = applied_enabled(&session, watchdog);
        st.duty = applied;
        st.cmd_seq = session.cmd.seq;
        let ds = decoder.stats();
        st.rx_crc_errors = ds.crc_errors;
        st.rx_framing_errors = ds.framing_errors;
        drop(st);

        let Some(p) = port.as_mut() else { continue };
        if !session.active {
            continue;
        }
        let grip = plant.grip_raw();
        let mut status = 0;
        if watchdog {
            status |= STATUS_WATCHDOG;
        }
        if grip.is_none() {
            status |= STATUS_GRIP_ABSENT;
        }
        if applied_enabled(&session, watchdog) {
            status |= STATUS_ENABLED;
        }
        if overrun {
            status |= STATUS_OVERRUN;
            overrun = false;
        }
        session.seq = session.seq.wrapping_add(1);
        let sample = Message::Sample(Sample {
            seq: session.seq,
            time_us: now.duration_since(boot).as_micros() as u32, // wraps, as on the Teensy
            counts: plant.encoder_counts(),
            grip: grip.unwrap_or(0),
            status,
            cmd_seq: session.cmd.seq,
        });
        out.clear();
        out.append(&mut lock(&sh.inject));
        let mut raw = [0u8; arm::MAX_FRAME];
        let n = arm::raw_frame(&sample, &mut raw);
        let corrupt = sh
            .corrupt
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |c| c.checked_sub(1))
            .is_ok();
        if corrupt {
            raw[3] ^= 0x5A; // inside time_us: the CRC no longer matches
        }
        cobs::encode(&raw[..n], &mut out);
        let ok = write_frame(p, &out);
        let mut st = lock(&sh.stats);
        if ok {
            st.samples_sent += 1;
        } else {
            st.tx_dropped += 1;
        }
        if corrupt {
            st.corrupted += 1;
        }
    }
}

/// Longest a write may wait for room on the line; beyond it the frame is dropped.
pub const WRITE_TIMEOUT: Duration = Duration::from_millis(2);

/// Write with a short timeout (reads stay non-blocking): a congested line
/// costs a tick or two, a dead one drops the frame, neither stalls the loop.
fn write_frame(port: &mut TTYPort, frame: &[u8]) -> bool {
    let _ = port.set_timeout(WRITE_TIMEOUT);
    let ok = port.write_all(frame).is_ok();
    let _ = port.set_timeout(Duration::ZERO);
    ok
}

fn applied_enabled(s: &Session, watchdog: bool) -> bool {
    s.active && !watchdog && s.cmd.enabled()
}

fn handle(
    m: Message,
    session: &mut Session,
    ack: &HelloAck,
    port: &mut TTYPort,
    sh: &Shared,
    now: Instant,
) {
    match m {
        Message::Hello(h) => {
            lock(&sh.stats).hellos += 1;
            // A new session starts with the motors off, whatever the last one did.
            *session = Session::new(now);
            session.active = h.version == PROTOCOL_VERSION;
            let mut out = Vec::with_capacity(16);
            arm::encode(&Message::HelloAck(*ack), &mut out);
            let _ = write_frame(port, &out);
        }
        Message::Command(c) if session.active => {
            lock(&sh.stats).commands += 1;
            session.cmd = c;
            session.last_cmd = Some(now);
        }
        // Commands before a Hello, and frames only the firmware sends, are ignored.
        _ => {}
    }
}
