//! `target-rt summarize`: the sensorless force estimate against the emulated sensor and the
//! ground truth over every load plateau of a run, for any load spec (the plateaus are found in
//! the truth's `<axis>.weight_n`, not assumed). Off the cycle (reads the two CSV files).

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;

use super::data::{Joined, Table};
use super::metrics::plateaus;

/// Samples a load must hold to count as a plateau, and the settling skipped at its start
/// (cycles, at the capture's rate).
const MIN_PLATEAU: usize = 1000;
const SETTLE: usize = 500;

/// One plateau's means (N).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PlateauSummary {
    /// Axis name (`x`, `y`).
    pub axis: &'static str,
    /// Start of the averaged samples since the run began (s).
    pub t0_s: f64,
    /// End of the averaged samples since the run began (s).
    pub t1_s: f64,
    /// Nominal weight on the rope (kg, from the truth's weight force).
    pub weight_kg: f64,
    /// Mean of the friction- and gravity-compensated estimate (RTOB).
    pub estimate_n: f64,
    /// Mean of the emulated force sensor.
    pub sensor_n: f64,
    /// Mean of the true interaction force.
    pub true_n: f64,
}

/// The plateaus of every axis whose load changes during the run (or carries a weight).
pub fn summarize_files(capture: &Path, truth: &Path, dt: f64) -> Result<Vec<PlateauSummary>> {
    let j = Joined::new(Table::read(capture)?, Table::read(truth)?, dt)?;
    summarize(&j)
}

/// As [`summarize_files`] on joined data.
pub fn summarize(j: &Joined) -> Result<Vec<PlateauSummary>> {
    let t = j.t();
    let mut out = Vec::new();
    for axis in ["x", "y"] {
        let Ok(weight) = j.truth(&format!("{axis}.weight_n")) else {
            continue;
        };
        if weight.iter().all(|w| *w == 0.0) {
            continue;
        }
        let est = j.cap(&format!("{axis}.f_dob_friction"))?;
        let sen = j.cap(&format!("{axis}.f_sensor"))?;
        let tru = j.truth(&format!("{axis}.force_true_n"))?;
        for (a, b) in plateaus(&weight, 0.05, MIN_PLATEAU, SETTLE, usize::MAX) {
            let mean = |v: &[f64]| v[a..b].iter().sum::<f64>() / (b - a) as f64;
            out.push(PlateauSummary {
                axis,
                t0_s: t[a],
                t1_s: t[b - 1],
                weight_kg: mean(&weight) / 9.80665,
                estimate_n: mean(&est),
                sensor_n: mean(&sen),
                true_n: mean(&tru),
            });
        }
    }
    Ok(out)
}

/// The table the demo prints.
pub fn render(rows: &[PlateauSummary]) -> String {
    let mut s = String::from(
        "force means over each load plateau (sensorless estimate vs emulated sensor vs truth):\n  axis  time (s)       weight    estimate (RTOB)   sensor     true force\n",
    );
    if rows.is_empty() {
        s.push_str("  (no axis carried a load long enough for a plateau)\n");
    }
    for r in rows {
        let _ = writeln!(
            s,
            "  {:<4}  {:5.1} - {:5.1}  {:5.2} kg  {:9.2} N        {:7.2} N  {:7.2} N",
            r.axis, r.t0_s, r.t1_s, r.weight_kg, r.estimate_n, r.sensor_n, r.true_n
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn table(cols: &[(&str, Vec<f64>)]) -> Table {
        let rows = cols[0].1.len();
        Table {
            columns: cols.iter().map(|(n, _)| n.to_string()).collect(),
            data: cols
                .iter()
                .map(|(n, v)| (n.to_string(), v.clone()))
                .collect::<HashMap<_, _>>(),
            rows,
        }
    }

    /// A schedule of 0, 1 and 2 kg gives three plateaus, each averaged after the settling
    /// time.
    #[test]
    fn finds_the_plateaus_of_any_load_schedule() {
        let n = 5000;
        let k: Vec<f64> = (0..n).map(|i| i as f64).collect();
        let w: Vec<f64> = (0..n)
            .map(|i| match i {
                0..=1499 => 0.0,
                1500..=3199 => 9.80665,
                _ => 2.0 * 9.80665,
            })
            .collect();
        let f_true: Vec<f64> = w.iter().map(|w| w * 0.9).collect();
        let capture = table(&[
            ("cycle", k.clone()),
            ("sync", (0..n).map(|i| (i % 240 + 1) as f64).collect()),
            ("running", vec![1.0; n]),
            ("x.f_dob_friction", f_true.iter().map(|f| f + 0.5).collect()),
            ("x.f_sensor", f_true.iter().map(|f| f - 0.2).collect()),
        ]);
        let truth = table(&[
            (
                "sync_counter",
                (0..n).map(|i| (i % 240 + 1) as f64).collect(),
            ),
            ("x.weight_n", w),
            ("x.force_true_n", f_true),
            ("y.weight_n", vec![0.0; n]),
        ]);
        let j = Joined::new(capture, truth, 1e-3).unwrap();
        let rows = summarize(&j).unwrap();
        assert_eq!(rows.len(), 3, "{rows:?}");
        assert!((rows[1].weight_kg - 1.0).abs() < 1e-9);
        assert!((rows[2].weight_kg - 2.0).abs() < 1e-9);
        assert!((rows[2].true_n - 2.0 * 9.80665 * 0.9).abs() < 1e-9);
        assert!((rows[2].estimate_n - rows[2].true_n - 0.5).abs() < 1e-9);
        // Settling skipped: the second plateau starts 500 samples after the step.
        assert!((rows[1].t0_s - 2.0).abs() < 1e-9, "{}", rows[1].t0_s);
        assert!(render(&rows).contains("1.00 kg"));
    }
}
