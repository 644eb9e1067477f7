//! Mapping signs against `R` (eq 10): which way each force pushes the command.
//!
//! The felt force should oppose what caused it: an obstacle ahead, or the car
//! speeding up, pushes the handle toward less speed; an obstacle on the left,
//! or the centripetal acceleration of a left turn, toward steering right.
//! With the paper's printed signs (eq 5) both come out the other way.

use control_core::forces::{acceleration, obstacle};
use control_core::kinematics::jacobian;
use control_core::params::{ArmGeometry, MAX_SENSORS, RangeSensor};
use control_core::{Gains, Mapping, MappingSigns, mapping::map_handle};
use nalgebra::Vector3;
use std::f64::consts::FRAC_PI_2;

/// How the command `(steer, v)` changes when the handle is pushed by `f` at
/// home: the joint motion a small force causes is `Jᵀ·f`, mapped to a command.
fn command_push(signs: MappingSigns, f: Vector3<f64>) -> (f64, f64) {
    let geom = ArmGeometry::default();
    let home = Vector3::zeros();
    let gains = Gains {
        dead_band: 0.0,
        ..Gains::default()
    };
    let dq = jacobian(&geom, &home).transpose() * f * 1e-3;
    let c = map_handle(Mapping::Joint, signs, &gains, &geom, &(home + dq), &home);
    (c.steer, c.v)
}

fn front_obstacle() -> Vector3<f64> {
    let sensors = [RangeSensor { bearing: 0.0 }];
    obstacle(60.0, &[0.5; MAX_SENSORS], &sensors, &[0.3])
}

fn left_obstacle() -> Vector3<f64> {
    let sensors = [RangeSensor { bearing: FRAC_PI_2 }];
    obstacle(60.0, &[0.5; MAX_SENSORS], &sensors, &[0.3])
}

#[test]
fn consistent_signs_make_every_force_oppose_its_cause() {
    let s = MappingSigns::CONSISTENT_WITH_R;
    let (_, dv) = command_push(s, front_obstacle());
    assert!(dv < 0.0, "obstacle ahead slows: {dv}");
    let (_, dv) = command_push(s, acceleration(&[5.0; 3], &Vector3::new(2.0, 0.0, 0.0)));
    assert!(dv < 0.0, "speeding up pushes back: {dv}");
    let (dphi, _) = command_push(s, left_obstacle());
    assert!(dphi < 0.0, "obstacle on the left steers right: {dphi}");
    let (dphi, _) = command_push(s, acceleration(&[5.0; 3], &Vector3::new(0.0, 2.0, 0.0)));
    assert!(
        dphi < 0.0,
        "a left turn's centripetal pull steers back right: {dphi}"
    );
}

#[test]
fn the_papers_printed_signs_push_the_other_way() {
    let s = MappingSigns::PAPER;
    assert!(command_push(s, front_obstacle()).1 > 0.0);
    assert!(command_push(s, left_obstacle()).0 > 0.0);
}

#[test]
fn only_unit_signs_are_valid() {
    assert!(MappingSigns::PAPER.is_valid());
    assert!(MappingSigns::CONSISTENT_WITH_R.is_valid());
    assert!(
        !MappingSigns {
            steer: 0.5,
            speed: 1.0
        }
        .is_valid()
    );
    assert!(
        !MappingSigns {
            steer: 1.0,
            speed: f64::NAN
        }
        .is_valid()
    );
}
