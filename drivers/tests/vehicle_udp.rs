//! The vehicle link's UDP adapter over real sockets on loopback, against the
//! emulated car endpoint: the adapter's own proof (the protocol's rules are
//! shown in virtual time in `vehicle_pair.rs`), and the attacks that found the
//! link unauthenticated, replayed against the real car endpoint.
#![allow(clippy::unwrap_used)]

mod common;

use common::{RecordingCar, wait_until};
use control_core::VehicleCommand;
use drivers::session::Session as _;
use drivers::vehicle::auth::Key;
use drivers::vehicle::link::{VehicleLink, VehicleLinkConfig};
use drivers::vehicle::session::{GatewaySession, SessionConfig};
use drivers::vehicle::{Body, CMD_ESTOP, CMD_HOLD, CarCommand, Header, Packet, encode};
use sim::emu::car::{CarEndpoint, CarEndpointConfig};
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

const HANG: Duration = Duration::from_secs(5);

fn key() -> Key {
    Key::from_bytes(&[0x77; 32])
}

fn car_config() -> CarEndpointConfig {
    CarEndpointConfig {
        key: key(),
        ..CarEndpointConfig::default()
    }
}

fn loopback_config(car: SocketAddr) -> VehicleLinkConfig {
    VehicleLinkConfig {
        bind: SocketAddr::from(([127, 0, 0, 1], 0)),
        ..VehicleLinkConfig::new(car, key())
    }
}

#[test]
fn commands_reach_the_plant_and_telemetry_comes_back() {
    let (plant, log) = RecordingCar::new();
    let car = CarEndpoint::spawn(plant, car_config()).unwrap();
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
    let car = CarEndpoint::spawn(plant, car_config()).unwrap();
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
            ..car_config()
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
    let car = CarEndpoint::spawn(plant, car_config()).unwrap();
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
    let car = CarEndpoint::spawn(plant, car_config()).unwrap();
    let link = VehicleLink::spawn(loopback_config(car.local_addr())).unwrap();
    assert!(wait_until(HANG, || {
        link.send(VehicleCommand { v: 1.0, steer: 0.0 }, false);
        car.stats().commands > 5
    }));
    let before = car.stats().commands;
    drop(link);
    assert!(wait_until(HANG, || {
        car.stats()
            .last_command
            .is_some_and(|c| c.flags & CMD_ESTOP != 0)
    }));
    assert_eq!(log.lock().unwrap().last().unwrap().0, VehicleCommand::ZERO);
    // The last words are three e-stops, whatever the command rate.
    assert!(wait_until(HANG, || car.stats().commands >= before + 3));
    std::thread::sleep(Duration::from_millis(50));
    let words: Vec<_> = log.lock().unwrap().iter().rev().take(3).copied().collect();
    assert!(
        words.iter().all(|(c, _)| *c == VehicleCommand::ZERO),
        "{words:?}"
    );
}

#[test]
fn another_process_cannot_drive_the_car_while_the_gateway_holds_an_estop() {
    let (plant, log) = RecordingCar::new();
    let car = CarEndpoint::spawn(plant, car_config()).unwrap();
    let link = VehicleLink::spawn(loopback_config(car.local_addr())).unwrap();
    assert!(wait_until(HANG, || {
        link.send(VehicleCommand::ZERO, true);
        car.stats().commands > 5
    }));
    // An attacker on the same host speaks the documented protocol, valid in
    // every way but the key, at the car's real address.
    let attacker = UdpSocket::bind("127.0.0.1:0").unwrap();
    attacker.set_nonblocking(true).unwrap();
    let mut evil = GatewaySession::new(
        SessionConfig::default(),
        Key::from_bytes(&[0x13; 32]),
        car.local_addr(),
        [9; 32],
        std::time::Instant::now(),
    );
    let mut buf = Vec::new();
    let mut rx = [0u8; 256];
    let mut seq = 0;
    let end = std::time::Instant::now() + Duration::from_millis(500);
    while std::time::Instant::now() < end {
        let now = std::time::Instant::now();
        link.send(VehicleCommand::ZERO, true);
        evil.set_command(now, VehicleCommand { v: 2.0, steer: 0.3 }, false);
        while let Ok((n, from)) = attacker.recv_from(&mut rx) {
            evil.handle_input(now, (from, &rx[..n]));
        }
        while let Some(to) = evil.poll_transmit(now, &mut buf) {
            attacker.send_to(&buf, to).unwrap();
        }
        // And commands in a session of its own making, as version 1 allowed.
        seq += 1;
        let p = Packet {
            header: Header {
                link_id: 0,
                session: 0xBAD,
                seq,
                time_us: u64::from(seq) * 1000,
            },
            body: Body::Command(CarCommand {
                speed: 2.0,
                steer: 0.3,
                flags: 0,
            }),
        };
        encode(&p, &Key::from_bytes(&[0x13; 32]), &mut buf);
        attacker.send_to(&buf, car.local_addr()).unwrap();
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(
        !evil.is_established(),
        "the car never answered the wrong key"
    );
    let applied = log.lock().unwrap().clone();
    assert!(!applied.is_empty());
    assert!(
        applied.iter().all(|(c, _)| *c == VehicleCommand::ZERO),
        "the car obeyed someone: {:?}",
        applied.iter().find(|(c, _)| *c != VehicleCommand::ZERO)
    );
    let s = car.stats().link;
    assert!(s.forged >= 3 && s.unauthenticated > 100, "{s:?}");
}

#[test]
fn the_gateway_acts_on_nothing_the_car_did_not_sign() {
    let (plant, _) = RecordingCar::new();
    let car = CarEndpoint::spawn(plant, car_config()).unwrap();
    let link = VehicleLink::spawn(loopback_config(car.local_addr())).unwrap();
    assert!(wait_until(HANG, || link.health().up));
    let gw = link.local_addr();
    let before = link.health();
    // A stranger sends telemetry-shaped datagrams with the right magic and
    // version from its own address, and garbage.
    let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut forged = vec![b'H', b'T', 2, 0x81, 0];
    forged.extend_from_slice(&[0u8; 16 + 34 + 16]);
    for _ in 0..10 {
        stranger.send_to(&forged, gw).unwrap();
        stranger.send_to(b"\x00\x01garbage", gw).unwrap();
    }
    assert!(wait_until(HANG, || link.health().foreign >= before.foreign + 20));
    assert_eq!(
        link.latest().unwrap().value.telemetry.acc,
        [0.5, -0.25, 9.75]
    );
    assert_eq!(
        link.health().forged,
        0,
        "strangers are stopped at the address"
    );
    drop(car);
}

#[test]
fn a_flood_of_foreign_datagrams_never_keeps_commands_and_the_stop_from_the_car() {
    let (plant, log) = RecordingCar::new();
    let car = CarEndpoint::spawn(plant, car_config()).unwrap();
    let link = VehicleLink::spawn(loopback_config(car.local_addr())).unwrap();
    assert!(wait_until(HANG, || {
        link.send(VehicleCommand { v: 1.0, steer: 0.0 }, false);
        link.health().up && car.stats().commands > 5
    }));
    // Two senders of junk at the link's socket, as fast as they can, for 1.5 s.
    let target = link.local_addr();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flooders: Vec<_> = (0..2)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let s = UdpSocket::bind("127.0.0.1:0").unwrap();
                let junk = [0x5au8; 512];
                let mut sent = 0u64;
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    sent += u64::from(s.send_to(&junk, target).is_ok());
                }
                sent
            })
        })
        .collect();
    std::thread::sleep(Duration::from_millis(200));
    // Commands keep flowing through the flood, and a stop gets there.
    let before = car.stats().commands;
    let t0 = std::time::Instant::now();
    while t0.elapsed() < Duration::from_secs(1) {
        link.send(VehicleCommand { v: 1.0, steer: 0.0 }, false);
        std::thread::sleep(Duration::from_millis(1));
    }
    let during = car.stats().commands - before;
    link.send(VehicleCommand::ZERO, true);
    let stopped = wait_until(HANG, || {
        car.stats()
            .last_command
            .is_some_and(|c| c.flags & CMD_ESTOP != 0)
    });
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let sent: u64 = flooders.into_iter().map(|f| f.join().unwrap()).sum();
    eprintln!("{sent} junk datagrams; {during} commands reached the car in 1 s of flood");
    assert!(
        sent > 10_000,
        "the flood was too weak to mean anything: {sent}"
    );
    assert!(during >= 50, "{during} commands in 1 s of flood");
    assert!(stopped, "no e-stop at the car through the flood");
    assert_eq!(log.lock().unwrap().last().unwrap().0, VehicleCommand::ZERO);
}
