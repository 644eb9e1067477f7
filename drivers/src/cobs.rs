//! COBS byte stuffing (the arm's framing), shared with the firmware: re-exported from `arm_protocol::cobs`.

pub use arm_protocol::cobs::*;
