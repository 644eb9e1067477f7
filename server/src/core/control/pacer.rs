//! Absolute deadlines: sleep until shortly before, then spin.

use std::time::{Duration, Instant};

/// Absolute-deadline pacing: sleep until `spin` before the deadline, then spin.
#[derive(Debug)]
pub struct Pacer {
    period: Duration,
    spin: Duration,
    next: Instant,
}

/// One wake-up of the pacer.
#[derive(Clone, Copy, Debug)]
pub struct Wake {
    /// The deadline this tick is for.
    pub deadline: Instant,
    /// When the thread actually resumed.
    pub woke: Instant,
    /// `woke − deadline`.
    pub late: Duration,
    /// Deadlines skipped because the thread woke more than a period late.
    pub missed: u64,
    /// The next deadline.
    pub next: Instant,
}

impl Wake {
    /// The pacer's arithmetic, without a clock: a thread that was due at
    /// `deadline` and resumed at `woke` is `late` by the difference; every
    /// whole period of lateness is a deadline skipped (never run back to
    /// back), and the next deadline stays on the original grid.
    pub fn settle(deadline: Instant, woke: Instant, period: Duration) -> Self {
        let late = woke.saturating_duration_since(deadline);
        let missed = (late.as_nanos() / period.as_nanos().max(1)) as u64;
        let steps = u32::try_from(missed.saturating_add(1)).unwrap_or(u32::MAX);
        Self {
            deadline,
            woke,
            late,
            missed,
            next: deadline + period.saturating_mul(steps),
        }
    }
}

impl Pacer {
    /// A pacer whose first deadline is one period from now.
    pub fn new(period: Duration, spin: Duration) -> Self {
        Self {
            period,
            spin,
            next: Instant::now() + period,
        }
    }

    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// Wait for the next deadline; see [`Wake::settle`] for what is reported.
    pub fn wait(&mut self) -> Wake {
        let deadline = self.next;
        let now = Instant::now();
        if let Some(sleep) = deadline.checked_duration_since(now + self.spin) {
            std::thread::sleep(sleep);
        }
        let mut woke = Instant::now();
        while woke < deadline {
            std::hint::spin_loop();
            woke = Instant::now();
        }
        let wake = Wake::settle(deadline, woke, self.period);
        self.next = wake.next;
        wake
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn wake_on_time_is_not_late_and_the_next_deadline_is_one_period_on() {
        let t0 = Instant::now();
        let w = Wake::settle(t0, t0, MS);
        assert_eq!((w.late, w.missed, w.next), (Duration::ZERO, 0, t0 + MS));
        // Late by less than a period: nothing skipped.
        let w = Wake::settle(t0, t0 + MS * 3 / 4, MS);
        assert_eq!((w.late, w.missed, w.next), (MS * 3 / 4, 0, t0 + MS));
    }

    #[test]
    fn wake_after_a_stall_skips_missed_deadlines_instead_of_bursting() {
        let t0 = Instant::now();
        // A 5.5 ms stall: five deadlines passed while the thread slept.
        let woke = t0 + Duration::from_micros(5_500);
        let w = Wake::settle(t0, woke, MS);
        assert_eq!(w.missed, 5);
        assert_eq!(w.late, Duration::from_micros(5_500));
        // The next deadline is the first one still ahead, on the original grid.
        assert_eq!(w.next, t0 + 6 * MS);
        assert!(w.next > woke && w.next - woke <= MS);
        // A clock that reads earlier than the deadline is not "late".
        let w = Wake::settle(t0 + MS, t0, MS);
        assert_eq!((w.late, w.missed, w.next), (Duration::ZERO, 0, t0 + 2 * MS));
    }
}
