//! The `teleop-sim` binary, run as a user would.

#![allow(clippy::unwrap_used)]

use std::process::{Command, Output};

fn sim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_teleop-sim"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn json(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout.clone()).unwrap();
    assert_eq!(text.trim().lines().count(), 1, "one JSON object: {text}");
    serde_json::from_str(text.trim()).unwrap()
}

#[test]
fn letgo_json_reports_the_measurements() {
    let out = sim(&[
        "letgo",
        "--kp",
        "15",
        "--kd",
        "0.5",
        "--accel",
        "0",
        "--duration",
        "6",
        "--json",
    ]);
    let v = json(&out);
    for key in [
        "stop_distance_m",
        "settle_time_s",
        "converged",
        "max_force_n",
        "duration_s",
    ] {
        assert!(v.get(key).is_some(), "missing {key}: {v}");
    }
    assert_eq!(v["duration_s"], 6.0);
    assert_eq!(v["converged"], true);
    assert!(v["stop_distance_m"].as_f64().unwrap() > 0.05);
    assert!(
        v["release_speed_mps"].as_f64().unwrap() > 0.3,
        "released while moving"
    );
    assert!(
        v["release_steer_rad"].as_f64().unwrap().abs() > 0.1,
        "and turning"
    );
}

#[test]
fn grip_sensor_stops_sooner_than_the_home_spring_alone() {
    let base = [
        "letgo",
        "--kp",
        "10",
        "--kd",
        "5",
        "--accel",
        "0",
        "--duration",
        "8",
        "--json",
    ];
    let without = json(&sim(&base));
    let mut args = base.to_vec();
    args.push("--grip-sensor");
    let with = json(&sim(&args));
    assert_eq!(with["grip_sensor"], true);
    let (w, wo) = (
        with["stop_distance_m"].as_f64().unwrap(),
        without["stop_distance_m"].as_f64().unwrap(),
    );
    assert!(w < wo, "grip sensor {w} m vs home spring {wo} m");
}

#[test]
fn same_seed_same_output_and_the_seed_matters() {
    let run = |seed: &str| {
        let out = sim(&[
            "letgo",
            "--accel",
            "20",
            "--duration",
            "5",
            "--seed",
            seed,
            "--json",
        ]);
        assert!(out.status.success());
        out.stdout
    };
    assert_eq!(run("7"), run("7"));
    assert_ne!(run("7"), run("8"));
}

#[test]
fn signs_flag_selects_the_mapping_convention() {
    // Fig 11's gains, where the conventions part ways.
    let run = |signs: &str| {
        json(&sim(&[
            "letgo",
            "--kp",
            "100",
            "--kd",
            "5",
            "--accel",
            "5",
            "--duration",
            "8",
            "--json",
            "--signs",
            signs,
        ]))
    };
    let consistent = run("consistent");
    assert_eq!(consistent["signs"]["speed"], 1.0);
    assert_eq!(consistent["signs"]["steer"], 1.0);
    assert_eq!(consistent["converged"], true, "{consistent}");
    let paper = run("paper");
    assert_eq!(paper["signs"]["speed"], -1.0);
    assert_eq!(paper["converged"], false, "{paper}");
    // The default is the paper's.
    let default = json(&sim(&[
        "letgo",
        "--kp",
        "100",
        "--kd",
        "5",
        "--accel",
        "5",
        "--duration",
        "8",
        "--json",
    ]));
    assert_eq!(default, paper);
}

#[test]
fn table_output_without_json() {
    let out = sim(&["letgo", "--accel", "0", "--duration", "5", "--grip-sensor"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("stop distance") && text.contains("converged"),
        "{text}"
    );
}

#[test]
fn help_documents_every_flag() {
    let out = sim(&["letgo", "--help"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for flag in [
        "--kp",
        "--kd",
        "--accel",
        "--grip-sensor",
        "--json",
        "--release-at",
        "--duration",
        "--seed",
        "--scene",
        "--beta",
        "--force-limit",
        "--no-back-emf",
        "--signs",
        "--accel-unit",
        "--delay-ms",
        "--delay-jitter-ms",
        "--passivity",
    ] {
        assert!(text.contains(flag), "{flag} missing from help:\n{text}");
    }
    assert!(
        text.contains("[default: 3]")
            && text.contains("[default: 20]")
            && text.contains("[default: paper]"),
        "{text}"
    );
    let out = sim(&["figures", "--help"]);
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("[default: paper]"), "{text}");
    for flag in [
        "--out",
        "--duration",
        "--sweep",
        "--seed",
        "--signs",
        "--accel-unit",
    ] {
        assert!(text.contains(flag), "{flag} missing from help:\n{text}");
    }
}

#[test]
fn bad_flags_and_values_exit_2_with_a_clear_error() {
    for (args, needle) in [
        (vec!["letgo", "--kp", "abc"], "not a number"),
        (vec!["letgo", "--kp", "NaN"], "not finite"),
        (vec!["letgo", "--kd", "-1"], "≥ 0"),
        (vec!["letgo", "--duration", "0"], "> 0"),
        (vec!["letgo", "--bogus"], "--bogus"),
        (vec!["letgo", "--kp", "1000"], "kp"),
        (vec!["letgo", "--release-at", "30"], "--release-at"),
        (
            vec!["letgo", "--scene", "/nonexistent/scene.toml"],
            "cannot read scene",
        ),
        (vec!["figures"], "--out"),
        (vec!["figures", "--out", "/tmp/x", "--sweep", "1"], "sweep"),
        (vec!["letgo", "--signs", "sideways"], "sideways"),
        (
            vec!["figures", "--out", "/tmp/x", "--signs", "both"],
            "possible values",
        ),
        (vec!["fly"], "fly"),
        (vec!["letgo", "--accel-unit", "furlong"], "possible values"),
        (vec!["letgo", "--delay-ms", "-5"], "≥ 0"),
        (vec!["letgo", "--delay-ms", "1e9"], "at most"),
        (vec!["letgo", "--delay-jitter-ms", "inf"], "not finite"),
    ] {
        let out = sim(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(out.stdout.is_empty(), "{args:?}: nothing on stdout");
    }
}

#[test]
fn an_unwritable_output_directory_is_a_runtime_error() {
    let out = sim(&["figures", "--out", "/proc/teleop-sim-cannot-write-here"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot create"));
}

#[test]
fn scene_files_load_from_toml_and_json() {
    let dir = std::env::temp_dir().join(format!("teleop-sim-scene-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let toml = dir.join("room.toml");
    std::fs::write(
        &toml,
        "start = [0.0, 0.0, 0.0]\nwalls = [[-5.0, -5.0, 5.0, -5.0]]\n",
    )
    .unwrap();
    let json_path = dir.join("room.json");
    std::fs::write(
        &json_path,
        r#"{"walls": [[-5, 5, 5, 5]], "boxes": [[3, 3, 1, 1, 0]]}"#,
    )
    .unwrap();
    for p in [&toml, &json_path] {
        let out = sim(&[
            "letgo",
            "--accel",
            "0",
            "--duration",
            "4",
            "--json",
            "--scene",
            p.to_str().unwrap(),
        ]);
        json(&out);
    }
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "boxes = [[0.0, 0.0, 0.0, 1.0, 0.0]]\n").unwrap();
    let out = sim(&["letgo", "--scene", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("boxes[0]"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn figures_writes_csv_svg_and_the_summary() {
    let dir = std::env::temp_dir().join(format!("teleop-sim-figs-{}", std::process::id()));
    let out = sim(&[
        "figures",
        "--out",
        dir.to_str().unwrap(),
        "--duration",
        "4",
        "--sweep",
        "2",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for n in 4..=11 {
        let prefix = format!("fig{n}_");
        let names: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|f| f.starts_with(&prefix))
            .collect();
        assert!(
            names.iter().any(|f| f.ends_with(".svg")),
            "fig {n} svg: {names:?}"
        );
        if n != 9 {
            assert!(
                names.iter().any(|f| f.ends_with(".csv")),
                "fig {n} csv: {names:?}"
            );
        }
    }
    let csv = std::fs::read_to_string(dir.join("fig4_joints.csv")).unwrap();
    assert!(csv.starts_with("t,q1,q2,q3,"));
    assert!(csv.lines().count() > 500);
    let svg = std::fs::read_to_string(dir.join("fig8_letgo.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("<polyline"));
    let summary = std::fs::read_to_string(dir.join("summary.md")).unwrap();
    for set in [
        "| 6 | 15 | 5 | 20 |",
        "| 8A, 9 | 15 | 0.5 | 0 |",
        "| 11 | 100 | 5 | 5 |",
    ] {
        assert!(summary.contains(set), "{set} missing:\n{summary}");
    }
    assert!(summary.contains("grip sensor: stop (m)"));
    // Both conventions: the let-go table, Fig 7 and its held-throttle variant.
    assert!(summary.contains("paper's signs") && summary.contains("consistent with R"));
    assert!(summary.contains("| consistent | 1 |") && summary.contains("| consistent | 0.1 |"));
    for f in [
        "fig7_obstacle_consistent.svg",
        "fig7_hold.svg",
        "fig8_letgo_consistent.svg",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn accel_unit_g_converts_once_at_the_edge() {
    let run = |accel: &str, unit: &str| {
        json(&sim(&[
            "letgo",
            "--accel",
            accel,
            "--accel-unit",
            unit,
            "--signs",
            "consistent",
            "--duration",
            "4",
            "--json",
        ]))
    };
    let g = run("20", "g");
    assert_eq!(g["accel_unit"], "g");
    assert_eq!(g["accel_n_per_g"], 20.0);
    let si = g["accel"].as_f64().unwrap();
    assert!((si - 20.0 / 9.80665).abs() < 1e-12, "{si}");
    // The same run as the SI value given directly.
    let m = run(&si.to_string(), "mps2");
    assert_eq!(m["accel_unit"], "mps2");
    assert_eq!(g["stop_distance_m"], m["stop_distance_m"]);
}

#[test]
fn delay_and_passivity_flags_reach_the_run_and_the_json() {
    let run = |extra: &[&str]| {
        let mut args = vec![
            "letgo",
            "--kp",
            "15",
            "--kd",
            "0.5",
            "--accel",
            "20",
            "--accel-unit",
            "g",
            "--signs",
            "consistent",
            "--duration",
            "12",
            "--json",
        ];
        args.extend_from_slice(extra);
        json(&sim(&args))
    };
    let plain = run(&[]);
    let late = run(&["--delay-ms", "100"]);
    let damped = run(&["--delay-ms", "100", "--passivity"]);
    let key = plain
        .as_object()
        .unwrap()
        .keys()
        .find(|k| k.contains("dissipated"))
        .cloned()
        .expect("a dissipated-energy key");
    assert_eq!(plain[&key], 0.0);
    assert_eq!(late[&key], 0.0, "passivity off dissipates nothing");
    assert!(damped[&key].as_f64().unwrap() > 0.0, "{damped}");
    assert_eq!(late["delay_ms"], 100.0);
    assert_eq!(damped["passivity"], true);
    // The delay changes the run; the passivity controller changes it back toward a stop.
    assert_ne!(plain["stop_distance_m"], late["stop_distance_m"]);
    assert_eq!(damped["converged"], true, "{damped}");
    assert_eq!(late["converged"], false, "{late}");
}
