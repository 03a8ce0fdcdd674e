//! The crate's error type: a leaf every module imports, importing none of them.

use rig_physics::PhysicsError;

/// Errors of loading, mapping and stepping an FMU.
#[derive(Debug, thiserror::Error)]
pub enum FmuHostError {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The mapping file is malformed or inconsistent.
    #[error("mapping: {0}")]
    Mapping(String),
    /// The FMU could not be imported or instantiated.
    #[error("FMU import: {0}")]
    Import(String),
    /// A language runtime the FMU needs (libpython for pythonfmu FMUs) could not be loaded.
    #[error("FMU runtime: {0}")]
    Runtime(String),
    /// A mapped or parameter variable is not a Real/Float64 variable of the FMU.
    #[error("FMU has no Real/Float64 variable {0:?}")]
    UnknownVariable(String),
    /// An FMI call returned an error status.
    #[error("FMI call {call} failed: {status}")]
    Fmi {
        /// Which call.
        call: &'static str,
        /// The status it returned.
        status: String,
    },
    /// The FMU returned a non-finite value.
    #[error("FMU output {0:?} is not finite")]
    NonFinite(String),
    /// An instrument model rejected its parameters.
    #[error("instrument: {0}")]
    Physics(#[from] PhysicsError),
    /// A new value for a fixed FMU parameter (index in [`FmuPlant::parameters`](crate::FmuPlant::parameters)) after
    /// initialization: FMI sets those only before it.
    #[error("parameter {0} of the FMU is fixed: set it before the start")]
    FixedParameter(usize),
    /// A parameter value vector of the wrong length.
    #[error("{got} parameter values for {expected} parameters")]
    ParamCount {
        /// The FMU's parameter count.
        expected: usize,
        /// Values given.
        got: usize,
    },
}
