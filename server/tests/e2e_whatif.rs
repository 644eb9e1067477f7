//! End-to-end: `POST /api/whatif` on the real `teleop-gateway --sim`: the
//! same refusals as `PUT /api/gains`, predictions for the candidate and the
//! current gains, and nothing live changed; clients that hang up leave
//! nothing running, one worker thread, a full queue is 503 with
//! `Retry-After`.
#![allow(clippy::unwrap_used)]

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use e2e::gateway::{Gateway, WAIT};
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
use tokio::net::TcpStream;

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

const BODY: &str = r#"{"gains": {"kd": 0.5}}"#;

/// `POST /api/whatif` written on a fresh connection, then the connection
/// dropped without reading a byte: a client that hangs up.
async fn post_and_hang_up(addr: SocketAddr) -> std::io::Result<()> {
    let mut s = TcpStream::connect(addr).await?;
    s.write_all(whatif_request(addr).as_bytes()).await
}

fn whatif_request(addr: SocketAddr) -> String {
    format!(
        "POST /api/whatif HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{BODY}",
        BODY.len()
    )
}

/// `POST /api/whatif`, waiting for the answer: status, headers (lower case), body.
async fn whatif_raw(addr: SocketAddr) -> (u16, String, String) {
    let mut s = TcpStream::connect(addr).await.unwrap();
    s.write_all(whatif_request(addr).as_bytes()).await.unwrap();
    let mut raw = Vec::new();
    tokio::time::timeout(WAIT, s.read_to_end(&mut raw))
        .await
        .unwrap()
        .unwrap();
    let text = String::from_utf8_lossy(&raw).into_owned();
    let (head, body) = text.split_once("\r\n\r\n").unwrap();
    let status = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    (status, head.to_ascii_lowercase(), body.to_string())
}

/// A counter of `/metrics`.
async fn metric(g: &Gateway, name: &str) -> u64 {
    let (_, text) = g.request("GET", "/metrics", &[], None).await.unwrap();
    let text = text.as_str().unwrap_or_default().to_string();
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
        .unwrap_or_else(|| panic!("no {name} in /metrics"))
}

/// Threads of `pid` named `name`.
fn threads_named(pid: u32, name: &str) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/task"))
        .map(|tasks| {
            tasks
                .flatten()
                .filter(|t| {
                    std::fs::read_to_string(t.path().join("comm"))
                        .is_ok_and(|c| c.trim_end() == name)
                })
                .count()
        })
        .unwrap_or(0)
}

/// The `/proc` directory of the what-if worker thread of `pid`.
fn worker_task(pid: u32) -> std::path::PathBuf {
    std::fs::read_dir(format!("/proc/{pid}/task"))
        .unwrap()
        .flatten()
        .map(|t| t.path())
        .find(|t| std::fs::read_to_string(t.join("comm")).is_ok_and(|c| c.trim_end() == "whatif"))
        .expect("no whatif thread")
}

/// A field of a task's `stat` by its number in proc(5) (3 is the state).
fn stat_field(task: &std::path::Path, n: usize) -> i64 {
    let stat = std::fs::read_to_string(task.join("stat")).unwrap();
    let after = &stat[stat.rfind(')').unwrap() + 2..];
    after
        .split_whitespace()
        .nth(n - 3)
        .unwrap()
        .parse()
        .unwrap()
}

/// The CPUs a task may run on (`Cpus_allowed_list`, e.g. `0,2-3`).
fn cpus_allowed(task: &std::path::Path) -> Vec<usize> {
    let status = std::fs::read_to_string(task.join("status")).unwrap();
    let list = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .unwrap()
        .trim();
    list.split(',')
        .flat_map(|r| {
            let (a, b) = r.split_once('-').unwrap_or((r, r));
            a.parse::<usize>().unwrap()..=b.parse::<usize>().unwrap()
        })
        .collect()
}

/// CPU time a task has used, s (`schedstat`'s first field, ns).
fn cpu_s(task: &std::path::Path) -> f64 {
    let s = std::fs::read_to_string(task.join("schedstat")).unwrap();
    s.split_whitespace().next().unwrap().parse::<f64>().unwrap() / 1e9
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn abandoned_whatifs_are_dropped_or_stopped_on_one_worker_while_estop_answers() {
    // The loop at normal priority, as with `realtime = false`: where 20
    // abandoning clients once made an e-stop take 2.8 s. Pinned to the last
    // CPU, when there are two, to see the worker keep off it.
    let cpus = server::config::allowed_cpus().unwrap();
    let loop_cpu = cpus.last().copied().filter(|_| cpus.len() >= 2);
    let config = e2e::gateway::TempConfig::write(&format!(
        "[control]\nrealtime = false\ncpu = {}\n",
        loop_cpu.map_or(-1, |c| c as i64)
    ))
    .unwrap();
    let g = Gateway::start(
        GATEWAY,
        &["--sim", "--sim-human", "script", "--config", &config.path()],
    )
    .await
    .unwrap();
    let addr = g.addr();
    let pid = g.pid().unwrap();
    tokio::time::sleep(Duration::from_secs(1)).await;
    // One answered prediction first: the worker is up, and the time one takes.
    let (status, _, body) = whatif_raw(addr).await;
    assert_eq!(status, 200, "{body}");
    let one: Value = serde_json::from_str(&body).unwrap();
    assert_eq!(threads_named(pid, "whatif"), 1);
    let worker = worker_task(pid);
    // The lowest priority there is: SCHED_IDLE (policy 5), else nice 19.
    let (policy, nice) = (stat_field(&worker, 41), stat_field(&worker, 19));
    assert!(policy == 5 || nice == 19, "policy {policy}, nice {nice}");
    if let Some(cpu) = loop_cpu {
        assert!(!cpus_allowed(&worker).contains(&cpu), "{worker:?}");
    }
    let completed0 = metric(&g, "teleop_whatif_completed_total").await;
    let cpu0 = cpu_s(&worker);

    // 20 clients that post and hang up, over and over, for 3 s.
    let flood_s = 3.0;
    let end = Instant::now() + Duration::from_secs_f64(flood_s);
    let posted = Arc::new(AtomicU64::new(0));
    let clients: Vec<_> = (0..20)
        .map(|_| {
            let posted = posted.clone();
            tokio::spawn(async move {
                while Instant::now() < end {
                    if post_and_hang_up(addr).await.is_ok() {
                        posted.fetch_add(1, Ordering::Relaxed);
                    }
                    tokio::time::sleep(Duration::from_millis(5)).await;
                }
            })
        })
        .collect();
    // Meanwhile: the e-stop and the health check answer at once, and one
    // worker thread is all there ever is.
    let (mut estop_max, mut most_threads, mut estops) = (Duration::ZERO, 0, 0);
    while Instant::now() < end {
        let t0 = Instant::now();
        let (status, v) = g.request("POST", "/api/estop", &[], None).await.unwrap();
        estop_max = estop_max.max(t0.elapsed());
        assert_eq!(status, 200, "{v}");
        assert_eq!(g.get("/api/health").await.unwrap()["estop"], true);
        most_threads = most_threads.max(threads_named(pid, "whatif"));
        estops += 1;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    for c in clients {
        c.await.unwrap();
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let worker_cpu_s = cpu_s(&worker) - cpu0;
    let posted = posted.load(Ordering::Relaxed);
    let [accepted, refused, started, completed, cancelled] =
        ["accepted", "refused", "started", "completed", "cancelled"]
            .map(|c| format!("teleop_whatif_{c}_total"));
    let (accepted, refused, started, completed, cancelled) = (
        metric(&g, &accepted).await.saturating_sub(1),
        metric(&g, &refused).await,
        metric(&g, &started).await.saturating_sub(1),
        metric(&g, &completed).await.saturating_sub(completed0),
        metric(&g, &cancelled).await,
    );
    let figures = format!(
        "posted {posted}, accepted {accepted}, refused {refused}, started {started}, \
         completed {completed}, cancelled {cancelled}; one prediction {} ms; \
         {estops} e-stops, slowest {estop_max:?}; whatif threads at most {most_threads}, \
         worker CPU {worker_cpu_s:.3} s",
        one["elapsed_ms"]
    );
    eprintln!("{figures}");
    assert!(posted >= 100, "{figures}");
    assert_eq!(most_threads, 1, "{figures}");
    // Nobody waited for them: none answered, every one accepted dropped
    // before it started or stopped mid-run.
    assert_eq!(completed, 0, "{figures}");
    assert_eq!(accepted, cancelled, "{figures}");
    assert!(started <= accepted, "{figures}");
    // Those that started were stopped within a few steps: the worker spent
    // less CPU on the whole flood than a third of its length.
    assert!(worker_cpu_s < flood_s / 3.0, "{figures}");
    assert!(estop_max < Duration::from_millis(250), "{figures}");

    // And a client that waits still gets its prediction.
    let (status, _, body) = whatif_raw(addr).await;
    assert_eq!(status, 200, "{body}");
    assert_eq!(threads_named(pid, "whatif"), 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_whatif_queue_is_503_with_retry_after() {
    let g = Gateway::start(GATEWAY, &["--sim", "--sim-human", "script"])
        .await
        .unwrap();
    let addr = g.addr();
    tokio::time::sleep(Duration::from_millis(500)).await;
    // Twelve clients at once, all waiting for their answers: one runs, two
    // wait, the rest are told to come back. (Two at least are answered: the
    // idle-priority worker may not have taken the first yet when the third
    // arrives, and then the first is still one of the two waiting.)
    let answers = futures_util::future::join_all((0..12).map(|_| whatif_raw(addr))).await;
    let ok = answers.iter().filter(|a| a.0 == 200).count();
    let busy: Vec<_> = answers.iter().filter(|a| a.0 == 503).collect();
    assert_eq!(ok + busy.len(), 12, "{answers:?}");
    assert!(ok >= 2, "{answers:?}");
    assert!(!busy.is_empty(), "{answers:?}");
    for (_, head, body) in busy {
        assert!(head.contains("\r\nretry-after: 1\r\n"), "{head}");
        let v: Value = serde_json::from_str(body).unwrap();
        assert!(
            v["error"].as_str().is_some_and(|e| e.contains("busy")),
            "{v}"
        );
    }
    assert_eq!(
        metric(&g, "teleop_whatif_refused_total").await,
        (12 - ok) as u64
    );
    assert_eq!(metric(&g, "teleop_whatif_completed_total").await, ok as u64);
}
