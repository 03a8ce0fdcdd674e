//! Issue 30 item 2: position (CSP) and velocity (CSV) commands, the two real binaries in
//! lockstep, judged by the plant's truth: the built-in `csp` and `csv` controllers track the
//! default reference, and ten restarts from a braked arm over the range are bumpless with
//! each (the criteria of safe_starts.rs).

use rig_tests::restarts::judge;
use rig_tests::run::Rig;
use rig_tests::{report, scratch, wait_exit, Csv};

/// Tracking bounds (rad), truth angle against the capture's reference, over the run phase of
/// one period (20 s) of the default 0.25 rad / 20 s sine: measured 2.4 mrad max / 0.38 mrad rms (csp),
/// 3.4 / 0.55 (csv), the largest in the start blend.
const TRACK_MAX_RAD: f64 = 6e-3;
const TRACK_RMS_RAD: f64 = 1.5e-3;

/// Per axis: (max |error|, rms error) of the truth's angle against the capture's reference
/// over the run phase. Lockstep: truth row k is the plant at SYNC k, capture row k the cycle
/// of that SYNC (two_process.rs checks the counters agree).
fn tracking(cap: &Csv, truth: &Csv, min_cycles: usize) -> [(f64, f64); 2] {
    assert_eq!(cap.rows.len(), truth.rows.len(), "one truth row per cycle");
    let running = cap.col("running");
    let mut out = [(0.0, 0.0); 2];
    for (i, a) in ["x", "y"].iter().enumerate() {
        let r = cap.col(&format!("{a}.theta_ref"));
        let th = truth.col(&format!("{a}.theta"));
        let (mut max, mut sq, mut n) = (0.0f64, 0.0, 0usize);
        for k in 0..r.len() {
            if running[k] != 1.0 {
                continue;
            }
            let e = th[k] - r[k];
            max = max.max(e.abs());
            sq += e * e;
            n += 1;
        }
        assert!(n > min_cycles, "{a}: {n} running cycles");
        out[i] = (max, (sq / n as f64).sqrt());
    }
    out
}

/// One lockstep run of `cycles` on a fresh plant with the controller `ctrl` (its target-rt
/// arguments), checked clean; returns the capture and the truth's SYNC rows.
fn lockstep_run(name: &str, ctrl: &[&str], cycles: &str) -> (Csv, Csv) {
    let rig = Rig::lockstep(&format!("motion-track-{name}"));
    let truth = rig.path("truth.csv");
    let mut plant = rig
        .plant()
        // Loading a Python FMU may take seconds on a loaded host: the plant waits.
        .args(["--idle-exit-s", "15"])
        .truth(&truth)
        .start();
    let rep = rig.path("report.json");
    let cap = rig.path("capture.csv");
    let (code, out, err) = rig
        .target()
        .args(["--cycles", cycles])
        .report(&rep)
        .capture(&cap)
        .args(ctrl.iter().copied())
        .run(600);
    assert_eq!(code, 0, "{name}\n{out}\n{err}");
    // The plant's idle exit (15 s) comes after target-rt's.
    assert!(wait_exit(&mut plant, 30), "plant did not exit cleanly");
    let r = report(&rep);
    assert_eq!(r["stop_reason"]["kind"], "requested", "{r}");
    assert_eq!(r["missed_feedback"], 0, "{r}");
    assert_eq!(r["bus"]["unexpected_frames"], 0, "{r}");
    assert_eq!(r["bus"]["malformed_frames"], 0, "{r}");
    (Csv::read(&cap), Csv::read(&truth).sync_rows())
}

/// The tracking bounds and that the torque the capture shows is the feed-forward: the
/// holding torque `-G sin(theta)`, never a cascade's torque.
fn judge_tracking(name: &str, c: &Csv, t: &Csv, min_cycles: usize) {
    let e = tracking(c, t, min_cycles);
    println!("{name}: tracking (max, rms) per axis {e:?}");
    for (i, (max, rms)) in e.iter().enumerate() {
        assert!(
            *max < TRACK_MAX_RAD && *rms < TRACK_RMS_RAD,
            "{name} axis {i}: max {max} rms {rms}"
        );
    }
    let running = c.col("running");
    let tq = c.col("x.torque_cmd");
    let theta = c.col("x.theta");
    let g = 10.59 * 1.02;
    for k in 0..tq.len() {
        if running[k] == 1.0 {
            let hold = -g * theta[k].sin();
            assert!(
                (tq[k] - hold).abs() < 0.3,
                "{name} cycle {k}: torque_cmd {} hold {hold}",
                tq[k]
            );
        }
    }
}

/// `--controller csp` and `--controller csv` track the default reference within
/// [`TRACK_MAX_RAD`] / [`TRACK_RMS_RAD`]. Neither commands 0x6071: the drives run their own
/// position / velocity loops (a drive left in CST with no target torque would let the arm
/// sink under gravity), fed forward the holding torque through 0x60B2.
#[test]
fn csp_and_csv_track_the_reference_in_lockstep() {
    for controller in ["csp", "csv"] {
        let (c, t) = lockstep_run(controller, &["--controller", controller], "20000");
        judge_tracking(controller, &c, &t, 19_000);
        // The reference moved the arm (not a run that held still).
        let th = t.col("x.theta");
        let span = th.iter().cloned().fold(f64::MIN, f64::max)
            - th.iter().cloned().fold(f64::MAX, f64::min);
        assert!(span > 0.45, "x moved {span} rad");
    }
}

/// The pythonfmu3 FMUs of fmu-controller/python (`csp_controller3.py`, `csv_controller3.py`;
/// FMI 3.0, outputs `x_position` / `x_velocity_ff` / `x_torque_ff` and `x_velocity` /
/// `x_torque_ff`, mapped by name) command position and velocity: each run gives the
/// built-in controller's truth (angles within 1e-9 rad) and tracks within the same bounds.
#[test]
#[ignore = "needs CSP_CONTROLLER_FMU and CSV_CONTROLLER_FMU (scripts/fmu/test.sh)"]
fn csp_and_csv_fmus_track_as_the_builtins_do() {
    for (controller, var) in [("csp", "CSP_CONTROLLER_FMU"), ("csv", "CSV_CONTROLLER_FMU")] {
        let fmu = std::env::var(var).unwrap_or_else(|_| panic!("{var}: the {controller} FMU"));
        // Its own scratch name: the tests run in parallel.
        let builtin = format!("{controller}-builtin");
        let (_, bt) = lockstep_run(&builtin, &["--controller", controller], "4000");
        let name = format!("{controller}-fmu");
        let (fc, ft) = lockstep_run(
            &name,
            &[
                "--controller-fmu",
                &fmu,
                "--set",
                "controller_budget_us=50000",
            ],
            "4000",
        );
        judge_tracking(&name, &fc, &ft, 3_900);
        assert_eq!(bt.rows.len(), ft.rows.len());
        for a in ["x", "y"] {
            let (b, f) = (bt.col(&format!("{a}.theta")), ft.col(&format!("{a}.theta")));
            let worst = b
                .iter()
                .zip(&f)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0, f64::max);
            assert!(
                worst < 1e-9,
                "{name} {a}: truth differs from the built-in by {worst} rad"
            );
        }
    }
}

const TARGETS: [f64; 10] = [0.3, -0.3, 0.25, -0.1, 0.3, -0.3, 0.0, 0.3, -0.25, 0.15];

/// Ten target-rt runs with controller `ctrl` on one plant, each holding its own angle, so
/// that each start begins where the previous run's brakes left the arm: every peak torque
/// within 0.5 s of the enable <= 1.5 x hold + 2 N·m and |omega| <= 0.2 rad/s (as
/// safe_starts.rs for the torque controllers), each start where the previous run ended.
fn restarts(name: &str, ctrl: &[&str]) {
    let rig = Rig::lockstep(&format!("motion-restarts-{name}"));
    let mut args: Vec<String> = vec!["--cycles".into(), "6000".into()];
    args.extend(ctrl.iter().map(|a| a.to_string()));
    let runs: Vec<(Vec<String>, f64)> = TARGETS.iter().map(|&t| (args.clone(), t)).collect();
    let starts = rig_tests::restarts::restarts(&rig, &runs, 300, |_, _, _| {});
    assert_eq!(starts.len(), TARGETS.len(), "{name}: one start per run");
    // Each start is where the previous run left the arm: at its target.
    for (n, s) in starts.iter().enumerate().skip(1) {
        let prev = TARGETS[n - 1];
        for i in 0..2 {
            assert!(
                (s.theta0[i] - prev).abs() < 0.02,
                "{name} start {n} axis {i}: {s:?}, previous target {prev}"
            );
        }
    }
    let spread = starts.iter().map(|s| s.theta0[0]).fold(f64::MIN, f64::max)
        - starts.iter().map(|s| s.theta0[0]).fold(f64::MAX, f64::min);
    assert!(spread > 0.4, "start angles spread {spread}");
    judge(&starts, name);
}

/// Lockstep: ten restarts from a braked arm with each of `csp` and `csv` are bumpless.
#[test]
fn restarts_with_csp_and_csv_are_bumpless_in_lockstep() {
    for controller in ["csp", "csv"] {
        restarts(controller, &["--controller", controller]);
    }
}

/// The same with the CSP and CSV controller FMUs (pythonfmu3, FMI 3.0).
#[test]
#[ignore = "needs CSP_CONTROLLER_FMU and CSV_CONTROLLER_FMU (scripts/fmu/test.sh)"]
fn restarts_with_the_csp_and_csv_fmus_are_bumpless_in_lockstep() {
    for (controller, var) in [("csp", "CSP_CONTROLLER_FMU"), ("csv", "CSV_CONTROLLER_FMU")] {
        let fmu = std::env::var(var).unwrap_or_else(|_| panic!("{var}: the {controller} FMU"));
        restarts(
            &format!("{controller}-fmu"),
            &[
                "--controller-fmu",
                &fmu,
                "--set",
                "controller_budget_us=50000",
            ],
        );
    }
}

/// Runs `ctrl` in lockstep on a fresh plant with `extra` target-rt arguments and plant
/// arguments `plant_extra`; returns the truth's SYNC rows and the capture.
fn run_with(name: &str, ctrl: &[&str], extra: &[&str], plant_extra: &[&str]) -> (Csv, Csv) {
    let rig = Rig::lockstep(&format!("motion-env-{name}"));
    let truth = rig.path("truth.csv");
    let mut plant = rig
        .plant()
        .args(["--idle-exit-s", "15"])
        .truth(&truth)
        .args(plant_extra.iter().copied())
        .start();
    let cap = rig.path("capture.csv");
    let (code, out, err) = rig
        .target()
        .capture(&cap)
        .args(ctrl.iter().copied())
        .args(extra.iter().copied())
        .run(300);
    assert_eq!(code, 0, "{name}\n{out}\n{err}");
    assert!(wait_exit(&mut plant, 20), "plant did not exit cleanly");
    (Csv::read(&truth).sync_rows(), Csv::read(&cap))
}

/// The step / rate limits in position and velocity units bind, seen in the truth (run-phase
/// rows: the final quick stop is the drive's own ramp): a start blend of 3 rad/s peak
/// (start_velocity 5, start_acceleration 50, no dwell) to 0.3 rad is followed by the csp
/// controller at most at `position_rate_limit` = 0.5 rad/s (the arm's peak speed stays near
/// it, 0.2 rad take 0.4 s; the blend alone would move it at up to 3 rad/s), and the csv
/// controller's velocity changes at most at `velocity_rate_limit` = 2 rad/s² (the arm's
/// speed changes by at most about that over 50 ms; measured 2.7 rad/s², the drive's loop
/// overshooting each change; and the P loop behind the limited velocity overshoots: 0.47 rad
/// for the 0.3 rad target, then settles).
#[test]
fn position_and_velocity_rate_limits_bind() {
    let fast = [
        "--cycles",
        "5000",
        "--set",
        "ref_kind=hold",
        "--set",
        "ref_amplitude=0.3",
        "--set",
        "start_dwell_s=0",
        "--set",
        "start_min_s=0",
        "--set",
        "start_velocity=5",
        "--set",
        "start_acceleration=50",
    ];
    let running_rows = |c: &Csv| -> Vec<usize> {
        let r = c.col("running");
        (0..r.len()).filter(|&k| r[k] == 1.0).collect()
    };
    let mut args: Vec<&str> = fast.to_vec();
    args.extend_from_slice(&["--set", "position_rate_limit=0.5"]);
    let (t, c) = run_with("csp-rate", &["--controller", "csp"], &args, &[]);
    let run = running_rows(&c);
    let (om, th, time) = (t.col("x.omega"), t.col("x.theta"), t.col("t_s"));
    let peak = run.iter().map(|&k| om[k].abs()).fold(0.0f64, f64::max);
    let at = |x: f64| time[th.iter().position(|v| *v >= x).expect("reached")];
    let transfer = at(0.25) - at(0.05);
    println!(
        "csp, position_rate_limit 0.5 rad/s: peak |omega| {peak} rad/s, 0.05 -> 0.25 rad in {transfer} s"
    );
    // The drive's loop overshoots the limited target's speed a little at the start.
    assert!(peak > 0.4 && peak < 0.75, "peak |omega| {peak}");
    // 0.2 rad at 0.5 rad/s: 0.4 s (the blend alone: under 0.2 s).
    assert!(transfer > 0.36, "0.05 -> 0.25 rad in {transfer} s");
    let last = *run.last().expect("run rows");
    assert!((th[last] - 0.3).abs() < 0.01, "{}", th[last]);

    let mut args: Vec<&str> = fast.to_vec();
    args.extend_from_slice(&["--set", "velocity_rate_limit=2"]);
    let (t, c) = run_with("csv-rate", &["--controller", "csv"], &args, &[]);
    let run = running_rows(&c);
    let (om, th) = (t.col("x.omega"), t.col("x.theta"));
    let w = 50;
    let slope = run
        .iter()
        .filter(|&&k| k >= run[0] + w)
        .map(|&k| (om[k] - om[k - w]).abs() / (w as f64 * 1e-3))
        .fold(0.0f64, f64::max);
    let over = run.iter().map(|&k| th[k]).fold(f64::MIN, f64::max);
    println!(
        "csv, velocity_rate_limit 2 rad/s²: peak acceleration over 50 ms {slope} rad/s², peak angle {over} rad"
    );
    assert!(slope > 1.0 && slope < 3.0, "peak acceleration {slope}");
    let last = *run.last().expect("run rows");
    assert!((th[last] - 0.3).abs() < 0.01, "{}", th[last]);
}

/// Stale feedback holds a position command: with x's TPDOs dropped for 60 cycles while the
/// arm follows a 0.25 rad / 4 s sine (up to 0.39 rad/s), csp holds x's last target (no
/// velocity feed-forward) and the drive stops the arm there, while y goes on with the
/// reference: over the gap x moves less than a third of y's motion.
#[test]
fn stale_feedback_holds_a_position_command() {
    let dir = scratch("motion-stale-scenario");
    let scenario = dir.join("drop.json");
    // Sync 4050: about 4 s into the run (after some 50 bring-up SYNCs), the sine's zero
    // crossing, where the arm is fastest.
    std::fs::write(
        &scenario,
        r#"{"faults": [{"sync": 4050, "fault": {"kind": "drop", "frames": "0x181"}, "duration_syncs": 60}]}"#,
    )
    .unwrap();
    let (t, c) = run_with(
        "csp-stale",
        &["--controller", "csp"],
        &[
            "--cycles",
            "7000",
            "--set",
            "ref_period_s=4",
            "--set",
            "feedback_loss_cycles=100",
        ],
        &["--faults", scenario.to_str().unwrap()],
    );
    let fresh = c.col("x.fresh");
    let running = c.col("running");
    let stale: Vec<usize> = (0..fresh.len())
        .filter(|&k| running[k] == 1.0 && fresh[k] == 0.0)
        .collect();
    assert!(stale.len() >= 55, "{} stale cycles", stale.len());
    let (k0, k1) = (stale[0], stale[stale.len() - 1]);
    let (x, y) = (t.col("x.theta"), t.col("y.theta"));
    let dx = (x[k1] - x[k0]).abs();
    let dy = (y[k1] - y[k0]).abs();
    println!("stale cycles {k0}..{k1}: x moved {dx} rad, y {dy} rad");
    assert!(dy > 0.01, "y moved {dy}");
    assert!(dx < dy / 3.0, "x moved {dx} rad while blind, y {dy}");
}
