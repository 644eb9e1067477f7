//! The motor bus as a sans-IO session: reply bytes and the time in, request
//! packets and the next wake-up out; no port, no clock.
//!
//! ```text
//!  port_opened(now) ─► start-up checks, per address:
//!                      ReadVersion, ReadStatus, ReadMainBattery, SetSerialTimeout
//!  then, while the loop's duties are fresh (set_command within fresh_for):
//!      a Roboclaw that has not taken its serial timeout ─► SetSerialTimeout (nothing moves before)
//!      else Scheduler::next ─► ReadStatus every status_period / duty packets
//!  one exchange at a time:
//!      poll_transmit(now, buf) ─► request      (the adapter drops unread input, then writes it)
//!      on_write(now, ok)       ─► the reply's deadline runs from the write's end
//!      handle_input(now, &[u8]) ◄─ reply bytes: ack → the joints' update counted,
//!                                 status → named fault, bad CRC/length → crc_errors,
//!                                 another byte than the ack → bad_acks
//!      handle_timeout(now)      ◄─ past the deadline: a timeout (max_timeouts in a row: not answering)
//!  close(now) ─► last words: zero duties to every Roboclaw (after any start-up check
//!                under way), then closed; with no port open, closed at once
//! ```
//!
//! Duties older than `fresh_for` are not sent: a silent loop lets the
//! Roboclaws' own serial timeout stop the motors. A fault, or a Roboclaw not
//! ready, sends zeros. [`super::motors::RoboclawMotors`] is the serial adapter.
//!
//! # Example
//!
//! The first start-up checks of the default mapping (Roboclaws 0x80 and
//! 0x81), in virtual time:
//!
//! ```
//! use drivers::roboclaw::motors::MotorsConfig;
//! use drivers::roboclaw::session::RoboclawSession;
//! use drivers::roboclaw::{Reply, Request, encode_reply};
//! use drivers::session::Session;
//! use std::time::{Duration, Instant};
//!
//! let config = MotorsConfig::new("/dev/ttyACM0");
//! let mut s = RoboclawSession::new(&config);
//! let t0 = Instant::now();
//! s.port_opened(t0);
//! let mut request = Vec::new();
//! // The first start-up check: 0x80's firmware version.
//! assert!(s.poll_transmit(t0, &mut request).is_some());
//! assert_eq!(request, [0x80, 21]);
//! s.on_write(t0, true);
//! let mut reply = Vec::new();
//! encode_reply(0x80, &Request::ReadVersion, &Reply::version("USB Roboclaw 2x7a v4.1.34"), &mut reply);
//! s.handle_input(t0 + Duration::from_millis(1), &reply);
//! assert_eq!(s.health().packets, 1);
//! // The next check, 0x80's status, goes out; no answer by its deadline is a timeout.
//! let t1 = t0 + Duration::from_millis(1);
//! assert!(s.poll_transmit(t1, &mut request).is_some());
//! assert_eq!(request, [0x80, 90]);
//! s.on_write(t1, true);
//! assert!(s.poll_transmit(t1, &mut request).is_none(), "one exchange at a time");
//! let deadline = s.poll_timeout(t1).ok_or("a reply is awaited")?;
//! s.handle_timeout(deadline);
//! assert_eq!(s.health().timeouts, 1);
//! # Ok::<(), &str>(())
//! ```

use super::motors::{MotorsConfig, MotorsHealth, Scheduler, status_fault, wire_time};
use super::{
    Reply, Request, RoboclawError, VERSION_MAX, encode_request, parse_reply, reply_complete,
};
use crate::session::Session;
use control_core::{ArmMotorFault, MotorFault};
use std::time::{Duration, Instant};

/// The start-up checks each Roboclaw gets after the port opens, in order.
const STARTUP: usize = 4;

/// Longest reply a request can get.
const REPLY_MAX: usize = VERSION_MAX + 2;

/// Duties the loop asked for, whether enabled, and when.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Wanted {
    pub(crate) duty: [f64; 3],
    pub(crate) enable: bool,
    pub(crate) at: Instant,
}

/// Each Roboclaw's state as its replies (and silences) have shown it.
#[derive(Debug)]
struct Bus {
    addresses: Vec<u8>,
    status: Vec<Option<MotorFault>>,
    silent: Vec<u32>,
    /// Answered since the port was opened.
    answered: Vec<bool>,
    /// Took the serial timeout since the port was opened (it is volatile on the device).
    timeout_set: Vec<bool>,
    max_timeouts: u32,
}

impl Bus {
    fn index(&self, address: u8) -> usize {
        self.addresses
            .iter()
            .position(|&a| a == address)
            .unwrap_or(0)
    }

    fn opened(&mut self) {
        self.answered.iter_mut().for_each(|a| *a = false);
        self.timeout_set.iter_mut().for_each(|a| *a = false);
    }

    /// Every Roboclaw answered and took its serial timeout since the port opened.
    fn ready(&self) -> bool {
        self.answered.iter().chain(&self.timeout_set).all(|&x| x)
    }

    fn fault(&self) -> Option<ArmMotorFault> {
        self.addresses.iter().enumerate().find_map(|(i, &address)| {
            let fault = if self.silent[i] >= self.max_timeouts {
                Some(MotorFault::NotAnswering)
            } else {
                self.status[i]
            };
            fault.map(|fault| ArmMotorFault { address, fault })
        })
    }
}

/// What an exchange is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Purpose {
    Startup,
    Run,
    LastWords,
}

/// The request on the line and the reply so far.
#[derive(Debug)]
struct Exchange {
    address: u8,
    request: Request,
    purpose: Purpose,
    /// The request's and its reply's time on the wire, plus the margin.
    timeout: Duration,
    deadline: Instant,
    reply: [u8; REPLY_MAX],
    got: usize,
}

/// The gateway's side of the motor bus; see the module doc.
#[derive(Debug)]
pub struct RoboclawSession {
    baud: u32,
    reply_margin: Duration,
    fresh_for: Duration,
    serial_timeout_tenths: u8,
    bus: Bus,
    sched: Scheduler,
    groups: usize,
    health: MotorsHealth,
    port_open: bool,
    opened_once: bool,
    /// The next start-up check (`address index × STARTUP + check`), while some are left.
    startup: Option<usize>,
    wanted: Option<Wanted>,
    in_flight: Option<Exchange>,
    /// `None`: open; then the last words not yet sent.
    closing: Option<Vec<(u8, Request)>>,
    /// The last words were planned (they are planned once, when closing begins on an open port).
    last_words_planned: bool,
    closed: bool,
}

impl RoboclawSession {
    /// A session for this mapping with no port open.
    pub fn new(config: &MotorsConfig) -> Self {
        let addresses = config.addresses();
        let n = addresses.len();
        let sched = Scheduler::new(config);
        Self {
            baud: config.baud,
            reply_margin: config.reply_margin,
            fresh_for: config.fresh_for,
            serial_timeout_tenths: (config.serial_timeout.as_millis() / 100).clamp(1, 255) as u8,
            bus: Bus {
                addresses,
                status: vec![None; n],
                silent: vec![0; n],
                answered: vec![false; n],
                timeout_set: vec![false; n],
                max_timeouts: config.max_timeouts.max(1),
            },
            groups: sched.groups(),
            sched,
            health: MotorsHealth::default(),
            port_open: false,
            opened_once: false,
            startup: None,
            wanted: None,
            in_flight: None,
            closing: None,
            last_words_planned: false,
            closed: false,
        }
    }

    /// The port opened at `now`: run the start-up checks again (the serial
    /// timeout is volatile on the device: it is re-sent after every reopen).
    pub fn port_opened(&mut self, _now: Instant) {
        self.port_open = true;
        self.bus.opened();
        self.startup = Some(0);
        self.in_flight = None;
        if self.opened_once {
            self.health.reconnects += 1;
        }
        self.opened_once = true;
    }

    /// The port closed or failed: down (a port fault) until the next `port_opened`.
    pub fn port_closed(&mut self) {
        self.port_open = false;
        self.startup = None;
        self.in_flight = None;
        if self.closing.is_some() {
            // Nothing more can be said.
            self.closed = true;
        }
    }

    /// The loop's duties (−1…1 per joint) and whether the motors may run, as of `at`.
    pub fn set_command(&mut self, at: Instant, duty: [f64; 3], enable: bool) {
        self.wanted = Some(Wanted { duty, enable, at });
    }

    /// The adapter wrote the request `poll_transmit` gave it at `now` (`ok`), or the port failed.
    pub fn on_write(&mut self, now: Instant, ok: bool) {
        if !ok {
            self.port_closed();
            return;
        }
        if let Some(x) = self.in_flight.as_mut() {
            // The reply cannot begin before the request has left.
            x.deadline = now + x.timeout;
        }
    }

    /// Whether a reply is awaited (the adapter reads until it is not).
    pub fn awaiting_reply(&self) -> bool {
        self.in_flight.is_some()
    }

    /// The most bytes the adapter should read now: what the reply can still
    /// have, or one at a time for a version (its length is known only at its end).
    pub fn read_len(&self) -> usize {
        match &self.in_flight {
            Some(x) if x.request == Request::ReadVersion => 1,
            Some(x) => x.request.reply_len().saturating_sub(x.got).max(1),
            None => 0,
        }
    }

    /// Health now.
    pub fn health(&self) -> MotorsHealth {
        let down = !self.port_open || self.startup.is_some();
        MotorsHealth {
            up: !down && self.bus.ready(),
            fault: if down {
                Some(ArmMotorFault {
                    address: 0,
                    fault: MotorFault::PortDown,
                })
            } else {
                self.bus.fault()
            },
            updates: self.sched.updates(),
            updates_per_s: self.sched.updates_per_s(),
            ..self.health
        }
    }

    fn startup_request(&self, k: usize) -> (u8, Request) {
        let address = self.bus.addresses[k / STARTUP];
        let req = match k % STARTUP {
            0 => Request::ReadVersion,
            1 => Request::ReadStatus,
            2 => Request::ReadMainBattery,
            _ => Request::SetSerialTimeout(self.serial_timeout_tenths),
        };
        (address, req)
    }

    /// The next exchange due at `now`, if any.
    fn next_exchange(&mut self, now: Instant) -> Option<(u8, Request, Purpose)> {
        if let Some(k) = self.startup {
            let next = k + 1;
            self.startup = (next < STARTUP * self.bus.addresses.len()).then_some(next);
            let (a, r) = self.startup_request(k);
            return Some((a, r, Purpose::Startup));
        }
        if self.closing.is_some() {
            if !self.last_words_planned {
                self.last_words_planned = true;
                // Zero every Roboclaw's duties (a status read due in a slot is skipped, not sent).
                // A skipped status read took a turn: ask again until every
                // Roboclaw has its words (bounded, whatever the scheduler does).
                let mut words = Vec::with_capacity(self.groups);
                for _ in 0..2 * self.groups + 1 {
                    if words.len() == self.groups {
                        break;
                    }
                    let (a, req) = self.sched.next(now, [0.0; 3], false);
                    if !matches!(req, Request::ReadStatus) {
                        words.push((a, req));
                    }
                }
                words.reverse();
                self.closing = Some(words);
            }
            let next = self.closing.as_mut().and_then(Vec::pop);
            if next.is_none() {
                self.closed = true;
            }
            return next.map(|(a, r)| (a, r, Purpose::LastWords));
        }
        // Nothing new from the loop: send nothing, so the Roboclaws' own timeout acts.
        let w = self
            .wanted
            .filter(|w| now.saturating_duration_since(w.at) <= self.fresh_for)?;
        let enable = w.enable && self.bus.fault().is_none() && self.bus.ready();
        let (a, req) = match self.bus.timeout_set.iter().position(|s| !s) {
            // Not every Roboclaw took its serial timeout yet: nothing moves before it does.
            Some(i) => (
                self.bus.addresses[i],
                Request::SetSerialTimeout(self.serial_timeout_tenths),
            ),
            None => self.sched.next(now, w.duty, enable),
        };
        Some((a, req, Purpose::Run))
    }

    /// The exchange in flight ended at `now` with `result`.
    fn finish(&mut self, now: Instant, result: Result<Reply, RoboclawError>) {
        let Some(x) = self.in_flight.take() else {
            return;
        };
        let i = self.bus.index(x.address);
        match result {
            Ok(r) => {
                self.health.packets += 1;
                self.bus.silent[i] = 0;
                self.bus.answered[i] = true;
                if matches!(x.request, Request::SetSerialTimeout(_)) {
                    self.bus.timeout_set[i] = true;
                }
                match r {
                    Reply::Status(bits) => self.bus.status[i] = status_fault(bits),
                    Reply::Ack if x.purpose == Purpose::Run => {
                        self.sched.acked(now, x.address, &x.request);
                    }
                    Reply::MainBattery(v) if x.purpose == Purpose::Startup => tracing::info!(
                        address = format_args!("{:#04x}", x.address),
                        battery_v = f64::from(v) / 10.0,
                        "roboclaw battery"
                    ),
                    Reply::Version { text, len } if x.purpose == Purpose::Startup => {
                        tracing::info!(
                            address = format_args!("{:#04x}", x.address),
                            version = %String::from_utf8_lossy(&text[..usize::from(len)]),
                            "roboclaw answers"
                        );
                    }
                    _ => {}
                }
            }
            Err(RoboclawError::Timeout) => {
                self.health.timeouts += 1;
                self.bus.silent[i] = self.bus.silent[i].saturating_add(1);
            }
            Err(RoboclawError::BadAck(_)) => self.health.bad_acks += 1,
            // A bad CRC or length (nothing else comes of parsing a reply).
            Err(_) => self.health.crc_errors += 1,
        }
        if x.purpose == Purpose::Startup
            && self.startup.is_none()
            && let Some(f) = self.health().fault
        {
            tracing::warn!(fault = %f, "roboclaw start-up check");
        }
    }
}

impl Session for RoboclawSession {
    type Instant = Instant;
    /// Bytes read from the port.
    type Input<'a> = &'a [u8];
    type Event = ();
    type Buf = Vec<u8>;
    /// One request, which begins an exchange: the adapter drops any unread
    /// input before writing it (a late reply to an earlier request must not
    /// be read as this one's), and reports the write with [`RoboclawSession::on_write`].
    type Transmit = ();

    /// Reply bytes read at `now`; bytes past the reply, or with none awaited, are dropped.
    fn handle_input(&mut self, now: Instant, bytes: &[u8]) {
        let Some(x) = self.in_flight.as_mut() else {
            return;
        };
        for &b in bytes {
            if reply_complete(&x.request, &x.reply[..x.got]) || x.got == REPLY_MAX {
                break;
            }
            x.reply[x.got] = b;
            x.got += 1;
        }
        if reply_complete(&x.request, &x.reply[..x.got]) {
            let result = parse_reply(x.address, &x.request, &x.reply[..x.got]);
            self.finish(now, result);
        }
    }

    /// Past the reply's deadline: the exchange is a timeout.
    fn handle_timeout(&mut self, now: Instant) {
        if self.in_flight.as_ref().is_some_and(|x| now >= x.deadline) {
            self.finish(now, Err(RoboclawError::Timeout));
        }
    }

    /// The next request, into `buf` (cleared first), when no exchange is in flight.
    fn poll_transmit(&mut self, now: Instant, buf: &mut Vec<u8>) -> Option<()> {
        if self.closed || !self.port_open || self.in_flight.is_some() {
            return None;
        }
        let (address, request, purpose) = self.next_exchange(now)?;
        buf.clear();
        // Addresses were validated with the config: a bad one is a bug, sent as nothing.
        encode_request(address, &request, buf).ok()?;
        let timeout =
            wire_time(request.wire_len() + request.reply_len(), self.baud) + self.reply_margin;
        self.in_flight = Some(Exchange {
            address,
            request,
            purpose,
            timeout,
            deadline: now + timeout,
            reply: [0; REPLY_MAX],
            got: 0,
        });
        Some(())
    }

    /// The reply's deadline while one is awaited; now while an exchange is
    /// due; `None` while only new duties (or a port) can make one due.
    fn poll_timeout(&self, now: Instant) -> Option<Instant> {
        if let Some(x) = &self.in_flight {
            return Some(x.deadline);
        }
        if self.closed || !self.port_open {
            return None;
        }
        let fresh = self
            .wanted
            .is_some_and(|w| now.saturating_duration_since(w.at) <= self.fresh_for);
        (self.startup.is_some() || self.closing.is_some() || fresh).then_some(now)
    }

    /// Last words: zero duties to every Roboclaw, then closed (at once with no port).
    fn close(&mut self, _now: Instant) {
        if self.closing.is_none() {
            // The checks still to come wait for nothing: the zero words need none of them.
            self.startup = None;
            self.closing = Some(Vec::new());
            if !self.port_open {
                self.closed = true;
            }
        }
    }

    fn is_closed(&self) -> bool {
        self.closed
    }
}
