//! The rest of the fault matrix, two processes in realtime: target-rt stalled for 200 ms
//! (SIGSTOP / SIGCONT) and frame loss of 1, 10 and 30 % injected by the plant. Each case checks
//! the detection, target-rt's reason and exit code, and the safe state in the plant's truth.
//! (Lockstep stall and loss cases, and every stop reason, are in harness.rs; intruders in
//! intruders.rs; kills and signals in drive_failsafe.rs and target_failsafe.rs.)

use std::time::Duration;

use rig_tests::{
    assert_safe_at_end, finish, operation_enabled, private_bus, report, scratch, send_signal,
    spawn_target, start_plant, Csv,
};

/// target-rt's process is stopped for 200 ms mid-run. The drives' SYNC supervision (here 50
/// periods, wide enough for a loaded CI host) quick-stops them while it sleeps; when it runs
/// again it wakes 200 ms late and ends with a controlled stop naming the stall, exit 1.
#[test]
fn target_rt_stalled_for_200_ms() {
    let dir = scratch("stall200");
    let bus = private_bus();
    let truth = dir.join("truth.csv");
    let rep = dir.join("report.json");
    let mut plant = start_plant(
        &bus,
        &[
            "--mode",
            "realtime",
            "--rt-priority",
            "0",
            "--http",
            "off",
            "--idle-exit-s",
            "30",
            "--truth",
            truth.to_str().unwrap(),
        ],
    );
    std::thread::sleep(Duration::from_millis(300));
    let target = spawn_target(
        &bus,
        &[
            "--mode",
            "realtime",
            "--duration",
            "60",
            "--rt-priority",
            "0",
            "--http",
            "off",
            "--report",
            rep.to_str().unwrap(),
            "--set",
            "stall_budget_periods=50",
            "--set",
            "max_consecutive_overruns=0",
            "--set",
            "sync_timeout_periods=50",
            "--set",
            "rpdo_deadline_periods=50",
            "--set",
            "max_feedback_loss_rate=0.5",
            // A loaded host misses feedback for more than 10 cycles now and then: the run
            // must still be going when the SIGSTOP comes.
            "--set",
            "feedback_loss_cycles=50",
        ],
    );
    std::thread::sleep(Duration::from_millis(2500));
    let pid = target.0.id();
    assert!(send_signal(pid, "STOP"), "kill -STOP");
    std::thread::sleep(Duration::from_millis(200));
    assert!(send_signal(pid, "CONT"), "kill -CONT");
    let (code, stdout, stderr) = finish(target, 20);
    assert!(send_signal(plant.0.id(), "TERM"), "kill -TERM");
    assert!(plant.0.wait().expect("plant").success());
    assert_eq!(code, 1, "{stdout}\n{stderr}");
    let r = report(&rep);
    let kind = r["stop_reason"]["kind"]
        .as_str()
        .unwrap_or_default()
        .to_string();
    // The stall of target-rt's own process is the cause, whatever the drives did meanwhile
    // (their SYNC timeout fired during it): checked before any frame of its aftermath.
    assert_eq!(kind, "cycle_stall", "{r}");
    let late = r["stop_reason"]["late_us"].as_u64().unwrap_or(0);
    assert!(late >= 150_000, "late {late} us: {r}");
    assert_eq!(r["abnormal_cause"], "host_stalled", "{r}");
    let t = Csv::read(&truth);
    let ts = t.col("t_s");
    let ev = t.col("sync_event");
    // The stall shows in the truth as a gap in the SYNC rows of about 200 ms, the plant's
    // own-clock rows filling it.
    let sync_t: Vec<f64> = ts
        .iter()
        .zip(&ev)
        .filter(|(_, e)| **e == 1.0)
        .map(|(t, _)| *t)
        .collect();
    let gap = sync_t.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
    assert!(gap >= 0.15, "longest SYNC gap {gap} s");
    // The drives reacted within their 50 ms SYNC timeout (+ a tick) of the gap's start.
    let gap_start = sync_t
        .windows(2)
        .find(|w| w[1] - w[0] >= 0.15)
        .map(|w| w[0])
        .unwrap();
    for a in ["x", "y"] {
        let sw = t.col(&format!("{a}.statusword"));
        let left = (0..ts.len())
            .find(|&i| ts[i] > gap_start && !operation_enabled(sw[i]))
            .map(|i| ts[i] - gap_start)
            .expect("the drive left operation enabled");
        eprintln!(
            "{a}: left operation enabled {:.1} ms into the stall",
            left * 1e3
        );
        assert!(left <= 0.050 + 0.003, "{a}: {left} s");
    }
    assert_safe_at_end(&t);
}

fn loss_run(p: f64) -> (i32, serde_json::Value, Csv) {
    let dir = scratch(&format!("loss{}", (p * 100.0) as u32));
    let bus = private_bus();
    let truth = dir.join("truth.csv");
    let rep = dir.join("report.json");
    let scenario = dir.join("loss.json");
    std::fs::write(
        &scenario,
        format!(
            r#"{{ "description": "every drive and sensor TPDO dropped with p = {p}",
                "faults": [ {{ "sync": 1, "fault": {{ "kind": "drop", "frames": "tpdos", "probability": {p} }} }},
                            {{ "sync": 1, "fault": {{ "kind": "drop", "frames": "sensor_tpdo", "probability": {p} }} }} ] }}"#
        ),
    )
    .unwrap();
    let mut plant = start_plant(
        &bus,
        &[
            "--mode",
            "realtime",
            "--rt-priority",
            "0",
            "--http",
            "off",
            "--idle-exit-s",
            "30",
            "--truth",
            truth.to_str().unwrap(),
            "--faults",
            scenario.to_str().unwrap(),
        ],
    );
    std::thread::sleep(Duration::from_millis(300));
    let target = spawn_target(
        &bus,
        &[
            "--mode",
            "realtime",
            "--duration",
            "3",
            "--rt-priority",
            "0",
            "--http",
            "off",
            "--report",
            rep.to_str().unwrap(),
            "--set",
            "stall_budget_periods=50",
            "--set",
            "max_consecutive_overruns=0",
            "--set",
            "sync_timeout_periods=50",
            "--set",
            "rpdo_deadline_periods=50",
        ],
    );
    let (code, stdout, stderr) = finish(target, 30);
    assert!(send_signal(plant.0.id(), "TERM"), "kill -TERM");
    assert!(plant.0.wait().expect("plant").success());
    let r = report(&rep);
    eprintln!(
        "loss {p}: exit {code}, feedback loss rate {}, stop {}, {}",
        r["feedback_loss_rate"], r["stop_reason"], r["outcome"]
    );
    let _ = (stdout, stderr);
    (code, r, Csv::read(&truth))
}

/// Injected TPDO loss: the report's loss rate shows it, the run fails exactly when the rate is
/// above `max_feedback_loss_rate` (1 %), and the drives end safe either way.
#[test]
fn frame_loss_1_10_30_percent() {
    for p in [0.01, 0.10, 0.30] {
        let (code, r, t) = loss_run(p);
        let rate = r["feedback_loss_rate"]
            .as_f64()
            .expect("feedback_loss_rate");
        let limit = 0.01;
        // The injected loss shows (each drive's TPDO dropped with p); host noise adds to it.
        assert!(rate >= 0.6 * p, "p {p}: rate {rate}");
        let kind = r["stop_reason"]["kind"].as_str().unwrap_or_default();
        if kind == "requested" {
            // The run reached its bound: it fails iff the loss rate is above the limit.
            assert_eq!(
                code != 0,
                rate > limit,
                "p {p}: rate {rate}, exit {code}: {r}"
            );
        } else {
            // Lost feedback for 10 cycles in a row ended it early: always a failure.
            assert_eq!(kind, "feedback_lost", "p {p}: {r}");
            assert_eq!(code, 1, "p {p}");
        }
        if p >= 0.10 {
            assert_eq!(code, 1, "p {p}: a run with {rate} loss must fail");
        }
        assert_safe_at_end(&t);
    }
}
