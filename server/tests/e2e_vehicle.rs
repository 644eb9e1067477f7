//! End-to-end, the vehicle link: the real `teleop-gateway` on hardware
//! settings (a key file, `[vehicle] address`), its arm the firmware emulator
//! on a pty, and its car played by this test with the car's own session
//! (`drivers::vehicle::car::CarSession`) on a real UDP socket, so the test
//! can freeze telemetry, restart the car, record and replay its traffic,
//! and attack it, or break the arm firmware's clock, the way the faults and
//! attacks were found.
#![allow(clippy::unwrap_used)]

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use drivers::session::Session as _;
use drivers::vehicle::auth::Key;
use drivers::vehicle::car::{CarLinkStats, CarSession, CarSessionConfig};
use drivers::vehicle::session::{GatewaySession, SessionConfig};
use drivers::vehicle::{Body, CMD_ESTOP, CarCommand, Header, Packet, Telemetry, encode};
use e2e::gateway::{Gateway, WAIT};
use serde_json::Value;
use sim::emu::firmware::{ClockFault, Firmware, FirmwareConfig, SampleFault};

const GATEWAY: &str = env!("CARGO_BIN_EXE_teleop-gateway");

/// What the test's car shares with its thread.
#[derive(Default)]
struct CarState {
    session: Option<CarSession>,
    /// Commands it applied, in order.
    applied: Vec<CarCommand>,
    /// Every datagram it sent (for replays).
    sent: Vec<Vec<u8>>,
    /// Every datagram it received from the gateway (for replays).
    received: Vec<Vec<u8>>,
}

/// A car on loopback running the car side of the protocol.
struct TestCar {
    addr: SocketAddr,
    sock: UdpSocket,
    state: Arc<Mutex<CarState>>,
    telemetry: Arc<AtomicBool>,
    /// How many ranges each telemetry frame carries.
    ranges: Arc<AtomicUsize>,
    online: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

fn car_session(key: &Key, seed: u8) -> CarSession {
    CarSession::new(
        CarSessionConfig::default(),
        key.clone(),
        [seed; 32],
        Instant::now(),
    )
}

impl TestCar {
    fn start(key: &Key) -> Self {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.set_nonblocking(true).unwrap();
        let addr = sock.local_addr().unwrap();
        let state = Arc::new(Mutex::new(CarState {
            session: Some(car_session(key, 1)),
            ..CarState::default()
        }));
        let telemetry = Arc::new(AtomicBool::new(true));
        let ranges = Arc::new(AtomicUsize::new(4));
        let online = Arc::new(AtomicBool::new(true));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (sock, state, telemetry, ranges, online, stop) = (
                sock.try_clone().unwrap(),
                state.clone(),
                telemetry.clone(),
                ranges.clone(),
                online.clone(),
                stop.clone(),
            );
            std::thread::spawn(move || {
                let mut rx = [0u8; 2048];
                let mut tx = Vec::new();
                let mut next_telemetry = Instant::now();
                // Four sensors (the default configuration), nothing in range.
                let mut t = Telemetry {
                    acc: [0.0, 0.0, 9.81],
                    count: 4,
                    ..Telemetry::default()
                };
                while !stop.load(Ordering::SeqCst) {
                    std::thread::sleep(Duration::from_millis(1));
                    if !online.load(Ordering::SeqCst) {
                        continue;
                    }
                    let now = Instant::now();
                    let mut st = state.lock().unwrap();
                    let st = &mut *st;
                    let Some(s) = st.session.as_mut() else {
                        continue;
                    };
                    while let Ok((n, from)) = sock.recv_from(&mut rx) {
                        st.received.push(rx[..n].to_vec());
                        if let Some(c) = s.handle_input(now, (from, &rx[..n])) {
                            st.applied.push(c);
                        }
                    }
                    if telemetry.load(Ordering::SeqCst) && now >= next_telemetry {
                        next_telemetry = now + Duration::from_millis(10);
                        t.count = ranges.load(Ordering::SeqCst);
                        if let Some(to) = s.send_telemetry(now, &t, &mut tx) {
                            let _ = sock.send_to(&tx, to);
                            st.sent.push(tx.clone());
                        }
                    }
                    while let Some(to) = s.poll_transmit(now, &mut tx) {
                        let _ = sock.send_to(&tx, to);
                        st.sent.push(tx.clone());
                    }
                }
            })
        };
        Self {
            addr,
            sock,
            state,
            telemetry,
            ranges,
            online,
            stop,
            thread: Some(thread),
        }
    }

    fn stats(&self) -> CarLinkStats {
        self.state
            .lock()
            .unwrap()
            .session
            .as_ref()
            .map(CarSession::stats)
            .unwrap_or_default()
    }

    fn applied(&self) -> Vec<CarCommand> {
        self.state.lock().unwrap().applied.clone()
    }

    /// The car reboots: a new session, with new nonces; nothing of the old one kept.
    fn restart(&self, key: &Key, seed: u8) {
        self.state.lock().unwrap().session = Some(car_session(key, seed));
    }
}

impl Drop for TestCar {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Everything one test needs: key, arm emulator, car, gateway.
struct Bench {
    key: Key,
    car: TestCar,
    /// The arm emulator's hand (at home until a test moves it).
    hand: sim::human::ExternalHand,
    gw: Gateway,
    firmware: Firmware,
    dir: std::path::PathBuf,
}

impl Drop for Bench {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

async fn bench(name: &str, extra: &str) -> Bench {
    let dir = std::env::temp_dir().join(format!("e2e-vehicle-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let key_file = dir.join("vehicle.key");
    Key::write_new(&key_file).unwrap();
    let key = Key::load(&key_file).unwrap();
    let defaults = server::config::Config::default();
    let hand = sim::human::ExternalHand::default();
    hand.set([0.0; 3], true);
    let arm = sim::simulation::HeldArm::new(
        sim::arm::ArmParams::default(),
        sim::human::Human {
            params: sim::human::HandParams::default(),
            script: sim::human::Script::External(hand.clone()),
            q_home: defaults.arm.q_home,
        },
    );
    let firmware = Firmware::spawn(arm, FirmwareConfig::default()).unwrap();
    let pty = firmware.path().unwrap();
    let car = TestCar::start(&key);
    let config = dir.join("gateway.toml");
    std::fs::write(
        &config,
        format!(
            "[arm]\nport = {:?}\n[vehicle]\naddress = \"{}\"\nlocal = \"127.0.0.1:0\"\nkey_file = {:?}\n{extra}\n\
             [mode]\ndrive = \"full\"\ngrip = \"always_held\"\n",
            pty.display().to_string(),
            car.addr,
            key_file.display().to_string(),
        ),
    )
    .unwrap();
    let gw = Gateway::start(GATEWAY, &["--config", &config.to_string_lossy()])
        .await
        .unwrap();
    let b = Bench {
        key,
        car,
        hand,
        gw,
        firmware,
        dir,
    };
    wait_state(&b, "Driving").await;
    b
}

async fn state(b: &Bench) -> Value {
    b.gw.get("/api/state").await.unwrap()
}

async fn wait_state(b: &Bench, want: &str) -> Value {
    let end = Instant::now() + WAIT;
    loop {
        let s = state(b).await;
        if s["state"] == want {
            return s;
        }
        assert!(Instant::now() < end, "never {want}: {s}\n{}", b.gw.log());
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

async fn dropped(b: &Bench, reason: &str) -> f64 {
    link_dropped(b, "vehicle", reason).await
}

/// `teleop_link_rx_dropped_total` of `link` for `reason`.
async fn link_dropped(b: &Bench, link: &str, reason: &str) -> f64 {
    let (_, text) = b.gw.request("GET", "/metrics", &[], None).await.unwrap();
    let name = format!("teleop_link_rx_dropped_total{{link=\"{link}\",reason=\"{reason}\"}} ");
    text.as_str()
        .unwrap()
        .lines()
        .find_map(|l| l.strip_prefix(&name))
        .and_then(|v| v.parse().ok())
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_car_with_frozen_telemetry_but_live_heartbeats_faults() {
    let b = bench("frozen", "").await;
    let hb_before = b.car.stats().heartbeats;
    b.car.telemetry.store(false, Ordering::SeqCst);
    let s = wait_state(&b, "Fault").await;
    assert_eq!(s["reason"], "vehicle link down", "{s}");
    // Heartbeats kept flowing both ways all along.
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(b.car.stats().heartbeats > hb_before, "{:?}", b.car.stats());
    let t = b.gw.get("/api/health").await.unwrap();
    assert_eq!(t["vehicle_link"], "down", "{t}");
    // And what the car is told is zero.
    let last = *b.car.applied().last().unwrap();
    assert_eq!(last.effective(), control_core::VehicleCommand::ZERO);
    // Telemetry back: the link comes up again by itself.
    b.car.telemetry.store(true, Ordering::SeqCst);
    let end = Instant::now() + WAIT;
    while b.gw.get("/api/health").await.unwrap()["vehicle_link"] != "up" {
        assert!(Instant::now() < end, "the link never came back");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_attacker_cannot_drive_the_car_while_the_estop_is_latched() {
    let b = bench("attack", "").await;
    let (status, _) = b.gw.request("POST", "/api/estop", &[], None).await.unwrap();
    assert_eq!(status, 200);
    wait_state(&b, "EStopped").await;
    let from_gateway = b.car.state.lock().unwrap().received.clone();
    let applied_before = b.car.applied().len();
    let before = b.car.stats();

    // Another process on the same host: the documented protocol, its own
    // session, another key; raw commands in a session of its own making;
    // and the gateway's own datagrams replayed.
    let attacker = UdpSocket::bind("127.0.0.1:0").unwrap();
    attacker.set_nonblocking(true).unwrap();
    let wrong = Key::from_bytes(&[0x13; 32]);
    let mut evil = GatewaySession::new(
        SessionConfig::default(),
        wrong.clone(),
        b.car.addr,
        [9; 32],
        Instant::now(),
    );
    let go = control_core::VehicleCommand { v: 2.0, steer: 0.3 };
    let mut buf = Vec::new();
    let mut rx = [0u8; 256];
    let end = Instant::now() + Duration::from_millis(500);
    let mut seq = 0u32;
    let mut replay = from_gateway.iter().cycle();
    while Instant::now() < end {
        let now = Instant::now();
        evil.set_command(now, go, false);
        while let Ok((n, from)) = attacker.recv_from(&mut rx) {
            evil.handle_input(now, (from, &rx[..n]));
        }
        while let Some(to) = evil.poll_transmit(now, &mut buf) {
            attacker.send_to(&buf, to).unwrap();
        }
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
        encode(&p, &wrong, &mut buf);
        attacker.send_to(&buf, b.car.addr).unwrap();
        if let Some(d) = replay.next() {
            attacker.send_to(d, b.car.addr).unwrap();
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    let applied = b.car.applied();
    assert!(
        applied.len() > applied_before,
        "the gateway kept commanding"
    );
    assert!(
        applied[applied_before..].iter().all(
            |c| c.flags & CMD_ESTOP != 0 && c.effective() == control_core::VehicleCommand::ZERO
        ),
        "the car obeyed someone else"
    );
    let after = b.car.stats();
    assert!(after.forged > before.forged, "{after:?}");
    assert!(
        after.unauthenticated > before.unauthenticated + 100,
        "{after:?}"
    );
    assert!(after.stale > before.stale + 100, "{after:?}");
    assert_eq!(after.sessions, 1, "no one else opened a session");
    assert_eq!(state(&b).await["state"], "EStopped", "still latched");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn forged_and_replayed_telemetry_is_counted_and_never_keeps_the_link_up() {
    let b = bench("replay", "").await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let first_session = b.car.state.lock().unwrap().sent.clone();
    // The car restarts: the gateway re-handshakes and drives on.
    b.car.restart(&b.key, 2);
    let end = Instant::now() + WAIT;
    while b.car.stats().sessions < 1 || state(&b).await["state"] != "Driving" {
        assert!(Instant::now() < end, "{}", b.gw.log());
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let second_session = {
        let st = b.car.state.lock().unwrap();
        st.sent[first_session.len()..].to_vec()
    };
    // Then the car goes silent, and from its very address someone alternates
    // the two recorded sessions and sends telemetry under a made-up key.
    b.car.online.store(false, Ordering::SeqCst);
    let forged = {
        let mut out = Vec::new();
        let p = Packet {
            header: Header {
                link_id: 0,
                session: 0xF00D,
                seq: 1,
                time_us: 1,
            },
            body: Body::Telemetry(Telemetry {
                count: 4,
                ranges: [0.05; 8],
                ..Telemetry::default()
            }),
        };
        encode(&p, &Key::from_bytes(&[0x66; 32]), &mut out);
        out
    };
    let gw_udp = {
        // The gateway answers the car's address: its own port is where replies go.
        let st = b.car.state.lock().unwrap();
        st.session.as_ref().and_then(CarSession::gateway).unwrap()
    };
    let end = Instant::now() + Duration::from_millis(800);
    let (mut i, mut j) = (0, 0);
    while Instant::now() < end {
        if i < first_session.len() {
            b.car.sock.send_to(&first_session[i], gw_udp).unwrap();
            i += 1;
        }
        if j < second_session.len() {
            b.car.sock.send_to(&second_session[j], gw_udp).unwrap();
            j += 1;
        }
        b.car.sock.send_to(&forged, gw_udp).unwrap();
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    let s = wait_state(&b, "Fault").await;
    assert_eq!(s["reason"], "vehicle link down", "{s}");
    assert!(dropped(&b, "replayed").await > 10.0);
    assert!(dropped(&b, "stale").await > 10.0);
    assert!(dropped(&b, "unauthenticated").await > 100.0);
    // No false obstacle (the forged 5 cm) ever reached the operator.
    assert!(s["telemetry"]["obstacle_warning"].is_null(), "{s}");
    let t = b.gw.get("/api/health").await.unwrap();
    assert_eq!(t["vehicle_link"], "down", "{t}");
}

/// Push the handle forward until the car is applying a speed over 0.2 m/s.
async fn drive_forward(b: &Bench) {
    b.hand.set([0.0, 0.0, 0.4], true);
    let end = Instant::now() + WAIT;
    while b
        .car
        .applied()
        .last()
        .is_none_or(|c| c.effective().v.abs() < 0.2)
    {
        assert!(
            Instant::now() < end,
            "the car never got speed: {:?}\n{}",
            b.car.applied().last(),
            b.gw.log()
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_latches_first_no_command_but_zero_follows_the_first_estop() {
    let mut b = bench("sigterm-latch", "command_rate_hz = 1000.0").await;
    drive_forward(&b).await;
    let n = b.car.applied().len();
    let status = b.gw.terminate().await.unwrap();
    assert!(status.success(), "{status:?}");
    tokio::time::sleep(Duration::from_millis(100)).await;
    let applied = b.car.applied();
    let after = &applied[n..];
    let first = after
        .iter()
        .position(|c| c.flags & CMD_ESTOP != 0)
        .expect("no e-stop after SIGTERM");
    assert!(
        after[first..].iter().all(
            |c| c.flags & CMD_ESTOP != 0 && c.effective() == control_core::VehicleCommand::ZERO
        ),
        "a command but zero after the first e-stop: {:?}",
        &after[first..]
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_reports_the_estop_latched_from_the_moment_it_is_requested() {
    let b = bench("health-estop", "").await;
    for i in 0..20 {
        let (code, _) = b.gw.request("POST", "/api/estop", &[], None).await.unwrap();
        assert_eq!(code, 200);
        let h = b.gw.get("/api/health").await.unwrap();
        assert_eq!(h["estop"], true, "round {i}: {h}");
        let (code, v) =
            b.gw.request("POST", "/api/estop/reset", &[], None)
                .await
                .unwrap();
        assert_eq!(code, 200, "round {i}: {v}");
        let h = b.gw.get("/api/health").await.unwrap();
        assert_eq!(h["estop"], false, "round {i}: {h}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_sends_three_estops_at_100_hz() {
    let mut b = bench("sigterm", "command_rate_hz = 100.0").await;
    let n = b.car.applied().len();
    assert!(n > 0);
    let status = b.gw.terminate().await.unwrap();
    assert!(status.success(), "{status:?}");
    tokio::time::sleep(Duration::from_millis(100)).await;
    let applied = b.car.applied();
    let estops = applied[n..]
        .iter()
        .filter(|c| c.flags & CMD_ESTOP != 0)
        .count();
    assert!(estops >= 3, "the last words: {:?}", &applied[n..]);
    assert!(applied.last().unwrap().flags & CMD_ESTOP != 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_car_that_stops_reporting_its_sensors_faults_and_the_round_trip_is_published() {
    let b = bench("sensors", "").await;
    // The heartbeat echo gives the network's round trip, not the 10 Hz period.
    let end = Instant::now() + WAIT;
    let rtt = loop {
        let s = state(&b).await;
        if let Some(r) = s["telemetry"]["links"]["vehicle"]["rtt_ms"].as_f64() {
            break r;
        }
        assert!(Instant::now() < end, "no rtt_ms: {s}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert!(rtt.is_finite() && rtt >= 0.0, "{rtt}");
    let (_, metrics) = b.gw.request("GET", "/metrics", &[], None).await.unwrap();
    assert!(
        metrics
            .as_str()
            .unwrap()
            .contains("teleop_link_rtt_seconds{link=\"vehicle\"}"),
        "{metrics}"
    );
    // A frame with no ranges while four sensors are configured: a named
    // Fault, never a clear road.
    b.car.ranges.store(0, Ordering::SeqCst);
    let s = wait_state(&b, "Fault").await;
    assert_eq!(s["reason"], "range sensor 0 not reported by the car", "{s}");
    let last = *b.car.applied().last().unwrap();
    assert_eq!(last.effective(), control_core::VehicleCommand::ZERO);
    b.car.ranges.store(4, Ordering::SeqCst);
    wait_state(&b, "Driving").await;
}

/// The Fault a stalled arm clock is named by, as `/api/state` and the events say it.
const CLOCK_STALLED: &str =
    "arm clock stalled: its samples' time does not advance, they are refused";

/// Encoder counts of θ3 for `rad` the way that drives forward (the default drive and signs).
fn theta3_counts(rad: f64) -> i32 {
    let p = control_core::params::Phantom15::cavusoglu();
    let speed = control_core::Config::default().signs.speed;
    (speed * rad * f64::from(p.counts_per_rev) * p.gear[2] / std::f64::consts::TAU).round() as i32
}

/// The next state event into `want` on `ws`.
async fn state_event(ws: &mut e2e::gateway::Ws, want: &str) -> Value {
    loop {
        let e = ws.event("state").await.unwrap();
        if e["state"] == want {
            return e;
        }
    }
}

async fn arm_dropped(b: &Bench, reason: &str) -> f64 {
    link_dropped(b, "arm", reason).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_jump_sent_while_the_arm_clock_stalls_is_a_named_fault_and_the_car_gets_zero() {
    let b = bench("arm-clock", "").await;
    let mut ws = b.gw.ws("").await.unwrap();
    let n = b.car.applied().len();
    // The attack as it was found: θ3 jumps +1 rad (inside its range) with the
    // handle at home, while the firmware's time_us repeats for 1 s.
    let start = Instant::now();
    b.firmware.set_sample_fault(SampleFault {
        clock: ClockFault::Stalled,
        counts_offset: [0, 0, theta3_counts(1.0)],
    });
    let e = state_event(&mut ws, "Fault").await;
    assert_eq!(e["reason"], CLOCK_STALLED, "{e}");
    let faulted = b.car.applied().len();
    // Within a few samples in the loop; the rest is slack for a loaded machine.
    assert!(
        start.elapsed() < Duration::from_millis(500),
        "{:?}",
        start.elapsed()
    );
    while start.elapsed() < Duration::from_secs(1) {
        let s = state(&b).await;
        assert_eq!(
            (&s["state"], &s["reason"]),
            (&"Fault".into(), &CLOCK_STALLED.into()),
            "{s}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // A reset is refused while it lasts.
    let (code, _) = b.gw.request("POST", "/api/estop", &[], None).await.unwrap();
    assert_eq!(code, 200);
    let (code, v) =
        b.gw.request("POST", "/api/estop/reset", &[], None)
            .await
            .unwrap();
    assert_eq!(code, 409, "{v}");
    assert!(
        v["error"].as_str().unwrap().contains("clock is stalled"),
        "{v}"
    );
    assert!(arm_dropped(&b, "clock").await > 500.0);
    let stalled = b.car.applied().len();

    // The timer comes back (and the glitch with it): the reset is accepted at
    // home and the car is driven again from there.
    b.firmware.set_sample_fault(SampleFault::NONE);
    let end = Instant::now() + WAIT;
    loop {
        let (code, v) =
            b.gw.request("POST", "/api/estop/reset", &[], None)
                .await
                .unwrap();
        if code == 200 {
            break;
        }
        assert!(Instant::now() < end, "reset never accepted: {v}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    wait_state(&b, "Driving").await;

    let applied = b.car.applied();
    let fast = applied[n..]
        .iter()
        .filter(|c| c.effective().v.abs() > 0.5)
        .count();
    assert_eq!(fast, 0, "commands over 0.5 m/s");
    // From the fault on (less what was already in flight), zero only.
    assert!(
        applied[faulted + 3..stalled]
            .iter()
            .all(|c| c.effective() == control_core::VehicleCommand::ZERO),
        "{:?}",
        &applied[faulted + 3..stalled]
    );
    assert!(
        stalled - faulted > 10,
        "the car heard from the gateway meanwhile"
    );

    // Stepped back half a second: refused until a new handshake starts the
    // clock's history again, a named fault meanwhile, then driving by itself.
    let n = b.car.applied().len();
    b.firmware.set_sample_fault(SampleFault {
        clock: ClockFault::Behind(500_000),
        ..SampleFault::NONE
    });
    let e = state_event(&mut ws, "Fault").await;
    assert_eq!(e["reason"], CLOCK_STALLED, "{e}");
    state_event(&mut ws, "Driving").await;
    let applied = b.car.applied();
    assert!(applied[n..].iter().all(|c| c.effective().v.abs() <= 0.5));
    b.firmware.set_sample_fault(SampleFault::NONE);
}
