//! The timed quirks of `--node` drives (boot delay, late boot-up, SDO response delay) in
//! lockstep, as shipped: before the first SYNC the plant runs them on its bring-up clock (the
//! monotonic clock since start), from the first SYNC on on SYNC ticks (docs/canopen.md,
//! "Quirk timers in lockstep"). Each quirk shows as in realtime, with target-rt's message
//! when it is beyond target-rt's patience; what the drive did is read from the plant's truth
//! (the `node40.*` columns); the SYNC phase of two runs is byte-identical.
//!
//! The EDS files are read from `RIG_EDS_DIR`, else `../shared/data/eds` beside the project.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rig_tests::{
    private_bus, report, run_target, scratch, shipped_quirk as shipped, start_plant,
    vendor_eds as eds, wait_exit, Csv,
};

/// The vendor node's id (not one of the built-in nodes 1..3, 0x10).
const NODE: u8 = 40;

struct Outcome {
    ok: bool,
    stderr: String,
    report: serde_json::Value,
    /// target-rt's capture (empty when it wrote none).
    capture: String,
    /// The plant's truth CSV (text).
    truth: String,
    /// Wall time target-rt ran.
    took: Duration,
}

/// A lockstep plant with `eds` as node 40 and the quirk profile `profile`, target-rt started
/// `delay` later with the bench setup of that drive and `args`.
fn run(
    name: &str,
    eds: &Path,
    profile: &Path,
    delay: Duration,
    args: &[&str],
    cycles: &str,
) -> Outcome {
    let dir = scratch(&format!("vq-{name}"));
    let bus = private_bus();
    let truth = dir.join("truth.csv");
    let node = format!("{NODE}={},profile={}", eds.display(), profile.display());
    let mut plant = start_plant(
        &bus,
        &[
            "--mode",
            "lockstep",
            "--axes",
            "1",
            "--node",
            &node,
            "--http",
            "off",
            "--rt-priority",
            "0",
            "--idle-exit-s",
            "2",
            "--truth",
            truth.to_str().unwrap(),
        ],
    );
    std::thread::sleep(delay);
    let rep = dir.join("report.json");
    let cap = dir.join("capture.csv");
    let node_s = NODE.to_string();
    let mut all = vec![
        "--mode",
        "lockstep",
        "--axes",
        "1",
        "--drive-nodes",
        &node_s,
        "--sensor-node",
        "none",
        "--cycles",
        cycles,
        "--http",
        "off",
        "--rt-priority",
        "0",
        "--report",
        rep.to_str().unwrap(),
        "--capture",
        cap.to_str().unwrap(),
    ];
    all.extend_from_slice(args);
    let t0 = Instant::now();
    let (ok, _stdout, stderr) = run_target(&bus, &all);
    let took = t0.elapsed();
    assert!(wait_exit(&mut plant, 20), "{name}: the plant did not exit");
    Outcome {
        ok,
        stderr,
        report: report(&rep),
        capture: std::fs::read_to_string(&cap).unwrap_or_default(),
        truth: std::fs::read_to_string(&truth).unwrap_or_default(),
        took,
    }
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("writing a test file");
    p
}

/// The ZeroErr file in CSP (the setup of vendor_bringup.rs).
fn zeroerr_args(dir: &Path) -> Vec<String> {
    let p = write(
        dir,
        "zeroerr.json",
        r#"{"drive": {"rated_torque_mnm": 100, "rated_current_ma": 1000, "encoder_increments": 4096}}"#,
    );
    vec![
        "--controller".into(),
        "csp".into(),
        "--drive-profile".into(),
        p.display().to_string(),
    ]
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// The truth's SYNC rows (`sync_event` = 1) with the header.
fn sync_rows(truth: &str) -> String {
    truth
        .lines()
        .enumerate()
        .filter(|(i, l)| *i == 0 || l.split(',').nth(3) == Some("1"))
        .map(|(_, l)| format!("{l}\n"))
        .collect()
}

/// From the plant's truth: node 40 was OPERATION ENABLED (state 4) for more than 2000 SYNC
/// rows and moved more than 100 counts meanwhile, and ends disabled (SWITCH ON DISABLED,
/// READY TO SWITCH ON or SWITCHED ON), not in fault.
fn assert_moved_and_disabled(name: &str, o: &Outcome) {
    assert!(o.ok, "{name}: target-rt failed:\n{}", o.stderr);
    assert_eq!(o.report["reached_run"], true, "{name}: {}", o.report);
    let path = std::env::temp_dir().join(format!("vq-{}-{name}.csv", std::process::id()));
    std::fs::write(&path, sync_rows(&o.truth)).expect("truth copy");
    let t = Csv::read(&path);
    let state = t.col("node40.state");
    let pos = t.col("node40.position_counts");
    let enabled: Vec<usize> = (0..state.len()).filter(|&k| state[k] == 4.0).collect();
    assert!(
        enabled.len() > 2000,
        "{name}: {} rows enabled",
        enabled.len()
    );
    let span = enabled.iter().map(|&k| pos[k]).fold(f64::MIN, f64::max)
        - enabled.iter().map(|&k| pos[k]).fold(f64::MAX, f64::min);
    assert!(span > 100.0, "{name}: moved {span} counts in the truth");
    let last = *state.last().expect("truth rows");
    assert!(
        (1.0..=3.0).contains(&last),
        "{name}: state {last} at the end"
    );
}

/// Boot delay in lockstep: 600 ms (within target-rt's 3 s boot timeout) is waited out, the
/// drive is brought up and moved, and target-rt took at least the delay; 4000 ms is beyond
/// it: target-rt names the node without a boot-up.
#[test]
fn boot_delay_in_lockstep() {
    let dir = scratch("vq-boot");
    let args = zeroerr_args(&dir);
    let q = write(&dir, "boot600.json", r#"{"boot_delay_ms": 600}"#);
    let o = run(
        "boot600",
        &eds("zeroerr"),
        &q,
        Duration::ZERO,
        &strs(&args),
        "3000",
    );
    assert_moved_and_disabled("boot600", &o);
    assert!(o.took >= Duration::from_millis(600), "{:?}", o.took);

    let q = write(&dir, "boot4000.json", r#"{"boot_delay_ms": 4000}"#);
    let o = run(
        "boot4000",
        &eds("zeroerr"),
        &q,
        Duration::ZERO,
        &strs(&args),
        "500",
    );
    assert!(!o.ok);
    assert_eq!(
        o.report["stop_reason"]["kind"], "boot_timeout",
        "{}",
        o.report
    );
    assert!(
        o.stderr
            .contains("node 40: no boot-up (heartbeat 0x728) after the NMT reset"),
        "{}",
        o.stderr
    );
}

/// Late boot-up in lockstep: the node answers SDO at once and its power-on boot-up comes
/// 5 s late (target-rt's reset communication is answered by a boot-up at once, CiA 301), so
/// the late one arrives while target-rt runs: target-rt names it among a node reset's causes.
/// The shipped `faulhaber-style.json` (800 ms late boot-up, 10 ms transitions with early
/// commands dropped), target-rt started after the power-on boot-up: the late boot-up is waited
/// out (the enable phase is reached) and the enable times out naming the dropped-command
/// cause, as in realtime (vendor_bringup.rs `shipped_timing_quirks_in_realtime`).
#[test]
#[ignore = "load-dependent: the late boot-up runs on lockstep's wall-clock bring-up clock, and beside two CPU hogs target-rt saw no boot-up (boot_timeout) in CI; run with --ignored"]
fn late_boot_up_in_lockstep() {
    let dir = scratch("vq-late");
    let args = zeroerr_args(&dir);
    // target-rt starts 1.5 s after the plant (which then listens, even on a loaded host: a
    // reset it missed would leave only the late boot-up, a boot timeout); the power-on boot-up
    // is due 5 s after start, within the run's 10000 SYNCs.
    let q = write(&dir, "late5000.json", r#"{"late_boot_up_ms": 5000}"#);
    let o = run(
        "late5000",
        &eds("zeroerr"),
        &q,
        Duration::from_millis(1500),
        &strs(&args),
        "10000",
    );
    assert!(!o.ok, "{}", o.stderr);
    assert_eq!(
        o.report["stop_reason"]["kind"], "node_reset",
        "{}",
        o.report
    );
    assert!(
        o.stderr.contains("node 40: boot-up (0x728) in phase")
            && o.stderr.contains("the drive sends its boot-up late"),
        "{}",
        o.stderr
    );

    let p = write(
        &dir,
        "faulhaber.json",
        r#"{"drive": {"rated_current_ma": 1000}}"#,
    );
    let a = [
        "--controller",
        "csv",
        "--drive-mode",
        "pv",
        "--drive-profile",
        p.to_str().unwrap(),
    ];
    let o = run(
        "faulhaber-style",
        &eds("faulhaber"),
        &shipped("faulhaber-style.json"),
        Duration::from_millis(2000),
        &a,
        "3000",
    );
    assert!(!o.ok);
    assert_eq!(
        o.report["stop_reason"]["kind"], "enable_timeout",
        "{}",
        o.report
    );
    // Booted late but configured: the enable phase was reached.
    assert!(o.report["nmt_start_cycle"].is_u64(), "{}", o.report);
    assert!(
        (o.stderr
            .contains("it stayed in READY TO SWITCH ON (statusword 0x")
            || o.stderr.contains("it stayed in SWITCHED ON (statusword 0x"))
            && o.stderr
                .contains("drops commands sent too soon after a transition"),
        "{}",
        o.stderr
    );
}

/// SDO response delay in lockstep: 1500 ms is beyond target-rt's 1 s SDO timeout: the first
/// transfer fails with abort 0x05040000 (SDO protocol timed out), named; 20 ms answers are
/// waited for and the drive is brought up and moved.
#[test]
fn sdo_response_delay_in_lockstep() {
    let dir = scratch("vq-sdo");
    let args = zeroerr_args(&dir);
    let q = write(&dir, "sdo1500.json", r#"{"sdo_response_delay_ms": 1500}"#);
    let o = run(
        "sdo1500",
        &eds("zeroerr"),
        &q,
        Duration::ZERO,
        &strs(&args),
        "500",
    );
    assert!(!o.ok);
    assert_eq!(
        o.report["stop_reason"]["kind"], "sdo_failed",
        "{}",
        o.report
    );
    assert!(
        o.stderr.contains("node 40: SDO transfer of object 0x")
            && o.stderr.contains("failed with abort 0x05040000"),
        "{}",
        o.stderr
    );

    let q = write(&dir, "sdo20.json", r#"{"sdo_response_delay_ms": 20}"#);
    let o = run(
        "sdo20",
        &eds("zeroerr"),
        &q,
        Duration::ZERO,
        &strs(&args),
        "3000",
    );
    assert_moved_and_disabled("sdo20", &o);
}

/// The shipped `epos4-style.json` as shipped (300 ms boot delay, 2 ms SDO answers, motor data
/// 0x3001:1 / :5 required): without them the enable times out naming SWITCH ON DISABLED and
/// EMCY 0xFF01; a DCF with them brings the drive up and moves it (from the truth).
#[test]
fn epos4_style_as_shipped_in_lockstep() {
    let dir = scratch("vq-epos4");
    let scaling = write(
        &dir,
        "maxon.json",
        r#"{"drive": {"rated_torque_mnm": 100, "encoder_increments": 4096}}"#,
    );
    let scaling = scaling.to_str().unwrap();
    let profile = shipped("epos4-style.json");
    let o = run(
        "epos4-nodcf",
        &eds("maxon"),
        &profile,
        Duration::ZERO,
        &["--controller", "csp", "--drive-profile", scaling],
        "3000",
    );
    assert!(!o.ok);
    assert_eq!(
        o.report["stop_reason"]["kind"], "enable_timeout",
        "{}",
        o.report
    );
    for part in [
        "node 40: did not reach OPERATION ENABLED",
        "it stayed in SWITCH ON DISABLED (statusword 0x0240)",
        "last EMCY 0xFF01",
    ] {
        assert!(o.stderr.contains(part), "{part}: {}", o.stderr);
    }
    let dcf = write(
        &dir,
        "epos4.dcf",
        "[DeviceComissioning]\nNodeID=40\n[3001]\nParameterName=Motor data\nObjectType=0x9\nSubNumber=6\n[3001sub1]\nParameterName=Nominal current\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\nParameterValue=3210\n[3001sub5]\nParameterName=Torque constant\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\nParameterValue=31500\n",
    );
    let dcf_arg = format!("{NODE}={}", dcf.display());
    let o = run(
        "epos4-dcf",
        &eds("maxon"),
        &profile,
        Duration::ZERO,
        &[
            "--controller",
            "csp",
            "--drive-profile",
            scaling,
            "--dcf",
            &dcf_arg,
        ],
        "3000",
    );
    assert_moved_and_disabled("epos4-dcf", &o);
    assert_eq!(o.report["drives"][0]["dcf_values"], 2, "{}", o.report);
}

/// Lockstep with timed quirks stays deterministic: two runs (boot delay, SDO delay; the
/// bring-up takes different wall times) give byte-identical target-rt captures and plant
/// truths of the SYNC phase, the node's columns included.
#[test]
fn lockstep_with_timed_quirks_is_deterministic() {
    let dir = scratch("vq-det");
    let args = zeroerr_args(&dir);
    let q = write(
        &dir,
        "q.json",
        r#"{"boot_delay_ms": 300, "sdo_response_delay_ms": 3}"#,
    );
    let mut outputs = Vec::new();
    for (run_no, delay) in [(0, 0u64), (1, 400)] {
        let o = run(
            &format!("det{run_no}"),
            &eds("zeroerr"),
            &q,
            Duration::from_millis(delay),
            &strs(&args),
            "1500",
        );
        assert!(o.ok, "{}", o.stderr);
        outputs.push((o.capture, sync_rows(&o.truth)));
    }
    assert!(outputs[0].0.lines().count() > 1500);
    assert!(outputs[0]
        .1
        .lines()
        .next()
        .unwrap_or("")
        .contains("node40.position_counts"));
    assert_eq!(outputs[0].0, outputs[1].0, "target captures differ");
    assert_eq!(outputs[0].1, outputs[1].1, "plant truths differ");
}
