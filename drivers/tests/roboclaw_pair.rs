//! The motor bus's sans-IO session against virtual Roboclaws on one line, in
//! virtual time: no port, no sleeps; time jumps to the next wake-up.
//!
//! ```text
//!  RoboclawSession ── request ──► line (its bytes' time) ──► every device's decoder
//!        ▲                                                   │ the addressed one answers
//!        └──── handle_input ◄── line (the reply's time) ◄────┘ (unless muted)
//! ```
#![allow(clippy::unwrap_used)]

use control_core::{ArmMotorFault, MotorFault};
use drivers::roboclaw::motors::{Channel, JointMotor, MotorsConfig, wire_time};
use drivers::roboclaw::session::RoboclawSession;
use drivers::roboclaw::{
    ACK, Reply, Request, RequestDecoder, STATUS_M1_OVERCURRENT, STATUS_TEMP_ERROR, encode_reply,
};
use drivers::session::Session;
use std::time::{Duration, Instant};

const LOOP_PERIOD: Duration = Duration::from_millis(1);

fn ms(n: u64) -> Duration {
    Duration::from_millis(n)
}

/// A Roboclaw as the line sees it: it answers valid requests to its address.
struct Device {
    address: u8,
    decoder: RequestDecoder,
    status: u32,
    /// Answers nothing (unplugged from the bus, or dead).
    mute: bool,
    /// Answers writes with this byte instead of the ack.
    ack: u8,
    applied: [i16; 2],
    serial_timeout: Option<u8>,
    duty_packets: u64,
}

impl Device {
    fn new(address: u8) -> Self {
        Self {
            address,
            decoder: RequestDecoder::new(address),
            status: 0,
            mute: false,
            ack: ACK,
            applied: [0; 2],
            serial_timeout: None,
            duty_packets: 0,
        }
    }

    fn serve(&mut self, req: Request) -> Option<Vec<u8>> {
        if self.mute {
            return None;
        }
        let reply = match req {
            Request::SetSerialTimeout(t) => {
                self.serial_timeout = Some(t);
                Reply::Ack
            }
            Request::DutyM1(d) => {
                self.duty_packets += 1;
                self.applied[0] = d;
                Reply::Ack
            }
            Request::DutyM2(d) => {
                self.duty_packets += 1;
                self.applied[1] = d;
                Reply::Ack
            }
            Request::DutyM1M2(a, b) => {
                self.duty_packets += 1;
                self.applied = [a, b];
                Reply::Ack
            }
            Request::ReadStatus => Reply::Status(self.status),
            Request::ReadMainBattery => Reply::MainBattery(120),
            Request::ReadVersion => Reply::version("virtual Roboclaw v1"),
            Request::ReadEncoderM1 | Request::ReadEncoderM2 => Reply::Encoder {
                count: 0,
                status: 0,
            },
        };
        let mut out = Vec::new();
        if req.is_write() {
            out.push(self.ack);
        } else {
            encode_reply(self.address, &req, &reply, &mut out);
        }
        Some(out)
    }
}

/// The session and the devices on a virtual line.
struct Pair {
    now: Instant,
    s: RoboclawSession,
    baud: u32,
    devices: Vec<Device>,
    /// A reply on its way back, and when its last byte arrives.
    reply: Option<(Instant, Vec<u8>)>,
    /// Every request put on the line, decoded by address.
    sent: Vec<(Instant, Vec<u8>)>,
    next_loop: Instant,
}

impl Pair {
    /// Joints 1, 2 on 0x80, joint 3 on 0x81 turned the other way, the port open.
    fn new() -> Self {
        let mut c = MotorsConfig::new("/virtual");
        c.joints[2] = JointMotor {
            address: 0x81,
            channel: Channel::M1,
            sign: -1,
        };
        let now = Instant::now();
        let mut s = RoboclawSession::new(&c);
        s.port_opened(now);
        Self {
            now,
            s,
            baud: c.baud,
            devices: vec![Device::new(0x80), Device::new(0x81)],
            reply: None,
            sent: Vec::new(),
            next_loop: now,
        }
    }

    fn device(&mut self, address: u8) -> &mut Device {
        self.devices
            .iter_mut()
            .find(|d| d.address == address)
            .unwrap()
    }

    /// Everything due at `now`: the reply that arrived, a timeout, the next request.
    fn exchange(&mut self) {
        let now = self.now;
        if let Some((at, bytes)) = self.reply.take_if(|(at, _)| *at <= now) {
            self.s.handle_input(at, &bytes);
        }
        self.s.handle_timeout(now);
        let mut buf = Vec::new();
        if self.s.poll_transmit(now, &mut buf).is_some() {
            self.s.on_write(now, true);
            let arrived = now + wire_time(buf.len(), self.baud);
            for d in &mut self.devices {
                for &b in &buf {
                    if let Some(req) = d.decoder.push(b)
                        && let Some(r) = d.serve(req)
                    {
                        let back = arrived + wire_time(r.len(), self.baud);
                        self.reply = Some((back, r));
                    }
                }
                // The line goes quiet after each packet.
                d.decoder.gap();
            }
            self.sent.push((now, buf));
        }
    }

    /// Run for `d`, the control loop handing over `cmd` every millisecond (if any).
    fn run(&mut self, d: Duration, cmd: Option<([f64; 3], bool)>) {
        let end = self.now + d;
        while self.now < end {
            if let Some((duty, enable)) = cmd
                && self.now >= self.next_loop
            {
                self.s.set_command(self.now, duty, enable);
                self.next_loop = self.now + LOOP_PERIOD;
            }
            self.exchange();
            // The next wake-up: the session's, the reply's arrival, the loop's tick.
            let mut next = end;
            if let Some(t) = self.s.poll_timeout(self.now) {
                next = next.min(t);
            }
            if let Some((t, _)) = &self.reply {
                next = next.min(*t);
            }
            if cmd.is_some() {
                next = next.min(self.next_loop);
            }
            // Something due now was just handled: what is left is in the future.
            self.now = next.max(self.now + Duration::from_nanos(1));
        }
    }

    fn fault(&self) -> Option<ArmMotorFault> {
        self.s.health().fault
    }
}

const GO: Option<([f64; 3], bool)> = Some(([0.5, -0.25, 0.5], true));

#[test]
fn start_up_checks_then_duties_reach_both_roboclaws_within_the_line_budget() {
    let mut p = Pair::new();
    assert_eq!(
        p.fault().unwrap().fault,
        MotorFault::PortDown,
        "checks first"
    );
    p.run(ms(20), None);
    // Version, status, battery and serial timeout of each, with no loop running.
    let checks: Vec<_> = p.sent.iter().map(|(_, b)| (b[0], b[1])).collect();
    assert_eq!(
        checks,
        [
            (0x80, 21),
            (0x80, 90),
            (0x80, 24),
            (0x80, 14),
            (0x81, 21),
            (0x81, 90),
            (0x81, 24),
            (0x81, 14)
        ]
    );
    assert_eq!(p.device(0x81).serial_timeout, Some(2));
    let h = p.s.health();
    assert!(h.up && h.fault.is_none(), "{h:?}");
    assert_eq!(h.packets, 8);
    p.run(Duration::from_secs(2), GO);
    assert_eq!(p.device(0x80).applied, [16384, -8192]);
    assert_eq!(p.device(0x81).applied, [-16384, 0]);
    let h = p.s.health();
    assert_eq!((h.timeouts, h.crc_errors, h.bad_acks), (0, 0, 0), "{h:?}");
    // Each joint's rate is what the line carries (a duty packet and its ack
    // take at least 608 µs at 115200 baud), not the loop's 1 kHz.
    assert!(
        h.updates_per_s
            .iter()
            .all(|&x| x > 600.0 && x < 1.0 / 608e-6),
        "{:?}",
        h.updates_per_s
    );
}

#[test]
fn a_silent_loop_sends_nothing_after_fresh_for() {
    let mut p = Pair::new();
    p.run(ms(100), GO);
    let n = p.sent.len();
    let stopped = p.now;
    p.run(ms(200), None);
    let late = p
        .sent
        .iter()
        .skip(n)
        .filter(|(at, _)| *at > stopped + ms(20))
        .count();
    assert_eq!(late, 0, "the Roboclaws' own timeout stops the motors");
    assert!(p.s.poll_timeout(p.now).is_none(), "nothing to wake for");
}

#[test]
fn status_errors_and_silence_are_named_faults_and_zero_every_duty() {
    let mut p = Pair::new();
    p.run(ms(100), GO);
    p.device(0x81).status = STATUS_M1_OVERCURRENT | STATUS_TEMP_ERROR;
    p.run(ms(300), GO);
    assert_eq!(
        p.fault(),
        Some(ArmMotorFault {
            address: 0x81,
            fault: MotorFault::OverCurrentM1
        })
    );
    assert_eq!(p.device(0x80).applied, [0, 0]);
    assert_eq!(p.device(0x81).applied, [0, 0]);
    p.device(0x81).status = 0;
    p.run(ms(300), GO);
    assert_eq!(p.fault(), None);
    assert_eq!(p.device(0x80).applied, [16384, -8192]);
    // 0x81 stops answering: after max_timeouts in a row it is "not answering".
    p.device(0x81).mute = true;
    p.run(ms(300), GO);
    assert_eq!(
        p.fault(),
        Some(ArmMotorFault {
            address: 0x81,
            fault: MotorFault::NotAnswering
        })
    );
    assert!(p.s.health().timeouts >= 3);
    assert_eq!(p.device(0x80).applied, [0, 0]);
    p.device(0x81).mute = false;
    p.run(ms(300), GO);
    assert_eq!(p.fault(), None);
}

#[test]
fn a_bad_ack_is_counted_apart_from_bad_crcs() {
    let mut p = Pair::new();
    p.run(ms(50), GO);
    p.device(0x80).ack = 0x00;
    p.run(ms(20), GO);
    let h = p.s.health();
    assert!(h.bad_acks > 0, "{h:?}");
    assert_eq!(h.crc_errors, 0, "{h:?}");
}

#[test]
fn close_zeroes_every_roboclaw_whenever_it_comes_even_with_a_status_read_due() {
    // Closed at every millisecond of a status period: whichever slot is due
    // (a duty or a status read), both Roboclaws get their zero duties.
    for k in 0..120 {
        let mut p = Pair::new();
        p.run(ms(100 + k), GO);
        p.s.close(p.now);
        p.run(ms(20), GO);
        assert!(p.s.is_closed(), "closed at {k} ms");
        assert_eq!(p.device(0x80).applied, [0, 0], "closed at {k} ms");
        assert_eq!(p.device(0x81).applied, [0, 0], "closed at {k} ms");
    }
}

#[test]
fn close_during_the_start_up_checks_skips_the_rest_and_zeroes_at_once() {
    let mut p = Pair::new();
    let n = p.sent.len();
    p.s.close(p.now);
    p.run(ms(20), GO);
    assert!(p.s.is_closed());
    assert_eq!(p.device(0x80).applied, [0, 0]);
    assert_eq!(p.device(0x81).applied, [0, 0]);
    assert!(
        p.sent.len() - n <= 3,
        "the check in flight and the last words, not every check: {}",
        p.sent.len() - n
    );
}

#[test]
fn close_zeroes_every_roboclaw_then_is_closed() {
    let mut p = Pair::new();
    p.run(ms(100), GO);
    assert_ne!(p.device(0x81).applied, [0, 0]);
    let n = p.sent.len();
    p.s.close(p.now);
    p.run(ms(20), GO);
    assert!(p.s.is_closed());
    assert_eq!(p.device(0x80).applied, [0, 0]);
    assert_eq!(p.device(0x81).applied, [0, 0]);
    assert!(p.sent.len() - n <= 3, "the last words, then nothing");
    // With no port, closing has nothing to say.
    let mut s = RoboclawSession::new(&MotorsConfig::new("/virtual"));
    s.close(p.now);
    assert!(s.is_closed());
}
