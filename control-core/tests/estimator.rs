//! Dead reckoning (spec §1): integrates the bicycle model, and its drift stays bounded.

use control_core::estimator::{Estimator, EstimatorParams, wrap_angle};
use nalgebra::Vector3;

#[test]
fn straight_acceleration_integrates_speed_and_distance() {
    let mut e = Estimator::new(EstimatorParams {
        blend_tau: f64::INFINITY,
        ..EstimatorParams::default()
    });
    // 1 m/s² for 1 s from rest: v = 1, x = 0.5.
    for _ in 0..1000 {
        e.update(&Vector3::new(1.0, 0.0, 0.0), 0.0, 1.0, 0.001);
    }
    let s = e.estimate();
    assert!((s.v_body[0] - 1.0).abs() < 1e-9);
    assert!((s.pose[0] - 0.5).abs() < 2e-3, "{:?}", s.pose);
}

#[test]
fn steady_turn_follows_a_circle() {
    let mut e = Estimator::new(EstimatorParams {
        blend_tau: f64::INFINITY,
        ..EstimatorParams::default()
    });
    // Reach 1 m/s straight, then turn at ω = 1 rad/s with the centripetal
    // a_y = ω·v_x of eq 2: a full circle returns to where the turn began.
    for _ in 0..1000 {
        e.update(&Vector3::new(1.0, 0.0, 0.0), 0.0, 1.0, 0.001);
    }
    let start = e.estimate().pose;
    let steps = (std::f64::consts::TAU / 0.001).round() as usize;
    for _ in 0..steps {
        e.update(&Vector3::new(0.0, 1.0, 0.0), 1.0, 1.0, 0.001);
    }
    let s = e.estimate();
    let miss = (s.pose[0] - start[0]).hypot(s.pose[1] - start[1]);
    assert!(miss < 0.01, "{:?} vs {:?}", s.pose, start);
    assert!((s.v_body[0] - 1.0).abs() < 1e-6);
    assert!(s.v_body[1].abs() < 1e-6);
}

#[test]
fn accelerometer_bias_error_is_bounded_by_bias_times_tau() {
    let p = EstimatorParams::default();
    let mut e = Estimator::new(p);
    let bias = 0.2;
    // Commanded 1 m/s, true speed 1 m/s, accelerometer biased: after a minute
    // the speed error stays under bias·τ instead of growing to bias·60 s.
    for _ in 0..60_000 {
        e.update(&Vector3::new(bias, 0.0, 0.0), 0.0, 1.0, 0.001);
    }
    let err = (e.estimate().v_body[0] - 1.0).abs();
    assert!(err <= bias * p.blend_tau + 1e-6, "error {err}");
}

#[test]
fn zero_velocity_update_stops_the_estimate_when_quiet() {
    let mut e = Estimator::new(EstimatorParams::default());
    for _ in 0..1000 {
        e.update(&Vector3::new(1.0, 0.0, 0.0), 0.0, 1.0, 0.001);
    }
    // Commanded zero, IMU quiet apart from a small bias: velocity goes to exactly zero.
    for _ in 0..500 {
        e.update(&Vector3::new(0.05, 0.0, 0.0), 0.0, 0.0, 0.001);
    }
    assert_eq!(e.estimate().v_body, [0.0, 0.0]);
    let x = e.estimate().pose[0];
    for _ in 0..10_000 {
        e.update(&Vector3::new(0.05, 0.0, 0.0), 0.0, 0.0, 0.001);
    }
    assert_eq!(e.estimate().pose[0], x, "no creep at rest");
}

#[test]
fn angles_wrap_into_minus_pi_pi() {
    use std::f64::consts::PI;
    assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
    assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
    assert!((wrap_angle(0.5 - 4.0 * PI) - 0.5).abs() < 1e-12);
}
