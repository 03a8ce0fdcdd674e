//! The self-contained web page served at `GET /` (inline JS and CSS, no external assets).

const PAGE: &str = include_str!("page.html");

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
