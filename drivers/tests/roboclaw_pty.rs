//! The Roboclaw client over a real pseudo-terminal against the emulated Roboclaw.
#![allow(clippy::unwrap_used)]

mod common;

use common::wait_until;
use drivers::roboclaw::client::RoboclawClient;
use drivers::roboclaw::{ENC_BACKWARD, Request, RoboclawError, STATUS_ESTOP, encode_request};
use drivers::serialport::{self, TTYPort};
use sim::emu::roboclaw::{RoboclawConfig, RoboclawEmu};
use std::io::Write;
use std::time::Duration;

const HANG: Duration = Duration::from_secs(5);

fn open(emu: &RoboclawEmu) -> RoboclawClient<TTYPort> {
    let port = serialport::new(emu.path().to_string_lossy(), 115_200)
        .timeout(Duration::from_millis(20))
        .open_native()
        .unwrap();
    RoboclawClient::new(port, 0x80)
        .unwrap()
        .with_timeout(Duration::from_millis(100))
}

#[test]
fn duties_encoders_battery_and_status() {
    let emu = RoboclawEmu::spawn(RoboclawConfig::default()).unwrap();
    let mut rc = open(&emu);
    assert_eq!(rc.version().unwrap(), sim::emu::roboclaw::VERSION);
    assert!((rc.main_battery().unwrap() - 12.1).abs() < 1e-9);
    assert_eq!(rc.status().unwrap() & STATUS_ESTOP, 0);
    rc.duty_both(0.5, -0.25).unwrap();
    assert_eq!(emu.stats().applied, [16384, -8192]);
    assert!(wait_until(HANG, || {
        let (m1, _) = rc.encoder(false).unwrap();
        let (m2, s2) = rc.encoder(true).unwrap();
        m1 > 100 && m2 < -50 && s2 & ENC_BACKWARD != 0
    }));
    rc.duty_m1(0.0).unwrap();
    rc.duty_m2(1.0).unwrap();
    assert_eq!(emu.stats().applied, [0, 32767]);
    assert_eq!(emu.stats().crc_errors, 0);
}

#[test]
fn a_bad_packet_gets_no_reply_and_the_next_one_works() {
    let emu = RoboclawEmu::spawn(RoboclawConfig::default()).unwrap();
    let mut rc = open(&emu).with_retries(0);
    let mut bad = Vec::new();
    encode_request(0x80, &Request::DutyM1(30000), &mut bad).unwrap();
    bad[3] ^= 0x01;
    rc.port_mut().write_all(&bad).unwrap();
    assert!(wait_until(HANG, || emu.stats().crc_errors == 1));
    assert_eq!(emu.stats().applied, [0, 0], "a bad packet changes nothing");
    drop(rc);
    // A client talking to an address nobody answers times out cleanly.
    let port = serialport::new(emu.path().to_string_lossy(), 115_200)
        .open_native()
        .unwrap();
    let mut other = RoboclawClient::new(port, 0x81)
        .unwrap()
        .with_timeout(Duration::from_millis(30))
        .with_retries(0);
    assert_eq!(other.status(), Err(RoboclawError::Timeout));
    drop(other);
    let mut rc = open(&emu);
    rc.duty_m1(0.1).unwrap();
    assert_eq!(emu.stats().applied[0], 3277);
}

#[test]
fn serial_timeout_and_latching_estop_stop_the_motors() {
    let emu = RoboclawEmu::spawn(RoboclawConfig::default()).unwrap();
    let mut rc = open(&emu);
    rc.set_serial_timeout(Duration::from_millis(100)).unwrap();
    assert_eq!(emu.stats().serial_timeout, Duration::from_millis(100));
    rc.duty_both(0.3, 0.3).unwrap();
    assert_eq!(emu.stats().applied, [9830, 9830]);
    // The gateway goes quiet: the Roboclaw stops the motors by itself.
    assert!(wait_until(HANG, || emu.stats().timed_out));
    assert_eq!(emu.stats().applied, [0, 0]);
    // Traffic again: a read does not restart the motors; only a new duty command does.
    rc.status().unwrap();
    assert!(!emu.stats().timed_out);
    assert_eq!(emu.stats().applied, [0, 0]);
    rc.duty_both(0.3, 0.3).unwrap();
    assert_eq!(emu.stats().applied, [9830, 9830]);

    // E-stop: latched; commands are acknowledged but do not move the motors.
    emu.estop();
    assert!(wait_until(HANG, || emu.stats().applied == [0, 0]));
    assert_ne!(rc.status().unwrap() & STATUS_ESTOP, 0);
    rc.duty_both(1.0, 1.0).unwrap();
    assert_eq!(emu.stats().applied, [0, 0]);
    assert!(emu.stats().estop);
    emu.power_cycle();
    assert!(wait_until(HANG, || !emu.stats().estop));
    assert_eq!(rc.status().unwrap() & STATUS_ESTOP, 0);
}

#[test]
fn bad_address_is_refused_before_anything_is_sent() {
    let emu = RoboclawEmu::spawn(RoboclawConfig::default()).unwrap();
    let port = serialport::new(emu.path().to_string_lossy(), 115_200)
        .open_native()
        .unwrap();
    assert!(matches!(
        RoboclawClient::new(port, 0x7F),
        Err(RoboclawError::BadAddress(0x7F))
    ));
}
