//! The rig physics of `rig-physics` exported as an FMI 3.0 co-simulation FMU.
//!
//! Two axes, `X` and `Y` (the default rig). Per axis: inputs `i_cmd` \[A\], `f_ext` \[N\] and
//! the Boolean `brake` (the holding brake); outputs `theta`, `omega`, `alpha`, `current`,
//! `f_true`, `f_sensor`, `tau_brake` and the Boolean `brake_engaged`; parameters `kt`,
//! `rotor_inertia`, `extra_inertia`, `tray_mass`, `fc_pos`, `fc_neg`, `fs_pos`, `fs_neg`, `b`,
//! `theta0`, `brake_holding_torque`, `brake_kinetic_fraction` (fixed) and `load_mass`
//! (tunable); plus the global fixed `substep` \[s\]. See [`vars::AXIS_VARS`] and `docs/fmu.md`.
//!
//! `fmi3DoStep` advances the same [`rig_physics::Rig`] the emulator runs, with its own fixed
//! substep. The FMI C functions (`export.rs`, derived from fmi-export's `export_fmu!` macro)
//! wrap every call in [`guard::ffi_guard`] so that no panic crosses the C boundary, and each has
//! exactly the FMI 3.0 header's `extern "C"` signature (checked at compile time by a test;
//! [`FMI3_FUNCTIONS`] lists them). Build the `.fmu` with `scripts/fmu/build.sh`.

pub mod guard;
mod model;
pub mod vars;

#[macro_use]
#[rustfmt::skip]
mod export;

pub use ffi::FMI3_FUNCTIONS;
pub use model::RigFmu;

/// The exported FMI 3.0 C API (symbols `fmi3*`).
#[allow(clippy::missing_safety_doc, missing_docs, unused_unsafe)]
mod ffi {
    use super::RigFmu;
    rig_export_fmu!(RigFmu);

    macro_rules! header_functions {
        ($($c:ident => $f:ident: $ty:ident,)*) => {
            /// The names of the 75 functions the FMI 3.0 headers declare (`fmi3FunctionTypes.h`),
            /// every one of which this library exports; `tests/symbols.rs` checks the built
            /// library's symbol table against it.
            pub const FMI3_FUNCTIONS: &[&str] = &[$(stringify!($c)),*];

            /// Every export has exactly the header's signature (bindgen's reading of the headers
            /// in `fmi::fmi3::binding`): assigning each exported function to the header's
            /// function-pointer type fails to compile on any difference in ABI, argument or
            /// return types.
            #[cfg(test)]
            #[test]
            fn exports_have_the_header_signatures() {
                use ::fmi::fmi3::binding::*;
                let mut checked = 0;
                $(let _: $ty = Some($f); checked += 1;)*
                assert_eq!(checked, FMI3_FUNCTIONS.len());
                assert_eq!(checked, 75, "the FMI 3.0 headers declare 75 functions");
            }
        };
    }

    header_functions! {
        fmi3GetVersion => fmi3_get_version: fmi3GetVersionTYPE,
        fmi3SetDebugLogging => fmi3_set_debug_logging: fmi3SetDebugLoggingTYPE,
        fmi3InstantiateModelExchange => fmi3_instantiate_model_exchange: fmi3InstantiateModelExchangeTYPE,
        fmi3InstantiateCoSimulation => fmi3_instantiate_co_simulation: fmi3InstantiateCoSimulationTYPE,
        fmi3InstantiateScheduledExecution => fmi3_instantiate_scheduled_execution: fmi3InstantiateScheduledExecutionTYPE,
        fmi3FreeInstance => fmi3_free_instance: fmi3FreeInstanceTYPE,
        fmi3EnterInitializationMode => fmi3_enter_initialization_mode: fmi3EnterInitializationModeTYPE,
        fmi3ExitInitializationMode => fmi3_exit_initialization_mode: fmi3ExitInitializationModeTYPE,
        fmi3EnterEventMode => fmi3_enter_event_mode: fmi3EnterEventModeTYPE,
        fmi3Terminate => fmi3_terminate: fmi3TerminateTYPE,
        fmi3Reset => fmi3_reset: fmi3ResetTYPE,
        fmi3GetFloat32 => fmi3_get_float32: fmi3GetFloat32TYPE,
        fmi3GetFloat64 => fmi3_get_float64: fmi3GetFloat64TYPE,
        fmi3GetInt8 => fmi3_get_int8: fmi3GetInt8TYPE,
        fmi3GetUInt8 => fmi3_get_u_int8: fmi3GetUInt8TYPE,
        fmi3GetInt16 => fmi3_get_int16: fmi3GetInt16TYPE,
        fmi3GetUInt16 => fmi3_get_u_int16: fmi3GetUInt16TYPE,
        fmi3GetInt32 => fmi3_get_int32: fmi3GetInt32TYPE,
        fmi3GetUInt32 => fmi3_get_u_int32: fmi3GetUInt32TYPE,
        fmi3GetInt64 => fmi3_get_int64: fmi3GetInt64TYPE,
        fmi3GetUInt64 => fmi3_get_u_int64: fmi3GetUInt64TYPE,
        fmi3GetBoolean => fmi3_get_boolean: fmi3GetBooleanTYPE,
        fmi3GetString => fmi3_get_string: fmi3GetStringTYPE,
        fmi3GetBinary => fmi3_get_binary: fmi3GetBinaryTYPE,
        fmi3GetClock => fmi3_get_clock: fmi3GetClockTYPE,
        fmi3SetFloat32 => fmi3_set_float32: fmi3SetFloat32TYPE,
        fmi3SetFloat64 => fmi3_set_float64: fmi3SetFloat64TYPE,
        fmi3SetInt8 => fmi3_set_int8: fmi3SetInt8TYPE,
        fmi3SetUInt8 => fmi3_set_u_int8: fmi3SetUInt8TYPE,
        fmi3SetInt16 => fmi3_set_int16: fmi3SetInt16TYPE,
        fmi3SetUInt16 => fmi3_set_u_int16: fmi3SetUInt16TYPE,
        fmi3SetInt32 => fmi3_set_int32: fmi3SetInt32TYPE,
        fmi3SetUInt32 => fmi3_set_u_int32: fmi3SetUInt32TYPE,
        fmi3SetInt64 => fmi3_set_int64: fmi3SetInt64TYPE,
        fmi3SetUInt64 => fmi3_set_u_int64: fmi3SetUInt64TYPE,
        fmi3SetBoolean => fmi3_set_boolean: fmi3SetBooleanTYPE,
        fmi3SetString => fmi3_set_string: fmi3SetStringTYPE,
        fmi3SetBinary => fmi3_set_binary: fmi3SetBinaryTYPE,
        fmi3SetClock => fmi3_set_clock: fmi3SetClockTYPE,
        fmi3GetNumberOfVariableDependencies => fmi3_get_number_of_variable_dependencies: fmi3GetNumberOfVariableDependenciesTYPE,
        fmi3GetVariableDependencies => fmi3_get_variable_dependencies: fmi3GetVariableDependenciesTYPE,
        fmi3GetFMUState => fmi3_get_fmu_state: fmi3GetFMUStateTYPE,
        fmi3SetFMUState => fmi3_set_fmu_state: fmi3SetFMUStateTYPE,
        fmi3FreeFMUState => fmi3_free_fmu_state: fmi3FreeFMUStateTYPE,
        fmi3SerializedFMUStateSize => fmi3_serialized_fmu_state_size: fmi3SerializedFMUStateSizeTYPE,
        fmi3SerializeFMUState => fmi3_serialize_fmu_state: fmi3SerializeFMUStateTYPE,
        fmi3DeserializeFMUState => fmi3_deserialize_fmu_state: fmi3DeserializeFMUStateTYPE,
        fmi3GetDirectionalDerivative => fmi3_get_directional_derivative: fmi3GetDirectionalDerivativeTYPE,
        fmi3GetAdjointDerivative => fmi3_get_adjoint_derivative: fmi3GetAdjointDerivativeTYPE,
        fmi3EnterConfigurationMode => fmi3_enter_configuration_mode: fmi3EnterConfigurationModeTYPE,
        fmi3ExitConfigurationMode => fmi3_exit_configuration_mode: fmi3ExitConfigurationModeTYPE,
        fmi3GetIntervalDecimal => fmi3_get_interval_decimal: fmi3GetIntervalDecimalTYPE,
        fmi3GetIntervalFraction => fmi3_get_interval_fraction: fmi3GetIntervalFractionTYPE,
        fmi3GetShiftDecimal => fmi3_get_shift_decimal: fmi3GetShiftDecimalTYPE,
        fmi3GetShiftFraction => fmi3_get_shift_fraction: fmi3GetShiftFractionTYPE,
        fmi3SetIntervalDecimal => fmi3_set_interval_decimal: fmi3SetIntervalDecimalTYPE,
        fmi3SetIntervalFraction => fmi3_set_interval_fraction: fmi3SetIntervalFractionTYPE,
        fmi3SetShiftDecimal => fmi3_set_shift_decimal: fmi3SetShiftDecimalTYPE,
        fmi3SetShiftFraction => fmi3_set_shift_fraction: fmi3SetShiftFractionTYPE,
        fmi3EvaluateDiscreteStates => fmi3_evaluate_discrete_states: fmi3EvaluateDiscreteStatesTYPE,
        fmi3UpdateDiscreteStates => fmi3_update_discrete_states: fmi3UpdateDiscreteStatesTYPE,
        fmi3EnterContinuousTimeMode => fmi3_enter_continuous_time_mode: fmi3EnterContinuousTimeModeTYPE,
        fmi3CompletedIntegratorStep => fmi3_completed_integrator_step: fmi3CompletedIntegratorStepTYPE,
        fmi3SetTime => fmi3_set_time: fmi3SetTimeTYPE,
        fmi3SetContinuousStates => fmi3_set_continuous_states: fmi3SetContinuousStatesTYPE,
        fmi3GetContinuousStateDerivatives => fmi3_get_continuous_state_derivatives: fmi3GetContinuousStateDerivativesTYPE,
        fmi3GetEventIndicators => fmi3_get_event_indicators: fmi3GetEventIndicatorsTYPE,
        fmi3GetContinuousStates => fmi3_get_continuous_states: fmi3GetContinuousStatesTYPE,
        fmi3GetNominalsOfContinuousStates => fmi3_get_nominals_of_continuous_states: fmi3GetNominalsOfContinuousStatesTYPE,
        fmi3GetNumberOfEventIndicators => fmi3_get_number_of_event_indicators: fmi3GetNumberOfEventIndicatorsTYPE,
        fmi3GetNumberOfContinuousStates => fmi3_get_number_of_continuous_states: fmi3GetNumberOfContinuousStatesTYPE,
        fmi3EnterStepMode => fmi3_enter_step_mode: fmi3EnterStepModeTYPE,
        fmi3GetOutputDerivatives => fmi3_get_output_derivatives: fmi3GetOutputDerivativesTYPE,
        fmi3DoStep => fmi3_do_step: fmi3DoStepTYPE,
        fmi3ActivateModelPartition => fmi3_activate_model_partition: fmi3ActivateModelPartitionTYPE,
    }
}
