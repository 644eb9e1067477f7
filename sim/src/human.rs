//! The human: a hand that grips the handle and pulls it toward a target.
//!
//! The hand is a Cartesian spring-damper between the handle and where the
//! hand wants it, `F = K_h·(x(q_target) − x) − B_h·(ẋ − ẋ_target)`, acting
//! only while it grips. Targets are joint offsets from home (the same units
//! as the dashboard's `{"type": "hand"}` message), and come from a
//! [`Script`]:
//!
//! - `paper`: the paper's Fig 4. Over one period `T` the yaw joint θ1 goes
//!   through one full sine, `Δθ1 = A_yaw·sin(2πt/T)`, while the throttle
//!   joint θ3 pulls the car up to speed and back,
//!   `Δθ3 = s_v·A_thr·(1 − cos(2πt/T))/2`. At `release_at` the hand lets go.
//!   The scripts think in car motions, forward and left, and turn them into
//!   joint offsets with the mapping signs in force
//!   ([`control_core::MappingSigns`], spec §3: `v = s_v·β·Δθ3`,
//!   `φ = s_φ·α·Δθ1`): forward is `Δθ3 = s_v·A`, a left turn `Δθ1 = s_φ·A`.
//!   With the paper's signs (eq 5 as printed, both −1) forward is negative
//!   Δθ3 and the first turn, to the right, positive Δθ1, as in Fig 4. The looping variant regrips after `rest`
//!   seconds (the handle is home by then) and drives again: forward, back,
//!   then both with the yaw mirrored, so the car stays in its room.
//! - `demo`: the looping drive by a human who watches the car and drives it
//!   back toward its start ([`Demo`]), for a demo that runs for hours.
//! - `idle`: nobody holds the handle.
//! - `external`: the target and grip are set from outside through an
//!   [`ExternalHand`] (the dashboard in `--sim-human browser`), taken as
//!   given: whoever sets them applies the signs (the dashboard uses the
//!   ones the gateway publishes).

use control_core::kinematics;
use control_core::params::ArmGeometry;
use control_core::{Config, MappingSigns};
use nalgebra::Vector3;
use std::f64::consts::TAU;
use std::sync::{Arc, Mutex};

use crate::arm::HandForce;
use crate::car::CarProbe;

/// How stiff the hand is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandParams {
    /// Stiffness, N/m (a relaxed human grip is a few hundred).
    pub stiffness: f64,
    /// Damping, N·s/m.
    pub damping: f64,
}

impl Default for HandParams {
    fn default() -> Self {
        Self {
            stiffness: 600.0,
            damping: 8.0,
        }
    }
}

/// Where the hand wants the handle, this instant.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HandTarget {
    /// Joint offsets from home, rad.
    pub offset: [f64; 3],
    /// Their rates, rad/s.
    pub rate: [f64; 3],
    /// The hand grips the handle.
    pub grip: bool,
}

/// The paper's drive profile (Fig 4) with its release.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PaperScript {
    /// Period of the yaw sine and of the throttle pull, s.
    pub period: f64,
    /// Yaw amplitude, rad.
    pub yaw_amp: f64,
    /// Peak throttle offset, rad (applied as `Δθ3 = signs.speed·amp`: forward).
    pub throttle_amp: f64,
    /// When the hand lets go, s after the start of a drive.
    pub release_at: f64,
    /// Looping only: hands off this long before the next drive, s.
    pub rest: f64,
    /// Drive again after each release, alternating forward and reverse.
    pub looping: bool,
    /// The mapping signs the controller uses, so that forward and left mean
    /// the same car motion under either convention.
    pub signs: MappingSigns,
}

impl Default for PaperScript {
    /// A 10 s drive released at 3 s, while the car is moving and turning.
    fn default() -> Self {
        Self {
            period: 10.0,
            yaw_amp: 0.3,
            throttle_amp: 0.3,
            release_at: 3.0,
            rest: 6.0,
            looping: false,
            signs: Config::default().signs,
        }
    }
}

impl PaperScript {
    /// The default drive for a controller whose mapping has `signs`.
    pub fn with_signs(signs: MappingSigns) -> Self {
        Self {
            signs,
            ..Self::default()
        }
    }

    /// The looping demo: drive 6 s, let go, wait, drive back (with
    /// control-core's default signs).
    pub fn demo() -> Self {
        Self::demo_with_signs(Config::default().signs)
    }

    /// The looping demo for a controller whose mapping has `signs`.
    pub fn demo_with_signs(signs: MappingSigns) -> Self {
        Self {
            release_at: 6.0,
            looping: true,
            signs,
            ..Self::default()
        }
    }

    /// The target at time `t` since the script started.
    pub fn at(&self, t: f64) -> HandTarget {
        if !self.looping {
            return self.drive(t, 1.0, 1.0);
        }
        let cycle = self.release_at + self.rest;
        let k = (t / cycle).floor();
        // Forward, back, then the same mirrored: the heading each pair
        // turns is undone by the next.
        let n = (k as i64).rem_euclid(4);
        let sign = if n % 2 == 0 { 1.0 } else { -1.0 };
        let yaw_sign = if n < 2 { 1.0 } else { -1.0 };
        self.drive(t - k * cycle, sign, yaw_sign)
    }

    /// One drive, `t` into it: throttle forward (`sign` 1) or back (−1),
    /// first turn right (`yaw_sign` 1) or left (−1); let go at `release_at`.
    fn drive(&self, t: f64, sign: f64, yaw_sign: f64) -> HandTarget {
        if t >= self.release_at || t < 0.0 {
            return HandTarget::default();
        }
        let w = TAU / self.period;
        let (s, c) = (w * t).sin_cos();
        // Car terms to joint offsets (spec §3): forward is `speed·Δθ3 > 0`,
        // left is `steer·Δθ1 > 0`, and the first turn is right for yaw_sign 1.
        let yaw = -self.signs.steer * yaw_sign * self.yaw_amp;
        let thr = self.signs.speed * sign * self.throttle_amp * 0.5;
        HandTarget {
            offset: [yaw * s, 0.0, thr * (1.0 - c)],
            rate: [yaw * w * c, 0.0, thr * w * s],
            grip: true,
        }
    }
}

/// The looping drive of a human who watches the car: before each drive they
/// choose forward or back, and which way to turn first, so the car heads
/// back toward where it was when they started. A blind loop
/// ([`PaperScript::demo`]) drifts a few metres in ten minutes and ends
/// against a wall; this one stays near its start for as long as it runs.
#[derive(Clone, Debug)]
pub struct Demo {
    /// The drive profile and its timing (`looping` is implied).
    pub paper: PaperScript,
    car: Option<CarProbe>,
    plan: Arc<Mutex<Plan>>,
}

/// What the demo's human decided.
#[derive(Clone, Copy, Debug)]
struct Plan {
    /// Where the car was first seen.
    home: Option<[f64; 3]>,
    /// Which drive the plan is for.
    drive: i64,
    /// Throttle: 1 forward, −1 back.
    sign: f64,
    /// First turn: 1 right, −1 left.
    yaw: f64,
}

impl Demo {
    /// A demo that watches the car through `car` (from [`crate::car::Car::probe`]),
    /// for a controller with control-core's default mapping signs.
    pub fn watching(car: CarProbe) -> Self {
        Self::watching_with_signs(car, Config::default().signs)
    }

    /// A demo that watches the car, for a controller whose mapping has `signs`.
    pub fn watching_with_signs(car: CarProbe, signs: MappingSigns) -> Self {
        Self {
            car: Some(car),
            ..Self::with_signs(signs)
        }
    }

    /// A blind demo (until [`Demo::attach`]ed) for a mapping with `signs`.
    pub fn with_signs(signs: MappingSigns) -> Self {
        let mut demo = Self::default();
        demo.paper.signs = signs;
        demo
    }

    /// Give it eyes, if it has none yet.
    pub fn attach(&mut self, car: CarProbe) {
        self.car.get_or_insert(car);
    }

    /// The target at time `t` since the start.
    pub fn at(&self, t: f64) -> HandTarget {
        let p = &self.paper;
        let cycle = p.release_at + p.rest;
        let k = (t / cycle).floor();
        let mut plan = match self.plan.lock() {
            Ok(g) => g,
            Err(poisoned) => poisoned.into_inner(),
        };
        if plan.drive != k as i64 {
            let (sign, yaw) = match &self.car {
                Some(car) => {
                    let pose = car.get().pose;
                    let home = *plan.home.get_or_insert(pose);
                    let (dx, dy) = (pose[0] - home[0], pose[1] - home[1]);
                    let (s, c) = pose[2].sin_cos();
                    let ahead = dx * c + dy * s;
                    let left = -dx * s + dy * c;
                    // A drive's S ends to the right of where it began when
                    // its first turn is to the right, in either direction.
                    (
                        if ahead > 0.0 { -1.0 } else { 1.0 },
                        if left > 0.0 { 1.0 } else { -1.0 },
                    )
                }
                // Blind: the fixed pattern of the looping paper script.
                None => {
                    let n = (k as i64).rem_euclid(4);
                    (
                        if n % 2 == 0 { 1.0 } else { -1.0 },
                        if n < 2 { 1.0 } else { -1.0 },
                    )
                }
            };
            *plan = Plan {
                drive: k as i64,
                sign,
                yaw,
                ..*plan
            };
        }
        let (sign, yaw) = (plan.sign, plan.yaw);
        drop(plan);
        p.drive(t - k * cycle, sign, yaw)
    }
}

impl Default for Demo {
    /// Blind until [`Demo::attach`]ed, with the timing of [`PaperScript::demo`].
    fn default() -> Self {
        Self {
            paper: PaperScript::demo(),
            car: None,
            plan: Arc::new(Mutex::new(Plan {
                home: None,
                drive: -1,
                sign: 1.0,
                yaw: 1.0,
            })),
        }
    }
}

/// A hand target shared with another thread (the dashboard).
#[derive(Clone, Debug, Default)]
pub struct ExternalHand(Arc<Mutex<HandTarget>>);

impl ExternalHand {
    /// Set the target: joint offsets from home, rad, and the grip. Non-finite
    /// offsets are refused (`false`) and change nothing.
    pub fn set(&self, offset: [f64; 3], grip: bool) -> bool {
        if !offset.iter().all(|v| v.is_finite()) {
            return false;
        }
        let target = HandTarget {
            offset,
            rate: [0.0; 3],
            grip,
        };
        match self.0.lock() {
            Ok(mut g) => *g = target,
            Err(poisoned) => *poisoned.into_inner() = target,
        }
        true
    }

    /// The current target.
    pub fn get(&self) -> HandTarget {
        match self.0.lock() {
            Ok(g) => *g,
            Err(poisoned) => *poisoned.into_inner(),
        }
    }
}

/// Who holds the handle.
#[derive(Clone, Debug)]
pub enum Script {
    /// Nobody.
    Idle,
    /// The paper's drive and release.
    Paper(PaperScript),
    /// A target set from outside.
    External(ExternalHand),
    /// The looping drive of a human who watches the car.
    Demo(Demo),
}

impl From<PaperScript> for Script {
    fn from(p: PaperScript) -> Self {
        Script::Paper(p)
    }
}

impl Script {
    /// Make the scripted hand drive for a controller whose mapping has
    /// `signs` (an external hand's offsets are taken as given).
    pub fn set_signs(&mut self, signs: MappingSigns) {
        match self {
            Script::Paper(p) => p.signs = signs,
            Script::Demo(d) => d.paper.signs = signs,
            Script::Idle | Script::External(_) => {}
        }
    }

    /// This script, driving for a mapping with `signs` (see [`Script::set_signs`]).
    pub fn with_signs(mut self, signs: MappingSigns) -> Self {
        self.set_signs(signs);
        self
    }

    /// The target at time `t` since the start.
    pub fn at(&self, t: f64) -> HandTarget {
        match self {
            Script::Idle => HandTarget::default(),
            Script::Paper(p) => p.at(t),
            Script::External(h) => h.get(),
            Script::Demo(d) => d.at(t),
        }
    }
}

/// The hand: its stiffness, its script, and the arm's home.
#[derive(Clone, Debug)]
pub struct Human {
    /// Stiffness and damping.
    pub params: HandParams,
    /// What it does.
    pub script: Script,
    /// The home pose the offsets are taken from.
    pub q_home: [f64; 3],
}

impl Human {
    /// A hand of default stiffness on an arm whose home is `q = 0`.
    pub fn new(script: Script) -> Self {
        Self {
            params: HandParams::default(),
            script,
            q_home: [0.0; 3],
        }
    }

    /// The hand's force law at time `t` for an arm of `geometry`, or `None`
    /// when it does not grip; also returns the target.
    pub fn force(&self, geometry: &ArmGeometry, t: f64) -> (Option<HandForce>, HandTarget) {
        let target = self.script.at(t);
        if !target.grip {
            return (None, target);
        }
        let q_t = Vector3::from(self.q_home) + Vector3::from(target.offset);
        let x_target = kinematics::forward(geometry, &q_t);
        let xd_target = kinematics::jacobian(geometry, &q_t) * Vector3::from(target.rate);
        let force = HandForce {
            x_target,
            xd_target,
            stiffness: self.params.stiffness,
            damping: self.params.damping,
        };
        (Some(force), target)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_script_drives_one_period_then_lets_go() {
        let p = PaperScript {
            release_at: 100.0,
            ..PaperScript::with_signs(MappingSigns::PAPER)
        };
        assert_eq!(p.at(0.0).offset, [0.0; 3]);
        let quarter = p.at(2.5);
        assert!((quarter.offset[0] - 0.3).abs() < 1e-12);
        assert!((quarter.offset[2] + 0.15).abs() < 1e-12);
        let half = p.at(5.0);
        assert!(half.offset[0].abs() < 1e-12 && (half.offset[2] + 0.3).abs() < 1e-12);
        let end = p.at(10.0);
        assert!(end.offset.iter().all(|v| v.abs() < 1e-12) && end.grip);
        // Rates are the derivatives.
        let (a, b) = (p.at(3.0), p.at(3.0 + 1e-6));
        for j in 0..3 {
            assert!(((b.offset[j] - a.offset[j]) / 1e-6 - a.rate[j]).abs() < 1e-4);
        }
        let released = PaperScript::default().at(3.0);
        assert!(!released.grip);
        assert!(PaperScript::default().at(2.999).grip);
    }

    /// The command control-core's joint mapping makes of a target.
    fn command(signs: MappingSigns, target: &HandTarget) -> control_core::VehicleCommand {
        let gains = control_core::Gains::default();
        let home = Vector3::zeros();
        control_core::mapping::map_handle(
            control_core::Mapping::Joint,
            signs,
            &gains,
            &ArmGeometry::default(),
            &(home + Vector3::from(target.offset)),
            &home,
        )
    }

    #[test]
    fn scripts_mean_the_same_car_motion_under_either_sign_convention() {
        for signs in [MappingSigns::PAPER, MappingSigns::CONSISTENT_WITH_R] {
            let p = PaperScript {
                release_at: 100.0,
                ..PaperScript::with_signs(signs)
            };
            // Fig 4: forward all period, right turn first, then left.
            let (a, b) = (command(signs, &p.at(2.0)), command(signs, &p.at(7.5)));
            assert!(a.v > 0.0 && a.steer < 0.0, "{signs:?}: {a:?}");
            assert!(b.v > 0.0 && b.steer > 0.0, "{signs:?}: {b:?}");
            // The looping demo: forward, back, then mirrored.
            let d = PaperScript::demo_with_signs(signs);
            let cycle = d.release_at + d.rest;
            let cmds: Vec<_> = (0..4)
                .map(|k| command(signs, &d.at(f64::from(k) * cycle + 2.0)))
                .collect();
            let v: Vec<f64> = cmds.iter().map(|c| c.v.signum()).collect();
            let steer: Vec<f64> = cmds.iter().map(|c| c.steer.signum()).collect();
            assert_eq!(v, [1.0, -1.0, 1.0, -1.0], "{signs:?}");
            assert_eq!(steer, [-1.0, -1.0, 1.0, 1.0], "{signs:?}");
            // A blind Demo and a Script set to these signs follow the same.
            let demo = Demo::with_signs(signs);
            let script = Script::Paper(PaperScript::demo()).with_signs(signs);
            for k in 0..4 {
                let t = f64::from(k) * cycle + 2.0;
                assert_eq!(demo.at(t), d.at(t));
                assert_eq!(script.at(t), d.at(t));
            }
        }
        // Only the joint offsets differ between the conventions.
        let paper = PaperScript::with_signs(MappingSigns::PAPER).at(2.0);
        let consistent = PaperScript::with_signs(MappingSigns::CONSISTENT_WITH_R).at(2.0);
        assert_eq!(paper.offset.map(|v| -v), consistent.offset);
    }

    #[test]
    fn looping_script_alternates_direction() {
        let p = PaperScript::demo_with_signs(MappingSigns::PAPER);
        let cycle = p.release_at + p.rest;
        let fwd = p.at(2.0).offset[2];
        let back = p.at(cycle + 2.0).offset[2];
        assert!(fwd < 0.0 && back > 0.0 && (fwd + back).abs() < 1e-12);
        assert!(!p.at(p.release_at + 1.0).grip);
        assert!(p.at(2.0 * cycle + 1.0).grip);
    }

    #[test]
    fn a_blind_demo_follows_the_looping_pattern() {
        let demo = Demo::default();
        let p = PaperScript::demo();
        for i in 0..500 {
            let t = i as f64 * 0.25;
            assert_eq!(demo.at(t), p.at(t), "t = {t}");
        }
    }

    #[test]
    fn external_hand_refuses_nan() {
        let h = ExternalHand::default();
        assert!(h.set([0.1, 0.0, -0.2], true));
        assert!(!h.set([f64::NAN, 0.0, 0.0], false));
        let t = Script::External(h.clone()).at(5.0);
        assert_eq!(t.offset, [0.1, 0.0, -0.2]);
        assert!(t.grip);
    }

    #[test]
    fn no_grip_no_force() {
        let human = Human {
            params: HandParams::default(),
            script: Script::Idle,
            q_home: [0.0; 3],
        };
        assert!(human.force(&ArmGeometry::default(), 1.0).0.is_none());
    }
}
