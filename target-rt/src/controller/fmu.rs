//! A co-simulation FMU (FMI 3.0 or 2.0, via rig-fmu-host) as the controller: instantiated and
//! initialized before the run ([`FmuController::load`]), then per run-phase cycle: the mapped
//! inputs are set, one `doStep` of one period, the mapped outputs read as the axis commands.
//!
//! A failing FMI call or a non-finite output is a [`ControllerFault`]: the application stops
//! the run with the controlled stop and that cycle's commands never reach a drive. Its step
//! time is measured by the application like any controller's (`controller_budget_us`).
//!
//! # The mapping file (JSON)
//!
//! ```json
//! {
//!   "inputs":  [{"variable": "x_theta", "axis": "x", "signal": "theta", "scale": 1.0}],
//!   "outputs": [{"variable": "x_tau", "axis": "x", "command": "torque", "scale": 1.0}],
//!   "parameters": {"gravity_ff": 10.8},
//!   "tunable": ["stiffness", "damping"]
//! }
//! ```
//!
//! `signal` is one of [`SIGNALS`]; `command` is `torque` (joint N·m; position / velocity come
//! with the master's CSP / CSV support); `parameters` are set before initialization;
//! `tunable` (at most [`FMU_PARAM_SLOTS`], each a Real / Float64 parameter with variability
//! `tunable`) become the online parameters `fmu_param_1` ... in that order, their start values
//! the FMU's (after `parameters`). Without a mapping file every variable named
//! `<axis>_<signal>` (`x_theta`, `y_f_est`, ...) that the FMU has is an input and
//! `<axis>_tau` is each axis's torque output.

use std::path::Path;

use rig_fmu_host::FmuInstance;
use serde::Deserialize;

use super::{
    check_axes, AxisCommand, AxisInput, Controller, ControllerConfig, ControllerError,
    ControllerFault, CycleInput,
};
use crate::app::{AppParams, FMU_PARAM_SLOTS};

/// The input signals a mapping can name.
pub const SIGNALS: [&str; 14] = [
    "theta",
    "omega",
    "current_a",
    "f_est",
    "f_dob",
    "f_rtob",
    "f_momentum",
    "f_sensor",
    "theta_ref",
    "omega_ref",
    "fresh",
    "t_run",
    "lever_m",
    "f_kalman",
];

const AXIS_NAMES: [&str; 3] = ["x", "y", "z"];

fn one() -> f64 {
    1.0
}

fn torque() -> String {
    "torque".into()
}

/// One mapped input.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputMap {
    /// FMU variable (Real / Float64 input).
    pub variable: String,
    /// Axis name (`x`, `y`, `z`).
    pub axis: String,
    /// One of [`SIGNALS`].
    pub signal: String,
    /// FMU value = signal × scale.
    #[serde(default = "one")]
    pub scale: f64,
}

/// One mapped output.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputMap {
    /// FMU variable (Real / Float64 output).
    pub variable: String,
    /// Axis name.
    pub axis: String,
    /// `torque` (the only command today).
    #[serde(default = "torque")]
    pub command: String,
    /// Command = FMU value × scale.
    #[serde(default = "one")]
    pub scale: f64,
}

/// The controller mapping file.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerMapping {
    /// `inputs`: the FMU inputs set from the cycle's signals before each `doStep`.
    #[serde(default)]
    pub inputs: Vec<InputMap>,
    /// `outputs`: the FMU outputs read after each `doStep` as the axis commands.
    #[serde(default)]
    pub outputs: Vec<OutputMap>,
    /// `parameters`: FMU variable name to value, set before initialization.
    #[serde(default)]
    pub parameters: std::collections::BTreeMap<String, f64>,
    /// `tunable`: FMU parameters exposed as the online parameters `fmu_param_1` ... in this
    /// order (at most [`FMU_PARAM_SLOTS`]).
    #[serde(default)]
    pub tunable: Vec<String>,
}

fn axis_index(name: &str) -> Result<usize, ControllerError> {
    AXIS_NAMES
        .iter()
        .position(|a| a.eq_ignore_ascii_case(name))
        .ok_or_else(|| ControllerError::Fmu(format!("axis {name:?}: expected x, y or z")))
}

fn signal_index(name: &str) -> Result<usize, ControllerError> {
    SIGNALS.iter().position(|s| *s == name).ok_or_else(|| {
        ControllerError::Fmu(format!("signal {name:?}: expected one of {SIGNALS:?}"))
    })
}

/// Value of signal `k` of [`SIGNALS`]. RT-safe.
fn signal_value(k: usize, a: &AxisInput, c: &CycleInput<'_>) -> f64 {
    match k {
        0 => a.theta,
        1 => a.omega,
        2 => a.current_a,
        3 => a.f_est,
        4 => a.f_dob,
        5 => a.f_rtob,
        6 => a.f_momentum,
        7 => a.f_sensor,
        8 => a.theta_ref,
        9 => a.omega_ref,
        10 => f64::from(u8::from(a.fresh)),
        11 => c.t_run,
        12 => c.lever_m,
        _ => a.f_kalman,
    }
}

fn fmu_err(what: &str, e: impl std::fmt::Display) -> ControllerError {
    ControllerError::Fmu(format!("{what}: {e}"))
}

/// An FMU as the controller. See the module docs.
pub struct FmuController {
    inst: FmuInstance,
    in_vrs: Vec<u32>,
    in_vals: Vec<f64>,
    /// Per input: (axis, signal index, scale).
    in_src: Vec<(usize, usize, f64)>,
    out_vrs: Vec<u32>,
    out_vals: Vec<f64>,
    /// Per output: (axis, scale).
    out_dst: Vec<(usize, f64)>,
    /// Tunable parameters: value reference and the value last set.
    tunable: Vec<(u32, f64)>,
    step_s: f64,
    steps: u64,
    failed: Option<ControllerFault>,
}

impl std::fmt::Debug for FmuController {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FmuController")
            .field("fmi_version", &self.inst.fmi_version())
            .field("inputs", &self.in_vrs.len())
            .field("outputs", &self.out_vrs.len())
            .field("tunable", &self.tunable.len())
            .finish()
    }
}

impl FmuController {
    /// Imports and instantiates the FMU, resolves the mapping (`None`: by name, for up to
    /// three axes), sets the fixed parameters and initializes it. Not RT-safe.
    pub fn load(fmu: &Path, mapping: Option<&Path>) -> Result<Self, ControllerError> {
        let map: Option<ControllerMapping> = match mapping {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .map_err(|e| fmu_err(&format!("reading {}", p.display()), e))?;
                Some(
                    serde_json::from_str(&text)
                        .map_err(|e| fmu_err(&format!("parsing {}", p.display()), e))?,
                )
            }
            None => None,
        };
        Self::load_mapped(fmu, map)
    }

    /// [`FmuController::load`] with the mapping given as a value. Not RT-safe.
    pub fn load_mapped(
        fmu: &Path,
        map: Option<ControllerMapping>,
    ) -> Result<Self, ControllerError> {
        let mut inst =
            FmuInstance::load(fmu).map_err(|e| fmu_err(&fmu.display().to_string(), e))?;
        let by_name = map.is_none();
        let map = match map {
            Some(m) => m,
            None => {
                let mut m = ControllerMapping::default();
                for axis in AXIS_NAMES {
                    for signal in SIGNALS {
                        let variable = format!("{axis}_{signal}");
                        if inst.float_vr(&variable).is_ok() {
                            m.inputs.push(InputMap {
                                variable,
                                axis: axis.into(),
                                signal: signal.into(),
                                scale: 1.0,
                            });
                        }
                    }
                    let variable = format!("{axis}_tau");
                    if inst.float_vr(&variable).is_ok() {
                        m.outputs.push(OutputMap {
                            variable,
                            axis: axis.into(),
                            command: torque(),
                            scale: 1.0,
                        });
                    }
                }
                m
            }
        };
        if map.outputs.is_empty() {
            return Err(ControllerError::Fmu(if by_name {
                "no output named x_tau / y_tau / z_tau (give a --controller-mapping)".into()
            } else {
                "the mapping has no outputs".into()
            }));
        }
        if map.tunable.len() > FMU_PARAM_SLOTS {
            return Err(ControllerError::Fmu(format!(
                "{} tunable parameters, at most {FMU_PARAM_SLOTS} (fmu_param_1 ...)",
                map.tunable.len()
            )));
        }
        let vr = |inst: &FmuInstance, name: &str| {
            inst.float_vr(name)
                .map_err(|e| fmu_err(&format!("variable {name:?}"), e))
        };
        let mut in_vrs = Vec::new();
        let mut in_src = Vec::new();
        for i in &map.inputs {
            in_vrs.push(vr(&inst, &i.variable)?);
            in_src.push((axis_index(&i.axis)?, signal_index(&i.signal)?, i.scale));
        }
        let mut out_vrs = Vec::new();
        let mut out_dst = Vec::new();
        for o in &map.outputs {
            if o.command != "torque" {
                return Err(ControllerError::Fmu(format!(
                    "output {:?}: command {:?} (only torque: position / velocity come with CSP / CSV support)",
                    o.variable, o.command
                )));
            }
            out_vrs.push(vr(&inst, &o.variable)?);
            out_dst.push((axis_index(&o.axis)?, o.scale));
        }
        let mut params = Vec::new();
        for (name, &value) in &map.parameters {
            params.push((vr(&inst, name)?, value));
        }
        let mut tunable = Vec::new();
        for name in &map.tunable {
            let v = vr(&inst, name)?;
            if !inst.is_tunable(name) {
                return Err(ControllerError::Fmu(format!(
                    "{name:?} is not a tunable parameter of the FMU (variability=\"tunable\")"
                )));
            }
            tunable.push((v, 0.0));
        }
        inst.initialize(&params, 0.0)
            .map_err(|e| fmu_err("initializing", e))?;
        for t in tunable.iter_mut() {
            let mut v = [0.0];
            inst.get(&[t.0], &mut v)
                .map_err(|e| fmu_err("reading a tunable start value", e))?;
            t.1 = v[0];
        }
        Ok(Self {
            in_vals: vec![0.0; in_vrs.len()],
            in_vrs,
            in_src,
            out_vals: vec![0.0; out_vrs.len()],
            out_vrs,
            out_dst,
            tunable,
            inst,
            step_s: 0.0,
            steps: 0,
            failed: None,
        })
    }

    /// FMI version of the FMU.
    pub fn fmi_version(&self) -> &'static str {
        self.inst.fmi_version()
    }

    /// Writes the tunable parameters' start values into `params.fmu_params`. Not RT-safe.
    pub fn fill_params(&self, params: &mut AppParams) {
        for (slot, t) in params.fmu_params.iter_mut().zip(&self.tunable) {
            *slot = t.1;
        }
    }

    fn fault(&mut self, f: ControllerFault) -> Result<(), ControllerFault> {
        self.failed.get_or_insert(f);
        Err(f)
    }
}

impl Controller for FmuController {
    fn name(&self) -> &'static str {
        "fmu"
    }

    fn configure(&mut self, cfg: &ControllerConfig<'_>) -> Result<(), ControllerError> {
        check_axes(cfg)?;
        if let Some(&(axis, _)) = self.out_dst.iter().find(|d| d.0 >= cfg.axes) {
            return Err(ControllerError::Fmu(format!(
                "an output drives axis {} but the run has {} axes",
                AXIS_NAMES[axis], cfg.axes
            )));
        }
        for (axis, name) in AXIS_NAMES.iter().enumerate().take(cfg.axes) {
            if !self.out_dst.iter().any(|d| d.0 == axis) {
                return Err(ControllerError::Fmu(format!(
                    "no output drives axis {name}"
                )));
            }
        }
        if !(cfg.period_s.is_finite() && cfg.period_s > 0.0) {
            return Err(ControllerError::Config("period must be positive".into()));
        }
        self.step_s = cfg.period_s;
        Ok(())
    }

    /// RT-safe. The FMU was initialized before the run; its time starts at 0 with the first
    /// run-phase step.
    fn start(&mut self, _input: &CycleInput<'_>) {}

    /// RT-safe on the success path (FMU permitting); a failing FMI call allocates its error
    /// text once, then the run stops.
    fn step(
        &mut self,
        input: &CycleInput<'_>,
        out: &mut [AxisCommand],
    ) -> Result<(), ControllerFault> {
        if let Some(f) = self.failed {
            return Err(f);
        }
        for (v, &(axis, signal, scale)) in self.in_vals.iter_mut().zip(&self.in_src) {
            *v = input
                .axes
                .get(axis)
                .map_or(0.0, |a| signal_value(signal, a, input) * scale);
        }
        if !self.in_vrs.is_empty() && self.inst.set(&self.in_vrs, &self.in_vals).is_err() {
            return self.fault(ControllerFault::FmiError { call: "set" });
        }
        let t = self.steps as f64 * self.step_s;
        if self.inst.do_step(t, self.step_s).is_err() {
            return self.fault(ControllerFault::FmiError { call: "doStep" });
        }
        self.steps += 1;
        if self.inst.get(&self.out_vrs, &mut self.out_vals).is_err() {
            return self.fault(ControllerFault::FmiError { call: "get" });
        }
        for (k, &(axis, scale)) in self.out_dst.iter().enumerate() {
            let v = self.out_vals[k] * scale;
            if !v.is_finite() {
                return self.fault(ControllerFault::NonFinite { axis });
            }
            if let Some(o) = out.get_mut(axis) {
                *o = AxisCommand::Torque(v);
            }
        }
        Ok(())
    }

    /// RT-safe. The FMU is not stepped any more (terminated when dropped).
    fn stop(&mut self) {}

    /// Sets the tunable parameters whose `fmu_param_*` changed, before this cycle's
    /// `doStep`. RT-safe (FMU permitting).
    fn apply_params(&mut self, params: &AppParams) -> Result<(), ControllerFault> {
        for (k, &value) in params.fmu_params.iter().enumerate() {
            let Some(t) = self.tunable.get_mut(k) else {
                break;
            };
            if t.1 != value {
                t.1 = value;
                let vr = t.0;
                if self.inst.set(&[vr], &[value]).is_err() {
                    return self.fault(ControllerFault::FmiError {
                        call: "set (tunable)",
                    });
                }
            }
        }
        Ok(())
    }
}
