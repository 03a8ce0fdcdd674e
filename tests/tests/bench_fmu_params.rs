//! A controller FMU's parameters (`fmu.<name>`) in `target-rt test`: the example
//! examples/bench-tests/fmu/tunable_controller.toml (a gain cut mid-run by name, a torque
//! limit fixed at start) passes against TunableController3.fmu (pythonfmu3), and a test file
//! with bad `fmu.*` settings is refused before anything runs, naming each bad entry and the
//! FMU's parameters. With TUNABLE_PLANT_FMU set, a plant FMU's `fmu.*` in a step's
//! `plant_set` runs and an unknown one is refused.
//!
//! Needs the built FMUs: run through `scripts/fmu/test.sh` (sets TUNABLE_FMU,
//! TUNABLE_PLANT_FMU), hence ignored in a plain `cargo test`.

use std::process::Command;
use std::time::{Duration, Instant};

use rig_tests::{bin, scratch};

fn example() -> String {
    format!(
        "{}/../examples/bench-tests/fmu/tunable_controller.toml",
        env!("CARGO_MANIFEST_DIR")
    )
}

fn run(args: &[&str]) -> (i32, String) {
    let out = Command::new(bin("target-rt"))
        .arg("test")
        .args(args)
        .env_remove("LD_PRELOAD")
        .output()
        .expect("running target-rt test");
    (
        out.status.code().unwrap_or(-1),
        format!(
            "{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ),
    )
}

#[test]
#[ignore = "needs TunableController3.fmu (scripts/fmu/test.sh)"]
fn bench_tests_set_controller_fmu_parameters_by_name() {
    let fmu = std::env::var("TUNABLE_FMU").expect("TUNABLE_FMU: path of TunableController3.fmu");
    let dir = scratch("bench-fmu-params");
    let report = dir.join("report");
    let junit = dir.join("junit.xml");
    let (code, out) = run(&[
        &example(),
        "--controller-fmu",
        &fmu,
        "--report-dir",
        report.to_str().unwrap(),
        "--junit",
        junit.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}");
    assert!(out.contains("PASS  fmu_gain_cut_mid_run"), "{out}");
    let x = std::fs::read_to_string(&junit).unwrap();
    assert!(
        x.contains("fmu_gain_cut_mid_run") && !x.contains("<failure"),
        "{x}"
    );

    // Bad fmu.* entries: refused at load, before any process pair starts.
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        r#"[[test]]
name = "bad"
duration_s = 3.0
[test.controller]
set = { "fmu.gain_pct" = 1.5 }
[[test.step]]
at = 1.0
set = { "fmu.Kq" = 1, "fmu.tau_max" = 40, kp_pos = 3 }
"#,
    )
    .unwrap();
    let t0 = Instant::now();
    let (code, out) = run(&[
        bad.to_str().unwrap(),
        "--controller-fmu",
        &fmu,
        "--report-dir",
        report.to_str().unwrap(),
    ]);
    assert_ne!(code, 0, "{out}");
    assert!(
        out.contains("bad.toml:4") || out.contains("bad.toml:1"),
        "{out}"
    );
    assert!(
        out.contains("fmu.gain_pct") && out.contains("integer"),
        "{out}"
    );
    // With a valid controller.set, the step's two bad entries, and the FMU's names.
    std::fs::write(
        &bad,
        std::fs::read_to_string(&bad)
            .unwrap()
            .replace("\"fmu.gain_pct\" = 1.5", "\"fmu.gain_pct\" = 50"),
    )
    .unwrap();
    let (code, out) = run(&[
        bad.to_str().unwrap(),
        "--controller-fmu",
        &fmu,
        "--report-dir",
        report.to_str().unwrap(),
    ]);
    assert_ne!(code, 0, "{out}");
    assert!(out.contains("step 1: field `set`"), "{out}");
    assert!(out.contains("unknown parameter `fmu.Kq`"), "{out}");
    assert!(
        out.contains("`fmu.tau_max` is read-only while the cycle is running"),
        "{out}"
    );
    assert!(out.contains("fmu.Kp, fmu.Kd, fmu.gravity_ff"), "{out}");
    // No controller FMU at all: fmu.* cannot be set.
    let (code, out) = run(&[
        bad.to_str().unwrap(),
        "--report-dir",
        report.to_str().unwrap(),
    ]);
    assert_ne!(code, 0, "{out}");
    assert!(out.contains("no controller FMU"), "{out}");
    assert!(
        t0.elapsed() < Duration::from_secs(60),
        "refusals took {:?}: they must come before any run",
        t0.elapsed()
    );
    assert!(!report.join("bad").exists(), "a refused file ran");

    // A plant FMU's parameters by name in a step's plant_set (the plant's HTTP, mid-run): the
    // names come from `plant-emulator --print-params-md --plant-fmu` of the test's plant.
    let Ok(plant_fmu) = std::env::var("TUNABLE_PLANT_FMU") else {
        return;
    };
    let mapping = format!(
        "{}/../crates/rig-fmu-host/tests/fmus/tunable_plant.json",
        env!("CARGO_MANIFEST_DIR")
    );
    let pf = dir.join("plant_fmu.toml");
    let text = format!(
        r#"[[test]]
name = "plant_fmu_param"
duration_s = 3.0
[test.plant]
fmu = "{plant_fmu}"
fmu_mapping = "{mapping}"
[[test.step]]
at = 2.0
plant_set = {{ "fmu.gravity" = 4.0 }}
[[test.assess]]
kind = "report"
field = "stop_reason.kind"
equals = "requested"
"#
    );
    std::fs::write(&pf, &text).unwrap();
    let (code, out) = run(&[
        pf.to_str().unwrap(),
        "--report-dir",
        report.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}");
    std::fs::write(&pf, text.replace("fmu.gravity", "fmu.gravityy")).unwrap();
    let (code, out) = run(&[
        pf.to_str().unwrap(),
        "--report-dir",
        report.to_str().unwrap(),
    ]);
    assert_ne!(code, 0, "{out}");
    assert!(
        out.contains("unknown plant parameter `fmu.gravityy`") && out.contains("fmu.gravity,"),
        "{out}"
    );
}
