//! Putting it together: the loop thread, the shared state, the telemetry
//! task and the HTTP server, started and stopped as one. The one module
//! that names both layers: `crate::core` (the loop, the devices, the
//! recorder) and `crate::http` (the routes and the accept loop).

use std::net::SocketAddr;
use std::sync::mpsc::sync_channel;
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use arc_swap::ArcSwap;
use control_core::{Controller, Mode};
use tokio::net::TcpListener;

use crate::config::Config;
use crate::core::control::{
    COMMAND_QUEUE, ControlLoop, EVENT_QUEUE, LoopFlags, LoopParams, LoopReport, Snapshot,
};
use crate::core::devices::{Devices, HandSink, SimControl, SimHand};
use crate::core::lease::Lease;
use crate::core::metrics::Metrics;
use crate::core::ops::{Operations, Settings};
use crate::http::auth::{Access, HostAllowList};
use crate::http::state::{AppState, Clients, Shared, TelemetrySource, event_sink};

/// What to start.
pub struct Options {
    /// The configuration (already validated).
    pub config: Config,
    /// Operator token.
    pub token: Option<String>,
    /// The mode to start in before `[mode]` applies (drive `full` in `--sim`).
    pub base_mode: Mode,
}

/// A running gateway.
pub struct Running {
    /// Where it listens.
    pub addr: SocketAddr,
    /// Its shared state.
    pub shared: AppState,
    control: Option<JoinHandle<LoopReport>>,
    recorder: Option<JoinHandle<()>>,
    /// Keeps the camera's source running until the gateway stops.
    camera: Option<Box<dyn Send>>,
    server: tokio::task::JoinHandle<()>,
    telemetry: tokio::task::JoinHandle<()>,
    dead_man: tokio::task::JoinHandle<()>,
    shutdown: tokio::sync::watch::Sender<bool>,
}

/// Refuse a non-loopback bind without a token.
pub fn check_bind(bind: &SocketAddr, token: Option<&str>) -> anyhow::Result<()> {
    if bind.ip().is_loopback() {
        return Ok(());
    }
    match token.filter(|t| !t.is_empty()) {
        None => anyhow::bail!(
            "refusing to listen on {bind} without an operator token: anyone on the network could drive the car. \
             Set --token (or TELEOP_TOKEN, or server.token; `teleop-gateway token` prints a fresh one), or bind to 127.0.0.1"
        ),
        Some(t) if t.chars().count() < MIN_TOKEN_CHARS => anyhow::bail!(
            "refusing to listen on {bind} with a {}-character operator token: on a network it must have at least \
             {MIN_TOKEN_CHARS} characters (`teleop-gateway token` prints a fresh random one)",
            t.chars().count()
        ),
        Some(_) => Ok(()),
    }
}

/// The shortest operator token accepted on a non-loopback bind: a short
/// one is found by guessing even at the throttled rate.
pub const MIN_TOKEN_CHARS: usize = 16;

/// A fresh operator token: 32 random bytes as 64 hex digits (256 bits).
pub fn fresh_token() -> anyhow::Result<String> {
    let mut b = [0u8; 32];
    getrandom::fill(&mut b).map_err(|e| anyhow::anyhow!("no randomness from the OS: {e}"))?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

/// Start the loop on `devices` and serve the API on `listener`.
pub async fn start(
    opts: Options,
    devices: Devices,
    sim: Option<Arc<dyn SimControl>>,
    listener: TcpListener,
) -> anyhow::Result<Running> {
    let config = &opts.config;
    // What `hand` messages move: the virtual handle, else the simulated hand.
    let hand_sink = devices.hand.clone().or_else(|| {
        sim.clone()
            .filter(|s| s.drives_hand())
            .map(|s| Arc::new(SimHand(s)) as Arc<dyn HandSink>)
    });
    let token = opts.token.clone().filter(|t| !t.is_empty());
    let addr = listener.local_addr().context("listener address")?;
    check_bind(&addr, token.as_deref())?;

    let gains = config.initial_gains()?;
    let mode = config.initial_mode(opts.base_mode)?;
    let mut controller = Controller::new(config.core_config());
    controller
        .set_gains(gains)
        .map_err(|e| anyhow::anyhow!("initial gains: {:?}", e))?;
    controller.set_mode(mode);

    let epoch = Instant::now();
    let snapshot = Arc::new(ArcSwap::from_pointee(Snapshot::initial(&controller)));
    let flags = Arc::new(LoopFlags::default());
    let metrics = Arc::new(Metrics::default());
    let (cmd_tx, cmd_rx) = sync_channel(COMMAND_QUEUE);
    let (event_tx, event_rx) = sync_channel(EVENT_QUEUE);
    crate::core::safety::register_stopper(devices.stopper.clone());
    let recorder = crate::core::record::spawn(crate::core::record::Context {
        config: config.record.clone(),
        sensors: config.vehicle.sensors.clone(),
        config_toml: config.to_toml_redacted(),
        gains,
        mode,
        epoch_unix_ns: crate::core::record::epoch_unix_ns(epoch),
    })
    .context("starting the recorder thread")?;
    devices.video.set_record(recorder.video);
    if let Some(slot) = &devices.scan_record {
        let _ = slot.set(recorder.scan);
    }

    let control = ControlLoop {
        controller,
        arm: devices.arm,
        vehicle: devices.vehicle,
        params: LoopParams {
            rate_hz: config.control.rate_hz,
            spin: Duration::from_micros(config.control.spin_us),
            realtime: config.control.realtime,
            priority: config.control.realtime_priority,
            max_dt_s: config.control.max_dt_s,
            cpu: usize::try_from(config.control.cpu).ok(),
        },
        flags: flags.clone(),
        metrics: metrics.clone(),
        snapshot: snapshot.clone(),
        commands: cmd_rx,
        events: event_tx,
        epoch,
        record: Some(recorder.tap),
    }
    .spawn()
    .context("starting the control loop thread")?;

    let limits = crate::http::Limits::default().fit(crate::http::raise_nofile_limit());
    // The shared ring only has to cover scheduling hiccups of the
    // forwarders; each client's own bound is `ws_buffer_frames`.
    let (outgoing, _) = tokio::sync::broadcast::channel(64);
    let ops = Arc::new(Operations {
        snapshot,
        commands: cmd_tx,
        flags,
        metrics: metrics.clone(),
        lease: Lease::new(Duration::from_secs_f64(config.server.lease_timeout_s)),
        settings: tokio::sync::Mutex::new(Settings { gains, mode }),
        stopper: devices.stopper,
        sensors: config.vehicle.sensors.clone(),
        rate_hz: config.control.rate_hz,
        q_home: config.arm.q_home,
        signs: config.arm.signs(),
        sim,
        epoch,
        record: recorder.status,
        whatif: crate::core::whatif::WhatIf::new(
            config.arm.force_limit,
            usize::try_from(config.control.cpu).ok(),
        ),
        events: event_sink(outgoing.clone()),
        hand_sink,
        input: config.input.device,
        hand_watch: Mutex::default(),
    });
    let shared = Arc::new(Shared {
        ops: ops.clone(),
        access: Access::new(
            token,
            config.server.allowed_origins.clone(),
            HostAllowList::new(addr, &config.server.allowed_hosts),
            metrics,
        ),
        clients: Arc::new(Clients::new(
            limits.max_ws_clients as u64,
            config.server.ws_buffer_frames,
            config.video.max_viewers,
        )),
        outgoing,
        telemetry: TelemetrySource {
            hz: config.server.telemetry_hz,
            geometry: config.core_config().geometry,
            rates: Mutex::default(),
            scan: devices.scan,
        },
        video: devices.video,
        estop_udp: OnceLock::new(),
    });
    // The signal thread's e-stop (weak: it must not keep a stopped gateway alive).
    let weak = Arc::downgrade(&ops);
    crate::core::safety::register_estop(Arc::new(move || {
        if let Some(s) = weak.upgrade() {
            s.estop();
        }
    }));
    if let Some(at) = config.server.estop_udp {
        let bound = crate::core::estop::spawn(at, Arc::downgrade(&ops))
            .with_context(|| format!("cannot listen for e-stop datagrams on {at}"))?;
        let _ = shared.estop_udp.set(bound);
        tracing::info!(addr = %bound, "e-stop datagrams (ESTOP) latch the e-stop");
    }
    let telemetry = tokio::spawn(crate::http::telemetry::run(shared.clone(), event_rx));
    let dead_man = tokio::spawn(hand_dead_man(shared.clone()));
    let (shutdown, shutdown_rx) = tokio::sync::watch::channel(false);
    let app = crate::http::api::app(shared.clone());
    let server = tokio::spawn(crate::http::serve(
        listener,
        app,
        limits,
        shared.metrics.clone(),
        shutdown_rx,
    ));
    Ok(Running {
        addr,
        shared,
        control: Some(control),
        recorder: Some(recorder.thread),
        camera: devices.camera,
        server,
        telemetry,
        dead_man,
        shutdown,
    })
}

/// Let go of the hand (simulated or virtual) when its client falls silent
/// ([`crate::core::ops::HAND_TIMEOUT`]); checked every 50 ms.
async fn hand_dead_man(shared: AppState) {
    if shared.hand_sink.is_none() {
        return;
    }
    let mut tick = tokio::time::interval(Duration::from_millis(50));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tick.tick().await;
        shared.hand_dead_man(None, Instant::now());
    }
}

impl Running {
    /// Stop serving, stop the loop (which zeroes the outputs), and return its report.
    pub async fn stop(mut self) -> Option<LoopReport> {
        // Latch first (a no-op if the signal thread has): zero goes out now.
        self.shared.estop();
        self.shared
            .flags
            .stop
            .store(true, std::sync::atomic::Ordering::SeqCst);
        (self.shared.stopper)();
        let _ = self.shutdown.send(true);
        let report = match self.control.take() {
            Some(h) => tokio::task::spawn_blocking(move || h.join().ok())
                .await
                .ok()
                .flatten(),
            None => None,
        };
        // The camera's thread stops here; the video hub's tap into the recorder goes with the state.
        drop(self.camera.take());
        // The loop held the recorder's queue: with it gone, the writer
        // drains what is left and closes the file.
        if let Some(h) = self.recorder.take() {
            let _ = tokio::task::spawn_blocking(move || h.join()).await;
        }
        // Connections that do not close by themselves (open WebSockets) are cut.
        let _ = tokio::time::timeout(Duration::from_secs(2), &mut self.server).await;
        self.server.abort();
        self.telemetry.abort();
        self.dead_man.abort();
        report
    }

    /// Whether the loop thread is still running.
    pub fn loop_alive(&self) -> bool {
        self.control.as_ref().is_some_and(|h| !h.is_finished())
    }
}

/// Serve `devices` and `rig` on a free loopback port with drive `full` and
/// no token, as `--sim` does: the in-process gateway of tests and benchmarks.
#[cfg(feature = "sim")]
pub async fn serve_loopback(
    devices: Devices,
    rig: Arc<crate::core::devices::sim::SimRig>,
    config: Config,
) -> anyhow::Result<Running> {
    let listener = crate::http::accept::listen(std::net::SocketAddr::from(([127, 0, 0, 1], 0)))?;
    start(
        Options {
            config,
            token: None,
            base_mode: crate::core::devices::sim::mode(),
        },
        devices,
        Some(rig),
        listener,
    )
    .await
}
