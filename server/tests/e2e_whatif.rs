//! End-to-end: `POST /api/whatif` on the real `teleop-gateway --sim`: the
//! same refusals as `PUT /api/gains`, predictions for the candidate and the
//! current gains, and nothing live changed.
#![allow(clippy::unwrap_used)]

use e2e::gateway::Gateway;
use serde_json::{Value, json};

/// The binary cargo built for these tests.
const GATEWAY: &str = env!("CARGO_BIN_EXE_teleop-gateway");

const JSON: &[(&str, &str)] = &[("Content-Type", "application/json")];

fn figures(v: &Value) {
    assert!(
        v["stop_distance_m"].as_f64().is_some_and(f64::is_finite),
        "{v}"
    );
    assert!(
        v["settle_time_s"].is_null() || v["settle_time_s"].as_f64().is_some(),
        "{v}"
    );
    assert!(v["converged"].is_boolean(), "{v}");
    assert!(v["max_force_n"].as_f64().is_some_and(|f| f >= 0.0), "{v}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn whatif_predicts_the_candidate_and_the_current_gains_and_changes_nothing() {
    let g = Gateway::start(GATEWAY, &["--sim", "--sim-human", "script"])
        .await
        .unwrap();
    // Some driving first, so there is input to replay.
    tokio::time::sleep(std::time::Duration::from_secs(2)).await;
    let before = g.get("/api/gains").await.unwrap();

    // PUT /api/gains' refusals: 422 naming the field (the JSON content
    // type is the guard's, in front of every state-changing route: web.rs).
    for (body, field) in [
        (r#"{"gains": {"kp": 9999}}"#, "kp"),
        (r#"{"gains": {"nope": 1}}"#, "nope"),
        (r#"{"gains": 3}"#, "gains"),
        (r#"{"kp": 3}"#, "kp"),
    ] {
        let (status, v) = g
            .request("POST", "/api/whatif", JSON, Some(body))
            .await
            .unwrap();
        assert_eq!(status, 422, "{body}: {v}");
        assert_eq!(v["field"], field, "{body}: {v}");
    }

    let (status, v) = g
        .request(
            "POST",
            "/api/whatif",
            JSON,
            Some(r#"{"gains": {"kd": 1.0}}"#),
        )
        .await
        .unwrap();
    assert_eq!(status, 200, "{v}");
    figures(&v);
    figures(&v["current"]);
    figures(&v["last_10s"]["candidate"]);
    figures(&v["last_10s"]["current"]);
    assert_eq!(v["gains"]["kd"], 1.0);
    assert_eq!(v["world"], "scene");
    assert!(
        v["live"]["offset"].as_array().is_some_and(|o| o.len() == 3),
        "{v}"
    );
    // Nothing live changed.
    assert_eq!(g.get("/api/gains").await.unwrap(), before);
    assert_ne!(before["kd"], json!(1.0));
}
