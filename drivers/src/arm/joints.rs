//! From raw samples to what the control law reads: joint angles, rates and grip.
//!
//! ```text
//!  q_i  = offset_i + counts_i · 2π / (counts_per_rev_i · gear_i)
//!  q̇_i  = low-pass( (q_i[k] − q_i[k−1]) / (t[k] − t[k−1]) )   t from the firmware clock;
//!         a t that does not advance gives no rate (the session refuses such samples)
//!  grip = raw ≥ held_above → held, raw ≤ released_below → released, else unchanged;
//!         None when the firmware reports the sensor absent (or a raw value > 1023)
//! ```
//!
//! Rates use the firmware's timestamps, not the gateway's receive times, so
//! USB and scheduling jitter do not show up as velocity noise. A negative
//! `gear` flips a joint's direction.

use super::{STATUS_GRIP_ABSENT, Sample};
use control_core::params::Phantom15;
use std::f64::consts::TAU;

/// Largest raw value a 10-bit ADC can report.
pub const GRIP_RAW_MAX: u16 = 1023;

/// How counts become joint angles, and grip raw becomes held/released.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointConfig {
    /// Joint angle at zero counts, rad (set by the homing/calibration pose).
    pub offset: [f64; 3],
    /// Encoder counts per motor revolution, after ×4 quadrature.
    pub counts_per_rev: [f64; 3],
    /// Joint/motor ratio of each capstan drive (negative flips direction).
    pub gear: [f64; 3],
    /// Cut-off of the first-order low-pass on the rates, Hz.
    pub rate_cutoff_hz: f64,
    /// A gap in firmware time longer than this restarts the rate filter, s.
    pub max_gap: f64,
    /// Raw value at or above which the handle counts as held.
    pub grip_held_above: u16,
    /// Raw value at or below which the handle counts as released.
    pub grip_released_below: u16,
}

impl Default for JointConfig {
    /// The PHANToM 1.5 drive of `control_core::params`, zero offsets, 50 Hz rate filter.
    fn default() -> Self {
        let p = Phantom15::cavusoglu();
        Self {
            offset: [0.0; 3],
            counts_per_rev: [f64::from(p.counts_per_rev); 3],
            gear: p.gear,
            rate_cutoff_hz: 50.0,
            max_gap: 0.05,
            grip_held_above: 600,
            grip_released_below: 400,
        }
    }
}

/// Joint state decoded from one sample.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointState {
    /// Joint angles `q`, rad.
    pub q: [f64; 3],
    /// Joint rates `q̇`, rad/s (filtered).
    pub qd: [f64; 3],
    /// Held, released, or `None` when the sensor is absent.
    pub grip: Option<bool>,
    /// Firmware time, s, unwrapped since the decoder's first sample.
    pub time: f64,
}

/// Stateful decoder of successive samples (rates and grip hysteresis need history).
#[derive(Clone, Debug)]
pub struct JointDecoder {
    config: JointConfig,
    last: Option<(u32, [f64; 3])>,
    time: f64,
    qd: [f64; 3],
    held: bool,
}

impl JointDecoder {
    /// A decoder with no history.
    pub fn new(config: JointConfig) -> Self {
        Self {
            config,
            last: None,
            time: 0.0,
            qd: [0.0; 3],
            held: false,
        }
    }

    /// The configuration in use.
    pub fn config(&self) -> &JointConfig {
        &self.config
    }

    /// Joint angles for these counts (no history involved).
    pub fn angles(&self, counts: [i32; 3]) -> [f64; 3] {
        let c = &self.config;
        std::array::from_fn(|i| {
            c.offset[i] + f64::from(counts[i]) * TAU / (c.counts_per_rev[i] * c.gear[i])
        })
    }

    /// Forget the history (after a reconnect: the next sample restarts the rates).
    pub fn reset(&mut self) {
        self.last = None;
        self.qd = [0.0; 3];
    }

    /// Decode the next sample.
    ///
    /// A sample whose time does not advance past the previous one's (the
    /// same `time_us`, or an earlier one) gives no rate: the old rate and the
    /// old reference are kept. [`super::session::ArmSession`] refuses such
    /// samples before they get here; this keeps other callers safe too.
    pub fn update(&mut self, s: &Sample) -> JointState {
        let q = self.angles(s.counts);
        let mut advanced = self.last.is_none();
        match self.last {
            None => self.qd = [0.0; 3],
            Some((t_prev, q_prev)) => {
                // Wrapping difference: the µs clock wraps every ~71 min; more
                // than half the u32 range ahead is a time that went back.
                let ahead = s.time_us.wrapping_sub(t_prev);
                if ahead != 0 && ahead < 1 << 31 {
                    advanced = true;
                    let dt = f64::from(ahead) * 1e-6;
                    self.time += dt;
                    let raw: [f64; 3] = std::array::from_fn(|i| (q[i] - q_prev[i]) / dt);
                    if dt > self.config.max_gap {
                        // After a long gap the old estimate says nothing; start over.
                        self.qd = raw;
                    } else {
                        let tau = 1.0 / (TAU * self.config.rate_cutoff_hz);
                        let a = dt / (tau + dt);
                        for (qd, r) in self.qd.iter_mut().zip(raw) {
                            *qd += a * (r - *qd);
                        }
                    }
                }
            }
        }
        if advanced {
            self.last = Some((s.time_us, q));
        }
        JointState {
            q,
            qd: self.qd,
            grip: self.grip(s),
            time: self.time,
        }
    }

    fn grip(&mut self, s: &Sample) -> Option<bool> {
        if s.status & STATUS_GRIP_ABSENT != 0 || s.grip > GRIP_RAW_MAX {
            return None;
        }
        if s.grip >= self.config.grip_held_above {
            self.held = true;
        } else if s.grip <= self.config.grip_released_below {
            self.held = false;
        }
        Some(self.held)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(time_us: u32, counts: [i32; 3], grip: u16, status: u16) -> Sample {
        Sample {
            seq: 0,
            time_us,
            counts,
            grip,
            status,
            cmd_seq: 0,
        }
    }

    #[test]
    fn angles_follow_gear_and_offset() {
        let cfg = JointConfig {
            offset: [0.1, 0.0, -0.2],
            ..JointConfig::default()
        };
        let d = JointDecoder::new(cfg);
        // One motor revolution of joint 0 is 1/13.3 of a joint revolution.
        let q = d.angles([4096, 0, -4096 * 112 / 10]);
        assert!((q[0] - (0.1 + TAU / 13.3)).abs() < 1e-12);
        assert_eq!(q[1], 0.0);
        // 4096 × 11.2 is not a whole number of counts: within one count of a turn.
        assert!((q[2] - (-0.2 - TAU)).abs() < 2.0 * TAU / (4096.0 * 11.2));
    }

    #[test]
    fn rate_converges_to_constant_speed_and_survives_clock_wrap() {
        let mut d = JointDecoder::new(JointConfig::default());
        // 10 counts per ms on joint 1, starting just before the u32 µs wrap.
        let t0 = u32::MAX - 50_000;
        let mut st = JointState::default();
        for k in 0..200u32 {
            let t = t0.wrapping_add(k * 1000);
            st = d.update(&sample(t, [0, (k * 10) as i32, 0], 0, 0));
        }
        let expect = 10.0 * 1000.0 * TAU / (4096.0 * 11.2);
        assert!((st.qd[1] - expect).abs() < 1e-6 * expect.abs().max(1.0));
        assert_eq!(st.qd[0], 0.0);
        assert!((st.time - 0.199).abs() < 1e-9);
    }

    #[test]
    fn duplicate_timestamp_does_not_blow_up() {
        let mut d = JointDecoder::new(JointConfig::default());
        d.update(&sample(1000, [0; 3], 0, 0));
        let s = d.update(&sample(1000, [5, 5, 5], 0, 0));
        assert!(s.qd.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn a_time_that_does_not_advance_gives_no_rate_and_keeps_the_reference() {
        let mut d = JointDecoder::new(JointConfig::default());
        d.update(&sample(10_000, [0; 3], 0, 0));
        let before = d.update(&sample(11_000, [0, 0, 10], 0, 0));
        // The same time, then one 5 ms earlier: the rate stays, time does not move.
        for t in [11_000, 6_000] {
            let s = d.update(&sample(t, [0, 0, 5000], 0, 0));
            assert_eq!((s.qd, s.time), (before.qd, before.time), "{t}");
        }
        // The next honest sample is measured from the last one that advanced.
        let s = d.update(&sample(12_000, [0, 0, 20], 0, 0));
        assert!((s.time - 0.002).abs() < 1e-12);
        assert!(s.qd[2] > before.qd[2] && s.qd[2] < 10.0, "{s:?}");
    }

    #[test]
    fn grip_hysteresis_and_absence() {
        let mut d = JointDecoder::new(JointConfig::default());
        let g = |d: &mut JointDecoder, raw, st| d.update(&sample(0, [0; 3], raw, st)).grip;
        assert_eq!(g(&mut d, 500, 0), Some(false));
        assert_eq!(g(&mut d, 650, 0), Some(true));
        assert_eq!(g(&mut d, 500, 0), Some(true)); // inside the band: unchanged
        assert_eq!(g(&mut d, 390, 0), Some(false));
        assert_eq!(g(&mut d, 900, STATUS_GRIP_ABSENT), None);
        assert_eq!(g(&mut d, 2000, 0), None); // impossible for a 10-bit ADC
    }
}
