//! `[input] device = "browser"`: a handle with no arm behind it. The lease
//! holder's dashboard sets its offset from home through `{"type":"hand"}`
//! messages ([`HandInput`]); the loop reads it as it would read the PHANToM
//! ([`VirtualHandle`] is an [`ArmPort`]), so the mapping, the supervisor,
//! the governor, the obstacle logic and the e-stop are the arm's, unchanged.
//!
//! ```text
//!  /ws {"type":"hand"} ─► Operations::hand ─► HandInput::set ─┐ (target, grip, when)
//!                                                              ▼
//!  control loop ◄── ArmSample {q, q̇, grip} ◄── VirtualHandle::sample_at(now)
//!               ──► send_pwm: ignored (nothing to push back; the page renders the force as rumble)
//! ```
//!
//! The message's `target` is already in the arm's joint space (offsets from
//! `q_home`, rad: the dashboard's `handTarget` solves the mapping's inverse
//! for the joint or the cylindrical mapping, spec §3), so the pose is
//! `q = q_home + offset` and no inverse kinematics is needed here; the
//! controller computes `x = f(q)` (eq 22) from it as for the arm.
//!
//! What keeps it safe, whatever the page does:
//! - released (grip off), or no message for [`HAND_TIMEOUT`]: the offset goes
//!   back to zero, i.e. the handle returns to centre, so the supervisor
//!   sees the grip let go and a handle at home (command zero);
//! - gripped again, the handle first travels to the page's target and only
//!   then reports the grip held: a stick held forward while the grip goes
//!   on is a handle held off-centre, which the supervisor refuses to arm on
//!   until it has been back at home, as with the arm;
//! - the offset moves toward its target at most [`SLEW_RAD_S`], so a jump
//!   in the target is a plausible hand motion (well under the plausibility
//!   check's joint speed) and q̇, taken from differences, stays finite;
//! - q stays within the configured joint ranges.

use std::sync::Arc;

use arc_swap::ArcSwap;
use std::time::Instant;

use super::{ArmPort, ArmSample, HAND_TIMEOUT, HandTarget, PortStatus};

/// Fastest the virtual handle moves toward its target, rad/s per joint: a
/// full deflection (0.8 rad) in 0.1 s, and about a sixth of the
/// plausibility check's default joint speed (50 rad/s); never more than
/// half the configured one (`VirtualHandle::within_joint_speed`).
pub const SLEW_RAD_S: f64 = 8.0;

/// Largest step of time the handle integrates at once, s (a loop that
/// stalled does not make the handle jump).
const MAX_DT_S: f64 = 0.05;

/// How close to its target the handle must be for a new grip to count, rad.
const ENGAGE_RAD: f64 = 0.01;

/// The newest target the page sent, and when.
#[derive(Clone, Copy, Debug, Default)]
struct Held {
    target: [f64; 3],
    grip: bool,
    at: Option<Instant>,
}

/// The API's side of the virtual handle: where the page wants it.
///
/// Swapped whole, never locked: the loop reads it every tick and must not
/// wait on an I/O thread that holds it.
#[derive(Clone, Debug, Default)]
pub struct HandInput(Arc<ArcSwap<Held>>);

impl HandInput {
    /// The page's newest target (already checked finite and in range by
    /// `Operations::hand`), received at `now`.
    pub fn set(&self, t: HandTarget, now: Instant) {
        self.0.store(Arc::new(Held {
            target: t.target,
            grip: t.grip,
            at: Some(now),
        }));
    }
}

impl super::HandSink for HandInput {
    fn set_hand(&self, target: HandTarget) {
        self.set(target, Instant::now());
    }
}

/// The handle the loop reads in `browser` mode.
pub struct VirtualHandle {
    input: HandInput,
    q_home: [f64; 3],
    limits: [[f64; 2]; 3],
    /// Offset from home now, rad.
    offset: [f64; 3],
    qd: [f64; 3],
    /// Fastest the offset moves, rad/s.
    slew: f64,
    last: Option<Instant>,
    /// Gripped and at the page's target since: the grip it reports.
    engaged: bool,
    samples: u64,
}

impl VirtualHandle {
    /// A handle at home, moved by `input`, kept within `limits` (rad, `[min, max]` per joint).
    pub fn new(input: HandInput, q_home: [f64; 3], limits: [[f64; 2]; 3]) -> Self {
        Self {
            input,
            q_home,
            limits,
            offset: [0.0; 3],
            qd: [0.0; 3],
            slew: SLEW_RAD_S,
            last: None,
            engaged: false,
            samples: 0,
        }
    }

    /// Moving at most half of `max_joint_speed` (rad/s, the plausibility
    /// check's limit), so a quick stick is never taken for an implausible arm.
    pub fn within_joint_speed(mut self, max_joint_speed: f64) -> Self {
        self.slew = SLEW_RAD_S.min(0.5 * max_joint_speed);
        self
    }

    /// The handle at `now`: the offset moved toward the page's target (or
    /// home, when released or silent), its rate from the difference.
    pub fn sample_at(&mut self, now: Instant) -> ArmSample {
        let held = **self.input.0.load();
        let fresh = held
            .at
            .is_some_and(|at| now.saturating_duration_since(at) <= HAND_TIMEOUT);
        let grip = fresh && held.grip;
        // A released handle springs back to centre, as the arm's homing would pull it.
        // Within the joints' ranges, measured from home: a target beyond one
        // is held at the limit (and engages there) rather than never reached.
        let goal: [f64; 3] = if grip {
            std::array::from_fn(|i| {
                let v = held.target[i];
                let [lo, hi] = self.limits[i];
                let v = if v.is_finite() { v } else { 0.0 };
                v.clamp(lo - self.q_home[i], hi - self.q_home[i])
            })
        } else {
            [0.0; 3]
        };
        let dt = self
            .last
            .map_or(0.0, |l| now.saturating_duration_since(l).as_secs_f64())
            .min(MAX_DT_S);
        let before = self.offset;
        let step = self.slew * dt;
        for (i, o) in self.offset.iter_mut().enumerate() {
            let [lo, hi] = self.limits[i];
            let moved = *o + (goal[i] - *o).clamp(-step, step);
            // Within the joint's range, measured from home.
            *o = moved.clamp(lo - self.q_home[i], hi - self.q_home[i]);
        }
        if !grip {
            self.engaged = false;
        } else if !self.engaged {
            self.engaged = self
                .offset
                .iter()
                .zip(&goal)
                .all(|(o, g)| (o - g).abs() <= ENGAGE_RAD);
        }
        if dt > 0.0 {
            self.qd = std::array::from_fn(|i| (self.offset[i] - before[i]) / dt);
        }
        if self.last.is_none_or(|l| now > l) {
            self.last = Some(now);
        }
        self.samples += 1;
        ArmSample {
            q: std::array::from_fn(|i| self.q_home[i] + self.offset[i]),
            qd: self.qd,
            step_rate: self.qd.map(f64::abs),
            grip: Some(self.engaged),
        }
    }
}

impl ArmPort for VirtualHandle {
    fn latest(&mut self) -> Option<ArmSample> {
        Some(self.sample_at(Instant::now()))
    }
    fn health(&mut self) -> PortStatus {
        // Nothing between the loop and this handle can fail; a silent page
        // is the dead-man's business (released → zero), not a link fault.
        PortStatus {
            up: true,
            frames: self.samples,
            frames_per_s: 0.0,
            age_s: 0.0,
            ..PortStatus::default()
        }
    }
    fn send_pwm(&mut self, _pwm: [f64; 3], _enable: bool) {}
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    const LIMITS: [[f64; 2]; 3] = [[-1.2, 1.2], [-0.5, 1.9], [-0.9, 2.0]];
    const HOME: [f64; 3] = [0.0, 0.3, 0.6];

    fn rig() -> (HandInput, VirtualHandle, Instant) {
        let input = HandInput::default();
        let handle = VirtualHandle::new(input.clone(), HOME, LIMITS);
        (input, handle, Instant::now())
    }

    fn run(h: &mut VirtualHandle, t0: Instant, from_ms: u64, to_ms: u64) -> ArmSample {
        let mut s = h.sample_at(t0 + Duration::from_millis(from_ms));
        for ms in from_ms..=to_ms {
            s = h.sample_at(t0 + Duration::from_millis(ms));
        }
        s
    }

    #[test]
    fn a_stalled_loop_moves_the_handle_one_capped_step_and_a_low_speed_limit_slows_it() {
        let (input, mut h, t0) = rig();
        h.sample_at(t0);
        let gripped = HandTarget {
            target: [0.5, 0.0, 0.0],
            grip: true,
        };
        // The loop stalled for 0.4 s: one step of MAX_DT_S, not a jump.
        input.set(gripped, t0 + Duration::from_millis(400));
        let s = h.sample_at(t0 + Duration::from_millis(400));
        assert!((s.q[0] - SLEW_RAD_S * MAX_DT_S).abs() < 1e-9, "{:?}", s.q);
        assert!(s.qd[0] <= SLEW_RAD_S + 1e-9, "{:?}", s.qd);
        // A plausibility limit of 4 rad/s: the handle moves at 2.
        let input = HandInput::default();
        let mut h = VirtualHandle::new(input.clone(), HOME, LIMITS).within_joint_speed(4.0);
        h.sample_at(t0);
        input.set(gripped, t0);
        let s = run(&mut h, t0, 1, 10);
        assert!((s.q[0] - 0.02).abs() < 1e-9, "{:?}", s.q);
        assert!((s.qd[0] - 2.0).abs() < 1e-6, "{:?}", s.qd);
    }

    #[test]
    fn a_target_beyond_a_joint_range_is_held_at_the_limit_and_engages_there() {
        let (input, mut h, t0) = rig();
        h.sample_at(t0);
        let gripped = HandTarget {
            target: [1.4, 0.0, 0.0],
            grip: true,
        };
        input.set(gripped, t0);
        let mut s = h.sample_at(t0);
        for ms in (10..=300).step_by(10) {
            input.set(gripped, t0 + Duration::from_millis(ms));
            s = h.sample_at(t0 + Duration::from_millis(ms));
        }
        assert!((s.q[0] - LIMITS[0][1]).abs() < 1e-9, "{:?}", s.q);
        assert_eq!(s.grip, Some(true));
    }

    #[test]
    fn it_starts_at_home_released() {
        let (_, mut h, t0) = rig();
        let s = h.sample_at(t0);
        assert_eq!(s.q, HOME);
        assert_eq!(s.qd, [0.0; 3]);
        assert_eq!(s.grip, Some(false));
    }

    #[test]
    fn a_gripped_target_is_reached_at_the_slew_rate_with_its_rate() {
        let (input, mut h, t0) = rig();
        h.sample_at(t0);
        input.set(
            HandTarget {
                target: [0.4, 0.0, -0.2],
                grip: true,
            },
            t0,
        );
        // After 10 ms: 0.08 rad at most, moving at the slew rate; the
        // grip counts only once the handle is where the page holds it.
        let s = run(&mut h, t0, 1, 10);
        assert!((s.q[0] - 0.08).abs() < 1e-9, "{:?}", s.q);
        assert!((s.qd[0] - SLEW_RAD_S).abs() < 1e-6, "{:?}", s.qd);
        assert!((s.qd[2] + SLEW_RAD_S).abs() < 1e-6, "{:?}", s.qd);
        assert_eq!(s.grip, Some(false), "gripped off-centre: not yet held");
        // Within 0.1 s it is there, still, and held (off-centre: the
        // supervisor waits for home before it drives).
        let s = run(&mut h, t0, 11, 100);
        assert!((s.q[0] - 0.4).abs() < 1e-9 && (s.q[2] - 0.4).abs() < 1e-9);
        assert_eq!(s.qd, [0.0; 3]);
        assert!(s.step_rate.iter().all(|r| *r == 0.0));
        assert_eq!(s.grip, Some(true));
        // Moved while held, it stays held.
        input.set(
            HandTarget {
                target: [-0.4, 0.0, 0.2],
                grip: true,
            },
            t0 + Duration::from_millis(100),
        );
        let s = run(&mut h, t0, 101, 120);
        assert_eq!(s.grip, Some(true));
    }

    #[test]
    fn gripped_at_centre_it_is_held_at_once() {
        let (input, mut h, t0) = rig();
        h.sample_at(t0);
        input.set(
            HandTarget {
                target: [0.0; 3],
                grip: true,
            },
            t0,
        );
        let s = h.sample_at(t0 + Duration::from_millis(1));
        assert_eq!(s.grip, Some(true));
        assert_eq!(s.q, HOME);
    }

    #[test]
    fn released_it_returns_to_centre() {
        let (input, mut h, t0) = rig();
        input.set(
            HandTarget {
                target: [0.5, 0.0, 0.5],
                grip: true,
            },
            t0,
        );
        run(&mut h, t0, 0, 100);
        input.set(
            HandTarget {
                target: [0.5, 0.0, 0.5],
                grip: false,
            },
            t0 + Duration::from_millis(100),
        );
        let s = h.sample_at(t0 + Duration::from_millis(101));
        assert_eq!(s.grip, Some(false), "let go at once");
        let s = run(&mut h, t0, 102, 200);
        assert_eq!(s.q, HOME, "back at centre within 0.1 s");
    }

    #[test]
    fn silence_lets_go_and_centres() {
        let (input, mut h, t0) = rig();
        input.set(
            HandTarget {
                target: [0.0, 0.0, 0.6],
                grip: true,
            },
            t0,
        );
        let s = run(&mut h, t0, 0, HAND_TIMEOUT.as_millis() as u64);
        assert_eq!(s.grip, Some(true));
        let late = HAND_TIMEOUT.as_millis() as u64 + 1;
        let s = h.sample_at(t0 + Duration::from_millis(late));
        assert_eq!(s.grip, Some(false), "no message for the timeout: released");
        let s = run(&mut h, t0, late, late + 200);
        assert_eq!(s.q, HOME);
    }

    #[test]
    fn it_stays_within_the_joint_ranges_and_ignores_non_finite_targets() {
        let (input, mut h, t0) = rig();
        input.set(
            HandTarget {
                target: [1.5, f64::NAN, 1.5],
                grip: true,
            },
            t0,
        );
        let s = run(&mut h, t0, 0, 400);
        assert!(s.q.iter().all(|v| v.is_finite()));
        assert_eq!(s.q[0], LIMITS[0][1]);
        assert_eq!(s.q[1], HOME[1]);
        assert_eq!(s.q[2], LIMITS[2][1]);
        assert!(s.qd.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn a_clock_that_stands_still_or_goes_back_moves_nothing() {
        let (input, mut h, t0) = rig();
        let later = t0 + Duration::from_millis(10);
        h.sample_at(later);
        input.set(
            HandTarget {
                target: [0.5, 0.0, 0.0],
                grip: true,
            },
            t0,
        );
        let s = h.sample_at(later);
        assert_eq!(s.q, HOME);
        let s = h.sample_at(t0);
        assert_eq!(s.q, HOME);
        assert!(s.qd.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn a_port_that_is_always_up_and_ignores_duties() {
        let (_, mut h, _) = rig();
        h.send_pwm([1.0; 3], true);
        assert!(h.latest().is_some());
        let st = h.health();
        assert!(st.up && st.age_s == 0.0 && !st.clock_stalled);
    }
}
