//! The paper's own hardware run (§IV): the arm steers, an RC transmitter
//! gives the throttle (`drive = steer_only`), and the operator feels the
//! turns through the acceleration term.

use std::fmt::Write as _;
use std::path::Path;

use control_core::{Drive, Feedback, Gains, GripMode, Mapping, MappingSigns, Mode};
use sim::human::{PaperScript, Script};
use sim::rc::RcThrottle;
use sim::scene::Scene;
use sim::simulation::{Sample, SimConfig, Simulation};

use crate::figures::PER_G;
use crate::svg::{Figure, Panel, Series};

/// Length of the run, s: the transmitter's trapezoid and a little after.
const SECS: f64 = 10.0;

/// One steer-only drive with A (N per m/s²) on the car's planar axes.
fn run(accel: f64, seed: u64) -> Result<Vec<Sample>, String> {
    let cfg = SimConfig {
        seed,
        scene: Scene::indoor(),
        // The hand only steers: the throttle joint stays home.
        script: Script::Paper(PaperScript {
            throttle_amp: 0.0,
            release_at: SECS + 1.0,
            ..PaperScript::with_signs(MappingSigns::CONSISTENT_WITH_R)
        }),
        gains: Gains {
            kp: 15.0,
            kd: 5.0,
            accel: [accel, accel, 0.0],
            ..Gains::default()
        },
        signs: MappingSigns::CONSISTENT_WITH_R,
        mode: Mode {
            mapping: Mapping::Joint,
            drive: Drive::SteerOnly,
            feedback: Feedback {
                obstacle: false,
                // As in the paper, which had none.
                passivity: false,
                ..Feedback::default()
            },
            grip: GripMode::Sensor,
        },
        rc_throttle: Some(RcThrottle::default()),
        ..SimConfig::default()
    };
    let mut sim = Simulation::new(cfg).map_err(|e| e.to_string())?;
    let mut out = Vec::with_capacity((SECS / sim.dt()) as usize + 1);
    sim.run(SECS, |s| out.push(*s));
    Ok(out)
}

fn peak(samples: &[Sample], f: impl Fn(&Sample) -> f64) -> f64 {
    samples.iter().map(f).fold(0.0, |m: f64, v| m.max(v.abs()))
}

/// Writes `fig_steer_only.{svg,csv}` and its table into `md`.
pub fn generate(dir: &Path, md: &mut String, seed: u64) -> Result<(), String> {
    let runs = [
        ("A 20 N/g", run(20.0 * PER_G, seed)?),
        ("A 20 N/(m/s²)", run(20.0, seed)?),
    ];
    let (_, main) = &runs[0];
    let mut csv = String::from(
        "t,hand_q1,q1,steer_cmd,car_steer,car_v,car_ay_body,f_accel_x,f_home_x,f_total_x\n",
    );
    for s in main.iter().step_by(10) {
        let _ = writeln!(
            csv,
            "{:.3},{:.5},{:.5},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4}",
            s.t,
            s.target.offset[0],
            s.q[0],
            s.command.steer,
            s.car.steer,
            s.car.v,
            s.car.accel[1],
            s.forces.accel[0],
            s.forces.home[0],
            s.forces.total[0]
        );
    }
    let path = dir.join("fig_steer_only.csv");
    std::fs::write(&path, csv).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    let line = |name: &str, s: &[Sample], f: fn(&Sample) -> f64| {
        Series::new(name, s.iter().map(|s| (s.t, f(s))).collect())
    };
    let fig = Figure {
        caption: "§IV hardware run: the arm steers, an RC transmitter drives the speed \
                  (drive = steer_only), K_p 15, K_d 5, signs consistent with R"
            .into(),
        panels: vec![
            Panel {
                title: "steering (A 20 N/g)".into(),
                x_label: "time (s)".into(),
                y_label: "rad; m/s".into(),
                series: vec![
                    line("hand θ1 target", main, |s| s.target.offset[0]).dashed(),
                    line("car steering", main, |s| s.car.steer),
                    line("RC speed (m/s)", main, |s| s.car.v),
                ],
                equal_aspect: false,
            },
            Panel {
                title: "sideways force the hand feels, x".into(),
                x_label: "time (s)".into(),
                y_label: "force (N)".into(),
                series: runs
                    .iter()
                    .flat_map(|(name, s)| {
                        [
                            line(&format!("F_a, {name}"), s, |s| s.forces.accel[0]),
                            line(&format!("total, {name}"), s, |s| s.forces.total[0]).dashed(),
                        ]
                    })
                    .collect(),
                equal_aspect: false,
            },
        ],
        columns: 2,
    };
    let path = dir.join("fig_steer_only.svg");
    std::fs::write(&path, fig.to_svg())
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;

    let _ = writeln!(
        md,
        "## §IV: steering by arm, throttle by RC transmitter\n\n\
         The hand steers the `paper` script's yaw with the throttle joint at home; the car's speed \
         comes from a scripted transmitter (0 → {} m/s over {} s, held, back to 0 by {} s); \
         `drive = steer_only`, K_p 15, K_d 5, grip sensor, signs consistent with R \
         ([fig_steer_only.svg](fig_steer_only.svg)). The sideways force is the centripetal \
         acceleration through eq 9.\n",
        RcThrottle::default().speed_mps,
        RcThrottle::default().ramp_s,
        RcThrottle::default().stop_s
    );
    let _ = writeln!(
        md,
        "| A | peak car a_y (m/s²) | peak F_a,x (N) | peak total F_x (N) | peak home F_p,x (N) | max car speed (m/s) | collisions |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    for (name, s) in &runs {
        let _ = writeln!(
            md,
            "| {name} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {} |",
            peak(s, |s| s.car.accel[1]),
            peak(s, |s| s.forces.accel[0]),
            peak(s, |s| s.forces.total[0]),
            peak(s, |s| s.forces.home[0]),
            peak(s, |s| s.car.v),
            s.last().map_or(0, |s| s.car.collisions)
        );
    }
    let _ = writeln!(md);
    Ok(())
}
