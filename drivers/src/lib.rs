//! Wire protocols for the gateway's hardware: sans-IO codecs and thin serial/UDP adapters.
//!
//! Each protocol is a codec that turns values into bytes and bytes into
//! values, with time passed in as an argument; no codec owns a port. The
//! adapters own the real serial port or UDP socket on their own threads and
//! hand the gateway's 1 kHz loop a handle whose methods never block on I/O.
//! The simulator (`sim::emu`) speaks the same protocols from the far end.
//!
//! # Layout
//! - [`crc`]: CRC-16/XMODEM, the serial links' checksum.
//! - [`session`]: the [`session::Session`] trait every link session implements, and the
//!   loop the UDP and DDS adapters share.
//! - [`cobs`]: COBS byte stuffing (the arm's framing).
//! - [`health`]: link health tracking, sequence-number filter.
//! - [`arm`]: the Teensy protocol ([`arm::joints`]: counts → angles; [`arm::session`]: the
//!   gateway's sans-IO session; [`arm::link`]: its serial adapter).
//! - [`roboclaw`]: Basicmicro packet serial codec, a blocking client, the motor bus's
//!   sans-IO session ([`roboclaw::session`]) and its serial adapter ([`roboclaw::motors`]).
//! - [`vehicle`]: the authenticated UDP protocol to the car: [`vehicle::auth`] (keys, tags),
//!   [`vehicle::session`] and [`vehicle::car`] (the two ends, sans-IO), [`vehicle::link`] (the
//!   gateway's UDP adapter).
//! - [`ros2`]: the ROS 2 vehicle link: [`ros2::msgs`] (message types), [`ros2::session`]
//!   (sans-IO rules), `ros2::link` (the DDS adapter, feature `ros2`).
//! - [`serial`]: listing serial ports.
//! - [`video`]: camera frames (JPEG) as the gateway carries them, checked.
//!
//! Protocol documents: `docs/protocols/{arm,roboclaw,vehicle}.md`.
//!
//! Unsafe code is denied everywhere but in [`rt`], whose `sched_setscheduler`
//! call sets thread priorities (the standard library has no safe wrapper).
#![deny(unsafe_code)]

pub mod arm;
pub mod cobs;
pub mod crc;
pub mod health;
pub mod roboclaw;
pub mod ros2;
#[allow(unsafe_code)]
pub mod rt;
pub mod serial;
pub mod session;
mod slot;
pub mod vehicle;
pub mod video;

pub use health::{LinkHealth, Received};

/// The serial crate the adapters use, re-exported so emulators and tests open ports the same way.
pub use serialport;
