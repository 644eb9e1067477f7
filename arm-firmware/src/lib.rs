//! The arm's Teensy firmware, as a `no_std` state machine: the same code runs on the Teensy and in the simulator.
//!
//! ```text
//!  poll(clock, serial)               one pass of the main loop (the runner):
//!    serial.dtr() dropped?  ──► disconnected(now): session ends, motors off
//!    serial.read ──► handle_input(now, &[u8])
//!        Hello (any time) → HelloAck queued; new session, motors off
//!        Command (in a session) → duties, watchdog fed    bad CRC/framing: counted, ignored
//!    handle_timeout(now)             every tick due (absolute deadlines, period = 1 / rate_hz):
//!        missed deadlines skipped and counted, OVERRUN flagged in the next sample
//!        watchdog: no valid command for `watchdog_us` → duties 0, drivers off, WATCHDOG flagged
//!        board.drive(duty, enable); board.counts(); board.read() (grip)
//!        Sample queued (in a session)
//!    poll_transmit ──► serial.write(frame, ≤ 2 ms) ──► on_written   (a frame with no room is dropped)
//!  poll_timeout(now)                 ──► the next tick's deadline
//! ```
//!
//! The rules are "Firmware requirements" in `docs/protocols/arm.md`; every
//! one of them is here and nowhere else. Time is a `u64` µs count passed in,
//! frames go into fixed buffers, nothing allocates, and the hardware is the
//! traits of [`hal`]: the Teensy binary (`firmware/teensy4`) implements them
//! on its peripherals, `sim::emu::firmware` on a simulated arm and a pty.
//! The wire codec is `arm_protocol`, the one the gateway uses.
//!
//! # Layout
//! - [`hal`]: the hardware traits ([`Encoders`], [`Motors`], [`Grip`], [`Clock`], [`Serial`]).
//! - this file: [`Firmware`], its [`Timing`] and [`Stats`], and the runner [`Firmware::poll`].
//!   The firmware is a [`Session`] (`arm_protocol::session`), the shape of the gateway's sessions too.
#![cfg_attr(not(test), no_std)]
#![forbid(unsafe_code)]

pub mod hal;

pub use arm_protocol::Session;
pub use hal::{Board, Clock, Encoders, Grip, Motors, Serial};

use arm_protocol::{
    self as proto, Command, Decoder, HelloAck, MAX_WIRE_FRAME, Message, PROTOCOL_VERSION,
    STATUS_ENABLED, STATUS_GRIP_ABSENT, STATUS_OVERRUN, STATUS_WATCHDOG, Sample,
};

/// Firmware build number reported in the HelloAck.
pub const FIRMWARE_BUILD: u16 = 2;

/// Longest [`Firmware::poll`] waits for room on the line for one frame, µs; then the frame is dropped.
pub const WRITE_WAIT_US: u32 = 2_000;

/// Most bytes [`Firmware::poll`] reads in one pass, so a flooding host cannot starve the tick.
pub const RX_BUDGET: usize = 1024;

/// Largest grip reading in range (10-bit ADC); anything above is reported absent.
pub const GRIP_MAX: u16 = 1023;

/// The firmware's timing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Timing {
    /// Tick (and sample) rate, Hz.
    pub rate_hz: u32,
    /// No valid command for this long: motors zeroed and `STATUS_WATCHDOG` reported, µs.
    pub watchdog_us: u64,
}

impl Default for Timing {
    /// 1 kHz, 50 ms watchdog.
    fn default() -> Self {
        Self {
            rate_hz: 1000,
            watchdog_us: 50_000,
        }
    }
}

/// Counters and current state of the firmware.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Stats {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks skipped after stalls.
    pub missed_ticks: u64,
    /// Samples written to the line.
    pub samples_sent: u64,
    /// Samples that could not be written (nobody reading, or no room in time);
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
    /// Times the host dropped the line (DTR) while a session ran or could start.
    pub disconnects: u64,
    /// Times the watchdog zeroed the motors.
    pub watchdog_trips: u64,
    /// The watchdog holds the motors at zero now.
    pub watchdog_active: bool,
    /// Motors enabled now.
    pub enabled: bool,
    /// Duties driven now (wire scale, −32767…32767; all 0 when disabled).
    pub duty: [i16; 3],
    /// Sequence number of the last applied command.
    pub cmd_seq: u16,
}

/// What a [`Firmware::poll_transmit`] frame was, for [`Firmware::on_written`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Transmit {
    /// Bytes of the frame in the buffer.
    pub len: usize,
    /// The frame is a Sample (else a HelloAck).
    pub sample: bool,
}

/// State a new session (Hello) or a disconnect resets.
#[derive(Clone, Copy, Debug)]
struct SessionState {
    active: bool,
    seq: u16,
    last_cmd_us: Option<u64>,
    started_us: u64,
    cmd: Command,
}

impl SessionState {
    fn new(now_us: u64) -> Self {
        Self {
            active: false,
            seq: 0,
            last_cmd_us: None,
            started_us: now_us,
            // Motors off until a valid Command of this session says otherwise.
            cmd: Command {
                seq: 0,
                duty: [0; 3],
                flags: 0,
            },
        }
    }
}

/// The firmware driving board `B`, with time passed in.
#[derive(Debug)]
pub struct Firmware<B> {
    board: B,
    timing: Timing,
    period_us: u64,
    next_tick_us: u64,
    decoder: Decoder,
    session: SessionState,
    ack_pending: bool,
    sample_pending: Option<Sample>,
    overrun: bool,
    line_up: bool,
    resync: bool,
    /// `close` was called: nothing is taken in or sent any more.
    closed: bool,
    stats: Stats,
}

impl<B: Board> Firmware<B> {
    /// A firmware booted at `now_us`, motors off; the first tick is one period later.
    pub fn new(mut board: B, timing: Timing, now_us: u64) -> Self {
        let period_us = 1_000_000 / u64::from(timing.rate_hz.max(1));
        board.drive(now_us, [0; 3], false);
        Self {
            board,
            timing,
            period_us,
            next_tick_us: now_us.saturating_add(period_us),
            decoder: Decoder::new(),
            session: SessionState::new(now_us),
            ack_pending: false,
            sample_pending: None,
            overrun: false,
            line_up: false,
            resync: false,
            closed: false,
            stats: Stats::default(),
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

    /// The timing this firmware runs with.
    pub fn timing(&self) -> Timing {
        self.timing
    }

    /// The USB line dropped at `now_us`: end the session (encoders and clock keep running).
    pub fn disconnected(&mut self, now_us: u64) {
        self.stats.disconnects += 1;
        self.end_session(now_us);
    }

    /// Motors off and the session ended (encoders and clock keep running).
    fn end_session(&mut self, now_us: u64) {
        self.board.drive(now_us, [0; 3], false);
        self.stats.enabled = false;
        self.stats.duty = [0; 3];
        self.decoder.reset();
        self.session = SessionState::new(now_us);
        self.ack_pending = false;
        self.sample_pending = None;
        self.resync = false;
    }

    fn handle_message(&mut self, now_us: u64, m: Message) {
        if self.closed {
            return;
        }
        match m {
            Message::Hello(h) => {
                self.stats.hellos += 1;
                // A new session starts with the motors off, whatever the last one did.
                self.session = SessionState::new(now_us);
                self.session.active = h.version == PROTOCOL_VERSION;
                self.sample_pending = None;
                self.ack_pending = true;
                self.board.drive(now_us, [0; 3], false);
                self.stats.enabled = false;
                self.stats.duty = [0; 3];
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

    fn watchdog(&self, now_us: u64) -> bool {
        let last = self.session.last_cmd_us.unwrap_or(self.session.started_us);
        self.session.active && now_us.saturating_sub(last) > self.timing.watchdog_us
    }

    fn tick(&mut self, now_us: u64, missed: u64) {
        if missed > 0 {
            self.overrun = true;
        }
        let watchdog = self.watchdog(now_us);
        let enabled = self.session.active && !watchdog && self.session.cmd.enabled();
        // −32768 means −1 like −32767: every driver sees a symmetric range.
        let duty = if enabled {
            self.session.cmd.duty.map(|d| d.max(-i16::MAX))
        } else {
            [0; 3]
        };
        self.board.drive(now_us, duty, enabled);
        let st = &mut self.stats;
        st.ticks += 1;
        st.missed_ticks += missed;
        if watchdog && !st.watchdog_active {
            st.watchdog_trips += 1;
        }
        st.watchdog_active = watchdog;
        st.enabled = enabled;
        st.duty = duty;
        st.cmd_seq = self.session.cmd.seq;
        if !self.session.active {
            return;
        }
        let grip = self.board.read().filter(|&g| g <= GRIP_MAX);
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
            time_us: now_us as u32, // wraps, as the protocol says
            counts: self.board.counts(),
            grip: grip.unwrap_or(0),
            status,
            cmd_seq: self.session.cmd.seq,
        });
    }

    /// The frame `t` was written (`ok`) or dropped.
    pub fn on_written(&mut self, t: Transmit, ok: bool) {
        if t.sample {
            if ok {
                self.stats.samples_sent += 1;
            } else {
                self.stats.tx_dropped += 1;
            }
        }
    }

    /// One pass of the firmware's main loop: the line's state, what arrived, the tick if due, what to send.
    ///
    /// Call it as often as convenient (the Teensy spins on it; the host
    /// sleeps until [`Session::poll_timeout`] between calls). It never waits
    /// longer than [`WRITE_WAIT_US`] per frame on a congested line.
    pub fn poll<C: Clock, S: Serial>(&mut self, clock: &mut C, serial: &mut S) {
        let now = clock.now_us();
        let up = serial.dtr();
        if self.line_up && !up {
            self.disconnected(now);
        }
        self.line_up = up;
        if up {
            let mut rx = [0u8; 64];
            let mut budget = RX_BUDGET;
            while budget > 0 {
                let want = rx.len().min(budget);
                let n = serial.read(&mut rx[..want]).min(want);
                if n == 0 {
                    break;
                }
                self.handle_input(now, &rx[..n]);
                budget -= n;
            }
        }
        self.handle_timeout(now);
        let mut tx = [0u8; MAX_WIRE_FRAME];
        while let Some(t) = self.poll_transmit(now, &mut tx) {
            if !up {
                // Nothing reaches a line that is down, and nothing is counted as sent.
                continue;
            }
            if self.resync {
                // The last frame went out cut short: end it, so it costs only itself.
                if serial.write(&[0], WRITE_WAIT_US) == 0 {
                    self.on_written(t, false);
                    continue;
                }
                self.resync = false;
            }
            let n = serial.write(&tx[..t.len], WRITE_WAIT_US);
            if n > 0 && n < t.len {
                self.resync = true;
            }
            self.on_written(t, n >= t.len);
        }
    }

    /// Counters and state now.
    pub fn stats(&self) -> Stats {
        self.stats
    }

    /// The board the firmware drives.
    pub fn board(&self) -> &B {
        &self.board
    }

    /// The board, to change it under the firmware (a test's hand on the handle).
    pub fn board_mut(&mut self) -> &mut B {
        &mut self.board
    }
}

impl<B: Board> Session for Firmware<B> {
    /// µs since boot.
    type Instant = u64;
    /// Bytes received.
    type Input<'a> = &'a [u8];
    type Event = ();
    type Buf = [u8; MAX_WIRE_FRAME];
    /// The frame's length and kind, for [`Firmware::on_written`].
    type Transmit = Transmit;

    /// Feed bytes received at `now_us`.
    fn handle_input(&mut self, now_us: u64, bytes: &[u8]) {
        for &b in bytes {
            if let Some(Ok(m)) = self.decoder.push(b) {
                self.handle_message(now_us, m);
            }
        }
        let ds = self.decoder.stats();
        self.stats.rx_crc_errors = ds.crc_errors;
        self.stats.rx_framing_errors = ds.framing_errors;
    }

    /// The deadline of the next tick, µs.
    fn poll_timeout(&self, _now_us: u64) -> Option<u64> {
        Some(self.next_tick_us)
    }

    /// Run the tick if its deadline has come (missed deadlines are skipped and counted).
    fn handle_timeout(&mut self, now_us: u64) {
        if now_us < self.next_tick_us {
            return;
        }
        let behind = (now_us - self.next_tick_us) / self.period_us;
        self.next_tick_us = self
            .next_tick_us
            .saturating_add((behind + 1).saturating_mul(self.period_us));
        self.tick(now_us, behind);
    }

    /// Put the next frame to write into `buf`: the HelloAck first, then the tick's Sample.
    fn poll_transmit(&mut self, _now_us: u64, buf: &mut [u8; MAX_WIRE_FRAME]) -> Option<Transmit> {
        if self.closed {
            return None;
        }
        if self.ack_pending {
            self.ack_pending = false;
            let len = proto::encode_to_slice(&Message::HelloAck(self.hello_ack()), buf);
            return Some(Transmit { len, sample: false });
        }
        let s = self.sample_pending.take()?;
        let len = proto::encode_to_slice(&Message::Sample(s), buf);
        Some(Transmit { len, sample: true })
    }

    /// Stop for good at `now_us`: motors off, the session ended, nothing more
    /// taken in or sent (the ticks go on driving zeros). A Teensy never does
    /// this by itself; a host running the firmware does, before it drops it.
    fn close(&mut self, now_us: u64) {
        if !self.closed {
            self.closed = true;
            self.end_session(now_us);
        }
    }

    /// Whether `close` was called (the firmware has no last words).
    fn is_closed(&self) -> bool {
        self.closed
    }
}
