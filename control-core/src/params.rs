//! Physical parameters: the PHANToM 1.5 model, its motors, and the car's sensors.
//!
//! This is the one documented place for the arm's parameter set (spec §6). The
//! simulator uses the same numbers for its plant, the controller for its
//! feed-forward, so a change here changes both.
//!
//! Source: Cavusoglu, Feygin and Tendick, "Kinematics and dynamics of Phantom
//! model 1.5 haptic interface" (UC Berkeley, 2001) as restated in
//! `shared/spec/control-law.md` §6.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Standard gravity, m/s².
pub const G: f64 = 9.81;

/// Most range sensors a car may report; fixed so `step` never allocates.
pub const MAX_SENSORS: usize = 8;

/// Link lengths of the arm's kinematic model (spec §2).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmGeometry {
    /// Upper arm `a` (= l1), m.
    pub a: f64,
    /// Forearm `b` (= l2), m.
    pub b: f64,
}

impl Default for ArmGeometry {
    /// Cavusoglu's PHANToM 1.5 lengths.
    fn default() -> Self {
        Self { a: 0.215, b: 0.170 }
    }
}

/// Mass and inertia of one rigid body of the arm, in its own frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Body {
    /// Mass, kg.
    pub mass: f64,
    /// Principal inertias (Ixx, Iyy, Izz), kg·m².
    pub inertia: [f64; 3],
}

/// The PHANToM 1.5 dynamic model (spec §6): bodies, lengths, drive, limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Phantom15 {
    /// Upper arm.
    pub a: Body,
    /// Link c.
    pub c: Body,
    /// Body be (forearm drive).
    pub be: Body,
    /// Body df.
    pub df: Body,
    /// Base inertia about its vertical axis, kg·m².
    pub base_iyy: f64,
    /// l1, l2, l3, l5, l6 of the model, m (l5 is negative).
    pub l1: f64,
    /// Forearm length, m.
    pub l2: f64,
    /// Offset of link c, m.
    pub l3: f64,
    /// Offset of body be, m (negative: behind the axis).
    pub l5: f64,
    /// Offset of body df, m.
    pub l6: f64,
    /// Capstan (cable) ratio joint/motor of each joint.
    pub gear: [f64; 3],
    /// Motor constants.
    pub motor: Motor,
    /// Joint limits `[min, max]`, rad, each joint.
    pub joint_limits: [[f64; 2]; 3],
    /// Coupling limits: θ2 − θ3 ≤ `[0]` and θ3 − θ2 ≤ `[1]`, rad.
    pub coupling_limits: [f64; 2],
    /// Coulomb friction per joint, N·m.
    pub friction: f64,
    /// Viscous damping per joint, N·m·s/rad.
    pub damping: f64,
    /// Encoder counts per motor revolution, after ×4 quadrature.
    pub counts_per_rev: u32,
}

/// A DC motor with its supply (eq 16).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Motor {
    /// Torque constant K_t, N·m/A.
    pub kt: f64,
    /// Terminal resistance R_m, Ω.
    pub rm: f64,
    /// Supply voltage V_s, V.
    pub vs: f64,
    /// Continuous torque rating, N·m.
    pub continuous_torque: f64,
}

impl Motor {
    /// Maxon RE25 on a 12 V supply, as in the PHANToM 1.5.
    pub const RE25_12V: Self = Self {
        kt: 0.0234,
        rm: 2.18,
        vs: 12.0,
        continuous_torque: 0.0286,
    };
}

impl Default for Motor {
    fn default() -> Self {
        Self::RE25_12V
    }
}

impl Phantom15 {
    /// The parameter set of spec §6.
    pub const fn cavusoglu() -> Self {
        let deg = std::f64::consts::PI / 180.0;
        Self {
            a: Body {
                mass: 0.0202,
                inertia: [0.4864e-4, 0.001843e-4, 0.4864e-4],
            },
            c: Body {
                mass: 0.0249,
                inertia: [0.959e-4, 0.959e-4, 0.0051e-4],
            },
            be: Body {
                mass: 0.2359,
                inertia: [11.09e-4, 10.06e-4, 0.591e-4],
            },
            df: Body {
                mass: 0.1906,
                inertia: [7.11e-4, 0.629e-4, 6.246e-4],
            },
            base_iyy: 11.87e-4,
            l1: 0.215,
            l2: 0.170,
            l3: 0.0325,
            l5: -0.0368,
            l6: 0.0527,
            gear: [13.3, 11.2, 11.2],
            motor: Motor::RE25_12V,
            joint_limits: [
                [-90.0 * deg, 90.0 * deg],
                [-124.0 * deg, 119.0 * deg],
                [-29.0 * deg, 214.0 * deg],
            ],
            coupling_limits: [65.0 * deg, 55.0 * deg],
            friction: 0.01,
            damping: 0.0005,
            counts_per_rev: 4096,
        }
    }

    /// Gravity torque `G(q)` (spec §6): what the motors must supply to hold the arm still.
    pub fn gravity(&self, q: &Vector3<f64>) -> Vector3<f64> {
        let g2 = 0.5
            * G
            * (2.0 * self.l1 * self.a.mass + 2.0 * self.l5 * self.be.mass + self.l1 * self.c.mass);
        let g3 = 0.5
            * G
            * (self.l2 * self.a.mass + 2.0 * self.l3 * self.c.mass - 2.0 * self.l6 * self.df.mass);
        Vector3::new(0.0, g2 * q.y.cos(), g3 * q.z.sin())
    }

    /// Whether `q` lies inside the joint and coupling limits.
    pub fn within_limits(&self, q: &Vector3<f64>) -> bool {
        let joints_ok = (0..3).all(|i| {
            let [lo, hi] = self.joint_limits[i];
            q[i] >= lo && q[i] <= hi
        });
        joints_ok && q.y - q.z <= self.coupling_limits[0] && q.z - q.y <= self.coupling_limits[1]
    }
}

impl Default for Phantom15 {
    fn default() -> Self {
        Self::cavusoglu()
    }
}

/// One range sensor on the car: where it looks, in the car body frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangeSensor {
    /// Bearing of the sensor's axis from the car's forward axis, rad (left positive).
    pub bearing: f64,
}

impl RangeSensor {
    /// Unit direction `n̂` in the body frame (z = 0).
    pub fn direction_in_body(&self) -> Vector3<f64> {
        Vector3::new(self.bearing.cos(), self.bearing.sin(), 0.0)
    }
}
