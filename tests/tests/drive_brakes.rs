//! A drive that is not enabled never opens its brake (issue 24): in lockstep a foreign NMT
//! reset node puts drive 1 back to its power-on parameters (0x6007 = 1, fault) while target-rt
//! runs; target-rt stops; then the plant's wall-clock master timeout hands every drive its
//! communication loss. Drive 1, disabled and braked, faults straight through (no fault
//! reaction ramp) and, like drive 2, keeps its brake engaged in every row of the truth.
//! Build the binaries first (`cargo build -p plant-emulator -p target-rt`).

use std::time::Duration;

use rig_can::CanFrame;
use rig_tests::{
    finish, operation_enabled, private_bus, scratch, send_signal, spawn_target, start_plant,
    wait_running, Csv,
};

#[test]
fn master_timeout_after_a_foreign_reset_node_never_opens_a_brake() {
    let dir = scratch("brake-reset-node");
    let bus = private_bus();
    let truth = dir.join("truth.csv");
    let cap = dir.join("capture.csv");
    let mut plant = start_plant(
        &bus,
        &[
            "--mode",
            "lockstep",
            "--rt-priority",
            "0",
            "--http",
            "off",
            "--master-timeout-ms",
            "300",
            "--truth",
            truth.to_str().unwrap(),
        ],
    );
    let mut target = spawn_target(
        &bus,
        &[
            "--mode",
            "lockstep",
            "--cycles",
            "100000000",
            "--rt-priority",
            "0",
            "--http",
            "off",
            "--capture",
            cap.to_str().unwrap(),
        ],
    );
    wait_running(&mut target, &cap, 300, 60);
    {
        let url = bus.parse().expect("bus URL");
        let mut b = rig_can::url::open_bus(&url).expect("opening the injector's bus");
        b.send(&CanFrame::new(0x000, &[0x81, 0x01]).expect("frame"))
            .expect("sending NMT reset node 1");
    }
    let (code, out, err) = finish(target, 90);
    assert_ne!(
        code, 0,
        "target-rt must stop on the reset node\n{out}\n{err}"
    );
    // The master timeout (300 ms of wall time), then the plant free-runs: 1.5 s of it.
    std::thread::sleep(Duration::from_millis(1800));
    assert!(send_signal(plant.0.id(), "TERM"));
    let status = plant.0.wait().expect("plant exit");
    assert!(status.success(), "plant exit {status:?}");

    let t = Csv::read(&truth);
    let ev = t.col("sync_event");
    let last_sync = ev.iter().rposition(|e| *e == 1.0).expect("SYNC rows");
    let free_rows = t.rows.len() - last_sync - 1;
    assert!(free_rows > 500, "{free_rows} rows after the master timeout");
    for a in ["x", "y"] {
        let sw = t.col(&format!("{a}.statusword"));
        let brake = t.col(&format!("{a}.brake_engaged"));
        let cur = t.col(&format!("{a}.target_current_a"));
        assert!(
            sw.iter().any(|s| operation_enabled(*s)),
            "{a}: never enabled"
        );
        // From the last row a drive was enabled (target-rt's stop): not enabled, so the brake
        // stays engaged and no current flows, in every row to the end.
        let last_enabled = sw.iter().rposition(|s| operation_enabled(*s)).unwrap();
        let braked_from = (last_enabled..t.rows.len())
            .find(|&i| brake[i] == 1.0 && cur[i] == 0.0)
            .unwrap_or_else(|| panic!("{a}: never braked"));
        assert!(
            braked_from < last_sync,
            "{a}: braked only after the master left"
        );
        for i in braked_from..t.rows.len() {
            assert!(
                brake[i] == 1.0 && cur[i] == 0.0 && !operation_enabled(sw[i]),
                "{a}: brake {} current {} statusword {:#x} at row {i} (t = {:.4} s, {} rows \
                 after the last SYNC)",
                brake[i],
                cur[i],
                sw[i] as u16,
                t.col("t_s")[i],
                i as i64 - last_sync as i64
            );
        }
    }
    // Drive 1 came back from the reset with 0x6007 = 1 (fault): the timeout faulted it.
    let sw_x = t.col("x.statusword");
    assert_eq!(
        sw_x[t.rows.len() - 1] as u16 & 0x4F,
        0x08,
        "x: FAULT at the end ({:#x})",
        sw_x[t.rows.len() - 1] as u16
    );
}
