//! Shared helpers for the wire tests: waiting with a generous timeout, temp dirs, tiny plants.
#![allow(dead_code)]

use sim::plant::ArmPlant;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Poll `cond` until it holds or `timeout` passes; returns whether it held.
/// The timeout only guards against hangs; tests assert the condition, not the time.
pub fn wait_until(timeout: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let end = Instant::now() + timeout;
    loop {
        if cond() {
            return true;
        }
        if Instant::now() > end {
            return false;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// A fresh directory under the system temp dir.
pub fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("drivers-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// Test fixture for the wire, not physics: each motor turns at `duty × 100 000` counts/s.
pub struct SpinArm {
    pos: [f64; 3],
    pub grip: Option<u16>,
}

impl SpinArm {
    pub fn new() -> Self {
        Self {
            pos: [0.0; 3],
            grip: Some(800),
        }
    }
}

impl ArmPlant for SpinArm {
    fn step(&mut self, duty: [f64; 3], dt: f64) {
        for (p, d) in self.pos.iter_mut().zip(duty) {
            *p += d * 100_000.0 * dt;
        }
    }
    fn encoder_counts(&self) -> [i32; 3] {
        self.pos.map(|p| p as i32)
    }
    fn grip_raw(&self) -> Option<u16> {
        self.grip
    }
}
