//! A minimal Chrome DevTools Protocol client for driving headless Chromium.
