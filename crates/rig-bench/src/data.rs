//! What a run leaves to assess, loaded: target-rt's capture joined with the plant's truth
//! (per SYNC), the truth on its own (every row, also those the plant wrote on its own clock
//! after the master went silent), the run report and the timeline's events.

/// A numeric table by column, with its time column.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Table {
    /// Column names.
    pub names: Vec<String>,
    /// Columns, each `rows` long.
    pub cols: Vec<Vec<f64>>,
    /// The time of each row (s).
    pub time: Vec<f64>,
}

/// A CSV that is not a numeric table.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DataError {
    /// No header line.
    #[error("{what}: empty")]
    Empty {
        /// Which file.
        what: String,
    },
    /// A row with another number of cells than the header.
    #[error("{what}:{line}: {got} values for {want} columns")]
    Width {
        /// Which file.
        what: String,
        /// 1-based line.
        line: usize,
        /// Cells found.
        got: usize,
        /// Columns.
        want: usize,
    },
    /// The time column is missing.
    #[error("{what}: no column {column}")]
    NoColumn {
        /// Which file.
        what: String,
        /// The column.
        column: String,
    },
}

impl Table {
    /// Parses a numeric CSV; `time` names the time column, `prefix` goes before every name.
    /// A last line cut short (a process killed while writing) is dropped; a cell that is not
    /// a number reads as NaN.
    pub fn from_csv(what: &str, text: &str, time: &str, prefix: &str) -> Result<Table, DataError> {
        let mut lines = text.lines();
        let header: Vec<String> = lines
            .next()
            .ok_or_else(|| DataError::Empty {
                what: what.to_string(),
            })?
            .split(',')
            .map(|s| format!("{prefix}{}", s.trim()))
            .collect();
        let mut cols = vec![Vec::new(); header.len()];
        let all: Vec<&str> = lines.filter(|l| !l.trim().is_empty()).collect();
        let complete = text.ends_with('\n');
        for (n, line) in all.iter().enumerate() {
            let cells: Vec<&str> = line.split(',').collect();
            if cells.len() != header.len() {
                if n + 1 == all.len() && !complete {
                    break;
                }
                return Err(DataError::Width {
                    what: what.to_string(),
                    line: n + 2,
                    got: cells.len(),
                    want: header.len(),
                });
            }
            for (c, v) in cols.iter_mut().zip(cells) {
                c.push(v.trim().parse().unwrap_or(f64::NAN));
            }
        }
        let tname = format!("{prefix}{time}");
        let ti = header
            .iter()
            .position(|h| *h == tname)
            .ok_or_else(|| DataError::NoColumn {
                what: what.to_string(),
                column: tname.clone(),
            })?;
        Ok(Table {
            time: cols[ti].clone(),
            names: header,
            cols,
        })
    }

    /// Rows.
    pub fn rows(&self) -> usize {
        self.time.len()
    }

    /// A column by name.
    pub fn col(&self, name: &str) -> Option<&[f64]> {
        self.names
            .iter()
            .position(|n| n == name)
            .map(|i| self.cols[i].as_slice())
    }

    /// The rows where `keep` holds.
    pub fn filter(&self, keep: impl Fn(usize) -> bool) -> Table {
        let idx: Vec<usize> = (0..self.rows()).filter(|&i| keep(i)).collect();
        Table {
            names: self.names.clone(),
            cols: self
                .cols
                .iter()
                .map(|c| idx.iter().map(|&i| c[i]).collect())
                .collect(),
            time: idx.iter().map(|&i| self.time[i]).collect(),
        }
    }

    /// This table with `other`'s columns joined where `other_key` = `key` + `offset`
    /// (`other`'s first row per key); rows without a match get NaN.
    pub fn join(&self, key: &str, other: &Table, other_key: &str, offset: f64) -> Table {
        let mut out = self.clone();
        let (Some(k), Some(ok)) = (self.col(key), other.col(other_key)) else {
            return out;
        };
        let mut at = std::collections::HashMap::new();
        for (i, v) in ok.iter().enumerate() {
            at.entry(v.to_bits()).or_insert(i);
        }
        let rows: Vec<Option<usize>> = k
            .iter()
            .map(|v| at.get(&(v + offset).to_bits()).copied())
            .collect();
        for (name, col) in other.names.iter().zip(&other.cols) {
            out.names.push(name.clone());
            out.cols.push(
                rows.iter()
                    .map(|r| r.map_or(f64::NAN, |i| col[i]))
                    .collect(),
            );
        }
        out
    }
}

/// An event of the timeline (a step taking effect, the run's start and stop).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Event {
    /// `start`, `stop`, `fault N`, `step NAME`, `step N` (1-based, every step).
    pub name: String,
    /// Its time (s of cycle time).
    pub t_s: f64,
    /// What happened.
    pub detail: String,
}

/// Everything a test's assessments read.
#[derive(Debug, Clone, Default)]
pub struct RunData {
    /// target-rt's capture (`cycle`, `t_s`, `x.theta`, ...) with the truth joined per SYNC
    /// (`truth.x.theta`, ...).
    pub joined: Table,
    /// The truth alone, every row (`truth.t_s`, `truth.x.statusword`, ...).
    pub truth: Table,
    /// `{"report": <target-rt's run report or null>, "process": {...}}`.
    pub report: serde_json::Value,
    /// The timeline's events.
    pub events: Vec<Event>,
}

impl RunData {
    /// Builds the data from the two CSV texts (either may be empty: a process that left none).
    /// target-rt's cycle `c` sends SYNC `c + 1`: the truth's row of SYNC `s` joins capture
    /// cycle `s - 1`, and the truth's time is shifted by one `period_s` onto the capture's.
    pub fn load(
        period_s: f64,
        capture_csv: &str,
        truth_csv: &str,
        report: serde_json::Value,
        events: Vec<Event>,
    ) -> Result<RunData, DataError> {
        let capture = if capture_csv.trim().is_empty() {
            Table::default()
        } else {
            Table::from_csv("capture.csv", capture_csv, "t_s", "")?
        };
        let truth = if truth_csv.trim().is_empty() {
            Table::default()
        } else {
            let mut t = Table::from_csv("truth.csv", truth_csv, "t_s", "truth.")?;
            t.time.iter_mut().for_each(|x| *x -= period_s);
            t
        };
        let at_sync = match truth.col("truth.sync_event") {
            Some(ev) => {
                let ev = ev.to_vec();
                truth.filter(|i| ev[i] == 1.0)
            }
            None => truth.clone(),
        };
        let joined = capture.join("cycle", &at_sync, "truth.sync", 1.0);
        Ok(RunData {
            joined,
            truth,
            report,
            events,
        })
    }

    /// Every signal name an expression can use.
    pub fn signal_names(&self) -> Vec<&str> {
        let mut v: Vec<&str> = self.joined.names.iter().map(String::as_str).collect();
        for n in &self.truth.names {
            if !v.contains(&n.as_str()) {
                v.push(n);
            }
        }
        v
    }

    /// The time of an event by name.
    pub fn event(&self, name: &str) -> Option<&Event> {
        self.events.iter().find(|e| e.name == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capture_and_truth_join_on_sync() {
        let cap = "cycle,t_s,sync,x.theta\n0,0,1,1\n1,0.001,2,2\n2,0.002,3,3\n";
        let truth = "sync,t_s,sync_event,x.theta\n1,0.001,1,10\n2,0.002,1,20\n2,0.0025,0,21\n";
        let d = RunData::load(0.001, cap, truth, serde_json::Value::Null, vec![]).unwrap();
        assert_eq!(d.joined.col("truth.x.theta").unwrap()[..2], [10.0, 20.0]);
        assert!(d.joined.col("truth.x.theta").unwrap()[2].is_nan());
        assert_eq!(d.truth.rows(), 3);
        let t: Vec<f64> = d
            .truth
            .time
            .iter()
            .map(|x| (x * 1e4).round() / 1e4)
            .collect();
        assert_eq!(t, vec![0.0, 0.001, 0.0015]);
    }

    #[test]
    fn a_cut_last_line_is_dropped_and_a_bad_row_refused() {
        let t = Table::from_csv("c", "t_s,a\n0,1\n0.1,2\n0.2", "t_s", "").unwrap();
        assert_eq!(t.rows(), 2);
        let e = Table::from_csv("c", "t_s,a\n0,1\n0.1\n0.2,3\n", "t_s", "").unwrap_err();
        assert!(matches!(e, DataError::Width { line: 3, .. }), "{e}");
        assert!(Table::from_csv("c", "", "t_s", "").is_err());
        assert!(Table::from_csv("c", "a,b\n1,2\n", "t_s", "").is_err());
    }
}
