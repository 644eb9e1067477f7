//! The gateway's side of the arm protocol as a sans-IO state machine: bytes in, frames out, time as an argument.
//!
//! ```text
//!            port_opened(now)                 HelloAck, our version
//!  Closed ──────────────────► Greeting ─────────────────────────────► Up
//!    ▲                       Hello every          │   ▲                │ Sample: seq filter (16 bit),
//!    │ port_closed()         hello_interval       │   │ HelloAck       │ gaps → lost, old → stale,
//!    └────────────────────── (any state) ◄────────┘   └────────────────┤ time_us not past the last
//!                                        other version: stay Greeting  │ accepted one → clock (refused;
//!                                                                      │ 3 in a row: clock stalled),
//!                                                                      │ joints decoded → latest
//!                                                                      │ set_command → one Command
//!                                                                      │ no Sample for silence_timeout:
//!                                                                      ▼ down, Hello again
//!  close(now): one disabling Command; done when a Sample echoes its seq, or after LAST_WORDS_TIMEOUT
//!
//!  handle_input(now, &[u8])    ◄── what the port read
//!  poll_transmit(now, &mut buf) ──► one frame to write (Hello, last words, or the pending command)
//!  poll_timeout(now)           ──► when to call poll_transmit again without new input
//! ```
//!
//! Nothing here reads a clock or touches a port; [`super::link`] is the
//! serial adapter, and the tests drive it against the emulated firmware in
//! virtual time. A command is written at most once: a newer
//! [`ArmSession::set_command`] replaces an unsent one, and nothing is ever
//! repeated, so a stalled control loop lets the firmware's watchdog zero the
//! motors.
//!
//! # Example
//!
//! The handshake and the first sample, the firmware's frames made by hand:
//!
//! ```
//! use drivers::arm::session::{ArmSession, ArmSessionConfig};
//! use drivers::arm::{HelloAck, Message, PROTOCOL_VERSION, Sample, encode};
//! use drivers::session::Session;
//! use std::time::{Duration, Instant};
//!
//! let t0 = Instant::now();
//! let mut arm = ArmSession::new(ArmSessionConfig::default());
//! arm.port_opened(t0);
//! let mut frame = Vec::new();
//! assert!(arm.poll_transmit(t0, &mut frame).is_some(), "Hello at once");
//! arm.on_write(true);
//!
//! let mut from_firmware = Vec::new();
//! let ack = HelloAck { version: PROTOCOL_VERSION, firmware: 2, rate_hz: 1000, watchdog_ms: 50 };
//! encode(&Message::HelloAck(ack), &mut from_firmware);
//! let sample = Sample { seq: 1, time_us: 1000, counts: [0; 3], grip: 800, status: 0, cmd_seq: 0 };
//! encode(&Message::Sample(sample), &mut from_firmware);
//! let t1 = t0 + Duration::from_millis(1);
//! arm.handle_input(t1, &from_firmware);
//! assert!(arm.health(t1).up);
//! assert_eq!(arm.latest(t1).map(|r| r.value.sample.seq), Some(1));
//!
//! // A command is written once, at the next poll.
//! arm.set_command(t1, [0.1, 0.0, 0.0], true);
//! assert_eq!(arm.poll_timeout(t1), Some(t1));
//! assert!(arm.poll_transmit(t1, &mut frame).is_some());
//! assert!(arm.poll_transmit(t1, &mut frame).is_none());
//! ```

use super::joints::{JointConfig, JointDecoder, JointState};
use super::{Command, Decoder, DecoderStats, Hello, HelloAck, Message, PROTOCOL_VERSION, Sample};
use crate::health::{HealthTracker, LinkHealth, Received, SeqFilter, SeqVerdict};
use crate::session::Session;
use std::time::{Duration, Instant};

/// How long [`ArmSession::close`] waits for the firmware to echo the disabling command.
pub const LAST_WORDS_TIMEOUT: Duration = Duration::from_millis(50);

/// Samples refused in a row for their time (`time_us` not past the last
/// accepted one) that make the arm's clock *stalled*.
///
/// A firmware ticking on absolute 1 ms deadlines never repeats a time, so
/// one refusal is already a fault of its clock; it only costs the loop one
/// sample (the last good one stays the latest). Three (3 ms at 1 kHz) bound
/// how long the loop runs on an ageing reading before it is told, well inside
/// the 50 ms after which the link would be down anyway.
pub const CLOCK_STALL_SAMPLES: u32 = 3;

/// Time added to the gateway's own receive interval when bounding a joint's
/// step between two accepted samples (see [`ArmReading::step_rate`]).
///
/// Samples that crossed the line in one burst arrive together (receive
/// interval ≈ 0) though each was taken a period after the one before; what
/// a burst can hide is the samples lost inside it. Ten periods at 1 kHz:
/// at the fastest plausible joint speed (50 rad/s) a step of 0.5 rad, which a
/// real arm reaches only if ten samples in a row are lost while it turns at
/// its motors' no-load speed, and a hand (≈ 15 rad/s) never.
pub const STEP_SLACK: Duration = Duration::from_millis(10);

/// How long a joint's step rate is held in the readings that follow it, so
/// the 1 kHz loop, which reads only the newest reading, cannot miss it.
pub const STEP_HOLD: Duration = Duration::from_millis(20);

/// The session's timing and decoding parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmSessionConfig {
    /// No valid sample for this long: link down (and Hello again).
    pub silence_timeout: Duration,
    /// Wait between Hello frames while the link is down.
    pub hello_interval: Duration,
    /// Counts → joint angles, grip thresholds.
    pub joints: JointConfig,
}

impl Default for ArmSessionConfig {
    /// 50 ms silence timeout, Hello every 100 ms, the default joints.
    fn default() -> Self {
        Self {
            silence_timeout: Duration::from_millis(50),
            hello_interval: Duration::from_millis(100),
            joints: JointConfig::default(),
        }
    }
}

/// The newest sample, raw and decoded.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmReading {
    /// The frame as the firmware sent it.
    pub sample: Sample,
    /// Joint angles, rates and grip decoded from it (and its predecessors).
    pub joints: JointState,
    /// The slowest speed of each joint, rad/s, that can explain its step from
    /// the previous accepted sample, by the gateway's own clock:
    ///
    /// ```text
    ///  step_rate_i = |q_i[k] − q_i[k−1]| / (t_rx[k] − t_rx[k−1] + STEP_SLACK)
    /// ```
    ///
    /// held for [`STEP_HOLD`] (the largest since then is reported). Unlike
    /// `joints.qd` it does not read the firmware's `time_us`, so no clock the
    /// firmware reports (stalled, stepped back, leaping ahead) can shrink it;
    /// over the arm's fastest joint speed the reading is a jump no arm makes.
    /// Zero for the first sample of a session.
    pub step_rate: [f64; 3],
}

/// Where [`ArmSession::close`] has got to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CloseStatus {
    /// `close` has not been called.
    Open,
    /// The disabling command is queued or written, its echo not yet seen.
    Pending,
    /// The firmware echoed the disabling command: the motors are off.
    Echoed,
    /// No echo within [`LAST_WORDS_TIMEOUT`] (the firmware's watchdog will zero the motors).
    TimedOut,
    /// There was no session to close (no port, or no handshake): nothing was sent.
    NothingToSay,
}

impl CloseStatus {
    /// Whether the adapter may close the port now.
    pub fn is_done(self) -> bool {
        matches!(self, Self::Echoed | Self::TimedOut | Self::NothingToSay)
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Wanted {
    duty: [f64; 3],
    enable: bool,
    at: Instant,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Closing {
    Open,
    /// Last words queued at `since` (`seq` None) or written (`seq` Some), until `deadline`.
    Pending {
        seq: Option<u16>,
        since: Instant,
        deadline: Instant,
    },
    Done(CloseStatus),
}

/// Does the firmware's clock advance? `time_us` wraps (every ~71.6 min), so
/// it is compared like a sequence number: up to half the `u32` space ahead
/// of the last accepted time is newer; the same time, or anything else, is not.
#[derive(Clone, Copy, Debug, Default)]
struct ClockCheck {
    /// `time_us` of this session's last accepted sample.
    last: Option<u32>,
    /// Samples refused in a row.
    run: u32,
    /// The last refusal of a run of at least [`CLOCK_STALL_SAMPLES`].
    stalled_at: Option<Instant>,
}

impl ClockCheck {
    /// Whether a sample stamped `t`, received at `now`, may be accepted; a refusal is remembered.
    fn admit(&mut self, now: Instant, t: u32) -> bool {
        let Some(prev) = self.last else {
            // First of a session: nothing to compare with. A stall seen before
            // the handshake is not cleared by it, only by a time that advances.
            self.last = Some(t);
            return true;
        };
        let ahead = t.wrapping_sub(prev);
        if ahead != 0 && ahead < 1 << 31 {
            self.last = Some(t);
            self.run = 0;
            self.stalled_at = None;
            true
        } else {
            self.run = self.run.saturating_add(1);
            if self.run >= CLOCK_STALL_SAMPLES {
                self.stalled_at = Some(now);
            }
            false
        }
    }

    /// Stalled: a run of refusals, the last of them within `within` of `now`
    /// (once samples stop coming at all, that is the link's silence instead).
    fn stalled(&self, now: Instant, within: Duration) -> bool {
        self.stalled_at
            .is_some_and(|t| now.saturating_duration_since(t) <= within)
    }
}

/// The joints' step between accepted samples over the gateway's receive
/// clock, peak-held per joint (see [`ArmReading::step_rate`]).
#[derive(Clone, Copy, Debug, Default)]
struct StepCheck {
    prev: Option<(Instant, [f64; 3])>,
    held: [(f64, Option<Instant>); 3],
}

impl StepCheck {
    fn update(&mut self, now: Instant, q: [f64; 3]) -> [f64; 3] {
        if let Some((t, q_prev)) = self.prev {
            let span = (now.saturating_duration_since(t) + STEP_SLACK).as_secs_f64();
            for ((held, at), (q, q_prev)) in self.held.iter_mut().zip(q.iter().zip(q_prev)) {
                let rate = (q - q_prev).abs() / span;
                let expired = at.is_none_or(|at| now.saturating_duration_since(at) >= STEP_HOLD);
                // A NaN (a non-finite angle) replaces what was held: it is no lower bound.
                if expired || rate > *held || rate.is_nan() {
                    *held = rate;
                    *at = Some(now);
                }
            }
        }
        self.prev = Some((now, q));
        self.held.map(|(rate, _)| rate)
    }
}

/// The gateway's arm session: handshake, sequence filter, clock check, joint decoding, Hello retries, commands, last words.
#[derive(Clone, Debug)]
pub struct ArmSession {
    config: ArmSessionConfig,
    decoder: Decoder,
    seen: DecoderStats,
    joints: JointDecoder,
    rx_seq: SeqFilter,
    clock: ClockCheck,
    steps: StepCheck,
    tracker: HealthTracker,
    latest: Option<(ArmReading, Instant)>,
    firmware: Option<HelloAck>,
    /// A port is open.
    open: bool,
    /// The HelloAck of the current session matched our version.
    session_ok: bool,
    tx_seq: u16,
    next_hello: Option<Instant>,
    pending: Option<Wanted>,
    closing: Closing,
}

impl ArmSession {
    /// A session with no port open.
    pub fn new(config: ArmSessionConfig) -> Self {
        Self {
            config,
            decoder: Decoder::new(),
            seen: DecoderStats::default(),
            joints: JointDecoder::new(config.joints),
            rx_seq: SeqFilter::default(),
            clock: ClockCheck::default(),
            steps: StepCheck::default(),
            tracker: HealthTracker::new(config.silence_timeout),
            latest: None,
            firmware: None,
            open: false,
            session_ok: false,
            tx_seq: 0,
            next_hello: None,
            pending: None,
            closing: Closing::Open,
        }
    }

    /// A port opened at `now`: say Hello at once; any command queued before is stale.
    pub fn port_opened(&mut self, now: Instant) {
        self.open = true;
        self.session_ok = false;
        self.tracker.set_connected(false);
        self.decoder.reset();
        // Another port may be another device: nothing of the old clock holds.
        self.clock = ClockCheck::default();
        self.pending = None;
        self.next_hello = Some(now);
    }

    /// The port closed (or failed): down until the next `port_opened` and handshake.
    pub fn port_closed(&mut self) {
        self.open = false;
        self.session_ok = false;
        self.tracker.set_connected(false);
        self.clock = ClockCheck::default();
        self.pending = None;
        self.next_hello = None;
        if let Closing::Pending { .. } = self.closing {
            // The port went away mid-goodbye: the watchdog has the last word.
            self.closing = Closing::Done(CloseStatus::TimedOut);
        }
    }

    fn handle_message(&mut self, now: Instant, m: Message) {
        match m {
            Message::HelloAck(ack) if self.open => {
                self.firmware = Some(ack);
                let ok = ack.version == PROTOCOL_VERSION;
                self.tracker.counters_mut().version_mismatch = !ok;
                self.session_ok = ok;
                self.tracker.set_connected(ok);
                self.rx_seq.reset();
                self.joints.reset();
                self.clock.last = None;
                self.steps = StepCheck::default();
            }
            Message::Sample(s) if self.session_ok => {
                match self.rx_seq.check_bits(u32::from(s.seq), 16) {
                    SeqVerdict::Accept { lost } => {
                        self.tracker.counters_mut().lost += u64::from(lost);
                        if !self.clock.admit(now, s.time_us) {
                            // Its time says nothing of when it was taken, so no rate
                            // can come of it: the last good sample stays the latest.
                            self.tracker.counters_mut().clock += 1;
                            return;
                        }
                        let joints = self.joints.update(&s);
                        let step_rate = self.steps.update(now, joints.q);
                        self.latest = Some((
                            ArmReading {
                                sample: s,
                                joints,
                                step_rate,
                            },
                            now,
                        ));
                        self.tracker.on_frame(now);
                        if let Closing::Pending { seq: Some(q), .. } = self.closing
                            && s.cmd_seq == q
                        {
                            self.closing = Closing::Done(CloseStatus::Echoed);
                        }
                    }
                    SeqVerdict::Stale => self.tracker.counters_mut().stale += 1,
                }
            }
            // Samples before the handshake, or frames meant for the firmware.
            _ => self.tracker.counters_mut().foreign += 1,
        }
    }

    /// Queue duties (−1…1, clamped; NaN → 0) for the next transmit; replaces an unsent one.
    pub fn set_command(&mut self, now: Instant, duty: [f64; 3], enable: bool) {
        if self.closing == Closing::Open {
            self.pending = Some(Wanted {
                duty,
                enable,
                at: now,
            });
        }
    }

    fn next_seq(&mut self) -> u16 {
        self.tx_seq = self.tx_seq.wrapping_add(1);
        self.tx_seq
    }

    /// The adapter wrote (`ok`) or failed to write the frame `poll_transmit` gave it.
    pub fn on_write(&mut self, ok: bool) {
        let c = self.tracker.counters_mut();
        if ok {
            c.sent += 1;
        } else {
            c.send_errors += 1;
        }
    }

    fn up_until(&self) -> Option<Instant> {
        if !self.session_ok {
            return None;
        }
        self.latest.map(|(_, t)| t + self.config.silence_timeout)
    }

    fn is_up(&self, now: Instant) -> bool {
        self.tracker.is_up(now)
    }

    /// Where closing has got to at `now`.
    pub fn close_status(&mut self, now: Instant) -> CloseStatus {
        match self.closing {
            Closing::Open => CloseStatus::Open,
            Closing::Pending { deadline, .. } if now >= deadline => {
                self.closing = Closing::Done(CloseStatus::TimedOut);
                CloseStatus::TimedOut
            }
            Closing::Pending { .. } => CloseStatus::Pending,
            Closing::Done(s) => s,
        }
    }

    /// The newest accepted sample and its age at `now` (`None` before the first).
    pub fn latest(&self, now: Instant) -> Option<Received<ArmReading>> {
        self.latest.map(|(value, at)| Received {
            value,
            at,
            age: now.saturating_duration_since(at),
        })
    }

    /// Health snapshot at `now`.
    pub fn health(&mut self, now: Instant) -> LinkHealth {
        let mut h = self.tracker.snapshot(now);
        h.clock_stalled = self.clock.stalled(now, self.config.silence_timeout);
        h
    }

    /// What the firmware said in its last HelloAck.
    pub fn firmware(&self) -> Option<HelloAck> {
        self.firmware
    }
}

impl Session for ArmSession {
    type Instant = Instant;
    /// Bytes read from the port.
    type Input<'a> = &'a [u8];
    type Event = ();
    type Buf = Vec<u8>;
    type Transmit = ();

    /// Feed bytes read from the port at `now` (any chunking; partial frames are kept).
    fn handle_input(&mut self, now: Instant, bytes: &[u8]) {
        for &b in bytes {
            if let Some(Ok(m)) = self.decoder.push(b) {
                self.handle_message(now, m);
            }
        }
        let stats = self.decoder.stats();
        let c = self.tracker.counters_mut();
        c.crc_errors += stats.crc_errors - self.seen.crc_errors;
        c.framing_errors += stats.framing_errors - self.seen.framing_errors;
        c.malformed += stats.malformed - self.seen.malformed;
        self.seen = stats;
    }

    /// The last words' deadline: past it, closing is done without their echo.
    fn handle_timeout(&mut self, now: Instant) {
        self.close_status(now);
    }

    /// Put the next frame to write into `buf` (cleared first); `None` when there is none now.
    ///
    /// Call until `None`, reporting each write with [`ArmSession::on_write`].
    fn poll_transmit(&mut self, now: Instant, buf: &mut Vec<u8>) -> Option<()> {
        buf.clear();
        if !self.open {
            return None;
        }
        match self.closing {
            Closing::Open => {}
            Closing::Pending {
                seq: None,
                since,
                deadline,
            } => {
                // Last words: motors off now, rather than after the watchdog.
                let seq = self.next_seq();
                super::encode(
                    &Message::Command(Command::from_duty(seq, [0.0; 3], false)),
                    buf,
                );
                self.closing = Closing::Pending {
                    seq: Some(seq),
                    since,
                    deadline,
                };
                return Some(());
            }
            Closing::Pending { .. } | Closing::Done(_) => return None,
        }
        if !self.is_up(now) && self.next_hello.is_some_and(|t| now >= t) {
            self.next_hello = Some(now + self.config.hello_interval);
            super::encode(
                &Message::Hello(Hello {
                    version: PROTOCOL_VERSION,
                }),
                buf,
            );
            return Some(());
        }
        let w = self.pending.take()?;
        if !self.session_ok {
            // No session yet: a command would be ignored, and is stale by the time there is one.
            return None;
        }
        let seq = self.next_seq();
        super::encode(
            &Message::Command(Command::from_duty(seq, w.duty, w.enable)),
            buf,
        );
        Some(())
    }

    /// When `poll_transmit` or `close_status` next has something new without new input; `None`: wait for input.
    fn poll_timeout(&self, _now: Instant) -> Option<Instant> {
        if !self.open {
            return None;
        }
        match self.closing {
            Closing::Pending {
                seq: None, since, ..
            } => return Some(since),
            Closing::Pending { deadline, .. } => return Some(deadline),
            Closing::Done(_) => return None,
            Closing::Open => {}
        }
        if let Some(w) = self.pending
            && self.session_ok
        {
            return Some(w.at);
        }
        // The next Hello is due when it is scheduled and the link is (or will be) down.
        let hello = self.next_hello?;
        match self.up_until() {
            Some(t) => Some(hello.max(t + Duration::from_nanos(1))),
            None => Some(hello),
        }
    }

    /// Start closing at `now`: queue the disabling last-words command (if there is a session to tell).
    fn close(&mut self, now: Instant) {
        if self.closing != Closing::Open {
            return;
        }
        self.pending = None;
        self.closing = if self.open && self.session_ok {
            Closing::Pending {
                seq: None,
                since: now,
                deadline: now + LAST_WORDS_TIMEOUT,
            }
        } else {
            Closing::Done(CloseStatus::NothingToSay)
        };
    }

    /// Whether closing is done: echoed, timed out (as of the last
    /// `handle_timeout` or `close_status`), or with nothing to say.
    fn is_closed(&self) -> bool {
        matches!(self.closing, Closing::Done(_))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::arm::{STATUS_ENABLED, encode};

    const MS: Duration = Duration::from_millis(1);

    fn frames(buf: &[u8]) -> Vec<Message> {
        let mut d = Decoder::new();
        let mut v = Vec::new();
        d.decode(buf, |m| v.push(m));
        v
    }

    fn transmit(s: &mut ArmSession, now: Instant) -> Vec<Message> {
        let mut all = Vec::new();
        let mut buf = Vec::new();
        while s.poll_transmit(now, &mut buf).is_some() {
            s.on_write(true);
            all.extend(frames(&buf));
        }
        all
    }

    fn wire(m: Message) -> Vec<u8> {
        let mut v = Vec::new();
        encode(&m, &mut v);
        v
    }

    fn ack(version: u8) -> Vec<u8> {
        wire(Message::HelloAck(HelloAck {
            version,
            firmware: 1,
            rate_hz: 1000,
            watchdog_ms: 50,
        }))
    }

    fn sample(seq: u16, cmd_seq: u16) -> Vec<u8> {
        wire(Message::Sample(Sample {
            seq,
            time_us: u32::from(seq) * 1000,
            counts: [0; 3],
            grip: 800,
            status: STATUS_ENABLED,
            cmd_seq,
        }))
    }

    fn sample_at(seq: u16, time_us: u32, counts: [i32; 3]) -> Vec<u8> {
        wire(Message::Sample(Sample {
            seq,
            time_us,
            counts,
            grip: 800,
            status: STATUS_ENABLED,
            cmd_seq: 0,
        }))
    }

    /// Encoder counts of joint 2 (gear 11.2) for `rad`.
    fn counts_of(rad: f64) -> i32 {
        (rad * 4096.0 * 11.2 / std::f64::consts::TAU).round() as i32
    }

    fn up(t0: Instant) -> ArmSession {
        let mut s = ArmSession::new(ArmSessionConfig::default());
        s.port_opened(t0);
        assert_eq!(transmit(&mut s, t0).len(), 1);
        s.handle_input(t0, &ack(PROTOCOL_VERSION));
        s.handle_input(t0, &sample(1, 0));
        assert!(s.health(t0).up);
        s
    }

    #[test]
    fn hello_at_open_then_every_interval_while_down() {
        let t0 = Instant::now();
        let mut s = ArmSession::new(ArmSessionConfig::default());
        assert_eq!(s.poll_timeout(t0), None, "no port, nothing to do");
        s.port_opened(t0);
        assert_eq!(s.poll_timeout(t0), Some(t0));
        assert_eq!(
            transmit(&mut s, t0),
            [Message::Hello(Hello {
                version: PROTOCOL_VERSION
            })]
        );
        assert!(transmit(&mut s, t0 + 99 * MS).is_empty());
        assert_eq!(s.poll_timeout(t0), Some(t0 + 100 * MS));
        assert_eq!(transmit(&mut s, t0 + 100 * MS).len(), 1);
        assert_eq!(s.health(t0).sent, 2);
    }

    #[test]
    fn a_command_is_sent_once_and_only_in_a_session() {
        let t0 = Instant::now();
        let mut s = ArmSession::new(ArmSessionConfig::default());
        s.port_opened(t0);
        transmit(&mut s, t0);
        s.set_command(t0, [1.0; 3], true);
        assert!(transmit(&mut s, t0).is_empty(), "no session: dropped");
        let mut s = up(t0);
        s.set_command(t0, [0.5, 0.0, 0.0], true);
        s.set_command(t0, [0.25, 0.0, 0.0], true); // replaces the unsent one
        assert_eq!(s.poll_timeout(t0), Some(t0));
        let sent = transmit(&mut s, t0);
        let [Message::Command(c)] = sent[..] else {
            panic!("{sent:?}")
        };
        assert_eq!(c.seq, 1);
        assert!((c.duty_f64()[0] - 0.25).abs() < 1e-4 && c.enabled());
        assert!(transmit(&mut s, t0 + MS).is_empty(), "never repeated");
    }

    #[test]
    fn silence_means_down_and_hello_again() {
        let t0 = Instant::now();
        let mut s = up(t0);
        assert!(
            transmit(&mut s, t0 + 50 * MS).is_empty(),
            "still up at 50 ms"
        );
        let wake = s.poll_timeout(t0).unwrap();
        assert!(wake > t0 + 50 * MS && wake <= t0 + 100 * MS, "{wake:?}");
        assert_eq!(transmit(&mut s, t0 + 100 * MS).len(), 1, "Hello");
        assert!(!s.health(t0 + 100 * MS).up);
    }

    #[test]
    fn version_mismatch_keeps_down_and_samples_are_foreign() {
        let t0 = Instant::now();
        let mut s = ArmSession::new(ArmSessionConfig::default());
        s.port_opened(t0);
        transmit(&mut s, t0);
        s.handle_input(t0, &ack(PROTOCOL_VERSION + 1));
        s.handle_input(t0, &sample(1, 0));
        let h = s.health(t0);
        assert!(h.version_mismatch && !h.up && !h.connected && h.foreign == 1);
        assert!(s.latest(t0).is_none());
        assert_eq!(s.firmware().unwrap().version, PROTOCOL_VERSION + 1);
    }

    #[test]
    fn seq_filter_counts_gaps_and_stale() {
        let t0 = Instant::now();
        let mut s = up(t0);
        s.handle_input(t0, &sample(4, 0)); // 2 and 3 lost
        s.handle_input(t0, &sample(3, 0)); // reordered
        // 5 truncated (a delimiter in the middle, as from a line glitch): costs only itself.
        s.handle_input(t0, &[&sample(5, 0)[..3], &[0], &sample(6, 0)[..]].concat());
        let h = s.health(t0);
        assert_eq!((h.frames, h.lost, h.stale), (3, 3, 1), "{h:?}");
        assert_eq!(h.framing_errors + h.crc_errors + h.malformed, 1, "{h:?}");
        assert_eq!(s.latest(t0 + MS).unwrap().value.sample.seq, 6);
        assert_eq!(s.latest(t0 + MS).unwrap().age, MS);
    }

    #[test]
    fn close_sends_last_words_and_waits_for_the_echo_or_times_out() {
        let t0 = Instant::now();
        let mut s = up(t0);
        s.set_command(t0, [1.0; 3], true);
        s.close(t0);
        assert_eq!(s.close_status(t0), CloseStatus::Pending);
        assert!(s.poll_timeout(t0).unwrap() <= t0);
        let sent = transmit(&mut s, t0);
        let [Message::Command(c)] = sent[..] else {
            panic!("{sent:?}")
        };
        assert!(
            !c.enabled() && c.duty == [0; 3],
            "the queued command is dropped"
        );
        s.set_command(t0, [1.0; 3], true);
        assert!(transmit(&mut s, t0).is_empty(), "nothing after last words");
        assert_eq!(s.poll_timeout(t0), Some(t0 + LAST_WORDS_TIMEOUT));
        s.handle_input(t0 + MS, &sample(2, c.seq.wrapping_sub(1)));
        assert_eq!(s.close_status(t0 + MS), CloseStatus::Pending);
        s.handle_input(t0 + MS, &sample(3, c.seq));
        assert_eq!(s.close_status(t0 + MS), CloseStatus::Echoed);

        let mut s = up(t0);
        s.close(t0);
        transmit(&mut s, t0);
        assert_eq!(s.close_status(t0 + 49 * MS), CloseStatus::Pending);
        assert_eq!(s.close_status(t0 + 50 * MS), CloseStatus::TimedOut);

        let mut s = ArmSession::new(ArmSessionConfig::default());
        s.close(t0);
        assert_eq!(s.close_status(t0), CloseStatus::NothingToSay);
    }

    #[test]
    fn reopening_drops_the_queued_command_and_greets_again() {
        let t0 = Instant::now();
        let mut s = up(t0);
        s.set_command(t0, [1.0; 3], true);
        s.port_closed();
        assert!(!s.health(t0).connected);
        s.port_opened(t0 + MS);
        assert_eq!(
            transmit(&mut s, t0 + MS),
            [Message::Hello(Hello {
                version: PROTOCOL_VERSION
            })]
        );
        s.handle_input(t0 + MS, &ack(PROTOCOL_VERSION));
        assert!(
            transmit(&mut s, t0 + MS).is_empty(),
            "the old command is stale"
        );
    }
    #[test]
    fn an_advancing_clock_is_accepted_across_the_u32_wrap() {
        let t0 = Instant::now();
        let mut s = up(t0);
        // A new session whose clock reads just before the wrap, and wraps.
        s.handle_input(t0, &ack(PROTOCOL_VERSION));
        let start = u32::MAX - 2500;
        for k in 0..6u16 {
            let t = t0 + u32::from(k + 1) * MS;
            s.handle_input(
                t,
                &sample_at(k + 1, start.wrapping_add(u32::from(k) * 1000), [0; 3]),
            );
        }
        let now = t0 + 6 * MS;
        let h = s.health(now);
        assert_eq!((h.frames, h.clock, h.dropped()), (7, 0, 0), "{h:?}");
        assert!(h.up && !h.clock_stalled, "{h:?}");
        let r = s.latest(now).unwrap().value;
        assert_eq!(r.sample.seq, 6);
        assert_eq!(r.sample.time_us, 2499, "past the wrap");
        assert_eq!(r.step_rate, [0.0; 3]);
    }

    #[test]
    fn a_repeated_time_is_refused_and_three_in_a_row_stall_the_clock() {
        let t0 = Instant::now();
        let mut s = up(t0); // sample 1 at 1000 µs
        s.handle_input(t0 + MS, &sample_at(2, 2000, [0; 3]));
        // The clock stops at 2000 µs; meanwhile joint 2 reads a 1 rad jump.
        let jumped = [0, 0, counts_of(1.0)];
        for k in 0..2u16 {
            s.handle_input(t0 + u32::from(k + 2) * MS, &sample_at(k + 3, 2000, jumped));
        }
        let h = s.health(t0 + 3 * MS);
        assert_eq!((h.frames, h.clock), (2, 2), "{h:?}");
        assert!(!h.clock_stalled, "two refusals are not yet a stall: {h:?}");
        s.handle_input(t0 + 4 * MS, &sample_at(5, 2000, jumped));
        let h = s.health(t0 + 4 * MS);
        assert!(h.clock_stalled && h.clock == 3 && h.dropped() == 3, "{h:?}");
        // Refused samples never became the latest: the reading is the last good one.
        let r = s.latest(t0 + 4 * MS).unwrap();
        assert_eq!((r.value.sample.seq, r.value.joints.q), (2, [0.0; 3]));
        assert_eq!(r.age, 3 * MS);
        assert_eq!(h.lost, 0, "refused, not lost");
        // Still stalled while refusals keep coming, for as long as they come.
        for k in 0..40u16 {
            s.handle_input(t0 + u32::from(k + 5) * MS, &sample_at(k + 6, 2000, jumped));
        }
        assert!(s.health(t0 + 44 * MS).clock_stalled);
        // The clock advances again: accepted, and the stall is over.
        s.handle_input(t0 + 45 * MS, &sample_at(46, 45_000, [0; 3]));
        let h = s.health(t0 + 45 * MS);
        assert!(!h.clock_stalled && h.up, "{h:?}");
        assert_eq!((h.frames, h.clock), (3, 43), "{h:?}");
        assert_eq!(s.latest(t0 + 45 * MS).unwrap().value.sample.seq, 46);
    }

    #[test]
    fn a_time_that_steps_back_is_refused_until_it_passes_the_last_accepted_one() {
        let t0 = Instant::now();
        let mut s = up(t0); // 1000 µs
        s.handle_input(t0 + MS, &sample_at(2, 2000, [0; 3]));
        // The clock is set back 10 ms (it wraps below zero) and runs on from there.
        let back = 2000u32.wrapping_sub(10_000);
        for k in 1..=10u16 {
            let at = back.wrapping_add(u32::from(k) * 1000);
            s.handle_input(t0 + u32::from(k + 1) * MS, &sample_at(k + 2, at, [0; 3]));
        }
        let h = s.health(t0 + 11 * MS);
        // None of the ten is past 2000 µs (the tenth equals it): all refused.
        assert_eq!((h.frames, h.clock), (2, 10), "{h:?}");
        assert!(h.clock_stalled, "{h:?}");
        assert_eq!(s.latest(t0 + 11 * MS).unwrap().value.sample.seq, 2);
        s.handle_input(t0 + 12 * MS, &sample_at(13, 3000, [0; 3]));
        let h = s.health(t0 + 12 * MS);
        assert_eq!(
            (h.frames, h.clock, h.clock_stalled),
            (3, 10, false),
            "{h:?}"
        );
    }

    #[test]
    fn a_stall_outlives_a_new_handshake_until_the_clock_is_seen_to_advance() {
        let t0 = Instant::now();
        let mut s = up(t0);
        for k in 0..3u16 {
            s.handle_input(t0 + MS, &sample_at(k + 2, 1000, [0; 3]));
        }
        assert!(s.health(t0 + MS).clock_stalled);
        // The link goes down, the gateway says Hello, the firmware answers.
        s.handle_input(t0 + 2 * MS, &ack(PROTOCOL_VERSION));
        s.handle_input(t0 + 2 * MS, &sample_at(1, 1000, [0; 3]));
        assert!(
            s.health(t0 + 2 * MS).clock_stalled,
            "a first sample proves nothing of the clock"
        );
        s.handle_input(t0 + 3 * MS, &sample_at(2, 1000, [0; 3]));
        assert_eq!(s.health(t0 + 3 * MS).clock, 4);
        s.handle_input(t0 + 4 * MS, &sample_at(3, 2000, [0; 3]));
        assert!(!s.health(t0 + 4 * MS).clock_stalled);
        // Samples that stop altogether are the link's silence, not a stall.
        for k in 0..3u16 {
            s.handle_input(t0 + 5 * MS, &sample_at(k + 4, 2000, [0; 3]));
        }
        assert!(s.health(t0 + 55 * MS).clock_stalled);
        let h = s.health(t0 + 56 * MS);
        assert!(!h.clock_stalled && !h.up, "{h:?}");
        // A new port starts clean.
        s.port_opened(t0 + 57 * MS);
        assert!(!s.health(t0 + 57 * MS).clock_stalled);
    }

    #[test]
    fn the_step_rate_reads_the_gateways_clock_whatever_time_us_says() {
        let t0 = Instant::now();
        let mut s = up(t0);
        let rate = |s: &ArmSession, at| s.latest(at).unwrap().value.step_rate;
        // Honest motion: 0.01 rad per 1 ms sample is 10 rad/s, bounded below by 0.01 / 11 ms.
        for k in 1..=5u16 {
            let at = t0 + u32::from(k) * MS;
            let q = counts_of(0.01 * f64::from(k));
            s.handle_input(at, &sample_at(k + 1, 1000 + 1000 * u32::from(k), [0, 0, q]));
        }
        let r = rate(&s, t0 + 5 * MS);
        assert!((r[2] - 0.01 / 0.011).abs() < 0.02, "{r:?}");
        // A 1 rad jump whose time_us claims a whole second went by: the firmware's
        // rate is small (1 rad/s), the step rate is not (1 rad / 11 ms).
        s.handle_input(
            t0 + 6 * MS,
            &sample_at(7, 1_006_000, [0, 0, counts_of(1.05)]),
        );
        let reading = s.latest(t0 + 6 * MS).unwrap().value;
        assert!(reading.joints.qd[2].abs() < 2.0, "{:?}", reading.joints);
        assert!(
            (reading.step_rate[2] - 1.0 / 0.011).abs() < 0.1,
            "{reading:?}"
        );
        // Held for 20 ms of receive time through samples that do not move…
        for k in 7..=25u16 {
            let at = t0 + u32::from(k) * MS;
            s.handle_input(
                at,
                &sample_at(
                    k + 1,
                    1_000_000 + 1000 * u32::from(k),
                    [0, 0, counts_of(1.05)],
                ),
            );
        }
        assert!(rate(&s, t0 + 25 * MS)[2] > 90.0);
        s.handle_input(
            t0 + 26 * MS,
            &sample_at(27, 1_026_000, [0, 0, counts_of(1.05)]),
        );
        assert_eq!(rate(&s, t0 + 26 * MS), [0.0; 3], "then it is gone");
        // Bursts: samples read together, each a period's motion, stay low.
        for k in 0..10u16 {
            let q = counts_of(1.05 + 0.02 * f64::from(k + 1));
            s.handle_input(
                t0 + 27 * MS,
                &sample_at(k + 28, 1_027_000 + 1000 * u32::from(k), [0, 0, q]),
            );
        }
        let r = rate(&s, t0 + 27 * MS);
        assert!(r[2] < 2.1 && r[2] > 1.9, "0.02 rad / 10 ms: {r:?}");
        // A new session starts with no step.
        s.handle_input(t0 + 30 * MS, &ack(PROTOCOL_VERSION));
        s.handle_input(t0 + 30 * MS, &sample_at(1, 5, [0; 3]));
        assert_eq!(rate(&s, t0 + 30 * MS), [0.0; 3]);
    }
}
