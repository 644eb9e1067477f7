//! `Controller::step` never touches the heap.

use control_core::{Config, Controller, Drive, Inputs, Mode};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    // Per thread: the test harness allocates on its own threads meanwhile.
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

// SAFETY: forwards to the system allocator, only counting calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn step_does_not_allocate() {
    let mut c = Controller::new(Config::default());
    c.set_mode(Mode {
        drive: Drive::Full,
        ..Mode::default()
    });
    let mut inputs = Inputs::default();
    let before = allocations();
    for k in 0..10_000 {
        let t = k as f64 * 0.001;
        inputs.q = [0.3 * t.sin(), 0.0, -0.3 * (0.5 * t).sin()];
        inputs.ranges[0] = 1.0 - 0.08 * t;
        inputs.grip = Some(k % 3000 < 2000);
        inputs.estop = k == 9000;
        inputs.acc[0] = if k == 5000 { f64::NAN } else { 0.5 };
        std::hint::black_box(c.step(&inputs, 0.001));
    }
    assert_eq!(allocations(), before);
}

#[test]
fn accepting_gains_does_not_allocate() {
    let mut c = Controller::new(Config::default());
    let gains = control_core::Gains {
        kp: 30.0,
        ..control_core::Gains::default()
    };
    let before = allocations();
    assert!(c.set_gains(gains).is_ok());
    assert_eq!(allocations(), before);
}
