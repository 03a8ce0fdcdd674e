//! FmuPlant against reference results. The tests marked `#[ignore]` need built FMUs: run them
//! with `scripts/fmu/test.sh`, which builds `target/fmu/rig_plant.fmu` (ours, FMI 3.0),
//! `target/fmu/Inertia.fmu` (pythonfmu, FMI 2.0) and `target/fmu/Inertia3.fmu` (pythonfmu3,
//! FMI 3.0) and passes `--include-ignored`. `RIG_PLANT_FMU` / `INERTIA_FMU` / `INERTIA3_FMU`
//! override the paths. Nothing here preloads libpython: the host does that itself.

use std::path::PathBuf;

use rig_fmu_host::{FmuHostError, FmuMapping, FmuPlant};
use rig_physics::{AxisTruth, LoadConfig, PhysicsError, Plant, Rig, RigParams, RopeLoad, Schedule};

fn fmu_path(var: &str, file: &str) -> PathBuf {
    std::env::var_os(var).map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../target/fmu")
            .join(file)
    })
}

fn rig_plant_fmu() -> PathBuf {
    let p = fmu_path("RIG_PLANT_FMU", "rig_plant.fmu");
    assert!(
        p.is_file(),
        "{} missing: run scripts/fmu/build.sh",
        p.display()
    );
    p
}

/// pythonfmu runs the model in the embedded interpreter, which is not made for instances on
/// several threads at once (the test harness' threads crash it): every test that uses the
/// inertia FMU holds this lock for its whole run (take it first, so it is released last).
fn python_lock() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

fn inertia_fmu() -> PathBuf {
    let p = fmu_path("INERTIA_FMU", "Inertia.fmu");
    assert!(
        p.is_file(),
        "{} missing: run scripts/fmu/build_test_fmus.sh",
        p.display()
    );
    // No libpython preloaded here: FmuPlant::load finds and loads it (src/runtime.rs).
    p
}

fn inertia3_fmu() -> PathBuf {
    let p = fmu_path("INERTIA3_FMU", "Inertia3.fmu");
    assert!(
        p.is_file(),
        "{} missing: run scripts/fmu/build_test_fmus.sh",
        p.display()
    );
    p
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

#[test]
#[ignore = "needs target/fmu/rig_plant.fmu (scripts/fmu/test.sh)"]
fn own_fmu_matches_native_rig() {
    let mut mapping = FmuMapping::rig_plant();
    mapping.parameters.insert("Y.load_mass".into(), 1.5);
    let mut fmu = FmuPlant::load(rig_plant_fmu(), &mapping).unwrap();
    assert_eq!(fmu.fmi_version(), "3.0");
    let mut native = Rig::new(RigParams::default()).unwrap();
    native
        .set_load(
            1,
            LoadConfig::Rope(RopeLoad {
                mass_kg: Schedule::constant(1.5),
                pulley_loss: 0.0,
                pulley_eps_mps: 1e-3,
            }),
        )
        .unwrap();
    assert_eq!(fmu.axis_count(), 2);
    let mut force_err_max: f64 = 0.0;
    for k in 0..600 {
        // A current step half-way, so that the comparison sees transients.
        let cmd = if k < 300 { [0.4, 0.1] } else { [-0.2, 0.3] };
        assert_eq!(fmu.advance(1e-3, &cmd).unwrap(), 1);
        assert_eq!(native.advance(1e-3, &cmd).unwrap(), 10);
        assert!(close(fmu.time(), native.time(), 1e-12));
        for a in 0..2 {
            let (f, n) = (fmu.truth(a).unwrap(), native.truth(a).unwrap());
            for (x, y, what) in [
                (f.theta, n.theta, "theta"),
                (f.omega, n.omega, "omega"),
                (f.alpha, n.alpha, "alpha"),
                (f.current_a, n.current_a, "current"),
                (f.force_true_n, n.force_true_n, "force"),
                (f.force_sensor_true_n, n.force_sensor_true_n, "force_sensor"),
            ] {
                assert!(
                    close(x, y, 1e-9),
                    "step {k} axis {a} {what}: fmu {x} native {y}"
                );
            }
            let (mf, mn) = (fmu.sample(a).unwrap(), native.sample(a).unwrap());
            assert_eq!(mf.encoder_counts, mn.encoder_counts, "step {k} axis {a}");
            // Same seed, same noise streams, same current: the same reading.
            assert_eq!(
                mf.current_measured_a, mn.current_measured_a,
                "step {k} axis {a}"
            );
            // The host's force sensor runs at 1 ms, the native one at the 100 µs substep.
            if k > 50 {
                force_err_max = force_err_max.max((mf.force_sensor_n - mn.force_sensor_n).abs());
            }
        }
    }
    assert!(
        force_err_max < 1.5,
        "force readings differ by {force_err_max} N"
    );
    // The run moved, and the rope pulled.
    assert!(fmu.truth(0).unwrap().theta.abs() > 1e-3);
    assert!(fmu.truth(1).unwrap().force_true_n.abs() > 5.0);
}

fn assert_same_truth(k: usize, a: usize, f: &AxisTruth, n: &AxisTruth) {
    for (x, y, what) in [
        (f.theta, n.theta, "theta"),
        (f.omega, n.omega, "omega"),
        (f.alpha, n.alpha, "alpha"),
        (f.current_a, n.current_a, "current"),
        (f.force_true_n, n.force_true_n, "force"),
        (f.force_sensor_true_n, n.force_sensor_true_n, "force_sensor"),
        (f.tau_brake, n.tau_brake, "tau_brake"),
    ] {
        assert!(
            close(x, y, 1e-9),
            "step {k} axis {a} {what}: fmu {x} native {y}"
        );
    }
    assert_eq!(f.brake_engaged, n.brake_engaged, "step {k} axis {a}");
}

#[test]
#[ignore = "needs target/fmu/rig_plant.fmu (scripts/fmu/test.sh)"]
fn own_fmu_brake_matches_native_rig() {
    // X: a rope weight and a small current, braked 150..400 ms (while moving: slips or stops,
    // then holds). Y: a current, braked 100..250 ms and again from 450 ms, as a drive that is
    // disabled, enabled and disabled again.
    let mut mapping = FmuMapping::rig_plant();
    mapping.parameters.insert("X.load_mass".into(), 2.0);
    let mut fmu = FmuPlant::load(rig_plant_fmu(), &mapping).unwrap();
    assert!(fmu.has_brake(0) && fmu.has_brake(1));
    assert!(fmu.axes_without_brake().is_empty());
    let mut native = Rig::new(RigParams::default()).unwrap();
    native
        .set_load(
            0,
            LoadConfig::Rope(RopeLoad {
                mass_kg: Schedule::constant(2.0),
                pulley_loss: 0.0,
                pulley_eps_mps: 1e-3,
            }),
        )
        .unwrap();
    let braked = |a: usize, k: usize| match a {
        0 => (150..400).contains(&k),
        _ => (100..250).contains(&k) || k >= 450,
    };
    let (mut locked_steps, mut slipping_steps) = (0, 0);
    for k in 0..600 {
        for a in 0..2 {
            fmu.set_brake(a, braked(a, k)).unwrap();
            native.set_brake(a, braked(a, k)).unwrap();
        }
        let cmd = if k < 300 { [0.2, -0.3] } else { [0.25, 0.35] };
        assert_eq!(fmu.advance(1e-3, &cmd).unwrap(), 1);
        assert_eq!(native.advance(1e-3, &cmd).unwrap(), 10);
        for a in 0..2 {
            let (f, n) = (fmu.truth(a).unwrap(), native.truth(a).unwrap());
            assert_same_truth(k, a, &f, &n);
            assert_eq!(f.brake_engaged, braked(a, k), "step {k} axis {a}");
            if f.brake_engaged && f.omega == 0.0 {
                locked_steps += 1;
            } else if f.brake_engaged {
                slipping_steps += 1;
            } else {
                assert_eq!(f.tau_brake, 0.0);
            }
            let (mf, mn) = (fmu.sample(a).unwrap(), native.sample(a).unwrap());
            assert_eq!(mf.encoder_counts, mn.encoder_counts, "step {k} axis {a}");
        }
    }
    // The brakes held (and the comparison saw them doing it), and the axes moved when free.
    assert!(
        locked_steps > 300,
        "locked {locked_steps} slipping {slipping_steps}"
    );
    assert!(fmu.truth(1).unwrap().tau_brake.abs() > 1.0);
}

#[test]
#[ignore = "needs target/fmu/rig_plant.fmu (scripts/fmu/test.sh)"]
fn without_a_brake_input_set_brake_is_unsupported() {
    // Our FMU with the brake left out of the mapping, as a user's FMU without one.
    let mut m = FmuMapping::rig_plant();
    m.axes[1].brake = None;
    m.axes[1].brake_engaged = None;
    let mut p = FmuPlant::load(rig_plant_fmu(), &m).unwrap();
    assert!(p.has_brake(0) && !p.has_brake(1));
    assert_eq!(p.axes_without_brake(), ["Y"]);
    assert!(p.set_brake(0, true).is_ok());
    assert!(matches!(
        p.set_brake(1, true),
        Err(PhysicsError::Unsupported("brake"))
    ));
    assert!(matches!(
        p.set_brake(2, true),
        Err(PhysicsError::NoSuchAxis { index: 2, count: 2 })
    ));
    // Unmapped brake_engaged: the command of the last step.
    assert!(!p.truth(0).unwrap().brake_engaged);
    p.advance(1e-3, &[0.0, 0.0]).unwrap();
    assert!(p.truth(0).unwrap().brake_engaged);
    assert!(!p.truth(1).unwrap().brake_engaged);
    // A mapped brake variable the FMU does not have is a load error.
    let mut m = FmuMapping::rig_plant();
    m.axes[0].brake.as_mut().unwrap().name = "X.handbrake".into();
    assert!(matches!(
        FmuPlant::load(rig_plant_fmu(), &m),
        Err(FmuHostError::UnknownVariable(n)) if n == "X.handbrake"
    ));
}

#[test]
#[ignore = "needs target/fmu/rig_plant.fmu (scripts/fmu/test.sh)"]
fn real_brake_engaged_output_is_thresholded() {
    // A Real output as brake_engaged (our tau_brake, through a scale): engaged iff
    // value × scale > 0.5. (The Real brake input: `fmi2_boolean_and_real_brake_inputs`.)
    let mut m = FmuMapping::rig_plant();
    m.axes[0].brake_engaged = Some(rig_fmu_host::VarMap {
        name: "X.tau_brake".into(),
        scale: 1e6,
    });
    let mut p = FmuPlant::load(rig_plant_fmu(), &m).unwrap();
    p.set_brake(0, true).unwrap();
    for _ in 0..50 {
        p.advance(1e-3, &[0.3, 0.0]).unwrap();
    }
    let t = p.truth(0).unwrap();
    assert!(t.tau_brake > 0.0);
    assert!(t.brake_engaged);
}

#[test]
#[ignore = "needs target/fmu/Inertia.fmu (scripts/fmu/test.sh)"]
fn fmu_without_brake_reports_unsupported() {
    let _python = python_lock();
    let mapping = FmuMapping::from_json(
        r#"{"axes": [{"name": "J", "command": {"name": "tau"}, "theta": {"name": "phi_deg"}}]}"#,
    )
    .unwrap();
    let mut p = FmuPlant::load(inertia_fmu(), &mapping).unwrap();
    assert!(!p.has_brake(0));
    assert!(matches!(
        p.set_brake(0, true),
        Err(PhysicsError::Unsupported("brake"))
    ));
    p.advance(1e-2, &[1.0]).unwrap();
    let t = p.truth(0).unwrap();
    assert!(!t.brake_engaged && t.tau_brake == 0.0);
}

#[test]
#[ignore = "needs target/fmu/rig_plant.fmu (scripts/fmu/test.sh)"]
fn unknown_variable_and_bad_parameter_are_load_errors() {
    let mut m = FmuMapping::rig_plant();
    m.axes[0].theta.name = "X.nope".into();
    assert!(matches!(
        FmuPlant::load(rig_plant_fmu(), &m),
        Err(FmuHostError::UnknownVariable(n)) if n == "X.nope"
    ));
    let mut m = FmuMapping::rig_plant();
    m.parameters.insert("X.kt".into(), -1.0); // below the FMU's min: refused by fmi3SetFloat64
    assert!(matches!(
        FmuPlant::load(rig_plant_fmu(), &m),
        Err(FmuHostError::Fmi { .. })
    ));
}

/// The inertia FMU (`J ω̇ = τ − bω`, angle in degrees) as the plant against its analytic
/// solution: pythonfmu's FMI 2.0 build (`inertia.py`) and pythonfmu3's FMI 3.0 one
/// (`inertia3.py`), both from exporters this project did not write.
fn inertia_matches_analytic_solution(fmu: PathBuf, version: &str) {
    let (j, b, torque_per_amp, i_cmd) = (0.5, 2.0, 2.0, 1.5);
    let mapping = FmuMapping::from_json(&format!(
        r#"{{
            "axes": [{{
                "name": "J",
                "command": {{"name": "tau", "scale": {torque_per_amp}}},
                "theta": {{"name": "phi_deg", "scale": {deg}}},
                "omega": {{"name": "omega"}}
            }}],
            "parameters": {{"J": {j}, "b": {b}}},
            "step_s": 0.001,
            "seed": 7
        }}"#,
        deg = std::f64::consts::PI / 180.0
    ))
    .unwrap();
    let mut p = FmuPlant::load(fmu, &mapping).unwrap();
    assert_eq!(p.fmi_version(), version);
    let tau = torque_per_amp * i_cmd;
    let mut max_err: f64 = 0.0;
    for _ in 0..10 {
        assert_eq!(p.advance(0.1, &[i_cmd]).unwrap(), 100);
        let t = p.time();
        let e = (-b * t / j).exp();
        let omega = tau / b * (1.0 - e);
        let phi = tau / b * (t - j / b * (1.0 - e));
        let tr = p.truth(0).unwrap();
        max_err = max_err
            .max((tr.theta - phi).abs())
            .max((tr.omega - omega).abs());
        // α is not mapped: finite difference of ω over one step ≈ dω/dt.
        let alpha = tau / j * e;
        assert!(
            (tr.alpha - alpha).abs() < 1e-2 * (1.0 + alpha.abs()),
            "alpha {} vs {alpha}",
            tr.alpha
        );
        // No current output mapped: the command is the current (ideal current loop).
        assert_eq!(tr.current_a, i_cmd);
        let m = p.sample(0).unwrap();
        let expect = (60.0 * phi / std::f64::consts::TAU * 10_000.0).floor();
        assert!((f64::from(m.encoder_counts) - expect).abs() <= 1.0);
    }
    assert!(max_err < 1e-9, "max error {max_err}");
    assert!((p.time() - 1.0).abs() < 1e-12);
}

#[test]
#[ignore = "needs target/fmu/Inertia.fmu (scripts/fmu/test.sh)"]
fn pythonfmu_inertia_matches_analytic_solution() {
    let _python = python_lock();
    inertia_matches_analytic_solution(inertia_fmu(), "2.0");
}

#[test]
#[ignore = "needs target/fmu/Inertia3.fmu (scripts/fmu/test.sh)"]
fn pythonfmu3_inertia_matches_analytic_solution() {
    let _python = python_lock();
    inertia_matches_analytic_solution(inertia3_fmu(), "3.0");
}

#[test]
fn missing_and_malformed_files_are_errors() {
    let m = FmuMapping::rig_plant();
    assert!(matches!(
        FmuPlant::load("/nonexistent/x.fmu", &m),
        Err(FmuHostError::Io { .. })
    ));
    let dir = std::env::temp_dir().join(format!("rig-fmu-host-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.fmu");
    std::fs::write(&bad, b"not a zip").unwrap();
    assert!(matches!(
        FmuPlant::load(&bad, &m),
        Err(FmuHostError::Import(_))
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The clamp of the FMI 2.0 inertia as the brake: Boolean input and output (`clamp`,
/// `clamped`), or the Real input `clamp_cmd` (1.0 / 0.0, threshold 0.5) with the command as
/// the reported state.
#[test]
#[ignore = "needs target/fmu/Inertia.fmu (scripts/fmu/test.sh)"]
fn fmi2_boolean_and_real_brake_inputs() {
    let _python = python_lock();
    for (brake, engaged) in [("clamp", Some("clamped")), ("clamp_cmd", None)] {
        let engaged_json = engaged
            .map(|e| format!(r#", "brake_engaged": {{"name": "{e}"}}"#))
            .unwrap_or_default();
        let mapping = FmuMapping::from_json(&format!(
            r#"{{"axes": [{{"name": "J", "command": {{"name": "tau"}},
                           "theta": {{"name": "phi_deg", "scale": {deg}}},
                           "omega": {{"name": "omega"}},
                           "brake": {{"name": "{brake}"}},
                           "tau_brake": {{"name": "clamp_torque"}}{engaged_json}}}]}}"#,
            deg = std::f64::consts::PI / 180.0
        ))
        .unwrap();
        let mut p = FmuPlant::load(inertia_fmu(), &mapping).unwrap();
        assert!(p.has_brake(0), "{brake}");
        p.advance(0.2, &[1.0]).unwrap();
        let moving = p.truth(0).unwrap();
        assert!(moving.omega > 0.1 && !moving.brake_engaged && moving.tau_brake == 0.0);
        p.set_brake(0, true).unwrap();
        p.advance(0.2, &[1.0]).unwrap();
        let held = p.truth(0).unwrap();
        assert!(held.brake_engaged, "{brake}");
        assert_eq!(held.omega, 0.0);
        assert_eq!(held.tau_brake, 1.0);
        assert!(
            (held.theta - moving.theta).abs() < 1e-6 * (1.0 + moving.theta.abs()),
            "{brake}: clamped axis moved from {} to {}",
            moving.theta,
            held.theta
        );
        p.set_brake(0, false).unwrap();
        p.advance(0.1, &[1.0]).unwrap();
        let free = p.truth(0).unwrap();
        assert!(!free.brake_engaged && free.omega > 0.05 && free.theta > held.theta);
    }
}
