//! The firmware logic (`arm_firmware`) on a simulated arm: the board adapter and the session the tests drive.
//!
//! ```text
//!  arm_firmware::Firmware<SimBoard<P>>      the Teensy's code, unchanged
//!      board.drive(now, duty, enable) ──► SimBoard: plant.step(duty, 1 ms) per elapsed period
//!      board.counts() / board.read()  ◄── plant.encoder_counts() / plant.grip_raw()
//!  FirmwareSession<P>                       that, plus the emulator's fault injection
//!                                           (corrupt_next: damage samples' contents;
//!                                           set_sample_fault: a wrong time_us or encoder
//!                                           counts under a valid CRC)
//! ```
//!
//! Nothing here decides anything the firmware decides: the rules live in
//! `arm_firmware` alone. This file only turns the firmware's wire duties
//! into physics and adds what a test bench needs (damaged samples, the
//! plant under the test's hand).

use crate::plant::ArmPlant;
use arm_firmware::{
    Encoders, Firmware, Grip, Motors, Serial, Session as _, Stats, Timing, Transmit,
};
use drivers::arm::{HelloAck, MAX_WIRE_FRAME, Message, duty_from_wire, encode_to_slice};
use drivers::cobs;

/// What the `time_us` of the emulated firmware's samples says: a test
/// bench's broken Teensy timer.
///
/// The firmware itself keeps ticking on its 1 ms deadlines; only the time
/// written into each sample is wrong, as when the timer the samples are
/// stamped from stops counting or is reloaded. Clearing the fault
/// ([`ClockFault::None`]) makes samples carry the firmware's clock again (a
/// stalled timer's register resuming at the time that has passed).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ClockFault {
    /// Samples carry the firmware's clock.
    #[default]
    None,
    /// Every sample repeats the time of the last sample sent before the fault began.
    Stalled,
    /// Samples run this many µs behind the firmware's clock (wrapping): a clock stepped back.
    Behind(u32),
    /// Samples run this many µs ahead of the firmware's clock: a clock that leapt.
    Ahead(u32),
}

/// Wrong contents under a valid CRC, for the samples the emulated firmware
/// sends from now on (a firmware bug, a glitching timer or encoder).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SampleFault {
    /// What `time_us` says.
    pub clock: ClockFault,
    /// Added (wrapping) to each sample's encoder counts: a jump the arm never made.
    pub counts_offset: [i32; 3],
}

impl SampleFault {
    /// No fault: samples as the firmware made them.
    pub const NONE: Self = Self {
        clock: ClockFault::None,
        counts_offset: [0; 3],
    };
}

/// Most 1 ms sub-steps the plant is advanced by after a stall.
pub const MAX_CATCHUP: u32 = 20;

pub use arm_firmware::FIRMWARE_BUILD;

/// The firmware's timing (`arm_firmware::Timing`).
pub type FirmwareTiming = Timing;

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
    /// Duties applied to the plant now (−1…1).
    pub duty: [f64; 3],
    /// Sequence number of the last applied command.
    pub cmd_seq: u16,
    /// Samples whose contents were damaged on purpose ([`FirmwareSession::corrupt_next`]).
    pub corrupted: u64,
    /// Samples sent with a [`SampleFault`] applied.
    pub faulted: u64,
}

impl FirmwareStats {
    fn from_firmware(s: Stats, t: &Tamper) -> Self {
        Self {
            ticks: s.ticks,
            missed_ticks: s.missed_ticks,
            samples_sent: s.samples_sent,
            tx_dropped: s.tx_dropped,
            commands: s.commands,
            hellos: s.hellos,
            rx_crc_errors: s.rx_crc_errors,
            rx_framing_errors: s.rx_framing_errors,
            watchdog_trips: s.watchdog_trips,
            watchdog_active: s.watchdog_active,
            enabled: s.enabled,
            duty: s.duty.map(duty_from_wire),
            cmd_seq: s.cmd_seq,
            corrupted: t.corrupted,
            faulted: t.faulted,
        }
    }
}

/// A simulated arm as the firmware's board: its motors step the physics, its encoders and grip read it.
#[derive(Debug)]
pub struct SimBoard<P> {
    /// The simulated arm.
    pub plant: P,
    period_us: u64,
    stepped_to_us: u64,
}

impl<P: ArmPlant> SimBoard<P> {
    /// `plant` at `now_us`, stepped in sub-steps of `period_us`.
    pub fn new(plant: P, period_us: u64, now_us: u64) -> Self {
        Self {
            plant,
            period_us: period_us.max(1),
            stepped_to_us: now_us,
        }
    }
}

impl<P: ArmPlant> Motors for SimBoard<P> {
    fn drive(&mut self, now_us: u64, duty: [i16; 3], enable: bool) {
        // The new duties act over the periods elapsed since the last step, in
        // period sub-steps (at most MAX_CATCHUP after a stall: physics keeps
        // real time without a burst of work).
        let steps = now_us.saturating_sub(self.stepped_to_us) / self.period_us;
        self.stepped_to_us += steps * self.period_us;
        let applied = if enable {
            duty.map(duty_from_wire)
        } else {
            [0.0; 3]
        };
        let dt = self.period_us as f64 * 1e-6;
        for _ in 0..steps.min(u64::from(MAX_CATCHUP)) {
            self.plant.step(applied, dt);
        }
    }
}

impl<P: ArmPlant> Encoders for SimBoard<P> {
    fn counts(&mut self) -> [i32; 3] {
        self.plant.encoder_counts()
    }
}

impl<P: ArmPlant> Grip for SimBoard<P> {
    fn read(&mut self) -> Option<u16> {
        self.plant.grip_raw()
    }
}

/// The firmware on a simulated arm, with time passed in, plus the emulator's fault injection.
#[derive(Debug)]
pub struct FirmwareSession<P> {
    fw: Firmware<SimBoard<P>>,
    tamper: Tamper,
}

/// The emulator's fault injection on the samples on their way to the line.
#[derive(Clone, Copy, Debug, Default)]
struct Tamper {
    /// Samples still to damage (bad CRC).
    corrupt: u32,
    corrupted: u64,
    fault: SampleFault,
    /// The time a [`ClockFault::Stalled`] repeats.
    frozen: Option<u32>,
    /// The time of the last sample sent, as sent.
    last_time: Option<u32>,
    faulted: u64,
}

impl Tamper {
    /// `frame` (a whole wire frame) as the bench sends it, into `out`, when it
    /// is a Sample this changes; the framing and the length survive.
    fn apply(&mut self, frame: &[u8], out: &mut [u8; MAX_WIRE_FRAME]) -> Option<usize> {
        let mut raw = [0u8; MAX_WIRE_FRAME];
        let n = cobs::decode(frame.strip_suffix(&[0])?, &mut raw).ok()?;
        let Ok(Message::Sample(mut sample)) = drivers::arm::parse(&raw[..n]) else {
            return None;
        };
        let fault = self.fault != SampleFault::NONE;
        if !fault && self.corrupt == 0 {
            self.last_time = Some(sample.time_us);
            return None;
        }
        if fault {
            let before = self.last_time.unwrap_or(sample.time_us);
            sample.time_us = match self.fault.clock {
                ClockFault::None => sample.time_us,
                ClockFault::Stalled => *self.frozen.get_or_insert(before),
                ClockFault::Behind(us) => sample.time_us.wrapping_sub(us),
                ClockFault::Ahead(us) => sample.time_us.wrapping_add(us),
            };
            for (c, o) in sample.counts.iter_mut().zip(self.fault.counts_offset) {
                *c = c.wrapping_add(o);
            }
            self.faulted += 1;
        }
        self.last_time = Some(sample.time_us);
        // A valid frame again (a Sample's encoded length does not depend on its bytes).
        let mut len = encode_to_slice(&Message::Sample(sample), out);
        if self.corrupt > 0 {
            let mut bad = [0u8; MAX_WIRE_FRAME];
            if let Some(n) = damage_sample(&out[..len], &mut bad) {
                self.corrupt -= 1;
                self.corrupted += 1;
                out[..n].copy_from_slice(&bad[..n]);
                len = n;
            }
        }
        Some(len)
    }

    fn set_fault(&mut self, f: SampleFault) {
        if !(f.clock == ClockFault::Stalled && self.fault.clock == ClockFault::Stalled) {
            // A new stall freezes at the time last sent; an unchanged one keeps its time.
            self.frozen = None;
        }
        self.fault = f;
    }
}

impl<P: ArmPlant> FirmwareSession<P> {
    /// A firmware booted at `now_us` (its clock's zero is 0 µs); the first tick is one period later.
    pub fn new(plant: P, timing: FirmwareTiming, now_us: u64) -> Self {
        let period_us = 1_000_000 / u64::from(timing.rate_hz.max(1));
        Self {
            fw: Firmware::new(SimBoard::new(plant, period_us, now_us), timing, now_us),
            tamper: Tamper::default(),
        }
    }

    /// The HelloAck this firmware answers with.
    pub fn hello_ack(&self) -> HelloAck {
        self.fw.hello_ack()
    }

    /// The USB line dropped at `now_us`: end the session (encoders and clock keep running).
    pub fn disconnected(&mut self, now_us: u64) {
        self.fw.disconnected(now_us);
    }

    /// Feed bytes received at `now_us`.
    pub fn handle_bytes(&mut self, now_us: u64, bytes: &[u8]) {
        self.fw.handle_input(now_us, bytes);
    }

    /// The deadline of the next tick, µs.
    pub fn poll_timeout(&self) -> u64 {
        // The firmware always has a next tick; its `now` argument is unused.
        self.fw.poll_timeout(0).unwrap_or(u64::MAX)
    }

    /// Run the tick if its deadline has come (missed deadlines are skipped and counted).
    pub fn handle_timeout(&mut self, now_us: u64) {
        self.fw.handle_timeout(now_us);
    }

    /// Put the next frame to write into `buf`: the HelloAck first, then the tick's Sample.
    pub fn poll_transmit(
        &mut self,
        now_us: u64,
        buf: &mut [u8; MAX_WIRE_FRAME],
    ) -> Option<Transmit> {
        let mut t = self.fw.poll_transmit(now_us, buf)?;
        if t.sample {
            let mut out = [0u8; MAX_WIRE_FRAME];
            if let Some(n) = self.tamper.apply(&buf[..t.len], &mut out) {
                buf[..n].copy_from_slice(&out[..n]);
                t.len = n;
            }
        }
        Some(t)
    }

    /// The adapter wrote (`ok`) or dropped the frame `t`.
    pub fn on_written(&mut self, t: Transmit, ok: bool) {
        self.fw.on_written(t, ok);
    }

    /// One pass of the firmware's main loop on a real line (`arm_firmware::Firmware::poll`).
    pub fn poll(&mut self, clock: &mut impl arm_firmware::Clock, serial: &mut impl Serial) {
        let mut line = Tampering {
            inner: serial,
            tamper: &mut self.tamper,
        };
        self.fw.poll(clock, &mut line);
    }

    /// Damage the contents (not the framing) of the next `n` samples, so the gateway sees CRC errors.
    pub fn corrupt_next(&mut self, n: u32) {
        self.tamper.corrupt = self.tamper.corrupt.saturating_add(n);
    }

    /// From the next sample on, send samples with this clock and counts fault
    /// (their CRC valid); [`SampleFault::NONE`] ends it. Setting the same
    /// stall again keeps its frozen time.
    pub fn set_sample_fault(&mut self, fault: SampleFault) {
        self.tamper.set_fault(fault);
    }

    /// The fault the samples are sent with now.
    pub fn sample_fault(&self) -> SampleFault {
        self.tamper.fault
    }

    /// Counters and state now.
    pub fn stats(&self) -> FirmwareStats {
        FirmwareStats::from_firmware(self.fw.stats(), &self.tamper)
    }

    /// The firmware's own counters (with `disconnects`).
    pub fn firmware_stats(&self) -> Stats {
        self.fw.stats()
    }

    /// The plant the firmware drives.
    pub fn plant(&self) -> &P {
        &self.fw.board().plant
    }

    /// The plant, to change it under the firmware (a test's hand on the handle).
    pub fn plant_mut(&mut self) -> &mut P {
        &mut self.fw.board_mut().plant
    }
}

/// `frame` (a whole wire frame) with its contents damaged if it is a Sample; the framing survives.
fn damage_sample(frame: &[u8], out: &mut [u8; MAX_WIRE_FRAME]) -> Option<usize> {
    let body = frame.strip_suffix(&[0])?;
    let mut raw = [0u8; MAX_WIRE_FRAME];
    let n = cobs::decode(body, &mut raw).ok()?;
    if !matches!(drivers::arm::parse(&raw[..n]), Ok(Message::Sample(_))) {
        return None;
    }
    raw[3] ^= 0x5A; // inside time_us: the CRC no longer matches
    cobs::encode_to_slice(&raw[..n], out).ok()
}

/// A line that applies the bench's faults to the samples written through it.
struct Tampering<'a, S> {
    inner: &'a mut S,
    tamper: &'a mut Tamper,
}

impl<S: Serial> Serial for Tampering<'_, S> {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        self.inner.read(buf)
    }

    fn write(&mut self, bytes: &[u8], max_wait_us: u32) -> usize {
        let mut out = [0u8; MAX_WIRE_FRAME];
        if let Some(n) = self.tamper.apply(bytes, &mut out) {
            // Same length: a COBS frame this short is one byte longer than its data, whatever the bytes.
            let sent = self.inner.write(&out[..n], max_wait_us);
            return sent.min(bytes.len());
        }
        self.inner.write(bytes, max_wait_us)
    }

    fn dtr(&mut self) -> bool {
        self.inner.dtr()
    }
}
