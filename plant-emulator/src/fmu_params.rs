//! A plant FMU's parameters by their own names (`--plant-fmu`): every settable parameter of
//! its modelDescription.xml becomes the online parameter `fmu.<name>` of [`PlantParams`]
//! (the `extend` clause of its schema), with the FMU's unit, range, start and description;
//! tunable ones are writable while running, fixed ones only at start (`--set`).
//!
//! The values travel in [`FmuValues`] (a fixed array inside the snapshot, no allocation) and
//! [`crate::emulator::Emulator::apply_params`] hands them to the plant
//! ([`rig_physics::Plant::set_model_params`]) before the physics advance of the SYNC the
//! snapshot is applied at, so before that SYNC's FMU `doStep`.
//!
//! [`PlantParams`]: crate::params::PlantParams

use std::sync::OnceLock;

use rig_params::{ParamError, ParamExtension, ParamSpec, ParamType, ParamValue};

/// Most FMU parameters the plant's schema holds.
pub const MAX_FMU_PARAMS: usize = 256;

/// One FMU parameter as the schema needs it (built from rig-fmu-host's `FmuParam`).
#[derive(Debug, Clone, PartialEq)]
pub struct PlantFmuParam {
    /// The FMU's variable name.
    pub variable: String,
    /// `F64`, `I64` or `Bool`.
    pub ty: ParamType,
    /// Settable while running.
    pub tunable: bool,
    /// Start value (a bool as 0 / 1).
    pub start: f64,
    /// Lower bound.
    pub min: Option<f64>,
    /// Upper bound.
    pub max: Option<f64>,
    /// Unit.
    pub unit: String,
    /// Description.
    pub description: String,
}

/// Why the FMU's parameters could not be installed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InstallError {
    /// Installed twice, or the schema was read before.
    #[error("the plant FMU's parameters must be installed once, before the schema is read")]
    TooLate,
    /// More than [`MAX_FMU_PARAMS`].
    #[error("{0} FMU parameters, at most {MAX_FMU_PARAMS}")]
    TooMany(usize),
}

static SPECS: OnceLock<&'static [ParamSpec]> = OnceLock::new();

/// Installs the FMU's parameters (names from `names`, one per entry of `params`, e.g.
/// `rig_fmu_host::online_names`). Call it before anything reads [`PlantParams`]' schema.
/// Not RT-safe (leaks the specs: once per process).
///
/// [`PlantParams`]: crate::params::PlantParams
pub fn install(params: &[PlantFmuParam], names: &[String]) -> Result<(), InstallError> {
    if params.len() > MAX_FMU_PARAMS {
        return Err(InstallError::TooMany(params.len()));
    }
    let specs: Vec<ParamSpec> = params.iter().zip(names).map(|(p, n)| spec(p, n)).collect();
    SPECS
        .set(Vec::leak(specs))
        .map_err(|_| InstallError::TooLate)?;
    // The schema must not have been completed without them.
    let schema = <crate::params::PlantParams as rig_params::ParamSet>::schema();
    if params
        .iter()
        .zip(names)
        .any(|(_, n)| !schema.iter().any(|s| s.name == n))
    {
        return Err(InstallError::TooLate);
    }
    Ok(())
}

/// The installed FMU parameters' specs (empty without `--plant-fmu`).
pub fn specs() -> &'static [ParamSpec] {
    SPECS.get().copied().unwrap_or(&[])
}

/// The `extend` completion of the plant's schema: the FMU's parameters after the built-in
/// ones. Runs once; freezes the installation (a later [`install`] fails).
pub fn combine_schema(base: &'static [ParamSpec]) -> &'static [ParamSpec] {
    let fmu = *SPECS.get_or_init(|| &[]);
    if fmu.is_empty() {
        return base;
    }
    let mut v = base.to_vec();
    v.extend(fmu.iter().cloned());
    Vec::leak(v)
}

fn spec(p: &PlantFmuParam, name: &str) -> ParamSpec {
    let ty = p.ty;
    let (mut min, mut max) = (p.min, p.max);
    if ty == ParamType::I64 {
        // What fmi*SetInt* can carry.
        min = Some(min.map_or(f64::from(i32::MIN), |m| m.max(f64::from(i32::MIN))));
        max = Some(max.map_or(f64::from(i32::MAX), |m| m.min(f64::from(i32::MAX))));
    }
    if ty == ParamType::Bool {
        (min, max) = (None, None);
    }
    // A start outside the FMU's own bounds would make the schema refuse its default.
    let start = p.start;
    min = min.map(|m| m.min(start));
    max = max.map(|m| m.max(start));
    let default = match ty {
        ParamType::I64 => ParamValue::I64(start as i64),
        ParamType::Bool => ParamValue::Bool(start != 0.0),
        _ => ParamValue::F64(start),
    };
    let kind = if p.tunable {
        "tunable"
    } else {
        "fixed: set at start with --set"
    };
    let description = if p.description.is_empty() {
        format!("Plant FMU parameter {:?} ({kind})", p.variable)
    } else {
        format!(
            "{} (plant FMU parameter {:?}, {kind})",
            p.description, p.variable
        )
    };
    ParamSpec {
        name: String::leak(name.to_owned()),
        ty,
        unit: String::leak(p.unit.clone()),
        min,
        max,
        default,
        description: String::leak(description),
        writable_while_running: p.tunable,
    }
}

/// The plant FMU's parameters, in [`specs`] order: numbers as `f64`, integers exactly,
/// bools 0 / 1. `Copy`: a snapshot carries it without allocating.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FmuValues {
    values: [f64; MAX_FMU_PARAMS],
}

impl Default for FmuValues {
    /// The FMU's start values.
    fn default() -> Self {
        let mut values = [0.0; MAX_FMU_PARAMS];
        for (v, s) in values.iter_mut().zip(specs()) {
            *v = encode(s.ty, &s.default).unwrap_or(0.0);
        }
        Self { values }
    }
}

fn encode(ty: ParamType, v: &ParamValue) -> Option<f64> {
    match (ty, v) {
        (ParamType::F64, _) => v.as_f64(),
        (ParamType::I64, ParamValue::I64(i)) => Some(*i as f64),
        (ParamType::Bool, ParamValue::Bool(b)) => Some(if *b { 1.0 } else { 0.0 }),
        _ => None,
    }
}

impl FmuValues {
    /// The values of the installed parameters, in [`specs`] order (what
    /// `rig_fmu_host::FmuPlant::set_param_values` takes). RT-safe.
    pub fn as_slice(&self) -> &[f64] {
        &self.values[..specs().len().min(MAX_FMU_PARAMS)]
    }

    /// Sets the value of parameter `i` (ignored past the end). Not for the cycle: the
    /// schema's `set` validates first.
    pub fn set_raw(&mut self, i: usize, x: f64) {
        if let Some(v) = self.values.get_mut(i) {
            *v = x;
        }
    }
}

impl ParamExtension for FmuValues {
    fn get_ext(&self, name: &str) -> Option<ParamValue> {
        let specs = specs();
        let i = specs.iter().position(|s| s.name == name)?;
        let x = self.values[i];
        Some(match specs[i].ty {
            ParamType::I64 => ParamValue::I64(x as i64),
            ParamType::Bool => ParamValue::Bool(x != 0.0),
            _ => ParamValue::F64(x),
        })
    }

    fn set_ext(&mut self, name: &str, v: &ParamValue) -> Result<(), ParamError> {
        let specs = specs();
        let Some(i) = specs.iter().position(|s| s.name == name) else {
            return Err(ParamError::UnknownName { name: name.into() });
        };
        self.values[i] = encode(specs[i].ty, v).ok_or_else(|| ParamError::Rejected {
            name: name.into(),
            reason: "wrong value variant".into(),
        })?;
        Ok(())
    }
}

/// The plant FMU's parameters from rig-fmu-host's reading of its modelDescription.xml.
#[cfg(feature = "fmu")]
pub fn from_fmu(params: &[rig_fmu_host::FmuParam]) -> Vec<PlantFmuParam> {
    use rig_fmu_host::ParamKind;
    params
        .iter()
        .map(|p| PlantFmuParam {
            variable: p.name.clone(),
            ty: match p.kind {
                ParamKind::Float => ParamType::F64,
                ParamKind::Int => ParamType::I64,
                ParamKind::Bool => ParamType::Bool,
            },
            tunable: p.tunable,
            start: p.start.unwrap_or(0.0),
            min: p.min,
            max: p.max,
            unit: p.unit.clone(),
            description: p.description.clone(),
        })
        .collect()
}
