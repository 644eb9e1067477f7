//! Letting go, measured: the physics side of the paper's let-go experiment
//! (§III.C), and trials that replay a given hand input and then let go.
//!
//! [`ReleaseMetrics`] watches a run's samples and measures from the release:
//!
//! - `settle_time_s`: until the car's true speed drops below [`STOP_SPEED`]
//!   for good (it never rises above again before the end);
//! - `stop_distance_m`: the path length the car drives in that time;
//! - `converged`: the car has settled at least `settle_margin` seconds before
//!   the end and the handle is inside the home dead band at the end. When
//!   not converged, `settle_time_s` is `null` and `stop_distance_m` is the
//!   distance up to the end (a lower bound);
//! - `max_force_n`: the largest haptic force `|F|` (eq 17, after the clamp)
//!   commanded after the release.
//!
//! A [`Trial`] is a hand input (offsets from home and grip over time, as a
//! gateway saw or recorded them) played through the simulator and the
//! control law with given gains, then a release: what the gateway's what-if
//! and `teleop-sim replay` run. The `teleop-sim` binary keeps the paper's
//! experiments and their figures.

use control_core::{Gains, MappingSigns, Mode, State};
use serde::Serialize;

use crate::human::{ExternalHand, Script};
use crate::scene::Scene;
use crate::simulation::{Sample, SimConfig, SimError, Simulation};

/// Speed under which the car counts as stopped, m/s.
pub const STOP_SPEED: f64 = 0.01;

/// What a run did from its release on.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Released {
    /// Car speed at the release, m/s.
    pub release_speed_mps: f64,
    /// Car steering angle at the release, rad.
    pub release_steer_rad: f64,
    /// Distance driven from the release until stopped for good, m.
    pub stop_distance_m: f64,
    /// Time from the release until stopped for good, s (`None` if never).
    pub settle_time_s: Option<f64>,
    /// Time from the release until the handle stays inside the dead band, s.
    pub handle_settle_time_s: Option<f64>,
    /// The car stopped and the handle is home.
    pub converged: bool,
    /// Largest haptic force after the release, N.
    pub max_force_n: f64,
    /// Largest car speed after the release, m/s (reverse included, as magnitude).
    pub max_speed_after_release_mps: f64,
    /// Times the car touched a wall (whole run).
    pub collisions: u64,
}

/// Running measurements of one run with a release at `release_at`.
#[derive(Clone, Debug)]
pub struct ReleaseMetrics {
    release_at: f64,
    released: bool,
    release_speed: f64,
    release_steer: f64,
    odometer_at_release: f64,
    last_moving: Option<(f64, f64)>,
    last_off_home: Option<f64>,
    max_force: f64,
    max_speed: f64,
    end: Option<End>,
}

/// What [`ReleaseMetrics::finish`] needs of the last sample (the whole
/// sample, copied every tick, cost the let-go runs more than this struct).
#[derive(Clone, Copy, Debug)]
struct End {
    t: f64,
    odometer: f64,
    at_home: bool,
    state: State,
    collisions: u64,
}

impl End {
    fn of(s: &Sample) -> Self {
        Self {
            t: s.t,
            odometer: s.car.odometer,
            at_home: s.at_home,
            state: s.state,
            collisions: s.car.collisions,
        }
    }
}

impl ReleaseMetrics {
    /// Nothing observed yet; the release is at `release_at`, s.
    pub fn new(release_at: f64) -> Self {
        Self {
            release_at,
            released: false,
            release_speed: 0.0,
            release_steer: 0.0,
            odometer_at_release: 0.0,
            last_moving: None,
            last_off_home: None,
            max_force: 0.0,
            max_speed: 0.0,
            end: None,
        }
    }

    /// One more sample.
    pub fn observe(&mut self, s: &Sample) {
        let t_end = s.t;
        if !self.released {
            if s.t + 1e-9 < self.release_at {
                self.end = Some(End::of(s));
                return;
            }
            self.released = true;
            self.release_speed = s.car.v;
            self.release_steer = s.car.steer;
            self.odometer_at_release = s.car.odometer;
        }
        if s.car.v.abs() >= STOP_SPEED {
            self.last_moving = Some((t_end, s.car.odometer));
        }
        if !s.at_home {
            self.last_off_home = Some(t_end);
        }
        self.max_force = self.max_force.max(norm(s.forces.total));
        self.max_speed = self.max_speed.max(s.car.v.abs());
        self.end = Some(End::of(s));
    }

    /// The figures, the car counting as settled only `settle_margin` s before the end.
    pub fn finish(&self, settle_margin: f64) -> Released {
        let end = self.end;
        let t_end = end.map_or(0.0, |s| s.t);
        let odo_end = end.map_or(0.0, |s| s.odometer);
        let r = self.release_at;
        let (settle, stop_odo) = match self.last_moving {
            None => (Some(0.0), self.odometer_at_release),
            Some((t, odo)) if t_end - t >= settle_margin => (Some(t - r), odo),
            Some(_) => (None, odo_end),
        };
        let handle = match self.last_off_home {
            None => Some(0.0),
            Some(t) if t < t_end => Some(t - r),
            Some(_) => None,
        };
        let handle_home = end.is_some_and(|s| s.at_home);
        let stopped_state = end.is_some_and(|s| s.state != State::Fault);
        Released {
            release_speed_mps: self.release_speed,
            release_steer_rad: self.release_steer,
            stop_distance_m: stop_odo - self.odometer_at_release,
            settle_time_s: settle.map(|t| t.max(0.0)),
            handle_settle_time_s: handle.map(|t| t.max(0.0)),
            converged: settle.is_some() && handle_home && stopped_state && self.released,
            max_force_n: self.max_force,
            max_speed_after_release_mps: self.max_speed,
            collisions: end.map_or(0, |s| s.collisions),
        }
    }
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// The hand at one instant: joint offsets from home and the grip.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct HandInput {
    /// Time, s (from the start of the input).
    pub t: f64,
    /// Joint offsets from home, rad.
    pub offset: [f64; 3],
    /// The hand grips.
    pub grip: bool,
}

/// Arming before the input: the hand grips at home this long, s (the supervisor arms there).
pub const ARM_S: f64 = 0.2;
/// Then moves to the input's first offset over this long, s.
pub const APPROACH_S: f64 = 0.3;

/// How often [`Trial::run_unless`] asks whether to stop, in steps: 100 ms
/// of simulated time at 1 kHz, well under a millisecond of CPU.
pub const STOP_CHECK_STEPS: u64 = 100;

/// A hand input played through the simulator with given gains, then a release.
#[derive(Clone, Debug)]
pub struct Trial {
    /// Gains of the controller.
    pub gains: Gains,
    /// Mode of the controller (the drive is forced to `full` if disabled).
    pub mode: Mode,
    /// Mapping signs.
    pub signs: MappingSigns,
    /// Force clamp, N.
    pub force_limit: f64,
    /// The world, the car starting at its `start` pose.
    pub scene: Scene,
    /// Seed of the car's sensor noise.
    pub seed: u64,
    /// The input, by time (at least one sample); held between samples.
    pub input: Vec<HandInput>,
    /// How long to run after the input ends and the hand lets go, s.
    pub after_s: f64,
    /// The car must have settled this long before the end to count as converged, s.
    pub settle_margin: f64,
    /// A range under this counts as "near an obstacle", m.
    pub near_m: f64,
}

/// One release of the handle: where it happened and how far the car went after it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ReleaseStop {
    /// Simulated time of the release, s (from the start of the input).
    pub at_s: f64,
    /// Car speed then, m/s.
    pub speed_mps: f64,
    /// Distance driven from the release until the car first stopped (or the hand gripped again), m.
    pub distance_m: f64,
    /// The car stopped before the hand gripped again or the run ended.
    pub stopped: bool,
}

/// What a [`Trial`] measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Outcome {
    /// From the final release on.
    #[serde(flatten)]
    pub released: Released,
    /// Every release, those in the input and the final one, in order.
    pub stops: Vec<ReleaseStop>,
    /// Largest haptic force over the whole input and after it, N.
    pub peak_force_n: f64,
    /// Time any range sensor read under `near_m`, s (whole run).
    pub near_obstacle_s: f64,
    /// Times the hand let go during the input (grip held → released).
    pub releases_in_input: u32,
    /// Simulated seconds.
    pub simulated_s: f64,
}

impl Trial {
    /// The hand's target at input time `t` (sample and hold).
    fn target_at(&self, i: &mut usize, t: f64) -> HandInput {
        while *i + 1 < self.input.len() && self.input[*i + 1].t <= t {
            *i += 1;
        }
        self.input[*i]
    }

    /// Run it: arm at home ([`ARM_S`]), move to the first offset
    /// ([`APPROACH_S`]), play the input, let go, run `after_s` more.
    pub fn run(&self) -> Result<Outcome, SimError> {
        self.run_unless(|| false)
    }

    /// [`run`](Self::run), asking `stop` before the first step and every
    /// [`STOP_CHECK_STEPS`] steps after it: once it says true, the run ends
    /// with [`SimError::Stopped`] (a prediction nobody waits for any more).
    pub fn run_unless(&self, mut stop: impl FnMut() -> bool) -> Result<Outcome, SimError> {
        let first = *self.input.first().ok_or(SimError::NoInput)?;
        let t0 = first.t;
        let hand = ExternalHand::default();
        let mut mode = self.mode;
        if mode.drive == control_core::Drive::Disabled {
            mode.drive = control_core::Drive::Full;
        }
        let mut cfg = SimConfig {
            seed: self.seed,
            scene: self.scene.clone(),
            script: Script::External(hand.clone()),
            gains: self.gains,
            mode,
            signs: self.signs,
            force_limit: self.force_limit,
            ..SimConfig::default()
        };
        // The live car's sensors were calibrated long ago.
        cfg.imu_calibration_s = 0.5;
        let mut sim = Simulation::new(cfg)?;
        let lead = ARM_S + APPROACH_S;
        let span = self.input.last().map_or(0.0, |l| l.t) - t0;
        let release_at = lead + span;
        let end = release_at + self.after_s;
        let mut metrics = ReleaseMetrics::new(release_at);
        let (mut peak, mut near_ticks, mut releases) = (0.0f64, 0u64, 0u32);
        let mut i = 0;
        let mut prev_grip = None;
        let mut stops: Vec<ReleaseStop> = Vec::new();
        // The release being followed: its index in `stops` and the odometer then.
        let mut open: Option<(usize, f64)> = None;
        let mut last_grip = true;
        let n = (end / sim.dt()).round().max(0.0) as u64;
        for step in 0..n {
            if step % STOP_CHECK_STEPS == 0 && stop() {
                return Err(SimError::Stopped);
            }
            let t = sim.time();
            let (offset, grip) = if t < ARM_S {
                ([0.0; 3], true)
            } else if t < lead {
                let a = (t - ARM_S) / APPROACH_S;
                (first.offset.map(|o| o * a), true)
            } else if t < release_at {
                let h = self.target_at(&mut i, t - lead + t0);
                if prev_grip == Some(true) && !h.grip {
                    releases += 1;
                }
                prev_grip = Some(h.grip);
                (h.offset, h.grip)
            } else {
                ([0.0; 3], false)
            };
            let released_now = last_grip && !grip && t >= lead;
            hand.set(offset, grip);
            let s = sim.step();
            if released_now {
                open = Some((stops.len(), s.car.odometer));
                stops.push(ReleaseStop {
                    at_s: (t - lead).max(0.0),
                    speed_mps: s.car.v,
                    distance_m: 0.0,
                    stopped: false,
                });
            } else if let Some((k, odo)) = open {
                let stop = &mut stops[k];
                stop.distance_m = s.car.odometer - odo;
                if grip && t < release_at {
                    open = None;
                } else if s.car.v.abs() < STOP_SPEED {
                    stop.stopped = true;
                    open = None;
                }
            }
            last_grip = grip;
            metrics.observe(&s);
            peak = peak.max(norm(s.forces.total));
            if s.ranges[..s.n_ranges].iter().any(|r| *r < self.near_m) {
                near_ticks += 1;
            }
        }
        Ok(Outcome {
            released: metrics.finish(self.settle_margin),
            stops,
            peak_force_n: peak,
            near_obstacle_s: near_ticks as f64 * sim.dt(),
            releases_in_input: releases,
            simulated_s: sim.time(),
        })
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn trial(gains: Gains, push: f64) -> Trial {
        let signs = control_core::Config::default().signs;
        Trial {
            gains,
            mode: Mode::default(),
            signs,
            force_limit: control_core::Config::default().force_limit,
            scene: Scene::indoor(),
            seed: 1,
            input: vec![
                HandInput {
                    t: 0.0,
                    offset: [0.0, 0.0, signs.speed * push],
                    grip: true,
                },
                HandInput {
                    t: 1.5,
                    offset: [0.0, 0.0, signs.speed * push],
                    grip: true,
                },
            ],
            after_s: 8.0,
            settle_margin: 1.0,
            near_m: 0.5,
        }
    }

    #[test]
    fn a_held_push_drives_then_the_release_stops_the_car() {
        let o = trial(Gains::default(), 0.1).run().unwrap();
        assert!(o.released.release_speed_mps > 0.1, "{o:?}");
        assert!(o.released.converged, "{o:?}");
        assert!(o.released.stop_distance_m > 0.0);
        assert!(o.peak_force_n > 0.0);
        assert_eq!(o.releases_in_input, 0);
    }

    #[test]
    fn the_same_trial_gives_the_same_outcome() {
        let t = trial(Gains::default(), 0.1);
        assert_eq!(t.run().unwrap(), t.run().unwrap());
    }

    #[test]
    fn a_softer_home_spring_changes_the_prediction() {
        let stiff = trial(Gains::default(), 0.1).run().unwrap();
        let soft = trial(
            Gains {
                kp: 2.0,
                kd: 0.0,
                ..Gains::default()
            },
            0.1,
        )
        .run()
        .unwrap();
        assert_ne!(stiff.released, soft.released);
    }

    #[test]
    fn a_trial_asked_to_stop_stops_within_a_check() {
        let t = trial(Gains::default(), 0.1);
        assert!(matches!(t.run_unless(|| true), Err(SimError::Stopped)));
        // Asked every STOP_CHECK_STEPS steps, from the first: the third
        // question comes after 2 × STOP_CHECK_STEPS steps and stops it.
        let mut asked = 0;
        let r = t.run_unless(|| {
            asked += 1;
            asked == 3
        });
        assert!(matches!(r, Err(SimError::Stopped)), "{r:?}");
        assert_eq!(asked, 3);
        // Never asked to stop: the same outcome as `run`.
        assert_eq!(t.run_unless(|| false).unwrap(), t.run().unwrap());
    }
}
