//! An RC transmitter's throttle: the paper's own hardware run (§IV) steered
//! with the arm while a person drove the speed with a hobby transmitter.

/// A scripted trapezoid of speed: zero until `start_s`, up to `speed_mps`
/// over `ramp_s`, held, and back to zero over `ramp_s` ending at `stop_s`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RcThrottle {
    /// Cruise speed, m/s.
    pub speed_mps: f64,
    /// When the thumb starts pushing, s.
    pub start_s: f64,
    /// When the speed is back at zero, s.
    pub stop_s: f64,
    /// Length of each ramp, s.
    pub ramp_s: f64,
}

impl Default for RcThrottle {
    /// 0.5 m/s from 0.5 s to 9.5 s, 1 s ramps.
    fn default() -> Self {
        Self {
            speed_mps: 0.5,
            start_s: 0.5,
            stop_s: 9.5,
            ramp_s: 1.0,
        }
    }
}

impl RcThrottle {
    /// The speed the transmitter commands at `t`, m/s (0 for a NaN `t`).
    pub fn at(&self, t: f64) -> f64 {
        let ramp = self.ramp_s.max(1e-9);
        let up = (t - self.start_s) / ramp;
        let down = (self.stop_s - t) / ramp;
        let k = up.min(down).clamp(0.0, 1.0);
        if k.is_finite() {
            k * self.speed_mps
        } else {
            0.0
        }
    }

    /// Every field finite, the ramps non-negative, the stop after the start.
    pub fn is_valid(&self) -> bool {
        [self.speed_mps, self.start_s, self.stop_s, self.ramp_s]
            .iter()
            .all(|v| v.is_finite())
            && self.ramp_s >= 0.0
            && self.stop_s >= self.start_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trapezoid() {
        let rc = RcThrottle::default();
        assert_eq!(rc.at(0.0), 0.0);
        assert!((rc.at(1.0) - 0.25).abs() < 1e-12);
        assert_eq!(rc.at(5.0), 0.5);
        assert!((rc.at(9.0) - 0.25).abs() < 1e-12);
        assert_eq!(rc.at(10.0), 0.0);
        assert_eq!(rc.at(f64::NAN), 0.0);
        assert!(rc.is_valid());
        let bad = RcThrottle { stop_s: 0.0, ..rc };
        assert!(!bad.is_valid());
    }
}
