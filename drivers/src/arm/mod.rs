//! The arm controller (Teensy) protocol: the codec is `arm_protocol` (`no_std`, shared with the firmware), re-exported here.
//!
//! ```text
//!  on the wire:  [ COBS( type | body | crc16 ) ] 00
//!  0x01 Hello  0x81 HelloAck  0x02 Command  0x82 Sample      (docs/protocols/arm.md)
//! ```
//!
//! One codec, both ends: the gateway's session and adapter here and the
//! firmware (`arm-firmware`, on the Teensy and in `sim::emu::firmware`) build
//! on the same `arm_protocol` types.
//!
//! # Layout
//! - the codec: re-exported from `arm_protocol` ([`Message`], [`Decoder`], [`encode`], …);
//! - [`joints`]: counts → angles; [`session`]: the gateway's sans-IO session; [`link`]: its
//!   serial adapter.

pub mod joints;
pub mod link;
pub mod session;

pub use arm_protocol::*;
