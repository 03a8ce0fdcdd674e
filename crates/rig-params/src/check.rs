//! A consistency check every `ParamSet` implementation should pass (used by the processes'
//! tests).

use crate::{with_defaults, ParamError, ParamSet, ParamValue};

/// What [`check_schema_consistency`] found wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SchemaError {
    /// A schema default does not validate, or `set` refuses it.
    #[error("a schema default does not apply: {0}")]
    Default(#[source] ParamError),
    /// The schema defaults and the code defaults differ (both `Debug`-formatted).
    #[error("schema defaults differ from the code defaults:\n{from_schema}\nvs\n{code}")]
    DefaultsDiffer {
        /// The code defaults with every schema default applied.
        from_schema: String,
        /// The code defaults.
        code: String,
    },
    /// Two schema entries have the same name.
    #[error("parameter `{name}` is declared twice")]
    DuplicateName {
        /// Parameter name.
        name: &'static str,
    },
    /// `get` knows no value for a schema entry.
    #[error("no getter for {name}")]
    NoGetter {
        /// Parameter name.
        name: &'static str,
    },
    /// `set` refused the parameter's own current value.
    #[error("{name}: set of its own value refused: {source}")]
    OwnValueRefused {
        /// Parameter name.
        name: &'static str,
        /// Why `set` refused it.
        #[source]
        source: ParamError,
    },
    /// `get` after `set` of the current value returned something else.
    #[error("{name} does not round-trip")]
    NoRoundTrip {
        /// Parameter name.
        name: &'static str,
    },
    /// `get` or `set` accepted a name that is not in the schema.
    #[error("an unknown name is accepted")]
    UnknownNameAccepted,
}

/// Checks that `defaults` equals the schema's defaults, that names are unique, that every
/// schema entry has a getter and round-trips through `set`, and that an unknown name is
/// refused. Returns the first problem found.
pub fn check_schema_consistency<P: ParamSet + PartialEq + std::fmt::Debug>(
    defaults: P,
) -> Result<(), SchemaError> {
    let schema = P::schema();
    for (i, s) in schema.iter().enumerate() {
        if schema[..i].iter().any(|t| t.name == s.name) {
            return Err(SchemaError::DuplicateName { name: s.name });
        }
    }
    let from_schema = with_defaults(defaults.clone()).map_err(SchemaError::Default)?;
    if from_schema != defaults {
        return Err(SchemaError::DefaultsDiffer {
            from_schema: format!("{from_schema:?}"),
            code: format!("{defaults:?}"),
        });
    }
    let mut p = defaults;
    for s in schema {
        let v = p
            .get(s.name)
            .ok_or(SchemaError::NoGetter { name: s.name })?;
        p.set(s.name, &v)
            .map_err(|source| SchemaError::OwnValueRefused {
                name: s.name,
                source,
            })?;
        if p.get(s.name).as_ref() != Some(&v) {
            return Err(SchemaError::NoRoundTrip { name: s.name });
        }
    }
    let unknown = "no-such-parameter";
    if p.get(unknown).is_some() || p.set(unknown, &ParamValue::F64(1.0)).is_ok() {
        return Err(SchemaError::UnknownNameAccepted);
    }
    Ok(())
}
