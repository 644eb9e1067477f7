//! Kinematics (spec §2): FK at home, the Jacobian against a finite difference, R (eq 10).
#![allow(clippy::unwrap_used)]

use control_core::forces::phantom_from_body;
use control_core::kinematics::{cylindrical, forward, jacobian};
use control_core::params::{ArmGeometry, Phantom15};
use nalgebra::Vector3;
use proptest::prelude::*;

const GEOM: ArmGeometry = ArmGeometry { a: 0.215, b: 0.170 };

#[test]
fn forward_at_zero_pose_is_upper_arm_ahead_forearm_down() {
    let x = forward(&GEOM, &Vector3::zeros());
    assert!((x - Vector3::new(0.0, 0.215, -0.170)).norm() < 1e-12, "{x}");
}

#[test]
fn forward_with_forearm_horizontal_reaches_a_plus_b_along_y() {
    let q = Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2);
    let x = forward(&GEOM, &q);
    assert!((x - Vector3::new(0.0, 0.385, 0.0)).norm() < 1e-12, "{x}");
}

#[test]
fn yaw_turns_the_handle_toward_minus_x() {
    // θ1 = +90° swings the handle from +y to −x (eq 22's −sin θ1 term).
    let q = Vector3::new(std::f64::consts::FRAC_PI_2, 0.0, 0.0);
    let x = forward(&GEOM, &q);
    assert!(
        (x - Vector3::new(-0.215, 0.0, -0.170)).norm() < 1e-12,
        "{x}"
    );
}

#[test]
fn r_maps_car_forward_to_phantom_plus_y_and_left_to_minus_x() {
    let r = phantom_from_body();
    assert_eq!(r * Vector3::x(), Vector3::y());
    assert_eq!(r * Vector3::y(), -Vector3::x());
    assert_eq!(r * Vector3::z(), Vector3::z());
    assert!((r.determinant() - 1.0).abs() < 1e-12);
}

fn pose_in_limits() -> impl Strategy<Value = Vector3<f64>> {
    let lim = Phantom15::cavusoglu().joint_limits;
    (
        lim[0][0]..lim[0][1],
        lim[1][0]..lim[1][1],
        lim[2][0]..lim[2][1],
    )
        .prop_map(|(a, b, c)| Vector3::new(a, b, c))
        .prop_filter("coupling limits", |q| {
            Phantom15::cavusoglu().within_limits(q)
        })
}

proptest! {
    #[test]
    fn jacobian_matches_central_difference(q in pose_in_limits()) {
        let j = jacobian(&GEOM, &q);
        let h = 1e-6;
        for col in 0..3 {
            let mut dq = Vector3::zeros();
            dq[col] = h;
            let fd = (forward(&GEOM, &(q + dq)) - forward(&GEOM, &(q - dq))) / (2.0 * h);
            for row in 0..3 {
                prop_assert!((j[(row, col)] - fd[row]).abs() < 1e-8,
                    "J[{row},{col}] = {} vs fd {} at q = {q}", j[(row, col)], fd[row]);
            }
        }
    }

    #[test]
    fn cylindrical_agrees_with_cartesian(q in pose_in_limits()) {
        let x = forward(&GEOM, &q);
        let c = cylindrical(&GEOM, &q);
        prop_assert!((x.x.hypot(x.y) - c.r.abs()).abs() < 1e-12);
        prop_assert!((x.z - c.z).abs() < 1e-12);
        prop_assert_eq!(c.theta, q.x);
    }
}
