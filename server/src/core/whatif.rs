//! What-if: predict what candidate gains would do before they are applied
//! (`POST /api/whatif`, `docs/whatif.md`).
//!
//! From the live state (the handle's offset from home, the grip, the car's
//! pose and the obstacles), each prediction plays a hand input through the
//! simulator and the control law (`sim::letgo::Trial`) with the candidate
//! gains and with the current ones, and lets go: once with the handle held
//! where it is now ("let go now"), once with the operator's actual input of
//! the last 10 s, sampled here at the telemetry rate. Nothing live changes.
//!
//! Predictions run on one long-lived worker thread (started with the first
//! request), at the lowest priority there is (`SCHED_IDLE`, else nice 19)
//! and off `control.cpu`, one at a time; at most [`QUEUE`] wait beside the
//! one running, and one more is refused ([`Full`]: 503 with `Retry-After`).
//! A request whose client has hung up is dropped before it starts and a
//! running one is stopped within a trial's [`sim::letgo::STOP_CHECK_STEPS`]:
//! nobody can make the gateway compute for clients that are gone.
//!
//! The world: in `--sim` the scene with the car at its true pose; on
//! hardware, a wall across each range sensor's axis at the distance it last
//! read (nothing where it read its maximum). A build without the `sim`
//! feature has no simulator: the endpoint answers 501.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};
use std::sync::{Arc, Condvar, Mutex, OnceLock};

use control_core::{Gains, Mode};
use serde::Serialize;
use tokio::sync::oneshot;

use crate::core::control::Snapshot;

/// Predictions that may wait beside the one running; one more is refused.
pub const QUEUE: usize = 2;
/// What a refused request is told to wait before it tries again, s.
pub const RETRY_AFTER_S: u64 = 1;
/// The worker thread's name.
pub const WORKER_THREAD: &str = "whatif";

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
    /// Force clamp of the arm, N.
    pub force_limit: f64,
    /// The control loop's CPU (`control.cpu`), which the worker keeps off.
    loop_cpu: Option<usize>,
    queue: Arc<Queue>,
    /// Whether the worker thread started (once, at the first request).
    worker: OnceLock<bool>,
}

/// A prediction refused because [`QUEUE`] already wait: try again in
/// [`RETRY_AFTER_S`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Full;

/// What the worker's counters say (`/metrics`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    /// Requests queued.
    pub accepted: u64,
    /// Requests refused: the queue was full.
    pub refused: u64,
    /// Predictions the worker began.
    pub started: u64,
    /// Predictions answered.
    pub completed: u64,
    /// Requests whose client was gone: dropped before they started, or stopped mid-run.
    pub cancelled: u64,
}

/// One prediction waiting for the worker.
struct Job {
    req: Request,
    /// Where the answer goes, and the request's cancellation token: the
    /// handler awaits the receiver, so when the client hangs up hyper drops
    /// the handler's future, the receiver with it, and `is_closed()` turns
    /// true. No drop guard to forget, and no answer computed for nobody.
    reply: oneshot::Sender<Result<serde_json::Value, Refusal>>,
}

#[derive(Default)]
struct Jobs {
    waiting: VecDeque<Job>,
    /// The [`WhatIf`] is gone: the worker leaves.
    closed: bool,
}

/// Between the handlers and the worker. The lock is held for a few
/// instructions at a time, never during a prediction: an idle-priority
/// worker preempted while holding it cannot stall a runtime thread long.
#[derive(Default)]
struct Queue {
    jobs: Mutex<Jobs>,
    ready: Condvar,
    accepted: AtomicU64,
    refused: AtomicU64,
    started: AtomicU64,
    completed: AtomicU64,
    cancelled: AtomicU64,
}

impl std::fmt::Debug for Queue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Queue").finish_non_exhaustive()
    }
}

impl Queue {
    fn lock(&self) -> std::sync::MutexGuard<'_, Jobs> {
        self.jobs.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The next job, blocking; `None` once closed.
    fn next(&self) -> Option<Job> {
        let mut jobs = self.lock();
        loop {
            if jobs.closed {
                return None;
            }
            if let Some(job) = jobs.waiting.pop_front() {
                return Some(job);
            }
            jobs = self.ready.wait(jobs).unwrap_or_else(|p| p.into_inner());
        }
    }

    /// Drop the waiting jobs whose clients have gone (they keep no place
    /// in the queue); whether [`QUEUE`] still wait.
    fn purge(&self, jobs: &mut Jobs) -> bool {
        let before = jobs.waiting.len();
        jobs.waiting.retain(|j| !j.reply.is_closed());
        let gone = (before - jobs.waiting.len()) as u64;
        self.cancelled.fetch_add(gone, Relaxed);
        jobs.waiting.len() >= QUEUE
    }

    /// Whether a request now would be refused (counting it if so).
    fn refuses(&self) -> bool {
        let mut jobs = self.lock();
        let full = self.purge(&mut jobs);
        drop(jobs);
        if full {
            self.refused.fetch_add(1, Relaxed);
        }
        full
    }

    /// Queue `job` unless [`QUEUE`] already wait.
    fn push(&self, job: Job) -> Result<(), Full> {
        let mut jobs = self.lock();
        if self.purge(&mut jobs) {
            drop(jobs);
            self.refused.fetch_add(1, Relaxed);
            return Err(Full);
        }
        jobs.waiting.push_back(job);
        drop(jobs);
        self.accepted.fetch_add(1, Relaxed);
        self.ready.notify_one();
        Ok(())
    }

    /// Run jobs until closed.
    fn work(&self) {
        while let Some(job) = self.next() {
            if job.reply.is_closed() {
                self.cancelled.fetch_add(1, Relaxed);
                continue;
            }
            self.started.fetch_add(1, Relaxed);
            match predict(&job.req, || job.reply.is_closed()) {
                Err(Refusal::Stopped) => {
                    self.cancelled.fetch_add(1, Relaxed);
                }
                answer => {
                    self.completed.fetch_add(1, Relaxed);
                    let _ = job.reply.send(answer);
                }
            }
        }
    }
}

impl Drop for WhatIf {
    fn drop(&mut self) {
        // Let the worker go (an in-process gateway stopped: tests, benches).
        self.queue.lock().closed = true;
        self.queue.ready.notify_all();
    }
}

impl WhatIf {
    /// Empty history, no worker yet; the worker will keep off `loop_cpu`.
    pub fn new(force_limit: f64, loop_cpu: Option<usize>) -> Self {
        Self {
            history: Mutex::new(VecDeque::with_capacity(HISTORY_CAP)),
            force_limit,
            loop_cpu,
            queue: Arc::default(),
            worker: OnceLock::new(),
        }
    }

    /// `Err(Full)` if a request now would be refused: checked before the
    /// handler copies the live state and 10 s of history, so a flood of
    /// refused requests costs the HTTP side next to nothing.
    pub fn room(&self) -> Result<(), Full> {
        if self.queue.refuses() {
            Err(Full)
        } else {
            Ok(())
        }
    }

    /// Queue `req` for the worker; the answer arrives on the receiver, which
    /// is also its cancellation token (drop it and the prediction is dropped
    /// or stopped). `Err(Full)` when [`QUEUE`] already wait; a receiver that
    /// is closed at once when the worker thread could not start.
    pub fn submit(
        &self,
        req: Request,
    ) -> Result<oneshot::Receiver<Result<serde_json::Value, Refusal>>, Full> {
        let (reply, rx) = oneshot::channel();
        if !*self.worker.get_or_init(|| self.spawn_worker()) {
            return Ok(rx);
        }
        self.queue.push(Job { req, reply })?;
        Ok(rx)
    }

    /// Start the one worker thread; false if it could not start.
    fn spawn_worker(&self) -> bool {
        let queue = self.queue.clone();
        let loop_cpu = self.loop_cpu;
        let spawned = std::thread::Builder::new()
            .name(WORKER_THREAD.into())
            .spawn(move || {
                lowest_priority(loop_cpu);
                queue.work();
            });
        match spawned {
            Ok(_) => true,
            Err(e) => {
                tracing::error!(error = %e, "cannot start the what-if worker thread");
                false
            }
        }
    }

    /// The worker's counters.
    pub fn counts(&self) -> Counts {
        let q = &self.queue;
        Counts {
            accepted: q.accepted.load(Relaxed),
            refused: q.refused.load(Relaxed),
            started: q.started.load(Relaxed),
            completed: q.completed.load(Relaxed),
            cancelled: q.cancelled.load(Relaxed),
        }
    }

    /// Append the worker's counters to a `/metrics` text.
    pub fn render_metrics(&self, out: &mut String) {
        use std::fmt::Write as _;
        let c = self.counts();
        for (name, help, v) in [
            (
                "teleop_whatif_accepted_total",
                "What-if requests queued for the worker.",
                c.accepted,
            ),
            (
                "teleop_whatif_refused_total",
                "What-if requests refused with 503: the queue was full.",
                c.refused,
            ),
            (
                "teleop_whatif_started_total",
                "What-if predictions the worker began.",
                c.started,
            ),
            (
                "teleop_whatif_completed_total",
                "What-if predictions answered.",
                c.completed,
            ),
            (
                "teleop_whatif_cancelled_total",
                "What-if requests whose client hung up: dropped before they started or stopped mid-run.",
                c.cancelled,
            ),
        ] {
            let _ = writeln!(out, "# HELP {name} {help}");
            let _ = writeln!(out, "# TYPE {name} counter");
            let _ = writeln!(out, "{name} {v}");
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
    /// Stopped before its end: nobody waits for it any more.
    Stopped,
}

/// Put the calling thread (the worker) below everything else: off the
/// control loop's CPU and `SCHED_IDLE`, which runs only when no other thread
/// wants the CPU (nice 19 where `SCHED_IDLE` is refused). A prediction then
/// never delays the loop, the drivers, or the HTTP side serving an e-stop.
fn lowest_priority(loop_cpu: Option<usize>) {
    crate::core::control::avoid_loop_cpu(loop_cpu);
    #[cfg(target_os = "linux")]
    {
        let param = libc::sched_param { sched_priority: 0 };
        // SAFETY: valid pointer to a local sched_param; acts on the calling thread.
        let rc =
            unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_IDLE, &param) };
        if rc == 0 {
            tracing::debug!("what-if worker runs SCHED_IDLE");
            return;
        }
        // SAFETY: setpriority on this thread's own id changes only its niceness.
        let nice = unsafe {
            let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
            libc::setpriority(libc::PRIO_PROCESS, tid, 19)
        };
        tracing::warn!(
            error = %std::io::Error::from_raw_os_error(rc),
            nice_set = nice == 0,
            "SCHED_IDLE refused; the what-if worker runs at nice 19"
        );
    }
}

#[cfg(not(feature = "sim"))]
/// Without the simulator there is nothing to predict with.
pub fn predict(_: &Request, _stop: impl FnMut() -> bool) -> Result<serde_json::Value, Refusal> {
    Err(Refusal::NoSimulator)
}

#[cfg(feature = "sim")]
/// Run the four trials (candidate and current, let go now and last 10 s);
/// the answer's JSON. `stop` is asked before each trial and every
/// [`sim::letgo::STOP_CHECK_STEPS`] steps inside it; once it says true the
/// prediction ends with [`Refusal::Stopped`].
pub fn predict(
    req: &Request,
    mut stop: impl FnMut() -> bool,
) -> Result<serde_json::Value, Refusal> {
    use sim::letgo::{HandInput, Trial};
    use sim::scene::Scene;

    let started = std::time::Instant::now();
    if stop() {
        return Err(Refusal::Stopped);
    }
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
    let mut trial = |gains: Gains, input: &[HandInput]| -> Result<Figures, Refusal> {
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
        .run_unless(&mut stop)
        .map_err(|e| match e {
            sim::simulation::SimError::Stopped => Refusal::Stopped,
            e => Refusal::Sim(e.to_string()),
        })?;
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
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn request() -> Request {
        Request {
            candidate: Gains::default(),
            current: Gains::default(),
            mode: Mode::default(),
            signs: control_core::Config::default().signs,
            force_limit: 8.5,
            live: Live {
                offset: [0.0, 0.0, 0.1],
                grip: true,
                speed_mps: 0.0,
                steer_rad: 0.0,
                nearest_obstacle_m: None,
                ranges: Vec::new(),
                pose: None,
            },
            history: Vec::new(),
            scene: None,
        }
    }

    type Rx = oneshot::Receiver<Result<serde_json::Value, Refusal>>;

    fn job() -> (Job, Rx) {
        let (reply, rx) = oneshot::channel();
        (
            Job {
                req: request(),
                reply,
            },
            rx,
        )
    }

    #[cfg(not(feature = "sim"))]
    #[test]
    fn without_the_simulator_there_is_no_prediction() {
        assert_eq!(predict(&request(), || false), Err(Refusal::NoSimulator));
    }

    #[cfg(feature = "sim")]
    #[test]
    fn a_prediction_asked_to_stop_stops() {
        assert_eq!(predict(&request(), || true), Err(Refusal::Stopped));
        // Inside the second trial: asked before it and every 100 steps.
        let mut asked = 0;
        let r = predict(&request(), || {
            asked += 1;
            asked > 200
        });
        assert_eq!(r, Err(Refusal::Stopped));
        assert!(predict(&request(), || false).is_ok());
    }

    #[test]
    fn the_queue_holds_two_and_gone_clients_hold_no_place() {
        let q = Queue::default();
        let (a, _rx_a) = job();
        let (b, rx_b) = job();
        let (c, _rx_c) = job();
        q.push(a).unwrap();
        q.push(b).unwrap();
        assert_eq!(q.push(c), Err(Full));
        // B's client hangs up: its place is free for the next.
        drop(rx_b);
        let (d, _rx_d) = job();
        q.push(d).unwrap();
        assert!(q.refuses());
        assert_eq!(q.refused.load(Relaxed), 2);
        assert_eq!(q.cancelled.load(Relaxed), 1);
        assert_eq!(q.accepted.load(Relaxed), 3);
    }

    #[test]
    fn the_worker_skips_a_job_whose_client_is_gone_and_answers_the_next() {
        let q = Arc::new(Queue::default());
        let (gone, rx_gone) = job();
        drop(rx_gone);
        q.push(gone).unwrap();
        let (live, rx_live) = job();
        q.push(live).unwrap();
        let worker = std::thread::spawn({
            let q = q.clone();
            move || q.work()
        });
        let answer = rx_live.blocking_recv().unwrap();
        #[cfg(feature = "sim")]
        assert!(answer.is_ok(), "{answer:?}");
        #[cfg(not(feature = "sim"))]
        assert_eq!(answer, Err(Refusal::NoSimulator));
        q.lock().closed = true;
        q.ready.notify_all();
        worker.join().unwrap();
        assert_eq!(q.cancelled.load(Relaxed), 1);
        assert_eq!(q.started.load(Relaxed), 1);
        assert_eq!(q.completed.load(Relaxed), 1);
    }

    #[test]
    fn the_history_keeps_ten_seconds() {
        let ctl = control_core::Controller::new(control_core::Config::default());
        let mut snap = Snapshot::initial(&ctl);
        let w = WhatIf::new(8.5, None);
        for i in 0..1500 {
            snap.t = f64::from(i) * 0.02;
            w.observe(&snap, [0.0; 3]);
        }
        let h = w.history();
        let span = h.last().map_or(0.0, |l| l.t) - h.first().map_or(0.0, |f| f.t);
        assert!(span <= HISTORY_S && span > HISTORY_S - 0.1, "{span}");
    }
}
