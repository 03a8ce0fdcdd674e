//! The joint control law of the default controller ([`crate::controller::Cascade`]): position
//! P cascaded with velocity PI, gravity feedforward, torque limit with anti-windup; and the
//! velocity estimate every controller gets. Sans-I/O and allocation-free.
//!
//! # Gravity convention
//!
//! The one home of target-rt's gravity sign: the load torque of gravity is
//! `tau_g = -G sin(theta)` and the joint obeys `J theta'' = tau_motor - tau_friction - tau_g`
//! (load convention, as the plant's rig-physics axis and rig-estimation's models), so the
//! drive torque that holds the arm still is [`holding_torque`] `= -G sin(theta)`. `G > 0` is
//! the plant's default upright rocker (`GravityConvention::Upright`, gravity pulls away from
//! theta = 0); a hanging rocker (`GravityConvention::Hanging`, `tau_g = +G sin(theta)`) is
//! `G < 0`. Every built-in controller's feedforward (`gravity_ff`) and the start's holding
//! torque (`gravity_amplitude`) go through [`holding_torque`].

use serde::{Deserialize, Serialize};

/// The drive torque (joint side, N·m) that holds the arm at `theta` against gravity of
/// amplitude `g` (see [Gravity convention](self#gravity-convention)): `-g sin(theta)`.
/// RT-safe.
#[inline]
pub fn holding_torque(g: f64, theta: f64) -> f64 {
    -g * theta.sin()
}

/// Gains and limits of one joint's loop (joint side units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ControlGains {
    /// Position gain (1/s): velocity command per rad of position error.
    pub kp_pos: f64,
    /// Velocity proportional gain (N·m·s/rad).
    pub kv: f64,
    /// Velocity integral gain (N·m/rad).
    pub ki: f64,
    /// Joint torque limit (N·m).
    pub torque_limit: f64,
    /// Cut-off of the velocity estimate's low-pass (Hz).
    pub velocity_filter_hz: f64,
    /// Gravity feedforward amplitude G (N·m): adds the holding torque `-G sin(theta)`
    /// ([`holding_torque`]), which cancels `tau_g = -G sin(theta)`; `G < 0` for a hanging rocker.
    pub gravity_ff: f64,
}

impl Default for ControlGains {
    fn default() -> Self {
        // Joint inertia is about 1 kg·m²: kv = 40 gives a velocity loop near 40 rad/s.
        Self {
            kp_pos: 12.0,
            kv: 40.0,
            ki: 300.0,
            torque_limit: 100.0,
            velocity_filter_hz: 60.0,
            gravity_ff: 0.0,
        }
    }
}

/// The velocity estimate every controller gets: backward difference of the joint angle,
/// first-order low-pass at `velocity_filter_hz`. After a gap the first sample keeps the
/// filtered velocity instead of differentiating across the gap. RT-safe.
#[derive(Debug, Clone, Copy, Default)]
pub struct VelocityFilter {
    velocity: f64,
    last_theta: Option<f64>,
    /// After a gap: the first step keeps the filtered velocity instead of differentiating.
    hold_velocity: bool,
}

impl VelocityFilter {
    /// Clears the filter (on enable). RT-safe.
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Forgets the last position so the next step does not differentiate across a gap; the
    /// filtered velocity is kept. RT-safe.
    pub fn restart(&mut self) {
        self.last_theta = None;
        self.hold_velocity = true;
    }

    /// One sample: returns the filtered velocity (rad/s). RT-safe.
    pub fn step(&mut self, theta: f64, cutoff_hz: f64, dt: f64) -> f64 {
        let raw_velocity = match self.last_theta {
            Some(prev) if dt > 0.0 => (theta - prev) / dt,
            _ if self.hold_velocity => self.velocity,
            _ => 0.0,
        };
        self.hold_velocity = false;
        self.last_theta = Some(theta);
        let alpha = if cutoff_hz > 0.0 && dt > 0.0 {
            let wc = 2.0 * std::f64::consts::PI * cutoff_hz * dt;
            wc / (1.0 + wc)
        } else {
            1.0
        };
        self.velocity += alpha * (raw_velocity - self.velocity);
        self.velocity
    }
}

/// State of one joint's loop.
#[derive(Debug, Clone, Copy, Default)]
pub struct JointController {
    integral: f64,
}

/// What the controller computed this cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ControlOutput {
    /// Joint torque command (N·m), after the limit.
    pub torque: f64,
    /// True when the torque limit clipped the command.
    pub saturated: bool,
}

impl JointController {
    /// Clears the integrator (on enable). RT-safe.
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Sets the integrator (the start at the holding torque). RT-safe.
    pub fn preset(&mut self, integral: f64) {
        self.integral = integral;
    }

    /// One control step. `theta` / `omega` are the measured joint angle and the filtered
    /// velocity ([`VelocityFilter`]), `(theta_ref, omega_ref)` the reference, `dt` the period.
    /// RT-safe.
    pub fn step(
        &mut self,
        gains: &ControlGains,
        theta: f64,
        omega: f64,
        theta_ref: f64,
        omega_ref: f64,
        dt: f64,
    ) -> ControlOutput {
        let omega_cmd = omega_ref + gains.kp_pos * (theta_ref - theta);
        let e = omega_cmd - omega;
        let ff = holding_torque(gains.gravity_ff, theta);
        let unclipped = gains.kv * e + self.integral + ff;
        let limit = gains.torque_limit.abs();
        let torque = unclipped.clamp(-limit, limit);
        let saturated = torque != unclipped;
        // Conditional integration: stop integrating into the limit.
        if !saturated || (unclipped > limit) != (e > 0.0) {
            self.integral += gains.ki * e * dt;
        }
        ControlOutput { torque, saturated }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit-inertia joint with viscous friction and a constant load torque.
    fn simulate(gains: &ControlGains, load: f64, steps: usize) -> (f64, f64) {
        let (j, b, dt) = (1.0, 3.0, 1e-3);
        let (mut theta, mut omega) = (0.0, 0.0);
        let mut c = JointController::default();
        let mut v = VelocityFilter::default();
        let target = 0.2;
        for _ in 0..steps {
            let w = v.step(theta, gains.velocity_filter_hz, dt);
            let u = c.step(gains, theta, w, target, 0.0, dt).torque;
            for _ in 0..10 {
                let acc = (u - b * omega - load) / j;
                omega += acc * dt / 10.0;
                theta += omega * dt / 10.0;
            }
        }
        (theta, target)
    }

    #[test]
    fn integral_action_removes_a_constant_load_error() {
        let (theta, target) = simulate(&ControlGains::default(), 15.0, 5_000);
        assert!((theta - target).abs() < 1e-4, "theta = {theta}");
    }

    /// At rest on its reference the loop commands the holding torque, the drive torque that
    /// balances the plant's `tau_g = -G sin(theta)` (rig-physics, upright rocker).
    #[test]
    fn feedforward_is_the_holding_torque() {
        let gains = ControlGains {
            gravity_ff: 10.8,
            ..ControlGains::default()
        };
        let mut c = JointController::default();
        let out = c.step(&gains, 0.5, 0.0, 0.5, 0.0, 1e-3);
        let tau_g = -10.8 * 0.5f64.sin();
        // J theta'' = tau_m - tau_g = 0.
        assert!((out.torque - tau_g).abs() < 1e-12, "{}", out.torque);
        assert!(out.torque < 0.0);
        // A hanging rocker (tau_g = +G sin(theta)) is G < 0.
        assert!((holding_torque(-10.8, 0.5) + tau_g).abs() < 1e-12);
    }

    #[test]
    fn limit_clips_and_does_not_wind_up() {
        let gains = ControlGains {
            torque_limit: 1.0,
            ..ControlGains::default()
        };
        let mut c = JointController::default();
        for _ in 0..1000 {
            let out = c.step(&gains, 0.0, 0.0, 1.0, 0.0, 1e-3);
            assert!(out.torque.abs() <= 1.0 + 1e-12);
            assert!(out.saturated);
        }
        // Without conditional integration the integral would be about 300 N·m by now.
        assert!(c.integral.abs() < 2.0, "integral {}", c.integral);
    }
}
