//! The dashboard as the handle (`[input] device = "browser"`) in a real
//! headless Chromium against the real gateway (`--sim --sim-scene obstacle`,
//! the corridor with a wall ahead, and no simulated arm): the keyboard
//! drives through CDP key events with G held as the dead-man; a gamepad
//! injected into the page (`navigator.getGamepads` replaced before the
//! page's scripts run) drives with its right trigger held, and every
//! `vibrationActuator.playEffect` the page makes is recorded with the front
//! range of the frame it was made from: the strong motor follows the
//! obstacle spring, stronger as the wall comes closer; the off switch
//! silences it. The page must raise no JavaScript error on the way.
//!
//! Without Chromium the test fails naming the fix (`TELEOP_SKIP_PEERS=1` skips it).

#![allow(clippy::unwrap_used)]

use std::time::Duration;

use anyhow::{Context, Result, bail};
use e2e::cdp::{Browser, in_browser};
use e2e::gateway::{Gateway, TempConfig, WAIT};
use serde_json::{Value, json};

const GATEWAY: &str = env!("CARGO_BIN_EXE_teleop-gateway");

/// A standard-mapping gamepad the test moves through `window.__pad`, whose
/// rumble is recorded in `window.__rumble` (type, magnitudes, duration and
/// the front range of the page's newest frame at the time).
const FAKE_PAD: &str = r#"
(() => {
  const buttons = Array.from({ length: 17 }, () => ({ pressed: false, touched: false, value: 0 }));
  window.__rumble = [];
  window.__pad = {
    id: 'test pad (STANDARD GAMEPAD)', index: 0, connected: true, mapping: 'standard',
    timestamp: 0, axes: [0, 0, 0, 0], buttons,
    vibrationActuator: {
      type: 'dual-rumble',
      playEffect(type, p) {
        const f = window.dashboard && window.dashboard.frame();
        window.__rumble.push({ type, strong: p.strongMagnitude, weak: p.weakMagnitude,
          duration: p.duration, front: f && f.ranges ? f.ranges[0] : null });
        return Promise.resolve('complete');
      },
      reset() { return Promise.resolve('complete'); },
    },
  };
  navigator.getGamepads = () => [window.__pad, null, null, null];
})();
"#;

fn text_of(id: &str) -> String {
    format!("(document.getElementById('{id}')?.textContent ?? '')")
}

async fn key(
    page: &e2e::cdp::Page,
    kind: &str,
    key: &str,
    code: &str,
    key_code: u32,
) -> Result<()> {
    page.call(
        "Input.dispatchKeyEvent",
        json!({"type": kind, "key": key, "code": code, "windowsVirtualKeyCode": key_code}),
    )
    .await
    .map(drop)
}

/// Poll `GET /api/state` until `check` holds on it.
async fn wait_state(gw: &Gateway, what: &str, check: impl Fn(&Value) -> bool) -> Result<Value> {
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        let v = gw.get("/api/state").await?;
        if check(&v) {
            return Ok(v);
        }
        if tokio::time::Instant::now() > deadline {
            bail!("waited {WAIT:?} for {what}; last {v}\n{}", gw.log());
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_drives_with_keyboard_and_gamepad_and_rumbles_the_obstacle() {
    in_browser(|exe| async move { run(&exe).await }).await;
}

async fn run(exe: &std::path::Path) -> Result<()> {
    let config = TempConfig::write("[input]\ndevice = \"browser\"\n")?;
    let gw = Gateway::start(
        GATEWAY,
        &[
            "--sim",
            "--sim-scene",
            "obstacle",
            "--config",
            &config.path(),
        ],
    )
    .await?;
    let browser = Browser::launch(exe).await?;
    let page = browser.new_page().await?;
    page.call(
        "Page.addScriptToEvaluateOnNewDocument",
        json!({"source": FAKE_PAD}),
    )
    .await?;
    page.navigate(&format!("http://{}/", gw.addr())).await?;
    page.wait_for(&format!("{} === 'live'", text_of("st-ws")), WAIT)
        .await?;
    page.wait_for(&format!("{} === 'browser'", text_of("st-input")), WAIT)
        .await
        .context("the status bar names the browser input")?;
    page.wait_for(
        &format!(
            "!document.getElementById('hand').hidden && {} === 'Browser input'",
            text_of("hand-title")
        ),
        WAIT,
    )
    .await
    .context("the hand panel is shown as the browser input")?;
    let s = gw.get("/api/state").await?;
    assert_eq!(s["input"], "browser", "{s}");
    assert_eq!(
        s["sim_human"],
        Value::Null,
        "no simulated hand holds it: {s}"
    );

    // The rumble mapping itself, in the page: F_c / limit on the strong
    // motor, F_a / limit on the weak one, clipped to 1; nothing without a
    // positive limit or forces, and NaN is silence.
    let m = page
        .eval(
            "import('/js/rumble.js').then(({ rumbleLevels: r }) => [\
               r({ force_limit: 10, force: { obstacle: [3, 4, 0], accel: [0, 0, 1] } }),\
               r({ force_limit: 10, force: { obstacle: [30, 0, 0], accel: [0, -20, 0] } }),\
               r({ force_limit: 0, force: { obstacle: [3, 4, 0], accel: [1, 0, 0] } }),\
               r({ force_limit: 10, force: { obstacle: [NaN, 0, 0], accel: [0, 0, 0] } }),\
               r(null)])",
        )
        .await?;
    assert_eq!(
        m,
        json!([
            {"strong": 0.5, "weak": 0.1},
            {"strong": 1, "weak": 1},
            {"strong": 0, "weak": 0},
            {"strong": 0, "weak": 0},
            {"strong": 0, "weak": 0}
        ]),
        "{m}"
    );

    // Someone else holds the operator lease: the page is read-only, says
    // who holds it, and G + W send nothing and move nothing.
    let mut other = gw.ws("").await?;
    other
        .send(&json!({"type": "lease", "action": "acquire"}))
        .await?;
    assert_eq!(other.reply("lease").await?["type"], "ack");
    page.wait_for(
        &format!("{}.startsWith('read-only')", text_of("hand-target")),
        WAIT,
    )
    .await
    .context("the page says it is read-only")?;
    let sent = page.eval("window.dashboard.hand.sent").await?;
    key(&page, "keyDown", "g", "KeyG", 71).await?;
    key(&page, "keyDown", "w", "KeyW", 87).await?;
    tokio::time::sleep(Duration::from_millis(600)).await;
    assert_eq!(
        page.eval("window.dashboard.hand.sent").await?,
        sent,
        "a read-only page sent hand targets"
    );
    let s = gw.get("/api/state").await?;
    assert!(
        num(&s["telemetry"]["v"]) == 0.0 && s["state"] != "Driving",
        "{s}"
    );
    key(&page, "keyUp", "w", "KeyW", 87).await?;
    key(&page, "keyUp", "g", "KeyG", 71).await?;
    other
        .send(&json!({"type": "lease", "action": "release"}))
        .await?;
    assert_eq!(other.reply("lease").await?["type"], "ack");
    page.wait_for(
        &format!("!{}.startsWith('read-only')", text_of("hand-target")),
        WAIT,
    )
    .await?;

    // Keyboard: G held is the dead-man; at home it arms, W drives forward.
    key(&page, "keyDown", "g", "KeyG", 71).await?;
    wait_state(&gw, "Driving on G", |s| s["state"] == "Driving").await?;
    key(&page, "keyDown", "w", "KeyW", 87).await?;
    let moving = wait_state(&gw, "the car moving on W", |s| {
        num(&s["telemetry"]["v"]) > 0.05 && num(&s["telemetry"]["true_speed"]) > 0.05
    })
    .await?;
    println!(
        "keyboard: v {} m/s, true speed {} m/s",
        moving["telemetry"]["v"], moving["telemetry"]["true_speed"]
    );
    // Letting go of G lets go of the handle: command zero, at once.
    key(&page, "keyUp", "g", "KeyG", 71).await?;
    wait_state(&gw, "zero once G is up", |s| {
        s["state"] != "Driving" && num(&s["telemetry"]["v"]) == 0.0
    })
    .await?;
    key(&page, "keyUp", "w", "KeyW", 87).await?;
    wait_state(&gw, "the car at rest", |s| {
        num(&s["telemetry"]["true_speed"]).abs() < 0.05 && s["telemetry"]["home"]["at_home"] == true
    })
    .await?;

    // Gamepad: right trigger held, left stick forward, down the corridor.
    page.eval("window.__pad.buttons[7] = { pressed: true, touched: true, value: 1 }; true")
        .await?;
    wait_state(&gw, "Driving on the trigger", |s| s["state"] == "Driving").await?;
    page.eval("window.__pad.axes[1] = -1; true").await?;
    wait_state(&gw, "the car moving on the stick", |s| {
        num(&s["telemetry"]["v"]) > 0.05
    })
    .await?;
    // On until the wall is well inside the obstacle threshold, then a little closer.
    let deadline = tokio::time::Instant::now() + Duration::from_secs(40);
    loop {
        let s = gw.get("/api/state").await?;
        let front = num(&s["telemetry"]["ranges"][0]);
        if front < 0.45 {
            break;
        }
        if tokio::time::Instant::now() > deadline {
            bail!("never near the wall; last {s}");
        }
        if s["state"] != "Driving" {
            bail!("left Driving on the way to the wall: {s}");
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    tokio::time::sleep(Duration::from_millis(800)).await;

    let calls = page.eval("window.__rumble").await?;
    let calls = calls.as_array().context("no rumble record")?.clone();
    assert!(calls.len() >= 10, "too few rumble effects: {}", calls.len());
    let mut pts: Vec<(f64, f64)> = Vec::new();
    for c in &calls {
        assert_eq!(c["type"], "dual-rumble", "{c}");
        let (strong, weak) = (num(&c["strong"]), num(&c["weak"]));
        assert!(
            (0.0..=1.0).contains(&strong) && (0.0..=1.0).contains(&weak),
            "{c}"
        );
        assert!(num(&c["duration"]) > 0.0, "{c}");
        let front = num(&c["front"]);
        if front.is_finite() {
            pts.push((front, strong));
        }
    }
    // Closer → stronger: the nearer half of the effects rumbles the strong
    // motor harder than the farther half, and far from the wall (beyond
    // the 0.5 m threshold) it is still.
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (near, far) = pts.split_at(pts.len() / 2);
    let mean = |s: &[(f64, f64)]| s.iter().map(|p| p.1).sum::<f64>() / s.len().max(1) as f64;
    let nearest = pts.first().copied().unwrap_or_default();
    println!(
        "rumble: {} effects; nearest {:.2} m → strong {:.2}; mean strong near {:.3}, far {:.3}",
        pts.len(),
        nearest.0,
        nearest.1,
        mean(near),
        mean(far)
    );
    assert!(nearest.0 < 0.5 && nearest.1 > 0.05, "{nearest:?}");
    assert!(mean(near) > mean(far) + 0.02, "near {near:?} far {far:?}");
    assert!(
        pts.iter().filter(|p| p.0 > 1.0).all(|p| p.1 < 0.05),
        "the strong motor rumbled far from the wall: {pts:?}"
    );
    let meter = page.eval("window.dashboard.rumble.pct[0]").await?;
    assert!(num(&meter) > 0.0, "the level meter shows it: {meter}");

    // The off switch: no more effects while it is off, the meter still shows the level.
    page.click("#rumble-on").await?;
    page.wait_for("!document.getElementById('rumble-on').checked", WAIT)
        .await?;
    let before = page.eval("window.__rumble.length").await?;
    tokio::time::sleep(Duration::from_millis(600)).await;
    let after = page.eval("window.__rumble.length").await?;
    assert_eq!(before, after, "rumble after the off switch");
    let meter = page.eval("window.dashboard.rumble.pct[0]").await?;
    assert!(num(&meter) > 0.0, "the meter stays on: {meter}");

    // The pad unplugged with its trigger still held lets go: zero (a grip
    // it held must not stay on for the keyboard or the on-screen pad).
    page.eval("window.__pad.connected = false; true").await?;
    wait_state(&gw, "zero once the pad is gone", |s| {
        s["state"] != "Driving" && num(&s["telemetry"]["v"]) == 0.0
    })
    .await?;
    page.eval("window.__pad.connected = true; true").await?;

    // Releasing the trigger lets go: zero.
    page.eval(
        "window.__pad.axes[1] = 0; window.__pad.buttons[7] = { pressed: false, touched: false, value: 0 }; true",
    )
    .await?;
    wait_state(&gw, "zero once the trigger is up", |s| {
        s["state"] != "Driving" && num(&s["telemetry"]["v"]) == 0.0
    })
    .await?;

    let errors = browser.page_errors();
    assert!(errors.is_empty(), "JavaScript errors: {errors:?}");
    Ok(())
}
