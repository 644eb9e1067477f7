//! Every decoder over arbitrary bytes: no panic, and valid frames after garbage still decode.
#![allow(clippy::unwrap_used)]

use drivers::arm::joints::{JointConfig, JointDecoder};
use drivers::arm::{self, Command, Decoder, Message, Sample};
use drivers::cobs;
use drivers::roboclaw::{self, Request, RequestDecoder};
use drivers::vehicle::auth::Key;
use drivers::vehicle::{self, Body, CarCommand, Header, Heartbeat, Packet, Telemetry};
use proptest::prelude::*;

fn sample() -> impl Strategy<Value = Sample> {
    (
        any::<u16>(),
        any::<u32>(),
        any::<[i32; 3]>(),
        0u16..1024,
        any::<u16>(),
        any::<u16>(),
    )
        .prop_map(|(seq, time_us, counts, grip, status, cmd_seq)| Sample {
            seq,
            time_us,
            counts,
            grip,
            status,
            cmd_seq,
        })
}

fn message() -> impl Strategy<Value = Message> {
    prop_oneof![
        sample().prop_map(Message::Sample),
        (any::<u16>(), any::<[i16; 3]>(), any::<u8>())
            .prop_map(|(seq, duty, flags)| Message::Command(Command { seq, duty, flags })),
        any::<u8>().prop_map(|version| Message::Hello(arm::Hello { version })),
        (any::<u8>(), any::<u16>(), any::<u16>(), any::<u16>()).prop_map(
            |(version, firmware, rate_hz, watchdog_ms)| Message::HelloAck(arm::HelloAck {
                version,
                firmware,
                rate_hz,
                watchdog_ms
            })
        ),
    ]
}

fn request() -> impl Strategy<Value = Request> {
    prop_oneof![
        any::<u8>().prop_map(Request::SetSerialTimeout),
        Just(Request::ReadEncoderM1),
        Just(Request::ReadEncoderM2),
        Just(Request::ReadMainBattery),
        Just(Request::ReadStatus),
        any::<i16>().prop_map(Request::DutyM1),
        any::<i16>().prop_map(Request::DutyM2),
        (any::<i16>(), any::<i16>()).prop_map(|(a, b)| Request::DutyM1M2(a, b)),
    ]
}

fn packet() -> impl Strategy<Value = Packet> {
    let header = (any::<u8>(), any::<u32>(), any::<u32>(), any::<u64>()).prop_map(
        |(link_id, session, seq, time_us)| Header {
            link_id,
            session,
            seq,
            time_us,
        },
    );
    // Values that survive f32 exactly, so a round trip compares equal; within
    // what a real IMU and wheel encoder report.
    let f = || (-1000i32..1000).prop_map(|x| f64::from(x) / 8.0);
    let gyro = || (-270i32..270).prop_map(|x| f64::from(x) / 8.0);
    let speed = || (-400i32..400).prop_map(|x| f64::from(x) / 8.0);
    let body = prop_oneof![
        (-400i32..400, -12i32..12, any::<u8>()).prop_map(|(s, t, flags)| Body::Command(
            CarCommand {
                speed: s as f32 / 8.0,
                steer: t as f32 / 8.0,
                flags
            }
        )),
        (any::<u32>(), any::<u64>(), any::<u32>()).prop_map(|(a, b, c)| Body::Heartbeat(
            Heartbeat {
                echo_seq: a,
                echo_time_us: b,
                hold_us: c
            }
        )),
        any::<[u8; 16]>().prop_map(|nonce_g| Body::Hello { nonce_g }),
        (any::<[u8; 16]>(), any::<[u8; 16]>())
            .prop_map(|(nonce_g, nonce_c)| Body::Welcome { nonce_g, nonce_c }),
        (
            [f(), f(), f()],
            [gyro(), gyro(), gyro()],
            prop::collection::vec(0u32..4000, 0..=8),
            proptest::option::of(speed()),
            proptest::option::of(f()),
            any::<bool>()
        )
            .prop_map(|(acc, gyro, ranges, wheel_speed, battery, estop)| {
                let mut t = Telemetry {
                    acc,
                    gyro,
                    count: ranges.len(),
                    wheel_speed,
                    battery,
                    estop,
                    ..Telemetry::default()
                };
                for (d, r) in t.ranges.iter_mut().zip(&ranges) {
                    *d = f64::from(*r) / 64.0;
                }
                Body::Telemetry(t)
            }),
    ];
    (header, body).prop_map(|(header, body)| Packet { header, body })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn arm_decoder_survives_anything(bytes in prop::collection::vec(any::<u8>(), 0..2000),
                                     chunk in 1usize..64) {
        let mut d = Decoder::new();
        let mut n = 0u64;
        for c in bytes.chunks(chunk) {
            d.decode(c, |_| n += 1);
        }
        let s = d.stats();
        prop_assert_eq!(s.frames, n);
        let zeros = bytes.iter().filter(|b| **b == 0).count() as u64;
        prop_assert!(s.frames + s.crc_errors + s.framing_errors + s.malformed <= zeros);
        let _ = arm::parse(&bytes);
    }

    #[test]
    fn arm_frames_after_garbage_decode(garbage in prop::collection::vec(any::<u8>(), 0..300),
                                       msgs in prop::collection::vec(message(), 1..20),
                                       chunk in 1usize..40) {
        let mut wire = garbage.clone();
        wire.push(0); // the first delimiter after the noise restores sync
        for m in &msgs {
            arm::encode(m, &mut wire);
        }
        let mut d = Decoder::new();
        let mut got = Vec::new();
        for c in wire.chunks(chunk) {
            d.decode(c, |m| got.push(m));
        }
        // Garbage may itself hold valid-looking frames only if a CRC collides; the
        // frames we sent are the tail of what came out, all of them, in order.
        prop_assert!(got.len() >= msgs.len());
        prop_assert_eq!(&got[got.len() - msgs.len()..], &msgs[..]);

        // Without the delimiter at most the first frame (merged with the noise) is lost.
        let mut wire = garbage;
        for m in &msgs {
            arm::encode(m, &mut wire);
        }
        let mut got = Vec::new();
        Decoder::new().decode(&wire, |m| got.push(m));
        prop_assert!(got.len() + 1 >= msgs.len());
        let tail = msgs.len() - 1;
        prop_assert_eq!(&got[got.len() - tail..], &msgs[msgs.len() - tail..]);
    }

    #[test]
    fn arm_single_byte_damage_is_never_a_different_frame(m in message(), at in any::<prop::sample::Index>(),
                                                          x in 1u8..=255) {
        let mut raw = [0u8; arm::MAX_FRAME];
        let n = arm::raw_frame(&m, &mut raw);
        raw[at.index(n)] ^= x;
        prop_assert!(arm::parse(&raw[..n]).is_err());
    }

    #[test]
    fn cobs_roundtrips_and_survives_anything(data in prop::collection::vec(any::<u8>(), 0..600),
                                             junk in prop::collection::vec(any::<u8>(), 0..600)) {
        let mut enc = Vec::new();
        cobs::encode(&data, &mut enc);
        let mut out = vec![0u8; data.len() + 2];
        let n = cobs::decode(&enc[..enc.len() - 1], &mut out).unwrap();
        prop_assert_eq!(&out[..n], &data[..]);
        let mut small = [0u8; 32];
        let _ = cobs::decode(&junk, &mut small);
    }

    #[test]
    fn joint_decoder_stays_finite(samples in prop::collection::vec(sample(), 1..50)) {
        let mut d = JointDecoder::new(JointConfig::default());
        for s in &samples {
            let j = d.update(s);
            prop_assert!(j.q.iter().chain(&j.qd).all(|v| v.is_finite()));
            prop_assert!(j.time.is_finite());
        }
    }

    #[test]
    fn vehicle_decoder_survives_anything(bytes in prop::collection::vec(any::<u8>(), 0..200)) {
        let key = Key::insecure();
        let _ = vehicle::decode(&bytes, &key);
        // Even with our magic and version in front; and past the tag check.
        let mut ours = b"HT\x02".to_vec();
        ours.extend_from_slice(&bytes);
        let _ = vehicle::decode(&ours, &key);
        if let Ok(f) = vehicle::parse(&ours) {
            let _ = f.body();
        }
    }

    #[test]
    fn vehicle_packets_roundtrip_and_damage_is_caught(p in packet(), at in any::<prop::sample::Index>(),
                                                       x in 1u8..=255, cut in any::<prop::sample::Index>()) {
        let key = Key::from_bytes(&[0x5a; 32]);
        let mut out = Vec::new();
        vehicle::encode(&p, &key, &mut out);
        prop_assert!(out.len() <= vehicle::MAX_PACKET);
        prop_assert_eq!(vehicle::decode(&out, &key).unwrap(), p);
        let mut bad = out.clone();
        bad[at.index(out.len())] ^= x;
        prop_assert!(vehicle::decode(&bad, &key).is_err());
        prop_assert!(vehicle::decode(&out[..cut.index(out.len())], &key).is_err());
    }

    #[test]
    fn roboclaw_parsers_survive_anything(bytes in prop::collection::vec(any::<u8>(), 0..300),
                                         req in request()) {
        let _ = roboclaw::parse_reply(0x80, &req, &bytes);
        let mut d = RequestDecoder::new(0x80);
        for b in &bytes {
            let _ = d.push(*b);
        }
    }

    #[test]
    fn roboclaw_requests_after_garbage_and_a_gap_decode(garbage in prop::collection::vec(any::<u8>(), 0..100),
                                                        reqs in prop::collection::vec(request(), 1..20)) {
        let mut d = RequestDecoder::new(0x80);
        for b in &garbage {
            let _ = d.push(*b);
        }
        d.gap();
        let mut wire = Vec::new();
        for r in &reqs {
            roboclaw::encode_request(0x80, r, &mut wire).unwrap();
        }
        let got: Vec<_> = wire.iter().filter_map(|b| d.push(*b)).collect();
        prop_assert_eq!(got, reqs);
    }

    #[test]
    fn roboclaw_bit_flip_in_a_write_is_dropped(v in any::<i16>(), at in 0usize..4, bit in 0u8..8) {
        let mut wire = Vec::new();
        roboclaw::encode_request(0x80, &Request::DutyM1(v), &mut wire).unwrap();
        // Flip a bit after the address (a flipped address is simply someone else's packet).
        wire[1 + at] ^= 1 << bit;
        let mut d = RequestDecoder::new(0x80);
        let got: Vec<_> = wire.iter().filter_map(|b| d.push(*b)).collect();
        // Nothing that changes the device's state survives; the leftover bytes may
        // happen to spell a two-byte read, which is harmless and what a real device does too.
        prop_assert!(got.iter().all(|r| !r.is_write()), "{:?}", got);
    }
}
