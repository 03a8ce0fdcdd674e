//! Reaction torque observer (RTOB) and the per-axis force estimator built from the pieces.

use crate::dob::{Dob, DobParams};
use crate::friction::FrictionModel;
use crate::EstimationError;

/// RTOB (brief eq 9): `tau_int_hat = N·tau_dis_hat − tau_f − tau_g` (joint side, N·m,
/// load convention). RT-safe.
pub fn rtob_torque(gear_ratio: f64, tau_dis_motor: f64, tau_f: f64, tau_g: f64) -> f64 {
    gear_ratio * tau_dis_motor - tau_f - tau_g
}

/// Tangential end-effector force `tau / lever`, N. `lever_m` must be > 0 (otherwise the
/// result is not finite). RT-safe.
pub fn force(tau_int: f64, lever_m: f64) -> f64 {
    tau_int / lever_m
}

/// Parameters of a [`ForceEstimator`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ForceEstimatorParams {
    /// The motor-side DOB.
    pub dob: DobParams,
    /// Gear ratio N (θm = N θ), > 0.
    pub gear_ratio: f64,
    /// Lever L = l0 + l1 from the joint axis to the force point, m, > 0.
    pub lever_m: f64,
    /// Subtract the friction model in [`ForceEstimate::tau_int`] / [`ForceEstimate::force`].
    pub compensate_friction: bool,
    /// Subtract the gravity model in [`ForceEstimate::tau_int`] / [`ForceEstimate::force`].
    pub compensate_gravity: bool,
}

/// Everything one [`ForceEstimator::step`] computes (joint side unless noted).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ForceEstimate {
    /// DOB output, motor side, N·m.
    pub tau_dis_motor: f64,
    /// `N · tau_dis_motor`, N·m.
    pub tau_dis_joint: f64,
    /// Joint angle θm/N, rad.
    pub theta: f64,
    /// Joint velocity used for the friction lookup: the DOB's filtered velocity Q{ω}/N,
    /// rad/s.
    pub velocity: f64,
    /// Friction model at `velocity`, N·m (always computed).
    pub tau_friction: f64,
    /// Gravity model at `theta`, N·m (always computed).
    pub tau_gravity: f64,
    /// Interaction torque with the compensations selected by the flags, N·m.
    pub tau_int: f64,
    /// Force from the bare DOB, `N tau_dis / L`, N.
    pub dob_force: f64,
    /// Force with friction compensation only, N.
    pub dob_friction_force: f64,
    /// Force with friction and gravity compensation (the full RTOB), N.
    pub rtob_force: f64,
    /// Force with the compensations selected by the flags, `tau_int / L`, N.
    pub force: f64,
}

/// Per-axis sensorless force estimator: DOB → RTOB (friction, gravity) → force.
///
/// Friction is looked up at the DOB's *filtered* velocity Q{ω}/N, not the raw backward
/// difference: the DOB output carries the friction through the same Q, so the lookup lags
/// the same way, and the steep sigmoid does not turn encoder quantisation into chatter.
/// Gravity uses the current angle θm/N; the motor angle must therefore be zeroed so that
/// θ = 0 is the upright position of the gravity model.
#[derive(Debug, Clone)]
pub struct ForceEstimator {
    params: ForceEstimatorParams,
    dob: Dob,
    model: FrictionModel,
}

impl ForceEstimator {
    /// Builds the estimator. Errors on invalid DOB parameters, a non-positive gear ratio
    /// or lever, or an invalid model.
    pub fn new(
        params: ForceEstimatorParams,
        model: FrictionModel,
    ) -> Result<Self, EstimationError> {
        if !(params.gear_ratio.is_finite() && params.gear_ratio > 0.0) {
            return Err(EstimationError::InvalidParameter(
                "gear_ratio must be finite and > 0",
            ));
        }
        if !(params.lever_m.is_finite() && params.lever_m > 0.0) {
            return Err(EstimationError::InvalidParameter(
                "lever_m must be finite and > 0",
            ));
        }
        model.validate()?;
        Ok(Self {
            params,
            dob: Dob::new(params.dob)?,
            model,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &ForceEstimatorParams {
        &self.params
    }

    /// The friction/gravity model in use.
    pub fn model(&self) -> &FrictionModel {
        &self.model
    }

    /// The underlying DOB.
    pub fn dob(&self) -> &Dob {
        &self.dob
    }

    /// Swaps in a new (already validated) model, e.g. after identification. RT-safe.
    pub fn set_model(&mut self, model: FrictionModel) {
        self.model = model;
    }

    /// Selects the compensations for `tau_int`/`force`. RT-safe.
    pub fn set_compensation(&mut self, friction: bool, gravity: bool) {
        self.params.compensate_friction = friction;
        self.params.compensate_gravity = gravity;
    }

    /// Forgets the DOB history. RT-safe.
    pub fn reset(&mut self) {
        self.dob.reset();
    }

    /// One cycle: motor current (A, applied over the last period, see [`Dob`]) and motor
    /// angle (rad) of the same SYNC. RT-safe.
    pub fn step(&mut self, current_a: f64, theta_m: f64) -> ForceEstimate {
        let n = self.params.gear_ratio;
        let lever = self.params.lever_m;
        let tau_dis_motor = self.dob.step(current_a, theta_m);
        let tau_dis_joint = n * tau_dis_motor;
        let theta = if theta_m.is_finite() {
            theta_m / n
        } else {
            0.0
        };
        let velocity = self.dob.velocity_filtered() / n;
        let tau_friction = self.model.friction(velocity);
        let tau_gravity = self.model.gravity(theta);
        let f_used = if self.params.compensate_friction {
            tau_friction
        } else {
            0.0
        };
        let g_used = if self.params.compensate_gravity {
            tau_gravity
        } else {
            0.0
        };
        let tau_int = rtob_torque(n, tau_dis_motor, f_used, g_used);
        ForceEstimate {
            tau_dis_motor,
            tau_dis_joint,
            theta,
            velocity,
            tau_friction,
            tau_gravity,
            tau_int,
            dob_force: force(tau_dis_joint, lever),
            dob_friction_force: force(tau_dis_joint - tau_friction, lever),
            rtob_force: force(
                rtob_torque(n, tau_dis_motor, tau_friction, tau_gravity),
                lever,
            ),
            force: force(tau_int, lever),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lowpass::Discretization;

    const T: f64 = 1e-3;
    const N: f64 = 60.0;
    const KT: f64 = 0.32;
    const J: f64 = 0.5; // joint side
    const L: f64 = 0.55;

    fn model() -> FrictionModel {
        FrictionModel {
            fc_pos: 2.0,
            b_pos: 3.0,
            fc_neg: 1.8,
            b_neg: 2.8,
            k: 200.0,
            k_cap: 200.0,
            gravity_amplitude: 7.0,
        }
    }

    fn params(d: Discretization) -> ForceEstimatorParams {
        ForceEstimatorParams {
            dob: DobParams {
                ktn: KT,
                jn: J / (N * N),
                g: 100.0,
                period_s: T,
                discretization: d,
            },
            gear_ratio: N,
            lever_m: L,
            compensate_friction: true,
            compensate_gravity: true,
        }
    }

    /// Joint-side plant with the model's friction and gravity, integrated at 100 substeps
    /// per period; a velocity PI on the motor current; an external load torque.
    fn run(
        est: &mut ForceEstimator,
        m: &FrictionModel,
        seconds: f64,
        load: impl Fn(f64) -> f64,
        vref: impl Fn(f64) -> f64,
    ) -> Vec<(f64, ForceEstimate)> {
        let (mut th, mut w, mut integ, mut i_cmd) = (0.2f64, 0.0f64, 0.0f64, 0.0f64);
        let sub = 100;
        let h = T / sub as f64;
        let mut out = Vec::new();
        est.step(0.0, th * N);
        let steps = (seconds / T) as usize;
        for k in 1..=steps {
            let t = k as f64 * T;
            for _ in 0..sub {
                let acc = (N * KT * i_cmd - m.friction(w) - m.gravity(th) - load(t)) / J;
                w += acc * h;
                th += w * h;
            }
            // The current applied over the period that just ended goes with this position.
            out.push((t, est.step(i_cmd, th * N)));
            let e = vref(t) - w;
            integ += e * T;
            i_cmd = (20.0 * e + 400.0 * integ).clamp(-20.0, 20.0);
        }
        out
    }

    #[test]
    fn positive_load_gives_positive_force_end_to_end() {
        for d in [
            Discretization::Tustin,
            Discretization::Zoh,
            Discretization::BackwardEuler,
        ] {
            let m = model();
            let mut est = ForceEstimator::new(params(d), m).unwrap();
            let tau_load = 5.5; // 10 N at the lever
            let out = run(
                &mut est,
                &m,
                3.0,
                |t| if t > 1.0 { tau_load } else { 0.0 },
                |_| 0.3,
            );
            let (_, last) = out.last().unwrap();
            assert!(last.velocity > 0.25, "{d:?}: moving at {}", last.velocity);
            assert!(
                (last.rtob_force - 10.0).abs() < 0.05,
                "{d:?}: rtob {}",
                last.rtob_force
            );
            assert_eq!(last.force, last.rtob_force);
            // Without compensation the DOB also sees friction and gravity.
            let expect_dob = (tau_load + m.friction(0.3) + m.gravity(last.theta)) / L;
            assert!((last.dob_force - expect_dob).abs() < 0.05, "{d:?}");
            assert!(
                (last.dob_friction_force - (tau_load + m.gravity(last.theta)) / L).abs() < 0.05
            );
            // Before the load: near zero.
            let (_, before) = out[900];
            assert!(
                before.rtob_force.abs() < 0.1,
                "{d:?}: {}",
                before.rtob_force
            );
        }
    }

    #[test]
    fn negative_load_and_flags() {
        let m = model();
        let mut est = ForceEstimator::new(params(Discretization::Tustin), m).unwrap();
        est.set_compensation(false, true);
        let out = run(&mut est, &m, 2.0, |_| -3.0, |_| -0.2);
        let (_, last) = out.last().unwrap();
        assert!(last.velocity < -0.15);
        assert!(
            (last.rtob_force - (-3.0 / L)).abs() < 0.05,
            "{}",
            last.rtob_force
        );
        // Friction not compensated in `force`.
        let expect = (-3.0 + m.friction(last.velocity)) / L;
        assert!(
            (last.force - expect).abs() < 0.05,
            "{} vs {expect}",
            last.force
        );
        assert!((last.tau_int - last.force * L).abs() < 1e-12);
    }

    #[test]
    fn pieces_compose() {
        assert_eq!(rtob_torque(60.0, 0.1, 2.0, -1.0), 5.0);
        assert_eq!(force(5.5, 0.55), 10.0);
        let mut p = params(Discretization::Tustin);
        p.lever_m = 0.0;
        assert!(ForceEstimator::new(p, model()).is_err());
        let mut p = params(Discretization::Tustin);
        p.gear_ratio = -1.0;
        assert!(ForceEstimator::new(p, model()).is_err());
        let mut bad = model();
        bad.k = f64::NAN;
        assert!(ForceEstimator::new(params(Discretization::Tustin), bad).is_err());
    }
}
