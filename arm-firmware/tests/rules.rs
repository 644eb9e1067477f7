//! Every "Firmware requirements" rule of `docs/protocols/arm.md`, on a virtual bench (clock by hand, line in memory).
#![allow(clippy::unwrap_used)]

mod support;

use arm_firmware::{GRIP_MAX, Session as _, WRITE_WAIT_US};
use arm_protocol::{
    Command, FLAG_ENABLE, Hello, MAX_FRAME, Message, PROTOCOL_VERSION, STATUS_ENABLED,
    STATUS_GRIP_ABSENT, STATUS_OVERRUN, STATUS_WATCHDOG, cobs, raw_frame,
};
use support::{Drive, Rig};

/// A session up at 500 µs, its HelloAck taken off the line.
fn session() -> Rig {
    let mut r = Rig::new();
    r.hello();
    r.poll_at(500);
    assert!(matches!(r.received()[..], [Message::HelloAck(_)]));
    r
}

#[test]
fn rule1_silent_until_hello_then_a_sample_per_tick_and_missed_ticks_skipped_and_flagged() {
    let mut r = Rig::new();
    r.fw.board_mut().counts = [1, 2, 3];
    r.fw.board_mut().grip = None;
    r.poll_at(1000);
    assert!(r.samples().is_empty(), "no session, no samples");
    r.hello();
    r.poll_at(1500);
    assert_eq!(r.received(), [Message::HelloAck(r.fw.hello_ack())]);
    assert_eq!(r.fw.poll_timeout(0), Some(2000));
    r.poll_at(2000);
    let s = r.samples();
    assert_eq!(s.len(), 1);
    assert_eq!((s[0].seq, s[0].time_us, s[0].counts), (1, 2000, [1, 2, 3]));
    assert_eq!(s[0].status, STATUS_GRIP_ABSENT);
    // A stall of 4.5 ms: one tick runs, four are skipped, the next sample says so.
    r.poll_at(7500);
    let s = r.samples();
    assert_eq!(s.len(), 1, "no burst");
    assert_eq!(s[0].seq, 2);
    assert!(s[0].status & STATUS_OVERRUN != 0);
    assert_eq!(
        r.fw.poll_timeout(0),
        Some(8000),
        "back on the absolute deadlines"
    );
    let st = r.fw.stats();
    assert_eq!((st.ticks, st.missed_ticks, st.samples_sent), (3, 4, 2));
    r.poll_at(8000);
    assert_eq!(r.samples()[0].status & STATUS_OVERRUN, 0);
    // Watchdog from the Hello: no command for 50 ms.
    r.poll_at(51_000);
    assert!(!r.fw.stats().watchdog_active);
    r.poll_at(52_000);
    assert!(r.fw.stats().watchdog_active);
    assert_eq!(r.fw.stats().watchdog_trips, 1);
}

#[test]
fn rule1_deadlines_are_absolute_so_a_late_poll_does_not_slow_the_rate() {
    let mut r = session();
    // Polled every 300 µs: each tick runs up to 299 µs late, yet the next is
    // due on the millisecond grid, so 3 s give 3000 samples, none skipped.
    r.run_to(3_000_100, 300);
    let s = r.samples();
    assert_eq!(s.len(), 3000);
    assert!(s.windows(2).all(|w| w[1].seq == w[0].seq.wrapping_add(1)));
    assert!(s.iter().all(|x| x.status & STATUS_OVERRUN == 0));
    assert_eq!(r.fw.stats().missed_ticks, 0);
    for x in &s {
        assert!(x.time_us % 1000 < 300, "sample at {} µs", x.time_us);
    }
}

#[test]
fn rule2_watchdog_from_the_last_valid_command_and_bad_frames_do_not_feed_it() {
    let mut r = session();
    r.command(1, [1000, -2000, 3000], true);
    r.poll_at(1000);
    assert_eq!(
        r.fw.board().last(),
        Drive {
            now_us: 1000,
            duty: [1000, -2000, 3000],
            enable: true
        }
    );
    let s = r.samples();
    assert_eq!(
        (s[0].status & STATUS_ENABLED, s[0].cmd_seq),
        (STATUS_ENABLED, 1)
    );
    // A command with a damaged CRC at 10 ms: counted, not applied, not feeding the watchdog.
    let mut raw = [0u8; MAX_FRAME];
    let n = raw_frame(
        &Message::Command(Command {
            seq: 2,
            duty: [0; 3],
            flags: FLAG_ENABLE,
        }),
        &mut raw,
    );
    raw[1] ^= 0x01; // the seq: COBS framing intact, the CRC no longer matches
    let mut bad = Vec::new();
    cobs::encode(&raw[..n], &mut bad);
    r.run_to(10_000, 1000);
    r.line.rx.extend(bad);
    r.run_to(51_000, 1000);
    assert_eq!(r.fw.stats().rx_crc_errors, 1);
    assert!(
        r.fw.stats().enabled,
        "50 ms after the command is not yet over it"
    );
    r.samples();
    r.poll_at(52_000);
    let st = r.fw.stats();
    assert!(st.watchdog_active && !st.enabled && st.watchdog_trips == 1);
    assert_eq!(r.fw.board().last().duty, [0; 3]);
    assert!(!r.fw.board().last().enable);
    let s = r.samples();
    assert_eq!(
        s[0].status & (STATUS_WATCHDOG | STATUS_ENABLED),
        STATUS_WATCHDOG
    );
    // WATCHDOG stays set while it lasts; a valid command clears it.
    r.run_to(60_000, 1000);
    assert!(r.samples().iter().all(|x| x.status & STATUS_WATCHDOG != 0));
    r.command(3, [7; 3], true);
    r.poll_at(61_000);
    let s = r.samples();
    assert_eq!(
        s[0].status & (STATUS_WATCHDOG | STATUS_ENABLED),
        STATUS_ENABLED
    );
    assert_eq!(r.fw.board().last().duty, [7; 3]);
}

#[test]
fn rule3_duties_apply_only_with_enable() {
    let mut r = session();
    r.command(1, [5000, 5000, 5000], false);
    r.poll_at(1000);
    let d = r.fw.board().last();
    assert_eq!(
        (d.duty, d.enable),
        ([0; 3], false),
        "held off whatever the duties"
    );
    let s = r.samples();
    assert_eq!((s[0].status & STATUS_ENABLED, s[0].cmd_seq), (0, 1));
    // −32768 reads as −1, like −32767: the drivers see a symmetric range.
    r.command(2, [i16::MIN, i16::MAX, 0], true);
    r.poll_at(2000);
    assert_eq!(r.fw.board().last().duty, [-32767, 32767, 0]);
}

#[test]
fn rule4_hello_at_any_time_answers_resets_and_disables_at_once() {
    let mut r = Rig::new();
    // A command from before any Hello is never applied.
    r.command(9, [100; 3], true);
    r.poll_at(1000);
    assert_eq!(r.fw.stats().commands, 0);
    r.hello();
    r.command(1, [100; 3], true);
    r.run_to(20_000, 1000);
    assert!(r.fw.stats().enabled);
    assert_eq!(r.samples().last().unwrap().seq, 19);
    // Mid-tick Hello: answered, motors off right then, not at the next tick.
    r.hello();
    r.poll_at(20_500);
    assert_eq!(r.received(), [Message::HelloAck(r.fw.hello_ack())]);
    assert_eq!(
        r.fw.board().last(),
        Drive {
            now_us: 20_500,
            duty: [0; 3],
            enable: false
        }
    );
    r.poll_at(21_000);
    let s = r.samples();
    // A new session: numbering from 1, the old command not in force.
    assert_eq!(
        (s[0].seq, s[0].cmd_seq, s[0].status & STATUS_ENABLED),
        (1, 0, 0)
    );
    assert_eq!(r.fw.stats().hellos, 2);
    // A Hello of another version is answered with ours, and starts no session.
    r.send(Message::Hello(Hello {
        version: PROTOCOL_VERSION + 1,
    }));
    r.run_to(30_000, 1000);
    let m = r.received();
    assert_eq!(m, [Message::HelloAck(r.fw.hello_ack())]);
    assert_eq!(r.fw.hello_ack().version, PROTOCOL_VERSION);
}

#[test]
fn rule5_a_host_that_does_not_read_costs_samples_not_the_tick() {
    let mut r = session();
    r.command(1, [10; 3], true);
    r.run_to(3000, 1000);
    assert_eq!(r.samples().len(), 3);
    // Full: nothing goes out, each sample is dropped and still numbered.
    r.line.room = 0;
    r.run_to(13_000, 1000);
    assert!(r.line.tx.is_empty());
    assert!(
        r.line.max_wait_us <= WRITE_WAIT_US,
        "waits at most {WRITE_WAIT_US} µs"
    );
    let st = r.fw.stats();
    assert_eq!((st.ticks, st.tx_dropped, st.samples_sent), (13, 10, 3));
    assert!(st.enabled, "the tick, and the motors, ran on");
    // Room for 10 bytes: the next sample goes out cut short; the firmware
    // ends it with a delimiter before the one after, so it costs only itself.
    r.line.room = 10;
    r.poll_at(14_000);
    r.line.room = usize::MAX;
    r.poll_at(15_000);
    let s = r.samples();
    assert_eq!(s.len(), 1);
    assert_eq!(s[0].seq, 15, "13 sent or dropped before it, 14 cut");
    let d = r.host.stats();
    assert_eq!(d.crc_errors + d.framing_errors + d.malformed, 1, "{d:?}");
    assert_eq!(r.fw.stats().tx_dropped, 11);
}

#[test]
fn rule6_dtr_drop_ends_the_session_and_the_clock_and_encoders_run_on() {
    let mut r = session();
    r.command(1, [300; 3], true);
    r.run_to(5000, 1000);
    assert_eq!(r.samples().len(), 5);
    let counts = r.fw.board().counts;
    r.line.dtr = false;
    r.poll_at(5200);
    assert_eq!(
        r.fw.board().last(),
        Drive {
            now_us: 5200,
            duty: [0; 3],
            enable: false
        },
        "motors off as soon as the line drops"
    );
    assert_eq!(r.fw.stats().disconnects, 1);
    // Down: ticks run, nothing is read or written.
    r.hello();
    r.run_to(20_000, 1000);
    assert!(r.line.tx.is_empty());
    assert!(!r.line.rx.is_empty(), "not read while the line is down");
    assert_eq!(r.fw.stats().ticks, 20);
    assert!(!r.fw.stats().enabled);
    // Up again: the queued Hello starts a session; the clock and the counts
    // carried on from where they were (a USB unplug is not a reset).
    r.line.dtr = true;
    r.poll_at(20_100);
    r.poll_at(21_000);
    let m = r.received();
    assert!(matches!(m[0], Message::HelloAck(_)));
    let Message::Sample(s) = m[1] else {
        panic!("{m:?}")
    };
    assert_eq!((s.seq, s.time_us, s.counts), (1, 21_000, counts));
}

#[test]
fn grip_out_of_range_reads_absent() {
    let mut r = session();
    r.fw.board_mut().grip = Some(GRIP_MAX);
    r.poll_at(1000);
    let s = r.samples();
    assert_eq!((s[0].grip, s[0].status & STATUS_GRIP_ABSENT), (GRIP_MAX, 0));
    r.fw.board_mut().grip = Some(GRIP_MAX + 1);
    r.poll_at(2000);
    let s = r.samples();
    assert_eq!(
        (s[0].grip, s[0].status & STATUS_GRIP_ABSENT),
        (0, STATUS_GRIP_ABSENT)
    );
}

#[test]
fn boots_with_the_motors_off() {
    let r = Rig::new();
    assert_eq!(
        r.fw.board().drives,
        [Drive {
            now_us: 0,
            duty: [0; 3],
            enable: false
        }]
    );
}
