//! The telemetry frame (`docs/telemetry.md`) built from a loop snapshot, and
//! the task that broadcasts it and the loop's events.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use axum::extract::ws::Utf8Bytes;
use control_core::{State, kinematics};
use nalgebra::Vector3;
use serde::Serialize;
use serde_json::{Value, json};

use crate::core::control::{Link, LoopEvent, Snapshot};

use crate::core::lease::{Holder, LeaseView};
use crate::http::state::{Outgoing, Rates, Shared};

#[derive(Serialize)]
struct Home {
    x0: [f64; 3],
    q_home: [f64; 3],
    at_home: bool,
    dead_band: f64,
    signs: control_core::MappingSigns,
}

#[derive(Serialize)]
struct Imu {
    acc: [f64; 3],
    gyro: [f64; 3],
}

#[derive(Serialize)]
struct SensorView {
    bearing: f64,
    threshold: f64,
    max_range: f64,
}

#[derive(Serialize)]
struct LinkView {
    up: bool,
    frames_per_s: f64,
    /// Received frames dropped for any reason (per reason in `/metrics`).
    rx_dropped: u64,
    /// Frames the driver failed to send.
    send_errors: u64,
    age_ms: Option<f64>,
    /// The network's round trip (vehicle: heartbeat echo less the car's hold time).
    rtt_ms: Option<f64>,
}

impl LinkView {
    fn new(h: &crate::core::devices::PortStatus, frames_per_s: f64) -> Self {
        Self {
            up: h.up,
            frames_per_s,
            rx_dropped: h.rx_dropped.total(),
            send_errors: h.send_errors,
            age_ms: finite_or_none(h.age_s * 1e3),
            rtt_ms: h.rtt_s.and_then(|r| finite_or_none(r * 1e3)),
        }
    }
}

#[derive(Serialize)]
struct Links {
    arm: LinkView,
    vehicle: LinkView,
}

#[derive(Serialize)]
struct LoopView {
    hz: f64,
    lateness_p99_us: f64,
    lateness_max_us: f64,
    compute_p99_us: f64,
    overruns: u64,
    missed: u64,
}

#[derive(Serialize)]
struct LeaseBrief {
    held: bool,
    yours: bool,
    holder: Option<String>,
    expires_in_s: f64,
}

/// One telemetry frame.
#[derive(Serialize)]
pub struct Frame {
    r#type: &'static str,
    t: f64,
    seq: u64,
    tick: u64,
    q: [f64; 3],
    qd: [f64; 3],
    x: [f64; 3],
    xd: [f64; 3],
    home: Home,
    v: f64,
    steer: f64,
    force: control_core::forces::ForceTerms,
    /// The clamp on |F| (eq 17), N: what the dashboard scales the rumble by.
    force_limit: f64,
    /// What holds the handle: `"arm"` or `"browser"` (`[input] device`).
    input: &'static str,
    /// What time-domain passivity did to F_a + F_c (α, energy, dissipated).
    passivity: control_core::passivity::PassivityReport,
    pwm: [f64; 3],
    tau: [f64; 3],
    pose: [f64; 3],
    true_pose: Option<[f64; 3]>,
    true_speed: Option<f64>,
    wheel_speed: Option<f64>,
    imu: Imu,
    ranges: Vec<f64>,
    sensors: Vec<SensorView>,
    obstacle_warning: Option<control_core::ObstacleWarning>,
    governor: Option<GovernorView>,
    /// Lidar returns `[bearing, range]`, decimated; absent when the car has no lidar.
    #[serde(skip_serializing_if = "Option::is_none")]
    scan: Option<Vec<[f32; 2]>>,
    grip: bool,
    grip_signal: bool,
    estop: bool,
    state: State,
    reason: String,
    /// Another writer on a topic of the car's (the ROS 2 link), named.
    intrusion: Option<String>,
    mode: control_core::Mode,
    links: Links,
    r#loop: LoopView,
    lease: LeaseBrief,
    /// The session recorder (`docs/recording.md`).
    record: crate::core::record::StatusView,
}

fn finite_or_none(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

impl Frame {
    /// Build the frame for `snap`.
    pub fn build(
        shared: &Shared,
        snap: &Snapshot,
        seq: u64,
        rates: Rates,
        lease: &LeaseView,
    ) -> Self {
        let q_home = shared.q_home;
        let x0: [f64; 3] =
            kinematics::forward(&shared.telemetry.geometry, &Vector3::from(q_home)).into();
        let n = shared.sensors.len();
        // Ranges the JSON can carry: a sensor seeing nothing reports its max range.
        let ranges = snap.inputs.ranges[..n]
            .iter()
            .zip(&shared.sensors)
            .map(|(&r, s)| {
                if r.is_finite() {
                    r.min(s.max_range)
                } else {
                    s.max_range
                }
            })
            .collect();
        let sensors = shared
            .sensors
            .iter()
            .zip(&snap.gains.obstacle_threshold_m)
            .map(|(s, &threshold)| SensorView {
                bearing: s.bearing,
                threshold,
                max_range: s.max_range,
            })
            .collect();
        let truth = shared.sim.as_ref().map(|s| s.truth());
        let out = &snap.out;
        Frame {
            r#type: "telemetry",
            t: snap.t,
            seq,
            tick: snap.tick,
            q: snap.inputs.q,
            qd: snap.inputs.qd,
            x: out.x,
            xd: out.xd,
            home: Home {
                x0,
                q_home,
                at_home: out.at_home,
                dead_band: snap.gains.dead_band,
                signs: shared.signs,
            },
            v: out.command.v,
            steer: out.command.steer,
            force: out.forces,
            force_limit: shared.whatif.force_limit,
            input: shared.input.as_str(),
            passivity: out.passivity,
            pwm: out.pwm,
            tau: out.tau,
            pose: out.estimate.pose,
            true_pose: truth.map(|t| t.0),
            true_speed: truth.map(|t| t.1),
            wheel_speed: snap.wheel_speed,
            imu: Imu {
                acc: snap.inputs.acc,
                gyro: snap.inputs.gyro,
            },
            ranges,
            sensors,
            obstacle_warning: out.obstacle_warning,
            governor: snap.mode.governor.then(|| GovernorView {
                limit: out.governor.map(|g| g.limit),
                obstacle: out.governor.map(|g| GovernorObstacle {
                    sensor: g.sensor,
                    distance: g.distance,
                }),
            }),
            scan: shared.telemetry.scan.as_ref().and_then(|s| s()),
            grip: snap.inputs.grip == Some(true),
            grip_signal: snap.inputs.grip.is_some(),
            estop: out.state == State::EStopped,
            state: out.state,
            reason: out.reason.to_string(),
            intrusion: snap.inputs.vehicle_intrusion.map(|i| i.to_string()),
            mode: snap.mode,
            links: Links {
                arm: LinkView::new(&snap.arm, rates.arm),
                vehicle: LinkView::new(&snap.vehicle, rates.vehicle),
            },
            r#loop: LoopView {
                hz: snap.stats.hz,
                lateness_p99_us: snap.stats.lateness_p99_us,
                lateness_max_us: snap.stats.lateness_max_us,
                compute_p99_us: snap.stats.compute_p99_us,
                overruns: snap.stats.overruns,
                missed: snap.stats.missed,
            },
            lease: LeaseBrief {
                held: lease.held,
                yours: lease.yours,
                holder: lease.holder.clone(),
                expires_in_s: lease.expires_in_s,
            },
            record: shared.record.view(),
        }
    }

    /// Set whether the receiver holds the lease.
    pub fn set_yours(&mut self, yours: bool) {
        self.lease.yours = yours;
    }
}

/// The newest frame as a JSON value (for `/api/state`).
pub fn frame_value(shared: &Shared, who: Option<&Holder>) -> Value {
    let snap = shared.snapshot.load_full();
    let rates = shared
        .telemetry
        .rates
        .lock()
        .map(|r| *r)
        .unwrap_or_default();
    let lease = shared.lease.view(who, Instant::now());
    serde_json::to_value(Frame::build(shared, &snap, 0, rates, &lease)).unwrap_or(Value::Null)
}

/// Frame-rate bookkeeping for one link.
#[derive(Default)]
struct RateMeter {
    since: Option<(Instant, u64)>,
    rate: f64,
}

impl RateMeter {
    fn update(&mut self, now: Instant, frames: u64) -> f64 {
        match self.since {
            None => self.since = Some((now, frames)),
            Some((t0, f0)) => {
                let dt = now - t0;
                if dt >= Duration::from_millis(500) {
                    self.rate = frames.saturating_sub(f0) as f64 / dt.as_secs_f64();
                    self.since = Some((now, frames));
                }
            }
        }
        self.rate
    }
}

fn loop_event_json(e: &LoopEvent) -> Option<(String, String, Value)> {
    match *e {
        LoopEvent::State { state, reason, .. } => {
            let kind = match (state, reason) {
                (State::EStopped, _) => "estop",
                (_, control_core::Reason::ResetAccepted) => "estop_reset",
                _ => "state",
            };
            Some((
                kind.to_string(),
                format!("{state:?}: {reason}"),
                json!({"state": state, "reason": reason.to_string()}),
            ))
        }
        LoopEvent::Link { link, up, .. } => {
            let kind = if up { "link_up" } else { "link_down" };
            let what = match link {
                Link::Arm => "arm link",
                Link::Vehicle => "vehicle link",
            };
            Some((
                kind.to_string(),
                format!("{what} {}", if up { "up" } else { "down" }),
                json!({"link": link.name()}),
            ))
        }
    }
}

/// Broadcast telemetry at the configured rate and forward the loop's events.
pub async fn run(shared: Arc<Shared>, events: Receiver<LoopEvent>) {
    let period = Duration::from_secs_f64(1.0 / shared.telemetry.hz);
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let (mut arm_rate, mut vehicle_rate) = (RateMeter::default(), RateMeter::default());
    let mut seq = 0u64;
    let mut record_changes = 0u64;
    loop {
        ticker.tick().await;
        if shared.flags.stop.load(Ordering::Relaxed) {
            break;
        }
        while let Ok(e) = events.try_recv() {
            if let LoopEvent::State {
                state: State::Fault,
                reason,
                ..
            } = e
            {
                // In the log too: a slow client may miss the event, the journal does not.
                tracing::warn!("Fault: {reason}");
            }
            if let Some((kind, detail, extra)) = loop_event_json(&e) {
                shared.event(&kind, &detail, extra);
            }
        }
        let (n, last) = shared.record.last_change();
        if n != record_changes {
            record_changes = n;
            if let Some((warning, detail)) = last {
                let kind = if warning { "record_warning" } else { "record" };
                shared.event(kind, &detail, json!({"record": shared.record.view()}));
            }
        }
        let snap = shared.snapshot.load_full();
        shared.whatif.observe(&snap, shared.q_home);
        let now = Instant::now();
        let rates = Rates {
            arm: if snap.arm.frames_per_s > 0.0 {
                snap.arm.frames_per_s
            } else {
                arm_rate.update(now, snap.arm.frames)
            },
            vehicle: if snap.vehicle.frames_per_s > 0.0 {
                snap.vehicle.frames_per_s
            } else {
                vehicle_rate.update(now, snap.vehicle.frames)
            },
        };
        if let Ok(mut r) = shared.telemetry.rates.lock() {
            *r = rates;
        }
        if shared.outgoing.receiver_count() == 0 {
            continue;
        }
        seq += 1;
        let view = shared.lease.view(None, now);
        let holder = shared.lease.holder(now);
        let mut frame = Frame::build(&shared, &snap, seq, rates, &view);
        drop(snap);
        let others = serde_json::to_string(&frame).unwrap_or_default();
        let yours = if holder.is_some() {
            frame.set_yours(true);
            serde_json::to_string(&frame).unwrap_or_default()
        } else {
            others.clone()
        };
        shared
            .metrics
            .telemetry_frames
            .fetch_add(1, Ordering::Relaxed);
        let _ = shared.outgoing.send(Outgoing::Telemetry {
            holder,
            yours: Utf8Bytes::from(yours),
            others: Utf8Bytes::from(others),
        });
    }
}

/// The speed governor in a frame: `null` when `mode.governor` is off.
#[derive(Clone, Copy, Debug, Serialize)]
struct GovernorView {
    /// Largest speed toward the obstacle, m/s; `null` when nothing faces the direction of travel.
    limit: Option<f64>,
    /// The obstacle that sets it.
    obstacle: Option<GovernorObstacle>,
}

/// Which sensor sets the governor's limit, and how far it reads.
#[derive(Clone, Copy, Debug, Serialize)]
struct GovernorObstacle {
    /// Sensor index.
    sensor: usize,
    /// Its distance, m.
    distance: f64,
}
