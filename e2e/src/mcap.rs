//! Reading the gateway's recordings with the MCAP project's own Python
//! reader (`server/tests/py/read_mcap.py`, pip `mcap` + `mcap-ros2-support`).

use std::path::{Path, PathBuf};

use serde_json::Value;

/// The Python with `mcap` and `mcap-ros2-support` (`$TELEOP_PYTHON`, else the
/// venv `.ci/run` makes), or `None` outside CI (the test is skipped); under
/// `CI=true` a missing reader fails the test.
pub fn python() -> Option<PathBuf> {
    let path = std::env::var_os("TELEOP_PYTHON").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/py-venv/bin/python"),
        PathBuf::from,
    );
    let ok = std::process::Command::new(&path)
        .args(["-c", "import mcap, mcap_ros2"])
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some(path);
    }
    let msg = format!(
        "no Python with mcap and mcap-ros2-support at {} (set TELEOP_PYTHON, or run .ci/run)",
        path.display()
    );
    assert!(std::env::var("CI").as_deref() != Ok("true"), "{msg}");
    eprintln!("skipping: {msg}");
    None
}

/// What `read_mcap.py` found in `file`: a JSON summary (topics, schemas,
/// decode errors, samples).
pub fn read(py: &Path, file: &Path) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../server/tests/py/read_mcap.py");
    let out = std::process::Command::new(py)
        .arg(script)
        .arg(file)
        .output()
        .unwrap_or_else(|e| panic!("running the MCAP reader: {e}"));
    assert!(
        out.status.success(),
        "reader failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("reader's JSON: {e}"))
}
