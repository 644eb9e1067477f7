//! The speed governor on the simulator, in process: full throttle at the
//! obstacle scene's wall stops short of it, over the UDP link and over the
//! ROS 2 link (the latter inside a private network namespace).
#![allow(clippy::unwrap_used)]

mod common;
use e2e::ros2 as support;

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use server::cli::{SimHuman, SimVehicle};
use server::config::Config;

/// One rig at a time: two simulated rigs (and DDS) on a loaded 2-core machine
/// would starve each other's links into a false `Fault`.
static ONE_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// The obstacle scene's end wall, m (`sim/scenes/obstacle.toml`).
const WALL_X: f64 = 6.3;

async fn wait_for(
    what: &str,
    within: Duration,
    mut cond: impl FnMut() -> bool,
) -> Result<(), String> {
    let deadline = Instant::now() + within;
    while !cond() {
        if Instant::now() > deadline {
            return Err(format!("timed out waiting for {what}"));
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    Ok(())
}

async fn full_throttle_at_the_wall(vehicle: SimVehicle) {
    // The e2e tests' relaxed timing: a loaded machine must not fake a link-down.
    let mut config = Config::default();
    config.control.spin_us = 0;
    config.arm.link_timeout_ms = 1000;
    config.vehicle.link_timeout_ms = 500;
    server::devices::sim::align_sensors(&mut config);
    let (devices, rig) = server::devices::sim::start_with(
        &config,
        SimHuman::Browser,
        Some(Path::new("obstacle")),
        vehicle,
        0.0,
    )
    .unwrap();
    let g = server::gateway::serve_loopback(devices, rig.clone(), config)
        .await
        .unwrap();
    let shared = g.shared.clone();
    let target = Arc::new(std::sync::Mutex::new([0.0; 3]));
    let _hand = common::hold_hand(&shared, target.clone());
    wait_for("driving", Duration::from_secs(20), || {
        shared.snapshot.load().out.state == control_core::State::Driving
    })
    .await
    .unwrap();
    // The throttle joint as far as it goes forward: v_max. A loaded machine
    // can starve the hand's stream past its 0.5 s dead-man (the supervisor
    // then homes and disarms); the driver then does what a person would:
    // back home, grip, push again.
    let push = [0.0, 0.0, shared.signs.speed * 0.6];
    let why = || format!("{:?} {:?}", rig.car_truth(), shared.snapshot.load().out);
    let driving = || shared.snapshot.load().out.state == control_core::State::Driving;
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut fast = false;
    let stopped_at_the_wall = loop {
        assert!(
            Instant::now() < deadline,
            "{vehicle:?}: never stopped at the wall: {}",
            why()
        );
        if !driving() {
            *target.lock().unwrap() = [0.0; 3];
            wait_for("driving again", Duration::from_secs(20), driving)
                .await
                .unwrap_or_else(|e| panic!("{e}: {}", why()));
        }
        *target.lock().unwrap() = push;
        tokio::time::sleep(Duration::from_millis(50)).await;
        let t = rig.car_truth();
        fast |= t.v > 1.0;
        // Held there a while, still pushing, and still driving.
        if t.pose[0] > 4.0 && t.v.abs() < 0.01 && driving() {
            tokio::time::sleep(Duration::from_secs(1)).await;
            if driving() {
                break rig.car_truth();
            }
        }
    };
    assert!(
        fast,
        "{vehicle:?}: full throttle never got the car over 1 m/s"
    );
    let t = stopped_at_the_wall;
    let snap = shared.snapshot.load();
    let params = sim::car::CarParams::default();
    let gap = WALL_X - (t.pose[0] + params.body_center + params.radius);
    assert_eq!(t.collisions, 0, "{vehicle:?}: it touched the wall: {t:?}");
    assert!(gap > 0.05, "{vehicle:?}: {gap:.3} m from the wall: {t:?}");
    assert!(t.v.abs() < 0.01, "{vehicle:?}: {t:?}");
    let gov = snap
        .out
        .governor
        .unwrap_or_else(|| panic!("{vehicle:?}: the governor names its limit: {:?}", snap.out));
    assert_eq!(gov.sensor, 0, "the front sensor sets it");
    assert!(gov.limit < 0.05, "{gov:?}");
    drop(g);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_throttle_at_the_wall_stops_short_over_udp() {
    let _one = ONE_AT_A_TIME.lock().await;
    full_throttle_at_the_wall(SimVehicle::Udp).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_throttle_at_the_wall_stops_short_over_ros2() {
    let _one = ONE_AT_A_TIME.lock().await;
    if !support::in_netns() {
        support::rerun_in_netns("full_throttle_at_the_wall_stops_short_over_ros2");
        return;
    }
    full_throttle_at_the_wall(SimVehicle::Ros2).await;
}
