//! Bench tests users write: the test file format ([`spec`], TOML with a JSON Schema),
//! signal expressions ([`expr`]), the loaded run data ([`data`]), assessments and verdicts
//! ([`assess`]), JUnit XML ([`junit`]) and the HTML report ([`html`]).
//!
//! Sans-I/O: everything here works on texts and loaded tables; starting the processes is
//! target-rt's `test` subcommand (target-rt/src/experiment/bench.rs). docs/testing.md
//! documents the format operator by operator.

pub mod assess;
pub mod data;
pub mod expr;
pub mod html;
pub mod junit;
pub mod spec;

pub use assess::{judge, TestResult, Verdict, Violation};
pub use data::{Event, RunData};
pub use spec::{parse_suite, ParsedSuite, SpecError, Suite, TestSpec};

pub use rig_profile::TRUTH_AXIS_SIGNALS;

/// The truth's columns for `axes` (`truth.sync`, `truth.t_s`, ..., `truth.x.theta`, ...).
pub fn truth_signals(axes: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = ["sync", "sync_counter", "t_s", "sync_event"]
        .iter()
        .map(|s| format!("truth.{s}"))
        .collect();
    for a in axes {
        for s in TRUTH_AXIS_SIGNALS {
            v.push(format!("truth.{a}.{s}"));
        }
    }
    v.push("truth.faults".into());
    v
}

/// Checks every signal name a test's expressions use against `known` (capture and truth
/// columns) before it runs; the error names the known ones.
pub fn check_signals(p: &ParsedSuite, known: &[String]) -> Result<(), SpecError> {
    let known_ref: Vec<&str> = known.iter().map(String::as_str).collect();
    for (ti, t) in p.suite.test.iter().enumerate() {
        let lines = p.lines.get(ti).cloned().unwrap_or_default();
        let mut exprs: Vec<(usize, &str, &str)> = Vec::new();
        for (i, a) in t.assess.iter().enumerate() {
            let line = lines.assess.get(i).copied().unwrap_or(lines.test);
            for (f, v) in [
                ("signal", &a.signal),
                ("while", &a.while_),
                ("condition", &a.condition),
                ("truth", &a.truth),
                ("plateaus_of", &a.plateaus_of),
            ] {
                if let Some(s) = v {
                    exprs.push((line, f, s));
                }
            }
            for (f, l) in [("min", &a.min), ("max", &a.max)] {
                if let Some(spec::Limit::Expr(s)) = l {
                    exprs.push((line, f, s));
                }
            }
        }
        for (i, s) in t.step.iter().enumerate() {
            if let Some(w) = &s.wait {
                exprs.push((lines.steps.get(i).copied().unwrap_or(lines.test), "wait", w));
            }
        }
        for (line, field, text) in exprs {
            let e = expr::Expr::parse(text).map_err(|e| p.error(line, e.to_string()))?;
            for s in e.signals() {
                if !known_ref.contains(&s) {
                    return Err(p.error(
                        line,
                        format!(
                            "test `{}`: field `{field}`: {}",
                            t.name,
                            assess::unknown_signal(s, &known_ref)
                        ),
                    ));
                }
            }
        }
    }
    Ok(())
}
