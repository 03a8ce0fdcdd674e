//! A controller FMU's parameters as named online parameters (`fmu.<name>`, from its
//! modelDescription.xml): the schema (names, types, units, ranges, start values,
//! writability), `--set` before initialization (read back from the FMU), a fixed parameter
//! refused once the FMU is initialized, and `apply_params` + `step` with changed tunables
//! allocating nothing on the cycle path (counted by a global allocator while armed; what the
//! FMU's own Python does inside is libc's, not counted).
//!
//! Needs TunableController3.fmu (pythonfmu3): run through `scripts/fmu/test.sh` (sets
//! TUNABLE_FMU), hence ignored in a plain `cargo test`. No LD_PRELOAD: the host loads
//! libpython itself.

use rig_params::{ParamSet, ParamType, ParamValue};
use rig_rt::alloc_count::{self, CountingAlloc};
use target_rt::app::AppParams;
use target_rt::controller::fmu::{fmu_param_vars, FmuController};
use target_rt::controller::{AxisCommand, AxisInput, Controller, ControllerConfig, CycleInput};
use target_rt::registry::Registry;

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

const G: f64 = 10.59 * 1.02;

/// The law of tunable_controller3.py for one axis.
#[allow(clippy::too_many_arguments)]
fn law(kp: f64, kd: f64, pct: f64, grav: bool, off: f64, lim: f64, a: &AxisInput) -> f64 {
    let s = pct / 100.0;
    let g = if grav { G } else { 0.0 };
    let tau = s * kp * (a.theta_ref - a.theta) + s * kd * (a.omega_ref - a.omega)
        - g * a.theta.sin()
        + off;
    tau.clamp(-lim, lim)
}

#[test]
#[ignore = "needs TunableController3.fmu (scripts/fmu/test.sh)"]
fn fmu_parameters_are_named_online_parameters() {
    assert!(
        std::env::var_os("LD_PRELOAD").is_none(),
        "run without LD_PRELOAD"
    );
    let path = std::path::PathBuf::from(
        std::env::var("TUNABLE_FMU").expect("TUNABLE_FMU: path of TunableController3.fmu"),
    );
    let (vars, skipped) = fmu_param_vars(&path).unwrap();
    assert!(skipped.is_empty(), "{skipped:?}");
    // One process-wide registry: installed before the schema is read.
    Registry::new().fmu_params(vars).install().unwrap();
    let schema = AppParams::schema();
    let fmu: Vec<_> = schema
        .iter()
        .filter(|s| s.name.starts_with("fmu."))
        .collect();
    let names: Vec<_> = fmu.iter().map(|s| s.name).collect();
    assert_eq!(
        names,
        [
            "fmu.Kp",
            "fmu.Kd",
            "fmu.gravity_ff",
            "fmu.ref_scale",
            "fmu.bias.tau_offset",
            "fmu.tau_max",
            "fmu.gain_pct",
            "fmu.use_gravity_ff"
        ]
    );
    let online: Vec<_> = fmu.iter().filter(|s| s.writable_while_running).collect();
    assert_eq!(online.len(), 7, "seven tunable parameters");
    let kp = fmu[0];
    assert_eq!(
        (kp.ty, kp.unit, kp.min, kp.max, &kp.default),
        (
            ParamType::F64,
            "N.m/rad",
            Some(0.0),
            Some(2000.0),
            &ParamValue::F64(200.0)
        )
    );
    assert!(
        kp.description.contains("Spring constant"),
        "{}",
        kp.description
    );
    let pct = fmu[6];
    assert_eq!(
        (pct.ty, pct.min, pct.max, &pct.default),
        (
            ParamType::I64,
            Some(0.0),
            Some(200.0),
            &ParamValue::I64(100)
        )
    );
    assert_eq!(
        (fmu[7].ty, &fmu[7].default),
        (ParamType::Bool, &ParamValue::Bool(true))
    );
    assert!(!fmu[5].writable_while_running, "tau_max is fixed");
    rig_params::check_schema_consistency(AppParams::default()).unwrap();
    let md = target_rt::params::markdown();
    assert!(
        md.contains("| `fmu.Kp` | f64 | N.m/rad | [0, 2000] | 200 | always |"),
        "{md}"
    );
    assert!(md.contains("| `fmu.tau_max` | f64 | N.m | [0, 150] | 100 | stopped only |"));
    let api = rig_params::openapi_schema::<AppParams>();
    assert_eq!(api["properties"]["fmu.gain_pct"]["type"], "integer");
    assert_eq!(api["properties"]["fmu.Kd"]["x-unit"], "N.m.s/rad");

    // --set before the start: the fixed limit and a tunable, set before initialization and
    // read back from the FMU.
    let mut params = AppParams::default();
    target_rt::params::apply_set(&mut params, &["fmu.tau_max=30".into(), "fmu.Kd=10".into()])
        .unwrap();
    assert!(target_rt::params::apply_set(&mut params, &["fmu.Kp=5000".into()]).is_err());
    assert!(target_rt::params::apply_set(&mut params, &["fmu.gain_pct=1.5".into()]).is_err());
    let mut c = FmuController::load(&path, None, &params).unwrap();
    params.ext.set_raw(0, -1.0); // overwritten by the read-back below
    c.fill_params(&mut params).unwrap();
    let tp = params.clone();
    assert_eq!(tp.get("fmu.Kp"), Some(ParamValue::F64(200.0)));
    assert_eq!(tp.get("fmu.Kd"), Some(ParamValue::F64(10.0)));
    assert_eq!(tp.get("fmu.tau_max"), Some(ParamValue::F64(30.0)));
    // Initialized: the fixed one refuses a new value (its own value still round-trips).
    let mut t2 = tp.clone();
    let e = t2
        .set("fmu.tau_max", &ParamValue::F64(40.0))
        .unwrap_err()
        .to_string();
    assert!(e.contains("fixed parameter of the controller FMU"), "{e}");
    t2.set("fmu.tau_max", &ParamValue::F64(30.0)).unwrap();
    t2.set("fmu.Kp", &ParamValue::F64(100.0)).unwrap();

    let cfg = ControllerConfig {
        axes: 2,
        period_s: 1e-3,
        params: &params,
    };
    c.configure(&cfg).unwrap();
    let mut changed = params.clone();
    let mut tc = params.clone();
    for (n, v) in [
        ("fmu.Kp", ParamValue::F64(100.0)),
        ("fmu.gain_pct", ParamValue::I64(50)),
        ("fmu.use_gravity_ff", ParamValue::Bool(false)),
        ("fmu.bias.tau_offset", ParamValue::F64(2.0)),
    ] {
        tc.set(n, &v).unwrap();
    }
    changed.assign(&tc);
    let mut axes = [AxisInput::default(); 2];
    let mut out = [AxisCommand::default(); 2];
    let mut got = Vec::with_capacity(3000);
    let (counts, ()) = alloc_count::count(|| {
        for k in 0..3000u64 {
            for (i, a) in axes.iter_mut().enumerate() {
                let t = k as f64 * 1e-3 + i as f64;
                *a = AxisInput {
                    fresh: true,
                    theta: 0.1 * t.sin(),
                    omega: 0.1 * t.cos(),
                    theta_ref: 0.12 * t.sin(),
                    omega_ref: 0.12 * t.cos(),
                    ..AxisInput::default()
                };
            }
            let input = CycleInput {
                cycle: k,
                t_run: k as f64 * 1e-3,
                dt: 1e-3,
                lever_m: 0.55,
                axes: &axes,
            };
            if k == 0 {
                c.start(&input);
            }
            if k == 1500 {
                c.apply_params(&changed).unwrap();
            } else {
                // Unchanged parameters: nothing is set.
                c.apply_params(if k > 1500 { &changed } else { &params })
                    .unwrap();
            }
            c.step(&input, &mut out).unwrap();
            if let Some(t) = out[0].torque() {
                got.push((axes[0], t));
            }
        }
    });
    assert_eq!(counts.allocations, 0, "{counts:?}");
    assert_eq!(got.len(), 3000);
    for (k, (a, t)) in got.iter().enumerate() {
        let want = if k < 1500 {
            law(200.0, 10.0, 100.0, true, 0.0, 30.0, a)
        } else {
            law(100.0, 10.0, 50.0, false, 2.0, 30.0, a)
        };
        assert!((t - want).abs() < 1e-9, "step {k}: {t} vs {want}");
    }
}
