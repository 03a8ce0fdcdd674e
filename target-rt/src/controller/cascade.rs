//! The default controller: per axis the position P / velocity PI cascade of
//! [`crate::control`] with gravity feedforward.

use super::{
    check_axes, AxisCommand, Controller, ControllerConfig, ControllerError, ControllerFault,
    CycleInput, MAX_AXES,
};
use crate::control::{ControlGains, JointController};
use crate::params::AppParams;

/// Position P cascaded with velocity PI (`kp_pos`, `kv`, `ki`, `gravity_ff`, `torque_limit`).
#[derive(Debug, Clone, Default)]
pub struct Cascade {
    gains: ControlGains,
    joints: [JointController; MAX_AXES],
}

impl Cascade {
    /// The joint torque for one axis, `(theta_ref, omega_ref)` overriding the input's
    /// reference (the admittance controller's inner loop). RT-safe.
    pub(crate) fn axis_torque(
        &mut self,
        axis: usize,
        a: &super::AxisInput,
        theta_ref: f64,
        omega_ref: f64,
        dt: f64,
    ) -> f64 {
        match self.joints.get_mut(axis) {
            Some(j) => {
                j.step(&self.gains, a.theta, a.omega, theta_ref, omega_ref, dt)
                    .torque
            }
            None => 0.0,
        }
    }

    /// Sets the gains. RT-safe.
    pub(crate) fn set_gains(&mut self, gains: ControlGains) {
        self.gains = gains;
    }

    /// Integrators at the holding torque less the feedforward, so that the first command is
    /// the holding torque. RT-safe.
    pub(crate) fn start_at_hold(&mut self, input: &CycleInput<'_>) {
        self.reset();
        for (j, a) in self.joints.iter_mut().zip(input.axes.iter()) {
            if a.fresh && a.hold_torque.is_finite() {
                j.preset(
                    a.hold_torque - crate::control::holding_torque(self.gains.gravity_ff, a.theta),
                );
            }
        }
    }

    /// Clears every integrator. RT-safe.
    pub(crate) fn reset(&mut self) {
        for j in self.joints.iter_mut() {
            j.reset();
        }
    }
}

impl Controller for Cascade {
    fn name(&self) -> &'static str {
        "cascade"
    }

    fn try_clone(&self) -> Option<Box<dyn Controller>> {
        Some(Box::new(self.clone()))
    }

    fn configure(&mut self, cfg: &ControllerConfig<'_>) -> Result<(), ControllerError> {
        check_axes(cfg)?;
        self.gains = cfg.params.gains;
        self.reset();
        Ok(())
    }

    /// RT-safe.
    fn start(&mut self, input: &CycleInput<'_>) {
        self.start_at_hold(input);
    }

    /// RT-safe.
    fn step(
        &mut self,
        input: &CycleInput<'_>,
        out: &mut [AxisCommand],
    ) -> Result<(), ControllerFault> {
        for (i, (a, o)) in input.axes.iter().zip(out.iter_mut()).enumerate() {
            if a.fresh {
                *o =
                    AxisCommand::Torque(self.axis_torque(i, a, a.theta_ref, a.omega_ref, input.dt));
            }
        }
        Ok(())
    }

    /// RT-safe.
    fn stop(&mut self) {
        self.reset();
    }

    /// RT-safe.
    fn apply_params(&mut self, params: &AppParams) -> Result<(), ControllerFault> {
        self.gains = params.gains;
        Ok(())
    }
}
