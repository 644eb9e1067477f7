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
//!  21   read firmware version    —                      text (≤ 48 B, ends "\n\0")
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
pub mod motors;
pub mod session;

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
    /// 21: firmware version, a text of up to 48 bytes ending `\n\0`.
    ReadVersion,
}

/// Longest version text a Roboclaw sends (its `\n\0` included).
pub const VERSION_MAX: usize = 48;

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
    /// Firmware version text (without its `\n\0`), `len` bytes of `text`.
    Version {
        /// The bytes, zero-padded.
        text: [u8; VERSION_MAX],
        /// How many are the text.
        len: u8,
    },
}

impl Reply {
    /// A version reply carrying `s` (cut to fit, `\n\0` not included).
    pub fn version(s: &str) -> Self {
        let mut text = [0; VERSION_MAX];
        let n = s.len().min(VERSION_MAX - 2);
        text[..n].copy_from_slice(&s.as_bytes()[..n]);
        Reply::Version { text, len: n as u8 }
    }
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
            Request::ReadVersion => 21,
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

    /// Bytes of the reply on the wire (for [`Request::ReadVersion`], the longest it can be).
    pub const fn reply_len(&self) -> usize {
        match self {
            Request::ReadVersion => VERSION_MAX + 2,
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
    matches!(cmd, 16 | 17 | 21 | 24 | 90)
}

/// Whether `bytes` hold the whole reply to `req` (a version ends at its `\n\0` and CRC).
pub fn reply_complete(req: &Request, bytes: &[u8]) -> bool {
    match req {
        Request::ReadVersion => {
            bytes.len() >= VERSION_MAX + 2
                || bytes
                    .windows(2)
                    .position(|w| w == [b'\n', 0])
                    .is_some_and(|i| bytes.len() >= i + 2 + 2)
        }
        _ => bytes.len() >= req.reply_len(),
    }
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
    let fits = match req {
        Request::ReadVersion => (4..=req.reply_len()).contains(&bytes.len()),
        _ => bytes.len() == req.reply_len(),
    };
    if !fits {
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
        Request::ReadVersion => {
            let Some(body) = data.strip_suffix(b"\n\0") else {
                return Err(RoboclawError::Length);
            };
            let mut text = [0; VERSION_MAX];
            text[..body.len()].copy_from_slice(body);
            Reply::Version {
                text,
                len: body.len() as u8,
            }
        }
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
        Reply::Version { text, len } => {
            out.extend_from_slice(&text[..usize::from(len).min(VERSION_MAX - 2)]);
            out.extend_from_slice(b"\n\0");
        }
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
/// its command's length. On a shared (multi-drop) line every packet to any
/// address 0x80…0x87 is framed by its command's length, and only those to
/// this device's address are acted on: skipping another device's packet a
/// byte at a time could find this address inside its data and answer a
/// packet never sent here (`DutyM1` to 0x81 with duty −32752 is
/// `81 20 80 10 24 E3`, whose `80 10` reads as ReadEncoderM1 to 0x80).
/// A bad packet is dropped whole; a partial packet is dropped by
/// [`RequestDecoder::gap`] when the line goes quiet, as the device does
/// after its inter-byte timeout. A packet with a command this decoder does
/// not know has no known length: the decoder waits for the gap before it
/// trusts an address byte again.
#[derive(Clone, Debug)]
pub struct RequestDecoder {
    address: u8,
    buf: [u8; 8],
    len: usize,
    /// Inside a packet of unknown length: ignore bytes until the next gap.
    lost: bool,
    stats: RequestStats,
}

impl RequestDecoder {
    /// A decoder for the device at `address` (requests to other addresses are framed and ignored).
    pub fn new(address: u8) -> Self {
        Self {
            address,
            buf: [0; 8],
            len: 0,
            lost: false,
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
        self.lost = false;
    }

    /// Feed one byte; returns a request when it completes a valid one to this address.
    pub fn push(&mut self, b: u8) -> Option<Request> {
        if self.lost {
            self.stats.skipped += 1;
            return None;
        }
        if self.len == 0 && !(ADDR_MIN..=ADDR_MAX).contains(&b) {
            self.stats.skipped += 1;
            return None;
        }
        self.buf[self.len] = b;
        self.len += 1;
        if self.len < 2 {
            return None;
        }
        let (addr, cmd) = (self.buf[0], self.buf[1]);
        let ours = addr == self.address;
        let total = if is_read(cmd) {
            2
        } else if let Some(n) = write_data_len(cmd) {
            2 + n + 2
        } else {
            // Unknown command: its length is unknown, so nothing after it can be framed.
            self.stats.skipped += 2;
            self.len = 0;
            self.lost = true;
            return None;
        };
        if self.len < total {
            return None;
        }
        self.len = 0;
        if !ours {
            self.stats.skipped += total as u64;
            return None;
        }
        let p = &self.buf[..total];
        if total == 2 {
            self.stats.requests += 1;
            return Some(match cmd {
                16 => Request::ReadEncoderM1,
                17 => Request::ReadEncoderM2,
                21 => Request::ReadVersion,
                24 => Request::ReadMainBattery,
                _ => Request::ReadStatus,
            });
        }
        let crc = u16::from_be_bytes([p[total - 2], p[total - 1]]);
        if crc16_xmodem(&p[..total - 2]) != crc {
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
    fn on_a_shared_line_another_devices_packet_is_never_read_as_ours() {
        // The defect found against the vendor's library: DutyM1(-32752) to 0x81.
        let p = wire(0x81, &Request::DutyM1(-32752));
        assert_eq!(p, [0x81, 0x20, 0x80, 0x10, 0x24, 0xE3]);
        let mut d80 = RequestDecoder::new(0x80);
        let mut d81 = RequestDecoder::new(0x81);
        let mut stream = p.clone();
        stream.extend(wire(0x80, &Request::ReadStatus));
        let got80: Vec<_> = stream.iter().filter_map(|b| d80.push(*b)).collect();
        let got81: Vec<_> = stream.iter().filter_map(|b| d81.push(*b)).collect();
        assert_eq!(
            got80,
            [Request::ReadStatus],
            "0x80 answers only its own packet"
        );
        assert_eq!(got81, [Request::DutyM1(-32752)]);
        // Every duty value, to either device, next to the other's packets.
        for v in (i16::MIN..=i16::MAX).step_by(7) {
            let mut s = wire(0x81, &Request::DutyM1M2(v, v.wrapping_neg()));
            s.extend(wire(0x81, &Request::DutyM2(v)));
            s.extend(wire(0x80, &Request::ReadEncoderM2));
            let got: Vec<_> = s.iter().filter_map(|b| d80.push(*b)).collect();
            assert_eq!(got, [Request::ReadEncoderM2], "duty {v}");
        }
        // An unknown command leaves the line unframeable until the gap.
        let mut d = RequestDecoder::new(0x80);
        for b in [0x81, 0x30, 0x80, 0x10] {
            assert_eq!(d.push(b), None);
        }
        d.gap();
        assert_eq!(d.push(0x80), None);
        assert_eq!(d.push(0x10), Some(Request::ReadEncoderM1));
    }

    #[test]
    fn version_replies_end_at_their_newline_and_zero() {
        let req = Request::ReadVersion;
        assert_eq!(wire(0x80, &req), [0x80, 21]);
        let mut out = Vec::new();
        encode_reply(
            0x80,
            &req,
            &Reply::version("USB Roboclaw 2x7a v4.1.34"),
            &mut out,
        );
        assert_eq!(out.len(), 25 + 2 + 2);
        assert!(!reply_complete(&req, &out[..out.len() - 1]));
        assert!(reply_complete(&req, &out));
        assert_eq!(
            parse_reply(0x80, &req, &out),
            Ok(Reply::version("USB Roboclaw 2x7a v4.1.34"))
        );
        assert_eq!(parse_reply(0x81, &req, &out), Err(RoboclawError::Crc));
        let mut d = RequestDecoder::new(0x80);
        assert_eq!(d.push(0x80), None);
        assert_eq!(d.push(21), Some(Request::ReadVersion));
    }

    #[test]
    fn duty_scaling() {
        assert_eq!(duty(1.0), 32767);
        assert_eq!(duty(-1.5), -32767);
        assert_eq!(duty(f64::NAN), 0);
    }
}
