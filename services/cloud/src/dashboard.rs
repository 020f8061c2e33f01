//! The operator's dashboard: `GET /` and `GET /dashboard` serve one page, its script and
//! its style sheet, embedded in the binary (no build step, no CDN: the machines that run the
//! service may have no internet). The charts are hand-written SVG.
//!
//! The page itself holds no data and is open; everything it shows comes from the `viewer`/
//! `admin` endpoints (`/v1/fleet…`, `/v1/service/samples`, `/v1/routes…`, `/v1/events`). The
//! token is typed once, kept in the tab's `sessionStorage` and sent as an `Authorization`
//! header — the event stream is read with `fetch()` for that reason (an `EventSource` cannot
//! send headers), so no token is ever put in a URL.

use axum::http::header;
use axum::response::{IntoResponse, Response};

const INDEX_HTML: &str = include_str!("../assets/dashboard.html");
const SCRIPT_JS: &str = include_str!("../assets/dashboard.js");
const STYLE_CSS: &str = include_str!("../assets/dashboard.css");

/// The page may load only its own script, style and data: no inline script, no other origin.
const CSP: &str = "default-src 'none'; script-src 'self'; style-src 'self'; connect-src 'self'; \
                   img-src 'self' data:; base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

fn asset(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, "no-cache"),
            (header::CONTENT_SECURITY_POLICY, CSP),
            (header::X_CONTENT_TYPE_OPTIONS, "nosniff"),
            (header::REFERRER_POLICY, "no-referrer"),
        ],
        body,
    )
        .into_response()
}

/// The dashboard page. Open (the data it loads needs a viewer or admin token).
pub async fn index() -> Response {
    asset("text/html; charset=utf-8", INDEX_HTML)
}

/// The dashboard's script.
pub async fn script() -> Response {
    asset("text/javascript; charset=utf-8", SCRIPT_JS)
}

/// The dashboard's style sheet.
pub async fn style() -> Response {
    asset("text/css; charset=utf-8", STYLE_CSS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_page_loads_only_its_own_assets() {
        assert!(INDEX_HTML.contains("src=\"/dashboard/app.js\""));
        assert!(INDEX_HTML.contains("href=\"/dashboard/app.css\""));
        assert!(!INDEX_HTML.contains("http://") && !INDEX_HTML.contains("https://"));
        assert!(!SCRIPT_JS.contains("https://"), "no CDN");
        // No token in a URL: the script never builds a query string with it.
        assert!(!SCRIPT_JS.contains("token="));
    }
}
