//! `teleop-sim`: run the paper's experiments in the simulator.
//!
//! ```text
//! teleop-sim letgo --kp 15 --kd 0.5 --accel 20 [--accel-unit mps2|g] [--grip-sensor] [--json] [--signs paper|consistent]
//! teleop-sim figures --out docs/figures [--signs paper|consistent] [--accel-unit mps2|g]
//! teleop-sim replay FILE.mcap [--gains '{"kp": 10}'] [--json] [--scene indoor] [--seed 1]
//! ```
//!
//! Usage errors and bad values exit with code 2, other failures with 1.
//!
//! # Layout
//! - `experiments`: the let-go experiment of the paper's §III.C and its measurements.
//! - `figures`: the paper's Figs 4–11, the convergence sweep and the summary table.
//! - `svg`: hand-written SVG line plots and heat maps.
//! - `steer_only`: the paper's §IV run, arm steering and RC throttle.
//! - `delay_sweep`: the release and the obstacle push over a slow link, passivity on and off.
//! - `replay`: a gateway recording (MCAP) played back with its gains or others.

use clap::{Args, Parser, Subcommand, ValueEnum};
use control_core::{Config, Gains, MappingSigns};
use serde::Serialize;
use std::path::PathBuf;
use std::process::ExitCode;

mod delay_sweep;
mod experiments;
mod figures;
mod replay;
mod steer_only;
mod svg;

use experiments::{LetGo, LetGoResult};
use figures::FigureOptions;
use sim::delay::LinkDelay;
use sim::scene::Scene;

/// The paper's experiments on the simulated PHANToM 1.5 and RC car, with
/// control-core's control law in the loop.
///
/// Exit codes: 0 ok, 2 bad flag or value, 1 other failure (e.g. an
/// unwritable output directory).
#[derive(Parser, Debug)]
#[command(name = "teleop-sim", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// The release experiment of the paper's §III.C.
    ///
    /// The hand drives the `paper` script, lets go while the car is moving and turning, and the
    /// handle must home by itself and stop the car. Reports stop_distance_m
    /// (car travel from the release until it stays below 0.01 m/s),
    /// settle_time_s (null if never), converged, max_force_n (after the
    /// release) and duration_s, among others.
    Letgo(LetGoArgs),
    /// Regenerate the paper's Figs 4–11 and the summary table.
    ///
    /// Writes CSV and SVG for Figs 4–11, the gain and initial-condition
    /// sweeps, and summary.md with every gain set of the paper, with and
    /// without the grip sensor.
    Figures(FiguresArgs),
    /// Play a gateway recording (MCAP, `--record DIR`) back through the simulator.
    ///
    /// The recorded handle trajectory and grip drive the simulated arm and car
    /// with the recorded gains and, with --gains, with those merged over them;
    /// the hand lets go at the end. Reports, for each: the stop distance after
    /// each release, the peak force, the time near obstacles (a range under
    /// 0.5 m), and the final release's figures. Deterministic for a given file,
    /// scene and seed.
    Replay(ReplayArgs),
}

#[derive(Args, Debug)]
struct ReplayArgs {
    /// The recording (a torn file reads up to its last complete chunk).
    file: PathBuf,
    /// Gains to compare, a JSON object merged over the recorded ones, e.g. '{"kp": 10, "kd": 2}'.
    #[arg(long)]
    gains: Option<String>,
    /// Print one JSON object on stdout instead of a table.
    #[arg(long)]
    json: bool,
    /// Scene: `indoor` (default, shipped), `obstacle`, or a .toml/.json file.
    #[arg(long, default_value = "indoor", value_parser = scene)]
    scene: Scene,
    /// Seed of the car's IMU and range-sensor noise.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    seed: u64,
}

/// Which way the handle drives forward and steers left (spec §3).
#[derive(Clone, Copy, Debug, ValueEnum)]
enum Signs {
    /// Eq 5 as printed: φ = −α·Δθ1, v = −β·Δθ3 (handle toward −y drives forward).
    Paper,
    /// Consistent with R (eq 10): φ = +α·Δθ1, v = +β·Δθ3 (handle toward +y
    /// drives forward, toward −x steers left); every force opposes its cause.
    Consistent,
}

/// The unit the acceleration gain A is given in; the model is SI throughout.
#[derive(Clone, Copy, Debug, PartialEq, ValueEnum)]
enum AccelUnit {
    /// N per m/s² (SI, the gateway's unit).
    Mps2,
    /// N per g, as an IMU that reports in g (the paper's Phidgets) would read
    /// it: converted once, here, with 1 g = 9.80665 m/s².
    G,
}

impl AccelUnit {
    /// N per m/s² of a gain `a` given in this unit.
    fn to_si(self, a: f64) -> f64 {
        match self {
            AccelUnit::Mps2 => a,
            AccelUnit::G => a / STANDARD_GRAVITY,
        }
    }

    fn name(self) -> &'static str {
        match self {
            AccelUnit::Mps2 => "mps2",
            AccelUnit::G => "g",
        }
    }
}

/// Standard gravity, m/s² per g (what an IMU that reports in g divides by).
pub const STANDARD_GRAVITY: f64 = 9.80665;

impl Signs {
    fn mapping(self) -> MappingSigns {
        match self {
            Signs::Paper => MappingSigns::PAPER,
            Signs::Consistent => MappingSigns::CONSISTENT_WITH_R,
        }
    }
}

#[derive(Args, Debug)]
struct LetGoArgs {
    /// Home spring stiffness K_p, N/m (eq 13).
    #[arg(long, allow_negative_numbers = true, default_value_t = 15.0, value_parser = non_negative)]
    kp: f64,
    /// Home damping K_d, N·s/m (eq 13).
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.5, value_parser = non_negative)]
    kd: f64,
    /// Acceleration feedback gain A on the car's x and y (eq 9), in `--accel-unit`; 0 turns it off.
    #[arg(long, allow_negative_numbers = true, default_value_t = 20.0, value_parser = non_negative)]
    accel: f64,
    /// Unit of `--accel`: `mps2` (N per m/s²) or `g` (N per g, the paper's
    /// Phidgets IMU reads in g: A 20 N per g is 2.04 N per m/s²).
    #[arg(long, value_enum, default_value_t = AccelUnit::Mps2)]
    accel_unit: AccelUnit,
    /// Detect the release with the grip sensor and switch to pure PD homing
    /// (eq 21); without it the handle counts as held and eq 15 goes on.
    #[arg(long)]
    grip_sensor: bool,
    /// Print one JSON object on stdout instead of a table.
    #[arg(long)]
    json: bool,
    /// When the hand lets go, s; the default catches the car at speed and turning.
    #[arg(long, allow_negative_numbers = true, default_value_t = 3.0, value_parser = positive)]
    release_at: f64,
    /// Simulated length of the whole run, s.
    #[arg(long, allow_negative_numbers = true, default_value_t = 20.0, value_parser = positive)]
    duration: f64,
    /// Seed of the car's IMU and range-sensor noise.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    seed: u64,
    /// Scene: `indoor` (default, shipped), `obstacle`, or a .toml/.json file.
    #[arg(long, default_value = "indoor", value_parser = scene)]
    scene: Scene,
    /// Speed gain β of the joint mapping, m/s per rad of θ3 (eq 5).
    #[arg(long, allow_negative_numbers = true, default_value_t = Gains::default().beta, value_parser = non_negative)]
    beta: f64,
    /// Cartesian force clamp, N (the PHANToM 1.5 peak; a huge value turns it off).
    #[arg(long, allow_negative_numbers = true, default_value_t = Config::default().force_limit, value_parser = positive)]
    force_limit: f64,
    /// Leave the motors' back-EMF out of the arm model.
    #[arg(long)]
    no_back_emf: bool,
    /// Mapping signs; `paper` by default, so the paper's experiment runs as
    /// published (the scripted hand drives forward and turns the same way under either).
    #[arg(long, value_enum, default_value_t = Signs::Paper)]
    signs: Signs,
    /// Latency of the vehicle link each way, ms: the car's telemetry and the
    /// commands both arrive this late.
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.0, value_parser = delay_ms)]
    delay_ms: f64,
    /// Extra latency each way, uniform in [0, J] per message, ms (never reordered).
    #[arg(long, allow_negative_numbers = true, default_value_t = 0.0, value_parser = delay_ms)]
    delay_jitter_ms: f64,
    /// Time-domain passivity on the car-derived forces (F_a + F_c).
    #[arg(long)]
    passivity: bool,
}

#[derive(Args, Debug)]
struct FiguresArgs {
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Simulated length of each let-go run, s.
    #[arg(long, allow_negative_numbers = true, default_value_t = 20.0, value_parser = positive)]
    duration: f64,
    /// Grid points per axis of the convergence sweep (K_p × A, and release times).
    #[arg(long, allow_negative_numbers = true, default_value_t = 9, value_parser = clap::value_parser!(u32).range(2..=40))]
    sweep: u32,
    /// Seed of the car's sensor noise.
    #[arg(long, allow_negative_numbers = true, default_value_t = 1)]
    seed: u64,
    /// Mapping signs of the figures and main tables; `paper` by default, so
    /// the paper's experiments stay as published. The summary reports the
    /// let-go table, Fig 7 and the sweeps under the other convention too.
    #[arg(long, value_enum, default_value_t = Signs::Paper)]
    signs: Signs,
    /// Unit the paper's A values are read in for the figures and main tables:
    /// `mps2` (N per m/s²) or `g` (N per g). The summary leads with the
    /// N-per-g reading under consistent signs either way; Fig 7's held
    /// throttle keeps A 20 N per m/s², and the delay sweep is in N per g.
    #[arg(long, value_enum, default_value_t = AccelUnit::Mps2)]
    accel_unit: AccelUnit,
}

fn number(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("`{s}` is not finite"))
    }
}

fn non_negative(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if v >= 0.0 {
        Ok(v)
    } else {
        Err(format!("must be ≥ 0, got {v}"))
    }
}

fn positive(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!("must be > 0, got {v}"))
    }
}

fn delay_ms(s: &str) -> Result<f64, String> {
    let v = non_negative(s)?;
    if v <= 10_000.0 {
        Ok(v)
    } else {
        Err(format!("must be at most 10000 ms, got {v}"))
    }
}

fn scene(s: &str) -> Result<Scene, String> {
    Scene::by_name_or_path(s).map_err(|e| e.to_string())
}

/// What `letgo --json` prints: the measurements and the units they were asked in.
#[derive(Serialize)]
struct Report {
    #[serde(flatten)]
    result: LetGoResult,
    /// The unit `--accel` was given in.
    accel_unit: &'static str,
    /// A in N per g (`accel` is N per m/s²).
    accel_n_per_g: f64,
    /// Latency each way, ms.
    delay_ms: f64,
    /// Jitter each way, ms.
    delay_jitter_ms: f64,
    /// Passivity controller on.
    passivity: bool,
    /// Energy the passivity controller dissipated over the whole run, J.
    energy_dissipated_j: f64,
}

/// Total energy dissipated by the passivity controller over a run (its
/// observer restarts with each drive, so increments are summed).
#[derive(Default)]
struct Dissipated {
    last: f64,
    total: f64,
}

impl Dissipated {
    fn observe(&mut self, s: &sim::simulation::Sample) {
        let d = s.passivity.dissipated_j;
        if d < self.last {
            self.last = 0.0;
        }
        self.total += d - self.last;
        self.last = d;
    }
}

fn print_table(r: &LetGoResult) {
    let settle = |v: Option<f64>| v.map_or("never".to_string(), |t| format!("{t:.3} s"));
    println!(
        "K_p {} N/m, K_d {} N·s/m, A {:.4} N/(m/s²) = {:.2} N/g, grip sensor {}, {} signs",
        r.kp,
        r.kd,
        r.accel,
        r.accel * STANDARD_GRAVITY,
        r.grip_sensor,
        figures::convention_name(r.signs)
    );
    println!(
        "released at        {:.3} s at {:.3} m/s, steering {:.3} rad",
        r.release_at_s, r.released.release_speed_mps, r.released.release_steer_rad
    );
    println!("stop distance      {:.3} m", r.released.stop_distance_m);
    println!("settle time        {}", settle(r.released.settle_time_s));
    println!(
        "handle home after  {}",
        settle(r.released.handle_settle_time_s)
    );
    println!("converged          {}", r.released.converged);
    println!("max force          {:.3} N", r.released.max_force_n);
    println!(
        "max speed after    {:.3} m/s",
        r.released.max_speed_after_release_mps
    );
    println!("duration           {:.3} s (simulated)", r.duration_s);
}

fn letgo(a: LetGoArgs) -> ExitCode {
    if a.release_at >= a.duration {
        eprintln!(
            "error: --release-at ({}) must be before the end of --duration ({})",
            a.release_at, a.duration
        );
        return ExitCode::from(2);
    }
    let exp = LetGo {
        kp: a.kp,
        kd: a.kd,
        accel: a.accel_unit.to_si(a.accel),
        grip_sensor: a.grip_sensor,
        release_at: a.release_at,
        duration: a.duration,
        seed: a.seed,
        scene: a.scene,
        beta: a.beta,
        force_limit: a.force_limit,
        back_emf: !a.no_back_emf,
        signs: a.signs.mapping(),
        link_delay: LinkDelay {
            delay_s: a.delay_ms * 1e-3,
            jitter_s: a.delay_jitter_ms * 1e-3,
            seed: a.seed,
        },
        passivity: a.passivity,
        ..LetGo::default()
    };
    let mut dissipated = Dissipated::default();
    match exp.run_with(|s| dissipated.observe(s)) {
        Ok(r) if a.json => match serde_json::to_string(&Report {
            result: r,
            accel_unit: a.accel_unit.name(),
            accel_n_per_g: r.accel * STANDARD_GRAVITY,
            delay_ms: a.delay_ms,
            delay_jitter_ms: a.delay_jitter_ms,
            passivity: a.passivity,
            energy_dissipated_j: dissipated.total,
        }) {
            Ok(s) => {
                println!("{s}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::FAILURE
            }
        },
        Ok(r) => {
            print_table(&r);
            println!(
                "link delay         {} ms each way (jitter {} ms), passivity {}, dissipated {:.4} J",
                a.delay_ms, a.delay_jitter_ms, a.passivity, dissipated.total
            );
            ExitCode::SUCCESS
        }
        // Only gains out of control-core's safe ranges fail here: a bad value.
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

fn replay_cmd(a: ReplayArgs) -> ExitCode {
    let rec = match replay::load(&a.file) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let candidate = match a
        .gains
        .as_deref()
        .map(|g| replay::merge_gains(&rec.gains, g))
    {
        Some(Err(e)) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
        Some(Ok(g)) => Some(g),
        None => None,
    };
    let recorded = match replay::run(&rec, rec.gains, &a.scene, a.seed) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let other = match candidate.map(|g| replay::run(&rec, g, &a.scene, a.seed)) {
        Some(Err(e)) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
        Some(Ok(o)) => Some(o),
        None => None,
    };
    let input_s = rec.input.last().map_or(0.0, |h| h.t);
    if a.json {
        let v = serde_json::json!({
            "file": a.file.display().to_string(),
            "torn": rec.torn,
            "messages": rec.messages,
            "input_s": input_s,
            "recorded_gains": rec.gains,
            "recorded": recorded,
            "gains": candidate,
            "candidate": other,
        });
        println!("{v}");
        return ExitCode::SUCCESS;
    }
    println!(
        "{}: {:.1} s of input, {} messages{}",
        a.file.display(),
        input_s,
        rec.messages,
        if rec.torn {
            " (torn: read to its last complete chunk)"
        } else {
            ""
        }
    );
    let cols: Vec<(&str, &sim::letgo::Outcome)> = std::iter::once(("recorded gains", &recorded))
        .chain(other.as_ref().map(|o| ("--gains", o)))
        .collect();
    let settle = |v: Option<f64>| v.map_or("never".to_string(), |t| format!("{t:.2} s"));
    for (name, o) in &cols {
        println!("\n{name}:");
        for (i, s) in o.stops.iter().enumerate() {
            println!(
                "  release {} at {:.2} s, {:.2} m/s: stopped after {:.3} m{}",
                i + 1,
                s.at_s,
                s.speed_mps,
                s.distance_m,
                if s.stopped { "" } else { " (had not stopped)" }
            );
        }
        println!("  peak force         {:.2} N", o.peak_force_n);
        println!("  near obstacles     {:.2} s", o.near_obstacle_s);
        println!(
            "  final stop         {:.3} m, settle {}",
            o.released.stop_distance_m,
            settle(o.released.settle_time_s)
        );
        println!("  converged          {}", o.released.converged);
    }
    ExitCode::SUCCESS
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Letgo(a) => letgo(a),
        Command::Replay(a) => replay_cmd(a),
        Command::Figures(a) => {
            let opts = FigureOptions {
                duration: a.duration,
                sweep: a.sweep as usize,
                seed: a.seed,
                signs: a.signs.mapping(),
                accel_scale: a.accel_unit.to_si(1.0),
            };
            match figures::generate(&a.out, &opts) {
                Ok(summary) => {
                    println!("{summary}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}
