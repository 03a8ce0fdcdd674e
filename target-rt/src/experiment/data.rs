//! Reading and joining the two processes' CSV output for analysis (off the cycle).

use std::collections::HashMap;
use std::path::Path;

use anyhow::{bail, Context, Result};

/// A numeric CSV table by column name.
#[derive(Debug, Clone, Default)]
pub struct Table {
    /// Column names in file order (the header line).
    pub columns: Vec<String>,
    /// Each column's values by name, one per row.
    pub data: HashMap<String, Vec<f64>>,
    /// Data rows read (the header excluded).
    pub rows: usize,
}

impl Table {
    /// Reads a numeric CSV (header line, then numbers).
    pub fn read(path: &Path) -> Result<Table> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let mut lines = text.lines();
        let header: Vec<String> = lines
            .next()
            .with_context(|| format!("{} is empty", path.display()))?
            .split(',')
            .map(str::to_string)
            .collect();
        let mut cols: Vec<Vec<f64>> = vec![Vec::new(); header.len()];
        let mut rows = 0;
        for (n, line) in lines.enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let mut count = 0;
            for (i, v) in line.split(',').enumerate() {
                let x: f64 = v.parse().with_context(|| {
                    format!("{}:{}: {v:?} is not a number", path.display(), n + 2)
                })?;
                if let Some(c) = cols.get_mut(i) {
                    c.push(x);
                }
                count += 1;
            }
            if count != header.len() {
                bail!(
                    "{}:{}: {count} values for {} columns",
                    path.display(),
                    n + 2,
                    header.len()
                );
            }
            rows += 1;
        }
        Ok(Table {
            data: header.iter().cloned().zip(cols).collect(),
            columns: header,
            rows,
        })
    }

    /// The rows the plant wrote at a SYNC (`sync_event` = 1); rows it wrote on its own clock
    /// while the master was silent are dropped. A table without that column is returned whole.
    pub fn sync_rows(self) -> Table {
        let Some(ev) = self.data.get("sync_event") else {
            return self;
        };
        let keep: Vec<usize> = (0..self.rows).filter(|&i| ev[i] == 1.0).collect();
        let data = self
            .data
            .iter()
            .map(|(k, v)| (k.clone(), keep.iter().map(|&i| v[i]).collect()))
            .collect();
        Table {
            columns: self.columns,
            data,
            rows: keep.len(),
        }
    }

    /// A column, or an error naming what is there.
    pub fn col(&self, name: &str) -> Result<&[f64]> {
        self.data
            .get(name)
            .map(Vec::as_slice)
            .with_context(|| format!("no column {name:?} (have {:?})", self.columns))
    }
}

/// The target's capture and the plant's truth, row-aligned (row k = SYNC k of the run),
/// restricted to the run phase. Time `t` starts at the first running cycle.
#[derive(Debug, Clone)]
pub struct Joined {
    /// target-rt's capture CSV.
    pub capture: Table,
    /// plant-emulator's truth CSV, one row per SYNC (rows between SYNCs dropped).
    pub truth: Table,
    /// Row indices (into both tables) of the running cycles.
    pub running: Vec<usize>,
    /// Sample time: the cycle period (s).
    pub dt: f64,
}

impl Joined {
    /// Joins on row order and checks the SYNC counters agree row by row.
    pub fn new(capture: Table, truth: Table, dt: f64) -> Result<Joined> {
        let truth = truth.sync_rows();
        let n = capture.rows.min(truth.rows);
        if n == 0 {
            bail!(
                "no data: capture has {} rows, truth {}",
                capture.rows,
                truth.rows
            );
        }
        let sent = capture.col("sync")?;
        let seen = truth.col("sync_counter")?;
        if let Some(k) = (0..n).find(|&k| sent[k] != seen[k]) {
            bail!(
                "capture and truth are misaligned at row {k}: SYNC counter {} sent, {} received",
                sent[k],
                seen[k]
            );
        }
        let running: Vec<usize> = capture.col("running")?[..n]
            .iter()
            .enumerate()
            .filter(|(_, r)| **r == 1.0)
            .map(|(i, _)| i)
            .collect();
        if running.is_empty() {
            bail!("the drives never ran (no running cycle in the capture)");
        }
        Ok(Joined {
            capture,
            truth,
            running,
            dt,
        })
    }

    /// A capture column over the running rows.
    pub fn cap(&self, name: &str) -> Result<Vec<f64>> {
        let c = self.capture.col(name)?;
        Ok(self.running.iter().map(|&i| c[i]).collect())
    }

    /// A truth column over the running rows.
    pub fn truth(&self, name: &str) -> Result<Vec<f64>> {
        let c = self.truth.col(name)?;
        Ok(self.running.iter().map(|&i| c[i]).collect())
    }

    /// Time since the run began, per running row (s).
    pub fn t(&self) -> Vec<f64> {
        (0..self.running.len())
            .map(|k| k as f64 * self.dt)
            .collect()
    }
}

/// Writes columns as CSV.
pub fn write_csv(path: &Path, names: &[&str], cols: &[&[f64]]) -> Result<()> {
    use std::io::Write;
    let mut w = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
    );
    writeln!(w, "{}", names.join(","))?;
    let n = cols.iter().map(|c| c.len()).min().unwrap_or(0);
    for k in 0..n {
        let mut first = true;
        for c in cols {
            if !first {
                write!(w, ",")?;
            }
            first = false;
            write!(w, "{}", c[k])?;
        }
        writeln!(w)?;
    }
    w.flush()?;
    Ok(())
}
