//! FMI 2.0 / 3.0 co-simulation instances behind one small interface.

use std::path::Path;

use fmi::fmi2::import::Fmi2Import;
use fmi::fmi2::instance::{CoSimulation as _, Common as _, InstanceCS as Fmi2Instance};
use fmi::fmi3::import::Fmi3Import;
use fmi::fmi3::instance::InstanceCS as Fmi3Instance;
use fmi::fmi3::{CoSimulation as _, Common as _, Fmi3Model as _, GetSet as _};
use fmi::schema::traits::FmiModelDescription as _;
use fmi::schema::MajorVersion;
use fmi::traits::FmiImport as _;

use crate::FmuHostError;

fn fmi_err(call: &'static str, status: impl std::fmt::Debug) -> FmuHostError {
    FmuHostError::Fmi {
        call,
        status: format!("{status:?}"),
    }
}

fn import_err(e: impl std::fmt::Display) -> FmuHostError {
    FmuHostError::Import(e.to_string())
}

/// Type of a mapped variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum VarType {
    /// Real (2.0) / Float64 (3.0).
    Float,
    /// Boolean.
    Boolean,
}

/// One instantiated FMU. The import (unpacked archive) is kept alive with the instance.
pub(crate) enum Backend {
    // Field order: the instance is dropped (fmiFreeInstance) before its import. Boxed: the
    // instances hold large binding tables, of different sizes.
    V2 {
        inst: Box<Fmi2Instance>,
        import: Box<Fmi2Import>,
    },
    V3 {
        inst: Box<Fmi3Instance>,
        import: Box<Fmi3Import>,
    },
}

impl Backend {
    /// Imports and instantiates the FMU for co-simulation. Not RT-safe.
    pub(crate) fn load(path: &Path) -> Result<Self, FmuHostError> {
        if !path.is_file() {
            return Err(FmuHostError::Io {
                path: path.display().to_string(),
                source: std::io::Error::from(std::io::ErrorKind::NotFound),
            });
        }
        let peek = fmi::import::peek_descr_path(path).map_err(import_err)?;
        match peek.major_version().map_err(import_err)? {
            MajorVersion::FMI2 => {
                let import: Fmi2Import = fmi::import::from_path(path).map_err(import_err)?;
                if crate::runtime::fmu_needs_python(import.archive_path()) {
                    crate::runtime::ensure_python()?;
                }
                let inst = import
                    .instantiate_cs("rig-fmu-host", false, false)
                    .map_err(import_err)?;
                Ok(Backend::V2 {
                    inst: Box::new(inst),
                    import: Box::new(import),
                })
            }
            MajorVersion::FMI3 => {
                let import: Fmi3Import = fmi::import::from_path(path).map_err(import_err)?;
                if crate::runtime::fmu_needs_python(import.archive_path()) {
                    crate::runtime::ensure_python()?;
                }
                let inst = import
                    .instantiate_cs("rig-fmu-host", false, false, false, false, &[])
                    .map_err(import_err)?;
                Ok(Backend::V3 {
                    inst: Box::new(inst),
                    import: Box::new(import),
                })
            }
            v => Err(FmuHostError::Import(format!("unsupported FMI version {v}"))),
        }
    }

    pub(crate) fn version(&self) -> &'static str {
        match self {
            Backend::V2 { .. } => "2.0",
            Backend::V3 { .. } => "3.0",
        }
    }

    /// Value reference and type of the Boolean or Real (2.0) / Float64 (3.0) variable `name`.
    pub(crate) fn bool_or_float_vr(&self, name: &str) -> Result<(u32, VarType), FmuHostError> {
        if let Ok(vr) = self.float_vr(name) {
            return Ok((vr, VarType::Float));
        }
        let found = match self {
            Backend::V2 { import, .. } => import
                .model_description()
                .model_variables
                .variables
                .iter()
                .find(|v| {
                    v.name == name
                        && matches!(v.elem, fmi::fmi2::schema::ScalarVariableElement::Boolean(_))
                })
                .map(|v| v.value_reference),
            Backend::V3 { import, .. } => import
                .model_description()
                .model_variables
                .variables
                .iter()
                .find_map(|v| match v {
                    fmi::schema::fmi3::Variable::Boolean(b) if b.name == name => {
                        Some(b.value_reference)
                    }
                    _ => None,
                }),
        };
        found
            .map(|vr| (vr, VarType::Boolean))
            .ok_or_else(|| FmuHostError::UnknownVariable(name.to_owned()))
    }

    /// Value reference of the Real (2.0) / Float64 (3.0) variable `name`.
    pub(crate) fn float_vr(&self, name: &str) -> Result<u32, FmuHostError> {
        let found = match self {
            Backend::V2 { import, .. } => import
                .model_description()
                .model_variables
                .variables
                .iter()
                .find(|v| {
                    v.name == name
                        && matches!(v.elem, fmi::fmi2::schema::ScalarVariableElement::Real(_))
                })
                .map(|v| v.value_reference),
            Backend::V3 { import, .. } => import
                .model_description()
                .model_variables
                .float64()
                .into_iter()
                .find(|v| v.name == name)
                .map(|v| v.value_reference),
        };
        found.ok_or_else(|| FmuHostError::UnknownVariable(name.to_owned()))
    }

    /// Whether the Real (2.0) / Float64 (3.0) variable `name` is `tunable`.
    pub(crate) fn is_tunable(&self, name: &str) -> bool {
        use fmi::schema::fmi3::AbstractVariableTrait as _;
        match self {
            Backend::V2 { import, .. } => import
                .model_description()
                .model_variables
                .variables
                .iter()
                .any(|v| {
                    v.name == name && v.variability == Some(fmi::fmi2::schema::Variability::Tunable)
                }),
            Backend::V3 { import, .. } => import
                .model_description()
                .model_variables
                .float64()
                .into_iter()
                .any(|v| {
                    v.name() == name && v.variability() == fmi::schema::fmi3::Variability::Tunable
                }),
        }
    }

    /// Sets `params` (Real / Float64), `ints` (Integer / Int32) and `bools`, then
    /// initializes at `start_time` and (3.0) enters Step Mode.
    pub(crate) fn initialize(
        &mut self,
        params: &[(u32, f64)],
        ints: &[(u32, i32)],
        bools: &[(u32, bool)],
        start_time: f64,
    ) -> Result<(), FmuHostError> {
        let vrs: Vec<u32> = params.iter().map(|p| p.0).collect();
        let vals: Vec<f64> = params.iter().map(|p| p.1).collect();
        // FMI 2.0 sets parameters after SetupExperiment, 3.0 before EnterInitializationMode:
        // both are before initialization, where fixed parameters may be set.
        let typed = |b: &mut Self| -> Result<(), FmuHostError> {
            for &(vr, v) in ints {
                b.set_int(&[vr], &[v])?;
            }
            for &(vr, v) in bools {
                b.set_bool(&[vr], &[v])?;
            }
            Ok(())
        };
        if let Backend::V3 { .. } = self {
            typed(self)?;
        }
        match self {
            Backend::V2 { inst, .. } => {
                inst.setup_experiment(None, start_time, None)
                    .map_err(|e| fmi_err("fmi2SetupExperiment", e))?;
                if !vrs.is_empty() {
                    inst.set_real(&vrs, &vals)
                        .map_err(|e| fmi_err("fmi2SetReal (parameters)", e))?;
                }
                for &(vr, v) in ints {
                    inst.set_integer(&[vr], &[v])
                        .map_err(|e| fmi_err("fmi2SetInteger (parameters)", e))?;
                }
                for &(vr, v) in bools {
                    inst.set_boolean(&[vr], &[i32::from(v)])
                        .map_err(|e| fmi_err("fmi2SetBoolean (parameters)", e))?;
                }
                inst.enter_initialization_mode()
                    .map_err(|e| fmi_err("fmi2EnterInitializationMode", e))?;
                inst.exit_initialization_mode()
                    .map_err(|e| fmi_err("fmi2ExitInitializationMode", e))?;
            }
            Backend::V3 { inst, .. } => {
                if !vrs.is_empty() {
                    inst.set_float64(&vrs, &vals)
                        .map_err(|e| fmi_err("fmi3SetFloat64 (parameters)", e))?;
                }
                inst.enter_initialization_mode(None, start_time, None)
                    .map_err(|e| fmi_err("fmi3EnterInitializationMode", e))?;
                inst.exit_initialization_mode()
                    .map_err(|e| fmi_err("fmi3ExitInitializationMode", e))?;
            }
        }
        Ok(())
    }

    /// RT-safe (FMU permitting).
    pub(crate) fn set(&mut self, vrs: &[u32], vals: &[f64]) -> Result<(), FmuHostError> {
        match self {
            Backend::V2 { inst, .. } => inst
                .set_real(vrs, vals)
                .map(|_| ())
                .map_err(|e| fmi_err("fmi2SetReal", e)),
            Backend::V3 { inst, .. } => inst
                .set_float64(vrs, vals)
                .map(|_| ())
                .map_err(|e| fmi_err("fmi3SetFloat64", e)),
        }
    }

    /// RT-safe (FMU permitting).
    pub(crate) fn get(&mut self, vrs: &[u32], vals: &mut [f64]) -> Result<(), FmuHostError> {
        match self {
            Backend::V2 { inst, .. } => inst
                .get_real(vrs, vals)
                .map(|_| ())
                .map_err(|e| fmi_err("fmi2GetReal", e)),
            Backend::V3 { inst, .. } => inst
                .get_float64(vrs, vals)
                .map(|_| ())
                .map_err(|e| fmi_err("fmi3GetFloat64", e)),
        }
    }

    /// Sets Integer (2.0) / Int32 (3.0) variables. RT-safe (FMU permitting).
    pub(crate) fn set_int(&mut self, vrs: &[u32], vals: &[i32]) -> Result<(), FmuHostError> {
        match self {
            Backend::V2 { inst, .. } => inst
                .set_integer(vrs, vals)
                .map(|_| ())
                .map_err(|e| fmi_err("fmi2SetInteger", e)),
            Backend::V3 { inst, .. } => inst
                .set_int32(vrs, vals)
                .map(|_| ())
                .map_err(|e| fmi_err("fmi3SetInt32", e)),
        }
    }

    /// Sets Boolean variables. RT-safe (FMU permitting; FMI 2.0 one value at a time, to
    /// convert to `fmi2Boolean` without a buffer).
    pub(crate) fn set_bool(&mut self, vrs: &[u32], vals: &[bool]) -> Result<(), FmuHostError> {
        match self {
            Backend::V2 { inst, .. } => {
                for (vr, v) in vrs.iter().zip(vals) {
                    inst.set_boolean(&[*vr], &[i32::from(*v)])
                        .map_err(|e| fmi_err("fmi2SetBoolean", e))?;
                }
                Ok(())
            }
            Backend::V3 { inst, .. } => inst
                .set_boolean(vrs, vals)
                .map(|_| ())
                .map_err(|e| fmi_err("fmi3SetBoolean", e)),
        }
    }

    /// Reads Boolean variables. RT-safe (FMU permitting).
    pub(crate) fn get_bool(&mut self, vrs: &[u32], vals: &mut [bool]) -> Result<(), FmuHostError> {
        match self {
            Backend::V2 { inst, .. } => {
                for (vr, v) in vrs.iter().zip(vals.iter_mut()) {
                    let mut b = [0i32];
                    inst.get_boolean(&[*vr], &mut b)
                        .map_err(|e| fmi_err("fmi2GetBoolean", e))?;
                    *v = b[0] != 0;
                }
                Ok(())
            }
            Backend::V3 { inst, .. } => inst
                .get_boolean(vrs, vals)
                .map(|_| ())
                .map_err(|e| fmi_err("fmi3GetBoolean", e)),
        }
    }

    /// One communication step from `t` by `h`. RT-safe (FMU permitting).
    pub(crate) fn do_step(&mut self, t: f64, h: f64) -> Result<(), FmuHostError> {
        match self {
            Backend::V2 { inst, .. } => inst
                .do_step(t, h, true)
                .map(|_| ())
                .map_err(|e| fmi_err("fmi2DoStep", e)),
            Backend::V3 { inst, .. } => {
                let (mut event, mut terminate, mut early, mut last) = (false, false, false, t);
                inst.do_step(
                    t,
                    h,
                    true,
                    &mut event,
                    &mut terminate,
                    &mut early,
                    &mut last,
                )
                .map_err(|e| fmi_err("fmi3DoStep", e))?;
                if terminate {
                    return Err(fmi_err("fmi3DoStep", "FMU asked to terminate"));
                }
                Ok(())
            }
        }
    }
}
