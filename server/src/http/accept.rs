//! The HTTP server: our own accept loop over hyper's HTTP/1 connections,
//! so that no client, however slow or however many, can exhaust the process
//! and make the e-stop unreachable.
//!
//! - **Header-read and keep-alive idle timeout** ([`Limits::header_timeout`]):
//!   hyper's timer runs from the moment a connection waits for a request
//!   head (a fresh connection, or a kept-alive one between requests) until
//!   the head is complete; a client that trickles its headers or idles is
//!   closed.
//! - **Body timeout** ([`BODY_TIMEOUT`]): the API's JSON extractor reads
//!   the body within it or answers 408. Bodies declared over the limit, or of
//!   unknown length, are refused with 413 before a byte is read
//!   ([`crate::http::auth::guard`]).
//! - **Connection caps** ([`Limits::max_connections`] in all,
//!   [`Limits::max_per_source`] from one address): at either cap the
//!   newcomer is served and the connection that has gone longest without
//!   completing a request (of that source, or of all) is closed (counted as
//!   evicted). Refusing the newcomer instead would let idle connections,
//!   replenished as they time out, keep a fresh e-stop out; evicting the
//!   stalest means a request that is answered in time always is. The cap
//!   stays [`FD_HEADROOM`] below the descriptor limit, which
//!   [`raise_nofile_limit`] lifts to the hard limit at start.
//! - WebSockets, once upgraded, leave the HTTP cap and count against
//!   their own, [`Limits::max_ws_clients`] (503 beyond it); both caps
//!   share the descriptors left after the headroom.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use tokio::net::TcpListener;
use tokio::sync::{Notify, watch};

use crate::core::metrics::Metrics;
use crate::http::auth::Peer;

/// How long a request body may take to arrive.
pub const BODY_TIMEOUT: Duration = Duration::from_secs(10);
/// File descriptors kept free for everything that is not a client (the
/// listener, the drivers' port and socket, the runtime, logs, files).
pub const FD_HEADROOM: u64 = 256;

/// What the server tolerates from its clients.
#[derive(Clone, Copy, Debug)]
pub struct Limits {
    /// Longest wait for a complete request head, including the idle time
    /// of a kept-alive connection before its next request.
    pub header_timeout: Duration,
    /// HTTP connections served at once.
    pub max_connections: usize,
    /// HTTP connections served at once from one source address (IPv6: one /64).
    pub max_per_source: usize,
    /// Upgraded WebSocket clients served at once.
    pub max_ws_clients: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            header_timeout: Duration::from_secs(10),
            max_connections: 4096,
            max_per_source: 256,
            max_ws_clients: 1024,
        }
    }
}

impl Limits {
    /// These limits lowered, if need be, so that both caps together fit a
    /// descriptor limit of `nofile` with [`FD_HEADROOM`] to spare: the
    /// room left is split 4 : 1 between HTTP connections and WebSockets.
    pub fn fit(mut self, nofile: Option<u64>) -> Self {
        if let Some(n) = nofile {
            let room = usize::try_from(n.saturating_sub(FD_HEADROOM)).unwrap_or(usize::MAX);
            if self.max_connections.saturating_add(self.max_ws_clients) > room {
                let http = room / 5 * 4;
                self.max_connections = self.max_connections.min(http).max(16);
                self.max_ws_clients = self.max_ws_clients.min(room - http).max(4);
            }
        }
        self
    }
}

/// Raise the soft `RLIMIT_NOFILE` to the hard limit (as Go's runtime does)
/// and return the soft limit in force; a service manager's default of 1024
/// is too few for a server that must stay reachable under load.
pub fn raise_nofile_limit() -> Option<u64> {
    #[cfg(unix)]
    {
        let mut lim = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: getrlimit writes into the local struct it is given.
        if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) } != 0 {
            return None;
        }
        if lim.rlim_cur < lim.rlim_max {
            let raised = libc::rlimit {
                rlim_cur: lim.rlim_max,
                rlim_max: lim.rlim_max,
            };
            // SAFETY: setrlimit reads the local struct; it affects this process only.
            if unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &raised) } == 0 {
                tracing::debug!(
                    from = lim.rlim_cur,
                    to = lim.rlim_max,
                    "raised RLIMIT_NOFILE"
                );
                lim.rlim_cur = lim.rlim_max;
            } else {
                tracing::warn!(
                    soft = lim.rlim_cur,
                    error = %std::io::Error::last_os_error(),
                    "cannot raise RLIMIT_NOFILE"
                );
            }
        }
        #[allow(clippy::useless_conversion)] // rlim_t is not u64 everywhere
        Some(u64::try_from(lim.rlim_cur).unwrap_or(u64::MAX))
    }
    #[cfg(not(unix))]
    None
}

/// One connection being served, as the cap sees it.
struct Conn {
    source: IpAddr,
    /// When it last completed a request (its accept time before the first),
    /// ns since the registry's epoch.
    progress: Arc<AtomicU64>,
    evict: Arc<Notify>,
}

/// The connections being served, by id, and how many each source has.
struct Registry {
    epoch: Instant,
    next_id: u64,
    live: HashMap<u64, Conn>,
    per_source: HashMap<IpAddr, usize>,
}

/// ns since `epoch`: a connection's last answer, kept in an `AtomicU64`.
fn ns_since(epoch: Instant) -> u64 {
    u64::try_from(epoch.elapsed().as_nanos()).unwrap_or(u64::MAX)
}

impl Registry {
    /// The id of the connection longest without completing a request,
    /// among those of `source` (or all).
    fn stalest(&self, source: Option<IpAddr>) -> Option<u64> {
        self.live
            .iter()
            .filter(|(_, c)| source.is_none_or(|s| c.source == s))
            .min_by_key(|(_, c)| c.progress.load(Ordering::Relaxed))
            .map(|(id, _)| *id)
    }

    fn remove(&mut self, id: u64) -> Option<Conn> {
        let c = self.live.remove(&id)?;
        if let Some(n) = self.per_source.get_mut(&c.source) {
            *n -= 1;
            if *n == 0 {
                self.per_source.remove(&c.source);
            }
        }
        Some(c)
    }

    /// Make room for a newcomer from `source`: at the per-source cap one of
    /// its own goes, at the global cap the stalest of all; then admit it.
    fn admit(
        &mut self,
        source: IpAddr,
        limits: &Limits,
    ) -> (u64, Arc<AtomicU64>, Arc<Notify>, u64) {
        let mut evicted = 0;
        if self.per_source.get(&source).copied().unwrap_or(0) >= limits.max_per_source
            && let Some(id) = self.stalest(Some(source))
            && let Some(c) = self.remove(id)
        {
            c.evict.notify_one();
            evicted += 1;
        }
        if self.live.len() >= limits.max_connections
            && let Some(id) = self.stalest(None)
            && let Some(c) = self.remove(id)
        {
            c.evict.notify_one();
            evicted += 1;
        }
        let id = self.next_id;
        self.next_id += 1;
        let progress = Arc::new(AtomicU64::new(ns_since(self.epoch)));
        let evict = Arc::new(Notify::new());
        self.live.insert(
            id,
            Conn {
                source,
                progress: progress.clone(),
                evict: evict.clone(),
            },
        );
        *self.per_source.entry(source).or_insert(0) += 1;
        (id, progress, evict, evicted)
    }
}

/// Connections the kernel may hold complete but not yet accepted. Tokio's
/// default (1024) overflowed when the runtime was starved for a moment under
/// a connect-and-hang-up flood: the kernel then drops a SYN, and that client
/// (an e-stop, say) waits a whole second for its retransmission. As many as
/// the registry admits at most; the kernel caps it at `somaxconn`.
pub const LISTEN_BACKLOG: u32 = 4096;

/// A listener on `addr` with [`LISTEN_BACKLOG`] (and `SO_REUSEADDR`, as
/// tokio's own `bind` sets it, so a restart can listen at once).
pub fn listen(addr: std::net::SocketAddr) -> std::io::Result<TcpListener> {
    let socket = if addr.is_ipv4() {
        tokio::net::TcpSocket::new_v4()?
    } else {
        tokio::net::TcpSocket::new_v6()?
    };
    socket.set_reuseaddr(true)?;
    socket.bind(addr)?;
    socket.listen(LISTEN_BACKLOG)
}

/// Serve `app` on `listener` until `shutdown` turns true, then let the
/// connections finish their requests and return.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    limits: Limits,
    metrics: Arc<Metrics>,
    mut shutdown: watch::Receiver<bool>,
) {
    let epoch = Instant::now();
    let registry = Arc::new(Mutex::new(Registry {
        epoch,
        next_id: 0,
        live: HashMap::new(),
        per_source: HashMap::new(),
    }));
    // Every connection task holds a clone: the count of the running ones.
    let running = Arc::new(());
    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(TokioTimer::new())
        .header_read_timeout(limits.header_timeout)
        .keep_alive(true);
    loop {
        let accepted = tokio::select! {
            _ = shutdown.wait_for(|stop| *stop) => break,
            accepted = listener.accept() => accepted,
        };
        let (tcp, peer) = match accepted {
            Ok(a) => a,
            Err(e) => {
                // EMFILE and friends: wait for descriptors to free up
                // instead of spinning on a listener that stays readable.
                tracing::warn!(error = %e, "accept failed");
                tokio::time::sleep(Duration::from_millis(20)).await;
                continue;
            }
        };
        let source = crate::http::auth::source_key(Some(peer.ip()));
        let (id, progress, evict, evicted) = lock(&registry).admit(source, &limits);
        if evicted > 0 {
            metrics
                .http_connections_evicted
                .fetch_add(evicted, Ordering::Relaxed);
        }
        // Small frames, sent now: never wait for Nagle.
        if let Err(e) = tcp.set_nodelay(true) {
            tracing::debug!(error = %e, "TCP_NODELAY refused");
        }
        let ip = peer.ip();
        let done = progress;
        let service = tower::ServiceBuilder::new()
            .map_request(move |mut req: hyper::Request<hyper::body::Incoming>| {
                req.extensions_mut().insert(Peer(ip));
                req
            })
            .map_response(move |res: axum::response::Response| {
                // A request answered: this connection is not the stalest.
                done.store(ns_since(epoch), Ordering::Relaxed);
                res
            })
            .service(app.clone());
        let conn = http
            .serve_connection(TokioIo::new(tcp), TowerToHyperService::new(service))
            .with_upgrades();
        let mut stop = shutdown.clone();
        let (registry, running) = (registry.clone(), running.clone());
        tokio::spawn(async move {
            let _running = running;
            tokio::pin!(conn);
            let done = tokio::select! {
                r = conn.as_mut() => Some(Some(r)),
                _ = stop.wait_for(|s| *s) => None,
                // Evicted to make room: closed now, mid-request or not.
                () = evict.notified() => Some(None),
            };
            drop(stop);
            let result = match done {
                Some(Some(r)) => Some(r),
                Some(None) => None,
                None => {
                    conn.as_mut().graceful_shutdown();
                    Some(conn.await)
                }
            };
            lock(&registry).remove(id);
            if let Some(Err(e)) = result {
                tracing::debug!(error = %e, "HTTP connection ended");
            }
        });
    }
    // Every connection has finished when only this clone is left.
    while Arc::strong_count(&running) > 1 {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_caps_fit_the_descriptor_limit_with_headroom() {
        let d = Limits::default();
        let big = d.fit(Some(1 << 20));
        assert_eq!((big.max_connections, big.max_ws_clients), (4096, 1024));
        assert_eq!(d.fit(None).max_connections, 4096);
        // A service manager's 1024 that cannot be raised.
        let small = d.fit(Some(1024));
        assert_eq!(small.max_connections + small.max_ws_clients, 1024 - 256);
        assert!(
            small.max_connections >= 3 * small.max_ws_clients,
            "{small:?}"
        );
    }
}
