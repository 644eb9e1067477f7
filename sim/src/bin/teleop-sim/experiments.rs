//! The paper's experiments (§III): driving by hand, and letting go.
//!
//! The let-go experiment (§III.C): the hand drives the `paper` script, lets
//! go at `release_at` while the car is moving and turning, and the run goes
//! on to `duration`. Measured from the release by `sim::letgo::ReleaseMetrics`
//! (the physics side, shared with the gateway's what-if):
//!
//! - `settle_time_s`: until the car's true speed drops below 0.01 m/s for
//!   good (it never rises above again before the end);
//! - `stop_distance_m`: the path length the car drives in that time;
//! - `converged`: the car has settled at least `settle_margin` seconds before
//!   the end and the handle is inside the home dead band at the end. When
//!   not converged, `settle_time_s` is `null` and `stop_distance_m` is the
//!   distance up to the end (a lower bound);
//! - `max_force_n`: the largest haptic force `|F|` (eq 17, after the clamp)
//!   commanded after the release.
//!
//! Gains not given are control-core's defaults (mapping α, β, limits, dead
//! band, rate limit, `K_f`, the 8.5 N force clamp). The acceleration gain
//! `A` is applied on the car's planar axes, `A = diag(A, A, 0)`: on a level
//! floor `a_z` carries only noise. The obstacle term is off (the paper's
//! let-go runs have no obstacles) and the scene is only the car's room. The
//! mapping signs default to eq 5 as printed ([`MappingSigns::PAPER`]).

use control_core::{Drive, Feedback, Gains, GripMode, Mapping, MappingSigns, Mode};
use serde::Serialize;

use sim::delay::LinkDelay;
use sim::human::{PaperScript, Script};
use sim::scene::Scene;
use sim::simulation::{Sample, SimConfig, SimError, Simulation};

use sim::letgo::{ReleaseMetrics, Released};

/// One let-go experiment.
#[derive(Clone, Debug)]
pub struct LetGo {
    /// Home spring K_p, N/m.
    pub kp: f64,
    /// Home damping K_d, N·s/m.
    pub kd: f64,
    /// Acceleration feedback A, N per m/s².
    pub accel: f64,
    /// Release detected by the grip sensor (pure PD homing, eq 21) instead of
    /// the handle counting as held (eq 15 goes on, eq 18).
    pub grip_sensor: bool,
    /// When the hand lets go, s.
    pub release_at: f64,
    /// Length of the run, s.
    pub duration: f64,
    /// Seed of the car's sensor noise.
    pub seed: u64,
    /// The world.
    pub scene: Scene,
    /// Speed gain β of the joint mapping, m/s per rad (eq 5).
    pub beta: f64,
    /// The mapping signs (spec §3); the hand drives forward and turns the
    /// same way under either.
    pub signs: MappingSigns,
    /// Cartesian force clamp, N.
    pub force_limit: f64,
    /// Model the motors' back-EMF.
    pub back_emf: bool,
    /// The car must have settled this long before the end to count as converged, s.
    pub settle_margin: f64,
    /// Latency of the vehicle link each way (telemetry and commands).
    pub link_delay: LinkDelay,
    /// Time-domain passivity on the car-derived forces (`mode.feedback.passivity`).
    pub passivity: bool,
}

impl Default for LetGo {
    /// The paper's Fig 8 B gains, released at 3 s, 20 s in all.
    fn default() -> Self {
        Self {
            kp: 15.0,
            kd: 0.5,
            accel: 20.0,
            grip_sensor: false,
            release_at: 3.0,
            duration: 20.0,
            seed: 1,
            scene: Scene::indoor(),
            beta: Gains::default().beta,
            // Eq 5 as printed, so the reproduction stays the paper's
            // whatever control-core's default becomes.
            signs: MappingSigns::PAPER,
            force_limit: control_core::Config::default().force_limit,
            back_emf: true,
            settle_margin: 1.0,
            link_delay: LinkDelay::default(),
            passivity: false,
        }
    }
}

/// What a let-go experiment measured.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LetGoResult {
    /// K_p used, N/m.
    pub kp: f64,
    /// K_d used, N·s/m.
    pub kd: f64,
    /// A used, N per m/s².
    pub accel: f64,
    /// Whether the grip sensor was used.
    pub grip_sensor: bool,
    /// β used, m/s per rad.
    pub beta: f64,
    /// Mapping signs used.
    pub signs: MappingSigns,
    /// Force clamp used, N.
    pub force_limit_n: f64,
    /// Release time, s.
    pub release_at_s: f64,
    /// What the run did from the release on (its fields inline in JSON).
    #[serde(flatten)]
    pub released: Released,
    /// Simulated seconds.
    pub duration_s: f64,
}

impl LetGo {
    /// The simulation this experiment runs.
    pub fn config(&self) -> SimConfig {
        let mut cfg = SimConfig {
            seed: self.seed,
            scene: self.scene.clone(),
            script: Script::Paper(PaperScript {
                release_at: self.release_at,
                ..PaperScript::default()
            }),
            gains: Gains {
                kp: self.kp,
                kd: self.kd,
                accel: [self.accel, self.accel, 0.0],
                beta: self.beta,
                ..Gains::default()
            },
            signs: self.signs,
            mode: Mode {
                mapping: Mapping::Joint,
                drive: Drive::Full,
                feedback: Feedback {
                    acceleration: self.accel > 0.0,
                    obstacle: false,
                    homing: true,
                    gravity: true,
                    passivity: self.passivity,
                    obstacle_law: Default::default(),
                },
                grip: if self.grip_sensor {
                    GripMode::Sensor
                } else {
                    GripMode::AlwaysHeld
                },
                // The paper's law, which has no speed governor.
                governor: false,
            },
            ..SimConfig::default()
        };
        cfg.arm.back_emf = self.back_emf;
        cfg.force_limit = self.force_limit;
        cfg.link_delay = self.link_delay;
        cfg
    }

    /// Run it, handing every sample to `each` (for plots).
    pub fn run_with(&self, mut each: impl FnMut(&Sample)) -> Result<LetGoResult, SimError> {
        let mut sim = Simulation::new(self.config())?;
        let mut m = ReleaseMetrics::new(self.release_at);
        sim.run(self.duration, |s| {
            m.observe(s);
            each(s);
        });
        Ok(LetGoResult {
            kp: self.kp,
            kd: self.kd,
            accel: self.accel,
            grip_sensor: self.grip_sensor,
            beta: self.beta,
            signs: self.signs,
            force_limit_n: self.force_limit,
            release_at_s: self.release_at,
            released: m.finish(self.settle_margin),
            duration_s: self.duration,
        })
    }

    /// Run it.
    pub fn run(&self) -> Result<LetGoResult, SimError> {
        self.run_with(|_| {})
    }
}

/// The obstacle experiment with the hand holding the throttle (Fig 7's
/// setup, K_p 15, K_d 5, A 20, D 60): the hand pushes the handle to a fixed
/// forward offset and keeps it there while the car drives down the
/// `obstacle` corridor toward its wall. Whether the obstacle spring (eq 12)
/// holds the car back depends on which way it pushes the command (the
/// mapping signs) and on whether 8.5 N can move the hand far enough.
#[derive(Clone, Debug)]
pub struct ObstacleApproach {
    /// Mapping signs; the push is `Δθ3 = signs.speed·push_rad` (forward).
    pub signs: MappingSigns,
    /// How far the hand holds the throttle joint from home, rad.
    pub push_rad: f64,
    /// Obstacle term on.
    pub obstacle: bool,
    /// How the obstacle term reads the distance (eq 12, or time to collision).
    pub obstacle_law: control_core::ObstacleLaw,
    /// The speed governor (not in the paper).
    pub governor: bool,
    /// Front-sonar warning distance, m.
    pub threshold_m: f64,
    /// Length of the run, s.
    pub duration: f64,
    /// Seed of the car's sensor noise.
    pub seed: u64,
}

impl Default for ObstacleApproach {
    /// Paper signs, a 0.1 rad push (about 0.27 m/s), the spring on from 1 m, 30 s.
    fn default() -> Self {
        Self {
            signs: MappingSigns::PAPER,
            push_rad: 0.1,
            obstacle: true,
            obstacle_law: control_core::ObstacleLaw::Distance,
            governor: false,
            threshold_m: 1.0,
            duration: 30.0,
            seed: 1,
        }
    }
}

/// What an [`ObstacleApproach`] measured.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ApproachResult {
    /// The farthest the car got down the corridor, m.
    pub max_x_m: f64,
    /// The shortest front-sonar reading, m.
    pub min_front_range_m: f64,
    /// Ticks the car spent pressed against a wall.
    pub collisions: u64,
    /// Largest car speed, m/s.
    pub max_speed_mps: f64,
    /// Car speed at the end, m/s.
    pub end_speed_mps: f64,
}

impl ObstacleApproach {
    /// The simulation this experiment runs.
    pub fn config(&self) -> SimConfig {
        let hand = sim::human::ExternalHand::default();
        // Finite by construction for any finite push; a NaN push is refused
        // by the hand and leaves it at home.
        hand.set([0.0, 0.0, self.signs.speed * self.push_rad], true);
        let mut gains = Gains {
            kp: 15.0,
            kd: 5.0,
            accel: [20.0, 20.0, 0.0],
            obstacle_k: 60.0,
            ..Gains::default()
        };
        gains.obstacle_threshold_m[0] = self.threshold_m;
        SimConfig {
            seed: self.seed,
            scene: Scene::obstacle(),
            script: Script::External(hand),
            gains,
            signs: self.signs,
            mode: Mode {
                mapping: Mapping::Joint,
                drive: Drive::Full,
                feedback: Feedback {
                    obstacle: self.obstacle,
                    // As published: the paper has no passivity controller.
                    passivity: false,
                    obstacle_law: self.obstacle_law,
                    ..Feedback::default()
                },
                grip: GripMode::Sensor,
                // Off by default: the paper's law has no speed governor.
                governor: self.governor,
            },
            ..SimConfig::default()
        }
    }

    /// Run it, handing every sample to `each` (for plots).
    pub fn run_with(&self, mut each: impl FnMut(&Sample)) -> Result<ApproachResult, SimError> {
        let mut sim = Simulation::new(self.config())?;
        let mut r = ApproachResult {
            max_x_m: f64::MIN,
            min_front_range_m: f64::MAX,
            collisions: 0,
            max_speed_mps: 0.0,
            end_speed_mps: 0.0,
        };
        sim.run(self.duration, |s| {
            r.max_x_m = r.max_x_m.max(s.car.pose[0]);
            if s.n_ranges > 0 {
                r.min_front_range_m = r.min_front_range_m.min(s.ranges[0]);
            }
            r.collisions = s.car.collisions;
            r.max_speed_mps = r.max_speed_mps.max(s.car.v.abs());
            r.end_speed_mps = s.car.v;
            each(s);
        });
        Ok(r)
    }

    /// Run it, keeping only the measurements (the figures use [`Self::run_with`]).
    #[cfg(test)]
    pub fn run(&self) -> Result<ApproachResult, SimError> {
        self.run_with(|_| {})
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn short(kp: f64, kd: f64, accel: f64, grip_sensor: bool) -> LetGoResult {
        LetGo {
            kp,
            kd,
            accel,
            grip_sensor,
            duration: 10.0,
            ..LetGo::default()
        }
        .run()
        .unwrap()
    }

    #[test]
    fn released_while_moving_and_turning() {
        let r = short(15.0, 5.0, 0.0, true);
        assert!(r.released.release_speed_mps > 0.3, "{r:?}");
        assert!(r.released.release_steer_rad.abs() > 0.1, "{r:?}");
    }

    #[test]
    fn grip_sensor_stops_within_the_esc_lag() {
        let r = short(15.0, 0.5, 20.0, true);
        assert!(r.released.converged, "{r:?}");
        // Zero is commanded at once: the car coasts down its speed lag,
        // v0·τ_v, a little less for the stop-speed cut.
        let coast = r.released.release_speed_mps * 0.25;
        assert!(r.released.stop_distance_m <= coast + 0.02, "{r:?}");
        assert!(r.released.stop_distance_m > 0.5 * coast, "{r:?}");
    }

    #[test]
    fn consistent_signs_the_obstacle_spring_holds_the_car_back_from_the_wall() {
        let run = |signs, obstacle| {
            ObstacleApproach {
                signs,
                obstacle,
                ..ObstacleApproach::default()
            }
            .run()
            .unwrap()
        };
        let on = run(MappingSigns::CONSISTENT_WITH_R, true);
        let off = run(MappingSigns::CONSISTENT_WITH_R, false);
        assert!(
            off.collisions > 0,
            "without the spring it reaches the wall: {off:?}"
        );
        assert_eq!(on.collisions, 0, "{on:?}");
        assert!(on.max_x_m < off.max_x_m - 0.3, "{on:?} vs {off:?}");
        assert!(on.min_front_range_m > 0.5, "{on:?}");
        // With eq 5 as printed the same spring speeds the car up instead.
        let on = run(MappingSigns::PAPER, true);
        let off = run(MappingSigns::PAPER, false);
        assert!(on.collisions > 0 && on.max_speed_mps > off.max_speed_mps + 0.05);
    }

    #[test]
    fn consistent_signs_let_go_with_acceleration_feedback_converges() {
        // Fig 11's gains: K_p 100, K_d 5, A 5.
        let run = |signs| {
            LetGo {
                kp: 100.0,
                kd: 5.0,
                accel: 5.0,
                signs,
                duration: 10.0,
                ..LetGo::default()
            }
            .run()
            .unwrap()
        };
        let r = run(MappingSigns::CONSISTENT_WITH_R);
        assert!(r.released.converged, "{r:?}");
        assert!(r.released.stop_distance_m < 1.0, "{r:?}");
        assert_eq!(r.signs, MappingSigns::CONSISTENT_WITH_R);
        // With eq 5 as printed it does not (the negative damping of §II.F).
        let r = run(MappingSigns::PAPER);
        assert!(!r.released.converged, "{r:?}");
    }

    #[test]
    fn pd_without_grip_sensor_converges() {
        let r = short(15.0, 5.0, 0.0, false);
        assert!(r.released.converged, "{r:?}");
        assert!(r.released.settle_time_s.unwrap() < 5.0);
    }

    /// Fig 7 held (consistent signs): eq 12, the time-to-collision law, and
    /// eq 12 with the governor, side by side; the table in
    /// `docs/paper-reproduction.md` is this test's output (`--nocapture`).
    #[test]
    fn fig7_hold_distance_ttc_and_governor() {
        use control_core::ObstacleLaw;
        println!(
            "| push (rad) | law | farthest x (m) | closest front range (m) | contact ticks | max v (m/s) |"
        );
        println!("|---|---|---|---|---|---|");
        for push in [0.1, 0.15, 0.25] {
            let run = |law, governor| {
                ObstacleApproach {
                    signs: MappingSigns::CONSISTENT_WITH_R,
                    push_rad: push,
                    obstacle_law: law,
                    governor,
                    ..ObstacleApproach::default()
                }
                .run()
                .unwrap()
            };
            let d = run(ObstacleLaw::Distance, false);
            let t = run(ObstacleLaw::Ttc, false);
            let g = run(ObstacleLaw::Distance, true);
            for (name, r) in [
                ("distance (eq 12)", d),
                ("ttc", t),
                ("distance + governor", g),
            ] {
                println!(
                    "| {push} | {name} | {:.2} | {:.2} | {} | {:.2} |",
                    r.max_x_m, r.min_front_range_m, r.collisions, r.max_speed_mps
                );
            }
            // The ttc spring acts earlier: the car gets no closer than with eq 12.
            assert!(t.max_x_m <= d.max_x_m + 1e-6, "push {push}: {t:?} vs {d:?}");
            // The governor keeps it off the wall whatever the push.
            assert_eq!(g.collisions, 0, "push {push}: {g:?}");
        }
    }
}
