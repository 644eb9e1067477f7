//! The command line (`shared/spec/api.md` § Command line).

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};

/// Who holds the simulated handle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum SimHuman {
    /// Repeats the paper's drive-then-release cycle.
    Script,
    /// Nobody: the handle rests where the homing spring puts it.
    Idle,
    /// The dashboard's joystick, keyboard or gamepad (`{"type":"hand"}` over /ws).
    #[default]
    Browser,
}

impl SimHuman {
    /// The name used on the command line and in `/api/state`.
    pub fn as_str(self) -> &'static str {
        match self {
            SimHuman::Script => "script",
            SimHuman::Idle => "idle",
            SimHuman::Browser => "browser",
        }
    }
}

/// What drives the simulated arm's motors (`--sim-arm`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum SimArm {
    /// The Teensy firmware's own drivers.
    #[default]
    Teensy,
    /// Two emulated Roboclaws multi-dropped on a second pty, the firmware streaming encoders only.
    Roboclaw,
}

fn delay_ms(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if (0.0..=2000.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("must be within [0, 2000] ms, got {s}"))
    }
}

/// Which link the simulated car speaks (`--sim-vehicle`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum SimVehicle {
    /// Our authenticated UDP protocol on loopback.
    #[default]
    Udp,
    /// ROS 2 over DDS on loopback only: the simulated car is a ROS 2 node on
    /// F1TENTH's topics, with a lidar (needs the `ros2` feature, on by default).
    Ros2,
}

/// teleop-gateway: haptic arm ↔ RC car, with a REST + WebSocket API and a dashboard.
#[derive(Clone, Debug, Parser)]
#[command(name = "teleop-gateway", version, about)]
pub struct Cli {
    /// Run on the simulated arm and car (through the real drivers, over a pty and loopback UDP);
    /// needs the `sim` feature (on by default).
    #[arg(long)]
    pub sim: bool,
    /// Who holds the simulated handle.
    #[arg(long, value_enum, default_value_t = SimHuman::Browser)]
    pub sim_human: SimHuman,
    /// What drives the simulated arm's motors (`roboclaw`: `[arm] motors = "roboclaw"` against
    /// two emulated Roboclaws).
    #[arg(long, value_enum, default_value_t = SimArm::Teensy)]
    pub sim_arm: SimArm,
    /// Which link the simulated car speaks.
    #[arg(long, value_enum, default_value_t = SimVehicle::Udp)]
    pub sim_vehicle: SimVehicle,
    /// Scene file (walls and boxes) for the simulated world.
    #[arg(long, value_name = "FILE")]
    pub sim_scene: Option<PathBuf>,
    /// Delay every datagram to and from the simulated car this long each
    /// way, ms (0–2000): a slow wifi link to feel in the dashboard. Long
    /// delays work too (300 ms measured): a new session gets its
    /// handshake's round trip on top of the link timeout.
    #[arg(long, value_name = "MS", allow_negative_numbers = true, default_value_t = 0.0, value_parser = delay_ms)]
    pub sim_delay_ms: f64,
    /// Configuration file (see docs/config.md); defaults apply without one.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Listen address, ADDR:PORT (port 0 picks a free one); overrides server.bind.
    #[arg(long, value_name = "ADDR:PORT")]
    pub bind: Option<SocketAddr>,
    /// Operator token; required for a non-loopback bind.
    #[arg(long, env = "TELEOP_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Record every session as MCAP into DIR (overrides record.dir; see docs/recording.md).
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
    /// List the serial ports seen, then exit.
    #[arg(long)]
    pub list_ports: bool,
    /// A tool instead of the gateway.
    #[command(subcommand)]
    pub command: Option<Tool>,
}

/// Tools that run and exit.
#[derive(Clone, Debug, Subcommand)]
pub enum Tool {
    /// Write a fresh vehicle-link key to FILE (mode 0600; never overwrites) for `vehicle.key_file`
    /// and the car.
    Keygen {
        /// Where to write it.
        file: PathBuf,
    },
    /// Print a fresh random operator token (for `--token`, `TELEOP_TOKEN` or `server.token`).
    Token,
}
