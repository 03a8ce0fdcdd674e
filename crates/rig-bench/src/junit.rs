//! JUnit XML (the dialect GitLab, GitHub and Jenkins read: `testsuites` / `testsuite` /
//! `testcase` with `failure` and `error`), one `testsuite` per test file.

use crate::assess::{TestResult, Verdict};

/// Escapes text for an XML attribute or element.
pub fn xml_escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            // XML 1.0 forbids most control characters, even escaped.
            c if (c as u32) < 0x20 && !matches!(c, '\n' | '\r' | '\t') => o.push('?'),
            c => o.push(c),
        }
    }
    o
}

/// The JUnit document; `times` holds each result's wall time (s), in the same order.
pub fn junit(results: &[TestResult], times: &[f64]) -> String {
    let count = |v: Verdict, rs: &[&TestResult]| rs.iter().filter(|r| r.verdict == v).count();
    let all: Vec<&TestResult> = results.iter().collect();
    let total: f64 = times.iter().sum();
    let mut files: Vec<&str> = Vec::new();
    for r in results {
        if !files.contains(&r.file.as_str()) {
            files.push(&r.file);
        }
    }
    let mut x = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    x.push_str(&format!(
        "<testsuites name=\"rig-bench\" tests=\"{}\" failures=\"{}\" errors=\"{}\" time=\"{total:.3}\">\n",
        all.len(),
        count(Verdict::Fail, &all),
        count(Verdict::Error, &all)
    ));
    for f in files {
        let idx: Vec<usize> = (0..results.len())
            .filter(|&i| results[i].file == f)
            .collect();
        let rs: Vec<&TestResult> = idx.iter().map(|&i| &results[i]).collect();
        let t: f64 = idx
            .iter()
            .map(|&i| times.get(i).copied().unwrap_or(0.0))
            .sum();
        let class = std::path::Path::new(f)
            .file_stem()
            .map_or_else(|| f.to_string(), |s| s.to_string_lossy().into_owned());
        x.push_str(&format!(
            "  <testsuite name=\"{}\" tests=\"{}\" failures=\"{}\" errors=\"{}\" skipped=\"0\" time=\"{t:.3}\">\n",
            xml_escape(f),
            rs.len(),
            count(Verdict::Fail, &rs),
            count(Verdict::Error, &rs)
        ));
        for &i in &idx {
            let r = &results[i];
            x.push_str(&format!(
                "    <testcase name=\"{}\" classname=\"{}\" time=\"{:.3}\">\n",
                xml_escape(&r.name),
                xml_escape(&class),
                times.get(i).copied().unwrap_or(0.0)
            ));
            let details: String = r
                .assessments
                .iter()
                .map(|o| format!("[{}] {}: {}\n", o.verdict, o.name, o.summary))
                .collect();
            match r.verdict {
                Verdict::Pass => {}
                Verdict::Fail => {
                    let msg = r
                        .first_violation
                        .as_ref()
                        .map_or_else(|| "failed".to_string(), |(n, v)| format!("{n}: {v}"));
                    x.push_str(&format!(
                        "      <failure message=\"{}\" type=\"assessment\">{}</failure>\n",
                        xml_escape(&msg),
                        xml_escape(&details)
                    ));
                }
                Verdict::Error => {
                    let msg = r.error.clone().unwrap_or_else(|| "error".into());
                    x.push_str(&format!(
                        "      <error message=\"{}\" type=\"error\">{}</error>\n",
                        xml_escape(&msg),
                        xml_escape(&details)
                    ));
                }
            }
            if !details.is_empty() {
                x.push_str(&format!(
                    "      <system-out>{}</system-out>\n",
                    xml_escape(&details)
                ));
            }
            x.push_str("    </testcase>\n");
        }
        x.push_str("  </testsuite>\n");
    }
    x.push_str("</testsuites>\n");
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::assess::Violation;

    fn result(name: &str, file: &str, v: Verdict) -> TestResult {
        TestResult {
            name: name.into(),
            file: file.into(),
            description: String::new(),
            verdict: v,
            error: (v == Verdict::Error).then(|| "plant not ready <".into()),
            first_violation: (v == Verdict::Fail).then(|| {
                (
                    "track".into(),
                    Violation {
                        signal: "|x.theta - x.theta_ref|".into(),
                        t_s: Some(1.5),
                        value: "0.05".into(),
                        bound: "<= 0.01".into(),
                    },
                )
            }),
            assessments: vec![],
            events: vec![],
            setup: vec![],
        }
    }

    #[test]
    fn counts_and_escapes() {
        let rs = [
            result("a", "s/one.toml", Verdict::Pass),
            result("b", "s/one.toml", Verdict::Fail),
            result("c", "s/two.toml", Verdict::Error),
        ];
        let x = junit(&rs, &[1.0, 2.0, 0.5]);
        assert!(x.contains("<testsuites name=\"rig-bench\" tests=\"3\" failures=\"1\" errors=\"1\" time=\"3.500\">"), "{x}");
        assert!(
            x.contains("<testsuite name=\"s/one.toml\" tests=\"2\" failures=\"1\" errors=\"0\""),
            "{x}"
        );
        assert!(x.contains("message=\"track: |x.theta - x.theta_ref| = 0.05 at t = 1.500 s, bound &lt;= 0.01\""), "{x}");
        assert!(x.contains("<error message=\"plant not ready &lt;\""), "{x}");
        assert_eq!(xml_escape("a\u{1}&"), "a?&amp;");
    }
}
