//! Disturbance observer on the motor side (pseudo-derivative form).

use crate::lowpass::{Discretization, LowPass};
use crate::EstimationError;

/// Parameters of a [`Dob`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DobParams {
    /// Nominal torque constant Ktn, N·m/A (motor side).
    pub ktn: f64,
    /// Nominal inertia Jn, kg·m² (motor side, i.e. J/N² for the whole axis).
    pub jn: f64,
    /// Observer cut-off g, rad/s. Keep g ≤ about 0.3/T.
    pub g: f64,
    /// Sample period T, s.
    pub period_s: f64,
    /// Discretisation of Q = g/(s+g).
    pub discretization: Discretization,
}

impl DobParams {
    /// Checks that every value is finite and positive.
    pub fn validate(&self) -> Result<(), EstimationError> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !ok(self.ktn) {
            return Err(EstimationError::InvalidParameter(
                "ktn must be finite and > 0",
            ));
        }
        if !ok(self.jn) {
            return Err(EstimationError::InvalidParameter(
                "jn must be finite and > 0",
            ));
        }
        if !ok(self.g) {
            return Err(EstimationError::InvalidParameter(
                "g must be finite and > 0",
            ));
        }
        if !ok(self.period_s) {
            return Err(EstimationError::InvalidParameter(
                "period_s must be finite and > 0",
            ));
        }
        Ok(())
    }
}

/// Motor-side disturbance observer
/// `tau_hat = Q{Ktn I + g Jn ω} − g Jn ω`, computed in the equivalent form
/// `Q{Ktn I} − g Jn (ω − Q{ω})` so that the filtered velocity Q{ω} comes for free.
///
/// Velocity is the backward difference `ω_k = (θm_k − θm_{k−1}) / T`, i.e. the exact mean
/// velocity over the last period.
///
/// **Sample pairing.** Pass, with the position θm_k of SYNC k, the current that was applied
/// over the period that just ended (k−1, k]: in practice the actual current of the same
/// TPDO/SYNC as the position (with a current loop much faster than T it equals the command
/// latched at SYNC k−1). Pairing it with an older or newer current leaves a high-frequency
/// residue of about `Ktn·ΔI/2` per sample.
///
/// **Velocity gain.** For Tustin and backward Euler the velocity terms use g. For ZOH they
/// use `g_w = (1 − e^{−gT})/T` instead: with the ZOH filter's unit delay this is the gain
/// for which `g_w (1 − Q)` is exactly Q times a difference, so the observer has no
/// steady-state error under constant acceleration (with plain g it would be off by
/// `1 − gT/(1 − e^{−gT})`, about 5 % of Ktn·I at gT = 0.1).
///
/// **Start.** The first sample only stores the position, assumes rest (ω = 0) and puts
/// the filters in steady state, so the first output is `Ktn·I`.
#[derive(Debug, Clone)]
pub struct Dob {
    params: DobParams,
    q_torque: LowPass,
    q_velocity: LowPass,
    velocity_gain: f64,
    started: bool,
    theta_prev: f64,
    omega: f64,
    tau: f64,
}

impl Dob {
    /// Builds the observer; errors if a parameter is not finite and positive.
    pub fn new(params: DobParams) -> Result<Self, EstimationError> {
        params.validate()?;
        let q = LowPass::new(params.g, params.period_s, params.discretization)?;
        let velocity_gain = match params.discretization {
            Discretization::Zoh => (1.0 - (-params.g * params.period_s).exp()) / params.period_s,
            Discretization::Tustin | Discretization::BackwardEuler => params.g,
        };
        Ok(Self {
            params,
            q_torque: q,
            q_velocity: q,
            velocity_gain,
            started: false,
            theta_prev: 0.0,
            omega: 0.0,
            tau: 0.0,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &DobParams {
        &self.params
    }

    /// The gain used in the velocity terms (g, or `g_w` for ZOH), rad/s.
    pub fn velocity_gain(&self) -> f64 {
        self.velocity_gain
    }

    /// One sample: `current_a` (A, applied over the last period, see the type docs) and the
    /// motor angle `theta_m` (rad) of the same SYNC. Returns tau_dis_hat, motor side, N·m,
    /// positive for a load that opposes positive motion. A non-finite input is skipped and
    /// the last estimate returned. RT-safe.
    pub fn step(&mut self, current_a: f64, theta_m: f64) -> f64 {
        if !(current_a.is_finite() && theta_m.is_finite()) {
            return self.tau;
        }
        let drive = self.params.ktn * current_a;
        if !self.started {
            self.started = true;
            self.theta_prev = theta_m;
            self.omega = 0.0;
            self.q_torque.reset(drive);
            self.q_velocity.reset(0.0);
            self.tau = drive;
            return self.tau;
        }
        self.omega = (theta_m - self.theta_prev) / self.params.period_s;
        self.theta_prev = theta_m;
        let y = self.q_torque.step(drive);
        let wf = self.q_velocity.step(self.omega);
        self.tau = y - self.velocity_gain * self.params.jn * (self.omega - wf);
        self.tau
    }

    /// Forgets the history; the next sample starts afresh. RT-safe.
    pub fn reset(&mut self) {
        self.started = false;
        self.omega = 0.0;
        self.tau = 0.0;
        self.q_torque.reset(0.0);
        self.q_velocity.reset(0.0);
    }

    /// The last estimate tau_dis_hat (motor side, N·m).
    pub fn estimate(&self) -> f64 {
        self.tau
    }

    /// The last raw velocity ω_k = (θm_k − θm_{k−1})/T (motor side, rad/s).
    pub fn velocity_raw(&self) -> f64 {
        self.omega
    }

    /// The last filtered velocity Q{ω} (motor side, rad/s): the same filter as the torque
    /// path, so it lags like the estimate does (about 1/g).
    pub fn velocity_filtered(&self) -> f64 {
        self.q_velocity.output()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::Axis;

    const ALL: [Discretization; 3] = [
        Discretization::Tustin,
        Discretization::Zoh,
        Discretization::BackwardEuler,
    ];
    const T: f64 = 1e-3;
    const KT: f64 = 0.32;
    const JM: f64 = 1.5e-4;

    fn params(g: f64, d: Discretization) -> DobParams {
        DobParams {
            ktn: KT,
            jn: JM,
            g,
            period_s: T,
            discretization: d,
        }
    }

    #[test]
    fn disturbance_step_recovered_with_time_constant_1_over_g() {
        for d in ALL {
            for g in [50.0, 100.0, 300.0] {
                let mut dob = Dob::new(params(g, d)).unwrap();
                let mut axis = Axis::new(JM);
                let tau_d = 0.05;
                let k0: usize = 100;
                dob.step(0.0, axis.theta);
                let mut out = Vec::new();
                for k in 1..=3000 {
                    // Disturbance acts from interval k0 on; a small current excites motion
                    // and is then held constant (so the ZOH/BE half-sample residue vanishes).
                    let i = 0.2 * (k.min(1500) as f64 * 0.01).sin();
                    let dist = if k > k0 { tau_d } else { 0.0 };
                    axis.advance(KT * i - dist, T);
                    out.push((k, dob.step(i, axis.theta)));
                }
                let cross = out
                    .iter()
                    .find(|(_, y)| *y >= 0.632 * tau_d)
                    .map(|(k, _)| *k - k0)
                    .unwrap();
                let expect = (1.0 / (g * T)).round() as usize;
                assert!(
                    cross.abs_diff(expect) <= 2,
                    "{d:?} g={g}: 63% after {cross} samples, expected {expect}"
                );
                let last = out.last().unwrap().1;
                assert!((last - tau_d).abs() < 1e-9, "{d:?} g={g}: final {last}");
                // Nothing before the step (exact kinematics).
                for (k, y) in &out[..k0 - 1] {
                    assert!(y.abs() < 0.02 * tau_d, "{d:?} g={g} k={k}: {y}");
                }
            }
        }
    }

    #[test]
    fn zero_disturbance_gives_zero_with_exact_kinematics() {
        // Constant current (constant acceleration): every discretisation settles to zero.
        for d in ALL {
            let mut dob = Dob::new(params(100.0, d)).unwrap();
            let mut axis = Axis::new(JM);
            dob.step(0.0, 0.0);
            let mut y = 0.0;
            for _ in 0..600 {
                axis.advance(KT * 1.5, T);
                y = dob.step(1.5, axis.theta);
            }
            assert!(y.abs() < 1e-9 * KT * 1.5, "{d:?}: {y}");
        }
        // Tustin is exact sample by sample for any piecewise-constant current.
        let mut dob = Dob::new(params(100.0, Discretization::Tustin)).unwrap();
        let mut axis = Axis::new(JM);
        dob.step(0.0, 0.0);
        for k in 1..2000 {
            let i = 2.0 * (k as f64 * 0.037).sin() + if k % 7 == 0 { 0.5 } else { 0.0 };
            axis.advance(KT * i, T);
            let y = dob.step(i, axis.theta);
            assert!(y.abs() < 1e-9, "k={k}: {y}");
        }
    }

    #[test]
    fn sign_positive_load_gives_positive_estimate() {
        let mut dob = Dob::new(params(100.0, Discretization::Tustin)).unwrap();
        let mut axis = Axis::new(JM);
        dob.step(0.5, 0.0);
        let mut y = 0.0;
        for _ in 0..500 {
            // The motor pushes forward at 0.5 A, a load of 0.1 N·m holds it back.
            axis.advance(KT * 0.5 - 0.1, T);
            y = dob.step(0.5, axis.theta);
        }
        assert!(axis.omega > 0.0);
        assert!((y - 0.1).abs() < 1e-9, "{y}");
    }

    #[test]
    fn velocities_and_start() {
        let mut dob = Dob::new(params(100.0, Discretization::BackwardEuler)).unwrap();
        assert_eq!(dob.step(2.0, 10.0), KT * 2.0);
        assert_eq!(dob.velocity_raw(), 0.0);
        for k in 1..=2000 {
            dob.step(0.0, 10.0 + 3.0 * k as f64 * T);
        }
        assert!((dob.velocity_raw() - 3.0).abs() < 1e-9);
        assert!((dob.velocity_filtered() - 3.0).abs() < 1e-9);
        let before = dob.estimate();
        assert_eq!(dob.step(f64::NAN, 0.0), before);
        assert_eq!(dob.step(0.0, f64::INFINITY), before);
        dob.reset();
        assert_eq!(dob.step(1.0, 0.0), KT);
    }

    #[test]
    fn zoh_velocity_gain() {
        let dob = Dob::new(params(100.0, Discretization::Zoh)).unwrap();
        assert!((dob.velocity_gain() - (1.0 - (-0.1f64).exp()) / T).abs() < 1e-9);
        let dob = Dob::new(params(100.0, Discretization::Tustin)).unwrap();
        assert_eq!(dob.velocity_gain(), 100.0);
    }

    #[test]
    fn rejects_bad_params() {
        let mut p = params(100.0, Discretization::Tustin);
        p.jn = 0.0;
        assert!(Dob::new(p).is_err());
        let mut p = params(100.0, Discretization::Tustin);
        p.ktn = f64::NAN;
        assert!(Dob::new(p).is_err());
    }
}
