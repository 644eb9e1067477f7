//! The Teensy arm firmware in the simulator: the real firmware logic (`arm_firmware`) on a pseudo-terminal, driving an [`ArmPlant`].
//!
//! ```text
//!  gateway ── opens ──► /dev/pts/N (or a symlink to it) ═══ pty ═══ master ◄── this thread:
//!                                                                    sleep until poll_timeout (next tick)
//!                                                                    Firmware::poll(HostClock, PtyLine):
//!                                                                      the Teensy's main-loop pass
//! ```
//!
//! The firmware's rules (1 kHz ticks on absolute deadlines with skip-and-flag,
//! the 50 ms watchdog, Hello at any time, never blocking on the line, DTR drop
//! ends the session) are `arm_firmware`, the crate the Teensy runs; this file
//! only gives it a host clock ([`Instant`]) and a serial line (the pty
//! master), and [`session`] gives it the simulated arm as its board. After a
//! stall the missed ticks are counted and skipped (the plant is stepped
//! through them in 1 ms sub-steps, at most [`MAX_CATCHUP`], so physics keeps
//! real time without a burst of frames).
//!
//! Unplugging: a pty's `/dev/pts/N` disappears when its master closes, and a
//! new pair gets a new name. So [`Firmware::unplug`] closes the pty and
//! removes the configured symlink, and [`Firmware::replug`] opens a new pair
//! and points the symlink at it: the same thing udev's `/dev/serial/by-id/…`
//! links do for a real USB device. The emulated Teensy stays powered through
//! an unplug (its encoder counts and clock continue); the gateway must say
//! Hello again.

pub mod session;

pub use session::{
    ClockFault, FIRMWARE_BUILD, FirmwareSession, FirmwareStats, FirmwareTiming, MAX_CATCHUP,
    SampleFault, SimBoard,
};

use super::{Worker, lock};
use crate::plant::ArmPlant;
use arm_firmware::{Clock, Serial};
use drivers::serialport::{SerialPort, TTYPort};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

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

impl FirmwareConfig {
    /// The session's timing.
    pub fn timing(&self) -> FirmwareTiming {
        FirmwareTiming {
            rate_hz: self.rate_hz,
            watchdog_us: u64::try_from(self.watchdog.as_micros()).unwrap_or(u64::MAX),
        }
    }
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

struct Shared {
    port: Mutex<Option<TTYPort>>,
    pts: Mutex<Option<PathBuf>>,
    generation: AtomicU64,
    stats: Mutex<FirmwareStats>,
    corrupt: AtomicU32,
    inject: Mutex<Vec<u8>>,
    sample_fault: Mutex<SampleFault>,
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
            sample_fault: Mutex::new(SampleFault::NONE),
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

    /// From the next tick on, send samples with this clock and counts fault
    /// (their CRC valid: a broken timer or encoder, not line noise);
    /// [`SampleFault::NONE`] ends it.
    pub fn set_sample_fault(&self, fault: SampleFault) {
        *lock(&self.shared.sample_fault) = fault;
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

fn run(plant: impl ArmPlant, cfg: &FirmwareConfig, sh: &Shared, stop: &AtomicBool) {
    let mut clock = HostClock {
        boot: Instant::now(),
    };
    let boot = clock.boot;
    let mut fw = FirmwareSession::new(plant, cfg.timing(), 0);
    let mut generation = sh.generation.load(Ordering::SeqCst);
    while !stop.load(Ordering::SeqCst) {
        // Absolute deadlines: the firmware says when the next tick is due.
        let deadline = boot + Duration::from_micros(fw.poll_timeout());
        if let Some(d) = deadline.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        let n = sh.corrupt.swap(0, Ordering::SeqCst);
        if n > 0 {
            fw.corrupt_next(n);
        }
        fw.set_sample_fault(*lock(&sh.sample_fault));
        let mut port = lock(&sh.port);
        let mut line = PtyLine {
            port: &mut port,
            sh,
            generation: &mut generation,
        };
        // The firmware's own main-loop pass: line state, receive, tick, send.
        fw.poll(&mut clock, &mut line);
        drop(port);
        *lock(&sh.stats) = fw.stats();
    }
}

/// The host's monotonic clock as the firmware's µs clock.
struct HostClock {
    boot: Instant,
}

impl Clock for HostClock {
    fn now_us(&mut self) -> u64 {
        u64::try_from(self.boot.elapsed().as_micros()).unwrap_or(u64::MAX)
    }
}

/// The pty master as the firmware's serial line; a new pty (replug) reads as a DTR drop.
///
/// An unplugged pty is a silent line, not yet a dropped one: writes fail
/// (the samples are dropped and counted), nothing arrives, so the command
/// watchdog (rule 2) zeroes the motors first, as it does for a cut cable;
/// the replug, a new line, then ends the session (rule 6).
struct PtyLine<'a> {
    port: &'a mut Option<TTYPort>,
    sh: &'a Shared,
    generation: &'a mut u64,
}

impl Serial for PtyLine<'_> {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        // Zero timeout: never blocks.
        match self.port.as_mut().map(|p| p.read(buf)) {
            Some(Ok(n)) => n,
            _ => 0,
        }
    }

    fn write(&mut self, bytes: &[u8], max_wait_us: u32) -> usize {
        let Some(p) = self.port.as_mut() else {
            return 0;
        };
        let wait = Duration::from_micros(u64::from(max_wait_us));
        let noise = std::mem::take(&mut *lock(&self.sh.inject));
        if !noise.is_empty() {
            let _ = write_within(p, &noise, wait);
        }
        write_within(p, bytes, wait)
    }

    fn dtr(&mut self) -> bool {
        let g = self.sh.generation.load(Ordering::SeqCst);
        if g != *self.generation {
            // Replugged since the last pass: the old line dropped in between.
            *self.generation = g;
            return false;
        }
        true
    }
}

/// Write with a short timeout (reads stay non-blocking): a congested line
/// costs a tick or two, a dead one drops the frame, neither stalls the loop.
/// Returns how many bytes went out.
fn write_within(port: &mut TTYPort, bytes: &[u8], wait: Duration) -> usize {
    let _ = port.set_timeout(wait);
    let end = Instant::now() + wait;
    let mut sent = 0;
    while sent < bytes.len() {
        match port.write(&bytes[sent..]) {
            Ok(n) if n > 0 => sent += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            _ => break,
        }
        if Instant::now() >= end {
            break;
        }
    }
    let _ = port.set_timeout(Duration::ZERO);
    sent
}
