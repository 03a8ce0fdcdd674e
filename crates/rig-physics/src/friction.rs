//! Joint-side friction: LuGre (the default, with stiction and presliding) or a static
//! Stribeck + Coulomb + viscous curve.
//!
//! Sign convention: friction is a load torque, i.e. it has the sign of the velocity and is
//! subtracted in `J θ̈ = N Kt I − τf − τg − τint`. Coulomb and static levels may differ per
//! direction (`*_pos` for θ̇ > 0, `*_neg` for θ̇ < 0, both given as positive magnitudes).

use serde::{Deserialize, Serialize};

use crate::error::{non_negative, positive, PhysicsError};

/// Which friction model an axis uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum FrictionModelKind {
    /// LuGre bristle model (σ0, σ1, Fs, Fc, vs, B): stiction, presliding, Stribeck.
    #[default]
    LuGre,
    /// Static curve `\[Fc + (Fs−Fc)·e^{−(v/vs)²}\]·tanh(v/ε) + B·v` (no internal state).
    Static,
    /// No friction at all (idealised runs and tests).
    None,
}

/// Friction parameters (joint side). Defaults are the brief's nominal values; `vs`, `σ0`,
/// `σ1` and `ε` are not in the brief and are chosen here (documented per field).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FrictionParams {
    /// Model to use.
    pub kind: FrictionModelKind,
    /// Coulomb level for θ̇ > 0 \[N·m\]. Brief: 2.0.
    pub fc_pos_nm: f64,
    /// Coulomb level (magnitude) for θ̇ < 0 \[N·m\]. Brief: 1.8.
    pub fc_neg_nm: f64,
    /// Static (breakaway) level for θ̇ > 0 \[N·m\]. Brief: 2.6.
    pub fs_pos_nm: f64,
    /// Static (breakaway) level (magnitude) for θ̇ < 0 \[N·m\]. Brief: 2.6.
    pub fs_neg_nm: f64,
    /// Stribeck velocity \[rad/s\]. Chosen 0.05 so that the brief's slow sweeps (0.01..0.1 rad/s)
    /// see the Stribeck region, as the brief's check simulation did.
    pub vs_rad_s: f64,
    /// Viscous coefficient B \[N·m·s/rad\]. Brief: 3.0.
    pub b_nm_s_per_rad: f64,
    /// LuGre bristle stiffness σ0 \[N·m/rad\]. Chosen 1e5: presliding of Fs/σ0 = 26 µrad.
    pub sigma0_nm_per_rad: f64,
    /// LuGre bristle damping σ1 \[N·m·s/rad\]. Chosen 300 (damping ratio about 0.5 with J ≈ 1).
    pub sigma1_nm_s_per_rad: f64,
    /// Static model only: velocity scale ε of the `tanh(v/ε)` sign function \[rad/s\].
    pub static_eps_rad_s: f64,
}

impl Default for FrictionParams {
    fn default() -> Self {
        Self {
            kind: FrictionModelKind::LuGre,
            fc_pos_nm: 2.0,
            fc_neg_nm: 1.8,
            fs_pos_nm: 2.6,
            fs_neg_nm: 2.6,
            vs_rad_s: 0.05,
            b_nm_s_per_rad: 3.0,
            sigma0_nm_per_rad: 1e5,
            sigma1_nm_s_per_rad: 300.0,
            static_eps_rad_s: 1e-3,
        }
    }
}

impl FrictionParams {
    /// Frictionless parameters (`kind = None`).
    pub fn none() -> Self {
        Self {
            kind: FrictionModelKind::None,
            ..Self::default()
        }
    }

    /// Checks ranges: levels ≥ 0, Fs ≥ Fc ≥ 0 with Fs > 0, vs, σ0, ε > 0, σ1, B ≥ 0.
    pub fn validate(&self) -> Result<(), PhysicsError> {
        non_negative("friction.fc_pos_nm", self.fc_pos_nm)?;
        non_negative("friction.fc_neg_nm", self.fc_neg_nm)?;
        positive("friction.fs_pos_nm", self.fs_pos_nm)?;
        positive("friction.fs_neg_nm", self.fs_neg_nm)?;
        positive("friction.vs_rad_s", self.vs_rad_s)?;
        non_negative("friction.b_nm_s_per_rad", self.b_nm_s_per_rad)?;
        positive("friction.sigma0_nm_per_rad", self.sigma0_nm_per_rad)?;
        non_negative("friction.sigma1_nm_s_per_rad", self.sigma1_nm_s_per_rad)?;
        positive("friction.static_eps_rad_s", self.static_eps_rad_s)?;
        if self.fs_pos_nm < self.fc_pos_nm || self.fs_neg_nm < self.fc_neg_nm {
            return Err(PhysicsError::InvalidParameter {
                name: "friction.fs_*_nm",
                reason: "static level must be >= Coulomb level",
            });
        }
        Ok(())
    }

    /// Stribeck level `g(v) = Fc + (Fs − Fc)·e^{−(v/vs)²}` (a positive magnitude) with the
    /// direction's levels. RT-safe.
    #[inline]
    pub fn stribeck_level(&self, v: f64) -> f64 {
        let (fc, fs) = if v >= 0.0 {
            (self.fc_pos_nm, self.fs_pos_nm)
        } else {
            (self.fc_neg_nm, self.fs_neg_nm)
        };
        let r = v / self.vs_rad_s;
        fc + (fs - fc) * (-(r * r)).exp()
    }

    /// The static curve the model settles to at constant velocity `v` \[rad/s\]: the "true
    /// friction curve" for plots. For LuGre this is `sign(v)·g(v) + B·v` (σ1 ż → 0); for the
    /// static model its own formula; zero for `None`. At v = 0 LuGre returns 0 (the force at
    /// rest depends on the bristle state, anywhere within ±Fs). RT-safe.
    pub fn steady_state_friction(&self, v: f64) -> f64 {
        match self.kind {
            FrictionModelKind::LuGre => {
                let s = if v > 0.0 {
                    1.0
                } else if v < 0.0 {
                    -1.0
                } else {
                    0.0
                };
                s * self.stribeck_level(v) + self.b_nm_s_per_rad * v
            }
            FrictionModelKind::Static => self.static_friction(v),
            FrictionModelKind::None => 0.0,
        }
    }

    /// Static Stribeck + Coulomb + viscous model. RT-safe.
    #[inline]
    fn static_friction(&self, v: f64) -> f64 {
        self.stribeck_level(v) * (v / self.static_eps_rad_s).tanh() + self.b_nm_s_per_rad * v
    }

    /// The largest velocity-derivative of the friction torque (an effective damping), used to
    /// check the explicit velocity update for stability.
    pub(crate) fn max_damping(&self) -> f64 {
        match self.kind {
            FrictionModelKind::LuGre => self.sigma1_nm_s_per_rad + self.b_nm_s_per_rad,
            FrictionModelKind::Static => {
                self.fs_pos_nm.max(self.fs_neg_nm) / self.static_eps_rad_s + self.b_nm_s_per_rad
            }
            FrictionModelKind::None => 0.0,
        }
    }
}

/// Friction model with its state (the LuGre bristle deflection `z`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Friction {
    params: FrictionParams,
    /// Mean bristle deflection \[rad\].
    z: f64,
    /// Last friction torque \[N·m\].
    last_torque: f64,
}

impl Friction {
    /// A friction element at rest with relaxed bristles. Validates `params`.
    pub fn new(params: FrictionParams) -> Result<Self, PhysicsError> {
        params.validate()?;
        Ok(Self {
            params,
            z: 0.0,
            last_torque: 0.0,
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &FrictionParams {
        &self.params
    }

    /// Replaces the parameters after validating them, keeping the bristle state. RT-safe.
    pub fn set_params(&mut self, params: FrictionParams) -> Result<(), PhysicsError> {
        params.validate()?;
        self.params = params;
        Ok(())
    }

    /// See [`FrictionParams::steady_state_friction`]. RT-safe.
    pub fn steady_state_friction(&self, v: f64) -> f64 {
        self.params.steady_state_friction(v)
    }

    /// Relaxes the bristles (z = 0). RT-safe.
    pub fn reset(&mut self) {
        self.z = 0.0;
        self.last_torque = 0.0;
    }

    /// Bristle deflection z \[rad\].
    pub fn z(&self) -> f64 {
        self.z
    }

    /// Friction torque returned by the last [`Friction::step`] \[N·m\].
    pub fn last_torque(&self) -> f64 {
        self.last_torque
    }

    /// Advances the friction state over `dt` with the joint velocity `v` frozen and returns
    /// the friction torque (load convention) to apply over this step. RT-safe.
    ///
    /// LuGre: `ż = v − σ0·|v|·z / g(v)` is linear in z for frozen v, so z is updated with its
    /// exact solution `z₁ = z_ss + (z₀ − z_ss)·e^{−σ0|v|dt/g}`, `z_ss = sign(v)·g/σ0`. This
    /// is unconditionally stable however stiff σ0 is. The torque is
    /// `σ0·z₁ + σ1·(z₁ − z₀)/dt + B·v` (the mean ż over the step).
    pub fn step(&mut self, dt: f64, v: f64) -> f64 {
        let p = &self.params;
        let tau = match p.kind {
            FrictionModelKind::LuGre => {
                let z0 = self.z;
                let z1 = if v == 0.0 {
                    z0
                } else {
                    let g = p.stribeck_level(v);
                    let z_ss = g / p.sigma0_nm_per_rad * v.signum();
                    let decay = (-p.sigma0_nm_per_rad * v.abs() * dt / g).exp();
                    z_ss + (z0 - z_ss) * decay
                };
                self.z = z1;
                let zdot = if dt > 0.0 { (z1 - z0) / dt } else { 0.0 };
                p.sigma0_nm_per_rad * z1 + p.sigma1_nm_s_per_rad * zdot + p.b_nm_s_per_rad * v
            }
            FrictionModelKind::Static => p.static_friction(v),
            FrictionModelKind::None => 0.0,
        };
        self.last_torque = tau;
        tau
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_match_brief() {
        let p = FrictionParams::default();
        assert_eq!(p.fc_pos_nm, 2.0);
        assert_eq!(p.fc_neg_nm, 1.8);
        assert_eq!(p.fs_pos_nm, 2.6);
        assert_eq!(p.b_nm_s_per_rad, 3.0);
        assert_eq!(p.kind, FrictionModelKind::LuGre);
        p.validate().unwrap();
    }

    #[test]
    fn lugre_converges_to_stribeck_curve_at_constant_velocity() {
        let p = FrictionParams::default();
        for &v in &[-0.8, -0.2, -0.05, -0.01, 0.01, 0.02, 0.05, 0.1, 0.4, 0.8] {
            let mut f = Friction::new(p).unwrap();
            let mut tau = 0.0;
            // 2 s at 100 µs: long enough even at 0.01 rad/s (time constant g/(σ0 v) ≈ 2.6 ms).
            for _ in 0..20_000 {
                tau = f.step(1e-4, v);
            }
            let expect = p.steady_state_friction(v);
            assert!(
                (tau - expect).abs() < 1e-6,
                "v={v}: got {tau}, expected {expect}"
            );
        }
        // Asymmetry: Coulomb levels differ per direction.
        let hi = p.steady_state_friction(1.0) - 3.0;
        let lo = p.steady_state_friction(-1.0) + 3.0;
        assert!((hi - 2.0).abs() < 1e-9 && (lo + 1.8).abs() < 1e-9);
        // Stribeck peak near zero velocity.
        assert!((p.steady_state_friction(1e-6) - 2.6).abs() < 1e-3);
    }

    #[test]
    fn lugre_bristle_update_is_stable_and_monotone_when_stiff() {
        // σ0|v|dt/g ≈ 5.6 at 100 µs and 56 at 1 ms: explicit Euler would blow up.
        let p = FrictionParams {
            sigma1_nm_s_per_rad: 0.0,
            ..FrictionParams::default()
        };
        for &dt in &[1e-4, 1e-3] {
            let mut f = Friction::new(p).unwrap();
            let target = p.steady_state_friction(1.0);
            let mut prev = f.step(dt, 1.0);
            for _ in 0..100 {
                let tau = f.step(dt, 1.0);
                assert!(tau.is_finite());
                assert!(tau >= prev - 1e-12, "not monotone at dt={dt}");
                assert!(tau <= target + 1e-9, "overshoot at dt={dt}");
                prev = tau;
            }
            assert!((prev - target).abs() < 1e-9);
        }
    }

    #[test]
    fn lugre_holds_bristle_state_at_rest() {
        let mut f = Friction::new(FrictionParams::default()).unwrap();
        for _ in 0..10 {
            f.step(1e-4, 0.001);
        }
        let z = f.z();
        assert!(z > 0.0);
        let tau = f.step(1e-4, 0.0);
        assert_eq!(f.z(), z);
        assert!((tau - 1e5 * z).abs() < 1e-12);
    }

    /// The standstill dither (target-rt) relies on this: a symmetric oscillation that slides
    /// in both directions leaves a zero-mean friction torque whatever the bristle preload at
    /// its start (a held load leaves z anywhere in ±Fs/σ0), because each reversal resets z
    /// to the other side. The mean is taken over whole periods after the first.
    #[test]
    fn gross_sliding_oscillation_has_zero_mean_friction_from_any_preload() {
        let p = FrictionParams::default();
        let dt = 1e-4;
        let f: f64 = 10.0;
        let per = (1.0 / (f * dt)).round() as usize;
        // Joint amplitude 1e-4 rad: about 4x the presliding range Fs/σ0 = 26 µrad.
        let amp = 1e-4;
        let w = std::f64::consts::TAU * f;
        for z0 in [-0.9, 0.0, 0.9] {
            let mut fr = Friction::new(p).unwrap();
            fr.z = z0 * p.fs_pos_nm / p.sigma0_nm_per_rad;
            let (mut sum, mut n) = (0.0, 0);
            for k in 0..(5 * per) {
                let v = amp * w * (w * k as f64 * dt).cos();
                let tau = fr.step(dt, v);
                if k >= per {
                    sum += tau;
                    n += 1;
                }
            }
            let mean = sum / n as f64;
            // Fs is the same both ways: the mean is zero to the discretisation.
            assert!(mean.abs() < 0.02, "preload {z0}: mean friction {mean}");
        }
        // Without the oscillation the preload is held: friction at rest is σ0 z, anywhere in ±Fs.
        let mut fr = Friction::new(p).unwrap();
        fr.z = 0.9 * p.fs_pos_nm / p.sigma0_nm_per_rad;
        assert!((fr.step(dt, 0.0) - 0.9 * p.fs_pos_nm).abs() < 1e-9);
    }

    /// A caveat the dither must stay clear of: LuGre also relaxes a preload under an
    /// oscillation *inside* the presliding range (its known drift), which real presliding with
    /// hysteresis does not. The dither is therefore sized for gross sliding (the experiments
    /// report the handle's peak-to-peak motion against the presliding range).
    #[test]
    fn lugre_relaxes_a_preload_even_inside_presliding() {
        let p = FrictionParams::default();
        let dt = 1e-4;
        let w = std::f64::consts::TAU * 10.0;
        let amp = 2e-6; // 1/13 of the presliding range
        let mut fr = Friction::new(p).unwrap();
        fr.z = 0.9 * p.fs_pos_nm / p.sigma0_nm_per_rad;
        for k in 0..100_000 {
            fr.step(dt, amp * w * (w * k as f64 * dt).cos());
        }
        assert!(fr.z().abs() < 0.5 * 0.9 * p.fs_pos_nm / p.sigma0_nm_per_rad);
    }

    #[test]
    fn static_model_matches_formula() {
        let p = FrictionParams {
            kind: FrictionModelKind::Static,
            ..FrictionParams::default()
        };
        let mut f = Friction::new(p).unwrap();
        let v = 0.05;
        let expect = (2.0 + 0.6 * (-1.0f64).exp()) * (v / 1e-3f64).tanh() + 3.0 * v;
        assert!((f.step(1e-4, v) - expect).abs() < 1e-12);
        assert!((p.steady_state_friction(-0.5) - (-1.8 - 1.5)).abs() < 1e-6);
        assert_eq!(f.step(1e-4, 0.0), 0.0);
    }

    #[test]
    fn validation_rejects_bad_levels() {
        let p = FrictionParams {
            fs_pos_nm: 1.0,
            ..FrictionParams::default()
        };
        assert!(p.validate().is_err());
        let p = FrictionParams {
            vs_rad_s: 0.0,
            ..FrictionParams::default()
        };
        assert!(Friction::new(p).is_err());
        let p = FrictionParams {
            b_nm_s_per_rad: f64::NAN,
            ..FrictionParams::default()
        };
        assert!(p.validate().is_err());
    }
}
