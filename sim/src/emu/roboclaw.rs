//! A Roboclaw 2×N motor controller, emulated: serves packet serial on a pseudo-terminal.
//!
//! ```text
//!  client ── opens ──► /dev/pts/N ═══ pty ═══ master ◄── this thread:
//!                                              bytes → RequestDecoder (bad packet: silence)
//!                                              write → 0xFF, read → data + CRC
//!                                              serial timeout: no valid packet → duties 0 (and forgotten)
//!                                              E-stop (S3, latching): duties 0 until power cycle
//!                                              motors: encoder speed = duty × full_speed
//! ```
//!
//! The motor model is deliberately simple (counts/s proportional to duty): it
//! exists so encoder reads change with the commands, not to model a drivetrain.

use drivers::roboclaw::{ENC_BACKWARD, Reply, Request, RequestDecoder, STATUS_ESTOP, encode_reply};
use drivers::serialport::{SerialPort, TTYPort};
use std::io::{self, Read, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;

use super::{Worker, lock};
use std::time::{Duration, Instant};

/// Quiet time after which a partial packet is discarded.
pub const INTER_BYTE_GAP: Duration = Duration::from_millis(10);

/// How the emulated Roboclaw behaves.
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

/// State and counters of the emulated Roboclaw.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RoboclawStats {
    /// Valid requests served.
    pub requests: u64,
    /// Packets dropped for a bad CRC (no reply sent).
    pub crc_errors: u64,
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

struct Motors {
    commanded: [i16; 2],
    pos: [f64; 2],
    backward: [bool; 2],
    serial_timeout: Duration,
    last_valid: Instant,
    estop: bool,
}

struct Shared {
    motors: Mutex<Motors>,
    stats: Mutex<RoboclawStats>,
}

/// A running emulated Roboclaw; stops when dropped.
pub struct RoboclawEmu {
    shared: Arc<Shared>,
    path: PathBuf,
    worker: Worker,
}

impl RoboclawEmu {
    /// Open a pty and start serving.
    pub fn spawn(config: RoboclawConfig) -> io::Result<Self> {
        let (mut master, slave) = TTYPort::pair().map_err(io::Error::from)?;
        let path = PathBuf::from(
            slave
                .name()
                .ok_or_else(|| io::Error::other("pty slave has no name"))?,
        );
        drop(slave);
        master
            .set_timeout(Duration::from_millis(1))
            .map_err(io::Error::from)?;
        let shared = Arc::new(Shared {
            motors: Mutex::new(Motors {
                commanded: [0; 2],
                pos: [0.0; 2],
                backward: [false; 2],
                serial_timeout: Duration::ZERO,
                last_valid: Instant::now(),
                estop: false,
            }),
            stats: Mutex::new(RoboclawStats::default()),
        });
        let sh = Arc::clone(&shared);
        let worker = Worker::spawn("roboclaw-emu", move |stop| run(master, &config, &sh, stop))?;
        Ok(Self {
            shared,
            path,
            worker,
        })
    }

    /// The pty path a client opens.
    pub fn path(&self) -> &std::path::Path {
        &self.path
    }

    /// Press the E-stop wired to S3 (latching: stays active until [`RoboclawEmu::power_cycle`]).
    pub fn estop(&self) {
        lock(&self.shared.motors).estop = true;
    }

    /// Power-cycle: clears the latched E-stop, the duties and the serial timeout (encoders keep counting from zero).
    pub fn power_cycle(&self) {
        let mut m = lock(&self.shared.motors);
        *m = Motors {
            commanded: [0; 2],
            pos: [0.0; 2],
            backward: [false; 2],
            serial_timeout: Duration::ZERO,
            last_valid: Instant::now(),
            estop: false,
        };
    }

    /// State and counters now.
    pub fn stats(&self) -> RoboclawStats {
        *lock(&self.shared.stats)
    }

    /// Stop the thread and close the pty.
    pub fn stop(mut self) {
        self.worker.stop();
    }
}

fn run(mut port: TTYPort, cfg: &RoboclawConfig, sh: &Shared, stop: &AtomicBool) {
    let mut dec = RequestDecoder::new(cfg.address);
    let mut buf = [0u8; 256];
    let mut last_byte = Instant::now();
    let mut last_step = Instant::now();
    let mut out = Vec::with_capacity(16);
    while !stop.load(Ordering::SeqCst) {
        // Reads wait at most 1 ms, which also paces the motor model.
        let n = match port.read(&mut buf) {
            Ok(n) => n,
            Err(e) if e.kind() == io::ErrorKind::TimedOut => 0,
            Err(_) => {
                // Nobody has the pty open (POLLHUP): wait instead of spinning.
                thread::sleep(Duration::from_millis(1));
                0
            }
        };
        let now = Instant::now();
        if n > 0 {
            last_byte = now;
        } else if now.duration_since(last_byte) > INTER_BYTE_GAP {
            dec.gap();
        }
        let mut m = lock(&sh.motors);
        out.clear();
        for &b in &buf[..n] {
            let Some(req) = dec.push(b) else { continue };
            m.last_valid = now;
            let reply = match req {
                Request::SetSerialTimeout(t) => {
                    m.serial_timeout = Duration::from_millis(100 * u64::from(t));
                    Reply::Ack
                }
                Request::DutyM1(d) => {
                    m.commanded[0] = d;
                    Reply::Ack
                }
                Request::DutyM2(d) => {
                    m.commanded[1] = d;
                    Reply::Ack
                }
                Request::DutyM1M2(a, b) => {
                    m.commanded = [a, b];
                    Reply::Ack
                }
                Request::ReadEncoderM1 | Request::ReadEncoderM2 => {
                    let i = usize::from(req == Request::ReadEncoderM2);
                    Reply::Encoder {
                        count: m.pos[i] as i64 as i32, // the device counter wraps at 32 bits
                        status: if m.backward[i] { ENC_BACKWARD } else { 0 },
                    }
                }
                Request::ReadMainBattery => {
                    Reply::MainBattery((cfg.battery_v * 10.0).round() as u16)
                }
                Request::ReadStatus => Reply::Status(if m.estop { STATUS_ESTOP } else { 0 }),
            };
            encode_reply(cfg.address, &req, &reply, &mut out);
        }
        // The second line of defence: serial timeout and E-stop override the commands.
        let timed_out =
            !m.serial_timeout.is_zero() && now.duration_since(m.last_valid) > m.serial_timeout;
        if timed_out {
            // Conservative reading of the manual: after a timeout only a new duty
            // command moves the motors again, never the one from before the silence.
            m.commanded = [0; 2];
        }
        let applied = if timed_out || m.estop {
            [0; 2]
        } else {
            m.commanded
        };
        let dt = now.duration_since(last_step).as_secs_f64();
        last_step = now;
        let Motors { pos, backward, .. } = &mut *m;
        for ((p, back), d) in pos.iter_mut().zip(backward.iter_mut()).zip(applied) {
            let speed = f64::from(d) / 32767.0 * cfg.full_speed;
            *p += speed * dt;
            if speed != 0.0 {
                *back = speed < 0.0;
            }
        }
        let mut st = lock(&sh.stats);
        let ds = dec.stats();
        st.requests = ds.requests;
        st.crc_errors = ds.crc_errors;
        st.applied = applied;
        st.encoders = [m.pos[0] as i64 as i32, m.pos[1] as i64 as i32];
        st.serial_timeout = m.serial_timeout;
        st.timed_out = timed_out;
        st.estop = m.estop;
        drop(st);
        drop(m);
        // Replies go out after the state is updated, so whoever sees the reply sees its effect.
        if !out.is_empty() {
            let _ = port.write_all(&out);
        }
    }
}
