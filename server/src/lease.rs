//! The operator lease: one client at a time may send commands.
//!
//! A client takes the lease with its first command when nobody holds it (or
//! explicitly), keeps it by sending commands, and loses it when it releases
//! it, disconnects (WebSocket), or sends nothing for the timeout. Others get
//! a refusal naming the holder. E-stop never needs the lease.

use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Who asks: a WebSocket connection or a REST client name.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub enum Holder {
    /// WebSocket connection number.
    Ws(u64),
    /// REST client, by its `X-Operator` header (default `rest`).
    Rest(String),
}

impl std::fmt::Display for Holder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Holder::Ws(n) => write!(f, "ws#{n}"),
            Holder::Rest(name) => write!(f, "rest:{name}"),
        }
    }
}

/// The lease is held by someone else.
#[derive(Clone, Debug, PartialEq)]
pub struct Busy {
    /// Who holds it.
    pub holder: String,
    /// Seconds until it times out unless renewed.
    pub expires_in_s: f64,
}

impl std::fmt::Display for Busy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "another operator ({}) holds the lease; it times out in {:.1} s without a command",
            self.holder, self.expires_in_s
        )
    }
}

/// What changed, for the `lease` event.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Change {
    /// Nothing.
    None,
    /// A new holder (after a free or expired lease).
    Taken(String),
    /// Released by its holder.
    Released(String),
}

/// The lease and its timeout.
#[derive(Debug)]
pub struct Lease {
    timeout: Duration,
    inner: Mutex<Option<(Holder, Instant)>>,
}

/// Public view of the lease.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct LeaseView {
    /// Someone holds it.
    pub held: bool,
    /// Who.
    pub holder: Option<String>,
    /// The asker holds it.
    pub yours: bool,
    /// Seconds until it times out.
    pub expires_in_s: f64,
    /// The timeout, s.
    pub timeout_s: f64,
}

impl Lease {
    /// A free lease with this timeout.
    pub fn new(timeout: Duration) -> Self {
        Self {
            timeout,
            inner: Mutex::new(None),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Option<(Holder, Instant)>> {
        // The guarded data stays valid even if a holder panicked.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Take or renew the lease for `who`, or say who holds it.
    pub fn acquire(&self, who: &Holder, now: Instant) -> Result<Change, Busy> {
        let mut g = self.lock();
        match &*g {
            Some((h, t)) if h != who && now < *t + self.timeout => Err(Busy {
                holder: h.to_string(),
                expires_in_s: (*t + self.timeout - now).as_secs_f64(),
            }),
            Some((h, _)) if h == who => {
                *g = Some((who.clone(), now));
                Ok(Change::None)
            }
            _ => {
                *g = Some((who.clone(), now));
                Ok(Change::Taken(who.to_string()))
            }
        }
    }

    /// Whether `who` may command now (the lease is free, expired, or theirs), changing nothing.
    pub fn check(&self, who: &Holder, now: Instant) -> Result<(), Busy> {
        let g = self.lock();
        match &*g {
            Some((h, t)) if h != who && now < *t + self.timeout => Err(Busy {
                holder: h.to_string(),
                expires_in_s: (*t + self.timeout - now).as_secs_f64(),
            }),
            _ => Ok(()),
        }
    }

    /// Release the lease if `who` holds it.
    pub fn release(&self, who: &Holder) -> Change {
        let mut g = self.lock();
        match &*g {
            Some((h, _)) if h == who => {
                *g = None;
                Change::Released(who.to_string())
            }
            _ => Change::None,
        }
    }

    /// Who holds the lease now, if anyone.
    pub fn holder(&self, now: Instant) -> Option<Holder> {
        let g = self.lock();
        g.as_ref()
            .filter(|(_, t)| now < *t + self.timeout)
            .map(|(h, _)| h.clone())
    }

    /// The lease as `who` sees it.
    pub fn view(&self, who: Option<&Holder>, now: Instant) -> LeaseView {
        let g = self.lock();
        let live = g.as_ref().filter(|(_, t)| now < *t + self.timeout);
        LeaseView {
            held: live.is_some(),
            holder: live.map(|(h, _)| h.to_string()),
            yours: matches!((live, who), (Some((h, _)), Some(w)) if h == w),
            expires_in_s: live
                .map(|(_, t)| (*t + self.timeout - now).as_secs_f64())
                .unwrap_or(0.0),
            timeout_s: self.timeout.as_secs_f64(),
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn one_holder_at_a_time_until_release_or_timeout() {
        let lease = Lease::new(Duration::from_secs(10));
        let t0 = Instant::now();
        let a = Holder::Ws(1);
        let b = Holder::Rest("script".into());
        assert_eq!(lease.acquire(&a, t0), Ok(Change::Taken("ws#1".into())));
        assert_eq!(
            lease.acquire(&a, t0 + Duration::from_secs(5)),
            Ok(Change::None)
        );
        let busy = lease.acquire(&b, t0 + Duration::from_secs(6)).unwrap_err();
        assert_eq!(busy.holder, "ws#1");
        assert!((busy.expires_in_s - 9.0).abs() < 1e-6);
        // Renewed at t0+5, so it expires at t0+15.
        assert!(lease.acquire(&b, t0 + Duration::from_secs(14)).is_err());
        assert!(lease.acquire(&b, t0 + Duration::from_secs(16)).is_ok());
        assert!(lease.view(Some(&b), t0 + Duration::from_secs(16)).yours);
        assert_eq!(lease.release(&a), Change::None);
        assert_eq!(lease.release(&b), Change::Released("rest:script".into()));
        assert!(!lease.view(None, t0 + Duration::from_secs(16)).held);
    }
}
