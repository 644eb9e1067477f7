//! Who may write a topic the gateway reads, and how fast: the one-writer
//! rule, the per-writer rate limits and the intruder they report. The
//! session keeps one gate per topic it reads; the camera keeps its own.

use control_core::{VehicleIntrusion, VehicleTopic, WriterGuid};
use std::time::{Duration, Instant};

/// Why a message was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Refusal {
    /// Sizes or increments that do not add up.
    Malformed,
    /// NaN or beyond what a sensor reports.
    Implausible,
    /// Another frame than configured.
    Foreign,
    /// Beyond the topic's rate.
    Flooded,
}

/// A token bucket: `max_hz` sustained, 100 ms worth of burst.
#[derive(Clone, Copy, Debug)]
struct RateLimit {
    max_hz: f64,
    tokens: f64,
    at: Option<Instant>,
}

impl RateLimit {
    fn new(max_hz: f64) -> Self {
        let max_hz = max_hz.max(1.0);
        Self {
            max_hz,
            tokens: Self::burst(max_hz),
            at: None,
        }
    }
    fn burst(max_hz: f64) -> f64 {
        (max_hz * 0.1).max(2.0)
    }
    fn admit(&mut self, now: Instant) -> bool {
        if let Some(at) = self.at {
            let dt = now.saturating_duration_since(at).as_secs_f64();
            self.tokens = (self.tokens + dt * self.max_hz).min(Self::burst(self.max_hz));
        }
        self.at = Some(now);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// An intruder is reported this long after its last sample or sighting.
pub const INTRUDER_HOLD: Duration = Duration::from_secs(2);
/// Most writers a shared topic keeps rate limits for.
const MAX_SHARED_WRITERS: usize = 8;
/// Who may write a topic the gateway reads: one writer (pinned to the car's
/// participant when configured, else the first heard), rate-limited; a
/// sample from anyone else while it is live is refused and makes an
/// intruder. A writer silent for `takeover_after` may be replaced (a
/// restarted car node has a new GUID). On a shared topic every writer is
/// accepted with a limit of its own.
#[derive(Clone, Debug)]
pub(crate) struct WriterGate {
    topic: VehicleTopic,
    max_hz: f64,
    accepted: Option<(WriterGuid, Instant)>,
    rate: RateLimit,
    intruder: Option<(WriterGuid, Instant)>,
    shared: Option<Vec<(WriterGuid, RateLimit)>>,
}

impl WriterGate {
    pub(crate) fn new(topic: VehicleTopic, max_hz: f64, shared: bool) -> Self {
        Self {
            topic,
            max_hz,
            accepted: None,
            rate: RateLimit::new(max_hz),
            intruder: None,
            shared: shared.then(Vec::new),
        }
    }

    pub(crate) fn admit(
        &mut self,
        now: Instant,
        writer: WriterGuid,
        pin: Option<[u8; 12]>,
        takeover_after: Duration,
    ) -> Result<(), Refusal> {
        if pin.is_some_and(|p| writer.0[..12] != p) {
            self.intruder = Some((writer, now));
            return Err(Refusal::Foreign);
        }
        if let Some(writers) = &mut self.shared {
            // Whose samples came last (unused on a shared topic but to say so).
            self.accepted = Some((writer, now));
            let i = match writers.iter().position(|(w, _)| *w == writer) {
                Some(i) => i,
                None if writers.len() < MAX_SHARED_WRITERS => {
                    writers.push((writer, RateLimit::new(self.max_hz)));
                    writers.len() - 1
                }
                None => return Err(Refusal::Flooded),
            };
            return if writers[i].1.admit(now) {
                Ok(())
            } else {
                Err(Refusal::Flooded)
            };
        }
        match self.accepted {
            Some((w, _)) if w == writer => {}
            Some((w, last)) if now.saturating_duration_since(last) < takeover_after => {
                let _ = w;
                self.intruder = Some((writer, now));
                return Err(Refusal::Foreign);
            }
            previous => {
                if let Some((old, _)) = previous {
                    tracing::warn!(topic = %self.topic, %old, new = %writer, "the car's writer changed (the old one fell silent)");
                } else {
                    tracing::info!(topic = %self.topic, %writer, "accepted the car's writer");
                }
                self.rate = RateLimit::new(self.max_hz);
            }
        }
        self.accepted = Some((writer, now));
        if self.rate.admit(now) {
            Ok(())
        } else {
            Err(Refusal::Flooded)
        }
    }

    /// [`Self::admit`] as a yes or no (the camera's gate, with the `ros2` feature).
    #[cfg_attr(not(feature = "ros2"), allow(dead_code))]
    pub(crate) fn admits(
        &mut self,
        now: Instant,
        writer: WriterGuid,
        pin: Option<[u8; 12]>,
        takeover_after: Duration,
    ) -> bool {
        self.admit(now, writer, pin, takeover_after).is_ok()
    }

    /// The writer accepted last.
    #[cfg_attr(not(feature = "ros2"), allow(dead_code))]
    pub(crate) fn accepted(&self) -> Option<WriterGuid> {
        self.accepted.map(|(w, _)| w)
    }

    pub(crate) fn intrusion(&self, now: Instant) -> Option<VehicleIntrusion> {
        self.intruder
            .filter(|(_, at)| now.saturating_duration_since(*at) < INTRUDER_HOLD)
            .map(|(writer, _)| VehicleIntrusion {
                topic: self.topic,
                writer,
            })
    }
}
