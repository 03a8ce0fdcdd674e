//! The FMU model: a [`Rig`] behind fmi-export's `Model` / `UserModel` traits, written by hand
//! (not with the `FmuModel` derive) so that the model description carries types and ranges
//! and so that setting a variable is checked against the FMI 3.0 rules.

use fmi::fmi3::{binding, Fmi3Error, Fmi3Res, Fmi3Status};
use fmi::schema::fmi3::{
    AppendToModelVariables, Causality, Fmi3Unknown, FmiBoolean, FmiFloat64, Initial,
    ModelStructure, ModelVariables, Variability, VariableDependency,
};
use fmi_export::fmi3::{
    CSDoStepResult, Context, DefaultLoggingCategory, Model, ModelGetSet, ModelGetSetStates,
    ModelState, UserModel,
};
use rig_physics::{AxisConfig, ForceProfile, LoadConfig, Rig, RigParams, RopeLoad, Schedule};

use crate::vars::{self, ax, DataType, Kind, Var, AXES, AXIS_NAMES, AXIS_VARS, N_VARS, SUBSTEP};

/// What the axis' load is now, to call `Rig::set_load` only on a change.
#[derive(Debug, Clone, Copy, PartialEq)]
enum AppliedLoad {
    None,
    Rope(f64),
    Force(f64),
}

/// The rig as an FMI 3.0 co-simulation model.
#[derive(Debug)]
pub struct RigFmu {
    /// Values of all variables, index = value reference − 1.
    values: [f64; N_VARS],
    /// Built on leaving initialization mode.
    rig: Option<Rig>,
    applied: [AppliedLoad; AXES],
    /// Importer's start time: the rig's own clock starts at 0.
    start_time: f64,
}

impl Default for RigFmu {
    fn default() -> Self {
        let mut m = Self {
            values: [0.0; N_VARS],
            rig: None,
            applied: [AppliedLoad::None; AXES],
            start_time: 0.0,
        };
        m.set_start_values_impl();
        m
    }
}

/// Start value of variable `index` (rig-physics defaults for the fixed parameters).
fn start_value(index: usize, defaults: &AxisConfig, substep: f64) -> f64 {
    match vars::var(index) {
        Some(Var::Substep) => substep,
        Some(Var::Axis { var, .. }) => match var.kind {
            Kind::Fixed { get, .. } => get(defaults),
            _ => var.start,
        },
        None => 0.0,
    }
}

/// The load an axis gets for a rope mass and an external force.
fn wanted_load(mass: f64, f_ext: f64) -> Result<AppliedLoad, &'static str> {
    match (mass != 0.0, f_ext != 0.0) {
        (true, true) => Err("f_ext needs load_mass = 0 (one load per axis)"),
        (true, false) => Ok(AppliedLoad::Rope(mass)),
        (false, true) => Ok(AppliedLoad::Force(f_ext)),
        (false, false) => Ok(AppliedLoad::None),
    }
}

fn load_config(l: AppliedLoad) -> LoadConfig {
    match l {
        AppliedLoad::None => LoadConfig::None,
        AppliedLoad::Rope(m) => LoadConfig::Rope(RopeLoad {
            mass_kg: Schedule::constant(m),
            pulley_loss: 0.0,
            pulley_eps_mps: 1e-3,
        }),
        AppliedLoad::Force(f) => LoadConfig::Force(ForceProfile::Constant(f)),
    }
}

fn log_error(ctx: &dyn Context<RigFmu>, args: std::fmt::Arguments<'_>) -> Fmi3Error {
    ctx.log(
        Fmi3Status::from(Fmi3Error::Error),
        DefaultLoggingCategory::LogAll,
        args,
    );
    Fmi3Error::Error
}

impl RigFmu {
    fn set_start_values_impl(&mut self) {
        let defaults = AxisConfig::named("X");
        let substep = RigParams::default().substep_s;
        for i in 0..N_VARS {
            self.values[i] = start_value(i, &defaults, substep);
        }
        self.rig = None;
        self.applied = [AppliedLoad::None; AXES];
    }

    /// The rig parameters the current values describe.
    pub fn rig_params(&self) -> RigParams {
        let mut axes = Vec::with_capacity(AXES);
        for (a, name) in AXIS_NAMES.iter().enumerate() {
            let mut cfg = AxisConfig::named(name);
            for (k, v) in AXIS_VARS.iter().enumerate() {
                if let Kind::Fixed { set, .. } = v.kind {
                    set(&mut cfg, self.values[vars::index(a, k)]);
                }
            }
            axes.push(cfg);
        }
        RigParams {
            axes,
            substep_s: self.values[SUBSTEP],
            seed: 0,
        }
    }

    /// Applies changed loads (tunable `load_mass`, input `f_ext`). Allocation-free for the
    /// loads used here (constant schedules and forces).
    fn apply_loads(&mut self, ctx: &dyn Context<Self>) -> Result<(), Fmi3Error> {
        let Some(rig) = self.rig.as_mut() else {
            return Err(log_error(ctx, format_args!("no rig: not initialized")));
        };
        for (a, name) in AXIS_NAMES.iter().enumerate() {
            let mass = self.values[vars::index(a, ax::LOAD_MASS)];
            let f_ext = self.values[vars::index(a, ax::F_EXT)];
            let want = wanted_load(mass, f_ext)
                .map_err(|e| log_error(ctx, format_args!("axis {name}: {e}")))?;
            if want != self.applied[a] {
                rig.set_load(a, load_config(want))
                    .map_err(|e| log_error(ctx, format_args!("axis {name}: {e}")))?;
                self.applied[a] = want;
            }
        }
        Ok(())
    }

    /// Hands the `brake` inputs to the rig (they act from its next substep on). RT-safe.
    fn apply_brakes(&mut self) {
        let Some(rig) = self.rig.as_mut() else {
            return;
        };
        for a in 0..AXES {
            let engaged = self.values[vars::index(a, ax::BRAKE)] != 0.0;
            // Cannot fail: a < AXES, the rig's axis count.
            let _ = rig.set_brake(a, engaged);
        }
    }

    /// Copies the rig's truth into the output variables. RT-safe.
    fn update_outputs(&mut self) {
        let Some(rig) = self.rig.as_ref() else {
            return;
        };
        for a in 0..AXES {
            let Ok(truth) = rig.truth(a) else { continue };
            for (k, v) in AXIS_VARS.iter().enumerate() {
                if let Kind::Output(f) = v.kind {
                    self.values[vars::index(a, k)] = f(&truth);
                }
            }
        }
    }
}

impl Model for RigFmu {
    const MODEL_NAME: &'static str = "rig_plant";
    // Bump the version part whenever the variable table changes.
    const INSTANTIATION_TOKEN: &'static str = "{6c1f3a52-rig-plant-fmu-v2-2ax-24vars}";
    const MAX_EVENT_INDICATORS: usize = 0;
    const SUPPORTS_MODEL_EXCHANGE: bool = false;
    const SUPPORTS_CO_SIMULATION: bool = true;
    const SUPPORTS_SCHEDULED_EXECUTION: bool = false;

    fn build_metadata(
        variables: &mut ModelVariables,
        model_structure: &mut ModelStructure,
        vr_offset: u32,
        prefix: Option<&str>,
    ) -> u32 {
        let defaults = AxisConfig::named("X");
        let substep = RigParams::default().substep_s;
        let pre = prefix.map(|p| format!("{p}.")).unwrap_or_default();
        for i in 0..N_VARS {
            let vr = vr_offset + i as u32;
            let start = start_value(i, &defaults, substep);
            let mut v =
                match vars::var(i) {
                    Some(Var::Substep) => {
                        let mut v = FmiFloat64::new(
                        format!("{pre}substep"),
                        vr,
                        Some("Fixed integration substep of the rig; each communication step runs \
                              round(h / substep) substeps"
                            .into()),
                        Causality::Parameter,
                        Variability::Fixed,
                        Some(vec![start]),
                        Some(Initial::Exact),
                    );
                        v.declared_type = Some(vars::Quantity::Time.type_name().into());
                        v.min = Some(vars::SUBSTEP_RANGE.0);
                        v.max = Some(vars::SUBSTEP_RANGE.1);
                        v
                    }
                    Some(Var::Axis { axis, var }) if var.ty == DataType::Boolean => {
                        let name = format!("{pre}{}.{}", AXIS_NAMES[axis], var.name);
                        let desc = Some(var.description.to_string());
                        let v = match var.kind {
                            Kind::Input => FmiBoolean::new(
                                name,
                                vr,
                                desc,
                                Causality::Input,
                                Variability::Discrete,
                                Some(vec![start != 0.0]),
                                None,
                            ),
                            Kind::Output(_) => FmiBoolean::new(
                                name,
                                vr,
                                desc,
                                Causality::Output,
                                Variability::Discrete,
                                None,
                                None,
                            ),
                            // No Boolean parameters in the table.
                            Kind::Fixed { .. } | Kind::Tunable => continue,
                        };
                        if matches!(var.kind, Kind::Output(_)) {
                            model_structure.unknowns.push(VariableDependency::Output(
                                Fmi3Unknown {
                                    value_reference: vr,
                                    ..Default::default()
                                },
                            ));
                        }
                        AppendToModelVariables::append_to_variables(v, variables);
                        continue;
                    }
                    Some(Var::Axis { axis, var }) => {
                        let name = format!("{pre}{}.{}", AXIS_NAMES[axis], var.name);
                        let desc = Some(var.description.to_string());
                        let mut v = match var.kind {
                            Kind::Input => FmiFloat64::new(
                                name,
                                vr,
                                desc,
                                Causality::Input,
                                Variability::Continuous,
                                Some(vec![start]),
                                None,
                            ),
                            Kind::Output(_) => FmiFloat64::new(
                                name,
                                vr,
                                desc,
                                Causality::Output,
                                Variability::Continuous,
                                None,
                                None,
                            ),
                            Kind::Fixed { .. } => FmiFloat64::new(
                                name,
                                vr,
                                desc,
                                Causality::Parameter,
                                Variability::Fixed,
                                Some(vec![start]),
                                Some(Initial::Exact),
                            ),
                            Kind::Tunable => FmiFloat64::new(
                                name,
                                vr,
                                desc,
                                Causality::Parameter,
                                Variability::Tunable,
                                Some(vec![start]),
                                Some(Initial::Exact),
                            ),
                        };
                        if matches!(var.kind, Kind::Output(_)) {
                            model_structure.unknowns.push(VariableDependency::Output(
                                Fmi3Unknown {
                                    value_reference: vr,
                                    ..Default::default()
                                },
                            ));
                        }
                        v.declared_type = Some(var.quantity.type_name().into());
                        v.min = var.min;
                        v.max = var.max;
                        v
                    }
                    None => continue,
                };
            if v.description.as_deref() == Some("") {
                v.description = None;
            }
            AppendToModelVariables::append_to_variables(v, variables);
        }
        // InitialUnknowns after all Outputs (schema order); outputs are initial="calculated".
        for i in 0..N_VARS {
            if let Some(Var::Axis { var, .. }) = vars::var(i) {
                if matches!(var.kind, Kind::Output(_)) {
                    model_structure
                        .unknowns
                        .push(VariableDependency::InitialUnknown(Fmi3Unknown {
                            value_reference: vr_offset + i as u32,
                            ..Default::default()
                        }));
                }
            }
        }
        N_VARS as u32
    }

    fn set_start_values(&mut self) {
        self.set_start_values_impl();
    }

    /// FMI 3.0 rules (section 2.3.2, state machine): outputs are never set; fixed parameters
    /// only in Instantiated / Initialization Mode; tunable parameters and inputs also in
    /// Step / Event Mode; nothing once terminated.
    fn validate_variable_setting(
        vr: binding::fmi3ValueReference,
        state: &ModelState,
    ) -> Result<(), &'static str> {
        let before_init = matches!(
            state,
            ModelState::Instantiated | ModelState::InitializationMode
        );
        let running = matches!(state, ModelState::StepMode | ModelState::EventMode);
        match vars::var(vr as usize) {
            None => Err("unknown value reference"),
            Some(Var::Substep) => {
                if before_init {
                    Ok(())
                } else {
                    Err("fixed parameter: settable only before exitInitializationMode")
                }
            }
            Some(Var::Axis { var, .. }) => match var.kind {
                Kind::Output(_) => Err("outputs cannot be set"),
                Kind::Fixed { .. } if before_init => Ok(()),
                Kind::Fixed { .. } => {
                    Err("fixed parameter: settable only before exitInitializationMode")
                }
                Kind::Tunable | Kind::Input if before_init || running => Ok(()),
                Kind::Tunable | Kind::Input => Err("not settable in this state"),
            },
        }
    }
}

impl ModelGetSet<RigFmu> for RigFmu {
    const FIELD_COUNT: usize = N_VARS;

    /// RT-safe.
    fn get_float64(
        &self,
        vr: binding::fmi3ValueReference,
        values: &mut [f64],
        _context: &dyn Context<RigFmu>,
    ) -> Result<usize, Fmi3Error> {
        if vars::data_type(vr as usize) != Some(DataType::Float64) {
            return Err(Fmi3Error::Error);
        }
        let v = self.values.get(vr as usize).ok_or(Fmi3Error::Error)?;
        let out = values.first_mut().ok_or(Fmi3Error::Error)?;
        *out = *v;
        Ok(1)
    }

    /// RT-safe.
    fn get_boolean(
        &self,
        vr: binding::fmi3ValueReference,
        values: &mut [bool],
        _context: &dyn Context<RigFmu>,
    ) -> Result<usize, Fmi3Error> {
        if vars::data_type(vr as usize) != Some(DataType::Boolean) {
            return Err(Fmi3Error::Error);
        }
        let v = self.values.get(vr as usize).ok_or(Fmi3Error::Error)?;
        let out = values.first_mut().ok_or(Fmi3Error::Error)?;
        *out = *v != 0.0;
        Ok(1)
    }

    /// The state rules are checked before by `validate_variable_setting`. RT-safe.
    fn set_boolean(
        &mut self,
        vr: binding::fmi3ValueReference,
        values: &[bool],
        _context: &dyn Context<RigFmu>,
    ) -> Result<usize, Fmi3Error> {
        let index = vr as usize;
        let value = *values.first().ok_or(Fmi3Error::Error)?;
        if vars::data_type(index) != Some(DataType::Boolean) {
            return Err(Fmi3Error::Error);
        }
        self.values[index] = if value { 1.0 } else { 0.0 };
        Ok(1)
    }

    /// Range-checked; the state rules are checked before by `validate_variable_setting`.
    /// RT-safe (logging aside).
    fn set_float64(
        &mut self,
        vr: binding::fmi3ValueReference,
        values: &[f64],
        context: &dyn Context<RigFmu>,
    ) -> Result<usize, Fmi3Error> {
        let index = vr as usize;
        let value = *values.first().ok_or(Fmi3Error::Error)?;
        if vars::data_type(index) != Some(DataType::Float64) {
            return Err(Fmi3Error::Error);
        }
        if !vars::in_range(index, value) {
            return Err(log_error(
                context,
                format_args!("value {value} out of range for value reference {}", vr + 1),
            ));
        }
        self.values[index] = value;
        Ok(1)
    }
}

impl ModelGetSetStates for RigFmu {
    // Co-simulation only: the FMU integrates internally and exposes no continuous states.
    const NUM_STATES: usize = 0;

    fn get_continuous_states(&self, _states: &mut [f64]) -> Result<(), Fmi3Error> {
        Ok(())
    }

    fn set_continuous_states(&mut self, _states: &[f64]) -> Result<(), Fmi3Error> {
        Ok(())
    }

    fn get_continuous_state_derivatives(
        &mut self,
        _derivatives: &mut [f64],
    ) -> Result<(), Fmi3Error> {
        Ok(())
    }
}

impl UserModel for RigFmu {
    type LoggingCategory = DefaultLoggingCategory;

    /// Builds the rig from the parameters (validated by rig-physics: an invalid combination,
    /// e.g. an unstable substep, fails `fmi3ExitInitializationMode`). Not RT-safe.
    fn configurate(&mut self, context: &dyn Context<Self>) -> Result<(), Fmi3Error> {
        let rig = Rig::new(self.rig_params())
            .map_err(|e| log_error(context, format_args!("invalid rig parameters: {e}")))?;
        self.rig = Some(rig);
        self.applied = [AppliedLoad::None; AXES];
        self.start_time = context.time();
        self.apply_loads(context)?;
        self.apply_brakes();
        self.update_outputs();
        Ok(())
    }

    fn calculate_values(&mut self, _context: &dyn Context<Self>) -> Result<Fmi3Res, Fmi3Error> {
        self.update_outputs();
        Ok(Fmi3Res::OK)
    }

    /// Advances the rig to `t + h` with its own fixed substep, inputs held. The substep count
    /// comes from the distance between the rig's clock and the target, so a step size that
    /// is not a multiple of the substep does not make the two clocks drift apart. RT-safe
    /// except when a load changes (`Rig::set_load`) and when logging an error.
    fn do_step(
        &mut self,
        context: &mut dyn Context<Self>,
        current_communication_point: f64,
        communication_step_size: f64,
        _no_set_fmu_state_prior_to_current_point: bool,
    ) -> Result<CSDoStepResult, Fmi3Error> {
        let h = communication_step_size;
        if !h.is_finite() || h < 0.0 || !current_communication_point.is_finite() {
            return Err(log_error(
                context,
                format_args!("invalid step t = {current_communication_point}, h = {h}"),
            ));
        }
        self.apply_loads(context)?;
        self.apply_brakes();
        let mut commands = [0.0; AXES];
        for (a, c) in commands.iter_mut().enumerate() {
            *c = self.values[vars::index(a, ax::I_CMD)];
        }
        let target = current_communication_point + h;
        let Some(rig) = self.rig.as_mut() else {
            return Err(log_error(context, format_args!("no rig: not initialized")));
        };
        let dt = (target - self.start_time - rig.time()).max(0.0);
        rig.advance(dt, &commands)
            .map_err(|e| log_error(context, format_args!("do_step: {e}")))?;
        self.update_outputs();
        context.set_time(target);
        Ok(CSDoStepResult::completed(target))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn start_values_are_the_rig_physics_defaults() {
        let m = RigFmu::default();
        let p = m.rig_params();
        assert_eq!(p, RigParams::default());
    }

    #[test]
    fn setting_rules_follow_the_state() {
        let kt = vars::index(0, 3) as u32;
        let out = vars::index(0, 13) as u32;
        let cmd = vars::index(0, ax::I_CMD) as u32;
        let mass = vars::index(1, ax::LOAD_MASS) as u32;
        for s in [ModelState::Instantiated, ModelState::InitializationMode] {
            assert!(RigFmu::validate_variable_setting(kt, &s).is_ok());
            assert!(RigFmu::validate_variable_setting(out, &s).is_err());
        }
        let step = ModelState::StepMode;
        assert!(RigFmu::validate_variable_setting(kt, &step).is_err());
        assert!(RigFmu::validate_variable_setting(SUBSTEP as u32, &step).is_err());
        assert!(RigFmu::validate_variable_setting(cmd, &step).is_ok());
        assert!(RigFmu::validate_variable_setting(mass, &step).is_ok());
        assert!(RigFmu::validate_variable_setting(cmd, &ModelState::Terminated).is_err());
        assert!(RigFmu::validate_variable_setting(N_VARS as u32, &step).is_err());
    }

    #[test]
    fn rope_and_force_on_one_axis_are_refused() {
        assert!(wanted_load(1.0, 2.0).is_err());
        assert_eq!(wanted_load(1.0, 0.0), Ok(AppliedLoad::Rope(1.0)));
        assert_eq!(wanted_load(0.0, -3.0), Ok(AppliedLoad::Force(-3.0)));
        assert_eq!(wanted_load(0.0, 0.0), Ok(AppliedLoad::None));
    }

    #[test]
    fn metadata_lists_every_variable_with_type() {
        let md = <RigFmu as Model>::build_toplevel_metadata();
        // time + all variables
        assert_eq!(md.model_variables.len(), N_VARS + 1);
        let xml = fmi::schema::serialize(&md.model_variables, false).unwrap();
        assert!(xml.contains("name=\"X.kt\""));
        assert!(xml.contains("name=\"Y.f_sensor\""));
        assert!(xml.contains("declaredType=\"TorqueConstant\""));
        let outputs = md
            .model_structure
            .unknowns
            .iter()
            .filter(|u| matches!(u, VariableDependency::Output(_)))
            .count();
        assert_eq!(outputs, AXES * 8);
        assert!(xml.contains("<Boolean name=\"X.brake\""));
        assert!(xml.contains("name=\"Y.brake_engaged\""));
        assert!(xml.contains("name=\"X.brake_holding_torque\""));
    }

    #[test]
    fn brake_input_reaches_the_rig_and_types_are_checked() {
        let mut m = RigFmu::default();
        m.rig = Some(Rig::new(m.rig_params()).unwrap());
        let brake = vars::index(1, ax::BRAKE);
        m.values[brake] = 1.0;
        m.apply_brakes();
        let rig = m.rig.as_ref().unwrap();
        assert!(!rig.brake_engaged(0).unwrap());
        assert!(rig.brake_engaged(1).unwrap());
        assert_eq!(vars::data_type(brake), Some(DataType::Boolean));
        assert_eq!(
            vars::data_type(vars::index(0, ax::TAU_BRAKE)),
            Some(DataType::Float64)
        );
    }

    #[test]
    fn brake_parameters_start_at_the_rig_physics_defaults() {
        let m = RigFmu::default();
        let d = rig_physics::AxisParams::default();
        let k = vars::index(1, ax::BRAKE_HOLDING_TORQUE);
        assert_eq!(m.values[k], d.brake_holding_torque_nm);
        assert_eq!(m.values[k + 1], d.brake_kinetic_fraction);
        assert_eq!(m.values[vars::index(0, ax::BRAKE)], 0.0);
    }
}
