//! Basicmicro Roboclaw packet serial: requests, replies and their CRC, sans-IO.
//!
//! ```text
//!  write:  ┌──────┬─────┬──────────────┬──────────┐        reply: ┌──────┐
//!          │ addr │ cmd │ data (BE)    │ crc16 BE │               │ 0xFF │  (nothing if the packet was bad)
//!          └──────┴─────┴──────────────┴──────────┘               └──────┘
//!  read:   ┌──────┬─────┐                                  reply: ┌──────────────┬──────────┐
//!          │ addr │ cmd │                                         │ data (BE)    │ crc16 BE │
//!          └──────┴─────┘                                         └──────────────┴──────────┘
//!  addr 0x80…0x87; crc16 = CRC-16/XMODEM over addr, cmd and data; a read reply's
//!  CRC covers the request's addr and cmd followed by the reply data.
//!
//!  cmd  name                     data sent              data received
//!  14   set serial timeout       u8 (×100 ms, 0 = off)  ack
//!  16   read encoder M1          —                      i32 count | u8 status
//!  17   read encoder M2          —                      i32 count | u8 status
//!  24   read main battery        —                      u16 (×0.1 V)
//!  32   duty M1                  i16 (±32767)           ack
//!  33   duty M2                  i16                    ack
//!  34   duty M1 and M2           i16 | i16              ack
//!  90   read status              —                      u32 status bits
//! ```
//!
//! See `docs/protocols/roboclaw.md` for timing and the second line of defence
//! (serial timeout and the S3 E-stop input).

pub mod client;

use crate::crc::{crc16_xmodem, crc16_xmodem_update};
use thiserror::Error;

/// Lowest packet-serial address.
pub const ADDR_MIN: u8 = 0x80;
/// Highest packet-serial address.
pub const ADDR_MAX: u8 = 0x87;
/// The byte a Roboclaw answers a valid write with.
pub const ACK: u8 = 0xFF;
/// Full-scale duty on the wire.
pub const DUTY_MAX: i16 = 32767;

/// Status bit (command 90): E-stop active.
pub const STATUS_ESTOP: u32 = 0x0000_0001;
/// Status bit: temperature error.
pub const STATUS_TEMP_ERROR: u32 = 0x0000_0002;
/// Status bit: main battery voltage too high.
pub const STATUS_MAIN_HIGH_ERROR: u32 = 0x0000_0008;
/// Status bit: M1 over-current warning.
pub const STATUS_M1_OVERCURRENT: u32 = 0x0001_0000;
/// Status bit: M2 over-current warning.
pub const STATUS_M2_OVERCURRENT: u32 = 0x0002_0000;
/// Status bit: main battery voltage low warning.
pub const STATUS_MAIN_LOW_WARNING: u32 = 0x0008_0000;

/// Encoder status bit (commands 16/17): the counter underflowed.
pub const ENC_UNDERFLOW: u8 = 1 << 0;
/// Encoder status bit: the motor last turned backwards.
pub const ENC_BACKWARD: u8 = 1 << 1;
/// Encoder status bit: the counter overflowed.
pub const ENC_OVERFLOW: u8 = 1 << 2;

/// One request to a Roboclaw.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Request {
    /// 14: the Roboclaw stops the motors when no valid packet arrives for this long (×100 ms; 0 = off).
    SetSerialTimeout(u8),
    /// 16: encoder count of M1.
    ReadEncoderM1,
    /// 17: encoder count of M2.
    ReadEncoderM2,
    /// 24: main battery voltage.
    ReadMainBattery,
    /// 32: signed duty of M1.
    DutyM1(i16),
    /// 33: signed duty of M2.
    DutyM2(i16),
    /// 34: signed duties of M1 and M2 in one packet.
    DutyM1M2(i16, i16),
    /// 90: status bits.
    ReadStatus,
}

/// A Roboclaw's answer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reply {
    /// A write was accepted.
    Ack,
    /// Encoder count and its status bits (`ENC_*`).
    Encoder {
        /// Count (the Roboclaw's 32-bit counter, as signed).
        count: i32,
        /// `ENC_*` bits.
        status: u8,
    },
    /// Main battery voltage, tenths of a volt.
    MainBattery(u16),
    /// `STATUS_*` bits.
    Status(u32),
}

/// What went wrong on a Roboclaw exchange.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
#[non_exhaustive]
pub enum RoboclawError {
    /// Address outside 0x80…0x87.
    #[error("address {0:#04x} outside 0x80..=0x87")]
    BadAddress(u8),
    /// No (complete) reply in time; a Roboclaw does not answer bad packets.
    #[error("no reply before the timeout")]
    Timeout,
    /// The reply's CRC does not match.
    #[error("reply CRC mismatch")]
    Crc,
    /// A write was answered with something other than 0xFF.
    #[error("expected ack 0xFF, got {0:#04x}")]
    BadAck(u8),
    /// The reply has the wrong length.
    #[error("reply of the wrong length")]
    Length,
    /// The serial port failed.
    #[error("serial I/O error: {0:?}")]
    Io(std::io::ErrorKind),
}

impl Request {
    /// The command byte.
    pub const fn command(&self) -> u8 {
        match self {
            Request::SetSerialTimeout(_) => 14,
            Request::ReadEncoderM1 => 16,
            Request::ReadEncoderM2 => 17,
            Request::ReadMainBattery => 24,
            Request::DutyM1(_) => 32,
            Request::DutyM2(_) => 33,
            Request::DutyM1M2(..) => 34,
            Request::ReadStatus => 90,
        }
    }

    /// Whether it is a write (answered by an ack) rather than a read.
    pub const fn is_write(&self) -> bool {
        matches!(
            self,
            Request::SetSerialTimeout(_)
                | Request::DutyM1(_)
                | Request::DutyM2(_)
                | Request::DutyM1M2(..)
        )
    }

    /// Bytes of the request on the wire.
    pub const fn wire_len(&self) -> usize {
        match write_data_len(self.command()) {
            Some(n) => 2 + n + 2,
            None => 2,
        }
    }

    /// Bytes of the reply on the wire.
    pub const fn reply_len(&self) -> usize {
        match self {
            Request::ReadEncoderM1 | Request::ReadEncoderM2 => 5 + 2,
            Request::ReadMainBattery => 2 + 2,
            Request::ReadStatus => 4 + 2,
            _ => 1,
        }
    }
}

/// Data bytes of a write command, `None` for reads and unknown commands.
const fn write_data_len(cmd: u8) -> Option<usize> {
    match cmd {
        14 => Some(1),
        32 | 33 => Some(2),
        34 => Some(4),
        _ => None,
    }
}

const fn is_read(cmd: u8) -> bool {
    matches!(cmd, 16 | 17 | 24 | 90)
}

fn check_addr(addr: u8) -> Result<(), RoboclawError> {
    if (ADDR_MIN..=ADDR_MAX).contains(&addr) {
        Ok(())
    } else {
        Err(RoboclawError::BadAddress(addr))
    }
}

/// Append the request packet to `out`.
pub fn encode_request(addr: u8, req: &Request, out: &mut Vec<u8>) -> Result<(), RoboclawError> {
    check_addr(addr)?;
    let start = out.len();
    out.push(addr);
    out.push(req.command());
    match *req {
        Request::SetSerialTimeout(t) => out.push(t),
        Request::DutyM1(d) | Request::DutyM2(d) => out.extend_from_slice(&d.to_be_bytes()),
        Request::DutyM1M2(a, b) => {
            out.extend_from_slice(&a.to_be_bytes());
            out.extend_from_slice(&b.to_be_bytes());
        }
        _ => return Ok(()), // reads carry no CRC
    }
    let crc = crc16_xmodem(&out[start..]);
    out.extend_from_slice(&crc.to_be_bytes());
    Ok(())
}

/// Parse the complete reply to `req` sent to `addr`.
pub fn parse_reply(addr: u8, req: &Request, bytes: &[u8]) -> Result<Reply, RoboclawError> {
    if bytes.len() != req.reply_len() {
        return Err(RoboclawError::Length);
    }
    if req.is_write() {
        return match bytes[0] {
            ACK => Ok(Reply::Ack),
            b => Err(RoboclawError::BadAck(b)),
        };
    }
    let (data, crc) = bytes.split_at(bytes.len() - 2);
    let expect = crc16_xmodem_update(crc16_xmodem(&[addr, req.command()]), data);
    if expect != u16::from_be_bytes([crc[0], crc[1]]) {
        return Err(RoboclawError::Crc);
    }
    Ok(match req {
        Request::ReadEncoderM1 | Request::ReadEncoderM2 => Reply::Encoder {
            count: i32::from_be_bytes([data[0], data[1], data[2], data[3]]),
            status: data[4],
        },
        Request::ReadMainBattery => Reply::MainBattery(u16::from_be_bytes([data[0], data[1]])),
        _ => Reply::Status(u32::from_be_bytes([data[0], data[1], data[2], data[3]])),
    })
}

/// Append the device's reply (for the emulator and tests).
pub fn encode_reply(addr: u8, req: &Request, reply: &Reply, out: &mut Vec<u8>) {
    if req.is_write() {
        out.push(ACK);
        return;
    }
    let start = out.len();
    match *reply {
        Reply::Encoder { count, status } => {
            out.extend_from_slice(&count.to_be_bytes());
            out.push(status);
        }
        Reply::MainBattery(v) => out.extend_from_slice(&v.to_be_bytes()),
        Reply::Status(s) => out.extend_from_slice(&s.to_be_bytes()),
        Reply::Ack => {}
    }
    let crc = crc16_xmodem_update(crc16_xmodem(&[addr, req.command()]), &out[start..]);
    out.extend_from_slice(&crc.to_be_bytes());
}

/// A duty in −1…1 as the Roboclaw's ±32767 (clamped; NaN becomes 0).
pub fn duty(d: f64) -> i16 {
    if d.is_nan() {
        0
    } else {
        (d.clamp(-1.0, 1.0) * f64::from(DUTY_MAX)).round() as i16
    }
}

/// Counters of a [`RequestDecoder`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RequestStats {
    /// Valid requests decoded.
    pub requests: u64,
    /// Write packets dropped for a bad CRC (the device stays silent).
    pub crc_errors: u64,
    /// Bytes skipped: not an address of ours, or an unknown command.
    pub skipped: u64,
}

/// Device-side streaming decoder of requests (the emulator's half of the protocol).
///
/// Packet serial has no delimiter: a packet is known by its address byte and
/// its command's length. A bad packet is dropped whole; a partial packet is
/// dropped by [`RequestDecoder::gap`] when the line goes quiet, as the device
/// does after its inter-byte timeout.
#[derive(Clone, Debug)]
pub struct RequestDecoder {
    address: u8,
    buf: [u8; 8],
    len: usize,
    stats: RequestStats,
}

impl RequestDecoder {
    /// A decoder for the device at `address` (requests to other addresses are skipped).
    pub fn new(address: u8) -> Self {
        Self {
            address,
            buf: [0; 8],
            len: 0,
            stats: RequestStats::default(),
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> RequestStats {
        self.stats
    }

    /// The line was quiet: forget any partial packet.
    pub fn gap(&mut self) {
        self.len = 0;
    }

    /// Feed one byte; returns a request when it completes a valid one.
    pub fn push(&mut self, b: u8) -> Option<Request> {
        if self.len == 0 && b != self.address {
            self.stats.skipped += 1;
            return None;
        }
        self.buf[self.len] = b;
        self.len += 1;
        if self.len < 2 {
            return None;
        }
        let cmd = self.buf[1];
        if is_read(cmd) {
            self.len = 0;
            self.stats.requests += 1;
            return Some(match cmd {
                16 => Request::ReadEncoderM1,
                17 => Request::ReadEncoderM2,
                24 => Request::ReadMainBattery,
                _ => Request::ReadStatus,
            });
        }
        let Some(n) = write_data_len(cmd) else {
            self.stats.skipped += 2;
            self.len = 0;
            return None;
        };
        if self.len < 2 + n + 2 {
            return None;
        }
        self.len = 0;
        let p = &self.buf[..2 + n + 2];
        let crc = u16::from_be_bytes([p[2 + n], p[3 + n]]);
        if crc16_xmodem(&p[..2 + n]) != crc {
            self.stats.crc_errors += 1;
            return None;
        }
        let be16 = |i: usize| i16::from_be_bytes([p[i], p[i + 1]]);
        self.stats.requests += 1;
        Some(match cmd {
            14 => Request::SetSerialTimeout(p[2]),
            32 => Request::DutyM1(be16(2)),
            33 => Request::DutyM2(be16(2)),
            _ => Request::DutyM1M2(be16(2), be16(4)),
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn wire(addr: u8, r: &Request) -> Vec<u8> {
        let mut v = Vec::new();
        encode_request(addr, r, &mut v).unwrap();
        v
    }

    #[test]
    fn crc_check_value() {
        assert_eq!(crc16_xmodem(b"123456789"), 0x31C3);
    }

    #[test]
    fn known_request_frames() {
        // Frames worked out by hand from the rules (CRC-16/XMODEM over addr..data, big-endian).
        let c = |d: &[u8]| crc16_xmodem(d).to_be_bytes();
        let full = wire(0x80, &Request::DutyM1(32767));
        assert_eq!(&full[..4], &[0x80, 32, 0x7F, 0xFF]);
        assert_eq!(&full[4..], &c(&[0x80, 32, 0x7F, 0xFF]));
        assert_eq!(
            wire(0x81, &Request::DutyM2(-1))[..4],
            [0x81, 33, 0xFF, 0xFF]
        );
        let both = wire(0x80, &Request::DutyM1M2(256, -256));
        assert_eq!(&both[..6], &[0x80, 34, 0x01, 0x00, 0xFF, 0x00]);
        assert_eq!(both.len(), 8);
        // Stop both motors at 0x80, the frame sent most often (CRC from a bit-wise reference).
        assert_eq!(crc16_xmodem(&[0x80, 34, 0, 0, 0, 0]), 0x9817);
        assert_eq!(
            wire(0x80, &Request::DutyM1M2(0, 0)),
            [0x80, 34, 0, 0, 0, 0, 0x98, 0x17]
        );
        assert_eq!(wire(0x80, &Request::SetSerialTimeout(5)).len(), 5);
        assert_eq!(wire(0x80, &Request::ReadEncoderM1), [0x80, 16]);
        assert_eq!(wire(0x87, &Request::ReadStatus), [0x87, 90]);
        assert_eq!(wire(0x80, &Request::ReadMainBattery), [0x80, 24]);
        let mut v = Vec::new();
        assert_eq!(
            encode_request(0x88, &Request::ReadStatus, &mut v),
            Err(RoboclawError::BadAddress(0x88))
        );
        assert!(v.is_empty());
    }

    #[test]
    fn replies_roundtrip_and_crc_covers_the_request() {
        let cases = [
            (
                Request::ReadEncoderM1,
                Reply::Encoder {
                    count: -5,
                    status: ENC_BACKWARD,
                },
            ),
            (
                Request::ReadEncoderM2,
                Reply::Encoder {
                    count: 1 << 20,
                    status: 0,
                },
            ),
            (Request::ReadMainBattery, Reply::MainBattery(121)),
            (
                Request::ReadStatus,
                Reply::Status(STATUS_ESTOP | STATUS_M1_OVERCURRENT),
            ),
            (Request::DutyM1(5), Reply::Ack),
        ];
        for (req, rep) in cases {
            let mut out = Vec::new();
            encode_reply(0x80, &req, &rep, &mut out);
            assert_eq!(out.len(), req.reply_len());
            assert_eq!(parse_reply(0x80, &req, &out), Ok(rep));
            if !req.is_write() {
                // The same bytes as an answer from another address fail the CRC.
                assert_eq!(parse_reply(0x81, &req, &out), Err(RoboclawError::Crc));
            }
        }
        // Battery 12.1 V at 0x80: 00 79 and the CRC over 80 18 00 79.
        let mut out = Vec::new();
        encode_reply(
            0x80,
            &Request::ReadMainBattery,
            &Reply::MainBattery(121),
            &mut out,
        );
        let crc = crc16_xmodem(&[0x80, 24, 0x00, 0x79]).to_be_bytes();
        assert_eq!(out, [0x00, 0x79, crc[0], crc[1]]);
        assert_eq!(
            parse_reply(0x80, &Request::DutyM1(0), &[0x00]),
            Err(RoboclawError::BadAck(0))
        );
        assert_eq!(
            parse_reply(0x80, &Request::ReadStatus, &[1, 2]),
            Err(RoboclawError::Length)
        );
    }

    #[test]
    fn device_decoder_accepts_valid_and_drops_bad_packets() {
        let mut d = RequestDecoder::new(0x80);
        let mut stream = Vec::new();
        stream.extend(wire(0x80, &Request::DutyM1M2(100, -100)));
        let mut bad = wire(0x80, &Request::DutyM1(7));
        bad[3] ^= 1;
        stream.extend(bad);
        stream.extend(wire(0x81, &Request::ReadStatus)); // someone else's
        stream.extend(wire(0x80, &Request::ReadEncoderM2));
        let got: Vec<_> = stream.iter().filter_map(|b| d.push(*b)).collect();
        assert_eq!(got, [Request::DutyM1M2(100, -100), Request::ReadEncoderM2]);
        assert_eq!(d.stats().crc_errors, 1);
        // A partial packet, then quiet, then a fresh packet.
        for b in &wire(0x80, &Request::DutyM1(9))[..3] {
            assert_eq!(d.push(*b), None);
        }
        d.gap();
        let got: Vec<_> = wire(0x80, &Request::DutyM2(9))
            .iter()
            .filter_map(|b| d.push(*b))
            .collect();
        assert_eq!(got, [Request::DutyM2(9)]);
    }

    #[test]
    fn duty_scaling() {
        assert_eq!(duty(1.0), 32767);
        assert_eq!(duty(-1.5), -32767);
        assert_eq!(duty(f64::NAN), 0);
    }
}
