//! Generalized-momentum observer for one joint (De Luca & Mattone; brief section 7).

use crate::EstimationError;

/// 1-DOF generalized-momentum observer in load convention:
///
/// `p = J θ̇`, `S_k = S_{k−1} + T (τm_k − τ̂f_k − τ̂g_k − r_k)`, `r_k = K_O (S_k − (p_k − p_0))`,
///
/// with `r_k` taken implicitly (backward Euler, solved in closed form), so that
/// `r = K_O/(s+K_O) τint` is discretised exactly like the backward-Euler DOB with g = K_O.
/// `r` estimates τint (positive for a load opposing positive motion). No acceleration is
/// needed. The first sample assumes rest and steady state, `r_0 = τm − τ̂f − τ̂g`, like
/// [`crate::Dob`].
#[derive(Debug, Clone)]
pub struct MomentumObserver {
    j: f64,
    k_o: f64,
    period_s: f64,
    started: bool,
    p0: f64,
    s: f64,
    r: f64,
}

impl MomentumObserver {
    /// Joint inertia `j_joint` (kg·m²), observer gain `k_o` (rad/s), period (s); all finite
    /// and positive.
    pub fn new(j_joint: f64, k_o: f64, period_s: f64) -> Result<Self, EstimationError> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        if !(ok(j_joint) && ok(k_o) && ok(period_s)) {
            return Err(EstimationError::InvalidParameter(
                "j_joint, k_o and period_s must be finite and > 0",
            ));
        }
        Ok(Self {
            j: j_joint,
            k_o,
            period_s,
            started: false,
            p0: 0.0,
            s: 0.0,
            r: 0.0,
        })
    }

    /// One sample: motor torque on the joint `N Ktn I` (applied over the last period),
    /// joint velocity `theta_d` (for the DOB equivalence, the backward difference of the
    /// angle), friction and gravity estimates. Returns `r`, the τint estimate (N·m). A
    /// non-finite input is skipped and the last estimate returned. RT-safe.
    pub fn step(
        &mut self,
        tau_motor_joint: f64,
        theta_d: f64,
        tau_f_hat: f64,
        tau_g_hat: f64,
    ) -> f64 {
        if ![tau_motor_joint, theta_d, tau_f_hat, tau_g_hat]
            .iter()
            .all(|v| v.is_finite())
        {
            return self.r;
        }
        let tau = tau_motor_joint - tau_f_hat - tau_g_hat;
        let p = self.j * theta_d;
        if !self.started {
            self.started = true;
            self.p0 = p;
            self.r = tau;
            self.s = self.r / self.k_o;
            return self.r;
        }
        let t = self.period_s;
        // r = K_O (S_prev + T(τ − r) − (p − p0))  ⇒  r (1 + K_O T) = K_O (S_prev + Tτ − p + p0)
        self.r = self.k_o * (self.s + t * tau - (p - self.p0)) / (1.0 + self.k_o * t);
        self.s += t * (tau - self.r);
        self.r
    }

    /// The last estimate.
    pub fn estimate(&self) -> f64 {
        self.r
    }

    /// Forgets the history. RT-safe.
    pub fn reset(&mut self) {
        self.started = false;
        self.s = 0.0;
        self.r = 0.0;
        self.p0 = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dob::{Dob, DobParams};
    use crate::lowpass::Discretization;
    use crate::sim::Axis;

    const T: f64 = 1e-3;
    const N: f64 = 60.0;
    const KT: f64 = 0.32;
    const J: f64 = 0.5;

    #[test]
    fn equals_backward_euler_dob_with_g_equal_k_o() {
        let k_o = 80.0;
        let mut mo = MomentumObserver::new(J, k_o, T).unwrap();
        let mut dob = Dob::new(DobParams {
            ktn: KT,
            jn: J / (N * N),
            g: k_o,
            period_s: T,
            discretization: Discretization::BackwardEuler,
        })
        .unwrap();
        let mut axis = Axis::new(J);
        let mut theta_prev = 0.0;
        let i0 = 0.3;
        dob.step(i0, 0.0);
        mo.step(N * KT * i0, 0.0, 0.0, 0.0);
        let mut max_diff: f64 = 0.0;
        let mut last = 0.0;
        for k in 1..3000 {
            let i = 0.3 + 1.5 * (k as f64 * 0.011).sin() + if k % 13 == 0 { 0.4 } else { 0.0 };
            let load = if k > 1000 { 4.0 } else { 0.0 } + 0.5 * (k as f64 * 0.003).cos();
            axis.advance(N * KT * i - load, T);
            let vel = (axis.theta - theta_prev) / T;
            theta_prev = axis.theta;
            let d = N * dob.step(i, axis.theta * N);
            let r = mo.step(N * KT * i, vel, 0.0, 0.0);
            max_diff = max_diff.max((d - r).abs());
            last = r;
        }
        assert!(max_diff < 1e-9, "max |N dob - r| = {max_diff}");
        // And it tracks the load (up to the BE half-sample current residue and lag).
        assert!(
            (last - (4.0 + 0.5 * (2999.0 * 0.003f64).cos())).abs() < 0.2,
            "{last}"
        );
    }

    #[test]
    fn recovers_constant_load_with_model_compensation() {
        let mut mo = MomentumObserver::new(J, 100.0, T).unwrap();
        let (fc, b, g_amp) = (2.0, 3.0, 7.0);
        let mut th = 0.1f64;
        let mut w = 0.0f64;
        let tau_m = 20.0;
        let load = 6.0;
        let mut th_prev = th;
        mo.step(0.0, 0.0, 0.0, -g_amp * th.sin());
        let mut r = 0.0;
        for _ in 0..2000 {
            for _ in 0..100 {
                let f = if w > 0.0 { fc + b * w } else { 0.0 };
                let acc = (tau_m - f + g_amp * th.sin() - load) / J;
                w += acc * T / 100.0;
                th += w * T / 100.0;
            }
            let vel = (th - th_prev) / T;
            th_prev = th;
            let f_hat = if vel > 0.0 { fc + b * vel } else { 0.0 };
            r = mo.step(tau_m, vel, f_hat, -g_amp * th.sin());
        }
        assert!(w > 0.0);
        assert!((r - load).abs() < 0.05, "{r}");
    }

    #[test]
    fn bad_input() {
        assert!(MomentumObserver::new(0.0, 1.0, 1e-3).is_err());
        let mut mo = MomentumObserver::new(1.0, 10.0, 1e-3).unwrap();
        assert_eq!(mo.step(2.0, 0.0, 0.5, 0.5), 1.0);
        assert_eq!(mo.step(f64::NAN, 0.0, 0.0, 0.0), 1.0);
        mo.reset();
        assert_eq!(mo.step(3.0, 0.0, 0.0, 0.0), 3.0);
        assert_eq!(mo.estimate(), 3.0);
    }
}
