//! Helpers for the end-to-end tests: start the real gateway, drive a real browser.

pub mod cdp;
pub mod gateway;
