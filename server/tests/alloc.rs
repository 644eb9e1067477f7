//! The control loop does not allocate per tick: a counting global allocator
//! watches the loop's thread while it runs on the simulator, recording.
#![allow(clippy::unwrap_used)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use server::cli::SimHuman;
use server::config::Config;

struct Counting;

static LOOP_ALLOCS: AtomicU64 = AtomicU64::new(0);

// SAFETY: delegates to the system allocator; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if server::control::on_loop_thread() {
            LOOP_ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as ours.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if server::control::on_loop_thread() {
            LOOP_ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as ours.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_loop_does_not_allocate_per_tick() {
    let mut config = Config::default();
    server::devices::sim::align_sensors(&mut config);
    // Recording on: every tick also goes to the recorder's queue.
    let dir = std::env::temp_dir().join(format!("alloc-rec-{}", std::process::id()));
    config.record.dir = Some(dir.clone());
    // The scripted hand drives and releases: states change, forces act, events fire.
    let (devices, rig) = server::devices::sim::start(&config, SimHuman::Script, None).unwrap();
    let g = server::gateway::serve_loopback(devices, rig, config)
        .await
        .unwrap();
    let shared = g.shared.clone();
    let who = server::lease::Holder::Rest("t".into());
    // A gain change allocates inside control-core (`Gains::validate` formats
    // the field names of its report eagerly): a rare command, not a tick.
    shared
        .set_gains(&who, &serde_json::json!({"kp": 20.0}))
        .await
        .unwrap();
    // Warm-up: thread start, first publication, first stats window.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let before = LOOP_ALLOCS.load(Ordering::Relaxed);
    let ticks_before = shared.snapshot.load().tick;
    // Commands from the API while we watch: a mode change, an e-stop, a refused reset.
    shared
        .set_mode(&who, &serde_json::json!({"feedback": {"obstacle": false}}))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(700)).await;
    shared.estop();
    tokio::time::sleep(Duration::from_millis(700)).await;
    let _ = shared.reset(&who).await;
    tokio::time::sleep(Duration::from_millis(700)).await;
    let ticks = shared.snapshot.load().tick - ticks_before;
    let allocs = LOOP_ALLOCS.load(Ordering::Relaxed) - before;
    let record = shared.record.view();
    g.stop().await;
    let _ = std::fs::remove_dir_all(&dir);
    assert!(
        record.on && record.messages > ticks,
        "recording while watched: {record:?}"
    );
    assert!(ticks > 500, "{ticks} ticks");
    assert_eq!(
        allocs, 0,
        "{allocs} allocations on the loop thread over {ticks} ticks"
    );
}
