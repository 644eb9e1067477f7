//! End-to-end: start-up refusals of the real binary. Input the gateway
//! cannot use (a device as a file, a file too big, a CPU that does not
//! exist, a car with no range sensor) ends the process at once with exit
//! code 2 and a message naming what is wrong, before anything is started.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;
use std::process::Output;

use e2e::gateway::WAIT;

/// The binary cargo built for these tests.
const GATEWAY: &str = env!("CARGO_BIN_EXE_teleop-gateway");

/// Run the gateway with `args` (on a free loopback port); it must exit by
/// itself within [`WAIT`].
async fn run(args: &[&str]) -> Output {
    let child = tokio::process::Command::new(GATEWAY)
        .args(["--bind", "127.0.0.1:0"])
        .args(args)
        .env_remove("TELEOP_TOKEN")
        .stdin(std::process::Stdio::null())
        .kill_on_drop(true)
        .output();
    tokio::time::timeout(WAIT, child)
        .await
        .unwrap_or_else(|_| panic!("teleop-gateway {args:?} did not exit by itself"))
        .unwrap()
}

/// Exit code 2, nothing on stdout (it never claimed to listen), and every
/// one of `needles` in the message on stderr.
fn refused(out: &Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(out.stdout.is_empty(), "it must not claim to listen");
    for n in needles {
        assert!(err.contains(n), "{n:?} missing from: {err}");
    }
}

/// A config file in the test's temp dir with `text`.
fn config_file(name: &str, text: &str) -> PathBuf {
    let path = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[tokio::test]
async fn a_device_as_config_or_scene_is_refused_not_read_forever() {
    let out = run(&["--config", "/dev/zero"]).await;
    refused(&out, &["/dev/zero", "not a regular file"]);
    let out = run(&["--sim", "--sim-scene", "/dev/urandom"]).await;
    refused(&out, &["--sim-scene", "/dev/urandom", "not a regular file"]);
    let out = run(&["--config", "/tmp"]).await;
    refused(&out, &["not a regular file"]);
}

#[tokio::test]
async fn a_config_or_scene_file_over_the_cap_is_refused() {
    // A valid TOML comment, just too long: refused for its size, not parsed.
    let big = format!("# {}\n", "x".repeat(2 << 20));
    let path = config_file("big.toml", &big);
    let out = run(&["--config", path.to_str().unwrap()]).await;
    refused(&out, &["larger than 1048576 bytes"]);
    let out = run(&["--sim", "--sim-scene", path.to_str().unwrap()]).await;
    refused(&out, &["--sim-scene", "larger than 1048576 bytes"]);
    let _ = std::fs::remove_file(path);
}

#[tokio::test]
async fn a_loop_cpu_that_does_not_exist_is_refused() {
    // CPU 99 on any machine with fewer; 1023 (the largest accepted number) otherwise.
    let n = std::thread::available_parallelism().map_or(1, |n| n.get());
    let cpu = if n <= 99 { 99 } else { 1023 };
    let path = config_file("cpu.toml", &format!("[control]\ncpu = {cpu}\n"));
    let out = run(&["--config", path.to_str().unwrap()]).await;
    refused(&out, &["control.cpu", &format!("CPU {cpu} does not exist")]);
    let _ = std::fs::remove_file(path);
}

#[tokio::test]
async fn a_car_without_range_sensors_is_refused() {
    let path = config_file("nosensors.toml", "[vehicle]\nsensors = []\n");
    let out = run(&["--config", path.to_str().unwrap()]).await;
    refused(&out, &["vehicle.sensors", "at least one range sensor"]);
    // The same file with --sim: the check is the file's, before the simulator replaces the sensors.
    let out = run(&["--sim", "--config", path.to_str().unwrap()]).await;
    refused(&out, &["vehicle.sensors"]);
    let _ = std::fs::remove_file(path);
}
