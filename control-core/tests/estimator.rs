//! Dead reckoning (spec §1): integrates the bicycle model, and its drift stays bounded.

use control_core::estimator::{Estimator, EstimatorParams, wrap_angle};
use control_core::params::G;
use nalgebra::Vector3;

/// A raw accelerometer reading of a level car: body acceleration plus 1 g on z.
fn raw(ax: f64, ay: f64) -> Vector3<f64> {
    Vector3::new(ax, ay, G)
}

#[test]
fn straight_acceleration_integrates_speed_and_distance() {
    let mut e = Estimator::new(EstimatorParams {
        blend_tau: f64::INFINITY,
        ..EstimatorParams::default()
    });
    // 1 m/s² for 1 s from rest: v = 1, x = 0.5.
    for _ in 0..1000 {
        e.update(&raw(1.0, 0.0), 0.0, 1.0, 0.001);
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
        e.update(&raw(1.0, 0.0), 0.0, 1.0, 0.001);
    }
    let start = e.estimate().pose;
    let steps = (std::f64::consts::TAU / 0.001).round() as usize;
    for _ in 0..steps {
        e.update(&raw(0.0, 1.0), 1.0, 1.0, 0.001);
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
        e.update(&raw(bias, 0.0), 0.0, 1.0, 0.001);
    }
    let err = (e.estimate().v_body[0] - 1.0).abs();
    assert!(err <= bias * p.blend_tau + 1e-6, "error {err}");
}

#[test]
fn zero_velocity_update_stops_the_estimate_when_quiet() {
    let mut e = Estimator::new(EstimatorParams::default());
    for _ in 0..1000 {
        e.update(&raw(1.0, 0.0), 0.0, 1.0, 0.001);
    }
    // Commanded zero, IMU quiet apart from a small bias: velocity goes to exactly zero.
    for _ in 0..500 {
        e.update(&raw(0.05, 0.0), 0.0, 0.0, 0.001);
    }
    assert_eq!(e.estimate().v_body, [0.0, 0.0]);
    let x = e.estimate().pose[0];
    for _ in 0..10_000 {
        e.update(&raw(0.05, 0.0), 0.0, 0.0, 0.001);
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

#[test]
fn the_rest_reading_is_learnt_while_parked_and_only_then() {
    let mut e = Estimator::new(EstimatorParams::default());
    let biased = Vector3::new(0.25, -0.15, G + 0.1);
    // Driving: nothing is learnt, however long.
    for _ in 0..5_000 {
        e.update(&biased, 0.0, 1.0, 0.001);
    }
    assert_eq!(e.rest(), [0.0, 0.0, G]);
    // Parked for 15 s (1 s hold, then τ = 2 s): the bias is learnt.
    for _ in 0..15_000 {
        e.update(&biased, 0.0, 0.0, 0.001);
    }
    let learnt = Vector3::from(e.rest());
    assert!((learnt - biased).norm() < 1e-3, "{learnt}");
    assert!(e.body_acceleration(&biased).norm() < 1e-3);
    // A reading far from rest (the car is being carried) is not learnt.
    let before = e.rest();
    for _ in 0..2_000 {
        e.update(&Vector3::new(3.0, 0.0, G), 0.0, 0.0, 0.001);
    }
    assert_eq!(e.rest(), before);
}
