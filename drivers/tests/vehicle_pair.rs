//! The vehicle link's two sans-IO sessions against each other in virtual time
//! (quinn-proto's `Pair`): no sockets, no sleeps, every rule of the protocol.
//! Time jumps to the next wake-up: a session's `poll_timeout`, a datagram's
//! arrival, the car's next telemetry, or the control loop's next 1 ms tick.
#![allow(clippy::unwrap_used)]

use control_core::VehicleCommand;
use drivers::session::Session as _;
use drivers::vehicle::auth::Key;
use drivers::vehicle::car::{CarSession, CarSessionConfig};
use drivers::vehicle::session::{GatewaySession, SessionConfig};
use drivers::vehicle::{CMD_ESTOP, CMD_HOLD, CarCommand, Telemetry, parse};
use std::collections::VecDeque;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

const GW: &str = "10.0.0.1:5000";
const CAR: &str = "10.0.0.2:6000";
const EVIL: &str = "10.0.0.66:6000";
/// How far a timing assertion may be off (the network delay is exact here).
const SLACK: Duration = Duration::from_micros(100);
/// The control loop's period while a test drives (`set_command` every tick).
const LOOP_PERIOD: Duration = Duration::from_millis(1);

fn ms(n: u64) -> Duration {
    Duration::from_millis(n)
}

fn key() -> Key {
    Key::from_bytes(&[0x42; 32])
}

/// A datagram in flight.
struct Flight {
    at: Instant,
    from: SocketAddr,
    to: SocketAddr,
    bytes: Vec<u8>,
}

/// Gateway session ↔ car session over a virtual network with a one-way delay.
struct Pair {
    now: Instant,
    gw: GatewaySession,
    car: CarSession,
    delay: Duration,
    wire: VecDeque<Flight>,
    /// Every datagram each side put on the wire, for replays.
    from_car: Vec<Vec<u8>>,
    from_gw: Vec<Vec<u8>>,
    /// Commands the car applied, with the time.
    applied: Vec<(Instant, CarCommand)>,
    telemetry_every: Duration,
    next_telemetry: Instant,
    car_sends_telemetry: bool,
    car_online: bool,
}

impl Pair {
    fn new(cfg: SessionConfig) -> Self {
        let now = Instant::now();
        let link_id = cfg.link_id;
        Self {
            now,
            gw: GatewaySession::new(cfg, key(), CAR.parse().unwrap(), [1; 32], now),
            car: Self::new_car(link_id, [2; 32], now),
            delay: ms(1),
            wire: VecDeque::new(),
            from_car: Vec::new(),
            from_gw: Vec::new(),
            applied: Vec::new(),
            telemetry_every: ms(10),
            next_telemetry: now,
            car_sends_telemetry: true,
            car_online: true,
        }
    }

    fn new_car(link_id: u8, seed: [u8; 32], now: Instant) -> CarSession {
        CarSession::new(
            CarSessionConfig {
                link_id,
                heartbeat_rate_hz: 10.0,
            },
            key(),
            seed,
            now,
        )
    }

    fn default_pair() -> Self {
        Self::new(SessionConfig::default())
    }

    /// A datagram from `from` arrives at whoever `to` is, after the network delay.
    fn inject(&mut self, from: &str, to: &str, bytes: Vec<u8>) {
        self.wire.push_back(Flight {
            at: self.now + self.delay,
            from: from.parse().unwrap(),
            to: to.parse().unwrap(),
            bytes,
        });
    }

    /// When something is next due on either end or on the wire.
    fn next_wakeup(&self) -> Option<Instant> {
        let now = self.now;
        let car = self
            .car_online
            .then(|| self.car.poll_timeout(now))
            .flatten();
        let telemetry =
            (self.car_online && self.car_sends_telemetry).then_some(self.next_telemetry);
        [
            self.gw.poll_timeout(now),
            car,
            telemetry,
            self.wire.front().map(|f| f.at),
        ]
        .into_iter()
        .flatten()
        .min()
    }

    /// Jump to the next wake-up and handle everything due then.
    fn step(&mut self) {
        self.step_until(None);
    }

    /// As [`Self::step`], but not beyond `end`.
    fn step_until(&mut self, end: Option<Instant>) {
        // Something due now was just handled: what is left is in the future.
        let soonest = self.now + Duration::from_nanos(1);
        let next = self
            .next_wakeup()
            .map_or(soonest + LOOP_PERIOD, |t| t.max(soonest));
        self.now = end.map_or(next, |e| next.min(e));
        let now = self.now;
        // Deliver what is due, in order.
        while self.wire.front().is_some_and(|f| f.at <= now) {
            let f = self.wire.pop_front().unwrap();
            if f.to == CAR.parse().unwrap() {
                if self.car_online
                    && let Some(c) = self.car.handle_input(now, (f.from, &f.bytes))
                {
                    self.applied.push((now, c));
                }
            } else if f.to == GW.parse().unwrap() {
                self.gw.handle_input(now, (f.from, &f.bytes));
            }
        }
        let mut buf = Vec::new();
        while let Some(to) = self.gw.poll_transmit(now, &mut buf) {
            assert_eq!(to, CAR.parse::<SocketAddr>().unwrap());
            self.from_gw.push(buf.clone());
            self.inject(GW, CAR, buf.clone());
        }
        if !self.car_online {
            return;
        }
        if self.car_sends_telemetry && now >= self.next_telemetry {
            self.next_telemetry = now + self.telemetry_every;
            let t = Telemetry {
                acc: [0.1, 0.0, 9.81],
                count: 2,
                ranges: {
                    let mut r = [f64::MAX; 8];
                    r[0] = 1.5;
                    r
                },
                ..Telemetry::default()
            };
            if self.car.send_telemetry(now, &t, &mut buf).is_some() {
                self.from_car.push(buf.clone());
                self.inject(CAR, GW, buf.clone());
            }
        }
        while let Some(to) = self.car.poll_transmit(now, &mut buf) {
            // Answers to an attacker's Hello go to the attacker, who is not simulated.
            if to == GW.parse::<SocketAddr>().unwrap() {
                self.from_car.push(buf.clone());
                self.inject(CAR, GW, buf.clone());
            }
        }
    }

    fn run(&mut self, d: Duration) {
        let end = self.now + d;
        while self.now < end {
            self.step_until(Some(end));
        }
    }

    /// Run for `d` with the control loop setting `cmd` every millisecond.
    fn drive(&mut self, d: Duration, cmd: VehicleCommand) {
        let end = self.now + d;
        while self.now < end {
            self.gw.set_command(self.now, cmd, false);
            let tick = (self.now + LOOP_PERIOD).min(end);
            while self.now < tick {
                self.step_until(Some(tick));
            }
        }
    }

    fn up(&mut self) -> bool {
        self.gw.health(self.now).up
    }

    fn last_applied(&self) -> CarCommand {
        self.applied.last().unwrap().1
    }
}

const GO: VehicleCommand = VehicleCommand { v: 1.0, steer: 0.2 };

#[test]
fn the_handshake_opens_a_session_and_commands_and_telemetry_flow() {
    let mut p = Pair::default_pair();
    assert!(!p.up());
    p.drive(ms(300), GO);
    assert!(p.up());
    assert!(p.gw.is_established());
    let c = p.last_applied();
    assert_eq!(
        c.effective(),
        VehicleCommand {
            v: 1.0,
            steer: 0.2f32 as f64
        }
    );
    let (r, _) = p.gw.latest().unwrap();
    assert_eq!(r.telemetry.count, 2);
    assert_eq!(r.telemetry.ranges[0], 1.5);
    let h = p.gw.health(p.now);
    assert_eq!(h.dropped(), 0, "{h:?}");
    assert_eq!(h.lost, 0);
    assert_eq!(p.car.stats().dropped(), 0, "{:?}", p.car.stats());
    assert_eq!(p.car.stats().sessions, 1);
    // 100 Hz commands: about 30 in 300 ms, less the handshake's round trip.
    let n = p.applied.len();
    assert!((25..=31).contains(&n), "{n} commands");
}

#[test]
fn a_command_not_refreshed_becomes_hold_and_bad_values_never_leave() {
    let mut p = Pair::default_pair();
    p.drive(ms(200), GO);
    assert_eq!(p.last_applied().flags, 0);
    // The control loop stops calling set_command: after command_stale_after, HOLD.
    p.run(ms(99));
    assert_eq!(p.last_applied().flags, 0, "still fresh");
    p.run(ms(20));
    let c = p.last_applied();
    assert_eq!(c.flags, CMD_HOLD);
    assert_eq!(c.effective(), VehicleCommand::ZERO);
    // NaN from the loop is sent as HOLD, never as a number.
    p.drive(
        ms(30),
        VehicleCommand {
            v: f64::NAN,
            steer: 0.0,
        },
    );
    assert_eq!(p.last_applied().flags, CMD_HOLD);
}

#[test]
fn an_estop_leaves_at_once_not_at_the_next_command_period() {
    let mut p = Pair::default_pair();
    p.drive(ms(200), GO);
    // Just after a command went out, the next is 10 ms away at 100 Hz.
    let sent_before = p.applied.len();
    while p.applied.len() == sent_before {
        p.gw.set_command(p.now, GO, false);
        p.step();
    }
    let t0 = p.now;
    p.gw.set_command(t0, VehicleCommand::ZERO, true);
    assert_eq!(p.gw.poll_timeout(t0), Some(t0), "wake now for the e-stop");
    while p.last_applied().flags & CMD_ESTOP == 0 {
        p.step();
        p.gw.set_command(p.now, VehicleCommand::ZERO, true);
    }
    // One network delay, not a command period.
    assert!(p.now - t0 <= p.delay + 2 * SLACK, "{:?}", p.now - t0);
    // And the e-stop is repeated at the command rate while it is held.
    p.run(ms(50));
    assert!(
        p.applied
            .iter()
            .rev()
            .take(4)
            .all(|(_, c)| c.flags == CMD_ESTOP)
    );
}

#[test]
fn heartbeats_alone_do_not_keep_the_link_up() {
    let mut p = Pair::default_pair();
    p.drive(ms(200), GO);
    assert!(p.up());
    p.car_sends_telemetry = false;
    p.drive(ms(100), GO);
    assert!(
        !p.up(),
        "no telemetry for 100 ms is down, heartbeats or not"
    );
    let h = p.gw.health(p.now);
    assert!(
        h.last_frame_age.unwrap() > ms(100),
        "age is the telemetry's: {h:?}"
    );
    assert!(p.car.stats().heartbeats > 0);
}

#[test]
fn the_round_trip_is_the_networks_not_the_heartbeat_period() {
    let mut p = Pair::default_pair();
    p.delay = ms(5);
    p.drive(ms(1000), GO);
    let rtt = p.gw.rtt().unwrap();
    // 2 × 5 ms, to the step: the car's hold time (up to 100 ms) is subtracted.
    assert!(rtt >= ms(10) && rtt <= ms(10) + 2 * SLACK, "{rtt:?}");
}

#[test]
fn a_restarted_car_is_readmitted_only_through_a_new_handshake() {
    let mut p = Pair::default_pair();
    p.drive(ms(300), GO);
    let first_session = p.from_car.clone();
    // The car reboots: a new session object with other nonces.
    p.car = Pair::new_car(0, [3; 32], p.now);
    p.drive(ms(150), GO);
    // Its first seconds: the gateway's commands of the old session are not its own.
    assert!(p.car.stats().unauthenticated > 0);
    p.drive(ms(300), GO);
    assert!(p.up(), "a fresh handshake brings the link back");
    assert_eq!(p.gw.health(p.now).reconnects, 1);
    assert_eq!(p.car.stats().sessions, 1);
    // Datagrams recorded from the first session are refused as replays.
    let before = p.gw.health(p.now);
    for d in &first_session {
        p.inject(CAR, GW, d.clone());
    }
    p.drive(ms(20), GO);
    let after = p.gw.health(p.now);
    assert!(first_session.len() > 30);
    assert_eq!(
        after.replayed - before.replayed,
        first_session.len() as u64,
        "{after:?}"
    );
}

#[test]
fn recorded_sessions_cannot_keep_a_silent_car_alive() {
    let mut p = Pair::default_pair();
    p.drive(ms(300), GO);
    let one = p.from_car.clone();
    p.car = Pair::new_car(0, [4; 32], p.now);
    p.drive(ms(300), GO);
    let two = p.from_car[one.len()..].to_vec();
    assert!(p.up());
    // The car goes silent; an attacker alternates the two recorded sessions.
    p.car_online = false;
    let (mut i, mut j) = (0, 0);
    let end = p.now + ms(500);
    while p.now < end {
        p.gw.set_command(p.now, GO, false);
        if i < one.len() {
            p.inject(CAR, GW, one[i].clone());
            i += 1;
        }
        if j < two.len() {
            p.inject(CAR, GW, two[j].clone());
            j += 1;
        }
        p.step();
    }
    assert!(!p.up(), "replays must not keep the link up");
    let h = p.gw.health(p.now);
    assert!(h.replayed + h.stale >= (i + j) as u64 - 2, "{h:?}");
}

#[test]
fn the_car_obeys_no_one_but_the_gateway_in_session() {
    let mut p = Pair::default_pair();
    p.drive(ms(300), GO);
    let recorded: Vec<_> = p.from_gw.clone();
    p.gw.set_command(p.now, VehicleCommand::ZERO, true);
    p.run(ms(50));
    assert_eq!(p.last_applied().flags, CMD_ESTOP);
    let applied = p.applied.len();

    // 1. Replaying the gateway's own earlier commands in this session: stale.
    for d in &recorded {
        p.inject(EVIL, CAR, d.clone());
    }
    // 2. Another process with another key runs the documented protocol.
    let mut evil = GatewaySession::new(
        SessionConfig::default(),
        Key::from_bytes(&[0x13; 32]),
        CAR.parse().unwrap(),
        [9; 32],
        p.now,
    );
    let mut buf = Vec::new();
    for _ in 0..20 {
        evil.set_command(p.now, VehicleCommand { v: 2.0, steer: 0.0 }, false);
        while evil.poll_transmit(p.now, &mut buf).is_some() {
            p.inject(EVIL, CAR, buf.clone());
        }
        p.run(ms(10));
    }
    // 3. A replayed Hello is answered, but displaces nothing.
    let hello = recorded
        .iter()
        .find(|d| parse(d).is_ok_and(|f| f.is_handshake()))
        .unwrap();
    p.inject(EVIL, CAR, hello.clone());
    p.run(ms(50));
    // Only the gateway's e-stops were applied since.
    assert!(
        p.applied[applied..]
            .iter()
            .all(|(_, c)| c.flags == CMD_ESTOP)
    );
    let s = p.car.stats();
    assert!(s.stale >= recorded.len() as u64 - 1, "{s:?}");
    assert!(s.forged >= 1, "the other key's Hellos: {s:?}");
    assert_eq!(s.sessions, 1, "the session was never displaced");
    assert!(p.up());
}

#[test]
fn a_restarted_car_ignores_what_was_recorded_before() {
    let mut p = Pair::default_pair();
    p.drive(ms(300), GO);
    let recorded: Vec<_> = p.from_gw.clone();
    p.car = Pair::new_car(0, [5; 32], p.now);
    p.gw.set_command(p.now, VehicleCommand::ZERO, true);
    let applied = p.applied.len();
    for d in &recorded {
        p.inject(EVIL, CAR, d.clone());
    }
    p.run(ms(20));
    assert_eq!(p.applied.len(), applied, "nothing recorded is obeyed");
    let s = p.car.stats();
    assert!(s.unauthenticated > 0, "{s:?}");
}

#[test]
fn datagrams_from_elsewhere_or_damaged_are_counted_and_ignored() {
    let mut p = Pair::default_pair();
    p.drive(ms(300), GO);
    let good = p.from_car.last().unwrap().clone();
    let (latest, _) = p.gw.latest().unwrap();
    p.car_online = false;
    p.inject(EVIL, GW, good.clone());
    let mut flipped = good.clone();
    flipped[30] ^= 0x40;
    p.inject(CAR, GW, flipped);
    p.inject(CAR, GW, good[..good.len() - 1].to_vec());
    p.inject(CAR, GW, b"hello".to_vec());
    let mut v1 = good.clone();
    v1[2] = 1;
    p.inject(CAR, GW, v1);
    let mut other_link = good.clone();
    other_link[4] = 9;
    p.inject(CAR, GW, other_link);
    p.run(ms(5));
    let h = p.gw.health(p.now);
    assert_eq!(h.foreign, 3, "{h:?}"); // other address, other link id, not "HT"
    assert_eq!(h.forged, 1, "{h:?}");
    assert_eq!(h.framing_errors, 1, "{h:?}");
    assert_eq!(h.unauthenticated, 1, "{h:?}"); // version 1: unsigned
    assert_eq!(
        p.gw.latest().unwrap().0,
        latest,
        "nothing dropped changed anything"
    );
}

#[test]
fn close_sends_three_estops_two_ms_apart_at_any_command_rate() {
    let mut p = Pair::default_pair();
    p.drive(ms(300), GO);
    let n = p.applied.len();
    let t0 = p.now;
    p.gw.close(t0);
    p.run(ms(20));
    assert!(p.gw.is_closed());
    let last: Vec<_> = p.applied[n..].to_vec();
    assert_eq!(last.len(), 3, "{last:?}");
    assert!(last.iter().all(|(_, c)| c.flags == CMD_ESTOP));
    assert_eq!(last[1].0 - last[0].0, ms(2));
    assert_eq!(last[2].0 - last[1].0, ms(2));
    assert!(p.gw.poll_timeout(p.now).is_none());
}

#[test]
fn ends_with_different_keys_never_talk() {
    let mut p = Pair::default_pair();
    p.gw = GatewaySession::new(
        SessionConfig::default(),
        Key::insecure(),
        CAR.parse().unwrap(),
        [1; 32],
        p.now,
    );
    p.drive(ms(500), GO);
    assert!(!p.up());
    assert!(p.applied.is_empty());
    assert!(p.car.stats().forged >= 4);
}

#[test]
fn after_a_stall_missed_periods_are_skipped_not_burst() {
    let mut p = Pair::default_pair();
    p.drive(ms(200), GO);
    let n = p.from_gw.len();
    // Nobody polls for 50 ms, then once.
    p.now += ms(50);
    let mut buf = Vec::new();
    let mut sent = 0;
    while p.gw.poll_transmit(p.now, &mut buf).is_some() {
        sent += 1;
    }
    assert!(
        sent <= 2,
        "one command and maybe a heartbeat, not five: {sent}"
    );
    assert!(p.from_gw.len() == n);
}

#[test]
fn an_absurd_heartbeat_echo_from_the_car_is_ignored_not_a_panic() {
    use drivers::vehicle::{Body, Header, Heartbeat, Packet, encode};
    let mut p = Pair::default_pair();
    p.delay = ms(2);
    p.drive(ms(500), GO);
    let rtt = p.gw.rtt().unwrap();
    // Someone holding the key (the car's software, say) derives the session
    // from the recorded Welcome and echoes times beyond any clock.
    let (nonce_g, nonce_c) = p
        .from_car
        .iter()
        .find_map(|d| match drivers::vehicle::decode(d, &key()).ok()?.body {
            Body::Welcome { nonce_g, nonce_c } => Some((nonce_g, nonce_c)),
            _ => None,
        })
        .unwrap();
    let keys = key().session(0, &nonce_g, &nonce_c);
    for (seq, echo_time_us) in [(1_000_000, u64::MAX), (1_000_001, 10_000_000_000)] {
        let mut buf = Vec::new();
        let hb = Packet {
            header: Header {
                link_id: 0,
                session: keys.id,
                seq,
                time_us: 0,
            },
            body: Body::Heartbeat(Heartbeat {
                echo_seq: 1,
                echo_time_us,
                hold_us: u32::MAX,
            }),
        };
        encode(&hb, &keys.c2g, &mut buf);
        p.inject(CAR, GW, buf);
    }
    p.run(ms(5));
    assert_eq!(p.gw.rtt(), Some(rtt), "ignored");
    assert!(p.up());
}

#[test]
fn a_slow_link_completes_the_handshake_and_comes_up() {
    // 300 ms each way: a round trip six times the silence timeout.
    let mut p = Pair::default_pair();
    p.delay = ms(300);
    p.drive(ms(3000), GO);
    assert!(p.up(), "{:?}", p.gw.health(p.now));
    assert_eq!(
        p.car.stats().sessions,
        1,
        "one handshake, not a churn of them"
    );
    let rtt = p.gw.rtt().unwrap();
    assert!(rtt >= ms(600) && rtt <= ms(600) + 2 * SLACK, "{rtt:?}");
    assert_eq!(p.last_applied().flags, 0);
}
