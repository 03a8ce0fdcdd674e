//! The self-contained web page served at `GET /`, with its script (`/page.js`) and style
//! (`/page.css`) served from this crate, so that the Content-Security-Policy needs no inline
//! script or style.

const PAGE: &str = include_str!("page.html");

/// The page's script, served at `GET /page.js`.
pub const SCRIPT: &str = include_str!("page.js");

/// The page's style sheet, served at `GET /page.css`.
pub const STYLE: &str = include_str!("page.css");

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The page with `title` filled in (HTML-escaped).
pub fn render(title: &str) -> String {
    PAGE.replace("{{TITLE}}", &html_escape(title))
}
