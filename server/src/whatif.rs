//! What-if: predict what candidate gains would do before they are applied
//! (`POST /api/whatif`, `docs/whatif.md`).
//!
//! From the live state (the handle's offset from home, the grip, the car's
//! pose and the obstacles), each prediction plays a hand input through the
//! simulator and the control law (`sim::letgo::Trial`) with the candidate
//! gains and with the current ones, and lets go: once with the handle held
//! where it is now ("let go now"), once with the operator's actual input of
//! the last 10 s, sampled here at the telemetry rate. Nothing live changes.
//! Predictions run on a thread of their own at nice 10, one at a time,
//! never on the loop.
//!
//! The world: in `--sim` the scene with the car at its true pose; on
//! hardware, a wall across each range sensor's axis at the distance it last
//! read (nothing where it read its maximum). A build without the `sim`
//! feature has no simulator: the endpoint answers 501.

use std::collections::VecDeque;
use std::sync::Mutex;

use control_core::{Gains, Mode};
use serde::Serialize;

use crate::control::Snapshot;

/// How much of the operator's input is kept, s.
pub const HISTORY_S: f64 = 10.0;
/// Samples kept (at most 100 Hz over [`HISTORY_S`]).
const HISTORY_CAP: usize = 1000;

/// The hand at one instant, as the gateway saw it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Seen {
    /// Loop time, s.
    pub t: f64,
    /// Joint offsets from home, rad.
    pub offset: [f64; 3],
    /// Gripped.
    pub grip: bool,
}

/// The state a prediction starts from.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Live {
    /// Handle offset from home, rad.
    pub offset: [f64; 3],
    /// Gripped.
    pub grip: bool,
    /// Commanded speed, m/s.
    pub speed_mps: f64,
    /// Commanded steering, rad.
    pub steer_rad: f64,
    /// The nearest obstacle any sensor sees, m (`None`: none in range).
    pub nearest_obstacle_m: Option<f64>,
    /// Ranges of the configured sensors, m, with their bearings, rad, and maximum ranges, m.
    #[serde(skip)]
    pub ranges: Vec<(f64, f64, f64)>,
    /// The car's pose in the scene (`--sim`), `[x, y, θ]`.
    #[serde(skip)]
    pub pose: Option<[f64; 3]>,
}

/// The what-if's state shared by the handlers and the telemetry task.
#[derive(Debug)]
pub struct WhatIf {
    history: Mutex<VecDeque<Seen>>,
    /// One prediction at a time: they share two cores with the loop.
    pub permit: tokio::sync::Semaphore,
    /// Force clamp of the arm, N.
    pub force_limit: f64,
}

impl WhatIf {
    /// Empty history.
    pub fn new(force_limit: f64) -> Self {
        Self {
            history: Mutex::new(VecDeque::with_capacity(HISTORY_CAP)),
            permit: tokio::sync::Semaphore::new(1),
            force_limit,
        }
    }

    /// Note the hand in `snap` (called at the telemetry rate).
    pub fn observe(&self, snap: &Snapshot, q_home: [f64; 3]) {
        let seen = Seen {
            t: snap.t,
            offset: std::array::from_fn(|i| snap.inputs.q[i] - q_home[i]),
            grip: snap.inputs.grip == Some(true),
        };
        let mut h = self.history.lock().unwrap_or_else(|p| p.into_inner());
        if h.back().is_some_and(|b| seen.t - b.t < 0.01) {
            return;
        }
        while h.len() >= HISTORY_CAP || h.front().is_some_and(|f| seen.t - f.t > HISTORY_S) {
            h.pop_front();
        }
        h.push_back(seen);
    }

    /// The last [`HISTORY_S`] of input, oldest first.
    pub fn history(&self) -> Vec<Seen> {
        let h = self.history.lock().unwrap_or_else(|p| p.into_inner());
        h.iter().copied().collect()
    }
}

/// The live state from a snapshot.
pub fn live(
    snap: &Snapshot,
    q_home: [f64; 3],
    sensors: &[crate::config::SensorConfig],
    pose: Option<[f64; 3]>,
) -> Live {
    let ranges: Vec<(f64, f64, f64)> = sensors
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let r = snap.inputs.ranges.get(i).copied().unwrap_or(f64::INFINITY);
            (s.bearing, r, s.max_range)
        })
        .collect();
    let nearest = ranges
        .iter()
        .filter(|(_, r, max)| r.is_finite() && r < max)
        .map(|(_, r, _)| *r)
        .fold(None, |m: Option<f64>, r| Some(m.map_or(r, |m| m.min(r))));
    Live {
        offset: std::array::from_fn(|i| snap.inputs.q[i] - q_home[i]),
        grip: snap.inputs.grip == Some(true),
        speed_mps: snap.out.command.v,
        steer_rad: snap.out.command.steer,
        nearest_obstacle_m: nearest,
        ranges,
        pose,
    }
}

/// The figures of one prediction.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Figures {
    /// Distance the car drives after the release until it stops for good, m.
    pub stop_distance_m: f64,
    /// Time until it stops for good, s (`null` if it never does).
    pub settle_time_s: Option<f64>,
    /// The car stopped and the handle came home.
    pub converged: bool,
    /// Largest haptic force after the release, N.
    pub max_force_n: f64,
    /// The simulated car's speed at the release, m/s.
    pub release_speed_mps: f64,
    /// Largest haptic force over the whole input and after, N.
    pub peak_force_n: f64,
    /// Time any sensor read under 0.5 m, s.
    pub near_obstacle_s: f64,
    /// Times the car touched a wall.
    pub collisions: u64,
}

/// What a prediction needs.
#[derive(Clone, Debug)]
pub struct Request {
    /// The candidate gains (merged and validated).
    pub candidate: Gains,
    /// The gains in force.
    pub current: Gains,
    /// The mode in force.
    pub mode: Mode,
    /// Mapping signs.
    pub signs: control_core::MappingSigns,
    /// Force clamp, N.
    pub force_limit: f64,
    /// Where it starts.
    pub live: Live,
    /// The operator's last input.
    pub history: Vec<Seen>,
    /// The simulated world (`--sim`), as `GET /api/scene` serves it.
    pub scene: Option<serde_json::Value>,
}

/// A prediction that could not be made.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// This gateway was built without the simulator.
    NoSimulator,
    /// The simulator refused the set-up (the message says why).
    Sim(String),
}

/// Run [`predict`] on a thread of its own at a lower priority (nice 10), so
/// that on a busy machine the scheduler prefers the loop and the drivers;
/// `None` if the thread could not start or died.
pub async fn run_in_background(req: Request) -> Option<Result<serde_json::Value, Refusal>> {
    let (tx, rx) = tokio::sync::oneshot::channel();
    std::thread::Builder::new()
        .name("whatif".into())
        .spawn(move || {
            #[cfg(target_os = "linux")]
            // SAFETY: setpriority on this thread's own id changes only its niceness.
            unsafe {
                let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
                libc::setpriority(libc::PRIO_PROCESS, tid, 10);
            }
            let _ = tx.send(predict(&req));
        })
        .ok()?;
    rx.await.ok()
}

#[cfg(not(feature = "sim"))]
/// Without the simulator there is nothing to predict with.
pub fn predict(_: &Request) -> Result<serde_json::Value, Refusal> {
    Err(Refusal::NoSimulator)
}

#[cfg(feature = "sim")]
/// Run the four trials (candidate and current, let go now and last 10 s); the answer's JSON.
pub fn predict(req: &Request) -> Result<serde_json::Value, Refusal> {
    use sim::letgo::{HandInput, Trial};
    use sim::scene::Scene;

    let started = std::time::Instant::now();
    let scene = match &req.scene {
        Some(v) => {
            let mut s =
                Scene::from_json(&v.to_string()).map_err(|e| Refusal::Sim(e.to_string()))?;
            if let Some(p) = req.live.pose {
                s.start = p;
            }
            s
        }
        None => walls_seen(&req.live),
    };
    // Hold the handle where it is now long enough for the car to come up to speed.
    let now = vec![
        HandInput {
            t: 0.0,
            offset: req.live.offset,
            grip: true,
        },
        HandInput {
            t: 1.5,
            offset: req.live.offset,
            grip: true,
        },
    ];
    let past: Vec<HandInput> = match req.history.first() {
        Some(first) => req
            .history
            .iter()
            .map(|s| HandInput {
                t: s.t - first.t,
                offset: s.offset,
                grip: s.grip,
            })
            .collect(),
        None => now.clone(),
    };
    let trial = |gains: Gains, input: &[HandInput]| -> Result<Figures, Refusal> {
        let o = Trial {
            gains,
            mode: req.mode,
            signs: req.signs,
            force_limit: req.force_limit,
            scene: scene.clone(),
            seed: 1,
            input: input.to_vec(),
            after_s: 10.0,
            settle_margin: 1.0,
            near_m: 0.5,
        }
        .run()
        .map_err(|e| Refusal::Sim(e.to_string()))?;
        let r = o.released;
        Ok(Figures {
            stop_distance_m: r.stop_distance_m,
            settle_time_s: r.settle_time_s,
            converged: r.converged,
            max_force_n: r.max_force_n,
            release_speed_mps: r.release_speed_mps,
            peak_force_n: o.peak_force_n,
            near_obstacle_s: o.near_obstacle_s,
            collisions: r.collisions,
        })
    };
    let cand_now = trial(req.candidate, &now)?;
    let cur_now = trial(req.current, &now)?;
    let cand_past = trial(req.candidate, &past)?;
    let cur_past = trial(req.current, &past)?;
    let mut v = serde_json::to_value(cand_now).unwrap_or_default();
    if let Some(obj) = v.as_object_mut() {
        obj.insert("current".into(), serde_json::json!(cur_now));
        obj.insert(
            "last_10s".into(),
            serde_json::json!({
                "input_s": past.last().map_or(0.0, |l| l.t),
                "candidate": cand_past,
                "current": cur_past,
            }),
        );
        obj.insert("live".into(), serde_json::json!(req.live));
        obj.insert(
            "world".into(),
            serde_json::json!(if req.scene.is_some() {
                "scene"
            } else {
                "ranges"
            }),
        );
        obj.insert(
            "elapsed_ms".into(),
            serde_json::json!(started.elapsed().as_secs_f64() * 1e3),
        );
    }
    Ok(v)
}

/// On hardware: a 1 m wall across each sensor's axis at the range it last read.
#[cfg(feature = "sim")]
fn walls_seen(live: &Live) -> sim::scene::Scene {
    let walls = live
        .ranges
        .iter()
        .filter(|(_, r, max)| r.is_finite() && *r < *max)
        .map(|(bearing, r, _)| {
            let (c, s) = (bearing.cos(), bearing.sin());
            let (x, y) = (r * c, r * s);
            // Perpendicular to the axis, half a metre each side.
            [x - 0.5 * s, y + 0.5 * c, x + 0.5 * s, y - 0.5 * c]
        })
        .collect();
    sim::scene::Scene {
        name: "ranges last seen".into(),
        start: [0.0; 3],
        walls,
        boxes: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(not(feature = "sim"))]
    #[test]
    fn without_the_simulator_there_is_no_prediction() {
        let req = Request {
            candidate: Gains::default(),
            current: Gains::default(),
            mode: Mode::default(),
            signs: control_core::Config::default().signs,
            force_limit: 8.5,
            live: Live {
                offset: [0.0; 3],
                grip: false,
                speed_mps: 0.0,
                steer_rad: 0.0,
                nearest_obstacle_m: None,
                ranges: Vec::new(),
                pose: None,
            },
            history: Vec::new(),
            scene: None,
        };
        assert_eq!(predict(&req), Err(Refusal::NoSimulator));
    }

    #[test]
    fn the_history_keeps_ten_seconds() {
        let ctl = control_core::Controller::new(control_core::Config::default());
        let mut snap = Snapshot::initial(&ctl);
        let w = WhatIf::new(8.5);
        for i in 0..1500 {
            snap.t = f64::from(i) * 0.02;
            w.observe(&snap, [0.0; 3]);
        }
        let h = w.history();
        let span = h.last().map_or(0.0, |l| l.t) - h.first().map_or(0.0, |f| f.t);
        assert!(span <= HISTORY_S && span > HISTORY_S - 0.1, "{span}");
    }
}
