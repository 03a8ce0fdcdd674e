//! target-rt and foreign traffic: a frame only a master sends (an RPDO to its drives, SYNC,
//! an NMT command), injected from a third process on the running bus, ends the run with a
//! controlled stop whose reason names the COB-ID and a non-zero exit; so do two plants on one
//! bus, and a plant whose time base differs from target-rt's. A `warn` policy lets a shared
//! bus run on and reports what it saw.
//!
//! The injector is rig-can's own UDP bus opened on the test's private port: to target-rt it is
//! just another node (its own frames are never echoed back to it).

use std::time::Duration;

use rig_can::{CanBus, CanFrame};
use rig_tests::{
    assert_safe_at_end, finish, private_bus, report, scratch, send_signal, spawn_target,
    start_plant, wait_running, Csv, HOST_TOLERANT,
};

/// A third node on `bus` that sends `frames` (id, data).
fn inject(bus: &str, frames: &[(u16, &[u8])]) {
    let url = bus.parse().expect("bus URL");
    let mut b = rig_can::url::open_bus(&url).expect("opening the injector's bus");
    for &(id, data) in frames {
        b.send(&CanFrame::new(id, data).expect("frame"))
            .expect("sending");
    }
}

struct Run {
    code: i32,
    out: String,
    report: serde_json::Value,
    /// The plant's ground truth of the whole run.
    truth: Csv,
}

/// Plant + target-rt in `mode`; once target-rt has run 300 cycles, `frames` are injected;
/// waits for target-rt to exit.
fn run_with_injection(name: &str, mode: &str, frames: &[(u16, &[u8])], extra: &[&str]) -> Run {
    run_with_intrusion(name, mode, |bus| inject(bus, frames), extra)
}

/// Plant + target-rt in `mode`; once target-rt has run 300 cycles, `intrude` is called with
/// the bus URL; waits for target-rt to exit.
fn run_with_intrusion(name: &str, mode: &str, intrude: impl FnOnce(&str), extra: &[&str]) -> Run {
    let dir = scratch(name);
    let bus = private_bus();
    let truth = dir.join("truth.csv");
    let truth_arg = truth.to_str().unwrap().to_string();
    let mut plant_args = vec![
        "--mode",
        mode,
        "--rt-priority",
        "0",
        "--http",
        "off",
        "--truth",
        &truth_arg,
    ];
    if mode == "lockstep" {
        plant_args.extend(["--idle-exit-s", "3"]);
    }
    let mut plant = start_plant(&bus, &plant_args);
    let rep = dir.join("report.json");
    let cap = dir.join("capture.csv");
    let mut args = vec![
        "--mode",
        mode,
        "--rt-priority",
        "0",
        "--http",
        "off",
        "--report",
        rep.to_str().unwrap(),
        "--capture",
        cap.to_str().unwrap(),
    ];
    if !extra.contains(&"--cycles") {
        args.extend(["--cycles", "60000"]);
    }
    if mode == "realtime" {
        args.extend(HOST_TOLERANT);
    }
    args.extend(extra);
    let mut target = spawn_target(&bus, &args);
    wait_running(&mut target, &cap, 300, 60);
    intrude(&bus);
    let (code, stdout, stderr) = finish(target, 90);
    // SIGTERM: the plant flushes its truth and exits.
    let _ = send_signal(plant.0.id(), "TERM");
    let _ = plant.0.wait();
    Run {
        code,
        out: format!("{stdout}\n{stderr}"),
        report: report(&rep),
        truth: Csv::read(&truth),
    }
}

/// The run ended in a controlled stop for `kind`, its message naming `cob`, exit 1, and the
/// drives switched off.
fn assert_stopped_for(r: &Run, kind: &str, cob: &str) {
    let rep = &r.report;
    assert_eq!(r.code, 1, "exit code\n{}", r.out);
    assert_eq!(rep["stop_reason"]["kind"], kind, "{rep}");
    let msg = rep["stop_message"].as_str().unwrap_or_default();
    assert!(msg.contains(cob), "{msg}");
    assert!(
        rep["outcome"].as_str().unwrap_or_default().contains(cob),
        "{rep}"
    );
    assert!(r.out.contains(cob), "{}", r.out);
    // Controlled: quick stop, then disable voltage; no drive left enabled.
    assert!(rep["quick_stop_cycles"].is_u64(), "{rep}");
    for d in rep["drives"].as_array().unwrap() {
        assert_ne!(d["power_state"], "OperationEnabled", "{d}");
    }
    // And in the plant's ground truth: every axis safe at the end, whatever the foreign frame
    // commanded.
    assert_safe_at_end(&r.truth);
}

#[test]
fn foreign_rpdo_stops_naming_the_cob_id() {
    // Controlword 0x0F, 0.2 N·m, CST: another master commanding node 1.
    let r = run_with_injection(
        "foreign-rpdo",
        "lockstep",
        &[(0x201, &[0x0F, 0x00, 0xD0, 0x07, 0x0A])],
        &[],
    );
    assert_stopped_for(&r, "foreign_rpdo", "0x201");
    assert!(r.report["stop_message"]
        .as_str()
        .unwrap()
        .contains("another master is commanding node 1"));
    assert_eq!(r.report["stop_reason"]["node"], 1);
    assert_eq!(r.report["intruders"]["foreign_rpdo"]["first_cob_id"], 0x201);
}

#[test]
fn foreign_rpdo_in_realtime_stops_naming_the_cob_id() {
    let r = run_with_injection(
        "foreign-rpdo-rt",
        "realtime",
        &[(0x202, &[0x0F, 0x00, 0x00, 0x00, 0x0A])],
        &[],
    );
    assert_stopped_for(&r, "foreign_rpdo", "0x202");
}

#[test]
fn second_sync_producer_stops() {
    let r = run_with_injection("foreign-sync", "lockstep", &[(0x080, &[0x01])], &[]);
    assert_stopped_for(&r, "foreign_sync", "0x080");
    assert!(r.report["intruders"]["foreign_sync"]["count"].as_u64() >= Some(1));
}

#[test]
fn injected_nmt_command_stops() {
    // Start, all nodes: another NMT master (harmless to the drives, so the stop is complete).
    let r = run_with_injection("foreign-nmt", "lockstep", &[(0x000, &[0x01, 0x00])], &[]);
    assert_stopped_for(&r, "foreign_nmt", "0x000");
    assert_eq!(r.report["stop_reason"]["command"], 0x01);
    assert_eq!(r.report["stop_reason"]["node"], 0);
}

#[test]
fn foreign_sdo_request_stops() {
    // Upload 0x6041 from node 2.
    let r = run_with_injection(
        "foreign-sdo",
        "lockstep",
        &[(0x602, &[0x40, 0x41, 0x60, 0, 0, 0, 0, 0])],
        &[],
    );
    assert_stopped_for(&r, "foreign_sdo", "0x602");
}

/// A shared bus: with `intruder_sync=warn` a foreign SYNC is counted and reported, the run
/// goes on to its bound and exits 0.
#[test]
fn warn_policy_reports_and_runs_on() {
    let dir = scratch("warn-sync");
    let bus = private_bus();
    let _plant = start_plant(
        &bus,
        &["--mode", "lockstep", "--idle-exit-s", "3", "--http", "off"],
    );
    let rep = dir.join("report.json");
    let cap = dir.join("capture.csv");
    let mut target = spawn_target(
        &bus,
        &[
            "--mode",
            "lockstep",
            "--cycles",
            "3000",
            "--rt-priority",
            "0",
            "--http",
            "off",
            "--set",
            "intruder_sync=warn",
            "--report",
            rep.to_str().unwrap(),
            "--capture",
            cap.to_str().unwrap(),
        ],
    );
    wait_running(&mut target, &cap, 300, 60);
    inject(&bus, &[(0x080, &[0x01]), (0x080, &[0x02])]);
    let (code, stdout, stderr) = finish(target, 90);
    let r = report(&rep);
    assert_eq!(code, 0, "{stdout}\n{stderr}");
    assert_eq!(r["stop_reason"]["kind"], "requested", "{r}");
    assert_eq!(r["intruders"]["foreign_sync"]["count"], 2, "{r}");
    assert_eq!(r["intruder_policy"]["sync"], "warn", "{r}");
    let warnings = r["warnings"].to_string();
    assert!(
        warnings.contains("2 foreign SYNC frame(s) on the bus, the first 0x080"),
        "{warnings}"
    );
    assert!(stdout.contains("warning: 2 foreign SYNC"), "{stdout}");
}

/// Two plants answering for the same node ids: target-rt never enables.
#[test]
fn two_plants_on_one_bus_refuse_the_enable() {
    let dir = scratch("two-plants");
    let bus = private_bus();
    let args = ["--mode", "lockstep", "--idle-exit-s", "3", "--http", "off"];
    let _a = start_plant(&bus, &args);
    let _b = start_plant(&bus, &args);
    std::thread::sleep(Duration::from_millis(300));
    let rep = dir.join("report.json");
    let target = spawn_target(
        &bus,
        &[
            "--mode",
            "lockstep",
            "--cycles",
            "3000",
            "--rt-priority",
            "0",
            "--http",
            "off",
            "--report",
            rep.to_str().unwrap(),
        ],
    );
    let (code, stdout, stderr) = finish(target, 60);
    let r = report(&rep);
    assert_eq!(code, 1, "{stdout}\n{stderr}");
    let kind = r["stop_reason"]["kind"].as_str().unwrap_or_default();
    assert!(
        ["duplicate_sdo_response", "duplicate_tpdo", "node_reset"].contains(&kind),
        "{r}"
    );
    let msg = r["stop_message"].as_str().unwrap_or_default();
    assert!(
        ["0x581", "0x582", "0x590", "0x181", "0x182", "0x190", "0x701", "0x702", "0x710"]
            .iter()
            .any(|c| msg.contains(c)),
        "{msg}"
    );
    assert!(msg.contains("second"), "{msg}");
    assert_eq!(r["reached_run"], false, "{r}");
}

fn mismatch_run(name: &str, plant: &[&str], target_mode: &str) -> (i32, String, serde_json::Value) {
    let dir = scratch(name);
    let bus = private_bus();
    let mut plant_args = vec!["--rt-priority", "0", "--http", "off", "--idle-exit-s", "3"];
    plant_args.extend(plant);
    let _plant = start_plant(&bus, &plant_args);
    let rep = dir.join("report.json");
    let target = spawn_target(
        &bus,
        &[
            "--mode",
            target_mode,
            "--cycles",
            "5000",
            "--rt-priority",
            "0",
            "--http",
            "off",
            "--report",
            rep.to_str().unwrap(),
        ],
    );
    let (code, stdout, stderr) = finish(target, 90);
    (code, format!("{stdout}\n{stderr}"), report(&rep))
}

/// Lockstep with a plant period twice target-rt's: the time base is 2x. Refused at bring-up
/// from 0x2130 once the emulator fills it in, caught from the heartbeat rate otherwise; never
/// an exit 0.
#[test]
fn lockstep_period_mismatch_is_a_config_mismatch() {
    let (code, out, r) = mismatch_run(
        "period-mismatch",
        &["--mode", "lockstep", "--period-us", "2000"],
        "lockstep",
    );
    assert_eq!(code, 1, "{out}");
    assert_eq!(r["stop_reason"]["kind"], "config_mismatch", "{r}");
    let msg = r["stop_message"].as_str().unwrap_or_default();
    match r["stop_reason"]["what"].as_str() {
        Some("lockstep_period") => {
            assert!(
                msg.contains("plant-emulator 2000 us, target-rt 1000 us"),
                "{msg}"
            );
            assert_eq!(r["reached_run"], false, "{r}");
        }
        Some("heartbeat_time_base") => {
            assert!(msg.contains("2.00x"), "{msg}");
            // Unchecked at bring-up: the report says so.
            assert!(r["warnings"].to_string().contains("0x2130"), "{r}");
        }
        other => panic!("{other:?}: {r}"),
    }
}

/// target-rt in lockstep, the plant in realtime: a config mismatch, not a lost heartbeat or
/// lost feedback.
#[test]
fn mode_mismatch_is_a_config_mismatch() {
    let (code, out, r) = mismatch_run("mode-mismatch", &["--mode", "realtime"], "lockstep");
    assert_eq!(code, 1, "{out}");
    assert_eq!(r["stop_reason"]["kind"], "config_mismatch", "{r}");
    let what = r["stop_reason"]["what"].as_str().unwrap_or_default();
    assert!(
        ["timing_mode", "heartbeat_time_base"].contains(&what),
        "{r}"
    );
    let msg = r["stop_message"].as_str().unwrap_or_default();
    assert!(msg.contains("--mode"), "{msg}");
}

/// A stranger that forges the lockstep plant's end-of-answer marker: it echoes every SYNC it
/// sees with a 0x1F000080 frame carrying the SYNC's counter, as the plant does, until the
/// SYNCs stop for 2 s. Runs on its own thread.
fn forge_answer_markers(bus: &str) {
    let url = bus.parse().expect("bus URL");
    let mut b = rig_can::url::open_bus(&url).expect("opening the forger's bus");
    std::thread::spawn(move || {
        let mut last_sync = std::time::Instant::now();
        while last_sync.elapsed() < Duration::from_secs(2) {
            let Ok(Some(rx)) = b.recv_timeout(Duration::from_millis(100)) else {
                continue;
            };
            let f = rx.frame;
            if !f.is_extended() && f.id() == 0x080 && f.data().len() == 1 {
                last_sync = std::time::Instant::now();
                let marker = CanFrame::new_extended(rig_profile::LOCKSTEP_ANSWER_END_ID, f.data())
                    .expect("marker");
                let _ = b.send(&marker);
            }
        }
    });
}

/// A forged end-of-answer marker could end a lockstep wait before the real answer: the
/// second marker for one SYNC is a duplicate, and the default policy stops the run under
/// control naming it; the truth shows every axis safe.
#[test]
fn forged_answer_end_markers_stop_a_lockstep_run() {
    let r = run_with_intrusion("forged-marker", "lockstep", forge_answer_markers, &[]);
    assert_stopped_for(&r, "duplicate_answer_end", "0x1F000080");
    assert!(
        r.report["intruders"]["duplicate_answer_end"]["count"]
            .as_u64()
            .is_some_and(|n| n >= 1),
        "{}",
        r.report
    );
}

/// With `intruder_duplicate=warn` the run goes on to its end, markers distrusted (the
/// wall-clock wait again): the feedback stays whole, and the truth tracks the reference as
/// well as without the stranger.
#[test]
fn forged_answer_end_markers_under_warn_are_distrusted() {
    let r = run_with_intrusion(
        "forged-marker-warn",
        "lockstep",
        forge_answer_markers,
        &["--cycles", "3000", "--set", "intruder_duplicate=warn"],
    );
    let rep = &r.report;
    assert_eq!(r.code, 0, "{}", r.out);
    assert_eq!(rep["stop_reason"]["kind"], "requested", "{rep}");
    let forged = rep["intruders"]["duplicate_answer_end"]["count"]
        .as_u64()
        .unwrap_or(0);
    assert!(forged >= 1, "{rep}");
    let warnings = rep["warnings"].to_string();
    assert!(
        warnings.contains("duplicate end-of-answer marker") && warnings.contains("0x1F000080"),
        "{warnings}"
    );
    // At most the cycles before the stranger was caught went without their feedback.
    let missed = rep["missed_feedback"].as_u64().unwrap_or(u64::MAX);
    assert!(missed <= 50, "missed feedback {missed}\n{rep}");
    // From the truth: the arm followed the reference all along, no jerk from a lost cycle.
    let omega = r.truth.col("x.omega");
    let peak = omega.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(peak < 0.3, "peak |omega| {peak} rad/s");
}
