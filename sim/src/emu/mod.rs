//! Protocol emulators: the far ends of the real drivers, serving simulated devices.
//!
//! Each emulator runs on its own thread, speaks the wire protocol of
//! `drivers` from the device's side over a real pseudo-terminal or UDP
//! socket, and drives a plant from [`crate::plant`].
//!
//! - [`firmware`]: the Teensy arm firmware on a pty (1 kHz, 50 ms command watchdog).
//! - [`roboclaw`]: a Roboclaw motor controller on a pty (packet serial).
//! - [`car`]: the car's on-board endpoint on a UDP port.

pub mod car;
pub mod firmware;
pub mod roboclaw;

use std::time::{Duration, Instant};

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
