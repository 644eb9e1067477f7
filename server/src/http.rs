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
//!   ([`crate::auth::guard`]).
//! - **Connection cap** ([`Limits::max_connections`]): at most this many
//!   HTTP connections are served at once; one more is accepted and closed at
//!   once (counted), so the process never runs out of file descriptors. The
//!   cap stays [`FD_HEADROOM`] below the descriptor limit, which
//!   [`raise_nofile_limit`] lifts to the hard limit at start.
//! - WebSockets, once upgraded, leave the HTTP cap and count against
//!   their own, [`Limits::max_ws_clients`] (503 beyond it); both caps
//!   share the descriptors left after the headroom.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use tokio::net::TcpListener;
use tokio::sync::{Semaphore, watch};

use crate::metrics::Metrics;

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
    /// Upgraded WebSocket clients served at once.
    pub max_ws_clients: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            header_timeout: Duration::from_secs(10),
            max_connections: 4096,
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

/// Serve `app` on `listener` until `shutdown` turns true, then let the
/// connections finish their requests and return.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    limits: Limits,
    metrics: Arc<Metrics>,
    mut shutdown: watch::Receiver<bool>,
) {
    let slots = Arc::new(Semaphore::new(limits.max_connections));
    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(TokioTimer::new())
        .header_read_timeout(limits.header_timeout)
        .keep_alive(true);
    loop {
        let accepted = tokio::select! {
            _ = shutdown.wait_for(|stop| *stop) => break,
            accepted = listener.accept() => accepted,
        };
        let tcp = match accepted {
            Ok((tcp, _peer)) => tcp,
            Err(e) => {
                // EMFILE and friends: wait for descriptors to free up
                // instead of spinning on a listener that stays readable.
                tracing::warn!(error = %e, "accept failed");
                tokio::time::sleep(Duration::from_millis(20)).await;
                continue;
            }
        };
        let Ok(slot) = slots.clone().try_acquire_owned() else {
            metrics
                .http_connections_refused
                .fetch_add(1, Ordering::Relaxed);
            drop(tcp);
            continue;
        };
        // Small frames, sent now: never wait for Nagle.
        if let Err(e) = tcp.set_nodelay(true) {
            tracing::debug!(error = %e, "TCP_NODELAY refused");
        }
        let conn = http
            .serve_connection(TokioIo::new(tcp), TowerToHyperService::new(app.clone()))
            .with_upgrades();
        let mut stop = shutdown.clone();
        tokio::spawn(async move {
            let _slot = slot;
            tokio::pin!(conn);
            let done = tokio::select! {
                r = conn.as_mut() => Some(r),
                _ = stop.wait_for(|s| *s) => None,
            };
            drop(stop);
            let result = match done {
                Some(r) => r,
                None => {
                    conn.as_mut().graceful_shutdown();
                    conn.await
                }
            };
            if let Err(e) = result {
                tracing::debug!(error = %e, "HTTP connection ended");
            }
        });
    }
    // Every slot back: every connection has finished.
    let _ = slots
        .acquire_many(u32::try_from(limits.max_connections).unwrap_or(u32::MAX))
        .await;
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
