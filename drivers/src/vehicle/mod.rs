//! The vehicle link: UDP datagrams between the gateway and the car, one message per datagram.
//!
//! ```text
//!  0      2     3     4            8            12               20          20+n      24+n
//!  ┌──────┬─────┬─────┬────────────┬────────────┬────────────────┬───────────┬─────────┐
//!  │ "HT" │ ver │type │ session u32│  seq u32   │  time_us u64   │ payload n │ crc32   │
//!  └──────┴─────┴─────┴────────────┴────────────┴────────────────┴───────────┴─────────┘
//!  little-endian; crc32 (CRC-32/ISO-HDLC) over bytes 0..20+n; ver = 1
//!
//!  type 0x01 Command   G→C  speed f32 | steer f32 | flags u8 (bit0 ESTOP, bit1 HOLD)     n = 9
//!  type 0x02 Heartbeat both echo_session u32 | echo_seq u32 | echo_time_us u64          n = 16
//!  type 0x81 Telemetry C→G  acc f32×3 | gyro f32×3 | flags u8 | count u8 |
//!                           range f32×count | wheel_speed f32 | battery_v f32           n = 34 + 4·count
//!            telemetry flags: bit0 WHEEL_SPEED valid, bit1 BATTERY valid, bit2 ESTOP seen
//! ```
//!
//! `session` is chosen at random by each sender at start; `seq` counts every
//! datagram it sends in that session. A receiver accepts only strictly newer
//! sequence numbers per session, so duplicated and reordered datagrams are
//! dropped, and a new session (the peer restarted) resets the count. `time_us`
//! is the sender's monotonic clock. Full description: `docs/protocols/vehicle.md`.

pub mod link;

use crate::crc::crc32;
use crate::health::{SeqFilter, SeqVerdict};
use control_core::params::MAX_SENSORS;
use thiserror::Error;

/// First two bytes of every datagram.
pub const MAGIC: [u8; 2] = *b"HT";
/// Protocol version spoken by this crate.
pub const VERSION: u8 = 1;
/// Header bytes before the payload.
pub const HEADER_LEN: usize = 20;
/// Largest datagram (telemetry with every sensor).
pub const MAX_PACKET: usize = HEADER_LEN + 34 + 4 * MAX_SENSORS + 4;
/// Largest speed a command may carry, m/s; anything beyond is refused as malformed.
pub const MAX_SPEED: f64 = 50.0;
/// Largest steering angle a command may carry, rad.
pub const MAX_STEER: f64 = std::f64::consts::FRAC_PI_2;

/// Command flag: emergency stop; the car brakes and ignores speed/steer.
pub const CMD_ESTOP: u8 = 1 << 0;
/// Command flag: the gateway has no fresh command (its loop stalled); speed and steer are zero.
pub const CMD_HOLD: u8 = 1 << 1;
/// Telemetry flag: `wheel_speed` is valid.
pub const TLM_WHEEL_SPEED: u8 = 1 << 0;
/// Telemetry flag: `battery` is valid.
pub const TLM_BATTERY: u8 = 1 << 1;
/// Telemetry flag: the last command the car applied had `CMD_ESTOP`.
pub const TLM_ESTOP: u8 = 1 << 2;

const T_COMMAND: u8 = 0x01;
const T_HEARTBEAT: u8 = 0x02;
const T_TELEMETRY: u8 = 0x81;

/// Who sent a datagram, when, and its place in the sender's sequence.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Header {
    /// Sender's session id (random at start).
    pub session: u32,
    /// Sender's datagram counter within the session.
    pub seq: u32,
    /// Sender's monotonic clock, µs.
    pub time_us: u64,
}

/// Gateway → car.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CarCommand {
    /// Forward speed, m/s.
    pub speed: f32,
    /// Steering angle, rad, left positive.
    pub steer: f32,
    /// `CMD_*` bits.
    pub flags: u8,
}

impl CarCommand {
    /// Brake now: zero speed, wheels straight, e-stop flag.
    pub const ESTOP: Self = Self {
        speed: 0.0,
        steer: 0.0,
        flags: CMD_ESTOP,
    };

    /// What the car should actually do: zero when an e-stop or hold flag is set.
    pub fn effective(&self) -> control_core::VehicleCommand {
        if self.flags & (CMD_ESTOP | CMD_HOLD) != 0 {
            control_core::VehicleCommand::ZERO
        } else {
            control_core::VehicleCommand {
                v: f64::from(self.speed),
                steer: f64::from(self.steer),
            }
        }
    }
}

/// Both ways: proof of life, with an echo of the peer's last heartbeat for round-trip time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Heartbeat {
    /// Session of the peer heartbeat being echoed (0: none yet).
    pub echo_session: u32,
    /// Its sequence number.
    pub echo_seq: u32,
    /// Its `time_us` (the peer's clock), so the peer can compute the round trip.
    pub echo_time_us: u64,
}

/// Car → gateway sensor readings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Telemetry {
    /// Accelerometer, body frame, specific force, m/s².
    pub acc: [f64; 3],
    /// Gyro, body frame, rad/s.
    pub gyro: [f64; 3],
    /// Range of each sensor, m; `f64::MAX` where nothing is in range. Only `count` are valid.
    pub ranges: [f64; MAX_SENSORS],
    /// Number of valid entries in `ranges`.
    pub count: usize,
    /// Wheel speed, m/s, if the car has an encoder.
    pub wheel_speed: Option<f64>,
    /// Battery voltage, V, if measured.
    pub battery: Option<f64>,
    /// The car applied an e-stop command.
    pub estop: bool,
}

impl Default for Telemetry {
    fn default() -> Self {
        Self {
            acc: [0.0; 3],
            gyro: [0.0; 3],
            ranges: [f64::MAX; MAX_SENSORS],
            count: 0,
            wheel_speed: None,
            battery: None,
            estop: false,
        }
    }
}

/// The payload of a datagram.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Body {
    /// Gateway → car command.
    Command(CarCommand),
    /// Heartbeat, either way.
    Heartbeat(Heartbeat),
    /// Car → gateway readings.
    Telemetry(Telemetry),
}

/// One datagram.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Packet {
    /// Sender, sequence and time.
    pub header: Header,
    /// Contents.
    pub body: Body,
}

/// Why a datagram was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
#[non_exhaustive]
pub enum PacketError {
    /// Shorter than its header and CRC, or its length does not match its type.
    #[error("truncated datagram")]
    Truncated,
    /// Not ours: the magic bytes are wrong.
    #[error("foreign datagram (bad magic)")]
    Foreign,
    /// Ours, but another protocol version.
    #[error("unsupported protocol version {0}")]
    Version(u8),
    /// The CRC does not match.
    #[error("CRC mismatch")]
    Crc,
    /// Unknown type, or a value that is not finite or out of range.
    #[error("malformed datagram")]
    Malformed,
}

/// Encode `p` into `out` (cleared first).
pub fn encode(p: &Packet, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&MAGIC);
    out.push(VERSION);
    out.push(match p.body {
        Body::Command(_) => T_COMMAND,
        Body::Heartbeat(_) => T_HEARTBEAT,
        Body::Telemetry(_) => T_TELEMETRY,
    });
    out.extend_from_slice(&p.header.session.to_le_bytes());
    out.extend_from_slice(&p.header.seq.to_le_bytes());
    out.extend_from_slice(&p.header.time_us.to_le_bytes());
    let f32le = |out: &mut Vec<u8>, v: f64| out.extend_from_slice(&(v as f32).to_le_bytes());
    match &p.body {
        Body::Command(c) => {
            out.extend_from_slice(&c.speed.to_le_bytes());
            out.extend_from_slice(&c.steer.to_le_bytes());
            out.push(c.flags);
        }
        Body::Heartbeat(h) => {
            out.extend_from_slice(&h.echo_session.to_le_bytes());
            out.extend_from_slice(&h.echo_seq.to_le_bytes());
            out.extend_from_slice(&h.echo_time_us.to_le_bytes());
        }
        Body::Telemetry(t) => {
            for v in t.acc.iter().chain(&t.gyro) {
                f32le(out, *v);
            }
            let mut flags = 0;
            if t.wheel_speed.is_some() {
                flags |= TLM_WHEEL_SPEED;
            }
            if t.battery.is_some() {
                flags |= TLM_BATTERY;
            }
            if t.estop {
                flags |= TLM_ESTOP;
            }
            out.push(flags);
            let count = t.count.min(MAX_SENSORS);
            out.push(count as u8);
            for r in &t.ranges[..count] {
                // Beyond f32 (f64::MAX: nothing seen) travels as +inf.
                f32le(out, if r.is_nan() { f64::INFINITY } else { *r });
            }
            f32le(out, t.wheel_speed.unwrap_or(0.0));
            f32le(out, t.battery.unwrap_or(0.0));
        }
    }
    let crc = crc32(out);
    out.extend_from_slice(&crc.to_le_bytes());
}

/// Decode one datagram; every check is done before anything is returned.
pub fn decode(d: &[u8]) -> Result<Packet, PacketError> {
    if d.len() < 4 {
        return Err(PacketError::Truncated);
    }
    if d[..2] != MAGIC {
        return Err(PacketError::Foreign);
    }
    if d[2] != VERSION {
        return Err(PacketError::Version(d[2]));
    }
    if d.len() < HEADER_LEN + 4 {
        return Err(PacketError::Truncated);
    }
    let (content, crc) = d.split_at(d.len() - 4);
    let crc = u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]);
    let (head, payload) = content.split_at(HEADER_LEN);
    let expected_len = match head[3] {
        T_COMMAND => 9,
        T_HEARTBEAT => 16,
        T_TELEMETRY => match payload.get(25) {
            Some(&n) if usize::from(n) <= MAX_SENSORS => 34 + 4 * usize::from(n),
            Some(_) => return Err(PacketError::Malformed),
            None => return Err(PacketError::Truncated),
        },
        _ => return Err(PacketError::Malformed),
    };
    if payload.len() != expected_len {
        return Err(PacketError::Truncated);
    }
    if crc32(content) != crc {
        return Err(PacketError::Crc);
    }
    let mut r = Reader { d: head, i: 4 };
    let header = Header {
        session: r.u32(),
        seq: r.u32(),
        time_us: r.u64(),
    };
    let mut r = Reader { d: payload, i: 0 };
    let body = match head[3] {
        T_COMMAND => {
            let (speed, steer, flags) = (r.f32(), r.f32(), r.u8());
            let ok = speed.is_finite()
                && steer.is_finite()
                && f64::from(speed).abs() <= MAX_SPEED
                && f64::from(steer).abs() <= MAX_STEER;
            if !ok {
                return Err(PacketError::Malformed);
            }
            Body::Command(CarCommand {
                speed,
                steer,
                flags,
            })
        }
        T_HEARTBEAT => Body::Heartbeat(Heartbeat {
            echo_session: r.u32(),
            echo_seq: r.u32(),
            echo_time_us: r.u64(),
        }),
        _ => {
            let mut t = Telemetry::default();
            for v in t.acc.iter_mut().chain(t.gyro.iter_mut()) {
                *v = finite(r.f32())?;
            }
            let flags = r.u8();
            t.count = usize::from(r.u8());
            for v in &mut t.ranges[..t.count] {
                let x = r.f32();
                *v = match x {
                    f32::INFINITY => f64::MAX,
                    x if x >= 0.0 && x.is_finite() => f64::from(x),
                    _ => return Err(PacketError::Malformed),
                };
            }
            let (ws, bat) = (finite(r.f32())?, finite(r.f32())?);
            t.wheel_speed = (flags & TLM_WHEEL_SPEED != 0).then_some(ws);
            t.battery = (flags & TLM_BATTERY != 0).then_some(bat);
            t.estop = flags & TLM_ESTOP != 0;
            Body::Telemetry(t)
        }
    };
    Ok(Packet { header, body })
}

fn finite(x: f32) -> Result<f64, PacketError> {
    if x.is_finite() {
        Ok(f64::from(x))
    } else {
        Err(PacketError::Malformed)
    }
}

/// Reads fields at known-valid offsets (lengths are checked before any read).
struct Reader<'a> {
    d: &'a [u8],
    i: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut b = [0u8; N];
        b.copy_from_slice(&self.d[self.i..self.i + N]);
        self.i += N;
        b
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
}

/// Per-peer acceptance: a new session resets the count, older or repeated numbers are stale.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PeerFilter {
    session: Option<u32>,
    seq: SeqFilter,
}

impl PeerFilter {
    /// Whether to act on a datagram with this header. A new session is accepted and restarts the count.
    pub fn check(&mut self, h: &Header) -> SeqVerdict {
        if self.session != Some(h.session) {
            self.session = Some(h.session);
            self.seq.reset();
        }
        self.seq.check(h.seq)
    }

    /// The peer's current session, once one datagram was accepted.
    pub fn session(&self) -> Option<u32> {
        self.session
    }
}

/// A session id for a new sender: different on every start (not cryptographic).
pub fn new_session_id() -> u32 {
    use std::hash::{BuildHasher, Hasher};
    // RandomState is seeded from the OS per process; mixing the time covers two senders in one process.
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0),
    );
    // Zero means "none" in a heartbeat echo.
    (h.finish() as u32).max(1)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn hdr() -> Header {
        Header {
            session: 0x0102_0304,
            seq: 5,
            time_us: 1_000_000,
        }
    }

    #[test]
    fn command_vector() {
        let p = Packet {
            header: hdr(),
            body: Body::Command(CarCommand {
                speed: 1.5,
                steer: -0.25,
                flags: 0,
            }),
        };
        let mut out = Vec::new();
        encode(&p, &mut out);
        let mut expect = vec![
            b'H', b'T', 1, 0x01, 0x04, 0x03, 0x02, 0x01, 5, 0, 0, 0, 0x40, 0x42, 0x0F, 0, 0, 0, 0,
            0,
        ];
        expect.extend_from_slice(&1.5f32.to_le_bytes());
        expect.extend_from_slice(&(-0.25f32).to_le_bytes());
        expect.push(0);
        expect.extend_from_slice(&crc32(&expect).to_le_bytes());
        assert_eq!(out, expect);
        assert_eq!(out.len(), 33);
        assert_eq!(decode(&out).unwrap(), p);
    }

    fn hex(s: &str) -> Vec<u8> {
        (0..s.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
            .collect()
    }

    #[test]
    fn heartbeat_and_telemetry_vectors() {
        // Expected bytes from an independent (Python struct + zlib.crc32) encoder.
        let hb = Packet {
            header: hdr(),
            body: Body::Heartbeat(Heartbeat {
                echo_session: 9,
                echo_seq: 8,
                echo_time_us: 7,
            }),
        };
        let mut out = Vec::new();
        encode(&hb, &mut out);
        assert_eq!(
            out,
            hex(concat!(
                "48540102040302010500000040420f0000000000",
                "09000000080000000700000000000000",
                "4c9ac0fe"
            ))
        );
        let mut t = Telemetry {
            acc: [0.5, -0.25, 9.75],
            gyro: [0.0, 0.0, 0.125],
            count: 3,
            wheel_speed: Some(1.25),
            estop: true,
            ..Telemetry::default()
        };
        t.ranges[..3].copy_from_slice(&[0.5, f64::MAX, 2.0]);
        encode(
            &Packet {
                header: hdr(),
                body: Body::Telemetry(t),
            },
            &mut out,
        );
        assert_eq!(
            out,
            hex(concat!(
                "48540181040302010500000040420f0000000000",
                "0000003f000080be00001c41",
                "00000000000000000000003e",
                "0503",
                "0000003f0000807f00000040",
                "0000a03f00000000",
                "29e0f8dd"
            ))
        );
    }

    #[test]
    fn heartbeat_and_telemetry_roundtrip() {
        let hb = Packet {
            header: hdr(),
            body: Body::Heartbeat(Heartbeat {
                echo_session: 9,
                echo_seq: 8,
                echo_time_us: 7,
            }),
        };
        let mut out = Vec::new();
        encode(&hb, &mut out);
        assert_eq!(out.len(), 40);
        assert_eq!(decode(&out).unwrap(), hb);

        let mut t = Telemetry {
            acc: [0.5, -0.25, 9.75],
            gyro: [0.0, 0.0, 0.125],
            count: 3,
            wheel_speed: Some(1.25),
            estop: true,
            ..Telemetry::default()
        };
        t.ranges[..3].copy_from_slice(&[0.5, f64::MAX, 2.0]);
        let p = Packet {
            header: hdr(),
            body: Body::Telemetry(t),
        };
        encode(&p, &mut out);
        assert_eq!(out.len(), HEADER_LEN + 34 + 12 + 4);
        assert_eq!(decode(&out).unwrap(), p);
    }

    #[test]
    fn every_kind_of_bad_datagram_is_refused() {
        let p = Packet {
            header: hdr(),
            body: Body::Command(CarCommand {
                speed: 1.0,
                steer: 0.0,
                flags: 0,
            }),
        };
        let mut good = Vec::new();
        encode(&p, &mut good);
        for n in 0..good.len() {
            assert!(decode(&good[..n]).is_err(), "truncated to {n}");
        }
        let mut foreign = good.clone();
        foreign[0] = b'X';
        assert_eq!(decode(&foreign), Err(PacketError::Foreign));
        let mut v2 = good.clone();
        v2[2] = 2;
        assert_eq!(decode(&v2), Err(PacketError::Version(2)));
        let mut flipped = good.clone();
        flipped[21] ^= 1;
        assert_eq!(decode(&flipped), Err(PacketError::Crc));
        let mut long = good.clone();
        long.push(0);
        assert_eq!(decode(&long), Err(PacketError::Truncated));
        // Well-formed but dangerous values are refused, not clamped.
        for (speed, steer) in [
            (f32::NAN, 0.0),
            (0.0, f32::INFINITY),
            (99.0, 0.0),
            (0.0, 2.0),
        ] {
            let bad = Packet {
                body: Body::Command(CarCommand {
                    speed,
                    steer,
                    flags: 0,
                }),
                ..p
            };
            encode(&bad, &mut long);
            assert_eq!(
                decode(&long),
                Err(PacketError::Malformed),
                "{speed} {steer}"
            );
        }
    }

    #[test]
    fn estop_and_hold_mean_zero() {
        let c = CarCommand {
            speed: 3.0,
            steer: 0.2,
            flags: CMD_HOLD,
        };
        assert_eq!(c.effective(), control_core::VehicleCommand::ZERO);
        assert_eq!(
            CarCommand::ESTOP.effective(),
            control_core::VehicleCommand::ZERO
        );
    }

    #[test]
    fn peer_filter_drops_stale_and_follows_new_sessions() {
        let mut f = PeerFilter::default();
        let h = |session, seq| Header {
            session,
            seq,
            time_us: 0,
        };
        assert_eq!(f.check(&h(1, 10)), SeqVerdict::Accept { lost: 0 });
        assert_eq!(f.check(&h(1, 10)), SeqVerdict::Stale);
        assert_eq!(f.check(&h(1, 9)), SeqVerdict::Stale);
        assert_eq!(f.check(&h(1, 13)), SeqVerdict::Accept { lost: 2 });
        // The peer restarted: its count starts over and is accepted.
        assert_eq!(f.check(&h(2, 0)), SeqVerdict::Accept { lost: 0 });
        assert_eq!(f.session(), Some(2));
    }
}
