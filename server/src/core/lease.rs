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

/// A lease taken or renewed for one command, and what it was before.
#[derive(Debug)]
#[must_use = "a claim is either kept (its change announced) or undone"]
pub struct Claim {
    before: Option<(Holder, Instant)>,
    /// What the claim changed, for the `lease` event once the command is accepted.
    pub change: Change,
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

    /// Take or renew the lease for `who` in one step with the check, before
    /// the command it covers runs: two operators racing on a free lease
    /// cannot both pass. Hand the [`Claim`] back to [`Lease::undo`] if the
    /// command is then refused, so a refused command changes nothing.
    pub fn claim(&self, who: &Holder, now: Instant) -> Result<Claim, Busy> {
        let mut g = self.lock();
        let before = g.clone();
        let change = match &*g {
            Some((h, t)) if h != who && now < *t + self.timeout => {
                return Err(Busy {
                    holder: h.to_string(),
                    expires_in_s: (*t + self.timeout - now).as_secs_f64(),
                });
            }
            Some((h, _)) if h == who => Change::None,
            _ => Change::Taken(who.to_string()),
        };
        *g = Some((who.clone(), now));
        Ok(Claim { before, change })
    }

    /// Put the lease back as it was before `claim`, unless it has changed
    /// hands since (released, or expired and taken).
    pub fn undo(&self, who: &Holder, claim: Claim) {
        let mut g = self.lock();
        if g.as_ref().is_some_and(|(h, _)| h == who) {
            *g = claim.before;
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

    #[test]
    fn a_claim_excludes_others_until_undone_and_undo_restores_what_was() {
        let lease = Lease::new(Duration::from_secs(10));
        let t0 = Instant::now();
        let a = Holder::Ws(1);
        let b = Holder::Ws(2);
        let claim = lease.claim(&a, t0).unwrap();
        assert_eq!(claim.change, Change::Taken("ws#1".into()));
        // While a's command runs, b is refused, even on what was a free lease.
        assert_eq!(lease.claim(&b, t0).unwrap_err().holder, "ws#1");
        lease.undo(&a, claim);
        assert!(
            !lease.view(None, t0).held,
            "a refused command took the lease"
        );
        assert!(lease.claim(&b, t0).is_ok());
        // A renewal undone keeps the old expiry.
        let renew = lease.claim(&b, t0 + Duration::from_secs(5)).unwrap();
        assert_eq!(renew.change, Change::None);
        lease.undo(&b, renew);
        assert!((lease.view(None, t0 + Duration::from_secs(5)).expires_in_s - 5.0).abs() < 1e-6);
        // Undo after the lease changed hands leaves the new holder alone.
        let late = lease.claim(&b, t0 + Duration::from_secs(6)).unwrap();
        assert_eq!(lease.release(&b), Change::Released("ws#2".into()));
        let _taken = lease.claim(&a, t0 + Duration::from_secs(7)).unwrap();
        lease.undo(&b, late);
        assert_eq!(lease.holder(t0 + Duration::from_secs(7)), Some(a));
    }
}
