//! Who may do what: the operator token, the browser `Origin` check, the
//! `Host` allow-list, and [`guard`], the gate in front of every route.

use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use axum::extract::{FromRef, FromRequestParts, Request, State};
use axum::http::request::Parts;
use axum::http::{HeaderMap, HeaderValue, Method, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use crate::core::lease::Holder;
use crate::core::metrics::Metrics;
use crate::http::error::{ApiError, BODY_LIMIT};

/// The client's address, put on every request by [`crate::http::accept::serve`]
/// (absent in `oneshot` tests: those share one bucket of the throttle).
#[derive(Clone, Copy, Debug)]
pub struct Peer(pub IpAddr);

/// The client's address of a request, if the server put it there.
pub fn peer_of(extensions: &axum::http::Extensions) -> Option<IpAddr> {
    extensions.get::<Peer>().map(|p| p.0)
}

/// Why a token was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TokenRefusal {
    /// Missing or wrong: 401.
    Wrong,
    /// This address guessed wrong too often lately; not even looked at: 429.
    Throttled(Duration),
}

impl From<TokenRefusal> for ApiError {
    fn from(r: TokenRefusal) -> Self {
        match r {
            TokenRefusal::Wrong => ApiError::Unauthorized,
            TokenRefusal::Throttled(wait) => ApiError::TooManyAttempts(wait),
        }
    }
}

/// Who may do what: the operator token with its per-address throttle, the
/// origins allowed to command, and the `Host` names answered. A cheap
/// handle (every part is shared), taken by [`guard`], [`Operator`] and the
/// WebSocket admission through `FromRef`.
#[derive(Clone)]
pub struct Access {
    token: Option<Arc<str>>,
    throttle: Arc<AuthThrottle>,
    allowed_origins: Arc<[String]>,
    hosts: Arc<HostAllowList>,
    /// Where refusals are counted.
    pub metrics: Arc<Metrics>,
}

impl Access {
    /// The rules: `token` (none: anyone may command), extra origins, the `Host` list.
    pub fn new(
        token: Option<String>,
        allowed_origins: Vec<String>,
        hosts: HostAllowList,
        metrics: Arc<Metrics>,
    ) -> Self {
        Self {
            token: token.map(Arc::from),
            throttle: Arc::new(AuthThrottle::default()),
            allowed_origins: allowed_origins.into(),
            hosts: Arc::new(hosts),
            metrics,
        }
    }

    /// Whether an operator token is set.
    pub fn token_required(&self) -> bool {
        self.token.is_some()
    }

    /// Check `given` against the operator token for a client at `peer`, under
    /// the per-address throttle (always fine without a token). A missing token
    /// is refused but is not a guess; a wrong one is counted.
    pub fn verify_token(
        &self,
        peer: Option<IpAddr>,
        given: Option<&str>,
    ) -> Result<(), TokenRefusal> {
        let Some(token) = &self.token else {
            return Ok(());
        };
        let Some(given) = given else {
            return Err(TokenRefusal::Wrong);
        };
        let now = Instant::now();
        if let Some(wait) = self.throttle.blocked(peer, now) {
            self.metrics.auth_throttled.fetch_add(1, Ordering::Relaxed);
            return Err(TokenRefusal::Throttled(wait));
        }
        if constant_time_eq(given.as_bytes(), token.as_bytes()) {
            self.throttle.succeeded(peer);
            Ok(())
        } else {
            self.metrics.auth_failures.fetch_add(1, Ordering::Relaxed);
            self.throttle.failed(peer, now);
            Err(TokenRefusal::Wrong)
        }
    }

    /// Refuse a browser request from another web page: an `Origin` that is
    /// neither `http(s)://<Host>` nor listed in `server.allowed_origins`. No
    /// `Origin` at all is not a browser (curl, scripts): nothing to forge.
    pub fn origin_allowed(&self, headers: &HeaderMap) -> Result<(), String> {
        let Some(origin) = headers.get(header::ORIGIN) else {
            return Ok(());
        };
        let origin = origin
            .to_str()
            .map_err(|_| "unreadable Origin header".to_string())?;
        let host = headers
            .get(header::HOST)
            .and_then(|h| h.to_str().ok())
            .unwrap_or("");
        let own = [format!("http://{host}"), format!("https://{host}")];
        if own.iter().any(|o| o == origin) || self.allowed_origins.iter().any(|o| o == origin) {
            Ok(())
        } else {
            Err(format!(
                "origin {origin} may not command this gateway (allowed: its own origin and server.allowed_origins)"
            ))
        }
    }
}

/// The `Authorization: Bearer` token of `headers`, if any.
fn bearer(headers: &HeaderMap) -> Option<&str> {
    headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(str::trim)
}

/// Wrong-token guesses per client address, with a growing wait between
/// them: after the n-th wrong token in a row an address may try again only
/// [`THROTTLE_BASE`]·2ⁿ⁻¹ later (at most [`THROTTLE_MAX`]), and its tries
/// meanwhile are answered 429 unread. A right token clears its record.
/// IPv6 clients are grouped by /64, which one host can fill alone. At most
/// [`THROTTLE_SLOTS`] addresses are remembered (the stalest forgotten first),
/// so the table cannot grow with the number of attackers.
#[derive(Debug, Default)]
pub struct AuthThrottle {
    by_source: std::sync::Mutex<std::collections::HashMap<IpAddr, Guesses>>,
}

#[derive(Clone, Copy, Debug)]
struct Guesses {
    wrong: u32,
    last: Instant,
    until: Instant,
}

/// The wait after the first wrong token.
pub const THROTTLE_BASE: Duration = Duration::from_millis(100);
/// The longest wait.
pub const THROTTLE_MAX: Duration = Duration::from_secs(60);
/// A record older than this is forgotten: the count starts again.
const THROTTLE_FORGET: Duration = Duration::from_secs(600);
/// Addresses remembered at most.
pub const THROTTLE_SLOTS: usize = 4096;

/// The address a client is counted under: IPv4 as is (an IPv4-mapped IPv6
/// address as its IPv4), IPv6 by its /64.
pub fn source_key(peer: Option<IpAddr>) -> IpAddr {
    match peer {
        None => IpAddr::V4(std::net::Ipv4Addr::UNSPECIFIED),
        Some(IpAddr::V6(v6)) => match v6.to_ipv4_mapped() {
            Some(v4) => IpAddr::V4(v4),
            None => {
                let s = v6.segments();
                IpAddr::V6(std::net::Ipv6Addr::new(s[0], s[1], s[2], s[3], 0, 0, 0, 0))
            }
        },
        Some(v4) => v4,
    }
}

impl AuthThrottle {
    fn table(&self) -> std::sync::MutexGuard<'_, std::collections::HashMap<IpAddr, Guesses>> {
        self.by_source.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// How long `peer` must still wait, if it must.
    pub fn blocked(&self, peer: Option<IpAddr>, now: Instant) -> Option<Duration> {
        let t = self.table();
        let g = t.get(&source_key(peer))?;
        (g.until > now).then(|| g.until - now)
    }

    /// Count a wrong token from `peer` at `now`.
    pub fn failed(&self, peer: Option<IpAddr>, now: Instant) {
        let key = source_key(peer);
        let mut t = self.table();
        if !t.contains_key(&key) && t.len() >= THROTTLE_SLOTS {
            t.retain(|_, g| now.saturating_duration_since(g.last) < THROTTLE_FORGET);
            if t.len() >= THROTTLE_SLOTS
                && let Some(stalest) = t.iter().min_by_key(|(_, g)| g.last).map(|(k, _)| *k)
            {
                t.remove(&stalest);
            }
        }
        let g = t.entry(key).or_insert(Guesses {
            wrong: 0,
            last: now,
            until: now,
        });
        if now.saturating_duration_since(g.last) >= THROTTLE_FORGET {
            g.wrong = 0;
        }
        g.wrong = g.wrong.saturating_add(1);
        g.last = now;
        let wait = THROTTLE_BASE
            .saturating_mul(1u32 << (g.wrong - 1).min(20))
            .min(THROTTLE_MAX);
        g.until = now + wait;
    }

    /// A right token from `peer`: its record goes.
    pub fn succeeded(&self, peer: Option<IpAddr>) {
        self.table().remove(&source_key(peer));
    }
}

/// Compare without leaking where the first difference is.
pub fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// An authorised REST operator (token checked), named by `X-Operator`.
pub struct Operator(pub Holder);

impl<S> FromRequestParts<S> for Operator
where
    Access: FromRef<S>,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        let access = Access::from_ref(state);
        if let Err(refused) =
            access.verify_token(peer_of(&parts.extensions), bearer(&parts.headers))
        {
            access
                .metrics
                .http_client_errors
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            return Err(refused.into());
        }
        Ok(Operator(rest_holder(&parts.headers)))
    }
}

/// The REST caller's lease identity: `X-Operator` (default `rest`).
pub fn rest_holder(headers: &HeaderMap) -> Holder {
    let name = headers
        .get("x-operator")
        .and_then(|v| v.to_str().ok())
        .map(|s| s.trim())
        .filter(|s| !s.is_empty() && s.len() <= 64)
        .unwrap_or("rest");
    Holder::Rest(name.to_string())
}

/// The `Host` values this gateway answers to: its bound address,
/// `localhost`/`127.0.0.1`/`[::1]` with its port, and `server.allowed_hosts`.
/// A browser sends the name it resolved, so a page whose name was rebound to
/// this address (DNS rebinding) is refused here. When bound to every
/// interface, any IP literal with the port is answered too: rebinding needs a
/// name, and the operators' addresses are not known in advance.
#[derive(Clone, Debug)]
pub struct HostAllowList {
    port: u16,
    names: Vec<String>,
    any_ip: bool,
    extra: Vec<(String, Option<u16>)>,
}

/// `name[:port]` of a `Host` header, the name lower-cased (IPv6 in brackets).
fn split_host(host: &str) -> Option<(String, Option<u16>)> {
    let host = host.trim().to_ascii_lowercase();
    let (name, port) = if host.starts_with('[') {
        let end = host.find(']')?;
        let (name, rest) = host.split_at(end + 1);
        (name.to_string(), rest.strip_prefix(':'))
    } else {
        match host.rsplit_once(':') {
            Some((name, port)) => (name.to_string(), Some(port)),
            None => (host, None),
        }
    };
    let port = match port {
        Some(p) => Some(p.parse().ok()?),
        None => None,
    };
    (!name.is_empty()).then_some((name, port))
}

impl HostAllowList {
    /// The list for a gateway bound to `bound`, plus `extra` (`name` for any
    /// port, `name:port` for one).
    pub fn new(bound: SocketAddr, extra: &[String]) -> Self {
        let ip = match bound.ip() {
            IpAddr::V4(v4) => v4.to_string(),
            IpAddr::V6(v6) => format!("[{v6}]"),
        };
        Self {
            port: bound.port(),
            names: vec!["localhost".into(), "127.0.0.1".into(), "[::1]".into(), ip],
            any_ip: bound.ip().is_unspecified(),
            extra: extra.iter().filter_map(|h| split_host(h)).collect(),
        }
    }

    /// Whether a request with this `Host` header is for this gateway.
    pub fn allows(&self, host: &str) -> bool {
        let Some((name, port)) = split_host(host) else {
            return false;
        };
        let extra = self
            .extra
            .iter()
            .any(|(n, p)| *n == name && (p.is_none() || *p == port));
        let ours = port.unwrap_or(80) == self.port
            && (self.names.contains(&name)
                || (self.any_ip && name.trim_matches(['[', ']']).parse::<IpAddr>().is_ok()));
        extra || ours
    }
}

/// Whether a request may change something (anything but GET, HEAD, OPTIONS).
fn changes_state(method: &Method) -> bool {
    !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS)
}

/// Paths the API owns; everything else is the dashboard's static files.
fn is_api(path: &str) -> bool {
    path.starts_with("/api/") || path == "/metrics" || path == "/ws" || path == "/ws/video"
}

/// The web-security gate in front of every route, in this order:
/// 1. `POST /api/estop` passes untouched: anyone may stop, from anywhere,
///    in any form (the safe direction);
/// 2. a `Host` not on the [`HostAllowList`] → 421;
/// 3. a method other than GET/HEAD on a static path → 405;
/// 4. a body declared over [`BODY_LIMIT`], or of unknown length
///    (`Transfer-Encoding`), → 413 before a byte of it is read;
/// 5. a state-changing request from a foreign `Origin` → 403, and one whose
///    `Content-Type` is not `application/json` → 415 (an HTML form can send
///    neither a JSON content type nor, cross-origin, an allowed `Origin`).
pub async fn guard(State(state): State<Access>, req: Request, next: Next) -> Response {
    let csp = content_security_policy(&state, req.headers());
    let mut response = match check(&state, &req) {
        Ok(()) => next.run(req).await,
        Err(e) => {
            state
                .metrics
                .http_client_errors
                .fetch_add(1, Ordering::Relaxed);
            e.into_response()
        }
    };
    let h = response.headers_mut();
    // No page of the gateway may be framed: a foreign page could lay it
    // invisibly over a decoy and turn a click into a reset (clickjacking).
    h.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    h.insert(header::CONTENT_SECURITY_POLICY, csp);
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    response
}

/// The dashboard loads only its own files and talks only to its own
/// WebSockets; nothing may frame it. The WebSocket source is the request's
/// `Host` when the allow-list admits it (any other request is refused
/// anyway), else only `'self'`.
fn content_security_policy(state: &Access, headers: &HeaderMap) -> HeaderValue {
    const BASE: &str = "default-src 'self'; frame-ancestors 'none'; base-uri 'none'; \
                        form-action 'self'; object-src 'none'; connect-src 'self'";
    let host = headers
        .get(header::HOST)
        .and_then(|h| h.to_str().ok())
        .filter(|h| state.hosts.allows(h) && h.bytes().all(|b| b.is_ascii_graphic()));
    let text = match host {
        Some(h) => format!("{BASE} ws://{h} wss://{h}"),
        None => BASE.to_string(),
    };
    HeaderValue::from_str(&text).unwrap_or_else(|_| HeaderValue::from_static(BASE))
}

fn check(state: &Access, req: &Request) -> Result<(), ApiError> {
    let (method, path, headers) = (req.method(), req.uri().path(), req.headers());
    if method == Method::POST && path == "/api/estop" {
        return Ok(());
    }
    if let Some(host) = headers.get(header::HOST) {
        let host = host.to_str().unwrap_or("");
        if !state.hosts.allows(host) {
            return Err(ApiError::WrongHost(format!(
                "this gateway does not answer to Host {host:?} (allowed: its bound address, localhost, and server.allowed_hosts)"
            )));
        }
    }
    if !is_api(path) && !matches!(*method, Method::GET | Method::HEAD) {
        return Err(ApiError::MethodNotAllowed);
    }
    if headers.contains_key(header::TRANSFER_ENCODING) {
        return Err(ApiError::TooLarge);
    }
    let declared = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u64>().ok());
    if declared.is_some_and(|n| n > BODY_LIMIT as u64) {
        return Err(ApiError::TooLarge);
    }
    if changes_state(method) {
        state.origin_allowed(headers).map_err(ApiError::Forbidden)?;
        if !is_json(headers) {
            return Err(ApiError::NotJson);
        }
    }
    Ok(())
}

/// `Content-Type: application/json`, parameters (`; charset=utf-8`) allowed.
fn is_json(headers: &HeaderMap) -> bool {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .is_some_and(|t| t.trim().eq_ignore_ascii_case("application/json"))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn hosts_are_the_bound_address_localhost_and_the_configured_ones() {
        let list = HostAllowList::new(
            "127.0.0.1:8080".parse().unwrap(),
            &["gateway.local".into(), "proxy.example:443".into()],
        );
        for ok in [
            "127.0.0.1:8080",
            "localhost:8080",
            "LOCALHOST:8080",
            "[::1]:8080",
            "gateway.local",
            "gateway.local:9000",
            "proxy.example:443",
        ] {
            assert!(list.allows(ok), "{ok}");
        }
        for refused in [
            "evil.example",
            "evil.example:8080",
            "localhost:8081",
            "localhost",
            "127.0.0.1",
            "proxy.example:8080",
            "10.0.0.5:8080",
            "",
            "[::1",
            "localhost:port",
        ] {
            assert!(!list.allows(refused), "{refused}");
        }
    }

    #[test]
    fn bound_to_every_interface_any_ip_literal_with_the_port_is_answered() {
        let list = HostAllowList::new(SocketAddr::from(([0; 4], 8080)), &[]);
        assert!(list.allows("10.0.0.5:8080"));
        assert!(list.allows("[fe80::1]:8080"));
        assert!(!list.allows("10.0.0.5:8081"));
        assert!(!list.allows("rebound.evil.example:8080"));
    }
}
