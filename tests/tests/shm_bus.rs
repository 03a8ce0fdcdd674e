//! The two real binaries on the shared-memory bus (`--bus shm://NAME`): the same lockstep run
//! as over UDP gives byte-identical captures, and a killed run's leftovers do not wedge the
//! next one.

use std::sync::atomic::{AtomicU16, Ordering};

use rig_tests::{private_bus, run_target, scratch, start_plant, wait_exit};

static NEXT: AtomicU16 = AtomicU16::new(0);

/// A shared-memory bus name private to this test.
fn private_shm_bus() -> String {
    format!(
        "shm://rig-tests-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::SeqCst)
    )
}

fn segment(bus: &str) -> String {
    format!("/dev/shm/rig-can.{}", bus.trim_start_matches("shm://"))
}

/// One seeded lockstep run: (target capture, plant truth's SYNC rows, target stdout).
fn lockstep_run(bus: &str, tag: &str, cycles: &str) -> (String, String, String) {
    let dir = scratch(tag);
    let truth = dir.join("truth.csv");
    let mut plant = start_plant(
        bus,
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
        bus,
        &[
            "--mode",
            "lockstep",
            "--cycles",
            cycles,
            "--rt-priority",
            "0",
            "--capture",
            cap.to_str().unwrap(),
        ],
    );
    assert!(ok, "{bus}: {stdout}\n{stderr}");
    assert!(wait_exit(&mut plant, 10), "{bus}: plant did not exit 0");
    // SYNC-driven rows only (after the run the plant free-runs on its own clock).
    let sync_rows: String = std::fs::read_to_string(&truth)
        .unwrap()
        .lines()
        .enumerate()
        .filter(|(i, l)| *i == 0 || l.split(',').nth(3) == Some("1"))
        .map(|(_, l)| format!("{l}\n"))
        .collect();
    (std::fs::read_to_string(&cap).unwrap(), sync_rows, stdout)
}

#[test]
fn lockstep_over_shm_is_byte_identical_to_udp() {
    let shm = private_shm_bus();
    let (cap_shm, truth_shm, _) = lockstep_run(&shm, "shm-det-shm", "1500");
    let (cap_udp, truth_udp, _) = lockstep_run(&private_bus(), "shm-det-udp", "1500");
    assert!(cap_shm.lines().count() > 1500);
    assert_eq!(
        cap_shm, cap_udp,
        "target captures differ between shm and udp"
    );
    assert_eq!(
        truth_shm, truth_udp,
        "plant truths differ between shm and udp"
    );
    assert!(truth_shm.contains(",19.6"), "2 kg weight not in truth");
    // Both nodes left: the last one removed the segment.
    assert!(
        !std::path::Path::new(&segment(&shm)).exists(),
        "segment left behind"
    );
}

#[test]
fn a_killed_run_does_not_wedge_the_next() {
    let bus = private_shm_bus();
    // A run whose plant and master are killed mid-run leaves the segment behind.
    let mut plant = start_plant(&bus, &["--mode", "lockstep", "--idle-exit-s", "30"]);
    let mut target = rig_tests::spawn_target(
        &bus,
        &[
            "--mode",
            "lockstep",
            "--cycles",
            "100000000",
            "--rt-priority",
            "0",
        ],
    );
    std::thread::sleep(std::time::Duration::from_millis(800));
    let _ = target.0.kill();
    let _ = target.0.wait();
    let _ = plant.0.kill();
    let _ = plant.0.wait();
    assert!(
        std::path::Path::new(&segment(&bus)).exists(),
        "killed nodes cannot have removed the segment"
    );
    // The next run on the same name starts clean and is the seeded run.
    let (cap, truth, _) = lockstep_run(&bus, "shm-after-kill", "300");
    let (cap_udp, truth_udp, _) = lockstep_run(&private_bus(), "shm-after-kill-udp", "300");
    assert_eq!(cap, cap_udp);
    assert_eq!(truth, truth_udp);

    // Garbage in place of the segment (another program's, or a truncated one): recreated.
    let bus = private_shm_bus();
    std::fs::write(segment(&bus), vec![0x5A; 4096]).unwrap();
    let (cap, _, _) = lockstep_run(&bus, "shm-garbage", "300");
    assert_eq!(cap, cap_udp);
}

#[test]
fn bad_shm_names_are_refused() {
    for url in ["shm://", "shm://a/b", "shm://.x"] {
        let (ok, _, stderr) = run_target(url, &["--mode", "lockstep", "--cycles", "10"]);
        assert!(!ok, "{url} accepted");
        assert!(stderr.contains("shared-memory bus name"), "{url}: {stderr}");
    }
}
