//! Done-when line 2 of issue 32, from the plant's truth: with the plant's Kt drifting 10 % down
//! and its friction 20 % up during a lockstep run (plant_set steps of
//! examples/bench-tests/drift.toml: PATCH /params on the plant while target-rt is parked at the
//! cycle), the adaptive estimate's plateau RMSE after the drift stays within 2x its value in
//! the same run without drift, while the fixed-model Kalman observer's grows.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use rig_tests::{bin, scratch};

/// Capture rows joined with the truth row of the same SYNC (truth `sync` = cycle + 1, as the
/// bench joins them): (t, capture columns, truth columns).
struct Run {
    t: Vec<f64>,
    cols: HashMap<String, Vec<f64>>,
}

fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .filter(|l| !l.is_empty())
        .map(|l| {
            l.split(',')
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    (header, rows)
}

fn load(dir: &Path) -> Run {
    let (ch, crows) = read_csv(&dir.join("capture.csv"));
    let (th, trows) = read_csv(&dir.join("truth.csv"));
    let sync = th.iter().position(|h| h == "sync").expect("truth sync");
    let by_sync: HashMap<u64, usize> = trows
        .iter()
        .enumerate()
        .map(|(i, r)| (r[sync] as u64, i))
        .collect();
    let cyc = ch.iter().position(|h| h == "cycle").expect("cycle");
    let ts = ch.iter().position(|h| h == "t_s").expect("t_s");
    let want_c = [
        "x.f_adaptive",
        "x.f_kalman",
        "x.kt_adaptive",
        "x.fc_pos_adaptive",
    ];
    let want_t = [
        "x.force_true_n",
        "x.weight_n",
        "x.motor_torque_nm",
        "x.current_a",
    ];
    let mut run = Run {
        t: Vec::new(),
        cols: HashMap::new(),
    };
    for r in &crows {
        let Some(&ti) = by_sync.get(&(r[cyc] as u64 + 1)) else {
            continue;
        };
        run.t.push(r[ts]);
        for n in want_c {
            let i = ch.iter().position(|h| h == n).expect(n);
            run.cols.entry(n.into()).or_default().push(r[i]);
        }
        for n in want_t {
            let i = th.iter().position(|h| h == n).expect(n);
            run.cols
                .entry(format!("truth.{n}"))
                .or_default()
                .push(trows[ti][i]);
        }
    }
    run
}

impl Run {
    fn col(&self, n: &str) -> &[f64] {
        self.cols.get(n).map(Vec::as_slice).expect(n)
    }

    /// RMSE of `signal` against the true force over the load plateaus (weight steady ≥ 1 s)
    /// inside [t0, t1], skipping `settle` s at each plateau's start.
    fn plateau_rmse(&self, signal: &str, t0: f64, t1: f64, settle: f64) -> f64 {
        let (est, tru, w) = (
            self.col(signal),
            self.col("truth.x.force_true_n"),
            self.col("truth.x.weight_n"),
        );
        let sel: Vec<usize> = (0..self.t.len())
            .filter(|&i| self.t[i] >= t0 && self.t[i] <= t1)
            .collect();
        let (mut se, mut n, mut start) = (0.0, 0usize, 0usize);
        for k in 1..=sel.len() {
            if k == sel.len() || (w[sel[k]] - w[sel[start]]).abs() > 0.05 {
                let a = self.t[sel[start]];
                if self.t[sel[k - 1]] - a >= 1.0 {
                    for &i in &sel[start..k] {
                        if self.t[i] >= a + settle {
                            se += (est[i] - tru[i]).powi(2);
                            n += 1;
                        }
                    }
                }
                start = k;
            }
        }
        assert!(
            n > 1000,
            "{signal}: only {n} plateau samples in [{t0}, {t1}]"
        );
        (se / n as f64).sqrt()
    }

    fn mean(&self, signal: &str, t0: f64, t1: f64) -> f64 {
        let v: Vec<f64> = (0..self.t.len())
            .filter(|&i| self.t[i] >= t0 && self.t[i] <= t1)
            .map(|i| self.col(signal)[i])
            .collect();
        v.iter().sum::<f64>() / v.len() as f64
    }

    /// The plant's N·Kt at the end, from the truth (joint torque over current).
    fn true_n_kt(&self, t0: f64) -> f64 {
        let (tq, i) = (
            self.col("truth.x.motor_torque_nm"),
            self.col("truth.x.current_a"),
        );
        let r: Vec<f64> = (0..self.t.len())
            .filter(|&k| self.t[k] >= t0 && i[k].abs() > 0.1)
            .map(|k| tq[k] / i[k])
            .collect();
        r.iter().sum::<f64>() / r.len() as f64
    }
}

fn repo_file(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

#[test]
fn adaptive_estimate_follows_a_kt_and_friction_drift() {
    let dir = scratch("adaptive-drift");
    let out = Command::new(bin("target-rt"))
        .arg("test")
        .arg(repo_file("examples/bench-tests/drift.toml"))
        .args(["--jobs", "2", "--report-dir"])
        .arg(&dir)
        .arg("--plant-bin")
        .arg(bin("plant-emulator"))
        .output()
        .expect("running target-rt test");
    let log = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "bench suite failed:\n{log}");
    let base = load(&dir.join("drift").join("no_drift"));
    let drift = load(&dir.join("drift").join("drift"));
    let base_pairs = load(&dir.join("drift").join("no_drift_pairs"));
    let pairs = load(&dir.join("drift").join("drift_pairs"));
    // The truth drifted (and the reference run did not): N·Kt 19.2 -> 17.28 N·m/A.
    assert!((base.true_n_kt(60.0) - 19.2).abs() < 1e-6);
    assert!((drift.true_n_kt(60.0) - 17.28).abs() < 1e-6);
    // Plateaus after the drift (it ends at 31 s; the late plateaus are 3, 1, 2 kg).
    let (t0, t1) = (42.0, 72.0);
    let ad0 = base.plateau_rmse("x.f_adaptive", t0, t1, 1.0);
    let ad1 = drift.plateau_rmse("x.f_adaptive", t0, t1, 1.0);
    let kf0 = base.plateau_rmse("x.f_kalman", t0, t1, 1.0);
    let kf1 = drift.plateau_rmse("x.f_kalman", t0, t1, 1.0);
    let kt0 = base.mean("x.kt_adaptive", 60.0, 72.0);
    let kt1 = drift.mean("x.kt_adaptive", 60.0, 72.0);
    // The friction scale ρ: the adapted Fc+ over the identified one.
    let model: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(repo_file("examples/bench-tests/data/friction-model-x.json"))
            .expect("model file"),
    )
    .expect("model json");
    let fc = model["fc_pos"].as_f64().expect("fc_pos");
    let rho0 = base.mean("x.fc_pos_adaptive", 60.0, 72.0) / fc;
    let rho1 = drift.mean("x.fc_pos_adaptive", 60.0, 72.0) / fc;
    let rho_pre = drift.mean("x.fc_pos_adaptive", 20.0, 22.0) / fc;
    eprintln!(
        "plateau RMSE after the drift: adaptive {ad1:.3} N (no drift {ad0:.3} N, ratio {:.3}), \
         fixed-model Kalman {kf1:.3} N (no drift {kf0:.3} N, ratio {:.3}); adapted Kt {kt1:.4} \
         (no drift {kt0:.4}, ratio {:.4}); friction scale 60-72 s {rho1:.4} (no drift \
         {rho0:.4}; drift run before the drift {rho_pre:.4})",
        ad1 / ad0,
        kf1 / kf0,
        kt1 / kt0
    );
    assert!(ad1 <= 2.0 * ad0, "adaptive {ad1} > 2 x {ad0}");
    assert!(
        kf1 >= 1.5 * kf0,
        "fixed model did not degrade: {kf1} vs {kf0}"
    );
    assert!(
        ad1 < kf1,
        "adaptive {ad1} not better than the fixed model {kf1}"
    );
    // The adapted Kt followed the truth's -10 % (relative to its no-drift value).
    assert!(
        (kt1 / kt0 - 0.9).abs() < 0.03,
        "adapted Kt ratio {} (truth 0.9)",
        kt1 / kt0
    );
    // With the reversal pairs the friction scale follows the plant's +20 % (the adapted Fc+
    // over the identified one, 60-72 s) and the adaptive estimate keeps within 2x of the
    // no-drift run; Kt follows as without them.
    let ad2 = pairs.plateau_rmse("x.f_adaptive", t0, t1, 1.0);
    let ad0p = base_pairs.plateau_rmse("x.f_adaptive", t0, t1, 1.0);
    let rho0p = base_pairs.mean("x.fc_pos_adaptive", 60.0, 72.0) / fc;
    let kt2 = pairs.mean("x.kt_adaptive", 60.0, 72.0);
    let rho2 = pairs.mean("x.fc_pos_adaptive", 60.0, 72.0) / fc;
    let rho2_pre = pairs.mean("x.fc_pos_adaptive", 20.0, 22.0) / fc;
    eprintln!(
        "with reversal pairs: adaptive plateau RMSE {ad2:.3} N (no drift {ad0p:.3} N, ratio \
         {:.3}), adapted Kt {kt2:.4} (ratio {:.4}), friction scale 60-72 s {rho2:.4} (20-22 s \
         {rho2_pre:.4}; no drift {rho0p:.4})",
        ad2 / ad0p,
        kt2 / kt0
    );
    assert!(
        (rho2 - 1.2).abs() <= 0.05 * 1.2,
        "friction scale {rho2} (truth 1.2)"
    );
    assert!(
        (rho2_pre - 1.0).abs() <= 0.05,
        "friction scale before the drift {rho2_pre}"
    );
    assert!(
        (rho0p - 1.0).abs() <= 0.05,
        "friction scale without drift {rho0p}"
    );
    assert!(ad2 <= 2.0 * ad0p, "adaptive with pairs {ad2} > 2 x {ad0p}");
    assert!((kt2 / kt0 - 0.9).abs() < 0.03, "Kt ratio {}", kt2 / kt0);
}
