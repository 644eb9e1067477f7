//! The Teensy firmware's protocol and rules as a sans-IO state machine: time in µs as an argument, bytes in, frames out.
//!
//! ```text
//!  handle_bytes(now_us, &[u8])  ◄── what the line delivered
//!     Hello (any time) → HelloAck queued; new session, motors off
//!     Command (in a session) → duties, watchdog fed     bad CRC/framing: counted, ignored
//!  handle_timeout(now_us)       every tick due (absolute deadlines, period = 1 / rate_hz):
//!     missed deadlines skipped and counted, OVERRUN flagged in the next sample
//!     watchdog: no valid command for `watchdog_us` → duties 0, WATCHDOG flagged
//!     plant.step(duty, dt) once per elapsed period (at most MAX_CATCHUP)
//!     Sample queued (in a session)
//!  poll_transmit(now_us, &mut [u8; MAX_WIRE_FRAME]) ──► HelloAck first, then the Sample
//!  poll_timeout()               ──► the next tick's deadline
//! ```
//!
//! The rules are `docs/protocols/arm.md` "Firmware requirements"; the pty
//! thread in [`super`] is only the adapter. Written for a later move into a
//! `no_std` firmware crate: time is a `u64` µs count, frames go into a fixed
//! buffer, and nothing allocates.

use crate::plant::ArmPlant;
use drivers::arm::{
    self, Command, Decoder, HelloAck, MAX_WIRE_FRAME, Message, PROTOCOL_VERSION, STATUS_ENABLED,
    STATUS_GRIP_ABSENT, STATUS_OVERRUN, STATUS_WATCHDOG, Sample,
};
use drivers::cobs;

/// Most 1 ms sub-steps the plant is advanced by after a stall.
pub const MAX_CATCHUP: u32 = 20;

/// Firmware build number reported in the HelloAck.
pub const FIRMWARE_BUILD: u16 = 1;

/// The firmware's timing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FirmwareTiming {
    /// Tick (and sample) rate, Hz.
    pub rate_hz: u32,
    /// No valid command for this long: motors zeroed and `STATUS_WATCHDOG` reported, µs.
    pub watchdog_us: u64,
}

impl Default for FirmwareTiming {
    /// 1 kHz, 50 ms watchdog.
    fn default() -> Self {
        Self {
            rate_hz: 1000,
            watchdog_us: 50_000,
        }
    }
}

/// Counters and current state of the emulated firmware.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FirmwareStats {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks skipped after stalls.
    pub missed_ticks: u64,
    /// Samples written to the line.
    pub samples_sent: u64,
    /// Samples that could not be written (nobody on the line, or no room in time);
    /// their sequence numbers are used anyway, so the gateway counts them as lost.
    pub tx_dropped: u64,
    /// Valid commands received.
    pub commands: u64,
    /// Hello frames received.
    pub hellos: u64,
    /// Frames received with a bad CRC.
    pub rx_crc_errors: u64,
    /// Frames received with bad framing.
    pub rx_framing_errors: u64,
    /// Times the watchdog zeroed the motors.
    pub watchdog_trips: u64,
    /// The watchdog holds the motors at zero now.
    pub watchdog_active: bool,
    /// Motors enabled now.
    pub enabled: bool,
    /// Duties applied to the plant now.
    pub duty: [f64; 3],
    /// Sequence number of the last applied command.
    pub cmd_seq: u16,
    /// Samples whose contents were damaged on purpose ([`FirmwareSession::corrupt_next`]).
    pub corrupted: u64,
}

/// What a [`FirmwareSession::poll_transmit`] frame was, for [`FirmwareSession::on_written`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Transmit {
    /// Bytes of the frame in the buffer.
    pub len: usize,
    /// The frame is a Sample (else a HelloAck).
    pub sample: bool,
}

/// State a new session (Hello) or a disconnect resets.
#[derive(Clone, Copy, Debug)]
struct Session {
    active: bool,
    seq: u16,
    last_cmd_us: Option<u64>,
    started_us: u64,
    cmd: Command,
}

impl Session {
    fn new(now_us: u64) -> Self {
        Self {
            active: false,
            seq: 0,
            last_cmd_us: None,
            started_us: now_us,
            cmd: Command::from_duty(0, [0.0; 3], false),
        }
    }
}

/// The emulated Teensy firmware driving `P`, with time passed in.
#[derive(Debug)]
pub struct FirmwareSession<P> {
    plant: P,
    timing: FirmwareTiming,
    period_us: u64,
    next_tick_us: u64,
    decoder: Decoder,
    session: Session,
    ack_pending: bool,
    sample_pending: Option<Sample>,
    overrun: bool,
    corrupt: u32,
    stats: FirmwareStats,
}

impl<P: ArmPlant> FirmwareSession<P> {
    /// A firmware booted at `now_us` (its clock's zero is 0 µs); the first tick is one period later.
    pub fn new(plant: P, timing: FirmwareTiming, now_us: u64) -> Self {
        let period_us = 1_000_000 / u64::from(timing.rate_hz.max(1));
        Self {
            plant,
            timing,
            period_us,
            next_tick_us: now_us + period_us,
            decoder: Decoder::new(),
            session: Session::new(now_us),
            ack_pending: false,
            sample_pending: None,
            overrun: false,
            corrupt: 0,
            stats: FirmwareStats::default(),
        }
    }

    /// The HelloAck this firmware answers with.
    pub fn hello_ack(&self) -> HelloAck {
        HelloAck {
            version: PROTOCOL_VERSION,
            firmware: FIRMWARE_BUILD,
            rate_hz: u16::try_from(self.timing.rate_hz).unwrap_or(u16::MAX),
            watchdog_ms: u16::try_from(self.timing.watchdog_us / 1000).unwrap_or(u16::MAX),
        }
    }

    /// The USB line dropped at `now_us`: end the session (encoders and clock keep running).
    pub fn disconnected(&mut self, now_us: u64) {
        self.decoder = Decoder::new();
        self.session = Session::new(now_us);
        self.ack_pending = false;
        self.sample_pending = None;
    }

    /// Feed bytes received at `now_us`.
    pub fn handle_bytes(&mut self, now_us: u64, bytes: &[u8]) {
        for &b in bytes {
            if let Some(Ok(m)) = self.decoder.push(b) {
                self.handle_message(now_us, m);
            }
        }
        let ds = self.decoder.stats();
        self.stats.rx_crc_errors = ds.crc_errors;
        self.stats.rx_framing_errors = ds.framing_errors;
    }

    fn handle_message(&mut self, now_us: u64, m: Message) {
        match m {
            Message::Hello(h) => {
                self.stats.hellos += 1;
                // A new session starts with the motors off, whatever the last one did.
                self.session = Session::new(now_us);
                self.session.active = h.version == PROTOCOL_VERSION;
                self.sample_pending = None;
                self.ack_pending = true;
            }
            Message::Command(c) if self.session.active => {
                self.stats.commands += 1;
                self.session.cmd = c;
                self.session.last_cmd_us = Some(now_us);
            }
            // Commands before a Hello, and frames only the firmware sends, are ignored.
            _ => {}
        }
    }

    /// The deadline of the next tick, µs.
    pub fn poll_timeout(&self) -> u64 {
        self.next_tick_us
    }

    /// Run the tick if its deadline has come (missed deadlines are skipped and counted).
    pub fn handle_timeout(&mut self, now_us: u64) {
        if now_us < self.next_tick_us {
            return;
        }
        let behind = (now_us - self.next_tick_us) / self.period_us;
        let elapsed = u32::try_from(behind + 1).unwrap_or(u32::MAX);
        self.next_tick_us += (behind + 1) * self.period_us;
        self.tick(now_us, elapsed);
    }

    fn watchdog(&self, now_us: u64) -> bool {
        let last = self.session.last_cmd_us.unwrap_or(self.session.started_us);
        self.session.active && now_us.saturating_sub(last) > self.timing.watchdog_us
    }

    fn tick(&mut self, now_us: u64, elapsed: u32) {
        if elapsed > 1 {
            self.overrun = true;
        }
        let watchdog = self.watchdog(now_us);
        let enabled = self.session.active && !watchdog && self.session.cmd.enabled();
        let applied = if enabled {
            self.session.cmd.duty_f64()
        } else {
            [0.0; 3]
        };
        let dt = self.period_us as f64 * 1e-6;
        for _ in 0..elapsed.min(MAX_CATCHUP) {
            self.plant.step(applied, dt);
        }
        let st = &mut self.stats;
        st.ticks += 1;
        st.missed_ticks += u64::from(elapsed - 1);
        if watchdog && !st.watchdog_active {
            st.watchdog_trips += 1;
        }
        st.watchdog_active = watchdog;
        st.enabled = enabled;
        st.duty = applied;
        st.cmd_seq = self.session.cmd.seq;
        if !self.session.active {
            return;
        }
        let grip = self.plant.grip_raw();
        let mut status = 0;
        if watchdog {
            status |= STATUS_WATCHDOG;
        }
        if grip.is_none() {
            status |= STATUS_GRIP_ABSENT;
        }
        if enabled {
            status |= STATUS_ENABLED;
        }
        if self.overrun {
            status |= STATUS_OVERRUN;
            self.overrun = false;
        }
        self.session.seq = self.session.seq.wrapping_add(1);
        if self.sample_pending.is_some() {
            // The last one was never taken off: the line had no room for it.
            self.stats.tx_dropped += 1;
        }
        self.sample_pending = Some(Sample {
            seq: self.session.seq,
            time_us: now_us as u32, // wraps, as on the Teensy
            counts: self.plant.encoder_counts(),
            grip: grip.unwrap_or(0),
            status,
            cmd_seq: self.session.cmd.seq,
        });
    }

    /// Put the next frame to write into `buf`: the HelloAck first, then the tick's Sample.
    pub fn poll_transmit(
        &mut self,
        _now_us: u64,
        buf: &mut [u8; MAX_WIRE_FRAME],
    ) -> Option<Transmit> {
        if self.ack_pending {
            self.ack_pending = false;
            let len = arm::encode_to_slice(&Message::HelloAck(self.hello_ack()), buf);
            return Some(Transmit { len, sample: false });
        }
        let s = self.sample_pending.take()?;
        let mut raw = [0u8; arm::MAX_FRAME];
        let n = arm::raw_frame(&Message::Sample(s), &mut raw);
        if self.corrupt > 0 {
            self.corrupt -= 1;
            self.stats.corrupted += 1;
            raw[3] ^= 0x5A; // inside time_us: the CRC no longer matches
        }
        // A Sample is at most MAX_FRAME bytes, which MAX_WIRE_FRAME holds encoded.
        let len = cobs::encode_to_slice(&raw[..n], buf).unwrap_or(0);
        Some(Transmit { len, sample: true })
    }

    /// The adapter wrote (`ok`) or dropped the frame `t`.
    pub fn on_written(&mut self, t: Transmit, ok: bool) {
        if t.sample {
            if ok {
                self.stats.samples_sent += 1;
            } else {
                self.stats.tx_dropped += 1;
            }
        }
    }

    /// Damage the contents (not the framing) of the next `n` samples, so the gateway sees CRC errors.
    pub fn corrupt_next(&mut self, n: u32) {
        self.corrupt = self.corrupt.saturating_add(n);
    }

    /// Counters and state now.
    pub fn stats(&self) -> FirmwareStats {
        self.stats
    }

    /// The plant the firmware drives.
    pub fn plant(&self) -> &P {
        &self.plant
    }

    /// The plant, to change it under the firmware (a test's hand on the handle).
    pub fn plant_mut(&mut self) -> &mut P {
        &mut self.plant
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use drivers::arm::{Hello, encode};

    struct Still;
    impl ArmPlant for Still {
        fn step(&mut self, _duty: [f64; 3], _dt: f64) {}
        fn encoder_counts(&self) -> [i32; 3] {
            [1, 2, 3]
        }
        fn grip_raw(&self) -> Option<u16> {
            None
        }
    }

    fn samples(fw: &mut FirmwareSession<Still>, now: u64) -> Vec<Sample> {
        let mut buf = [0u8; MAX_WIRE_FRAME];
        let mut out = Vec::new();
        while let Some(t) = fw.poll_transmit(now, &mut buf) {
            fw.on_written(t, true);
            Decoder::new().decode(&buf[..t.len], |m| {
                if let Message::Sample(s) = m {
                    out.push(s);
                }
            });
        }
        out
    }

    #[test]
    fn silent_until_hello_then_a_sample_per_tick_and_missed_ticks_skipped_and_flagged() {
        let mut fw = FirmwareSession::new(Still, FirmwareTiming::default(), 0);
        fw.handle_timeout(1000);
        assert!(samples(&mut fw, 1000).is_empty(), "no session, no samples");
        let mut hello = Vec::new();
        encode(
            &Message::Hello(Hello {
                version: PROTOCOL_VERSION,
            }),
            &mut hello,
        );
        fw.handle_bytes(1500, &hello);
        assert_eq!(fw.poll_timeout(), 2000);
        fw.handle_timeout(2000);
        let s = samples(&mut fw, 2000);
        assert_eq!(s.len(), 1);
        assert_eq!((s[0].seq, s[0].time_us, s[0].counts), (1, 2000, [1, 2, 3]));
        assert_eq!(s[0].status, STATUS_GRIP_ABSENT);
        // A stall of 4.5 ms: one tick runs, four are skipped, the next sample says so.
        fw.handle_timeout(7500);
        let s = samples(&mut fw, 7500);
        assert_eq!(s.len(), 1, "no burst");
        assert_eq!(s[0].seq, 2);
        assert!(s[0].status & STATUS_OVERRUN != 0);
        assert_eq!(fw.poll_timeout(), 8000, "back on the absolute deadlines");
        let st = fw.stats();
        assert_eq!((st.ticks, st.missed_ticks, st.samples_sent), (3, 4, 2));
        fw.handle_timeout(8000);
        assert_eq!(samples(&mut fw, 8000)[0].status & STATUS_OVERRUN, 0);
        // Watchdog from the Hello: no command for 50 ms.
        fw.handle_timeout(51_000);
        assert!(!fw.stats().watchdog_active);
        fw.handle_timeout(52_000);
        assert!(fw.stats().watchdog_active);
        assert_eq!(fw.stats().watchdog_trips, 1);
    }
}
