//! Time-domain passivity for the car-derived force terms (`F_a + F_c`):
//! forces computed from late telemetry must not put net energy into the
//! operator's hand.
//!
//! Hannaford & Ryu (IEEE T-RA 18(1), 2002) observe the energy a one-port
//! has delivered and, when it has produced more than it absorbed, add a
//! variable damper that dissipates exactly the excess; Ryu, Kwon & Hannaford
//! (T-RA 20(2), 2004) bound the damper and carry the part it could not take
//! over to the next samples. Here the one-port is everything behind the car
//! terms (the link, the car, the estimator) seen from the handle, with
//! impedance causality: the handle's Cartesian velocity `v` in, the force
//! `F` out. Each tick, `ΔT` long:
//!
//! ```text
//! E(n) = E(n−1) − ΔT·F(n)·v(n)          energy absorbed from the hand, net (≥ 0: passive)
//! if E(n) < 0 and |v| > v_min:
//!     α = min(α_max, −E(n) / (ΔT·|v|²))
//!     F ← F − α·v,   E(n) ← E(n) + α·ΔT·|v|²
//! E(n) ← min(E(n), E_max)
//! ```
//!
//! The observer is local to the handle, so a round trip that changes from
//! packet to packet changes nothing in it: Ryu & Preusche (ICRA 2007) pass
//! energy across the link because both ends of their network are haptic
//! ports; the car is not, and all the energy that can reach the hand through
//! these terms is measured where it arrives. What their varying-delay scheme
//! shares with this one is the cap: energy the hand banked by pushing against
//! the car terms long ago is not credit for an active burst now, so the
//! stored energy is capped at `E_max` (a small multiple of what one
//! deceleration gives). With α capped, a deficit the damper could not remove
//! in one tick stays negative in `E` and is dissipated over the next ones.

use nalgebra::Vector3;
use serde::Serialize;

/// Tuning of the passivity controller.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PassivityParams {
    /// Largest damping the controller may add, N·s/m: the top of the home
    /// damping's safe range, which the arm renders stably at 1 kHz (sim's
    /// `stiffest_gains_stay_stable_and_converge_at_1khz`).
    pub alpha_max: f64,
    /// Under this handle speed no damping is added (α would blow up), m/s.
    pub v_min: f64,
    /// The most energy the observer keeps as credit, J.
    pub energy_max: f64,
}

impl Default for PassivityParams {
    /// α ≤ 50 N·s/m, v_min 1 mm/s, 50 mJ of credit.
    fn default() -> Self {
        Self {
            alpha_max: 50.0,
            v_min: 1e-3,
            energy_max: 0.05,
        }
    }
}

/// What the passivity controller did on one tick, and in total.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct PassivityReport {
    /// The controller ran this tick (the mode flag, or the round trip over its threshold).
    pub active: bool,
    /// Damping added this tick, N·s/m.
    pub alpha: f64,
    /// The damping force added to `F_a + F_c`, `−α·v`, Phantom frame, N.
    pub force: [f64; 3],
    /// The observed energy after this tick, J (negative: a deficit still to dissipate).
    pub energy_j: f64,
    /// Energy dissipated since the observer was last reset, J.
    pub dissipated_j: f64,
}

/// The observer and its damper.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PassivityController {
    params: PassivityParams,
    energy: f64,
    dissipated: f64,
}

impl PassivityController {
    /// A controller with no energy observed yet.
    pub fn new(params: PassivityParams) -> Self {
        Self {
            params,
            energy: 0.0,
            dissipated: 0.0,
        }
    }

    /// Forget the observed energy and the dissipated total (a new drive).
    pub fn reset(&mut self) {
        self.energy = 0.0;
        self.dissipated = 0.0;
    }

    /// The observed energy, J.
    pub fn energy(&self) -> f64 {
        self.energy
    }

    /// Energy dissipated since the last reset, J.
    pub fn dissipated(&self) -> f64 {
        self.dissipated
    }

    /// One tick: the force `f` the car terms ask for at handle velocity `v`
    /// (both Phantom frame), `dt` seconds; returns the force to render and
    /// the damping added. A non-finite input leaves the state unchanged and
    /// the force as asked (the controller's own NaN guard runs first).
    ///
    /// ```
    /// use control_core::passivity::{PassivityController, PassivityParams};
    /// use nalgebra::Vector3;
    ///
    /// let mut c = PassivityController::new(PassivityParams::default());
    /// let v = Vector3::new(0.1, 0.0, 0.0);
    /// // A force against the motion takes energy out of the handle: passed
    /// // on as asked, and banked.
    /// let (f, alpha) = c.step(&Vector3::new(-1.0, 0.0, 0.0), &v, 0.001);
    /// assert_eq!((f.x, alpha), (-1.0, 0.0));
    /// // One pushing the handle along, twice as hard as the banked credit, is damped.
    /// let (f, alpha) = c.step(&Vector3::new(2.0, 0.0, 0.0), &v, 0.001);
    /// assert!(alpha > 0.0 && f.x < 2.0);
    /// ```
    pub fn step(&mut self, f: &Vector3<f64>, v: &Vector3<f64>, dt: f64) -> (Vector3<f64>, f64) {
        let p = &self.params;
        let finite = f.iter().chain(v.iter()).all(|x| x.is_finite());
        if !(finite && dt.is_finite() && dt > 0.0) {
            return (*f, 0.0);
        }
        self.energy -= dt * f.dot(v);
        let v2 = v.norm_squared();
        let mut alpha = 0.0;
        if self.energy < 0.0 && v2.sqrt() > p.v_min {
            alpha = (-self.energy / (dt * v2)).min(p.alpha_max);
            let removed = alpha * dt * v2;
            self.energy += removed;
            self.dissipated += removed;
        }
        self.energy = self.energy.min(p.energy_max);
        (f - alpha * v, alpha)
    }

    /// The report for a tick that ran with damping `alpha` at handle velocity `v`.
    pub fn report(&self, active: bool, alpha: f64, v: &Vector3<f64>) -> PassivityReport {
        PassivityReport {
            active,
            alpha,
            force: (-alpha * v).into(),
            energy_j: self.energy,
            dissipated_j: self.dissipated,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.001;

    fn unbounded() -> PassivityController {
        PassivityController::new(PassivityParams {
            alpha_max: f64::INFINITY,
            energy_max: f64::INFINITY,
            ..PassivityParams::default()
        })
    }

    /// Net energy the rendered forces put into the hand, J.
    fn delivered(c: &mut PassivityController, trace: impl Iterator<Item = (f64, f64)>) -> f64 {
        trace
            .map(|(f, v)| {
                let (out, _) = c.step(&Vector3::new(f, 0.0, 0.0), &Vector3::new(v, 0.0, 0.0), DT);
                DT * out.x * v
            })
            .sum()
    }

    #[test]
    fn a_passive_trace_is_left_alone() {
        // A damper (F = −b·v) and a spring (F = −k·x) with the hand moving
        // the handle back and forth: energy in first, never more out.
        let mut c = unbounded();
        let w = std::f64::consts::TAU;
        for n in 0..5000 {
            let t = f64::from(n) * DT;
            let (x, v) = (0.02 * (w * t).sin(), 0.02 * w * (w * t).cos());
            let f = Vector3::new(-3.0 * v - 40.0 * x, -2.0 * v, 0.0);
            let v = Vector3::new(v, v, 0.0);
            let (out, alpha) = c.step(&f, &v, DT);
            assert_eq!(alpha, 0.0, "tick {n}");
            assert_eq!(out, f);
        }
        assert_eq!(c.dissipated(), 0.0);
        assert!(c.energy() >= 0.0);
    }

    #[test]
    fn an_active_trace_is_damped_to_zero_net_energy() {
        // Negative damping, F = +b·v: pure generation, what a late
        // acceleration term does when it pushes the way the hand moves.
        let w = std::f64::consts::TAU;
        let trace = || {
            (0..3000).map(move |n| {
                let v = 0.05 * (w * f64::from(n) * DT).cos();
                (4.0 * v, v)
            })
        };
        let open: f64 = trace().map(|(f, v)| DT * f * v).sum();
        assert!(open > 1e-3, "the raw trace generates {open} J");
        let mut c = unbounded();
        let net = delivered(&mut c, trace());
        assert!(net.abs() < 1e-9, "net {net} J");
        assert!((c.dissipated() - open).abs() < 1e-6 * open.max(1.0));
        assert!(c.energy().abs() < 1e-12);
    }

    #[test]
    fn an_active_burst_after_absorbing_spends_only_the_credit() {
        // The hand pushes against the force first (the port absorbs 2 mJ);
        // then the force pushes the hand and may return at most that.
        let mut c = unbounded();
        let absorbed = delivered(&mut c, (0..1000).map(|_| (-2.0, 0.001)));
        assert!((absorbed + 0.002).abs() < 1e-9);
        let returned = delivered(&mut c, (0..1000).map(|_| (5.0, 0.01)));
        assert!((returned - 0.002).abs() < 1e-9, "{returned}");
    }

    #[test]
    fn the_credit_is_capped_and_alpha_bounded_with_the_deficit_carried() {
        let mut c = PassivityController::new(PassivityParams::default());
        delivered(&mut c, (0..100_000).map(|_| (-5.0, 0.01)));
        assert!((c.energy() - 0.05).abs() < 1e-12, "capped: {}", c.energy());
        // A strong active force on a slow hand: α saturates at 50 N·s/m and
        // the deficit waits in E for the next ticks.
        let mut c = PassivityController::new(PassivityParams::default());
        let (out, alpha) = c.step(
            &Vector3::new(8.0, 0.0, 0.0),
            &Vector3::new(0.01, 0.0, 0.0),
            DT,
        );
        assert_eq!(alpha, 50.0);
        assert!((out.x - (8.0 - 0.5)).abs() < 1e-12);
        assert!(c.energy() < 0.0);
        // Below v_min nothing is added, whatever the deficit.
        let (out, alpha) = c.step(
            &Vector3::new(8.0, 0.0, 0.0),
            &Vector3::new(1e-4, 0.0, 0.0),
            DT,
        );
        assert_eq!((out.x, alpha), (8.0, 0.0));
    }

    #[test]
    fn bad_inputs_change_nothing() {
        let mut c = unbounded();
        c.step(
            &Vector3::new(1.0, 0.0, 0.0),
            &Vector3::new(-0.1, 0.0, 0.0),
            DT,
        );
        let before = c;
        let f = Vector3::new(1.0, 2.0, 3.0);
        for (f_in, v, dt) in [
            (f, Vector3::new(f64::NAN, 0.0, 0.0), DT),
            (Vector3::new(f64::INFINITY, 0.0, 0.0), Vector3::zeros(), DT),
            (f, Vector3::zeros(), 0.0),
            (f, Vector3::zeros(), f64::NAN),
        ] {
            let (out, alpha) = c.step(&f_in, &v, dt);
            assert_eq!(alpha, 0.0);
            assert!(out == f_in || out.iter().any(|x| !x.is_finite()));
            assert_eq!(c, before);
        }
    }
}
