//! Live-tunable gains and the mode switches, with their documented safe ranges.

use serde::{Deserialize, Serialize};

use crate::params::MAX_SENSORS;

/// Which handle coordinates drive the car (spec §3).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mapping {
    /// `φ = −α·Δθ1`, `v = −β·Δθ3` (eq 5).
    #[default]
    Joint,
    /// `φ = −α·Δθ`, `v = −β_r·(r − r_home)` (eqs 6–7).
    Cylindrical,
}

/// What the handle may command.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Drive {
    /// Nothing reaches the car; the supervisor stays `Disarmed`.
    #[default]
    Disabled,
    /// Steering only, speed held at zero (the paper's own hardware trial).
    SteerOnly,
    /// Speed and steering.
    Full,
}

/// How the handle's release is detected.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GripMode {
    /// An FSR on the handle; release switches to pure PD homing (eq 21).
    #[default]
    Sensor,
    /// No grip sensor: the handle counts as held and the home spring of eq 15
    /// must bring it back by itself (eq 18).
    AlwaysHeld,
}

/// Which force terms are applied while driving; each can be switched off alone.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Feedback {
    /// Acceleration feedback `F_a` (eq 9).
    pub acceleration: bool,
    /// Obstacle spring `F_c` (eq 12).
    pub obstacle: bool,
    /// Home spring `F_p` while driving (eq 13). Homing after release always uses it.
    pub homing: bool,
    /// Gravity and viscous feed-forward `τ_ff` (eq 8).
    pub gravity: bool,
    /// Time-domain passivity on `F_a + F_c` ([`crate::passivity`]). Off, it
    /// still runs while the vehicle link's round trip exceeds
    /// `Config::passivity_rtt_s`. Optional in the API (default on).
    #[serde(default = "default_true")]
    pub passivity: bool,
}

fn default_true() -> bool {
    true
}

impl Default for Feedback {
    fn default() -> Self {
        Self {
            acceleration: true,
            obstacle: true,
            homing: true,
            gravity: true,
            // On always: it costs the healthy link next to nothing and 25 ms
            // each way already breaks a release without it (the teleop-sim
            // delay sweep, docs/paper-reproduction.md).
            passivity: true,
        }
    }
}

/// The mode object of the API.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mode {
    /// Handle → car mapping.
    pub mapping: Mapping,
    /// What may be commanded.
    pub drive: Drive,
    /// Force terms.
    pub feedback: Feedback,
    /// Release detection.
    pub grip: GripMode,
}

/// Every live-tunable gain. Units are SI; the safe range of each is in [`Gains::RANGES`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// Cartesian home spring stiffness K_p, N/m (eq 13).
    pub kp: f64,
    /// Cartesian home damping K_d, N·s/m (eq 13).
    pub kd: f64,
    /// Acceleration feedback gains (A_x, A_y, A_z), N per m/s² (eq 9).
    pub accel: [f64; 3],
    /// Obstacle spring stiffness D, N/m (eq 12).
    pub obstacle_k: f64,
    /// Warning threshold d_th of each sensor, m (eq 12).
    pub obstacle_threshold_m: [f64; MAX_SENSORS],
    /// Steering gain α, rad of steer per rad of handle (eqs 5–6).
    pub alpha: f64,
    /// Speed gain β of the joint mapping, m/s per rad (eq 5).
    pub beta: f64,
    /// Speed gain β_r of the cylindrical mapping, m/s per m (eq 7).
    pub beta_r: f64,
    /// Speed limit, m/s.
    pub v_max: f64,
    /// Steering limit, rad.
    pub steer_max: f64,
    /// Rate limit on commanded speed, m/s².
    pub v_rate: f64,
    /// Dead band around home on each mapped axis, rad (joint) or m (radius).
    pub dead_band: f64,
    /// Viscous feed-forward K_f, N·m·s/rad (eq 8).
    pub kf: f64,
}

impl Default for Gains {
    fn default() -> Self {
        Self {
            kp: 15.0,
            kd: 5.0,
            // The paper's A 20 read in its IMU's unit, N per g (≈ 19.6 N per
            // g): the no-grip-sensor release converges under consistent signs
            // at K_d 0.5 and 5 (A 5 stops after 2.6 m at K_d 5 and does not
            // converge at K_d 0.5; see docs/paper-reproduction.md).
            accel: [2.0, 2.0, 0.0],
            obstacle_k: 60.0,
            obstacle_threshold_m: [0.5; MAX_SENSORS],
            alpha: 0.7,
            beta: 4.0,
            beta_r: 20.0,
            v_max: 2.0,
            steer_max: 0.35,
            v_rate: 4.0,
            dead_band: 0.03,
            kf: 0.0005,
        }
    }
}

/// A gain that failed validation: which field and why.
#[derive(Clone, Debug, PartialEq)]
pub struct GainError {
    /// The field's name as in the API (`accel[1]`, `obstacle_threshold_m[0]`).
    pub field: String,
    /// Human-readable reason, naming the allowed range.
    pub reason: String,
}

impl std::fmt::Display for GainError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.reason)
    }
}

impl std::error::Error for GainError {}

impl Gains {
    /// Safe range `(name, min, max)` of every scalar gain; arrays share their name's range.
    pub const RANGES: [(&'static str, f64, f64); 13] = [
        ("kp", 0.0, 500.0),
        ("kd", 0.0, 50.0),
        ("accel", 0.0, 50.0),
        ("obstacle_k", 0.0, 500.0),
        ("obstacle_threshold_m", 0.02, 5.0),
        ("alpha", 0.0, 5.0),
        ("beta", 0.0, 20.0),
        ("beta_r", 0.0, 200.0),
        ("v_max", 0.0, 10.0),
        ("steer_max", 0.0, 0.7),
        ("v_rate", 0.1, 50.0),
        ("dead_band", 0.0, 0.3),
        ("kf", 0.0, 0.01),
    ];

    fn fields(&self) -> [(&'static str, &[f64]); 13] {
        [
            ("kp", std::slice::from_ref(&self.kp)),
            ("kd", std::slice::from_ref(&self.kd)),
            ("accel", &self.accel),
            ("obstacle_k", std::slice::from_ref(&self.obstacle_k)),
            ("obstacle_threshold_m", &self.obstacle_threshold_m),
            ("alpha", std::slice::from_ref(&self.alpha)),
            ("beta", std::slice::from_ref(&self.beta)),
            ("beta_r", std::slice::from_ref(&self.beta_r)),
            ("v_max", std::slice::from_ref(&self.v_max)),
            ("steer_max", std::slice::from_ref(&self.steer_max)),
            ("v_rate", std::slice::from_ref(&self.v_rate)),
            ("dead_band", std::slice::from_ref(&self.dead_band)),
            ("kf", std::slice::from_ref(&self.kf)),
        ]
    }

    /// Check every gain is finite and inside its safe range; every failing field is reported.
    pub fn validate(&self) -> Result<(), Vec<GainError>> {
        let mut errors = Vec::new();
        for ((name, values), (_, lo, hi)) in self.fields().iter().zip(Self::RANGES) {
            for (i, &value) in values.iter().enumerate() {
                let field = if values.len() > 1 {
                    format!("{name}[{i}]")
                } else {
                    (*name).to_string()
                };
                let reason = if !value.is_finite() {
                    Some(format!("must be a finite number, got {value}"))
                } else if !(lo..=hi).contains(&value) {
                    Some(format!("must be within [{lo}, {hi}], got {value}"))
                } else {
                    None
                };
                if let Some(reason) = reason {
                    errors.push(GainError { field, reason });
                }
            }
        }
        if errors.is_empty() {
            Ok(())
        } else {
            Err(errors)
        }
    }

    /// Whether every gain is finite and in range (allocation-free).
    pub fn is_valid(&self) -> bool {
        self.fields()
            .iter()
            .zip(Self::RANGES)
            .all(|((_, values), (_, lo, hi))| values.iter().all(|v| (lo..=hi).contains(v)))
    }
}
