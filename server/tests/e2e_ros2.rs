//! End-to-end over ROS 2: the real `teleop-gateway --sim --sim-vehicle ros2`
//! (the simulated car is a ROS 2 node with a lidar, reached over DDS through
//! the ROS 2 link), inside a private network namespace with only loopback,
//! so DDS discovery never leaves the machine.
#![allow(clippy::unwrap_used)]

#[path = "../../drivers/tests/ros2/support.rs"]
mod support;

use e2e::gateway::{Gateway, Ws};
use serde_json::Value;

/// The binary cargo built for these tests.
const GATEWAY: &str = env!("CARGO_BIN_EXE_teleop-gateway");

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// Grip at home, wait for `Driving`, then hold the handle `amount` rad forward.
async fn arm_and_push(ws: &mut Ws, amount: f64) {
    ws.hold([0.0, 0.0, 0.0], true).await.unwrap();
    ws.until("Driving", |f| f["state"] == "Driving")
        .await
        .unwrap();
    let f = ws.next_of("telemetry").await.unwrap();
    let sign = num(&f["home"]["signs"]["speed"]);
    ws.hold([0.0, 0.0, sign * amount], true).await.unwrap();
}

/// Run `name` again inside a fresh network namespace unless already there.
fn outside(name: &str) -> bool {
    if support::in_netns() {
        return false;
    }
    support::rerun_in_netns(name);
    true
}

#[tokio::test]
async fn the_ros2_car_drives_stops_on_estop_and_faults_when_killed() {
    if outside("the_ros2_car_drives_stops_on_estop_and_faults_when_killed") {
        return;
    }
    let Some(py) = e2e::mcap::python() else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("e2e-ros2-record-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let record = dir.to_str().unwrap().to_string();
    let mut gw = Gateway::start(
        GATEWAY,
        &[
            "--sim",
            "--sim-vehicle",
            "ros2",
            "--sim-human",
            "browser",
            "--record",
            &record,
        ],
    )
    .await
    .unwrap();
    let mut ws = gw.ws("").await.unwrap();
    let up = ws
        .until("the ROS 2 vehicle link up", |f| {
            f["links"]["vehicle"]["up"] == true
        })
        .await
        .unwrap();
    // The sim car's four sonars and its lidar both feed the ranges.
    assert_eq!(up["ranges"].as_array().map(Vec::len), Some(4), "{up}");
    // The scan reaches the dashboard, decimated to what a canvas needs.
    let scanned = ws
        .until("a lidar scan in the telemetry", |f| f["scan"].is_array())
        .await
        .unwrap();
    let n = scanned["scan"].as_array().map_or(0, Vec::len);
    assert!((100..=180).contains(&n), "{n} points");

    // The camera: CompressedImage from the simulated car's camera node, over
    // DDS on a participant of its own, to a /ws/video viewer.
    let mut viewer = e2e::video::Viewer::connect(gw.addr(), "").await.unwrap();
    let frame = viewer
        .next_frame(e2e::gateway::WAIT)
        .await
        .unwrap()
        .expect("a camera frame over ROS 2");
    let (h, jpeg) = server::video::decode_header(&frame).expect("a video header");
    assert_eq!((h.width, h.height), (320, 240));
    assert!(
        e2e::video::counter_in(jpeg).is_some(),
        "the simulator's counter in the frame"
    );
    let v = gw.get("/api/video").await.unwrap();
    assert_eq!(v["source"], "ros2 /camera/image_raw/compressed", "{v}");
    assert_eq!(v["camera"], true, "{v}");

    arm_and_push(&mut ws, 0.2).await;
    ws.until("the simulated car moving", |f| num(&f["true_speed"]) > 0.1)
        .await
        .unwrap();

    // E-stop: the car stops (its node sees zero drives and the e-stop flag).
    let (status, _) = gw.request("POST", "/api/estop", &[], None).await.unwrap();
    assert_eq!(status, 200);
    ws.until("the car at rest", |f| {
        f["estop"] == true && num(&f["true_speed"]).abs() < 0.02
    })
    .await
    .unwrap();

    // The car's node goes away: link down, Fault, zero.
    let (status, v) = gw
        .request("POST", "/api/sim/vehicle/kill", &[], None)
        .await
        .unwrap();
    assert_eq!(status, 200, "{v}");
    let down = ws
        .until("the vehicle link down", |f| {
            f["links"]["vehicle"]["up"] == false
        })
        .await
        .unwrap();
    assert_eq!(num(&down["v"]), 0.0, "{down}");
    let event = ws.event("link_down").await.unwrap();
    assert_eq!(event["link"], "vehicle", "{event}");
    // Its camera went with it: the viewer is told there is none.
    let deadline = std::time::Instant::now() + e2e::gateway::WAIT;
    loop {
        let s = viewer.next_status(e2e::gateway::WAIT).await.unwrap();
        if s["camera"] == false {
            break;
        }
        assert!(std::time::Instant::now() < deadline, "{s}");
    }

    // The recording, read by the MCAP project's reader: the car's lidar scans
    // as it sent them, and its camera's frames, beside the loop's topics.
    let status = gw.terminate().await.unwrap();
    assert!(status.success(), "{status}");
    let file = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .next()
        .expect("a recording");
    let r = e2e::mcap::read(&py, &file);
    assert_eq!(r["decode_errors"], serde_json::json!([]), "{r}");
    assert!(
        r["topics"]["/vehicle/scan"].as_u64().unwrap_or(0) > 0,
        "{}",
        r["topics"]
    );
    assert!(
        r["topics"]["/camera/image_raw/compressed"]
            .as_u64()
            .unwrap_or(0)
            > 0,
        "{}",
        r["topics"]
    );
    let scan = &r["sample"]["scan"];
    assert!(scan["ranges"].as_u64().unwrap_or(0) >= 100, "{scan}");
    let (publish, log) = (
        scan["publish_ns"].as_u64().unwrap(),
        scan["log_ns"].as_u64().unwrap(),
    );
    assert!(
        publish > 0 && publish <= log,
        "stamped by the car, logged on arrival: {scan}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
