//! The one shape of every sans-IO link session, gateway side and firmware side.
//!
//! ```text
//!  adapter                                  session (no I/O, no clock)
//!  ───────                                  ──────────────────────────
//!  what arrived ──► handle_input(now, in) ──► Event (what the caller must act on)
//!  a wake-up    ──► handle_timeout(now)
//!  the wire     ◄── poll_transmit(now, buf) until None
//!  sleep until  ◄── poll_timeout(now)
//!  stopping     ──► close(now); poll on until is_closed() (the last words are out)
//! ```
//!
//! It lives here, not in `drivers`, because the firmware (`arm-firmware`,
//! `no_std`) implements it too and depends on this crate only.

/// A protocol state machine driven by its adapter: input and the time in,
/// output and the next wake-up out.
///
/// Sessions differ in what they take and give, so those are associated
/// types; the calls and their order are the same for every one.
pub trait Session {
    /// The session's clock: `std::time::Instant` on the gateway, µs since boot on the firmware.
    type Instant: Copy + Ord;
    /// One piece of input: bytes read from a port, a datagram and its sender, a decoded message.
    type Input<'a>;
    /// What handling one input tells the caller (`()` when nothing).
    type Event;
    /// Where [`Session::poll_transmit`] writes one output's bytes (`()` when the output is a value).
    type Buf: ?Sized;
    /// What one output is besides its bytes: where it goes, what it is, or `()`.
    type Transmit;

    /// Take in `input`, which arrived at `now`.
    fn handle_input(&mut self, now: Self::Instant, input: Self::Input<'_>) -> Self::Event;

    /// Do what is due at `now` (call it when [`Session::poll_timeout`]
    /// comes). Sessions whose timed work happens in `poll_transmit` need none.
    fn handle_timeout(&mut self, now: Self::Instant) {
        let _ = now;
    }

    /// The next output due at `now`, written into `buf`; `None`: nothing now.
    /// Call until `None`.
    fn poll_transmit(&mut self, now: Self::Instant, buf: &mut Self::Buf) -> Option<Self::Transmit>;

    /// When to call again without new input (`None`: only input can change anything).
    fn poll_timeout(&self, now: Self::Instant) -> Option<Self::Instant>;

    /// Start closing at `now`: queue the last words, and nothing else from now on.
    fn close(&mut self, now: Self::Instant);

    /// Whether `close` was called and the last words are out (as of the last call in).
    fn is_closed(&self) -> bool;
}
