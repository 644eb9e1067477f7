//! Every supervisor transition, table-driven, refusals and NaN included.

use control_core::gains::{Drive, GripMode};
use control_core::plausibility::Implausible;
use control_core::supervisor::{
    Decision, Input, Observation, Reason, ResetRefusal, State, Supervisor,
};

/// Links up, drive full, grip sensor held, handle at home, no requests.
fn ok() -> Observation {
    Observation {
        estop: false,
        reset: false,
        arm_link_up: true,
        vehicle_link_up: true,
        non_finite: None,
        arm_clock_stalled: false,
        arm_implausible: None,
        sensor_missing: None,
        arm_motor_fault: None,
        vehicle_intrusion: None,
        drive: Drive::Full,
        grip_mode: GripMode::Sensor,
        grip: Some(true),
        at_home: true,
    }
}

/// A supervisor brought into `state` through legal transitions.
fn supervisor_in(state: State) -> Supervisor {
    let mut s = Supervisor::default();
    let path: &[Observation] = match state {
        State::Disarmed => &[],
        State::Driving => &[ok()],
        State::Homing => &[
            ok(),
            Observation {
                grip: Some(false),
                ..ok()
            },
        ],
        State::EStopped => &[Observation {
            estop: true,
            ..ok()
        }],
        State::Fault => &[Observation {
            arm_link_up: false,
            ..ok()
        }],
    };
    for o in path {
        s.step(o);
    }
    assert_eq!(s.state(), state, "setup path for {state:?}");
    s
}

struct Row {
    name: &'static str,
    from: State,
    obs: Observation,
    to: State,
    reason: Reason,
    reset: Option<Result<(), ResetRefusal>>,
}

fn row(name: &'static str, from: State, obs: Observation, to: State, reason: Reason) -> Row {
    Row {
        name,
        from,
        obs,
        to,
        reason,
        reset: None,
    }
}

fn table() -> Vec<Row> {
    use State::*;
    let nan = Some(Input::Gyro(2));
    let off_home = Observation {
        at_home: false,
        ..ok()
    };
    let released = Observation {
        grip: Some(false),
        ..ok()
    };
    let lost = Observation { grip: None, ..ok() };
    let reset = |o: Observation| Observation { reset: true, ..o };
    let mut rows = vec![
        // Arming.
        row("arms at home", Disarmed, ok(), Driving, Reason::Armed),
        row(
            "refuses to arm off home",
            Disarmed,
            off_home,
            Disarmed,
            Reason::WaitingForHome,
        ),
        row(
            "drive disabled",
            Disarmed,
            Observation {
                drive: Drive::Disabled,
                ..ok()
            },
            Disarmed,
            Reason::DriveDisabled,
        ),
        row(
            "no grip: no arming",
            Disarmed,
            released,
            Disarmed,
            Reason::GripReleased,
        ),
        row(
            "lost grip: no arming",
            Disarmed,
            lost,
            Disarmed,
            Reason::GripSignalLost,
        ),
        row(
            "always-held arms without a grip signal",
            Disarmed,
            Observation {
                grip_mode: GripMode::AlwaysHeld,
                grip: None,
                ..ok()
            },
            Driving,
            Reason::Armed,
        ),
        // Driving.
        row(
            "keeps driving off home",
            Driving,
            off_home,
            Driving,
            Reason::Armed,
        ),
        row(
            "release → homing",
            Driving,
            released,
            Homing,
            Reason::GripReleased,
        ),
        row(
            "grip signal lost → homing",
            Driving,
            lost,
            Homing,
            Reason::GripSignalLost,
        ),
        row(
            "always-held ignores the grip",
            Driving,
            Observation {
                grip_mode: GripMode::AlwaysHeld,
                grip: Some(false),
                at_home: false,
                ..ok()
            },
            Driving,
            Reason::Armed,
        ),
        row(
            "drive disabled while driving",
            Driving,
            Observation {
                drive: Drive::Disabled,
                at_home: false,
                ..ok()
            },
            Disarmed,
            Reason::DriveDisabled,
        ),
        row(
            "arm link down",
            Driving,
            Observation {
                arm_link_up: false,
                ..ok()
            },
            Fault,
            Reason::ArmLinkDown,
        ),
        row(
            "vehicle link down",
            Driving,
            Observation {
                vehicle_link_up: false,
                ..ok()
            },
            Fault,
            Reason::VehicleLinkDown,
        ),
        row(
            "NaN while driving",
            Driving,
            Observation {
                non_finite: nan,
                ..ok()
            },
            Fault,
            Reason::NonFinite {
                input: Input::Gyro(2),
            },
        ),
        // Homing.
        row(
            "homing, still released",
            Homing,
            Observation {
                grip: Some(false),
                at_home: false,
                ..ok()
            },
            Homing,
            Reason::GripReleased,
        ),
        row(
            "regripped off home keeps homing",
            Homing,
            off_home,
            Homing,
            Reason::WaitingForHome,
        ),
        row(
            "regripped at home drives",
            Homing,
            ok(),
            Driving,
            Reason::Armed,
        ),
        row(
            "NaN while homing",
            Homing,
            Observation {
                non_finite: Some(Input::JointAngle(0)),
                ..ok()
            },
            Fault,
            Reason::NonFinite {
                input: Input::JointAngle(0),
            },
        ),
        // Fault.
        row(
            "fault persists while the link is down",
            Fault,
            Observation {
                arm_link_up: false,
                ..ok()
            },
            Fault,
            Reason::ArmLinkDown,
        ),
        row(
            "recovered off home: disarmed",
            Fault,
            off_home,
            Disarmed,
            Reason::WaitingForHome,
        ),
        row(
            "recovered at home: arms",
            Fault,
            ok(),
            Driving,
            Reason::Armed,
        ),
        // E-stop latching.
        row(
            "latched: ok inputs do not release",
            EStopped,
            ok(),
            EStopped,
            Reason::EStop,
        ),
        row(
            "latched: faults do not override",
            EStopped,
            Observation {
                arm_link_up: false,
                non_finite: nan,
                ..ok()
            },
            EStopped,
            Reason::EStop,
        ),
    ];
    for from in [Disarmed, Driving, Homing, Fault, EStopped] {
        rows.push(row(
            "e-stop from any state",
            from,
            Observation {
                estop: true,
                at_home: false,
                ..ok()
            },
            EStopped,
            Reason::EStop,
        ));
    }
    for from in [Disarmed, Driving, Homing, Fault] {
        rows.push(row(
            "implausible arm reading → fault",
            from,
            Observation {
                arm_implausible: Some((1, Implausible::TooFast)),
                ..ok()
            },
            Fault,
            Reason::ArmImplausible {
                joint: 1,
                check: Implausible::TooFast,
            },
        ));
    }
    for from in [Disarmed, Driving, Homing, Fault] {
        rows.push(row(
            "stalled arm clock → fault",
            from,
            Observation {
                arm_clock_stalled: true,
                ..ok()
            },
            Fault,
            Reason::ArmClockStalled,
        ));
    }
    rows.push(row(
        "a stalled clock is named before the silent link and the stale reading",
        Driving,
        Observation {
            arm_clock_stalled: true,
            arm_link_up: false,
            arm_implausible: Some((2, Implausible::Jumped)),
            ..ok()
        },
        Fault,
        Reason::ArmClockStalled,
    ));
    rows.push(row(
        "a stalled clock does not release a latched e-stop",
        EStopped,
        Observation {
            arm_clock_stalled: true,
            ..ok()
        },
        EStopped,
        Reason::EStop,
    ));
    rows.push(row(
        "a NaN is named before an implausible reading",
        Driving,
        Observation {
            non_finite: nan,
            arm_implausible: Some((1, Implausible::TooFast)),
            ..ok()
        },
        Fault,
        Reason::NonFinite {
            input: Input::Gyro(2),
        },
    ));
    rows.push(row(
        "an implausible reading does not release a latched e-stop",
        EStopped,
        Observation {
            arm_implausible: Some((0, Implausible::OutOfRange)),
            ..ok()
        },
        EStopped,
        Reason::EStop,
    ));
    let refusals = [
        (
            "reset refused off home",
            off_home,
            ResetRefusal::HandleOffHome,
        ),
        (
            "reset refused, arm link down",
            Observation {
                arm_link_up: false,
                ..ok()
            },
            ResetRefusal::Fault(Reason::ArmLinkDown),
        ),
        (
            "reset refused, vehicle link down",
            Observation {
                vehicle_link_up: false,
                ..ok()
            },
            ResetRefusal::Fault(Reason::VehicleLinkDown),
        ),
        (
            "reset refused on NaN",
            Observation {
                non_finite: nan,
                ..ok()
            },
            ResetRefusal::Fault(Reason::NonFinite {
                input: Input::Gyro(2),
            }),
        ),
        (
            "reset refused, arm clock stalled",
            Observation {
                arm_clock_stalled: true,
                ..ok()
            },
            ResetRefusal::Fault(Reason::ArmClockStalled),
        ),
        (
            "reset refused on an implausible arm reading",
            Observation {
                arm_implausible: Some((2, Implausible::OutOfRange)),
                ..ok()
            },
            ResetRefusal::Fault(Reason::ArmImplausible {
                joint: 2,
                check: Implausible::OutOfRange,
            }),
        ),
        (
            "reset refused with e-stop",
            Observation {
                estop: true,
                ..ok()
            },
            ResetRefusal::EStopRequested,
        ),
    ];
    for (name, obs, why) in refusals {
        rows.push(Row {
            name,
            from: EStopped,
            obs: reset(obs),
            to: EStopped,
            reason: Reason::EStop,
            reset: Some(Err(why)),
        });
    }
    rows.push(Row {
        name: "reset accepted at home",
        from: EStopped,
        obs: reset(ok()),
        to: Disarmed,
        reason: Reason::ResetAccepted,
        reset: Some(Ok(())),
    });
    rows.push(Row {
        name: "reset when not latched is a no-op",
        from: Driving,
        obs: reset(off_home),
        to: Driving,
        reason: Reason::Armed,
        reset: Some(Ok(())),
    });
    rows
}

#[test]
fn every_transition() {
    for r in table() {
        let mut s = supervisor_in(r.from);
        let d = s.step(&r.obs);
        let want = Decision {
            state: r.to,
            reason: r.reason,
            reset: r.reset,
        };
        assert_eq!(d, want, "{} (from {:?})", r.name, r.from);
        assert_eq!(
            (s.state(), s.reason()),
            (r.to, r.reason),
            "{}: stored state",
            r.name
        );
    }
}

#[test]
fn reset_then_arm_on_the_next_tick_only() {
    let mut s = supervisor_in(State::EStopped);
    let d = s.step(&Observation {
        reset: true,
        ..ok()
    });
    assert_eq!(d.state, State::Disarmed);
    assert_eq!(s.step(&ok()).state, State::Driving);
}

#[test]
fn estop_stays_latched_forever_without_reset() {
    let mut s = supervisor_in(State::EStopped);
    for _ in 0..1000 {
        assert_eq!(s.step(&ok()).state, State::EStopped);
    }
}

#[test]
fn an_arm_motor_controller_fault_is_a_named_fault_and_refuses_reset() {
    use control_core::supervisor::{ArmMotorFault, MotorFault};
    let fault = ArmMotorFault {
        address: 0x81,
        fault: MotorFault::OverCurrentM2,
    };
    let mut s = supervisor_in(State::Driving);
    let d = s.step(&Observation {
        arm_motor_fault: Some(fault),
        ..ok()
    });
    assert_eq!(
        (d.state, d.reason),
        (State::Fault, Reason::ArmMotorFault { fault })
    );
    assert_eq!(
        d.reason.to_string(),
        "arm motor fault: motor controller 0x81: M2 over current"
    );
    // Under an e-stop, a reset is refused while the fault lasts, and names it.
    let mut s = supervisor_in(State::EStopped);
    let d = s.step(&Observation {
        reset: true,
        arm_motor_fault: Some(fault),
        ..ok()
    });
    assert_eq!(
        d.reset,
        Some(Err(ResetRefusal::Fault(Reason::ArmMotorFault { fault })))
    );
    // Cleared: back through Disarmed, never straight to driving.
    let mut s = supervisor_in(State::Driving);
    s.step(&Observation {
        arm_motor_fault: Some(fault),
        ..ok()
    });
    let d = s.step(&Observation {
        at_home: false,
        ..ok()
    });
    assert_eq!(d.state, State::Disarmed);
}

#[test]
fn another_writer_on_a_car_topic_is_a_named_fault_that_refuses_reset() {
    use control_core::{VehicleIntrusion, VehicleTopic, WriterGuid};
    let intrusion = VehicleIntrusion {
        topic: VehicleTopic::Scan,
        writer: WriterGuid([0xab; 16]),
    };
    let mut s = supervisor_in(State::Driving);
    let d = s.step(&Observation {
        vehicle_intrusion: Some(intrusion),
        ..ok()
    });
    assert_eq!(d.state, State::Fault);
    assert_eq!(d.reason, Reason::VehicleIntrusion { intrusion });
    assert_eq!(
        d.reason.to_string(),
        "another writer on the car's scan topic: abababababababababababab.abababab"
    );
    // Latched and the intruder still there: the reset is refused, naming it.
    let mut s = supervisor_in(State::EStopped);
    let d = s.step(&Observation {
        reset: true,
        vehicle_intrusion: Some(intrusion),
        ..ok()
    });
    assert_eq!(
        d.reset,
        Some(Err(ResetRefusal::Fault(Reason::VehicleIntrusion {
            intrusion
        })))
    );
    assert_eq!(d.state, State::EStopped);
}

#[test]
fn a_stalled_arm_clock_is_a_named_fault_refuses_reset_and_drives_again_only_from_home() {
    let stalled = Observation {
        arm_clock_stalled: true,
        ..ok()
    };
    let mut s = supervisor_in(State::Driving);
    let d = s.step(&stalled);
    assert_eq!((d.state, d.reason), (State::Fault, Reason::ArmClockStalled));
    assert_eq!(
        d.reason.to_string(),
        "arm clock stalled: its samples' time does not advance, they are refused"
    );
    let mut e = supervisor_in(State::EStopped);
    let d = e.step(&Observation {
        reset: true,
        ..stalled
    });
    assert_eq!(
        d.reset,
        Some(Err(ResetRefusal::Fault(Reason::ArmClockStalled)))
    );
    assert_eq!(d.state, State::EStopped);
    // The clock advances again with the handle away from home: disarmed until it is home.
    let d = s.step(&Observation {
        at_home: false,
        ..ok()
    });
    assert_eq!(
        (d.state, d.reason),
        (State::Disarmed, Reason::WaitingForHome)
    );
    assert_eq!(s.step(&ok()).state, State::Driving);
}

/// The refusals as the API sends them (`"reason"` of a refused reset): a
/// wrapped fault is the fault's own JSON, as before the wrapping; the words
/// are the refusal's.
#[test]
fn a_refusal_reads_and_serialises_as_it_did() {
    let cases = [
        (
            ResetRefusal::Fault(Reason::VehicleLinkDown),
            r#"{"kind":"vehicle_link_down"}"#,
            "the vehicle link is down",
        ),
        (
            ResetRefusal::Fault(Reason::ArmImplausible {
                joint: 2,
                check: Implausible::OutOfRange,
            }),
            r#"{"kind":"arm_implausible","joint":2,"check":"out_of_range"}"#,
            "the arm's reading is implausible: joint 2 ",
        ),
        (
            ResetRefusal::HandleOffHome,
            r#"{"kind":"handle_off_home"}"#,
            "the handle is away from home: bring it inside the dead band first",
        ),
        (
            ResetRefusal::EStopRequested,
            r#"{"kind":"e_stop_requested"}"#,
            "an e-stop was requested at the same time",
        ),
    ];
    for (refusal, json, words) in cases {
        assert_eq!(serde_json::to_string(&refusal).expect("serialises"), json);
        assert!(refusal.to_string().starts_with(words), "{refusal}");
    }
}
