//! The ROS 2 link against the Cyclone DDS car (`tests/peers/ros2/car_peer.py`)
//! and the rclpy (ROS 2 Jazzy) car (`rclpy_car.py`), with the UDP link beside
//! them in the same run:
//!
//! - e-stop latency: `send(estop)` → the peer has a zero drive (ROS 2), or the
//!   car endpoint has the e-stop command (UDP), p50/p99 over `--estops` stops;
//! - drive rate and inter-arrival p99 as the peer receives them, at 1 kHz and 100 Hz;
//! - CPU of the DDS threads (RustDDS's and the link's), % of one core.
//!
//! Runs inside a private network namespace (re-executes itself under
//! `unshare --net`; root). Not run in CI:
//!
//!     cargo bench -p drivers --features ros2-jazzy --bench ros2_link -- --estops 300 --secs 5

use e2e::ros2 as support;

use control_core::VehicleCommand;
use drivers::ros2::link::{Ros2LinkConfig, Ros2VehicleLink};
use drivers::vehicle::CMD_ESTOP;
use drivers::vehicle::auth::Key;
use drivers::vehicle::link::{VehicleLink, VehicleLinkConfig};
use sim::car::{Car, CarParams};
use sim::emu::car::{CarEndpoint, CarEndpointConfig};
use sim::scene::Scene;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

fn arg(name: &str, default: f64) -> f64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn percentile(mut v: Vec<f64>, p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// CPU seconds so far of this process's threads whose name starts with one of `prefixes`.
fn thread_cpu(prefixes: &[&str]) -> f64 {
    let tick = 100.0; // USER_HZ on Linux
    let Ok(dir) = std::fs::read_dir("/proc/self/task") else {
        return f64::NAN;
    };
    dir.filter_map(Result::ok)
        .filter_map(|t| {
            let comm = std::fs::read_to_string(t.path().join("comm")).ok()?;
            if !prefixes.iter().any(|p| comm.trim().starts_with(p)) {
                return None;
            }
            let stat = std::fs::read_to_string(t.path().join("stat")).ok()?;
            let after = stat.rsplit_once(')')?.1;
            let f: Vec<&str> = after.split_whitespace().collect();
            let ut: f64 = f.get(11)?.parse().ok()?;
            let st: f64 = f.get(12)?.parse().ok()?;
            Some((ut + st) / tick)
        })
        .sum()
}

/// Calls `send` every millisecond, as the control loop does.
fn feeder(
    send: impl Fn(VehicleCommand, bool) + Send + 'static,
    estop: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        while !stop.load(Ordering::SeqCst) {
            let e = estop.load(Ordering::SeqCst);
            send(VehicleCommand { v: 1.0, steer: 0.1 }, e);
            std::thread::sleep(Duration::from_millis(1));
        }
    })
}

/// One ROS 2 run against `script`'s car (`peer` names it in the output).
fn ros2_run(
    (python, script, peer_name): (&std::path::Path, &str, &str),
    rate_hz: f64,
    secs: f64,
    estops: usize,
) {
    let mut peer = support::Peer::start_script(python, script);
    peer.ask("imu 100 0.0 0.0 9.81");
    let mut cfg = Ros2LinkConfig {
        interfaces: vec![IpAddr::V4(Ipv4Addr::LOCALHOST)],
        // As the gateway runs it with the loop real-time (effective as root).
        priority: Some(45),
        ..Ros2LinkConfig::default()
    };
    cfg.session.command_rate_hz = rate_hz;
    let link = Arc::new(Ros2VehicleLink::spawn(cfg).expect("link"));
    let (estop, stop) = (
        Arc::new(AtomicBool::new(false)),
        Arc::new(AtomicBool::new(false)),
    );
    let l = link.clone();
    let feed = feeder(move |c, e| l.send(c, e), estop.clone(), stop.clone());
    let t0 = Instant::now();
    while peer.ask("stats 0.5")["count"].as_u64().unwrap_or(0) == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "no drive reached the peer"
        );
    }
    let cpu0 = thread_cpu(&["RustDDS", "ros2-link"]);
    let w0 = Instant::now();
    let s = peer.ask(&format!("stats {secs}"));
    let cpu = (thread_cpu(&["RustDDS", "ros2-link"]) - cpu0) / w0.elapsed().as_secs_f64();
    println!(
        "ros2 {rate_hz:>6.0} Hz, {peer_name}: received {:.1} msg/s, inter-arrival p99 {:.3} ms, DDS + link threads {:.1}% of a core",
        s["rate"].as_f64().unwrap_or(f64::NAN),
        s["p99_gap"].as_f64().unwrap_or(f64::NAN) * 1e3,
        cpu * 100.0
    );
    if estops > 0 {
        let mut lat = Vec::with_capacity(estops);
        for _ in 0..estops {
            peer.say("mark 1.0");
            let _ = peer.read();
            estop.store(true, Ordering::SeqCst);
            link.send(VehicleCommand::ZERO, true);
            if let Some(z) = peer.read()["zero_after"].as_f64() {
                lat.push(z * 1e3);
            }
            estop.store(false, Ordering::SeqCst);
            std::thread::sleep(Duration::from_millis(20));
        }
        println!(
            "ros2 e-stop → zero drive at the {peer_name}: p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms ({} of {estops})",
            percentile(lat.clone(), 0.5),
            percentile(lat.clone(), 0.99),
            percentile(lat.clone(), 1.0),
            lat.len()
        );
    }
    stop.store(true, Ordering::SeqCst);
    let _ = feed.join();
    link.shutdown();
    peer.kill();
}

fn udp_run(estops: usize) {
    let (_, key) = Key::generate().expect("randomness");
    let car = Car::new(CarParams::default(), Scene::indoor(), 1);
    let endpoint = CarEndpoint::spawn(
        car,
        CarEndpointConfig {
            key: key.clone(),
            step_rate_hz: 1000,
            ..CarEndpointConfig::default()
        },
    )
    .expect("endpoint");
    let mut cfg = VehicleLinkConfig::new(endpoint.local_addr(), key);
    cfg.bind = SocketAddr::from(([127, 0, 0, 1], 0));
    cfg.session.command_rate_hz = 100.0;
    cfg.priority = Some(45);
    let link = Arc::new(VehicleLink::spawn(cfg).expect("udp link"));
    let (estop, stop) = (
        Arc::new(AtomicBool::new(false)),
        Arc::new(AtomicBool::new(false)),
    );
    let l = link.clone();
    let feed = feeder(move |c, e| l.send(c, e), estop.clone(), stop.clone());
    let t0 = Instant::now();
    while endpoint.stats().commands == 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "UDP car never got a command"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let flagged = |e: &CarEndpoint| {
        e.stats()
            .last_command
            .is_some_and(|c| c.flags & CMD_ESTOP != 0)
    };
    let mut lat = Vec::with_capacity(estops);
    for _ in 0..estops {
        let t = Instant::now();
        estop.store(true, Ordering::SeqCst);
        link.send(VehicleCommand::ZERO, true);
        // The endpoint's 1 kHz tick reads its socket: ≤ 1 ms of the figure is its polling.
        while !flagged(&endpoint) && t.elapsed() < Duration::from_secs(1) {
            std::hint::spin_loop();
        }
        lat.push(t.elapsed().as_secs_f64() * 1e3);
        estop.store(false, Ordering::SeqCst);
        let t = Instant::now();
        while flagged(&endpoint) && t.elapsed() < Duration::from_secs(1) {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    println!(
        "udp  e-stop → e-stop command at the car endpoint (100 Hz link): p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms",
        percentile(lat.clone(), 0.5),
        percentile(lat.clone(), 0.99),
        percentile(lat, 1.0)
    );
    stop.store(true, Ordering::SeqCst);
    let _ = feed.join();
    link.shutdown();
    endpoint.stop();
}

fn main() {
    let Some(python) = support::python() else {
        return;
    };
    // Outside the namespace: it may build ackermann_msgs into the venv.
    let rclpy = support::rclpy();
    if !support::in_netns() {
        let exe = std::env::current_exe().expect("bench path");
        let script = "ip link set lo up && ip link set lo multicast on && \
                      ip route add 224.0.0.0/4 dev lo && exec \"$0\" \"$@\"";
        let status = std::process::Command::new("unshare")
            .args(["--net", "--", "sh", "-c", script])
            .arg(&exe)
            .args(std::env::args().skip(1))
            .env("TELEOP_TEST_IN_NETNS", "1")
            .status()
            .expect("unshare");
        std::process::exit(status.code().unwrap_or(1));
    }
    let secs = arg("--secs", 5.0);
    let estops = arg("--estops", 300.0) as usize;
    let cyclone = (python.as_path(), "car_peer.py", "Cyclone peer");
    ros2_run(cyclone, 1000.0, secs, estops);
    ros2_run(cyclone, 100.0, secs, 0);
    if let Some(rclpy) = rclpy {
        let rclpy = (rclpy.as_path(), "rclpy_car.py", "rclpy node");
        ros2_run(rclpy, 1000.0, secs, estops);
        ros2_run(rclpy, 100.0, secs, 0);
    }
    udp_run(estops);
}
