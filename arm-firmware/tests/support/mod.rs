//! A virtual bench for the firmware: a hand-set clock, a recording board, and a serial line in memory.
#![allow(dead_code)]

use arm_firmware::{Clock, Encoders, Firmware, Grip, Motors, Serial, Timing};
use arm_protocol::{
    Command, Decoder, FLAG_ENABLE, Hello, Message, PROTOCOL_VERSION, Sample, encode,
};
use std::collections::VecDeque;

/// The clock, set by the test.
#[derive(Default)]
pub struct VClock(pub u64);

impl Clock for VClock {
    fn now_us(&mut self) -> u64 {
        self.0
    }
}

/// One call of [`Motors::drive`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Drive {
    /// When.
    pub now_us: u64,
    /// The duties.
    pub duty: [i16; 3],
    /// Drivers on.
    pub enable: bool,
}

/// A board whose encoders count up by one per read and whose motors record every call.
#[derive(Default)]
pub struct Bench {
    /// Every drive call, in order.
    pub drives: Vec<Drive>,
    /// What the encoders read next.
    pub counts: [i32; 3],
    /// What the grip reads.
    pub grip: Option<u16>,
}

impl Bench {
    /// The last drive call.
    pub fn last(&self) -> Drive {
        *self
            .drives
            .last()
            .expect("the firmware drives the motors at boot")
    }
}

impl Motors for Bench {
    fn drive(&mut self, now_us: u64, duty: [i16; 3], enable: bool) {
        self.drives.push(Drive {
            now_us,
            duty,
            enable,
        });
    }
}

impl Encoders for Bench {
    fn counts(&mut self) -> [i32; 3] {
        let c = self.counts;
        self.counts = c.map(|x| x.wrapping_add(1));
        c
    }
}

impl Grip for Bench {
    fn read(&mut self) -> Option<u16> {
        self.grip
    }
}

/// The USB line in memory: bytes for the firmware, bytes it wrote, room, DTR.
pub struct Line {
    /// Bytes waiting for the firmware.
    pub rx: VecDeque<u8>,
    /// Bytes the firmware wrote.
    pub tx: Vec<u8>,
    /// Bytes the host side will take before it is full (`usize::MAX`: a reading host).
    pub room: usize,
    /// The host holds the line open.
    pub dtr: bool,
    /// The longest wait the firmware asked for on any write, µs.
    pub max_wait_us: u32,
}

impl Default for Line {
    fn default() -> Self {
        Self {
            rx: VecDeque::new(),
            tx: Vec::new(),
            room: usize::MAX,
            dtr: true,
            max_wait_us: 0,
        }
    }
}

impl Serial for Line {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        let n = buf.len().min(self.rx.len());
        for (b, v) in buf.iter_mut().zip(self.rx.drain(..n)) {
            *b = v;
        }
        n
    }

    fn write(&mut self, bytes: &[u8], max_wait_us: u32) -> usize {
        self.max_wait_us = self.max_wait_us.max(max_wait_us);
        let n = bytes.len().min(self.room);
        self.room -= n;
        self.tx.extend_from_slice(&bytes[..n]);
        n
    }

    fn dtr(&mut self) -> bool {
        self.dtr
    }
}

/// The firmware on the bench with its clock and line.
pub struct Rig {
    /// The firmware under test.
    pub fw: Firmware<Bench>,
    /// Its clock.
    pub clock: VClock,
    /// Its line.
    pub line: Line,
    /// Decodes what the firmware wrote.
    pub host: Decoder,
}

impl Rig {
    /// Booted at 0 µs, 1 kHz, 50 ms watchdog, grip held at 800.
    pub fn new() -> Self {
        let bench = Bench {
            grip: Some(800),
            ..Bench::default()
        };
        Self {
            fw: Firmware::new(bench, Timing::default(), 0),
            clock: VClock(0),
            line: Line::default(),
            host: Decoder::new(),
        }
    }

    /// Queue a frame from the host.
    pub fn send(&mut self, m: Message) {
        let mut v = Vec::new();
        encode(&m, &mut v);
        self.line.rx.extend(v);
    }

    /// Queue a Hello of our version.
    pub fn hello(&mut self) {
        self.send(Message::Hello(Hello {
            version: PROTOCOL_VERSION,
        }));
    }

    /// Queue a Command.
    pub fn command(&mut self, seq: u16, duty: [i16; 3], enable: bool) {
        self.send(Message::Command(Command {
            seq,
            duty,
            flags: if enable { FLAG_ENABLE } else { 0 },
        }));
    }

    /// Set the clock and run one main-loop pass.
    pub fn poll_at(&mut self, now_us: u64) {
        self.clock.0 = now_us;
        self.fw.poll(&mut self.clock, &mut self.line);
    }

    /// Poll every `step_us` from now to `end_us` (inclusive).
    pub fn run_to(&mut self, end_us: u64, step_us: u64) {
        let mut t = self.clock.0;
        while t < end_us {
            t = (t + step_us).min(end_us);
            self.poll_at(t);
        }
    }

    /// Everything the firmware wrote since the last call, decoded.
    pub fn received(&mut self) -> Vec<Message> {
        let mut out = Vec::new();
        let tx = std::mem::take(&mut self.line.tx);
        self.host.decode(&tx, |m| out.push(m));
        out
    }

    /// The samples among [`Self::received`].
    pub fn samples(&mut self) -> Vec<Sample> {
        self.received()
            .into_iter()
            .filter_map(|m| match m {
                Message::Sample(s) => Some(s),
                _ => None,
            })
            .collect()
    }
}
