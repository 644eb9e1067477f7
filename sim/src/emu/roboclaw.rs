//! Roboclaw 2×N motor controllers, emulated: one or several devices serving packet serial on one pseudo-terminal.
//!
//! ```text
//!  client ── opens ──► /dev/pts/N (or a symlink) ═══ pty ═══ master ◄── this thread:
//!                                   every byte → each device's RequestDecoder (multi-drop: each frames
//!                                                every packet, answers only its own; bad packet: silence)
//!                                   write → 0xFF, read → data + CRC, after the UART's time at `baud`
//!                                   serial timeout: no valid packet → duties 0 (and forgotten)
//!                                   E-stop (S3, latching): duties 0 until power cycle
//!                                   motors: encoder speed = duty × full_speed
//! ```
//!
//! A pty moves bytes instantly; a Roboclaw on a UART does not. So each reply
//! leaves no sooner than the request's and the reply's bytes would take at
//! the configured baud (10 bits a byte), which makes the line budget, and
//! the rate a client can refresh its motors at, what it would be on a wire.
//!
//! The motor model is deliberately simple (counts/s proportional to duty): it
//! exists so encoder reads change with the commands, not to model a drivetrain.

use drivers::roboclaw::{ENC_BACKWARD, Reply, Request, RequestDecoder, STATUS_ESTOP, encode_reply};
use drivers::serialport::{SerialPort, TTYPort};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;

use super::{Worker, lock};
use std::time::{Duration, Instant};

/// The version text the emulated Roboclaws report (command 21).
pub const VERSION: &str = "USB Roboclaw 2x7a v4.1.34 (emulated)";

/// Quiet time after which a partial packet is discarded.
pub const INTER_BYTE_GAP: Duration = Duration::from_millis(10);

/// How one emulated Roboclaw behaves.
#[derive(Clone, Debug, PartialEq)]
pub struct RoboclawConfig {
    /// Packet serial address (0x80…0x87).
    pub address: u8,
    /// Encoder counts per second at full duty.
    pub full_speed: f64,
    /// Main battery voltage reported, V.
    pub battery_v: f64,
}

impl Default for RoboclawConfig {
    /// Address 0x80, 10 000 counts/s at full duty, 12.1 V.
    fn default() -> Self {
        Self {
            address: 0x80,
            full_speed: 10_000.0,
            battery_v: 12.1,
        }
    }
}

/// The line the emulated Roboclaws share.
#[derive(Clone, Debug, PartialEq)]
pub struct RoboclawBusConfig {
    /// The devices on the line (distinct addresses).
    pub devices: Vec<RoboclawConfig>,
    /// Line rate the replies are paced at (bits/s, 10 bits a byte); 0 = no pacing.
    pub baud: u32,
    /// Keep a symlink here pointing at the current pty (the "stable device name").
    pub link_path: Option<PathBuf>,
}

impl Default for RoboclawBusConfig {
    /// One Roboclaw at 0x80, 115200 baud, no symlink.
    fn default() -> Self {
        Self {
            devices: vec![RoboclawConfig::default()],
            baud: 115_200,
            link_path: None,
        }
    }
}

/// State and counters of one emulated Roboclaw.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RoboclawStats {
    /// Valid requests served.
    pub requests: u64,
    /// Packets dropped for a bad CRC (no reply sent).
    pub crc_errors: u64,
    /// Duty commands received, per motor (M1, M2).
    pub duty_packets: [u64; 2],
    /// Duties applied to the motors now (after timeout and E-stop).
    pub applied: [i16; 2],
    /// Encoder counts now.
    pub encoders: [i32; 2],
    /// Serial timeout in force (zero: off).
    pub serial_timeout: Duration,
    /// The serial timeout has stopped the motors.
    pub timed_out: bool,
    /// The latching E-stop is active.
    pub estop: bool,
}

struct Device {
    cfg: RoboclawConfig,
    dec: RequestDecoder,
    commanded: [i16; 2],
    pos: [f64; 2],
    backward: [bool; 2],
    serial_timeout: Duration,
    last_valid: Instant,
    estop: bool,
    /// Extra status bits reported by ReadStatus (faults injected by a test).
    status: u32,
    /// Stays silent (a device unplugged from the line, or powered off).
    mute: bool,
    stats: RoboclawStats,
}

impl Device {
    fn new(cfg: RoboclawConfig) -> Self {
        Self {
            dec: RequestDecoder::new(cfg.address),
            cfg,
            commanded: [0; 2],
            pos: [0.0; 2],
            backward: [false; 2],
            serial_timeout: Duration::ZERO,
            last_valid: Instant::now(),
            estop: false,
            status: 0,
            mute: false,
            stats: RoboclawStats::default(),
        }
    }

    /// Serve one request; returns the reply bytes to send.
    fn serve(&mut self, req: Request, now: Instant, out: &mut Vec<u8>) {
        self.last_valid = now;
        let reply = match req {
            Request::SetSerialTimeout(t) => {
                self.serial_timeout = Duration::from_millis(100 * u64::from(t));
                Reply::Ack
            }
            Request::DutyM1(d) => {
                self.commanded[0] = d;
                self.stats.duty_packets[0] += 1;
                Reply::Ack
            }
            Request::DutyM2(d) => {
                self.commanded[1] = d;
                self.stats.duty_packets[1] += 1;
                Reply::Ack
            }
            Request::DutyM1M2(a, b) => {
                self.commanded = [a, b];
                self.stats.duty_packets[0] += 1;
                self.stats.duty_packets[1] += 1;
                Reply::Ack
            }
            Request::ReadEncoderM1 | Request::ReadEncoderM2 => {
                let i = usize::from(req == Request::ReadEncoderM2);
                Reply::Encoder {
                    count: self.pos[i] as i64 as i32, // the device counter wraps at 32 bits
                    status: if self.backward[i] { ENC_BACKWARD } else { 0 },
                }
            }
            Request::ReadMainBattery => {
                Reply::MainBattery((self.cfg.battery_v * 10.0).round() as u16)
            }
            Request::ReadStatus => {
                Reply::Status(self.status | if self.estop { STATUS_ESTOP } else { 0 })
            }
            Request::ReadVersion => Reply::version(VERSION),
        };
        encode_reply(self.cfg.address, &req, &reply, out);
    }

    /// Timeout, E-stop and the motor model, up to `now`.
    fn step(&mut self, now: Instant, dt: f64) {
        // The second line of defence: serial timeout and E-stop override the commands.
        let timed_out = !self.serial_timeout.is_zero()
            && now.duration_since(self.last_valid) > self.serial_timeout;
        if timed_out {
            // Conservative reading of the manual: after a timeout only a new duty
            // command moves the motors again, never the one from before the silence.
            self.commanded = [0; 2];
        }
        let applied = if timed_out || self.estop {
            [0; 2]
        } else {
            self.commanded
        };
        for ((p, back), d) in self
            .pos
            .iter_mut()
            .zip(self.backward.iter_mut())
            .zip(applied)
        {
            let speed = f64::from(d) / 32767.0 * self.cfg.full_speed;
            *p += speed * dt;
            if speed != 0.0 {
                *back = speed < 0.0;
            }
        }
        let ds = self.dec.stats();
        let st = &mut self.stats;
        st.requests = ds.requests;
        st.crc_errors = ds.crc_errors;
        st.applied = applied;
        st.encoders = [self.pos[0] as i64 as i32, self.pos[1] as i64 as i32];
        st.serial_timeout = self.serial_timeout;
        st.timed_out = timed_out;
        st.estop = self.estop;
    }
}

struct Shared {
    devices: Mutex<Vec<Device>>,
    port: Mutex<Option<TTYPort>>,
    pts: Mutex<Option<PathBuf>>,
    generation: AtomicU64,
}

/// A cloneable view of the emulated devices' state, for a plant that their motors drive.
#[derive(Clone)]
pub struct RoboclawProbe(Arc<Shared>);

impl RoboclawProbe {
    /// Duties the device at `address` applies now (M1, M2), zero if there is none.
    pub fn applied(&self, address: u8) -> [i16; 2] {
        lock(&self.0.devices)
            .iter()
            .find(|d| d.cfg.address == address)
            .map_or([0; 2], |d| d.stats.applied)
    }
}

/// Running emulated Roboclaws on one line; they stop when dropped.
pub struct RoboclawEmu {
    shared: Arc<Shared>,
    link_path: Option<PathBuf>,
    worker: Worker,
}

impl RoboclawEmu {
    /// One Roboclaw on its own pty, replies paced at 115200 baud.
    pub fn spawn(config: RoboclawConfig) -> io::Result<Self> {
        Self::spawn_bus(RoboclawBusConfig {
            devices: vec![config],
            ..RoboclawBusConfig::default()
        })
    }

    /// Several Roboclaws multi-dropped on one pty.
    pub fn spawn_bus(config: RoboclawBusConfig) -> io::Result<Self> {
        let shared = Arc::new(Shared {
            devices: Mutex::new(config.devices.into_iter().map(Device::new).collect()),
            port: Mutex::new(None),
            pts: Mutex::new(None),
            generation: AtomicU64::new(0),
        });
        let emu_link = config.link_path.clone();
        let sh = Arc::clone(&shared);
        let baud = config.baud;
        plug(&shared, emu_link.as_deref())?;
        let worker = Worker::spawn("roboclaw-emu", move |stop| run(baud, &sh, stop))?;
        Ok(Self {
            shared,
            link_path: emu_link,
            worker,
        })
    }

    /// The path a client opens: the symlink if configured, else the current pty.
    pub fn path(&self) -> PathBuf {
        match &self.link_path {
            Some(p) => p.clone(),
            None => lock(&self.shared.pts).clone().unwrap_or_default(),
        }
    }

    /// A view of the devices' applied duties that outlives no one (it shares the emulator's state).
    pub fn probe(&self) -> RoboclawProbe {
        RoboclawProbe(Arc::clone(&self.shared))
    }

    fn with<T>(&self, address: u8, f: impl FnOnce(&mut Device) -> T) -> Option<T> {
        lock(&self.shared.devices)
            .iter_mut()
            .find(|d| d.cfg.address == address)
            .map(f)
    }

    fn first(&self) -> u8 {
        lock(&self.shared.devices)
            .first()
            .map_or(0x80, |d| d.cfg.address)
    }

    /// Press the E-stop wired to the first device's S3 (latching: until [`RoboclawEmu::power_cycle`]).
    pub fn estop(&self) {
        self.estop_at(self.first());
    }

    /// Press the E-stop of the device at `address`.
    pub fn estop_at(&self, address: u8) {
        self.with(address, |d| d.estop = true);
    }

    /// Report these extra status bits (command 90) from the device at `address` (0 clears them).
    pub fn set_status(&self, address: u8, bits: u32) {
        self.with(address, |d| d.status = bits);
    }

    /// Silence (or bring back) the device at `address`: it hears nothing and answers nothing.
    pub fn set_mute(&self, address: u8, mute: bool) {
        self.with(address, |d| d.mute = mute);
    }

    /// Power-cycle the first device: clears the latched E-stop, the duties and the serial timeout.
    pub fn power_cycle(&self) {
        self.power_cycle_at(self.first());
    }

    /// Power-cycle the device at `address` (encoders count from zero again).
    pub fn power_cycle_at(&self, address: u8) {
        self.with(address, |d| *d = Device::new(d.cfg.clone()));
    }

    /// State and counters of the first device now.
    pub fn stats(&self) -> RoboclawStats {
        self.stats_of(self.first()).unwrap_or_default()
    }

    /// State and counters of the device at `address`, if there is one.
    pub fn stats_of(&self, address: u8) -> Option<RoboclawStats> {
        self.with(address, |d| d.stats)
    }

    /// Pull the cable: close the pty (its path disappears) and remove the symlink.
    pub fn unplug(&self) {
        unplug(&self.shared, self.link_path.as_deref());
    }

    /// Plug it back in: a new pty, the symlink pointed at it.
    pub fn replug(&self) -> io::Result<()> {
        self.unplug();
        plug(&self.shared, self.link_path.as_deref())
    }

    /// Stop the thread and close the pty.
    pub fn stop(mut self) {
        self.worker.stop();
    }
}

impl Drop for RoboclawEmu {
    fn drop(&mut self) {
        self.worker.stop();
        self.unplug();
    }
}

fn unplug(sh: &Shared, link: Option<&Path>) {
    *lock(&sh.port) = None;
    *lock(&sh.pts) = None;
    if let Some(link) = link {
        let _ = std::fs::remove_file(link);
    }
}

fn plug(sh: &Shared, link: Option<&Path>) -> io::Result<()> {
    let (mut master, slave) = TTYPort::pair().map_err(io::Error::from)?;
    let pts = PathBuf::from(
        slave
            .name()
            .ok_or_else(|| io::Error::other("pty slave has no name"))?,
    );
    drop(slave);
    master
        .set_timeout(Duration::from_millis(1))
        .map_err(io::Error::from)?;
    if let Some(link) = link {
        // Beside it and renamed over it, so the link never points nowhere mid-update.
        let tmp = link.with_extension("tmp-link");
        let _ = std::fs::remove_file(&tmp);
        std::os::unix::fs::symlink(&pts, &tmp)?;
        std::fs::rename(&tmp, link)?;
    }
    *lock(&sh.pts) = Some(pts);
    *lock(&sh.port) = Some(master);
    sh.generation.fetch_add(1, Ordering::SeqCst);
    Ok(())
}

/// Time `bytes` take on the line at `baud` (10 bits a byte).
fn wire_time(bytes: usize, baud: u32) -> Duration {
    if baud == 0 {
        return Duration::ZERO;
    }
    Duration::from_nanos(bytes as u64 * 10 * 1_000_000_000 / u64::from(baud))
}

fn run(baud: u32, sh: &Shared, stop: &AtomicBool) {
    let mut buf = [0u8; 256];
    let mut last_byte = Instant::now();
    let mut last_step = Instant::now();
    let mut out = Vec::with_capacity(16);
    // When the line is next free: replies queue behind each other as on a wire.
    let mut line_free = Instant::now();
    while !stop.load(Ordering::SeqCst) {
        // Reads wait at most 1 ms, which also paces the motor model.
        let read = lock(&sh.port).as_mut().map(|p| p.read(&mut buf));
        let n = match read {
            Some(Ok(n)) => n,
            Some(Err(e)) if e.kind() == io::ErrorKind::TimedOut => 0,
            // Unplugged, or nobody has the pty open (POLLHUP): wait instead of spinning.
            _ => {
                thread::sleep(Duration::from_millis(1));
                0
            }
        };
        let now = Instant::now();
        let mut devices = lock(&sh.devices);
        if n > 0 {
            last_byte = now;
        } else if now.duration_since(last_byte) > INTER_BYTE_GAP {
            for d in devices.iter_mut() {
                d.dec.gap();
            }
        }
        let mut replies: Vec<(Instant, usize, usize)> = Vec::new();
        out.clear();
        for &b in &buf[..n] {
            for d in devices.iter_mut().filter(|d| !d.mute) {
                if let Some(req) = d.dec.push(b) {
                    let start = out.len();
                    d.serve(req, now, &mut out);
                    // The request's bytes, then the reply's, on a line that may still be busy.
                    let begin = line_free.max(now);
                    line_free = begin + wire_time(req.wire_len() + (out.len() - start), baud);
                    replies.push((line_free, start, out.len()));
                }
            }
        }
        let dt = now.duration_since(last_step).as_secs_f64();
        last_step = now;
        for d in devices.iter_mut() {
            d.step(now, dt);
        }
        drop(devices);
        // Replies go out after the state is updated (whoever sees a reply sees its
        // effect), each no sooner than the wire would have carried it.
        for (at, a, b) in replies {
            if let Some(wait) = at.checked_duration_since(Instant::now()) {
                thread::sleep(wait);
            }
            if let Some(p) = lock(&sh.port).as_mut() {
                let _ = p.write_all(&out[a..b]);
            }
        }
    }
}

/// An arm whose motors the emulated Roboclaws drive, not its firmware (`[arm] motors = "roboclaw"`).
///
/// The firmware still steps it and reads its encoders; the duties it is
/// stepped with are those the Roboclaws apply now, per joint
/// `(address, channel 0 = M1 | 1 = M2, sign)`.
pub struct RoboclawDriven<P> {
    /// The simulated arm.
    pub plant: P,
    probe: RoboclawProbe,
    joints: [(u8, usize, f64); 3],
}

impl<P> RoboclawDriven<P> {
    /// `plant` driven through `probe`'s devices, wired as `joints`.
    pub fn new(plant: P, probe: RoboclawProbe, joints: [(u8, usize, f64); 3]) -> Self {
        Self {
            plant,
            probe,
            joints,
        }
    }
}

impl<P: crate::plant::ArmPlant> crate::plant::ArmPlant for RoboclawDriven<P> {
    fn step(&mut self, _firmware_duty: [f64; 3], dt: f64) {
        let duty = self.joints.map(|(address, channel, sign)| {
            f64::from(self.probe.applied(address)[channel.min(1)]) / 32767.0 * sign
        });
        self.plant.step(duty, dt);
    }
    fn encoder_counts(&self) -> [i32; 3] {
        self.plant.encoder_counts()
    }
    fn grip_raw(&self) -> Option<u16> {
        self.plant.grip_raw()
    }
}
