//! The paper's X-axis weight experiment end to end through both processes (lockstep):
//! friction identification first, then the weights; checks the estimator against the truth.

use std::process::Command;

use rig_tests::{bin, scratch};

/// `target-rt experiment ARGS --out DIR --plant-bin plant-emulator`, which must succeed; its
/// stdout.
fn run_experiment(args: &[&str], dir: &std::path::Path) -> String {
    let out = Command::new(bin("target-rt"))
        .arg("experiment")
        .args(args)
        .arg("--out")
        .arg(dir)
        .arg("--plant-bin")
        .arg(bin("plant-emulator"))
        .output()
        .expect("running the experiment");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

fn json(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
    )
    .unwrap()
}

fn num(v: &serde_json::Value, src: &str, key: &str) -> f64 {
    v[src][key]
        .as_f64()
        .unwrap_or_else(|| panic!("{src}.{key} missing in {v}"))
}

#[test]
fn x_weights_friction_compensation_tracks_the_true_force() {
    let dir = scratch("x-weights");
    let stdout = run_experiment(&["x-weights"], &dir);
    for f in [
        "metrics.json",
        "metrics-moving.json",
        "x-weights.csv",
        "x-weights.svg",
        "friction-id/friction-model.json",
        "friction-id/friction-x.svg",
    ] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    // The identified model is physically sensible (plant: Fc 2.0/1.8, Fs 2.6, B 3.0, G 10.59;
    // intercepts absorb the Stribeck region, so Fc comes out above the true Coulomb level).
    let model = json(&dir.join("friction-id/friction-model.json"));
    let g = model["gravity_amplitude"].as_f64().unwrap();
    assert!((g - 10.59).abs() / 10.59 < 0.05, "G {g}");
    for key in ["fc_pos", "fc_neg"] {
        let v = model[key].as_f64().unwrap();
        assert!((1.8..=2.8).contains(&v), "{key} {v}");
    }
    for key in ["b_pos", "b_neg"] {
        let v = model[key].as_f64().unwrap();
        assert!((1.5..=3.5).contains(&v), "{key} {v}");
    }

    let all = json(&dir.join("metrics.json"));
    for src in ["dob", "dob_friction", "momentum", "kalman", "sensor"] {
        for key in [
            "rmse_n",
            "rmse_plateau_n",
            "max_plateau_error_n",
            "lag_ms",
            "noise_std_n",
            "plateau_rel_error_true",
            "plateau_rel_error_weight",
        ] {
            assert!(all[src][key].is_number(), "{src}.{key} in {all}");
        }
    }
    let moving = json(&dir.join("metrics-moving.json"));
    let est = num(&moving, "dob_friction", "rmse_plateau_n");
    let raw = num(&moving, "dob", "rmse_plateau_n");
    // Bound: the error budget while moving is Ktn's +3 % (about 0.5 N at 30 N), encoder
    // quantisation noise through the observer (about 0.7 N rms at 10 000 CPR, g = 100) and the
    // linear-plus-sigmoid model's miss in the Stribeck region (about 0.5 N): about 1 N
    // root-sum-square. 1.5 N leaves margin for seeds and load, and fails if friction
    // compensation or the gravity term is broken (raw DOB: about 4.5 N).
    assert!(
        est < 1.5,
        "friction-compensated plateau RMSE {est} N\n{stdout}"
    );
    assert!(
        est < 0.5 * raw,
        "compensation must beat the raw DOB clearly: {est} vs {raw}\n{stdout}"
    );
    // First-order lag 1/g = 10 ms at g = 100 rad/s.
    let lag = num(&moving, "dob_friction", "lag_ms");
    assert!((5.0..=15.0).contains(&lag), "lag {lag} ms");
    // Over all plateaus compensation still helps (the static hold limits it).
    assert!(num(&all, "dob_friction", "rmse_plateau_n") < num(&all, "dob", "rmse_plateau_n"));
}

/// `--controller admittance` on the X-axis weight scenario: the force estimate drives the
/// virtual mass-damper-spring, so on every weight plateau the arm yields by `-L F / K` (the
/// configured stiffness), up to the estimate's error.
#[test]
fn x_weights_admittance_yields_to_the_weights_as_configured() {
    let dir = scratch("x-weights-admittance");
    let stdout = run_experiment(&["x-weights", "--controller", "admittance"], &dir);
    assert!(dir.join("x-admittance.svg").is_file());
    let a = json(&dir.join("admittance.json"));
    let k = a["params"]["stiffness"].as_f64().unwrap();
    assert_eq!(k, 120.0, "{a}");
    let plateaus = a["plateaus"].as_array().unwrap();
    assert_eq!(plateaus.len(), 10, "{a}");
    let mut loaded = 0;
    for p in plateaus {
        let f = p["force_true_n"].as_f64().unwrap();
        let got = p["deflection_rad"].as_f64().unwrap();
        let want = p["expected_rad"].as_f64().unwrap();
        if f.abs() > 5.0 {
            // The arm yields away from the pull, by the configured amount within 15 % (the
            // RTOB's plateau error is about 1.3 N of up to 30 N) plus 5 mrad.
            assert!(got * f < 0.0, "plateau {p}: yields the wrong way\n{stdout}");
            assert!(
                (got - want).abs() <= 0.15 * want.abs() + 0.005,
                "plateau {p}: yield {got} rad, configured {want} rad\n{stdout}"
            );
            loaded += 1;
        } else {
            // No weight: back at the reference (the estimate's offset over K).
            assert!(got.abs() < 0.015, "plateau {p}: {got} rad without a weight");
        }
    }
    assert!(loaded >= 6, "{a}");
}
