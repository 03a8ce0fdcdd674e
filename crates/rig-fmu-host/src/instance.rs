//! A bare FMI 2.0 / 3.0 co-simulation instance without the plant's semantics: for hosts that
//! bring their own mapping (e.g. target-rt's controller FMU).

use std::path::Path;

use crate::backend::Backend;
use crate::FmuHostError;

/// One imported and instantiated co-simulation FMU: resolve variables, set parameters,
/// initialize, then `set` / `do_step` / `get` per communication step.
pub struct FmuInstance {
    backend: Backend,
}

// SAFETY: as for `FmuPlant`: the instance and its library are owned by this value and only
// touched through `&mut self` / `&self`, so never from two threads at once.
unsafe impl Send for FmuInstance {}

impl std::fmt::Debug for FmuInstance {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FmuInstance")
            .field("fmi_version", &self.backend.version())
            .finish()
    }
}

impl FmuInstance {
    /// Imports the FMU at `path` (FMI 3.0 or 2.0, co-simulation) and instantiates it. Not
    /// RT-safe.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, FmuHostError> {
        Ok(Self {
            backend: Backend::load(path.as_ref())?,
        })
    }

    /// FMI version of the FMU ("2.0" or "3.0").
    pub fn fmi_version(&self) -> &'static str {
        self.backend.version()
    }

    /// Value reference of the Real (2.0) / Float64 (3.0) variable `name`. Not RT-safe.
    pub fn float_vr(&self, name: &str) -> Result<u32, FmuHostError> {
        self.backend.float_vr(name)
    }

    /// Whether the Real / Float64 variable `name` has variability `tunable` (may be set
    /// between communication steps). Not RT-safe.
    pub fn is_tunable(&self, name: &str) -> bool {
        self.backend.is_tunable(name)
    }

    /// Sets `params` (value reference, value), initializes at `start_time` and (3.0) enters
    /// Step Mode. Not RT-safe.
    pub fn initialize(
        &mut self,
        params: &[(u32, f64)],
        start_time: f64,
    ) -> Result<(), FmuHostError> {
        self.backend.initialize(params, &[], &[], start_time)
    }

    /// Sets Real / Float64 variables. RT-safe (FMU permitting).
    pub fn set(&mut self, vrs: &[u32], vals: &[f64]) -> Result<(), FmuHostError> {
        self.backend.set(vrs, vals)
    }

    /// Sets Integer (2.0) / Int32 (3.0) variables. RT-safe (FMU permitting).
    pub fn set_int(&mut self, vrs: &[u32], vals: &[i32]) -> Result<(), FmuHostError> {
        self.backend.set_int(vrs, vals)
    }

    /// Sets Boolean variables. RT-safe (FMU permitting).
    pub fn set_bool(&mut self, vrs: &[u32], vals: &[bool]) -> Result<(), FmuHostError> {
        self.backend.set_bool(vrs, vals)
    }

    /// Reads Real / Float64 variables. RT-safe (FMU permitting).
    pub fn get(&mut self, vrs: &[u32], vals: &mut [f64]) -> Result<(), FmuHostError> {
        self.backend.get(vrs, vals)
    }

    /// One communication step from `t` by `h`. RT-safe (FMU permitting).
    pub fn do_step(&mut self, t: f64, h: f64) -> Result<(), FmuHostError> {
        self.backend.do_step(t, h)
    }
}
