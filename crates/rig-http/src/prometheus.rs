//! Prometheus text exposition (format 0.0.4) for `/metrics`: one writer for both processes'
//! metrics and the control plane's own, so every metric gets its `# HELP` and `# TYPE` lines
//! the same way. Not RT-safe (it builds a `String`; the HTTP side calls it).

use std::fmt::{Display, Write as _};

/// A latency summary: quantiles 0.5, 0.99 and 1 (the maximum), the count, and the sum where
/// known (Prometheus' `_sum`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// The median.
    pub p50: f64,
    /// The 99th percentile.
    pub p99: f64,
    /// The maximum (quantile 1).
    pub max: f64,
    /// Sum of the values, if known.
    pub sum: Option<f64>,
    /// Values counted.
    pub count: u64,
}

/// Metrics of one process, each name prefixed `PREFIX_`.
#[derive(Debug, Clone)]
pub struct Metrics {
    prefix: &'static str,
    text: String,
}

impl Metrics {
    /// An empty exposition whose metric names start with `prefix` and `_` (empty: no prefix).
    pub fn new(prefix: &'static str) -> Self {
        Self {
            prefix,
            text: String::new(),
        }
    }

    fn head(&mut self, name: &str, help: &str, kind: &str) -> String {
        let full = if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}_{name}", self.prefix)
        };
        let _ = write!(self.text, "# HELP {full} {help}\n# TYPE {full} {kind}\n");
        full
    }

    /// A counter (monotonic; by convention its name ends in `_total`).
    pub fn counter(&mut self, name: &str, help: &str, value: u64) -> &mut Self {
        let full = self.head(name, help, "counter");
        let _ = writeln!(self.text, "{full} {value}");
        self
    }

    /// A gauge.
    pub fn gauge(&mut self, name: &str, help: &str, value: impl Display) -> &mut Self {
        let full = self.head(name, help, "gauge");
        let _ = writeln!(self.text, "{full} {value}");
        self
    }

    /// A summary with quantiles 0.5, 0.99 and 1.
    pub fn summary(&mut self, name: &str, help: &str, s: Summary) -> &mut Self {
        let full = self.head(name, help, "summary");
        for (q, v) in [("0.5", s.p50), ("0.99", s.p99), ("1", s.max)] {
            let _ = writeln!(self.text, "{full}{{quantile=\"{q}\"}} {v}");
        }
        if let Some(sum) = s.sum {
            let _ = writeln!(self.text, "{full}_sum {sum}");
        }
        let _ = writeln!(self.text, "{full}_count {}", s.count);
        self
    }

    /// The exposition text (every line ends in a newline).
    pub fn into_text(self) -> String {
        self.text
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_help_type_and_samples() {
        let mut m = Metrics::new("target_rt");
        m.counter("cycles_total", "Cycles run.", 7)
            .gauge("phase", "Master phase.", 3)
            .summary(
                "exec_us",
                "Cycle exec_us (microseconds).",
                Summary {
                    p50: 1.5,
                    p99: 20.0,
                    max: 31.25,
                    sum: Some(100.0),
                    count: 4,
                },
            );
        let mut plain = Metrics::new("");
        plain.summary(
            "x",
            "No sum.",
            Summary {
                p50: 0.0,
                p99: 0.0,
                max: 0.0,
                sum: None,
                count: 0,
            },
        );
        assert_eq!(
            m.into_text(),
            "# HELP target_rt_cycles_total Cycles run.\n# TYPE target_rt_cycles_total counter\n\
             target_rt_cycles_total 7\n\
             # HELP target_rt_phase Master phase.\n# TYPE target_rt_phase gauge\ntarget_rt_phase 3\n\
             # HELP target_rt_exec_us Cycle exec_us (microseconds).\n# TYPE target_rt_exec_us summary\n\
             target_rt_exec_us{quantile=\"0.5\"} 1.5\ntarget_rt_exec_us{quantile=\"0.99\"} 20\n\
             target_rt_exec_us{quantile=\"1\"} 31.25\ntarget_rt_exec_us_sum 100\ntarget_rt_exec_us_count 4\n"
        );
        assert_eq!(
            plain.into_text(),
            "# HELP x No sum.\n# TYPE x summary\nx{quantile=\"0.5\"} 0\nx{quantile=\"0.99\"} 0\n\
             x{quantile=\"1\"} 0\nx_count 0\n"
        );
    }
}
