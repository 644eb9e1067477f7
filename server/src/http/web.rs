//! The dashboard: the `web/` folder embedded in the binary, served at `/`.
//!
//! Release builds carry the files inside the binary; debug builds read them
//! from `web/` at run time (rust-embed's default), so editing the dashboard
//! needs no rebuild.

use axum::http::{StatusCode, Uri, header};
use axum::response::{Html, IntoResponse, Response};
use rust_embed::RustEmbed;

#[derive(RustEmbed)]
#[folder = "../web/"]
struct Assets;

const PLACEHOLDER: &str = "<!doctype html><meta charset=utf-8><title>teleop-gateway</title>\
<h1>teleop-gateway</h1><p>The dashboard (web/index.html) is not built into this binary. \
The API is at <a href=/api/state>/api/state</a>, telemetry on /ws, metrics at <a href=/metrics>/metrics</a>.</p>";

fn content_type(path: &str) -> &'static str {
    match path.rsplit('.').next().unwrap_or("") {
        "html" | "htm" => "text/html; charset=utf-8",
        "js" | "mjs" => "text/javascript; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "json" => "application/json",
        "svg" => "image/svg+xml",
        "png" => "image/png",
        "ico" => "image/x-icon",
        "woff2" => "font/woff2",
        "txt" => "text/plain; charset=utf-8",
        _ => "application/octet-stream",
    }
}

/// Serve a file of `web/`; `/` is `index.html`.
pub async fn serve(uri: Uri) -> Response {
    let path = uri.path().trim_start_matches('/');
    let path = if path.is_empty() || path.ends_with('/') {
        format!("{path}index.html")
    } else {
        path.to_string()
    };
    match Assets::get(&path) {
        Some(file) => (
            [
                (header::CONTENT_TYPE, content_type(&path)),
                (header::CACHE_CONTROL, "no-cache"),
            ],
            file.data,
        )
            .into_response(),
        None if path == "index.html" => Html(PLACEHOLDER).into_response(),
        None => (
            StatusCode::NOT_FOUND,
            [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
            format!("not found: /{path}"),
        )
            .into_response(),
    }
}
