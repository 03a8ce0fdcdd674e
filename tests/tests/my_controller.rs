//! A controller from a crate of its own (examples/my-controller, the `my-target-rt` binary:
//! target-rt as a library with a registry) runs a lockstep closed loop against the plant:
//! its parameters are target-rt's (`--set`, `--print-params-md`), its signals are in the
//! capture, and the plant's true angle follows the reference.

use std::process::Command;

use rig_tests::{bin, private_bus, report, scratch, start_plant, wait_exit, Csv};

fn my_target_rt() -> std::path::PathBuf {
    // Built with the workspace's binaries (`cargo build --workspace --bins`, or
    // `cargo build -p my-controller`); MY_TARGET_RT_BIN overrides.
    match std::env::var("MY_TARGET_RT_BIN") {
        Ok(p) => p.into(),
        Err(_) => bin("my-target-rt"),
    }
}

#[test]
fn the_registered_parameters_are_in_the_schema_and_the_docs_table() {
    let out = Command::new(my_target_rt())
        .arg("--print-params-md")
        .output()
        .expect("running my-target-rt");
    assert!(out.status.success());
    let md = String::from_utf8_lossy(&out.stdout);
    assert!(
        md.contains("| `my_kp` | f64 | N·m/rad | [0, 5000] | 400 | always |"),
        "{md}"
    );
    assert!(
        md.contains("`my_kd`") && md.contains("`my_gravity`"),
        "{md}"
    );
    // The controller is a member of the `controller` enum.
    assert!(md.contains("my-pd"), "{md}");
    // The built-in target-rt has none of it.
    let plain = Command::new(bin("target-rt"))
        .arg("--print-params-md")
        .output()
        .expect("running target-rt");
    assert!(!String::from_utf8_lossy(&plain.stdout).contains("my_kp"));
    // Out of range: refused like any built-in parameter, before the bus is opened.
    let bad = Command::new(my_target_rt())
        .args([
            "--controller",
            "my-pd",
            "--set",
            "my_kp=9000",
            "--cycles",
            "1",
        ])
        .output()
        .expect("running my-target-rt");
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        err.contains("my_kp") && err.contains("out of range"),
        "{err}"
    );
}

#[test]
fn my_pd_tracks_the_reference_in_lockstep() {
    let dir = scratch("my-controller");
    let bus = private_bus();
    let truth = dir.join("truth.csv");
    let mut plant = start_plant(
        &bus,
        &[
            "--mode",
            "lockstep",
            "--idle-exit-s",
            "2",
            "--truth",
            truth.to_str().unwrap(),
        ],
    );
    let rep = dir.join("report.json");
    let cap = dir.join("capture.csv");
    let out = Command::new(my_target_rt())
        .args(["--bus", &bus])
        .args([
            "--mode",
            "lockstep",
            "--cycles",
            "6000",
            "--rt-priority",
            "0",
            "--controller",
            "my-pd",
            "--set",
            "my_kp=2000",
            "--set",
            "my_kd=60",
            "--report",
            rep.to_str().unwrap(),
            "--capture",
            cap.to_str().unwrap(),
        ])
        .output()
        .expect("running my-target-rt");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "my-target-rt failed:\n{stdout}\n{stderr}"
    );
    assert!(wait_exit(&mut plant, 10), "plant did not exit cleanly");
    let r = report(&rep);
    assert_eq!(r["controller"]["name"], "my-pd", "{r}");
    assert_eq!(r["stop_reason"]["kind"], "requested", "{r}");
    assert_eq!(r["missed_feedback"], 0, "{r}");

    let c = Csv::read(&cap);
    let t = Csv::read(&truth).sync_rows();
    assert_eq!(t.rows.len(), c.rows.len());
    // The controller's own signals are capture columns, written every running cycle.
    let running = c.col("running");
    let theta_ref = c.col("x.theta_ref");
    let err_pub = c.col("ctrl.x.error");
    let tau_pub = c.col("ctrl.y.tau");
    let theta_meas = c.col("x.theta");
    let mut checked = 0;
    for k in 0..c.rows.len() {
        if running[k] == 1.0 {
            // What the controller published is its error for this cycle's input.
            assert!(
                (err_pub[k] - (theta_ref[k] - theta_meas[k])).abs() < 1e-12,
                "row {k}"
            );
            checked += 1;
        }
    }
    assert!(checked > 5900, "{checked}");
    assert!(tau_pub.iter().any(|v| *v != 0.0));
    // From the truth: the true angle follows the reference (0.25 rad sine, 20 s) once the
    // start transient is over (1 s), on both axes.
    for axis in ["x", "y"] {
        let reference = c.col(&format!("{axis}.theta_ref"));
        let th = t.col(&format!("{axis}.theta"));
        let (mut worst, mut sq, mut n) = (0.0f64, 0.0, 0usize);
        let first = running.iter().position(|r| *r == 1.0).expect("a run phase");
        for k in (first + 1000)..c.rows.len() {
            if running[k] != 1.0 {
                continue;
            }
            let e = reference[k] - th[k];
            worst = worst.max(e.abs());
            sq += e * e;
            n += 1;
        }
        let rms = (sq / n as f64).sqrt();
        eprintln!("my-pd {axis}: rms {rms:.2e} rad, max {worst:.2e} rad over {n} cycles");
        assert!(n > 4500, "{n}");
        // Measured: rms 1.70e-3, max 3.98e-3 rad on both axes (lockstep is deterministic).
        assert!(rms < 3e-3 && worst < 8e-3, "{axis}: rms {rms}, max {worst}");
    }
}
