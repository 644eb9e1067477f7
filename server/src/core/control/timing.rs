//! The loop's self-measurement: each figure recorded once, for `/metrics`,
//! the whole-run report and the live window.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;

use crate::core::metrics::Metrics;

use super::*;

/// Live figures of the loop, refreshed once a second.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoopStats {
    /// Ticks per second over the last window.
    pub hz: f64,
    /// 99th percentile lateness over the last window, µs.
    pub lateness_p99_us: f64,
    /// Worst lateness over the last window, µs.
    pub lateness_max_us: f64,
    /// 99th percentile compute time over the last window, µs.
    pub compute_p99_us: f64,
    /// Overruns since start.
    pub overruns: u64,
    /// Missed (skipped) deadlines since start.
    pub missed: u64,
}

/// Whole-run histograms, handed back when the loop ends (benchmarks read them).
pub struct LoopReport {
    /// Lateness of every tick, ns.
    pub lateness_ns: Histogram<u64>,
    /// Compute time of every tick, ns.
    pub compute_ns: Histogram<u64>,
    /// Ticks run.
    pub ticks: u64,
    /// Deadlines skipped.
    pub missed: u64,
    /// Ticks that ran past the next deadline.
    pub overruns: u64,
}

impl LoopReport {
    /// The lateness figures as one Markdown table row, µs (`docs/benchmarks.md`'s
    /// columns: ticks, p50, p99, p99.9, max, missed, overruns).
    pub fn lateness_row(&self, name: &str) -> String {
        let h = &self.lateness_ns;
        let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
        format!(
            "| {name} | {} | {:.1} | {:.1} | {:.1} | {:.0} | {} | {} |",
            self.ticks,
            us(0.5),
            us(0.99),
            us(0.999),
            h.max() as f64 / 1e3,
            self.missed,
            self.overruns
        )
    }

    fn new() -> Self {
        Self {
            lateness_ns: histogram(),
            compute_ns: histogram(),
            ticks: 0,
            missed: 0,
            overruns: 0,
        }
    }

    fn clear(&mut self) {
        self.lateness_ns.reset();
        self.compute_ns.reset();
        self.ticks = 0;
        self.missed = 0;
        self.overruns = 0;
    }
}

fn histogram() -> Histogram<u64> {
    // 1 ns … 10 s at 3 significant figures, allocated once.
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("static histogram bounds are valid")
}

/// How long the live figures of [`LoopStats`] are gathered before they are shown.
pub const STATS_WINDOW: Duration = Duration::from_secs(1);

/// The loop's self-measurement. Each figure is recorded once, here, and
/// feeds its three readers: `/metrics` (atomics), the whole-run
/// [`LoopReport`] and the [`STATS_WINDOW`] behind [`LoopStats`].
pub struct TimingStats {
    metrics: Arc<Metrics>,
    run: LoopReport,
    window_late: Histogram<u64>,
    window_compute: Histogram<u64>,
    window_start: Option<Instant>,
    window_ticks: u64,
}

impl TimingStats {
    /// Empty figures reporting to `metrics`; allocates its histograms now.
    pub fn new(metrics: Arc<Metrics>) -> Self {
        Self {
            metrics,
            run: LoopReport::new(),
            window_late: histogram(),
            window_compute: histogram(),
            window_start: None,
            window_ticks: 0,
        }
    }

    /// A tick began: its lateness and the deadlines skipped before it.
    pub fn begin(&mut self, wake: &Wake) {
        let late_ns = u64::try_from(wake.late.as_nanos()).unwrap_or(u64::MAX);
        self.metrics.lateness.record_ns(late_ns);
        self.run.lateness_ns.saturating_record(late_ns.max(1));
        self.window_late.saturating_record(late_ns.max(1));
        if wake.missed > 0 {
            self.run.missed += wake.missed;
            self.metrics
                .missed
                .fetch_add(wake.missed, Ordering::Relaxed);
        }
        self.run.ticks += 1;
        self.window_ticks += 1;
        self.metrics.ticks.fetch_add(1, Ordering::Relaxed);
        self.window_start.get_or_insert(wake.woke);
    }

    /// The tick's work ended at `done`: its compute time, and an overrun if
    /// it ran past the next deadline.
    pub fn end(&mut self, wake: &Wake, done: Instant) {
        let ns =
            u64::try_from(done.saturating_duration_since(wake.woke).as_nanos()).unwrap_or(u64::MAX);
        self.metrics.compute.record_ns(ns);
        self.run.compute_ns.saturating_record(ns.max(1));
        self.window_compute.saturating_record(ns.max(1));
        if done > wake.next {
            self.run.overruns += 1;
            self.metrics.overruns.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Ticks counted since start (or since the report was restarted).
    pub fn ticks(&self) -> u64 {
        self.run.ticks
    }

    /// The window's figures once [`STATS_WINDOW`] has passed at `now`
    /// (a new window starts then), else `None`.
    pub fn window(&mut self, now: Instant) -> Option<LoopStats> {
        let span = now.saturating_duration_since(self.window_start?);
        if span < STATS_WINDOW {
            return None;
        }
        let us = |ns: u64| ns as f64 / 1e3;
        let stats = LoopStats {
            hz: self.window_ticks as f64 / span.as_secs_f64(),
            lateness_p99_us: us(self.window_late.value_at_quantile(0.99)),
            lateness_max_us: us(self.window_late.max()),
            compute_p99_us: us(self.window_compute.value_at_quantile(0.99)),
            overruns: self.run.overruns,
            missed: self.run.missed,
        };
        self.window_late.reset();
        self.window_compute.reset();
        self.window_ticks = 0;
        self.window_start = Some(now);
        Some(stats)
    }

    /// Clear the whole-run report (not `/metrics`, not the window).
    pub fn restart_report(&mut self) {
        self.run.clear();
    }

    /// The whole-run report.
    pub fn into_report(self) -> LoopReport {
        self.run
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn timing_is_recorded_once_and_read_three_ways() {
        let metrics = Arc::new(Metrics::default());
        let mut timing = TimingStats::new(metrics.clone());
        let t0 = Instant::now();
        // 1001 ticks over one second of virtual time, one 2.5 ms late (two
        // deadlines skipped) and one whose work ran past the next deadline.
        let mut deadline = t0;
        let mut stats = None;
        for i in 0..=1000u32 {
            let late = if i == 500 {
                Duration::from_micros(2_500)
            } else {
                Duration::ZERO
            };
            let wake = Wake::settle(deadline, deadline + late, MS);
            timing.begin(&wake);
            let work = if i == 700 {
                MS * 2
            } else {
                Duration::from_micros(10)
            };
            timing.end(&wake, wake.woke + work);
            if let Some(s) = timing.window(wake.woke) {
                stats = Some(s);
            }
            deadline = if i == 500 { wake.next } else { deadline + MS };
        }
        let stats = stats.unwrap();
        assert_eq!((stats.missed, stats.overruns), (2, 1));
        assert!((stats.lateness_max_us - 2_500.0).abs() < 5.0, "{stats:?}");
        assert!(stats.hz > 900.0 && stats.hz < 1100.0, "{stats:?}");
        assert_eq!(metrics.ticks.load(Ordering::Relaxed), 1001);
        assert_eq!(metrics.missed.load(Ordering::Relaxed), 2);
        assert_eq!(metrics.overruns.load(Ordering::Relaxed), 1);
        let report = timing.into_report();
        assert_eq!((report.ticks, report.missed, report.overruns), (1001, 2, 1));
        assert_eq!(report.lateness_ns.len(), 1001);
        assert_eq!(report.compute_ns.len(), 1001);
    }
}
