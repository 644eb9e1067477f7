//! Link health: counters, frame rate and up/down, as a sans-IO tracker plus a `Copy` snapshot.
//!
//! ```text
//!  up  ⇔  connected  ∧  a valid frame arrived within `silence_timeout`
//! ```
//!
//! The tracker takes `now` as an argument; the adapters feed it from their
//! I/O threads and the handles hand out [`LinkHealth`] snapshots.

use std::time::{Duration, Instant};

/// Window over which frames per second are counted.
const RATE_WINDOW: Duration = Duration::from_millis(500);

/// A snapshot of one link's health.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LinkHealth {
    /// Valid traffic within the silence timeout (and the port/socket is open).
    pub up: bool,
    /// The port is open (serial) or the socket is bound (UDP); handshake done where there is one.
    pub connected: bool,
    /// Valid frames accepted.
    pub frames: u64,
    /// Valid frames per second over the last window.
    pub frames_per_s: f64,
    /// Frames dropped for a bad CRC.
    pub crc_errors: u64,
    /// Frames dropped for bad framing, truncation or excess length.
    pub framing_errors: u64,
    /// Frames dropped for an unknown type, a wrong length or an out-of-range value.
    pub malformed: u64,
    /// Packets dropped as foreign: wrong magic, wrong version, or an unexpected sender.
    pub foreign: u64,
    /// Frames dropped as duplicated or reordered (sequence number not newer).
    pub stale: u64,
    /// Datagrams whose authentication tag does not verify (forged, corrupted, another key).
    pub forged: u64,
    /// Authentic datagrams seen before (this session's, or an earlier session's): replays.
    pub replayed: u64,
    /// Datagrams of no session admitted by the handshake, or unsigned (protocol version 1).
    pub unauthenticated: u64,
    /// Authentic datagrams carrying values no real sensor reports.
    pub implausible: u64,
    /// Messages beyond a topic's rate limit (a flood).
    pub flooded: u64,
    /// Samples whose own timestamp does not advance past the last accepted one (the arm).
    pub clock: u64,
    /// Frames the peer sent that never arrived (gaps in the sequence numbers).
    pub lost: u64,
    /// Time since the last valid frame, `None` before the first.
    pub last_frame_age: Option<Duration>,
    /// Times the link was re-established after being lost.
    pub reconnects: u64,
    /// Frames sent to the peer.
    pub sent: u64,
    /// Sends that failed.
    pub send_errors: u64,
    /// The peer answered the handshake with another protocol version.
    pub version_mismatch: bool,
    /// The peer's clock has stopped advancing: its samples are being refused (the arm).
    pub clock_stalled: bool,
    /// The network's round trip, where the link measures one (the vehicle link).
    pub rtt: Option<Duration>,
}

impl LinkHealth {
    /// All frames dropped for any reason (the dashboard's `dropped`).
    pub fn dropped(&self) -> u64 {
        self.crc_errors
            + self.framing_errors
            + self.malformed
            + self.foreign
            + self.stale
            + self.forged
            + self.replayed
            + self.unauthenticated
            + self.implausible
            + self.flooded
            + self.clock
    }
}

/// Sans-IO tracker behind [`LinkHealth`].
#[derive(Clone, Debug)]
pub struct HealthTracker {
    silence_timeout: Duration,
    counters: LinkHealth,
    last_frame: Option<Instant>,
    window_start: Option<Instant>,
    window_frames: u64,
    ever_up: bool,
    was_up: bool,
}

impl HealthTracker {
    /// A tracker that calls the link down after `silence_timeout` without valid frames.
    pub fn new(silence_timeout: Duration) -> Self {
        Self {
            silence_timeout,
            counters: LinkHealth::default(),
            last_frame: None,
            window_start: None,
            window_frames: 0,
            ever_up: false,
            was_up: false,
        }
    }

    /// The counters, for the adapter to bump the drop reasons directly.
    pub fn counters_mut(&mut self) -> &mut LinkHealth {
        &mut self.counters
    }

    /// The port opened / socket bound (and the handshake, if any, completed).
    pub fn set_connected(&mut self, connected: bool) {
        self.counters.connected = connected;
        if !connected {
            self.last_frame = None;
        }
    }

    /// A valid frame was accepted at `now`.
    pub fn on_frame(&mut self, now: Instant) {
        // A silence nobody looked at is still a silence: a frame after it is a reconnect.
        self.update_up(now);
        self.counters.frames += 1;
        self.last_frame = Some(now);
        let start = *self.window_start.get_or_insert(now);
        self.window_frames += 1;
        let elapsed = now.saturating_duration_since(start);
        if elapsed >= RATE_WINDOW {
            self.counters.frames_per_s = self.window_frames as f64 / elapsed.as_secs_f64();
            self.window_start = Some(now);
            self.window_frames = 0;
        }
        self.update_up(now);
    }

    /// Whether the link is up at `now`.
    pub fn is_up(&self, now: Instant) -> bool {
        self.counters.connected
            && self
                .last_frame
                .is_some_and(|t| now.saturating_duration_since(t) <= self.silence_timeout)
    }

    fn update_up(&mut self, now: Instant) {
        let up = self.is_up(now);
        if up && !self.was_up {
            if self.ever_up {
                self.counters.reconnects += 1;
            }
            self.ever_up = true;
        }
        self.was_up = up;
    }

    /// The snapshot at `now`.
    pub fn snapshot(&mut self, now: Instant) -> LinkHealth {
        self.update_up(now);
        let mut h = self.counters;
        h.up = self.was_up;
        h.last_frame_age = self.last_frame.map(|t| now.saturating_duration_since(t));
        // A rate from a window that ended long ago is not the current rate.
        if self
            .window_start
            .is_none_or(|s| now.saturating_duration_since(s) > 2 * RATE_WINDOW)
        {
            h.frames_per_s = 0.0;
        }
        h
    }
}

/// A value from the far end with the time it arrived.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Received<T> {
    /// The decoded value.
    pub value: T,
    /// When the I/O thread decoded it.
    pub at: Instant,
    /// How old it was when `latest()` was called.
    pub age: Duration,
}

/// Sequence-number filter: accepts only newer numbers, counts gaps, stale and duplicate ones.
///
/// `N` bits of sequence space are compared with wrapping arithmetic: a number
/// up to half the space ahead is newer, anything else is stale.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SeqFilter {
    last: Option<u32>,
}

/// What [`SeqFilter::check`] decided.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SeqVerdict {
    /// Newer: accept; `lost` frames were skipped.
    Accept {
        /// Numbers skipped since the last accepted one.
        lost: u32,
    },
    /// Duplicate or older: drop.
    Stale,
}

impl SeqFilter {
    /// Forget the history (new session).
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// Check a 32-bit sequence number.
    pub fn check(&mut self, seq: u32) -> SeqVerdict {
        self.check_bits(seq, 32)
    }

    /// Check a sequence number of `bits` bits (16 for the arm, 32 for the vehicle).
    pub fn check_bits(&mut self, seq: u32, bits: u32) -> SeqVerdict {
        let mask = if bits >= 32 {
            u32::MAX
        } else {
            (1 << bits) - 1
        };
        let half = (mask >> 1) + 1;
        let seq = seq & mask;
        match self.last {
            None => {
                self.last = Some(seq);
                SeqVerdict::Accept { lost: 0 }
            }
            Some(prev) => {
                let ahead = seq.wrapping_sub(prev) & mask;
                if ahead == 0 || ahead >= half {
                    SeqVerdict::Stale
                } else {
                    self.last = Some(seq);
                    SeqVerdict::Accept { lost: ahead - 1 }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn up_down_and_reconnects() {
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let mut h = HealthTracker::new(ms(100));
        assert!(!h.snapshot(t0).up);
        h.set_connected(true);
        assert!(!h.snapshot(t0).up, "connected but silent is not up");
        h.on_frame(t0);
        assert!(h.snapshot(t0 + ms(100)).up);
        let s = h.snapshot(t0 + ms(101));
        assert!(!s.up);
        assert_eq!(s.last_frame_age, Some(ms(101)));
        h.on_frame(t0 + ms(200));
        let s = h.snapshot(t0 + ms(200));
        assert!(s.up);
        assert_eq!(s.reconnects, 1);
        h.set_connected(false);
        assert!(!h.snapshot(t0 + ms(201)).up);
    }

    #[test]
    fn frame_rate() {
        let t0 = Instant::now();
        let mut h = HealthTracker::new(Duration::from_millis(100));
        h.set_connected(true);
        for k in 0..=1000u64 {
            h.on_frame(t0 + Duration::from_millis(k));
        }
        let s = h.snapshot(t0 + Duration::from_millis(1000));
        assert!((s.frames_per_s - 1000.0).abs() < 5.0, "{}", s.frames_per_s);
        assert_eq!(h.snapshot(t0 + Duration::from_secs(5)).frames_per_s, 0.0);
    }

    #[test]
    fn seq_filter() {
        let mut f = SeqFilter::default();
        assert_eq!(f.check_bits(65534, 16), SeqVerdict::Accept { lost: 0 });
        assert_eq!(f.check_bits(65535, 16), SeqVerdict::Accept { lost: 0 });
        assert_eq!(f.check_bits(2, 16), SeqVerdict::Accept { lost: 2 }); // wrapped, 0 and 1 lost
        assert_eq!(f.check_bits(2, 16), SeqVerdict::Stale); // duplicate
        assert_eq!(f.check_bits(1, 16), SeqVerdict::Stale); // reordered
        assert_eq!(f.check(10), SeqVerdict::Accept { lost: 7 });
        assert_eq!(f.check(u32::MAX), SeqVerdict::Stale);
    }
}
