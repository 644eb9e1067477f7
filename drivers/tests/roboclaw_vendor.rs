//! The vendor's Python library (`basicmicro` 2.0.10, pip) as a test peer: it drives two emulated Roboclaws multi-dropped on one pty.
//!
//! The interpreter is `$BASICMICRO_PYTHON` or `$TELEOP_PYTHON`, else
//! `target/py-venv/bin/python`, made on first use with the pinned library
//! (`e2e::peers`). Without it the test fails, unless `TELEOP_SKIP_PEERS=1`,
//! where it says so and passes.
#![allow(clippy::unwrap_used)]

use sim::emu::roboclaw::{RoboclawBusConfig, RoboclawConfig, RoboclawEmu};
use std::process::Command;

fn python() -> Option<std::path::PathBuf> {
    e2e::peers::python(&["BASICMICRO_PYTHON", "TELEOP_PYTHON"], &["basicmicro"])
}

#[test]
fn the_vendor_library_drives_two_roboclaws_on_one_line_and_none_answers_for_the_other() {
    let Some(py) = python() else { return };
    let emu = RoboclawEmu::spawn_bus(RoboclawBusConfig {
        devices: vec![
            RoboclawConfig::default(),
            RoboclawConfig {
                address: 0x81,
                battery_v: 24.3,
                ..RoboclawConfig::default()
            },
        ],
        baud: 115_200,
        link_path: None,
    })
    .unwrap();
    let script = e2e::peers::dir().join("basicmicro_peer.py");
    let out = Command::new(py)
        .arg(script)
        .arg(emu.path())
        .arg("115200")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let version = serde_json::json!([true, format!("{}\n", sim::emu::roboclaw::VERSION)]);
    assert_eq!(v["version_0x80"], version, "{v}");
    assert_eq!(v["version_0x81"], version, "{v}");
    // Reads give (success 1, values…); 0x81 reports its own battery: no reply crossed over.
    assert_eq!(v["battery_0x80"], serde_json::json!([1, 121]), "{v}");
    assert_eq!(v["battery_0x81"], serde_json::json!([1, 243]), "{v}");
    assert_eq!(v["status_0x80"], serde_json::json!([1, 0]), "{v}");
    assert_eq!(v["status_0x81"], serde_json::json!([1, 0]), "{v}");
    for k in [
        "timeout_0x80",
        "timeout_0x81",
        "duty_0x81_m1",
        "duty_0x80_m1m2",
        "duty_0x81_m2",
    ] {
        assert_eq!(v[k], true, "{k}: {v}");
    }
    assert_eq!(v["enc_0x80_m1"][0], 1, "{v}");
    assert_eq!(v["enc_0x81_m1"][0], 1, "{v}");
    let (a, b) = (emu.stats_of(0x80).unwrap(), emu.stats_of(0x81).unwrap());
    assert_eq!(a.serial_timeout, std::time::Duration::from_millis(500));
    assert_eq!(b.applied, [-32752, 2000]);
    assert_eq!(a.applied, [1000, -1000]);
    // Exactly the requests sent to each: 0x80 did not answer the packet to 0x81
    // whose data holds `80 10` (ReadEncoderM1 to 0x80) — the decoder defect, fixed.
    assert_eq!((a.requests, b.requests), (6, 7), "{a:?} {b:?}");
    assert_eq!((a.crc_errors, b.crc_errors), (0, 0));
}
