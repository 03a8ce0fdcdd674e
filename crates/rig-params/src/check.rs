//! A consistency check every `ParamSet` implementation should pass (used by the processes'
//! tests).

use crate::{with_defaults, ParamSet, ParamValue};

/// Checks that `defaults` equals the schema's defaults, that every schema entry has a getter
/// and round-trips through `set`, and that an unknown name is refused. Returns what is wrong.
pub fn check_schema_consistency<P: ParamSet + PartialEq + std::fmt::Debug>(
    defaults: P,
) -> Result<(), String> {
    let from_schema = with_defaults(defaults.clone()).map_err(|e| e.to_string())?;
    if from_schema != defaults {
        return Err(format!(
            "schema defaults differ from the code defaults:\n{from_schema:?}\nvs\n{defaults:?}"
        ));
    }
    let mut p = defaults;
    for s in P::schema() {
        let v = p
            .get(s.name)
            .ok_or_else(|| format!("no getter for {}", s.name))?;
        p.set(s.name, &v)
            .map_err(|e| format!("{}: set of its own value refused: {e}", s.name))?;
        if p.get(s.name).as_ref() != Some(&v) {
            return Err(format!("{} does not round-trip", s.name));
        }
    }
    let unknown = "no-such-parameter";
    if p.get(unknown).is_some() || p.set(unknown, &ParamValue::F64(1.0)).is_ok() {
        return Err("an unknown name is accepted".into());
    }
    Ok(())
}
