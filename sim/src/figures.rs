//! The paper's figures, regenerated: `teleop-sim figures --out DIR`.
//!
//! | file | paper | what |
//! | --- | --- | --- |
//! | `fig4_joints` | Fig 4 | the hand's joint trajectory (target and actual) |
//! | `fig5_path` | Fig 5 | the car's path while driven (true and dead-reckoned) |
//! | `fig6_forces` | Fig 6 | force terms felt while driving, K_p 15, K_d 5, A 20 |
//! | `fig7_obstacle` | Fig 7 | throttle only, toward a wall, D 60 |
//! | `fig8_letgo` | Fig 8 | joints after release, K_p 15, K_d 0.5, A 0 vs 20 |
//! | `fig9_paths` | Fig 9 | car paths after that release |
//! | `fig10_letgo` | Fig 10 | K_p 10, K_d 5, A 0 vs 20 |
//! | `fig11_letgo` | Fig 11 | K_p 100, K_d 5, A 5 |
//! | `sweep_kp_accel_kd*` | §III.C | convergence over K_p × A |
//! | `sweep_release` | §III.C | convergence over release time × A |
//! | `sweep_beta_accel` | §III.C | convergence over the speed gain β × A |
//!
//! Each comes as `.csv` (sampled at 100 Hz) and `.svg`; `summary.md` holds
//! the table of every gain set of spec §5 with and without the grip sensor.

use std::fmt::Write as _;
use std::path::Path;

use control_core::{Drive, Feedback, Gains, GripMode, Mapping, Mode};

use crate::experiments::{LetGo, LetGoResult};
use crate::human::{PaperScript, Script};
use crate::scene::Scene;
use crate::simulation::{Sample, SimConfig, Simulation};
use crate::svg::{Figure, HeatMap, Panel, Series};

/// Options of `teleop-sim figures`.
#[derive(Clone, Copy, Debug)]
pub struct FigureOptions {
    /// Length of each let-go run, s.
    pub duration: f64,
    /// Grid points per sweep axis.
    pub sweep: usize,
    /// Noise seed.
    pub seed: u64,
}

impl Default for FigureOptions {
    fn default() -> Self {
        Self {
            duration: 20.0,
            sweep: 9,
            seed: 1,
        }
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
    script: PaperScript,
    gains: Gains,
    feedback: Feedback,
    seed: u64,
    secs: f64,
) -> Result<Vec<Sample>, String> {
    let cfg = SimConfig {
        seed,
        scene,
        script: Script::Paper(script),
        gains,
        mode: Mode {
            mapping: Mapping::Joint,
            drive: Drive::Full,
            feedback,
            grip: GripMode::Sensor,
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
        .settle_time_s
        .map_or("never".to_string(), |t| format!("{t:.2}"));
    let conv = if r.converged { "yes" } else { "**no**" };
    format!(
        "{:.2} | {settle} | {conv} | {:.1}",
        r.stop_distance_m, r.max_force_n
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

/// Write every figure into `dir`; returns the summary table (also in `summary.md`).
pub fn generate(dir: &Path, opts: &FigureOptions) -> Result<String, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let seed = opts.seed;
    let drive_secs = 11.0;
    let hold = PaperScript {
        release_at: 10.0,
        ..PaperScript::default()
    };
    let fig6_gains = Gains {
        kp: 15.0,
        kd: 5.0,
        accel: [20.0, 20.0, 0.0],
        ..Gains::default()
    };
    let no_obstacle = Feedback {
        obstacle: false,
        ..Feedback::default()
    };

    // Figs 4–6: one drive by hand, the whole period.
    let drive = driving(
        Scene::indoor(),
        hold,
        fig6_gains,
        no_obstacle,
        seed,
        drive_secs,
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
    let fig4 = Figure {
        caption: "Fig 4: joint trajectory by the simulated hand (K_p 15, K_d 5, A 20)".into(),
        panels: vec![
            joint(0, "θ1: yaw → steering"),
            joint(2, "θ3: throttle (negative = forward)"),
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
        caption: "Fig 6: haptic force while driving, K_p 15, K_d 5, A 20".into(),
        panels: vec![
            force(0, "x: sideways (centripetal)"),
            force(1, "y: fore-aft (throttle)"),
        ],
        columns: 2,
    };
    write(dir, "fig6_forces.svg", &fig6.to_svg())?;

    // Fig 7: throttle only, toward the wall of the obstacle scene.
    let straight = PaperScript {
        yaw_amp: 0.0,
        ..hold
    };
    // Warn from 1 m: with the default 0.5 m the spring would start too late
    // to matter before the script's own stop.
    let mut fig7_gains = Gains {
        obstacle_k: 60.0,
        ..fig6_gains
    };
    fig7_gains.obstacle_threshold_m[0] = 1.0;
    let obst = driving(
        Scene::obstacle(),
        straight,
        fig7_gains,
        Feedback::default(),
        seed,
        drive_secs,
    )?;
    write(dir, "fig7_obstacle.csv", &trace_csv(&obst))?;
    // The same drive with the obstacle term off, to see what the spring did.
    let free = driving(
        Scene::obstacle(),
        straight,
        fig7_gains,
        no_obstacle,
        seed,
        drive_secs,
    )?;
    let end_x = |s: &[Sample]| s.last().map_or(0.0, |s| s.car.pose[0]);
    let peak_fc = obst
        .iter()
        .map(|s| s.forces.obstacle[1].abs())
        .fold(0.0, f64::max);
    let threshold = fig7_gains.obstacle_threshold_m[0];
    let fig7 = Figure {
        caption: "Fig 7: throttle only toward a wall, K_p 15, K_d 5, A 20, D 60".into(),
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
                ],
                equal_aspect: false,
            },
        ],
        columns: 2,
    };
    write(dir, "fig7_obstacle.svg", &fig7.to_svg())?;

    // Figs 8–11: let go.
    let base = LetGo {
        duration: opts.duration,
        seed,
        ..LetGo::default()
    };
    let release = base.release_at;
    let run = |kp: f64, kd: f64, accel: f64| {
        letgo_trace(&LetGo {
            kp,
            kd,
            accel,
            ..base.clone()
        })
    };
    let (r8a, s8a) = run(15.0, 0.5, 0.0)?;
    let (r8b, s8b) = run(15.0, 0.5, 20.0)?;
    let (_, s10a) = run(10.0, 5.0, 0.0)?;
    let (_, s10b) = run(10.0, 5.0, 20.0)?;
    let (_, s11) = run(100.0, 5.0, 5.0)?;
    let pair = |name: &str,
                caption: &str,
                a: &[Sample],
                b: &[Sample],
                la: &str,
                lb: &str|
     -> Result<(), String> {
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
    };
    pair(
        "fig8_letgo",
        "Fig 8: let go without grip sensor, K_p 15, K_d 0.5",
        &s8a,
        &s8b,
        "PD (A 0)",
        "PD + acceleration (A 20)",
    )?;
    pair(
        "fig10_letgo",
        "Fig 10: let go without grip sensor, K_p 10, K_d 5",
        &s10a,
        &s10b,
        "PD (A 0)",
        "PD + acceleration (A 20)",
    )?;
    let s11r = after(&s11, release);
    let fig11 = Figure {
        caption: "Fig 11: let go without grip sensor, K_p 100, K_d 5, A 5".into(),
        panels: vec![
            joints_panel("joints", s11r, release),
            speed_panel("car speed", &[("A 5", s11r)], release),
        ],
        columns: 2,
    };
    write(dir, "fig11_letgo.svg", &fig11.to_svg())?;
    write(dir, "fig11_letgo.csv", &trace_csv(s11r))?;
    let path = |s: &[Sample]| {
        let s = after(s, release);
        s.iter()
            .filter(|x| x.t >= release)
            .map(|x| (x.car.pose[0], x.car.pose[1]))
            .collect::<Vec<_>>()
    };
    let fig9 = Figure {
        caption: "Fig 9: car path after the release, K_p 15, K_d 0.5".into(),
        panels: vec![Panel {
            title: format!(
                "from release: PD {:.2} m, PD + A 20 {:.2} m{}",
                r8a.stop_distance_m,
                r8b.stop_distance_m,
                if r8b.converged { "" } else { " (not stopped)" }
            ),
            x_label: "x (m)".into(),
            y_label: "y (m)".into(),
            series: vec![
                Series::new("PD (A 0)", path(&s8a)),
                Series::new("PD + acceleration (A 20)", path(&s8b)).dashed(),
            ],
            equal_aspect: false,
        }],
        columns: 1,
    };
    write(dir, "fig9_paths.svg", &fig9.to_svg())?;

    // The table: every gain set, with and without the grip sensor; then the
    // same without back-EMF and without the force clamp, to show how much
    // those modelling choices matter.
    let mut md = String::new();
    let _ = writeln!(md, "# Let-go experiments: every gain set of the paper\n");
    let _ = writeln!(
        md,
        "Generated by `teleop-sim figures` (seed {seed}, {:.0} s runs at 1 kHz, release at {release} s while \
         the car moves and turns; mapping β {} m/s per rad). Stop distance: path length from the release \
         until the car stays below 0.01 m/s; settle: time from the release to then (`never`: still moving \
         at the end, and the stop distance is up to the end); max F: largest haptic force after the release. \
         D only acts near obstacles and the let-go runs have none, so Fig 7's row equals Fig 6's.\n",
        opts.duration, base.beta
    );
    let variants = [
        (
            "Default model: back-EMF on, force clamp 8.5 N",
            true,
            base.force_limit,
        ),
        (
            "Without the motors' back-EMF (`--no-back-emf`)",
            false,
            base.force_limit,
        ),
        ("Without the force clamp (`--force-limit 1e6`)", true, 1e6),
    ];
    for (title, emf, limit) in variants {
        let _ = writeln!(md, "### {title}\n");
        let _ = writeln!(
            md,
            "| fig | K_p | K_d | A | D | no grip sensor: stop (m) | settle (s) | conv. | max F (N) | grip sensor: stop (m) | settle (s) | conv. | max F (N) |"
        );
        let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|---|");
        for g in &PAPER_GAIN_SETS {
            let exp = LetGo {
                kp: g.kp,
                kd: g.kd,
                accel: g.accel,
                back_emf: emf,
                force_limit: limit,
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
    }

    let _ = writeln!(
        md,
        "## Fig 7: the obstacle spring\n\nThrottle-only drive toward the corridor's wall at 6.3 m \
         (front sonar threshold 1 m, D 60): the car ends at x = {:.2} m with the obstacle term on and \
         {:.2} m with it off; the spring peaked at {peak_fc:.1} N before the clamp.\n",
        end_x(&obst),
        end_x(&free)
    );

    // Sweeps: gains, and initial conditions (the state at the release).
    let kps = pick(
        &[5.0, 10.0, 15.0, 25.0, 40.0, 60.0, 100.0, 150.0, 250.0],
        opts.sweep,
    );
    let accels = pick(
        &[0.0, 1.0, 2.0, 3.0, 5.0, 7.5, 10.0, 15.0, 20.0],
        opts.sweep,
    );
    let _ = writeln!(md, "## Convergence sweeps (no grip sensor)\n");
    for kd in [0.5, 5.0] {
        let mut cells = Vec::new();
        let mut converged = 0;
        for &a in &accels {
            let mut row = Vec::new();
            for &kp in &kps {
                let r = LetGo {
                    kp,
                    kd,
                    accel: a,
                    ..base.clone()
                }
                .run()
                .map_err(|e| e.to_string())?;
                converged += usize::from(r.converged);
                row.push(r.converged.then_some(r.stop_distance_m));
            }
            cells.push(row);
        }
        let name = format!("sweep_kp_accel_kd{}", kd.to_string().replace('.', "_"));
        let map = HeatMap {
            caption: format!("Stop distance after let-go, K_d {kd}, no grip sensor"),
            x_label: "K_p (N/m)".into(),
            y_label: "A (N per m/s²)".into(),
            xs: kps.clone(),
            ys: accels.clone(),
            cells: cells.clone(),
            unit: "stop distance, m".into(),
        };
        write(dir, &format!("{name}.svg"), &map.to_svg())?;
        write(
            dir,
            &format!("{name}.csv"),
            &grid_csv("accel", "kp", &accels, &kps, &cells),
        )?;
        let _ = writeln!(
            md,
            "- K_p × A at K_d {kd}: {converged} of {} converged ([{name}.svg]({name}.svg)).",
            kps.len() * accels.len()
        );
    }
    let releases: Vec<f64> = (0..opts.sweep)
        .map(|i| 1.0 + 8.0 * i as f64 / (opts.sweep - 1).max(1) as f64)
        .collect();
    let mut cells = Vec::new();
    let mut converged = 0;
    for &a in &accels {
        let mut row = Vec::new();
        for &t in &releases {
            let r = LetGo {
                kp: 15.0,
                kd: 5.0,
                accel: a,
                release_at: t,
                duration: opts.duration.max(t + 5.0),
                ..base.clone()
            }
            .run()
            .map_err(|e| e.to_string())?;
            converged += usize::from(r.converged);
            row.push(r.converged.then_some(r.stop_distance_m));
        }
        cells.push(row);
    }
    let map = HeatMap {
        caption: "Stop distance over the release time (initial condition), K_p 15, K_d 5".into(),
        x_label: "release time in the paper script (s)".into(),
        y_label: "A (N per m/s²)".into(),
        xs: releases.clone(),
        ys: accels.clone(),
        cells: cells.clone(),
        unit: "stop distance, m".into(),
    };
    write(dir, "sweep_release.svg", &map.to_svg())?;
    write(
        dir,
        "sweep_release.csv",
        &grid_csv("accel", "release_at", &accels, &releases, &cells),
    )?;
    let _ = writeln!(
        md,
        "- release time × A at K_p 15, K_d 5: {converged} of {} converged ([sweep_release.svg](sweep_release.svg)).",
        releases.len() * accels.len()
    );
    let betas = pick(&[0.05, 0.1, 0.2, 0.35, 0.5, 1.0, 2.0, 4.0, 8.0], opts.sweep);
    let mut cells = Vec::new();
    let mut converged = 0;
    for &a in &accels {
        let mut row = Vec::new();
        for &beta in &betas {
            let r = LetGo {
                kp: 15.0,
                kd: 0.5,
                accel: a,
                beta,
                ..base.clone()
            }
            .run()
            .map_err(|e| e.to_string())?;
            converged += usize::from(r.converged);
            row.push(r.converged.then_some(r.stop_distance_m));
        }
        cells.push(row);
    }
    let map = HeatMap {
        caption: "Stop distance over the speed gain β, K_p 15, K_d 0.5 (Fig 8 gains)".into(),
        x_label: "β (m/s per rad)".into(),
        y_label: "A (N per m/s²)".into(),
        xs: betas.clone(),
        ys: accels.clone(),
        cells: cells.clone(),
        unit: "stop distance, m".into(),
    };
    write(dir, "sweep_beta_accel.svg", &map.to_svg())?;
    write(
        dir,
        "sweep_beta_accel.csv",
        &grid_csv("accel", "beta", &accels, &betas, &cells),
    )?;
    let _ = writeln!(
        md,
        "- β × A at K_p 15, K_d 0.5: {converged} of {} converged ([sweep_beta_accel.svg](sweep_beta_accel.svg)).",
        betas.len() * accels.len()
    );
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
