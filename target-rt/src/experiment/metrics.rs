//! The experiments' quality figures of each force source against the ground truth.

use rig_estimation::metrics as m;
use serde::Serialize;

/// Figures of one source against the true interaction force (None, JSON `null`, where
/// undefined for the experiment, e.g. no plateau). JSON: one object per source in
/// `metrics.json`, one key per field.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct SourceMetrics {
    /// `rmse_n`: RMS error over all run-phase samples (N).
    pub rmse_n: Option<f64>,
    /// `rmse_plateau_n`: RMS error over the plateau windows only (N).
    pub rmse_plateau_n: Option<f64>,
    /// `max_plateau_error_n`: largest absolute error inside the plateau windows (N).
    pub max_plateau_error_n: Option<f64>,
    /// `lag_ms`: delay behind the truth by cross-correlation (ms; positive when lagging).
    pub lag_ms: Option<f64>,
    /// `noise_std_n`: standard deviation around a 0.1 s centred moving average, on the
    /// plateaus if any, else over the whole run (N).
    pub noise_std_n: Option<f64>,
    /// `plateau_rel_error_true`: mean over plateaus of |mean estimate - mean truth| / |mean
    /// truth| (a fraction; plateaus below 1 N skipped).
    pub plateau_rel_error_true: Option<f64>,
    /// `plateau_rel_error_weight`: the same against the nominal weight force m·g.
    pub plateau_rel_error_weight: Option<f64>,
}

/// The six sources the experiments compare: `metrics.json`, one key per source.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct MetricsTable {
    /// `dob`: the DOB with gravity, without friction compensation (capture `f_dob`).
    pub dob: SourceMetrics,
    /// `dob_friction`: the RTOB, DOB with friction and gravity compensation
    /// (`f_dob_friction`).
    pub dob_friction: SourceMetrics,
    /// `momentum`: the generalized-momentum observer (`f_momentum`).
    pub momentum: SourceMetrics,
    /// `kalman`: the Kalman force observer (`f_kalman`).
    pub kalman: SourceMetrics,
    /// `kalman_static`: the standstill estimate, `f_kalman` averaged over one dither period
    /// (`f_static`).
    pub kalman_static: SourceMetrics,
    /// `sensor`: the emulated force sensor (`f_sensor`), the reference to beat.
    pub sensor: SourceMetrics,
}

impl MetricsTable {
    /// (name, metrics) in table order.
    pub fn rows(&self) -> [(&'static str, &SourceMetrics); 6] {
        [
            ("dob", &self.dob),
            ("dob_friction", &self.dob_friction),
            ("momentum", &self.momentum),
            ("kalman", &self.kalman),
            ("kalman_static", &self.kalman_static),
            ("sensor", &self.sensor),
        ]
    }

    /// A fixed-width text table.
    pub fn render(&self) -> String {
        let f = |v: Option<f64>, scale: f64, digits: usize| match v {
            Some(x) if x.is_finite() => format!("{:.*}", digits, x * scale),
            _ => "-".to_string(),
        };
        let mut s = format!(
            "{:<13} {:>8} {:>9} {:>10} {:>7} {:>8} {:>10} {:>10}\n",
            "source", "RMSE N", "plat. N", "max plat N", "lag ms", "noise N", "rel. true", "rel. W"
        );
        for (name, r) in self.rows() {
            s.push_str(&format!(
                "{:<13} {:>8} {:>9} {:>10} {:>7} {:>8} {:>9}% {:>9}%\n",
                name,
                f(r.rmse_n, 1.0, 3),
                f(r.rmse_plateau_n, 1.0, 3),
                f(r.max_plateau_error_n, 1.0, 3),
                f(r.lag_ms, 1.0, 1),
                f(r.noise_std_n, 1.0, 3),
                f(r.plateau_rel_error_true, 100.0, 2),
                f(r.plateau_rel_error_weight, 100.0, 2),
            ));
        }
        s
    }
}

/// Plateaus of a piecewise-constant reference: runs where it stays within `tol` of its value
/// for at least `min_len` samples, each taken from `skip` samples after the run starts for
/// `len` samples (the brief: 1.0 s to 4.5 s after each step).
pub fn plateaus(
    reference: &[f64],
    tol: f64,
    min_len: usize,
    skip: usize,
    len: usize,
) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = 0;
    for i in 1..=reference.len() {
        let ends = i == reference.len() || (reference[i] - reference[start]).abs() > tol;
        if ends {
            if i - start >= min_len {
                let a = start + skip;
                let b = a.saturating_add(len).min(i);
                if b > a {
                    out.push((a, b));
                }
            }
            start = i;
        }
    }
    out
}

/// Computes one source's figures. `truth` is the true tangential force, `weight` the nominal
/// weight force m·g, `plateaus` index ranges, `dt` the sample time.
pub fn source_metrics(
    est: &[f64],
    truth: &[f64],
    weight: &[f64],
    plateaus: &[(usize, usize)],
    dt: f64,
) -> SourceMetrics {
    let n = est.len().min(truth.len());
    let (est, truth) = (&est[..n], &truth[..n]);
    let mask = m::plateau_mask(n, plateaus);
    let any_plateau = mask.iter().any(|b| *b);
    let ok = |r: Result<f64, rig_estimation::EstimationError>| r.ok().filter(|v| v.is_finite());
    SourceMetrics {
        rmse_n: ok(m::rmse(est, truth)),
        rmse_plateau_n: if any_plateau {
            ok(m::rmse_on_mask(est, truth, &mask))
        } else {
            None
        },
        max_plateau_error_n: if any_plateau {
            ok(m::max_abs_on_mask(est, truth, &mask))
        } else {
            None
        },
        lag_ms: ok(m::lag_by_xcorr(est, truth, dt, 0.2)).map(|s| s * 1e3),
        noise_std_n: if any_plateau {
            ok(m::noise_std(est, (0.1 / dt).round() as usize, &mask))
        } else {
            ok(m::noise_std(
                est,
                (0.1 / dt).round() as usize,
                &vec![true; n],
            ))
        },
        plateau_rel_error_true: ok(m::plateau_relative_error(est, truth, plateaus, 1.0)),
        plateau_rel_error_weight: if weight.len() >= n {
            ok(m::plateau_relative_error(est, &weight[..n], plateaus, 1.0))
        } else {
            None
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plateaus_follow_the_steps() {
        let mut r = vec![0.0; 100];
        r.extend(vec![5.0; 100]);
        r.extend(vec![0.0; 30]);
        let p = plateaus(&r, 1e-9, 50, 10, 35);
        assert_eq!(p, vec![(10, 45), (110, 145)]);
    }

    #[test]
    fn perfect_estimate_has_zero_error_and_a_delayed_one_shows_its_lag() {
        let dt = 1e-3;
        let truth: Vec<f64> = (0..4000)
            .map(|k| if (k / 1000) % 2 == 1 { 10.0 } else { 0.0 })
            .collect();
        let p = plateaus(&truth, 1e-9, 900, 100, 800);
        let m = source_metrics(&truth, &truth, &truth, &p, dt);
        assert_eq!(m.rmse_n, Some(0.0));
        assert_eq!(m.plateau_rel_error_true, Some(0.0));
        let delayed: Vec<f64> = (0..4000)
            .map(|k| if k < 7 { 0.0 } else { truth[k - 7] })
            .collect();
        let m = source_metrics(&delayed, &truth, &truth, &p, dt);
        assert!((m.lag_ms.unwrap() - 7.0).abs() < 0.5, "{m:?}");
        assert_eq!(
            m.rmse_plateau_n,
            Some(0.0),
            "delay ends before the plateau window"
        );
    }
}
