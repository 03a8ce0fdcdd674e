//! A run's MCAP (`capture.mcap`) beside its CSV records: target-rt's capture and the plant's
//! truth as channels of one file, written from the CSVs after the run (rig-record's
//! `run_mcap`; deterministic, no wall clock). See docs/recording.md.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use rig_record::run_mcap::{self, CsvSource, RunEvent, PLANT_TRUTH_UNITS};

/// The file name, beside capture.csv and truth.csv.
pub const RUN_MCAP: &str = "capture.mcap";

/// Writes `dir/capture.mcap` from the CSV texts; returns its path. The file is written whole
/// to a temporary name and renamed, so that no half file is left under the record's name.
pub fn write(
    dir: &Path,
    capture_csv: &str,
    truth_csv: &str,
    events: &[RunEvent],
    metadata: BTreeMap<String, String>,
) -> Result<PathBuf> {
    let target_units: Vec<(&str, &str)> = crate::app::HTTP_AXIS_SIGNALS
        .iter()
        .map(|(n, u, _)| (*n, *u))
        .collect();
    let sources = [
        CsvSource {
            name: "target",
            csv: capture_csv,
            units: &target_units,
        },
        CsvSource {
            name: "plant",
            csv: truth_csv,
            units: &PLANT_TRUTH_UNITS,
        },
    ];
    let path = dir.join(RUN_MCAP);
    let tmp = dir.join(format!("{RUN_MCAP}.part"));
    let file =
        std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let written =
        run_mcap::write_run_mcap(std::io::BufWriter::new(file), &sources, events, metadata);
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e).with_context(|| format!("writing {}", path.display()));
    }
    std::fs::rename(&tmp, &path).with_context(|| format!("renaming to {}", path.display()))?;
    Ok(path)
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

    #[test]
    fn a_run_mcap_is_written_whole_or_not_at_all() {
        let d = scratch("ok");
        let cap = "cycle,t_s,x.theta\n0,0,0.5\n1,0.001,0.25\n";
        let truth = "t_s,x.theta\n0,0.5\n";
        let p = write(&d, cap, truth, &[], BTreeMap::new()).unwrap();
        assert_eq!(p, d.join(RUN_MCAP));
        // A finished MCAP: magic at both ends (the content is rig-record's run_mcap tests').
        let bytes = std::fs::read(&p).unwrap();
        let magic = b"\x89MCAP0\r\n";
        assert!(bytes.starts_with(magic) && bytes.ends_with(magic));
        assert!(!d.join(format!("{RUN_MCAP}.part")).exists());
        // A malformed capture: an error, and no file under the record's name.
        let d = scratch("bad");
        let e = write(&d, "cycle,t_s\n0,0\n1\n", truth, &[], BTreeMap::new()).unwrap_err();
        assert!(format!("{e:#}").contains("target CSV line 3"), "{e:#}");
        assert!(!d.join(RUN_MCAP).exists() && !d.join(format!("{RUN_MCAP}.part")).exists());
    }
}
