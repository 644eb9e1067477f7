//! Property tests: no input panics the firmware, and no input drives a motor without a valid Command in force.
#![allow(clippy::unwrap_used)]

mod support;

use arm_protocol::{
    Command, Decoder, FLAG_ENABLE, Hello, Message, PROTOCOL_VERSION, STATUS_ENABLED, encode,
};
use proptest::prelude::*;
use support::Rig;

/// What the firmware should believe, rebuilt from the bytes it consumed with an independent decoder.
struct Shadow {
    dec: Decoder,
    session: bool,
    /// The last valid Command of this session and when it arrived.
    cmd: Option<(u64, Command)>,
    disconnects: u64,
    checked: usize,
}

impl Shadow {
    fn new() -> Self {
        Self {
            dec: Decoder::new(),
            session: false,
            cmd: None,
            disconnects: 0,
            checked: 0,
        }
    }

    fn consumed(&mut self, now: u64, bytes: &[u8]) {
        let (mut session, mut cmd) = (self.session, self.cmd);
        self.dec.decode(bytes, |m| match m {
            Message::Hello(h) => {
                session = h.version == PROTOCOL_VERSION;
                cmd = None;
            }
            Message::Command(c) if session => cmd = Some((now, c)),
            _ => {}
        });
        (self.session, self.cmd) = (session, cmd);
    }

    /// Poll the rig at `now` and check every motor call it made against what is in force.
    fn poll(&mut self, r: &mut Rig, now: u64) -> Result<(), TestCaseError> {
        let before: Vec<u8> = r.line.rx.iter().copied().collect();
        r.poll_at(now);
        if r.fw.stats().disconnects != self.disconnects {
            self.disconnects = r.fw.stats().disconnects;
            // The firmware forgets its partial frame and its session on a DTR drop.
            self.dec.reset();
            self.session = false;
            self.cmd = None;
        }
        let used = before.len() - r.line.rx.len();
        self.consumed(now, &before[..used]);
        let drives = &r.fw.board().drives;
        for d in &drives[self.checked..] {
            if !d.enable {
                prop_assert_eq!(d.duty, [0; 3], "disabled drivers get no duty");
                continue;
            }
            let in_force = self.session.then_some(self.cmd).flatten();
            let Some((at, c)) = in_force else {
                return Err(TestCaseError::fail(format!(
                    "{d:?} enabled without a valid Command"
                )));
            };
            prop_assert!(c.flags & FLAG_ENABLE != 0, "{d:?} from {c:?}");
            prop_assert_eq!(d.duty, c.duty.map(|x| x.max(-i16::MAX)));
            prop_assert!(d.now_us - at <= 50_000, "{d:?} past the watchdog of {at}");
        }
        self.checked = drives.len();
        // What the firmware says agrees with what it did.
        let st = r.fw.stats();
        prop_assert_eq!(st.enabled, r.fw.board().last().enable);
        Ok(())
    }
}

#[derive(Clone, Debug)]
enum Op {
    Bytes(Vec<u8>),
    Hello(u8),
    Command(u16, [i16; 3], u8),
    Wait(u32),
    Dtr(bool),
    Room(usize),
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        3 => proptest::collection::vec(any::<u8>(), 0..80).prop_map(Op::Bytes),
        1 => prop_oneof![Just(PROTOCOL_VERSION), any::<u8>()].prop_map(Op::Hello),
        3 => (any::<u16>(), any::<[i16; 3]>(), any::<u8>()).prop_map(|(s, d, f)| Op::Command(s, d, f)),
        3 => (0u32..70_000).prop_map(Op::Wait),
        1 => any::<bool>().prop_map(Op::Dtr),
        1 => prop_oneof![Just(usize::MAX), 0usize..40].prop_map(Op::Room),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Random bytes at random times: no panic, and the motors stay off unless
    /// the bytes happen to hold a valid Hello and Command (checked independently).
    #[test]
    fn random_bytes_never_panic_nor_enable_the_motors(
        chunks in proptest::collection::vec((proptest::collection::vec(any::<u8>(), 0..64), 0u32..3000), 0..64)
    ) {
        let mut r = Rig::new();
        let mut sh = Shadow::new();
        let mut now = 0u64;
        for (bytes, wait) in chunks {
            r.line.rx.extend(bytes);
            now += u64::from(wait);
            sh.poll(&mut r, now)?;
        }
        let enabled = r.fw.board().drives.iter().any(|d| d.enable);
        prop_assert!(!enabled || sh.cmd.is_some());
    }

    /// Valid frames mixed with garbage, stalls, DTR drops and a full line: a
    /// motor is driven only with the duties of the valid, enabling Command in
    /// force, never past the watchdog, and every sample's ENABLED bit tells the truth.
    #[test]
    fn motors_follow_only_the_valid_command_in_force(ops in proptest::collection::vec(op(), 0..80)) {
        let mut r = Rig::new();
        let mut sh = Shadow::new();
        let mut now = 0u64;
        for op in ops {
            match op {
                Op::Bytes(b) => r.line.rx.extend(b),
                Op::Hello(version) => r.send(Message::Hello(Hello { version })),
                Op::Command(seq, duty, flags) => r.send(Message::Command(Command { seq, duty, flags })),
                Op::Wait(us) => now += u64::from(us),
                Op::Dtr(up) => r.line.dtr = up,
                Op::Room(n) => r.line.room = n,
            }
            sh.poll(&mut r, now)?;
            now += 1000;
            sh.poll(&mut r, now)?;
            for s in r.samples() {
                // A sample says ENABLED exactly when the drivers were on at its tick.
                let d = r.fw.board().drives.iter().rev().find(|d| u64::from(d.now_us as u32) == u64::from(s.time_us));
                if let Some(d) = d {
                    prop_assert_eq!(s.status & STATUS_ENABLED != 0, d.enable);
                }
            }
        }
        // And a clean Hello then Command always brings the motors up.
        r.line.dtr = true;
        r.line.room = usize::MAX;
        r.line.rx.clear();
        let mut flush = Vec::new();
        flush.push(0);
        encode(&Message::Hello(Hello { version: PROTOCOL_VERSION }), &mut flush);
        encode(&Message::Command(Command { seq: 1, duty: [1, 2, 3], flags: FLAG_ENABLE }), &mut flush);
        r.line.rx.extend(flush);
        sh.poll(&mut r, now + 1)?;
        sh.poll(&mut r, now + 2000)?;
        prop_assert_eq!(r.fw.board().last().duty, [1, 2, 3]);
    }
}
