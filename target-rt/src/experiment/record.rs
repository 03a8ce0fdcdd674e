//! A run's MCAP (`capture.mcap`) beside its CSV records: target-rt's capture and the plant's
//! truth as channels of one file, written after the run from the columns the run's analysis
//! parsed anyway (rig-record's `run_mcap`; no second parse, deterministic, no wall clock).
//! See docs/recording.md.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use rig_record::run_mcap::{self, RunEvent, TableSource, PLANT_TRUTH_UNITS};

/// The file name, beside capture.csv and truth.csv.
pub const RUN_MCAP: &str = "capture.mcap";

/// One process's record as parsed columns, in its CSV's column order.
#[derive(Debug, Clone, Default)]
pub struct Columns<'a> {
    /// The CSV header's names (unprefixed: `t_s`, `x.theta`, ...).
    pub header: Vec<&'a str>,
    /// One column per name, all of the same length.
    pub cols: Vec<&'a [f64]>,
    /// The CSV's cut last line (a killed writer) was left out.
    pub cut_last_line: bool,
}

/// Writes `dir/capture.mcap` from the capture's and the truth's columns; returns its path.
/// The file is written whole to a temporary name and renamed, so that no half file is left
/// under the record's name.
pub fn write(
    dir: &Path,
    capture: Columns<'_>,
    truth: Columns<'_>,
    events: &[RunEvent],
    metadata: BTreeMap<String, String>,
) -> Result<PathBuf> {
    for (name, c) in [("capture", &capture), ("truth", &truth)] {
        if c.header.is_empty() {
            bail!("no {name} record (no header)");
        }
    }
    let target_units: Vec<(&str, &str)> = crate::app::HTTP_AXIS_SIGNALS
        .iter()
        .map(|(n, u, _)| (*n, *u))
        .collect();
    let sources = [
        TableSource {
            name: "target",
            header: capture.header,
            cols: capture.cols,
            units: &target_units,
            cut_last_line: capture.cut_last_line,
        },
        TableSource {
            name: "plant",
            header: truth.header,
            cols: truth.cols,
            units: &PLANT_TRUTH_UNITS,
            cut_last_line: truth.cut_last_line,
        },
    ];
    let path = dir.join(RUN_MCAP);
    let tmp = dir.join(format!("{RUN_MCAP}.part"));
    let file =
        std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let written =
        run_mcap::write_run_mcap_tables(std::io::BufWriter::new(file), &sources, events, metadata);
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e).with_context(|| format!("writing {}", path.display()));
    }
    std::fs::rename(&tmp, &path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(path)
}

/// True when `csv`'s last line lacks its newline and was not read as a row: `rows` data rows
/// read from it (counting lines only, no second parse).
pub fn cut_last_line(csv: &str, rows: usize) -> bool {
    !csv.is_empty()
        && !csv.ends_with('\n')
        && csv.lines().skip(1).filter(|l| !l.trim().is_empty()).count() > rows
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("run-mcap-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn cols<'a>(header: &[&'a str], cols: &[&'a [f64]]) -> Columns<'a> {
        Columns {
            header: header.to_vec(),
            cols: cols.to_vec(),
            cut_last_line: false,
        }
    }

    #[test]
    fn a_run_mcap_is_written_whole_or_not_at_all() {
        let d = scratch("ok");
        let cap = cols(
            &["cycle", "t_s", "x.theta"],
            &[&[0.0, 1.0], &[0.0, 0.001], &[0.5, 0.25]],
        );
        let truth = cols(&["t_s", "x.theta"], &[&[0.0], &[0.5]]);
        let p = write(&d, cap.clone(), truth.clone(), &[], BTreeMap::new()).unwrap();
        assert_eq!(p, d.join(RUN_MCAP));
        // A finished MCAP: magic at both ends (the content is rig-record's run_mcap tests').
        let bytes = std::fs::read(&p).unwrap();
        let magic = b"\x89MCAP0\r\n";
        assert!(bytes.starts_with(magic) && bytes.ends_with(magic));
        assert!(!d.join(format!("{RUN_MCAP}.part")).exists());
        // Columns that do not hold together: an error, and no file under the record's name.
        let d = scratch("bad");
        let bad = cols(&["cycle", "t_s"], &[&[0.0, 1.0], &[0.0]]);
        let e = write(&d, bad, truth.clone(), &[], BTreeMap::new()).unwrap_err();
        assert!(
            format!("{e:#}").contains("target table: column t_s"),
            "{e:#}"
        );
        assert!(!d.join(RUN_MCAP).exists() && !d.join(format!("{RUN_MCAP}.part")).exists());
        // No record at all (a process that left no CSV).
        let e = write(&d, Columns::default(), truth, &[], BTreeMap::new()).unwrap_err();
        assert!(format!("{e:#}").contains("no capture record"), "{e:#}");
    }

    #[test]
    fn a_cut_last_line_is_told_from_lines_alone() {
        assert!(!cut_last_line("t_s,a\n0,1\n", 1));
        assert!(
            !cut_last_line("t_s,a\n0,1\n0.001,2", 2),
            "unterminated but read"
        );
        assert!(cut_last_line("t_s,a\n0,1\n0.0", 1));
        assert!(!cut_last_line("", 0));
    }
}
