//! Criterion benchmarks of the simulator: the 20 s let-go experiment at
//! 1 kHz (must run ≥ 1000× faster than real time), and one tick.

use criterion::{Criterion, criterion_group, criterion_main};
use sim::human::{PaperScript, Script};
use sim::simulation::{SimConfig, Simulation};
use std::hint::black_box;

// The experiment lives with the `teleop-sim` binary, not in the library the
// gateway links; the bench compiles the same file, of which it uses `LetGo`.
#[allow(dead_code)]
#[path = "../src/bin/teleop-sim/experiments.rs"]
mod experiments;
use experiments::LetGo;

fn letgo(c: &mut Criterion) {
    let mut g = c.benchmark_group("letgo");
    g.sample_size(20);
    // The paper's Fig 8 B gains without grip sensor: the handle keeps moving
    // for the whole run, the costly case.
    let exp = LetGo::default();
    g.bench_function("letgo_20s_1khz", |b| {
        b.iter(|| black_box(exp.run().expect("valid gains")))
    });
    g.finish();
}

fn tick(c: &mut Criterion) {
    let cfg = SimConfig {
        script: Script::Paper(PaperScript {
            release_at: 1e9,
            ..PaperScript::default()
        }),
        ..SimConfig::default()
    };
    let start = Simulation::new(cfg).expect("valid config");
    let mut sim = start.clone();
    let mut n = 0u32;
    // Restart every 20 s of simulated time, so the tick measured is one of
    // the experiment's, not one of a car that drove into a wall long ago.
    c.bench_function("simulation_tick", |b| {
        b.iter(|| {
            n += 1;
            if n == 20_000 {
                n = 0;
                sim = start.clone();
            }
            black_box(sim.step())
        })
    });
}

criterion_group!(benches, letgo, tick);
criterion_main!(benches);
