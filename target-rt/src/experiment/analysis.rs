//! What the scenarios compute from a joined run: per-pass friction samples, force metrics
//! and benchmark lines, accelerations.

use std::path::{Path, PathBuf};

use anyhow::Result;
use rig_estimation::SweepPoint;

use super::data::Joined;
use super::metrics::{source_metrics, MetricsTable};
use crate::reference::SweepPlan;

/// Sums over one sweep pass's cruise samples, for its means in the friction table.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct PassSums {
    /// Sum of the joint velocity (rad/s).
    pub omega: f64,
    /// Sum of the DOB disturbance torque (N·m).
    pub tau_dis: f64,
    /// Sum of the plant's true friction torque (N·m).
    pub true_friction: f64,
    /// Sum of the joint angle (rad).
    pub theta: f64,
    /// Number of samples summed.
    pub samples: usize,
}

impl PassSums {
    /// The mean of `sum` (one of the fields) over the samples.
    pub fn mean(&self, sum: f64) -> f64 {
        sum / self.samples as f64
    }
}

/// The sample indices of each pass's steady cruise (after a settling time), by pass.
pub(super) fn cruise_samples(plan: &SweepPlan, t: &[f64]) -> Vec<Vec<usize>> {
    let mut per_pass: Vec<Vec<usize>> = vec![Vec::new(); plan.count];
    for (k, &tk) in t.iter().enumerate() {
        let ph = plan.phase(tk);
        let settle = (0.4 * plan.cruise[ph.pass.min(plan.count - 1)]).min(0.5);
        if ph.cruising && ph.since_cruise_start > settle {
            per_pass[ph.pass].push(k);
        }
    }
    per_pass
}

/// The same number of points from every pass with samples (the smallest pass's count, spread
/// evenly over each pass): the paper averages per sweep (eq 8), so every velocity weighs the
/// same, while the spread of angles inside a pass still identifies the gravity term.
pub(super) fn equal_per_pass(
    per_pass: &[Vec<usize>],
    omega: &[f64],
    tau_dis: &[f64],
    theta: &[f64],
) -> Vec<SweepPoint> {
    let per = per_pass
        .iter()
        .filter(|p| !p.is_empty())
        .map(Vec::len)
        .min()
        .unwrap_or(0);
    let mut points = Vec::new();
    for idx in per_pass {
        if idx.is_empty() || per == 0 {
            continue;
        }
        for i in 0..per {
            let k = idx[i * idx.len() / per];
            points.push(SweepPoint {
                velocity: omega[k],
                torque: tau_dis[k],
                theta_mean: theta[k],
            });
        }
    }
    points
}

/// The sums of each pass's cruise samples, by pass.
pub(super) fn pass_sums(
    per_pass: &[Vec<usize>],
    omega: &[f64],
    tau_dis: &[f64],
    true_friction: &[f64],
    theta: &[f64],
) -> Vec<PassSums> {
    per_pass
        .iter()
        .map(|idx| {
            let mut p = PassSums::default();
            for &k in idx {
                p.omega += omega[k];
                p.tau_dis += tau_dis[k];
                p.true_friction += true_friction[k];
                p.theta += theta[k];
                p.samples += 1;
            }
            p
        })
        .collect()
}

/// The metrics of every force source of axis `name` against the truth, on the plateaus
/// `plats` (sample ranges).
pub(super) fn metrics_for(
    j: &Joined,
    name: &str,
    plats: &[(usize, usize)],
) -> Result<MetricsTable> {
    let truth = j.truth(&format!("{name}.force_true_n"))?;
    let weight = j.truth(&format!("{name}.weight_n"))?;
    let m = |col: &str| -> Result<_> {
        let est = j.cap(&format!("{name}.{col}"))?;
        Ok(source_metrics(&est, &truth, &weight, plats, j.dt))
    };
    Ok(MetricsTable {
        dob: m("f_dob")?,
        dob_friction: m("f_dob_friction")?,
        momentum: m("f_momentum")?,
        kalman: m("f_kalman")?,
        kalman_static: m("f_static")?,
        sensor: m("f_sensor")?,
    })
}

/// The benchmark lines of a summary: plateau RMSE against the sensor's, the lag, and what
/// friction compensation buys.
pub(super) fn benchmark_lines(t: &MetricsTable, g: f64) -> String {
    let mut s = String::new();
    if let (Some(e), Some(sn)) = (t.dob_friction.rmse_plateau_n, t.sensor.rmse_plateau_n) {
        let ratio = e / sn;
        s.push_str(&format!(
            "benchmark: dob_friction plateau RMSE / sensor plateau RMSE = {:.3} / {:.3} = {:.3} (target <= 0.95): {}\n",
            e,
            sn,
            ratio,
            if ratio <= 0.95 { "met" } else { "NOT met" }
        ));
    }
    if let Some(lag) = t.dob_friction.lag_ms {
        s.push_str(&format!(
            "benchmark: dob_friction lag {:.1} ms at g = {} rad/s (target <= 15 ms): {}\n",
            lag,
            g,
            if lag <= 15.0 { "met" } else { "NOT met" }
        ));
    }
    if let (Some(e), Some(sn)) = (t.dob_friction.rmse_plateau_n, t.dob.rmse_plateau_n) {
        s.push_str(&format!(
            "friction compensation: plateau RMSE {:.3} N with, {:.3} N without ({})\n",
            e,
            sn,
            if e < sn {
                "improves"
            } else {
                "does NOT improve"
            }
        ));
    }
    s
}

/// What the patient feels of the standstill dither, from the plant's truth: the part of each
/// signal that a centred mean over one dither period removes, on the plateaus `plats`.
/// JSON: `dither.json`.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, PartialEq)]
pub(crate) struct DitherFelt {
    /// `amplitude_nm`, `frequency_hz`: the dither (joint torque).
    pub amplitude_nm: f64,
    /// Dither frequency (Hz) after rounding the period to whole samples.
    pub frequency_hz: f64,
    /// `felt_force_rms_n`, `felt_force_peak_n`: the true tangential force at the handle minus
    /// its period mean (N).
    pub felt_force_rms_n: Option<f64>,
    /// Peak of the same (N).
    pub felt_force_peak_n: Option<f64>,
    /// `handle_accel_rms_mps2`, `handle_accel_peak_mps2`: tangential acceleration of the handle,
    /// L θ̈, minus its period mean (m/s²).
    pub handle_accel_rms_mps2: Option<f64>,
    /// Peak of the same (m/s²).
    pub handle_accel_peak_mps2: Option<f64>,
    /// `handle_motion_pp_m`: the largest peak-to-peak excursion of the handle, L θ, within one
    /// dither period (m).
    pub handle_motion_pp_m: Option<f64>,
    /// `current_ripple_rms_a`: the true motor current minus its period mean (A rms).
    pub current_ripple_rms_a: Option<f64>,
    /// `copper_loss_ratio`: mean I² over mean (period-mean I)²: the extra heat (1 = none).
    pub copper_loss_ratio: Option<f64>,
}

/// Centred mean over `w` samples.
fn centred_mean(x: &[f64], w: usize) -> Vec<f64> {
    let n = x.len();
    let w = w.max(1);
    let mut prefix = vec![0.0; n + 1];
    for k in 0..n {
        prefix[k + 1] = prefix[k] + x[k];
    }
    (0..n)
        .map(|k| {
            let lo = k.saturating_sub(w / 2);
            let hi = (lo + w).min(n);
            (prefix[hi] - prefix[lo]) / (hi - lo).max(1) as f64
        })
        .collect()
}

/// The felt dither on `plats` (see [`DitherFelt`]); `lever` in m, `period` in samples.
pub(super) fn dither_felt(
    j: &Joined,
    name: &str,
    plats: &[(usize, usize)],
    dither: &rig_estimation::DitherParams,
    lever: f64,
) -> Result<DitherFelt> {
    let period = dither.period_samples(j.dt);
    let f = j.truth(&format!("{name}.force_true_n"))?;
    let alpha = j.truth(&format!("{name}.alpha"))?;
    let theta = j.truth(&format!("{name}.theta"))?;
    let current = j.truth(&format!("{name}.current_a"))?;
    let acc: Vec<f64> = alpha.iter().map(|a| a * lever).collect();
    let ripple = |x: &[f64]| -> (Option<f64>, Option<f64>) {
        let m = centred_mean(x, period);
        let (mut sq, mut peak, mut n) = (0.0, 0.0f64, 0usize);
        for &(a, b) in plats {
            for k in a..b.min(x.len()) {
                let e = x[k] - m[k];
                sq += e * e;
                peak = peak.max(e.abs());
                n += 1;
            }
        }
        if n == 0 {
            (None, None)
        } else {
            (Some((sq / n as f64).sqrt()), Some(peak))
        }
    };
    let (felt_force_rms_n, felt_force_peak_n) = ripple(&f);
    let (handle_accel_rms_mps2, handle_accel_peak_mps2) = ripple(&acc);
    let (current_ripple_rms_a, _) = ripple(&current);
    let mut pp: Option<f64> = None;
    let cm = centred_mean(&current, period);
    let (mut i2, mut m2) = (0.0, 0.0);
    for &(a, b) in plats {
        let b = b.min(theta.len());
        let mut k = a;
        while k + period <= b {
            let w = &theta[k..k + period];
            let hi = w.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let lo = w.iter().cloned().fold(f64::INFINITY, f64::min);
            let v = (hi - lo) * lever;
            pp = Some(pp.map_or(v, |p: f64| p.max(v)));
            k += period;
        }
        for k in a..b.min(current.len()) {
            i2 += current[k] * current[k];
            m2 += cm[k] * cm[k];
        }
    }
    Ok(DitherFelt {
        amplitude_nm: dither.amplitude_nm,
        frequency_hz: 1.0 / (period as f64 * j.dt),
        felt_force_rms_n,
        felt_force_peak_n,
        handle_accel_rms_mps2,
        handle_accel_peak_mps2,
        handle_motion_pp_m: pp,
        current_ripple_rms_a,
        copper_loss_ratio: if m2 > 0.0 { Some(i2 / m2) } else { None },
    })
}

impl DitherFelt {
    /// One summary line.
    pub(crate) fn line(&self) -> String {
        let f = |v: Option<f64>, d: usize| v.map_or("-".to_string(), |x| format!("{x:.*}", d));
        format!(
            "dither {:.2} N·m at {:.2} Hz: felt force {} N rms / {} N peak, handle acceleration {} / {} m/s² rms / peak, handle motion {} mm p-p, current ripple {} A rms, copper loss x{}\n",
            self.amplitude_nm,
            self.frequency_hz,
            f(self.felt_force_rms_n, 3),
            f(self.felt_force_peak_n, 3),
            f(self.handle_accel_rms_mps2, 3),
            f(self.handle_accel_peak_mps2, 3),
            f(self.handle_motion_pp_m.map(|m| m * 1e3), 4),
            f(self.current_ripple_rms_a, 4),
            f(self.copper_loss_ratio, 3),
        )
    }
}

/// Writes `metrics.json` into `dir`; returns its path.
pub(super) fn write_metrics(dir: &Path, t: &MetricsTable) -> Result<PathBuf> {
    let path = dir.join("metrics.json");
    std::fs::write(&path, serde_json::to_string_pretty(t)?)?;
    Ok(path)
}

/// Second difference of a signal (central), smoothed by a moving average of `w` samples.
pub(super) fn acceleration(x: &[f64], dt: f64, w: usize) -> Vec<f64> {
    let n = x.len();
    let mut a = vec![0.0; n];
    for k in 1..n.saturating_sub(1) {
        a[k] = (x[k + 1] - 2.0 * x[k] + x[k - 1]) / (dt * dt);
    }
    let h = w / 2;
    (0..n)
        .map(|k| {
            let lo = k.saturating_sub(h);
            let hi = (k + h + 1).min(n);
            a[lo..hi].iter().sum::<f64>() / (hi - lo) as f64
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pass_sums_and_equal_points_per_pass() {
        let per_pass = vec![vec![0, 1, 2, 3], vec![], vec![4, 5]];
        let omega = [1.0, 2.0, 3.0, 4.0, -1.0, -3.0];
        let tau = [0.5; 6];
        let truth = [0.25; 6];
        let theta = [0.0, 0.0, 0.0, 0.0, 1.0, 2.0];
        let sums = pass_sums(&per_pass, &omega, &tau, &truth, &theta);
        assert_eq!(sums.len(), 3);
        assert_eq!(sums[0].samples, 4);
        assert_eq!(sums[0].mean(sums[0].omega), 2.5);
        assert_eq!(sums[0].mean(sums[0].tau_dis), 0.5);
        assert_eq!(sums[1], PassSums::default());
        assert_eq!(sums[2].mean(sums[2].omega), -2.0);
        assert_eq!(sums[2].mean(sums[2].theta), 1.5);
        assert_eq!(sums[2].mean(sums[2].true_friction), 0.25);
        // Two points (the smallest non-empty pass) from each pass with samples.
        let pts = equal_per_pass(&per_pass, &omega, &tau, &theta);
        let v: Vec<f64> = pts.iter().map(|p| p.velocity).collect();
        assert_eq!(v, [1.0, 3.0, -1.0, -3.0]);
        assert!(equal_per_pass(&[vec![], vec![]], &omega, &tau, &theta).is_empty());
    }

    #[test]
    fn acceleration_of_a_parabola() {
        let dt = 0.01;
        let x: Vec<f64> = (0..50).map(|k| 1.5 * (k as f64 * dt).powi(2)).collect();
        let a = acceleration(&x, dt, 1);
        for &v in &a[1..49] {
            assert!((v - 3.0).abs() < 1e-6, "{v}");
        }
        assert_eq!(a[0], 0.0);
    }
}
