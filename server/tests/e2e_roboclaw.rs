//! End-to-end: `--sim --sim-arm roboclaw`, the arm's motors on two emulated Roboclaws multi-dropped on one pty.
#![allow(clippy::unwrap_used)]

/// `--sim --sim-arm roboclaw`: the real binary drives its arm through two
/// emulated Roboclaws on a pty, and `/metrics` counts their packets.
#[tokio::test]
async fn sim_arm_roboclaw_runs_and_metrics_count_the_roboclaw_packets() {
    let gw = e2e::gateway::Gateway::start(
        env!("CARGO_BIN_EXE_teleop-gateway"),
        &["--sim", "--sim-arm", "roboclaw"],
    )
    .await
    .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    loop {
        let (status, text) = gw.request("GET", "/metrics", &[], None).await.unwrap();
        assert_eq!(status, 200);
        let text = text.as_str().unwrap_or_default().to_string();
        let packets = text
            .lines()
            .find_map(|l| l.strip_prefix("teleop_roboclaw_packets_total "))
            .and_then(|v| v.trim().parse::<u64>().ok());
        if packets.is_some_and(|p| p > 0) && text.contains("teleop_link_up{link=\"arm\"} 1") {
            assert!(text.contains("teleop_roboclaw_timeouts_total"));
            assert!(text.contains("teleop_roboclaw_crc_errors_total"));
            break;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "no Roboclaw traffic in /metrics:\n{text}\n{}",
            gw.log()
        );
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
}
