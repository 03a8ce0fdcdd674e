//! Restarts on one plant, judged by its ground truth (issue 24's criterion): a series of
//! target-rt runs, each holding its own angle, so that each start begins where the previous
//! run's brakes left the arm. safe_starts.rs (the torque controllers) and motion_commands.rs
//! (csp / csv) run the same series.

use serde_json::Value;

use crate::run::Rig;
use crate::{finish, operation_enabled, report, send_signal, Csv};

/// One start as the truth shows it: the 0.5 s after both drives reached OPERATION ENABLED.
#[derive(Debug, Clone, Copy)]
pub struct Start {
    /// The angle per axis at the enable (rad).
    pub theta0: [f64; 2],
    /// The holding torque per axis there, |tau_gravity| (N·m).
    pub hold: [f64; 2],
    /// The largest |motor torque| in the 0.5 s after (N·m).
    pub peak_torque: [f64; 2],
    /// The largest |omega| in the 0.5 s after (rad/s).
    pub peak_omega: [f64; 2],
}

/// Every start in a truth file (a rising edge of "both drives OPERATION ENABLED").
pub fn starts_in_truth(t: &Csv) -> Vec<Start> {
    let time = t.col("t_s");
    let cols = |s: &str| [t.col(&format!("x.{s}")), t.col(&format!("y.{s}"))];
    let (sw, theta, omega, torque, grav) = (
        cols("statusword"),
        cols("theta"),
        cols("omega"),
        cols("motor_torque_nm"),
        cols("tau_gravity"),
    );
    let oe = |r: usize| operation_enabled(sw[0][r]) && operation_enabled(sw[1][r]);
    let mut out = Vec::new();
    for r in 1..time.len() {
        if !oe(r) || oe(r - 1) {
            continue;
        }
        let mut s = Start {
            theta0: [theta[0][r], theta[1][r]],
            hold: [grav[0][r].abs(), grav[1][r].abs()],
            peak_torque: [0.0; 2],
            peak_omega: [0.0; 2],
        };
        for q in r..time.len() {
            if time[q] > time[r] + 0.5 {
                break;
            }
            for i in 0..2 {
                s.peak_torque[i] = s.peak_torque[i].max(torque[i][q].abs());
                s.peak_omega[i] = s.peak_omega[i].max(omega[i][q].abs());
            }
        }
        out.push(s);
    }
    out
}

/// The criterion: peak torque <= 1.5 x hold + 2 N·m and |omega| <= 0.2 rad/s.
pub fn judge(starts: &[Start], what: &str) {
    let mut bad = Vec::new();
    for (n, s) in starts.iter().enumerate() {
        println!("{what} start {n}: {s:?}");
        for i in 0..2 {
            if s.peak_torque[i] > 1.5 * s.hold[i] + 2.0 || s.peak_omega[i] > 0.2 {
                bad.push(format!("start {n} axis {i}: {s:?}"));
            }
        }
    }
    assert!(bad.is_empty(), "{what}: {bad:#?}");
}

/// The runs of [`restarts`] on one plant of `rig` (`--rt-priority 0`, truth in
/// `truth.csv`): run `n` is target-rt with `runs[n].0` (controller and any further
/// arguments) holding `ref_kind=hold` at `ref_amplitude=runs[n].1`, reporting to
/// `report-n.json`, given `secs` to finish cleanly. Each report must name the start's offset
/// as `theta0 - target` per axis; `check(n, target, report)` asserts what else the caller
/// wants of it. The plant is stopped with SIGTERM (which flushes its truth) and the truth's
/// starts returned.
pub fn restarts(
    rig: &Rig,
    runs: &[(Vec<String>, f64)],
    secs: u64,
    mut check: impl FnMut(usize, f64, &Value),
) -> Vec<Start> {
    let truth = rig.path("truth.csv");
    let plant = rig
        .plant()
        .args(["--rt-priority", "0"])
        .truth(&truth)
        .start();
    for (n, (ctrl, target)) in runs.iter().enumerate() {
        let rep = rig.path(&format!("report-{n}.json"));
        let (code, out, err) = rig
            .target()
            .args(ctrl.iter().cloned())
            .set("ref_kind=hold")
            .set(format!("ref_amplitude={target}"))
            .report(&rep)
            .run(secs);
        assert_eq!(
            code, 0,
            "{} run {n} ({ctrl:?} -> {target})\n{out}\n{err}",
            rig.mode
        );
        let r = report(&rep);
        for a in r["start"]["axes"].as_array().expect("start.axes") {
            let off = a["offset_rad"].as_f64().expect("offset_rad");
            let theta0 = a["theta0_rad"].as_f64().expect("theta0_rad");
            assert!((off - (theta0 - target)).abs() < 1e-9, "{a}");
        }
        check(n, *target, &r);
    }
    assert!(send_signal(plant.0.id(), "TERM"));
    let _ = finish(plant, 20);
    starts_in_truth(&Csv::read(&truth))
}
