//! target-rt with a controller FMU (`--controller-fmu`, feature `fmu`) against the plant in
//! lockstep: the pythonfmu impedance controller (fmu-controller/python) gives the same
//! trajectory as the built-in `impedance` controller, a PATCH of its tunable parameter is in
//! force at the cycle the reply names, and a failing or overrunning FMU ends the run with the
//! controlled stop and the drives safe.
//!
//! The pythonfmu3 controller (FMI 3.0) and the Rust controller FMU (fmu-controller/, FMI 3.0)
//! give the same trajectory too. No LD_PRELOAD: target-rt loads libpython itself.
//!
//! Needs the built FMUs: run through `scripts/fmu/test.sh` (sets CONTROLLER_FMU,
//! CONTROLLER_FMU3, RUST_CONTROLLER_FMU, TARGET_BIN), hence ignored in a plain `cargo test`.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rig_tests::http::wait_status;
use rig_tests::{
    assert_safe_at_end, bin, free_addr, private_bus, report, scratch, start_plant, try_http,
    wait_exit, Csv, Proc,
};
use serde_json::{json, Value};

fn fmu() -> String {
    std::env::var("CONTROLLER_FMU").expect("CONTROLLER_FMU: path of ImpedanceController.fmu")
}

fn mapping() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../fmu-controller/python/impedance_controller.json")
}

/// target-rt without any preloaded library: the pythonfmu FMUs need libpython's symbols,
/// and target-rt (rig-fmu-host) must load it by itself.
fn target_cmd(bus: &str) -> Command {
    let mut c = Command::new(bin("target-rt"));
    c.env_remove("LD_PRELOAD");
    c.args(["--bus", bus, "--mode", "lockstep", "--rt-priority", "0"]);
    c
}

struct Run {
    code: i32,
    out: String,
    capture: Csv,
    truth: Csv,
    report: Value,
}

fn lockstep(tag: &str, cycles: u64, target_args: &[&str]) -> Run {
    let dir = scratch(tag);
    let bus = private_bus();
    let truth = dir.join("truth.csv");
    let cap = dir.join("capture.csv");
    let rep = dir.join("report.json");
    let mut plant = start_plant(
        &bus,
        &[
            "--mode",
            "lockstep",
            "--seed",
            "3",
            // Long enough for a loaded machine to start Python inside target-rt.
            "--idle-exit-s",
            "8",
            "--http",
            "off",
            "--truth",
            truth.to_str().unwrap(),
        ],
    );
    let out = target_cmd(&bus)
        .args(["--cycles", &cycles.to_string(), "--http", "off"])
        .args(["--capture", cap.to_str().unwrap()])
        .args(["--report", rep.to_str().unwrap()])
        .args(target_args)
        .output()
        .expect("running target-rt");
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        wait_exit(&mut plant, 10),
        "{tag}: plant did not exit\n{text}"
    );
    Run {
        code: out.status.code().unwrap_or(-1),
        capture: Csv::read(&cap),
        truth: Csv::read(&truth).sync_rows(),
        report: report(&rep),
        out: text,
    }
}

/// The built-in impedance controller against the same law as an FMU: `fmu` is the pythonfmu
/// FMU (FMI 2.0), CONTROLLER_FMU3 the pythonfmu3 one (FMI 3.0) and, when RUST_CONTROLLER_FMU
/// is set, the Rust one of fmu-controller/ (FMI 3.0).
#[test]
#[ignore = "needs the controller FMUs (scripts/fmu/test.sh)"]
fn fmu_controller_matches_the_builtin_impedance_controller() {
    let fmu3 = std::env::var("CONTROLLER_FMU3")
        .expect("CONTROLLER_FMU3: path of ImpedanceController3.fmu (pythonfmu3)");
    let mut fmus = vec![("python", fmu()), ("python3", fmu3)];
    if let Ok(f) = std::env::var("RUST_CONTROLLER_FMU") {
        fmus.push(("rust", f));
    }
    let builtin = lockstep("ctrl-builtin", 3000, &["--controller", "impedance"]);
    assert_eq!(builtin.code, 0, "{}", builtin.out);
    assert_eq!(builtin.report["controller"]["name"], "impedance");
    for (tag, fmu) in &fmus {
        // Lockstep: wall-clock step times do not matter to the plant; a generous budget keeps
        // a loaded machine from stopping the comparison (the overrun test uses a tight one).
        let hosted = lockstep(
            &format!("ctrl-fmu-{tag}"),
            3000,
            &[
                "--controller-fmu",
                fmu,
                "--set",
                "controller_budget_us=50000",
            ],
        );
        assert_eq!(hosted.code, 0, "{tag}: {}", hosted.out);
        assert_eq!(hosted.report["controller"]["name"], "fmu");
        assert_eq!(builtin.truth.rows.len(), hosted.truth.rows.len(), "{tag}");
        // The same law in IEEE doubles on both sides: the stated tolerance is 1e-9 (rad,
        // rad/s, A, N·m); in practice the trajectories are identical.
        for col in ["x.theta", "y.theta", "x.omega", "x.current_a"] {
            let (a, b) = (builtin.truth.col(col), hosted.truth.col(col));
            let worst = a
                .iter()
                .zip(&b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max);
            assert!(worst <= 1e-9, "{tag}: truth {col} differs by {worst}");
        }
        for col in ["x.torque_cmd", "y.torque_cmd", "x.theta_ref"] {
            let (a, b) = (builtin.capture.col(col), hosted.capture.col(col));
            assert_eq!(a.len(), b.len());
            let worst = a
                .iter()
                .zip(&b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max);
            assert!(worst <= 1e-9, "{tag}: capture {col} differs by {worst}");
        }
        // The closed loop did move the arm.
        let theta = hosted.truth.col("x.theta");
        assert!(
            theta.iter().fold(0.0f64, |m, v| m.max(v.abs())) > 0.05,
            "{tag}"
        );
    }
}

fn last_running_row(c: &Csv) -> usize {
    c.col("running")
        .iter()
        .rposition(|r| *r == 1.0)
        .expect("a running row")
}

fn assert_controlled_stop(r: &Run, kind: &str) {
    assert_eq!(r.code, 1, "{}", r.out);
    assert_eq!(
        r.report["controller"]["fault"]["kind"], kind,
        "{}",
        r.report
    );
    assert!(
        r.report["outcome"]
            .as_str()
            .unwrap()
            .contains("controller fault"),
        "{}",
        r.report["outcome"]
    );
    // The run stopped early, through the quick stop, and no torque was commanded after it.
    let cycles = r.report["cycles"].as_u64().unwrap();
    assert!(cycles < 4000, "did not stop early: {cycles}");
    assert!(
        r.report["quick_stop_cycles"].as_u64().is_some(),
        "{}",
        r.report
    );
    let last = last_running_row(&r.capture);
    for a in ["x", "y"] {
        let tq = r.capture.col(&format!("{a}.torque_cmd"));
        assert!(
            tq[last + 1..].iter().all(|t| *t == 0.0),
            "{a}: torque after the fault"
        );
    }
    assert_safe_at_end(&r.truth);
}

#[test]
#[ignore = "needs the controller FMUs (scripts/fmu/test.sh)"]
fn failing_fmu_ends_in_the_controlled_stop() {
    let fmu = fmu();
    let dir = scratch("ctrl-maps");
    let write_map = |name: &str, params: Value| -> String {
        let mut m: Value =
            serde_json::from_str(&std::fs::read_to_string(mapping()).unwrap()).unwrap();
        m["parameters"] = params;
        let p = dir.join(name);
        std::fs::write(&p, m.to_string()).unwrap();
        p.to_str().unwrap().to_string()
    };
    let fail = write_map("fail.json", json!({"fail_at_s": 1.0}));
    let r = lockstep(
        "ctrl-fail",
        8000,
        &["--controller-fmu", &fmu, "--controller-mapping", &fail],
    );
    assert_controlled_stop(&r, "fmi_error");
    assert_eq!(r.report["controller"]["fault"]["call"], "doStep");
    // About 1 s of run phase, then the stop.
    let run_cycles = r.report["run_cycles"].as_u64().unwrap();
    assert!(
        (995..=1010).contains(&run_cycles),
        "run cycles {run_cycles}"
    );

    let nan = write_map("nan.json", json!({"nan_at_s": 0.5}));
    let r = lockstep(
        "ctrl-nan",
        8000,
        &["--controller-fmu", &fmu, "--controller-mapping", &nan],
    );
    assert_controlled_stop(&r, "non_finite");

    // A budget no FMU step can keep: five overruns in a row stop the run.
    let r = lockstep(
        "ctrl-overrun",
        8000,
        &["--controller-fmu", &fmu, "--set", "controller_budget_us=1"],
    );
    assert_controlled_stop(&r, "overrun");
    assert_eq!(r.report["controller"]["fault"]["count"], 5);
}

/// The impedance law of the FMU (fixed G and limit as in impedance_controller.py).
fn law(k: f64, d: f64, theta: f64, omega: f64, theta_ref: f64, omega_ref: f64) -> f64 {
    let tau = k * (theta_ref - theta) + d * (omega_ref - omega) - 10.59 * 1.02 * theta.sin();
    tau.clamp(-100.0, 100.0)
}

#[test]
#[ignore = "needs the controller FMUs (scripts/fmu/test.sh)"]
fn patch_of_an_fmu_parameter_is_in_force_at_the_named_cycle() {
    let fmu = fmu();
    let dir = scratch("ctrl-patch");
    let bus = private_bus();
    let http_addr = free_addr();
    let truth = dir.join("truth.csv");
    let cap = dir.join("capture.csv");
    let mut plant = start_plant(
        &bus,
        &[
            "--mode",
            "lockstep",
            "--idle-exit-s",
            "8",
            "--http",
            "off",
            "--truth",
            truth.to_str().unwrap(),
        ],
    );
    let map = mapping();
    // The default sine reference: a tracking error of some mrad for the spring to act on.
    let mut target = Proc(
        target_cmd(&bus)
            .args(["--cycles", "30000", "--http", &http_addr.to_string()])
            .args(["--capture", cap.to_str().unwrap()])
            .args(["--controller-fmu", &fmu])
            .args(["--controller-mapping", map.to_str().unwrap()])
            .args(["--set", "controller_budget_us=50000"])
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap(),
    );
    // Past the start's dwell and blend (1.9 s from 0 into the default sine): the law below
    // takes the reference's velocity from the sine itself.
    wait_status(http_addr, 60, |s| {
        s["phase"] == "run" && s["run_cycles"].as_u64().unwrap_or(0) > 3000
    });
    let (code, text) = try_http(http_addr, "GET", "/params/fmu.stiffness", None).unwrap();
    assert_eq!(code, 200, "{text}");
    assert!(text.contains("200"), "start value of the stiffness: {text}");
    let (code, text) = try_http(
        http_addr,
        "PATCH",
        "/params",
        Some(&json!({"fmu.stiffness": 40.0})),
    )
    .unwrap();
    assert_eq!(code, 200, "{text}");
    let r: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(r["applied"], "cycle", "{r}");
    let k_applied = r["applied_cycle"].as_u64().unwrap();
    let s = wait_status(http_addr, 10, |_| true);
    let after = s["run_cycles"].as_u64().unwrap_or(0) + 600;
    wait_status(http_addr, 60, |s| {
        s["run_cycles"].as_u64().unwrap_or(0) > after
    });
    let _ = rig_tests::send_signal(target.0.id(), "TERM");
    let deadline = Instant::now() + Duration::from_secs(30);
    while target.0.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "target-rt did not stop");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(wait_exit(&mut plant, 10));
    let c = Csv::read(&cap);
    let cycle = c.col("cycle");
    let (theta, omega, theta_ref, tq) = (
        c.col("x.theta"),
        c.col("x.omega"),
        c.col("x.theta_ref"),
        c.col("x.torque_cmd"),
    );
    let i = cycle
        .iter()
        .position(|k| *k as u64 == k_applied)
        .expect("the named cycle in the capture");
    // The reference velocity is not captured: the default sine's derivative from the first
    // running cycle.
    let running = c.col("running");
    let k0 = cycle[running.iter().position(|r| *r == 1.0).unwrap()];
    let omega_ref = |dk: f64| {
        let w = 2.0 * std::f64::consts::PI / 20.0;
        0.25 * w * (w * dk * 1e-3).cos()
    };
    // Each cycle's command is the law with the stiffness in force then, to the drive's torque
    // quantum (0.01 N·m at the joint); the other stiffness is off by 160 N·m/rad x the
    // tracking error, mostly far more than that.
    let window = i.saturating_sub(300)..(i + 300).min(cycle.len());
    assert!(
        window.clone().all(|j| running[j] == 1.0),
        "the window is not all running"
    );
    let mut told_apart = 0;
    for j in window.clone() {
        let k = if j >= i { 40.0 } else { 200.0 };
        let other = if j >= i { 200.0 } else { 40.0 };
        let want = law(
            k,
            20.0,
            theta[j],
            omega[j],
            theta_ref[j],
            omega_ref(cycle[j] - k0),
        );
        let wrong = law(
            other,
            20.0,
            theta[j],
            omega[j],
            theta_ref[j],
            omega_ref(cycle[j] - k0),
        );
        assert!(
            (tq[j] - want).abs() < 0.02,
            "cycle {}: torque {} vs law with K={k}: {want} (K={other}: {wrong}), applied at {k_applied}",
            cycle[j],
            tq[j]
        );
        if (tq[j] - wrong).abs() > 0.05 {
            told_apart += 1;
        }
    }
    assert!(
        told_apart * 10 >= window.len() * 8,
        "only {told_apart} of {} cycles tell the two stiffnesses apart",
        window.len()
    );
}
