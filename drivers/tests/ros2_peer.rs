//! The ROS 2 link against real peers, inside a private network namespace
//! with only loopback: discovery multicast never leaves the machine.
//!
//! - A car as its users run it, an rclpy node (ROS 2 Jazzy over Fast DDS,
//!   `tests/peers/ros2/rclpy_car.py`): values both ways, drive rate, the
//!   gateway's node and topics in the ROS graph, e-stop latency, silence →
//!   down, a restarted node → up.
//! - The same rclpy car on ROS 2 Kilted: the gateway in its graph, data both ways.
//! - A car played by Eclipse Cyclone DDS's Python binding (`car_peer.py`),
//!   for what rclpy will not send: NaN and absurd IMU, bad scans, a flood.
//!
//! Each test runs in phases (each DDS participant takes a moment to discover).

use e2e::ros2 as support;

use control_core::VehicleCommand;
use drivers::ros2::link::{Ros2LinkConfig, Ros2VehicleLink, RosDistro, built_distro};
use serde_json::{Value, json};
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

/// The link on loopback only, taking the peers' IMU frame: their IMU
/// drivers name it `imu`, and anything else is foreign.
fn loopback_link() -> Ros2LinkConfig {
    let mut cfg = Ros2LinkConfig {
        interfaces: vec![IpAddr::V4(Ipv4Addr::LOCALHOST)],
        ..Ros2LinkConfig::default()
    };
    cfg.session.imu_frame_id = "imu".into();
    cfg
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
    let mut cfg = loopback_link();
    // 5 Hz: an e-stop seen well within one period was sent at once.
    cfg.session.command_rate_hz = 5.0;
    cfg.session.silence_timeout = Duration::from_millis(300);
    cfg.session.imu_max_hz = 200.0;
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

/// Whether the rclpy node's graph shows the gateway: its node, and its
/// node's name on the topics it writes and reads (else `ros2 topic info`
/// says `_NODE_NAME_UNKNOWN_`).
fn gateway_in_graph(g: &Value) -> bool {
    let ours = |list: &Value, ty: &str| {
        list.as_array().is_some_and(|l| {
            l.iter()
                .any(|e| e["node"] == "teleop_gateway" && e["namespace"] == "/" && e["type"] == ty)
        })
    };
    g["nodes"]
        .as_array()
        .is_some_and(|n| n.contains(&json!(["teleop_gateway", "/"])))
        && ours(&g["drive"], "ackermann_msgs/msg/AckermannDriveStamped")
        && ours(&g["estop"], "std_msgs/msg/Bool")
        && ours(&g["imu"], "sensor_msgs/msg/Imu")
        && ours(&g["scan"], "sensor_msgs/msg/LaserScan")
}

#[test]
fn link_against_an_rclpy_car() {
    let Some(python) = support::rclpy() else {
        return;
    };
    if !support::in_netns() {
        support::rerun_in_netns("link_against_an_rclpy_car");
        return;
    }
    // Jazzy's discovery info has 16-byte GIDs; a Humble build's 24 are not
    // parsed by it (data still flows, the node is missing from the graph).
    let graph_readable = built_distro() >= RosDistro::Iron;
    let mut car = support::Peer::start_script(&python, "rclpy_car.py");
    let mut cfg = loopback_link();
    // 5 Hz: an e-stop seen well within one period was sent at once.
    cfg.session.command_rate_hz = 5.0;
    cfg.session.silence_timeout = Duration::from_millis(300);
    cfg.session.imu_max_hz = 400.0;
    let link = Arc::new(Ros2VehicleLink::spawn(cfg).expect("start the link"));
    let lp = Loop::start(link.clone());

    // Values: rclpy's IMU at 100 Hz and its lidar's wall at 2 m ahead.
    car.ask("imu 100 0.1 0.2 9.81");
    car.ask("scan on 2.0");
    wait_for("link up", UP_WITHIN, || link.health().up);
    wait_for("a scan", UP_WITHIN, || link.scan().is_some());
    let r = link.latest().expect("a reading").value;
    assert_eq!(r.acc, [0.1, 0.2, 9.81]);
    assert!((r.ranges[0] - 2.0).abs() < 1e-6, "the wall ahead: {r:?}");
    assert!((r.ranges[1] - 8.0).abs() < 1e-6, "clear to the left: {r:?}");
    let before = link.health();
    std::thread::sleep(Duration::from_secs(1));
    let h = link.health();
    assert_eq!(
        (h.implausible, h.malformed, h.flooded, h.foreign),
        (
            before.implausible,
            before.malformed,
            before.flooded,
            before.foreign
        ),
        "rclpy's own messages all taken: {h:?}"
    );

    // The ROS graph as `ros2 node list` and `ros2 topic info -v` show it.
    if graph_readable {
        wait_for("the gateway in rclpy's graph", UP_WITHIN, || {
            gateway_in_graph(&car.ask("graph"))
        });
    } else {
        eprintln!(
            "built for {}: rclpy (Jazzy) cannot read its node's discovery info; graph not checked",
            built_distro()
        );
    }

    // E-stop: Bool(true) at once, not at the next drive period (200 ms).
    wait_for("rclpy's e-stop reader matched", UP_WITHIN, || {
        car.ask("estops")["values"]
            .as_array()
            .is_some_and(|v| !v.is_empty())
    });
    car.say("mark 2.0");
    assert_eq!(car.read()["marked"], true);
    lp.set(VehicleCommand { v: 1.0, steer: 0.0 }, true);
    let m = car.read();
    let flag = m["estop_after"].as_f64().expect("the e-stop flag arrived");
    assert!(flag < 0.15, "e-stop not immediate: {m}");
    if m["zero_after"].is_number() {
        assert!(m["zero_after"].as_f64() < Some(0.15), "{m}");
    }
    lp.set(VehicleCommand::ZERO, false);
    wait_for("e-stop released", UP_WITHIN, || {
        car.ask("estops")["values"]
            .as_array()
            .is_some_and(|v| v.last() == Some(&Value::Bool(false)))
    });

    // Silence: down.
    car.ask("imu 0");
    wait_for("link down", Duration::from_secs(5), || !link.health().up);

    // A restarted node is a new participant: up again, nothing restarted here.
    car.kill();
    let mut car = support::Peer::start_script(&python, "rclpy_car.py");
    car.ask("imu 100 0.0 0.0 9.81");
    wait_for("link up after the node restarted", UP_WITHIN, || {
        link.health().up && link.latest().is_some_and(|r| r.value.acc[0] == 0.0)
    });
    assert!(link.health().reconnects >= 1);
    wait_for("drive reaches the new node", UP_WITHIN, || {
        car.ask("stats 0.5")["count"].as_u64() > Some(0)
    });
    if graph_readable {
        wait_for("the gateway in the new node's graph", UP_WITHIN, || {
            let g = car.ask("graph");
            g["nodes"]
                .as_array()
                .is_some_and(|n| n.contains(&json!(["teleop_gateway", "/"])))
        });
    }
    drop(lp);
    link.shutdown();
    car.ask("quit");
    car.kill();
}

/// ROS 2 Kilted (its rclpy wheels, a venv of their own): the same
/// discovery info as Jazzy's, so the same build's node is in its graph;
/// data both ways.
#[test]
fn the_gateway_in_a_kilted_nodes_graph() {
    let Some(python) = support::rclpy_kilted() else {
        return;
    };
    if !support::in_netns() {
        support::rerun_in_netns("the_gateway_in_a_kilted_nodes_graph");
        return;
    }
    let mut car = support::Peer::start_script(&python, "rclpy_car.py");
    let mut cfg = loopback_link();
    cfg.session.command_rate_hz = 20.0;
    let link = Arc::new(Ros2VehicleLink::spawn(cfg).expect("start the link"));
    let lp = Loop::start(link.clone());
    car.ask("imu 100 0.1 0.2 9.81");
    car.ask("scan on 2.0");
    wait_for("link up", UP_WITHIN, || link.health().up);
    assert_eq!(
        link.latest().expect("a reading").value.acc,
        [0.1, 0.2, 9.81]
    );
    if built_distro() >= RosDistro::Iron {
        wait_for("the gateway in Kilted's graph", UP_WITHIN, || {
            gateway_in_graph(&car.ask("graph"))
        });
    }
    lp.set(
        VehicleCommand {
            v: 0.5,
            steer: -0.25,
        },
        false,
    );
    wait_for("drives decoded by Kilted's rclpy", UP_WITHIN, || {
        let s = car.ask("stats 0.3");
        s["speed"] == 0.5 && s["steer"] == -0.25
    });
    drop(lp);
    link.shutdown();
    car.ask("quit");
    car.kill();
}

/// The camera subscription against Cyclone DDS publishing CompressedImage:
/// frames arrive byte for byte with their stamps, refused ones are counted,
/// and a flood of large frames never takes the IMU's link down.
#[test]
fn camera_against_a_cyclone_dds_camera() {
    use drivers::ros2::camera::{Ros2Camera, Ros2CameraConfig};
    use drivers::video::VideoFrame;
    let Some(python) = support::python() else {
        return;
    };
    if !support::in_netns() {
        support::rerun_in_netns("camera_against_a_cyclone_dds_camera");
        return;
    }
    // A real JPEG: the simulator's camera at 640×480.
    let scene = sim::scene::Scene::indoor();
    let mut cam = sim::camera::Camera::new(sim::camera::CameraParams {
        width: 640,
        height: 480,
        ..Default::default()
    })
    .expect("camera");
    let jpeg = cam
        .capture(&scene.segments(), scene.walls.len(), scene.start, 4242)
        .expect("a JPEG")
        .to_vec();
    let file = std::env::temp_dir().join(format!("ros2-camera-{}.jpg", std::process::id()));
    std::fs::write(&file, &jpeg).expect("write the JPEG");

    let mut peer = support::Peer::start(&python);
    let mut cfg = loopback_link();
    cfg.session.silence_timeout = Duration::from_millis(300);
    cfg.session.imu_max_hz = 200.0;
    let link = Arc::new(Ros2VehicleLink::spawn(cfg).expect("start the link"));
    let got: Arc<Mutex<Vec<Result<VideoFrame, String>>>> = Arc::default();
    let sink = got.clone();
    let camera = Ros2Camera::spawn(
        Ros2CameraConfig {
            interfaces: vec![IpAddr::V4(Ipv4Addr::LOCALHOST)],
            max_frame_bytes: 1 << 20,
            ..Ros2CameraConfig::default()
        },
        Box::new(move |r| {
            sink.lock()
                .expect("sink")
                .push(r.map_err(|e| e.to_string()))
        }),
    )
    .expect("start the camera");
    let frames = || {
        got.lock()
            .expect("frames")
            .iter()
            .filter(|r| r.is_ok())
            .count()
    };

    peer.ask("imu 100 0.0 0.0 9.81");
    wait_for("link up", UP_WITHIN, || link.health().up);
    let sent_at = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock")
        .as_nanos() as u64;
    peer.ask(&format!("camera 15 {}", file.display()));
    wait_for("camera frames", UP_WITHIN, || frames() >= 10);
    {
        let g = got.lock().expect("frames");
        let f = g
            .iter()
            .rev()
            .find_map(|r| r.as_ref().ok())
            .expect("a frame");
        assert_eq!(&f.jpeg[..], &jpeg[..], "the JPEG byte for byte");
        assert_eq!((f.width, f.height), (640, 480));
        assert!(
            f.capture_unix_ns >= sent_at.saturating_sub(1_000_000_000)
                && f.capture_unix_ns <= f.received_unix_ns,
            "stamped at capture by the peer: {} / {} / {}",
            sent_at,
            f.capture_unix_ns,
            f.received_unix_ns
        );
    }

    // Not JPEG by format, by content, cut short: refused and counted, nothing passed on.
    let (ok_before, refused_before) = (frames(), camera.stats().refused);
    assert_eq!(peer.ask("badimages")["sent"], 3);
    wait_for("three refusals", Duration::from_secs(5), || {
        camera.stats().refused >= refused_before + 3
    });
    let g = got.lock().expect("frames");
    let refusals: Vec<&String> = g.iter().filter_map(|r| r.as_ref().err()).collect();
    assert_eq!(refusals.len(), 3, "{refusals:?}");
    assert!(refusals[0].contains("png"), "{refusals:?}");
    assert!(g.iter().filter(|r| r.is_ok()).count() >= ok_before);
    drop(g);

    // A flood of 640×480 frames at 60 Hz while the IMU runs at 100 Hz: the
    // vehicle link stays up and its frames keep coming.
    peer.ask(&format!("camera 60 {}", file.display()));
    let imu_before = link.health().frames;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(2) {
        assert!(
            link.health().up,
            "the vehicle link went down during the video flood"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let imu = link.health().frames - imu_before;
    assert!(
        imu >= 100,
        "{imu} IMU frames in 2 s at 100 Hz during the flood"
    );
    let published = peer.ask("frames")["frames"].as_u64().unwrap_or(0);
    let s = camera.stats();
    println!("during the flood: {imu} IMU frames; camera {s:?}, peer published {published}");
    assert!(s.frames > 40, "{s:?}");
    peer.ask("camera 0");
    drop(camera);
    link.shutdown();
    peer.kill();
    let _ = std::fs::remove_file(&file);
}
