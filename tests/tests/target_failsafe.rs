//! target-rt fails safe: SIGTERM mid-run starts a controlled stop (quick stop, then disable
//! voltage) that the plant's truth shows; a killed plant is reported with every lost node; a
//! run that never enables exits non-zero.
//!
//! Exit codes (target-rt `report::exit`): 0 bound reached cleanly, 1 abnormal, 3 signal with
//! the controlled stop cut short, 128 + signal (143 SIGTERM) signal with a completed stop.

use rig_tests::{
    finish, operation_enabled, private_bus, report, scratch, send_signal, spawn_target,
    start_plant, wait_running, Csv, HOST_TOLERANT,
};

/// Cycles from the plant's drive leaving OPERATION ENABLED to zero target current for good.
const MAX_CYCLES_TO_ZERO_TORQUE: usize = 600;
/// Joint excursion after the stop (rad).
const MAX_EXCURSION_RAD: f64 = 0.05;

/// From the truth: (cycles from the drive leaving OPERATION ENABLED to zero target current
/// for the rest of the file, max |theta - theta at the stop|) for axis `a`.
fn stop_in_truth(truth: &Csv, a: &str) -> (usize, f64) {
    let sw = truth.col(&format!("{a}.statusword"));
    let cur = truth.col(&format!("{a}.target_current_a"));
    let theta = truth.col(&format!("{a}.theta"));
    let event = truth.col("sync_event");
    let first_enabled = sw
        .iter()
        .position(|&s| operation_enabled(s))
        .expect("never enabled");
    let stop = first_enabled
        + sw[first_enabled..]
            .iter()
            .position(|&s| !operation_enabled(s))
            .expect("never left operation enabled");
    let last_nonzero = cur
        .iter()
        .rposition(|c| c.abs() > 1e-9)
        .unwrap_or(stop)
        .max(stop);
    // Count SYNC rows (cycles) between the stop and the last non-zero current.
    let cycles = event[stop..=last_nonzero]
        .iter()
        .filter(|&&e| e > 0.5)
        .count();
    let excursion = theta[stop..]
        .iter()
        .map(|t| (t - theta[stop]).abs())
        .fold(0.0, f64::max);
    (cycles, excursion)
}

fn sigterm_mid_run(mode: &str) {
    let dir = scratch(&format!("sigterm-{mode}"));
    let bus = private_bus();
    let truth = dir.join("truth.csv");
    let mut plant_args = vec![
        "--mode",
        mode,
        "--rt-priority",
        "0",
        "--truth",
        truth.to_str().unwrap(),
    ];
    if mode == "lockstep" {
        plant_args.extend(["--idle-exit-s", "3"]);
    }
    let plant = start_plant(&bus, &plant_args);
    let rep = dir.join("report.json");
    let cap = dir.join("capture.csv");
    let mut args = vec![
        "--mode",
        mode,
        "--cycles",
        "200000",
        "--rt-priority",
        "0",
        "--http",
        "off",
        "--report",
        rep.to_str().unwrap(),
        "--capture",
        cap.to_str().unwrap(),
    ];
    if mode == "realtime" {
        // A loaded host (two CPU hogs, parallel builds) misses feedback for more than the
        // default 10 cycles now and then: the run would end with feedback_lost before the
        // signal and never show the signal's stop.
        args.extend(HOST_TOLERANT);
        args.extend(["--set", "feedback_loss_cycles=50"]);
    }
    let mut target = spawn_target(&bus, &args);
    wait_running(&mut target, &cap, 1500, 60);
    assert!(send_signal(target.0.id(), "TERM"), "kill -TERM failed");
    let (code, stdout, stderr) = finish(target, 20);
    // SIGTERM lets the plant flush its truth file.
    assert!(send_signal(plant.0.id(), "TERM"), "kill -TERM failed");
    let _ = finish(plant, 20);
    assert_eq!(code, 143, "exit code\n{stdout}\n{stderr}");
    let r = report(&rep);
    assert_eq!(r["stop_reason"]["kind"], "signal", "{r}");
    assert_eq!(r["stop_reason"]["signal"], 15, "{r}");
    assert_eq!(r["exit_code"], 143, "{r}");
    assert_eq!(r["quick_stop_timed_out"], false, "{r}");
    for d in r["drives"].as_array().unwrap() {
        assert_eq!(d["power_state"], "SwitchOnDisabled", "{d}");
    }
    let t = Csv::read(&truth);
    for a in ["x", "y"] {
        let (cycles, excursion) = stop_in_truth(&t, a);
        println!(
            "{mode} {a}: zero torque {cycles} cycles after the stop, excursion {excursion:.4} rad, quick stop {} cycles",
            r["quick_stop_cycles"]
        );
        assert!(
            cycles <= MAX_CYCLES_TO_ZERO_TORQUE,
            "{a}: {cycles} cycles to zero torque"
        );
        assert!(
            excursion < MAX_EXCURSION_RAD,
            "{a}: excursion {excursion} rad"
        );
    }
}

/// SIGTERM in lockstep: exit 143, reason "signal", the plant's drive torque is zero within
/// `MAX_CYCLES_TO_ZERO_TORQUE` cycles and the arm moves less than `MAX_EXCURSION_RAD`.
#[test]
fn sigterm_in_lockstep_stops_under_control() {
    sigterm_mid_run("lockstep");
}

/// The same in realtime.
#[test]
fn sigterm_in_realtime_stops_under_control() {
    sigterm_mid_run("realtime");
}

/// A plant killed mid-run: the report names every lost node (both drives and the sensor).
#[test]
fn killed_plant_report_names_every_lost_node() {
    let dir = scratch("killed-plant");
    let bus = private_bus();
    let mut plant = start_plant(&bus, &["--mode", "realtime", "--rt-priority", "0"]);
    let rep = dir.join("report.json");
    let cap = dir.join("capture.csv");
    let mut target = spawn_target(
        &bus,
        &[
            "--mode",
            "realtime",
            "--cycles",
            "60000",
            "--rt-priority",
            "0",
            "--http",
            "off",
            "--set",
            "stall_budget_periods=50",
            "--set",
            "max_consecutive_overruns=0",
            "--set",
            "rpdo_deadline_periods=100",
            "--set",
            "sync_timeout_periods=75",
            "--report",
            rep.to_str().unwrap(),
            "--capture",
            cap.to_str().unwrap(),
        ],
    );
    wait_running(&mut target, &cap, 1000, 30);
    let _ = plant.0.kill();
    let (code, stdout, stderr) = finish(target, 20);
    assert_eq!(code, 1, "{stdout}\n{stderr}");
    let r = report(&rep);
    let mut lost: Vec<u64> = r["lost_nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["node"].as_u64().unwrap())
        .collect();
    lost.sort_unstable();
    assert_eq!(lost, [1, 2, 0x10], "{r}");
    assert!(
        stderr.contains("FeedbackLost") || stderr.contains("HeartbeatLost"),
        "{stderr}"
    );
    assert!(!r["abnormal_cause"].is_null(), "{r}");
}

/// A run that ends before the drives are enabled exits non-zero and says so.
#[test]
fn a_run_that_never_enables_exits_non_zero() {
    let dir = scratch("never-enables");
    let bus = private_bus();
    let _plant = start_plant(&bus, &["--mode", "lockstep", "--idle-exit-s", "3"]);
    let rep = dir.join("report.json");
    let target = spawn_target(
        &bus,
        &[
            "--mode",
            "lockstep",
            "--cycles",
            "1",
            "--rt-priority",
            "0",
            "--http",
            "off",
            "--report",
            rep.to_str().unwrap(),
        ],
    );
    let (code, stdout, stderr) = finish(target, 30);
    assert_eq!(code, 1, "{stdout}\n{stderr}");
    let r = report(&rep);
    assert_eq!(r["reached_run"], false, "{r}");
    assert!(
        r["outcome"].as_str().unwrap().contains("never reached"),
        "{r}"
    );
}
