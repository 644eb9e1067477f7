//! End-to-end: the real `teleop-gateway --sim --record DIR`, its files read
//! back by the MCAP project's own Python reader (pip `mcap` and
//! `mcap-ros2-support`, pinned in `tests/peers/requirements.txt`), record by
//! record, every message decoded.
//!
//! The interpreter is `$TELEOP_PYTHON`, else `target/py-venv/bin/python`,
//! made on first use (`e2e::peers`). Without it these tests fail, unless
//! `TELEOP_SKIP_PEERS=1`, where they say so and pass.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use e2e::gateway::{Gateway, WAIT};
use serde_json::{Value, json};

/// The binary cargo built for these tests.
const GATEWAY: &str = env!("CARGO_BIN_EXE_teleop-gateway");

use e2e::mcap::{python, read};

fn fresh_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("e2e-record-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| rd.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    v.sort();
    v
}

fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

async fn record_state(g: &Gateway) -> Value {
    g.get("/api/record").await.unwrap()
}

async fn wait_until(g: &Gateway, what: &str, pred: impl Fn(&Value) -> bool) -> Value {
    let until = Instant::now() + WAIT;
    loop {
        let v = record_state(g).await;
        if pred(&v) {
            return v;
        }
        assert!(Instant::now() < until, "timed out waiting for {what}: {v}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

const JSON: &[(&str, &str)] = &[("Content-Type", "application/json")];

/// Every message decodes, and the standard topics with their ROS 2 types are there.
fn check_contents(r: &Value) {
    assert_eq!(r["decode_errors"], json!([]), "{r}");
    assert_eq!(r["schema_encodings"], json!(["ros2msg"]));
    for schema in [
        "sensor_msgs/msg/JointState",
        "sensor_msgs/msg/Imu",
        "sensor_msgs/msg/Range",
        "geometry_msgs/msg/WrenchStamped",
        "ackermann_msgs/msg/AckermannDriveStamped",
        "rcl_interfaces/msg/Log",
        "sensor_msgs/msg/CompressedImage",
        "teleop_msgs/msg/SpeedLimit",
    ] {
        assert!(
            r["schemas"].as_array().unwrap().contains(&json!(schema)),
            "{schema} missing: {}",
            r["schemas"]
        );
    }
    let topics = &r["topics"];
    let joints = topics["/arm/joint_states"].as_u64().unwrap_or(0);
    for t in [
        "/arm/force/acceleration",
        "/arm/force/obstacle",
        "/arm/force/home",
        "/arm/force/total",
        "/arm/force/clamped",
        "/arm/duty",
        "/vehicle/cmd",
    ] {
        // At the loop rate: one per tick, like the joint states.
        assert_eq!(topics[t].as_u64(), Some(joints), "{t}: {topics}");
    }
    for t in ["/vehicle/imu", "/vehicle/range/0", "/arm/grip", "/rosout"] {
        assert!(topics[t].as_u64().unwrap_or(0) > 0, "{t}: {topics}");
    }
    check_images(r);
    let js = &r["sample"]["joint_states"];
    assert_eq!(js["name"], json!(["joint1", "joint2", "joint3"]));
    for k in ["position", "velocity", "effort"] {
        assert_eq!(js[k].as_array().map(Vec::len), Some(3), "{js}");
    }
    // The accelerometer sees gravity.
    let az = r["sample"]["imu_acc"][2].as_f64().unwrap();
    assert!((az - 9.81).abs() < 2.0, "{r}");
    let meta: Vec<&str> = r["metadata"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|m| m["name"].as_str())
        .collect();
    assert!(
        meta.contains(&"config") && meta.contains(&"settings"),
        "{meta:?}"
    );
    assert_eq!(r["attachments"][0]["name"], "gateway.toml");
    let settings = &r["sample"]["settings"];
    let gains: Value = serde_json::from_str(settings["gains"].as_str().unwrap()).unwrap();
    assert!(gains["kp"].is_number(), "{settings}");
}

/// The camera's frames: JPEGs as the simulator drew them, stamped at capture,
/// at most `record.video_hz` (5 by default) a second.
fn check_images(r: &Value) {
    let images = r["images"].as_array().unwrap();
    assert!(images.len() >= 2, "{} camera frames recorded", images.len());
    for im in images {
        assert_eq!(im["format"], "jpeg", "{im}");
        assert_eq!(im["soi_eoi"], true, "{im}");
        let (stamp, log, publish) = (
            im["stamp_ns"].as_u64().unwrap(),
            im["log_ns"].as_u64().unwrap(),
            im["publish_ns"].as_u64().unwrap(),
        );
        assert!(stamp == publish && stamp <= log, "{im}");
    }
    let stamps: Vec<u64> = images
        .iter()
        .map(|i| i["stamp_ns"].as_u64().unwrap())
        .collect();
    let span_s = (stamps[stamps.len() - 1] - stamps[0]) as f64 / 1e9;
    let rate = (stamps.len() - 1) as f64 / span_s;
    assert!(rate <= 5.5, "{rate:.2} frames/s recorded, limit 5");
    // The frame counter the simulator drew reads back from the recorded JPEG.
    let counters: Vec<u32> = images
        .iter()
        .filter_map(|i| i["jpeg_hex"].as_str())
        .map(|hex| {
            let jpeg: Vec<u8> = (0..hex.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
                .collect();
            e2e::video::counter_in(&jpeg).expect("a counter in the recorded frame")
        })
        .collect();
    assert!(counters.windows(2).all(|w| w[1] > w[0]), "{counters:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sigkilled_session_reads_up_to_its_last_flush_and_every_message_decodes() {
    let Some(py) = python() else { return };
    let dir = fresh_dir("kill");
    let d = dir.to_str().unwrap();
    let mut g = Gateway::start(GATEWAY, &["--sim", "--sim-human", "script", "--record", d])
        .await
        .unwrap();
    let started_ns = unix_ns();
    // A few flushes in: bytes on disk, the scripted hand driving.
    let st = wait_until(&g, "three seconds of recording", |v| {
        v["on"] == true && v["duration_s"].as_f64().unwrap_or(0.0) >= 3.0
    })
    .await;
    assert!(st["file"].as_str().unwrap().starts_with(d), "{st}");
    let killed_ns = unix_ns();
    g.stop().await.unwrap(); // SIGKILL
    let files = files(&dir);
    assert_eq!(files.len(), 1, "{files:?}");
    let r = read(&py, &files[0]);
    check_contents(&r);
    let first = r["first_ns"].as_u64().unwrap();
    let last = r["last_ns"].as_u64().unwrap();
    assert!(first + 500_000_000 >= started_ns, "{first} vs {started_ns}");
    // Flushed about once a second: at most about that much is lost (the
    // bound leaves room for a loaded machine, not for a lost minute).
    let lost_s = (killed_ns.saturating_sub(last)) as f64 / 1e9;
    assert!(lost_s < 2.5, "lost {lost_s:.2} s");
    assert!((last - first) as f64 / 1e9 > 1.0, "{r}");
    // Nothing dropped on the way at this load.
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn recording_turns_off_and_on_through_the_api_and_each_file_closes_complete() {
    let Some(py) = python() else { return };
    let dir = fresh_dir("toggle");
    let d = dir.to_str().unwrap();
    let mut g = Gateway::start(GATEWAY, &["--sim", "--sim-human", "script", "--record", d])
        .await
        .unwrap();
    wait_until(&g, "recording", |v| v["on"] == true).await;
    // Bad bodies: 422 naming the field, nothing changed.
    for (body, field) in [(r#"{"on": "yes"}"#, "on"), (r#"{"of": true}"#, "of")] {
        let (status, v) = g
            .request("POST", "/api/record", JSON, Some(body))
            .await
            .unwrap();
        assert_eq!(status, 422, "{v}");
        assert!(v.to_string().contains(field), "{v}");
    }
    assert_eq!(record_state(&g).await["on"], true);
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let (status, v) = g
        .request("POST", "/api/record", JSON, Some(r#"{"on": false}"#))
        .await
        .unwrap();
    assert_eq!((status, &v["on"]), (200, &json!(false)), "{v}");
    let first = files(&dir);
    assert_eq!(first.len(), 1);
    // Closed: the whole file reads to its end, footer and all.
    let r = read(&py, &first[0]);
    assert_eq!(r["stopped_by"], Value::Null, "{r}");
    check_contents(&r);
    // The telemetry shows it, and the dashboard with it.
    let state = g.get("/api/state").await.unwrap();
    assert_eq!(state["telemetry"]["record"]["on"], false, "{state}");

    let (status, v) = g
        .request("POST", "/api/record", JSON, Some(r#"{"on": true}"#))
        .await
        .unwrap();
    assert_eq!((status, &v["on"]), (200, &json!(true)), "{v}");
    tokio::time::sleep(Duration::from_millis(1500)).await;
    // SIGTERM: the gateway closes the file as it stops.
    assert!(g.terminate().await.unwrap().success());
    let all = files(&dir);
    assert_eq!(all.len(), 2, "{all:?}");
    let r = read(&py, &all[1]);
    assert_eq!(r["stopped_by"], Value::Null, "{r}");
    check_contents(&r);
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unwritable_directory_stops_the_recording_with_a_warning_never_the_driving() {
    let blocker = fresh_dir("blocker");
    std::fs::write(&blocker, b"a file where the directory should be").unwrap();
    let dir = blocker.join("sessions");
    let g = Gateway::start(
        GATEWAY,
        &[
            "--sim",
            "--sim-human",
            "script",
            "--record",
            dir.to_str().unwrap(),
        ],
    )
    .await
    .unwrap();
    let st = wait_until(&g, "the warning", |v| v["warning"].is_string()).await;
    assert_eq!(st["on"], false);
    assert!(
        st["warning"].as_str().unwrap().contains("cannot record"),
        "{st}"
    );
    // The scripted hand still drives the car.
    let until = Instant::now() + WAIT;
    loop {
        let s = g.get("/api/state").await.unwrap();
        assert!(s["telemetry"]["record"]["warning"].is_string(), "{s}");
        if s["state"] == "Driving" {
            break;
        }
        assert!(Instant::now() < until, "never drove: {s}\n{}", g.log());
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let _ = std::fs::remove_file(&blocker);
}
