//! What the control loop needs from the hardware links, whatever drives them,
//! and which devices this run uses.
//!
//! The drivers run their own I/O threads; these handles only read the newest
//! sample and hand over the next output, so a tick never waits on I/O.
//!
//! # Layout
//! - here: the loop's view of a link ([`ArmPort`], [`VehiclePort`], [`Devices`]),
//!   the API's view of a simulated rig ([`SimControl`]), and [`build`].
//! - [`hardware`]: the real drivers behind those traits.
//! - [`virtual_handle`]: `[input] device = "browser"`, the handle the dashboard moves.
//! - `sim` (feature `sim`, on by default): the emulators the drivers talk to in `--sim`.

pub mod hardware;
#[cfg(feature = "sim")]
pub mod sim;
mod status;
pub mod virtual_handle;

use std::sync::Arc;

use control_core::params::MAX_SENSORS;
use control_core::{Mode, VehicleCommand};
use serde_json::Value;

use crate::cli::{Cli, SimHuman};
use crate::config::{Config, InputDevice};
pub use status::{DROP_REASONS, DropReason, MotorFigures, PortStatus, RxDropped};

/// The newest reading of the arm.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ArmSample {
    /// Joint angles, rad.
    pub q: [f64; 3],
    /// Joint rates, rad/s.
    pub qd: [f64; 3],
    /// The slowest joint speeds, rad/s, that explain the newest step by the
    /// gateway's own clock (`drivers::arm::session::ArmReading::step_rate`).
    pub step_rate: [f64; 3],
    /// Grip: held, released, or `None` when the sensor's signal is lost.
    pub grip: Option<bool>,
}

/// The newest telemetry of the car.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CarSample {
    /// Accelerometer, body frame, specific force, m/s².
    pub acc: [f64; 3],
    /// Gyro, rad/s.
    pub gyro: [f64; 3],
    /// Ranges, m; the first `n_ranges` are valid.
    pub ranges: [f64; MAX_SENSORS],
    /// How many ranges the car sent.
    pub n_ranges: usize,
    /// Measured speed, m/s, when the car has an encoder.
    pub wheel_speed: Option<f64>,
}

impl Default for CarSample {
    fn default() -> Self {
        Self {
            acc: [0.0, 0.0, control_core::params::G],
            gyro: [0.0; 3],
            ranges: [f64::MAX; MAX_SENSORS],
            n_ranges: 0,
            wheel_speed: None,
        }
    }
}

/// The arm link as the loop sees it (a port of the loop; `drivers::arm::link::ArmLink`
/// is one driver behind it).
pub trait ArmPort: Send {
    /// The newest sample (the same one again if nothing new came).
    fn latest(&mut self) -> Option<ArmSample>;
    /// Link health now.
    fn health(&mut self) -> PortStatus;
    /// Hand over motor duties (−1…1) and whether the motors are enabled; never blocks.
    fn send_pwm(&mut self, pwm: [f64; 3], enable: bool);
    /// A fault the arm's motor controllers report (Roboclaws); `None` when they drive fine or
    /// the Teensy drives the motors.
    fn motor_fault(&mut self) -> Option<control_core::ArmMotorFault> {
        None
    }
}

/// The vehicle link as the loop sees it (a port of the loop; the drivers'
/// `VehicleLink` and `Ros2VehicleLink` are drivers behind it).
pub trait VehiclePort: Send {
    /// The newest telemetry (the same one again if nothing new came).
    fn latest(&mut self) -> Option<CarSample>;
    /// Link health now.
    fn health(&mut self) -> PortStatus;
    /// Hand over the command, flagged as an e-stop when latched; never blocks.
    fn send(&mut self, cmd: VehicleCommand, estop: bool);
    /// Another writer on a topic of the car's (the ROS 2 link); `None` on links that cannot have one.
    fn intrusion(&mut self) -> Option<control_core::VehicleIntrusion> {
        None
    }
}

/// Sends the zero command to the car and zero duty to the arm from any thread
/// (e-stop fast path, panic hook, shutdown). Must not block for long.
pub type Stopper = Arc<dyn Fn() + Send + Sync>;

/// Most lidar points a telemetry frame carries (what a canvas needs).
pub const SCAN_POINTS: usize = 180;

/// The newest lidar scan as `[bearing rad, range m]` points, at most
/// [`SCAN_POINTS`] (read by the telemetry task, never by the loop).
pub type ScanSource = Arc<dyn Fn() -> Option<Vec<[f32; 2]>> + Send + Sync>;

/// `points` cut to at most `max`: each kept point is the nearest return of
/// its run of neighbours, so decimation never hides an obstacle.
pub fn decimate(points: &[(f32, f32)], max: usize) -> Vec<[f32; 2]> {
    let k = points.len().div_ceil(max.max(1)).max(1);
    points
        .chunks(k)
        .filter_map(|c| {
            c.iter()
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|&(b, r)| [b, r])
        })
        .collect()
}

/// The links the loop runs on, plus the out-of-band zeroing path.
pub struct Devices {
    /// Arm link.
    pub arm: Box<dyn ArmPort>,
    /// Vehicle link.
    pub vehicle: Box<dyn VehiclePort>,
    /// Zeroes both links from outside the loop.
    pub stopper: Stopper,
    /// The car's lidar, when its link has one (the ROS 2 link).
    pub scan: Option<ScanSource>,
    /// The camera's frames (empty, "no camera", until a source is attached).
    pub video: Arc<crate::core::video::VideoHub>,
    /// What keeps the camera's source running (its thread stops when this is dropped).
    pub camera: Option<Box<dyn Send>>,
    /// Where the car's lidar scans go to be recorded, once the recorder runs (the ROS 2 link).
    pub scan_record: Option<Arc<std::sync::OnceLock<crate::core::record::ScanTap>>>,
    /// What the dashboard's hand targets move: the virtual handle
    /// (`[input] device = "browser"`); `None` with the arm (the simulated
    /// hand of `--sim-human browser` is reached through [`SimControl`]).
    pub hand: Option<Arc<dyn HandSink>>,
}

/// Where the handle should go: the simulated hand's target
/// (`--sim-human browser`) or the virtual handle's (`[input] device = "browser"`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandTarget {
    /// Joint offsets from home, rad.
    pub target: [f64; 3],
    /// Whether the hand grips (the dead-man: held button, key or on-screen hold).
    pub grip: bool,
}

/// A hand that hears nothing for this long lets go (the page streams its
/// target at 30 Hz while it grips).
pub const HAND_TIMEOUT: std::time::Duration = std::time::Duration::from_millis(500);

/// Something the dashboard's `{"type":"hand"}` messages move.
pub trait HandSink: Send + Sync {
    /// The newest target, already checked finite and in range.
    fn set_hand(&self, target: HandTarget);
}

/// The simulated hand of `--sim-human browser`, as a [`HandSink`].
pub struct SimHand(pub Arc<dyn SimControl>);

impl HandSink for SimHand {
    fn set_hand(&self, target: HandTarget) {
        self.0.set_hand(target);
    }
}

/// What the API offers of a simulated rig (`--sim`): the world, its ground
/// truth, the simulated hand, and the test hooks. The rig behind it owns its
/// emulators, so they live exactly as long as the gateway holding it.
pub trait SimControl: Send + Sync {
    /// Who holds the simulated handle (`--sim-human`).
    fn human(&self) -> SimHuman;
    /// The world, as served by `/api/scene`.
    fn scene(&self) -> &Value;
    /// Ground truth of the car: pose `[x, y, θ]` and forward speed, m/s.
    fn truth(&self) -> ([f64; 3], f64);
    /// Whether the API drives the simulated hand (`--sim-human browser`).
    fn drives_hand(&self) -> bool;
    /// Move the simulated hand; ignored unless [`drives_hand`](Self::drives_hand).
    fn set_hand(&self, target: HandTarget);
    /// Silence the simulated car's UDP endpoint for good (test hook).
    fn kill_vehicle(&self);
}

/// Devices, the simulated rig in `--sim`, and the mode to start from (before `[mode]`).
pub struct Rig {
    /// The links the loop runs on.
    pub devices: Devices,
    /// The simulated rig, `None` on hardware.
    pub sim: Option<Arc<dyn SimControl>>,
    /// The mode before `[mode]` applies.
    pub base_mode: Mode,
}

/// The devices of this run: the real drivers on hardware, or the simulator
/// behind the same drivers in `--sim`.
///
/// In `--sim` the drive starts `full`, so the demo moves as soon as the
/// handle is held at home; on hardware it starts `disabled`, and an operator
/// enables it with `PUT /api/mode`. The configured sensors are replaced by
/// the simulated car's (same order and bearings as the defaults).
pub fn build(cli: &Cli, config: &mut Config) -> anyhow::Result<Rig> {
    check_input(cli, config)?;
    if cli.sim {
        return build_sim(cli, config);
    }
    Ok(Rig {
        devices: hardware::devices(config)?,
        sim: None,
        base_mode: Mode::default(),
    })
}

/// Refuse what cannot go together with `[input] device = "browser"`: a
/// scripted simulated hand would hold an arm that is not there.
pub fn check_input(cli: &Cli, config: &Config) -> anyhow::Result<()> {
    if config.input.device == InputDevice::Browser && cli.sim_human == SimHuman::Script {
        anyhow::bail!(
            "--sim-human script cannot drive with [input] device = \"browser\": \
             the dashboard holds the handle in browser mode, and there is no simulated arm for a script to hold. \
             Drop --sim-human script, or set [input] device = \"arm\""
        );
    }
    Ok(())
}

/// The virtual handle of `[input] device = "browser"`, and the sink the API moves it through.
pub fn virtual_handle(config: &Config) -> (Box<dyn ArmPort>, Arc<dyn HandSink>) {
    let input = virtual_handle::HandInput::default();
    let handle = virtual_handle::VirtualHandle::new(
        input.clone(),
        config.arm.q_home,
        config.arm.joint_limits_rad,
    )
    .within_joint_speed(config.arm.max_joint_speed_rad_s);
    (Box::new(handle), Arc::new(input))
}

#[cfg(feature = "sim")]
fn build_sim(cli: &Cli, config: &mut Config) -> anyhow::Result<Rig> {
    sim::align_sensors(config);
    if cli.sim_arm == crate::cli::SimArm::Roboclaw {
        config.arm.motors = crate::config::Motors::Roboclaw;
        // The [arm.roboclaw] keys are in use now: check them as a file that said so would be.
        config.validate()?;
    }
    let (devices, rig) = sim::start_with(
        config,
        cli.sim_human,
        cli.sim_scene.as_deref(),
        cli.sim_vehicle,
        cli.sim_delay_ms,
    )?;
    Ok(Rig {
        devices,
        sim: Some(rig),
        base_mode: sim::mode(),
    })
}

#[cfg(not(feature = "sim"))]
fn build_sim(_: &Cli, _: &mut Config) -> anyhow::Result<Rig> {
    anyhow::bail!(
        "--sim: this teleop-gateway was built without the simulator \
         (cargo feature `sim`, on by default); rebuild without --no-default-features to use it"
    )
}

#[cfg(all(test, not(feature = "sim")))]
mod tests {
    use clap::Parser as _;

    use super::*;

    #[test]
    fn sim_without_the_feature_is_a_clear_error() {
        let cli = Cli::parse_from(["teleop-gateway", "--sim"]);
        let err = build(&cli, &mut Config::default())
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(err.contains("built without the simulator"), "{err}");
    }
}

#[cfg(test)]
mod input_tests {
    use clap::Parser as _;

    use super::*;

    #[test]
    fn browser_input_with_a_scripted_hand_is_refused_naming_both() {
        let mut config = Config::default();
        config.input.device = InputDevice::Browser;
        let cli = Cli::parse_from(["teleop-gateway", "--sim", "--sim-human", "script"]);
        let e = check_input(&cli, &config)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            e.contains("--sim-human script") && e.contains("[input] device = \"browser\""),
            "{e}"
        );
        for args in [
            &["teleop-gateway", "--sim"][..],
            &["teleop-gateway", "--sim", "--sim-human", "idle"][..],
        ] {
            assert!(check_input(&Cli::parse_from(args), &config).is_ok());
        }
        config.input.device = InputDevice::Arm;
        assert!(check_input(&cli, &config).is_ok());
    }
}

#[cfg(test)]
mod scan_tests {
    use super::*;

    #[test]
    fn decimation_keeps_the_nearest_return_of_each_run() {
        let points: Vec<(f32, f32)> = (0..360).map(|i| (i as f32, 5.0)).collect();
        let mut near = points.clone();
        near[100].1 = 0.4;
        let d = decimate(&near, SCAN_POINTS);
        assert_eq!(d.len(), 180);
        assert!(
            d.contains(&[100.0, 0.4]),
            "the obstacle survives decimation"
        );
        assert_eq!(decimate(&points[..10], SCAN_POINTS).len(), 10);
        assert!(decimate(&[], SCAN_POINTS).is_empty());
    }
}
