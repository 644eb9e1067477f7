//! The arm link over real pseudo-terminals against the emulated firmware.
#![allow(clippy::unwrap_used)]

mod common;

use common::{SpinArm, temp_dir, wait_until};
use drivers::arm::link::{ArmLink, ArmLinkConfig};
use drivers::arm::{STATUS_ENABLED, STATUS_WATCHDOG};
use sim::emu::firmware::{Firmware, FirmwareConfig};
use std::time::{Duration, Instant};

const HANG: Duration = Duration::from_secs(5);

fn start(link_path: Option<std::path::PathBuf>) -> (Firmware, ArmLink) {
    let fw = Firmware::spawn(
        SpinArm::new(),
        FirmwareConfig {
            link_path,
            ..FirmwareConfig::default()
        },
    )
    .unwrap();
    let link = ArmLink::spawn(ArmLinkConfig::new(fw.path().unwrap())).unwrap();
    assert!(wait_until(HANG, || link.health().up), "link never came up");
    (fw, link)
}

#[test]
fn round_trip_at_1khz_loses_nothing() {
    let (fw, link) = start(None);
    assert_eq!(link.firmware().unwrap().rate_hz, 1000);
    // Two seconds of 1 kHz commands from a "control loop" thread.
    let period = Duration::from_millis(1);
    let t0 = Instant::now();
    let mut next = t0;
    let mut last_seen = None;
    let mut fresh = 0u32;
    while t0.elapsed() < Duration::from_secs(2) {
        link.send([0.25, -0.5, 0.0], true);
        if let Some(r) = link.latest()
            && last_seen != Some(r.value.sample.seq)
        {
            fresh += 1;
            last_seen = Some(r.value.sample.seq);
        }
        next += period;
        if let Some(d) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
    }
    // Everything the firmware had put on the line by now arrives, and the only
    // sequence gaps are samples the firmware itself could not write (none, unless
    // the machine is so loaded that the reader stalls for the whole pty buffer).
    let sent = fw.stats().samples_sent;
    assert!(wait_until(HANG, || link.health().frames >= sent));
    let h = link.health();
    let s = fw.stats();
    assert_eq!(h.lost, s.tx_dropped, "{h:?} {s:?}");
    assert_eq!(
        h.crc_errors + h.framing_errors + h.malformed + h.stale,
        0,
        "{h:?}"
    );
    // The firmware ran at 1 kHz: every tick was served or counted as skipped.
    assert!(s.ticks + s.missed_ticks >= 1900, "{s:?}");
    assert!(h.frames > 0 && fresh > 0, "{h:?} fresh {fresh}");
    // Every frame the link wrote reached the firmware intact.
    assert!(wait_until(HANG, || {
        let s = fw.stats();
        s.commands + s.hellos == link.health().sent
    }));
    assert_eq!(fw.stats().rx_crc_errors, 0);
    // The duties arrive and move the plant; the firmware echoes the command seq.
    assert!(wait_until(HANG, || {
        link.send([0.25, -0.5, 0.0], true);
        let s = fw.stats();
        s.enabled && (s.duty[0] - 0.25).abs() < 1e-4 && (s.duty[1] + 0.5).abs() < 1e-4
    }));
    assert!(wait_until(HANG, || {
        link.send([0.25, -0.5, 0.0], true);
        let r = link.latest().unwrap().value;
        r.sample.status & STATUS_ENABLED != 0 && r.joints.qd[0] > 0.0 && r.joints.qd[1] < 0.0
    }));
    let r = link.latest().unwrap().value;
    assert!(r.joints.q[0] > 0.0 && r.joints.q[1] < 0.0, "{r:?}");
    assert_eq!(r.joints.grip, Some(true));
}

#[test]
fn watchdog_zeroes_the_motors_when_commands_stop() {
    let (fw, link) = start(None);
    assert!(wait_until(HANG, || {
        link.send([0.5, 0.5, 0.5], true);
        fw.stats().enabled
    }));
    let trips = fw.stats().watchdog_trips;
    // No more commands: the firmware zeroes the motors by itself and says so.
    assert!(wait_until(HANG, || fw.stats().watchdog_active));
    let s = fw.stats();
    assert_eq!(s.duty, [0.0; 3]);
    assert!(!s.enabled);
    assert!(s.watchdog_trips > trips);
    assert!(wait_until(HANG, || {
        link.latest().unwrap().value.sample.status & STATUS_WATCHDOG != 0
    }));
    // The link itself stays up: samples keep coming.
    assert!(wait_until(HANG, || link.health().up));
    // Commands again: the watchdog releases.
    assert!(wait_until(HANG, || {
        link.send([0.1, 0.0, 0.0], true);
        !fw.stats().watchdog_active && fw.stats().enabled
    }));
}

#[test]
fn crc_errors_and_line_noise_are_counted_and_survived() {
    let (fw, link) = start(None);
    fw.corrupt_next(7);
    assert!(wait_until(HANG, || fw.stats().corrupted == 7));
    assert!(wait_until(HANG, || link.health().crc_errors == 7));
    fw.inject(&[0x13; 100]); // longer than any frame, no delimiter
    fw.inject(&[0x02, 0x55, 0x00]); // a short bogus frame
    assert!(wait_until(HANG, || {
        let h = link.health();
        h.framing_errors + h.malformed >= 1
    }));
    let before = link.health().frames;
    assert!(wait_until(HANG, || link.health().frames > before + 50));
    assert!(wait_until(HANG, || link.health().up));
    let h = link.health();
    assert_eq!(h.crc_errors, 7);
    assert_eq!(h.framing_errors, 1, "{h:?}");
    // A corrupted frame costs only itself, and the noise merged into its own
    // delimited junk: the only sequence gaps are the seven damaged samples
    // (and any the firmware could not write at all, on a badly stalled machine).
    assert!(
        wait_until(HANG, || link.health().lost == 7 + fw.stats().tx_dropped),
        "{:?} {:?}",
        link.health(),
        fw.stats()
    );
}

#[test]
fn unplug_marks_down_and_replug_reconnects_without_restart() {
    let dir = temp_dir("replug");
    let link_path = dir.join("teensy");
    let (fw, link) = start(Some(link_path.clone()));
    assert!(wait_until(HANG, || {
        link.send([0.2, 0.0, 0.0], true);
        fw.stats().enabled
    }));

    fw.unplug();
    assert!(!link_path.exists(), "unplugging removes the device name");
    assert!(wait_until(HANG, || !link.health().up), "link must go down");
    let h = link.health();
    assert!(!h.connected);
    let age = link.latest().unwrap().age;
    std::thread::sleep(Duration::from_millis(30));
    assert!(
        link.latest().unwrap().age > age,
        "the last sample only ages"
    );
    // Meanwhile the firmware, hearing nothing, has zeroed the motors.
    assert!(wait_until(HANG, || fw.stats().watchdog_active));

    fw.replug().unwrap();
    assert!(wait_until(HANG, || link.health().up), "link must come back");
    let h = link.health();
    assert_eq!(h.reconnects, 1);
    // The new session starts disabled: the old command is not replayed.
    assert!(!fw.stats().enabled);
    assert!(wait_until(HANG, || {
        link.send([0.3, 0.0, 0.0], true);
        fw.stats().enabled
    }));
    drop(link);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn dropping_the_handle_disables_the_motors_at_once() {
    let (fw, link) = start(None);
    assert!(wait_until(HANG, || {
        link.send([0.4, 0.4, 0.4], true);
        fw.stats().enabled
    }));
    let commands = fw.stats().commands;
    drop(link);
    // A final disabling command, not the watchdog, switched the motors off.
    assert!(wait_until(HANG, || fw.stats().commands > commands));
    let s = fw.stats();
    assert!(!s.enabled && !s.watchdog_active, "{s:?}");
    assert_eq!(s.duty, [0.0; 3]);
}

#[test]
fn missing_port_is_down_and_comes_up_when_it_appears() {
    let dir = temp_dir("late");
    let path = dir.join("teensy");
    let mut cfg = ArmLinkConfig::new(&path);
    cfg.reconnect_interval = Duration::from_millis(20);
    let link = ArmLink::spawn(cfg).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    assert!(!link.health().up);
    assert!(link.latest().is_none());
    let _fw = Firmware::spawn(
        SpinArm::new(),
        FirmwareConfig {
            link_path: Some(path),
            ..FirmwareConfig::default()
        },
    )
    .unwrap();
    assert!(wait_until(HANG, || link.health().up));
    drop(link);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_firmware_speaking_another_version_keeps_the_link_down() {
    use drivers::arm::{Decoder, HelloAck, Message, Sample, encode};
    use drivers::serialport::{SerialPort, TTYPort};
    use std::io::{Read, Write};
    // A hand-written far end: answers every Hello with version 2, then streams anyway.
    let (mut master, slave) = TTYPort::pair().unwrap();
    let path = slave.name().unwrap();
    drop(slave);
    master.set_timeout(Duration::from_millis(5)).unwrap();
    let link = ArmLink::spawn(ArmLinkConfig::new(&path)).unwrap();
    let mut dec = Decoder::new();
    let mut buf = [0u8; 256];
    let mut hellos = 0;
    let t0 = Instant::now();
    let mut seq = 0u16;
    while t0.elapsed() < Duration::from_millis(400) {
        if let Ok(n) = master.read(&mut buf) {
            let mut msgs = Vec::new();
            dec.decode(&buf[..n], |m| msgs.push(m));
            for m in msgs {
                if let Message::Hello(_) = m {
                    hellos += 1;
                    let mut out = Vec::new();
                    let ack = HelloAck {
                        version: 2,
                        firmware: 9,
                        rate_hz: 1000,
                        watchdog_ms: 50,
                    };
                    encode(&Message::HelloAck(ack), &mut out);
                    master.write_all(&out).unwrap();
                }
            }
        }
        seq = seq.wrapping_add(1);
        let mut out = Vec::new();
        let s = Sample {
            seq,
            time_us: u32::from(seq) * 1000,
            counts: [0; 3],
            grip: 0,
            status: 0,
            cmd_seq: 0,
        };
        encode(&Message::Sample(s), &mut out);
        let _ = master.write_all(&out);
        link.send([1.0; 3], true); // must never reach this firmware
    }
    let h = link.health();
    assert!(hellos >= 2, "the gateway keeps asking: {hellos}");
    assert!(h.version_mismatch && !h.up && !h.connected, "{h:?}");
    assert_eq!(h.frames, 0);
    assert!(
        h.foreign > 0,
        "samples outside a session are dropped: {h:?}"
    );
    assert!(link.latest().is_none());
    assert_eq!(link.firmware().unwrap().version, 2);
    // Nothing but Hello frames came from the gateway: no command was sent.
    assert_eq!(dec.stats().frames, hellos);
}
