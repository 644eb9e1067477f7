//! The gateway's arm session against the emulated firmware's session, byte for byte, in virtual time.
#![allow(clippy::unwrap_used)]

mod pair;

use drivers::arm::session::CloseStatus;
use drivers::arm::{
    Decoder, HelloAck, Message, PROTOCOL_VERSION, STATUS_ENABLED, STATUS_WATCHDOG, encode,
};
use drivers::session::Session as _;
use pair::{Pair, SpinArm};
use sim::emu::firmware::{ClockFault, FirmwareSession, FirmwareTiming, SampleFault};
use std::time::Duration;

const MS: Duration = Duration::from_millis(1);

fn up() -> Pair<SpinArm> {
    let mut p = Pair::new(SpinArm::new());
    p.advance(5 * MS);
    assert!(p.gw.health(p.now()).up, "{:?}", p.gw.health(p.now()));
    p
}

#[test]
fn handshake_then_samples_at_1khz() {
    let mut p = Pair::new(SpinArm::new());
    assert!(!p.gw.health(p.now()).up);
    p.advance(2 * MS);
    // One Hello, one HelloAck, then a sample every tick.
    assert_eq!(p.fw.stats().hellos, 1);
    assert_eq!(p.gw.firmware().unwrap(), p.fw.hello_ack());
    assert!(p.gw.health(p.now()).connected);
    p.advance(Duration::from_secs(1));
    let h = p.gw.health(p.now());
    let s = p.fw.stats();
    assert!(h.up && !h.version_mismatch);
    assert_eq!(h.frames, s.samples_sent, "{h:?} {s:?}");
    assert!(s.samples_sent >= 1000, "{s:?}");
    assert_eq!((h.lost, h.stale, h.dropped()), (0, 0, 0), "{h:?}");
    assert!((h.frames_per_s - 1000.0).abs() < 1.0, "{h:?}");
    assert_eq!(s.missed_ticks, 0);
    // Only the one Hello: the link never went down.
    assert_eq!(p.fw.stats().hellos, 1);
    assert_eq!(h.sent, 1);
}

#[test]
fn a_firmware_speaking_another_version_gets_no_commands() {
    let mut p = Pair::new(SpinArm::new());
    // The line rewrites every HelloAck to version 2: a firmware of another protocol.
    p.mangle = Some(Box::new(|chunk| {
        let mut dec = Decoder::new();
        let mut msgs = Vec::new();
        dec.decode(chunk, |m| msgs.push(m));
        if let [Message::HelloAck(a)] = msgs[..] {
            chunk.clear();
            let other = HelloAck {
                version: PROTOCOL_VERSION + 1,
                ..a
            };
            encode(&Message::HelloAck(other), chunk);
        }
    }));
    p.run_ms(400, Some(([1.0; 3], true)));
    let h = p.gw.health(p.now());
    assert!(h.version_mismatch && !h.up && !h.connected, "{h:?}");
    assert_eq!(h.frames, 0);
    assert!(
        h.foreign > 300,
        "samples outside a session are dropped: {h:?}"
    );
    assert!(p.gw.latest(p.now()).is_none());
    // The gateway keeps asking, every 100 ms (0, 100, … 400), and sends nothing else.
    assert_eq!(p.fw.stats().hellos, 5);
    assert!(p.commands_sent().is_empty());
    assert_eq!(p.fw.stats().commands, 0);
}

#[test]
fn commands_reach_the_motors_once_each() {
    let mut p = up();
    p.run_ms(100, Some(([0.25, -0.5, 0.0], true)));
    let s = p.fw.stats();
    assert!(s.enabled && !s.watchdog_active, "{s:?}");
    assert!((s.duty[0] - 0.25).abs() < 1e-4 && (s.duty[1] + 0.5).abs() < 1e-4);
    // One command per control period, numbered 1, 2, 3, … and each written once.
    let sent = p.commands_sent();
    assert_eq!(sent.len(), 100);
    assert!(sent.iter().zip(1..).all(|(c, k)| c.seq == k));
    assert_eq!(s.commands, 100);
    let r = p.gw.latest(p.now()).unwrap().value;
    assert_eq!(
        r.sample.cmd_seq, 100,
        "the firmware echoes the last command"
    );
    assert!(r.sample.status & STATUS_ENABLED != 0);
    assert!(r.joints.qd[0] > 0.0 && r.joints.qd[1] < 0.0, "{r:?}");
    assert_eq!(r.joints.grip, Some(true));
}

#[test]
fn watchdog_zeroes_the_motors_when_commands_stop_and_nothing_is_repeated() {
    let mut p = up();
    p.run_ms(20, Some(([0.5; 3], true)));
    assert!(p.fw.stats().enabled);
    let commands = p.commands_sent().len();
    // The control loop stalls: no more set_command. The last one went out 1 ms ago.
    p.run_ms(49, None);
    assert!(p.fw.stats().enabled, "50 ms is within the watchdog");
    p.run_ms(2, None);
    let s = p.fw.stats();
    assert!(s.watchdog_active && !s.enabled, "{s:?}");
    assert_eq!(s.duty, [0.0; 3]);
    assert_eq!(s.watchdog_trips, 1);
    p.run_ms(200, None);
    // The gateway never repeated the stale command, and the link stayed up.
    assert_eq!(p.commands_sent().len(), commands);
    let h = p.gw.health(p.now());
    assert!(h.up, "{h:?}");
    assert_eq!(h.sent as usize, 1 + commands, "one Hello and the commands");
    let r = p.gw.latest(p.now()).unwrap().value;
    assert!(r.sample.status & STATUS_WATCHDOG != 0);
    // Commands again: the watchdog releases.
    p.run_ms(2, Some(([0.1, 0.0, 0.0], true)));
    let s = p.fw.stats();
    assert!(!s.watchdog_active && s.enabled, "{s:?}");
}

#[test]
fn garbage_and_truncated_frames_are_counted_and_never_acted_on() {
    let mut p = up();
    p.run_ms(10, Some(([0.2, 0.0, 0.0], true)));
    let before = p.gw.latest(p.now()).unwrap().value;
    // Line noise longer than any frame, a short bogus frame, and a sample cut short.
    let now = p.now();
    p.gw.handle_input(now, &[0x13; 100]);
    p.gw.handle_input(now, &[0x00, 0x02, 0x55, 0x00]);
    let mut k = 0;
    p.mangle = Some(Box::new(move |chunk| {
        k += 1;
        if k == 10 {
            chunk.truncate(12);
            chunk.push(0);
        }
    }));
    p.fw.corrupt_next(3);
    p.run_ms(20, Some(([0.2, 0.0, 0.0], true)));
    let h = p.gw.health(p.now());
    assert!(h.crc_errors >= 3, "{h:?}");
    // Noise, bogus frame, three corrupted and one cut sample: six frames dropped.
    assert_eq!(h.crc_errors + h.framing_errors + h.malformed, 6, "{h:?}");
    // Each damaged frame cost only itself: 1 truncated + 3 corrupted samples lost.
    assert_eq!(h.lost, 4, "{h:?}");
    assert!(h.up);
    let after = p.gw.latest(p.now()).unwrap().value;
    assert!(after.sample.seq > before.sample.seq);
    // Every accepted sample is a real one: counts only ever rise at the commanded speed.
    assert!(after.sample.counts[0] >= before.sample.counts[0]);
    assert_eq!(after.sample.counts[1..], [0, 0]);
    // And nothing the noise looked like reached the firmware as a command.
    assert_eq!(p.fw.stats().commands, 30);
}

#[test]
fn a_restarted_firmware_is_picked_up_by_its_hello() {
    let mut p = up();
    p.run_ms(20, Some(([0.3; 3], true)));
    // Power cycle: a new firmware that knows nothing of the old session.
    let plant = SpinArm::new();
    p.fw = FirmwareSession::new(plant, FirmwareTiming::default(), p.now_us);
    p.run_ms(40, Some(([0.3; 3], true)));
    assert!(p.gw.health(p.now()).up, "still within the silence timeout");
    assert_eq!(
        p.fw.stats().commands,
        0,
        "commands before a Hello are ignored"
    );
    p.run_ms(15, Some(([0.3; 3], true)));
    assert!(!p.gw.health(p.now()).up, "silence: down");
    p.run_ms(200, Some(([0.3; 3], true)));
    let h = p.gw.health(p.now());
    assert!(h.up && h.reconnects == 1, "{h:?}");
    assert_eq!(p.fw.stats().hellos, 1);
    assert!(p.fw.stats().enabled);
    // Its sequence numbers start again at 1: a new session, nothing counted stale.
    assert_eq!(h.stale, 0, "{h:?}");
}

#[test]
fn close_delivers_the_disabling_command_and_sees_its_echo() {
    let mut p = up();
    p.run_ms(20, Some(([0.4; 3], true)));
    assert!(p.fw.stats().enabled);
    p.gw.set_command(p.now(), [0.4; 3], true);
    p.gw.close(p.now());
    assert_eq!(p.gw.close_status(p.now()), CloseStatus::Pending);
    p.advance(2 * MS);
    assert_eq!(p.gw.close_status(p.now()), CloseStatus::Echoed);
    let last = *p.commands_sent().last().unwrap();
    assert!(!last.enabled() && last.duty == [0; 3], "{last:?}");
    let s = p.fw.stats();
    // The last words, not the watchdog, switched the motors off.
    assert!(!s.enabled && !s.watchdog_active, "{s:?}");
    assert_eq!(s.duty, [0.0; 3]);
    assert_eq!(s.cmd_seq, last.seq);
    // After closing nothing more is written.
    p.run_ms(10, Some(([1.0; 3], true)));
    assert_eq!(*p.commands_sent().last().unwrap(), last);
}

#[test]
fn close_times_out_when_the_echo_never_comes() {
    let mut p = up();
    p.mangle = Some(Box::new(Vec::clear)); // the line back to the gateway dies
    p.gw.close(p.now());
    p.advance(49 * MS);
    assert_eq!(p.gw.close_status(p.now()), CloseStatus::Pending);
    p.advance(MS);
    assert_eq!(p.gw.close_status(p.now()), CloseStatus::TimedOut);
    assert!(!p.fw.stats().enabled, "the command still arrived");
}

#[test]
fn sequence_gaps_are_counted_as_lost() {
    let mut p = up();
    let before = (
        p.gw.health(p.now()).frames,
        p.gw.latest(p.now()).unwrap().value.sample.seq,
    );
    // Every tenth sample vanishes on the line.
    let mut k = 0u32;
    p.mangle = Some(Box::new(move |chunk| {
        k += 1;
        if k.is_multiple_of(10) {
            chunk.clear();
        }
    }));
    p.advance(Duration::from_millis(1000));
    let h = p.gw.health(p.now());
    // The 1000th vanished too, but a gap is only seen when the next sample comes.
    assert_eq!(h.lost, 99, "{h:?}");
    let seq = p.gw.latest(p.now()).unwrap().value.sample.seq;
    assert_eq!(h.frames - before.0 + h.lost, u64::from(seq - before.1));
    assert_eq!(h.dropped(), 0, "a gap is not a damaged frame");
    assert!(h.up);
}

/// The gateway's tick, as `server::control` runs it: the arm session's newest
/// reading into the control law, its duties back to the session (enabled
/// unless stopped or faulted). The vehicle side is healthy and idle.
fn control_tick(
    p: &mut Pair<SpinArm>,
    ctl: &mut control_core::Controller,
) -> control_core::Outputs {
    use control_core::{Inputs, State};
    let now = p.now();
    let h = p.gw.health(now);
    let mut inputs = Inputs {
        arm_link_up: h.up,
        arm_clock_stalled: h.clock_stalled,
        ..Inputs::default()
    };
    if let Some(r) = p.gw.latest(now) {
        inputs.q = r.value.joints.q;
        inputs.qd = r.value.joints.qd;
        inputs.step_rate = r.value.step_rate;
        inputs.grip = r.value.joints.grip;
    }
    let out = ctl.step(&inputs, 0.001);
    let motors = !matches!(out.state, State::EStopped | State::Fault);
    p.gw.set_command(now, out.pwm, motors);
    p.advance(MS);
    out
}

#[test]
fn an_overflowed_encoder_count_faults_and_zeroes_car_and_motors() {
    use control_core::plausibility::Implausible;
    use control_core::{Config, Controller, Drive, Mode, Reason, State, VehicleCommand};
    let mut p = up();
    let cfg = Config::default();
    let mut ctl = Controller::new(cfg);
    ctl.set_mode(Mode {
        drive: Drive::Full,
        ..Mode::default()
    });
    // A hand holds the handle at home, then pushes the throttle joint 0.4 rad over 400 ms.
    let counts_per_rad = 4096.0 * 11.2 / std::f64::consts::TAU;
    p.fw.plant_mut().counts_override = Some([0; 3]);
    assert_eq!(control_tick(&mut p, &mut ctl).state, State::Driving);
    let mut out = control_tick(&mut p, &mut ctl);
    for k in 1..=400 {
        let q3 = cfg.signs.speed * 0.4 * f64::from(k) / 400.0;
        p.fw.plant_mut().counts_override = Some([0, 0, (q3 * counts_per_rad).round() as i32]);
        out = control_tick(&mut p, &mut ctl);
    }
    for _ in 0..300 {
        out = control_tick(&mut p, &mut ctl);
    }
    assert_eq!(out.state, State::Driving, "{:?}", out.reason);
    assert!(out.command.v > 0.5, "{:?}", out.command);
    assert!(out.pwm.iter().any(|d| d.abs() > 0.01), "{:?}", out.pwm);
    assert!(p.fw.stats().enabled);

    // A sample with a valid CRC and counts[2] = 2^31 − 1: θ3 ≈ 294 125 rad.
    p.fw.plant_mut().counts_override = Some([0, 0, i32::MAX]);
    let mut faulted = None;
    for _ in 0..500 {
        out = control_tick(&mut p, &mut ctl);
        faulted = faulted.or((out.state == State::Fault).then_some(out));
    }
    let r = p.gw.latest(p.now()).unwrap().value;
    assert_eq!(
        r.sample.counts[2],
        i32::MAX,
        "the sample was accepted as valid"
    );
    assert!((r.joints.q[2] - 294_125.0).abs() < 1.0, "{:?}", r.joints.q);
    let first = faulted.expect("a fault");
    for o in [first, out] {
        assert_eq!(o.state, State::Fault);
        assert_eq!(
            o.reason,
            Reason::ArmImplausible {
                joint: 2,
                check: Implausible::OutOfRange
            }
        );
        assert_eq!(o.command, VehicleCommand::ZERO);
        assert_eq!(o.pwm, [0.0; 3]);
    }
    // What reached the motors: zero duties, drivers disabled.
    let s = p.fw.stats();
    assert!(!s.enabled && !s.watchdog_active, "{s:?}");
    assert_eq!(s.duty, [0.0; 3]);
    let last = *p.commands_sent().last().unwrap();
    assert!(!last.enabled() && last.duty == [0; 3], "{last:?}");
}

/// Encoder counts on joint 2 for `rad` of θ3 in the direction that drives forward.
fn forward_counts(rad: f64) -> i32 {
    let counts_per_rad = 4096.0 * 11.2 / std::f64::consts::TAU;
    (control_core::Config::default().signs.speed * rad * counts_per_rad).round() as i32
}

/// The handle held at home, driving (zero speed); then the firmware sends
/// `fault` for `ms` control ticks. Every output of those ticks, and the rig.
fn attack(
    fault: SampleFault,
    ms: u32,
) -> (
    Pair<SpinArm>,
    control_core::Controller,
    Vec<control_core::Outputs>,
) {
    use control_core::{Config, Controller, Drive, Mode, State};
    let mut p = up();
    let mut ctl = Controller::new(Config::default());
    ctl.set_mode(Mode {
        drive: Drive::Full,
        ..Mode::default()
    });
    // The hand holds the handle at home, whatever the motors do.
    p.fw.plant_mut().counts_override = Some([0; 3]);
    for _ in 0..100 {
        control_tick(&mut p, &mut ctl);
    }
    assert_eq!(control_tick(&mut p, &mut ctl).state, State::Driving);
    p.fw.set_sample_fault(fault);
    let outs = (0..ms).map(|_| control_tick(&mut p, &mut ctl)).collect();
    (p, ctl, outs)
}

/// Not one command but zero reached the car.
fn assert_car_zero(outs: &[control_core::Outputs]) {
    let moving: Vec<_> = outs
        .iter()
        .enumerate()
        .filter(|(_, o)| o.command != control_core::VehicleCommand::ZERO)
        .collect();
    assert!(
        moving.is_empty(),
        "{} commands but zero, the first: {:?}",
        moving.len(),
        moving.first()
    );
}

#[test]
fn a_jump_sent_while_the_arm_clock_stalls_is_refused_and_the_car_gets_zero() {
    use control_core::{Reason, State};
    // The attack: θ3 jumps +1 rad (inside its range) while time_us repeats for 1 s.
    let jump = SampleFault {
        clock: ClockFault::Stalled,
        counts_offset: [0, 0, forward_counts(1.0)],
    };
    let (mut p, mut ctl, outs) = attack(jump, 1000);
    assert_car_zero(&outs);
    // A named fault within 3 samples, and nothing else for the whole second:
    // not the silent link, not the jumped reading (a new handshake takes one
    // sample, which proves nothing of the clock).
    let first = outs.iter().position(|o| o.state == State::Fault).unwrap();
    assert!(first <= 3, "faulted only after {first} ticks");
    for (k, o) in outs.iter().enumerate().skip(first) {
        assert_eq!(
            (o.state, o.reason),
            (State::Fault, Reason::ArmClockStalled),
            "tick {k}"
        );
        assert_eq!(o.pwm, [0.0; 3]);
    }
    let h = p.gw.health(p.now());
    assert!(h.clock > 900 && h.clock_stalled, "{h:?}");
    assert!(p.fw.stats().faulted >= 1000);
    let s = p.fw.stats();
    assert!(!s.enabled && s.duty == [0.0; 3], "motors off: {s:?}");
    // The timer comes back (and the glitch with it): the stall clears, the
    // reading is home again, and driving resumes from there, still at zero.
    p.fw.set_sample_fault(SampleFault::NONE);
    let after: Vec<_> = (0..200).map(|_| control_tick(&mut p, &mut ctl)).collect();
    assert_car_zero(&after);
    let last = after.last().unwrap();
    assert_eq!(last.state, State::Driving, "{:?}", last.reason);
    assert!(!p.gw.health(p.now()).clock_stalled);
}

#[test]
fn a_clock_stepped_back_is_refused_until_it_passes_where_it_was() {
    use control_core::plausibility::Implausible;
    use control_core::{Reason, State};
    // Set back 20 ms, alone: 20 samples refused, a short named fault, then driving again.
    let back = SampleFault {
        clock: ClockFault::Behind(20_000),
        ..SampleFault::NONE
    };
    let (mut p, _, outs) = attack(back, 300);
    assert_car_zero(&outs);
    let reasons: Vec<_> = outs.iter().map(|o| o.reason).collect();
    let stalled = reasons
        .iter()
        .filter(|&&r| r == Reason::ArmClockStalled)
        .count();
    assert!((15..=21).contains(&stalled), "{stalled} stalled ticks");
    assert_eq!(outs.last().unwrap().state, State::Driving);
    let h = p.gw.health(p.now());
    assert!((19..=21).contains(&h.clock) && !h.clock_stalled, "{h:?}");

    // Set back with the jump: refused while the time is behind, and when it
    // is past, the jump shows in the firmware's rate (that clock advances again).
    let (_, _, outs) = attack(
        SampleFault {
            counts_offset: [0, 0, forward_counts(1.0)],
            ..back
        },
        300,
    );
    assert_car_zero(&outs);
    let reasons: Vec<_> = outs.iter().map(|o| o.reason).collect();
    assert!(reasons.contains(&Reason::ArmClockStalled));
    assert!(reasons.contains(&Reason::ArmImplausible {
        joint: 2,
        check: Implausible::TooFast
    }));
    // The handle reads 1 rad off home now: the car waits for it there.
    let last = outs.last().unwrap();
    assert_eq!(
        (last.state, last.reason),
        (State::Disarmed, Reason::WaitingForHome)
    );
}

#[test]
fn a_jump_on_any_clock_is_a_named_fault_and_the_car_gets_zero() {
    use control_core::plausibility::Implausible;
    use control_core::{Reason, State};
    let jump = [0, 0, forward_counts(1.0)];
    // An honest clock: the firmware's rate shows it (1 rad in 1 ms).
    // A clock that leaps a second with it: that rate reads 1 rad/s, but
    // the gateway saw 1 ms pass, so the step is no arm's.
    for (clock, check) in [
        (ClockFault::None, Implausible::TooFast),
        (ClockFault::Ahead(1_000_000), Implausible::Jumped),
    ] {
        let (_, _, outs) = attack(
            SampleFault {
                clock,
                counts_offset: jump,
            },
            300,
        );
        assert_car_zero(&outs);
        let o = outs.iter().find(|o| o.state == State::Fault).unwrap();
        assert_eq!(
            o.reason,
            Reason::ArmImplausible { joint: 2, check },
            "{clock:?}"
        );
        assert_eq!(o.pwm, [0.0; 3]);
        let last = outs.last().unwrap();
        assert_eq!(
            (last.state, last.reason),
            (State::Disarmed, Reason::WaitingForHome),
            "{clock:?}"
        );
    }
}
