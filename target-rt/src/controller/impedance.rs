//! Joint impedance: a virtual spring and damper between the arm and the reference,
//! `tau = K (theta_ref - theta) + D (omega_ref - omega) - G sin(theta)`, limited to
//! `torque_limit`. Stateless; the arm is as stiff as `imp_stiffness`, so a push deflects it
//! by `tau_ext / K` (no integral action to fight the patient). `-G sin(theta)` is the holding
//! torque ([`crate::control::holding_torque`], `G = gravity_ff`).

use serde::{Deserialize, Serialize};

use super::{
    check_axes, AxisCommand, Controller, ControllerConfig, ControllerError, ControllerFault,
    CycleInput,
};
use crate::params::AppParams;

/// Impedance gains (joint side).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ImpedanceGains {
    /// Stiffness K (N·m/rad).
    pub stiffness: f64,
    /// Damping D (N·m·s/rad).
    pub damping: f64,
}

impl Default for ImpedanceGains {
    fn default() -> Self {
        Self {
            stiffness: 200.0,
            damping: 20.0,
        }
    }
}

/// The impedance law (`imp_stiffness`, `imp_damping`, with `gravity_ff` and `torque_limit`).
#[derive(Debug, Clone, Copy, Default)]
pub struct Impedance {
    gains: ImpedanceGains,
    gravity_ff: f64,
    torque_limit: f64,
}

impl Impedance {
    /// The law for one axis. RT-safe.
    pub fn torque(&self, theta: f64, omega: f64, theta_ref: f64, omega_ref: f64) -> f64 {
        let tau = self.gains.stiffness * (theta_ref - theta)
            + self.gains.damping * (omega_ref - omega)
            + crate::control::holding_torque(self.gravity_ff, theta);
        let limit = self.torque_limit.abs();
        tau.clamp(-limit, limit)
    }

    fn set(&mut self, p: &AppParams) {
        self.gains = p.impedance;
        self.gravity_ff = p.gains.gravity_ff;
        self.torque_limit = p.gains.torque_limit;
    }
}

impl Controller for Impedance {
    fn name(&self) -> &'static str {
        "impedance"
    }

    fn try_clone(&self) -> Option<Box<dyn Controller>> {
        Some(Box::new(*self))
    }

    fn configure(&mut self, cfg: &ControllerConfig<'_>) -> Result<(), ControllerError> {
        check_axes(cfg)?;
        self.set(cfg.params);
        Ok(())
    }

    /// RT-safe.
    fn start(&mut self, _input: &CycleInput<'_>) {}

    /// RT-safe.
    fn step(
        &mut self,
        input: &CycleInput<'_>,
        out: &mut [AxisCommand],
    ) -> Result<(), ControllerFault> {
        for (a, o) in input.axes.iter().zip(out.iter_mut()) {
            if a.fresh {
                *o = AxisCommand::Torque(self.torque(a.theta, a.omega, a.theta_ref, a.omega_ref));
            }
        }
        Ok(())
    }

    /// RT-safe.
    fn stop(&mut self) {}

    /// RT-safe.
    fn apply_params(&mut self, params: &AppParams) -> Result<(), ControllerFault> {
        self.set(params);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spring_damper_and_limit() {
        let mut p = AppParams::default();
        p.gains.gravity_ff = 0.0;
        p.gains.torque_limit = 10.0;
        p.impedance = ImpedanceGains {
            stiffness: 100.0,
            damping: 5.0,
        };
        let mut c = Impedance::default();
        c.set(&p);
        assert!((c.torque(0.0, 0.0, 0.05, 0.0) - 5.0).abs() < 1e-12);
        assert!((c.torque(0.0, 1.0, 0.0, 0.0) + 5.0).abs() < 1e-12);
        assert_eq!(c.torque(0.0, 0.0, 1.0, 0.0), 10.0);
    }
}
