//! target-rt as a library: a user's crate builds its own target-rt binary with its own
//! controllers and parameters, without editing target-rt's sources.
//!
//! ```no_run
//! use target_rt::registry::Registry;
//! # fn make() -> Box<dyn target_rt::controller::Controller> { unimplemented!() }
//! fn main() {
//!     target_rt::main_with(Registry::new().controller("my-pd", make));
//! }
//! ```
//!
//! A registered controller is chosen like a built-in one (`--controller my-pd`,
//! `--set controller=my-pd`, `PATCH /params` before the run). Parameters declared with
//! [`rig_params::param_set!`] on the user's own struct and registered with
//! [`Registry::params`] join target-rt's schema (`GET/PATCH /params`, `/openapi.json`,
//! `--set`, `--print-params-md`); their values travel in [`ExtValues`] (a fixed array in
//! [`crate::app::AppParams::ext`]) and a controller reads them typed with
//! [`ExtValues::read_into`] in `configure` and `apply_params`. See docs/controllers.md.
//!
//! The registry is process-wide and installed once ([`Registry::install`], done by
//! [`crate::main_with`]) before the parameter schema is first read.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;

use rig_params::{ParamError, ParamExtension, ParamSet, ParamSpec, ParamType, ParamValue};

use crate::controller::{Controller, ControllerChoice};

/// Most extension parameters (all registered parameter sets and a controller FMU's
/// parameters together).
pub const MAX_EXT_PARAMS: usize = 256;

/// Most registered controllers.
pub const MAX_CUSTOM_CONTROLLERS: usize = 32;

/// Makes a new, unconfigured controller (target-rt calls its `configure` next). Not RT-safe.
pub type ControllerFactory = Box<dyn Fn() -> Box<dyn Controller> + Send + Sync>;

/// The controllers and parameters a user's binary adds to target-rt.
#[derive(Default)]
pub struct Registry {
    controllers: Vec<(&'static str, ControllerFactory)>,
    params: Vec<ParamSpec>,
    fmu: Vec<FmuVar>,
}

/// One parameter of the controller FMU (from its modelDescription.xml), online as
/// `fmu.<name>` ([`rig_fmu_host::online_name`], the plant FMU's rule too).
pub use rig_fmu_host::FmuVar;

impl std::fmt::Debug for Registry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Registry")
            .field(
                "controllers",
                &self.controllers.iter().map(|c| c.0).collect::<Vec<_>>(),
            )
            .field(
                "params",
                &self.params.iter().map(|p| p.name).collect::<Vec<_>>(),
            )
            .field("fmu", &self.fmu.len())
            .finish()
    }
}

/// Why a registry was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RegistryError {
    /// A registry is already installed in this process.
    #[error("a controller registry is already installed")]
    AlreadyInstalled,
    /// target-rt's parameter schema was read before the registry was installed, so it
    /// cannot hold the registered parameters and controllers.
    #[error("the parameter schema was read before the registry was installed (install it first thing in main)")]
    SchemaFrozen,
    /// A controller or parameter name is taken (by a built-in or twice in the registry).
    #[error("the name `{0}` is used twice (built-in or registered)")]
    Duplicate(String),
    /// Over a fixed capacity.
    #[error("{what}: {n}, at most {max}")]
    TooMany {
        /// What.
        what: &'static str,
        /// How many were registered.
        n: usize,
        /// The capacity.
        max: usize,
    },
    /// A name that the schema or the capture cannot carry.
    #[error("the name `{0}` is not of [a-z0-9_-], 1 to 48 characters")]
    BadName(String),
}

impl Registry {
    /// An empty registry (a `target-rt` with the built-ins only).
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a controller named `name` (its `--controller` / `controller` parameter name)
    /// built by `factory`.
    pub fn controller<F>(mut self, name: &'static str, factory: F) -> Self
    where
        F: Fn() -> Box<dyn Controller> + Send + Sync + 'static,
    {
        self.controllers.push((name, Box::new(factory)));
        self
    }

    /// Adds the parameters of `P` (declared with [`rig_params::param_set!`]) to target-rt's
    /// schema, with their names, units, ranges, defaults, descriptions and writability.
    /// Numbers, integers (exact up to 2^53), bools and enums.
    pub fn params<P: ParamSet>(mut self) -> Self {
        self.params.extend(P::schema().iter().cloned());
        self
    }

    /// Adds a controller FMU's parameters (target-rt's `--controller-fmu` does this at
    /// start, from the FMU's modelDescription.xml): each becomes the online parameter
    /// `fmu.<name>` with the FMU's unit, min, max, start and description, writable while
    /// running if tunable (fixed ones only before the start, `--set`).
    pub fn fmu_params(mut self, vars: Vec<FmuVar>) -> Self {
        self.fmu.extend(vars);
        self
    }

    /// Installs the registry for this process. Call it before anything reads the parameter
    /// schema (first thing in `main`; [`crate::main_with`] does).
    pub fn install(self) -> Result<(), RegistryError> {
        let ok_name = |s: &str| {
            !s.is_empty()
                && s.len() <= 48
                && s.bytes()
                    .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-')
        };
        if self.controllers.len() > MAX_CUSTOM_CONTROLLERS {
            return Err(RegistryError::TooMany {
                what: "registered controllers",
                n: self.controllers.len(),
                max: MAX_CUSTOM_CONTROLLERS,
            });
        }
        if self.params.len() + self.fmu.len() > MAX_EXT_PARAMS {
            return Err(RegistryError::TooMany {
                what: "registered and FMU parameters",
                n: self.params.len() + self.fmu.len(),
                max: MAX_EXT_PARAMS,
            });
        }
        let mut names: Vec<&str> = crate::params::CONTROLLERS.to_vec();
        for (n, _) in &self.controllers {
            if !ok_name(n) {
                return Err(RegistryError::BadName((*n).into()));
            }
            if names.contains(n) {
                return Err(RegistryError::Duplicate((*n).into()));
            }
            names.push(*n);
        }
        for p in &self.params {
            if !ok_name(p.name) {
                return Err(RegistryError::BadName(p.name.into()));
            }
        }
        let all: Vec<&'static str> = crate::params::CONTROLLERS
            .iter()
            .copied()
            .chain(self.controllers.iter().map(|c| c.0))
            .collect();
        let mut params = self.params;
        let fmu_first = params.len();
        params.extend(fmu_specs(&self.fmu));
        let installed = Installed {
            controllers: self.controllers,
            params,
            fmu_first,
            fmu: self.fmu,
            controller_names: Vec::leak(all),
        };
        if INSTALLED.set(installed).is_err() {
            // `combine_schema` froze an empty registry when the schema was read first.
            let frozen = INSTALLED
                .get()
                .is_some_and(|r| r.controllers.is_empty() && r.params.is_empty());
            return Err(if frozen {
                RegistryError::SchemaFrozen
            } else {
                RegistryError::AlreadyInstalled
            });
        }
        // The schema is completed once, at its first read: if that was before now, the
        // registered names are missing from it.
        let schema = <crate::app::AppParams as rig_params::ParamSet>::schema();
        let Some(reg) = INSTALLED.get() else {
            return Err(RegistryError::SchemaFrozen);
        };
        for p in &reg.params {
            match schema.iter().filter(|s| s.name == p.name).count() {
                1 => {}
                0 => return Err(RegistryError::SchemaFrozen),
                _ => return Err(RegistryError::Duplicate(p.name.into())),
            }
        }
        let controller_ok = schema.iter().any(|s| {
            s.name == "controller"
                && matches!(s.ty, ParamType::Enum(m) if m.len() == reg.controller_names.len())
        });
        if !controller_ok {
            return Err(RegistryError::SchemaFrozen);
        }
        Ok(())
    }
}

/// A named internal signal a controller publishes ([`Controller::signals`]): a column
/// `ctrl.<name>` of the capture and a signal of the HTTP live view and captures.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ControllerSignal {
    /// Name (`[a-z0-9_.]`, e.g. `x.error`); published as `ctrl.<name>`.
    pub name: String,
    /// Unit (`rad`, `N·m`, `1`).
    pub unit: String,
    /// One line for the live view's signal list.
    pub description: String,
}

impl ControllerSignal {
    /// A signal.
    pub fn new(name: &str, unit: &str, description: &str) -> Self {
        Self {
            name: name.into(),
            unit: unit.into(),
            description: description.into(),
        }
    }
}

/// Most signals one controller publishes.
pub const MAX_CONTROLLER_SIGNALS: usize = 16;

struct Installed {
    controllers: Vec<(&'static str, ControllerFactory)>,
    /// The registered parameters, then the FMU's (from `fmu_first` on).
    params: Vec<ParamSpec>,
    fmu_first: usize,
    fmu: Vec<FmuVar>,
    /// Built-in then registered controller names (the `controller` parameter's members).
    controller_names: &'static [&'static str],
}

static INSTALLED: OnceLock<Installed> = OnceLock::new();

/// The registered parameters' specs, then the controller FMU's (empty without a registry).
pub fn ext_specs() -> &'static [ParamSpec] {
    INSTALLED.get().map_or(&[], |r| r.params.as_slice())
}

/// The controller FMU's parameters, each with its index in [`ext_specs`] / [`ExtValues`]
/// (empty without `--controller-fmu`).
pub fn fmu_vars() -> impl Iterator<Item = (usize, &'static FmuVar)> {
    INSTALLED.get().into_iter().flat_map(|r| {
        r.fmu
            .iter()
            .enumerate()
            .map(move |(k, v)| (r.fmu_first + k, v))
    })
}

/// The schema entries `fmu.<name>` that `vars` become once installed (names as
/// [`rig_fmu_host::online_name`] gives them, in order), without installing anything: what a bench test
/// runner validates a test's `fmu.*` settings against. Not RT-safe.
pub fn fmu_specs(vars: &[FmuVar]) -> Vec<ParamSpec> {
    let mut taken: Vec<String> = Vec::new();
    vars.iter()
        .map(|v| {
            let name = rig_fmu_host::online_name(&v.variable, &taken);
            let spec = rig_fmu_host::param_spec(v, &name, rig_fmu_host::FmuRole::Controller);
            taken.push(name);
            spec
        })
        .collect()
}

/// Set once the controller FMU is initialized: from then on a fixed FMU parameter refuses
/// a new value (FMI sets those only before initialization).
static FMU_FIXED_LOCKED: AtomicBool = AtomicBool::new(false);

/// Marks the controller FMU as initialized: its fixed parameters refuse new values from
/// now on. Not RT-safe.
pub fn lock_fixed_fmu_params() {
    FMU_FIXED_LOCKED.store(true, Ordering::Release);
}

/// The registered controllers' names, in registration order.
pub fn custom_controllers() -> impl Iterator<Item = &'static str> {
    INSTALLED
        .get()
        .into_iter()
        .flat_map(|r| r.controllers.iter().map(|c| c.0))
}

/// The name of registered controller `index`. RT-safe.
pub fn controller_name(index: u8) -> Option<&'static str> {
    INSTALLED
        .get()
        .and_then(|r| r.controllers.get(usize::from(index)))
        .map(|c| c.0)
}

/// The registered controller named `name`.
pub fn find_controller(name: &str) -> Option<ControllerChoice> {
    let r = INSTALLED.get()?;
    let i = r.controllers.iter().position(|c| c.0 == name)?;
    u8::try_from(i).ok().map(ControllerChoice::Custom)
}

/// A new (unconfigured) registered controller `index`. Not RT-safe.
pub fn make_controller(index: u8) -> Option<Box<dyn Controller>> {
    INSTALLED
        .get()
        .and_then(|r| r.controllers.get(usize::from(index)))
        .map(|c| (c.1)())
}

/// The schema completion of [`crate::app::AppParams`] (its `extend` clause): the
/// registered controllers join the `controller` parameter's members, the registered
/// parameters follow the built-in ones. Runs once.
pub fn combine_schema(base: &'static [ParamSpec]) -> &'static [ParamSpec] {
    // Freezes the registry too: an install after this fails with `SchemaFrozen`.
    let reg = match INSTALLED.get() {
        Some(r) => r,
        None => {
            let _ = INSTALLED.set(Installed {
                controllers: Vec::new(),
                params: Vec::new(),
                fmu_first: 0,
                fmu: Vec::new(),
                controller_names: crate::params::CONTROLLERS,
            });
            return base;
        }
    };
    if reg.controllers.is_empty() && reg.params.is_empty() {
        return base;
    }
    let mut v = base.to_vec();
    for s in v.iter_mut() {
        if s.name == "controller" {
            s.ty = ParamType::Enum(reg.controller_names);
        }
    }
    v.extend(reg.params.iter().cloned());
    Vec::leak(v)
}

/// The values of the registered parameters, in [`ext_specs`] order: numbers as `f64`,
/// integers exactly (to 2^53), bools 0 / 1, enums by member index. `Copy`: the cycle copies
/// it into [`crate::app::AppParams`] without allocating.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExtValues {
    values: [f64; MAX_EXT_PARAMS],
}

impl Default for ExtValues {
    /// The registered parameters' defaults.
    fn default() -> Self {
        let mut values = [0.0; MAX_EXT_PARAMS];
        for (v, s) in values.iter_mut().zip(ext_specs()) {
            *v = encode(s, &s.default).unwrap_or(0.0);
        }
        Self { values }
    }
}

fn encode(spec: &ParamSpec, v: &ParamValue) -> Option<f64> {
    match (spec.ty, v) {
        (ParamType::F64, _) => v.as_f64(),
        (ParamType::I64, ParamValue::I64(i)) => Some(*i as f64),
        (ParamType::Bool, ParamValue::Bool(b)) => Some(if *b { 1.0 } else { 0.0 }),
        (ParamType::Enum(m), ParamValue::Enum(s)) => {
            m.iter().position(|x| *x == s.as_ref()).map(|i| i as f64)
        }
        _ => None,
    }
}

// No allocation: enum members are the schema's own 'static names.
fn decode(spec: &ParamSpec, x: f64) -> Option<ParamValue> {
    Some(match spec.ty {
        ParamType::F64 => ParamValue::F64(x),
        ParamType::I64 => ParamValue::I64(x as i64),
        ParamType::Bool => ParamValue::Bool(x != 0.0),
        ParamType::Enum(m) => ParamValue::Enum(std::borrow::Cow::Borrowed(*m.get(x as usize)?)),
    })
}

impl ExtValues {
    /// The number at index `i` of [`ext_specs`] (0 past the end). RT-safe.
    pub fn raw(&self, i: usize) -> f64 {
        self.values.get(i).copied().unwrap_or(0.0)
    }

    /// Sets the number at index `i` of [`ext_specs`] (ignored past the end). RT-safe.
    pub fn set_raw(&mut self, i: usize, x: f64) {
        if let Some(v) = self.values.get_mut(i) {
            *v = x;
        }
    }

    /// The value of registered parameter `name`. RT-safe.
    pub fn get(&self, name: &str) -> Option<ParamValue> {
        let i = ext_specs().iter().position(|s| s.name == name)?;
        decode(&ext_specs()[i], self.values[i])
    }

    /// The number behind `name` (see [`ExtValues`] for the encoding). RT-safe.
    pub fn get_f64(&self, name: &str) -> Option<f64> {
        let i = ext_specs().iter().position(|s| s.name == name)?;
        Some(self.values[i])
    }

    /// Copies every parameter of `P`'s schema that is registered into `into` through its
    /// generated `set` (names not registered are left as they are). RT-safe: name
    /// comparisons and `set` on already valid values, no allocation (a counting-allocator
    /// test checks it), so it may run in `apply_params`.
    pub fn read_into<P: ParamSet>(&self, into: &mut P) {
        let specs = ext_specs();
        for p in P::schema() {
            let Some(i) = specs.iter().position(|s| s.name == p.name) else {
                continue;
            };
            if let Some(v) = decode(&specs[i], self.values[i]) {
                let _ = into.set(p.name, &v);
            }
        }
    }
}

impl ParamExtension for ExtValues {
    fn get_ext(&self, name: &str) -> Option<ParamValue> {
        self.get(name)
    }

    fn set_ext(&mut self, name: &str, v: &ParamValue) -> Result<(), ParamError> {
        let specs = ext_specs();
        let Some(i) = specs.iter().position(|s| s.name == name) else {
            return Err(ParamError::UnknownName { name: name.into() });
        };
        let x = encode(&specs[i], v).ok_or_else(|| ParamError::Rejected {
            name: name.into(),
            reason: "wrong value variant".into(),
        })?;
        let fixed_fmu = INSTALLED
            .get()
            .is_some_and(|r| i >= r.fmu_first && !specs[i].writable_while_running);
        if fixed_fmu && x != self.values[i] && FMU_FIXED_LOCKED.load(Ordering::Acquire) {
            return Err(ParamError::Rejected {
                name: name.into(),
                reason: "a fixed parameter of the controller FMU: the FMU is initialized, set it at start with --set".into(),
            });
        }
        self.values[i] = x;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fmu_specs_name_in_order_as_the_controller_fmu() {
        let var = |variable: &str| FmuVar {
            variable: variable.into(),
            vr: 0,
            ty: ParamType::F64,
            tunable: true,
            start: 0.5,
            min: None,
            max: None,
            unit: "N.m".into(),
            description: String::new(),
        };
        let specs = fmu_specs(&[var("my gain"), var("my-gain"), var("Kp")]);
        let names: Vec<&str> = specs.iter().map(|s| s.name).collect();
        assert_eq!(names, ["fmu.my_gain", "fmu.my_gain_2", "fmu.Kp"]);
        assert!(specs
            .iter()
            .all(|s| s.writable_while_running && s.unit == "N.m"));
        assert_eq!(
            specs[2].description,
            "Controller FMU parameter \"Kp\" (tunable)"
        );
        assert_eq!(specs[2].default, ParamValue::F64(0.5));
    }
}
