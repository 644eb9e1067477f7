//! Reading the gateway's recordings with the MCAP project's own Python
//! reader (`tests/peers/read_mcap.py`, pip `mcap` + `mcap-ros2-support`).

use std::path::{Path, PathBuf};

use serde_json::Value;

/// The Python with `mcap` and `mcap-ros2-support` ([`crate::peers::python`]:
/// `$TELEOP_PYTHON`, else the venv, made on first use); `None`: skipped under
/// `TELEOP_SKIP_PEERS=1`.
pub fn python() -> Option<PathBuf> {
    crate::peers::python(&["TELEOP_PYTHON"], &["mcap", "mcap_ros2"])
}

/// What `read_mcap.py` found in `file`: a JSON summary (topics, schemas,
/// decode errors, samples).
pub fn read(py: &Path, file: &Path) -> Value {
    let script = crate::peers::dir().join("read_mcap.py");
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
