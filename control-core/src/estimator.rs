//! Dead-reckoning of the car from its IMU (spec §1), with bounded drift.
//!
//! Body velocity integrates `v̇_x = a_x + ω·v_y`, `v̇_y = a_y − ω·v_x`, the pose
//! integrates eqs 3–4. Alone this drifts without bound (an accelerometer bias
//! `b` gives a speed error growing as `b·t`), so two corrections bound it:
//!
//! - **Complementary blend**: `v_x` relaxes toward the commanded speed with time
//!   constant `blend_tau`, and `v_y` toward zero (a car does not slide). A
//!   constant bias `b` then leaves a steady speed error of at most `b·blend_tau`
//!   instead of growing.
//! - **Zero-velocity update**: when the commanded speed has been zero for
//!   `zupt_hold` and the IMU is quiet (planar acceleration under `zupt_acc`,
//!   yaw rate under `zupt_gyro`), the velocity is set to zero exactly.
//!
//! Pose drift is then bounded per unit of distance driven, not per second.
//!
//! The accelerometer's reading at rest (gravity plus bias) is also learnt
//! here: once the command has been zero for `rest_hold` and the gyro is quiet,
//! the rest vector follows the raw reading with time constant `rest_tau`. An
//! unremoved bias `b` would otherwise push the handle off home by `A·b/K_p`
//! through eq 9. Readings further than `rest_max_dev` from the current rest
//! vector are not learnt (the car is being moved, or the sensor is wrong).

use nalgebra::Vector3;
use serde::Serialize;

/// Estimator tuning.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimatorParams {
    /// Time constant of the blend toward the commanded speed, s.
    pub blend_tau: f64,
    /// How long the command must be zero before a zero-velocity update, s.
    pub zupt_hold: f64,
    /// Planar acceleration below which the car counts as quiet, m/s².
    pub zupt_acc: f64,
    /// Yaw rate below which the car counts as quiet, rad/s.
    pub zupt_gyro: f64,
    /// Time constant of learning the rest reading, s; 0 keeps the configured one.
    pub rest_tau: f64,
    /// How long the command must be zero before the rest reading is learnt, s.
    pub rest_hold: f64,
    /// Largest deviation from the current rest reading that is learnt, m/s².
    pub rest_max_dev: f64,
}

impl Default for EstimatorParams {
    fn default() -> Self {
        Self {
            blend_tau: 1.0,
            zupt_hold: 0.3,
            zupt_acc: 0.3,
            zupt_gyro: 0.05,
            rest_tau: 2.0,
            rest_hold: 1.0,
            rest_max_dev: 1.5,
        }
    }
}

/// Estimated car state: body velocity and world pose.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Estimate {
    /// Body velocity `(v_x, v_y)`, m/s.
    pub v_body: [f64; 2],
    /// World pose `[x, y, θ]`, m and rad.
    pub pose: [f64; 3],
}

/// The running estimator.
#[derive(Clone, Copy, Debug)]
pub struct Estimator {
    /// Tuning.
    pub params: EstimatorParams,
    state: Estimate,
    zero_cmd_time: f64,
    rest: Vector3<f64>,
}

impl Estimator {
    /// A new estimator at the origin, at rest, with an accelerometer that
    /// reads `[0, 0, g]` at rest until it learns better.
    pub fn new(params: EstimatorParams) -> Self {
        Self::with_rest(params, [0.0, 0.0, crate::params::G])
    }

    /// A new estimator whose accelerometer reads `rest` at rest.
    pub fn with_rest(params: EstimatorParams, rest: [f64; 3]) -> Self {
        Self {
            params,
            state: Estimate::default(),
            zero_cmd_time: 0.0,
            rest: Vector3::from(rest),
        }
    }

    /// What the accelerometer reads at rest, as configured or learnt, m/s².
    pub fn rest(&self) -> [f64; 3] {
        self.rest.into()
    }

    /// The body acceleration in a raw (specific-force) reading: the rest reading removed.
    pub fn body_acceleration(&self, acc_raw: &Vector3<f64>) -> Vector3<f64> {
        acc_raw - self.rest
    }

    /// The current estimate.
    pub fn estimate(&self) -> Estimate {
        self.state
    }

    /// Put the car back at the origin, at rest.
    pub fn reset(&mut self) {
        self.state = Estimate::default();
        self.zero_cmd_time = 0.0;
    }

    /// Advance by `dt` with the raw accelerometer reading `acc_raw` (specific
    /// force, gravity included), yaw rate `gyro_z` and the speed commanded.
    pub fn update(&mut self, acc_raw: &Vector3<f64>, gyro_z: f64, v_cmd: f64, dt: f64) -> Estimate {
        let p = self.params;
        let acc = &self.body_acceleration(acc_raw);
        let [mut vx, mut vy] = self.state.v_body;
        let w = gyro_z;
        // Semi-implicit in the Coriolis coupling: stays bounded for large ω·dt.
        vx += (acc.x + w * vy) * dt;
        vy += (acc.y - w * vx) * dt;
        let k = (dt / p.blend_tau).min(1.0);
        vx += k * (v_cmd - vx);
        vy -= k * vy;

        if v_cmd == 0.0 {
            self.zero_cmd_time += dt;
        } else {
            self.zero_cmd_time = 0.0;
        }
        let quiet = acc.x.hypot(acc.y) < p.zupt_acc && w.abs() < p.zupt_gyro;
        if self.zero_cmd_time >= p.zupt_hold && quiet {
            vx = 0.0;
            vy = 0.0;
        }
        let parked = self.zero_cmd_time >= p.rest_hold && w.abs() < p.zupt_gyro;
        if p.rest_tau > 0.0 && parked && acc.norm() < p.rest_max_dev {
            self.rest += (dt / p.rest_tau).min(1.0) * acc;
        }

        let [x, y, theta] = self.state.pose;
        let theta_mid = theta + 0.5 * w * dt;
        let (s, c) = theta_mid.sin_cos();
        let pose = [
            x + (vx * c - vy * s) * dt,
            y + (vx * s + vy * c) * dt,
            wrap_angle(theta + w * dt),
        ];
        self.state = Estimate {
            v_body: [vx, vy],
            pose,
        };
        self.state
    }
}

/// Wrap an angle into (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let w = (a + PI).rem_euclid(TAU) - PI;
    if w == -PI { PI } else { w }
}
