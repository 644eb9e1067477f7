//! Encode + decode cost per frame of each wire protocol.
//!
//! Run: `cargo bench -p drivers --bench codecs`

use criterion::{Criterion, criterion_group, criterion_main};
use drivers::arm::{self, Message, Sample};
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
}

criterion_group!(benches, arm_frames);
criterion_main!(benches);
