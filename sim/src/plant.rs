//! What the protocol emulators (`emu`) need from a simulated device.
//!
//! The emulators speak the wire protocols; the plants do the physics. Keeping
//! the seam here lets each side be built and tested on its own.

use control_core::VehicleCommand;

/// A simulated arm as its Teensy firmware sees it.
pub trait ArmPlant: Send {
    /// Advance the physics by `dt` seconds with these motor duties (−1…1) applied.
    fn step(&mut self, duty: [f64; 3], dt: f64);
    /// Encoder counts on each motor shaft (×4 quadrature), as the firmware reads them.
    fn encoder_counts(&self) -> [i32; 3];
    /// Raw grip-sensor reading (10-bit ADC, 0…1023), or `None` when it is unplugged.
    fn grip_raw(&self) -> Option<u16>;
}

/// A simulated car as its on-board computer sees it.
pub trait CarPlant: Send {
    /// A valid command arrived at simulated time `now` (seconds).
    fn command(&mut self, cmd: VehicleCommand, now: f64);
    /// Advance the physics by `dt` seconds; `now` is the time after the step.
    /// The car's own failsafe (brake when commands stop) acts here.
    fn step(&mut self, now: f64, dt: f64);
    /// Accelerometer (specific force, body frame, m/s²) and gyro (rad/s).
    fn imu(&mut self) -> ([f64; 3], [f64; 3]);
    /// Range of each distance sensor, m, written into `out`; returns how many.
    fn ranges(&mut self, out: &mut [f64]) -> usize;
    /// Measured wheel speed, m/s, if the car has an encoder.
    fn wheel_speed(&self) -> Option<f64>;
    /// One lidar revolution into `out` (one range per beam, `+inf` for no
    /// return) and the scanner's geometry, if the car has a lidar.
    fn scan(&mut self, out: &mut Vec<f32>) -> Option<crate::lidar::Lidar> {
        out.clear();
        None
    }
}
