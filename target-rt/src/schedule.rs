//! `--param-schedule FILE`: online parameter changes at exact cycles, for lockstep runs that
//! must be deterministic (a PATCH takes effect when it arrives; this at the cycle named).
//!
//! The file (JSON): `{"entries": [{"cycle": 2000, "set": {"kp_pos": 100}}, ...]}`, or
//! `"t_s": 2.0` instead of `cycle` (the cycle round(t_s / period)). Every entry is validated
//! against the schema as a running edit when the run starts, and its whole snapshot is built
//! then; the cycle swaps snapshots in at its boundary without allocating. A scheduled change
//! bypasses the HTTP parameter channel: `GET /params` and the capture's `params_version` do
//! not show it, and a later PATCH starts from the channel's values.

use serde::Deserialize;

use crate::app::AppParams;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    entries: Vec<FileEntry>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileEntry {
    cycle: Option<u64>,
    t_s: Option<f64>,
    set: serde_json::Map<String, serde_json::Value>,
}

/// A schedule that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ScheduleError {
    /// Not JSON of the schedule's shape.
    #[error("parameter schedule: {0}")]
    Parse(#[from] serde_json::Error),
    /// An entry without a time, or with both forms.
    #[error("parameter schedule entry {index}: give exactly one of `cycle` and `t_s` (>= 0)")]
    When {
        /// 0-based entry.
        index: usize,
    },
    /// A refused value or name.
    #[error("parameter schedule entry {index}: {message}")]
    Invalid {
        /// 0-based entry.
        index: usize,
        /// Every refused parameter.
        message: String,
    },
}

/// The schedule: snapshots by cycle, in cycle order.
#[derive(Debug, Default)]
pub struct ParamSchedule {
    entries: Vec<(u64, AppParams)>,
    next: usize,
}

impl ParamSchedule {
    /// Parses and validates a schedule against the parameters at the start. Not RT-safe.
    pub fn parse(text: &str, start: &AppParams) -> Result<Self, ScheduleError> {
        let f: File = serde_json::from_str(text)?;
        let mut when: Vec<(u64, usize)> = Vec::with_capacity(f.entries.len());
        for (i, e) in f.entries.iter().enumerate() {
            let c = match (e.cycle, e.t_s) {
                (Some(c), None) => c,
                (None, Some(t)) if t.is_finite() && t >= 0.0 => (t / start.period_s).round() as u64,
                _ => return Err(ScheduleError::When { index: i }),
            };
            when.push((c, i));
        }
        // Stable: entries at the same cycle apply in file order.
        when.sort_by_key(|w| w.0);
        let mut current = start.clone();
        let mut entries = Vec::with_capacity(when.len());
        for (cycle, i) in when {
            current = rig_params::apply_batch(&current, &f.entries[i].set, true).map_err(|e| {
                ScheduleError::Invalid {
                    index: i,
                    message: e
                        .errors
                        .iter()
                        .map(ToString::to_string)
                        .collect::<Vec<_>>()
                        .join("; "),
                }
            })?;
            entries.push((cycle, current.clone()));
        }
        Ok(ParamSchedule { entries, next: 0 })
    }

    /// Entries.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// True without entries.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// At a cycle boundary: the snapshot in force from `cycle` on if one became due (the
    /// last of several due at once). RT-safe: no allocation.
    pub fn due(&mut self, cycle: u64) -> Option<&AppParams> {
        let mut hit = None;
        while let Some((c, _)) = self.entries.get(self.next) {
            if *c > cycle {
                break;
            }
            hit = Some(self.next);
            self.next += 1;
        }
        hit.map(|i| &self.entries[i].1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn snapshots_accumulate_in_cycle_order() {
        let start = AppParams::default();
        let text = r#"{"entries": [
            {"t_s": 3.0, "set": {"kv": 5}},
            {"cycle": 1000, "set": {"kp_pos": 10}}
        ]}"#;
        let mut s = ParamSchedule::parse(text, &start).unwrap();
        assert_eq!(s.len(), 2);
        assert!(s.due(999).is_none());
        let p = s.due(1000).unwrap();
        assert_eq!(p.gains.kp_pos, 10.0);
        assert!(s.due(1001).is_none());
        let p = s.due(5000).unwrap();
        assert_eq!((p.gains.kp_pos, p.gains.kv), (10.0, 5.0));
        assert!(s.due(6000).is_none());
    }

    #[test]
    fn bad_entries_are_refused_naming_the_entry() {
        let start = AppParams::default();
        let e = ParamSchedule::parse(
            r#"{"entries": [{"cycle": 1, "set": {"kp_poz": 1}}]}"#,
            &start,
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("entry 0") && e.to_string().contains("kp_poz"),
            "{e}"
        );
        assert!(ParamSchedule::parse(r#"{"entries": [{"set": {}}]}"#, &start).is_err());
        assert!(ParamSchedule::parse("[", &start).is_err());
    }
}
