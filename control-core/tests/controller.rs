//! The whole tick: what reaches the car and the motors when things go right and wrong.
#![allow(clippy::unwrap_used)]

use control_core::{
    Config, Controller, Drive, Feedback, Gains, GripMode, Input, Inputs, Mapping, MappingSigns,
    Mode, Reason, ResetRefusal, State, VehicleCommand,
};

const DT: f64 = 0.001;

fn driving_mode() -> Mode {
    Mode {
        drive: Drive::Full,
        ..Mode::default()
    }
}

/// A controller that has armed at home.
fn armed() -> Controller {
    let mut c = Controller::new(Config::default());
    c.set_mode(driving_mode());
    let out = c.step(&Inputs::default(), DT);
    assert_eq!(out.state, State::Driving);
    c
}

/// The default mapping signs: which way of θ1 steers left, of θ3 drives forward.
fn signs() -> MappingSigns {
    Config::default().signs
}

/// Handle pushed `forward` rad on the throttle joint (positive drives forward).
fn pushed(forward: f64) -> Inputs {
    Inputs {
        q: [0.0, 0.0, signs().speed * forward],
        ..Inputs::default()
    }
}

/// Handle turned `left` rad on the yaw joint and pushed `forward` rad.
fn handle(left: f64, forward: f64) -> Inputs {
    Inputs {
        q: [signs().steer * left, 0.0, signs().speed * forward],
        ..Inputs::default()
    }
}

fn run(c: &mut Controller, inputs: &Inputs, ticks: usize) -> control_core::Outputs {
    let mut out = c.step(inputs, DT);
    for _ in 1..ticks {
        out = c.step(inputs, DT);
    }
    out
}

fn assert_all_zero(out: &control_core::Outputs, why: &str) {
    assert_eq!(out.command, VehicleCommand::ZERO, "{why}: command");
    assert_eq!(out.pwm, [0.0; 3], "{why}: pwm");
    assert_eq!(out.tau, [0.0; 3], "{why}: tau");
}

#[test]
fn starts_disarmed_with_drive_disabled_and_commands_zero() {
    let mut c = Controller::new(Config::default());
    let out = run(&mut c, &pushed(0.3), 10);
    assert_eq!(out.state, State::Disarmed);
    assert_eq!(out.reason, Reason::DriveDisabled);
    assert_eq!(out.command, VehicleCommand::ZERO);
}

#[test]
fn refuses_to_arm_off_home() {
    let mut c = Controller::new(Config::default());
    c.set_mode(driving_mode());
    let out = run(&mut c, &pushed(0.3), 100);
    assert_eq!(out.state, State::Disarmed);
    assert_eq!(out.reason, Reason::WaitingForHome);
    assert_eq!(out.command, VehicleCommand::ZERO);
    // The home spring pulls it back meanwhile (eq 21): a torque is applied.
    assert!(out.tau.iter().any(|t| t.abs() > 1e-6));
}

#[test]
fn drives_with_the_signs_of_eq_5_inside_the_limits() {
    let mut c = armed();
    let g = *c.gains();
    // 0.2 rad forward → v = β·(0.2 − band) = 4·0.17 = 0.68 m/s, after the rate limit settles.
    let out = run(&mut c, &pushed(0.2), 1000);
    assert!(
        (out.command.v - g.beta * (0.2 - g.dead_band)).abs() < 1e-9,
        "{:?}",
        out.command
    );
    // 0.1 rad to the left → φ = α·(0.1 − band).
    let out = c.step(&handle(0.1, 0.2), DT);
    assert!((out.command.steer - g.alpha * (0.1 - g.dead_band)).abs() < 1e-9);
    // Far out: saturated at v_max and steer_max.
    let far = handle(1.0, 1.5);
    let out = run(&mut c, &far, 2000);
    assert_eq!(out.command.v, g.v_max);
    assert_eq!(out.command.steer, g.steer_max);
}

#[test]
fn dead_band_commands_exactly_zero() {
    let mut c = armed();
    let inside = Inputs {
        q: [0.02, 0.0, -0.02],
        ..Inputs::default()
    };
    let out = run(&mut c, &inside, 100);
    assert_eq!(out.state, State::Driving);
    assert_eq!(out.command, VehicleCommand::ZERO);
}

#[test]
fn speed_is_rate_limited_up_but_stops_at_once() {
    let mut c = armed();
    let rate = c.gains().v_rate;
    let out = c.step(&pushed(1.0), DT);
    assert!(
        (out.command.v - rate * DT).abs() < 1e-12,
        "first tick moves by rate·dt"
    );
    let out = run(&mut c, &pushed(1.0), 100);
    assert!((out.command.v - 101.0 * rate * DT).abs() < 1e-9);
    // E-stop: zero on the very tick, not ramped down.
    let out = c.step(
        &Inputs {
            estop: true,
            ..pushed(1.0)
        },
        DT,
    );
    assert_eq!(out.state, State::EStopped);
    assert_all_zero(&out, "e-stop");
}

#[test]
fn estop_latches_and_reset_is_refused_off_home_then_accepted_at_home() {
    let mut c = armed();
    run(&mut c, &pushed(0.5), 200);
    let out = c.step(
        &Inputs {
            estop: true,
            ..pushed(0.5)
        },
        DT,
    );
    assert_all_zero(&out, "e-stop tick");
    let out = run(&mut c, &pushed(0.5), 50);
    assert_eq!(out.state, State::EStopped);
    assert_all_zero(&out, "latched");
    let out = c.step(
        &Inputs {
            reset: true,
            ..pushed(0.5)
        },
        DT,
    );
    assert_eq!(out.reset, Some(Err(ResetRefusal::HandleOffHome)));
    assert_eq!(out.state, State::EStopped);
    let out = c.step(
        &Inputs {
            reset: true,
            vehicle_link_up: false,
            ..Inputs::default()
        },
        DT,
    );
    assert_eq!(
        out.reset,
        Some(Err(ResetRefusal::Fault(Reason::VehicleLinkDown)))
    );
    let out = c.step(
        &Inputs {
            reset: true,
            ..Inputs::default()
        },
        DT,
    );
    assert_eq!(out.reset, Some(Ok(())));
    assert_eq!(out.state, State::Disarmed);
    assert_eq!(out.command, VehicleCommand::ZERO);
    assert_eq!(c.step(&Inputs::default(), DT).state, State::Driving);
}

#[test]
fn lost_links_command_zero() {
    for (arm, vehicle, reason) in [
        (false, true, Reason::ArmLinkDown),
        (true, false, Reason::VehicleLinkDown),
    ] {
        let mut c = armed();
        run(&mut c, &pushed(0.5), 200);
        let out = c.step(
            &Inputs {
                arm_link_up: arm,
                vehicle_link_up: vehicle,
                ..pushed(0.5)
            },
            DT,
        );
        assert_eq!((out.state, out.reason), (State::Fault, reason));
        assert_all_zero(&out, "link down");
        // Coming back off home does not resume driving.
        let out = run(&mut c, &pushed(0.5), 10);
        assert_eq!(out.state, State::Disarmed);
        assert_eq!(out.command, VehicleCommand::ZERO);
    }
}

/// Armed, with the paper's law alone: the speed governor would (rightly)
/// hold a car 0.2 m from a wall at zero.
fn armed_ungoverned() -> Controller {
    let mut c = armed();
    c.set_mode(Mode {
        governor: false,
        ..driving_mode()
    });
    c
}

#[test]
fn dropped_handle_homes_with_pure_pd_and_commands_zero() {
    let mut c = armed_ungoverned();
    let mut inputs = pushed(0.5);
    inputs.acc = [3.0, 1.0, 9.81];
    inputs.ranges[0] = 0.2;
    let held = run(&mut c, &inputs, 300);
    assert!(held.command.v > 0.0);
    assert!(held.forces.accel.iter().any(|f| f.abs() > 0.0));
    assert!(held.forces.obstacle.iter().any(|f| f.abs() > 0.0));
    for grip in [Some(false), None] {
        let mut c = armed_ungoverned();
        run(&mut c, &inputs, 300);
        let out = c.step(&Inputs { grip, ..inputs }, DT);
        assert_eq!(out.state, State::Homing);
        assert_eq!(out.command, VehicleCommand::ZERO, "grip {grip:?}");
        // Eq 21: only the home spring acts.
        assert_eq!(out.forces.accel, [0.0; 3]);
        assert_eq!(out.forces.obstacle, [0.0; 3]);
        assert!(out.forces.home.iter().any(|f| f.abs() > 0.0));
        assert_eq!(out.forces.total, out.forces.home);
    }
}

#[test]
fn without_grip_sensor_the_loop_keeps_eq_15() {
    let mut c = Controller::new(Config::default());
    c.set_mode(Mode {
        grip: GripMode::AlwaysHeld,
        ..driving_mode()
    });
    let inputs = Inputs {
        grip: None,
        acc: [2.0, 0.0, 9.81],
        ..pushed(0.3)
    };
    c.step(&Inputs::default(), DT);
    let out = run(&mut c, &inputs, 100);
    assert_eq!(out.state, State::Driving);
    assert!(out.command.v > 0.0);
    assert!(
        out.forces.accel[1] < 0.0,
        "forward acceleration pushes the handle to −y"
    );
}

#[test]
fn every_non_finite_input_faults_names_it_and_commands_zero() {
    type Poison = fn(&mut Inputs);
    let cases: [(Poison, Input); 6] = [
        (|i| i.q[1] = f64::NAN, Input::JointAngle(1)),
        (|i| i.qd[2] = f64::INFINITY, Input::JointRate(2)),
        (|i| i.acc[0] = f64::NAN, Input::Accelerometer(0)),
        (|i| i.gyro[2] = f64::NEG_INFINITY, Input::Gyro(2)),
        (|i| i.ranges[3] = f64::NAN, Input::Range(3)),
        (|_| {}, Input::Dt),
    ];
    for (poison, input) in cases {
        let mut c = armed();
        run(&mut c, &pushed(0.4), 200);
        let mut inputs = pushed(0.4);
        poison(&mut inputs);
        let dt = if input == Input::Dt { f64::NAN } else { DT };
        let out = c.step(&inputs, dt);
        assert_eq!(out.state, State::Fault, "{input}");
        assert_eq!(out.reason, Reason::NonFinite { input });
        assert_all_zero(&out, "non-finite");
        assert!(out.forces.total.iter().all(|f| f.is_finite()));
    }
}

#[test]
fn an_implausible_arm_reading_faults_names_the_joint_and_commands_zero() {
    use control_core::plausibility::{ArmLimits, Implausible};
    // counts[2] = 2^31 − 1 through the default drive: θ3 ≈ 294 125 rad, finite.
    let wild = f64::from(i32::MAX) * std::f64::consts::TAU / (4096.0 * 11.2);
    assert!((wild - 294_125.0).abs() < 1.0, "{wild}");
    type Tamper = fn(&mut Inputs, f64);
    let cases: [(Tamper, u8, Implausible); 4] = [
        (|i, w| i.q[2] = w, 2, Implausible::OutOfRange),
        (|i, _| i.q[0] = -2.0, 0, Implausible::OutOfRange),
        (|i, _| i.qd[1] = 80.0, 1, Implausible::TooFast),
        // 1 rad in one sample, 1 ms apart by the gateway's clock, whatever time_us said.
        (|i, _| i.step_rate[2] = 1.0 / 0.011, 2, Implausible::Jumped),
    ];
    for (tamper, joint, check) in cases {
        let mut c = armed();
        let driving = run(&mut c, &pushed(0.4), 500);
        assert!(driving.command.v > 0.0 && driving.pwm.iter().any(|d| d.abs() > 0.0));
        let mut inputs = pushed(0.4);
        tamper(&mut inputs, wild);
        let out = run(&mut c, &inputs, 500);
        assert_eq!(out.state, State::Fault, "{check:?}");
        assert_eq!(out.reason, Reason::ArmImplausible { joint, check });
        assert_all_zero(&out, "implausible arm");
        // A reset cannot clear it either.
        let out = c.step(
            &Inputs {
                estop: true,
                ..inputs
            },
            DT,
        );
        assert_eq!(out.state, State::EStopped);
        let out = c.step(
            &Inputs {
                reset: true,
                ..inputs
            },
            DT,
        );
        assert_eq!(
            out.reset,
            Some(Err(ResetRefusal::Fault(Reason::ArmImplausible {
                joint,
                check
            })))
        );
    }
    // Like any fault it clears with the reading, and driving resumes only through home.
    let mut c = armed();
    let mut inputs = pushed(0.4);
    inputs.q[2] = wild;
    run(&mut c, &inputs, 10);
    let out = run(&mut c, &pushed(0.4), 10);
    assert_eq!(out.state, State::Disarmed);
    assert_eq!(out.command, VehicleCommand::ZERO);
    assert_eq!(run(&mut c, &Inputs::default(), 1).state, State::Driving);
    // The limits are the controller's configuration.
    let cfg = Config {
        arm_limits: ArmLimits {
            joint_limits_rad: [[-0.1, 0.1]; 3],
            ..ArmLimits::default()
        },
        ..Config::default()
    };
    let mut c = Controller::new(cfg);
    c.set_mode(driving_mode());
    let out = c.step(&pushed(0.4), DT);
    assert_eq!(
        out.reason,
        Reason::ArmImplausible {
            joint: 2,
            check: Implausible::OutOfRange
        }
    );
}

#[test]
fn a_stalled_arm_clock_faults_commands_zero_and_refuses_reset_while_it_lasts() {
    use control_core::plausibility::Implausible;
    let mut c = armed();
    let driving = run(&mut c, &pushed(0.4), 500);
    assert!(driving.command.v > 0.0);
    // The driver refuses the stalled samples; the reading it keeps is the last good one.
    let stalled = Inputs {
        arm_clock_stalled: true,
        ..pushed(0.4)
    };
    let out = run(&mut c, &stalled, 100);
    assert_eq!(
        (out.state, out.reason),
        (State::Fault, Reason::ArmClockStalled)
    );
    assert_all_zero(&out, "stalled arm clock");
    // Named before the link its refusals silence, and before a check of its stale reading.
    let out = c.step(
        &Inputs {
            arm_link_up: false,
            step_rate: [0.0, 0.0, 500.0],
            ..stalled
        },
        DT,
    );
    assert_eq!(out.reason, Reason::ArmClockStalled);
    c.step(
        &Inputs {
            estop: true,
            ..stalled
        },
        DT,
    );
    let out = c.step(
        &Inputs {
            reset: true,
            q: [0.0; 3],
            ..stalled
        },
        DT,
    );
    assert_eq!(
        out.reset,
        Some(Err(ResetRefusal::Fault(Reason::ArmClockStalled)))
    );
    assert_eq!(out.state, State::EStopped);
    let out = c.step(
        &Inputs {
            reset: true,
            ..Inputs::default()
        },
        DT,
    );
    assert_eq!(out.reset, Some(Ok(())));
    // Without the e-stop: the clock advances again with the handle pushed, so
    // the car waits for it at home.
    let mut c = armed();
    run(&mut c, &stalled, 10);
    let out = run(&mut c, &pushed(0.4), 10);
    assert_eq!(
        (out.state, out.command),
        (State::Disarmed, VehicleCommand::ZERO)
    );
    assert_eq!(run(&mut c, &Inputs::default(), 1).state, State::Driving);
    // And the jump check works on the fresh reading again.
    let out = c.step(
        &Inputs {
            step_rate: [0.0, 0.0, 91.0],
            ..Inputs::default()
        },
        DT,
    );
    assert_eq!(
        out.reason,
        Reason::ArmImplausible {
            joint: 2,
            check: Implausible::Jumped
        }
    );
}

#[test]
fn ranges_beyond_the_configured_sensors_are_ignored() {
    let mut c = armed();
    let mut inputs = Inputs::default();
    inputs.ranges[7] = f64::NAN;
    assert_eq!(c.step(&inputs, DT).state, State::Driving);
}

#[test]
fn bad_gains_are_refused_whole_and_change_nothing() {
    let mut c = armed();
    let before = *c.gains();
    for bad in [
        Gains {
            kp: f64::NAN,
            ..before
        },
        Gains { kd: -1.0, ..before },
        Gains {
            accel: [1.0, f64::INFINITY, 0.0],
            ..before
        },
        Gains {
            v_max: 1e6,
            ..before
        },
    ] {
        assert!(c.set_gains(bad).is_err());
        assert_eq!(*c.gains(), before);
    }
    let errs = Gains {
        kd: -1.0,
        accel: [0.0, f64::NAN, 0.0],
        ..before
    }
    .validate()
    .unwrap_err();
    let fields: Vec<_> = errs.iter().map(|e| e.field.as_str()).collect();
    assert_eq!(fields, ["kd", "accel[1]"]);
    assert!(errs[0].reason.contains("[0, 50]"), "{}", errs[0].reason);
    assert!(Gains::default().is_valid());
}

#[test]
fn force_is_clamped_at_the_device_limit() {
    let mut c = armed();
    c.set_gains(Gains {
        accel: [50.0; 3],
        ..*c.gains()
    })
    .unwrap();
    let out = c.step(
        &Inputs {
            acc: [20.0, 20.0, 9.81],
            ..Inputs::default()
        },
        DT,
    );
    let total = out.forces.total;
    let norm = (total[0].powi(2) + total[1].powi(2) + total[2].powi(2)).sqrt();
    assert!(out.forces.clamped);
    assert!(
        (norm - Config::default().force_limit).abs() < 1e-9,
        "{norm}"
    );
}

#[test]
fn feedback_terms_switch_off_one_by_one() {
    let inputs = {
        let mut i = pushed(0.3);
        i.acc = [2.0, 1.0, 9.81];
        i.ranges[1] = 0.1;
        i
    };
    let with = |fb: Feedback| {
        let mut c = armed();
        c.set_mode(Mode {
            feedback: fb,
            ..driving_mode()
        });
        run(&mut c, &inputs, 5)
    };
    let all = Feedback::default();
    let nz = |v: [f64; 3]| v.iter().any(|x| x.abs() > 0.0);
    let out = with(all);
    assert!(
        nz(out.forces.accel) && nz(out.forces.obstacle) && nz(out.forces.home) && nz(out.tau_ff)
    );
    assert!(!nz(with(Feedback {
        acceleration: false,
        ..all
    })
    .forces
    .accel));
    assert!(!nz(with(Feedback {
        obstacle: false,
        ..all
    })
    .forces
    .obstacle));
    assert!(!nz(with(Feedback {
        homing: false,
        ..all
    })
    .forces
    .home));
    assert!(!nz(with(Feedback {
        gravity: false,
        ..all
    })
    .tau_ff));
}

#[test]
fn obstacle_warning_names_the_sensor_even_with_the_spring_off() {
    let mut c = armed();
    c.set_mode(Mode {
        feedback: Feedback {
            obstacle: false,
            ..Feedback::default()
        },
        ..driving_mode()
    });
    let mut inputs = Inputs::default();
    inputs.ranges[2] = 0.25;
    let w = c.step(&inputs, DT).obstacle_warning.unwrap();
    assert_eq!((w.sensor, w.distance, w.threshold), (2, 0.25, 0.5));
}

#[test]
fn steer_only_never_commands_speed() {
    let mut c = armed();
    c.set_mode(Mode {
        drive: Drive::SteerOnly,
        ..driving_mode()
    });
    c.step(&Inputs::default(), DT);
    let out = run(&mut c, &handle(-0.3, 0.8), 500);
    assert_eq!(out.state, State::Driving);
    assert_eq!(out.command.v, 0.0);
    assert!(out.command.steer < 0.0, "turned right");
}

#[test]
fn cylindrical_mapping_drives_on_the_radius() {
    let mut c = Controller::new(Config::default());
    c.set_mode(Mode {
        mapping: Mapping::Cylindrical,
        ..driving_mode()
    });
    c.step(&Inputs::default(), DT);
    // Raising θ3 swings the forearm out: r grows, v = speed·β_r·(r − r_home).
    let out = run(
        &mut c,
        &Inputs {
            q: [0.0, 0.0, 0.6],
            ..Inputs::default()
        },
        2000,
    );
    assert_eq!(out.state, State::Driving);
    assert!(out.command.v * signs().speed > 0.0, "{:?}", out.command);
}

#[test]
fn changing_the_mapping_re_arms_from_home() {
    let mut c = armed();
    run(&mut c, &pushed(0.5), 100);
    c.set_mode(Mode {
        mapping: Mapping::Cylindrical,
        ..driving_mode()
    });
    let out = c.step(&pushed(0.5), DT);
    assert_ne!(out.state, State::Driving);
    assert_eq!(out.command, VehicleCommand::ZERO);
}

#[test]
fn mode_changes_never_release_a_latched_estop() {
    let mut c = armed();
    c.step(
        &Inputs {
            estop: true,
            ..Inputs::default()
        },
        DT,
    );
    c.set_mode(Mode {
        drive: Drive::Disabled,
        ..driving_mode()
    });
    c.set_mode(Mode {
        mapping: Mapping::Cylindrical,
        ..driving_mode()
    });
    let out = run(&mut c, &Inputs::default(), 10);
    assert_eq!(out.state, State::EStopped);
    assert_eq!(out.command, VehicleCommand::ZERO);
}

#[test]
fn a_biased_accelerometer_stops_pushing_once_parked() {
    let mut c = armed();
    // The gain this test was written for (the default was 5 until issue 14).
    c.set_gains(Gains {
        accel: [5.0, 5.0, 0.0],
        ..Gains::default()
    })
    .unwrap();
    let biased = Inputs {
        acc: [0.3, 0.2, 9.9],
        ..Inputs::default()
    };
    let first = c.step(&biased, DT);
    assert!(
        first.forces.accel[1].abs() > 1.0,
        "the bias is felt at first: {:?}",
        first.forces.accel
    );
    // At home the command is zero: the car is parked and the rest reading is learnt.
    let out = run(&mut c, &biased, 20_000);
    assert_eq!(out.command, VehicleCommand::ZERO);
    assert!(
        out.forces.accel.iter().all(|f| f.abs() < 0.01),
        "{:?}",
        out.forces.accel
    );
    assert!((c.accel_at_rest()[0] - 0.3).abs() < 1e-3);
}

#[test]
fn a_range_sensor_the_car_stops_reporting_is_a_fault_never_a_clear_road() {
    let mut c = armed();
    let near = {
        let mut i = pushed(0.3);
        i.ranges[0] = 0.2;
        i
    };
    let out = run(&mut c, &near, 200);
    assert_eq!(out.state, State::Driving);
    assert!(out.obstacle_warning.is_some());
    // The car sends a frame with no ranges while four sensors are configured.
    let silent = Inputs {
        n_ranges: 0,
        ranges: [f64::MAX; control_core::params::MAX_SENSORS],
        ..pushed(0.3)
    };
    let out = c.step(&silent, DT);
    assert_eq!(out.state, State::Fault);
    assert_eq!(out.reason, Reason::SensorMissing { sensor: 0 });
    assert_all_zero(&out, "sensor missing");
    // Only the last one missing is named as such.
    let three = Inputs {
        n_ranges: 3,
        ..pushed(0.0)
    };
    assert_eq!(
        c.step(&three, DT).reason,
        Reason::SensorMissing { sensor: 3 }
    );
    // An e-stop latched meanwhile is not released while a sensor is missing.
    c.step(
        &Inputs {
            estop: true,
            ..three
        },
        DT,
    );
    let out = c.step(
        &Inputs {
            reset: true,
            ..three
        },
        DT,
    );
    assert_eq!(
        out.reset,
        Some(Err(ResetRefusal::Fault(Reason::SensorMissing {
            sensor: 3
        })))
    );
    // Every sensor back: the fault clears to Disarmed; the handle must come home.
    let out = c.step(&Inputs::default(), DT);
    assert_ne!(out.state, State::Fault);
}

#[test]
fn the_governor_holds_the_speed_to_what_the_car_can_stop_from() {
    let p = Config::default().governor;
    let mut c = armed();
    // Full throttle, clear road: the handle's speed.
    let free = run(&mut c, &pushed(1.0), 1000);
    assert!(free.command.v > 1.0, "{:?}", free.command);
    assert_eq!(free.governor, None, "nothing ahead within range: no limit");
    // A wall 0.8 m ahead: at most sqrt(2·a·(d − margin − v·t)).
    let mut wall = pushed(1.0);
    wall.ranges[0] = 0.8;
    let out = run(&mut c, &wall, 5);
    let g = out.governor.expect("a limit");
    assert_eq!((g.sensor, g.distance), (0, 0.8));
    let bound = (2.0 * p.brake_decel * (0.8 - p.margin)).sqrt();
    assert!(out.command.v <= bound + 1e-9, "{} > {bound}", out.command.v);
    assert!(out.command.v > 0.0);
    // Within the margin: zero forward, but reversing away is free (no rear obstacle).
    wall.ranges[0] = 0.25;
    assert_eq!(run(&mut c, &wall, 5).command.v, 0.0);
    let mut back = pushed(-0.5);
    back.ranges[0] = 0.25;
    assert!(run(&mut c, &back, 1000).command.v < -0.5);
}

#[test]
fn reversing_toward_a_rear_obstacle_is_governed_by_the_rear_sensor() {
    let mut c = armed();
    let mut inputs = pushed(-0.5);
    inputs.ranges[3] = 0.35;
    // A side sensor nearer still does not stop the car.
    inputs.ranges[1] = 0.1;
    let out = run(&mut c, &inputs, 1000);
    let g = out.governor.unwrap_or_else(|| panic!("a limit: {out:?}"));
    assert_eq!(g.sensor, 3);
    assert!(
        out.command.v < 0.0 && out.command.v.abs() <= g.limit + 1e-9,
        "{out:?}"
    );
    inputs.ranges[3] = 0.2;
    assert_eq!(run(&mut c, &inputs, 5).command.v, 0.0);
}

#[test]
fn the_governor_never_adds_speed_and_can_be_switched_off() {
    let mut c = armed();
    let mut slow = pushed(0.05);
    slow.ranges[0] = 3.0;
    let governed = run(&mut c, &slow, 1000).command.v;
    let mut c = armed_ungoverned();
    assert_eq!(run(&mut c, &slow, 1000).command.v, governed);
    let mut near = pushed(1.0);
    near.ranges[0] = 0.25;
    assert!(run(&mut c, &near, 1000).command.v > 1.0, "off means off");
}

#[test]
fn the_ttc_law_feels_a_fast_approach_earlier_than_a_creep() {
    use control_core::ObstacleLaw;
    let ttc = |c: &mut Controller| {
        c.set_mode(Mode {
            governor: false,
            feedback: Feedback {
                obstacle_law: ObstacleLaw::Ttc,
                ..Feedback::default()
            },
            ..driving_mode()
        });
    };
    let norm = |f: [f64; 3]| f.iter().map(|x| x * x).sum::<f64>().sqrt();
    // 0.6 m ahead: beyond the 0.5 m threshold, so eq 12 is silent.
    let mut fast = pushed(1.0);
    fast.ranges[0] = 0.6;
    let mut c = armed_ungoverned();
    assert_eq!(norm(run(&mut c, &fast, 1000).forces.obstacle), 0.0);
    let mut c = armed();
    ttc(&mut c);
    let pushed_fast = norm(run(&mut c, &fast, 1000).forces.obstacle);
    assert!(pushed_fast > 0.0, "approaching at >1 m/s is felt at 0.6 m");
    let mut creep = pushed(0.03);
    creep.ranges[0] = 0.6;
    let mut c = armed();
    ttc(&mut c);
    assert_eq!(
        norm(run(&mut c, &creep, 1000).forces.obstacle),
        0.0,
        "creeping is eq 12"
    );
}

#[test]
fn passivity_damps_a_car_force_that_pushes_the_way_the_handle_moves() {
    // The car braking (body −x) pushes the handle toward +y, and the handle
    // is moving toward +y (θ3 rising at home): the car term generates energy.
    let moving = Inputs {
        qd: [0.0, 0.0, 0.5],
        acc: [-1.0, 0.0, control_core::params::G],
        ..Inputs::default()
    };
    let slow = Inputs {
        vehicle_rtt_s: Some(0.5),
        ..moving
    };
    let with_flag = |on: bool| {
        let mut c = armed();
        c.set_mode(Mode {
            feedback: Feedback {
                passivity: on,
                ..Feedback::default()
            },
            ..driving_mode()
        });
        c
    };
    // Off, on a fast link: untouched.
    let out = run(&mut with_flag(false), &moving, 5);
    assert!(out.forces.accel[1] > 0.5 && out.xd[1] > 0.0, "{out:?}");
    assert!(!out.passivity.active && out.passivity.alpha == 0.0);
    let plain = out.forces.total[1];
    // Off, but the round trip is over Config::passivity_rtt_s: it runs.
    let out = run(&mut with_flag(false), &slow, 5);
    assert!(out.passivity.active && out.passivity.alpha > 0.0, "{out:?}");
    assert!(
        out.forces.total[1] < plain,
        "damped: {} vs {plain}",
        out.forces.total[1]
    );
    assert!(out.passivity.dissipated_j > 0.0);
    // The flag alone runs it too.
    let mut c = with_flag(true);
    let out = run(&mut c, &moving, 5);
    assert!(out.passivity.active && out.passivity.alpha > 0.0, "{out:?}");
    // Not driving: off, and the observer starts again from zero.
    let out = c.step(
        &Inputs {
            estop: true,
            ..moving
        },
        DT,
    );
    assert_eq!(out.passivity, Default::default());
}
