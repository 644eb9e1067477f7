//! Helpers for the end-to-end tests in `server/tests/`: start the real
//! gateway binary cargo built for them, drive a real browser.

pub mod cdp;
pub mod gateway;
pub mod mcap;
pub mod video;
