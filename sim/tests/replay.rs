//! `teleop-sim replay` on a recording written the way the gateway writes
//! them (MCAP, ROS 2 CDR messages, `settings` and `config` metadata).

#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use ros_msgs::teleop::Grip;
use ros_msgs::{Header, JointState, Message, Time};

fn sim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_teleop-sim"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// 3 s of input: grip at home, push the throttle forward for 2 s, let go.
fn write_recording(path: &Path) {
    let core = control_core::Config::default();
    let file = std::fs::File::create(path).unwrap();
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .compression_threads(0)
        .create(std::io::BufWriter::new(file))
        .unwrap();
    let js = w
        .add_schema(
            JointState::NAME,
            "ros2msg",
            JointState::definition().as_bytes(),
        )
        .unwrap();
    let gs = w
        .add_schema(Grip::NAME, "ros2msg", Grip::definition().as_bytes())
        .unwrap();
    let jc = w
        .add_channel(js, "/arm/joint_states", "cdr", &BTreeMap::new())
        .unwrap();
    let gc = w
        .add_channel(gs, "/arm/grip", "cdr", &BTreeMap::new())
        .unwrap();
    let gains = serde_json::to_string(&control_core::Gains::default()).unwrap();
    let mode = serde_json::to_string(&control_core::Mode {
        drive: control_core::Drive::Full,
        ..control_core::Mode::default()
    })
    .unwrap();
    w.write_metadata(&mcap::records::Metadata {
        name: "settings".into(),
        metadata: BTreeMap::from([("gains".into(), gains), ("mode".into(), mode)]),
    })
    .unwrap();
    let t0 = 1_800_000_000_000_000_000u64;
    let mut cdr = ros_msgs::CdrWriter::new();
    let mut seq = 0;
    let mut put = |w: &mut mcap::Writer<_>, ch: u16, ns: u64, bytes: &[u8]| {
        seq += 1;
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: seq,
                log_time: ns,
                publish_time: ns,
            },
            bytes,
        )
        .unwrap();
    };
    for ms in 0..3000u64 {
        let ns = t0 + ms * 1_000_000;
        let push = if (300..2300).contains(&ms) { 0.1 } else { 0.0 };
        let mut q = core.q_home;
        q[2] += core.signs.speed * push;
        let m = JointState {
            header: Header {
                stamp: Time::from_nanos(ns),
                frame_id: "phantom".into(),
            },
            name: vec!["joint1".into(), "joint2".into(), "joint3".into()],
            position: q.to_vec(),
            velocity: vec![0.0; 3],
            effort: vec![0.0; 3],
        };
        put(&mut w, jc, ns, m.encode(&mut cdr));
        if ms == 0 || ms == 2300 {
            let g = Grip {
                header: Header::default(),
                state: if ms == 0 { Grip::HELD } else { Grip::RELEASED },
            };
            put(&mut w, gc, ns, g.encode(&mut cdr));
        }
        if ms % 1000 == 999 {
            w.flush().unwrap();
        }
    }
    w.finish().unwrap();
}

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("replay-{name}-{}.mcap", std::process::id()))
}

#[test]
fn replay_reports_each_release_with_recorded_and_other_gains_deterministically() {
    let path = tmp("whole");
    write_recording(&path);
    let p = path.to_str().unwrap();
    let a = json(&sim(&["replay", p, "--json", "--gains", r#"{"kd": 1.0}"#]));
    let b = json(&sim(&["replay", p, "--json", "--gains", r#"{"kd": 1.0}"#]));
    assert_eq!(a, b, "same file, same seed: same report");
    assert_eq!(a["torn"], false);
    let stops = a["recorded"]["stops"].as_array().unwrap();
    // The release inside the input, then the final one at its end.
    assert!(!stops.is_empty(), "{a}");
    assert!(stops[0]["speed_mps"].as_f64().unwrap() > 0.05, "{a}");
    assert!(stops[0]["distance_m"].as_f64().unwrap() > 0.0, "{a}");
    assert!(a["recorded"]["peak_force_n"].as_f64().unwrap() > 0.0);
    assert_eq!(a["gains"]["kd"], 1.0);
    assert_ne!(a["candidate"], a["recorded"], "other gains, other outcome");
    let table = sim(&["replay", p]);
    assert!(table.status.success());
    assert!(String::from_utf8_lossy(&table.stdout).contains("release 1"));
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn a_torn_recording_replays_up_to_its_last_chunk_and_bad_gains_are_refused() {
    let path = tmp("torn");
    write_recording(&path);
    let bytes = std::fs::read(&path).unwrap();
    // Cut inside the last chunk, as a kill -9 would.
    std::fs::write(&path, &bytes[..bytes.len() * 3 / 4]).unwrap();
    let p = path.to_str().unwrap();
    let v = json(&sim(&["replay", p, "--json"]));
    assert_eq!(v["torn"], true, "{v}");
    assert!(v["input_s"].as_f64().unwrap() > 1.0, "{v}");
    let bad = sim(&["replay", p, "--gains", r#"{"kq": 1}"#]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("kq"));
    let out_of_range = sim(&["replay", p, "--gains", r#"{"kp": 9999}"#]);
    assert_eq!(out_of_range.status.code(), Some(2));
    let missing = sim(&["replay", "/nonexistent.mcap"]);
    assert_eq!(missing.status.code(), Some(1));
    std::fs::remove_file(&path).unwrap();
}
