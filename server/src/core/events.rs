//! What the loop reports when something changes (a state, a link): read by
//! the recorder and by the telemetry side. Its own module, so that the
//! recorder, which the loop feeds, needs nothing of the loop.

use control_core::{Reason, State};

/// Something the telemetry side turns into a `{"type":"event"}`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LoopEvent {
    /// The supervisor changed state.
    State {
        /// Loop time, s.
        t: f64,
        /// New state.
        state: State,
        /// Why.
        reason: Reason,
    },
    /// A link went down or came back.
    Link {
        /// Loop time, s.
        t: f64,
        /// Which link.
        link: Link,
        /// Up now.
        up: bool,
    },
}

/// Which link.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Link {
    /// The arm's serial link.
    Arm,
    /// The car's UDP link.
    Vehicle,
}

impl Link {
    /// Its name in the API.
    pub fn name(self) -> &'static str {
        match self {
            Link::Arm => "arm",
            Link::Vehicle => "vehicle",
        }
    }
}
