//! The release and the obstacle push with a slow vehicle link: telemetry
//! and commands both late by D each way, the passivity controller on and
//! off (`sweep_delay_passivity`, `fig7_hold_delay`).

use std::fmt::Write as _;
use std::path::Path;

use control_core::MappingSigns;
use sim::delay::LinkDelay;
use sim::simulation::Simulation;

use crate::experiments::{LetGo, LetGoResult, ObstacleApproach};
use crate::figures::PER_G;
use crate::svg::{Figure, Panel, Series};

/// Latencies each way of the full sweep, ms.
pub const DELAYS_MS: [f64; 9] = [0.0, 25.0, 50.0, 100.0, 150.0, 200.0, 300.0, 400.0, 500.0];

/// Latencies each way of the obstacle push, ms.
const PUSH_DELAYS_MS: [f64; 3] = [0.0, 100.0, 300.0];

/// One release: the measurements and the energy the controller dissipated.
struct Cell {
    r: LetGoResult,
    dissipated_j: f64,
}

fn release(base: &LetGo, delay_ms: f64, passivity: bool) -> Result<Cell, String> {
    let exp = LetGo {
        link_delay: LinkDelay {
            delay_s: delay_ms * 1e-3,
            jitter_s: 0.0,
            seed: base.seed,
        },
        passivity,
        ..base.clone()
    };
    let (mut last, mut total) = (0.0, 0.0);
    let r = exp
        .run_with(|s| {
            let d = s.passivity.dissipated_j;
            if d < last {
                last = 0.0;
            }
            total += d - last;
            last = d;
        })
        .map_err(|e| e.to_string())?;
    Ok(Cell {
        r,
        dissipated_j: total,
    })
}

/// `n` of the sweep's latencies, spread over the whole range.
fn delays(n: usize) -> Vec<f64> {
    let all = &DELAYS_MS;
    if n >= all.len() {
        return all.to_vec();
    }
    let n = n.max(2);
    (0..n).map(|i| all[i * (all.len() - 1) / (n - 1)]).collect()
}

/// Writes the sweep and the obstacle push under delay, and their tables into `md`.
pub fn generate(
    dir: &Path,
    md: &mut String,
    seed: u64,
    duration: f64,
    points: usize,
) -> Result<(), String> {
    let base = LetGo {
        kp: 15.0,
        kd: 0.5,
        accel: 20.0 * PER_G,
        signs: MappingSigns::CONSISTENT_WITH_R,
        seed,
        duration,
        ..LetGo::default()
    };
    let sets = [
        ("Fig 8B: K_p 15, K_d 0.5", base.clone()),
        ("Fig 6: K_p 15, K_d 5", LetGo { kd: 5.0, ..base }),
    ];
    let ds = delays(points);
    let _ = writeln!(
        md,
        "## The release over a slow link: time-domain passivity\n\n\
         The paper's gains in its units (A 20 N per g), signs consistent with R, no grip sensor; the car's \
         telemetry and the commands are both late by D each way. Passivity: the controller of \
         `control_core::passivity` on F_a + F_c. Stop distances of runs that did not converge are up to \
         the end ({duration:.0} s) and marked **no**. Dissipated: energy the passivity controller took \
         out over the run ([sweep_delay_passivity.svg](sweep_delay_passivity.svg)).\n"
    );
    let _ = writeln!(
        md,
        "| gains | D each way (ms) | off: stop (m) | conv. | peak F (N) | on: stop (m) | conv. | peak F (N) | dissipated (J) |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|");
    let mut csv = String::from(
        "gains,delay_ms,passivity,converged,stop_distance_m,settle_time_s,max_force_n,energy_dissipated_j\n",
    );
    let mut stop = Vec::new();
    let mut force = Vec::new();
    for (name, exp) in &sets {
        let mut lines: [Vec<(f64, f64)>; 4] = Default::default();
        for &d in &ds {
            let off = release(exp, d, false)?;
            let on = release(exp, d, true)?;
            let conv = |c: &Cell| {
                if c.r.released.converged {
                    "yes"
                } else {
                    "**no**"
                }
            };
            let _ = writeln!(
                md,
                "| {name} | {d} | {:.2} | {} | {:.1} | {:.2} | {} | {:.1} | {:.3} |",
                off.r.released.stop_distance_m,
                conv(&off),
                off.r.released.max_force_n,
                on.r.released.stop_distance_m,
                conv(&on),
                on.r.released.max_force_n,
                on.dissipated_j
            );
            for (c, p) in [(&off, false), (&on, true)] {
                let _ = writeln!(
                    csv,
                    "{name},{d},{p},{},{:.4},{},{:.4},{:.5}",
                    c.r.released.converged,
                    c.r.released.stop_distance_m,
                    c.r.released
                        .settle_time_s
                        .map_or(String::new(), |t| format!("{t:.3}")),
                    c.r.released.max_force_n,
                    c.dissipated_j
                );
            }
            lines[0].push((d, off.r.released.stop_distance_m));
            lines[1].push((d, on.r.released.stop_distance_m));
            lines[2].push((d, off.r.released.max_force_n));
            lines[3].push((d, on.r.released.max_force_n));
        }
        let [s_off, s_on, f_off, f_on] = lines;
        stop.push(Series::new(format!("{name}, passivity off"), s_off).dashed());
        stop.push(Series::new(format!("{name}, passivity on"), s_on));
        force.push(Series::new(format!("{name}, off"), f_off).dashed());
        force.push(Series::new(format!("{name}, on"), f_on));
    }
    let _ = writeln!(md);
    write(dir, "sweep_delay_passivity.csv", &csv)?;
    let fig = Figure {
        caption: "Let go over a slow link: A 20 N/g, consistent signs, no grip sensor; \
                  telemetry and commands late by D each way"
            .into(),
        panels: vec![
            Panel {
                title: "stop distance (not converged: up to the end)".into(),
                x_label: "D each way (ms)".into(),
                y_label: "m".into(),
                series: stop,
                equal_aspect: false,
            },
            Panel {
                title: "peak haptic force after the release".into(),
                x_label: "D each way (ms)".into(),
                y_label: "N".into(),
                series: force,
                equal_aspect: false,
            },
        ],
        columns: 2,
    };
    write(dir, "sweep_delay_passivity.svg", &fig.to_svg())?;
    obstacle_push(dir, md, seed, 1.5 * duration)
}

fn write(dir: &Path, name: &str, text: &str) -> Result<(), String> {
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// Fig 7's held throttle (consistent signs, 0.1 rad push, A 20 N/g) over a slow link.
fn obstacle_push(dir: &Path, md: &mut String, seed: u64, duration: f64) -> Result<(), String> {
    let exp = ObstacleApproach {
        signs: MappingSigns::CONSISTENT_WITH_R,
        seed,
        duration,
        ..ObstacleApproach::default()
    };
    let _ = writeln!(
        md,
        "### Fig 7's held throttle over a slow link\n\n\
         The obstacle corridor, K_p 15, K_d 5, A 20 N per g, D 60 from 1 m, consistent signs, the hand \
         holding θ3 at {} rad for {duration:.0} s ([fig7_hold_delay.svg](fig7_hold_delay.svg)). \
         Contact: ticks pressed against a wall.\n",
        exp.push_rad
    );
    let _ = writeln!(
        md,
        "| D each way (ms) | passivity | farthest x (m) | closest front range (m) | contact ticks | max v (m/s) | peak F (N) | dissipated (J) |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|");
    let mut xs = Vec::new();
    for d in PUSH_DELAYS_MS {
        for passivity in [false, true] {
            let mut cfg = exp.config();
            cfg.gains.accel = [20.0 * PER_G, 20.0 * PER_G, 0.0];
            cfg.link_delay = LinkDelay {
                delay_s: d * 1e-3,
                jitter_s: 0.0,
                seed,
            };
            cfg.mode.feedback.passivity = passivity;
            let mut sim = Simulation::new(cfg).map_err(|e| e.to_string())?;
            let (mut max_x, mut min_r, mut max_v, mut peak_f) =
                (f64::MIN, f64::MAX, 0.0f64, 0.0f64);
            let (mut last, mut total) = (0.0, 0.0);
            let mut trace = Vec::new();
            sim.run(duration, |s| {
                max_x = max_x.max(s.car.pose[0]);
                if s.n_ranges > 0 {
                    min_r = min_r.min(s.ranges[0]);
                }
                max_v = max_v.max(s.car.v.abs());
                let f = s.forces.total;
                peak_f = peak_f.max((f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt());
                let dj = s.passivity.dissipated_j;
                if dj < last {
                    last = 0.0;
                }
                total += dj - last;
                last = dj;
                trace.push((s.t, s.car.pose[0]));
            });
            let contact = sim.car().truth().collisions;
            let _ = writeln!(
                md,
                "| {d} | {} | {max_x:.2} | {min_r:.2} | {contact} | {max_v:.2} | {peak_f:.1} | {total:.3} |",
                if passivity { "on" } else { "off" }
            );
            let s = Series::new(
                format!(
                    "D {d} ms, passivity {}",
                    if passivity { "on" } else { "off" }
                ),
                trace,
            );
            xs.push(if passivity { s } else { s.dashed() });
        }
    }
    let _ = writeln!(md);
    let fig = Figure {
        caption: "Fig 7, hand holding the throttle at 0.1 rad over a slow link: K_p 15, K_d 5, \
                  A 20 N/g, D 60, consistent signs; the car's body touches the wall at x = 5.65 m"
            .into(),
        panels: vec![Panel {
            title: "distance down the corridor".into(),
            x_label: "time (s)".into(),
            y_label: "x (m)".into(),
            series: xs,
            equal_aspect: false,
        }],
        columns: 1,
    };
    write(dir, "fig7_hold_delay.svg", &fig.to_svg())
}
