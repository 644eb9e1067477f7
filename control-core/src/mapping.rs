//! Handle pose → vehicle command (spec §3): dead band, saturation, rate limit.

use nalgebra::Vector3;

use crate::gains::{Gains, Mapping};
use crate::kinematics::cylindrical;
use crate::params::ArmGeometry;

/// Speed and steering sent to the car.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VehicleCommand {
    /// Forward speed, m/s.
    pub v: f64,
    /// Steering angle, rad (left positive).
    pub steer: f64,
}

impl VehicleCommand {
    /// The safe command: stand still, wheels straight.
    pub const ZERO: Self = Self { v: 0.0, steer: 0.0 };
}

/// Which way the handle moves to drive forward and to steer left (spec §3:
/// "signs are configuration"). The command is `φ = steer·α·Δθ1` and
/// `v = speed·β·Δθ3` (or `speed·β_r·Δr`); each sign is +1 or −1.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MappingSigns {
    /// Sign of the steering mapping.
    pub steer: f64,
    /// Sign of the speed mapping.
    pub speed: f64,
}

impl MappingSigns {
    /// Eq 5 as the paper prints it: `φ = −α·Δθ1`, `v = −β·Δθ3`. With `R` of
    /// eq 10 this makes `F_a` and `F_c` push the handle toward *more* speed
    /// and steering (see `docs/control-core.md`); kept to reproduce the paper.
    pub const PAPER: Self = Self {
        steer: -1.0,
        speed: -1.0,
    };
    /// Consistent with `R` (eq 10): moving the handle toward the Phantom's +y
    /// (where `R` puts the car's forward axis) drives forward, toward −x (the
    /// car's left) steers left, so every force term pushes against the
    /// motion that caused it.
    pub const CONSISTENT_WITH_R: Self = Self {
        steer: 1.0,
        speed: 1.0,
    };

    /// Whether both signs are exactly +1 or −1.
    pub fn is_valid(&self) -> bool {
        [self.steer, self.speed].iter().all(|s| s.abs() == 1.0)
    }
}

/// Zero inside `±band`, continuous outside it (the band is subtracted, so
/// leaving it does not jump).
///
/// ```
/// use control_core::mapping::dead_band;
///
/// assert_eq!(dead_band(0.04, 0.05), 0.0);
/// assert!((dead_band(0.15, 0.05) - 0.10).abs() < 1e-12);
/// assert!((dead_band(-0.15, 0.05) + 0.10).abs() < 1e-12);
/// ```
pub fn dead_band(x: f64, band: f64) -> f64 {
    if x.abs() <= band {
        0.0
    } else {
        x - band.copysign(x)
    }
}

/// The mapped axes before gains: (steering axis, speed axis) offsets from home.
fn offsets(
    mapping: Mapping,
    geom: &ArmGeometry,
    q: &Vector3<f64>,
    q_home: &Vector3<f64>,
) -> (f64, f64) {
    match mapping {
        Mapping::Joint => (q.x - q_home.x, q.z - q_home.z),
        Mapping::Cylindrical => {
            let now = cylindrical(geom, q);
            let home = cylindrical(geom, q_home);
            (now.theta - home.theta, now.r - home.r)
        }
    }
}

/// The command the handle asks for, with dead band and saturation but no rate limit (eqs 5–7).
pub fn map_handle(
    mapping: Mapping,
    signs: MappingSigns,
    gains: &Gains,
    geom: &ArmGeometry,
    q: &Vector3<f64>,
    q_home: &Vector3<f64>,
) -> VehicleCommand {
    let (steer_axis, speed_axis) = offsets(mapping, geom, q, q_home);
    let speed_gain = match mapping {
        Mapping::Joint => gains.beta,
        Mapping::Cylindrical => gains.beta_r,
    };
    let steer = signs.steer * gains.alpha * dead_band(steer_axis, gains.dead_band);
    let v = signs.speed * speed_gain * dead_band(speed_axis, gains.dead_band);
    VehicleCommand {
        v: v.clamp(-gains.v_max, gains.v_max),
        steer: steer.clamp(-gains.steer_max, gains.steer_max),
    }
}

/// Whether the handle is inside the home dead band on both mapped axes.
pub fn at_home(
    mapping: Mapping,
    gains: &Gains,
    geom: &ArmGeometry,
    q: &Vector3<f64>,
    q_home: &Vector3<f64>,
) -> bool {
    let (steer_axis, speed_axis) = offsets(mapping, geom, q, q_home);
    steer_axis.abs() <= gains.dead_band && speed_axis.abs() <= gains.dead_band
}

/// Move `current` toward `target` by at most `rate·dt`.
///
/// ```
/// use control_core::mapping::rate_limit;
///
/// assert_eq!(rate_limit(0.0, 1.0, 2.0, 0.1), 0.2); // 2 m/s² for 0.1 s
/// assert_eq!(rate_limit(0.9, 1.0, 2.0, 0.1), 1.0); // not past the target
/// ```
pub fn rate_limit(current: f64, target: f64, rate: f64, dt: f64) -> f64 {
    let step = rate * dt;
    current + (target - current).clamp(-step, step)
}
