//! Offline friction (and gravity) identification from constant-velocity sweeps.
//! Allocates; not for the cycle thread.

use nalgebra::{DMatrix, DVector};

use crate::friction::{sigmoid, FrictionModel, DEFAULT_K_CAP};
use crate::EstimationError;

/// One identification point (joint side). Either a sweep average (velocity of the pass,
/// mean `N·tau_dis_hat` over its constant-velocity part, mean angle) or one raw sample
/// (velocity, joint torque, angle); raw samples over a range of angles are what makes the
/// gravity column well conditioned.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SweepPoint {
    /// Joint velocity, rad/s.
    pub velocity: f64,
    /// Joint torque (N·tau_dis_hat), N·m, load convention.
    pub torque: f64,
    /// Joint angle (or the mean angle of the sweep), rad.
    pub theta_mean: f64,
}

/// How the sigmoid slope k is fitted after the linear stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum KFitMode {
    /// Keep Fc±, B±, G from the per-branch linear fit and fit only k (the paper's
    /// procedure: eqs 4-5, then eq 6 on top).
    #[default]
    OnTop,
    /// For each k, refit Fc±, B±, G with the blended regressors (the model is linear in
    /// them for fixed k) and pick the k with the least residual (variable projection).
    /// Recovers data that really follow the blended model.
    Joint,
}

/// Options of [`identify_with`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentifyOptions {
    /// Fit G with a shared `−sin θ` column. Needs a spread of angles.
    pub fit_gravity: bool,
    /// G to assume (and subtract) when `fit_gravity` is false, N·m.
    pub known_gravity: f64,
    /// Points with `|v| <= min_speed` are dropped (stiction region; exactly 0 always is).
    pub min_speed: f64,
    /// Lower bound of the k search, s/rad (> 0).
    pub k_min: f64,
    /// Cap (upper bound) of the k search, s/rad.
    pub k_cap: f64,
    /// How k is fitted.
    pub k_mode: KFitMode,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        Self {
            fit_gravity: true,
            known_gravity: 0.0,
            min_speed: 0.0,
            k_min: 1.0,
            k_cap: DEFAULT_K_CAP,
            k_mode: KFitMode::OnTop,
        }
    }
}

/// Result of an identification.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionFit {
    /// The identified model (k within `[k_min, k_cap]`, `k_cap` copied from the options).
    pub model: FrictionModel,
    /// RMS residual of the per-branch linear fit (sigmoid as a sign function), N·m.
    pub linear_rms: f64,
    /// RMS residual of the final model, N·m.
    pub rms: f64,
    /// Points used on the positive branch.
    pub n_pos: usize,
    /// Points used on the negative branch.
    pub n_neg: usize,
    /// True if the k fit ended at the cap (the data want a steeper sigmoid).
    pub k_at_cap: bool,
}

/// [`identify_with`] with [`IdentifyOptions::default`] (gravity fitted, k in [1, 200]).
pub fn identify(samples: &[SweepPoint]) -> Result<FrictionFit, EstimationError> {
    identify_with(samples, &IdentifyOptions::default())
}

/// Identifies Fc±, B± (and G) by per-branch linear least squares with rows `[±1, v]`
/// (plus a shared `−sin θ` column), solved by SVD on column-scaled regressors, then fits
/// the sigmoid slope k by golden-section search on log k in `[k_min, k_cap]` after a
/// coarse log grid. Errors on non-finite input, fewer than 2 points per branch, or a
/// rank-deficient problem (e.g. one velocity per branch repeated, or no angle spread
/// with `fit_gravity`).
pub fn identify_with(
    samples: &[SweepPoint],
    opts: &IdentifyOptions,
) -> Result<FrictionFit, EstimationError> {
    check_options(opts)?;
    for (index, p) in samples.iter().enumerate() {
        if !(p.velocity.is_finite() && p.torque.is_finite() && p.theta_mean.is_finite()) {
            return Err(EstimationError::NonFinite { index });
        }
    }
    // Work on torque minus the known gravity so the regression is the same either way.
    let pts: Vec<SweepPoint> = samples
        .iter()
        .filter(|p| p.velocity.abs() > opts.min_speed && p.velocity != 0.0)
        .map(|p| {
            let mut q = *p;
            if !opts.fit_gravity {
                q.torque += opts.known_gravity * p.theta_mean.sin();
            }
            q
        })
        .collect();
    let n_pos = pts.iter().filter(|p| p.velocity > 0.0).count();
    let n_neg = pts.len() - n_pos;
    for (branch, got) in [("positive", n_pos), ("negative", n_neg)] {
        if got < 2 {
            return Err(EstimationError::TooFewPoints {
                branch,
                got,
                need: 2,
            });
        }
    }
    if opts.fit_gravity && pts.len() < 5 {
        return Err(EstimationError::TooFewPoints {
            branch: "positive+negative",
            got: pts.len(),
            need: 5,
        });
    }

    let linear = solve(&pts, None, opts.fit_gravity)?;
    let linear_rms = rms_of(&pts, &linear, None);

    let objective = |ln_k: f64| -> f64 {
        let k = ln_k.exp();
        match opts.k_mode {
            KFitMode::OnTop => rms_of(&pts, &linear, Some(k)),
            // A k for which the blended problem is singular is simply not a candidate.
            KFitMode::Joint => solve(&pts, Some(k), opts.fit_gravity)
                .map(|x| rms_of(&pts, &x, Some(k)))
                .unwrap_or(f64::INFINITY),
        }
    };
    let (ln_lo, ln_hi) = (opts.k_min.ln(), opts.k_cap.ln());
    let ln_k = minimise_1d(objective, ln_lo, ln_hi);
    // Snap to the bounds exactly (exp(ln(cap)) need not round-trip).
    let k = if ln_k >= ln_hi - 1e-12 {
        opts.k_cap
    } else if ln_k <= ln_lo + 1e-12 {
        opts.k_min
    } else {
        ln_k.exp().clamp(opts.k_min, opts.k_cap)
    };
    let params = match opts.k_mode {
        KFitMode::OnTop => linear,
        KFitMode::Joint => solve(&pts, Some(k), opts.fit_gravity)?,
    };
    let rms = rms_of(&pts, &params, Some(k));
    let model = FrictionModel {
        fc_pos: params[0],
        b_pos: params[1],
        fc_neg: params[2],
        b_neg: params[3],
        k,
        k_cap: opts.k_cap,
        gravity_amplitude: if opts.fit_gravity {
            params[4]
        } else {
            opts.known_gravity
        },
    };
    Ok(FrictionFit {
        model,
        linear_rms,
        rms,
        n_pos,
        n_neg,
        k_at_cap: k >= opts.k_cap * (1.0 - 1e-6),
    })
}

fn check_options(o: &IdentifyOptions) -> Result<(), EstimationError> {
    if !(o.k_min.is_finite() && o.k_min > 0.0) {
        return Err(EstimationError::InvalidParameter(
            "k_min must be finite and > 0",
        ));
    }
    if !(o.k_cap.is_finite() && o.k_cap >= o.k_min) {
        return Err(EstimationError::InvalidParameter(
            "k_cap must be finite and >= k_min",
        ));
    }
    if !(o.min_speed.is_finite() && o.min_speed >= 0.0) {
        return Err(EstimationError::InvalidParameter(
            "min_speed must be finite and >= 0",
        ));
    }
    if !o.known_gravity.is_finite() {
        return Err(EstimationError::InvalidParameter(
            "known_gravity must be finite",
        ));
    }
    Ok(())
}

/// Blend weight of the positive branch: σ(kv), or a step when `k` is `None`.
fn weight(v: f64, k: Option<f64>) -> f64 {
    match k {
        Some(k) => sigmoid(k * v),
        None if v > 0.0 => 1.0,
        None => 0.0,
    }
}

/// Parameters `[fc_pos, b_pos, fc_neg, b_neg, G]` (G = 0 when not fitted).
type Params = [f64; 5];

fn regressors(p: &SweepPoint, k: Option<f64>) -> [f64; 5] {
    let s = weight(p.velocity, k);
    let v = p.velocity;
    [s, s * v, -(1.0 - s), (1.0 - s) * v, -p.theta_mean.sin()]
}

fn solve(pts: &[SweepPoint], k: Option<f64>, fit_gravity: bool) -> Result<Params, EstimationError> {
    let m = if fit_gravity { 5 } else { 4 };
    let n = pts.len();
    let mut a = DMatrix::<f64>::zeros(n, m);
    let y = DVector::<f64>::from_iterator(n, pts.iter().map(|p| p.torque));
    for (i, p) in pts.iter().enumerate() {
        let r = regressors(p, k);
        for j in 0..m {
            a[(i, j)] = r[j];
        }
    }
    // Scale columns to unit norm so the rank test does not depend on units.
    let mut scale = [1.0; 5];
    for (j, s) in scale.iter_mut().enumerate().take(m) {
        let norm = a.column(j).norm();
        if !(norm > 0.0 && norm.is_finite()) {
            return Err(EstimationError::Singular("a regressor column is zero"));
        }
        *s = norm;
        a.column_mut(j).unscale_mut(norm);
    }
    let svd = a.svd(true, true);
    let sv = &svd.singular_values;
    let (min, max) = (sv.min(), sv.max());
    if max.is_nan() || max <= 0.0 || min / max < 1e-10 {
        return Err(EstimationError::Singular(
            "regressors are collinear (need two distinct speeds per branch; \
             with fit_gravity also a spread of angles)",
        ));
    }
    let x = svd
        .solve(&y, 0.0)
        .map_err(|_| EstimationError::Singular("SVD solve failed"))?;
    let mut out = [0.0; 5];
    for j in 0..m {
        out[j] = x[j] / scale[j];
    }
    Ok(out)
}

fn rms_of(pts: &[SweepPoint], x: &Params, k: Option<f64>) -> f64 {
    let sum: f64 = pts
        .iter()
        .map(|p| {
            let r = regressors(p, k);
            let pred: f64 = r.iter().zip(x).map(|(a, b)| a * b).sum();
            (p.torque - pred).powi(2)
        })
        .sum();
    (sum / pts.len() as f64).sqrt()
}

/// Minimises `f` on `[lo, hi]`: a coarse grid to find the basin, then golden-section
/// search in the bracket around the best grid point.
fn minimise_1d(f: impl Fn(f64) -> f64, lo: f64, hi: f64) -> f64 {
    if hi <= lo {
        return lo;
    }
    const GRID: usize = 41;
    let at = |i: usize| lo + (hi - lo) * i as f64 / (GRID - 1) as f64;
    let mut best = 0;
    let mut best_f = f64::INFINITY;
    for i in 0..GRID {
        let v = f(at(i));
        // `<` keeps the first minimum; ties at a flat objective then prefer small k.
        if v < best_f {
            best_f = v;
            best = i;
        }
    }
    let (mut a, mut b) = (at(best.saturating_sub(1)), at((best + 1).min(GRID - 1)));
    let phi = (5f64.sqrt() - 1.0) / 2.0;
    let mut c = b - phi * (b - a);
    let mut d = a + phi * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..100 {
        if fc <= fd {
            b = d;
            d = c;
            fd = fc;
            c = b - phi * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + phi * (b - a);
            fd = f(d);
        }
    }
    let mid = 0.5 * (a + b);
    // The bracket ends themselves (e.g. the cap) can beat the interior.
    let mut x = mid;
    let mut fx = f(mid);
    for cand in [at(best), lo, hi] {
        let v = f(cand);
        if v < fx {
            fx = v;
            x = cand;
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    const SPEEDS: [f64; 7] = [0.01, 0.02, 0.05, 0.1, 0.2, 0.4, 0.8];

    fn truth() -> FrictionModel {
        FrictionModel {
            fc_pos: 2.39,
            b_pos: 2.74,
            fc_neg: 2.29,
            b_neg: 2.55,
            k: 40.0,
            k_cap: 200.0,
            gravity_amplitude: 7.36,
        }
    }

    /// Branch-linear (sign-function) torque, no sigmoid.
    fn branch_torque(m: &FrictionModel, v: f64, theta: f64) -> f64 {
        let f = if v > 0.0 {
            m.fc_pos + m.b_pos * v
        } else {
            -m.fc_neg + m.b_neg * v
        };
        f + m.gravity(theta)
    }

    fn sweep(per_speed: usize, torque: impl Fn(f64, f64) -> f64) -> Vec<SweepPoint> {
        let mut out = Vec::new();
        let mut i = 0usize;
        for &s in &SPEEDS {
            for sign in [1.0, -1.0] {
                for _ in 0..per_speed {
                    i += 1;
                    let v = sign * s;
                    let theta = 0.4 * (i as f64 * 0.77).sin();
                    out.push(SweepPoint {
                        velocity: v,
                        torque: torque(v, theta),
                        theta_mean: theta,
                    });
                }
            }
        }
        out
    }

    #[test]
    fn exact_recovery_noise_free() {
        let t = truth();
        let pts = sweep(3, |v, th| branch_torque(&t, v, th));
        let fit = identify(&pts).unwrap();
        let m = fit.model;
        for (got, want) in [
            (m.fc_pos, t.fc_pos),
            (m.b_pos, t.b_pos),
            (m.fc_neg, t.fc_neg),
            (m.b_neg, t.b_neg),
            (m.gravity_amplitude, t.gravity_amplitude),
        ] {
            assert!((got - want).abs() < 1e-9, "{got} vs {want}");
        }
        assert!(fit.linear_rms < 1e-9);
        assert_eq!((fit.n_pos, fit.n_neg), (21, 21));
        // Sign-function data want k → ∞: the fit stops at the cap.
        assert!(fit.k_at_cap);
        assert_eq!(m.k, 200.0);
        assert!(fit.rms > fit.linear_rms);
    }

    #[test]
    fn known_gravity_is_subtracted() {
        let t = truth();
        let pts = sweep(1, |v, th| branch_torque(&t, v, th));
        let opts = IdentifyOptions {
            fit_gravity: false,
            known_gravity: t.gravity_amplitude,
            ..Default::default()
        };
        let fit = identify_with(&pts, &opts).unwrap();
        assert!((fit.model.fc_pos - t.fc_pos).abs() < 1e-9);
        assert!((fit.model.b_neg - t.b_neg).abs() < 1e-9);
        assert_eq!(fit.model.gravity_amplitude, t.gravity_amplitude);
    }

    #[test]
    fn recovery_with_noise_within_tolerance() {
        let t = truth();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let noise = Normal::new(0.0, 0.05).unwrap();
        let raw = sweep(50, |v, th| branch_torque(&t, v, th));
        let pts: Vec<_> = raw
            .into_iter()
            .map(|mut p| {
                p.torque += noise.sample(&mut rng);
                p
            })
            .collect();
        let fit = identify(&pts).unwrap();
        let m = fit.model;
        // 700 samples at σ = 0.05 N·m: standard errors are a few 1e-3; allow 0.03 N·m
        // (N·m·s/rad for B).
        for (got, want) in [
            (m.fc_pos, t.fc_pos),
            (m.b_pos, t.b_pos),
            (m.fc_neg, t.fc_neg),
            (m.b_neg, t.b_neg),
            (m.gravity_amplitude, t.gravity_amplitude),
        ] {
            assert!((got - want).abs() < 0.03, "{got} vs {want}");
        }
        assert!(
            (fit.linear_rms - 0.05).abs() < 0.01,
            "rms {}",
            fit.linear_rms
        );
        assert!(m.k <= 200.0);
    }

    #[test]
    fn joint_mode_recovers_a_sigmoid_model() {
        let t = truth();
        let pts = sweep(2, |v, th| t.friction(v) + t.gravity(th));
        let opts = IdentifyOptions {
            k_mode: KFitMode::Joint,
            ..Default::default()
        };
        let fit = identify_with(&pts, &opts).unwrap();
        let m = fit.model;
        assert!((m.k - 40.0).abs() < 1e-3, "k = {}", m.k);
        assert!(!fit.k_at_cap);
        assert!((m.fc_pos - t.fc_pos).abs() < 1e-6);
        assert!((m.fc_neg - t.fc_neg).abs() < 1e-6);
        assert!((m.b_pos - t.b_pos).abs() < 1e-6);
        assert!((m.gravity_amplitude - t.gravity_amplitude).abs() < 1e-6);
        assert!(fit.rms < 1e-8);
        // The sign-function stage cannot fit these data exactly.
        assert!(fit.linear_rms > 1e-3);
    }

    #[test]
    fn k_fit_respects_the_cap() {
        let mut t = truth();
        t.k = 5000.0;
        t.k_cap = 1e9;
        let pts = sweep(2, |v, th| t.friction(v) + t.gravity(th));
        for mode in [KFitMode::OnTop, KFitMode::Joint] {
            for cap in [50.0, 200.0] {
                let opts = IdentifyOptions {
                    k_mode: mode,
                    k_cap: cap,
                    ..Default::default()
                };
                let fit = identify_with(&pts, &opts).unwrap();
                assert_eq!(fit.model.k, cap, "{mode:?}");
                assert!(fit.k_at_cap);
                assert_eq!(fit.model.k_cap, cap);
            }
        }
    }

    #[test]
    fn errors() {
        let t = truth();
        let good = sweep(1, |v, th| branch_torque(&t, v, th));

        let mut bad = good.clone();
        bad[3].torque = f64::NAN;
        assert_eq!(identify(&bad), Err(EstimationError::NonFinite { index: 3 }));

        let one_neg: Vec<_> = good
            .iter()
            .copied()
            .filter(|p| p.velocity > 0.0 || p.velocity == -0.8)
            .collect();
        assert_eq!(
            identify(&one_neg),
            Err(EstimationError::TooFewPoints {
                branch: "negative",
                got: 1,
                need: 2
            })
        );

        // Zero velocities are dropped, so they do not count.
        let zeros = vec![
            SweepPoint {
                velocity: 0.0,
                torque: 1.0,
                theta_mean: 0.0
            };
            10
        ];
        assert!(matches!(
            identify(&zeros),
            Err(EstimationError::TooFewPoints { got: 0, .. })
        ));

        // One speed per branch, repeated: intercept and slope are not separable.
        let same: Vec<_> = good
            .iter()
            .map(|p| SweepPoint {
                velocity: 0.1 * p.velocity.signum(),
                ..*p
            })
            .collect();
        assert!(matches!(identify(&same), Err(EstimationError::Singular(_))));

        // No angle spread: G is collinear with the Coulomb terms.
        let flat: Vec<_> = good
            .iter()
            .map(|p| SweepPoint {
                theta_mean: 0.2,
                ..*p
            })
            .collect();
        assert!(matches!(identify(&flat), Err(EstimationError::Singular(_))));
        let no_g = IdentifyOptions {
            fit_gravity: false,
            ..Default::default()
        };
        assert!(identify_with(&flat, &no_g).is_ok());

        let bad_opts = IdentifyOptions {
            k_cap: 0.5,
            ..Default::default()
        };
        assert!(matches!(
            identify_with(&good, &bad_opts),
            Err(EstimationError::InvalidParameter(_))
        ));
    }

    #[test]
    fn minimise_1d_finds_interior_and_edge_minima() {
        let x = minimise_1d(|x| (x - 1.234).powi(2), 0.0, 5.0);
        assert!((x - 1.234).abs() < 1e-6);
        let x = minimise_1d(|x| -x, 0.0, 5.0);
        assert_eq!(x, 5.0);
    }
}
