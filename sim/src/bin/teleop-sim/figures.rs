//! The paper's figures, regenerated: `teleop-sim figures --out DIR`.
//!
//! | file | paper | what |
//! | --- | --- | --- |
//! | `fig4_joints` | Fig 4 | the hand's joint trajectory (target and actual) |
//! | `fig5_path` | Fig 5 | the car's path while driven (true and dead-reckoned) |
//! | `fig6_forces` | Fig 6 | force terms felt while driving, K_p 15, K_d 5, A 20 |
//! | `fig7_obstacle` | Fig 7 | throttle only, toward a wall, D 60 |
//! | `fig7_hold` | Fig 7 | the same with the hand holding the throttle, both sign conventions (SVG only) |
//! | `fig8_letgo` | Fig 8 | joints after release, K_p 15, K_d 0.5, A 0 vs 20 |
//! | `fig9_paths` | Fig 9 | car paths after that release |
//! | `fig10_letgo` | Fig 10 | K_p 10, K_d 5, A 0 vs 20 |
//! | `fig11_letgo` | Fig 11 | K_p 100, K_d 5, A 5 |
//! | `sweep_kp_accel_kd*` | §III.C | convergence over K_p × A |
//! | `sweep_release` | §III.C | convergence over release time × A |
//! | `sweep_beta_accel` | §III.C | convergence over the speed gain β × A |
//! | `fig8_letgo_g`, `fig9_paths_g` | Figs 8–9 | A read as N per g, signs consistent with R |
//! | `fig_steer_only` | §IV | arm steering, RC throttle (`steer_only`), the force felt in turns |
//! | `sweep_delay_passivity` | – | release over a slow link, delay × passivity on/off |
//! | `fig7_hold_delay` | Fig 7 | the held throttle toward the wall over a slow link |
//!
//! Each comes as `.csv` (sampled at 100 Hz) and `.svg`; `summary.md` holds
//! the table of every gain set of spec §5 with and without the grip sensor.
//!
//! Everything is drawn with the mapping signs of [`FigureOptions::signs`]
//! (default: eq 5 as printed). The other convention gets the let-go table,
//! Fig 7 (`fig7_obstacle_<other>`), Figs 8–9 (`fig8_letgo_<other>`,
//! `fig9_paths_<other>`) and the K_p × A and β × A sweeps (`*_<other>`),
//! where `<other>` is `consistent` or `paper`.
//!
//! # Layout
//!
//! [`EXPERIMENTS`] is the table of entries, in the order of `summary.md`:
//! each names its files, says what it shows, and has the function that runs
//! its simulations and plots them. [`drive`] holds the figures of a drive
//! (4–7), [`letgo`] those of a release (8–11), the tables and the sweeps;
//! this file the options, the shared traces and plots, and the table.

use std::fmt::Write as _;
use std::path::Path;

use control_core::{Drive, Feedback, Gains, GripMode, Mapping, MappingSigns, Mode};

use crate::experiments::{LetGo, LetGoResult};
use crate::svg::{Panel, Series};
use sim::human::Script;
use sim::scene::Scene;
use sim::simulation::{Sample, SimConfig, Simulation};

mod drive;
mod letgo;

/// Options of `teleop-sim figures`.
#[derive(Clone, Copy, Debug)]
pub struct FigureOptions {
    /// Length of each let-go run, s.
    pub duration: f64,
    /// Grid points per sweep axis.
    pub sweep: usize,
    /// Noise seed.
    pub seed: u64,
    /// Mapping signs of the figures and the main tables.
    pub signs: MappingSigns,
    /// N per m/s² per unit of the paper's A values in the figures and main
    /// tables: 1 reads them as N per m/s², 1/g as N per g.
    pub accel_scale: f64,
}

impl Default for FigureOptions {
    /// 20 s runs, 9 × 9 sweeps, seed 1, eq 5 as printed.
    fn default() -> Self {
        Self {
            duration: 20.0,
            sweep: 9,
            seed: 1,
            signs: MappingSigns::PAPER,
            accel_scale: 1.0,
        }
    }
}

/// N per m/s² per N per g: the paper's A read as N per g (its Phidgets IMU reports in g).
pub const PER_G: f64 = 1.0 / 9.80665;

/// The unit the paper's A values are read in, as a suffix for captions.
fn a_unit(scale: f64) -> &'static str {
    if scale == 1.0 { "" } else { " N/g" }
}

/// The short name of a sign convention: `paper`, `consistent` or `custom`.
pub fn convention_name(signs: MappingSigns) -> &'static str {
    if signs == MappingSigns::PAPER {
        "paper"
    } else if signs == MappingSigns::CONSISTENT_WITH_R {
        "consistent"
    } else {
        "custom"
    }
}

/// The convention to compare `signs` with: the paper's, unless `signs` is it.
fn other_convention(signs: MappingSigns) -> MappingSigns {
    if signs == MappingSigns::PAPER {
        MappingSigns::CONSISTENT_WITH_R
    } else {
        MappingSigns::PAPER
    }
}

/// A heading for a convention.
fn convention_title(signs: MappingSigns) -> String {
    match convention_name(signs) {
        "paper" => "paper's signs (eq 5 as printed: φ = −α·Δθ1, v = −β·Δθ3)".to_string(),
        "consistent" => "signs consistent with R (φ = +α·Δθ1, v = +β·Δθ3)".to_string(),
        _ => format!("signs steer {}, speed {}", signs.steer, signs.speed),
    }
}

/// Rows of a trace, sampled every `every` ticks.
fn decimated(samples: &[Sample], every: usize) -> impl Iterator<Item = &Sample> {
    samples.iter().step_by(every.max(1))
}

fn write(dir: &Path, name: &str, text: &str) -> Result<(), String> {
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
}

fn series(name: &str, samples: &[Sample], f: impl Fn(&Sample) -> (f64, f64)) -> Series {
    Series::new(name, samples.iter().map(f).collect())
}

/// The CSV of a trace: time, joints, targets, command, forces, car.
fn trace_csv(samples: &[Sample]) -> String {
    let mut out = String::from(
        "t,q1,q2,q3,target_q1,target_q2,target_q3,grip,state,v_cmd,steer_cmd,\
         f_accel_x,f_accel_y,f_home_x,f_home_y,f_obstacle_x,f_obstacle_y,f_total_x,f_total_y,f_total_z,\
         car_x,car_y,car_theta,car_v,car_steer,car_ax,car_ay,est_x,est_y,range_front\n",
    );
    for s in decimated(samples, 10) {
        let f = &s.forces;
        let _ = writeln!(
            out,
            "{:.3},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{},{:?},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.3}",
            s.t,
            s.q[0],
            s.q[1],
            s.q[2],
            s.target.offset[0],
            s.target.offset[1],
            s.target.offset[2],
            u8::from(s.target.grip),
            s.state,
            s.command.v,
            s.command.steer,
            f.accel[0],
            f.accel[1],
            f.home[0],
            f.home[1],
            f.obstacle[0],
            f.obstacle[1],
            f.total[0],
            f.total[1],
            f.total[2],
            s.car.pose[0],
            s.car.pose[1],
            s.car.pose[2],
            s.car.v,
            s.car.steer,
            s.car.accel[0],
            s.car.accel[1],
            s.estimate[0],
            s.estimate[1],
            if s.n_ranges > 0 {
                s.ranges[0]
            } else {
                f64::NAN
            },
        );
    }
    out
}

/// A simulation of the hand driving the paper's script without letting go.
fn driving(
    scene: Scene,
    script: impl Into<Script>,
    gains: Gains,
    feedback: Feedback,
    signs: MappingSigns,
    seed: u64,
    secs: f64,
) -> Result<Vec<Sample>, String> {
    let cfg = SimConfig {
        seed,
        scene,
        script: script.into(),
        gains,
        signs,
        mode: Mode {
            mapping: Mapping::Joint,
            drive: Drive::Full,
            // As published: the paper has no passivity controller.
            feedback: Feedback {
                passivity: false,
                ..feedback
            },
            grip: GripMode::Sensor,
            // The paper's law, which has no speed governor.
            governor: false,
        },
        ..SimConfig::default()
    };
    let mut sim = Simulation::new(cfg).map_err(|e| e.to_string())?;
    let mut out = Vec::with_capacity((secs / sim.dt()) as usize + 1);
    sim.run(secs, |s| out.push(*s));
    Ok(out)
}

fn letgo_trace(exp: &LetGo) -> Result<(LetGoResult, Vec<Sample>), String> {
    let mut samples = Vec::with_capacity((exp.duration * 1000.0) as usize + 1);
    let r = exp
        .run_with(|s| samples.push(*s))
        .map_err(|e| e.to_string())?;
    Ok((r, samples))
}

fn joints_panel(title: &str, samples: &[Sample], t0: f64) -> Panel {
    let names = ["θ1 (yaw → steering)", "θ2", "θ3 (throttle)"];
    Panel {
        title: title.into(),
        x_label: "time since release (s)".into(),
        y_label: "joint angle (rad)".into(),
        series: (0..3)
            .map(|j| series(names[j], samples, |s| (s.t - t0, s.q[j])))
            .collect(),
        equal_aspect: false,
    }
}

fn speed_panel(title: &str, runs: &[(&str, &[Sample])], t0: f64) -> Panel {
    Panel {
        title: title.into(),
        x_label: "time since release (s)".into(),
        y_label: "car speed (m/s)".into(),
        series: runs
            .iter()
            .map(|(name, s)| series(name, s, |s| (s.t - t0, s.car.v)))
            .collect(),
        equal_aspect: false,
    }
}

fn after(samples: &[Sample], t0: f64) -> &[Sample] {
    let i = samples.partition_point(|s| s.t + 1e-9 < t0);
    // Keep a little before the release for context.
    &samples[i.saturating_sub(500)..]
}

/// Log-ish grids for the sweeps.
fn pick(values: &[f64], n: usize) -> Vec<f64> {
    if n >= values.len() {
        return values.to_vec();
    }
    (0..n)
        .map(|i| values[(i * (values.len() - 1)) / (n - 1).max(1)])
        .collect()
}

/// What every entry of a `figures` run shares.
pub struct Ctx<'a> {
    /// Where the files go.
    pub dir: &'a Path,
    /// The options of the run.
    pub opts: &'a FigureOptions,
    /// The convention the figures are not drawn in, and its file suffix (`_paper`, `_consistent`).
    pub other: MappingSigns,
    /// `_` and [`Ctx::other`]'s name.
    pub other_suffix: String,
    /// The let-go experiment of the figures' signs and seed.
    pub base: LetGo,
    /// The same under the other convention.
    pub base_other: LetGo,
    /// The reading that matches the paper: signs consistent with R (A read as N per g by its users).
    pub base_g: LetGo,
}

impl<'a> Ctx<'a> {
    fn new(dir: &'a Path, opts: &'a FigureOptions) -> Self {
        let other = other_convention(opts.signs);
        let base = LetGo {
            duration: opts.duration,
            seed: opts.seed,
            signs: opts.signs,
            ..LetGo::default()
        };
        Self {
            dir,
            opts,
            other,
            other_suffix: format!("_{}", convention_name(other)),
            base_other: LetGo {
                signs: other,
                ..base.clone()
            },
            base_g: LetGo {
                signs: MappingSigns::CONSISTENT_WITH_R,
                ..base.clone()
            },
            base,
        }
    }
}

/// One entry of [`EXPERIMENTS`].
pub struct Experiment {
    /// The files it writes (`.svg`, `.csv`), or the summary's section.
    pub name: &'static str,
    /// What it runs and shows.
    pub shows: &'static str,
    /// Runs its simulations, plots them into [`Ctx::dir`], and appends its
    /// part of `summary.md`.
    pub make: fn(&Ctx, &mut String) -> Result<(), String>,
}

/// Every entry of `teleop-sim figures`, in the order of `summary.md`.
pub const EXPERIMENTS: &[Experiment] = &[
    Experiment {
        name: "fig4_joints, fig5_path, fig6_forces",
        shows: "one drive by the paper's script: joints, the car's path, the forces felt",
        make: drive::drive_by_hand,
    },
    Experiment {
        name: "fig8_letgo, fig9_paths (and _<other>, _g)",
        shows: "let go at K_p 15, K_d 0.5, A 0 vs 20: joints, speeds, paths; under both conventions and with A per g",
        make: letgo::fig8_9_all,
    },
    Experiment {
        name: "fig10_letgo, fig11_letgo",
        shows: "let go at K_p 10, K_d 5 (A 0 vs 20) and at K_p 100, K_d 5, A 5",
        make: letgo::fig10_11,
    },
    Experiment {
        name: "summary: let-go tables",
        shows: "every gain set of spec §5 with and without the grip sensor, both conventions, without back-EMF, without the clamp",
        make: letgo::tables,
    },
    Experiment {
        name: "fig7_obstacle (and _<other>)",
        shows: "throttle only toward a wall, the obstacle term on and off, both conventions",
        make: drive::obstacle,
    },
    Experiment {
        name: "fig7_hold",
        shows: "the hand holding the throttle toward the wall, both conventions, term on and off",
        make: drive::hold,
    },
    Experiment {
        name: "sweep_kp_accel_kd*, sweep_release, sweep_beta_accel",
        shows: "convergence over K_p × A, release time × A and β × A",
        make: letgo::sweeps,
    },
    Experiment {
        name: "fig_steer_only",
        shows: "arm steering with an RC throttle",
        make: |ctx, md| crate::steer_only::generate(ctx.dir, md, ctx.opts.seed),
    },
    Experiment {
        name: "sweep_delay_passivity, fig7_hold_delay",
        shows: "a release and the held throttle over a slow link, passivity on and off",
        make: |ctx, md| {
            crate::delay_sweep::generate(
                ctx.dir,
                md,
                ctx.opts.seed,
                ctx.opts.duration,
                ctx.opts.sweep,
            )
        },
    },
];

/// Write every figure into `dir`; returns the summary table (also in `summary.md`).
pub fn generate(dir: &Path, opts: &FigureOptions) -> Result<String, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let ctx = Ctx::new(dir, opts);
    let mut md = String::new();
    for e in EXPERIMENTS {
        (e.make)(&ctx, &mut md).map_err(|err| format!("{} ({}): {err}", e.name, e.shows))?;
    }
    write(dir, "summary.md", &md)?;
    Ok(md)
}

fn grid_csv(
    row: &str,
    col: &str,
    rows: &[f64],
    cols: &[f64],
    cells: &[Vec<Option<f64>>],
) -> String {
    let mut out = format!("{row},{col},converged,stop_distance_m\n");
    for (r, rv) in rows.iter().enumerate() {
        for (c, cv) in cols.iter().enumerate() {
            match cells[r][c] {
                Some(d) => {
                    let _ = writeln!(out, "{rv},{cv},true,{d:.4}");
                }
                None => {
                    let _ = writeln!(out, "{rv},{cv},false,");
                }
            }
        }
    }
    out
}
