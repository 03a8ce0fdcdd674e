//! `target-rt experiment sweep`: every point is a pure function of its parameters, so the
//! merged table is the same whether the points run one by one (`--jobs 1`), two at a time
//! (`--jobs 2`) or as separate job-array tasks (`--index I`, then `sweep-merge`).

use std::path::Path;
use std::process::Command;

use rig_tests::{bin, scratch};

fn target(args: &[&str], extra: &[&Path]) -> String {
    let out = Command::new(bin("target-rt"))
        .args(args)
        .args(extra)
        .arg("--plant-bin")
        .arg(bin("plant-emulator"))
        .output()
        .expect("running target-rt");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{args:?}: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

#[test]
fn sweep_tables_equal_for_jobs_1_jobs_2_and_array_tasks() {
    let dir = scratch("sweep");
    // A fixed model (close to what friction-id finds) so that the test needs no identification.
    let model = dir.join("model.json");
    std::fs::write(
        &model,
        r#"{"fc_pos": 2.39, "b_pos": 2.62, "fc_neg": 2.28, "b_neg": 2.45, "k": 200.0, "k_cap": 200.0, "gravity_amplitude": 10.91}"#,
    )
    .unwrap();
    let common = [
        "experiment",
        "sweep",
        "--experiment",
        "force-sweep",
        "--param",
        "g=50,200",
        "--param",
        "kalman_bandwidth_hz=5,40",
        "--zip",
        "--friction-model",
    ];
    let mut tables = Vec::new();
    for jobs in ["1", "2"] {
        let out = dir.join(format!("jobs{jobs}"));
        let mut args = common.to_vec();
        let m = model.to_str().unwrap();
        args.extend([m, "--jobs", jobs, "--out"]);
        let printed = target(&args, &[&out]);
        eprintln!("{printed}");
        tables.push(std::fs::read(out.join("results.csv")).unwrap());
        assert_eq!(
            std::fs::read(out.join("results.json")).unwrap(),
            std::fs::read(dir.join("jobs1/results.json")).unwrap()
        );
    }
    // Array tasks into separate folders, merged afterwards.
    for i in ["0", "1"] {
        let mut args = common.to_vec();
        let m = model.to_str().unwrap();
        args.extend([m, "--index", i, "--out"]);
        target(&args, &[&dir.join(format!("task{i}"))]);
    }
    let merged = dir.join("merged");
    let out = Command::new(bin("target-rt"))
        .args(["experiment", "sweep-merge", "--out"])
        .arg(&merged)
        .arg(dir.join("task0"))
        .arg(dir.join("task1"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    tables.push(std::fs::read(merged.join("results.csv")).unwrap());
    assert_eq!(tables[0], tables[1], "--jobs 1 vs --jobs 2");
    assert_eq!(tables[0], tables[2], "--jobs 1 vs array tasks + merge");
    // One task alone is an incomplete sweep.
    let out = Command::new(bin("target-rt"))
        .args(["experiment", "sweep-merge", "--out"])
        .arg(dir.join("partial"))
        .arg(dir.join("task0"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    // The table holds what was swept and every source's figures; the lower Kalman bandwidth
    // is the quieter one, the lower g the quieter RTOB.
    let rows: serde_json::Value =
        serde_json::from_slice(&std::fs::read(merged.join("results.json")).unwrap()).unwrap();
    let noise = |i: usize, src: &str| {
        rows[i]["metrics"][format!("{src}.noise_n")]
            .as_f64()
            .unwrap_or_else(|| panic!("{src}.noise_n in row {i}"))
    };
    assert_eq!(rows.as_array().unwrap().len(), 2);
    assert!(noise(0, "kalman") < noise(1, "kalman"));
    assert!(noise(0, "rtob") < noise(1, "rtob"));
    assert!(noise(0, "sensor") > 0.0);
    assert!(merged.join("noise-vs-lag.svg").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
