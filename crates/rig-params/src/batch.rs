//! Whole-batch validation: every entry is checked, all problems are reported, nothing changes
//! unless everything is valid.

use crate::spec::{spec_of, validate, ParamError, ParamSet};
use std::fmt;

/// Every problem found in a batch (at least one).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct BatchError {
    /// One error per bad entry, in batch order.
    pub errors: Vec<ParamError>,
}

impl fmt::Display for BatchError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} invalid parameter(s): ", self.errors.len())?;
        for (i, e) in self.errors.iter().enumerate() {
            if i > 0 {
                f.write_str("; ")?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

impl BatchError {
    /// True if every error is [`ParamError::ReadOnlyWhileRunning`] (the batch was otherwise valid).
    pub fn only_read_only(&self) -> bool {
        self.errors
            .iter()
            .all(|e| matches!(e, ParamError::ReadOnlyWhileRunning { .. }))
    }
}

/// Validates the whole `batch` against `P`'s schema and returns a new `P` with it applied.
///
/// Checks each entry for: unknown name, wrong type, non-finite number, out of range, enum
/// membership, and (if `running`) whether it may change while the cycle runs. A read-only entry
/// whose value equals the current one is accepted, so clients can send back a full object.
/// Every bad entry is reported; on error `current` is untouched and nothing is returned.
/// Not RT-safe (clones and allocates); async side only.
pub fn apply_batch<P: ParamSet>(
    current: &P,
    batch: &serde_json::Map<String, serde_json::Value>,
    running: bool,
) -> Result<P, BatchError> {
    let mut next = current.clone();
    let mut errors = Vec::new();
    for (name, raw) in batch {
        let Some(spec) = spec_of::<P>(name) else {
            errors.push(ParamError::UnknownName { name: name.clone() });
            continue;
        };
        let v = match validate(spec, raw) {
            Ok(v) => v,
            Err(e) => {
                errors.push(e);
                continue;
            }
        };
        if running && !spec.writable_while_running && current.get(name).as_ref() != Some(&v) {
            errors.push(ParamError::ReadOnlyWhileRunning { name: name.clone() });
            continue;
        }
        if let Err(e) = next.set(name, &v) {
            errors.push(e);
        }
    }
    if errors.is_empty() {
        Ok(next)
    } else {
        Err(BatchError { errors })
    }
}

/// Names whose values differ between `a` and `b`, in schema order.
pub fn changed_names<P: ParamSet>(a: &P, b: &P) -> Vec<&'static str> {
    P::schema()
        .iter()
        .filter(|s| a.get(s.name) != b.get(s.name))
        .map(|s| s.name)
        .collect()
}
