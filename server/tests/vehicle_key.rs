//! The vehicle link's key, as an operator meets it: `keygen`, a key file that
//! others can read, no key at all, and the explicit insecure bench mode.
#![allow(clippy::unwrap_used)]

use std::io::{BufRead as _, BufReader};
use std::os::unix::fs::PermissionsExt as _;
use std::process::{Command, Stdio};

const BIN: &str = env!("CARGO_BIN_EXE_teleop-gateway");

fn dir() -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("teleop-key-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A config for hardware that is not there, with `extra` under `[vehicle]`.
fn config(name: &str, extra: &str) -> std::path::PathBuf {
    let p = dir().join(name);
    std::fs::write(
        &p,
        format!(
            "[arm]\nport = \"/nonexistent/ttyACM-teleop-test\"\n[vehicle]\naddress = \"127.0.0.1:9\"\nlocal = \"127.0.0.1:0\"\n{extra}\n"
        ),
    )
    .unwrap();
    p
}

#[test]
fn keygen_writes_a_private_key_once() {
    let key = dir().join("fresh.key");
    let _ = std::fs::remove_file(&key);
    let out = Command::new(BIN).arg("keygen").arg(&key).output().unwrap();
    assert!(out.status.success(), "{out:?}");
    let text = std::fs::read_to_string(&key).unwrap();
    assert_eq!(text.trim().len(), 64);
    assert!(text.trim().chars().all(|c| c.is_ascii_hexdigit()));
    let mode = std::fs::metadata(&key).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o600);
    // Never overwritten: a second keygen fails and leaves the key as it was.
    let again = Command::new(BIN).arg("keygen").arg(&key).output().unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert_eq!(std::fs::read_to_string(&key).unwrap(), text);
    assert!(drivers::vehicle::auth::Key::load(&key).is_ok());
}

#[test]
fn real_hardware_without_a_key_refuses_to_start() {
    let cfg = config("nokey.toml", "");
    let out = Command::new(BIN)
        .args(["--bind", "127.0.0.1:0", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no vehicle key") && err.contains("keygen"),
        "{err}"
    );
    assert!(!String::from_utf8_lossy(&out.stdout).contains("listening"));
}

#[test]
fn a_key_file_others_can_read_is_refused() {
    let key = dir().join("open.key");
    let _ = std::fs::remove_file(&key);
    assert!(
        Command::new(BIN)
            .arg("keygen")
            .arg(&key)
            .status()
            .unwrap()
            .success()
    );
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
    let cfg = config(
        "openkey.toml",
        &format!("key_file = {:?}", key.display().to_string()),
    );
    let out = Command::new(BIN)
        .args(["--bind", "127.0.0.1:0", "--config"])
        .arg(&cfg)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("chmod 600"), "{err}");
    // Garbage and a directory: each a clear refusal.
    let p = dir().join("garbage.key");
    std::fs::write(&p, "not a key").unwrap();
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
    let e = drivers::vehicle::auth::Key::load(&p)
        .unwrap_err()
        .to_string();
    assert!(e.contains("64 hexadecimal digits"), "{e}");
    let e = drivers::vehicle::auth::Key::load(&dir())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("not a regular file") || e.contains("lets others"),
        "{e}"
    );
}

#[test]
fn insecure_bench_mode_starts_with_a_warning() {
    let cfg = config("insecure.toml", "insecure = true");
    let mut child = Command::new(BIN)
        .args(["--bind", "127.0.0.1:0", "--config"])
        .arg(&cfg)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(line.starts_with("listening on http://"), "{line}");
    let _ = Command::new("kill").arg(child.id().to_string()).status();
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("not authenticated"), "{err}");
}

/// Start the real binary on `cfg` and wait at most 10 s for it to end.
fn refused_within_seconds(cfg: &std::path::Path) -> String {
    let mut child = Command::new(BIN)
        .args(["--bind", "127.0.0.1:0", "--config"])
        .arg(cfg)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            assert_eq!(status.code(), Some(2), "{status:?}");
            break;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            panic!("start-up hung on {}", cfg.display());
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    err
}

#[test]
fn a_fifo_as_the_key_file_is_refused_without_hanging() {
    let fifo = dir().join("fifo.key");
    let _ = std::fs::remove_file(&fifo);
    let made = Command::new("mkfifo")
        .arg("-m")
        .arg("600")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(made.success());
    let cfg = config(
        "fifokey.toml",
        &format!("key_file = {:?}", fifo.display().to_string()),
    );
    let err = refused_within_seconds(&cfg);
    assert!(err.contains("not a regular file"), "{err}");
}

#[test]
fn a_constant_key_is_refused() {
    for (name, byte) in [("zero.key", "00"), ("ones.key", "ff"), ("sevens.key", "77")] {
        let key = dir().join(name);
        std::fs::write(&key, format!("{}\n", byte.repeat(32))).unwrap();
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
        let cfg = config(
            &format!("{name}.toml"),
            &format!("key_file = {:?}", key.display().to_string()),
        );
        let err = refused_within_seconds(&cfg);
        assert!(err.contains("anyone can guess it"), "{name}: {err}");
    }
}
