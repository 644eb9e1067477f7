//! quinn-proto's `Pair` for the arm: the gateway's `ArmSession` wired byte-for-byte to the firmware's session, in virtual time.
//!
//! ```text
//!  ArmSession ── poll_transmit ──► line (instant) ──► FirmwareSession::handle_bytes
//!      ▲                                                    │ handle_timeout (1 kHz ticks)
//!      └──── handle_input ◄── mangle? ◄── line ◄── poll_transmit
//! ```
//!
//! No ports, no threads, no sleeps: `advance` jumps from one side's
//! `poll_timeout` to the next. The line has no latency; `mangle` stands for a
//! noisy or failing line on the firmware → gateway direction.
#![allow(dead_code)]

use drivers::arm::MAX_WIRE_FRAME;
use drivers::arm::session::{ArmSession, ArmSessionConfig};
use drivers::session::Session as _;
use sim::emu::firmware::{FirmwareSession, FirmwareTiming};
use sim::plant::ArmPlant;
use std::time::{Duration, Instant};

/// What the line does to a chunk of bytes on its way to the gateway.
pub type Mangle = Box<dyn FnMut(&mut Vec<u8>)>;

/// The two ends and the virtual clock.
pub struct Pair<P> {
    /// Virtual time zero (only ever offset, never read again).
    pub t0: Instant,
    /// Virtual time now, µs since `t0` (the firmware's clock).
    pub now_us: u64,
    /// The gateway's end.
    pub gw: ArmSession,
    /// The firmware's end.
    pub fw: FirmwareSession<P>,
    /// Applied to each chunk the firmware writes before the gateway reads it.
    pub mangle: Option<Mangle>,
    /// Frames the gateway wrote, decoded (for the tests to inspect).
    pub gw_sent: Vec<drivers::arm::Message>,
}

impl<P: ArmPlant> Pair<P> {
    /// Both ends at time zero, the port already open on the gateway's side.
    pub fn new(plant: P) -> Self {
        Self::with(
            plant,
            ArmSessionConfig::default(),
            FirmwareTiming::default(),
        )
    }

    /// Both ends with these settings, the port open.
    pub fn with(plant: P, gw: ArmSessionConfig, fw: FirmwareTiming) -> Self {
        let t0 = Instant::now();
        let mut gw = ArmSession::new(gw);
        gw.port_opened(t0);
        Self {
            t0,
            now_us: 0,
            gw,
            fw: FirmwareSession::new(plant, fw, 0),
            mangle: None,
            gw_sent: Vec::new(),
        }
    }

    /// Virtual time now, as the gateway sees it.
    pub fn now(&self) -> Instant {
        self.t0 + Duration::from_micros(self.now_us)
    }

    fn micros(&self, t: Instant) -> u64 {
        let d = t.saturating_duration_since(self.t0);
        // Round up: waking before a deadline would find nothing to do.
        u64::try_from(d.as_nanos().div_ceil(1000)).unwrap_or(u64::MAX)
    }

    /// Exchange everything both ends have to say at the current time.
    fn exchange(&mut self) {
        let now = self.now();
        let mut buf = Vec::new();
        let mut dec = drivers::arm::Decoder::new();
        while self.gw.poll_transmit(now, &mut buf).is_some() {
            self.gw.on_write(true);
            dec.decode(&buf, |m| self.gw_sent.push(m));
            self.fw.handle_bytes(self.now_us, &buf);
        }
        self.fw.handle_timeout(self.now_us);
        let mut tx = [0u8; MAX_WIRE_FRAME];
        while let Some(t) = self.fw.poll_transmit(self.now_us, &mut tx) {
            self.fw.on_written(t, true);
            let mut chunk = tx[..t.len].to_vec();
            if let Some(m) = self.mangle.as_mut() {
                m(&mut chunk);
            }
            self.gw.handle_input(now, &chunk);
        }
    }

    /// Run both ends until virtual time has moved on by `d`.
    pub fn advance(&mut self, d: Duration) {
        let end = self.now_us + u64::try_from(d.as_micros()).unwrap_or(u64::MAX);
        loop {
            self.exchange();
            let gw = self
                .gw
                .poll_timeout(self.now())
                .map_or(u64::MAX, |t| self.micros(t));
            // Something due now was just handled; what is left is in the future.
            let next = self.fw.poll_timeout().min(gw.max(self.now_us + 1)).min(end);
            if next <= self.now_us {
                break;
            }
            self.now_us = next;
            if next == end {
                self.exchange();
                break;
            }
        }
    }

    /// `ms` control-loop periods of 1 ms, each queuing `cmd` (if any) first.
    pub fn run_ms(&mut self, ms: u32, cmd: Option<([f64; 3], bool)>) {
        for _ in 0..ms {
            if let Some((duty, enable)) = cmd {
                self.gw.set_command(self.now(), duty, enable);
            }
            self.advance(Duration::from_millis(1));
        }
    }

    /// Commands the gateway wrote so far.
    pub fn commands_sent(&self) -> Vec<drivers::arm::Command> {
        self.gw_sent
            .iter()
            .filter_map(|m| match m {
                drivers::arm::Message::Command(c) => Some(*c),
                _ => None,
            })
            .collect()
    }
}

/// Test fixture for the wire, not physics: each motor turns at `duty × 100 000` counts/s.
pub struct SpinArm {
    pos: [f64; 3],
    /// Reported instead of the real counts when set (a broken encoder, a firmware bug).
    pub counts_override: Option<[i32; 3]>,
    /// The grip sensor's raw reading.
    pub grip: Option<u16>,
}

impl SpinArm {
    /// At zero counts, handle held.
    pub fn new() -> Self {
        Self {
            pos: [0.0; 3],
            counts_override: None,
            grip: Some(800),
        }
    }
}

impl ArmPlant for SpinArm {
    fn step(&mut self, duty: [f64; 3], dt: f64) {
        for (p, d) in self.pos.iter_mut().zip(duty) {
            *p += d * 100_000.0 * dt;
        }
    }
    fn encoder_counts(&self) -> [i32; 3] {
        self.counts_override.unwrap_or(self.pos.map(|p| p as i32))
    }
    fn grip_raw(&self) -> Option<u16> {
        self.grip
    }
}
