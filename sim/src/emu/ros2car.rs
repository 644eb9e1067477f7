//! The car as a ROS 2 robot, emulated: a node on F1TENTH's topics driving a
//! [`CarPlant`], for `--sim --sim-vehicle ros2`.
//!
//! ```text
//!  /drive  AckermannDriveStamped ──► plant.command (speed, steering_angle)
//!  /teleop/estop  Bool ────────────► while true: zero, whatever /drive says
//!  each tick (200 Hz): plant.step; then at their rates:
//!    /sensors/imu/raw  Imu        100 Hz   best effort
//!    /scan             LaserScan   10 Hz   (the lidar's rate)
//!    /odom             Odometry    50 Hz   twist.linear.x = wheel speed
//!    ranges[i]         Range       20 Hz   one per sonar
//! ```
//!
//! Like the UDP endpoint it has no failsafe of its own: when drive messages
//! stop, the plant's failsafe brakes. DDS binds to the configured
//! interfaces (`--sim`: loopback only).

use super::{Ticker, Worker, lock};
use crate::plant::CarPlant;
use drivers::ros2::link::{
    self, Delivery, Ros2Error, Topics, context, node, publisher, qos, stamp_now, subscription,
};
use drivers::ros2::msgs::{
    AckermannDriveStamped, Bool, Header, Imu, LaserScan, Odometry, Range, Twist,
    TwistWithCovariance, Vector3,
};
use std::net::IpAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

/// How the emulated ROS 2 car behaves.
#[derive(Clone, Debug)]
pub struct Ros2CarConfig {
    /// DDS domain.
    pub domain_id: u16,
    /// Local addresses DDS may use (empty: every interface).
    pub interfaces: Vec<IpAddr>,
    /// Topic names (the gateway's, seen from the other side).
    pub topics: Topics,
    /// Physics steps per second.
    pub step_rate_hz: u32,
    /// IMU messages per second.
    pub imu_rate_hz: u32,
    /// Odometry messages per second.
    pub odom_rate_hz: u32,
    /// Range messages per second, per sonar.
    pub range_rate_hz: u32,
}

impl Default for Ros2CarConfig {
    /// Loopback only, domain 0, F1TENTH's topics; 200 Hz physics, 100 Hz IMU, 50 Hz odometry, 20 Hz sonars.
    fn default() -> Self {
        Self {
            domain_id: 0,
            interfaces: vec![IpAddr::from([127, 0, 0, 1])],
            topics: Topics::default(),
            step_rate_hz: 200,
            imu_rate_hz: 100,
            odom_rate_hz: 50,
            range_rate_hz: 20,
        }
    }
}

/// Counters of the emulated car.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Ros2CarStats {
    /// Drive messages applied.
    pub drives: u64,
    /// E-stop messages received.
    pub estops: u64,
    /// Whether the e-stop is on now.
    pub estopped: bool,
    /// IMU messages published.
    pub imu_sent: u64,
    /// Scans published.
    pub scans_sent: u64,
    /// Physics steps taken.
    pub steps: u64,
}

/// A running ROS 2 car; stops when dropped (its participant leaves the graph).
pub struct Ros2Car {
    stats: Arc<Mutex<Ros2CarStats>>,
    worker: Worker,
}

impl Ros2Car {
    /// Create the node and start serving `plant`.
    pub fn spawn(plant: impl CarPlant + 'static, config: Ros2CarConfig) -> Result<Self, Ros2Error> {
        let stats = Arc::new(Mutex::new(Ros2CarStats::default()));
        let st = Arc::clone(&stats);
        let (ready_tx, ready_rx) = mpsc::channel();
        let worker = Worker::spawn("ros2-car-emu", move |stop| match Node::new(&config) {
            Ok(n) => {
                let _ = ready_tx.send(Ok(()));
                run(plant, &config, &n, &st, stop);
            }
            Err(e) => {
                let _ = ready_tx.send(Err(e));
            }
        })?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self { stats, worker }),
            Ok(Err(e)) => Err(e),
            Err(_) => Err(Ros2Error::Dds("the ROS 2 car died while starting".into())),
        }
    }

    /// Counters now.
    pub fn stats(&self) -> Ros2CarStats {
        *lock(&self.stats)
    }

    /// Stop the node (the car goes silent).
    pub fn stop(mut self) {
        self.worker.stop();
    }
}

struct Node {
    _node: link::Node,
    drive: link::Subscription<AckermannDriveStamped>,
    estop: link::Subscription<Bool>,
    imu: link::Publisher<Imu>,
    scan: Option<link::Publisher<LaserScan>>,
    odom: Option<link::Publisher<Odometry>>,
    ranges: Vec<link::Publisher<Range>>,
}

impl Node {
    fn new(cfg: &Ros2CarConfig) -> Result<Self, Ros2Error> {
        let ctx = context(cfg.domain_id, &cfg.interfaces)?;
        let mut n = node(&ctx, "sim_car")?;
        let t = &cfg.topics;
        let sensor = qos(Delivery::BestEffort, 4, false);
        Ok(Self {
            drive: subscription(
                &mut n,
                &t.drive,
                ("ackermann_msgs", "AckermannDriveStamped"),
                qos(Delivery::Reliable, 8, false),
            )?,
            estop: subscription(
                &mut n,
                &t.estop,
                ("std_msgs", "Bool"),
                qos(Delivery::Reliable, 1, true),
            )?,
            imu: publisher(&mut n, &t.imu, ("sensor_msgs", "Imu"), sensor.clone())?,
            scan: t
                .scan
                .as_deref()
                .map(|s| publisher(&mut n, s, ("sensor_msgs", "LaserScan"), sensor.clone()))
                .transpose()?,
            odom: t
                .odom
                .as_deref()
                .map(|s| publisher(&mut n, s, ("nav_msgs", "Odometry"), sensor.clone()))
                .transpose()?,
            ranges: t
                .ranges
                .iter()
                .map(|s| publisher(&mut n, s, ("sensor_msgs", "Range"), sensor.clone()))
                .collect::<Result<_, _>>()?,
            _node: n,
        })
    }
}

fn header(frame: &str) -> Header {
    Header {
        stamp: stamp_now(),
        frame_id: frame.into(),
    }
}

fn v3(a: [f64; 3]) -> Vector3 {
    Vector3 {
        x: a[0],
        y: a[1],
        z: a[2],
    }
}

fn run(
    mut plant: impl CarPlant,
    cfg: &Ros2CarConfig,
    n: &Node,
    st: &Mutex<Ros2CarStats>,
    stop: &AtomicBool,
) {
    let step_rate = cfg.step_rate_hz.max(1);
    let period = Duration::from_secs_f64(1.0 / f64::from(step_rate));
    let dt = period.as_secs_f64();
    let every = |rate: u32| u64::from((step_rate / rate.max(1)).max(1));
    let (imu_every, odom_every, range_every) = (
        every(cfg.imu_rate_hz),
        every(cfg.odom_rate_hz),
        every(cfg.range_rate_hz),
    );
    let mut scan_every = u64::MAX;
    let mut ticker = Ticker::new(period);
    let (mut tick, mut sim_time) = (0u64, 0.0);
    let mut estopped = false;
    let mut beams = Vec::new();
    let mut ranges = vec![f64::MAX; n.ranges.len()];
    while !stop.load(Ordering::SeqCst) {
        let elapsed = ticker.wait();
        tick += u64::from(elapsed);
        let mut s = *lock(st);
        while let Ok(Some((b, _))) = n.estop.take() {
            estopped = b.data;
            s.estops += 1;
        }
        while let Ok(Some((d, _))) = n.drive.take() {
            let cmd = if estopped {
                control_core::VehicleCommand::ZERO
            } else {
                control_core::VehicleCommand {
                    v: f64::from(d.drive.speed),
                    steer: f64::from(d.drive.steering_angle),
                }
            };
            plant.command(cmd, sim_time);
            s.drives += 1;
        }
        if estopped {
            plant.command(control_core::VehicleCommand::ZERO, sim_time);
        }
        let steps = elapsed.min(super::car::MAX_CATCHUP);
        for _ in 0..steps {
            sim_time += dt;
            plant.step(sim_time, dt);
        }
        s.steps += u64::from(steps);
        let crossed = |k: u64| tick / k != (tick - u64::from(elapsed)) / k;
        if crossed(imu_every) {
            let (acc, gyro) = plant.imu();
            let mut oc = [0.0; 9];
            oc[0] = -1.0;
            let m = Imu {
                header: header("imu"),
                orientation_covariance: oc,
                angular_velocity: v3(gyro),
                linear_acceleration: v3(acc),
                ..Imu::default()
            };
            s.imu_sent += u64::from(n.imu.publish(m).is_ok());
        }
        if let Some(p) = &n.scan {
            if scan_every == u64::MAX {
                scan_every = plant.scan(&mut beams).map_or(u64::MAX, |l| {
                    (f64::from(step_rate) / l.rate_hz.max(0.1)).round().max(1.0) as u64
                });
            }
            if scan_every != u64::MAX
                && crossed(scan_every)
                && let Some(l) = plant.scan(&mut beams)
            {
                let m = LaserScan {
                    header: header("laser"),
                    angle_min: l.angle_min() as f32,
                    angle_max: (l.angle_min() + l.increment() * (l.beams.max(1) - 1) as f64) as f32,
                    angle_increment: l.increment() as f32,
                    time_increment: (1.0 / l.rate_hz / l.beams.max(1) as f64) as f32,
                    scan_time: (1.0 / l.rate_hz) as f32,
                    range_min: l.range_min as f32,
                    range_max: l.range_max as f32,
                    ranges: std::mem::take(&mut beams),
                    intensities: Vec::new(),
                };
                s.scans_sent += u64::from(p.publish(m).is_ok());
            }
        }
        if let Some(p) = &n.odom
            && crossed(odom_every)
            && let Some(v) = plant.wheel_speed()
        {
            let m = Odometry {
                header: header("odom"),
                child_frame_id: "base_link".into(),
                twist: TwistWithCovariance {
                    twist: Twist {
                        linear: v3([v, 0.0, 0.0]),
                        ..Twist::default()
                    },
                    ..TwistWithCovariance::default()
                },
                ..Odometry::default()
            };
            let _ = p.publish(m);
        }
        if !n.ranges.is_empty() && crossed(range_every) {
            let k = plant.ranges(&mut ranges);
            for (i, p) in n.ranges.iter().enumerate().take(k) {
                let m = Range {
                    header: header(&format!("sonar_{i}")),
                    radiation_type: 0,
                    field_of_view: 30f32.to_radians(),
                    min_range: 0.02,
                    max_range: 4.0,
                    range: ranges[i] as f32,
                };
                let _ = p.publish(m);
            }
        }
        s.estopped = estopped;
        *lock(st) = s;
    }
}
