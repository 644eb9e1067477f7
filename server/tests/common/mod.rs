//! What the `oneshot` tests of the HTTP surface share: a gateway on the
//! real drivers configured for hardware that is not there, and one request.
#![allow(clippy::unwrap_used, dead_code)]

use axum::body::Body;
use axum::http::{Request, StatusCode};
use control_core::Mode;
use http_body_util::BodyExt as _;
use serde_json::Value;
use server::config::Config;
use server::gateway::{self, Options, Running};
use tower::ServiceExt as _;

/// A gateway whose arm port does not exist and whose car nobody serves:
/// both links down, which is all the API paths need.
pub async fn gateway(token: Option<&str>) -> Running {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let mut config = Config::default();
    config.arm.port = "/nonexistent/ttyACM-teleop-test".into();
    // A port on loopback that nobody serves: commands go out, nothing answers.
    let nobody = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    config.vehicle.address = nobody.local_addr().unwrap();
    drop(nobody);
    config.vehicle.local = "127.0.0.1:0".parse().unwrap();
    // Nobody answers anyway; the key does not matter here.
    config.vehicle.insecure = true;
    let devices = server::devices::hardware::devices(&config).unwrap();
    gateway::start(
        Options {
            config,
            token: token.map(String::from),
            base_mode: Mode::default(),
        },
        devices,
        None,
        listener,
    )
    .await
    .unwrap()
}

/// One request through `app()`; the status and the JSON (or the text as a JSON string).
pub async fn call(g: &Running, req: Request<Body>) -> (StatusCode, Value) {
    let res = server::api::app(g.shared.clone())
        .oneshot(req)
        .await
        .unwrap();
    let status = res.status();
    let bytes = res.into_body().collect().await.unwrap().to_bytes();
    let body = serde_json::from_slice(&bytes)
        .unwrap_or_else(|_| Value::String(String::from_utf8_lossy(&bytes).into()));
    (status, body)
}

/// A WebSocket upgrade of `ws://addr{path}` with this `Host` and, if given, `Origin`.
pub fn ws_request(
    addr: std::net::SocketAddr,
    path: &str,
    host: &str,
    origin: Option<&str>,
) -> tokio_tungstenite::tungstenite::http::Request<()> {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest as _;
    let mut r = format!("ws://{addr}{path}").into_client_request().unwrap();
    r.headers_mut().insert("host", host.parse().unwrap());
    if let Some(o) = origin {
        r.headers_mut().insert("origin", o.parse().unwrap());
    }
    r
}

/// The status the upgrade was answered with (101 when it went through).
pub async fn ws_status(r: tokio_tungstenite::tungstenite::http::Request<()>) -> u16 {
    use tokio_tungstenite::tungstenite::Error;
    let connect = tokio_tungstenite::connect_async(r);
    match tokio::time::timeout(std::time::Duration::from_secs(10), connect)
        .await
        .unwrap()
    {
        Ok((_, res)) => res.status().as_u16(),
        Err(Error::Http(res)) => res.status().as_u16(),
        Err(e) => panic!("{e}"),
    }
}

/// Stream `target` (gripped) to the simulated hand every 33 ms, as the
/// dashboard does while it is held (a silent hand lets go), until refused.
pub fn hold_hand(
    shared: &server::state::AppState,
    target: std::sync::Arc<std::sync::Mutex<[f64; 3]>>,
) -> tokio::task::JoinHandle<()> {
    let s = shared.clone();
    tokio::spawn(async move {
        let me = server::lease::Holder::Ws(999);
        loop {
            let now = *target.lock().unwrap();
            let held = server::state::HandTarget {
                target: now,
                grip: true,
            };
            if s.hand(&me, held).is_err() {
                return;
            }
            tokio::time::sleep(std::time::Duration::from_millis(33)).await;
        }
    })
}
