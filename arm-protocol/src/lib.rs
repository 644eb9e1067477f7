//! The arm controller (Teensy) protocol: COBS frames with a CRC-16, both directions.
//!
//! ```text
//!  on the wire:  [ COBS( type | body | crc16 ) ] 00
//!                  crc16 = CRC-16/XMODEM over type|body, little-endian
//!
//!  type  dir  body (little-endian)                                  decoded  wire
//!  0x01  G→T  Hello    version u8                                     4 B    6 B
//!  0x81  T→G  HelloAck version u8 | firmware u16 | rate_hz u16 |     10 B   12 B
//!                      watchdog_ms u16
//!  0x02  G→T  Command  seq u16 | duty i16 ×3 | flags u8             12 B   14 B
//!                      duty: −32767…32767 ↔ −1…1; flags bit0 ENABLE
//!  0x82  T→G  Sample   seq u16 | time_us u32 | counts i32 ×3 |      27 B   29 B
//!                      grip u16 | status u16 | cmd_seq u16
//!
//!  status bits: 0 WATCHDOG (no valid command for 50 ms: motors zeroed)
//!               1 GRIP_ABSENT   2 ENABLED   3 OVERRUN (firmware missed a tick)
//! ```
//!
//! The full protocol, handshake and firmware requirements are in
//! `docs/protocols/arm.md`. Everything here is sans-IO and `no_std`: one
//! codec for both ends, the gateway (`drivers::arm` re-exports it) and the
//! firmware (`arm-firmware`). [`encode_to_slice`] writes a frame into a fixed
//! buffer (`encode` appends to a `Vec`, with the `std` feature) and
//! [`Decoder`] takes whatever chunks the port returns.
//!
//! # Layout
//! - [`crc`], CRC-16/XMODEM;
//! - [`cobs`], COBS byte stuffing;
//! - [`session`], the [`Session`] trait every sans-IO link session implements
//!   (here because the `no_std` firmware implements it too);
//! - this file: the messages, [`raw_frame`]/[`parse`] and the streaming [`Decoder`].

#![cfg_attr(not(any(feature = "std", test)), no_std)]
#![forbid(unsafe_code)]

pub mod cobs;
pub mod crc;
pub mod session;

pub use session::Session;

use crate::crc::crc16_xmodem;

/// Protocol version spoken by this crate (exchanged in Hello / HelloAck).
pub const PROTOCOL_VERSION: u8 = 1;

/// Scale of a duty on the wire: `duty_i16 = round(duty × DUTY_SCALE)`.
pub const DUTY_SCALE: f64 = 32767.0;

/// Largest decoded frame (type + body + CRC), bytes.
pub const MAX_FRAME: usize = 27;

/// Largest encoded frame on the wire, delimiter included.
pub const MAX_WIRE_FRAME: usize = cobs::max_encoded_len(MAX_FRAME);

/// Sample status flag: no valid command for the watchdog period; motors are zeroed.
pub const STATUS_WATCHDOG: u16 = 1 << 0;
/// Sample status flag: the grip sensor is absent or unplugged; `grip` is meaningless.
pub const STATUS_GRIP_ABSENT: u16 = 1 << 1;
/// Sample status flag: motors are enabled (the last command had ENABLE set).
pub const STATUS_ENABLED: u16 = 1 << 2;
/// Sample status flag: the firmware missed at least one 1 ms tick since the last sample.
pub const STATUS_OVERRUN: u16 = 1 << 3;

/// Command flag: enable the motor drivers (without it the duties are ignored).
pub const FLAG_ENABLE: u8 = 1 << 0;

const T_HELLO: u8 = 0x01;
const T_HELLO_ACK: u8 = 0x81;
const T_COMMAND: u8 = 0x02;
const T_SAMPLE: u8 = 0x82;

/// Gateway → Teensy: start (or restart) a session; the firmware answers with [`HelloAck`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Hello {
    /// Protocol version the gateway speaks.
    pub version: u8,
}

/// Teensy → gateway: the firmware's answer to [`Hello`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct HelloAck {
    /// Protocol version the firmware speaks; the gateway stays down on a mismatch.
    pub version: u8,
    /// Firmware build number.
    pub firmware: u16,
    /// Sample rate the firmware streams at, Hz.
    pub rate_hz: u16,
    /// The firmware's command watchdog, ms.
    pub watchdog_ms: u16,
}

/// Gateway → Teensy: motor duties.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Command {
    /// Sequence number, +1 per command sent (wrapping).
    pub seq: u16,
    /// Duty of each motor, `DUTY_SCALE` = full forward.
    pub duty: [i16; 3],
    /// `FLAG_*` bits.
    pub flags: u8,
}

impl Command {
    /// Build a command from duties in −1…1 (clamped; NaN becomes 0).
    pub fn from_duty(seq: u16, duty: [f64; 3], enable: bool) -> Self {
        Self {
            seq,
            duty: duty.map(duty_to_wire),
            flags: if enable { FLAG_ENABLE } else { 0 },
        }
    }

    /// Duties in −1…1.
    pub fn duty_f64(&self) -> [f64; 3] {
        self.duty.map(duty_from_wire)
    }

    /// Whether ENABLE is set.
    pub fn enabled(&self) -> bool {
        self.flags & FLAG_ENABLE != 0
    }
}

/// A duty in −1…1 as its wire value (clamped; NaN becomes 0: the safe value).
pub fn duty_to_wire(d: f64) -> i16 {
    if d.is_nan() {
        0
    } else {
        // Round half away from zero by hand (`f64::round` is not in `core`);
        // in range after the clamp, so the cast is exact.
        let x = d.clamp(-1.0, 1.0) * DUTY_SCALE;
        (if x < 0.0 { x - 0.5 } else { x + 0.5 }) as i16
    }
}

/// A wire duty as −1…1 (−32768 clamps to −1).
pub fn duty_from_wire(d: i16) -> f64 {
    (f64::from(d) / DUTY_SCALE).max(-1.0)
}

/// Teensy → gateway, every firmware tick (1 kHz).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sample {
    /// Sequence number, +1 per sample sent (wrapping).
    pub seq: u16,
    /// Firmware clock, µs (wraps after about 71 minutes).
    pub time_us: u32,
    /// Encoder counts on each motor shaft after ×4 quadrature.
    pub counts: [i32; 3],
    /// Grip sensor raw 10-bit ADC value (0 when `STATUS_GRIP_ABSENT`).
    pub grip: u16,
    /// `STATUS_*` bits.
    pub status: u16,
    /// Sequence number of the last valid command the firmware applied.
    pub cmd_seq: u16,
}

/// Any frame of the arm protocol.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Message {
    /// Gateway → Teensy session start.
    Hello(Hello),
    /// Teensy → gateway session answer.
    HelloAck(HelloAck),
    /// Gateway → Teensy duties.
    Command(Command),
    /// Teensy → gateway measurement.
    Sample(Sample),
}

/// Why a frame was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum FrameError {
    /// Bytes between delimiters are not valid COBS, or the frame is too long.
    Framing,
    /// The CRC does not match the contents.
    Crc,
    /// Unknown type byte, or a body of the wrong length for its type.
    Malformed,
}

impl core::fmt::Display for FrameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::Framing => "framing error",
            Self::Crc => "CRC mismatch",
            Self::Malformed => "malformed frame",
        })
    }
}

impl core::error::Error for FrameError {}

/// Append the wire encoding of `msg` (COBS, delimiter included) to `out`.
#[cfg(any(feature = "std", test))]
pub fn encode(msg: &Message, out: &mut std::vec::Vec<u8>) {
    let mut raw = [0u8; MAX_FRAME];
    let n = raw_frame(msg, &mut raw);
    cobs::encode(&raw[..n], out);
}

/// Write the wire encoding of `msg` (COBS, delimiter included) into a fixed buffer; returns the length.
///
/// The allocation-free form of `encode`, for the firmware side.
pub fn encode_to_slice(msg: &Message, out: &mut [u8; MAX_WIRE_FRAME]) -> usize {
    let mut raw = [0u8; MAX_FRAME];
    let n = raw_frame(msg, &mut raw);
    // MAX_WIRE_FRAME is the encoded size of MAX_FRAME bytes: every frame fits.
    cobs::encode_to_slice(&raw[..n], out).unwrap_or(0)
}

/// The decoded (pre-COBS) bytes of `msg`, CRC included; returns the length.
///
/// `encode` is this followed by `cobs::encode`; it is public so a test or
/// an emulator can damage a frame's contents without breaking its framing.
pub fn raw_frame(msg: &Message, raw: &mut [u8; MAX_FRAME]) -> usize {
    let mut w = Writer { buf: raw, n: 0 };
    match msg {
        Message::Hello(h) => {
            w.u8(T_HELLO);
            w.u8(h.version);
        }
        Message::HelloAck(a) => {
            w.u8(T_HELLO_ACK);
            w.u8(a.version);
            w.u16(a.firmware);
            w.u16(a.rate_hz);
            w.u16(a.watchdog_ms);
        }
        Message::Command(c) => {
            w.u8(T_COMMAND);
            w.u16(c.seq);
            for d in c.duty {
                w.u16(d as u16);
            }
            w.u8(c.flags);
        }
        Message::Sample(s) => {
            w.u8(T_SAMPLE);
            w.u16(s.seq);
            w.u32(s.time_us);
            for c in s.counts {
                w.u32(c as u32);
            }
            w.u16(s.grip);
            w.u16(s.status);
            w.u16(s.cmd_seq);
        }
    }
    let crc = crc16_xmodem(&w.buf[..w.n]);
    w.u16(crc);
    w.n
}

struct Writer<'a> {
    buf: &'a mut [u8; MAX_FRAME],
    n: usize,
}

impl Writer<'_> {
    fn u8(&mut self, v: u8) {
        self.buf[self.n] = v;
        self.n += 1;
    }
    fn u16(&mut self, v: u16) {
        self.buf[self.n..self.n + 2].copy_from_slice(&v.to_le_bytes());
        self.n += 2;
    }
    fn u32(&mut self, v: u32) {
        self.buf[self.n..self.n + 4].copy_from_slice(&v.to_le_bytes());
        self.n += 4;
    }
}

/// Parse one decoded frame (type | body | crc).
pub fn parse(raw: &[u8]) -> Result<Message, FrameError> {
    let (body, crc) = raw.split_last_chunk::<2>().ok_or(FrameError::Malformed)?;
    if body.is_empty() {
        return Err(FrameError::Malformed);
    }
    if crc16_xmodem(body) != u16::from_le_bytes(*crc) {
        return Err(FrameError::Crc);
    }
    let le16 = |i: usize| u16::from_le_bytes([body[i], body[i + 1]]);
    let le32 = |i: usize| u32::from_le_bytes([body[i], body[i + 1], body[i + 2], body[i + 3]]);
    match (body[0], body.len()) {
        (T_HELLO, 2) => Ok(Message::Hello(Hello { version: body[1] })),
        (T_HELLO_ACK, 8) => Ok(Message::HelloAck(HelloAck {
            version: body[1],
            firmware: le16(2),
            rate_hz: le16(4),
            watchdog_ms: le16(6),
        })),
        (T_COMMAND, 10) => Ok(Message::Command(Command {
            seq: le16(1),
            duty: [le16(3) as i16, le16(5) as i16, le16(7) as i16],
            flags: body[9],
        })),
        (T_SAMPLE, 25) => Ok(Message::Sample(Sample {
            seq: le16(1),
            time_us: le32(3),
            counts: [le32(7) as i32, le32(11) as i32, le32(15) as i32],
            grip: le16(19),
            status: le16(21),
            cmd_seq: le16(23),
        })),
        _ => Err(FrameError::Malformed),
    }
}

/// Counters of what a [`Decoder`] has seen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Valid frames.
    pub frames: u64,
    /// Frames dropped for a bad CRC.
    pub crc_errors: u64,
    /// Frames dropped for bad COBS or excess length.
    pub framing_errors: u64,
    /// Frames dropped for an unknown type or wrong length.
    pub malformed: u64,
}

/// Streaming decoder: feed it any chunks of bytes, get whole frames out.
///
/// Holds at most one partial frame; garbage costs at most the frame it lands
/// in, and the first `0x00` after it restores sync.
#[derive(Clone, Debug)]
pub struct Decoder {
    buf: [u8; MAX_WIRE_FRAME],
    len: usize,
    overflow: bool,
    stats: DecoderStats,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    /// An empty decoder, waiting for the next delimiter-terminated frame.
    pub const fn new() -> Self {
        Self {
            buf: [0; MAX_WIRE_FRAME],
            len: 0,
            overflow: false,
            stats: DecoderStats {
                frames: 0,
                crc_errors: 0,
                framing_errors: 0,
                malformed: 0,
            },
        }
    }

    /// Feed one byte; returns a result when it ends a frame.
    pub fn push(&mut self, byte: u8) -> Option<Result<Message, FrameError>> {
        if byte != 0 {
            if self.len < self.buf.len() {
                self.buf[self.len] = byte;
                self.len += 1;
            } else {
                self.overflow = true;
            }
            return None;
        }
        let (len, overflow) = (self.len, self.overflow);
        self.len = 0;
        self.overflow = false;
        if len == 0 && !overflow {
            // Back-to-back delimiters: an empty frame, used to flush a line.
            return None;
        }
        let result = if overflow {
            Err(FrameError::Framing)
        } else {
            let mut raw = [0u8; MAX_WIRE_FRAME];
            match cobs::decode(&self.buf[..len], &mut raw) {
                Ok(n) => parse(&raw[..n]),
                Err(_) => Err(FrameError::Framing),
            }
        };
        match result {
            Ok(_) => self.stats.frames += 1,
            Err(FrameError::Crc) => self.stats.crc_errors += 1,
            Err(FrameError::Framing) => self.stats.framing_errors += 1,
            Err(FrameError::Malformed) => self.stats.malformed += 1,
        }
        Some(result)
    }

    /// Feed a chunk; `on_frame` is called for each valid frame it completes.
    pub fn decode(&mut self, bytes: &[u8], mut on_frame: impl FnMut(Message)) {
        for &b in bytes {
            if let Some(Ok(m)) = self.push(b) {
                on_frame(m);
            }
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Forget any partial frame (after reopening a port).
    pub fn reset(&mut self) {
        self.len = 0;
        self.overflow = false;
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use std::vec;
    use std::vec::Vec;

    fn wire(m: &Message) -> Vec<u8> {
        let mut v = Vec::new();
        encode(m, &mut v);
        v
    }

    fn sample() -> Sample {
        Sample {
            seq: 0x1234,
            time_us: 0xDEAD_BEEF,
            counts: [1, -2, 0x0102_0304],
            grip: 512,
            status: STATUS_ENABLED,
            cmd_seq: 7,
        }
    }

    #[test]
    fn hello_vector() {
        // type 01, version 01, crc16(01 01) = 0x2310 little-endian, COBS, delimiter.
        assert_eq!(crc16_xmodem(&[0x01, 0x01]), 0x2310);
        assert_eq!(
            wire(&Message::Hello(Hello { version: 1 })),
            [0x05, 0x01, 0x01, 0x10, 0x23, 0x00]
        );
    }

    #[test]
    fn command_vector() {
        let c = Command {
            seq: 1,
            duty: [32767, -32767, 0],
            flags: FLAG_ENABLE,
        };
        let w = wire(&Message::Command(c));
        let raw = [0x02, 0x01, 0x00, 0xFF, 0x7F, 0x01, 0x80, 0x00, 0x00, 0x01];
        let crc = crc16_xmodem(&raw).to_le_bytes();
        let mut expect = Vec::new();
        cobs::encode(&[&raw[..], &crc[..]].concat(), &mut expect);
        assert_eq!(w, expect);
        assert_eq!(w.len(), 14);
        // Decoding it gives the same command back.
        let mut d = Decoder::new();
        let mut got = Vec::new();
        d.decode(&w, |m| got.push(m));
        assert_eq!(got, [Message::Command(c)]);
    }

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    #[test]
    fn sample_and_hello_ack_vectors() {
        // Expected bytes from an independent (Python) CRC-16/XMODEM and COBS.
        assert_eq!(
            wire(&Message::Sample(sample())),
            hex("09823412efbeadde01010109feffffff0403020103020402070376ac00")
        );
        let ack = Message::HelloAck(HelloAck {
            version: 1,
            firmware: 3,
            rate_hz: 1000,
            watchdog_ms: 50,
        });
        assert_eq!(wire(&ack), hex("0481010304e80332035df700"));
    }

    #[test]
    fn sample_roundtrip_and_size() {
        let m = Message::Sample(sample());
        let w = wire(&m);
        assert_eq!(w.len(), 29);
        let mut d = Decoder::new();
        let mut got = Vec::new();
        // One byte at a time: chunk boundaries do not matter.
        for b in &w {
            if let Some(r) = d.push(*b) {
                got.push(r.unwrap());
            }
        }
        assert_eq!(got, [m]);
        let ack = Message::HelloAck(HelloAck {
            version: 1,
            firmware: 3,
            rate_hz: 1000,
            watchdog_ms: 50,
        });
        assert_eq!(wire(&ack).len(), 12);
    }

    #[test]
    fn crc_error_counted_and_next_frame_decodes() {
        let m = Message::Sample(sample());
        let mut bad = wire(&m);
        bad[5] ^= 0x10; // still non-zero, so framing survives and the CRC catches it
        let good = wire(&m);
        let mut d = Decoder::new();
        let mut got = Vec::new();
        d.decode(&[bad, good].concat(), |m| got.push(m));
        assert_eq!(got, [m]);
        assert_eq!(d.stats().crc_errors, 1);
        assert_eq!(d.stats().frames, 1);
    }

    #[test]
    fn garbage_then_resync() {
        let m = Message::Sample(sample());
        let mut stream = vec![0xAA; 100]; // longer than any frame: overflow
        stream.push(0);
        stream.extend(wire(&m));
        let mut d = Decoder::new();
        let mut got = Vec::new();
        d.decode(&stream, |m| got.push(m));
        assert_eq!(got, [m]);
        assert_eq!(d.stats().framing_errors, 1);
    }

    #[test]
    fn wrong_length_is_malformed() {
        let raw = [T_HELLO, 1, 2];
        let crc = crc16_xmodem(&raw).to_le_bytes();
        assert_eq!(
            parse(&[&raw[..], &crc[..]].concat()),
            Err(FrameError::Malformed)
        );
        assert_eq!(parse(&[0x01]), Err(FrameError::Malformed));
    }

    #[test]
    fn duty_scaling() {
        assert_eq!(duty_to_wire(1.0), 32767);
        assert_eq!(duty_to_wire(-2.0), -32767);
        assert_eq!(duty_to_wire(f64::NAN), 0);
        assert_eq!(duty_to_wire(0.5), 16384);
        assert_eq!(duty_from_wire(i16::MIN), -1.0);
        assert!((duty_from_wire(16384) - 0.5).abs() < 1e-4);
    }
}
