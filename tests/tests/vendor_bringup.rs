//! target-rt and drives emulated from the vendors' own EDS files (issue 28, target-rt's side):
//! `plant-emulator --node 40=FILE.eds[,profile=QUIRKS.json]` in lockstep, target-rt brings the
//! node up (fallbacks for the objects the file lacks, warned), moves it in a mode the file
//! claims and stops it; the CiA 302-style identity check, the DCF written and read back, and
//! target-rt's message for each shipped quirk profile.
//!
//! The EDS files are read from `RIG_EDS_DIR`, else `../shared/data/eds` beside the project
//! (never copied into it). What the drive did is read back from the plant itself after
//! target-rt exited: an independent SDO client on the test's private bus uploads 0x6041 /
//! 0x6064 (and the DCF's objects) from the emulated node, which target-rt no longer talks to
//! (the truth CSV's `node40.*` columns hold the same; tests/tests/vendor_quirks_lockstep.rs
//! reads those). The shipped quirk profiles run unmodified: lockstep's bring-up clock runs
//! their timed quirks (docs/canopen.md, "Quirk timers in lockstep").

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rig_can::{CanBus, CanFrame};
use rig_tests::run::Rig;
use rig_tests::{report, scratch, shipped_quirk as quirk, vendor_eds as eds, Csv, Proc};

/// The vendor node's id (not one of the built-in nodes 1..3, 0x10).
const NODE: u8 = 40;

/// A shipped quirk profile without its late boot-up.
fn without_late_boot_up(dir: &Path, name: &str) -> PathBuf {
    let text = std::fs::read_to_string(quirk(name)).expect("quirk profile");
    let mut v: serde_json::Value = serde_json::from_str(&text).expect("quirk JSON");
    v.as_object_mut()
        .expect("quirk object")
        .remove("late_boot_up_ms");
    let p = dir.join(format!("no-late-boot-up-{name}"));
    std::fs::write(&p, v.to_string()).expect("writing the profile");
    p
}

struct Outcome {
    ok: bool,
    stderr: String,
    report: serde_json::Value,
    capture: Csv,
    /// 0x6041 and 0x6064 uploaded from the plant after target-rt exited.
    statusword: Option<u32>,
    position: Option<u32>,
    /// Further objects uploaded after the run (index, sub) -> value.
    read_after: Vec<((u16, u8), Option<u32>)>,
    _plant: Proc,
}

/// A plant with the vendor node `spec` (`FILE[,profile=...]`) and target-rt with `args`
/// (plus the bench setup of one vendor drive at node 40, no sensor, `cycles`).
fn run(
    name: &str,
    mode: &str,
    spec: &Path,
    profile: Option<&Path>,
    args: &[&str],
    cycles: u64,
    read_after: &[(u16, u8)],
) -> Outcome {
    run_after(
        Duration::ZERO,
        name,
        mode,
        spec,
        profile,
        args,
        cycles,
        read_after,
    )
}

/// [`run`] with target-rt started `delay` after the plant (its power-on boot-up is then
/// over before target-rt listens).
#[allow(clippy::too_many_arguments)]
fn run_after(
    delay: Duration,
    name: &str,
    mode: &str,
    spec: &Path,
    profile: Option<&Path>,
    args: &[&str],
    cycles: u64,
    read_after: &[(u16, u8)],
) -> Outcome {
    let rig = Rig::new(&format!("vendor-{name}"), mode);
    let mut node = format!("{NODE}={}", spec.display());
    if let Some(p) = profile {
        node.push_str(&format!(",profile={}", p.display()));
    }
    let plant = rig
        .plant()
        .args(["--axes", "1", "--node", &node])
        .args(["--rt-priority", "0", "--idle-exit-s", "30"])
        .start();
    std::thread::sleep(delay);
    let rep = rig.path("report.json");
    let cap = rig.path("capture.csv");
    let (code, _stdout, stderr) = rig
        .target()
        .args(["--axes", "1", "--drive-nodes", &NODE.to_string()])
        .args(["--sensor-node", "none"])
        .cycles(cycles)
        .report(&rep)
        .capture(&cap)
        .args(args.iter().copied())
        .run(TARGET_EXIT_S);
    let report = report(&rep);
    let capture = Csv::read(&cap);
    let mut sdo = Sdo::open(&rig.bus);
    let statusword = sdo.upload(0x6041, 0);
    let position = sdo.upload(0x6064, 0);
    let read_after = read_after
        .iter()
        .map(|&(i, s)| ((i, s), sdo.upload(i, s)))
        .collect();
    Outcome {
        ok: code == 0,
        stderr,
        report,
        capture,
        statusword,
        position,
        read_after,
        _plant: plant,
    }
}

/// Longest a target-rt run of these tests may take (a few thousand cycles; generous for a
/// loaded host).
const TARGET_EXIT_S: u64 = 300;

/// A run that stopped in the enable phase by its timeout: target-rt failed, the report's
/// stop reason is `enable_timeout`, and its message holds each of `parts`.
fn assert_enable_timeout(name: &str, o: &Outcome, parts: &[&str]) {
    assert!(!o.ok, "{name}: target-rt succeeded:\n{}", o.stderr);
    assert_eq!(
        o.report["stop_reason"]["kind"], "enable_timeout",
        "{name}: {}",
        o.report
    );
    for part in parts {
        assert!(
            o.stderr.contains(part),
            "{name}: no {part:?} in:\n{}",
            o.stderr
        );
    }
}

/// An expedited SDO client of its own on the test's bus (a third node to target-rt and the
/// plant).
struct Sdo(Box<dyn CanBus>);

impl Sdo {
    fn open(bus: &str) -> Self {
        let url = bus.parse().expect("bus URL");
        Sdo(rig_can::url::open_bus(&url).expect("opening the SDO client's bus"))
    }

    /// The value of (index, sub), None on an abort or no answer (three tries of 2 s).
    fn upload(&mut self, index: u16, sub: u8) -> Option<u32> {
        let [lo, hi] = index.to_le_bytes();
        for _ in 0..3 {
            let req = CanFrame::new(0x600 + u16::from(NODE), &[0x40, lo, hi, sub, 0, 0, 0, 0])
                .expect("frame");
            self.0.send(&req).ok()?;
            let until = Instant::now() + Duration::from_secs(2);
            while Instant::now() < until {
                let Ok(Some(rx)) = self.0.recv_timeout(Duration::from_millis(100)) else {
                    continue;
                };
                let f = rx.frame;
                let d = f.data();
                if f.is_extended()
                    || f.id() != 0x580 + u32::from(NODE)
                    || d.len() != 8
                    || d[1..4] != [lo, hi, sub]
                {
                    continue;
                }
                if d[0] == 0x80 {
                    return None;
                }
                if d[0] & 0xE2 == 0x42 {
                    let n = if d[0] & 1 != 0 {
                        4 - usize::from((d[0] >> 2) & 3)
                    } else {
                        4
                    };
                    let mut v = [0u8; 4];
                    v[..n].copy_from_slice(&d[4..4 + n]);
                    return Some(u32::from_le_bytes(v));
                }
                return None;
            }
        }
        None
    }
}

fn warnings(r: &serde_json::Value) -> String {
    r["warnings"]
        .as_array()
        .map(|w| {
            w.iter()
                .filter_map(|x| x.as_str())
                .collect::<Vec<_>>()
                .join("\n")
        })
        .unwrap_or_default()
}

/// A run that brought the drive up, moved it with the reference and stopped it: the
/// capture's joint angle followed the reference over more than 0.1 rad, and the drive as
/// the plant reports it afterwards has moved (0x6064 away from 0) and is not enabled and
/// not in fault (statusword).
fn assert_moved_and_safe(name: &str, o: &Outcome) {
    assert!(o.ok, "{name}: target-rt failed:\n{}", o.stderr);
    let r = &o.report;
    assert_eq!(r["reached_run"], true, "{name}: {r}");
    assert_eq!(r["stop_reason"]["kind"], "requested", "{name}: {r}");
    let running = o.capture.col("running");
    let theta = o.capture.col("x.theta");
    let theta_ref = o.capture.col("x.theta_ref");
    let run_rows: Vec<usize> = (0..running.len()).filter(|&k| running[k] > 0.5).collect();
    assert!(
        run_rows.len() > 2000,
        "{name}: {} running rows",
        run_rows.len()
    );
    let span = run_rows.iter().map(|&k| theta[k]).fold(f64::MIN, f64::max)
        - run_rows.iter().map(|&k| theta[k]).fold(f64::MAX, f64::min);
    assert!(span > 0.1, "{name}: the joint moved {span} rad");
    let worst = run_rows
        .iter()
        .map(|&k| (theta[k] - theta_ref[k]).abs())
        .fold(0.0, f64::max);
    assert!(worst < 0.02, "{name}: {worst} rad off the reference");
    let pos = o.position.expect("0x6064 after the run") as i32;
    assert!(pos.abs() > 100, "{name}: 0x6064 = {pos} after the run");
    let sw = o.statusword.expect("0x6041 after the run") as u16;
    // CiA 402: SWITCH ON DISABLED (xxxx xxxx x1xx 0000), READY TO SWITCH ON / SWITCHED ON
    // (x01x 0001 / x01x 0011): disabled, no fault.
    let disabled = sw & 0x4F == 0x40 || sw & 0x6F == 0x21 || sw & 0x6F == 0x23;
    assert!(disabled, "{name}: statusword 0x{sw:04X} after the run");
}

/// The enable timeout of a drive that dropped a step sent too soon: it stayed short of
/// OPERATION ENABLED (READY TO SWITCH ON or SWITCHED ON) and the message names the cause.
fn assert_dropped_commands(name: &str, o: &Outcome) {
    assert_enable_timeout(
        name,
        o,
        &[
            "drops commands sent too soon after a transition",
            "--enable-step-ms",
        ],
    );
    assert!(
        o.stderr
            .contains("it stayed in READY TO SWITCH ON (statusword 0x")
            || o.stderr.contains("it stayed in SWITCHED ON (statusword 0x"),
        "{name}: {}",
        o.stderr
    );
}

fn write_profile(dir: &Path, name: &str, json: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, json).expect("writing the profile file");
    p
}

/// The five vendor files, each brought up and moved in a mode it claims: CSP where claimed
/// (maxon: no 0x6502 default, the plant's 0x3A5; ZeroErr; Trinamic), else profile velocity
/// with the velocity controller's commands streamed into 0x60FF (Faulhaber, Technosoft:
/// PP / PV / HM (/ IP) only). Scaling objects a file leaves without a default come from a
/// profile file, as an integrator takes them from the datasheet (4096 counts per
/// revolution: the plant's encoder without 0x608F); every fallback is in the warnings.
#[test]
fn each_vendor_file_is_brought_up_moved_and_stopped() {
    let dir = scratch("vendor-profiles");
    let technosoft_dcf = dir.join("technosoft.dcf");
    // Technosoft's file gives 0x6083 no default (0: profile velocity would never
    // accelerate): the DCF commissions it.
    std::fs::write(
        &technosoft_dcf,
        "[DeviceComissioning]\nNodeID=40\n[6083]\nParameterName=Profile acceleration\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\nParameterValue=200000\n",
    )
    .unwrap();
    let cases: [(&str, &str, &[&str], &[&str]); 5] = [
        (
            "maxon",
            r#"{"drive": {"rated_torque_mnm": 100, "encoder_increments": 4096}}"#,
            &["--controller", "csp"],
            &[
                "0x1006:00 not written",
                "does not supervise SYNC",
                "0x6078 (current actual value) not mappable",
                "no 0x608F",
            ],
        ),
        (
            "zeroerr",
            r#"{"drive": {"rated_torque_mnm": 100, "rated_current_ma": 1000, "encoder_increments": 4096}}"#,
            &["--controller", "csp"],
            &[
                "0x6007:00 not written",
                "reaction to a lost master (abort connection) is unknown",
            ],
        ),
        (
            "trinamic",
            r#"{"drive": {"encoder_increments": 4096}}"#,
            &["--controller", "csp"],
            &[
                "0x60B2 (torque offset) not mappable",
                "0x60B1 (velocity offset) not mappable (abort 0x06040041",
                "0x6007:00 not written",
                "0x1006:00 not written",
            ],
        ),
        (
            "faulhaber",
            r#"{"drive": {"rated_current_ma": 1000}}"#,
            &["--controller", "csv", "--drive-mode", "pv"],
            &[
                "0x60B2 (torque offset) not mappable",
                "0x6007:00 not written",
            ],
        ),
        (
            "technosoft",
            r#"{"drive": {"encoder_increments": 4096}}"#,
            &["--controller", "csv", "--drive-mode", "pv", "--dcf"],
            &[
                "0x1016:01 not written",
                "does not supervise the master's heartbeat",
            ],
        ),
    ];
    for (name, profile, args, warned) in cases {
        let p = write_profile(&dir, &format!("{name}.json"), profile);
        let mut a: Vec<String> = args.iter().map(|s| s.to_string()).collect();
        if a.last().is_some_and(|s| s == "--dcf") {
            a.push(format!("{NODE}={}", technosoft_dcf.display()));
        }
        a.push("--drive-profile".into());
        a.push(p.display().to_string());
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        let o = run(name, "lockstep", &eds(name), None, &a, 3000, &[]);
        assert_moved_and_safe(name, &o);
        let w = warnings(&o.report);
        for part in warned {
            assert!(
                w.contains(part),
                "{name}: no {part:?} in the warnings:\n{w}"
            );
        }
        if name == "maxon" {
            // No 0x6078 in the file: TPDO1 without it.
            assert_eq!(
                o.report["drives"][0]["tpdo1"],
                serde_json::json!(["6041:00:16", "6064:00:32"]),
                "{}",
                o.report
            );
        }
    }
}

/// A mode the file does not claim is refused before enable, naming 0x6502.
#[test]
fn an_unclaimed_mode_is_refused() {
    let o = run(
        "unclaimed",
        "lockstep",
        &eds("faulhaber"),
        None,
        &["--controller", "csp"],
        500,
        &[],
    );
    assert!(!o.ok);
    assert_eq!(o.report["reached_run"], false);
    assert!(
        o.stderr
            .contains("mode 8 (cyclic synchronous position) is not among the supported drive modes 0x6502 = 0x00000025"),
        "{}",
        o.stderr
    );
}

/// CiA 302-style: the expected identity is read before anything is written; a mismatch is
/// refused naming both values (and nothing was configured: 0x1017 keeps its default).
#[test]
fn an_identity_mismatch_is_refused_naming_both_values() {
    let spec = eds("maxon");
    let o = run(
        "identity",
        "lockstep",
        &spec,
        None,
        &[
            "--controller",
            "csp",
            "--expect-identity",
            "40=0xFB:0x60500000",
        ],
        500,
        &[(0x1017, 0)],
    );
    assert!(!o.ok);
    assert_eq!(
        o.report["stop_reason"]["kind"], "identity_mismatch",
        "{}",
        o.report
    );
    assert!(
        o.stderr.contains("node 40: identity 0x1018:02 (product code) is 0x61500000, --expect-identity expects 0x60500000"),
        "{}",
        o.stderr
    );
    let text = std::fs::read_to_string(&spec).unwrap();
    let default_hb = text
        .split("[1017]")
        .nth(1)
        .and_then(|s| s.lines().find(|l| l.starts_with("DefaultValue=")))
        .and_then(|l| {
            l.trim_start_matches("DefaultValue=")
                .trim()
                .parse::<u32>()
                .ok()
        })
        .unwrap_or(0);
    assert_eq!(o.read_after[0].1, Some(default_hb), "0x1017 was written");
}

/// The shipped `epos4-style.json` on the maxon file: motor data 0x3001:1 / :5 must be
/// written after boot. Without them target-rt's enable times out naming SWITCH ON
/// DISABLED, the statusword and the drive's EMCY 0xFF01; a DCF with them (and the vendor
/// ID as its 0x1018) is written, read back, and the drive is moved; a DCF value the drive
/// refuses stops the bring-up naming object, value and abort code.
#[test]
fn a_dcf_commissions_the_epos4_style_drive() {
    let dir = scratch("vendor-dcf");
    let profile = quirk("epos4-style.json");
    let scaling = write_profile(
        &dir,
        "maxon.json",
        r#"{"drive": {"rated_torque_mnm": 100, "encoder_increments": 4096}}"#,
    );
    let scaling = scaling.to_str().unwrap();
    let o = run(
        "epos4-nodcf",
        "lockstep",
        &eds("maxon"),
        Some(&profile),
        &["--controller", "csp", "--drive-profile", scaling],
        3000,
        &[],
    );
    assert_enable_timeout(
        "epos4-nodcf",
        &o,
        &[
            "node 40: did not reach OPERATION ENABLED",
            "it stayed in SWITCH ON DISABLED (statusword 0x0240)",
            "last EMCY 0xFF01",
            "parameters the drive requires after boot not written",
        ],
    );

    let dcf = dir.join("epos4.dcf");
    std::fs::write(
        &dcf,
        "[DeviceComissioning]\nNodeID=40\n[1018]\nParameterName=Identity\nObjectType=0x9\nSubNumber=2\n[1018sub1]\nParameterName=Vendor-ID\nObjectType=0x7\nDataType=0x0007\nAccessType=ro\nParameterValue=0x000000FB\n[3001]\nParameterName=Motor data\nObjectType=0x9\nSubNumber=6\n[3001sub1]\nParameterName=Nominal current\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\nParameterValue=3210\n[3001sub5]\nParameterName=Torque constant\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\nParameterValue=31500\n",
    )
    .unwrap();
    let dcf_arg = format!("{NODE}={}", dcf.display());
    let o = run(
        "epos4-dcf",
        "lockstep",
        &eds("maxon"),
        Some(&profile),
        &[
            "--controller",
            "csp",
            "--drive-profile",
            scaling,
            "--dcf",
            &dcf_arg,
        ],
        3000,
        &[(0x3001, 1), (0x3001, 5)],
    );
    assert_moved_and_safe("epos4-dcf", &o);
    assert_eq!(o.report["drives"][0]["dcf_values"], 2, "{}", o.report);
    assert_eq!(o.read_after[0].1, Some(3210));
    assert_eq!(o.read_after[1].1, Some(31500));

    // A concise DCF writing the read-only 0x1000: refused by the drive, named.
    let cdcf = dir.join("bad.cdcf");
    let mut b = 1u32.to_le_bytes().to_vec();
    b.extend([0x00, 0x10, 0x00, 4, 0, 0, 0, 0x92, 0x01, 0x02, 0x00]);
    std::fs::write(&cdcf, b).unwrap();
    let cdcf_arg = format!("{NODE}={}", cdcf.display());
    let o = run(
        "epos4-bad-dcf",
        "lockstep",
        &eds("maxon"),
        Some(&profile),
        &[
            "--controller",
            "csp",
            "--drive-profile",
            scaling,
            "--dcf",
            &cdcf_arg,
        ],
        500,
        &[],
    );
    assert!(!o.ok);
    assert_eq!(
        o.report["stop_reason"]["kind"], "dcf_refused",
        "{}",
        o.report
    );
    assert!(
        o.stderr
            .contains("node 40: DCF value 0x1000:00 = 0x20192 (131474) refused with abort 0x0601"),
        "{}",
        o.stderr
    );
}

/// The shipped `sto-faulhaber.json` (no bring-up timing quirks: run as shipped): STO low
/// (0x2DFF bit 0 = 0 at power-on) refuses the enable; target-rt's message names SWITCH ON
/// DISABLED with the warning bit and EMCY 0xFF10. With the input high (written by a DCF)
/// the drive is moved in profile velocity.
#[test]
fn sto_low_is_named_and_a_high_input_runs() {
    let dir = scratch("vendor-sto");
    let scaling = write_profile(
        &dir,
        "faulhaber.json",
        r#"{"drive": {"rated_current_ma": 1000}}"#,
    );
    let scaling = scaling.to_str().unwrap();
    let profile = quirk("sto-faulhaber.json");
    let args = [
        "--controller",
        "csv",
        "--drive-mode",
        "pv",
        "--drive-profile",
        scaling,
    ];
    let o = run(
        "sto-low",
        "lockstep",
        &eds("faulhaber"),
        Some(&profile),
        &args,
        3000,
        &[],
    );
    assert_enable_timeout(
        "sto-low",
        &o,
        &[
            "it stayed in SWITCH ON DISABLED (statusword 0x02C0, bit 7 warning set)",
            "last EMCY 0xFF10",
            "STO / an enable input low",
        ],
    );
    let dcf = dir.join("sto-high.dcf");
    std::fs::write(
        &dcf,
        "[DeviceComissioning]\nNodeID=40\n[2DFF]\nParameterName=DFF Object\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\nParameterValue=1\n",
    )
    .unwrap();
    let dcf_arg = format!("{NODE}={}", dcf.display());
    let mut a = args.to_vec();
    a.extend(["--dcf", &dcf_arg]);
    let o = run(
        "sto-high",
        "lockstep",
        &eds("faulhaber"),
        Some(&profile),
        &a,
        3000,
        &[],
    );
    assert_moved_and_safe("sto-high", &o);
}

/// Beside rig_tests::HOST_TOLERANT: duplicate TPDOs only warned (on a loaded host a realtime
/// plant's late answer can meet the next SYNC's) and feedback lost only after 200 missing
/// cycles in a row, the loss window off and a stall only after 500 periods (stalls of tens
/// of ms with two CPU hogs on the shared host; the enable timeout is 2 s).
const REALTIME_TOLERANT: [&str; 8] = [
    "--set",
    "feedback_loss_window_rate=0",
    "--set",
    "intruder_duplicate=warn",
    "--set",
    "feedback_loss_cycles=200",
    "--set",
    "stall_budget_periods=500",
];

/// The shipped `faulhaber-style.json` (boot-up message 800 ms after the node already serves
/// SDO, 10 ms between power-state transitions with earlier commands dropped) and
/// `epos4-style.json` (300 ms boot delay, 2 ms SDO answers) as shipped, in realtime (their
/// timing quirks run on the plant's clock, which in lockstep stands still during bring-up):
/// target-rt waits out the late boot-up, but its enable sequence sends the next command at
/// once and holds it, so the Faulhaber-style drive drops it and stays put: the enable
/// timeout names the state short of OPERATION ENABLED and the dropped-command cause. On the
/// EPOS4-style drive it names the state, statusword and EMCY 0xFF01 of the missing motor
/// data. Host-tolerant supervision ([`REALTIME_TOLERANT`]): the test is about the enable
/// messages.
#[test]
fn shipped_timing_quirks_in_realtime() {
    let dir = scratch("vendor-rt");
    let scaling = write_profile(
        &dir,
        "faulhaber.json",
        r#"{"drive": {"rated_current_ma": 1000}}"#,
    );
    let mut args = vec![
        "--controller",
        "csv",
        "--drive-mode",
        "pv",
        "--drive-profile",
        scaling.to_str().unwrap(),
    ];
    args.extend(rig_tests::HOST_TOLERANT);
    args.extend(REALTIME_TOLERANT);
    // Its power-on boot-up (800 ms late) is sent before target-rt starts: the one boot-up
    // after target-rt's NMT reset is then the late one it waits for.
    let o = run_after(
        Duration::from_millis(2000),
        "faulhaber-style",
        "realtime",
        &eds("faulhaber"),
        Some(&quirk("faulhaber-style.json")),
        &args,
        3000,
        &[],
    );
    assert_dropped_commands("faulhaber-style", &o);
    // Booted late but configured: the enable phase was reached.
    assert!(o.report["nmt_start_cycle"].is_u64(), "{}", o.report);

    let scaling = write_profile(
        &dir,
        "maxon.json",
        r#"{"drive": {"rated_torque_mnm": 100, "encoder_increments": 4096}}"#,
    );
    let mut args = vec![
        "--controller",
        "csp",
        "--drive-profile",
        scaling.to_str().unwrap(),
    ];
    args.extend(rig_tests::HOST_TOLERANT);
    args.extend(REALTIME_TOLERANT);
    let o = run(
        "epos4-style",
        "realtime",
        &eds("maxon"),
        Some(&quirk("epos4-style.json")),
        &args,
        4000,
        &[],
    );
    assert_enable_timeout(
        "epos4-style",
        &o,
        &[
            "it stayed in SWITCH ON DISABLED (statusword 0x0240)",
            "last EMCY 0xFF01",
        ],
    );
}

/// The shipped `faulhaber-style.json` (10 ms between power-state transitions, earlier
/// commands dropped; its late boot-up left out) on the Faulhaber
/// file: without a least step time target-rt's enable times out naming the dropped-command
/// cause; with `--enable-step-ms 40=12` the enable holds each step and the drive is moved
/// in profile velocity and stopped. A step time that does not fit the enable timeout is
/// refused before anything runs.
#[test]
fn enable_step_time_gets_through_the_faulhaber_style_drive() {
    let dir = scratch("vendor-step");
    // Its late boot-up (800 ms on lockstep's wall-clock bring-up clock) is left out: whether
    // it lands before or during target-rt's bring-up depends on the host's load, and this
    // test is about the step time (the late boot-up has its own tests in
    // vendor_quirks_lockstep.rs and, shipped as is, in realtime below).
    let profile = without_late_boot_up(&dir, "faulhaber-style.json");
    let scaling = write_profile(
        &dir,
        "faulhaber.json",
        r#"{"drive": {"rated_current_ma": 1000}}"#,
    );
    let args = [
        "--controller",
        "csv",
        "--drive-mode",
        "pv",
        "--drive-profile",
        scaling.to_str().unwrap(),
    ];
    let o = run(
        "step-none",
        "lockstep",
        &eds("faulhaber"),
        Some(&profile),
        &args,
        3000,
        &[],
    );
    assert_dropped_commands("step-none", &o);

    let mut a = args.to_vec();
    a.extend(["--enable-step-ms", "40=12"]);
    let o = run(
        "step-12",
        "lockstep",
        &eds("faulhaber"),
        Some(&profile),
        &a,
        3000,
        &[],
    );
    assert_moved_and_safe("step-12", &o);

    // Refused at the command line: no plant needed.
    let rig = Rig::lockstep("vendor-step-too-long");
    let (code, _out, stderr) = rig
        .target()
        .args(args)
        .args(["--enable-step-ms", "40=600"])
        .cycles(100)
        .run(TARGET_EXIT_S);
    assert_ne!(code, 0);
    assert!(
        stderr.contains("--enable-step-ms 40=600: 4 held steps of 600 ms do not fit the enable timeout of 2000 ms"),
        "{stderr}"
    );
}
