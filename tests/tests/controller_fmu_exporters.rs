//! Issue 30's done-when: the default build (the README's `cargo build -p plant-emulator -p
//! target-rt`, FMU support on by default, no libclang) runs `target-rt --controller-fmu`
//! with FMUs from exporters this project did not write, pythonfmu (FMI 2.0) and pythonfmu3
//! (FMI 3.0), in lockstep and in realtime, closed loop against plant-emulator, no
//! LD_PRELOAD.
//!
//! Lockstep: the run ends as requested, no feedback missed, the tracking within the
//! built-in impedance controller's bound. Realtime (both processes on their own clocks, no
//! SCHED_FIFO): judged with bounds that hold on a loaded, shared host (beside two CPU hogs,
//! see docs/fmu.md for the measured figures): the run ends as requested (no safety stop),
//! a feedback loss rate below 45 % (the run's share of cycles without fresh feedback; the
//! widened supervision stops at 50 %; on the shared 2-core host, loaded by other builds to a
//! load average of 11, it was 23-28 % for the FMUs and 26 % for the built-in controller
//! alike, see docs/fmu.md), the tracking rms
//! within 30 mrad (the impedance law's own lag is about 11 mrad), every axis safe (drive
//! disabled, brake engaged) at the end of the truth. The built-in `impedance` controller
//! runs the same realtime check first, as the baseline of the host's state.
//!
//! Needs the built FMUs: run through `scripts/fmu/test.sh` (sets CONTROLLER_FMU,
//! CONTROLLER_FMU3), hence ignored in a plain `cargo test`.

use std::process::Command;

use rig_tests::{
    assert_safe_at_end, bin, private_bus, report, scratch, start_plant, wait_exit, Csv,
    HOST_TOLERANT,
};

struct Run {
    code: i32,
    out: String,
    report: serde_json::Value,
    truth: Csv,
}

fn closed_loop(tag: &str, mode: &str, cycles: u64, controller: &[&str]) -> Run {
    let dir = scratch(tag);
    let bus = private_bus();
    let truth = dir.join("truth.csv");
    let rep = dir.join("report.json");
    let mut plant = start_plant(
        &bus,
        &[
            "--mode",
            mode,
            "--rt-priority",
            "0",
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
    let mut cmd = Command::new(bin("target-rt"));
    cmd.env_remove("LD_PRELOAD")
        .args(["--bus", &bus, "--mode", mode, "--rt-priority", "0"])
        .args(["--cycles", &cycles.to_string(), "--http", "off"])
        .args(["--report", rep.to_str().unwrap()])
        .args(controller)
        // Python's step time on a loaded host: counted, not a stop (the step is part of the
        // cycle's execution time either way).
        .args(["--set", "controller_budget_us=20000"]);
    if mode == "realtime" {
        // The supervision widened for a shared, loaded host beyond HOST_TOLERANT: beside two
        // CPU hogs and three other engineers' builds the host stalled a cycle for 84 ms
        // (the built-in controller's run too). Stalls up to 250 ms are ridden out; the
        // drives' SYNC timeout stays longer than the master's stall budget.
        cmd.args(HOST_TOLERANT).args([
            "--set",
            "feedback_loss_cycles=300",
            "--set",
            "stall_budget_periods=250",
            "--set",
            "sync_timeout_periods=300",
            "--set",
            "rpdo_deadline_periods=400",
            "--set",
            "consumer_time_ms=1000",
        ]);
    }
    let out = cmd.output().expect("running target-rt");
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // Realtime: the plant runs on after the master until its idle time-out.
    assert!(
        wait_exit(&mut plant, 20),
        "{tag}: plant did not exit\n{text}"
    );
    Run {
        code: out.status.code().unwrap_or(-1),
        report: report(&rep),
        truth: Csv::read(&truth),
        out: text,
    }
}

#[test]
#[ignore = "needs the pythonfmu controller FMUs (scripts/fmu/test.sh)"]
fn controller_fmus_of_other_exporters_run_in_lockstep_and_realtime() {
    let fmus = [
        ("builtin-impedance", String::new()),
        (
            "pythonfmu-fmi2",
            std::env::var("CONTROLLER_FMU")
                .expect("CONTROLLER_FMU: path of ImpedanceController.fmu (pythonfmu)"),
        ),
        (
            "pythonfmu3-fmi3",
            std::env::var("CONTROLLER_FMU3")
                .expect("CONTROLLER_FMU3: path of ImpedanceController3.fmu (pythonfmu3)"),
        ),
    ];
    let mut figures = Vec::new();
    for (tag, fmu) in &fmus {
        let controller: Vec<&str> = if fmu.is_empty() {
            vec!["--controller", "impedance"]
        } else {
            vec!["--controller-fmu", fmu]
        };
        let modes: &[(&str, u64)] = if fmu.is_empty() {
            &[("realtime", 6000)]
        } else {
            &[("lockstep", 4000), ("realtime", 6000)]
        };
        for &(mode, cycles) in modes {
            let r = closed_loop(
                &format!("exporters-{tag}-{mode}"),
                mode,
                cycles,
                &controller,
            );
            let rep = &r.report;
            assert_eq!(r.code, 0, "{tag} {mode}: {}", r.out);
            let name = if fmu.is_empty() { "impedance" } else { "fmu" };
            assert_eq!(rep["controller"]["name"], name, "{tag} {mode}: {rep}");
            assert_eq!(
                rep["stop_reason"]["kind"], "requested",
                "{tag} {mode}: {rep}"
            );
            let run = rep["run_cycles"].as_u64().unwrap_or(0);
            let missed = rep["missed_feedback"].as_u64().unwrap_or(u64::MAX);
            let rms = rep["tracking_error_rms"].as_f64().unwrap_or(f64::NAN);
            let loss = rep["feedback_loss_rate"].as_f64().unwrap_or(f64::NAN);
            assert!(
                run * 10 >= cycles * 9,
                "{tag} {mode}: {run} run cycles: {rep}"
            );
            if mode == "lockstep" {
                assert_eq!(missed, 0, "{tag} lockstep: {rep}");
                assert!(
                    rms > 0.0 && rms < 1.5e-2,
                    "{tag} lockstep: tracking rms {rms}"
                );
            } else {
                // The supervision's own measure (cycles without fresh feedback over the run).
                assert!(
                    loss < 0.45,
                    "{tag} realtime: feedback loss rate {loss} ({missed} TPDOs missed)"
                );
                assert!(
                    rms > 0.0 && rms < 3e-2,
                    "{tag} realtime: tracking rms {rms}"
                );
            }
            // Every axis safe at the end, from the plant's ground truth.
            assert_safe_at_end(&r.truth);
            figures.push(format!(
                "{tag} {mode}: run {run} cycles, feedback loss rate {:.1} % ({missed} TPDOs missed), on time {:.1} %, tracking rms {:.2} mrad, controller step p99 {} us",
                100.0 * loss,
                100.0 * rep["timing"]["feedback_on_time_share"].as_f64().unwrap_or(f64::NAN),
                rms * 1e3,
                rep["controller"]["step_us"]["p99"]
            ));
        }
    }
    // The figures of this run (docs/fmu.md quotes runs of it).
    for f in &figures {
        eprintln!("{f}");
    }
}
