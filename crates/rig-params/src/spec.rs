//! Parameter specs, values and single-value validation.

use serde::de::{self, Deserializer, Visitor};
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::fmt;

/// The type of one parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamType {
    /// A finite 64-bit float (JSON number).
    F64,
    /// A 64-bit signed integer (JSON number without fraction).
    I64,
    /// A boolean (JSON `true`/`false`).
    Bool,
    /// One of a fixed set of names (JSON string).
    Enum(&'static [&'static str]),
}

impl ParamType {
    /// Short name used in docs and error messages (`f64`, `i64`, `bool`, `enum`).
    pub fn name(&self) -> &'static str {
        match self {
            ParamType::F64 => "f64",
            ParamType::I64 => "i64",
            ParamType::Bool => "bool",
            ParamType::Enum(_) => "enum",
        }
    }
}

/// A parameter value. Serializes as a plain JSON value (number, bool or string).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum ParamValue {
    /// A float value.
    F64(f64),
    /// An integer value.
    I64(i64),
    /// A boolean value.
    Bool(bool),
    /// An enum member, by name (`Cow` so a static schema can hold `Cow::Borrowed("name")`).
    Enum(Cow<'static, str>),
}

impl ParamValue {
    /// The value as a `serde_json::Value`.
    pub fn to_json(&self) -> serde_json::Value {
        match self {
            // A non-finite float cannot be represented in JSON; validated values never are.
            ParamValue::F64(x) => serde_json::Number::from_f64(*x)
                .map(serde_json::Value::Number)
                .unwrap_or(serde_json::Value::Null),
            ParamValue::I64(i) => serde_json::Value::from(*i),
            ParamValue::Bool(b) => serde_json::Value::Bool(*b),
            ParamValue::Enum(s) => serde_json::Value::String(s.to_string()),
        }
    }

    /// The float inside, if this is `F64` (an `I64` is widened).
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            ParamValue::F64(x) => Some(*x),
            ParamValue::I64(i) => Some(*i as f64),
            _ => None,
        }
    }

    /// The integer inside, if this is `I64`.
    pub fn as_i64(&self) -> Option<i64> {
        match self {
            ParamValue::I64(i) => Some(*i),
            _ => None,
        }
    }

    /// The bool inside, if this is `Bool`.
    pub fn as_bool(&self) -> Option<bool> {
        match self {
            ParamValue::Bool(b) => Some(*b),
            _ => None,
        }
    }

    /// The enum member name inside, if this is `Enum`.
    pub fn as_enum(&self) -> Option<&str> {
        match self {
            ParamValue::Enum(s) => Some(s),
            _ => None,
        }
    }
}

impl fmt::Display for ParamValue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParamValue::F64(x) => write!(f, "{x}"),
            ParamValue::I64(i) => write!(f, "{i}"),
            ParamValue::Bool(b) => write!(f, "{b}"),
            ParamValue::Enum(s) => write!(f, "{s}"),
        }
    }
}

// Hand-written so that JSON integers become I64, other numbers F64, strings Enum.
impl<'de> Deserialize<'de> for ParamValue {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = ParamValue;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number, a bool or a string")
            }
            fn visit_bool<E: de::Error>(self, v: bool) -> Result<ParamValue, E> {
                Ok(ParamValue::Bool(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<ParamValue, E> {
                Ok(ParamValue::I64(v))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<ParamValue, E> {
                i64::try_from(v)
                    .map(ParamValue::I64)
                    .map_err(|_| E::custom("integer does not fit in i64"))
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<ParamValue, E> {
                Ok(ParamValue::F64(v))
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<ParamValue, E> {
                Ok(ParamValue::Enum(Cow::Owned(v.to_owned())))
            }
        }
        d.deserialize_any(V)
    }
}

/// The static description of one parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamSpec {
    /// Unique name, used as the JSON key (e.g. `kp_position`).
    pub name: &'static str,
    /// The value type.
    pub ty: ParamType,
    /// Physical unit (`""` if dimensionless).
    pub unit: &'static str,
    /// Inclusive lower bound for numeric types.
    pub min: Option<f64>,
    /// Inclusive upper bound for numeric types.
    pub max: Option<f64>,
    /// The default value.
    pub default: ParamValue,
    /// One-line human description.
    pub description: &'static str,
    /// Whether the parameter may change while the cycle runs.
    pub writable_while_running: bool,
}

/// Why one parameter value or write was rejected. Each message names the parameter and what was wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ParamError {
    /// No parameter has this name.
    #[error("unknown parameter `{name}`")]
    UnknownName {
        /// The name given.
        name: String,
    },
    /// The JSON value has the wrong type.
    #[error("parameter `{name}` expects {expected}, got {got}")]
    WrongType {
        /// Parameter name.
        name: String,
        /// Expected type, in words.
        expected: &'static str,
        /// The given value's JSON type, in words.
        got: String,
    },
    /// A numeric value is NaN or infinite (or too large to be a number).
    #[error("parameter `{name}` must be a finite number")]
    NotFinite {
        /// Parameter name.
        name: String,
    },
    /// A numeric value lies outside `[min, max]`.
    #[error("parameter `{name}` = {value} is out of range [{}, {}]", fmt_bound(*.min, "-inf"), fmt_bound(*.max, "+inf"))]
    OutOfRange {
        /// Parameter name.
        name: String,
        /// The given value.
        value: f64,
        /// Lower bound, if any.
        min: Option<f64>,
        /// Upper bound, if any.
        max: Option<f64>,
    },
    /// A string is not one of the enum's members.
    #[error("parameter `{name}` = \"{value}\" is not one of {allowed:?}")]
    NotInEnum {
        /// Parameter name.
        name: String,
        /// The given string.
        value: String,
        /// The allowed members.
        allowed: &'static [&'static str],
    },
    /// The parameter may not change while the cycle runs.
    #[error("parameter `{name}` is read-only while the cycle is running")]
    ReadOnlyWhileRunning {
        /// Parameter name.
        name: String,
    },
    /// The `ParamSet` implementation refused the value (e.g. a cross-parameter rule).
    #[error("parameter `{name}`: {reason}")]
    Rejected {
        /// Parameter name.
        name: String,
        /// Why.
        reason: String,
    },
}

impl ParamError {
    /// The parameter name the error is about.
    pub fn name(&self) -> &str {
        match self {
            ParamError::UnknownName { name }
            | ParamError::WrongType { name, .. }
            | ParamError::NotFinite { name }
            | ParamError::OutOfRange { name, .. }
            | ParamError::NotInEnum { name, .. }
            | ParamError::ReadOnlyWhileRunning { name }
            | ParamError::Rejected { name, .. } => name,
        }
    }

    /// A stable machine-readable kind (`unknown_name`, `wrong_type`, ...).
    pub fn kind(&self) -> &'static str {
        match self {
            ParamError::UnknownName { .. } => "unknown_name",
            ParamError::WrongType { .. } => "wrong_type",
            ParamError::NotFinite { .. } => "not_finite",
            ParamError::OutOfRange { .. } => "out_of_range",
            ParamError::NotInEnum { .. } => "not_in_enum",
            ParamError::ReadOnlyWhileRunning { .. } => "read_only_while_running",
            ParamError::Rejected { .. } => "rejected",
        }
    }
}

fn fmt_bound(b: Option<f64>, none: &str) -> String {
    b.map_or_else(|| none.to_owned(), |x| x.to_string())
}

fn json_type_name(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Null => "null".into(),
        serde_json::Value::Bool(b) => format!("bool {b}"),
        serde_json::Value::Number(n) => format!("number {n}"),
        serde_json::Value::String(s) => format!("string {s:?}"),
        serde_json::Value::Array(_) => "an array".into(),
        serde_json::Value::Object(_) => "an object".into(),
    }
}

fn check_range(spec: &ParamSpec, x: f64) -> Result<(), ParamError> {
    let below = spec.min.is_some_and(|m| x < m);
    let above = spec.max.is_some_and(|m| x > m);
    if below || above {
        return Err(ParamError::OutOfRange {
            name: spec.name.to_owned(),
            value: x,
            min: spec.min,
            max: spec.max,
        });
    }
    Ok(())
}

/// Validates one JSON value against `spec`: type, finiteness, range and enum membership.
///
/// An `F64` parameter accepts any JSON number (integers are widened); an `I64` parameter accepts
/// only integers (`5.0` is rejected, so a typo cannot silently truncate). Not RT-safe (allocates
/// on error and for enum values); call it on the async side.
pub fn validate(spec: &ParamSpec, v: &serde_json::Value) -> Result<ParamValue, ParamError> {
    let wrong = |expected: &'static str| ParamError::WrongType {
        name: spec.name.to_owned(),
        expected,
        got: json_type_name(v),
    };
    match spec.ty {
        ParamType::F64 => {
            let serde_json::Value::Number(n) = v else {
                return Err(wrong("a number (f64)"));
            };
            let x = n.as_f64().ok_or_else(|| ParamError::NotFinite {
                name: spec.name.to_owned(),
            })?;
            if !x.is_finite() {
                return Err(ParamError::NotFinite {
                    name: spec.name.to_owned(),
                });
            }
            check_range(spec, x)?;
            Ok(ParamValue::F64(x))
        }
        ParamType::I64 => {
            let serde_json::Value::Number(n) = v else {
                return Err(wrong("an integer (i64)"));
            };
            let i = n.as_i64().ok_or_else(|| wrong("an integer (i64)"))?;
            check_range(spec, i as f64)?;
            Ok(ParamValue::I64(i))
        }
        ParamType::Bool => match v {
            serde_json::Value::Bool(b) => Ok(ParamValue::Bool(*b)),
            _ => Err(wrong("a bool")),
        },
        ParamType::Enum(allowed) => {
            let serde_json::Value::String(s) = v else {
                return Err(wrong("a string (enum)"));
            };
            // Borrow the schema's own 'static member name: no allocation.
            if let Some(m) = allowed.iter().find(|m| **m == s.as_str()) {
                Ok(ParamValue::Enum(Cow::Borrowed(m)))
            } else {
                Err(ParamError::NotInEnum {
                    name: spec.name.to_owned(),
                    value: s.clone(),
                    allowed,
                })
            }
        }
    }
}

/// A process's parameter set: one plain struct with a static schema.
///
/// `get`/`set` translate between field values and [`ParamValue`]s; they run on the async side
/// only. The cycle thread reads the struct's fields directly. Implement it with
/// [`param_set!`](crate::param_set): one entry per parameter gives the schema, `get` and `set`.
pub trait ParamSet: Clone + Send + Sync + 'static {
    /// The schema: one entry per parameter, in display order.
    fn schema() -> &'static [ParamSpec];
    /// The current value of `name`, or `None` if there is no such parameter.
    fn get(&self, name: &str) -> Option<ParamValue>;
    /// Sets `name` to an already validated value. Returns an error for an unknown name, a value
    /// of the wrong variant, or a rule the schema cannot express (use [`ParamError::Rejected`]).
    fn set(&mut self, name: &str, v: &ParamValue) -> Result<(), ParamError>;
}

/// Looks up the spec of `name` in `P`'s schema.
pub fn spec_of<P: ParamSet>(name: &str) -> Option<&'static ParamSpec> {
    P::schema().iter().find(|s| s.name == name)
}

/// Builds a `P` from `base` with every parameter set to its schema default.
///
/// Fails if a default does not validate or `set` refuses it (a schema bug worth a test).
pub fn with_defaults<P: ParamSet>(base: P) -> Result<P, ParamError> {
    let mut p = base;
    for spec in P::schema() {
        let v = validate(spec, &spec.default.to_json())?;
        p.set(spec.name, &v)?;
    }
    Ok(p)
}
