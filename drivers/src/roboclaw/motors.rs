//! The arm's three motors on Roboclaws: their mapping, a scheduler that shares one UART among them, and the serial adapter of [`super::session`].
//!
//! ```text
//!  loop (1 kHz) ── send(duty, enable) ──► mailbox (newest only; never waits)
//!                                             │
//!  I/O thread: open port → per address: ReadVersion, ReadStatus, ReadMainBattery, SetSerialTimeout
//!              then back to back, one exchange at a time (request, then its reply):
//!                Scheduler::next → ReadStatus of the next address every status_period,
//!                                  else the next Roboclaw's duty packet (M1M2 if both motors drive joints)
//!                reply: ack → that joint's update counted │ status bits → named fault │
//!                       silence → timeout (max_timeouts in a row: not answering) │ bad CRC → counted
//!              duties older than `fresh_for` are not sent: a silent loop lets the Roboclaws' own
//!              serial timeout stop the motors; a fault sends zeros
//! ```
//!
//! At 115200 baud a duty packet and its ack are 9 bytes (M1M2) or 7 (one
//! motor): 781 µs and 608 µs. Three joints on two Roboclaws are two packets,
//! so each joint is refreshed about every 1.4 ms, not every 1 ms tick: the
//! [`Scheduler`] alternates them (and slips in a status read every
//! `status_period`), and [`MotorsHealth::updates_per_s`] reports the rate
//! each joint actually gets. `docs/protocols/roboclaw.md` has the wire math.
//!
//! The rules (start-up checks, bus health, last words) are the sans-IO
//! [`RoboclawSession`]; the thread here only opens the port, moves bytes and
//! reads the clock.

use super::session::{RoboclawSession, Wanted};
use super::{
    ADDR_MAX, ADDR_MIN, Request, STATUS_ESTOP, STATUS_M1_OVERCURRENT, STATUS_M2_OVERCURRENT,
    STATUS_MAIN_HIGH_ERROR, STATUS_MAIN_LOW_WARNING, STATUS_TEMP_ERROR, VERSION_MAX, duty,
};
use crate::session::Session as _;
use crate::slot::lock;
use control_core::{ArmMotorFault, MotorFault};
use serialport::{ClearBuffer, SerialPort, TTYPort};
use std::io::{self, Read, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

/// One of a Roboclaw's two motor channels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Channel {
    /// Motor 1.
    M1,
    /// Motor 2.
    M2,
}

/// Which motor of which Roboclaw drives a joint, and with which sign.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct JointMotor {
    /// Packet-serial address, 0x80…0x87.
    pub address: u8,
    /// The motor channel.
    pub channel: Channel,
    /// +1, or −1 when the motor turns the joint the other way.
    pub sign: i8,
}

/// The motor bus's settings (`[arm.roboclaw]`).
#[derive(Clone, Debug, PartialEq)]
pub struct MotorsConfig {
    /// Serial port of the Roboclaws (one line, multi-drop).
    pub path: PathBuf,
    /// Baud rate (the Roboclaws' packet-serial setting).
    pub baud: u32,
    /// Each joint's motor.
    pub joints: [JointMotor; 3],
    /// The Roboclaws' own serial timeout, set at start (rounded to 100 ms).
    pub serial_timeout: Duration,
    /// How often each Roboclaw's status is read.
    pub status_period: Duration,
    /// Wait for a reply beyond its bytes' time on the wire.
    pub reply_margin: Duration,
    /// Timeouts in a row after which a Roboclaw is "not answering".
    pub max_timeouts: u32,
    /// Duties older than this are not sent (the loop has stopped).
    pub fresh_for: Duration,
    /// Wait between attempts to reopen a missing port.
    pub reconnect_interval: Duration,
}

impl MotorsConfig {
    /// Joints 1 and 2 on M1/M2 of 0x80, joint 3 on M1 of 0x81, at 115200 baud.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        let j = |address, channel| JointMotor {
            address,
            channel,
            sign: 1,
        };
        Self {
            path: path.into(),
            baud: 115_200,
            joints: [
                j(0x80, Channel::M1),
                j(0x80, Channel::M2),
                j(0x81, Channel::M1),
            ],
            serial_timeout: Duration::from_millis(200),
            status_period: Duration::from_millis(100),
            reply_margin: Duration::from_millis(3),
            max_timeouts: 3,
            fresh_for: Duration::from_millis(20),
            reconnect_interval: Duration::from_millis(200),
        }
    }

    /// The distinct addresses, in joint order.
    pub fn addresses(&self) -> Vec<u8> {
        let mut v: Vec<u8> = Vec::new();
        for j in &self.joints {
            if !v.contains(&j.address) {
                v.push(j.address);
            }
        }
        v
    }

    /// Refuse a mapping that cannot work: an address outside 0x80…0x87, a motor driving two joints, a zero sign.
    pub fn validate(&self) -> Result<(), String> {
        for (i, j) in self.joints.iter().enumerate() {
            if !(ADDR_MIN..=ADDR_MAX).contains(&j.address) {
                return Err(format!(
                    "joint {i}: address {:#04x} outside 0x80..=0x87",
                    j.address
                ));
            }
            if j.sign != 1 && j.sign != -1 {
                return Err(format!("joint {i}: sign must be 1 or -1"));
            }
            for (k, o) in self.joints.iter().enumerate().skip(i + 1) {
                if (o.address, o.channel) == (j.address, j.channel) {
                    return Err(format!(
                        "joints {i} and {k} are both on {:#04x} {:?}",
                        j.address, j.channel
                    ));
                }
            }
        }
        if self.baud == 0 {
            return Err("baud must be > 0".into());
        }
        Ok(())
    }
}

/// Time `bytes` take on a UART at `baud`, 8N1 (10 bits a byte).
pub fn wire_time(bytes: usize, baud: u32) -> Duration {
    Duration::from_nanos(bytes as u64 * 10 * 1_000_000_000 / u64::from(baud.max(1)))
}

/// One Roboclaw's duty packet: which joints sit on its channels.
#[derive(Clone, Copy, Debug)]
struct Group {
    address: u8,
    m1: Option<usize>,
    m2: Option<usize>,
}

/// Sans-IO: which exchange goes on the line next.
#[derive(Debug)]
pub struct Scheduler {
    joints: [JointMotor; 3],
    groups: Vec<Group>,
    next_group: usize,
    status_period: Duration,
    next_status: usize,
    last_status: Option<Instant>,
    window_start: Option<Instant>,
    window_acks: [u64; 3],
    rate: [f64; 3],
    acks: [u64; 3],
}

impl Scheduler {
    /// A schedule for this mapping.
    pub fn new(config: &MotorsConfig) -> Self {
        let mut groups: Vec<Group> = Vec::new();
        for (i, j) in config.joints.iter().enumerate() {
            let g = match groups.iter_mut().find(|g| g.address == j.address) {
                Some(g) => g,
                None => {
                    groups.push(Group {
                        address: j.address,
                        m1: None,
                        m2: None,
                    });
                    let last = groups.len() - 1;
                    &mut groups[last]
                }
            };
            match j.channel {
                Channel::M1 => g.m1 = Some(i),
                Channel::M2 => g.m2 = Some(i),
            }
        }
        Self {
            joints: config.joints,
            groups,
            next_group: 0,
            status_period: config.status_period,
            next_status: 0,
            last_status: None,
            window_start: None,
            window_acks: [0; 3],
            rate: [0.0; 3],
            acks: [0; 3],
        }
    }

    /// The next exchange at `now`: a status read when one is due, else the next Roboclaw's duties
    /// (`duty` per joint, −1…1, sent as 0 unless `enable`).
    pub fn next(&mut self, now: Instant, duty_in: [f64; 3], enable: bool) -> (u8, Request) {
        // Status reads share the line: one address per slot, spread over the period.
        let per = self.status_period / u32::try_from(self.groups.len().max(1)).unwrap_or(1);
        if self
            .last_status
            .is_none_or(|t| now.duration_since(t) >= per)
        {
            self.last_status = Some(now);
            let g = self.groups[self.next_status % self.groups.len()];
            self.next_status = (self.next_status + 1) % self.groups.len();
            return (g.address, Request::ReadStatus);
        }
        let g = self.groups[self.next_group % self.groups.len()];
        self.next_group = (self.next_group + 1) % self.groups.len();
        let d = |j: Option<usize>| {
            j.map_or(0, |j| {
                if enable {
                    duty(duty_in[j] * f64::from(self.joints[j].sign))
                } else {
                    0
                }
            })
        };
        let req = match (g.m1, g.m2) {
            (Some(_), Some(_)) => Request::DutyM1M2(d(g.m1), d(g.m2)),
            (Some(_), None) => Request::DutyM1(d(g.m1)),
            _ => Request::DutyM2(d(g.m2)),
        };
        (g.address, req)
    }

    /// The Roboclaw at `address` acknowledged `req` at `now`: count the joints it updated.
    pub fn acked(&mut self, now: Instant, address: u8, req: &Request) {
        for (i, j) in self.joints.iter().enumerate() {
            let hit = j.address == address
                && matches!(
                    (req, j.channel),
                    (Request::DutyM1M2(..), _)
                        | (Request::DutyM1(_), Channel::M1)
                        | (Request::DutyM2(_), Channel::M2)
                );
            if hit {
                self.acks[i] += 1;
                self.window_acks[i] += 1;
            }
        }
        let start = *self.window_start.get_or_insert(now);
        let span = now.duration_since(start);
        if span >= Duration::from_secs(1) {
            let s = span.as_secs_f64();
            self.rate = self.window_acks.map(|n| n as f64 / s);
            self.window_acks = [0; 3];
            self.window_start = Some(now);
        }
    }

    /// Duty updates each joint got per second over the last full second.
    pub fn updates_per_s(&self) -> [f64; 3] {
        self.rate
    }

    /// Duty updates acknowledged per joint so far.
    pub fn updates(&self) -> [u64; 3] {
        self.acks
    }

    /// How many Roboclaws take duty packets (one per address).
    pub(crate) fn groups(&self) -> usize {
        self.groups.len()
    }
}

/// The fault a status word names, if any (the first, in order of severity).
pub fn status_fault(bits: u32) -> Option<MotorFault> {
    [
        (STATUS_ESTOP, MotorFault::EStop),
        (STATUS_M1_OVERCURRENT, MotorFault::OverCurrentM1),
        (STATUS_M2_OVERCURRENT, MotorFault::OverCurrentM2),
        (STATUS_TEMP_ERROR, MotorFault::Temperature),
        (STATUS_MAIN_HIGH_ERROR, MotorFault::BatteryHigh),
        (STATUS_MAIN_LOW_WARNING, MotorFault::BatteryLow),
    ]
    .into_iter()
    .find_map(|(bit, f)| (bits & bit != 0).then_some(f))
}

/// How the motor bus is doing (a `Copy` snapshot).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MotorsHealth {
    /// The port is open and every Roboclaw passed its start-up checks.
    pub up: bool,
    /// The fault in force (duties are zero while it lasts).
    pub fault: Option<ArmMotorFault>,
    /// Exchanges completed (request and its reply).
    pub packets: u64,
    /// Requests that got no (complete) reply in time.
    pub timeouts: u64,
    /// Replies with a bad CRC or of the wrong length.
    pub crc_errors: u64,
    /// Writes answered with another byte than the ack (0xFF); writes carry no reply CRC.
    pub bad_acks: u64,
    /// Times the port was reopened after it went away.
    pub reconnects: u64,
    /// Duty updates acknowledged per joint so far.
    pub updates: [u64; 3],
    /// Duty updates per joint per second, over the last full second.
    pub updates_per_s: [f64; 3],
}

struct Shared {
    wanted: Mutex<Option<Wanted>>,
    health: Mutex<MotorsHealth>,
    stop: AtomicBool,
}

/// The motor bus's I/O thread and the loop's handle to it; dropping it zeroes the motors.
pub struct RoboclawMotors {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl RoboclawMotors {
    /// Start the I/O thread; it opens the port (and keeps reopening it) by itself.
    pub fn spawn(config: MotorsConfig) -> io::Result<Self> {
        config.validate().map_err(io::Error::other)?;
        let shared = Arc::new(Shared {
            wanted: Mutex::new(None),
            health: Mutex::new(MotorsHealth::default()),
            stop: AtomicBool::new(false),
        });
        let sh = Arc::clone(&shared);
        let thread = thread::Builder::new()
            .name("roboclaw-motors".into())
            .spawn(move || run(&config, &sh))?;
        Ok(Self {
            shared,
            thread: Some(thread),
        })
    }

    /// Hand over the duties (−1…1 per joint) and whether the motors may run; never waits.
    pub fn send(&self, duty: [f64; 3], enable: bool) {
        *lock(&self.shared.wanted) = Some(Wanted {
            duty,
            enable,
            at: Instant::now(),
        });
    }

    /// Health now.
    pub fn health(&self) -> MotorsHealth {
        *lock(&self.shared.health)
    }
}

impl Drop for RoboclawMotors {
    /// Zero duties go out before the thread ends (it sends them as its last words).
    fn drop(&mut self) {
        self.send([0.0; 3], false);
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn open(config: &MotorsConfig) -> Option<TTYPort> {
    serialport::new(config.path.to_string_lossy(), config.baud)
        .timeout(Duration::from_millis(1))
        .open_native()
        .ok()
}

/// One exchange on `port`: unread input dropped, the request written, its
/// reply read until the session has it or its deadline; false when the port failed.
fn exchange(port: &mut TTYPort, s: &mut RoboclawSession, request: &[u8]) -> bool {
    // A late reply to an earlier request must not be read as this one's.
    let _ = port.clear(ClearBuffer::Input);
    let written = port.write_all(request).is_ok();
    s.on_write(Instant::now(), written);
    if !written {
        return false;
    }
    let mut reply = [0u8; VERSION_MAX + 2];
    while s.awaiting_reply() {
        let now = Instant::now();
        s.handle_timeout(now);
        let Some(deadline) = s.poll_timeout(now).filter(|_| s.awaiting_reply()) else {
            break;
        };
        let _ = port.set_timeout(deadline.saturating_duration_since(now));
        let want = s.read_len().min(reply.len());
        match port.read(&mut reply[..want]) {
            Ok(0) => return false, // EOF: the device went away
            Ok(n) => s.handle_input(Instant::now(), &reply[..n]),
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
                ) => {}
            Err(_) => return false,
        }
    }
    true
}

fn run(config: &MotorsConfig, sh: &Shared) {
    let mut session = RoboclawSession::new(config);
    let mut port: Option<TTYPort> = None;
    let mut request = Vec::with_capacity(16);
    loop {
        let now = Instant::now();
        if sh.stop.load(Ordering::SeqCst) {
            session.close(now);
        }
        if session.is_closed() {
            *lock(&sh.health) = session.health();
            return;
        }
        let Some(p) = port.as_mut() else {
            *lock(&sh.health) = session.health();
            match open(config) {
                Some(p) => {
                    port = Some(p);
                    session.port_opened(Instant::now());
                }
                None => thread::sleep(config.reconnect_interval),
            }
            continue;
        };
        if let Some(w) = *lock(&sh.wanted) {
            session.set_command(w.at, w.duty, w.enable);
        }
        if session.poll_transmit(now, &mut request).is_none() {
            if !session.is_closed() {
                // Nothing fresh from the loop: send nothing, so the Roboclaws' own timeout acts.
                thread::sleep(Duration::from_millis(1));
            }
            continue;
        }
        if !exchange(p, &mut session, &request) {
            // The port is gone (unplugged): reopen it from the top.
            session.port_closed();
            port = None;
        }
        *lock(&sh.health) = session.health();
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn three_joints_on_two_roboclaws_alternate_within_the_line_budget() {
        let cfg = MotorsConfig::new("/dev/null");
        let mut s = Scheduler::new(&cfg);
        let t0 = Instant::now();
        let mut t = t0;
        let mut line = Duration::ZERO;
        let mut sent = Vec::new();
        // Two seconds of back-to-back exchanges at 115200 baud, in virtual time.
        while t.duration_since(t0) < Duration::from_secs(2) {
            let (a, req) = s.next(t, [0.5, -0.5, 0.25], true);
            let dt = wire_time(req.wire_len() + req.reply_len(), cfg.baud);
            line += dt;
            t += dt;
            if !matches!(req, Request::ReadStatus) {
                s.acked(t, a, &req);
            }
            sent.push((a, req));
        }
        assert!(line >= Duration::from_secs(2) && line < Duration::from_millis(2001));
        // 0x80 carries joints 1 and 2 in one packet, 0x81 joint 3 alone, signs applied.
        assert!(sent.contains(&(0x80, Request::DutyM1M2(16384, -16384))));
        assert!(sent.contains(&(0x81, Request::DutyM1(8192))));
        let status = sent
            .iter()
            .filter(|(_, r)| *r == Request::ReadStatus)
            .count();
        assert!(
            (38..=42).contains(&status),
            "a status read of each every 100 ms: {status}"
        );
        // (781 + 608) µs per round: each joint gets about 700 updates per second, not 1000.
        let [u1, u2, u3] = s.updates();
        assert_eq!(u1, u2, "one packet updates both of 0x80's joints");
        assert!(u1.abs_diff(u3) <= 1);
        assert!((1300..=1460).contains(&u1), "{u1} updates in 2 s");
        let r = s.updates_per_s();
        assert!(r.iter().all(|&x| (600.0..=730.0).contains(&x)), "{r:?}");
        // At 460800 baud four times the rate.
        let fast = MotorsConfig {
            baud: 460_800,
            ..cfg
        };
        let mut s = Scheduler::new(&fast);
        let mut t = t0;
        while t.duration_since(t0) < Duration::from_secs(1) {
            let (a, req) = s.next(t, [0.5; 3], true);
            t += wire_time(req.wire_len() + req.reply_len(), fast.baud);
            if !matches!(req, Request::ReadStatus) {
                s.acked(t, a, &req);
            }
        }
        assert!((2600..=2900).contains(&s.updates()[2]), "{:?}", s.updates());
    }

    #[test]
    fn disabled_sends_zero_duties_and_statuses_name_their_fault() {
        let cfg = MotorsConfig::new("/dev/null");
        let mut s = Scheduler::new(&cfg);
        let t = Instant::now();
        assert_eq!(s.next(t, [1.0; 3], true).1, Request::ReadStatus);
        assert_eq!(s.next(t, [1.0; 3], false), (0x80, Request::DutyM1M2(0, 0)));
        assert_eq!(s.next(t, [1.0; 3], false), (0x81, Request::DutyM1(0)));
        assert_eq!(status_fault(0), None);
        assert_eq!(
            status_fault(STATUS_ESTOP | STATUS_TEMP_ERROR),
            Some(MotorFault::EStop)
        );
        assert_eq!(
            status_fault(STATUS_M2_OVERCURRENT),
            Some(MotorFault::OverCurrentM2)
        );
        assert_eq!(
            status_fault(STATUS_MAIN_LOW_WARNING),
            Some(MotorFault::BatteryLow)
        );
    }

    #[test]
    fn a_mapping_that_cannot_work_is_refused() {
        let mut cfg = MotorsConfig::new("/dev/null");
        assert_eq!(cfg.validate(), Ok(()));
        cfg.joints[2] = cfg.joints[1];
        assert!(cfg.validate().unwrap_err().contains("both on 0x80"));
        cfg.joints[2].address = 0x90;
        assert!(cfg.validate().unwrap_err().contains("outside"));
        cfg.joints[2] = JointMotor {
            address: 0x81,
            channel: Channel::M2,
            sign: 0,
        };
        assert!(cfg.validate().unwrap_err().contains("sign"));
    }
}
