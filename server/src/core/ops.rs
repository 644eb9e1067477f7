//! The operations on the loop that every outside side offers (e-stop, reset,
//! gains, mode, the simulated hand, what-if), under the operator lease, with
//! their events. REST, `/ws` and the e-stop datagram all call these; none
//! of it knows HTTP exists: events leave through an [`EventSink`] that the
//! HTTP side provides.

use std::sync::atomic::Ordering;
use std::sync::mpsc::{SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use arc_swap::ArcSwap;
use control_core::{GainError, Gains, Mode, ResetRefusal};
use serde_json::{Value, json};
use tokio::sync::oneshot;

use crate::config::SensorConfig;
use crate::core::control::{Command, LoopFlags, Snapshot};
pub use crate::core::devices::HandTarget;
use crate::core::devices::{HandSink, SimControl, Stopper};
use crate::core::lease::{Busy, Change, Holder, Lease};
use crate::core::metrics::Metrics;
use crate::patch;

/// Why an operation was refused (the HTTP side maps each to a status).
#[derive(Debug)]
pub enum OpError {
    /// Someone else holds the lease.
    Lease(Busy),
    /// A field is bad; nothing changed.
    Fields(Vec<GainError>),
    /// The supervisor refused the reset.
    Refused(ResetRefusal),
    /// The loop did not answer (busy queue or stopped).
    Unavailable(&'static str),
    /// A shared worker is busy: 503 with `Retry-After`.
    Busy {
        /// What is busy.
        why: &'static str,
        /// When to try again, s.
        retry_after_s: u64,
    },
    /// Not offered in this run mode.
    NotHere(&'static str),
    /// Not offered by this build (a feature left out).
    NotImplemented(&'static str),
}

pub use crate::core::devices::HAND_TIMEOUT;

/// Who last moved the simulated hand, and when: the dead-man's memory.
#[derive(Debug, Default)]
pub struct HandWatch {
    /// The client whose target the hand holds.
    sender: Option<Holder>,
    /// When that target arrived.
    at: Option<Instant>,
    /// Whether the hand grips or is away from home (something to let go of).
    active: bool,
}

/// Why the simulated hand was let go.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LetGo {
    /// The WebSocket of the client that moved it closed.
    Closed,
    /// No target for [`HAND_TIMEOUT`].
    Silent,
    /// The client that moved it gave up the lease.
    Released,
}

/// Gains and mode as last accepted by the loop; updates are serialised here.
#[derive(Clone, Copy, Debug)]
pub struct Settings {
    /// Gains in force.
    pub gains: Gains,
    /// Mode in force.
    pub mode: Mode,
}

/// Where the events of [`Operations::event`] go: the HTTP side's fan-out
/// to WebSocket clients (a JSON value, serialised there once for all).
pub type EventSink = Box<dyn Fn(Value) + Send + Sync>;

/// The loop as everything outside it sees it: its snapshot, its command
/// queue and flags, the settings it holds, and the operations on it.
pub struct Operations {
    /// The loop's newest snapshot.
    pub snapshot: Arc<ArcSwap<Snapshot>>,
    /// Commands to the loop.
    pub commands: SyncSender<Command>,
    /// E-stop and stop flags of the loop.
    pub flags: Arc<LoopFlags>,
    /// Counters.
    pub metrics: Arc<Metrics>,
    /// The operator lease.
    pub lease: Lease,
    /// Gains and mode, serialising updates.
    pub settings: tokio::sync::Mutex<Settings>,
    /// Zeroes the car and the arm from outside the loop.
    pub stopper: Stopper,
    /// The car's sensors.
    pub sensors: Vec<SensorConfig>,
    /// Configured loop rate, Hz.
    pub rate_hz: f64,
    /// The handle's home pose, rad.
    pub q_home: [f64; 3],
    /// Which way the handle drives forward and steers left.
    pub signs: control_core::MappingSigns,
    /// The simulated rig (`--sim`).
    pub sim: Option<Arc<dyn SimControl>>,
    /// Time zero of `t`.
    pub epoch: Instant,
    /// The session recorder.
    pub record: Arc<crate::core::record::Status>,
    /// Predictions of candidate gains.
    pub whatif: crate::core::whatif::WhatIf,
    /// Where events go.
    pub events: EventSink,
    /// What `hand` messages move: the virtual handle (`[input] device =
    /// "browser"`) or the simulated hand (`--sim-human browser`); `None` otherwise.
    pub hand_sink: Option<Arc<dyn HandSink>>,
    /// What holds the handle (`[input] device`).
    pub input: crate::config::InputDevice,
    /// The hand's dead-man.
    pub hand_watch: Mutex<HandWatch>,
}

impl Operations {
    /// Seconds since start.
    pub fn now_t(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    /// Broadcast `{"type":"event"}` with `kind`, `detail` and extra fields.
    pub fn event(&self, kind: &str, detail: &str, extra: Value) {
        let mut v = json!({"type": "event", "t": self.now_t(), "kind": kind, "detail": detail});
        if let (Some(obj), Value::Object(more)) = (v.as_object_mut(), extra) {
            obj.extend(more);
        }
        (self.events)(v);
    }

    fn lease_event(&self, change: Change) {
        match change {
            Change::None => {}
            Change::Taken(who) => self.event(
                "lease",
                &format!("{who} holds the operator lease"),
                json!({"holder": who}),
            ),
            Change::Released(who) => self.event(
                "lease",
                &format!("{who} released the operator lease"),
                json!({"holder": null}),
            ),
        }
    }

    /// Take or renew the lease for `who`.
    pub fn acquire(&self, who: &Holder) -> Result<(), OpError> {
        let change = self
            .lease
            .acquire(who, Instant::now())
            .map_err(OpError::Lease)?;
        self.lease_event(change);
        Ok(())
    }

    /// Refuse unless `who` may command (the lease is free or theirs).
    pub fn check_lease(&self, who: &Holder) -> Result<(), OpError> {
        self.lease
            .check(who, Instant::now())
            .map_err(OpError::Lease)
    }

    /// Release the lease if `who` holds it.
    pub fn release(&self, who: &Holder) {
        let change = self.lease.release(who);
        self.lease_event(change);
        // Giving up the lease gives up the hand: whoever takes the lease next
        // never has the car follow this client's last target.
        self.hand_let_go(Some((who, LetGo::Released)), Instant::now());
    }

    /// Latch the e-stop: zero goes out now, and the loop latches it at its
    /// next tick; from now on it is reported latched ([`crate::core::control::estop_latched`]).
    pub fn estop(&self) {
        self.flags.estop.store(true, Ordering::Release);
        // After the flag: a tick that counts this request also takes the
        // flag. Before the stopper: a tick that writes after the stopper
        // sees the count and sends the stop too, never its older command.
        self.flags.estop_requests.fetch_add(1, Ordering::AcqRel);
        (self.stopper)();
    }

    fn send(&self, cmd: Command) -> Result<(), OpError> {
        self.commands.try_send(cmd).map_err(|e| match e {
            TrySendError::Full(_) => OpError::Unavailable("the control loop is busy; try again"),
            TrySendError::Disconnected(_) => OpError::Unavailable("the control loop has stopped"),
        })
    }

    async fn answer<T>(rx: oneshot::Receiver<T>) -> Result<T, OpError> {
        match tokio::time::timeout(Duration::from_secs(2), rx).await {
            Ok(Ok(v)) => Ok(v),
            _ => Err(OpError::Unavailable("the control loop did not answer")),
        }
    }

    /// Run `op` under the lease of `who`: the lease is checked and taken (or
    /// renewed) in one step before `op` starts, so of two operators racing
    /// on a free lease exactly one runs; if `op` is refused the lease is put
    /// back as it was.
    async fn leased<T>(
        &self,
        who: &Holder,
        op: impl std::future::Future<Output = Result<T, OpError>>,
    ) -> Result<T, OpError> {
        let claim = self
            .lease
            .claim(who, Instant::now())
            .map_err(OpError::Lease)?;
        match op.await {
            Ok(v) => {
                self.lease_event(claim.change);
                Ok(v)
            }
            Err(e) => {
                self.lease.undo(who, claim);
                Err(e)
            }
        }
    }

    /// Ask the supervisor to release the e-stop.
    pub async fn reset(&self, who: &Holder) -> Result<(), OpError> {
        self.leased(who, async {
            let (tx, rx) = oneshot::channel();
            self.send(Command::Reset(tx))?;
            Self::answer(rx).await?.map_err(OpError::Refused)
        })
        .await
    }

    /// Merge, validate and apply a partial gain update; the whole set after it.
    pub async fn set_gains(&self, who: &Holder, patch: &Value) -> Result<Gains, OpError> {
        let gains = self
            .leased(who, async {
                let mut settings = self.settings.lock().await;
                let gains = patch::gains(&settings.gains, self.sensors.len(), patch)
                    .map_err(OpError::Fields)?;
                let (tx, rx) = oneshot::channel();
                self.send(Command::SetGains(gains, tx))?;
                Self::answer(rx).await?.map_err(OpError::Fields)?;
                settings.gains = gains;
                Ok(gains)
            })
            .await?;
        let fields: Vec<&String> = patch
            .as_object()
            .map(|m| m.keys().collect())
            .unwrap_or_default();
        self.event(
            "gains",
            &format!("{who} changed gains: {}", join(&fields)),
            json!({"gains": self.gains_json(&gains)}),
        );
        Ok(gains)
    }

    /// Merge and apply a partial mode update; the whole mode after it.
    pub async fn set_mode(&self, who: &Holder, patch: &Value) -> Result<Mode, OpError> {
        let mode = self
            .leased(who, async {
                let mut settings = self.settings.lock().await;
                let mode = patch::mode(&settings.mode, patch).map_err(OpError::Fields)?;
                let (tx, rx) = oneshot::channel();
                self.send(Command::SetMode(mode, tx))?;
                Self::answer(rx).await?;
                settings.mode = mode;
                Ok(mode)
            })
            .await?;
        self.event(
            "mode",
            &format!("{who} changed the mode"),
            json!({"mode": mode}),
        );
        Ok(mode)
    }

    /// Move the handle: the virtual one (`[input] device = "browser"`) or
    /// the simulated hand (`--sim --sim-human browser`). A bad target is
    /// refused before anything changes, the lease before it moves.
    pub fn hand(&self, who: &Holder, target: HandTarget) -> Result<(), OpError> {
        let sink = self.hand_sink.as_ref().ok_or(OpError::NotHere(
            "hand targets move the handle only with [input] device = \"browser\" \
             or in --sim --sim-human browser; here the arm holds it",
        ))?;
        if !target
            .target
            .iter()
            .all(|v| v.is_finite() && v.abs() <= 1.5)
        {
            return Err(OpError::Fields(vec![control_core::GainError {
                field: "target".into(),
                reason: "must be three finite joint offsets within ±1.5 rad".into(),
            }]));
        }
        self.acquire(who)?;
        // Under the watch's lock, so the dead-man never interleaves with a target.
        let mut watch = lock(&self.hand_watch);
        sink.set_hand(target);
        *watch = HandWatch {
            sender: Some(who.clone()),
            at: Some(Instant::now()),
            active: target.grip || target.target.iter().any(|v| *v != 0.0),
        };
        Ok(())
    }

    /// The dead-man of the hand (simulated or virtual): let go of the grip
    /// and send the target home when `gone` (a closed WebSocket) is the
    /// client that last moved it, or, with `gone = None`, when its last
    /// target is older than [`HAND_TIMEOUT`] at `now`. Whether it let go.
    /// (The virtual handle also lets go by itself after that long, whether
    /// or not this runs: `devices::virtual_handle`.)
    pub fn hand_dead_man(&self, gone: Option<&Holder>, now: Instant) -> Option<LetGo> {
        self.hand_let_go(gone.map(|who| (who, LetGo::Closed)), now)
    }

    /// Let go of the hand for `by`'s reason when `by` is the client that
    /// last moved it, or, with `by = None`, when that client fell silent.
    fn hand_let_go(&self, by: Option<(&Holder, LetGo)>, now: Instant) -> Option<LetGo> {
        let sink = self.hand_sink.as_ref()?;
        let mut watch = lock(&self.hand_watch);
        if !watch.active {
            return None;
        }
        let why = match by {
            Some((who, why)) if watch.sender.as_ref() == Some(who) => why,
            Some(_) => return None,
            None if watch
                .at
                .is_some_and(|at| now.saturating_duration_since(at) > HAND_TIMEOUT) =>
            {
                LetGo::Silent
            }
            None => return None,
        };
        sink.set_hand(HandTarget {
            target: [0.0; 3],
            grip: false,
        });
        watch.active = false;
        let who = watch
            .sender
            .as_ref()
            .map_or_else(|| "?".to_string(), |h| h.to_string());
        drop(watch);
        let what = match self.input {
            crate::config::InputDevice::Browser => "virtual handle",
            crate::config::InputDevice::Arm => "simulated hand",
        };
        let detail = match why {
            LetGo::Closed => format!("{what} let go: {who} closed its WebSocket"),
            LetGo::Released => format!("{what} let go: {who} gave up the lease"),
            LetGo::Silent => format!(
                "{what} let go: no target from {who} for {} ms",
                HAND_TIMEOUT.as_millis()
            ),
        };
        tracing::info!("{detail}");
        self.event(
            "hand",
            &detail,
            json!({"grip": false, "holder": who, "why": match why {
                LetGo::Closed => "closed",
                LetGo::Silent => "silent",
                LetGo::Released => "released",
            }}),
        );
        Some(why)
    }

    /// Predict what the gains `patch` (merged over the current ones and
    /// validated as `PUT /api/gains` does) would do; changes nothing.
    pub async fn whatif(&self, patch: &Value) -> Result<Value, OpError> {
        let settings = *self.settings.lock().await;
        let candidate =
            patch::gains(&settings.gains, self.sensors.len(), patch).map_err(OpError::Fields)?;
        let busy = |crate::core::whatif::Full| OpError::Busy {
            why: "the what-if worker is busy: try again shortly",
            retry_after_s: crate::core::whatif::RETRY_AFTER_S,
        };
        self.whatif.room().map_err(busy)?;
        // The live state as the request is accepted: the worker thread
        // touches nothing the loop or the telemetry task lock.
        let snap = self.snapshot.load_full();
        let pose = self.sim.as_ref().map(|s| s.truth().0);
        let req = crate::core::whatif::Request {
            candidate,
            current: settings.gains,
            mode: settings.mode,
            signs: self.signs,
            force_limit: self.whatif.force_limit,
            live: crate::core::whatif::live(&snap, self.q_home, &self.sensors, pose),
            history: self.whatif.history(),
            scene: self.sim.as_ref().map(|s| s.scene().clone()),
        };
        drop(snap);
        // Awaiting the receiver is what keeps the prediction alive: if the
        // client hangs up, this future and the receiver are dropped and the
        // worker drops or stops the job.
        let answer = self
            .whatif
            .submit(req)
            .map_err(busy)?
            .await
            .map_err(|_| OpError::Unavailable("the what-if worker has stopped"))?;
        let mut v = answer.map_err(|r| match r {
            crate::core::whatif::Refusal::NoSimulator => OpError::NotImplemented(
                "what-if needs the simulator: this gateway was built without the `sim` feature",
            ),
            crate::core::whatif::Refusal::Sim(why) => {
                OpError::Fields(vec![control_core::GainError {
                    field: "gains".into(),
                    reason: why,
                }])
            }
            crate::core::whatif::Refusal::Stopped => {
                OpError::Unavailable("the prediction was stopped")
            }
        })?;
        if let Some(obj) = v.as_object_mut() {
            obj.insert("gains".into(), self.gains_json(&candidate));
        }
        Ok(v)
    }

    /// The gains as the API shows them.
    pub fn gains_json(&self, g: &Gains) -> Value {
        patch::gains_json(g, self.sensors.len())
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn join(fields: &[&String]) -> String {
    fields
        .iter()
        .map(|s| s.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}
