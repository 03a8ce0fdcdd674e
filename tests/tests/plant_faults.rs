//! Fault injection in plant-emulator (`--faults FILE`), two processes in lockstep: target-rt
//! must fail safe on the injected fault, naming node and code, and a run with a scenario is
//! reproducible. Build the binaries first (`cargo build --bins -p plant-emulator -p target-rt`).

use rig_tests::{
    assert_safe_at_end, private_bus, run_target, scratch, start_plant, wait_exit, Csv,
};
use std::path::{Path, PathBuf};

/// SYNCs from the injected drive fault until the faulted axis is safe (brake engaged, current
/// command and actual current 0) in the truth: the fault reaction (quick stop ramp, 0x605E)
/// and the brake's engage delay (0x2110, 20 ms) are ~35 at 1 ms; the bound leaves margin.
const SAFE_WITHIN_SYNCS: u64 = 60;

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("data/faults")
        .join(name)
}

struct Run {
    ok: bool,
    stderr: String,
    report: serde_json::Value,
    truth: PathBuf,
}

/// Plant (lockstep, seed 7, `--faults FILE`) and target-rt for `cycles`.
fn run(name: &str, scenario: &Path, cycles: u32) -> Run {
    let dir = scratch(name);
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
            "--faults",
            scenario.to_str().unwrap(),
            "--idle-exit-s",
            "2",
            "--truth",
            truth.to_str().unwrap(),
        ],
    );
    let report = dir.join("report.json");
    let (ok, stdout, stderr) = run_target(
        &bus,
        &[
            "--mode",
            "lockstep",
            "--cycles",
            &cycles.to_string(),
            "--rt-priority",
            "0",
            "--report",
            report.to_str().unwrap(),
            "--capture",
            dir.join("capture.csv").to_str().unwrap(),
        ],
    );
    assert!(wait_exit(&mut plant, 20), "plant did not exit");
    let text = std::fs::read_to_string(&report)
        .unwrap_or_else(|e| panic!("{}: {e}\n{stdout}\n{stderr}", report.display()));
    Run {
        ok,
        stderr: format!("{stdout}\n{stderr}"),
        report: serde_json::from_str(&text).unwrap(),
        truth,
    }
}

/// (a) Node 1's TPDO1 dropped for 30 SYNCs: FeedbackLost naming node 1, and the truth's
/// `faults` column shows the drop (bit 1) on exactly the SYNC rows 600..=629 it could.
#[test]
fn dropped_tpdo1_of_node1_stops_target_with_feedback_lost_node1() {
    let r = run("drop", &data("drop_tpdo1_node1.json"), 2000);
    assert!(!r.ok, "target-rt must fail: {}", r.stderr);
    assert_eq!(r.report["exit_code"], 1, "{}", r.report);
    assert_eq!(
        r.report["stop_reason"]["kind"], "feedback_lost",
        "{}",
        r.report
    );
    assert_eq!(r.report["stop_reason"]["node"], 1, "{}", r.report);
    let msg = r.report["stop_message"].as_str().unwrap();
    assert!(msg.contains("node 1") && msg.contains("0x181"), "{msg}");
    let lost = r.report["lost_nodes"].as_array().unwrap();
    assert!(lost
        .iter()
        .any(|n| n["node"] == 1 && n["kind"] == "feedback"));
    // Stopped while the drop was in force (detection within the drop window of 30 SYNCs).
    // Master cycles count the lockstep bring-up (no SYNC) too: SYNC k is sent in cycle
    // `bring_up + k`, the bring-up ending with the NMT start.
    let t = Csv::read(&r.truth).sync_rows();
    let bring_up = r.report["nmt_start_cycle"].as_u64().unwrap();
    let stop_cycle = lost.iter().find(|n| n["node"] == 1).unwrap()["cycle"]
        .as_u64()
        .unwrap()
        - bring_up;
    assert!(
        (600..=640).contains(&stop_cycle),
        "lost at SYNC {stop_cycle} (bring-up {bring_up} cycles)"
    );
    let (sync, faults) = (t.col("sync"), t.col("faults"));
    for (s, f) in sync.iter().zip(&faults) {
        let in_drop = (600.0..630.0).contains(s);
        assert_eq!(*f as u32 & 1 == 1, in_drop, "sync {s}: faults {f}");
    }
}

/// (b) A drive fault with EMCY 0x2310 on node 1: target-rt stops naming node and code, and
/// the truth shows the X axis safe (brake engaged, current 0) within SAFE_WITHIN_SYNCS.
#[test]
fn drive_fault_2310_stops_target_and_the_axis_is_safe() {
    let r = run("drivefault", &data("drive_fault_2310.json"), 2000);
    assert!(!r.ok, "target-rt must fail: {}", r.stderr);
    assert_eq!(
        r.report["stop_reason"]["kind"], "drive_fault",
        "{}",
        r.report
    );
    assert_eq!(r.report["stop_reason"]["node"], 1);
    assert_eq!(r.report["stop_reason"]["emcy_code"], 0x2310);
    let msg = r.report["stop_message"].as_str().unwrap();
    assert!(msg.contains("node 1") && msg.contains("0x2310"), "{msg}");
    let t = Csv::read(&r.truth);
    let col = |n: &str| t.col(n);
    let (sync, ev, faults) = (col("sync"), col("sync_event"), col("faults"));
    let (brake, cur, cmd) = (
        col("x.brake_engaged"),
        col("x.current_a"),
        col("x.target_current_a"),
    );
    let inj = sync
        .iter()
        .zip(&faults)
        .zip(&ev)
        .find(|((_, f), e)| **e == 1.0 && (**f as u32) & 512 != 0)
        .map(|((s, _), _)| *s as u64)
        .expect("a row with the drive-fault bit");
    assert_eq!(inj, 600);
    // First row (SYNC rows and the plant's own after the master left) from which the axis
    // stays safe to the end of the truth.
    let safe = |i: usize| brake[i] == 1.0 && cmd[i] == 0.0 && cur[i].abs() < 1e-6;
    let first = (0..sync.len())
        .rev()
        .take_while(|&i| safe(i))
        .last()
        .expect("the axis ends safe");
    let safe_sync = sync[first] as u64;
    assert!(
        safe_sync >= inj && safe_sync - inj <= SAFE_WITHIN_SYNCS,
        "safe at SYNC {safe_sync}, fault at {inj}"
    );
    eprintln!("x safe {} SYNCs after the injected fault", safe_sync - inj);
}

/// (c) Same seed, same scenario: identical SYNC rows of the truth. (target-rt's capture is not
/// compared: when a delay ends, the held sensor TPDO and the current one go out at the same
/// SYNC, and which of the two the lockstep master uses for `f_sensor` depends on wall timing.)
#[test]
fn lockstep_run_with_a_scenario_is_deterministic() {
    let mut truths = Vec::new();
    for k in 0..2 {
        let r = run(&format!("det{k}"), &data("mixed.json"), 1500);
        assert!(r.ok, "{}", r.stderr);
        let rows: String = std::fs::read_to_string(&r.truth)
            .unwrap()
            .lines()
            .enumerate()
            .filter(|(i, l)| *i == 0 || l.split(',').nth(3) == Some("1"))
            .map(|(_, l)| format!("{l}\n"))
            .collect();
        truths.push(rows);
    }
    assert!(truths[0].lines().count() > 1500);
    assert_eq!(truths[0], truths[1], "plant truths differ");
    // The scenario did act: the truth's faults column has each kind's bit somewhere.
    let t = Csv::read(&scratch_truth(&truths[0]));
    let all = t.col("faults").iter().fold(0u32, |m, f| m | *f as u32);
    for (bit, name) in [
        (1, "drop"),
        (2, "delay"),
        (4, "duplicate"),
        (8, "stall"),
        (16, "stuck"),
        (32, "bias"),
        (64, "noise"),
        (128, "spike"),
        (256, "encoder"),
    ] {
        assert!(all & bit != 0, "no {name} row (mask {all:#x})");
    }
}

fn scratch_truth(text: &str) -> PathBuf {
    let p = scratch("det-join").join("truth.csv");
    std::fs::write(&p, text).unwrap();
    p
}

/// (d) Node 1's TPDO1 dropped 4 SYNCs in every 5 from SYNC 600 on: never the 10 in a row
/// `feedback_loss_cycles` counts, but 80 % of the feedback-loss window (512 cycles, rate
/// 0.5): target-rt stops with `feedback_loss_window` naming node 1 once more than 256 of the
/// last 512 cycles missed (about 320 SYNCs in), and the truth shows both axes safe at the end
/// and no jerk from the sparse feedback (the cycle holds on stale samples).
#[test]
fn sparse_feedback_stops_on_the_loss_window_and_the_truth_is_safe() {
    let entries: Vec<String> = (0..200)
        .map(|k| {
            format!(
                r#"{{ "sync": {}, "fault": {{ "kind": "drop", "frames": "0x181" }}, "duration_syncs": 4 }}"#,
                600 + 5 * k
            )
        })
        .collect();
    let scenario = scratch("sparse-scenario").join("sparse.json");
    std::fs::write(
        &scenario,
        format!(r#"{{ "faults": [{}] }}"#, entries.join(",\n")),
    )
    .unwrap();
    let r = run("sparse", &scenario, 3000);
    assert!(!r.ok, "target-rt must fail: {}", r.stderr);
    let reason = &r.report["stop_reason"];
    assert_eq!(reason["kind"], "feedback_loss_window", "{}", r.report);
    assert_eq!(reason["node"], 1, "{}", r.report);
    assert_eq!(reason["window"], 512, "{}", r.report);
    assert!(reason["missed"].as_u64().unwrap() > 256, "{}", r.report);
    let msg = r.report["stop_message"].as_str().unwrap();
    assert!(msg.contains("node 1") && msg.contains("0x181"), "{msg}");
    let bring_up = r.report["nmt_start_cycle"].as_u64().unwrap();
    let stop_sync = r.report["lost_nodes"]
        .as_array()
        .and_then(|l| l.first())
        .and_then(|n| n["cycle"].as_u64())
        .map(|c| c - bring_up);
    // The loss window, not the consecutive count: lost_nodes stays empty.
    assert_eq!(stop_sync, None, "{}", r.report);
    let t = Csv::read(&r.truth);
    assert_safe_at_end(&t);
    // Stopped at the first cycle beyond the rate: 257 of 512 missed, about 320 SYNCs after
    // the first drop (master cycles count from the start of bring-up, as SYNCs do).
    assert_eq!(reason["missed"], 257, "{}", r.report);
    let stop_cycle =
        r.report["cycles"].as_u64().unwrap() - r.report["cycles_after_stop"].as_u64().unwrap();
    assert!(
        (600 + 300..=600 + 340).contains(&stop_cycle),
        "stopped at cycle {stop_cycle}"
    );
    let (faults, omega) = (t.col("faults"), t.col("x.omega"));
    assert!(
        faults.iter().any(|f| *f as u32 & 1 == 1),
        "no drop in force"
    );
    let peak = omega.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(peak < 0.3, "peak |omega| {peak} rad/s");
    eprintln!("stopped on the loss window at cycle {stop_cycle}, peak |omega| {peak}");
}
