//! What the control loop needs from the hardware links, whatever drives them.
//!
//! The drivers run their own I/O threads; these handles only read the newest
//! sample and hand over the next output, so a tick never waits on I/O.

use std::sync::Arc;

use control_core::VehicleCommand;
use control_core::params::MAX_SENSORS;

/// The newest reading of the arm.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ArmSample {
    /// Joint angles, rad.
    pub q: [f64; 3],
    /// Joint rates, rad/s.
    pub qd: [f64; 3],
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

/// How a link is doing.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LinkHealth {
    /// Valid frames arrive in time.
    pub up: bool,
    /// Valid frames received so far.
    pub frames: u64,
    /// Valid frames per second lately.
    pub frames_per_s: f64,
    /// Received frames dropped so far, per reason (their sum is the dashboard's figure).
    pub rx_dropped: crate::metrics::RxDropped,
    /// Outgoing frames the driver failed to send so far.
    pub send_errors: u64,
    /// Time since the last valid frame, s (`f64::INFINITY` before the first);
    /// for the vehicle, the last valid telemetry.
    pub age_s: f64,
    /// The network's round trip, s, where the link measures one (`None` before the first).
    pub rtt_s: Option<f64>,
}

/// The arm link as the loop sees it.
pub trait ArmLink: Send {
    /// The newest sample (the same one again if nothing new came).
    fn latest(&mut self) -> Option<ArmSample>;
    /// Link health now.
    fn health(&mut self) -> LinkHealth;
    /// Hand over motor duties (−1…1) and whether the motors are enabled; never blocks.
    fn send_pwm(&mut self, pwm: [f64; 3], enable: bool);
}

/// The vehicle link as the loop sees it.
pub trait VehicleLink: Send {
    /// The newest telemetry (the same one again if nothing new came).
    fn latest(&mut self) -> Option<CarSample>;
    /// Link health now.
    fn health(&mut self) -> LinkHealth;
    /// Hand over the command, flagged as an e-stop when latched; never blocks.
    fn send(&mut self, cmd: VehicleCommand, estop: bool);
}

/// Sends the zero command to the car and zero duty to the arm from any thread
/// (e-stop fast path, panic hook, shutdown). Must not block for long.
pub type Stopper = Arc<dyn Fn() + Send + Sync>;

/// The links the loop runs on, plus the out-of-band zeroing path.
pub struct Devices {
    /// Arm link.
    pub arm: Box<dyn ArmLink>,
    /// Vehicle link.
    pub vehicle: Box<dyn VehicleLink>,
    /// Zeroes both links from outside the loop.
    pub stopper: Stopper,
}
