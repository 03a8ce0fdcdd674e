//! The self-contained web page served at `GET /`, with its script (`/page.js`), style
//! (`/page.css`) and the vendored plotting library uPlot (`/vendor/...`, MIT, fetched from npm
//! by `scripts/http/vendor-uplot.sh` and committed) all embedded in the binary: the page needs
//! no network, and the Content-Security-Policy needs no inline script or style.

const PAGE: &str = include_str!("page.html");

/// The page's script, served at `GET /page.js`.
pub const SCRIPT: &str = include_str!("page.js");

/// The page's style sheet, served at `GET /page.css`.
pub const STYLE: &str = include_str!("page.css");

/// uPlot's minified IIFE build (defines the global `uPlot`).
pub const UPLOT_JS: &str = include_str!("../assets/vendor/uPlot.iife.min.js");

/// uPlot's style sheet.
pub const UPLOT_CSS: &str = include_str!("../assets/vendor/uPlot.min.css");

/// uPlot's licence (MIT), served beside it.
pub const UPLOT_LICENSE: &str = include_str!("../assets/vendor/uPlot.LICENSE");

/// The vendored file `name` (under `/vendor/`) with its content type.
pub fn vendor_file(name: &str) -> Option<(&'static str, &'static str)> {
    match name {
        "uPlot.iife.min.js" => Some(("text/javascript; charset=utf-8", UPLOT_JS)),
        "uPlot.min.css" => Some(("text/css; charset=utf-8", UPLOT_CSS)),
        "uPlot.LICENSE" => Some(("text/plain; charset=utf-8", UPLOT_LICENSE)),
        _ => None,
    }
}

fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The page with `title` and the peer origin (empty without one) filled in (HTML-escaped).
pub fn render(title: &str, peer: Option<&str>) -> String {
    PAGE.replace("{{TITLE}}", &html_escape(title))
        .replace("{{PEER}}", &html_escape(peer.unwrap_or("")))
}
