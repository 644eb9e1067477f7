//! What a port reports of itself: [`PortStatus`], its drops per
//! [`DropReason`] (the `reason` label of `/metrics`), and the Roboclaws' figures.

/// Declares [`DropReason`]: adding a reason is one line here (plus the line
/// in the driver adapter that fills it in).
macro_rules! drop_reasons {
    ($($(#[doc = $doc:literal])* $variant:ident = $name:literal,)*) => {
        /// Why a received frame or datagram was dropped: the `reason` label of
        /// `teleop_link_rx_dropped_total`.
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        pub enum DropReason {
            $($(#[doc = $doc])* $variant,)*
        }

        impl DropReason {
            /// Every reason, in label order.
            pub const ALL: &'static [DropReason] = &[$(DropReason::$variant,)*];

            /// Its label value.
            pub fn name(self) -> &'static str {
                match self {
                    $(DropReason::$variant => $name,)*
                }
            }
        }
    };
}

drop_reasons! {
    /// Bad CRC.
    Crc = "crc",
    /// Bad framing, truncated, or too long.
    Framing = "framing",
    /// Unknown type, wrong length or an out-of-range value.
    Malformed = "malformed",
    /// Wrong magic or version, or an unexpected sender.
    Foreign = "foreign",
    /// Duplicated, reordered or replayed within the session (sequence number not newer).
    Stale = "stale",
    /// Authentication tag does not verify: forged, corrupted, or another key.
    Forged = "forged",
    /// Authentic but of an earlier session, or an answer to no pending handshake: a replay.
    Replayed = "replayed",
    /// Of no session the handshake admitted, or unsigned (protocol version 1).
    Unauthenticated = "unauthenticated",
    /// Values no real sensor reports (beyond an IMU's full scale).
    Implausible = "implausible",
    /// Beyond a topic's rate limit: a flood (the ROS 2 link).
    Flooded = "flooded",
    /// Stamped with a time that does not advance past the last accepted sample's (the arm).
    Clock = "clock",
}

/// How many [`DropReason`]s there are.
pub const DROP_REASONS: usize = DropReason::ALL.len();

/// Received frames dropped so far, per [`DropReason`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RxDropped([u64; DROP_REASONS]);

impl RxDropped {
    /// Set the count for `reason`.
    pub fn set(&mut self, reason: DropReason, n: u64) {
        self.0[reason as usize] = n;
    }

    /// The count for `reason`.
    pub fn get(&self, reason: DropReason) -> u64 {
        self.0[reason as usize]
    }

    /// All reasons together.
    pub fn total(&self) -> u64 {
        self.0.iter().sum()
    }
}

/// How a port is doing, as the loop, the telemetry and `/metrics` see it:
/// a summary of the drivers' [`drivers::LinkHealth`] (its drop counters
/// grouped by reason, its frame age in seconds) plus what only the server
/// knows of (the Roboclaws behind the arm). Not named `LinkHealth`, so that
/// one name means one thing in the workspace.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PortStatus {
    /// Valid frames arrive in time.
    pub up: bool,
    /// Valid frames received so far.
    pub frames: u64,
    /// Valid frames per second lately.
    pub frames_per_s: f64,
    /// Received frames dropped so far, per reason (their sum is the dashboard's figure).
    pub rx_dropped: RxDropped,
    /// Outgoing frames the driver failed to send so far.
    pub send_errors: u64,
    /// Time since the last valid frame, s (`f64::INFINITY` before the first);
    /// for the vehicle, the last valid telemetry.
    pub age_s: f64,
    /// The network's round trip, s, where the link measures one (`None` before the first).
    pub rtt_s: Option<f64>,
    /// The arm's samples are being refused for a time that does not advance.
    pub clock_stalled: bool,
    /// The arm's motor controllers, when Roboclaws drive its motors.
    pub motors: Option<MotorFigures>,
}

/// The Roboclaws' line (`[arm] motors = "roboclaw"`), for `/metrics`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct MotorFigures {
    /// Exchanges completed (request and reply).
    pub packets: u64,
    /// Requests that got no reply in time.
    pub timeouts: u64,
    /// Replies with a bad CRC (or of the wrong length).
    pub crc_errors: u64,
    /// Writes answered by another byte than the ack.
    pub bad_acks: u64,
    /// Times their port was reopened.
    pub reconnects: u64,
    /// Duty updates each joint got per second, over the last full second.
    pub updates_per_s: [f64; 3],
}
