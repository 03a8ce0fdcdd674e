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

/// One FMU parameter as the schema needs it (rig-fmu-host's, the controller FMU's too).
pub use rig_fmu_host::FmuVar as PlantFmuParam;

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
    let specs: Vec<ParamSpec> = params
        .iter()
        .zip(names)
        .map(|(p, n)| rig_fmu_host::param_spec(p, n, rig_fmu_host::FmuRole::Plant))
        .collect();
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
pub fn from_fmu(params: &[rig_fmu_host::FmuParam]) -> Vec<PlantFmuParam> {
    params.iter().map(PlantFmuParam::from).collect()
}
