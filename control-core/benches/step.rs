//! Criterion benchmark of one control tick.

use control_core::{Config, Controller, Drive, Inputs, Mode};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

fn step(c: &mut Criterion) {
    let mut ctl = Controller::new(Config::default());
    ctl.set_mode(Mode {
        drive: Drive::Full,
        ..Mode::default()
    });
    let mut inputs = Inputs::default();
    inputs.ranges[0] = 0.3;
    let mut t = 0.0_f64;
    c.bench_function("controller_step", |b| {
        b.iter(|| {
            t += 0.001;
            inputs.q = [0.2 * t.sin(), 0.1, 0.2 * (0.5 * t).sin()];
            inputs.qd = [0.2 * t.cos(), 0.0, 0.1 * (0.5 * t).cos()];
            black_box(ctl.step(black_box(&inputs), 0.001))
        })
    });
}

criterion_group!(benches, step);
criterion_main!(benches);
