//! PHANToM 1.5 rigid-body dynamics (spec §6): `H(q)·q̈ + C(q,q̇)·q̇ + G(q) = τ`.
//!
//! `τ` sums the motor torque from the PWM duty (the inverse of eq 16, less the
//! back-EMF when it is modelled), the hand's force through `Jᵀ`, the hard
//! stops, viscous damping and Coulomb friction.
//!
//! The mass matrix is Cavusoglu, Feygin and Tendick's closed form for the
//! PHANToM 1.5 (`H12 = H13 = 0`):
//!
//! ```text
//! H11 = k1 + k2·cos 2θ2 + k3·cos 2θ3 + k4·cos θ2·sin θ3
//! H22 = Ibe,xx + Ic,xx + l1²·m_a + ¼·l1²·m_c
//! H33 = Ia,xx + Idf,xx + ¼·l2²·m_a + l3²·m_c
//! H23 = −½·k4·sin(θ2 − θ3)
//! k1 = ⅛(4Ia,yy + 4Ia,zz + 8Ibase,yy + 4Ibe,yy + 4Ibe,zz + 4Ic,yy + 4Ic,zz
//!        + 4Idf,yy + 4Idf,zz + 4l1²m_a + l2²m_a + l1²m_c + 4l3²m_c)
//! k2 = ⅛(4Ibe,yy − 4Ibe,zz + 4Ic,yy − 4Ic,zz + l1²(4m_a + m_c))
//! k3 = ⅛(4Ia,yy − 4Ia,zz + 4Idf,yy − 4Idf,zz − l2²m_a − 4l3²m_c)
//! k4 = l1(l2·m_a + l3·m_c)
//! ```
//!
//! These coefficients agree term by term with public C++ and Java
//! implementations of the same model; a public MATLAB one leaves `Idf,yy`
//! out of `k1`, which the symmetry of the other bodies' terms says is a slip.
//! The tests check the properties any correct `H` must have rather than
//! compare against them.
//!
//! `C` is not transcribed: it is built from the Christoffel symbols of `H`
//! (`c_ijk = ½(∂H_ij/∂q_k + ∂H_ik/∂q_j − ∂H_jk/∂q_i)`), so `Ḣ − 2C` is skew
//! and the unforced, undamped arm conserves `½q̇ᵀHq̇ + U(q)` (tests check
//! both). `G(q)` is [`Phantom15::gravity`], the same function the controller's
//! feed-forward uses, with potential `U = g2·sin θ2 − g3·cos θ3`.
//!
//! Integration is linearly implicit Euler (semi-implicit): the stiff terms —
//! hand spring-damper, hard stops, back-EMF, viscous and regularised Coulomb
//! friction — enter the step through their Jacobians,
//! `(H − h·D − h²·K)·Δq̇ = h·(f + h·K·q̇)`, then `q += h·q̇⁺`. This is stable
//! for any stiffness of those terms; what stays explicit (Coriolis, gravity,
//! the motor torque held over the tick like a real PWM) is soft.

use control_core::kinematics;
use control_core::params::{ArmGeometry, Phantom15};
use nalgebra::{Matrix3, Vector3};
use std::f64::consts::TAU;

/// Tunable parts of the arm plant that are not in the Cavusoglu set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmParams {
    /// The PHANToM 1.5 model (masses, lengths, drive, limits, friction).
    pub model: Phantom15,
    /// Model the motors' back-EMF (`τ = g·K_t·(V_s·u − K_t·g·q̇)/R_m`).
    pub back_emf: bool,
    /// Hard-stop stiffness, N·m/rad of penetration.
    pub stop_stiffness: f64,
    /// Hard-stop damping while in contact, N·m·s/rad.
    pub stop_damping: f64,
    /// Velocity scale of the regularised Coulomb friction `F_c·tanh(q̇/ε)`, rad/s.
    pub coulomb_epsilon: f64,
    /// Longest internal step, s; a longer `dt` is split into equal substeps.
    pub max_substep: f64,
}

impl Default for ArmParams {
    fn default() -> Self {
        Self {
            model: Phantom15::cavusoglu(),
            back_emf: true,
            stop_stiffness: 300.0,
            stop_damping: 0.5,
            coulomb_epsilon: 0.01,
            max_substep: 0.001,
        }
    }
}

/// The hand's Cartesian spring-damper acting on the handle, Phantom frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandForce {
    /// Where the hand wants the handle, m.
    pub x_target: Vector3<f64>,
    /// How fast the hand itself moves, m/s.
    pub xd_target: Vector3<f64>,
    /// Stiffness, N/m.
    pub stiffness: f64,
    /// Damping, N·s/m.
    pub damping: f64,
}

/// Coefficients of `H(q)` and `G(q)` precomputed from the body parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dynamics {
    k1: f64,
    k2: f64,
    k3: f64,
    k4: f64,
    h22: f64,
    h33: f64,
    model: Phantom15,
}

impl Dynamics {
    /// Precompute the closed-form coefficients of `model`.
    pub fn new(model: &Phantom15) -> Self {
        let m = model;
        let (ia, ic, ibe, idf) = (m.a.inertia, m.c.inertia, m.be.inertia, m.df.inertia);
        let (ma, mc) = (m.a.mass, m.c.mass);
        let (l1, l2, l3) = (m.l1, m.l2, m.l3);
        let k1 = 0.125
            * (4.0 * ia[1]
                + 4.0 * ia[2]
                + 8.0 * m.base_iyy
                + 4.0 * ibe[1]
                + 4.0 * ibe[2]
                + 4.0 * ic[1]
                + 4.0 * ic[2]
                + 4.0 * idf[1]
                + 4.0 * idf[2]
                + 4.0 * l1 * l1 * ma
                + l2 * l2 * ma
                + l1 * l1 * mc
                + 4.0 * l3 * l3 * mc);
        let k2 = 0.125
            * (4.0 * ibe[1] - 4.0 * ibe[2] + 4.0 * ic[1] - 4.0 * ic[2] + l1 * l1 * (4.0 * ma + mc));
        let k3 = 0.125
            * (4.0 * ia[1] - 4.0 * ia[2] + 4.0 * idf[1]
                - 4.0 * idf[2]
                - l2 * l2 * ma
                - 4.0 * l3 * l3 * mc);
        let k4 = l1 * (l2 * ma + l3 * mc);
        let h22 = ibe[0] + ic[0] + l1 * l1 * ma + 0.25 * l1 * l1 * mc;
        let h33 = ia[0] + idf[0] + 0.25 * l2 * l2 * ma + l3 * l3 * mc;
        Self {
            k1,
            k2,
            k3,
            k4,
            h22,
            h33,
            model: *model,
        }
    }

    /// Mass matrix `H(q)`.
    pub fn mass(&self, q: &Vector3<f64>) -> Matrix3<f64> {
        self.mass_and_partials(q).0
    }

    /// `∂H/∂q_k` for k = 0, 1, 2.
    pub fn mass_partials(&self, q: &Vector3<f64>) -> [Matrix3<f64>; 3] {
        self.mass_and_partials(q).1
    }

    /// `H(q)` and its partials from one `sin_cos` of θ2 and of θ3 (the
    /// double and difference angles by identity: this runs every substep).
    pub fn mass_and_partials(&self, q: &Vector3<f64>) -> (Matrix3<f64>, [Matrix3<f64>; 3]) {
        let (s2, c2) = q.y.sin_cos();
        let (s3, c3) = q.z.sin_cos();
        let (cos_2q2, sin_2q2) = (c2 * c2 - s2 * s2, 2.0 * s2 * c2);
        let (cos_2q3, sin_2q3) = (c3 * c3 - s3 * s3, 2.0 * s3 * c3);
        let sin_23 = s2 * c3 - c2 * s3;
        let cos_23 = c2 * c3 + s2 * s3;
        let h11 = self.k1 + self.k2 * cos_2q2 + self.k3 * cos_2q3 + self.k4 * c2 * s3;
        let h23 = -0.5 * self.k4 * sin_23;
        let h = Matrix3::new(h11, 0.0, 0.0, 0.0, self.h22, h23, 0.0, h23, self.h33);
        let d23 = 0.5 * self.k4 * cos_23;
        let d11_2 = -2.0 * self.k2 * sin_2q2 - self.k4 * s2 * s3;
        let d11_3 = -2.0 * self.k3 * sin_2q3 + self.k4 * c2 * c3;
        let sym = |h11: f64, h23: f64| Matrix3::new(h11, 0.0, 0.0, 0.0, 0.0, h23, 0.0, h23, 0.0);
        (h, [Matrix3::zeros(), sym(d11_2, -d23), sym(d11_3, d23)])
    }

    /// Coriolis and centrifugal matrix `C(q, q̇)` from the Christoffel symbols of `H`.
    pub fn coriolis(&self, q: &Vector3<f64>, qd: &Vector3<f64>) -> Matrix3<f64> {
        let dh = self.mass_partials(q);
        let mut c = Matrix3::zeros();
        for i in 0..3 {
            for j in 0..3 {
                let mut cij = 0.0;
                for k in 0..3 {
                    cij += 0.5 * (dh[k][(i, j)] + dh[j][(i, k)] - dh[i][(j, k)]) * qd[k];
                }
                c[(i, j)] = cij;
            }
        }
        c
    }

    /// The Coriolis and centrifugal torque `C(q, q̇)·q̇`, computed directly as
    /// `Ḣ·q̇ − ½·(q̇ᵀ·∂H/∂q_i·q̇)_i` (the same Christoffel sum, fewer flops).
    pub fn coriolis_torque(&self, q: &Vector3<f64>, qd: &Vector3<f64>) -> Vector3<f64> {
        Self::coriolis_from_partials(&self.mass_partials(q), qd)
    }

    fn coriolis_from_partials(dh: &[Matrix3<f64>; 3], qd: &Vector3<f64>) -> Vector3<f64> {
        let hdot = dh[1] * qd[1] + dh[2] * qd[2];
        let quad = Vector3::new(0.0, qd.dot(&(dh[1] * qd)), qd.dot(&(dh[2] * qd)));
        hdot * qd - 0.5 * quad
    }

    /// Gravity torque `G(q)`, the controller's own (spec §6).
    pub fn gravity(&self, q: &Vector3<f64>) -> Vector3<f64> {
        self.model.gravity(q)
    }

    /// Gravity potential `U(q)` with `∂U/∂q = G(q)`, J.
    pub fn potential(&self, q: &Vector3<f64>) -> f64 {
        let g = self
            .model
            .gravity(&Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2));
        let g2 = self.model.gravity(&Vector3::zeros()).y;
        g2 * q.y.sin() - g.z * q.z.cos()
    }

    /// Kinetic energy `½·q̇ᵀ·H·q̇`, J.
    pub fn kinetic(&self, q: &Vector3<f64>, qd: &Vector3<f64>) -> f64 {
        0.5 * qd.dot(&(self.mass(q) * qd))
    }
}

/// Motor torque at the joint for duty `u`: `g·K_t·(V_s·u − K_e·g·q̇)/R_m` (inverse of eq 16).
/// Returns the torque and its damping slope `−∂τ/∂q̇` (zero without back-EMF).
pub fn motor_torque(model: &Phantom15, back_emf: bool, j: usize, duty: f64, qd: f64) -> (f64, f64) {
    let m = &model.motor;
    let g = model.gear[j];
    // SI motors have K_e = K_t (V·s/rad = N·m/A).
    let emf_damping = if back_emf {
        g * g * m.kt * m.kt / m.rm
    } else {
        0.0
    };
    let u = duty.clamp(-1.0, 1.0);
    (g * m.kt * m.vs * u / m.rm - emf_damping * qd, emf_damping)
}

/// The simulated arm: state, parameters, and its integrator.
#[derive(Clone, Debug)]
pub struct Arm {
    params: ArmParams,
    dynamics: Dynamics,
    geometry: ArmGeometry,
    q: Vector3<f64>,
    qd: Vector3<f64>,
    /// Torque the hand applied in the last substep, N·m.
    tau_hand: Vector3<f64>,
    /// Torque the hard stops applied in the last substep, N·m.
    tau_stops: Vector3<f64>,
}

impl Arm {
    /// An arm at rest at `q0`.
    pub fn new(params: ArmParams, q0: [f64; 3]) -> Self {
        let model = params.model;
        Self {
            params,
            dynamics: Dynamics::new(&model),
            geometry: ArmGeometry {
                a: model.l1,
                b: model.l2,
            },
            q: Vector3::from(q0),
            qd: Vector3::zeros(),
            tau_hand: Vector3::zeros(),
            tau_stops: Vector3::zeros(),
        }
    }

    /// Joint angles, rad.
    pub fn q(&self) -> [f64; 3] {
        self.q.into()
    }

    /// Joint rates, rad/s.
    pub fn qd(&self) -> [f64; 3] {
        self.qd.into()
    }

    /// Put the arm at `q` with rates `qd`.
    pub fn set_state(&mut self, q: [f64; 3], qd: [f64; 3]) {
        self.q = Vector3::from(q);
        self.qd = Vector3::from(qd);
    }

    /// The dynamic model in use.
    pub fn dynamics(&self) -> &Dynamics {
        &self.dynamics
    }

    /// The parameters in use.
    pub fn params(&self) -> &ArmParams {
        &self.params
    }

    /// The link lengths as kinematics sees them.
    pub fn geometry(&self) -> &ArmGeometry {
        &self.geometry
    }

    /// Torque the hand applied during the last step, N·m.
    pub fn tau_hand(&self) -> [f64; 3] {
        self.tau_hand.into()
    }

    /// Torque the hard stops applied during the last step, N·m.
    pub fn tau_stops(&self) -> [f64; 3] {
        self.tau_stops.into()
    }

    /// Total mechanical energy `½q̇ᵀHq̇ + U(q)`, J.
    pub fn energy(&self) -> f64 {
        self.dynamics.kinetic(&self.q, &self.qd) + self.dynamics.potential(&self.q)
    }

    /// Encoder counts on each motor shaft: the joint angle times the capstan
    /// ratio, quantised to `counts_per_rev` per motor revolution.
    pub fn encoder_counts(&self) -> [i32; 3] {
        let m = &self.params.model;
        let per_rad = f64::from(m.counts_per_rev) / TAU;
        std::array::from_fn(|j| {
            let c = (self.q[j] * m.gear[j] * per_rad).floor();
            // Joint range is under a turn of the joint; this only guards NaN.
            if c.is_finite() {
                c.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
            } else {
                0
            }
        })
    }

    /// Advance by `dt` with motor duties held (ZOH, like a real PWM) and the
    /// hand's spring-damper, if it holds the handle.
    pub fn step(&mut self, duty: [f64; 3], dt: f64, hand: Option<&HandForce>) {
        if !(dt.is_finite() && dt > 0.0) {
            return;
        }
        let duty = duty.map(|u| if u.is_finite() { u } else { 0.0 });
        // A stall longer than a second is not replayed: the arm waits.
        let dt = dt.min(1.0);
        let n = (dt / self.params.max_substep).ceil().max(1.0);
        let h = dt / n;
        for _ in 0..n as u32 {
            self.substep(&duty, h, hand);
        }
    }

    fn substep(&mut self, duty: &[f64; 3], h: f64, hand: Option<&HandForce>) {
        let p = &self.params;
        let model = &p.model;
        let q = self.q;
        let qd = self.qd;
        let (hm, dh) = self.dynamics.mass_and_partials(&q);
        // f: generalised force at (q, q̇); d, k: its slopes −∂f/∂q̇, −∂f/∂q of the stiff parts.
        let mut f = -Dynamics::coriolis_from_partials(&dh, &qd) - self.dynamics.gravity(&q);
        let mut d = Matrix3::zeros();
        let mut k = Matrix3::zeros();
        for j in 0..3 {
            let (tau_m, emf) = motor_torque(model, p.back_emf, j, duty[j], qd[j]);
            let eps = p.coulomb_epsilon;
            let x = qd[j] / eps;
            // tanh is exactly ±1 in f64 beyond |x| ≈ 19.1: skip the call.
            let th = if x.abs() > 20.0 { x.signum() } else { x.tanh() };
            let coulomb = model.friction * th;
            let coulomb_slope = model.friction * (1.0 - th * th) / eps;
            f[j] += tau_m - model.damping * qd[j] - coulomb;
            d[(j, j)] += emf + model.damping + coulomb_slope;
        }
        self.tau_hand = Vector3::zeros();
        if let Some(hand) = hand {
            let x = kinematics::forward(&self.geometry, &q);
            let jac = kinematics::jacobian(&self.geometry, &q);
            let xd = jac * qd;
            let force = hand.stiffness * (hand.x_target - x) - hand.damping * (xd - hand.xd_target);
            let tau = jac.transpose() * force;
            self.tau_hand = tau;
            f += tau;
            let jtj = jac.transpose() * jac;
            d += hand.damping * jtj;
            k += hand.stiffness * jtj;
        }
        let (tau_stops, d_stops, k_stops) = self.stops(&q, &qd);
        self.tau_stops = tau_stops;
        f += tau_stops;
        d += d_stops;
        k += k_stops;

        let a = hm + h * d + h * h * k;
        let rhs = h * (f - h * (k * qd));
        // A is symmetric positive definite (H plus PSD slopes): always invertible.
        let dqd = a.try_inverse().map_or_else(Vector3::zeros, |inv| inv * rhs);
        self.qd += dqd;
        self.q += h * self.qd;
    }

    /// Hard stops as stiff one-sided spring-dampers on each joint and on the
    /// θ2−θ3 coupling; returns the torque and its slopes (damping, stiffness).
    fn stops(
        &self,
        q: &Vector3<f64>,
        qd: &Vector3<f64>,
    ) -> (Vector3<f64>, Matrix3<f64>, Matrix3<f64>) {
        let p = &self.params;
        let (ks, ds) = (p.stop_stiffness, p.stop_damping);
        let mut tau = Vector3::zeros();
        let mut d = Matrix3::zeros();
        let mut k = Matrix3::zeros();
        // One stop on the combination s = nᵀq, penetrating by `depth` ≥ 0 along −n.
        let mut stop = |n: Vector3<f64>, depth: f64| {
            if depth > 0.0 {
                let rate = n.dot(qd);
                // Damp only while pressing in, so the stop never pulls the arm back.
                let damp = if rate < 0.0 { ds } else { 0.0 };
                tau += n * (ks * depth - damp * rate);
                let nnt = n * n.transpose();
                k += ks * nnt;
                d += damp * nnt;
            }
        };
        for j in 0..3 {
            let [lo, hi] = p.model.joint_limits[j];
            let mut e = Vector3::zeros();
            e[j] = 1.0;
            stop(e, lo - q[j]);
            stop(-e, q[j] - hi);
        }
        let [max_23, max_32] = p.model.coupling_limits;
        let n23 = Vector3::new(0.0, 1.0, -1.0);
        stop(-n23, (q.y - q.z) - max_23);
        stop(n23, (q.z - q.y) - max_32);
        (tau, d, k)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_pose(rng: &mut ChaCha8Rng) -> Vector3<f64> {
        let m = Phantom15::cavusoglu();
        Vector3::from_fn(|j, _| {
            let [lo, hi] = m.joint_limits[j];
            lo + (hi - lo) * rng.random::<f64>()
        })
    }

    #[test]
    fn mass_matrix_is_symmetric_positive_definite_over_random_poses() {
        let dyn_ = Dynamics::new(&Phantom15::cavusoglu());
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..2000 {
            let q = random_pose(&mut rng);
            let h = dyn_.mass(&q);
            assert_eq!(h, h.transpose());
            let eig = h.symmetric_eigenvalues();
            assert!(eig.min() > 1e-5, "H not PD at {q:?}: {eig:?}");
        }
    }

    #[test]
    fn mass_partials_match_finite_differences() {
        let dyn_ = Dynamics::new(&Phantom15::cavusoglu());
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for _ in 0..200 {
            let q = random_pose(&mut rng);
            let dh = dyn_.mass_partials(&q);
            for (k, dhk) in dh.iter().enumerate() {
                let mut e = Vector3::zeros();
                e[k] = 1e-6;
                let fd = (dyn_.mass(&(q + e)) - dyn_.mass(&(q - e))) / 2e-6;
                assert!((fd - dhk).abs().max() < 1e-8, "dH/dq{k} at {q:?}");
            }
        }
    }

    #[test]
    fn hdot_minus_2c_is_skew_and_power_balances() {
        let dyn_ = Dynamics::new(&Phantom15::cavusoglu());
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let q = random_pose(&mut rng);
            let qd = Vector3::from_fn(|_, _| 4.0 * (rng.random::<f64>() - 0.5));
            let dh = dyn_.mass_partials(&q);
            let hdot = dh[0] * qd[0] + dh[1] * qd[1] + dh[2] * qd[2];
            let n = hdot - 2.0 * dyn_.coriolis(&q, &qd);
            assert!((n + n.transpose()).abs().max() < 1e-12, "Ḣ−2C not skew");
            // d/dt(½q̇ᵀHq̇ + U) with τ = 0 must vanish: q̇ᵀ(½Ḣ − C)q̇ = 0.
            let p = qd.dot(&((0.5 * hdot - dyn_.coriolis(&q, &qd)) * qd));
            assert!(p.abs() < 1e-12);
            let direct = dyn_.coriolis_torque(&q, &qd);
            assert!((direct - dyn_.coriolis(&q, &qd) * qd).abs().max() < 1e-12);
        }
    }

    #[test]
    fn potential_gradient_is_gravity() {
        let dyn_ = Dynamics::new(&Phantom15::cavusoglu());
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for _ in 0..100 {
            let q = random_pose(&mut rng);
            let g = dyn_.gravity(&q);
            for k in 0..3 {
                let mut e = Vector3::zeros();
                e[k] = 1e-6;
                let fd = (dyn_.potential(&(q + e)) - dyn_.potential(&(q - e))) / 2e-6;
                assert!((fd - g[k]).abs() < 1e-7);
            }
        }
    }

    fn frictionless() -> ArmParams {
        let mut p = ArmParams::default();
        p.model.friction = 0.0;
        p.model.damping = 0.0;
        p.back_emf = false;
        p
    }

    #[test]
    fn unforced_undamped_arm_conserves_energy() {
        // Swinging under gravity with an initial spin, away from the stops.
        let mut p = frictionless();
        p.max_substep = 2e-5;
        let mut arm = Arm::new(p, [0.0, 0.3, 0.4]);
        arm.set_state([0.0, 0.3, 0.4], [1.5, 0.5, 0.5]);
        let e0 = arm.energy();
        let mut worst: f64 = 0.0;
        // Unsupported, the arm falls fast: 0.15 s stays clear of the stops.
        for _ in 0..150 {
            arm.step([0.0; 3], 1e-3, None);
            assert!(arm.tau_stops().iter().all(|&t| t == 0.0), "hit a stop");
            worst = worst.max((arm.energy() - e0).abs());
        }
        let scale = arm
            .dynamics()
            .kinetic(&Vector3::new(0.0, 0.3, 0.4), &Vector3::new(1.5, 0.5, 0.5));
        assert!(worst < 0.01 * scale, "energy drift {worst} vs {scale}");
    }

    #[test]
    fn stiff_hand_and_stops_stay_stable_at_1khz() {
        // A hand far stiffer than any human, yanking the handle into a stop.
        let mut arm = Arm::new(frictionless(), [0.0; 3]);
        let geom = *arm.geometry();
        let hand = HandForce {
            x_target: kinematics::forward(&geom, &Vector3::new(1.8, 0.0, 0.0)),
            xd_target: Vector3::zeros(),
            stiffness: 2_000.0,
            damping: 0.0,
        };
        for _ in 0..3000 {
            arm.step([0.0; 3], 1e-3, Some(&hand));
            assert!(arm.q().iter().all(|v| v.is_finite()));
        }
        // Held against the θ1 stop at +90°, barely through it.
        let q1 = arm.q()[0];
        assert!(
            q1 > 90f64.to_radians() && q1 < 90f64.to_radians() + 0.1,
            "θ1 = {q1}"
        );
        assert!(arm.qd()[0].abs() < 1e-2);
    }

    #[test]
    fn motor_torque_inverts_eq16() {
        let m = Phantom15::cavusoglu();
        for j in 0..3 {
            let tau = 0.3;
            let (duty, _) =
                control_core::forces::pwm(&Vector3::from_element(tau), &m.gear, &m.motor);
            let (back, _) = motor_torque(&m, true, j, duty[j], 0.0);
            assert!((back - tau).abs() < 1e-12);
        }
        let (braked, slope) = motor_torque(&m, true, 0, 0.0, 1.0);
        assert!(braked < 0.0 && slope > 0.0);
    }

    #[test]
    fn encoder_quantises_on_the_motor_shaft() {
        let mut arm = Arm::new(ArmParams::default(), [0.0; 3]);
        let m = Phantom15::cavusoglu();
        let q1 = 0.1;
        arm.set_state([q1, -0.1, 0.0], [0.0; 3]);
        let c = arm.encoder_counts();
        let expect = (q1 * m.gear[0] * 4096.0 / TAU).floor() as i32;
        assert_eq!(c[0], expect);
        assert_eq!(c[1], (-0.1 * m.gear[1] * 4096.0 / TAU).floor() as i32);
        assert_eq!(c[2], 0);
        // One count is 2π/(4096·13.3) rad of joint.
        arm.set_state([q1 + TAU / (4096.0 * m.gear[0]), -0.1, 0.0], [0.0; 3]);
        assert_eq!(arm.encoder_counts()[0], expect + 1);
    }

    #[test]
    fn garbage_duties_and_steps_never_make_nan() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut arm = Arm::new(ArmParams::default(), [0.0; 3]);
        let odd = [f64::NAN, f64::INFINITY, -f64::INFINITY, 1e300, -5.0, 5.0];
        for i in 0..3000 {
            let duty: [f64; 3] = std::array::from_fn(|_| {
                if rng.random::<f64>() < 0.1 {
                    odd[i % odd.len()]
                } else {
                    2.0 * (rng.random::<f64>() - 0.5)
                }
            });
            let dt = match i % 100 {
                0 => f64::NAN,
                1 => -0.001,
                2 => 1e12,
                3 => 0.03,
                _ => 0.001,
            };
            arm.step(duty, dt, None);
            assert!(arm.q().iter().chain(&arm.qd()).all(|v| v.is_finite()));
            // Never far through a stop, even slammed at full duty.
            let m = Phantom15::cavusoglu();
            for j in 0..3 {
                let [lo, hi] = m.joint_limits[j];
                assert!(
                    arm.q()[j] > lo - 0.15 && arm.q()[j] < hi + 0.15,
                    "{:?}",
                    arm.q()
                );
            }
        }
    }
}
