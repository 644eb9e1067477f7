//! Is the arm's reading a pose the arm can be in? Joint ranges, joint speeds and per-sample steps, checked every tick.
//!
//! ```text
//!  out of range:  q_i < lo_i  or  q_i > hi_i     (joint_limits_rad)
//!  too fast:      |q̇_i| > max_joint_speed        (q̇: the driver's rate, Δq over the firmware's Δt)
//!  jumped:        step_rate_i > max_joint_speed  (|Δq_i| per accepted sample over the gateway's
//!                                                 receive interval + 10 ms, whatever time_us says)
//! ```
//!
//! The speed test reads the rate the arm driver measures between samples
//! with the firmware's own timestamps (low-passed at 50 Hz), not the change
//! of `q` between control ticks: tick times jitter and samples can arrive in
//! bursts, and a jump shows up in that rate anyway (a step of Δ in one 1 ms
//! sample raises the filtered rate by about 0.24·Δ/1 ms, so any jump over
//! ≈ 0.21 rad trips the default 50 rad/s).
//!
//! That rate is only as honest as the firmware's clock: a jump stamped with
//! a time a second later reads as 1 rad/s. So the step test bounds each
//! joint's change per accepted sample by the gateway's own clock
//! (`drivers::arm::session::ArmReading::step_rate`): no arm moves further
//! between two samples than `max_joint_speed × (receive interval + 10 ms)`,
//! i.e. 0.5 rad for samples that arrive together, the 10 ms standing for the
//! samples a burst may have lost. (Samples whose time does not advance at
//! all are refused by the driver before this; several in a row are the
//! supervisor's `ArmClockStalled`.) Both rates matter beyond this check: `q̇`
//! is the `K_f·q̇` of the feed-forward (eq 8) and the handle velocity `J·q̇`
//! (eq 23) of the home spring's damping.
//!
//! A valid-CRC sample can still carry an impossible value (a firmware bug,
//! an encoder glitch, a count overflow): `counts = 2³¹−1` decodes to
//! θ ≈ 294 125 rad, which is finite, so the NaN check lets it through. The
//! supervisor turns a failed check into `Fault` (car and motors zero), like
//! any other bad input; it clears when the readings are plausible again, and
//! driving resumes only through home.

use serde::Serialize;

use crate::params::Phantom15;

/// Which plausibility check a joint failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Implausible {
    /// The joint angle is outside the arm's range.
    OutOfRange,
    /// The joint moved (or reports a rate) faster than the arm can.
    TooFast,
    /// The joint moved further between two samples than the arm can in the
    /// time the gateway saw pass, whatever the firmware's clock says.
    Jumped,
}

impl std::fmt::Display for Implausible {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Implausible::OutOfRange => write!(f, "angle outside the arm's range"),
            Implausible::TooFast => write!(f, "faster than the arm can move"),
            Implausible::Jumped => write!(f, "moved further between two samples than the arm can"),
        }
    }
}

/// The ranges an arm reading must stay within.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmLimits {
    /// `[min, max]` of each joint angle, rad, in the controller's `q` (offsets applied).
    pub joint_limits_rad: [[f64; 2]; 3],
    /// Fastest plausible joint speed, rad/s.
    pub max_joint_speed: f64,
}

/// Margin added on each side of the PHANToM 1.5's mechanical ranges, rad (10°).
///
/// The zero offset comes from a homing pose that is repeatable only to a few
/// degrees, and the capstan cables stretch; a reading further out than this is
/// not a pose the arm can reach.
pub const RANGE_MARGIN: f64 = 10.0 * std::f64::consts::PI / 180.0;

/// Default fastest joint speed, rad/s: above the RE25 motors' own no-load
/// speed at 12 V through the capstans (513 rad/s ÷ 11.2 ≈ 46 rad/s), and
/// about three times a fast flick of the hand (≈ 3 m/s at 0.2 m).
pub const MAX_JOINT_SPEED: f64 = 50.0;

impl Default for ArmLimits {
    /// The PHANToM 1.5's joint ranges widened by [`RANGE_MARGIN`], and [`MAX_JOINT_SPEED`].
    fn default() -> Self {
        let p = Phantom15::cavusoglu();
        Self {
            joint_limits_rad: p
                .joint_limits
                .map(|[lo, hi]| [lo - RANGE_MARGIN, hi + RANGE_MARGIN]),
            max_joint_speed: MAX_JOINT_SPEED,
        }
    }
}

impl ArmLimits {
    /// Whether the limits are usable: finite, each range non-empty, a positive speed.
    pub fn is_valid(&self) -> bool {
        self.joint_limits_rad
            .iter()
            .all(|[lo, hi]| lo.is_finite() && hi.is_finite() && lo < hi)
            && self.max_joint_speed.is_finite()
            && self.max_joint_speed > 0.0
    }

    /// The first joint whose angle is outside its range.
    pub fn out_of_range(&self, q: &[f64; 3]) -> Option<u8> {
        (0..3u8).find(|&i| {
            let [lo, hi] = self.joint_limits_rad[usize::from(i)];
            !(lo..=hi).contains(&q[usize::from(i)])
        })
    }

    /// Check one finite reading: the first failing joint, range before speed before step.
    ///
    /// `step_rate` is the slowest speed that explains each joint's latest step
    /// by the gateway's clock (`ArmReading::step_rate`); zeros skip the test.
    pub fn check(
        &self,
        q: &[f64; 3],
        qd: &[f64; 3],
        step_rate: &[f64; 3],
    ) -> Option<(u8, Implausible)> {
        if let Some(i) = self.out_of_range(q) {
            return Some((i, Implausible::OutOfRange));
        }
        let over = |v: &[f64; 3], why| {
            (0..3u8)
                .find(|&i| v[usize::from(i)].abs() > self.max_joint_speed)
                .map(|i| (i, why))
        };
        over(qd, Implausible::TooFast).or_else(|| over(step_rate, Implausible::Jumped))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_ranges_are_the_phantoms_plus_the_margin() {
        let l = ArmLimits::default();
        assert!(l.is_valid());
        let deg = std::f64::consts::PI / 180.0;
        assert!((l.joint_limits_rad[2][1] - 224.0 * deg).abs() < 1e-12);
        assert!((l.joint_limits_rad[0][0] + 100.0 * deg).abs() < 1e-12);
        assert_eq!(l.out_of_range(&[0.0; 3]), None, "the home pose is inside");
        assert_eq!(l.out_of_range(&[0.0, 0.0, 294_125.0]), Some(2));
        assert_eq!(l.out_of_range(&[-1.8, 0.0, 0.0]), Some(0));
        let bad = ArmLimits {
            joint_limits_rad: [[1.0, -1.0]; 3],
            ..l
        };
        assert!(!bad.is_valid());
        assert!(
            !ArmLimits {
                max_joint_speed: 0.0,
                ..l
            }
            .is_valid()
        );
    }

    #[test]
    fn a_hand_speed_passes_and_a_faster_rate_or_a_wild_angle_fails() {
        let l = ArmLimits::default();
        assert_eq!(
            l.check(&[0.3, -0.5, 1.0], &[15.0, -15.0, 15.0], &[15.0; 3]),
            None
        );
        assert_eq!(
            l.check(&[0.0; 3], &[0.0, 0.0, -60.0], &[0.0; 3]),
            Some((2, Implausible::TooFast))
        );
        assert_eq!(
            l.check(&[0.0, 0.0, 294_125.0], &[0.0, 80.0, 0.0], &[0.0; 3]),
            Some((2, Implausible::OutOfRange)),
            "range is named first"
        );
        // Exactly at a limit is still a reachable pose.
        let [lo, hi] = l.joint_limits_rad[1];
        assert_eq!(
            l.check(&[0.0, lo, 0.0], &[0.0, 50.0, 0.0], &[0.0, 50.0, 0.0]),
            None
        );
        assert_eq!(
            l.check(&[0.0, hi + 1e-9, 0.0], &[0.0; 3], &[0.0; 3]),
            Some((1, Implausible::OutOfRange))
        );
    }

    #[test]
    fn a_step_no_arm_makes_is_a_jump_whatever_the_firmwares_rate_says() {
        let l = ArmLimits::default();
        // 1 rad in one sample stamped a second later: q̇ 1 rad/s, step rate 1 rad / 11 ms.
        assert_eq!(
            l.check(&[0.0, 0.0, 1.0], &[0.0, 0.0, 1.0], &[0.0, 0.0, 1.0 / 0.011]),
            Some((2, Implausible::Jumped))
        );
        // A honest clock sees it too, and names the speed first.
        assert_eq!(
            l.check(
                &[0.0, 0.0, 1.0],
                &[0.0, 0.0, 240.0],
                &[0.0, 0.0, 1.0 / 0.011]
            ),
            Some((2, Implausible::TooFast))
        );
        // A fast hand (15 rad/s) in bursts of samples stays far below.
        assert_eq!(l.check(&[0.0; 3], &[15.0; 3], &[0.015 / 0.010; 3]), None);
        assert_eq!(
            Implausible::Jumped.to_string(),
            "moved further between two samples than the arm can"
        );
    }
}
