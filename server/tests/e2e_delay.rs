//! End-to-end: `teleop-gateway --sim --sim-delay-ms` puts a slow network
//! between the gateway and the simulated car; the telemetry shows the round
//! trip it adds and the passivity controller's report.
#![allow(clippy::unwrap_used)]

use e2e::gateway::Gateway;

/// The binary cargo built for these tests.
const GATEWAY: &str = env!("CARGO_BIN_EXE_teleop-gateway");

#[tokio::test]
async fn a_delayed_car_link_shows_its_round_trip_and_the_passivity_report() {
    let gw = Gateway::start(
        GATEWAY,
        // Inside what the vehicle protocol's timers tolerate (a round trip
        // under the 100 ms Hello interval: docs/gateway.md).
        &["--sim", "--sim-human", "idle", "--sim-delay-ms", "40"],
    )
    .await
    .unwrap();
    let mut ws = gw.ws("").await.unwrap();
    // The heartbeat echo crosses the relay both ways: at least 80 ms. The
    // handshake's round trip can be measured before the first telemetry has
    // crossed the relay, so the link is up a frame or two later.
    let f = ws
        .until("a measured round trip on a link that is up", |f| {
            f["links"]["vehicle"]["rtt_ms"].as_f64().is_some()
                && f["links"]["vehicle"]["up"] == true
        })
        .await
        .unwrap();
    let rtt = f["links"]["vehicle"]["rtt_ms"].as_f64().unwrap();
    assert!(rtt >= 80.0, "rtt {rtt} ms: {f}\n{}", gw.log());
    let p = &f["passivity"];
    for key in ["active", "alpha", "force", "energy_j", "dissipated_j"] {
        assert!(p.get(key).is_some(), "passivity lacks {key}: {f}");
    }
    assert_eq!(f["mode"]["feedback"]["passivity"], true, "on by default");
}

#[tokio::test]
async fn a_bad_delay_is_refused_at_start() {
    let out = std::process::Command::new(GATEWAY)
        .args(["--sim", "--sim-delay-ms", "-3"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--sim-delay-ms"));
}
