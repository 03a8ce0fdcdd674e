//! target-rt's built-in impedance law exported as an FMI 3.0 co-simulation FMU, the example
//! of a controller FMU written in Rust (docs/controllers.md). Per axis (x, y):
//!
//! `tau = K (theta_ref - theta) + D (omega_ref - omega) - G sin(theta)`, `|tau| <= tau_max`
//!
//! (`-G sin(theta)` is the holding torque against the load torque `tau_g = -G sin(theta)` of
//! the upright rocker, target-rt's gravity convention.)
//!
//! Inputs `x_theta`, `x_omega`, `x_theta_ref`, `x_omega_ref` (and `y_...`), outputs `x_tau`,
//! `y_tau`: the names target-rt maps without a mapping file. `stiffness` and `damping` are
//! tunable, `gravity_ff` and `torque_limit` fixed. Each `fmi3DoStep` computes the outputs
//! from the inputs set before it (a direct feedthrough sampled once per cycle), as the
//! built-in controller does. The model is plain arithmetic on `f64` fields: nothing in it can
//! panic. Build the `.fmu` with `scripts/fmu/build_controller.sh`.

use fmi::fmi3::Fmi3Error;
use fmi_export::fmi3::{CSDoStepResult, Context, DefaultLoggingCategory, UserModel};
use fmi_export::FmuModel;

/// The impedance controller for two axes.
#[derive(FmuModel, Debug)]
#[model(model_exchange = false, co_simulation = true, user_model = false)]
pub struct ImpedanceFmu {
    /// Stiffness K (N·m/rad).
    #[variable(causality = Parameter, variability = Tunable, start = 200.0)]
    pub stiffness: f64,
    /// Damping D (N·m·s/rad).
    #[variable(causality = Parameter, variability = Tunable, start = 20.0)]
    pub damping: f64,
    /// Gravity feedforward G (N·m): adds the holding torque `-G sin(theta)`.
    #[variable(causality = Parameter, variability = Fixed, start = 10.59 * 1.02)]
    pub gravity_ff: f64,
    /// Torque limit (N·m).
    #[variable(causality = Parameter, variability = Fixed, start = 100.0)]
    pub torque_limit: f64,
    /// Measured joint angle of X (rad).
    #[variable(causality = Input, start = 0.0)]
    pub x_theta: f64,
    /// Measured joint velocity of X (rad/s).
    #[variable(causality = Input, start = 0.0)]
    pub x_omega: f64,
    /// Reference joint angle of X (rad).
    #[variable(causality = Input, start = 0.0)]
    pub x_theta_ref: f64,
    /// Reference joint velocity of X (rad/s).
    #[variable(causality = Input, start = 0.0)]
    pub x_omega_ref: f64,
    /// Measured joint angle of Y (rad).
    #[variable(causality = Input, start = 0.0)]
    pub y_theta: f64,
    /// Measured joint velocity of Y (rad/s).
    #[variable(causality = Input, start = 0.0)]
    pub y_omega: f64,
    /// Reference joint angle of Y (rad).
    #[variable(causality = Input, start = 0.0)]
    pub y_theta_ref: f64,
    /// Reference joint velocity of Y (rad/s).
    #[variable(causality = Input, start = 0.0)]
    pub y_omega_ref: f64,
    /// Joint torque command of X (N·m). `initial = Exact`: 0 until the first `fmi3DoStep`
    /// (the law runs in the step), so it is no initial unknown and may carry the start value.
    #[variable(causality = Output, initial = Exact, start = 0.0)]
    pub x_tau: f64,
    /// Joint torque command of Y (N·m). `initial = Exact`: 0 until the first `fmi3DoStep`
    /// (the law runs in the step), so it is no initial unknown and may carry the start value.
    #[variable(causality = Output, initial = Exact, start = 0.0)]
    pub y_tau: f64,
}

impl Default for ImpedanceFmu {
    fn default() -> Self {
        Self {
            stiffness: 200.0,
            damping: 20.0,
            gravity_ff: 10.59 * 1.02,
            torque_limit: 100.0,
            x_theta: 0.0,
            x_omega: 0.0,
            x_theta_ref: 0.0,
            x_omega_ref: 0.0,
            y_theta: 0.0,
            y_omega: 0.0,
            y_theta_ref: 0.0,
            y_omega_ref: 0.0,
            x_tau: 0.0,
            y_tau: 0.0,
        }
    }
}

impl ImpedanceFmu {
    /// One axis' torque command (N·m) from its angle (rad), velocity (rad/s) and their
    /// references, clamped to `±torque_limit`. RT-safe: arithmetic only.
    pub fn law(&self, theta: f64, omega: f64, theta_ref: f64, omega_ref: f64) -> f64 {
        let tau = self.stiffness * (theta_ref - theta) + self.damping * (omega_ref - omega)
            - self.gravity_ff * theta.sin();
        let lim = self.torque_limit.abs();
        tau.clamp(-lim, lim)
    }
}

impl UserModel for ImpedanceFmu {
    type LoggingCategory = DefaultLoggingCategory;

    fn do_step(
        &mut self,
        context: &mut dyn Context<Self>,
        current_communication_point: f64,
        communication_step_size: f64,
        _no_set_fmu_state_prior_to_current_point: bool,
    ) -> Result<CSDoStepResult, Fmi3Error> {
        self.x_tau = self.law(
            self.x_theta,
            self.x_omega,
            self.x_theta_ref,
            self.x_omega_ref,
        );
        self.y_tau = self.law(
            self.y_theta,
            self.y_omega,
            self.y_theta_ref,
            self.y_omega_ref,
        );
        let t = current_communication_point + communication_step_size;
        context.set_time(t);
        Ok(CSDoStepResult::completed(t))
    }
}

/// The exported FMI 3.0 C API (symbols `fmi3*`).
#[allow(clippy::missing_safety_doc, missing_docs, unused_unsafe)]
mod ffi {
    use super::ImpedanceFmu;
    fmi_export::export_fmu!(ImpedanceFmu);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn law_matches_the_builtin_impedance_form() {
        let m = ImpedanceFmu::default();
        let g = 10.59 * 1.02;
        let tau = m.law(0.1, 0.2, 0.15, 0.0);
        let want = 200.0 * 0.05 - 20.0 * 0.2 - g * 0.1f64.sin();
        assert!((tau - want).abs() < 1e-12);
        assert_eq!(m.law(0.0, 0.0, 10.0, 0.0), 100.0);
    }
}
