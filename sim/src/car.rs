//! The car: a kinematic bicycle (spec §1) with ESC and servo lags, limits,
//! an IMU, ultrasonic range sensors against a [`Scene`], and its own failsafe.
//!
//! - **Motion**: the commanded speed passes a first-order lag (the ESC and
//!   drivetrain, `τ_v`) with acceleration and braking limits, plus rolling
//!   resistance while the command is zero (so a stop ends); the steering a
//!   first-order lag (the servo, `τ_φ`) with a slew limit. Then
//!   `ω = v·tan φ / L` (eq 1) and the pose follows eqs 3–4, integrated along
//!   the exact arc over the step. The pose is the rear-axle centre.
//! - **IMU** (eq 2): specific force in the body frame, `a_x = v̇`,
//!   `a_y = ω·v`, `a_z = +g` on level ground, plus a per-axis bias drawn once
//!   from the seeded RNG and white noise each step; the gyro likewise.
//! - **Ultrasonic sensors**: each has a mount point and bearing on the body,
//!   a cone, a maximum range and an update rate. A reading is the distance
//!   to the nearest surface anywhere in the cone (the first echo; computed
//!   exactly, not by sampling rays), plus noise; no echo reads the maximum
//!   range. Readings are
//!   held between updates; sensors fire in turn, not all at once, so they do
//!   not hear each other.
//! - **Failsafe**: when no command arrived for `failsafe_timeout`, the car
//!   brakes to zero and centres the wheels by itself, whatever the ground
//!   station does. It starts engaged: no command, no motion.
//! - **Collisions**: the body is a circle; a step that would bring it into a
//!   wall is not taken and the speed drops to zero (a bumper, counted); the
//!   IMU reads that as a deceleration spread over `crash_time`.

use control_core::VehicleCommand;
use control_core::params::G;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::{Arc, Mutex};

use crate::plant::CarPlant;
use crate::scene::{Scene, Segment, clearance, cone_cast};

/// One ultrasonic range sensor on the car.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ultrasonic {
    /// Axis bearing from the car's forward axis, rad, left positive.
    pub bearing: f64,
    /// Mount point in the body frame `[x, y]`, m, from the rear axle.
    pub mount: [f64; 2],
    /// Half-angle of the beam, rad.
    pub half_cone: f64,
    /// Farthest echo, m; no echo reads this.
    pub max_range: f64,
    /// Nearest measurable distance, m.
    pub min_range: f64,
    /// Readings per second.
    pub rate_hz: f64,
    /// Standard deviation of the range noise, m.
    pub noise: f64,
}

impl Ultrasonic {
    /// An HC-SR04-like sensor: 15° half-cone, 4 m, 20 Hz, 5 mm noise.
    pub fn hc_sr04(bearing: f64, mount: [f64; 2]) -> Self {
        Self {
            bearing,
            mount,
            half_cone: 15f64.to_radians(),
            max_range: 4.0,
            min_range: 0.02,
            rate_hz: 20.0,
            noise: 0.005,
        }
    }
}

/// IMU noise and bias model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImuParams {
    /// Accelerometer white noise, m/s² (standard deviation per sample).
    pub accel_noise: f64,
    /// Standard deviation of the per-axis accelerometer bias, m/s².
    pub accel_bias: f64,
    /// Gyro white noise, rad/s.
    pub gyro_noise: f64,
    /// Standard deviation of the per-axis gyro bias, rad/s.
    pub gyro_bias: f64,
}

impl Default for ImuParams {
    /// A hobby-grade MEMS IMU at about 1 kHz.
    fn default() -> Self {
        Self {
            accel_noise: 0.05,
            accel_bias: 0.02,
            gyro_noise: 0.005,
            gyro_bias: 0.002,
        }
    }
}

/// Everything that defines the car.
#[derive(Clone, Debug, PartialEq)]
pub struct CarParams {
    /// Wheelbase `L`, m (Traxxas X-Maxx).
    pub wheelbase: f64,
    /// Time constant of the speed response (ESC + drivetrain), s.
    pub speed_tau: f64,
    /// Time constant of the steering servo, s.
    pub steer_tau: f64,
    /// Top forward speed, m/s.
    pub v_max: f64,
    /// Top reverse speed, m/s (positive number).
    pub v_reverse_max: f64,
    /// Steering limit, rad.
    pub steer_max: f64,
    /// Servo slew limit, rad/s.
    pub steer_rate: f64,
    /// Largest acceleration the drivetrain gives, m/s².
    pub accel_max: f64,
    /// Largest braking deceleration, m/s².
    pub brake_max: f64,
    /// Rolling resistance while the command is zero, m/s²: it ends the
    /// lag's exponential tail, so a car told to stop comes to rest.
    pub rolling_decel: f64,
    /// Brake to zero when no command came for this long, s.
    pub failsafe_timeout: f64,
    /// Radius of the body circle for collisions, m.
    pub radius: f64,
    /// Centre of that circle ahead of the rear axle, m.
    pub body_center: f64,
    /// A crash stops the car within one step, but the IMU reads the bumper's
    /// deceleration spread over this long, s (not an impulse of `v/dt`).
    pub crash_time: f64,
    /// Whether a wheel encoder reports speed.
    pub wheel_encoder: bool,
    /// IMU model.
    pub imu: ImuParams,
    /// Range sensors.
    pub sensors: Vec<Ultrasonic>,
    /// The 2D lidar, if fitted (read only through `CarPlant::scan`).
    pub lidar: Option<crate::lidar::Lidar>,
}

impl Default for CarParams {
    /// An X-Maxx-sized car with front, left, right and rear sensors (the
    /// order and bearings of `control_core::Config::default`).
    fn default() -> Self {
        use std::f64::consts::{FRAC_PI_2, PI};
        Self {
            wheelbase: 0.49,
            speed_tau: 0.25,
            steer_tau: 0.08,
            v_max: 3.0,
            v_reverse_max: 1.5,
            steer_max: 0.4,
            steer_rate: 4.0,
            accel_max: 6.0,
            brake_max: 8.0,
            rolling_decel: 0.15,
            failsafe_timeout: 0.25,
            radius: 0.4,
            body_center: 0.245,
            crash_time: 0.02,
            wheel_encoder: true,
            imu: ImuParams::default(),
            sensors: vec![
                Ultrasonic::hc_sr04(0.0, [0.55, 0.0]),
                Ultrasonic::hc_sr04(FRAC_PI_2, [0.25, 0.2]),
                Ultrasonic::hc_sr04(-FRAC_PI_2, [0.25, -0.2]),
                Ultrasonic::hc_sr04(PI, [-0.12, 0.0]),
            ],
            lidar: Some(crate::lidar::Lidar::rplidar_a2()),
        }
    }
}

/// The car's true state: what the simulator knows and the ground station does not.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct CarTruth {
    /// World pose `[x, y, θ]`, m and rad.
    pub pose: [f64; 3],
    /// Forward speed, m/s.
    pub v: f64,
    /// Steering angle, rad.
    pub steer: f64,
    /// Yaw rate, rad/s.
    pub omega: f64,
    /// Body acceleration without gravity `[a_x, a_y]`, m/s² (eq 2).
    pub accel: [f64; 2],
    /// Path length driven, m.
    pub odometer: f64,
    /// The failsafe is braking.
    pub failsafe: bool,
    /// Steps refused because the body would enter a wall.
    pub collisions: u64,
}

/// A shared view of a running car, for the dashboard's map.
#[derive(Clone, Debug, Default)]
pub struct CarProbe(Arc<Mutex<CarTruth>>);

impl CarProbe {
    /// The latest true state.
    pub fn get(&self) -> CarTruth {
        match self.0.lock() {
            Ok(g) => *g,
            Err(poisoned) => *poisoned.into_inner(),
        }
    }

    fn set(&self, truth: CarTruth) {
        match self.0.lock() {
            Ok(mut g) => *g = truth,
            Err(poisoned) => *poisoned.into_inner() = truth,
        }
    }
}

/// Standard normal samples from a seeded RNG: Marsaglia's polar method, both
/// halves used (exact, and no trigonometry on the hot path).
#[derive(Clone, Debug)]
pub(crate) struct Normal {
    rng: ChaCha8Rng,
    spare: Option<f64>,
}

impl Normal {
    pub(crate) fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            spare: None,
        }
    }

    pub(crate) fn sample(&mut self) -> f64 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        loop {
            let u = 2.0 * self.rng.random::<f64>() - 1.0;
            let v = 2.0 * self.rng.random::<f64>() - 1.0;
            let s = u * u + v * v;
            if s > 0.0 && s < 1.0 {
                let k = (-2.0 * s.ln() / s).sqrt();
                self.spare = Some(v * k);
                return u * k;
            }
        }
    }
}

/// The simulated car.
#[derive(Clone, Debug)]
pub struct Car {
    params: CarParams,
    scene: Scene,
    segments: Vec<Segment>,
    rng: Normal,
    truth: CarTruth,
    /// A lower bound of the body's clearance from every wall, m.
    gap_bound: f64,
    /// `dt` and the lag factors `1 − e^(−dt/τ)` of speed and steering for it.
    lags: (f64, f64, f64),
    cmd: VehicleCommand,
    last_cmd_at: Option<f64>,
    rejected: u64,
    accel_bias: [f64; 3],
    gyro_bias: [f64; 3],
    imu: ([f64; 3], [f64; 3]),
    ranges: Vec<f64>,
    next_reading: Vec<f64>,
    probe: Option<CarProbe>,
    /// The lidar's own noise: scanning never shifts the other sensors' draws.
    lidar_rng: Normal,
}

impl Car {
    /// A car at the scene's start pose, at rest, with its RNG seeded by `seed`.
    pub fn new(params: CarParams, scene: Scene, seed: u64) -> Self {
        let mut rng = Normal::new(seed);
        let accel_bias = std::array::from_fn(|_| params.imu.accel_bias * rng.sample());
        let gyro_bias = std::array::from_fn(|_| params.imu.gyro_bias * rng.sample());
        let n = params.sensors.len();
        let next_reading = (0..n)
            .map(|i| i as f64 / (n as f64 * params.sensors[i].rate_hz.max(1e-3)))
            .collect();
        let ranges = params.sensors.iter().map(|s| s.max_range).collect();
        let truth = CarTruth {
            pose: scene.start,
            failsafe: true,
            ..CarTruth::default()
        };
        Self {
            segments: scene.segments(),
            scene,
            rng,
            truth,
            gap_bound: 0.0,
            lags: (0.0, 0.0, 0.0),
            cmd: VehicleCommand::ZERO,
            last_cmd_at: None,
            rejected: 0,
            accel_bias,
            gyro_bias,
            imu: ([0.0, 0.0, G], [0.0; 3]),
            ranges,
            next_reading,
            probe: None,
            lidar_rng: Normal::new(seed ^ 0x006c_6964_6172),
            params,
        }
    }

    /// The car's parameters.
    pub fn params(&self) -> &CarParams {
        &self.params
    }

    /// The world it drives in.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Its true state.
    pub fn truth(&self) -> CarTruth {
        self.truth
    }

    /// The command in force (zero while the failsafe brakes).
    pub fn command_in_force(&self) -> VehicleCommand {
        if self.truth.failsafe {
            VehicleCommand::ZERO
        } else {
            self.cmd
        }
    }

    /// Commands refused because they were not finite.
    pub fn rejected_commands(&self) -> u64 {
        self.rejected
    }

    /// A handle that follows the true state from another thread.
    pub fn probe(&mut self) -> CarProbe {
        let p = self.probe.get_or_insert_with(CarProbe::default).clone();
        p.set(self.truth);
        p
    }

    /// Put the car at `pose`, at rest.
    pub fn place(&mut self, pose: [f64; 3]) {
        self.truth.pose = pose;
        self.gap_bound = 0.0;
        self.truth.v = 0.0;
        self.truth.steer = 0.0;
    }

    fn advance(&mut self, now: f64, dt: f64) {
        let p = &self.params;
        let failsafe = self
            .last_cmd_at
            .is_none_or(|t| now - t > p.failsafe_timeout);
        let target = if failsafe {
            VehicleCommand::ZERO
        } else {
            self.cmd
        };
        let v_target = target.v.clamp(-p.v_reverse_max, p.v_max);
        let steer_target = target.steer.clamp(-p.steer_max, p.steer_max);
        let v0 = self.truth.v;

        // Exact first-order lag over the step, then the drivetrain's limits:
        // braking toward zero may use `brake_max`, anything else `accel_max`.
        if self.lags.0 != dt {
            self.lags = (
                dt,
                1.0 - (-dt / p.speed_tau).exp(),
                1.0 - (-dt / p.steer_tau).exp(),
            );
        }
        let (_, lag, slag) = self.lags;
        let dv = (v_target - v0) * lag;
        let slowing = v0 * dv < 0.0;
        let limit = if slowing { p.brake_max } else { p.accel_max } * dt;
        let mut v = v0 + dv.clamp(-limit, limit);
        if slowing && v * v0 < 0.0 {
            // Braking ends at zero; reversing is a new acceleration.
            v = 0.0;
        } else if v_target == 0.0 {
            // Rolling resistance (μ_rr·g for rubber on a hard floor), never
            // past zero: the car stops in finite time, gently.
            let r = p.rolling_decel * dt;
            v -= v.clamp(-r, r);
        }
        let ds =
            ((steer_target - self.truth.steer) * slag).clamp(-p.steer_rate * dt, p.steer_rate * dt);
        let steer = self.truth.steer + ds;

        // Eqs 1, 3–4 along the arc driven at the step's mean speed.
        let v_mid = 0.5 * (v0 + v);
        let omega = v_mid * steer.tan() / p.wheelbase;
        let [x, y, th] = self.truth.pose;
        let dth = omega * dt;
        let (dx, dy) = if dth.abs() < 1e-9 {
            let th_mid = th + 0.5 * dth;
            (v_mid * dt * th_mid.cos(), v_mid * dt * th_mid.sin())
        } else {
            let r = v_mid / omega;
            (
                r * ((th + dth).sin() - th.sin()),
                r * (th.cos() - (th + dth).cos()),
            )
        };
        let next = [x + dx, y + dy, wrap(th + dth)];
        let body = |pose: [f64; 3]| {
            let c = [
                pose[0] + p.body_center * pose[2].cos(),
                pose[1] + p.body_center * pose[2].sin(),
            ];
            clearance(&self.segments, c)
        };
        // The body centre moves at most this far; while the clearance bound
        // stays above the radius no wall can be reached and none is searched.
        let moved = (dx * dx + dy * dy).sqrt() + p.body_center * dth.abs();
        let blocked = if self.gap_bound - moved > p.radius {
            self.gap_bound -= moved;
            false
        } else {
            let gap = body(next);
            // Moving away from a wall it already touches stays allowed.
            let blocked = gap < p.radius && gap < body(self.truth.pose);
            if !blocked {
                self.gap_bound = gap;
            }
            blocked
        };
        let t = &mut self.truth;
        if blocked {
            t.collisions += 1;
            t.accel = [-v0 / dt.max(p.crash_time), 0.0];
            t.v = 0.0;
            t.omega = 0.0;
        } else {
            t.accel = [(v - v0) / dt, omega * v_mid];
            t.v = v;
            t.omega = omega;
            t.odometer += (v_mid * dt).abs();
            t.pose = next;
        }
        t.steer = steer;
        t.failsafe = failsafe;
    }

    fn sense(&mut self, now: f64) {
        let imu = self.params.imu;
        let t = self.truth;
        let mut acc = [t.accel[0], t.accel[1], G];
        let mut gyro = [0.0, 0.0, t.omega];
        for i in 0..3 {
            acc[i] += self.accel_bias[i] + imu.accel_noise * self.rng.sample();
            gyro[i] += self.gyro_bias[i] + imu.gyro_noise * self.rng.sample();
        }
        self.imu = (acc, gyro);

        let [x, y, th] = t.pose;
        let mut trig = None;
        for i in 0..self.params.sensors.len() {
            if now + 1e-12 < self.next_reading[i] {
                continue;
            }
            // Only on the ticks a sensor fires (20 Hz), not every tick.
            let (s, c) = *trig.get_or_insert_with(|| th.sin_cos());
            let us = self.params.sensors[i];
            let period = 1.0 / us.rate_hz.max(1e-3);
            // Fixed cadence; after a long pause resume instead of bursting.
            self.next_reading[i] = (self.next_reading[i] + period).max(now);
            let origin = [
                x + c * us.mount[0] - s * us.mount[1],
                y + s * us.mount[0] + c * us.mount[1],
            ];
            let axis = th + us.bearing;
            let nearest = cone_cast(
                &self.segments,
                origin,
                [axis.cos(), axis.sin()],
                us.half_cone,
                us.max_range,
            )
            .unwrap_or(us.max_range);
            let mut nearest = nearest;
            if nearest < us.max_range {
                nearest =
                    (nearest + us.noise * self.rng.sample()).clamp(us.min_range, us.max_range);
            }
            self.ranges[i] = nearest;
        }
    }
}

/// Longest internal motion step, s.
const MAX_STEP: f64 = 0.01;
/// Longest stretch of time one `step` simulates, s.
pub const MAX_CATCH_UP: f64 = 1.0;

/// Wrap an angle into (−π, π].
fn wrap(a: f64) -> f64 {
    control_core::estimator::wrap_angle(a)
}

impl CarPlant for Car {
    fn command(&mut self, cmd: VehicleCommand, now: f64) {
        if !(cmd.v.is_finite() && cmd.steer.is_finite() && now.is_finite()) {
            // Not a command: it neither moves the car nor feeds the failsafe.
            self.rejected += 1;
            return;
        }
        self.cmd = cmd;
        self.last_cmd_at = Some(now);
    }

    fn step(&mut self, now: f64, dt: f64) {
        if !(dt.is_finite() && dt > 0.0 && now.is_finite()) {
            return;
        }
        // Long steps are split so a fast car cannot jump through a wall; a
        // stall longer than `MAX_CATCH_UP` is not replayed (the world waits).
        let dt = dt.min(MAX_CATCH_UP);
        let n = (dt / MAX_STEP).ceil().max(1.0);
        let h = dt / n;
        for i in 0..n as u32 {
            self.advance(now - dt + h * f64::from(i + 1), h);
        }
        self.sense(now);
        if let Some(p) = &self.probe {
            p.set(self.truth);
        }
    }

    fn imu(&mut self) -> ([f64; 3], [f64; 3]) {
        self.imu
    }

    fn ranges(&mut self, out: &mut [f64]) -> usize {
        let n = out.len().min(self.ranges.len());
        out[..n].copy_from_slice(&self.ranges[..n]);
        n
    }

    fn wheel_speed(&self) -> Option<f64> {
        self.params.wheel_encoder.then_some(self.truth.v)
    }

    fn scan(&mut self, out: &mut Vec<f32>) -> Option<crate::lidar::Lidar> {
        let Some(lidar) = self.params.lidar else {
            out.clear();
            return None;
        };
        let rng = &mut self.lidar_rng;
        lidar.scan(&self.segments, self.truth.pose, || rng.sample(), out);
        Some(lidar)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use rand::{Rng, SeedableRng};

    fn quiet() -> CarParams {
        CarParams {
            imu: ImuParams {
                accel_noise: 0.0,
                accel_bias: 0.0,
                gyro_noise: 0.0,
                gyro_bias: 0.0,
            },
            ..CarParams::default()
        }
    }

    fn empty() -> Scene {
        Scene::from_toml("").unwrap()
    }

    /// Drive with `cmd` re-sent every 10 ms for `secs`.
    fn drive(car: &mut Car, t: &mut f64, cmd: VehicleCommand, secs: f64) {
        let dt = 0.001;
        for i in 0..(secs / dt).round() as usize {
            if i % 10 == 0 {
                car.command(cmd, *t);
            }
            *t += dt;
            car.step(*t, dt);
        }
    }

    #[test]
    fn speed_lags_the_command_and_the_imu_reads_specific_force() {
        let mut car = Car::new(quiet(), empty(), 1);
        let mut t = 0.0;
        drive(
            &mut car,
            &mut t,
            VehicleCommand { v: 1.0, steer: 0.0 },
            0.25,
        );
        // One time constant: 1 − e⁻¹ of the way.
        let v = car.truth().v;
        assert!((v - (1.0 - (-1.0f64).exp())).abs() < 0.01, "v = {v}");
        let (acc, gyro) = car.imu();
        assert!(acc[0] > 1.0 && acc[0] < 4.0, "a_x = {}", acc[0]);
        assert!((acc[2] - G).abs() < 1e-12);
        assert_eq!(gyro, [0.0; 3]);
        drive(&mut car, &mut t, VehicleCommand { v: 1.0, steer: 0.0 }, 2.0);
        let (acc, _) = car.imu();
        assert!(acc[0].abs() < 0.01 && (car.truth().v - 1.0).abs() < 1e-3);
        assert_eq!(car.wheel_speed(), Some(car.truth().v));
    }

    #[test]
    fn turning_gives_yaw_rate_and_centripetal_acceleration() {
        let mut car = Car::new(quiet(), empty(), 1);
        let mut t = 0.0;
        drive(&mut car, &mut t, VehicleCommand { v: 1.0, steer: 0.3 }, 3.0);
        let tr = car.truth();
        let omega = 0.3f64.tan() / 0.49;
        assert!((tr.omega - omega).abs() < 1e-3, "ω = {}", tr.omega);
        let (acc, gyro) = car.imu();
        assert!((acc[1] - omega).abs() < 1e-2, "a_y = ω·v = {}", acc[1]);
        assert!((gyro[2] - omega).abs() < 1e-3);
    }

    #[test]
    fn limits_hold() {
        let mut car = Car::new(quiet(), empty(), 1);
        let mut t = 0.0;
        drive(
            &mut car,
            &mut t,
            VehicleCommand {
                v: 50.0,
                steer: -5.0,
            },
            3.0,
        );
        assert!(car.truth().v <= 3.0 + 1e-9);
        assert!((car.truth().steer + 0.4).abs() < 1e-6);
        let (acc, _) = car.imu();
        assert!(acc[0] <= 6.0 + 1e-9);
    }

    #[test]
    fn failsafe_brakes_when_commands_stop() {
        let mut car = Car::new(quiet(), empty(), 1);
        let mut t = 0.0;
        drive(&mut car, &mut t, VehicleCommand { v: 2.0, steer: 0.2 }, 2.0);
        assert!(car.truth().v > 1.9 && !car.truth().failsafe);
        // Silence: nothing changes for 250 ms, then the car brakes by itself.
        let last = t - 0.01;
        let dt = 0.001;
        while t - last < 0.24 {
            t += dt;
            car.step(t, dt);
        }
        assert!(!car.truth().failsafe && car.truth().v > 1.9);
        for _ in 0..2000 {
            t += dt;
            car.step(t, dt);
        }
        let tr = car.truth();
        assert!(tr.failsafe);
        assert_eq!(tr.v, 0.0);
        assert!(tr.steer.abs() < 1e-6);
        assert_eq!(car.command_in_force(), VehicleCommand::ZERO);
        // A fresh command ends it.
        drive(&mut car, &mut t, VehicleCommand { v: 0.5, steer: 0.0 }, 0.5);
        assert!(!car.truth().failsafe && car.truth().v > 0.3);
    }

    #[test]
    fn a_car_never_commanded_stays_put_and_nan_is_refused() {
        let mut car = Car::new(quiet(), empty(), 1);
        let mut t = 0.0;
        for _ in 0..100 {
            car.command(
                VehicleCommand {
                    v: f64::NAN,
                    steer: 0.0,
                },
                t,
            );
            t += 0.001;
            car.step(t, 0.001);
        }
        assert_eq!(car.rejected_commands(), 100);
        assert_eq!(car.truth().pose, [0.0; 3]);
        assert!(car.truth().failsafe);
    }

    #[test]
    fn ultrasonic_sees_the_wall_ahead_and_the_car_stops_at_it() {
        let scene = Scene::obstacle();
        let mut car = Car::new(quiet(), scene, 7);
        let mut out = [0.0; 8];
        let mut t = 0.0;
        drive(&mut car, &mut t, VehicleCommand::ZERO, 0.2);
        assert_eq!(car.ranges(&mut out), 4);
        // Front sensor at 0.55 m: wall at 6.3 m, beyond its 4 m range.
        assert_eq!(out[0], 4.0);
        // Side walls at ±1.2 m from sensors 0.2 m off-axis: about 1.0 m.
        assert!((out[1] - 1.0).abs() < 0.03, "left {}", out[1]);
        assert!((out[2] - 1.0).abs() < 0.03, "right {}", out[2]);
        drive(&mut car, &mut t, VehicleCommand { v: 1.0, steer: 0.0 }, 7.0);
        let tr = car.truth();
        assert!(tr.collisions > 0);
        assert!(tr.pose[0] + 0.245 < 6.3 - 0.4 + 1e-3, "x = {}", tr.pose[0]);
        car.ranges(&mut out);
        assert!(out[0] < 0.2, "front {}", out[0]);
        // It can back away.
        drive(
            &mut car,
            &mut t,
            VehicleCommand {
                v: -0.5,
                steer: 0.0,
            },
            1.0,
        );
        assert!(car.truth().v < -0.2);
    }

    #[test]
    fn imu_noise_and_bias_are_seeded() {
        let mut a = Car::new(CarParams::default(), empty(), 42);
        let mut b = Car::new(CarParams::default(), empty(), 42);
        let mut c = Car::new(CarParams::default(), empty(), 43);
        let mut sum = [0.0; 3];
        let n = 5000;
        for i in 0..n {
            let t = (i + 1) as f64 * 0.001;
            a.step(t, 0.001);
            b.step(t, 0.001);
            c.step(t, 0.001);
            assert_eq!(a.imu(), b.imu());
            let (acc, _) = a.imu();
            for k in 0..3 {
                sum[k] += acc[k];
            }
        }
        assert_ne!(a.imu(), c.imu());
        // The mean is the bias: small, non-zero, and gravity on z.
        let mean: Vec<f64> = sum.iter().map(|s| s / n as f64).collect();
        assert!(mean[0].abs() < 0.1 && mean[0] != 0.0);
        assert!((mean[2] - G).abs() < 0.1);
    }

    #[test]
    fn probe_follows_the_car() {
        let mut car = Car::new(quiet(), empty(), 1);
        let probe = car.probe();
        let mut t = 0.0;
        drive(&mut car, &mut t, VehicleCommand { v: 1.0, steer: 0.0 }, 1.0);
        assert_eq!(probe.get(), car.truth());
        assert!(probe.get().pose[0] > 0.5);
    }

    #[test]
    fn sonar_updates_at_its_rate_and_sees_across_its_cone() {
        // A post 2 m ahead and 0.4 m to the left of the front sensor's axis:
        // 11° off axis, inside the 15° half-cone.
        let scene = Scene {
            boxes: vec![[2.55, 0.4, 0.1, 0.1, 0.0]],
            ..empty()
        };
        let mut params = quiet();
        params.sensors[0].noise = 0.0;
        let mut car = Car::new(params.clone(), scene, 3);
        let mut out = [0.0; 4];
        let mut t = 0.0;
        drive(&mut car, &mut t, VehicleCommand::ZERO, 0.1);
        car.ranges(&mut out);
        assert!(out[0] < 2.1 && out[0] > 1.9, "front {}", out[0]);
        // Creeping toward the post the reading changes at 20 Hz, not 1 kHz.
        let mut changes = 0;
        let mut last = out[0];
        for i in 0..1000 {
            if i % 10 == 0 {
                car.command(VehicleCommand { v: 0.2, steer: 0.0 }, t);
            }
            t += 0.001;
            car.step(t, 0.001);
            car.ranges(&mut out);
            if out[0] != last {
                changes += 1;
                last = out[0];
            }
        }
        assert!((18..=21).contains(&changes), "{changes} readings in 1 s");
        // Beyond the cone (0.9 m off axis at 2 m: 24°) it is not seen.
        let far = Scene {
            boxes: vec![[2.55, 0.9, 0.1, 0.1, 0.0]],
            ..empty()
        };
        let mut car = Car::new(params, far, 3);
        for i in 1..=100 {
            car.step(i as f64 * 0.001, 0.001);
        }
        car.ranges(&mut out);
        assert_eq!(out[0], 4.0);
    }

    #[test]
    fn garbage_commands_and_steps_never_make_nan_or_tunnel() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut car = Car::new(CarParams::default(), Scene::obstacle(), 5);
        let odd = [
            f64::NAN,
            f64::INFINITY,
            -f64::INFINITY,
            1e300,
            -1e300,
            0.0,
            -0.0,
        ];
        let mut t = 0.0;
        let mut out = [0.0; 4];
        for i in 0..5000 {
            let pick = |rng: &mut ChaCha8Rng| {
                if rng.random::<f64>() < 0.2 {
                    odd[(rng.random::<f64>() * odd.len() as f64) as usize % odd.len()]
                } else {
                    20.0 * (rng.random::<f64>() - 0.5)
                }
            };
            let cmd = VehicleCommand {
                v: pick(&mut rng),
                steer: pick(&mut rng),
            };
            car.command(cmd, t);
            // Mostly ticks, sometimes stalls, sometimes nonsense.
            let dt = match i % 50 {
                0 => 0.7,
                1 => f64::NAN,
                2 => -1.0,
                3 => 1e9,
                _ => 0.001,
            };
            if dt.is_finite() && dt > 0.0 {
                t += dt;
            }
            car.step(t, dt);
            let tr = car.truth();
            assert!(
                tr.pose.iter().all(|v| v.is_finite()) && tr.v.is_finite(),
                "{tr:?}"
            );
            // Still inside the corridor.
            assert!(
                tr.pose[0] > -1.0 && tr.pose[0] < 6.3 && tr.pose[1].abs() < 1.2,
                "{tr:?}"
            );
            let (acc, gyro) = car.imu();
            assert!(acc.iter().chain(&gyro).all(|v| v.is_finite()));
            car.ranges(&mut out);
            assert!(out.iter().all(|d| (0.0..=4.0).contains(d)));
        }
    }

    #[test]
    fn normal_samples_have_unit_variance() {
        let mut n = Normal::new(11);
        let xs: Vec<f64> = (0..200_000).map(|_| n.sample()).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / xs.len() as f64;
        let tail = xs.iter().filter(|x| x.abs() > 2.0).count() as f64 / xs.len() as f64;
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.01, "{var}");
        // P(|z| > 2) = 4.55 % for a normal.
        assert!((tail - 0.0455).abs() < 0.003, "{tail}");
    }
}
