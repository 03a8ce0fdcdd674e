//! Admittance: the force estimate drives a virtual mass-damper-spring per axis,
//!
//! `M x'' + D x' + K x = tau_h`,  `tau_h = -L f_est` (the estimate opposes positive theta),
//!
//! and its state `(x, x')` offsets the reference that the cascade ([`super::Cascade`], gains
//! `kp_pos`, `kv`, `ki`) tracks: the patient pushes, the robot follows, and a steady push
//! `f` deflects the arm by `-L f / K`. Backward Euler, so any positive M, D, K are stable at
//! any period. The offset is clipped to `adm_max_offset`; forces within `adm_deadband` of
//! zero are ignored (estimate noise does not make the arm drift). The state holds while an
//! axis is stale and for the cycle its observers restart.

use serde::{Deserialize, Serialize};

use super::{
    AxisCommand, Cascade, Controller, ControllerConfig, ControllerError, ControllerFault,
    CycleInput, MAX_AXES,
};
use crate::params::AppParams;

/// The virtual dynamics (joint side).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AdmittanceParams {
    /// Virtual inertia M (kg·m²).
    pub mass: f64,
    /// Virtual damping D (N·m·s/rad).
    pub damping: f64,
    /// Virtual stiffness K (N·m/rad); 0 = no spring (the arm stays where it was pushed).
    pub stiffness: f64,
    /// Largest offset from the reference (rad).
    pub max_offset: f64,
    /// Forces of at most this magnitude count as zero (N).
    pub deadband: f64,
}

impl Default for AdmittanceParams {
    fn default() -> Self {
        Self {
            mass: 2.0,
            damping: 60.0,
            stiffness: 120.0,
            max_offset: 0.3,
            deadband: 0.5,
        }
    }
}

/// One axis of the virtual dynamics.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AdmittanceState {
    /// Offset x (rad).
    pub x: f64,
    /// Offset velocity x' (rad/s).
    pub v: f64,
}

impl AdmittanceState {
    /// One backward-Euler step with the human torque `tau` (N·m). RT-safe.
    pub fn step(&mut self, p: &AdmittanceParams, tau: f64, dt: f64) {
        let m = p.mass.max(1e-6);
        let den = m / dt + p.damping.max(0.0) + p.stiffness.max(0.0) * dt;
        self.v = (m / dt * self.v + tau - p.stiffness.max(0.0) * self.x) / den;
        self.x += dt * self.v;
        let lim = p.max_offset.abs();
        if self.x.abs() > lim {
            self.x = self.x.clamp(-lim, lim);
            self.v = 0.0;
        }
    }
}

/// The admittance controller (`adm_*` parameters, the cascade's gains for the inner loop).
#[derive(Debug, Clone, Default)]
pub struct Admittance {
    params: AdmittanceParams,
    inner: Cascade,
    state: [AdmittanceState; MAX_AXES],
}

impl Admittance {
    /// The virtual dynamics' state of `axis`.
    pub fn state(&self, axis: usize) -> Option<AdmittanceState> {
        self.state.get(axis).copied()
    }
}

/// The human torque the estimate stands for, with the deadband. RT-safe.
fn human_torque(f_est: f64, lever_m: f64, deadband: f64) -> f64 {
    let db = deadband.abs();
    let f = if f_est.abs() <= db {
        0.0
    } else {
        f_est - db.copysign(f_est)
    };
    -lever_m * f
}

impl Controller for Admittance {
    fn name(&self) -> &'static str {
        "admittance"
    }

    fn try_clone(&self) -> Option<Box<dyn Controller>> {
        Some(Box::new(self.clone()))
    }

    fn configure(&mut self, cfg: &ControllerConfig<'_>) -> Result<(), ControllerError> {
        self.inner.configure(cfg)?;
        self.params = cfg.params.admittance;
        self.state = Default::default();
        Ok(())
    }

    /// RT-safe.
    fn start(&mut self, input: &CycleInput<'_>) {
        self.inner.start_at_hold(input);
        self.state = Default::default();
    }

    /// RT-safe.
    fn step(
        &mut self,
        input: &CycleInput<'_>,
        out: &mut [AxisCommand],
    ) -> Result<(), ControllerFault> {
        for (i, (a, o)) in input.axes.iter().zip(out.iter_mut()).enumerate() {
            if !a.fresh {
                continue;
            }
            let Some(s) = self.state.get_mut(i) else {
                continue;
            };
            if !a.restarted && a.f_est.is_finite() {
                // The offset ramps in with the start blend.
                let tau = human_torque(a.f_est, input.lever_m, self.params.deadband)
                    * (1.0 - a.start_blend.clamp(0.0, 1.0));
                s.step(&self.params, tau, input.dt);
            }
            let (x, v) = (s.x, s.v);
            *o = AxisCommand::Torque(self.inner.axis_torque(
                i,
                a,
                a.theta_ref + x,
                a.omega_ref + v,
                input.dt,
            ));
        }
        Ok(())
    }

    /// RT-safe.
    fn stop(&mut self) {
        self.inner.stop();
        self.state = Default::default();
    }

    /// RT-safe.
    fn apply_params(&mut self, params: &AppParams) -> Result<(), ControllerFault> {
        self.params = params.admittance;
        self.inner.set_gains(params.gains);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_steady_push_deflects_by_tau_over_k() {
        let p = AdmittanceParams::default();
        let mut s = AdmittanceState::default();
        let tau = human_torque(20.0, 0.55, p.deadband);
        for _ in 0..20_000 {
            s.step(&p, tau, 1e-3);
        }
        let expect = -0.55 * (20.0 - p.deadband) / p.stiffness;
        assert!((s.x - expect).abs() < 1e-9, "{} vs {expect}", s.x);
        assert!(s.v.abs() < 1e-9);
    }

    #[test]
    fn offset_is_clipped_and_deadband_ignores_noise() {
        let p = AdmittanceParams {
            stiffness: 1.0,
            ..AdmittanceParams::default()
        };
        let mut s = AdmittanceState::default();
        for _ in 0..100_000 {
            s.step(&p, 50.0, 1e-3);
        }
        assert_eq!(s.x, p.max_offset);
        assert_eq!(human_torque(0.4, 0.55, 0.5), 0.0);
        assert!(human_torque(-1.5, 0.5, 0.5) > 0.0);
    }

    #[test]
    fn stale_axes_keep_their_state_and_command() {
        let params = AppParams::default();
        let mut c = Admittance::default();
        c.configure(&ControllerConfig {
            axes: 1,
            period_s: 1e-3,
            params: &params,
        })
        .unwrap();
        let mut axes = [crate::controller::AxisInput {
            fresh: true,
            f_est: 30.0,
            ..Default::default()
        }];
        let mut out = [AxisCommand::default()];
        fn input(axes: &[crate::controller::AxisInput]) -> CycleInput<'_> {
            CycleInput {
                cycle: 0,
                t_run: 0.0,
                dt: 1e-3,
                lever_m: 0.55,
                axes,
            }
        }
        c.step(&input(&axes), &mut out).unwrap();
        let s1 = c.state(0).unwrap();
        assert!(s1.x < 0.0);
        axes[0].fresh = false;
        out[0] = AxisCommand::Torque(7.0);
        c.step(&input(&axes), &mut out).unwrap();
        assert_eq!(c.state(0).unwrap(), s1);
        assert_eq!(out[0], AxisCommand::Torque(7.0));
    }
}
