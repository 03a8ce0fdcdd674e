//! Assessments on a run's loaded data, and the test's verdict: pass, fail (naming the first
//! violation: signal, time, value, bound) or error (the test could not run as written).

// `!(v <= max)` on purpose: a NaN breaks every bound.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::collections::HashMap;

use serde::{Deserialize, Serialize};

use crate::data::{RunData, Table};
use crate::expr::Expr;
use crate::spec::{Assessment, Kind, Limit, Stat, TestSpec};

/// A verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Every assessment holds.
    Pass,
    /// An assessment does not hold.
    Fail,
    /// The test could not run as written.
    Error,
}

impl Verdict {
    /// The worse of two verdicts (error > fail > pass).
    pub fn worst(self, other: Verdict) -> Verdict {
        use Verdict::*;
        match (self, other) {
            (Error, _) | (_, Error) => Error,
            (Fail, _) | (_, Fail) => Fail,
            _ => Pass,
        }
    }
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Verdict::Pass => "pass",
            Verdict::Fail => "fail",
            Verdict::Error => "error",
        })
    }
}

/// Where an assessment first failed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Violation {
    /// The assessed signal or field.
    pub signal: String,
    /// When (s), if at a time.
    pub t_s: Option<f64>,
    /// The value there.
    pub value: String,
    /// The bound it broke.
    pub bound: String,
}

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} = {}", self.signal, self.value)?;
        if let Some(t) = self.t_s {
            write!(f, " at t = {t:.3} s")?;
        }
        write!(f, ", bound {}", self.bound)
    }
}

/// What to draw for an assessment (decimated).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Trace {
    /// The signal's label.
    pub label: String,
    /// Time (s).
    pub t: Vec<f64>,
    /// Values.
    pub y: Vec<f64>,
    /// The lower band, if any.
    pub lo: Vec<f64>,
    /// The upper band, if any.
    pub hi: Vec<f64>,
    /// The assessed window.
    pub window: Option<[f64; 2]>,
}

/// One assessment's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// Its name.
    pub name: String,
    /// Its verdict.
    pub verdict: Verdict,
    /// What was found (e.g. `max 0.0042`).
    pub summary: String,
    /// The first violation.
    pub violation: Option<Violation>,
    /// Rows that broke the bound.
    pub violations: usize,
    /// The plot.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trace: Option<Trace>,
}

/// The most points a trace keeps.
pub const TRACE_POINTS: usize = 1200;

fn default_name(a: &Assessment) -> String {
    if let Some(n) = &a.name {
        return n.clone();
    }
    let what = a
        .signal
        .as_deref()
        .or(a.condition.as_deref())
        .or(a.field.as_deref())
        .unwrap_or("");
    format!("{:?} {what}", a.kind).to_lowercase()
}

fn fmt(v: f64) -> String {
    if v == 0.0 || (1e-3..1e6).contains(&v.abs()) {
        format!("{v:.6}")
            .trim_end_matches('0')
            .trim_end_matches('.')
            .to_string()
    } else {
        format!("{v:.4e}")
    }
}

/// An expression bound to one table.
struct Bound<'a> {
    table: &'a Table,
    idx: HashMap<String, usize>,
}

impl Bound<'_> {
    fn eval(&self, e: &Expr, row: usize) -> f64 {
        e.eval(&|s| {
            self.idx
                .get(s)
                .map_or(f64::NAN, |&i| self.table.cols[i][row])
        })
    }
}

/// Picks the table for a group of expressions: the truth alone when they read only
/// `truth.*`, else the capture joined with the truth. Unknown names are an error naming the
/// known ones.
fn bind<'a>(data: &'a RunData, exprs: &[&Expr]) -> Result<Bound<'a>, String> {
    let names: Vec<&str> = exprs.iter().flat_map(|e| e.signals()).collect();
    let truth_only = !names.is_empty() && names.iter().all(|n| n.starts_with("truth."));
    let table = if truth_only {
        &data.truth
    } else {
        &data.joined
    };
    let mut idx = HashMap::new();
    for n in names {
        match table.names.iter().position(|c| c == n) {
            Some(i) => {
                idx.insert(n.to_string(), i);
            }
            None => {
                return Err(unknown_signal(n, &data.signal_names()));
            }
        }
    }
    Ok(Bound { table, idx })
}

/// "unknown signal `n`; known: ..." (the known names, or a hint when the run left none).
pub fn unknown_signal(n: &str, known: &[&str]) -> String {
    if known.is_empty() {
        return format!("signal `{n}`: the run left no capture or truth to read it from");
    }
    format!("unknown signal `{n}`; known: {}", known.join(", "))
}

fn parse(s: &str) -> Result<Expr, String> {
    Expr::parse(s).map_err(|e| e.to_string())
}

fn limit(l: &Option<Limit>) -> Result<Option<Expr>, String> {
    match l {
        None => Ok(None),
        Some(Limit::Num(v)) => Ok(Some(Expr::Num(*v))),
        Some(Limit::Expr(s)) => parse(s).map(Some),
    }
}

fn limit_text(l: &Option<Limit>) -> String {
    match l {
        None => String::new(),
        Some(Limit::Num(v)) => fmt(*v),
        Some(Limit::Expr(s)) => s.clone(),
    }
}

fn decimate(n: usize) -> usize {
    n.div_ceil(TRACE_POINTS).max(1)
}

/// The start of the run phase (first capture row with `running` = 1), or the first row.
pub fn run_start(data: &RunData) -> f64 {
    if let Some(e) = data.event("start") {
        return e.t_s;
    }
    data.joined.time.first().copied().unwrap_or(0.0)
}

/// Runs one assessment.
pub fn assess(a: &Assessment, data: &RunData) -> Outcome {
    let name = default_name(a);
    match assess_inner(a, data) {
        Ok(mut o) => {
            o.name = name;
            o
        }
        Err(e) => Outcome {
            name,
            verdict: Verdict::Error,
            summary: e,
            violation: None,
            violations: 0,
            trace: None,
        },
    }
}

fn window_of(a: &Assessment, data: &RunData) -> [f64; 2] {
    a.during.unwrap_or([run_start(data), f64::INFINITY])
}

fn assess_inner(a: &Assessment, data: &RunData) -> Result<Outcome, String> {
    let pass = |summary: String| Outcome {
        name: String::new(),
        verdict: Verdict::Pass,
        summary,
        violation: None,
        violations: 0,
        trace: None,
    };
    match a.kind {
        Kind::Bound | Kind::Stat => {
            let sig_text = a.signal.clone().unwrap_or_default();
            let sig = parse(&sig_text)?;
            let lo = limit(&a.min)?;
            let hi = limit(&a.max)?;
            let wh = a.while_.as_deref().map(parse).transpose()?;
            let mut all: Vec<&Expr> = vec![&sig];
            all.extend(lo.iter());
            all.extend(hi.iter());
            all.extend(wh.iter());
            let b = bind(data, &all)?;
            let [w0, w1] = window_of(a, data);
            let rows: Vec<usize> = (0..b.table.rows())
                .filter(|&i| {
                    let t = b.table.time[i];
                    t >= w0 - 1e-9
                        && t <= w1 + 1e-9
                        && wh.as_ref().is_none_or(|c| b.eval(c, i) != 0.0)
                })
                .collect();
            if rows.is_empty() {
                return Ok(Outcome {
                    verdict: Verdict::Fail,
                    summary: "no rows in the window".into(),
                    violation: Some(Violation {
                        signal: sig_text,
                        t_s: None,
                        value: "no rows".into(),
                        bound: format!("window {w0}..{w1} s"),
                    }),
                    violations: 1,
                    ..pass(String::new())
                });
            }
            let step = decimate(b.table.rows());
            let mut trace = Trace {
                label: sig_text.clone(),
                window: Some([
                    w0.max(b.table.time[0]),
                    w1.min(b.table.time[b.table.rows() - 1]),
                ]),
                ..Trace::default()
            };
            for i in (0..b.table.rows()).step_by(step) {
                trace.t.push(b.table.time[i]);
                trace.y.push(b.eval(&sig, i));
                if let Some(l) = &lo {
                    trace.lo.push(b.eval(l, i));
                }
                if let Some(h) = &hi {
                    trace.hi.push(b.eval(h, i));
                }
            }
            if a.kind == Kind::Bound {
                let mut first = None;
                let mut count = 0;
                let (mut vmin, mut vmax) = (f64::INFINITY, f64::NEG_INFINITY);
                for &i in &rows {
                    let v = b.eval(&sig, i);
                    vmin = vmin.min(v);
                    vmax = vmax.max(v);
                    let l = lo.as_ref().map(|e| b.eval(e, i));
                    let h = hi.as_ref().map(|e| b.eval(e, i));
                    let bad_lo = l.is_some_and(|l| !(v >= l));
                    let bad_hi = h.is_some_and(|h| !(v <= h));
                    if bad_lo || bad_hi {
                        count += 1;
                        if first.is_none() {
                            let bound = if bad_hi {
                                format!(
                                    "<= {} ({})",
                                    limit_text(&a.max),
                                    fmt(h.unwrap_or(f64::NAN))
                                )
                            } else {
                                format!(
                                    ">= {} ({})",
                                    limit_text(&a.min),
                                    fmt(l.unwrap_or(f64::NAN))
                                )
                            };
                            first = Some(Violation {
                                signal: sig_text.clone(),
                                t_s: Some(b.table.time[i]),
                                value: fmt(v),
                                bound,
                            });
                        }
                    }
                }
                let summary = format!(
                    "{} rows, range {} .. {}{}",
                    rows.len(),
                    fmt(vmin),
                    fmt(vmax),
                    if count > 0 {
                        format!(", {count} outside")
                    } else {
                        String::new()
                    }
                );
                return Ok(Outcome {
                    verdict: if first.is_some() {
                        Verdict::Fail
                    } else {
                        Verdict::Pass
                    },
                    summary,
                    violation: first,
                    violations: count,
                    trace: Some(trace),
                    name: String::new(),
                });
            }
            // A statistic.
            let stat = a.stat.unwrap_or(Stat::Max);
            let vals: Vec<(f64, f64)> = rows
                .iter()
                .map(|&i| (b.table.time[i], b.eval(&sig, i)))
                .collect();
            let nan = vals.iter().find(|v| v.1.is_nan()).copied();
            let (value, at) = match stat {
                Stat::Max => vals
                    .iter()
                    .fold((f64::NEG_INFINITY, None), |(m, t), &(ti, v)| {
                        if v > m {
                            (v, Some(ti))
                        } else {
                            (m, t)
                        }
                    }),
                Stat::Maxabs => vals.iter().fold((0.0, None), |(m, t), &(ti, v)| {
                    if v.abs() > m {
                        (v.abs(), Some(ti))
                    } else {
                        (m, t)
                    }
                }),
                Stat::Min => vals.iter().fold((f64::INFINITY, None), |(m, t), &(ti, v)| {
                    if v < m {
                        (v, Some(ti))
                    } else {
                        (m, t)
                    }
                }),
                Stat::Rms => (
                    (vals.iter().map(|v| v.1 * v.1).sum::<f64>() / vals.len() as f64).sqrt(),
                    None,
                ),
                Stat::Mean => (
                    vals.iter().map(|v| v.1).sum::<f64>() / vals.len() as f64,
                    None,
                ),
            };
            let (value, at) = match nan {
                Some((t, _)) => (f64::NAN, Some(t)),
                None => (value, at),
            };
            let l = lo.as_ref().map(|e| b.eval(e, 0));
            let h = hi.as_ref().map(|e| b.eval(e, 0));
            let stat_name = format!("{stat:?}").to_lowercase();
            let summary = format!("{stat_name} {} over {} rows", fmt(value), rows.len());
            let bad_lo = l.is_some_and(|l| !(value >= l));
            let bad_hi = h.is_some_and(|h| !(value <= h));
            if bad_lo || bad_hi {
                let bound = if bad_hi {
                    format!("{stat_name} <= {}", limit_text(&a.max))
                } else {
                    format!("{stat_name} >= {}", limit_text(&a.min))
                };
                trace.lo.clear();
                trace.hi.clear();
                return Ok(Outcome {
                    verdict: Verdict::Fail,
                    summary,
                    violation: Some(Violation {
                        signal: format!("{stat_name}({sig_text})"),
                        t_s: at,
                        value: fmt(value),
                        bound,
                    }),
                    violations: 1,
                    trace: Some(trace),
                    name: String::new(),
                });
            }
            trace.lo.clear();
            trace.hi.clear();
            Ok(Outcome {
                trace: Some(trace),
                ..pass(summary)
            })
        }
        Kind::Within => {
            let ctext = a.condition.clone().unwrap_or_default();
            let cond = parse(&ctext)?;
            let ev_name = a.after.clone().unwrap_or_default();
            let within = a.within_ms.unwrap_or(0.0) * 1e-3;
            let Some(ev) = data.event(&ev_name) else {
                return Ok(Outcome {
                    verdict: Verdict::Fail,
                    summary: format!("the event `{ev_name}` never happened"),
                    violation: Some(Violation {
                        signal: ctext,
                        t_s: None,
                        value: format!("no event `{ev_name}`"),
                        bound: format!("within {} ms after {ev_name}", fmt(within * 1e3)),
                    }),
                    violations: 1,
                    ..pass(String::new())
                });
            };
            let b = bind(data, &[&cond])?;
            let te = ev.t_s;
            let lhs = cond.lhs().clone();
            let mut last = None;
            let mut trace = Trace {
                label: lhs.to_string(),
                window: Some([te, te + within]),
                ..Trace::default()
            };
            let rows: Vec<usize> = (0..b.table.rows())
                .filter(|&i| {
                    let t = b.table.time[i];
                    t >= te - within.max(0.05) && t <= te + 2.0 * within.max(0.05)
                })
                .collect();
            for &i in rows.iter().step_by(decimate(rows.len())) {
                trace.t.push(b.table.time[i]);
                trace.y.push(b.eval(&lhs, i));
            }
            for &i in &rows {
                let t = b.table.time[i];
                if t < te - 1e-9 || t > te + within + 1e-9 {
                    continue;
                }
                if b.eval(&cond, i) != 0.0 {
                    return Ok(Outcome {
                        trace: Some(trace),
                        ..pass(format!(
                            "held at t = {t:.4} s, {} ms after {ev_name} (t = {te:.4} s)",
                            fmt((t - te) * 1e3)
                        ))
                    });
                }
                last = Some((t, b.eval(&lhs, i)));
            }
            Ok(Outcome {
                verdict: Verdict::Fail,
                summary: format!(
                    "did not hold within {} ms after {ev_name}",
                    fmt(within * 1e3)
                ),
                violation: Some(Violation {
                    signal: ctext,
                    t_s: Some(last.map_or(te + within, |l| l.0)),
                    value: last.map_or("no data after the event".into(), |l| {
                        format!("{lhs} = {}", fmt(l.1))
                    }),
                    bound: format!(
                        "within {} ms after {ev_name} (t = {te:.4} s)",
                        fmt(within * 1e3)
                    ),
                }),
                violations: 1,
                trace: Some(trace),
                name: String::new(),
            })
        }
        Kind::Report => {
            let field = a.field.clone().unwrap_or_default();
            let (root, path) = match field.strip_prefix("process.") {
                Some(p) => ("process", p),
                None => ("report", field.as_str()),
            };
            let doc = &data.report[root];
            if doc.is_null() {
                return Ok(Outcome {
                    verdict: Verdict::Fail,
                    summary: format!("no {root} record (the process left none)"),
                    violation: Some(Violation {
                        signal: field,
                        t_s: None,
                        value: "missing".into(),
                        bound: "a run report".into(),
                    }),
                    violations: 1,
                    ..pass(String::new())
                });
            }
            let mut v = doc;
            for part in path.split('.') {
                v = match v {
                    serde_json::Value::Object(m) => match m.get(part) {
                        Some(x) => x,
                        None => {
                            let keys: Vec<&str> = m.keys().map(String::as_str).collect();
                            return Err(format!(
                                "field `{field}`: no `{part}`; known there: {}",
                                keys.join(", ")
                            ));
                        }
                    },
                    serde_json::Value::Array(arr) => {
                        match part.parse::<usize>().ok().and_then(|i| arr.get(i)) {
                            Some(x) => x,
                            None => {
                                return Err(format!(
                                    "field `{field}`: `{part}` is not an index of an array of {}",
                                    arr.len()
                                ))
                            }
                        }
                    }
                    _ => {
                        return Err(format!(
                            "field `{field}`: `{part}` of a value that has no fields"
                        ))
                    }
                };
            }
            let shown = v.to_string();
            if let Some(want) = &a.equals {
                let same = match (v.as_f64(), want.as_f64()) {
                    (Some(x), Some(y)) => x == y,
                    _ => v == want,
                };
                if !same {
                    return Ok(Outcome {
                        verdict: Verdict::Fail,
                        summary: format!("{field} = {shown}"),
                        violation: Some(Violation {
                            signal: field,
                            t_s: None,
                            value: shown,
                            bound: format!("== {want}"),
                        }),
                        violations: 1,
                        ..pass(String::new())
                    });
                }
            }
            if a.min.is_some() || a.max.is_some() {
                let x = v
                    .as_f64()
                    .ok_or_else(|| format!("field `{field}` = {shown} is not a number"))?;
                let lo = limit(&a.min)?.map(|e| e.eval(&|_| f64::NAN));
                let hi = limit(&a.max)?.map(|e| e.eval(&|_| f64::NAN));
                let bad = if hi.is_some_and(|h| !(x <= h)) {
                    Some(format!("<= {}", limit_text(&a.max)))
                } else if lo.is_some_and(|l| !(x >= l)) {
                    Some(format!(">= {}", limit_text(&a.min)))
                } else {
                    None
                };
                if let Some(bound) = bad {
                    return Ok(Outcome {
                        verdict: Verdict::Fail,
                        summary: format!("{field} = {shown}"),
                        violation: Some(Violation {
                            signal: field,
                            t_s: None,
                            value: shown,
                            bound,
                        }),
                        violations: 1,
                        ..pass(String::new())
                    });
                }
            }
            Ok(pass(format!("{field} = {shown}")))
        }
        Kind::Plateau => {
            let sig_text = a.signal.clone().unwrap_or_default();
            let truth_text = a
                .truth
                .clone()
                .unwrap_or_else(|| "truth.x.force_true_n".into());
            let on_text = a
                .plateaus_of
                .clone()
                .unwrap_or_else(|| "truth.x.weight_n".into());
            let (sig, tru, on) = (parse(&sig_text)?, parse(&truth_text)?, parse(&on_text)?);
            let b = bind(data, &[&sig, &tru, &on])?;
            let max = match a.max {
                Some(Limit::Num(v)) => v,
                _ => return Err("field `max` must be a number".into()),
            };
            let settle = a.settle_s.unwrap_or(0.5);
            let min_len = a.min_len_s.unwrap_or(1.0);
            let min_abs = a.min_abs.unwrap_or(1.0);
            let [w0, w1] = window_of(a, data);
            let rows: Vec<usize> = (0..b.table.rows())
                .filter(|&i| b.table.time[i] >= w0 && b.table.time[i] <= w1)
                .collect();
            let step: Vec<f64> = rows.iter().map(|&i| b.eval(&on, i)).collect();
            let mut plateaus = Vec::new();
            let mut start = 0;
            for k in 1..=rows.len() {
                if k == rows.len() || (step[k] - step[start]).abs() > 0.05 {
                    let t0 = b.table.time[rows[start]];
                    let t1 = b.table.time[rows[k - 1]];
                    if t1 - t0 >= min_len {
                        plateaus.push((t0, t0 + settle, t1));
                    }
                    start = k;
                }
            }
            let mut trace = Trace {
                label: sig_text.clone(),
                window: Some([
                    w0.max(b.table.time.first().copied().unwrap_or(0.0)),
                    w1.min(b.table.time.last().copied().unwrap_or(0.0)),
                ]),
                ..Trace::default()
            };
            for &i in rows.iter().step_by(decimate(rows.len())) {
                trace.t.push(b.table.time[i]);
                trace.y.push(b.eval(&sig, i));
                trace.lo.push(b.eval(&tru, i));
            }
            let mut assessed = 0;
            let mut worst: f64 = 0.0;
            let mut first = None;
            for (t0, a0, t1) in plateaus {
                let sel: Vec<usize> = rows
                    .iter()
                    .copied()
                    .filter(|&i| {
                        let t = b.table.time[i];
                        t >= a0 && t <= t1
                    })
                    .collect();
                if sel.is_empty() {
                    continue;
                }
                let n = sel.len() as f64;
                let me = sel.iter().map(|&i| b.eval(&sig, i)).sum::<f64>() / n;
                let mt = sel.iter().map(|&i| b.eval(&tru, i)).sum::<f64>() / n;
                if !(mt.abs() >= min_abs) {
                    continue;
                }
                assessed += 1;
                let rel = ((me - mt) / mt).abs();
                worst = if rel.is_nan() {
                    f64::NAN
                } else {
                    worst.max(rel)
                };
                if first.is_none() && !(rel <= max) {
                    first = Some(Violation {
                        signal: format!("relative error of {sig_text} against {truth_text}"),
                        t_s: Some(t0),
                        value: format!(
                            "{} (mean {} vs {} on {t0:.2}..{t1:.2} s)",
                            fmt(rel),
                            fmt(me),
                            fmt(mt)
                        ),
                        bound: format!("<= {}", fmt(max)),
                    });
                }
            }
            if assessed == 0 {
                return Ok(Outcome {
                    verdict: Verdict::Fail,
                    summary: format!(
                        "no plateau of {on_text} (>= {min_len} s, |truth| >= {min_abs})"
                    ),
                    violation: Some(Violation {
                        signal: on_text,
                        t_s: None,
                        value: "no plateau".into(),
                        bound: format!("a plateau of >= {min_len} s"),
                    }),
                    violations: 1,
                    trace: Some(trace),
                    name: String::new(),
                });
            }
            let summary = format!("{assessed} plateau(s), worst relative error {}", fmt(worst));
            Ok(Outcome {
                verdict: if first.is_some() {
                    Verdict::Fail
                } else {
                    Verdict::Pass
                },
                summary,
                violations: usize::from(first.is_some()),
                violation: first,
                trace: Some(trace),
                name: String::new(),
            })
        }
    }
}

/// A test's whole result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TestResult {
    /// The test's name.
    pub name: String,
    /// The file it came from.
    pub file: String,
    /// Its description.
    pub description: String,
    /// The verdict.
    pub verdict: Verdict,
    /// Why it is an error, if it is.
    pub error: Option<String>,
    /// The first violation (assessment name and violation) of a failed test.
    pub first_violation: Option<(String, Violation)>,
    /// Each assessment.
    pub assessments: Vec<Outcome>,
    /// The timeline's events.
    pub events: Vec<crate::data::Event>,
    /// Parameters and versions shown in the report (name, value).
    pub setup: Vec<(String, String)>,
}

/// Assesses a finished run. `error` is set when the run could not be done as written; the
/// verdict is then an error whatever the assessments say.
pub fn judge(
    file: &str,
    t: &TestSpec,
    data: &RunData,
    error: Option<String>,
    setup: Vec<(String, String)>,
) -> TestResult {
    let assessments: Vec<Outcome> = if error.is_some() {
        Vec::new()
    } else {
        t.assess.iter().map(|a| assess(a, data)).collect()
    };
    let mut verdict = if error.is_some() {
        Verdict::Error
    } else {
        Verdict::Pass
    };
    let mut first_violation = None;
    let mut error = error;
    for o in &assessments {
        verdict = verdict.worst(o.verdict);
        if o.verdict == Verdict::Error && error.is_none() {
            error = Some(format!("{}: {}", o.name, o.summary));
        }
        if first_violation.is_none() {
            if let Some(v) = &o.violation {
                first_violation = Some((o.name.clone(), v.clone()));
            }
        }
    }
    // A `wait` step that timed out fails the test.
    for e in &data.events {
        if e.name.starts_with("timeout ") && verdict == Verdict::Pass {
            verdict = Verdict::Fail;
            first_violation.get_or_insert((
                e.name.clone(),
                Violation {
                    signal: e.detail.clone(),
                    t_s: Some(e.t_s),
                    value: "did not hold".into(),
                    bound: "before the timeout".into(),
                },
            ));
        }
    }
    TestResult {
        name: t.name.clone(),
        file: file.to_string(),
        description: t.description.clone(),
        verdict,
        error,
        first_violation,
        assessments,
        events: data.events.clone(),
        setup,
    }
}

/// The events of `wait` steps found in the recorded data: `step N` / `step NAME` at the first
/// time the condition holds after the previous step, or `timeout N` if it did not within its
/// timeout. Errors name unknown signals.
pub fn wait_events(t: &TestSpec, data: &RunData) -> Result<Vec<crate::data::Event>, String> {
    let mut out = Vec::new();
    let mut prev = run_start(data);
    for (i, s) in t.step.iter().enumerate() {
        if let Some(at) = s.at {
            prev = at;
            continue;
        }
        let Some(w) = &s.wait else { continue };
        let cond = parse(w)?;
        let b = bind(data, &[&cond])?;
        let limit = prev + s.timeout_s.unwrap_or(0.0);
        let hit = (0..b.table.rows())
            .find(|&r| {
                b.table.time[r] >= prev && b.table.time[r] <= limit && b.eval(&cond, r) != 0.0
            })
            .map(|r| b.table.time[r]);
        match hit {
            Some(t_s) => {
                for name in std::iter::once(format!("step {}", i + 1))
                    .chain(s.name.iter().map(|n| format!("step {n}")))
                {
                    out.push(crate::data::Event {
                        name,
                        t_s,
                        detail: format!("wait: {w}"),
                    });
                }
                prev = t_s;
            }
            None => {
                out.push(crate::data::Event {
                    name: format!("timeout {}", i + 1),
                    t_s: limit,
                    detail: w.clone(),
                });
                prev = limit;
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::Event;
    use crate::spec::parse_suite;

    fn data() -> RunData {
        // 0..2 s at 1 ms; theta_ref a ramp, theta lags by 0.002, except 0.05 at t = 1.5 s.
        let mut cap = String::from("cycle,t_s,sync,running,x.theta_ref,x.theta,x.f_est\n");
        let mut truth =
            String::from("sync,t_s,sync_event,x.force_true_n,x.weight_n,x.statusword\n");
        // The truth's row of SYNC k + 1 belongs to cycle k (t = k ms).
        for k in 0..2000 {
            let t = k as f64 * 1e-3;
            let theta = if k == 1500 { t - 0.05 } else { t - 0.002 };
            let w = if k < 1000 { 0.0 } else { 10.0 };
            cap.push_str(&format!("{k},{t},{k},1,{t},{theta},{}\n", w * 1.03));
            let sw = if k < 1200 { 0x27 } else { 0x40 };
            truth.push_str(&format!("{},{},1,{w},{w},{sw}\n", k + 1, t + 1e-3));
        }
        let events = vec![
            Event {
                name: "start".into(),
                t_s: 0.0,
                detail: String::new(),
            },
            Event {
                name: "fault 1".into(),
                t_s: 1.18,
                detail: String::new(),
            },
        ];
        let report = serde_json::json!({"report": {"overruns": 0, "stop_reason": {"kind": "Requested"}, "wake_latency_us": {"p99": 42.0}}, "process": {"target_exit_code": 0}});
        RunData::load(0.001, &cap, &truth, report, events).unwrap()
    }

    fn run(toml_assess: &str) -> Outcome {
        let text = format!("[[test]]\nname = \"t\"\nduration_s = 2.0\n[[test.step]]\nat = 1.18\nfault = {{ kind = \"stall\", ms = 3 }}\n[[test.assess]]\n{toml_assess}\n");
        let p = parse_suite("t.toml", &text).unwrap();
        assess(&p.suite.test[0].assess[0], &data())
    }

    #[test]
    fn a_bound_names_its_first_violation() {
        let o = run("kind = \"bound\"\nsignal = \"|x.theta - x.theta_ref|\"\nmax = 0.01");
        assert_eq!(o.verdict, Verdict::Fail, "{o:?}");
        let v = o.violation.unwrap();
        assert!((v.t_s.unwrap() - 1.5).abs() < 1e-9, "{v}");
        assert_eq!(v.value, "0.05");
        assert!(v.bound.starts_with("<= 0.01"), "{v}");
        assert_eq!(o.violations, 1);
        let o = run("kind = \"bound\"\nsignal = \"|x.theta - x.theta_ref|\"\nmax = 0.01\nduring = [0.0, 1.4]");
        assert_eq!(o.verdict, Verdict::Pass, "{o:?}");
        // A band that follows a signal.
        let o = run("kind = \"bound\"\nsignal = \"x.theta\"\nmin = \"x.theta_ref - 0.003\"\nmax = \"x.theta_ref\"\nwhile = \"x.theta_ref < 1.4\"");
        assert_eq!(o.verdict, Verdict::Pass, "{o:?}");
    }

    #[test]
    fn statistics() {
        let o = run(
            "kind = \"stat\"\nstat = \"max\"\nsignal = \"|x.theta - x.theta_ref|\"\nmax = 0.04",
        );
        assert_eq!(o.verdict, Verdict::Fail);
        assert!((o.violation.unwrap().t_s.unwrap() - 1.5).abs() < 1e-9);
        let o =
            run("kind = \"stat\"\nstat = \"rms\"\nsignal = \"x.theta - x.theta_ref\"\nmax = 0.003");
        assert_eq!(o.verdict, Verdict::Pass, "{o:?}");
        let o = run(
            "kind = \"stat\"\nstat = \"mean\"\nsignal = \"x.theta - x.theta_ref\"\nmin = -0.0019",
        );
        assert_eq!(o.verdict, Verdict::Fail, "{o:?}");
    }

    #[test]
    fn within_after_an_event_reads_the_truth() {
        let o = run("kind = \"within\"\ncondition = \"state(truth.x.statusword) == switch_on_disabled\"\nafter = \"fault 1\"\nwithin_ms = 50");
        assert_eq!(o.verdict, Verdict::Pass, "{o:?}");
        assert!(o.summary.contains("20 ms after"), "{}", o.summary);
        let o = run("kind = \"within\"\ncondition = \"state(truth.x.statusword) == switch_on_disabled\"\nafter = \"fault 1\"\nwithin_ms = 10");
        assert_eq!(o.verdict, Verdict::Fail, "{o:?}");
        assert!(o.violation.unwrap().bound.contains("within 10 ms"));
    }

    #[test]
    fn report_fields() {
        assert_eq!(
            run("kind = \"report\"\nfield = \"overruns\"\nequals = 0").verdict,
            Verdict::Pass
        );
        assert_eq!(
            run("kind = \"report\"\nfield = \"stop_reason.kind\"\nequals = \"Requested\"").verdict,
            Verdict::Pass
        );
        let o = run("kind = \"report\"\nfield = \"wake_latency_us.p99\"\nmax = 40");
        assert_eq!(o.verdict, Verdict::Fail);
        assert_eq!(o.violation.unwrap().value, "42.0");
        assert_eq!(
            run("kind = \"report\"\nfield = \"process.target_exit_code\"\nequals = 0").verdict,
            Verdict::Pass
        );
        let o = run("kind = \"report\"\nfield = \"overrunz\"\nequals = 0");
        assert_eq!(o.verdict, Verdict::Error);
        assert!(o.summary.contains("overruns"), "{}", o.summary);
    }

    #[test]
    fn plateaus_relative_error() {
        let o = run(
            "kind = \"plateau\"\nsignal = \"x.f_est\"\nmax = 0.05\nsettle_s = 0.1\nmin_len_s = 0.5",
        );
        assert_eq!(o.verdict, Verdict::Pass, "{o:?}");
        assert!(o.summary.contains("1 plateau"), "{}", o.summary);
        let o = run(
            "kind = \"plateau\"\nsignal = \"x.f_est\"\nmax = 0.02\nsettle_s = 0.1\nmin_len_s = 0.5",
        );
        assert_eq!(o.verdict, Verdict::Fail, "{o:?}");
        assert!(o.violation.unwrap().value.starts_with("0.03"));
    }

    #[test]
    fn an_unknown_signal_is_an_error_naming_the_known_ones() {
        let o = run("kind = \"bound\"\nsignal = \"x.thetaa\"\nmax = 1");
        assert_eq!(o.verdict, Verdict::Error);
        assert!(
            o.summary.contains("unknown signal `x.thetaa`") && o.summary.contains("x.theta_ref"),
            "{}",
            o.summary
        );
    }

    #[test]
    fn waits_become_events_or_timeouts() {
        let text = "[[test]]\nname = \"t\"\nduration_s = 2.0\n[[test.step]]\nname = \"w\"\nwait = \"truth.x.weight_n > 5\"\ntimeout_s = 1.5\n[[test.step]]\nwait = \"x.theta > 5\"\ntimeout_s = 0.2\n";
        let p = parse_suite("t.toml", text).unwrap();
        let ev = wait_events(&p.suite.test[0], &data()).unwrap();
        assert_eq!(ev[0].name, "step 1");
        assert!((ev[0].t_s - 1.0).abs() < 1e-9);
        assert_eq!(ev[1].name, "step w");
        assert_eq!(ev[2].name, "timeout 2");
        let mut d = data();
        d.events.extend(ev);
        let r = judge("t.toml", &p.suite.test[0], &d, None, vec![]);
        assert_eq!(r.verdict, Verdict::Fail);
        assert_eq!(r.first_violation.unwrap().0, "timeout 2");
    }
}
