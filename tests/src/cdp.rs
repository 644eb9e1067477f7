//! A minimal Chrome DevTools Protocol client for driving headless Chromium.
//!
//! Just enough to test the dashboard in a real browser: launch Chromium with a
//! fresh profile, open a page, navigate, evaluate JavaScript, click and type
//! with real input events, and take screenshots. One WebSocket to the
//! browser carries every page's commands (the "flattened" session mode), so no
//! HTTP client is needed.
//!
//! ```text
//!  test ──call(id, method, params, sessionId)──▶ writer task ──▶ Chromium
//!       ◀──────── oneshot by id ─────────────── reader task ◀──┘
//! ```

use std::collections::HashMap;
use std::os::unix::process::CommandExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio::sync::{mpsc, oneshot};
use tokio_tungstenite::tungstenite::Message;

/// How long one protocol command may take before the call fails.
const CALL_TIMEOUT: Duration = Duration::from_secs(20);
/// How long Chromium may take to open its DevTools port.
const LAUNCH_TIMEOUT: Duration = Duration::from_secs(30);
/// Most page errors kept per browser (older ones are dropped).
const MAX_ERRORS: usize = 200;
/// Most request URLs kept per browser (older ones are dropped).
const MAX_REQUESTS: usize = 2000;

type Pending = Mutex<HashMap<u64, oneshot::Sender<Result<Value, String>>>>;

/// The shared connection: outgoing queue, calls awaiting answers, page errors.
struct Conn {
    out: mpsc::UnboundedSender<Message>,
    pending: Pending,
    next_id: AtomicU64,
    errors: Mutex<Vec<String>>,
    requests: Mutex<Vec<String>>,
}

impl Conn {
    async fn call(&self, session: Option<&str>, method: &str, params: Value) -> Result<Value> {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let mut msg = json!({"id": id, "method": method, "params": params});
        if let Some(s) = session {
            msg["sessionId"] = Value::String(s.to_string());
        }
        let (tx, rx) = oneshot::channel();
        lock(&self.pending).insert(id, tx);
        self.out
            .send(Message::Text(msg.to_string().into()))
            .map_err(|_| anyhow!("browser connection closed"))?;
        match tokio::time::timeout(CALL_TIMEOUT, rx).await {
            Ok(Ok(Ok(v))) => Ok(v),
            Ok(Ok(Err(e))) => bail!("{method}: {e}"),
            Ok(Err(_)) => bail!("{method}: browser connection closed"),
            Err(_) => {
                lock(&self.pending).remove(&id);
                bail!("{method}: no answer within {CALL_TIMEOUT:?}")
            }
        }
    }

    /// Route one message from the browser: an answer to a call, or an event.
    fn dispatch(&self, text: &str) {
        let Ok(v) = serde_json::from_str::<Value>(text) else {
            return;
        };
        if let Some(id) = v.get("id").and_then(Value::as_u64) {
            if let Some(tx) = lock(&self.pending).remove(&id) {
                let answer = match v.get("error") {
                    Some(e) => Err(e.to_string()),
                    None => Ok(v.get("result").cloned().unwrap_or(Value::Null)),
                };
                let _ = tx.send(answer);
            }
            return;
        }
        let params = v.get("params").cloned().unwrap_or(Value::Null);
        let method = v.get("method").and_then(Value::as_str);
        let url = match method {
            Some("Network.requestWillBeSent") => params["request"]["url"].as_str(),
            Some("Network.webSocketCreated") => params["url"].as_str(),
            _ => None,
        };
        if let Some(url) = url {
            let mut requests = lock(&self.requests);
            if requests.len() >= MAX_REQUESTS {
                requests.remove(0);
            }
            requests.push(url.to_string());
        }
        let error = match method {
            Some("Runtime.exceptionThrown") => {
                let d = &params["exceptionDetails"];
                let text = d["exception"]["description"]
                    .as_str()
                    .or_else(|| d["text"].as_str())
                    .unwrap_or("exception");
                Some(format!("uncaught: {text}"))
            }
            Some("Runtime.consoleAPICalled") if params["type"] == "error" => {
                let args: Vec<String> = params["args"]
                    .as_array()
                    .map(|a| {
                        a.iter()
                            .map(|x| {
                                x["value"]
                                    .as_str()
                                    .map(str::to_string)
                                    .or_else(|| x["description"].as_str().map(str::to_string))
                                    .unwrap_or_else(|| x["value"].to_string())
                            })
                            .collect()
                    })
                    .unwrap_or_default();
                Some(format!("console.error: {}", args.join(" ")))
            }
            _ => None,
        };
        if let Some(e) = error {
            let mut errors = lock(&self.errors);
            if errors.len() >= MAX_ERRORS {
                errors.remove(0);
            }
            errors.push(e);
        }
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panic while holding the lock leaves plain data behind; keep going.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Run `test` with the browser's path, one browser test of this process at a
/// time (two 1 kHz gateways and two browsers overload a 2-core machine);
/// without a browser it is skipped as [`browser_or_skip`] says. An error
/// fails the test with its whole chain of causes.
pub async fn in_browser<F, Fut>(test: F)
where
    F: FnOnce(PathBuf) -> Fut,
    Fut: std::future::Future<Output = Result<()>>,
{
    static ONE_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());
    let Some(exe) = browser_or_skip() else {
        return;
    };
    let _one = ONE_AT_A_TIME.lock().await;
    if let Err(e) = test(exe).await {
        panic!("{e:#}");
    }
}

/// The browser; when it is not installed, a failure naming the fix (a
/// passing test that did not run would be a wrong answer), or `None` with a
/// notice under `TELEOP_SKIP_PEERS=1`.
pub fn browser_or_skip() -> Option<PathBuf> {
    Browser::find().or_else(|| {
        crate::peers::missing(
            "chromium not found (the dashboard's browser tests)",
            "apt-get install chromium (or CHROMIUM=/path/to/chromium)",
        )
    })
}

/// A headless Chromium process with its own throw-away profile; killed on drop.
pub struct Browser {
    child: Child,
    profile: PathBuf,
    conn: Arc<Conn>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Browser {
    /// The Chromium executable: `$CHROMIUM` if set, else the first of
    /// `chromium`, `chromium-browser` on `PATH`, else `/usr/bin/chromium`.
    pub fn find() -> Option<PathBuf> {
        if let Some(p) = std::env::var_os("CHROMIUM") {
            let p = PathBuf::from(p);
            return p.is_file().then_some(p);
        }
        let path = std::env::var_os("PATH").unwrap_or_default();
        for dir in std::env::split_paths(&path) {
            for name in ["chromium", "chromium-browser"] {
                let p = dir.join(name);
                if p.is_file() {
                    return Some(p);
                }
            }
        }
        let p = PathBuf::from("/usr/bin/chromium");
        p.is_file().then_some(p)
    }

    /// Start `exe` headless on a free DevTools port with a fresh profile and connect.
    pub async fn launch(exe: &Path) -> Result<Browser> {
        let profile = fresh_dir()?;
        let log = std::fs::File::create(profile.join("chromium.log"))?;
        let child = Command::new(exe)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
                "--no-first-run",
                "--disable-component-update",
                "--disable-sync",
                "--disable-dev-shm-usage",
                "--remote-debugging-port=0",
                "--window-size=1400,1000",
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .arg("about:blank")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            // Its own process group, so its helpers (zygote, renderers) go with it.
            .process_group(0)
            .spawn()
            .with_context(|| format!("starting {}", exe.display()))?;
        // From here on, Drop cleans up the process and the profile.
        let mut guard = Launching {
            child: Some(child),
            profile: profile.clone(),
        };
        let url = guard.devtools_url().await?;
        let (ws, _) = tokio_tungstenite::connect_async(url.as_str())
            .await
            .with_context(|| format!("connecting to {url}"))?;
        let (mut sink, mut stream) = ws.split();
        let (out, mut out_rx) = mpsc::unbounded_channel::<Message>();
        let conn = Arc::new(Conn {
            out,
            pending: Mutex::new(HashMap::new()),
            next_id: AtomicU64::new(1),
            errors: Mutex::new(Vec::new()),
            requests: Mutex::new(Vec::new()),
        });
        let writer = tokio::spawn(async move {
            while let Some(m) = out_rx.recv().await {
                if sink.send(m).await.is_err() {
                    break;
                }
            }
        });
        let reader_conn = Arc::clone(&conn);
        let reader = tokio::spawn(async move {
            while let Some(Ok(m)) = stream.next().await {
                if let Message::Text(t) = m {
                    reader_conn.dispatch(t.as_str());
                }
            }
            // Fail every waiting call at once rather than letting them time out.
            lock(&reader_conn.pending).clear();
        });
        let (child, profile) = guard.take();
        Ok(Browser {
            child,
            profile,
            conn,
            tasks: vec![writer, reader],
        })
    }

    /// Open a new tab and attach to it.
    pub async fn new_page(&self) -> Result<Page> {
        self.open(json!({"url": "about:blank"})).await
    }

    /// Open a page in a window of its own: visible (it paints, its animation
    /// frames run) beside the others, as separate browser windows on a screen.
    pub async fn new_window(&self) -> Result<Page> {
        self.open(json!({"url": "about:blank", "newWindow": true}))
            .await
    }

    async fn open(&self, params: Value) -> Result<Page> {
        let target = self.conn.call(None, "Target.createTarget", params).await?;
        let target_id = target["targetId"]
            .as_str()
            .ok_or_else(|| anyhow!("createTarget: no targetId in {target}"))?;
        let attached = self
            .conn
            .call(
                None,
                "Target.attachToTarget",
                json!({"targetId": target_id, "flatten": true}),
            )
            .await?;
        let session = attached["sessionId"]
            .as_str()
            .ok_or_else(|| anyhow!("attachToTarget: no sessionId in {attached}"))?
            .to_string();
        let page = Page {
            conn: Arc::clone(&self.conn),
            session,
        };
        page.call("Page.enable", json!({})).await?;
        page.call("Runtime.enable", json!({})).await?;
        Ok(page)
    }

    /// Uncaught exceptions and `console.error` calls seen on any page so far.
    pub fn page_errors(&self) -> Vec<String> {
        lock(&self.conn.errors).clone()
    }

    /// URLs of every request and WebSocket the pages opened so far
    /// (recorded once a page has called `Network.enable`).
    pub fn requests(&self) -> Vec<String> {
        lock(&self.conn.requests).clone()
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
        shut_down(&mut self.child, &self.profile);
    }
}

/// Kill Chromium's whole process group, reap it, and remove its profile.
fn shut_down(child: &mut Child, profile: &Path) {
    if let Ok(pid) = libc::pid_t::try_from(child.id()) {
        // SAFETY: signalling the process group of our own child, which
        // `process_group(0)` made it the leader of.
        unsafe {
            libc::kill(-pid, libc::SIGKILL);
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    // Helpers may still be writing for a moment after the leader is gone.
    for _ in 0..20 {
        if std::fs::remove_dir_all(profile).is_ok() || !profile.exists() {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The process and profile while launching, cleaned up if launching fails.
struct Launching {
    child: Option<Child>,
    profile: PathBuf,
}

impl Launching {
    /// Wait for Chromium to write `DevToolsActivePort` (port, then the browser's path).
    async fn devtools_url(&mut self) -> Result<String> {
        let file = self.profile.join("DevToolsActivePort");
        let deadline = Instant::now() + LAUNCH_TIMEOUT;
        loop {
            if let Ok(text) = std::fs::read_to_string(&file) {
                let mut lines = text.lines();
                if let (Some(port), Some(path)) = (lines.next(), lines.next()) {
                    let port: u16 = port.trim().parse().context("DevToolsActivePort: port")?;
                    return Ok(format!("ws://127.0.0.1:{port}{}", path.trim()));
                }
            }
            if let Some(child) = self.child.as_mut()
                && let Ok(Some(status)) = child.try_wait()
            {
                let log =
                    std::fs::read_to_string(self.profile.join("chromium.log")).unwrap_or_default();
                bail!("chromium exited ({status}) before opening DevTools:\n{log}");
            }
            if Instant::now() > deadline {
                bail!("chromium did not open its DevTools port within {LAUNCH_TIMEOUT:?}");
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    fn take(&mut self) -> (Child, PathBuf) {
        let child = self.child.take().expect("take() is called once");
        (child, std::mem::take(&mut self.profile))
    }
}

impl Drop for Launching {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            shut_down(&mut c, &self.profile);
        }
    }
}

/// A fresh, empty directory under the system temp dir for one browser profile.
fn fresh_dir() -> Result<PathBuf> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("teleop-cdp-{}-{nanos}-{n}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

/// One tab, addressed through its flattened session.
pub struct Page {
    conn: Arc<Conn>,
    session: String,
}

/// A keyboard key for [`Page::press`]: DOM `key`, DOM `code`, Windows key code.
#[derive(Clone, Copy, Debug)]
pub struct Key {
    /// `KeyboardEvent.key`, e.g. `" "` or `"Enter"`.
    pub key: &'static str,
    /// `KeyboardEvent.code`, e.g. `"Space"`.
    pub code: &'static str,
    /// Legacy key code, e.g. 32.
    pub key_code: u32,
    /// Text the key types, if any (`"\r"` for Enter).
    pub text: &'static str,
}

impl Key {
    /// The space bar.
    pub const SPACE: Key = Key {
        key: " ",
        code: "Space",
        key_code: 32,
        text: " ",
    };
    /// Enter / Return.
    pub const ENTER: Key = Key {
        key: "Enter",
        code: "Enter",
        key_code: 13,
        text: "\r",
    };
}

impl Page {
    /// Send a raw protocol command to this page.
    pub async fn call(&self, method: &str, params: Value) -> Result<Value> {
        self.conn.call(Some(&self.session), method, params).await
    }

    /// Navigate and wait for the document to finish loading.
    pub async fn navigate(&self, url: &str) -> Result<()> {
        let r = self.call("Page.navigate", json!({"url": url})).await?;
        if let Some(e) = r.get("errorText").and_then(Value::as_str) {
            bail!("navigating to {url}: {e}");
        }
        self.wait_for(
            "document.readyState === 'complete'",
            Duration::from_secs(15),
        )
        .await?;
        Ok(())
    }

    /// Evaluate a JavaScript expression (promises are awaited) and return its value.
    pub async fn eval(&self, expression: &str) -> Result<Value> {
        let r = self
            .call(
                "Runtime.evaluate",
                json!({"expression": expression, "returnByValue": true, "awaitPromise": true}),
            )
            .await?;
        if let Some(d) = r.get("exceptionDetails") {
            let text = d["exception"]["description"]
                .as_str()
                .or_else(|| d["text"].as_str())
                .unwrap_or("exception");
            bail!("evaluating `{expression}`: {text}");
        }
        Ok(r["result"].get("value").cloned().unwrap_or(Value::Null))
    }

    /// Poll `expression` until it is truthy; returns that value, or fails with the last one.
    pub async fn wait_for(&self, expression: &str, timeout: Duration) -> Result<Value> {
        let deadline = Instant::now() + timeout;
        loop {
            let v = self.eval(expression).await?;
            let truthy = match &v {
                Value::Null => false,
                Value::Bool(b) => *b,
                Value::Number(n) => n.as_f64().is_some_and(|x| x != 0.0),
                Value::String(s) => !s.is_empty(),
                _ => true,
            };
            if truthy {
                return Ok(v);
            }
            if Instant::now() > deadline {
                bail!("waited {timeout:?} for `{expression}`; last value {v}");
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Click the centre of the first element matching a CSS selector, with real mouse events.
    pub async fn click(&self, selector: &str) -> Result<()> {
        let sel = serde_json::to_string(selector)?;
        let at = self
            .eval(&format!(
                "(() => {{ const e = document.querySelector({sel}); if (!e) return null; \
                 e.scrollIntoView({{block: 'center'}}); const r = e.getBoundingClientRect(); \
                 return [r.left + r.width / 2, r.top + r.height / 2]; }})()"
            ))
            .await?;
        let (x, y) = match (at[0].as_f64(), at[1].as_f64()) {
            (Some(x), Some(y)) => (x, y),
            _ => bail!("click: no element matches {selector}"),
        };
        self.mouse("mouseMoved", x, y).await?;
        self.mouse("mousePressed", x, y).await?;
        self.mouse("mouseReleased", x, y).await
    }

    async fn mouse(&self, kind: &str, x: f64, y: f64) -> Result<()> {
        let mut p = json!({"type": kind, "x": x, "y": y});
        if kind != "mouseMoved" {
            p["button"] = json!("left");
            p["clickCount"] = json!(1);
        }
        self.call("Input.dispatchMouseEvent", p).await.map(drop)
    }

    /// Press and release a key, as the keyboard would.
    pub async fn press(&self, key: Key) -> Result<()> {
        let base = json!({
            "key": key.key,
            "code": key.code,
            "windowsVirtualKeyCode": key.key_code,
            "nativeVirtualKeyCode": key.key_code,
        });
        let mut down = base.clone();
        down["type"] = json!("keyDown");
        if !key.text.is_empty() {
            down["text"] = json!(key.text);
        }
        self.call("Input.dispatchKeyEvent", down).await?;
        let mut up = base;
        up["type"] = json!("keyUp");
        self.call("Input.dispatchKeyEvent", up).await.map(drop)
    }

    /// Type text into the focused element, as an input method would.
    pub async fn insert_text(&self, text: &str) -> Result<()> {
        self.call("Input.insertText", json!({"text": text}))
            .await
            .map(drop)
    }

    /// Set the viewport's CSS size and device scale factor.
    pub async fn set_viewport(&self, width: u32, height: u32, scale: f64) -> Result<()> {
        self.call(
            "Emulation.setDeviceMetricsOverride",
            json!({"width": width, "height": height, "deviceScaleFactor": scale, "mobile": false}),
        )
        .await
        .map(drop)
    }

    /// A PNG of the viewport.
    pub async fn screenshot(&self) -> Result<Vec<u8>> {
        let r = self
            .call("Page.captureScreenshot", json!({"format": "png"}))
            .await?;
        let data = r["data"]
            .as_str()
            .ok_or_else(|| anyhow!("captureScreenshot: no data"))?;
        base64_decode(data)
    }
}

/// Decode standard base64 (with or without padding); whitespace is skipped.
pub fn base64_decode(text: &str) -> Result<Vec<u8>> {
    fn value(c: u8) -> Option<u32> {
        match c {
            b'A'..=b'Z' => Some(u32::from(c - b'A')),
            b'a'..=b'z' => Some(u32::from(c - b'a') + 26),
            b'0'..=b'9' => Some(u32::from(c - b'0') + 52),
            b'+' => Some(62),
            b'/' => Some(63),
            _ => None,
        }
    }
    let mut out = Vec::with_capacity(text.len() / 4 * 3);
    let (mut acc, mut bits) = (0u32, 0u32);
    for &c in text.as_bytes() {
        if c == b'=' {
            break;
        }
        if c.is_ascii_whitespace() {
            continue;
        }
        let v = value(c).ok_or_else(|| anyhow!("base64: bad byte {c:#04x}"))?;
        acc = (acc << 6) | v;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::base64_decode;

    #[test]
    fn base64_round_trips_known_vectors() {
        // RFC 4648 §10 test vectors.
        for (plain, enc) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(
                base64_decode(enc).ok(),
                Some(plain.as_bytes().to_vec()),
                "{enc}"
            );
        }
        assert_eq!(base64_decode("/+8=").ok(), Some(vec![0xff, 0xef]));
        assert!(base64_decode("Zm9v!").is_err());
    }
}
