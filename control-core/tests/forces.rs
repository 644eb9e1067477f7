//! Force terms (spec §4) against hand-computed values.
#![allow(clippy::unwrap_used)]

use control_core::forces::{
    acceleration, clamp_norm, feed_forward, home_spring, nearest, obstacle, phantom_from_body, pwm,
};
use control_core::params::{MAX_SENSORS, Motor, Phantom15, RangeSensor};
use nalgebra::Vector3;
use std::f64::consts::FRAC_PI_2;

fn close(a: Vector3<f64>, b: Vector3<f64>) -> bool {
    (a - b).norm() < 1e-12
}

#[test]
fn feed_forward_is_gravity_plus_viscous() {
    let arm = Phantom15::cavusoglu();
    // G2 = ½g(2·0.215·0.0202 + 2·(−0.0368)·0.2359 + 0.215·0.0249)·cos θ2
    let g2 = 0.5 * 9.81 * (2.0 * 0.215 * 0.0202 - 2.0 * 0.0368 * 0.2359 + 0.215 * 0.0249);
    // G3 = ½g(0.170·0.0202 + 2·0.0325·0.0249 − 2·0.0527·0.1906)·sin θ3
    let g3 = 0.5 * 9.81 * (0.170 * 0.0202 + 2.0 * 0.0325 * 0.0249 - 2.0 * 0.0527 * 0.1906);
    let q = Vector3::new(0.3, 0.0, FRAC_PI_2);
    let qd = Vector3::new(1.0, -2.0, 4.0);
    let tau = feed_forward(&arm, 0.001, &q, &qd);
    assert!(
        close(tau, Vector3::new(0.001, g2 - 0.002, g3 + 0.004)),
        "{tau}"
    );
    // At θ2 = 90°, θ3 = 0 the gravity terms vanish.
    let tau = feed_forward(
        &arm,
        0.0,
        &Vector3::new(0.0, FRAC_PI_2, 0.0),
        &Vector3::zeros(),
    );
    assert!(tau.norm() < 1e-12);
}

#[test]
fn acceleration_feedback_pushes_the_handle_against_the_car_acceleration() {
    // Car speeds up forward at 2 m/s² and turns left (a_y = 1): F_a = −R·A·a.
    let f = acceleration(&[5.0, 3.0, 0.0], &Vector3::new(2.0, 1.0, 0.5));
    // A·a = (10, 3, 0); R·(10, 3, 0) = (−3, 10, 0); negated:
    assert!(close(f, Vector3::new(3.0, -10.0, 0.0)), "{f}");
}

#[test]
fn nearest_picks_the_first_of_the_smallest() {
    assert_eq!(nearest(&[]), None);
    assert_eq!(nearest(&[2.0, 0.5, 0.5, 1.0]), Some((1, 0.5)));
}

fn sensors() -> [RangeSensor; 4] {
    [
        RangeSensor { bearing: 0.0 },
        RangeSensor { bearing: FRAC_PI_2 },
        RangeSensor {
            bearing: -FRAC_PI_2,
        },
        RangeSensor {
            bearing: std::f64::consts::PI,
        },
    ]
}

#[test]
fn obstacle_spring_only_under_its_threshold() {
    let th = [0.5; MAX_SENSORS];
    let s = sensors();
    // Just above and at the threshold: no force.
    assert_eq!(
        obstacle(60.0, &th, &s, &[0.51, 3.0, 3.0, 3.0]),
        Vector3::zeros()
    );
    assert_eq!(
        obstacle(60.0, &th, &s, &[0.5, 3.0, 3.0, 3.0]),
        Vector3::zeros()
    );
    // Front sensor at 0.3 m: −60·0.2·R·x̂ = (0, −12, 0).
    let f = obstacle(60.0, &th, &s, &[0.3, 3.0, 3.0, 3.0]);
    assert!(close(f, Vector3::new(0.0, -12.0, 0.0)), "{f}");
    // Left sensor nearest at 0.4 m: −60·0.1·R·ŷ = −6·(−1, 0, 0) = (6, 0, 0).
    let f = obstacle(60.0, &th, &s, &[0.45, 0.4, 3.0, 3.0]);
    assert!((f - Vector3::new(6.0, 0.0, 0.0)).norm() < 1e-9, "{f}");
}

#[test]
fn obstacle_uses_the_nearest_sensors_own_threshold() {
    let mut th = [0.5; MAX_SENSORS];
    th[3] = 0.2;
    // Rear is nearest at 0.3 but its threshold is 0.2: no force even though front (0.4) is under 0.5.
    assert_eq!(
        obstacle(60.0, &th, &sensors(), &[0.4, 3.0, 3.0, 0.3]),
        Vector3::zeros()
    );
}

#[test]
fn home_spring_is_pd_on_position() {
    let f = home_spring(
        15.0,
        5.0,
        &Vector3::new(0.01, 0.2, 0.0),
        &Vector3::new(0.0, 0.215, 0.0),
        &Vector3::new(0.0, 0.1, 0.0),
    );
    assert!(close(f, Vector3::new(-0.15, 0.225 - 0.5, 0.0)), "{f}");
}

#[test]
fn clamp_scales_the_vector_keeping_its_direction() {
    let (f, clamped) = clamp_norm(Vector3::new(6.0, 8.0, 0.0), 5.0);
    assert!(clamped);
    assert!(close(f, Vector3::new(3.0, 4.0, 0.0)), "{f}");
    let (f, clamped) = clamp_norm(Vector3::new(3.0, 0.0, 0.0), 5.0);
    assert!(!clamped);
    assert_eq!(f, Vector3::new(3.0, 0.0, 0.0));
    assert_eq!(clamp_norm(Vector3::zeros(), 0.0), (Vector3::zeros(), false));
}

#[test]
fn pwm_normalises_per_motor_and_saturates() {
    let motor = Motor::default();
    let gear = [13.3, 11.2, 11.2];
    // u = τ/g·R/(K_t·V): 0.1 N·m on joint 1 → 0.1/13.3·2.18/(0.0234·12).
    let expect0 = 0.1 / 13.3 * 2.18 / (0.0234 * 12.0);
    let (duty, sat) = pwm(&Vector3::new(0.1, -5.0, 5.0), &gear, &motor);
    assert!((duty[0] - expect0).abs() < 1e-12);
    assert_eq!(&duty[1..], &[-1.0, 1.0]);
    assert_eq!(sat, [false, true, true]);
}

#[test]
fn r_is_a_rotation() {
    let r = phantom_from_body();
    assert!((r * r.transpose() - nalgebra::Matrix3::identity()).norm() < 1e-12);
}
