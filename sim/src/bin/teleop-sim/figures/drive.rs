//! The figures of a drive: the paper's script by hand (Figs 4–6) and the
//! throttle toward a wall (Fig 7), with the hand letting the handle go or
//! holding it.

use std::fmt::Write as _;
use std::path::Path;

use control_core::{Feedback, Gains, MappingSigns};

use super::{Ctx, a_unit, convention_name, convention_title, driving, series, trace_csv, write};
use crate::experiments::{ApproachResult, ObstacleApproach};
use crate::svg::{Figure, Panel};
use sim::human::PaperScript;
use sim::scene::Scene;
use sim::simulation::Sample;

/// Figs 4–6: one drive by hand, the whole period.
pub fn drive_by_hand(ctx: &Ctx, _md: &mut String) -> Result<(), String> {
    let (dir, signs, seed, scale) = (ctx.dir, ctx.opts.signs, ctx.opts.seed, ctx.opts.accel_scale);
    let u = a_unit(scale);
    let hold = PaperScript {
        release_at: 10.0,
        ..PaperScript::with_signs(signs)
    };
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

    Ok(())
}

/// Fig 7 under both conventions, and its table in the summary.
pub fn obstacle(ctx: &Ctx, md: &mut String) -> Result<(), String> {
    let (dir, signs, seed, scale) = (ctx.dir, ctx.opts.signs, ctx.opts.seed, ctx.opts.accel_scale);
    let (other, other_suffix) = (ctx.other, &ctx.other_suffix);
    // Fig 7: throttle only, toward the wall of the obstacle scene, under
    // both conventions.
    let threshold = FIG7_THRESHOLD_M;
    let obstacle_rows = [
        (signs, fig7(dir, "", signs, seed, threshold, scale)?),
        (
            other,
            fig7(dir, other_suffix, other, seed, threshold, scale)?,
        ),
    ];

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
    Ok(())
}

/// Fig 7 with the hand holding the throttle: 30 s at the default 20 s
/// let-go length, long enough to reach the wall.
pub fn hold(ctx: &Ctx, md: &mut String) -> Result<(), String> {
    fig7_hold(ctx.dir, md, ctx.opts.seed, 1.5 * ctx.opts.duration)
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
