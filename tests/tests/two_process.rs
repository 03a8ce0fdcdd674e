//! The two real binaries as separate processes on the userspace UDP bus, in lockstep.

use rig_tests::{private_bus, run_target, scratch, start_plant, wait_exit, Csv};

fn report(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("report")).expect("report JSON")
}

/// Drives reach operation enabled, the rig tracks its reference, no feedback is missed.
#[test]
fn lockstep_run_enables_drives_and_tracks() {
    let dir = scratch("lockstep");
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
    let (ok, stdout, stderr) = run_target(
        &bus,
        &[
            "--mode",
            "lockstep",
            "--cycles",
            "4000",
            "--rt-priority",
            "0",
            "--report",
            rep.to_str().unwrap(),
            "--capture",
            cap.to_str().unwrap(),
        ],
    );
    assert!(ok, "target-rt failed:\n{stdout}\n{stderr}");
    assert!(wait_exit(&mut plant, 10), "plant did not exit cleanly");
    let r = report(&rep);
    // The bound plus the wind-down cycles that disable the drives.
    let cycles = r["cycles"].as_u64().unwrap();
    // The bound plus the quick stop and the wind-down (40 cycles: the drives' brake engage
    // delay) that disable the drives.
    assert!((4000..=4100).contains(&cycles), "{r}");
    assert_eq!(r["missed_feedback"], 0, "{r}");
    // Only the specified frames: no TPDO2 (disabled by default) or other strays.
    assert_eq!(r["bus"]["unexpected_frames"], 0, "{r}");
    assert_eq!(r["bus"]["malformed_frames"], 0, "{r}");
    assert_eq!(r["stop_reason"]["kind"], "requested");
    for d in r["drives"].as_array().unwrap() {
        assert_eq!(d["nmt_state"], "Operational", "{d}");
        // Wound down at the end: disabled on request.
        assert_eq!(d["power_state"], "SwitchOnDisabled", "{d}");
    }
    // 0.25 rad sine over 20 s: a PI velocity loop at ~40 rad/s tracks within a few mrad.
    let rms = r["tracking_error_rms"].as_f64().unwrap();
    assert!(rms > 0.0 && rms < 2e-3, "tracking rms {rms}");
    assert!(r["run_cycles"].as_u64().unwrap() > 3900);

    // The capture saw operation enabled (statusword & 0x6F == 0x27) while running.
    let c = Csv::read(&cap);
    let running = c.col("running");
    let sw = c.col("x.statusword");
    let enabled_running = running
        .iter()
        .zip(&sw)
        .filter(|(r, s)| **r == 1.0 && (**s as u16) & 0x6F == 0x27)
        .count();
    assert!(enabled_running > 3900, "{enabled_running}");
    // The plant's truth has one row per SYNC and the same count.
    let t = Csv::read(&truth).sync_rows();
    assert_eq!(t.rows.len(), c.rows.len());
    // SYNC counters agree cycle by cycle (target's sent counter vs plant's received one).
    let sent = c.col("sync");
    let got = t.col("sync_counter");
    assert_eq!(sent, got);
    // The true angle follows the estimate of the encoder within quantisation.
    let th_true = t.col("x.theta");
    let th_meas = c.col("x.theta");
    let worst = th_true
        .iter()
        .zip(&th_meas)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(worst < 2e-5, "encoder vs truth {worst}");
}

/// Same inputs and seed: identical captured signals on both sides.
#[test]
fn lockstep_runs_are_deterministic() {
    let mut outputs = Vec::new();
    for run in 0..2 {
        let dir = scratch(&format!("det{run}"));
        let bus = private_bus();
        let truth = dir.join("truth.csv");
        let mut plant = start_plant(
            &bus,
            &[
                "--mode",
                "lockstep",
                "--seed",
                "7",
                "--load-x",
                "rope:0.5=2",
                "--idle-exit-s",
                "2",
                "--truth",
                truth.to_str().unwrap(),
            ],
        );
        let cap = dir.join("capture.csv");
        let (ok, stdout, stderr) = run_target(
            &bus,
            &[
                "--mode",
                "lockstep",
                "--cycles",
                "1500",
                "--rt-priority",
                "0",
                "--capture",
                cap.to_str().unwrap(),
            ],
        );
        assert!(ok, "{stdout}\n{stderr}");
        assert!(wait_exit(&mut plant, 10));
        // The SYNC-driven rows (after the run the plant free-runs on the wall clock once the
        // master timeout passes: those rows are not part of the lockstep run).
        let sync_rows: String = std::fs::read_to_string(&truth)
            .unwrap()
            .lines()
            .enumerate()
            .filter(|(i, l)| *i == 0 || l.split(',').nth(3) == Some("1"))
            .map(|(_, l)| format!("{l}\n"))
            .collect();
        outputs.push((std::fs::read_to_string(&cap).unwrap(), sync_rows));
    }
    assert!(outputs[0].0.lines().count() > 1500);
    assert_eq!(outputs[0].0, outputs[1].0, "target captures differ");
    assert_eq!(outputs[0].1, outputs[1].1, "plant truths differ");
    // And the load did something: the weight shows in the truth.
    assert!(outputs[0].1.contains(",19.6"), "2 kg weight not in truth");
}

/// A missing plant: the bring-up times out with a clear reason and a non-zero exit.
#[test]
fn no_plant_means_boot_timeout() {
    let bus = private_bus();
    let (ok, stdout, stderr) = run_target(
        &bus,
        &[
            "--mode",
            "realtime",
            "--cycles",
            "5000",
            "--rt-priority",
            "0",
        ],
    );
    assert!(!ok);
    assert!(stderr.contains("BootTimeout"), "{stdout}\n{stderr}");
}

/// A plant that disappears mid-run: target-rt detects the lost feedback and disables.
#[test]
fn lost_feedback_is_detected() {
    let bus = private_bus();
    let mut plant = start_plant(&bus, &["--mode", "realtime", "--rt-priority", "0"]);
    let bus2 = bus.clone();
    let t = std::thread::spawn(move || {
        run_target(
            &bus2,
            &[
                "--mode",
                "realtime",
                "--cycles",
                "20000",
                "--rt-priority",
                "0",
                // Loaded shared host: keep the drives' SYNC/RPDO and the master's stall
                // supervision from tripping before the plant is killed.
                "--set",
                "sync_timeout_periods=75",
                "--set",
                "rpdo_deadline_periods=100",
                "--set",
                "stall_budget_periods=50",
                "--set",
                "max_consecutive_overruns=0",
            ],
        )
    });
    std::thread::sleep(std::time::Duration::from_millis(3000));
    let _ = plant.0.kill();
    let (ok, stdout, stderr) = t.join().unwrap();
    assert!(!ok, "{stdout}");
    assert!(
        stderr.contains("FeedbackLost") || stderr.contains("HeartbeatLost"),
        "{stdout}\n{stderr}"
    );
}

/// Bad flags and unusable buses exit non-zero with a message.
#[test]
fn bad_flags_and_buses_are_refused() {
    for args in [
        vec!["--bus", "udp://10.0.0.1:43113"],
        vec!["--bus", "tcp://x"],
        vec!["--bus", "socketcan:vcan0", "--cycles", "10"],
        vec!["--period-us", "5"],
        vec!["--no-such-flag"],
    ] {
        let out = std::process::Command::new(rig_tests::bin("target-rt"))
            .args(&args)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.trim().is_empty(), "{args:?}: no message");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    let out = std::process::Command::new(rig_tests::bin("plant-emulator"))
        .args(["--load-x", "rope:oops"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("accepted"));
}
