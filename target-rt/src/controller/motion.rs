//! The built-in position and velocity controllers: examples of [`CommandKind::Position`]
//! (CSP) and [`CommandKind::Velocity`] (CSV). The drive closes the inner loops; the
//! application around them applies the same envelope as to torque (docs/safety.md).
//!
//! Their parameters are the cascade's `kp_pos` (the CSV loop's gain) and `gravity_ff` (the
//! amplitude of the holding torque fed forward through 0x60B2).

use super::{
    check_axes, AxisCommand, CommandKind, Controller, ControllerConfig, ControllerError,
    ControllerFault, CycleInput,
};
use crate::control::holding_torque;
use crate::params::AppParams;

/// CSP pass-through: position = `theta_ref`, velocity feed-forward = `omega_ref`, torque
/// feed-forward = the holding torque `-gravity_ff sin(theta)`. The start is bumpless because
/// the reference is (the blend starts at the measured pose, at rest).
#[derive(Debug, Clone, Copy, Default)]
pub struct CspPassThrough {
    gravity_ff: f64,
}

impl Controller for CspPassThrough {
    fn name(&self) -> &'static str {
        "csp"
    }

    fn try_clone(&self) -> Option<Box<dyn Controller>> {
        Some(Box::new(*self))
    }

    fn configure(&mut self, cfg: &ControllerConfig<'_>) -> Result<(), ControllerError> {
        check_axes(cfg)?;
        self.gravity_ff = cfg.params.gains.gravity_ff;
        Ok(())
    }

    fn command_kind(&self) -> CommandKind {
        CommandKind::Position {
            velocity_ff: true,
            torque_ff: true,
        }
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
            *o = AxisCommand::Position {
                position: a.theta_ref,
                velocity_ff: a.omega_ref,
                torque_ff: holding_torque(self.gravity_ff, a.theta),
            };
        }
        Ok(())
    }

    /// RT-safe.
    fn stop(&mut self) {}

    /// RT-safe.
    fn apply_params(&mut self, params: &AppParams) -> Result<(), ControllerFault> {
        self.gravity_ff = params.gains.gravity_ff;
        Ok(())
    }
}

/// CSV position loop: velocity = `omega_ref + kp_pos (theta_ref - theta)`, torque
/// feed-forward = the holding torque `-gravity_ff sin(theta)` (0x60B2).
#[derive(Debug, Clone, Copy, Default)]
pub struct CsvPosition {
    kp_pos: f64,
    gravity_ff: f64,
}

impl CsvPosition {
    fn set(&mut self, p: &AppParams) {
        self.kp_pos = p.gains.kp_pos;
        self.gravity_ff = p.gains.gravity_ff;
    }
}

impl Controller for CsvPosition {
    fn name(&self) -> &'static str {
        "csv"
    }

    fn try_clone(&self) -> Option<Box<dyn Controller>> {
        Some(Box::new(*self))
    }

    fn configure(&mut self, cfg: &ControllerConfig<'_>) -> Result<(), ControllerError> {
        check_axes(cfg)?;
        self.set(cfg.params);
        Ok(())
    }

    fn command_kind(&self) -> CommandKind {
        CommandKind::Velocity { torque_ff: true }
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
            *o = AxisCommand::Velocity {
                velocity: a.omega_ref + self.kp_pos * (a.theta_ref - a.theta),
                torque_ff: holding_torque(self.gravity_ff, a.theta),
            };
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
    use crate::controller::{AxisInput, ControllerChoice};

    fn input(axes: &[AxisInput]) -> CycleInput<'_> {
        CycleInput {
            cycle: 0,
            t_run: 0.0,
            dt: 1e-3,
            lever_m: 0.3,
            axes,
        }
    }

    #[test]
    fn csp_passes_the_reference_through_with_gravity() {
        let p = AppParams::default();
        let cfg = ControllerConfig {
            axes: 1,
            period_s: 1e-3,
            params: &p,
        };
        let mut c = crate::controller::builtin(ControllerChoice::Csp, &cfg).unwrap();
        assert_eq!(
            c.command_kind().mode(),
            rig_cia402::ModeOfOperation::CyclicSyncPosition
        );
        let a = [AxisInput {
            fresh: true,
            theta: 0.3,
            theta_ref: 0.2,
            omega_ref: 0.05,
            ..AxisInput::default()
        }];
        let mut out = [AxisCommand::default()];
        c.step(&input(&a), &mut out).unwrap();
        let AxisCommand::Position {
            position,
            velocity_ff,
            torque_ff,
        } = out[0]
        else {
            panic!("{:?}", out[0]);
        };
        assert_eq!((position, velocity_ff), (0.2, 0.05));
        assert!((torque_ff - holding_torque(p.gains.gravity_ff, 0.3)).abs() < 1e-12);
        assert!(out[0].is_kind(c.command_kind()));
    }

    #[test]
    fn csv_is_a_position_p_loop_with_gravity() {
        let mut p = AppParams::default();
        p.gains.kp_pos = 10.0;
        let cfg = ControllerConfig {
            axes: 1,
            period_s: 1e-3,
            params: &p,
        };
        let mut c = crate::controller::builtin(ControllerChoice::Csv, &cfg).unwrap();
        assert_eq!(c.command_kind(), CommandKind::Velocity { torque_ff: true });
        let a = [AxisInput {
            fresh: true,
            theta: 0.1,
            theta_ref: 0.15,
            omega_ref: 0.02,
            ..AxisInput::default()
        }];
        let mut out = [AxisCommand::default()];
        c.step(&input(&a), &mut out).unwrap();
        let AxisCommand::Velocity {
            velocity,
            torque_ff,
        } = out[0]
        else {
            panic!("{:?}", out[0]);
        };
        assert!(
            (velocity - (0.02 + 10.0 * 0.05)).abs() < 1e-12,
            "{velocity}"
        );
        assert!((torque_ff - holding_torque(p.gains.gravity_ff, 0.1)).abs() < 1e-12);
        // A new gain online.
        p.gains.kp_pos = 0.0;
        c.apply_params(&p).unwrap();
        c.step(&input(&a), &mut out).unwrap();
        assert!(
            matches!(out[0], AxisCommand::Velocity { velocity, .. } if (velocity - 0.02).abs() < 1e-12)
        );
    }
}
