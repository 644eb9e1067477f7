//! A network link with latency: what a slow wifi hop does to the car's
//! telemetry and to the commands, in virtual time.
//!
//! Each value sent at `t` arrives at `t + delay + jitter`, the jitter drawn
//! uniformly from `[0, jitter]` by a seeded generator. Arrivals never
//! overtake one another: the gateway drops telemetry older than what it has
//! (sequence numbers), so a value that would overtake an earlier one is held
//! until that one has arrived. With `delay = jitter = 0` a value sent at `t`
//! is read at `t`: the link is a wire.

use std::collections::VecDeque;

/// How late a link delivers, each way.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkDelay {
    /// Fixed latency each way, s.
    pub delay_s: f64,
    /// Extra latency, uniform in `[0, jitter_s]`, drawn per value, s.
    pub jitter_s: f64,
    /// Seeds the jitter.
    pub seed: u64,
}

impl Default for LinkDelay {
    /// No latency.
    fn default() -> Self {
        Self {
            delay_s: 0.0,
            jitter_s: 0.0,
            seed: 1,
        }
    }
}

impl LinkDelay {
    /// Both latencies are finite and non-negative.
    pub fn is_valid(&self) -> bool {
        [self.delay_s, self.jitter_s]
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
    }
}

/// One direction of a delayed link carrying values of type `T`.
#[derive(Clone, Debug)]
pub struct DelayLine<T> {
    params: LinkDelay,
    rng: u64,
    queue: VecDeque<(f64, T)>,
    last_arrival: f64,
}

impl<T> DelayLine<T> {
    /// An empty line. Invalid latencies (NaN, negative) count as zero.
    pub fn new(params: LinkDelay) -> Self {
        let params = if params.is_valid() {
            params
        } else {
            LinkDelay::default()
        };
        Self {
            params,
            // splitmix64 must not start at zero for every seed alike.
            rng: params.seed ^ 0x9e37_79b9_7f4a_7c15,
            queue: VecDeque::new(),
            last_arrival: f64::NEG_INFINITY,
        }
    }

    /// The latencies in force.
    pub fn params(&self) -> LinkDelay {
        self.params
    }

    /// Send `value` at time `t`, s; returns when it will arrive.
    pub fn send(&mut self, t: f64, value: T) -> f64 {
        let jitter = if self.params.jitter_s > 0.0 {
            self.params.jitter_s * self.uniform()
        } else {
            0.0
        };
        // No overtaking: at the earliest when the one before it arrived.
        let arrival = (t + self.params.delay_s + jitter).max(self.last_arrival);
        self.last_arrival = arrival;
        self.queue.push_back((arrival, value));
        arrival
    }

    /// Everything that has arrived by `now`, oldest first, removed from the line.
    pub fn receive(&mut self, now: f64) -> impl Iterator<Item = (f64, T)> + '_ {
        // A hair of slack so a zero-latency value sent at `now` is read at `now`.
        let due = now + 1e-12;
        std::iter::from_fn(move || {
            if self.queue.front().is_some_and(|(at, _)| *at <= due) {
                self.queue.pop_front()
            } else {
                None
            }
        })
    }

    /// The newest value that has arrived by `now`, dropping the older ones.
    pub fn latest(&mut self, now: f64) -> Option<(f64, T)> {
        self.receive(now).last()
    }

    /// Whether the line has no latency at all: a value sent at `t` arrives
    /// at `t`, nothing is ever in flight.
    pub fn is_wire(&self) -> bool {
        self.params.delay_s == 0.0 && self.params.jitter_s == 0.0
    }

    /// Values sent and not yet arrived.
    pub fn in_flight(&self) -> usize {
        self.queue.len()
    }

    /// Uniform in [0, 1) (splitmix64).
    fn uniform(&mut self) -> f64 {
        self.rng = self.rng.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.rng;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn line(delay_s: f64, jitter_s: f64) -> DelayLine<u32> {
        DelayLine::new(LinkDelay {
            delay_s,
            jitter_s,
            seed: 7,
        })
    }

    #[test]
    fn zero_latency_is_a_wire() {
        let mut l = line(0.0, 0.0);
        for i in 0..5 {
            let t = f64::from(i) * 0.001;
            l.send(t, i);
            assert_eq!(l.latest(t), Some((t, i)));
        }
        assert_eq!(l.in_flight(), 0);
    }

    #[test]
    fn a_fixed_delay_delivers_each_value_that_much_later_in_order() {
        let mut l = line(0.3, 0.0);
        let dt = 0.001;
        let mut got = Vec::new();
        for i in 0..1000u32 {
            let t = f64::from(i) * dt;
            l.send(t, i);
            got.extend(l.receive(t).map(|(at, v)| (at, v, t)));
        }
        // Sent at 0 … 0.999 s: those sent up to 0.699 s have arrived by 0.999 s.
        assert_eq!(got.len(), 700);
        for (k, (at, v, read_at)) in got.iter().enumerate() {
            assert_eq!(*v, k as u32, "in order");
            let sent = f64::from(*v) * dt;
            assert!((at - sent - 0.3).abs() < 1e-9, "{at} for {sent}");
            assert!(
                *read_at >= *at - 1e-9 && *read_at < at + dt,
                "read on arrival"
            );
        }
        assert_eq!(l.in_flight(), 300);
    }

    #[test]
    fn jitter_spreads_arrivals_but_never_reorders_them() {
        // Sent further apart than the jitter: nothing is held back, and
        // the latencies spread over [delay, delay + jitter].
        let mut l = line(0.1, 0.05);
        let lat: Vec<f64> = (0..200u32)
            .map(|i| {
                let t = f64::from(i) * 0.1;
                l.send(t, i) - t
            })
            .collect();
        assert!(lat.iter().all(|&d| (0.1 - 1e-9..=0.15 + 1e-9).contains(&d)));
        assert!(lat.iter().any(|&d| d > 0.14) && lat.iter().any(|&d| d < 0.11));
        // Sent every millisecond: a value never arrives before the one sent
        // before it, so it may wait past its own jitter, never past the maximum.
        let mut l = line(0.1, 0.05);
        let mut arrivals = Vec::new();
        for i in 0..2000u32 {
            let t = f64::from(i) * 0.001;
            arrivals.push((t, l.send(t, i)));
        }
        assert!(
            arrivals
                .iter()
                .all(|(t, a)| (0.1 - 1e-9..=0.15 + 1e-9).contains(&(a - t)))
        );
        assert!(arrivals.windows(2).all(|w| w[1].1 >= w[0].1), "monotone");
        // Read as the loop would: each tick the newest arrived value, increasing.
        let mut l = line(0.1, 0.05);
        let mut last = None;
        for i in 0..2000u32 {
            let t = f64::from(i) * 0.001;
            l.send(t, i);
            if let Some((_, v)) = l.latest(t) {
                assert!(last.is_none_or(|p| v > p));
                last = Some(v);
            }
        }
        assert!(last.unwrap() > 1800);
    }

    #[test]
    fn same_seed_same_arrivals_and_bad_latencies_count_as_zero() {
        let run = |seed| {
            let mut l = DelayLine::new(LinkDelay {
                delay_s: 0.0,
                jitter_s: 0.02,
                seed,
            });
            (0..50).map(|i| l.send(f64::from(i), i)).collect::<Vec<_>>()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
        let l: DelayLine<u8> = DelayLine::new(LinkDelay {
            delay_s: f64::NAN,
            jitter_s: -1.0,
            seed: 1,
        });
        assert_eq!(l.params(), LinkDelay::default());
    }
}
