//! The ROS 2 link against a car played by Eclipse Cyclone DDS's Python
//! binding (`tests/ros2/car_peer.py`), inside a private network namespace
//! with only loopback: discovery multicast never leaves the machine.
//!
//! One test, in phases (each DDS participant takes a moment to discover):
//! values and rate, e-stop latency, bad input refused and counted,
//! silence → down, a restarted car (new participant) → up again.

#[path = "ros2/support.rs"]
mod support;

use control_core::VehicleCommand;
use drivers::ros2::link::{Ros2LinkConfig, Ros2VehicleLink};
use std::net::{IpAddr, Ipv4Addr};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Discovery plus a busy machine: generous.
const UP_WITHIN: Duration = Duration::from_secs(20);

/// Calls `send` every 10 ms, as the control loop would.
struct Loop {
    cmd: Arc<Mutex<(VehicleCommand, bool)>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Loop {
    fn start(link: Arc<Ros2VehicleLink>) -> Self {
        let cmd = Arc::new(Mutex::new((VehicleCommand::ZERO, false)));
        let stop = Arc::new(AtomicBool::new(false));
        let (c, s) = (cmd.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            while !s.load(Ordering::SeqCst) {
                let (v, e) = *c.lock().expect("cmd");
                link.send(v, e);
                std::thread::sleep(Duration::from_millis(10));
            }
        });
        Self {
            cmd,
            stop,
            thread: Some(thread),
        }
    }
    fn set(&self, v: VehicleCommand, estop: bool) {
        *self.cmd.lock().expect("cmd") = (v, estop);
    }
}

impl Drop for Loop {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn wait_for(what: &str, within: Duration, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < within, "{what}: not within {within:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn link_against_a_cyclone_dds_car() {
    let Some(python) = support::python() else {
        return;
    };
    if !support::in_netns() {
        support::rerun_in_netns("link_against_a_cyclone_dds_car");
        return;
    }
    let mut peer = support::Peer::start(&python);
    let mut cfg = Ros2LinkConfig {
        interfaces: vec![IpAddr::V4(Ipv4Addr::LOCALHOST)],
        ..Ros2LinkConfig::default()
    };
    // 5 Hz: an e-stop seen well within one period was sent at once.
    cfg.session.command_rate_hz = 5.0;
    cfg.session.silence_timeout = Duration::from_millis(300);
    cfg.session.imu_max_hz = 200.0;
    // The peer's IMU driver names its frame `imu`; anything else is foreign.
    cfg.session.imu_frame_id = "imu".into();
    let link = Arc::new(Ros2VehicleLink::spawn(cfg).expect("start the link"));
    let lp = Loop::start(link.clone());

    // Values: the peer's IMU and its lidar's wall at 2 m ahead.
    peer.ask("imu 50 0.1 0.2 9.81");
    peer.ask("scan on 2.0");
    wait_for("link up", UP_WITHIN, || link.health().up);
    wait_for("a scan", UP_WITHIN, || link.scan().is_some());
    let r = link.latest().expect("a reading").value;
    assert_eq!(r.acc, [0.1, 0.2, 9.81]);
    assert_eq!(r.n_ranges, 4, "{r:?}");
    assert!(
        (r.ranges[0] - 2.0).abs() < 1e-6,
        "front sector sees the wall: {r:?}"
    );
    assert!(
        (r.ranges[1] - 8.0).abs() < 1e-6,
        "left sector is clear: {r:?}"
    );

    // Drive: values and rate as the peer reads them.
    lp.set(
        VehicleCommand {
            v: 1.25,
            steer: 0.125,
        },
        false,
    );
    wait_for("the peer's reader matched", UP_WITHIN, || {
        peer.ask("stats 0.5")["speed"] == 1.25
    });
    let s = peer.ask("stats 2.0");
    assert_eq!(
        (s["speed"].as_f64(), s["steer"].as_f64()),
        (Some(1.25), Some(0.125))
    );
    assert_eq!(s["frame_id"], "base_link");
    let rate = s["rate"].as_f64().expect("rate");
    assert!((3.0..=7.5).contains(&rate), "5 Hz drive, got {s}");

    // E-stop: a zero drive and Bool(true) at once, not at the next period (200 ms).
    peer.say("mark 2.0");
    assert_eq!(peer.read()["marked"], true);
    lp.set(
        VehicleCommand {
            v: 1.25,
            steer: 0.125,
        },
        true,
    );
    let m = peer.read();
    let zero = m["zero_after"].as_f64().expect("a zero drive arrived");
    let flag = m["estop_after"].as_f64().expect("the e-stop flag arrived");
    assert!(zero < 0.15 && flag < 0.15, "e-stop not immediate: {m}");
    lp.set(VehicleCommand::ZERO, false);
    wait_for("e-stop released", UP_WITHIN, || {
        peer.ask("estops")["values"]
            .as_array()
            .is_some_and(|v| v.last() == Some(&serde_json::Value::Bool(false)))
    });

    // Bad input: refused, counted, nothing acted on.
    let before = link.health();
    let b = peer.ask("bad 2000 0.5");
    assert!(b["flood"].as_u64() > Some(500));
    std::thread::sleep(Duration::from_millis(300));
    let h = link.health();
    assert!(
        h.implausible > before.implausible,
        "NaN / absurd IMU: {h:?}"
    );
    assert!(h.foreign > before.foreign, "unknown frame: {h:?}");
    assert!(h.malformed >= before.malformed + 2, "bad scans: {h:?}");
    assert!(h.flooded > before.flooded, "flood at 10x: {h:?}");
    let r = link.latest().expect("a reading").value;
    assert!(r.acc.iter().chain(&r.gyro).all(|x| x.is_finite()));
    assert!(r.acc[0].abs() < 1.0, "the absurd IMU was not taken: {r:?}");

    // Silence: down.
    peer.ask("imu 0");
    wait_for("link down", Duration::from_secs(5), || !link.health().up);

    // A restarted car is a new participant: picked up without restarting the link.
    peer.kill();
    let mut peer = support::Peer::start(&python);
    peer.ask("imu 50 0.0 0.0 9.81");
    wait_for("link up after the car restarted", UP_WITHIN, || {
        link.health().up && link.latest().is_some_and(|r| r.value.acc[0] == 0.0)
    });
    wait_for("drive reaches the new car", UP_WITHIN, || {
        peer.ask("stats 0.5")["count"].as_u64() > Some(0)
    });
    assert!(link.health().reconnects >= 1);

    // An IMU driver publishing g instead of m/s²: refused, the link goes down.
    let before = link.health().implausible;
    peer.ask("imu 50 0.0 0.0 1.0");
    wait_for("a g-unit IMU refused", Duration::from_secs(5), || {
        let h = link.health();
        !h.up && h.implausible > before + 10
    });
    drop(lp);
    link.shutdown();
    peer.kill();
}
