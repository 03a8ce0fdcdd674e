//! Static friction (asymmetric Coulomb + viscous, sigmoid blend) and gravity model.

use crate::EstimationError;

/// Default cap on the sigmoid slope k, s/rad (brief section 3: about 1/(2-3 × velocity
/// resolution); an uncapped fit goes to a sign function and chatters).
pub const DEFAULT_K_CAP: f64 = 200.0;

/// Logistic function 1/(1+e^{−x}), evaluated without overflow for any finite or infinite
/// x (NaN gives NaN). RT-safe.
pub fn sigmoid(x: f64) -> f64 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

/// Joint-side friction and gravity model (load convention, N·m, rad, rad/s):
///
/// `friction(v) = σ(k v)(fc_pos + b_pos v) + (1 − σ(k v))(−fc_neg + b_neg v)`,
/// `gravity(θ) = −G sin θ`.
///
/// `fc_neg` is a magnitude (positive for ordinary friction). The slope used is
/// `min(k, k_cap)`. Stored in JSON model files (serde, unknown fields rejected).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionModel {
    /// Coulomb level for v > 0, N·m.
    pub fc_pos: f64,
    /// Viscous coefficient for v > 0, N·m·s/rad.
    pub b_pos: f64,
    /// Coulomb magnitude for v < 0, N·m (the branch is −fc_neg + b_neg v).
    pub fc_neg: f64,
    /// Viscous coefficient for v < 0, N·m·s/rad.
    pub b_neg: f64,
    /// Sigmoid slope k, s/rad.
    pub k: f64,
    /// Cap on k, s/rad.
    #[serde(default = "default_k_cap")]
    pub k_cap: f64,
    /// Gravity amplitude G, N·m (`tau_g = −G sin θ`).
    #[serde(default)]
    pub gravity_amplitude: f64,
}

fn default_k_cap() -> f64 {
    DEFAULT_K_CAP
}

impl Default for FrictionModel {
    fn default() -> Self {
        Self::zero()
    }
}

impl FrictionModel {
    /// No friction, no gravity (k = 0, cap [`DEFAULT_K_CAP`]).
    pub const fn zero() -> Self {
        Self {
            fc_pos: 0.0,
            b_pos: 0.0,
            fc_neg: 0.0,
            b_neg: 0.0,
            k: 0.0,
            k_cap: DEFAULT_K_CAP,
            gravity_amplitude: 0.0,
        }
    }

    /// The slope actually used: `min(k, k_cap)`.
    pub fn k_effective(&self) -> f64 {
        self.k.min(self.k_cap)
    }

    /// Friction torque at joint velocity `v` (rad/s), N·m. RT-safe.
    pub fn friction(&self, v: f64) -> f64 {
        let s = sigmoid(self.k_effective() * v);
        s * (self.fc_pos + self.b_pos * v) + (1.0 - s) * (-self.fc_neg + self.b_neg * v)
    }

    /// Gravity torque at joint angle `theta` (rad), N·m: `−G sin θ`. RT-safe.
    pub fn gravity(&self, theta: f64) -> f64 {
        -self.gravity_amplitude * theta.sin()
    }

    /// Checks that all values are finite, `k ≥ 0` and `k_cap > 0`.
    pub fn validate(&self) -> Result<(), EstimationError> {
        let all = [
            self.fc_pos,
            self.b_pos,
            self.fc_neg,
            self.b_neg,
            self.k,
            self.k_cap,
            self.gravity_amplitude,
        ];
        if all.iter().any(|v| !v.is_finite()) {
            return Err(EstimationError::InvalidParameter(
                "friction model values must be finite",
            ));
        }
        if self.k < 0.0 {
            return Err(EstimationError::InvalidParameter("k must be >= 0"));
        }
        if self.k_cap <= 0.0 {
            return Err(EstimationError::InvalidParameter("k_cap must be > 0"));
        }
        Ok(())
    }

    /// Parses and validates a JSON model file. Allocates (not for the cycle thread).
    pub fn from_json_str(s: &str) -> Result<Self, EstimationError> {
        let m: Self = serde_json::from_str(s).map_err(|e| EstimationError::Json(e.to_string()))?;
        m.validate()?;
        Ok(m)
    }

    /// Pretty JSON for a model file. Allocates.
    pub fn to_json_string(&self) -> Result<String, EstimationError> {
        serde_json::to_string_pretty(self).map_err(|e| EstimationError::Json(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> FrictionModel {
        FrictionModel {
            fc_pos: 2.0,
            b_pos: 3.0,
            fc_neg: 1.8,
            b_neg: 2.5,
            k: 100.0,
            k_cap: 200.0,
            gravity_amplitude: 7.0,
        }
    }

    #[test]
    fn sigmoid_is_stable_and_correct() {
        assert_eq!(sigmoid(0.0), 0.5);
        assert_eq!(sigmoid(1e6), 1.0);
        assert_eq!(sigmoid(-1e6), 0.0);
        assert_eq!(sigmoid(f64::INFINITY), 1.0);
        assert_eq!(sigmoid(f64::NEG_INFINITY), 0.0);
        for x in [-30.0, -2.0, -0.1, 0.3, 5.0, 40.0] {
            assert!((sigmoid(x) + sigmoid(-x) - 1.0).abs() < 1e-15);
            assert!((sigmoid(x) - 1.0 / (1.0 + (-x).exp())).abs() < 1e-15);
        }
        // No NaN from overflowing exp at large negative x.
        assert!(sigmoid(-800.0).is_finite());
    }

    #[test]
    fn branches_far_from_zero_and_blend_at_zero() {
        let m = model();
        assert!((m.friction(1.0) - 5.0).abs() < 1e-12);
        assert!((m.friction(-1.0) - (-1.8 - 2.5)).abs() < 1e-12);
        assert!((m.friction(0.0) - 0.1).abs() < 1e-12); // (2.0 - 1.8)/2
                                                        // Symmetric case equals Fc tanh(kv/2) + Bv.
        let s = FrictionModel {
            fc_pos: 2.0,
            fc_neg: 2.0,
            b_pos: 3.0,
            b_neg: 3.0,
            ..m
        };
        for v in [-0.05, -0.01, 0.002, 0.03] {
            let expect = 2.0 * (100.0 * v / 2.0f64).tanh() + 3.0 * v;
            assert!((s.friction(v) - expect).abs() < 1e-12);
        }
    }

    #[test]
    fn cap_limits_the_slope() {
        let mut m = model();
        m.k = 1e6;
        assert_eq!(m.k_effective(), 200.0);
        let mut capped = m;
        capped.k = 200.0;
        assert_eq!(m.friction(0.004), capped.friction(0.004));
    }

    #[test]
    fn gravity_sign() {
        let m = model();
        assert!((m.gravity(std::f64::consts::FRAC_PI_2) + 7.0).abs() < 1e-12);
        assert_eq!(m.gravity(0.0), 0.0);
        assert_eq!(FrictionModel::zero().friction(0.3), 0.0);
        assert_eq!(FrictionModel::zero().gravity(0.3), 0.0);
    }

    #[test]
    fn json_round_trip_and_validation() {
        let m = model();
        let s = m.to_json_string().unwrap();
        assert_eq!(FrictionModel::from_json_str(&s).unwrap(), m);
        let minimal = r#"{"fc_pos":1,"b_pos":2,"fc_neg":1,"b_neg":2,"k":50}"#;
        let m2 = FrictionModel::from_json_str(minimal).unwrap();
        assert_eq!(m2.k_cap, DEFAULT_K_CAP);
        assert_eq!(m2.gravity_amplitude, 0.0);
        assert!(matches!(
            FrictionModel::from_json_str(r#"{"fc_pos":1,"b_pos":2,"fc_neg":1,"b_neg":2,"k":-1}"#),
            Err(EstimationError::InvalidParameter(_))
        ));
        assert!(matches!(
            FrictionModel::from_json_str(
                r#"{"fc_pos":1,"b_pos":2,"fc_neg":1,"b_neg":2,"k":1,"kk":3}"#
            ),
            Err(EstimationError::Json(_))
        ));
        assert!(matches!(
            FrictionModel::from_json_str("not json"),
            Err(EstimationError::Json(_))
        ));
    }
}
