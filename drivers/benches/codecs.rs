//! Encode + decode cost per frame of each wire protocol.
//!
//! Run: `cargo bench -p drivers --bench codecs`

use control_core::params::MAX_SENSORS;
use criterion::{Criterion, criterion_group, criterion_main};
use drivers::arm::joints::{JointConfig, JointDecoder};
use drivers::arm::{self, Message, Sample};
use drivers::roboclaw::{self, Reply, Request, RequestDecoder};
use drivers::vehicle::auth::Key;
use drivers::vehicle::{self, Body, CarCommand, Header, Packet, Telemetry};
use std::hint::black_box;

fn arm_frames(c: &mut Criterion) {
    let sample = Message::Sample(Sample {
        seq: 4242,
        time_us: 123_456_789,
        counts: [12_345, -67_890, 1_000_000],
        grip: 700,
        status: arm::STATUS_ENABLED,
        cmd_seq: 4241,
    });
    let command = Message::Command(arm::Command::from_duty(7, [0.3, -0.7, 0.01], true));
    let mut out = Vec::with_capacity(64);
    let mut dec = arm::Decoder::new();
    for (name, msg) in [("arm sample", sample), ("arm command", command)] {
        c.bench_function(&format!("{name} encode+decode"), |b| {
            b.iter(|| {
                out.clear();
                arm::encode(black_box(&msg), &mut out);
                let mut got = None;
                dec.decode(black_box(&out), |m| got = Some(m));
                black_box(got)
            })
        });
    }
    let mut joints = JointDecoder::new(JointConfig::default());
    let mut s = Sample {
        seq: 0,
        time_us: 0,
        counts: [0; 3],
        grip: 700,
        status: 0,
        cmd_seq: 0,
    };
    c.bench_function("arm joint decode", |b| {
        b.iter(|| {
            s.time_us = s.time_us.wrapping_add(1000);
            s.counts[0] = s.counts[0].wrapping_add(3);
            black_box(joints.update(black_box(&s)))
        })
    });
}

fn vehicle_packets(c: &mut Criterion) {
    let header = Header {
        link_id: 1,
        session: 0xABCD,
        seq: 99,
        time_us: 1_234_567,
    };
    let command = Packet {
        header,
        body: Body::Command(CarCommand {
            speed: 1.25,
            steer: -0.1,
            flags: 0,
        }),
    };
    let mut t = Telemetry {
        acc: [0.1, -0.2, 9.8],
        gyro: [0.0, 0.01, 0.3],
        count: MAX_SENSORS,
        wheel_speed: Some(1.2),
        battery: Some(7.4),
        ..Telemetry::default()
    };
    t.ranges = [1.5; MAX_SENSORS];
    let telemetry = Packet {
        header,
        body: Body::Telemetry(t),
    };
    let key = Key::from_bytes(&[0x42; 32]);
    let mut out = Vec::with_capacity(vehicle::MAX_PACKET);
    for (name, p) in [
        ("vehicle command", command),
        ("vehicle telemetry (8 sensors)", telemetry),
    ] {
        // Both include tagging and checking the HMAC-SHA256 (the cost of authentication).
        c.bench_function(&format!("{name} encode+decode"), |b| {
            b.iter(|| {
                vehicle::encode(black_box(&p), &key, &mut out);
                black_box(vehicle::decode(black_box(&out), &key))
            })
        });
        vehicle::encode(&p, &key, &mut out);
        let content = out[..out.len() - vehicle::auth::TAG_LEN].to_vec();
        c.bench_function(&format!("{name} HMAC tag only"), |b| {
            b.iter(|| black_box(key.tag(&[black_box(&content)])))
        });
    }
}

fn roboclaw_packets(c: &mut Criterion) {
    let mut out = Vec::with_capacity(16);
    let mut dev = RequestDecoder::new(0x80);
    c.bench_function("roboclaw duty M1M2 encode+device decode", |b| {
        b.iter(|| {
            out.clear();
            let _ = roboclaw::encode_request(
                0x80,
                black_box(&Request::DutyM1M2(1000, -1000)),
                &mut out,
            );
            let mut got = None;
            for &x in &out {
                if let Some(r) = dev.push(x) {
                    got = Some(r);
                }
            }
            black_box(got)
        })
    });
    let req = Request::ReadEncoderM1;
    c.bench_function("roboclaw encoder reply encode+parse", |b| {
        b.iter(|| {
            out.clear();
            roboclaw::encode_reply(
                0x80,
                &req,
                black_box(&Reply::Encoder {
                    count: 123_456,
                    status: 0,
                }),
                &mut out,
            );
            black_box(roboclaw::parse_reply(0x80, &req, black_box(&out)))
        })
    });
}

criterion_group!(benches, arm_frames, vehicle_packets, roboclaw_packets);
criterion_main!(benches);
