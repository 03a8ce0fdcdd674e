//! The plant's own stall (issue 24): plant-emulator is frozen with SIGSTOP for 20 ms, 200 ms
//! and 2 s while target-rt runs in realtime, then resumed. The plant replays the missed servo
//! ticks with the drives' supervision in every tick, so in its ground truth no drive stays
//! OPERATION ENABLED longer than its SYNC timeout + one tick after the last SYNC it received,
//! and the arm's excursion over the stall is that of a drive that reacted on time.
//! Build the binaries first (`cargo build -p plant-emulator -p target-rt`).

use std::process::{Command, Stdio};
use std::time::Duration;

use rig_tests::{bin, operation_enabled, private_bus, scratch, send_signal, start_plant, Csv};

/// SYNC timeout (0x2120) and RPDO deadline target-rt configures here, in 1 ms periods: wider
/// than the 12-period default so that a loaded host's own scheduling does not trip the drives
/// before the freeze, shorter than the 20 ms stall so that even that one must fire.
const SUPERVISION_PERIODS: u32 = 15;
/// The most the plant takes from its spawn to its clock's zero (s): the freeze estimate
/// less this bounds where the freeze can be in plant time.
const MAX_START_UP_S: f64 = 1.0;
const TICK_S: f64 = 0.001;
/// The SYNC timeout plus one servo tick (plant time; float slack only).
const ENABLED_BOUND_S: f64 = SUPERVISION_PERIODS as f64 * TICK_S + TICK_S + 1e-6;
/// Joint excursion allowed from the last SYNC before the freeze to the end of the replay
/// (rad): the reference's speed for 16 ms, then the quick stop ramp (0x6007 = 3).
const EXCURSION_BOUND_RAD: f64 = 0.010;

struct Stall {
    /// Plant time of the last SYNC row before the freeze, and of the end of the replay.
    t_last_sync: f64,
    replay_s: f64,
    /// Per axis: time after the last SYNC the drive left OPERATION ENABLED, largest joint
    /// excursion until the replay ended.
    axes: Vec<(f64, f64)>,
}

/// The freeze in the truth: of the runs of rows the plant's own clock wrote (`sync_event` =
/// 0) at least half the stall long, the one that starts closest to `t_stop` (plant time of
/// the SIGSTOP, estimated from the wall clock; the run after target-rt's kill is later).
///
/// `Err` when the drives were not enabled at the freeze: the run stopped before it for another
/// reason (a loaded host's own stall), so the freeze tested nothing.
fn analyse(truth: &Csv, axes: &[&str], stall_s: f64, t_stop: f64) -> Result<Stall, String> {
    let t = truth.col("t_s");
    let ev = truth.col("sync_event");
    let mut runs = Vec::new();
    let mut run_start = None;
    // One past the end closes a run that lasts to the last row.
    for (i, e) in ev.iter().chain([&1.0]).enumerate() {
        let own = *e == 0.0;
        match (own, run_start) {
            (true, None) => run_start = Some(i),
            (false, Some(s)) => {
                runs.push((s, i));
                run_start = None;
            }
            _ => {}
        }
    }
    // The freeze is the first replayed stretch from the estimate on, less the plant's
    // start-up (the estimate is wall time since the spawn; the plant's clock starts later):
    // a later stretch is target-rt leaving after it (its feedback supervision is shorter
    // than a 20 ms freeze), which the nearest stretch picked when the start-up was slow.
    let best = runs
        .into_iter()
        .filter(|&(s, e)| {
            s > 0 && t[e - 1] - t[s - 1] >= 0.5 * stall_s && t[s] >= t_stop - MAX_START_UP_S
        })
        .min_by(|a, b| t[a.0].total_cmp(&t[b.0]))
        .ok_or("no replayed stretch in the truth")?;
    let (start, end) = best;
    let last = start - 1;
    assert_eq!(ev[last], 1.0);
    let mut out = Vec::new();
    for a in axes {
        let sw = truth.col(&format!("{a}.statusword"));
        let theta = truth.col(&format!("{a}.theta"));
        if !operation_enabled(sw[last]) {
            return Err(format!(
                "{a}: not enabled at the freeze (t = {:.3} s)",
                t[last]
            ));
        }
        let left = (last..t.len())
            .find(|&i| !operation_enabled(sw[i]))
            .unwrap_or_else(|| panic!("{a}: still operation enabled at the end"));
        let excursion = theta[last..end]
            .iter()
            .map(|x| (x - theta[last]).abs())
            .fold(0.0, f64::max);
        out.push((t[left] - t[last], excursion));
    }
    Ok(Stall {
        t_last_sync: t[last],
        replay_s: t[end - 1] - t[last],
        axes: out,
    })
}

/// Every truth row with a drive in OPERATION ENABLED lies within the bound after the last
/// SYNC row before it: the invariant over the whole run, host noise included.
fn assert_never_enabled_past_supervision(truth: &Csv, axes: &[&str]) {
    let t = truth.col("t_s");
    let ev = truth.col("sync_event");
    for a in axes {
        let sw = truth.col(&format!("{a}.statusword"));
        let mut last_sync = None;
        for i in 0..t.len() {
            if ev[i] == 1.0 {
                last_sync = Some(t[i]);
            }
            if let (true, Some(ts)) = (operation_enabled(sw[i]), last_sync) {
                assert!(
                    t[i] - ts <= ENABLED_BOUND_S,
                    "{a}: operation enabled at t = {:.4} s, {:.1} ms after the last SYNC",
                    t[i],
                    (t[i] - ts) * 1e3
                );
            }
        }
    }
}

/// The truth and the plant time of the SIGSTOP (estimated: wall time since the plant's spawn,
/// which its clock trails by its start-up).
fn freeze_plant(stall: Duration) -> (Csv, f64) {
    let dir = scratch(&format!("plant-sigstop-{}", stall.as_millis()));
    let bus = private_bus();
    let truth = dir.join("truth.csv");
    let spawned = std::time::Instant::now();
    let mut plant = start_plant(
        &bus,
        &[
            "--mode",
            "realtime",
            // SCHED_FIFO where the host allows it (else a note, and the loop runs as is): the
            // freeze under test is the SIGSTOP, not the host's scheduling of two CPU hogs.
            "--rt-priority",
            "50",
            "--http",
            "off",
            "--idle-exit-s",
            "30",
            "--truth",
            truth.to_str().unwrap(),
        ],
    );
    std::thread::sleep(Duration::from_millis(300));
    let periods = SUPERVISION_PERIODS.to_string();
    let mut target = Command::new(bin("target-rt"))
        .args(["--bus", &bus, "--mode", "realtime", "--rt-priority", "50"])
        .args(["--http", "off", "--duration", "60"])
        // This test is about the plant's stall: target-rt's own stall stops stay wide.
        .args(["--set", "stall_budget_periods=500"])
        .args(["--set", "max_consecutive_overruns=100000"])
        .args(["--set", &format!("sync_timeout_periods={periods}")])
        .args(["--set", &format!("rpdo_deadline_periods={periods}")])
        // ... and so does its feedback supervision, short of the drives' 15 ms.
        .args(["--set", "feedback_loss_cycles=14"])
        .args(["--set", "max_feedback_loss_rate=0.5"])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("target.stderr")).expect("target.stderr"))
        .spawn()
        .expect("starting target-rt");
    std::thread::sleep(Duration::from_millis(2500));
    let pid = plant.0.id();
    let t_stop = spawned.elapsed().as_secs_f64();
    assert!(send_signal(pid, "STOP"), "SIGSTOP");
    std::thread::sleep(stall);
    assert!(send_signal(pid, "CONT"), "SIGCONT");
    std::thread::sleep(Duration::from_millis(700));
    let _ = target.kill();
    let _ = target.wait();
    std::thread::sleep(Duration::from_millis(200));
    let _ = send_signal(pid, "TERM");
    let status = plant.0.wait().expect("plant exit");
    assert!(status.success(), "plant exit {status:?}");
    (Csv::read(&truth), t_stop)
}

/// One test for the three freezes, one after the other (parallel pairs would load the host).
/// A run that stopped before the freeze for another reason (the drives were not enabled at
/// the freeze: nothing tested) is repeated, at most three times.
#[test]
fn plant_sigstop_in_realtime_never_outlives_the_drives_supervision() {
    for ms in [20u64, 200, 2000] {
        let mut attempt = 0;
        let (truth, s) = loop {
            attempt += 1;
            let (truth, t_stop) = freeze_plant(Duration::from_millis(ms));
            match analyse(&truth, &["x", "y"], ms as f64 * 1e-3, t_stop) {
                Ok(s) => break (truth, s),
                Err(e) if attempt < 3 => eprintln!("SIGSTOP {ms} ms: run again: {e}"),
                Err(e) => panic!("SIGSTOP {ms} ms: {e} ({attempt} runs)"),
            }
        };
        for (a, (left, exc)) in ["x", "y"].iter().zip(&s.axes) {
            eprintln!(
                "SIGSTOP {ms} ms: {a} left operation enabled {:.1} ms after the last SYNC \
                 (t = {:.3} s), replay {:.1} ms, excursion {:.2} mrad",
                left * 1e3,
                s.t_last_sync,
                s.replay_s * 1e3,
                exc * 1e3
            );
            assert!(*left <= ENABLED_BOUND_S, "{ms} ms: {a}: {left} s");
            assert!(
                *exc <= EXCURSION_BOUND_RAD,
                "{ms} ms: {a}: excursion {exc} rad"
            );
        }
        assert!(
            s.replay_s >= ms as f64 * 1e-3 * 0.9,
            "{ms} ms: the replay covers {} s",
            s.replay_s
        );
        assert_never_enabled_past_supervision(&truth, &["x", "y"]);
    }
}
