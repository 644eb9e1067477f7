//! The firmware logic's cost on the host: one main-loop pass with a tick due, a Command in and a Sample out.
//!
//! Run: `cargo bench -p arm-firmware --bench tick`
//! (the Teensy's own figure differs: a 600 MHz Cortex-M7; this bounds the logic, not the peripherals).

use arm_firmware::{Clock, Encoders, Firmware, Grip, Motors, Serial, Timing};
use arm_protocol::{Command, FLAG_ENABLE, Hello, MAX_WIRE_FRAME, Message, PROTOCOL_VERSION};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

struct Board([i32; 3]);

impl Motors for Board {
    fn drive(&mut self, _now_us: u64, duty: [i16; 3], _enable: bool) {
        black_box(duty);
    }
}
impl Encoders for Board {
    fn counts(&mut self) -> [i32; 3] {
        self.0 = self.0.map(|c| c.wrapping_add(3));
        self.0
    }
}
impl Grip for Board {
    fn read(&mut self) -> Option<u16> {
        Some(700)
    }
}

struct Clk(u64);
impl Clock for Clk {
    fn now_us(&mut self) -> u64 {
        self.0
    }
}

/// A line with one Command waiting each pass; what the firmware writes is dropped.
struct Line {
    frame: [u8; MAX_WIRE_FRAME],
    len: usize,
    pending: bool,
}
impl Serial for Line {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        if !self.pending {
            return 0;
        }
        self.pending = false;
        buf[..self.len].copy_from_slice(&self.frame[..self.len]);
        self.len
    }
    fn write(&mut self, bytes: &[u8], _max_wait_us: u32) -> usize {
        black_box(bytes).len()
    }
    fn dtr(&mut self) -> bool {
        true
    }
}

fn tick(c: &mut Criterion) {
    let mut fw = Firmware::new(Board([0; 3]), Timing::default(), 0);
    let mut clock = Clk(0);
    let mut line = Line {
        frame: [0; MAX_WIRE_FRAME],
        len: 0,
        pending: false,
    };
    line.len = arm_protocol::encode_to_slice(
        &Message::Hello(Hello {
            version: PROTOCOL_VERSION,
        }),
        &mut line.frame,
    );
    line.pending = true;
    fw.poll(&mut clock, &mut line);
    let mut seq = 0u16;
    c.bench_function("firmware poll: command in, tick, sample out", |b| {
        b.iter(|| {
            seq = seq.wrapping_add(1);
            let cmd = Message::Command(Command {
                seq,
                duty: [1000, -2000, 3000],
                flags: FLAG_ENABLE,
            });
            line.len = arm_protocol::encode_to_slice(&cmd, &mut line.frame);
            line.pending = true;
            clock.0 += 1000;
            fw.poll(&mut clock, &mut line);
        })
    });
    c.bench_function("firmware poll: nothing due", |b| {
        b.iter(|| fw.poll(black_box(&mut clock), &mut line))
    });
}

criterion_group!(benches, tick);
criterion_main!(benches);
