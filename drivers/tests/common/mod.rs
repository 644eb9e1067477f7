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

/// Every command a [`RecordingCar`] got, with the simulated time it got it.
pub type CommandLog = std::sync::Arc<std::sync::Mutex<Vec<(control_core::VehicleCommand, f64)>>>;

/// Test fixture for the wire: a car that records the commands it gets and reports fixed sensors.
pub struct RecordingCar {
    pub log: CommandLog,
    pub steps: u64,
}

impl RecordingCar {
    pub fn new() -> (Self, CommandLog) {
        let log = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        (
            Self {
                log: log.clone(),
                steps: 0,
            },
            log,
        )
    }
}

impl sim::plant::CarPlant for RecordingCar {
    fn command(&mut self, cmd: control_core::VehicleCommand, now: f64) {
        self.log.lock().unwrap().push((cmd, now));
    }
    fn step(&mut self, _now: f64, _dt: f64) {
        self.steps += 1;
    }
    fn imu(&mut self) -> ([f64; 3], [f64; 3]) {
        ([0.5, -0.25, 9.75], [0.0, 0.0, 0.125])
    }
    fn ranges(&mut self, out: &mut [f64]) -> usize {
        let r = [1.5, 0.25, f64::MAX];
        out[..3].copy_from_slice(&r);
        3
    }
    fn wheel_speed(&self) -> Option<f64> {
        Some(0.75)
    }
}
