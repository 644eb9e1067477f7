//! Haptic force terms (spec §4, eqs 8–17), each on its own and their sum.

use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

use crate::params::{MAX_SENSORS, Motor, Phantom15, RangeSensor};

/// Body → Phantom rotation `R` (eq 10): the car's forward axis is the Phantom's +y.
pub fn phantom_from_body() -> Matrix3<f64> {
    Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
}

/// Gravity + viscous feed-forward `τ_ff = G(q) + K_f·q̇` (eq 8).
pub fn feed_forward(arm: &Phantom15, kf: f64, q: &Vector3<f64>, qd: &Vector3<f64>) -> Vector3<f64> {
    arm.gravity(q) + kf * qd
}

/// Acceleration feedback `F_a = −R·A·a` (eq 9), `a` the body acceleration with gravity removed.
pub fn acceleration(gains: &[f64; 3], accel_in_body: &Vector3<f64>) -> Vector3<f64> {
    -(phantom_from_body() * Vector3::from(*gains).component_mul(accel_in_body))
}

/// The nearest sensor (eq 11): `(index, distance)`, or `None` with no sensors.
pub fn nearest(ranges: &[f64]) -> Option<(usize, f64)> {
    ranges
        .iter()
        .copied()
        .enumerate()
        .fold(None, |best, (i, d)| match best {
            Some((_, bd)) if bd <= d => best,
            _ => Some((i, d)),
        })
}

/// Obstacle spring `F_c` (eq 12) from the nearest sensor, zero unless it is under its threshold.
pub fn obstacle(
    k: f64,
    thresholds: &[f64; MAX_SENSORS],
    sensors: &[RangeSensor],
    ranges: &[f64],
) -> Vector3<f64> {
    match nearest(ranges) {
        Some((i, d)) if i < sensors.len() && d < thresholds[i] => {
            -k * (thresholds[i] - d) * (phantom_from_body() * sensors[i].direction_in_body())
        }
        _ => Vector3::zeros(),
    }
}

/// Home spring `F_p = −K_p·(x − x_0) − K_d·ẋ` (eqs 13–14).
pub fn home_spring(
    kp: f64,
    kd: f64,
    x: &Vector3<f64>,
    x0: &Vector3<f64>,
    xd: &Vector3<f64>,
) -> Vector3<f64> {
    -kp * (x - x0) - kd * xd
}

/// Scale `f` down to at most `limit` N in norm; returns whether it was clamped.
pub fn clamp_norm(f: Vector3<f64>, limit: f64) -> (Vector3<f64>, bool) {
    let n = f.norm();
    if n > limit && n > 0.0 {
        (f * (limit / n), true)
    } else {
        (f, false)
    }
}

/// Joint torque → normalised PWM `u_j = clamp(τ_j/g_j · R_m/(K_t·V_s), −1, 1)` (eq 16).
/// Returns the duties and which of them saturated.
pub fn pwm(tau: &Vector3<f64>, gear: &[f64; 3], motor: &Motor) -> ([f64; 3], [bool; 3]) {
    let mut duty = [0.0; 3];
    let mut saturated = [false; 3];
    for j in 0..3 {
        let raw = tau[j] / gear[j] * motor.rm / (motor.kt * motor.vs);
        duty[j] = raw.clamp(-1.0, 1.0);
        saturated[j] = raw.abs() > 1.0;
    }
    (duty, saturated)
}

/// Each Cartesian force term in the Phantom frame, N, as applied this tick.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ForceTerms {
    /// `F_a` (eq 9).
    pub accel: [f64; 3],
    /// `F_c` (eq 12).
    pub obstacle: [f64; 3],
    /// `F_p` (eq 13).
    pub home: [f64; 3],
    /// What the human feels, `F = F_p + F_a + F_c` after the clamp (eq 17),
    /// `F_a + F_c` through the passivity controller when it runs.
    pub total: [f64; 3],
    /// Whether the clamp cut the sum.
    pub clamped: bool,
}
