//! The drive's current loop: a first-order lag with a bandwidth and a saturation.

use serde::{Deserialize, Serialize};

use crate::error::{positive, PhysicsError};

/// Current-loop parameters. Defaults: 1.5 kHz bandwidth, ±6 A (brief section 5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CurrentLoopParams {
    /// Closed-loop bandwidth f \[Hz\]; time constant 1/(2πf).
    pub bandwidth_hz: f64,
    /// Saturation of the target (and so of the actual) current, ± \[A\].
    pub limit_a: f64,
}

impl Default for CurrentLoopParams {
    fn default() -> Self {
        Self {
            bandwidth_hz: 1500.0,
            limit_a: 6.0,
        }
    }
}

impl CurrentLoopParams {
    /// Checks that bandwidth and limit are finite and > 0.
    pub fn validate(&self) -> Result<(), PhysicsError> {
        positive("current_loop.bandwidth_hz", self.bandwidth_hz)?;
        positive("current_loop.limit_a", self.limit_a)
    }
}

/// The current loop's state: the actual motor current.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CurrentLoop {
    params: CurrentLoopParams,
    actual_a: f64,
}

impl CurrentLoop {
    /// A loop at zero current. Validates `params`.
    pub fn new(params: CurrentLoopParams) -> Result<Self, PhysicsError> {
        params.validate()?;
        Ok(Self {
            params,
            actual_a: 0.0,
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &CurrentLoopParams {
        &self.params
    }

    /// Actual current \[A\].
    pub fn actual_a(&self) -> f64 {
        self.actual_a
    }

    /// Advances by `dt` towards `target_a` (clamped to ±limit; NaN counts as 0) and returns the
    /// actual current. Exact discretisation of `τ·İ = I_target − I` for a target held over dt,
    /// so the result does not depend on how dt is split. RT-safe.
    pub fn step(&mut self, dt: f64, target_a: f64) -> f64 {
        let lim = self.params.limit_a;
        let target = if target_a.is_nan() {
            0.0
        } else {
            target_a.clamp(-lim, lim)
        };
        let decay = (-2.0 * std::f64::consts::PI * self.params.bandwidth_hz * dt).exp();
        self.actual_a = target + (self.actual_a - target) * decay;
        self.actual_a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_response_reaches_63_percent_at_time_constant() {
        let mut cl = CurrentLoop::new(CurrentLoopParams::default()).unwrap();
        let tau = 1.0 / (2.0 * std::f64::consts::PI * 1500.0);
        let dt = tau / 1000.0;
        let mut i = 0.0;
        for _ in 0..1000 {
            i = cl.step(dt, 1.0);
        }
        assert!((i - 0.632).abs() < 0.002, "got {i}");
        // Half the time constant: well below 63 %.
        let mut cl = CurrentLoop::new(CurrentLoopParams::default()).unwrap();
        for _ in 0..500 {
            i = cl.step(dt, 1.0);
        }
        assert!((i - (1.0 - (-0.5f64).exp())).abs() < 1e-9);
    }

    #[test]
    fn saturates_and_rejects_nan() {
        let mut cl = CurrentLoop::new(CurrentLoopParams::default()).unwrap();
        for _ in 0..1000 {
            cl.step(1e-4, 100.0);
        }
        assert!((cl.actual_a() - 6.0).abs() < 1e-9);
        for _ in 0..1000 {
            cl.step(1e-4, f64::NAN);
        }
        assert!(cl.actual_a().abs() < 1e-9);
        assert!(CurrentLoop::new(CurrentLoopParams {
            bandwidth_hz: -1.0,
            ..Default::default()
        })
        .is_err());
    }
}
