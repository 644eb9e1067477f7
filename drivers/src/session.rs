//! The [`Session`] trait every link session implements, and the one loop
//! that drives the UDP and DDS adapters' sessions on their threads.
//!
//! ```text
//!  the adapter's thread, one pass:
//!    now ─► wire.receive(now, &Mutex<session>)   what arrived, fed in (the wire locks as it needs)
//!    lock: close if asked · poll_transmit until None · poll_timeout · is_closed
//!    unlock ─► wire.send each output ─► failures counted (one short lock)
//!    closed? done : park until the wake-up, at most 1 ms
//! ```
//!
//! The trait itself is `arm_protocol::session::Session` (the `no_std`
//! firmware implements it too); it is re-exported here for the gateway's side.

pub use arm_protocol::session::Session;

use crate::slot::{Closing, lock};
use std::sync::Mutex;
use std::thread;
use std::time::{Duration, Instant};

/// Longest the loop sleeps: input is read within a millisecond whatever the session's rates.
const MAX_WAIT: Duration = Duration::from_millis(1);

/// A session whose adapter counts the sends that failed.
pub(crate) trait CountsSendErrors {
    /// `n` sends failed.
    fn send_errors(&mut self, n: u64);
}

/// An adapter's I/O as the loop drives it.
pub(crate) trait Wire<S: Session> {
    /// Read what arrived and feed it to the session, holding its lock only for session calls.
    fn receive(&mut self, now: Instant, session: &Mutex<S>);
    /// A fresh output buffer (buffers are reused from pass to pass).
    fn buffer(&self) -> S::Buf;
    /// Put one output on the wire (never under the session's lock); false when it failed.
    fn send(&mut self, transmit: S::Transmit, buf: &S::Buf) -> bool;
}

/// Drive `session` over `wire` until it is closed (after `closing` was
/// requested and its last words are out), then report `closing` done.
///
/// Outputs are polled under the lock and sent after it, so the handle's
/// callers never wait on a system call.
pub(crate) fn run<S, W>(wire: &mut W, session: &Mutex<S>, closing: &Closing)
where
    S: Session<Instant = Instant> + CountsSendErrors,
    S::Buf: Sized,
    W: Wire<S>,
{
    // Slots reused from pass to pass: no allocation once the busiest pass has been seen.
    let mut out: Vec<(Option<S::Transmit>, S::Buf)> = Vec::new();
    loop {
        let now = Instant::now();
        wire.receive(now, session);
        let (closed, wake, polled) = {
            let mut s = lock(session);
            if closing.requested() {
                s.close(now);
            }
            // As the trait asks; a no-op for the UDP and DDS sessions today,
            // kept so a session with deadlines of its own is driven right here too.
            s.handle_timeout(now);
            let mut polled = 0;
            loop {
                if out.len() == polled {
                    out.push((None, wire.buffer()));
                }
                let (transmit, buf) = &mut out[polled];
                let Some(t) = s.poll_transmit(now, buf) else {
                    break;
                };
                *transmit = Some(t);
                polled += 1;
            }
            (s.is_closed(), s.poll_timeout(now), polled)
        };
        let mut failed = 0u64;
        for (transmit, buf) in &mut out[..polled] {
            if let Some(t) = transmit.take() {
                failed += u64::from(!wire.send(t, buf));
            }
        }
        if failed > 0 {
            lock(session).send_errors(failed);
        }
        if closed {
            break;
        }
        let wait = wake
            .map_or(MAX_WAIT, |w| w.saturating_duration_since(Instant::now()))
            .min(MAX_WAIT);
        if !wait.is_zero() {
            thread::park_timeout(wait);
        }
    }
    closing.done();
}
