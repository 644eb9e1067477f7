//! The gateway library on the simulator, in process: what reaches the
//! simulated car when the operator stops or the gateway shuts down.
#![allow(clippy::unwrap_used)]

mod common;

use std::sync::Arc;
use std::time::{Duration, Instant};

use control_core::VehicleCommand;
use server::cli::SimHuman;
use server::config::Config;
use server::devices::sim::SimRig;
use server::gateway::Running;
use server::state::{HandTarget, Shared};

async fn sim_gateway() -> (Running, Arc<SimRig>) {
    let mut config = Config::default();
    server::devices::sim::align_sensors(&mut config);
    let (devices, rig) = server::devices::sim::start(&config, SimHuman::Browser, None).unwrap();
    let g = server::gateway::serve_loopback(devices, rig.clone(), config)
        .await
        .unwrap();
    (g, rig)
}

async fn wait_for(what: &str, mut cond: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(10);
    while !cond() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

fn speed(s: &Shared) -> f64 {
    s.sim.as_ref().unwrap().truth().1
}

fn last_command(rig: &SimRig) -> Option<VehicleCommand> {
    rig.car_stats()
        .and_then(|st| st.last_command)
        .map(|c| c.effective())
}

/// Grip at home, then push the throttle forward (`Δθ3` of the speed sign),
/// repeating the target as the dashboard streams it (a silent hand lets go).
async fn drive(shared: &Arc<Shared>) {
    let target = Arc::new(std::sync::Mutex::new([0.0; 3]));
    common::hold_hand(shared, target.clone());
    wait_for("driving", || {
        shared.snapshot.load().out.state == control_core::State::Driving
    })
    .await;
    *target.lock().unwrap() = [0.0, 0.0, shared.signs.speed * 0.25];
    wait_for("the car moving", || speed(shared) > 0.3).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn estop_reaches_the_car_as_zero_and_it_stops() {
    let (g, rig) = sim_gateway().await;
    let shared = g.shared.clone();
    drive(&shared).await;
    assert!(last_command(&rig).unwrap().v > 0.0);
    shared.estop();
    wait_for("zero at the car", || {
        last_command(&rig) == Some(VehicleCommand::ZERO)
    })
    .await;
    let flags = rig.car_stats().unwrap().last_command.unwrap().flags;
    assert_ne!(
        flags & drivers::vehicle::CMD_ESTOP,
        0,
        "the car is told it is an e-stop"
    );
    wait_for("the car at rest", || speed(&shared) == 0.0).await;
    g.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_commands_zero_before_the_loop_ends() {
    let (g, rig) = sim_gateway().await;
    let shared = g.shared.clone();
    drive(&shared).await;
    let report = g.stop().await.unwrap();
    assert!(report.ticks > 100);
    // The loop is gone; what the car last heard is zero, and it stops.
    wait_for("zero at the car", || {
        last_command(&rig) == Some(VehicleCommand::ZERO)
    })
    .await;
    wait_for("the car at rest", || speed(&shared) == 0.0).await;
}

/// The dead-man's rules, with the time given: a gripping hand silent for
/// more than 0.5 s is let go once; an idle one (released, centred) never;
/// a closed socket lets go only for the client that last moved the hand.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_hand_dead_man_lets_go_once_and_only_for_its_client() {
    use server::lease::Holder;
    use server::state::{HAND_TIMEOUT, LetGo};
    let (g, _rig) = sim_gateway().await;
    let s = g.shared.clone();
    let (me, other) = (Holder::Ws(1), Holder::Ws(2));
    let grip = |target: [f64; 3], grip: bool| {
        s.hand(&me, HandTarget { target, grip }).unwrap();
        Instant::now()
    };
    let mut events = s.outgoing.subscribe();

    let at = grip([0.0; 3], true);
    assert_eq!(s.hand_dead_man(None, at + HAND_TIMEOUT / 2), None);
    assert_eq!(s.hand_dead_man(Some(&other), at), None, "not its client");
    let later = at + HAND_TIMEOUT + Duration::from_millis(10);
    assert_eq!(s.hand_dead_man(None, later), Some(LetGo::Silent));
    assert_eq!(s.hand_dead_man(None, later), None, "let go once");
    assert_eq!(
        s.hand_dead_man(Some(&me), later),
        None,
        "nothing left to let go"
    );

    let at = grip([0.0, 0.0, 0.1], false);
    assert_eq!(
        s.hand_dead_man(Some(&me), at),
        Some(LetGo::Closed),
        "off home"
    );

    let at = grip([0.0; 3], false);
    assert_eq!(
        s.hand_dead_man(None, at + HAND_TIMEOUT * 4),
        None,
        "at rest"
    );
    assert_eq!(s.hand_dead_man(Some(&me), at), None, "at rest");

    // Each let-go is an event naming why.
    let mut whys = Vec::new();
    while let Ok(e) = events.try_recv() {
        if let server::state::Outgoing::Event(text) = e {
            let v: serde_json::Value = serde_json::from_str(text.as_str()).unwrap();
            if v["kind"] == "hand" {
                whys.push(v["why"].as_str().unwrap().to_string());
            }
        }
    }
    assert_eq!(whys, ["silent", "closed"]);
    g.stop().await;
}

/// `[arm] motors = "roboclaw"` on the simulator: two emulated Roboclaws on one
/// pty drive the arm (the firmware only streams its encoders), the handle
/// drives the car through them, and a Roboclaw's status error is a named Fault
/// that zeroes every duty.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn roboclaws_drive_the_arm_and_their_faults_are_named() {
    use control_core::{ArmMotorFault, MotorFault, Reason, State};
    let mut config = Config::default();
    server::devices::sim::align_sensors(&mut config);
    config.arm.motors = server::config::Motors::Roboclaw;
    let (devices, rig) = server::devices::sim::start(&config, SimHuman::Browser, None).unwrap();
    let g = server::gateway::serve_loopback(devices, rig.clone(), config)
        .await
        .unwrap();
    let shared = g.shared.clone();
    drive(&shared).await;
    let emu = rig.roboclaws().unwrap();
    for a in [0x80, 0x81] {
        let st = emu.stats_of(a).unwrap();
        assert!(st.duty_packets[0] > 0, "{a:#04x}: {st:?}");
        assert_eq!(st.serial_timeout, Duration::from_millis(200));
    }
    // Each joint's measured update rate (over a full second of acks).
    wait_for("an update rate per joint", || {
        let m = shared.snapshot.load().arm.motors.unwrap();
        m.packets > 0 && m.updates_per_s.iter().all(|&r| r > 0.0)
    })
    .await;

    emu.set_status(0x81, drivers::roboclaw::STATUS_M1_OVERCURRENT);
    let fault = ArmMotorFault {
        address: 0x81,
        fault: MotorFault::OverCurrentM1,
    };
    wait_for("the named fault", || {
        let out = shared.snapshot.load().out;
        out.state == State::Fault && out.reason == Reason::ArmMotorFault { fault }
    })
    .await;
    wait_for("every duty zero", || {
        emu.stats_of(0x80).unwrap().applied == [0, 0]
            && emu.stats_of(0x81).unwrap().applied == [0, 0]
    })
    .await;
    wait_for("zero at the car", || {
        last_command(&rig) == Some(VehicleCommand::ZERO)
    })
    .await;
    g.stop().await;
}
