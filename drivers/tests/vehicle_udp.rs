//! The vehicle link over real UDP on loopback, against the emulated car endpoint and a raw fake car.
#![allow(clippy::unwrap_used)]

mod common;

use common::{RecordingCar, wait_until};
use control_core::VehicleCommand;
use drivers::vehicle::link::{VehicleLink, VehicleLinkConfig};
use drivers::vehicle::{
    Body, CMD_ESTOP, CMD_HOLD, Header, Packet, Telemetry, decode, encode, new_session_id,
};
use sim::emu::car::{CarEndpoint, CarEndpointConfig};
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

const HANG: Duration = Duration::from_secs(5);

fn loopback_config(car: SocketAddr) -> VehicleLinkConfig {
    VehicleLinkConfig {
        bind: SocketAddr::from(([127, 0, 0, 1], 0)),
        ..VehicleLinkConfig::new(car)
    }
}

#[test]
fn commands_reach_the_plant_and_telemetry_comes_back() {
    let (plant, log) = RecordingCar::new();
    let car = CarEndpoint::spawn(plant, CarEndpointConfig::default()).unwrap();
    let link = VehicleLink::spawn(loopback_config(car.local_addr())).unwrap();
    let cmd = VehicleCommand {
        v: 1.0,
        steer: 0.125,
    };
    assert!(wait_until(HANG, || {
        link.send(cmd, false);
        link.health().up && car.stats().commands >= 20 && link.rtt().is_some()
    }));
    let (got, _) = *log.lock().unwrap().last().unwrap();
    assert_eq!(got, cmd);
    let r = link.latest().unwrap().value.telemetry;
    assert_eq!(r.acc, [0.5, -0.25, 9.75]);
    assert_eq!(r.gyro, [0.0, 0.0, 0.125]);
    assert_eq!(r.count, 3);
    assert_eq!(&r.ranges[..3], &[1.5, 0.25, f64::MAX]);
    assert_eq!(r.wheel_speed, Some(0.75));
    assert_eq!(r.battery, None);
    let h = link.health();
    assert_eq!(h.dropped(), 0, "{h:?}");
    assert_eq!(h.lost, 0, "{h:?}");
    assert_eq!(car.stats().dropped, 0);
    assert!(car.stats().heartbeats >= 1);
}

#[test]
fn silence_marks_the_link_down_and_a_restarted_car_brings_it_back() {
    let (plant, _) = RecordingCar::new();
    let car = CarEndpoint::spawn(plant, CarEndpointConfig::default()).unwrap();
    let addr = car.local_addr();
    let link = VehicleLink::spawn(loopback_config(addr)).unwrap();
    assert!(wait_until(HANG, || link.health().up));
    car.stop();
    // Every snapshot is consistent: never "up" with the last datagram older than the timeout.
    assert!(
        wait_until(HANG, || {
            let h = link.health();
            let age = h.last_frame_age.unwrap();
            assert!(!(h.up && age > Duration::from_millis(100)), "{h:?}");
            !h.up
        }),
        "link must go down"
    );
    let h = link.health();
    assert!(
        h.last_frame_age.unwrap() > Duration::from_millis(100),
        "{h:?}"
    );
    // The car comes back on the same address with a new session: accepted, link up.
    let (plant, _) = RecordingCar::new();
    let car = CarEndpoint::spawn(
        plant,
        CarEndpointConfig {
            bind: addr,
            ..CarEndpointConfig::default()
        },
    )
    .unwrap();
    assert!(wait_until(HANG, || link.health().up), "link must come back");
    assert_eq!(link.health().reconnects, 1);
    assert_eq!(link.health().stale, 0);
    drop(car);
}

#[test]
fn a_stalled_control_loop_sends_hold_and_the_plant_sees_zero() {
    let (plant, log) = RecordingCar::new();
    let car = CarEndpoint::spawn(plant, CarEndpointConfig::default()).unwrap();
    let link = VehicleLink::spawn(loopback_config(car.local_addr())).unwrap();
    link.send(VehicleCommand { v: 2.0, steer: 0.0 }, false);
    assert!(wait_until(HANG, || log
        .lock()
        .unwrap()
        .iter()
        .any(|(c, _)| c.v == 2.0)));
    // No further send(): after command_stale_after the link holds.
    assert!(wait_until(HANG, || {
        car.stats()
            .last_command
            .is_some_and(|c| c.flags & CMD_HOLD != 0)
    }));
    assert_eq!(log.lock().unwrap().last().unwrap().0, VehicleCommand::ZERO);
    // Bad values from the loop are not sent either.
    link.send(
        VehicleCommand {
            v: f64::NAN,
            steer: 0.0,
        },
        false,
    );
    assert!(wait_until(HANG, || {
        link.last_sent()
            .is_some_and(|c| c.flags & CMD_HOLD != 0 && c.speed == 0.0)
    }));
    // E-stop from the loop goes out as e-stop.
    link.send(VehicleCommand { v: 3.0, steer: 0.3 }, true);
    assert!(wait_until(HANG, || {
        car.stats()
            .last_command
            .is_some_and(|c| c.flags & CMD_ESTOP != 0 && c.speed == 0.0)
    }));
}

#[test]
fn dropping_the_handle_sends_estop() {
    let (plant, log) = RecordingCar::new();
    let car = CarEndpoint::spawn(plant, CarEndpointConfig::default()).unwrap();
    let link = VehicleLink::spawn(loopback_config(car.local_addr())).unwrap();
    assert!(wait_until(HANG, || {
        link.send(VehicleCommand { v: 1.0, steer: 0.0 }, false);
        car.stats().commands > 5
    }));
    drop(link);
    assert!(wait_until(HANG, || {
        car.stats()
            .last_command
            .is_some_and(|c| c.flags & CMD_ESTOP != 0)
    }));
    assert_eq!(log.lock().unwrap().last().unwrap().0, VehicleCommand::ZERO);
}

/// A raw socket playing the car, to send exactly the bad traffic we want.
struct FakeCar {
    sock: UdpSocket,
    session: u32,
}

impl FakeCar {
    fn new() -> Self {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.set_read_timeout(Some(Duration::from_millis(500)))
            .unwrap();
        Self {
            sock,
            session: new_session_id(),
        }
    }
    fn telemetry(&self, seq: u32, acc_x: f64) -> Vec<u8> {
        let t = Telemetry {
            acc: [acc_x, 0.0, 9.81],
            ..Telemetry::default()
        };
        let p = Packet {
            header: Header {
                session: self.session,
                seq,
                time_us: u64::from(seq) * 10_000,
            },
            body: Body::Telemetry(t),
        };
        let mut buf = Vec::new();
        encode(&p, &mut buf);
        buf
    }
}

#[test]
fn foreign_truncated_duplicated_and_reordered_datagrams_are_dropped_and_counted() {
    let fake = FakeCar::new();
    let link = VehicleLink::spawn(loopback_config(fake.sock.local_addr().unwrap())).unwrap();
    let gw = link.local_addr();
    // The gateway talks to us: wait for its first command (and learn it is well-formed).
    let mut rx = [0u8; 256];
    let (n, from) = fake.sock.recv_from(&mut rx).unwrap();
    assert_eq!(from.port(), gw.port());
    assert!(matches!(
        decode(&rx[..n]).unwrap().body,
        Body::Command(_) | Body::Heartbeat(_)
    ));

    let send = |b: &[u8]| fake.sock.send_to(b, gw).unwrap();
    let p5 = fake.telemetry(5, 1.0);
    send(&p5);
    assert!(wait_until(HANG, || link.health().frames == 1));
    // Duplicate with different contents, an older one, a truncated one, a foreign one, a bad CRC.
    let dup = fake.telemetry(5, 99.0);
    let old = fake.telemetry(4, 99.0);
    let mut truncated = fake.telemetry(6, 99.0);
    truncated.truncate(truncated.len() - 3);
    let mut foreign = fake.telemetry(7, 99.0);
    foreign[0] = b'X';
    let mut bad_crc = fake.telemetry(8, 99.0);
    bad_crc[25] ^= 0x40;
    let mut nan = fake.telemetry(9, 0.0);
    nan[20..24].copy_from_slice(&f32::NAN.to_le_bytes());
    let nan_fixed = {
        let l = nan.len() - 4;
        let crc = drivers::crc::crc32(&nan[..l]);
        nan[l..].copy_from_slice(&crc.to_le_bytes());
        nan
    };
    for b in [&dup, &old, &truncated, &foreign, &bad_crc, &nan_fixed] {
        send(b);
    }
    // And a valid datagram from a stranger's address.
    let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
    stranger.send_to(&fake.telemetry(50, 99.0), gw).unwrap();
    assert!(wait_until(HANG, || link.health().dropped() == 7));
    let h = link.health();
    assert_eq!(h.stale, 2, "{h:?}");
    assert_eq!(h.framing_errors, 1, "{h:?}");
    assert_eq!(h.foreign, 2, "{h:?}");
    assert_eq!(h.crc_errors, 1, "{h:?}");
    assert_eq!(h.malformed, 1, "{h:?}");
    assert_eq!(h.frames, 1);
    // None of them was acted on.
    assert_eq!(link.latest().unwrap().value.telemetry.acc[0], 1.0);
    // The next good one is.
    send(&fake.telemetry(10, 2.0));
    assert!(wait_until(HANG, || {
        link.latest().unwrap().value.telemetry.acc[0] == 2.0
    }));
    // Seq 6..9 never arrived intact: counted as lost, not as received.
    assert_eq!(link.health().lost, 4);
}
