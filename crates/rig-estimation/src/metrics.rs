//! Evaluation metrics on logged series (brief section 8). Offline; these allocate.
//!
//! Series are equally spaced samples; `est` is the estimate, `reference` the ground truth
//! (e.g. F_t), masks select plateau samples. Plateaus are half-open index ranges
//! `(start, end)`.

use crate::EstimationError;

fn same_len(a: usize, b: usize) -> Result<(), EstimationError> {
    if a != b {
        return Err(EstimationError::LengthMismatch {
            expected: a,
            got: b,
        });
    }
    Ok(())
}

fn check_finite(s: &[f64]) -> Result<(), EstimationError> {
    match s.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(EstimationError::NonFinite { index }),
        None => Ok(()),
    }
}

/// Builds a mask of length `n` that is true inside the given plateaus (clipped to `n`).
pub fn plateau_mask(n: usize, plateaus: &[(usize, usize)]) -> Vec<bool> {
    let mut m = vec![false; n];
    for &(s, e) in plateaus {
        for v in m.iter_mut().take(e.min(n)).skip(s) {
            *v = true;
        }
    }
    m
}

/// Root-mean-square of `est − reference` over all samples.
pub fn rmse(est: &[f64], reference: &[f64]) -> Result<f64, EstimationError> {
    let mask = vec![true; est.len()];
    rmse_on_mask(est, reference, &mask)
}

/// RMS of `est − reference` over the samples where `mask` is true.
pub fn rmse_on_mask(est: &[f64], reference: &[f64], mask: &[bool]) -> Result<f64, EstimationError> {
    same_len(est.len(), reference.len())?;
    same_len(est.len(), mask.len())?;
    let (mut sum, mut n) = (0.0, 0usize);
    for ((e, r), _) in est.iter().zip(reference).zip(mask).filter(|(_, m)| **m) {
        sum += (e - r).powi(2);
        n += 1;
    }
    if n == 0 {
        return Err(EstimationError::NoData("mask selects no sample"));
    }
    let v = (sum / n as f64).sqrt();
    if !v.is_finite() {
        check_finite(est)?;
        check_finite(reference)?;
    }
    Ok(v)
}

/// Maximum `|est − reference|` over the samples where `mask` is true.
pub fn max_abs_on_mask(
    est: &[f64],
    reference: &[f64],
    mask: &[bool],
) -> Result<f64, EstimationError> {
    same_len(est.len(), reference.len())?;
    same_len(est.len(), mask.len())?;
    let mut best: Option<f64> = None;
    for (i, ((e, r), _)) in est
        .iter()
        .zip(reference)
        .zip(mask)
        .enumerate()
        .filter(|(_, (_, m))| **m)
    {
        let d = (e - r).abs();
        if !d.is_finite() {
            return Err(EstimationError::NonFinite { index: i });
        }
        best = Some(best.map_or(d, |b: f64| b.max(d)));
    }
    best.ok_or(EstimationError::NoData("mask selects no sample"))
}

/// Delay of `est` relative to `reference`, s: the argmax of the cross-correlation
/// `c(L) = Σ_i (est[i+L] − mean)(ref[i] − mean)` over `|L| ≤ M = max_lag_s/dt` (every
/// lag summed over the same `i ∈ [M, n − M)`, normalised by the norm of the shifted
/// estimate window; M is clipped to `(n − 3)/2`), refined by a
/// parabola through the peak and its neighbours. Positive when the estimate lags.
pub fn lag_by_xcorr(
    est: &[f64],
    reference: &[f64],
    dt: f64,
    max_lag_s: f64,
) -> Result<f64, EstimationError> {
    same_len(est.len(), reference.len())?;
    if !(dt.is_finite() && dt > 0.0 && max_lag_s.is_finite() && max_lag_s >= 0.0) {
        return Err(EstimationError::InvalidParameter(
            "dt must be > 0 and max_lag_s >= 0",
        ));
    }
    check_finite(est)?;
    check_finite(reference)?;
    let n = est.len();
    if n < 3 {
        return Err(EstimationError::NoData("need at least 3 samples"));
    }
    let me = est.iter().sum::<f64>() / n as f64;
    let mr = reference.iter().sum::<f64>() / n as f64;
    let e: Vec<f64> = est.iter().map(|v| v - me).collect();
    let r: Vec<f64> = reference.iter().map(|v| v - mr).collect();
    // Every lag is summed over the same reference samples [M, n − M): with a shrinking
    // overlap instead, the overlap length (not the signal) would dominate the peak of a
    // slow signal and pull the lag towards zero.
    let max_lag = ((max_lag_s / dt).round() as usize).min((n - 3) / 2);
    let lo = max_lag;
    let hi = n - max_lag;
    let max_lag = max_lag as isize;
    // Normalised by the energy of the shifted estimate window (the reference window is
    // fixed), so a window that merely holds more energy does not win.
    let corr = |lag: isize| -> f64 {
        let (mut s, mut ee) = (0.0, 0.0);
        for i in lo..hi {
            let ev = e[(i as isize + lag) as usize];
            s += ev * r[i];
            ee += ev * ev;
        }
        if ee > 0.0 {
            s / ee.sqrt()
        } else {
            0.0
        }
    };
    let mut best_lag = 0isize;
    let mut best = f64::NEG_INFINITY;
    for lag in -max_lag..=max_lag {
        let c = corr(lag);
        if c > best {
            best = c;
            best_lag = lag;
        }
    }
    // Parabolic refinement, only strictly inside the search window.
    let mut frac = 0.0;
    if best_lag > -max_lag && best_lag < max_lag {
        let (cm, cp) = (corr(best_lag - 1), corr(best_lag + 1));
        let denom = cm - 2.0 * best + cp;
        if denom < 0.0 {
            frac = (0.5 * (cm - cp) / denom).clamp(-0.5, 0.5);
        }
    }
    Ok((best_lag as f64 + frac) * dt)
}

/// Noise level: the standard deviation of `signal − centred moving average` over the
/// samples `i` whose whole window `[i − h, i + h]` lies inside the signal and inside the
/// mask (`h = window_samples / 2`, so the window has `2h + 1` samples). Plateau edges
/// therefore do not leak steps into the noise.
pub fn noise_std(
    signal: &[f64],
    window_samples: usize,
    mask: &[bool],
) -> Result<f64, EstimationError> {
    same_len(signal.len(), mask.len())?;
    check_finite(signal)?;
    let h = window_samples / 2;
    if h == 0 {
        return Err(EstimationError::InvalidParameter(
            "window_samples must be >= 2",
        ));
    }
    let n = signal.len();
    // Prefix sums of the signal and of the mask.
    let mut ps = vec![0.0; n + 1];
    let mut pm = vec![0usize; n + 1];
    for (i, (&x, &m)) in signal.iter().zip(mask).enumerate() {
        ps[i + 1] = ps[i] + x;
        pm[i + 1] = pm[i] + usize::from(m);
    }
    let w = 2 * h + 1;
    let mut resid = Vec::new();
    for (i, &x) in signal.iter().enumerate().take(n.saturating_sub(h)).skip(h) {
        let (a, b) = (i - h, i + h + 1);
        if pm[b] - pm[a] == w {
            let avg = (ps[b] - ps[a]) / w as f64;
            resid.push(x - avg);
        }
    }
    if resid.len() < 2 {
        return Err(EstimationError::NoData(
            "no sample with a full window inside the mask",
        ));
    }
    let mean = resid.iter().sum::<f64>() / resid.len() as f64;
    let var = resid.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (resid.len() - 1) as f64;
    Ok(var.sqrt())
}

/// Mean over plateaus of `|mean(est) − mean(ref)| / |mean(ref)|` (criterion A of the
/// brief). Plateaus with `|mean(ref)| < min_ref_abs` (e.g. the zero-load ones) are skipped;
/// plateaus are clipped to the series and empty ones skipped.
pub fn plateau_relative_error(
    est: &[f64],
    reference: &[f64],
    plateaus: &[(usize, usize)],
    min_ref_abs: f64,
) -> Result<f64, EstimationError> {
    same_len(est.len(), reference.len())?;
    check_finite(est)?;
    check_finite(reference)?;
    let n = est.len();
    let (mut sum, mut count) = (0.0, 0usize);
    for &(s, e) in plateaus {
        let e = e.min(n);
        if s >= e {
            continue;
        }
        let len = (e - s) as f64;
        let me = est[s..e].iter().sum::<f64>() / len;
        let mr = reference[s..e].iter().sum::<f64>() / len;
        if mr.abs() < min_ref_abs || mr == 0.0 {
            continue;
        }
        sum += (me - mr).abs() / mr.abs();
        count += 1;
    }
    if count == 0 {
        return Err(EstimationError::NoData(
            "no plateau with a large enough reference",
        ));
    }
    Ok(sum / count as f64)
}

/// Per-plateau bias `mean(est) − mean(ref)` (clipped, empty plateaus give `None`).
pub fn plateau_bias(
    est: &[f64],
    reference: &[f64],
    plateaus: &[(usize, usize)],
) -> Result<Vec<Option<f64>>, EstimationError> {
    same_len(est.len(), reference.len())?;
    let n = est.len();
    Ok(plateaus
        .iter()
        .map(|&(s, e)| {
            let e = e.min(n);
            (s < e).then(|| {
                let len = (e - s) as f64;
                (est[s..e].iter().sum::<f64>() - reference[s..e].iter().sum::<f64>()) / len
            })
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    fn reference_signal(n: usize, dt: f64) -> Vec<f64> {
        (0..n)
            .map(|i| {
                let t = i as f64 * dt;
                10.0 * (2.0 * std::f64::consts::PI * 0.7 * t).sin()
                    + 4.0 * (2.0 * std::f64::consts::PI * 2.3 * t).sin()
            })
            .collect()
    }

    #[test]
    fn rmse_and_masks() {
        let r = vec![0.0; 4];
        let e = vec![1.0, -1.0, 3.0, 0.0];
        assert!((rmse(&e, &r).unwrap() - (11.0f64 / 4.0).sqrt()).abs() < 1e-12);
        let m = plateau_mask(4, &[(0, 2)]);
        assert_eq!(m, [true, true, false, false]);
        assert!((rmse_on_mask(&e, &r, &m).unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(max_abs_on_mask(&e, &r, &m).unwrap(), 1.0);
        assert_eq!(max_abs_on_mask(&e, &r, &[true; 4]).unwrap(), 3.0);
        assert!(matches!(
            rmse_on_mask(&e, &r, &[false; 4]),
            Err(EstimationError::NoData(_))
        ));
        assert!(matches!(
            rmse(&e, &r[..3]),
            Err(EstimationError::LengthMismatch { .. })
        ));
        let mut bad = e.clone();
        bad[1] = f64::NAN;
        assert_eq!(rmse(&bad, &r), Err(EstimationError::NonFinite { index: 1 }));
        assert_eq!(plateau_mask(3, &[(1, 10)]), [false, true, true]);
    }

    #[test]
    fn lag_of_known_delay() {
        let dt = 1e-3;
        let r = reference_signal(6000, dt);
        for d in [0usize, 7, 23] {
            // est[i] = ref[i - d]: the estimate lags by d samples.
            let est: Vec<f64> = (0..r.len())
                .map(|i| if i >= d { r[i - d] } else { r[0] })
                .collect();
            let lag = lag_by_xcorr(&est, &r, dt, 0.2).unwrap();
            assert!((lag - d as f64 * dt).abs() < 0.2 * dt, "d={d}: {lag}");
            // Swapped roles: negative.
            let lead = lag_by_xcorr(&r, &est, dt, 0.2).unwrap();
            assert!((lead + d as f64 * dt).abs() < 0.2 * dt, "d={d}: {lead}");
        }
        // A first-order lag of 10 ms shows up near 10 ms on slow signals.
        let tau = 0.01;
        let a = (-dt / tau).exp();
        let mut y = r[0];
        let est: Vec<f64> = r
            .iter()
            .map(|&u| {
                y = a * y + (1.0 - a) * u;
                y
            })
            .collect();
        let lag = lag_by_xcorr(&est, &r, dt, 0.2).unwrap();
        assert!((lag - tau).abs() < 2.5e-3, "{lag}");
        // Offsets do not matter (mean removed).
        let shifted: Vec<f64> = est.iter().map(|v| v + 100.0).collect();
        assert!((lag_by_xcorr(&shifted, &r, dt, 0.2).unwrap() - lag).abs() < 1e-9);
    }

    #[test]
    fn noise_std_of_known_noise() {
        let dt = 1e-3;
        let n = 20_000;
        let clean: Vec<f64> = (0..n)
            .map(|i| 5.0 + 0.5 * (i as f64 * dt * 0.3).sin())
            .collect();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let noise = Normal::new(0.0, 0.4).unwrap();
        let noisy: Vec<f64> = clean.iter().map(|c| c + noise.sample(&mut rng)).collect();
        let mask = plateau_mask(n, &[(1000, 9000), (11_000, 19_000)]);
        let s = noise_std(&noisy, 100, &mask).unwrap();
        // Moving-average removal shrinks the std by sqrt(1 - 1/101).
        let expect = 0.4 * (1.0f64 - 1.0 / 101.0).sqrt();
        assert!((s - expect).abs() < 0.01, "{s} vs {expect}");
        // A clean step across the mask boundary does not count as noise.
        let mut stepped = clean.clone();
        for v in stepped.iter_mut().skip(10_000) {
            *v += 30.0;
        }
        let s_clean = noise_std(&stepped, 100, &mask).unwrap();
        assert!(s_clean < 1e-4, "{s_clean}");
        assert!(noise_std(&stepped, 100, &vec![true; n]).unwrap() > 0.5);
        assert!(matches!(
            noise_std(&noisy, 1, &mask),
            Err(EstimationError::InvalidParameter(_))
        ));
    }

    #[test]
    fn plateau_relative_error_and_bias() {
        let reference = [10.0, 10.0, 0.0, 0.0, -20.0, -20.0];
        let est = [11.0, 11.0, 0.3, 0.3, -19.0, -19.0];
        let p = [(0, 2), (2, 4), (4, 6)];
        // Plateau 2 (zero reference) skipped: mean(0.1, 0.05) = 0.075.
        let e = plateau_relative_error(&est, &reference, &p, 1.0).unwrap();
        assert!((e - 0.075).abs() < 1e-12, "{e}");
        let b = plateau_bias(&est, &reference, &p).unwrap();
        assert_eq!(b.len(), 3);
        assert!((b[1].unwrap() - 0.3).abs() < 1e-12);
        assert!(matches!(
            plateau_relative_error(&est, &reference, &[(2, 4)], 1.0),
            Err(EstimationError::NoData(_))
        ));
        assert_eq!(plateau_bias(&est, &reference, &[(7, 9)]).unwrap(), [None]);
    }
}
