//! First-order low-pass Q(s) = g / (s + g) in discrete time.

use crate::EstimationError;

/// How Q(s) = g/(s+g) is discretised (brief, section 2).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "snake_case")]
pub enum Discretization {
    /// Bilinear: `y_k = a y_{k-1} + b (u_k + u_{k-1})`, `a = (1-α)/(1+α)`, `b = α/(1+α)`,
    /// `α = gT/2`.
    #[default]
    Tustin,
    /// Zero-order hold: `y_k = β y_{k-1} + (1-β) u_{k-1}`, `β = exp(-gT)`.
    Zoh,
    /// Backward Euler: `y_k = (y_{k-1} + gT u_k) / (1 + gT)`.
    BackwardEuler,
}

/// A first-order low-pass `y_k = a y_{k-1} + b0 u_k + b1 u_{k-1}` with unity DC gain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowPass {
    a: f64,
    b0: f64,
    b1: f64,
    y: f64,
    u_prev: f64,
}

impl LowPass {
    /// Builds Q for cut-off `g_rad_s` at sample period `period_s`. Both must be finite and
    /// positive. Starts at rest (output 0).
    pub fn new(g_rad_s: f64, period_s: f64, disc: Discretization) -> Result<Self, EstimationError> {
        if !(g_rad_s.is_finite() && g_rad_s > 0.0) {
            return Err(EstimationError::InvalidParameter(
                "g must be finite and > 0",
            ));
        }
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(EstimationError::InvalidParameter(
                "period must be finite and > 0",
            ));
        }
        let gt = g_rad_s * period_s;
        let (a, b0, b1) = match disc {
            Discretization::Tustin => {
                let alpha = gt / 2.0;
                let b = alpha / (1.0 + alpha);
                ((1.0 - alpha) / (1.0 + alpha), b, b)
            }
            Discretization::Zoh => {
                let beta = (-gt).exp();
                (beta, 0.0, 1.0 - beta)
            }
            Discretization::BackwardEuler => (1.0 / (1.0 + gt), gt / (1.0 + gt), 0.0),
        };
        Ok(Self {
            a,
            b0,
            b1,
            y: 0.0,
            u_prev: 0.0,
        })
    }

    /// One sample. A non-finite `u` is skipped (the state is kept and the last output
    /// returned) so one bad sample cannot poison the filter forever. RT-safe.
    pub fn step(&mut self, u: f64) -> f64 {
        if !u.is_finite() {
            return self.y;
        }
        self.y = self.a * self.y + self.b0 * u + self.b1 * self.u_prev;
        self.u_prev = u;
        self.y
    }

    /// Puts the filter in steady state at `y0` (output and previous input both `y0`).
    /// RT-safe.
    pub fn reset(&mut self, y0: f64) {
        self.y = y0;
        self.u_prev = y0;
    }

    /// The last output.
    pub fn output(&self) -> f64 {
        self.y
    }

    /// The coefficients `(a, b0, b1)`.
    pub fn coefficients(&self) -> (f64, f64, f64) {
        (self.a, self.b0, self.b1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [Discretization; 3] = [
        Discretization::Tustin,
        Discretization::Zoh,
        Discretization::BackwardEuler,
    ];

    #[test]
    fn coefficients_match_the_brief() {
        let q = LowPass::new(100.0, 1e-3, Discretization::Tustin).unwrap();
        let (a, b0, b1) = q.coefficients();
        assert!((a - 0.904_761_9).abs() < 1e-6, "a = {a}");
        assert!((b0 - 0.047_619).abs() < 1e-6 && b0 == b1);
        let q = LowPass::new(100.0, 1e-3, Discretization::Zoh).unwrap();
        let (a, b0, b1) = q.coefficients();
        assert!((a - (-0.1f64).exp()).abs() < 1e-15 && b0 == 0.0 && (b1 - (1.0 - a)).abs() < 1e-15);
        let q = LowPass::new(100.0, 1e-3, Discretization::BackwardEuler).unwrap();
        let (a, b0, b1) = q.coefficients();
        assert!((a - 1.0 / 1.1).abs() < 1e-15 && (b0 - 0.1 / 1.1).abs() < 1e-15 && b1 == 0.0);
    }

    #[test]
    fn unity_dc_gain_and_time_constant() {
        for d in ALL {
            let mut q = LowPass::new(50.0, 1e-3, d).unwrap();
            let mut crossed = None;
            for k in 1..=2000 {
                let y = q.step(1.0);
                if crossed.is_none() && y >= 1.0 - (-1.0f64).exp() {
                    crossed = Some(k);
                }
            }
            assert!((q.output() - 1.0).abs() < 1e-12, "{d:?}");
            // 1/g = 20 samples.
            let k = crossed.unwrap();
            assert!((19..=22).contains(&k), "{d:?} crossed 63% at {k}");
        }
    }

    #[test]
    fn reset_is_steady_state_and_nan_is_skipped() {
        for d in ALL {
            let mut q = LowPass::new(100.0, 1e-3, d).unwrap();
            q.reset(3.0);
            assert!((q.step(3.0) - 3.0).abs() < 1e-14, "{d:?}");
            let held = q.output();
            assert_eq!(q.step(f64::NAN), held);
            assert!((q.step(3.0) - 3.0).abs() < 1e-14, "{d:?}");
        }
    }

    #[test]
    fn rejects_bad_parameters() {
        for (g, t) in [
            (0.0, 1e-3),
            (-1.0, 1e-3),
            (f64::NAN, 1e-3),
            (100.0, 0.0),
            (100.0, f64::INFINITY),
        ] {
            assert!(LowPass::new(g, t, Discretization::Tustin).is_err());
        }
    }
}
