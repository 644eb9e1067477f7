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

use std::fmt::Write as _;
use std::path::Path;

use control_core::{Drive, Feedback, Gains, GripMode, Mapping, MappingSigns, Mode};

use crate::experiments::{ApproachResult, LetGo, LetGoResult, ObstacleApproach};
use crate::svg::{Figure, HeatMap, Panel, Series};
use sim::human::{PaperScript, Script};
use sim::scene::Scene;
use sim::simulation::{Sample, SimConfig, Simulation};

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

/// A gain set of the paper (spec §5).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GainSet {
    /// Which figure uses it.
    pub figure: &'static str,
    /// K_p, N/m.
    pub kp: f64,
    /// K_d, N·s/m.
    pub kd: f64,
    /// A, N per m/s².
    pub accel: f64,
    /// D, N/m, where the figure has an obstacle.
    pub obstacle_k: Option<f64>,
}

/// Every gain set of the paper's figures.
pub const PAPER_GAIN_SETS: [GainSet; 7] = [
    GainSet {
        figure: "6",
        kp: 15.0,
        kd: 5.0,
        accel: 20.0,
        obstacle_k: None,
    },
    GainSet {
        figure: "7",
        kp: 15.0,
        kd: 5.0,
        accel: 20.0,
        obstacle_k: Some(60.0),
    },
    GainSet {
        figure: "8A, 9",
        kp: 15.0,
        kd: 0.5,
        accel: 0.0,
        obstacle_k: None,
    },
    GainSet {
        figure: "8B, 9",
        kp: 15.0,
        kd: 0.5,
        accel: 20.0,
        obstacle_k: None,
    },
    GainSet {
        figure: "10A",
        kp: 10.0,
        kd: 5.0,
        accel: 0.0,
        obstacle_k: None,
    },
    GainSet {
        figure: "10B",
        kp: 10.0,
        kd: 5.0,
        accel: 20.0,
        obstacle_k: None,
    },
    GainSet {
        figure: "11",
        kp: 100.0,
        kd: 5.0,
        accel: 5.0,
        obstacle_k: None,
    },
];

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

fn result_cells(r: &LetGoResult) -> String {
    let settle = r
        .released
        .settle_time_s
        .map_or("never".to_string(), |t| format!("{t:.2}"));
    let conv = if r.released.converged {
        "yes"
    } else {
        "**no**"
    };
    format!(
        "{:.2} | {settle} | {conv} | {:.1}",
        r.released.stop_distance_m, r.released.max_force_n
    )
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

/// What Fig 7's drive toward the wall gave, with the obstacle term on and off.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObstacleResult {
    /// Where the car ended with the obstacle term on, m along the corridor.
    pub end_x_on: f64,
    /// The same with it off, m.
    pub end_x_off: f64,
    /// The farthest the car got toward the wall with it on, m.
    pub max_x_on: f64,
    /// The same with it off, m.
    pub max_x_off: f64,
    /// The largest fore-aft obstacle force before the clamp, N.
    pub peak_force_n: f64,
    /// Its sign: +1 pushes the handle toward the Phantom's +y, −1 toward −y.
    pub force_direction: f64,
}

/// Fig 7: the throttle-only drive toward the obstacle scene's wall, with
/// the obstacle term on and off and the front sonar's warning at
/// `threshold` m; writes `fig7_obstacle{suffix}.{svg,csv}`.
fn fig7(
    dir: &Path,
    suffix: &str,
    signs: MappingSigns,
    seed: u64,
    threshold: f64,
    scale: f64,
) -> Result<ObstacleResult, String> {
    let straight = PaperScript {
        release_at: 10.0,
        yaw_amp: 0.0,
        ..PaperScript::with_signs(signs)
    };
    let mut gains = Gains {
        obstacle_k: 60.0,
        ..fig6_gains(scale)
    };
    gains.obstacle_threshold_m[0] = threshold;
    let secs = DRIVE_SECS;
    let obst = driving(
        Scene::obstacle(),
        straight,
        gains,
        Feedback::default(),
        signs,
        seed,
        secs,
    )?;
    write(
        dir,
        &format!("fig7_obstacle{suffix}.csv"),
        &trace_csv(&obst),
    )?;
    // The same drive with the obstacle term off, to see what the spring did.
    let free = driving(
        Scene::obstacle(),
        straight,
        gains,
        no_obstacle(),
        signs,
        seed,
        secs,
    )?;
    let end_x = |s: &[Sample]| s.last().map_or(0.0, |s| s.car.pose[0]);
    let max_x = |s: &[Sample]| s.iter().map(|s| s.car.pose[0]).fold(f64::MIN, f64::max);
    let peak = obst
        .iter()
        .map(|s| s.forces.obstacle[1])
        .fold(0.0, |m: f64, f| if f.abs() > m.abs() { f } else { m });
    let fig = Figure {
        caption: format!(
            "Fig 7: throttle only toward a wall, K_p 15, K_d 5, A 20{}, D 60, warning at {threshold} m; {}",
            a_unit(scale),
            convention_title(signs)
        ),
        panels: vec![
            Panel {
                title: "fore-aft force y".into(),
                x_label: "time (s)".into(),
                y_label: "force (N)".into(),
                series: vec![
                    series("acceleration F_a", &obst, |s| (s.t, s.forces.accel[1])),
                    series("obstacle F_c", &obst, |s| (s.t, s.forces.obstacle[1])),
                    series("home F_p", &obst, |s| (s.t, s.forces.home[1])),
                    series("total", &obst, |s| (s.t, s.forces.total[1])).dashed(),
                ],
                equal_aspect: false,
            },
            Panel {
                title: "front range and car speed".into(),
                x_label: "time (s)".into(),
                y_label: "m, m/s".into(),
                series: vec![
                    series("front range (m)", &obst, |s| (s.t, s.ranges[0])),
                    series("threshold (m)", &obst, |s| (s.t, threshold)).dashed(),
                    series("speed (m/s)", &obst, |s| (s.t, s.car.v)),
                    series("speed, obstacle term off", &free, |s| (s.t, s.car.v)).dashed(),
                ],
                equal_aspect: false,
            },
        ],
        columns: 2,
    };
    write(dir, &format!("fig7_obstacle{suffix}.svg"), &fig.to_svg())?;
    Ok(ObstacleResult {
        end_x_on: end_x(&obst),
        end_x_off: end_x(&free),
        max_x_on: max_x(&obst),
        max_x_off: max_x(&free),
        peak_force_n: peak.abs(),
        force_direction: peak.signum(),
    })
}

/// Front-sonar warning distance of Fig 7, m: with the default 0.5 m the
/// spring would start too late to matter before the script's own stop.
pub const FIG7_THRESHOLD_M: f64 = 1.0;

const DRIVE_SECS: f64 = 11.0;

fn fig6_gains(scale: f64) -> Gains {
    Gains {
        kp: 15.0,
        kd: 5.0,
        accel: [20.0 * scale, 20.0 * scale, 0.0],
        ..Gains::default()
    }
}

fn no_obstacle() -> Feedback {
    Feedback {
        obstacle: false,
        ..Feedback::default()
    }
}

/// Pushes of the throttle joint held by the hand in `fig7_hold`, rad.
pub const HOLD_PUSHES_RAD: [f64; 3] = [0.1, 0.12, 0.15];

/// Fig 7 with the hand holding the throttle ([`ObstacleApproach`]) under
/// both conventions, the obstacle term on and off: the table into `md`,
/// `fig7_hold.svg` for the first push.
fn fig7_hold(dir: &Path, md: &mut String, seed: u64, duration: f64) -> Result<(), String> {
    let mut traces: Vec<(String, Vec<Sample>)> = Vec::new();
    let mut rows: Vec<(MappingSigns, f64, ApproachResult, ApproachResult)> = Vec::new();
    let base = ObstacleApproach {
        seed,
        duration,
        ..ObstacleApproach::default()
    };
    for signs in [MappingSigns::PAPER, MappingSigns::CONSISTENT_WITH_R] {
        for push in HOLD_PUSHES_RAD {
            let mut run = |obstacle: bool| {
                let exp = ObstacleApproach {
                    signs,
                    push_rad: push,
                    obstacle,
                    ..base.clone()
                };
                let mut trace = Vec::new();
                let keep = push == HOLD_PUSHES_RAD[0];
                let r = exp
                    .run_with(|s| {
                        if keep {
                            trace.push(*s);
                        }
                    })
                    .map_err(|e| e.to_string())?;
                if keep {
                    let on = if obstacle { "on" } else { "off" };
                    traces.push((format!("{}, obstacle {on}", convention_name(signs)), trace));
                }
                Ok::<_, String>(r)
            };
            let on = run(true)?;
            let off = run(false)?;
            rows.push((signs, push, on, off));
        }
    }
    let _ = writeln!(
        md,
        "### Fig 7 with the hand holding the throttle\n\nThe same corridor and gains, warning from {} m; \
         the hand (600 N/m) holds θ3 at a fixed forward offset for {:.0} s. Contact: ticks the car \
         spent pressed against a wall.\n",
        base.threshold_m, base.duration
    );
    let _ = writeln!(
        md,
        "| signs | push (rad) | obstacle on: farthest x (m) | closest front range (m) | contact ticks | max v (m/s) | off: farthest x (m) | contact ticks | max v (m/s) |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|");
    for (signs, push, on, off) in &rows {
        let _ = writeln!(
            md,
            "| {} | {push} | {:.2} | {:.2} | {} | {:.2} | {:.2} | {} | {:.2} |",
            convention_name(*signs),
            on.max_x_m,
            on.min_front_range_m,
            on.collisions,
            on.max_speed_mps,
            off.max_x_m,
            off.collisions,
            off.max_speed_mps
        );
    }
    let _ = writeln!(md);
    let panel = |title: &str, y_label: &str, f: fn(&Sample) -> f64| Panel {
        title: title.into(),
        x_label: "time (s)".into(),
        y_label: y_label.into(),
        series: traces
            .iter()
            .map(|(name, tr)| {
                let s = series(name, tr, |s| (s.t, f(s)));
                if name.ends_with("off") { s.dashed() } else { s }
            })
            .collect(),
        equal_aspect: false,
    };
    let fig = Figure {
        caption: format!(
            "Fig 7, hand holding the throttle at {} rad: K_p 15, K_d 5, A 20, D 60, wall at x = 6.3 m",
            HOLD_PUSHES_RAD[0]
        ),
        panels: vec![
            panel("distance down the corridor", "x (m)", |s| s.car.pose[0]),
            panel("car speed", "m/s", |s| s.car.v),
        ],
        columns: 2,
    };
    write(dir, "fig7_hold.svg", &fig.to_svg())
}

/// Figs 8 and 9 (K_p 15, K_d 0.5, A 0 vs 20) for `base`'s signs; writes
/// `fig8_letgo{suffix}` and `fig9_paths{suffix}`.
fn fig8_9(dir: &Path, suffix: &str, base: &LetGo, scale: f64) -> Result<(), String> {
    let release = base.release_at;
    let u = a_unit(scale);
    let run = |accel: f64| {
        letgo_trace(&LetGo {
            kp: 15.0,
            kd: 0.5,
            accel: accel * scale,
            ..base.clone()
        })
    };
    let (r8a, s8a) = run(0.0)?;
    let (r8b, s8b) = run(20.0)?;
    let title = convention_title(base.signs);
    pair(
        dir,
        &format!("fig8_letgo{suffix}"),
        &format!("Fig 8: let go without grip sensor, K_p 15, K_d 0.5; {title}"),
        release,
        (&s8a, "PD (A 0)"),
        (&s8b, &format!("PD + acceleration (A 20{u})")),
    )?;
    let path = |s: &[Sample]| {
        let s = after(s, release);
        s.iter()
            .filter(|x| x.t >= release)
            .map(|x| (x.car.pose[0], x.car.pose[1]))
            .collect::<Vec<_>>()
    };
    let fig9 = Figure {
        caption: format!("Fig 9: car path after the release, K_p 15, K_d 0.5; {title}"),
        panels: vec![Panel {
            title: format!(
                "from release: PD {:.2} m, PD + A 20{u} {:.2} m{}",
                r8a.released.stop_distance_m,
                r8b.released.stop_distance_m,
                if r8b.released.converged {
                    ""
                } else {
                    " (not stopped)"
                }
            ),
            x_label: "x (m)".into(),
            y_label: "y (m)".into(),
            series: vec![
                Series::new("PD (A 0)", path(&s8a)),
                Series::new(format!("PD + acceleration (A 20{u})"), path(&s8b)).dashed(),
            ],
            equal_aspect: false,
        }],
        columns: 1,
    };
    write(dir, &format!("fig9_paths{suffix}.svg"), &fig9.to_svg())
}

/// Two let-go runs side by side (Figs 8 and 10): joints of each, and speeds.
fn pair(
    dir: &Path,
    name: &str,
    caption: &str,
    release: f64,
    (a, la): (&[Sample], &str),
    (b, lb): (&[Sample], &str),
) -> Result<(), String> {
    let (a, b) = (after(a, release), after(b, release));
    let fig = Figure {
        caption: caption.into(),
        panels: vec![
            joints_panel(&format!("A: {la}"), a, release),
            joints_panel(&format!("B: {lb}"), b, release),
            speed_panel("car speed", &[(la, a), (lb, b)], release),
        ],
        columns: 3,
    };
    write(dir, &format!("{name}.svg"), &fig.to_svg())?;
    write(dir, &format!("{name}_a.csv"), &trace_csv(a))?;
    write(dir, &format!("{name}_b.csv"), &trace_csv(b))
}

/// The let-go table of every gain set, with and without the grip sensor.
/// The paper's A values are multiplied by `scale` (1, or [`PER_G`] to read them as N per g).
fn letgo_table(md: &mut String, base: &LetGo, scale: f64) -> Result<(), String> {
    let _ = writeln!(
        md,
        "| fig | K_p | K_d | A | D | no grip sensor: stop (m) | settle (s) | conv. | max F (N) | grip sensor: stop (m) | settle (s) | conv. | max F (N) |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for g in &PAPER_GAIN_SETS {
        let exp = LetGo {
            kp: g.kp,
            kd: g.kd,
            accel: g.accel * scale,
            ..base.clone()
        };
        let without = exp.run().map_err(|e| e.to_string())?;
        let with = LetGo {
            grip_sensor: true,
            ..exp
        }
        .run()
        .map_err(|e| e.to_string())?;
        let d = g.obstacle_k.map_or("–".to_string(), |d| d.to_string());
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {d} | {} | {} |",
            g.figure,
            g.kp,
            g.kd,
            g.accel,
            result_cells(&without),
            result_cells(&with)
        );
    }
    let _ = writeln!(md);
    Ok(())
}

/// A sweep of let-go runs over `ys` (rows, A) × `xs` (columns); writes
/// `{name}.svg` and `{name}.csv`; returns how many converged.
fn sweep(
    dir: &Path,
    name: &str,
    caption: String,
    (x_label, x_key, xs): (&str, &str, &[f64]),
    (y_label, accels): (&str, &[f64]),
    exp: impl Fn(f64, f64) -> LetGo,
) -> Result<usize, String> {
    let mut cells = Vec::new();
    let mut converged = 0;
    for &a in accels {
        let mut row = Vec::new();
        for &x in xs {
            let r = exp(x, a).run().map_err(|e| e.to_string())?;
            converged += usize::from(r.released.converged);
            row.push(r.released.converged.then_some(r.released.stop_distance_m));
        }
        cells.push(row);
    }
    let map = HeatMap {
        caption,
        x_label: x_label.into(),
        y_label: y_label.into(),
        xs: xs.to_vec(),
        ys: accels.to_vec(),
        cells: cells.clone(),
        unit: "stop distance, m".into(),
    };
    write(dir, &format!("{name}.svg"), &map.to_svg())?;
    write(
        dir,
        &format!("{name}.csv"),
        &grid_csv("accel", x_key, accels, xs, &cells),
    )?;
    Ok(converged)
}

/// Write every figure into `dir`; returns the summary table (also in `summary.md`).
pub fn generate(dir: &Path, opts: &FigureOptions) -> Result<String, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let seed = opts.seed;
    let signs = opts.signs;
    let scale = opts.accel_scale;
    let u = a_unit(scale);
    let other = other_convention(signs);
    let other_suffix = format!("_{}", convention_name(other));
    let hold = PaperScript {
        release_at: 10.0,
        ..PaperScript::with_signs(signs)
    };

    // Figs 4–6: one drive by hand, the whole period.
    let drive = driving(
        Scene::indoor(),
        hold,
        fig6_gains(scale),
        no_obstacle(),
        signs,
        seed,
        DRIVE_SECS,
    )?;
    write(dir, "fig4_joints.csv", &trace_csv(&drive))?;
    write(dir, "fig5_path.csv", &trace_csv(&drive))?;
    write(dir, "fig6_forces.csv", &trace_csv(&drive))?;
    let joint = |j: usize, name: &str| Panel {
        title: name.into(),
        x_label: "time (s)".into(),
        y_label: "offset from home (rad)".into(),
        series: vec![
            series("hand target", &drive, |s| (s.t, s.target.offset[j])).dashed(),
            series("handle", &drive, |s| (s.t, s.q[j])),
        ],
        equal_aspect: false,
    };
    let forward = if signs.speed < 0.0 {
        "negative"
    } else {
        "positive"
    };
    let fig4 = Figure {
        caption: format!(
            "Fig 4: joint trajectory by the simulated hand (K_p 15, K_d 5, A 20{u}); {}",
            convention_title(signs)
        ),
        panels: vec![
            joint(0, "θ1: yaw → steering"),
            joint(2, &format!("θ3: throttle ({forward} = forward)")),
        ],
        columns: 2,
    };
    write(dir, "fig4_joints.svg", &fig4.to_svg())?;
    let fig5 = Figure {
        caption: "Fig 5: the car's path while driven by hand".into(),
        panels: vec![Panel {
            title: "path from (0, 0), heading +x".into(),
            x_label: "x (m)".into(),
            y_label: "y (m)".into(),
            series: vec![
                series("true", &drive, |s| (s.car.pose[0], s.car.pose[1])),
                series("dead-reckoned", &drive, |s| (s.estimate[0], s.estimate[1])).dashed(),
            ],
            equal_aspect: true,
        }],
        columns: 1,
    };
    write(dir, "fig5_path.svg", &fig5.to_svg())?;
    let force = |k: usize, axis: &str| Panel {
        title: format!("{axis} (Phantom frame)"),
        x_label: "time (s)".into(),
        y_label: "force (N)".into(),
        series: vec![
            series("acceleration F_a", &drive, |s| (s.t, s.forces.accel[k])),
            series("home spring F_p", &drive, |s| (s.t, s.forces.home[k])),
            series("total (clamped)", &drive, |s| (s.t, s.forces.total[k])).dashed(),
        ],
        equal_aspect: false,
    };
    let fig6 = Figure {
        caption: format!(
            "Fig 6: haptic force while driving, K_p 15, K_d 5, A 20{u}; {}",
            convention_title(signs)
        ),
        panels: vec![
            force(0, "x: sideways (centripetal)"),
            force(1, "y: fore-aft (throttle)"),
        ],
        columns: 2,
    };
    write(dir, "fig6_forces.svg", &fig6.to_svg())?;

    // Fig 7: throttle only, toward the wall of the obstacle scene, under
    // both conventions.
    let threshold = FIG7_THRESHOLD_M;
    let obstacle_rows = [
        (signs, fig7(dir, "", signs, seed, threshold, scale)?),
        (
            other,
            fig7(dir, &other_suffix, other, seed, threshold, scale)?,
        ),
    ];

    // Figs 8–11: let go.
    let base = LetGo {
        duration: opts.duration,
        seed,
        signs,
        ..LetGo::default()
    };
    let base_other = LetGo {
        signs: other,
        ..base.clone()
    };
    let release = base.release_at;
    fig8_9(dir, "", &base, scale)?;
    fig8_9(dir, &other_suffix, &base_other, scale)?;
    // The reading that matches the paper (A in N per g, signs consistent with R).
    let base_g = LetGo {
        signs: MappingSigns::CONSISTENT_WITH_R,
        ..base.clone()
    };
    fig8_9(dir, "_g", &base_g, PER_G)?;
    let run = |kp: f64, kd: f64, accel: f64| {
        letgo_trace(&LetGo {
            kp,
            kd,
            accel: accel * scale,
            ..base.clone()
        })
    };
    let (_, s10a) = run(10.0, 5.0, 0.0)?;
    let (_, s10b) = run(10.0, 5.0, 20.0)?;
    let (_, s11) = run(100.0, 5.0, 5.0)?;
    pair(
        dir,
        "fig10_letgo",
        &format!(
            "Fig 10: let go without grip sensor, K_p 10, K_d 5; {}",
            convention_title(signs)
        ),
        release,
        (&s10a, "PD (A 0)"),
        (&s10b, &format!("PD + acceleration (A 20{u})")),
    )?;
    let s11r = after(&s11, release);
    let fig11 = Figure {
        caption: format!(
            "Fig 11: let go without grip sensor, K_p 100, K_d 5, A 5{u}; {}",
            convention_title(signs)
        ),
        panels: vec![
            joints_panel("joints", s11r, release),
            speed_panel("car speed", &[(&format!("A 5{u}"), s11r)], release),
        ],
        columns: 2,
    };
    write(dir, "fig11_letgo.svg", &fig11.to_svg())?;
    write(dir, "fig11_letgo.csv", &trace_csv(s11r))?;

    // The tables: every gain set, with and without the grip sensor, under
    // both conventions; then, for the main one, without back-EMF and
    // without the force clamp, to show how much those modelling choices matter.
    let mut md = String::new();
    let _ = writeln!(md, "# Let-go experiments: every gain set of the paper\n");
    let _ = writeln!(
        md,
        "Generated by `teleop-sim figures --signs {}{}` (seed {seed}, {:.0} s runs at 1 kHz, release at {release} s while \
         the car moves and turns; mapping β {} m/s per rad). Stop distance: path length from the release \
         until the car stays below 0.01 m/s; settle: time from the release to then (`never`: still moving \
         at the end, and the stop distance is up to the end); max F: largest haptic force after the release. \
         D only acts near obstacles and the let-go runs have none, so Fig 7's row equals Fig 6's.\n",
        convention_name(signs),
        if scale == 1.0 { "" } else { " --accel-unit g" },
        opts.duration,
        base.beta
    );
    let _ = writeln!(
        md,
        "### The reading that matches the paper: A in N per g, signs consistent with R\n\n\
         The paper's car carries a Phidgets IMU, which reports acceleration in g: its A 20 is \
         20 N per g = {:.2} N per m/s² (`teleop-sim letgo --accel 20 --accel-unit g --signs consistent`). \
         Same model and runs as the tables below; only the unit of A differs \
         ([fig8_letgo_g.svg](fig8_letgo_g.svg), [fig9_paths_g.svg](fig9_paths_g.svg)).\n",
        20.0 * PER_G
    );
    letgo_table(&mut md, &base_g, PER_G)?;
    let unit_title = if scale == 1.0 {
        "A in N per m/s²"
    } else {
        "A in N per g"
    };
    let _ = writeln!(
        md,
        "### Default model (back-EMF on, force clamp 8.5 N), {unit_title}, {}\n",
        convention_title(signs)
    );
    letgo_table(&mut md, &base, scale)?;
    let _ = writeln!(
        md,
        "### Default model (back-EMF on, force clamp 8.5 N), {unit_title}, {}\n",
        convention_title(other)
    );
    letgo_table(&mut md, &base_other, scale)?;
    let _ = writeln!(
        md,
        "### Without the motors' back-EMF (`--no-back-emf`), {}\n",
        convention_name(signs)
    );
    letgo_table(
        &mut md,
        &LetGo {
            back_emf: false,
            ..base.clone()
        },
        scale,
    )?;
    let _ = writeln!(
        md,
        "### Without the force clamp (`--force-limit 1e6`), {}\n",
        convention_name(signs)
    );
    letgo_table(
        &mut md,
        &LetGo {
            force_limit: 1e6,
            ..base.clone()
        },
        scale,
    )?;

    let _ = writeln!(
        md,
        "## Fig 7: the obstacle spring\n\nThrottle-only drive toward the corridor's wall at x = 6.3 m \
         (D 60, K_p 15, K_d 5, A 20, hand on throughout; x is the rear axle's, the front sonar sits 0.55 m ahead of it, and the car's body touches the wall at x = 5.65 m). Peak F_c,y: the \
         largest fore-aft obstacle force before the clamp, + toward the Phantom's +y:\n"
    );
    let _ = writeln!(
        md,
        "| signs | warning at (m) | obstacle term on: farthest x (m) | ends at x (m) | off: farthest x (m) | ends at x (m) | peak F_c,y (N) |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    for (sg, r) in obstacle_rows {
        let _ = writeln!(
            md,
            "| {} | {threshold} | {:.2} | {:.2} | {:.2} | {:.2} | {:+.1} |",
            convention_name(sg),
            r.max_x_on,
            r.end_x_on,
            r.max_x_off,
            r.end_x_off,
            r.force_direction * r.peak_force_n
        );
    }
    let _ = writeln!(md);
    // 30 s at the default 20 s let-go length: long enough to reach the wall.
    fig7_hold(dir, &mut md, seed, 1.5 * opts.duration)?;

    // Sweeps: gains, and initial conditions (the state at the release).
    let kps = pick(
        &[5.0, 10.0, 15.0, 25.0, 40.0, 60.0, 100.0, 150.0, 250.0],
        opts.sweep,
    );
    let accels = pick(
        &[0.0, 1.0, 2.0, 3.0, 5.0, 7.5, 10.0, 15.0, 20.0],
        opts.sweep,
    );
    let betas = pick(&[0.05, 0.1, 0.2, 0.35, 0.5, 1.0, 2.0, 4.0, 8.0], opts.sweep);
    let releases: Vec<f64> = (0..opts.sweep)
        .map(|i| 1.0 + 8.0 * i as f64 / (opts.sweep - 1).max(1) as f64)
        .collect();
    let cells = kps.len() * accels.len();
    let a_label = if scale == 1.0 {
        "A (N per m/s²)"
    } else {
        "A (N per g)"
    };
    let _ = writeln!(md, "## Convergence sweeps (no grip sensor)\n");
    for (b, suffix) in [(&base, String::new()), (&base_other, other_suffix.clone())] {
        let conv = convention_name(b.signs);
        let kd_list: &[f64] = if suffix.is_empty() {
            &[0.5, 5.0]
        } else {
            &[0.5]
        };
        for &kd in kd_list {
            let name = format!(
                "sweep_kp_accel_kd{}{suffix}",
                kd.to_string().replace('.', "_")
            );
            let n = sweep(
                dir,
                &name,
                format!("Stop distance after let-go, K_d {kd}, no grip sensor; {conv} signs"),
                ("K_p (N/m)", "kp", &kps),
                (a_label, &accels),
                |kp, accel| LetGo {
                    kp,
                    kd,
                    accel: accel * scale,
                    ..b.clone()
                },
            )?;
            let _ = writeln!(
                md,
                "- {conv} signs, K_p × A at K_d {kd}: {n} of {cells} converged ([{name}.svg]({name}.svg))."
            );
        }
        if suffix.is_empty() {
            let n = sweep(
                dir,
                "sweep_release",
                format!(
                    "Stop distance over the release time (initial condition), K_p 15, K_d 5; {conv} signs"
                ),
                (
                    "release time in the paper script (s)",
                    "release_at",
                    &releases,
                ),
                (a_label, &accels),
                |t, accel| LetGo {
                    kp: 15.0,
                    kd: 5.0,
                    accel: accel * scale,
                    release_at: t,
                    duration: opts.duration.max(t + 5.0),
                    ..b.clone()
                },
            )?;
            let _ = writeln!(
                md,
                "- {conv} signs, release time × A at K_p 15, K_d 5: {n} of {} converged ([sweep_release.svg](sweep_release.svg)).",
                releases.len() * accels.len()
            );
        }
        let name = format!("sweep_beta_accel{suffix}");
        let n = sweep(
            dir,
            &name,
            format!(
                "Stop distance over the speed gain β, K_p 15, K_d 0.5 (Fig 8 gains); {conv} signs"
            ),
            ("β (m/s per rad)", "beta", &betas),
            (a_label, &accels),
            |beta, accel| LetGo {
                kp: 15.0,
                kd: 0.5,
                accel: accel * scale,
                beta,
                ..b.clone()
            },
        )?;
        let _ = writeln!(
            md,
            "- {conv} signs, β × A at K_p 15, K_d 0.5: {n} of {} converged ([{name}.svg]({name}.svg)).",
            betas.len() * accels.len()
        );
    }
    crate::steer_only::generate(dir, &mut md, seed)?;
    crate::delay_sweep::generate(dir, &mut md, seed, opts.duration, opts.sweep)?;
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
