//! plant-emulator with our own FMU as its mechanics (`--plant-fmu`) against the native rig,
//! both driven by target-rt in lockstep: the same closed-loop trajectory.
//!
//! Needs the built FMU: run through `scripts/fmu/test.sh` (sets RIG_PLANT_FMU), hence ignored
//! in a plain `cargo test`.

use rig_tests::{private_bus, run_target, scratch, start_plant, wait_exit, Csv};

fn closed_loop_truth(extra: &[&str], tag: &str) -> Csv {
    let dir = scratch(tag);
    let bus = private_bus();
    let truth = dir.join("truth.csv");
    let mut args = vec![
        "--mode",
        "lockstep",
        "--seed",
        "3",
        "--idle-exit-s",
        "2",
        "--http",
        "off",
    ];
    let truth_s = truth.to_str().unwrap().to_string();
    args.push("--truth");
    args.push(&truth_s);
    args.extend_from_slice(extra);
    let mut plant = start_plant(&bus, &args);
    let (ok, stdout, stderr) = run_target(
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
        ],
    );
    assert!(ok, "{tag}: {stdout}\n{stderr}");
    assert!(wait_exit(&mut plant, 10), "{tag}: plant did not exit");
    Csv::read(&truth).sync_rows()
}

#[test]
#[ignore = "needs the built FMU (scripts/fmu/test.sh)"]
fn fmu_hosted_plant_matches_the_native_plant_in_closed_loop() {
    let fmu = std::env::var("RIG_PLANT_FMU").expect("RIG_PLANT_FMU: path of rig_plant.fmu");
    let native = closed_loop_truth(&[], "native");
    let hosted = closed_loop_truth(&["--plant-fmu", &fmu], "fmu");
    assert_eq!(native.rows.len(), hosted.rows.len());
    for col in [
        "x.theta",
        "y.theta",
        "x.omega",
        "x.current_a",
        "x.encoder_counts",
    ] {
        let (a, b) = (native.col(col), hosted.col(col));
        let worst = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        let scale = a.iter().map(|x| x.abs()).fold(0.0, f64::max).max(1e-12);
        assert!(
            worst <= 1e-9 * scale.max(1.0),
            "{col}: worst difference {worst}"
        );
    }
    // The loop really moved the rig.
    let theta = native.col("x.theta");
    assert!(theta.iter().cloned().fold(0.0, f64::max) > 0.01);
}
