//! `--sim`: the simulated arm and car, reached through the real drivers.
//!
//! ```text
//!  sim::HeldArm (arm + hand) ◄── sim::emu::Firmware ══ pty ══ drivers ArmLink ──┐
//!                                                                               ├─ control loop
//!  sim::Car (+ scene)        ◄── sim::emu::CarEndpoint ◄─ UDP 127.0.0.1 ─► drivers VehicleLink ─┘
//! ```
//!
//! The gateway opens the pty's slave path and the endpoint's UDP port
//! exactly as it would open a Teensy and a car, so `--sim` exercises the same
//! protocol code as the hardware.

use std::net::SocketAddr;
use std::path::Path;
use std::sync::{Arc, Mutex};

use anyhow::Context as _;
use drivers::vehicle::auth::Key;
use sim::arm::ArmParams;
use sim::car::{Car, CarParams};
use sim::emu::car::{CarEndpoint, CarEndpointConfig};
use sim::emu::firmware::{Firmware, FirmwareConfig};
use sim::human::{Demo, ExternalHand, HandParams, Human, Script};
use sim::scene::Scene;
use sim::simulation::HeldArm;

use crate::cli::SimHuman;
use crate::config::{Config, SensorConfig};
use crate::devices::Devices;
use crate::state::{HandTarget, SimHooks};

/// The simulated devices, the hooks the API offers in `--sim`.
pub struct SimRig {
    /// Devices for the loop (real drivers on the emulators).
    pub devices: Devices,
    /// `/api/scene`, ground truth, the hand, the kill switch.
    pub hooks: SimHooks,
}

impl SimRig {
    /// Serve this rig on a free loopback port with drive `full` and no token,
    /// as `--sim` does: the in-process gateway of tests and benchmarks.
    pub async fn serve_loopback(self, config: Config) -> anyhow::Result<crate::gateway::Running> {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        crate::gateway::start(
            crate::gateway::Options {
                config,
                token: None,
                base_mode: control_core::Mode {
                    drive: control_core::Drive::Full,
                    ..control_core::Mode::default()
                },
            },
            self.devices,
            Some(self.hooks),
            listener,
        )
        .await
    }
}

/// Make the configured sensors those of the simulated car.
pub fn align_sensors(config: &mut Config, car: &CarParams) {
    let threshold = config.vehicle.sensors.first().map_or(0.5, |s| s.threshold);
    config.vehicle.sensors = car
        .sensors
        .iter()
        .map(|u| SensorConfig {
            bearing: u.bearing,
            threshold,
            max_range: u.max_range,
        })
        .collect();
}

/// Start the emulators and connect the drivers to them.
pub fn start(config: &Config, human: SimHuman, scene: Option<&Path>) -> anyhow::Result<SimRig> {
    start_via(config, human, scene, Ok)
}

/// As [`start`], with the drivers sent to `via(car endpoint address)` instead
/// (benchmarks put a UDP tap there to timestamp what leaves the gateway).
pub fn start_via(
    config: &Config,
    human: SimHuman,
    scene: Option<&Path>,
    via: impl FnOnce(SocketAddr) -> anyhow::Result<SocketAddr>,
) -> anyhow::Result<SimRig> {
    let scene = match scene {
        Some(path) => Scene::by_name_or_path(&path.to_string_lossy())
            .map_err(|e| anyhow::anyhow!("--sim-scene: {e}"))?,
        None => Scene::indoor(),
    };
    let mut car = Car::new(CarParams::default(), scene.clone(), 1);
    let probe = car.probe();
    let external = ExternalHand::default();
    let script = match human {
        // The paper's drive-then-release cycle, looping, by a human who
        // watches the car and drives it back toward its start, so the demo
        // keeps moving without ending against a wall.
        SimHuman::Script => {
            Script::Demo(Demo::watching_with_signs(probe.clone(), config.arm.signs()))
        }
        SimHuman::Idle => Script::Idle,
        SimHuman::Browser => Script::External(external.clone()),
    };
    let arm = HeldArm::new(
        ArmParams::default(),
        Human {
            params: HandParams::default(),
            script,
            q_home: config.arm.q_home,
        },
    );
    let firmware = Firmware::spawn(arm, FirmwareConfig::default())
        .context("starting the arm firmware emulator")?;
    let pty = firmware
        .path()
        .context("the firmware emulator has no pty")?;

    // A fresh key every run, shared by the simulated car and the gateway only.
    let (_, key) = Key::generate().context("no randomness for the vehicle key")?;
    let endpoint = CarEndpoint::spawn(
        car,
        CarEndpointConfig {
            bind: SocketAddr::from(([127, 0, 0, 1], 0)),
            key: key.clone(),
            link_id: config.vehicle.link_id,
            ..CarEndpointConfig::default()
        },
    )
    .context("starting the car endpoint")?;
    let car_addr = via(endpoint.local_addr())?;

    let mut vehicle = crate::hardware::vehicle_config(config, car_addr, key);
    vehicle.bind = SocketAddr::from(([127, 0, 0, 1], 0));
    let devices = crate::hardware::connect(crate::hardware::arm_config(config, &pty), vehicle)
        .context("connecting the drivers to the emulators")?;
    tracing::info!(pty = %pty.display(), car = %car_addr, scene = %scene.name, "simulated arm and car started");

    let endpoint = Arc::new(Mutex::new(Some(endpoint)));
    let kill = endpoint.clone();
    let stats = endpoint.clone();
    let firmware = Arc::new(firmware);
    let hand = matches!(human, SimHuman::Browser).then(|| {
        let h = external.clone();
        Box::new(move |t: HandTarget| {
            h.set(t.target, t.grip);
        }) as Box<dyn Fn(HandTarget) + Send + Sync>
    });
    let hooks = SimHooks {
        human,
        scene: serde_json::to_value(&scene).unwrap_or_default(),
        truth: Box::new(move || {
            // The firmware and endpoint live as long as this closure (the gateway).
            let _alive = (&firmware, &endpoint);
            let t = probe.get();
            (t.pose, t.v)
        }),
        hand,
        car_stats: Box::new(move || {
            let g = stats.lock().unwrap_or_else(|p| p.into_inner());
            g.as_ref().map(|e| e.stats())
        }),
        kill_vehicle: Box::new(move || {
            let taken = kill
                .lock()
                .map(|mut g| g.take())
                .unwrap_or_else(|p| p.into_inner().take());
            if let Some(e) = taken {
                e.stop();
            }
        }),
    };
    Ok(SimRig { devices, hooks })
}
