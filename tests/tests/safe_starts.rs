//! Issue 24, target side, judged by the plant's ground truth: bumpless restarts on one plant
//! (lockstep and realtime, every built-in controller), a drive left in FAULT refused and named
//! at bring-up (and cleared only on request), a SIGSTOP of target-rt named `host_stalled`, a
//! lost plant ending a lockstep run within 2 s, TPDO loss not slowing lockstep to a crawl.

use std::time::{Duration, Instant};

use rig_tests::restarts::{judge, Start};
use rig_tests::run::{controller_args, Rig};
use rig_tests::{
    finish, operation_enabled, private_bus, report, scratch, send_signal, spawn_target,
    start_plant, wait_exit, wait_running, Csv, Proc, HOST_TOLERANT,
};

/// Ten target-rt runs on one plant, each holding its own angle, so that each start begins
/// where the previous run's brakes left the arm; returns the truth's starts. A controller
/// named `fmu:PATH` is the controller FMU at PATH.
fn restarts(mode: &str, runs: &[(&str, f64)], run_args: &[&str]) -> Vec<Start> {
    let rig = Rig::new(&format!("restarts-{mode}"), mode);
    let runs: Vec<(Vec<String>, f64)> = runs
        .iter()
        .map(|&(controller, target)| {
            let mut args = controller_args(controller).to_vec();
            args.extend(run_args.iter().map(|a| a.to_string()));
            (args, target)
        })
        .collect();
    rig_tests::restarts::restarts(&rig, &runs, 120, |_, _, r| {
        // The report names the start: offset (checked by `restarts`) and blend per axis,
        // and the ramp.
        let st = &r["start"];
        assert!(st["ramp"]["velocity"].as_f64().is_some(), "{st}");
        for a in st["axes"].as_array().unwrap() {
            assert!(a["blend_s"].as_f64().unwrap() >= 0.5, "{a}");
            assert_eq!(a["dwell_s"].as_f64(), Some(0.5), "{a}");
        }
    })
}

const TARGETS: [f64; 10] = [0.3, -0.3, 0.25, -0.1, 0.3, -0.3, 0.0, 0.3, -0.25, 0.15];

/// Lockstep: ten restarts per built-in controller on one plant, each peak torque within 0.5 s
/// of the enable <= 1.5 x hold + 2 N·m, |omega| <= 0.2 rad/s (the probe saw 100 N·m and
/// 2 rad/s from 0.24 rad).
#[test]
fn restarts_on_one_plant_are_bumpless_in_lockstep() {
    for controller in ["cascade", "impedance", "admittance"] {
        let runs: Vec<(&str, f64)> = TARGETS.iter().map(|&t| (controller, t)).collect();
        let starts = restarts("lockstep", &runs, &["--cycles", "8000"]);
        assert_eq!(starts.len(), runs.len(), "one start per run");
        let th: Vec<f64> = starts.iter().map(|s| s.theta0[0]).collect();
        let spread = th.iter().cloned().fold(f64::MIN, f64::max)
            - th.iter().cloned().fold(f64::MAX, f64::min);
        assert!(spread > 0.4, "start angles {th:?}");
        judge(&starts, &format!("lockstep {controller}"));
    }
}

/// Lockstep: ten restarts with a controller FMU (the Rust impedance FMU of fmu-controller/,
/// `RUST_CONTROLLER_FMU`, or the pythonfmu one, `CONTROLLER_FMU`): the blend reaches the FMU
/// through `theta_ref` / `omega_ref` and the envelope bounds whatever it commands.
#[test]
#[ignore = "needs a controller FMU (scripts/fmu/test.sh)"]
fn restarts_with_a_controller_fmu_are_bumpless_in_lockstep() {
    let fmu = std::env::var("RUST_CONTROLLER_FMU")
        .or_else(|_| std::env::var("CONTROLLER_FMU"))
        .expect("RUST_CONTROLLER_FMU or CONTROLLER_FMU: a controller FMU");
    let name = format!("fmu:{fmu}");
    let runs: Vec<(&str, f64)> = TARGETS.iter().map(|&t| (name.as_str(), t)).collect();
    let starts = restarts(
        "lockstep",
        &runs,
        &["--cycles", "8000", "--set", "controller_budget_us=50000"],
    );
    assert_eq!(starts.len(), runs.len(), "one start per run");
    judge(&starts, "lockstep fmu");
}

/// The gravity feedforward's sign, from the truth: held at 0.5 rad with a soft loop and no
/// integral action, the arm settles where the feedforward alone balances gravity. The plant
/// has `J theta'' = tau_m - tau_f - tau_g`, `tau_g = -G sin(theta)`: with the holding torque
/// `-G sin(theta)` as feedforward the position error is within the static friction over the
/// loop's stiffness (2.4 N·m / 120 N·m/rad = 0.02 rad); with `+G sin(theta)` (gravity
/// doubled) it is (2 G sin(0.5) - 2.4) / 120 = 0.065 rad or more. Cascade (kp_pos 3, kv 40,
/// ki 0) and impedance (K 100, D 20).
#[test]
fn gravity_feedforward_holds_the_arm_at_half_a_radian() {
    for (controller, gains) in [
        ("cascade", ["kp_pos=3", "ki=0"]),
        ("impedance", ["imp_stiffness=100", "imp_damping=20"]),
    ] {
        let dir = scratch(&format!("gravity-ff-{controller}"));
        let bus = private_bus();
        let truth = dir.join("truth.csv");
        let plant = lockstep_plant(&bus, &["--truth", truth.to_str().unwrap()]);
        let rep = dir.join("report.json");
        let mut args = vec![
            "--mode",
            "lockstep",
            "--cycles",
            "6000",
            "--rt-priority",
            "0",
            "--http",
            "off",
            "--controller",
            controller,
            "--report",
            rep.to_str().unwrap(),
        ];
        // A short blend from 0 to 0.5 rad (1.2 s), so that the last seconds are at rest.
        for set in [
            "ref_kind=hold",
            "ref_amplitude=0.5",
            "start_velocity=1",
            "start_acceleration=2",
            gains[0],
            gains[1],
        ] {
            args.extend(["--set", set]);
        }
        let (code, out, err) = finish(spawn_target(&bus, &args), 120);
        assert_eq!(code, 0, "{controller}\n{out}\n{err}");
        assert!(send_signal(plant.0.id(), "TERM"));
        let _ = finish(plant, 20);
        let t = Csv::read(&truth);
        let (time, sw, theta, torque, grav) = (
            t.col("t_s"),
            t.col("x.statusword"),
            t.col("x.theta"),
            t.col("x.motor_torque_nm"),
            t.col("x.tau_gravity"),
        );
        let last_oe = (0..time.len())
            .rev()
            .find(|&r| operation_enabled(sw[r]))
            .expect("x was enabled");
        // The last 2 s of the run, clear of the stop at its end.
        let rows: Vec<usize> = (0..last_oe)
            .filter(|&r| {
                operation_enabled(sw[r])
                    && time[r] > time[last_oe] - 2.2
                    && time[r] < time[last_oe] - 0.2
            })
            .collect();
        assert!(rows.len() > 100, "{} rows at rest", rows.len());
        let n = rows.len() as f64;
        let mean = |c: &[f64]| rows.iter().map(|&r| c[r]).sum::<f64>() / n;
        let (th, tq, tg) = (mean(&theta), mean(&torque), mean(&grav));
        println!("{controller}: theta {th:.4} rad, torque {tq:.3} N·m, tau_g {tg:.3} N·m");
        // At rest the drive holds gravity, up to the static friction (the arm comes from
        // below: friction bears up to about 2.6 N·m of it) ...
        assert!(
            (tq - tg).abs() < 3.0,
            "{controller}: torque {tq} vs tau_g {tg}"
        );
        // ... and the feedforward did it, not a position error.
        assert!(
            (th - 0.5).abs() < 0.035,
            "{controller}: theta {th} at rest, reference 0.5 rad (feedforward sign?)"
        );
    }
}

/// Realtime: ten restarts on one plant, the controllers in turn (the probe saw 57-77 N·m and
/// up to 1.45 rad/s in 13 of 13 realtime restarts).
#[test]
fn restarts_on_one_plant_are_bumpless_in_realtime() {
    let controllers = ["cascade", "impedance", "admittance"];
    let runs: Vec<(&str, f64)> = TARGETS
        .iter()
        .enumerate()
        .map(|(n, &t)| (controllers[n % 3], t))
        .collect();
    // A loaded host may miss feedback for more than the default 10 cycles: the starts are
    // judged here, not the host.
    let mut args = vec!["--duration", "5", "--set", "feedback_loss_cycles=50"];
    args.extend(HOST_TOLERANT);
    // Under load 12-15 on two cores a run missed 62 % of its feedback: the loss policy is
    // tested elsewhere; here every run must go to its bound so that all ten starts happen.
    args.extend(["--set", "max_feedback_loss_rate=1"]);
    // Likewise the loss window's rate (a later supervision: 0.5 of 512 cycles by default).
    args.extend(["--set", "feedback_loss_window_rate=1"]);
    let starts = restarts("realtime", &runs, &args);
    assert_eq!(starts.len(), runs.len(), "one start per run");
    let th: Vec<f64> = starts.iter().map(|s| s.theta0[0]).collect();
    let spread =
        th.iter().cloned().fold(f64::MIN, f64::max) - th.iter().cloned().fold(f64::MAX, f64::min);
    assert!(spread > 0.2, "start angles {th:?}");
    judge(&starts, "realtime");
}

fn lockstep_plant(bus: &str, extra: &[&str]) -> Proc {
    let mut args = vec!["--mode", "lockstep", "--rt-priority", "0", "--http", "off"];
    args.extend_from_slice(extra);
    start_plant(bus, &args)
}

/// A drive left in FAULT (0x2310, over-current) by a first run is refused at the next
/// bring-up, named with its 0x603F code, text and 0x1003 history (exit 4, stop reason
/// `fault_at_bringup`), and the plant's truth shows it never enabled; with
/// `reset_faults=true` it is cleared, enabled and the report says what was cleared.
#[test]
fn a_faulted_drive_is_refused_and_named_and_cleared_only_on_request() {
    let dir = scratch("faulted-drive");
    let bus = private_bus();
    let faults = dir.join("faults.json");
    std::fs::write(
        &faults,
        r#"{"faults": [{"sync": 300, "fault": {"kind": "drive_fault", "node": 1, "emcy": 8976}}]}"#,
    )
    .unwrap();
    let truth = dir.join("truth.csv");
    let plant = lockstep_plant(
        &bus,
        &[
            "--faults",
            faults.to_str().unwrap(),
            "--truth",
            truth.to_str().unwrap(),
        ],
    );
    let run = |n: usize, extra: &[&str]| {
        let rep = dir.join(format!("report-{n}.json"));
        let mut args = vec![
            "--mode",
            "lockstep",
            "--cycles",
            "2000",
            "--rt-priority",
            "0",
            "--http",
            "off",
            "--report",
            rep.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        let (code, out, err) = finish(spawn_target(&bus, &args), 60);
        (code, report(&rep), out, err)
    };
    // 1: the drive faults mid-run (the plant's fault engine, EMCY 0x2310).
    let (code, r, _, _) = run(0, &[]);
    assert_eq!(code, 1, "{r}");
    assert_eq!(r["stop_reason"]["kind"], "drive_fault", "{r}");
    // 2: found in FAULT: refused, named, nothing enabled.
    let (code, r, out, err) = run(1, &[]);
    assert_eq!(code, 4, "{r}\n{out}\n{err}");
    assert_eq!(r["stop_reason"]["kind"], "fault_at_bringup", "{r}");
    assert_eq!(r["stop_reason"]["node"], 1, "{r}");
    assert_eq!(r["stop_reason"]["error_code"], 0x2310, "{r}");
    assert!(
        r["stop_message"].as_str().unwrap().contains("over-current"),
        "{r}"
    );
    assert_eq!(r["reached_run"], false, "{r}");
    let found = &r["drives"][0]["found_at_bringup"];
    assert_eq!(found["fault_code"], 0x2310, "{found}");
    assert_eq!(found["fault_cleared"], false, "{found}");
    // 0x1003 was read and is reported as the drive holds it.
    assert!(found["error_count"].is_u64(), "0x1003:0 not read: {found}");
    assert!(found["error_history"].is_array(), "{found}");
    // 3: asked to: cleared, enabled, run to its bound, reported.
    let (code, r, out, err) = run(2, &["--set", "reset_faults=true"]);
    assert_eq!(code, 0, "{r}\n{out}\n{err}");
    assert_eq!(
        r["drives"][0]["found_at_bringup"]["fault_cleared"], true,
        "{r}"
    );
    assert!(
        r["warnings"]
            .as_array()
            .unwrap()
            .iter()
            .any(|w| w.as_str().unwrap().contains("0x2310")
                && w.as_str().unwrap().contains("cleared")),
        "{r}"
    );
    assert!(send_signal(plant.0.id(), "TERM"));
    let _ = finish(plant, 20);
    // The truth: node 1 was not enabled between its fault and the run with reset_faults.
    let t = Csv::read(&truth);
    let sw = t.col("x.statusword");
    let fault_row = sw
        .iter()
        .position(|&s| (s as u16) & 0x4F == 0x08)
        .expect("x faulted");
    let enables: usize = (fault_row + 1..sw.len())
        .filter(|&r| operation_enabled(sw[r]) && !operation_enabled(sw[r - 1]))
        .count();
    assert_eq!(
        enables, 1,
        "x enabled once after its fault (the reset_faults run)"
    );
}

/// A SIGSTOP of target-rt longer than the drives' SYNC timeout: the drives fault on their own
/// (EMCY 0x8100) while target-rt sleeps; the report names the stall (`cycle_stall`,
/// `host_stalled`) and lists the drives' EMCY as consequences.
#[test]
fn a_sigstopped_target_is_named_host_stalled() {
    let dir = scratch("sigstop");
    let bus = private_bus();
    let _plant = start_plant(
        &bus,
        &["--mode", "realtime", "--rt-priority", "0", "--http", "off"],
    );
    let rep = dir.join("report.json");
    let cap = dir.join("capture.csv");
    let mut args = vec![
        "--mode",
        "realtime",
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
    args.extend(HOST_TOLERANT);
    // The loaded host's own feedback gaps must not end the run before the SIGSTOP does.
    args.extend(["--set", "feedback_loss_cycles=50"]);
    let mut target = spawn_target(&bus, &args);
    wait_running(&mut target, &cap, 500, 60);
    let pid = target.0.id();
    assert!(send_signal(pid, "STOP"));
    // Longer than the stall budget (50 periods) and the drives' SYNC timeout (75 periods).
    std::thread::sleep(Duration::from_millis(600));
    assert!(send_signal(pid, "CONT"));
    let (code, out, err) = finish(target, 30);
    assert_eq!(code, 1, "{out}\n{err}");
    let r = report(&rep);
    assert_eq!(r["abnormal_cause"], "host_stalled", "{r}");
    assert_eq!(r["stop_reason"]["kind"], "cycle_stall", "{r}");
    assert!(
        r["stop_reason"]["late_us"].as_u64().unwrap() >= 400_000,
        "{r}"
    );
    let cons = r["abnormal_consequences"].as_array().unwrap();
    assert!(
        cons.iter().any(|c| c.as_str().unwrap().contains("0x81")),
        "the drives' own report of the stall: {r}"
    );
}

/// A plant killed mid-run in lockstep: target-rt ends within 2 s of wall time (it waited
/// 500 ms per cycle: 25 s).
#[test]
fn a_lost_plant_ends_a_lockstep_run_within_2_s() {
    let dir = scratch("lockstep-plant-loss");
    let bus = private_bus();
    let mut plant = lockstep_plant(&bus, &[]);
    let rep = dir.join("report.json");
    let cap = dir.join("capture.csv");
    let mut target = spawn_target(
        &bus,
        &[
            "--mode",
            "lockstep",
            "--cycles",
            "10000000",
            "--rt-priority",
            "0",
            "--http",
            "off",
            "--report",
            rep.to_str().unwrap(),
            "--capture",
            cap.to_str().unwrap(),
        ],
    );
    wait_running(&mut target, &cap, 2000, 60);
    let _ = plant.0.kill();
    let killed = Instant::now();
    let (code, out, err) = finish(target, 30);
    let took = killed.elapsed();
    println!("exit {took:?} after the plant's kill");
    assert_eq!(code, 1, "{out}\n{err}");
    assert!(took < Duration::from_secs(2), "took {took:?}\n{err}");
    let r = report(&rep);
    let kind = r["stop_reason"]["kind"].as_str().unwrap().to_string();
    assert!(kind == "feedback_lost" || kind == "heartbeat_lost", "{r}");
}

fn lockstep_rate(extra_plant: &[&str], name: &str, cycles: &str) -> serde_json::Value {
    let dir = scratch(name);
    let bus = private_bus();
    let _plant = lockstep_plant(&bus, extra_plant);
    let rep = dir.join("report.json");
    let (_, out, err) = finish(
        spawn_target(
            &bus,
            &[
                "--mode",
                "lockstep",
                "--cycles",
                cycles,
                "--rt-priority",
                "0",
                "--http",
                "off",
                "--report",
                rep.to_str().unwrap(),
            ],
        ),
        120,
    );
    let r = report(&rep);
    println!(
        "{name}: {} cycles/s, missed {}, answer-end markers {}, cycles ended by one {} \
         ({out}{err})",
        r["timing"]["cycles_per_s"],
        r["missed_feedback"],
        r["timing"]["answer_end_markers"],
        r["timing"]["answer_end_cycles"]
    );
    r
}

/// 10 % TPDO loss (the plant's fault engine): the lockstep run keeps at least half its
/// loss-free cycle rate (it did 1304 of 12000 cycles in 45 s); the losses are counted and
/// the loss policy (`max_feedback_loss_rate`, 1 %) fails the run. The plant's end-of-answer
/// marker ends each lossy cycle's wait (no wall-clock guess).
#[test]
fn tpdo_loss_keeps_half_the_lockstep_cycle_rate() {
    let clean = lockstep_rate(&[], "rate-clean", "12000");
    assert_eq!(clean["exit_code"], 0, "{clean}");
    // One marker per answered SYNC; none needed to end a complete answer's wait.
    assert!(
        clean["timing"]["answer_end_markers"].as_u64().unwrap() > 11_000,
        "{clean}"
    );
    let dir = scratch("rate-lossy-faults");
    let faults = dir.join("faults.json");
    std::fs::write(
        &faults,
        r#"{"faults": [{"sync": 1, "fault": {"kind": "drop", "frames": "tpdos", "probability": 0.1}}]}"#,
    )
    .unwrap();
    let lossy = lockstep_rate(
        &["--faults", faults.to_str().unwrap()],
        "rate-lossy",
        "12000",
    );
    assert_eq!(
        lossy["stop_reason"]["kind"], "requested",
        "ran to its bound: {lossy}"
    );
    let missed = lossy["missed_feedback"].as_u64().unwrap();
    // About 10 % of 2 x 12000 drive TPDOs (+ the sensor's).
    assert!(missed > 1500, "{lossy}");
    // Each cycle with a TPDO missing ended at the marker (a cycle loses at most 3 TPDOs).
    let ended = lossy["timing"]["answer_end_cycles"].as_u64().unwrap();
    assert!(
        3 * ended >= missed,
        "{ended} cycles for {missed} lost: {lossy}"
    );
    assert_eq!(
        lossy["exit_code"], 1,
        "loss above max_feedback_loss_rate fails: {lossy}"
    );
    let (a, b) = (
        clean["timing"]["cycles_per_s"].as_f64().unwrap(),
        lossy["timing"]["cycles_per_s"].as_f64().unwrap(),
    );
    println!("cycles/s: loss-free {a:.0}, 10 % TPDO loss {b:.0}");
    assert!(b >= 0.5 * a, "lossy {b:.0} cycles/s, loss-free {a:.0}");
}

/// A plant without the end-of-answer marker (an older or foreign one): target-rt refuses
/// nothing, waits for each whole answer as before and runs to its bound.
#[test]
fn a_plant_without_the_answer_marker_still_runs_in_lockstep() {
    let r = lockstep_rate(&["--no-answer-marker"], "rate-no-marker", "3000");
    assert_eq!(r["exit_code"], 0, "{r}");
    assert_eq!(r["stop_reason"]["kind"], "requested", "{r}");
    assert_eq!(r["timing"]["answer_end_markers"], 0, "{r}");
    assert_eq!(r["missed_feedback"], 0, "{r}");
}

/// One 1500-cycle lockstep run (seed 7, 2 kg on x) with the plant's `extra` arguments:
/// target-rt's capture and the truth's SYNC rows.
fn lockstep_capture(name: &str, extra: &[&str]) -> (String, String, serde_json::Value) {
    let dir = scratch(name);
    let bus = private_bus();
    let truth = dir.join("truth.csv");
    let mut args = vec![
        "--seed",
        "7",
        "--load-x",
        "rope:0.5=2",
        "--idle-exit-s",
        "2",
        "--truth",
        truth.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let mut plant = lockstep_plant(&bus, &args);
    let cap = dir.join("capture.csv");
    let rep = dir.join("report.json");
    let (_, out, err) = finish(
        spawn_target(
            &bus,
            &[
                "--mode",
                "lockstep",
                "--cycles",
                "1500",
                "--rt-priority",
                "0",
                "--http",
                "off",
                "--capture",
                cap.to_str().unwrap(),
                "--report",
                rep.to_str().unwrap(),
            ],
        ),
        120,
    );
    assert!(wait_exit(&mut plant, 30), "plant did not exit");
    let r = report(&rep);
    assert_eq!(r["stop_reason"]["kind"], "requested", "{r}\n{out}\n{err}");
    let rows: String = std::fs::read_to_string(&truth)
        .unwrap()
        .lines()
        .enumerate()
        .filter(|(i, l)| *i == 0 || l.split(',').nth(3) == Some("1"))
        .map(|(_, l)| format!("{l}\n"))
        .collect();
    (std::fs::read_to_string(&cap).unwrap(), rows, r)
}

/// The marker changes nothing in a loss-free run (capture and truth byte-identical to a
/// plant without it, i.e. to before), and with 10 % TPDO loss, where it ends every lossy
/// cycle's wait, two runs are byte-identical too: no wall time decides a loss.
#[test]
fn the_answer_marker_keeps_lockstep_captures_deterministic() {
    let (cap, truth, r) = lockstep_capture("det-marker", &[]);
    let (cap_old, truth_old, r_old) = lockstep_capture("det-no-marker", &["--no-answer-marker"]);
    assert!(cap.lines().count() > 1500);
    assert!(
        r["timing"]["answer_end_markers"].as_u64().unwrap() > 1400,
        "{r}"
    );
    assert_eq!(r_old["timing"]["answer_end_markers"], 0, "{r_old}");
    assert_eq!(cap, cap_old, "captures with and without the marker differ");
    assert_eq!(
        truth, truth_old,
        "truths with and without the marker differ"
    );

    let dir = scratch("det-lossy-faults");
    let faults = dir.join("faults.json");
    std::fs::write(
        &faults,
        r#"{"faults": [{"sync": 1, "fault": {"kind": "drop", "frames": "tpdos", "probability": 0.1}}]}"#,
    )
    .unwrap();
    let f = faults.to_str().unwrap();
    let (cap_a, truth_a, ra) = lockstep_capture("det-lossy-a", &["--faults", f]);
    let (cap_b, truth_b, rb) = lockstep_capture("det-lossy-b", &["--faults", f]);
    assert!(ra["missed_feedback"].as_u64().unwrap() > 200, "{ra}");
    assert!(
        ra["timing"]["answer_end_cycles"].as_u64().unwrap() > 200,
        "{ra}"
    );
    assert_eq!(ra["missed_feedback"], rb["missed_feedback"]);
    assert_eq!(cap_a, cap_b, "lossy captures differ");
    assert_eq!(truth_a, truth_b, "lossy truths differ");
}
