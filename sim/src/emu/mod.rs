//! Protocol emulators: the far ends of the real drivers, serving simulated devices.
//!
//! Each emulator runs on its own thread, speaks the wire protocol of
//! `drivers` from the device's side over a real pseudo-terminal or UDP
//! socket, and drives a plant from [`crate::plant`].
//!
//! - [`firmware`]: the Teensy arm firmware on a pty (1 kHz, 50 ms command watchdog): the
//!   `arm-firmware` crate itself on a simulated arm ([`firmware::session`]), the pty thread only
//!   its host adapter.
//! - [`roboclaw`]: Roboclaw motor controllers on a pty (packet serial, several multi-dropped on one
//!   line, replies paced at the line's baud).
//! - [`car`]: the car's on-board endpoint on a UDP port.
//! - [`camera`]: the car's forward camera, JPEG frames at a fixed rate into a callback (a thread,
//!   no wire protocol).
//! - `ros2car` (feature `ros2`): the car as a ROS 2 node on F1TENTH's topics, over DDS.
//! - `ros2camera` (feature `ros2`): the camera as a ROS 2 camera driver, CompressedImage over DDS.

pub mod camera;
pub mod car;
pub mod firmware;
pub mod relay;
pub mod roboclaw;
#[cfg(feature = "ros2")]
pub mod ros2camera;
#[cfg(feature = "ros2")]
pub mod ros2car;

use std::io;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

/// Lock a mutex even if a holder panicked: an emulator's counters stay readable.
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// An emulator's thread with its stop flag; stopping (or dropping) joins it.
#[derive(Debug)]
pub(crate) struct Worker {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Worker {
    /// Run `body` on a thread named `name`; `body` returns once its flag is set.
    pub(crate) fn spawn(
        name: &str,
        body: impl FnOnce(&AtomicBool) + Send + 'static,
    ) -> io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = thread::Builder::new()
            .name(name.into())
            .spawn(move || body(&flag))?;
        Ok(Self {
            stop,
            thread: Some(thread),
        })
    }

    /// Ask the thread to end and wait for it.
    pub(crate) fn stop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Absolute-deadline ticker: sleeps to the next deadline and skips the ones already missed.
#[derive(Debug)]
pub(crate) struct Ticker {
    period: Duration,
    next: Instant,
}

impl Ticker {
    pub(crate) fn new(period: Duration) -> Self {
        Self {
            period,
            next: Instant::now() + period,
        }
    }

    /// Sleep until the next deadline; returns how many periods elapsed (1, or more after a stall).
    pub(crate) fn wait(&mut self) -> u32 {
        let now = Instant::now();
        if self.next > now {
            std::thread::sleep(self.next - now);
        }
        let now = Instant::now();
        let mut n = 1;
        self.next += self.period;
        // Missed deadlines are skipped, not replayed in a burst.
        while self.next <= now {
            self.next += self.period;
            n += 1;
        }
        n
    }
}
