//! The self-contained HTML report: per test its verdict, the first violation, each assessed
//! signal plotted (inline SVG) with its band, window and first violation marked, the
//! timeline's events, the parameters and versions. No script, no outside request.

use crate::assess::{Outcome, TestResult, Trace, Verdict};
use crate::junit::xml_escape as esc;

const CSS: &str = "body{font:14px/1.4 system-ui,sans-serif;margin:1.5em;color:#222}
h1{font-size:1.4em}h2{font-size:1.15em;margin-top:2em;border-top:1px solid #ccc;padding-top:.6em}
.v{display:inline-block;padding:0 .5em;border-radius:3px;color:#fff;font-weight:600}
.pass{background:#2a7d2a}.fail{background:#c62828}.error{background:#b26a00}
table{border-collapse:collapse;margin:.4em 0}td,th{border:1px solid #ddd;padding:2px 6px;text-align:left;vertical-align:top}
.viol{color:#c62828}svg{background:#fafafa;border:1px solid #ddd}code{background:#f3f3f3;padding:0 3px}";

fn verdict(v: Verdict) -> String {
    format!(
        "<span class=\"v {v}\">{}</span>",
        v.to_string().to_uppercase()
    )
}

fn svg(o: &Outcome, tr: &Trace, events: &[crate::data::Event]) -> String {
    let (w, h, ml, mr, mt, mb) = (760.0, 220.0, 60.0, 10.0, 10.0, 28.0);
    let finite = |v: &&f64| v.is_finite();
    let ts: Vec<f64> = tr.t.iter().filter(finite).copied().collect();
    let ys: Vec<f64> =
        tr.y.iter()
            .chain(&tr.lo)
            .chain(&tr.hi)
            .filter(finite)
            .copied()
            .collect();
    if ts.is_empty() || ys.is_empty() {
        return String::from("<p>(no data to plot)</p>");
    }
    let (t0, t1) = (
        ts.iter().copied().fold(f64::INFINITY, f64::min),
        ts.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let (mut y0, mut y1) = (
        ys.iter().copied().fold(f64::INFINITY, f64::min),
        ys.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    if y1 - y0 < 1e-12 {
        y0 -= 1.0;
        y1 += 1.0;
    }
    let pad = (y1 - y0) * 0.05;
    let (y0, y1) = (y0 - pad, y1 + pad);
    let tspan = if t1 > t0 { t1 - t0 } else { 1.0 };
    let x = |t: f64| ml + (t - t0) / tspan * (w - ml - mr);
    let y = |v: f64| mt + (y1 - v) / (y1 - y0) * (h - mt - mb);
    let line = |vals: &[f64], style: &str| -> String {
        let mut s = String::new();
        let mut pts = Vec::new();
        let flush = |pts: &mut Vec<String>, s: &mut String| {
            if pts.len() > 1 {
                s.push_str(&format!(
                    "<polyline fill=\"none\" {style} points=\"{}\"/>",
                    pts.join(" ")
                ));
            }
            pts.clear();
        };
        for (t, v) in tr.t.iter().zip(vals) {
            if t.is_finite() && v.is_finite() {
                pts.push(format!("{:.1},{:.1}", x(*t), y(*v)));
            } else {
                flush(&mut pts, &mut s);
            }
        }
        flush(&mut pts, &mut s);
        s
    };
    let mut s = format!("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" role=\"img\" aria-label=\"{}\">", esc(&tr.label));
    if let Some([a, b]) = tr.window {
        let (a, b) = (a.max(t0), b.min(t1));
        if b > a {
            s.push_str(&format!(
                "<rect x=\"{:.1}\" y=\"{mt}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"#e3f0ff\"/>",
                x(a),
                x(b) - x(a),
                h - mt - mb
            ));
        }
    }
    for e in events {
        if e.t_s >= t0 && e.t_s <= t1 {
            s.push_str(&format!("<line x1=\"{0:.1}\" x2=\"{0:.1}\" y1=\"{mt}\" y2=\"{1:.1}\" stroke=\"#999\" stroke-dasharray=\"2,3\"/><text x=\"{2:.1}\" y=\"{3:.1}\" font-size=\"10\" fill=\"#666\">{4}</text>", x(e.t_s), h - mb, x(e.t_s) + 2.0, mt + 10.0, esc(&e.name)));
        }
    }
    s.push_str(&format!("<line x1=\"{ml}\" x2=\"{ml}\" y1=\"{mt}\" y2=\"{0}\" stroke=\"#444\"/><line x1=\"{ml}\" x2=\"{1}\" y1=\"{0}\" y2=\"{0}\" stroke=\"#444\"/>", h - mb, w - mr));
    for (v, anchor) in [(y0 + pad, "end"), (y1 - pad, "end")] {
        s.push_str(&format!(
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\" text-anchor=\"{anchor}\">{}</text>",
            ml - 3.0,
            y(v) + 3.0,
            esc(&format!("{v:.4}"))
        ));
    }
    for t in [t0, t1] {
        s.push_str(&format!(
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\" text-anchor=\"middle\">{t:.2} s</text>",
            x(t),
            h - mb + 14.0
        ));
    }
    s.push_str(&line(&tr.lo, "stroke=\"#e08a00\" stroke-dasharray=\"5,3\""));
    s.push_str(&line(&tr.hi, "stroke=\"#e08a00\" stroke-dasharray=\"5,3\""));
    s.push_str(&line(&tr.y, "stroke=\"#1f5fbf\" stroke-width=\"1.2\""));
    if let Some(v) = &o.violation {
        if let (Some(t), Ok(val)) = (
            v.t_s,
            v.value
                .split_whitespace()
                .next()
                .unwrap_or("")
                .parse::<f64>(),
        ) {
            if t.is_finite() && val.is_finite() && val >= y0 && val <= y1 {
                s.push_str(&format!("<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"5\" fill=\"none\" stroke=\"#c62828\" stroke-width=\"2\"><title>first violation at {t:.4} s</title></circle>", x(t.clamp(t0, t1)), y(val)));
            } else if t.is_finite() {
                s.push_str(&format!("<line x1=\"{0:.1}\" x2=\"{0:.1}\" y1=\"{mt}\" y2=\"{1:.1}\" stroke=\"#c62828\" stroke-width=\"2\"><title>first violation at {t:.4} s</title></line>", x(t.clamp(t0, t1)), h - mb));
            }
        }
    }
    s.push_str("</svg>");
    s
}

/// The report of a suite run. `title` heads it; `versions` are shown at the top.
pub fn report(title: &str, results: &[TestResult], versions: &[(String, String)]) -> String {
    let n = |v: Verdict| results.iter().filter(|r| r.verdict == v).count();
    let mut h = format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><style>{CSS}</style></head><body>\n<h1>{}</h1>\n<p>{} tests: {} pass, {} fail, {} error</p>\n",
        esc(title),
        esc(title),
        results.len(),
        n(Verdict::Pass),
        n(Verdict::Fail),
        n(Verdict::Error)
    );
    if !versions.is_empty() {
        h.push_str("<table>");
        for (k, v) in versions {
            h.push_str(&format!("<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(v)));
        }
        h.push_str("</table>\n");
    }
    h.push_str("<table><tr><th>test</th><th>file</th><th>verdict</th><th>first violation / error</th></tr>\n");
    for (i, r) in results.iter().enumerate() {
        let why = match (&r.first_violation, &r.error) {
            (_, Some(e)) => esc(e),
            (Some((n, v)), None) => format!("{}: {}", esc(n), esc(&v.to_string())),
            _ => String::new(),
        };
        h.push_str(&format!("<tr><td><a href=\"#t{i}\">{}</a></td><td>{}</td><td>{}</td><td class=\"viol\">{why}</td></tr>\n", esc(&r.name), esc(&r.file), verdict(r.verdict)));
    }
    h.push_str("</table>\n");
    for (i, r) in results.iter().enumerate() {
        h.push_str(&format!(
            "<h2 id=\"t{i}\">{} {}</h2>\n",
            verdict(r.verdict),
            esc(&r.name)
        ));
        if !r.description.is_empty() {
            h.push_str(&format!("<p>{}</p>\n", esc(&r.description)));
        }
        if let Some(e) = &r.error {
            h.push_str(&format!("<p class=\"viol\">error: {}</p>\n", esc(e)));
        }
        if let Some((n, v)) = &r.first_violation {
            h.push_str(&format!(
                "<p class=\"viol\">first violation: <b>{}</b>: {}</p>\n",
                esc(n),
                esc(&v.to_string())
            ));
        }
        for o in &r.assessments {
            h.push_str(&format!(
                "<h3>{} {}</h3><p>{}</p>\n",
                verdict(o.verdict),
                esc(&o.name),
                esc(&o.summary)
            ));
            if let Some(v) = &o.violation {
                h.push_str(&format!("<p class=\"viol\">{}</p>", esc(&v.to_string())));
            }
            if let Some(tr) = &o.trace {
                h.push_str(&svg(o, tr, &r.events));
                h.push('\n');
            }
        }
        if !r.events.is_empty() {
            h.push_str(
                "<h3>Timeline</h3><table><tr><th>event</th><th>t (s)</th><th>what</th></tr>",
            );
            for e in &r.events {
                h.push_str(&format!(
                    "<tr><td>{}</td><td>{:.4}</td><td>{}</td></tr>",
                    esc(&e.name),
                    e.t_s,
                    esc(&e.detail)
                ));
            }
            h.push_str("</table>\n");
        }
        if !r.setup.is_empty() {
            h.push_str("<h3>Setup</h3><table>");
            for (k, v) in &r.setup {
                h.push_str(&format!(
                    "<tr><th>{}</th><td><code>{}</code></td></tr>",
                    esc(k),
                    esc(v)
                ));
            }
            h.push_str("</table>\n");
        }
    }
    h.push_str("</body></html>\n");
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::assess::Violation;

    #[test]
    fn a_failed_test_is_plotted_with_its_violation_and_nothing_outside() {
        let tr = Trace {
            label: "|x.theta - x.theta_ref|".into(),
            t: vec![0.0, 1.0, 2.0],
            y: vec![0.0, 0.05, 0.0],
            lo: vec![],
            hi: vec![0.01, 0.01, 0.01],
            window: Some([0.5, 2.0]),
        };
        let o = Outcome {
            name: "track <x>".into(),
            verdict: Verdict::Fail,
            summary: "s".into(),
            violation: Some(Violation {
                signal: "e".into(),
                t_s: Some(1.0),
                value: "0.05".into(),
                bound: "<= 0.01".into(),
            }),
            violations: 1,
            trace: Some(tr),
        };
        let r = TestResult {
            name: "t".into(),
            file: "f.toml".into(),
            description: String::new(),
            verdict: Verdict::Fail,
            error: None,
            first_violation: Some(("track <x>".into(), o.violation.clone().unwrap())),
            assessments: vec![o],
            events: vec![crate::data::Event {
                name: "fault 1".into(),
                t_s: 1.0,
                detail: "drive_fault".into(),
            }],
            setup: vec![("seed".into(), "1".into())],
        };
        let h = report("suite", &[r], &[("target-rt".into(), "0.1.0".into())]);
        assert!(h.contains("<circle"), "violation marked");
        assert!(h.contains("track &lt;x&gt;"));
        assert!(h.contains("stroke-dasharray=\"5,3\""), "band drawn");
        assert!(!h.contains("<script") && !h.contains("src=") && !h.contains("href=\"http"));
    }
}
