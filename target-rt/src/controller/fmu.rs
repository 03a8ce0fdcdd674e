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
//!   "parameters": {"gravity_ff": 10.8}
//! }
//! ```
//!
//! `signal` is one of [`SIGNALS`]; `command` is one of [`COMMANDS`]: `torque` (joint N·m),
//! `position` (rad, CSP) or `velocity` (rad/s, CSV), one per axis and the same for every axis,
//! plus the feed-forwards `velocity_ff` (rad/s, with `position`) and `torque_ff` (N·m, with
//! `position` or `velocity`); the FMU's command kind follows ([`Controller::command_kind`]).
//! `parameters` are set before initialization.
//!
//! Every parameter of the FMU (Real / Float64, Integer / Int32, Boolean) is an online
//! parameter `fmu.<name>` ([`fmu_param_vars`], registered at start by target-rt's main):
//! tunable ones are set between steps from the cycle the PATCH names, fixed ones before
//! initialization (`--set`). Without a mapping file every variable named
//! `<axis>_<signal>` (`x_theta`, `y_f_est`, ...) that the FMU has is an input and
//! `<axis>_tau` is each axis's torque output; an FMU without them but with `<axis>_position`
//! or `<axis>_velocity` commands position or velocity, with `<axis>_velocity_ff` /
//! `<axis>_torque_ff` as feed-forwards where it has them.

use std::path::Path;

use rig_fmu_host::FmuInstance;
use serde::Deserialize;

use super::{
    check_axes, AxisCommand, AxisInput, CommandKind, Controller, ControllerConfig, ControllerError,
    ControllerFault, CycleInput,
};
use crate::params::AppParams;
use crate::registry::FmuVar;
use rig_fmu_host::ParamKind;
use rig_params::ParamType;

/// FMU parameter variables left out: (name, why).
pub type SkippedParams = Vec<(String, String)>;

/// The parameters of the FMU at `path` for [`crate::registry::Registry::fmu_params`], and
/// the parameter variables left out with why (String, Enumeration, Float32, arrays, ...).
/// Not RT-safe.
pub fn fmu_param_vars(path: &Path) -> Result<(Vec<FmuVar>, SkippedParams), ControllerError> {
    let found =
        rig_fmu_host::read_parameters(path).map_err(|e| fmu_err(&path.display().to_string(), e))?;
    let vars = found
        .params
        .into_iter()
        .map(|p| FmuVar {
            ty: match p.kind {
                ParamKind::Float => ParamType::F64,
                ParamKind::Int => ParamType::I64,
                ParamKind::Bool => ParamType::Bool,
            },
            variable: p.name,
            vr: p.vr,
            tunable: p.tunable,
            start: p.start.unwrap_or(0.0),
            min: p.min,
            max: p.max,
            unit: p.unit,
            description: p.description,
        })
        .collect();
    Ok((vars, found.skipped))
}

/// Sets one FMU parameter from its [`crate::registry::ExtValues`] number. RT-safe (FMU
/// permitting: one-element slices, no allocation).
fn set_param(inst: &mut FmuInstance, ty: ParamType, vr: u32, x: f64) -> Result<(), ()> {
    let r = match ty {
        ParamType::I64 => inst.set_int(&[vr], &[x as i32]),
        ParamType::Bool => inst.set_bool(&[vr], &[x != 0.0]),
        _ => inst.set(&[vr], &[x]),
    };
    r.map_err(|_| ())
}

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

/// The commands an output can carry: a primary (`torque`, `position`, `velocity`; one per
/// axis, the same kind on every axis) or a feed-forward (`velocity_ff` with `position`,
/// `torque_ff` with `position` / `velocity`).
pub const COMMANDS: [&str; 5] = ["torque", "position", "velocity", "velocity_ff", "torque_ff"];

/// What an output sets in its axis's command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Primary,
    VelocityFf,
    TorqueFf,
}

/// The command kind and the role of each output (by [`COMMANDS`] name), checked: one
/// primary per axis, one kind for all, feed-forwards that kind accepts.
fn command_roles(outputs: &[(usize, &str)]) -> Result<(CommandKind, Vec<Role>), ControllerError> {
    let mut primary: Option<&str> = None;
    let mut roles = Vec::with_capacity(outputs.len());
    let (mut vff, mut tff) = (false, false);
    for &(axis, c) in outputs {
        let role = match c {
            "torque" | "position" | "velocity" => {
                match primary {
                    Some(p) if p != c => {
                        return Err(ControllerError::Fmu(format!(
                            "outputs command {p} and {c}: one command kind for every axis"
                        )))
                    }
                    _ => primary = Some(c),
                }
                if outputs
                    .iter()
                    .filter(|(a, k)| *a == axis && matches!(*k, "torque" | "position" | "velocity"))
                    .count()
                    > 1
                {
                    return Err(ControllerError::Fmu(format!(
                        "axis {}: more than one {c} / torque / position / velocity output",
                        AXIS_NAMES[axis]
                    )));
                }
                Role::Primary
            }
            "velocity_ff" => {
                vff = true;
                Role::VelocityFf
            }
            "torque_ff" => {
                tff = true;
                Role::TorqueFf
            }
            other => {
                return Err(ControllerError::Fmu(format!(
                    "command {other:?}: expected one of {COMMANDS:?}"
                )))
            }
        };
        roles.push(role);
    }
    let kind = match primary {
        Some("position") => CommandKind::Position {
            velocity_ff: vff,
            torque_ff: tff,
        },
        Some("velocity") if !vff => CommandKind::Velocity { torque_ff: tff },
        Some("torque") | None if !vff && !tff => CommandKind::Torque,
        Some(p) => {
            return Err(ControllerError::Fmu(format!(
                "a {} feed-forward output does not go with {p} commands",
                if vff { "velocity_ff" } else { "torque_ff" }
            )))
        }
        None => {
            return Err(ControllerError::Fmu(
                "feed-forward outputs without a torque / position / velocity output".into(),
            ))
        }
    };
    Ok((kind, roles))
}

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
    /// One of [`COMMANDS`] (default `torque`).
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
    /// No longer used (every parameter is online as `fmu.<name>`): a mapping that still
    /// lists names here is refused with a message saying so.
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

/// Writes output value `v` into the field of `o` that `role` names. RT-safe.
fn set_output(o: &mut AxisCommand, role: Role, v: f64) {
    match (o, role) {
        (AxisCommand::Torque(t), Role::Primary) => *t = v,
        (AxisCommand::Position { position, .. }, Role::Primary) => *position = v,
        (AxisCommand::Velocity { velocity, .. }, Role::Primary) => *velocity = v,
        (AxisCommand::Position { velocity_ff, .. }, Role::VelocityFf) => *velocity_ff = v,
        (
            AxisCommand::Position { torque_ff, .. } | AxisCommand::Velocity { torque_ff, .. },
            Role::TorqueFf,
        ) => *torque_ff = v,
        // `command_roles` allows no other pairing.
        _ => {}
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
    /// Per output: (axis, scale, what it sets).
    out_dst: Vec<(usize, f64, Role)>,
    /// What the outputs command.
    kind: CommandKind,
    /// Tunable parameters: index in `AppParams::ext`, type, value reference, the value last
    /// set.
    tunable: Vec<(usize, ParamType, u32, f64)>,
    /// Float parameters (index in `AppParams::ext`, value reference), read back after
    /// initialization into the parameters in force.
    float_params: Vec<(usize, u32)>,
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
    /// three axes), sets the mapping's parameters and the `fmu.*` parameters of `params`
    /// that differ from the FMU's start values, and initializes it. Not RT-safe.
    pub fn load(
        fmu: &Path,
        mapping: Option<&Path>,
        params: &AppParams,
    ) -> Result<Self, ControllerError> {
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
        Self::load_mapped(fmu, map, params)
    }

    /// [`FmuController::load`] with the mapping given as a value. Not RT-safe.
    pub fn load_mapped(
        fmu: &Path,
        map: Option<ControllerMapping>,
        app: &AppParams,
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
                // No torque outputs: position or velocity ones, with their feed-forwards.
                if m.outputs.is_empty() {
                    for axis in AXIS_NAMES {
                        for command in ["position", "velocity", "velocity_ff", "torque_ff"] {
                            let variable = format!("{axis}_{command}");
                            if inst.float_vr(&variable).is_ok() {
                                m.outputs.push(OutputMap {
                                    variable,
                                    axis: axis.into(),
                                    command: command.into(),
                                    scale: 1.0,
                                });
                            }
                        }
                    }
                }
                m
            }
        };
        if map.outputs.is_empty() {
            return Err(ControllerError::Fmu(if by_name {
                "no output named x_tau / y_tau / z_tau or x_position / x_velocity ... (give a --controller-mapping)".into()
            } else {
                "the mapping has no outputs".into()
            }));
        }
        if !map.tunable.is_empty() {
            return Err(ControllerError::Fmu(format!(
                "the mapping's \"tunable\" ({:?}) is no longer used: every parameter of the FMU is online as fmu.<name> (docs/fmu.md); remove the key",
                map.tunable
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
        let mut axes = Vec::with_capacity(map.outputs.len());
        for o in &map.outputs {
            axes.push((axis_index(&o.axis)?, o.command.as_str()));
        }
        let (kind, roles) = command_roles(&axes)?;
        let mut out_vrs = Vec::new();
        let mut out_dst = Vec::new();
        for ((o, (axis, _)), role) in map.outputs.iter().zip(&axes).zip(roles) {
            out_vrs.push(vr(&inst, &o.variable)?);
            out_dst.push((*axis, o.scale, role));
        }
        let mut params = Vec::new();
        for (name, &value) in &map.parameters {
            params.push((vr(&inst, name)?, value));
        }
        // The FMU's parameters as registered at start (the same file): set before
        // initialization where the value in force differs from the start value.
        let mut tunable = Vec::new();
        let mut float_params = Vec::new();
        for (i, v) in crate::registry::fmu_vars() {
            let x = app.ext.raw(i);
            if v.ty == ParamType::F64 {
                float_params.push((i, v.vr));
            }
            if x != v.start && v.ty == ParamType::F64 {
                // After the mapping's `parameters`: `--set` wins.
                params.push((v.vr, x));
            } else if x != v.start && set_param(&mut inst, v.ty, v.vr, x).is_err() {
                return Err(ControllerError::Fmu(format!(
                    "setting parameter {:?} = {x} before initialization failed",
                    v.variable
                )));
            }
            if v.tunable {
                tunable.push((i, v.ty, v.vr, x));
            }
        }
        inst.initialize(&params, 0.0)
            .map_err(|e| fmu_err("initializing", e))?;
        crate::registry::lock_fixed_fmu_params();
        Ok(Self {
            in_vals: vec![0.0; in_vrs.len()],
            in_vrs,
            in_src,
            out_vals: vec![0.0; out_vrs.len()],
            out_vrs,
            out_dst,
            kind,
            tunable,
            float_params,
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

    /// Writes the FMU's Real / Float64 parameter values after initialization (the start
    /// values, the mapping's `parameters`, `--set`) into `params.ext`, so that GET /params
    /// shows what the FMU has. Not RT-safe.
    pub fn fill_params(&mut self, params: &mut AppParams) -> Result<(), ControllerError> {
        for &(i, vr) in &self.float_params {
            let mut v = [0.0];
            self.inst
                .get(&[vr], &mut v)
                .map_err(|e| fmu_err("reading a parameter after initialization", e))?;
            params.ext.set_raw(i, v[0]);
            if let Some(t) = self.tunable.iter_mut().find(|t| t.0 == i) {
                t.3 = v[0];
            }
        }
        Ok(())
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
        if let Some(&(axis, _, _)) = self.out_dst.iter().find(|d| d.0 >= cfg.axes) {
            return Err(ControllerError::Fmu(format!(
                "an output drives axis {} but the run has {} axes",
                AXIS_NAMES[axis], cfg.axes
            )));
        }
        for (axis, name) in AXIS_NAMES.iter().enumerate().take(cfg.axes) {
            if !self
                .out_dst
                .iter()
                .any(|d| d.0 == axis && d.2 == Role::Primary)
            {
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

    fn command_kind(&self) -> CommandKind {
        self.kind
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
        // Every axis starts at the kind's zero command; the outputs fill it in.
        let zero = match self.kind {
            CommandKind::Torque => AxisCommand::Torque(0.0),
            CommandKind::Position { .. } => AxisCommand::Position {
                position: 0.0,
                velocity_ff: 0.0,
                torque_ff: 0.0,
            },
            CommandKind::Velocity { .. } => AxisCommand::Velocity {
                velocity: 0.0,
                torque_ff: 0.0,
            },
        };
        for o in out.iter_mut() {
            *o = zero;
        }
        for (k, &(axis, scale, role)) in self.out_dst.iter().enumerate() {
            let v = self.out_vals[k] * scale;
            if !v.is_finite() {
                return self.fault(ControllerFault::NonFinite { axis });
            }
            if let Some(o) = out.get_mut(axis) {
                set_output(o, role, v);
            }
        }
        Ok(())
    }

    /// RT-safe. The FMU is not stepped any more (terminated when dropped).
    fn stop(&mut self) {}

    /// Sets the tunable `fmu.*` parameters that changed, before this cycle's `doStep`.
    /// RT-safe (FMU permitting; a counting-allocator test checks it).
    fn apply_params(&mut self, params: &AppParams) -> Result<(), ControllerFault> {
        for k in 0..self.tunable.len() {
            let (i, ty, vr, last) = self.tunable[k];
            let x = params.ext.raw(i);
            if x != last {
                self.tunable[k].3 = x;
                if set_param(&mut self.inst, ty, vr, x).is_err() {
                    return self.fault(ControllerFault::FmiError {
                        call: "set (tunable)",
                    });
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outputs_pick_the_command_kind() {
        let k = |o: &[(usize, &str)]| command_roles(o).map(|r| r.0);
        assert_eq!(
            k(&[(0, "torque"), (1, "torque")]).unwrap(),
            CommandKind::Torque
        );
        assert_eq!(
            k(&[(0, "position"), (0, "torque_ff"), (1, "position")]).unwrap(),
            CommandKind::Position {
                velocity_ff: false,
                torque_ff: true
            }
        );
        assert_eq!(
            k(&[(0, "velocity"), (1, "velocity"), (1, "torque_ff")]).unwrap(),
            CommandKind::Velocity { torque_ff: true }
        );
        // Refused: two kinds, two primaries on one axis, a feed-forward the kind has not,
        // feed-forwards alone, an unknown command.
        for bad in [
            &[(0, "position"), (1, "velocity")][..],
            &[(0, "position"), (0, "position")],
            &[(0, "velocity"), (0, "velocity_ff")],
            &[(0, "torque"), (0, "torque_ff")],
            &[(0, "torque_ff")],
            &[(0, "angle")],
        ] {
            assert!(k(bad).is_err(), "{bad:?}");
        }
        let (_, roles) =
            command_roles(&[(0, "position"), (0, "velocity_ff"), (0, "torque_ff")]).unwrap();
        let mut o = AxisCommand::Position {
            position: 0.0,
            velocity_ff: 0.0,
            torque_ff: 0.0,
        };
        for (r, v) in roles.iter().zip([0.1, 0.2, 0.3]) {
            set_output(&mut o, *r, v);
        }
        assert_eq!(
            o,
            AxisCommand::Position {
                position: 0.1,
                velocity_ff: 0.2,
                torque_ff: 0.3
            }
        );
    }
}
