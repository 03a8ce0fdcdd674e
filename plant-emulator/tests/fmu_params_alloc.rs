//! A plant FMU's parameters as the plant's online parameters `fmu.<name>`: the schema from
//! its modelDescription.xml, a batch validated by it, and the cycle path (the snapshot's
//! `apply_params` into the hosted FMU, the SYNC's physics) allocating nothing while the
//! tunables change, counted by a global allocator while armed (what the FMU's own Python
//! does inside is its allocator's, not Rust's). Each FMU step is the FMU's law with the
//! parameters handed in before it.
//!
//! Needs TunablePlant.fmu (pythonfmu): run through `scripts/fmu/test.sh` (sets
//! TUNABLE_PLANT_FMU), hence ignored in a plain `cargo test`. No LD_PRELOAD.
#![cfg(feature = "fmu")]

use plant_emulator::emulator::Emulator;
use plant_emulator::fmu_params;
use plant_emulator::params::PlantParams;
use rig_can::{CanFrame, Outbox};
use rig_params::{ParamSet, ParamType, ParamValue};
use rig_physics::Plant;
use rig_rt::alloc_count::{self, CountingAlloc};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

/// tunable_plant.py's law for one step.
fn alpha(p: &PlantParams, theta: f64, omega: f64, i: f64) -> f64 {
    let f = |n: &str| p.get(n).and_then(|v| v.as_f64()).unwrap();
    let on = p.get("fmu.gravity_on") == Some(ParamValue::Bool(true));
    let b = f("fmu.damping") * f("fmu.friction_pct") / 100.0;
    let g = if on {
        f("fmu.mass_length") * f("fmu.gravity")
    } else {
        0.0
    };
    (19.2 * i + f("fmu.tau_offset") - b * omega - g * theta.sin()) / f("fmu.inertia")
}

fn batch(p: &PlantParams, v: serde_json::Value) -> PlantParams {
    let serde_json::Value::Object(m) = v else {
        panic!("not an object")
    };
    rig_params::apply_batch(p, &m, true).expect("a valid running edit")
}

#[test]
#[ignore = "needs TunablePlant.fmu (scripts/fmu/test.sh)"]
fn plant_fmu_parameters_are_online_and_allocation_free() {
    assert!(
        std::env::var_os("LD_PRELOAD").is_none(),
        "run without LD_PRELOAD"
    );
    let path = std::path::PathBuf::from(
        std::env::var("TUNABLE_PLANT_FMU").expect("TUNABLE_PLANT_FMU: path of TunablePlant.fmu"),
    );
    let mapping_path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../crates/rig-fmu-host/tests/fmus/tunable_plant.json");
    let found = rig_fmu_host::read_parameters(&path).unwrap();
    assert!(found.skipped.is_empty(), "{:?}", found.skipped);
    fmu_params::install(
        &fmu_params::from_fmu(&found.params),
        &rig_fmu_host::online_names(&found.params),
    )
    .unwrap();

    // The schema: the built-in entries, then the FMU's by name.
    let schema = PlantParams::schema();
    let fmu: Vec<_> = schema
        .iter()
        .filter(|s| s.name.starts_with("fmu."))
        .collect();
    let names: Vec<_> = fmu.iter().map(|s| s.name).collect();
    assert_eq!(
        names,
        [
            "fmu.inertia",
            "fmu.damping",
            "fmu.gravity",
            "fmu.mass_length",
            "fmu.tau_offset",
            "fmu.theta0",
            "fmu.friction_pct",
            "fmu.gravity_on"
        ]
    );
    assert_eq!(fmu.iter().filter(|s| s.writable_while_running).count(), 7);
    let g = fmu[2];
    assert_eq!(
        (g.ty, g.unit, g.min, g.max, &g.default),
        (
            ParamType::F64,
            "m/s2",
            Some(0.0),
            Some(20.0),
            &ParamValue::F64(9.80665)
        )
    );
    assert_eq!(fmu[6].ty, ParamType::I64);
    assert_eq!((fmu[6].min, fmu[6].max), (Some(0.0), Some(200.0)));
    assert_eq!(fmu[7].ty, ParamType::Bool);
    rig_params::check_schema_consistency(PlantParams::default()).unwrap();
    let md = plant_emulator::params::markdown();
    assert!(
        md.contains("| `fmu.damping` | f64 | N.m.s/rad | [0, 50] | 3 | always |"),
        "{md}"
    );
    // The fixed one only while stopped; a value outside the FMU's range never.
    let p0 = PlantParams::default();
    let mut m = serde_json::Map::new();
    m.insert("fmu.theta0".into(), 0.1.into());
    assert!(rig_params::apply_batch(&p0, &m, true).is_err());
    let p0 = rig_params::apply_batch(&p0, &m, false).unwrap();
    m.clear();
    m.insert("fmu.gravity".into(), 25.0.into());
    assert!(rig_params::apply_batch(&p0, &m, false).is_err());

    // The plant itself: theta0 set before initialization; snapshots changed mid-way.
    let mapping = rig_fmu_host::FmuMapping::from_file(&mapping_path).unwrap();
    let mut plant =
        rig_fmu_host::FmuPlant::load_with(&path, &mapping, p0.ext.fmu.as_slice()).unwrap();
    assert_eq!(plant.truth(0).unwrap().theta, 0.1);
    let p1 = batch(
        &p0,
        serde_json::json!({"fmu.gravity": 3.0, "fmu.damping": 9.0, "fmu.tau_offset": -1.5}),
    );
    let p2 = batch(
        &p1,
        serde_json::json!({"fmu.gravity_on": false, "fmu.friction_pct": 40, "fmu.inertia": 2.5}),
    );
    let snaps = [&p0, &p1, &p2];
    let mut rows = vec![(0.0, 0.0, 0.0, 0.0, 0usize); 3000];
    let (n, ()) = alloc_count::count(|| {
        for (k, row) in rows.iter_mut().enumerate() {
            let which = (k / 1000).min(2);
            let before = plant.truth(0).unwrap();
            let i = 2.0 * (k as f64 * 0.01).sin();
            plant
                .set_model_params(snaps[which].ext.fmu.as_slice())
                .unwrap();
            plant.advance(1e-3, &[i, -i]).unwrap();
            *row = (
                before.theta,
                before.omega,
                i,
                plant.truth(0).unwrap().alpha,
                which,
            );
        }
    });
    assert_eq!(
        n.allocations, 0,
        "{n:?} on the plant's parameter and step path"
    );
    for (k, (theta, omega, i, a, which)) in rows.iter().enumerate() {
        let want = alpha(snaps[*which], *theta, *omega, *i);
        assert!(
            (a - want).abs() <= 1e-9 * want.abs().max(1.0),
            "step {k}: alpha {a} vs {want} (parameter set {which})"
        );
        if k == 1000 || k == 2000 {
            let old = alpha(snaps[which - 1], *theta, *omega, *i);
            assert!((a - old).abs() > 1e-3, "step {k}: the change is invisible");
        }
    }
    // A fixed parameter changed after initialization is refused (and allocation-free).
    let mut p3 = (*snaps[2]).clone();
    p3.ext.fmu.set_raw(5, 0.3);
    let (n, r) = alloc_count::count(|| plant.set_param_values(p3.ext.fmu.as_slice()).is_err());
    assert!(r, "a fixed parameter changed after initialization");
    assert_eq!(n.allocations, 0, "{n:?}");

    // Through the emulator: the snapshot's apply and the SYNC's physics, no allocation.
    let plant = rig_fmu_host::FmuPlant::load_with(&path, &mapping, p0.ext.fmu.as_slice()).unwrap();
    let mut emu = Emulator::new(Box::new(plant), &[], true).unwrap();
    let mut out = Outbox::default();
    emu.boot(0, &mut out);
    let mut owned = [p0.clone(), p1.clone(), p2.clone()];
    let sync = |k: u8| CanFrame::new(0x080, &[k]).unwrap();
    let (n, ok) = alloc_count::count(|| {
        let mut ok = true;
        for k in 0..3000usize {
            if k % 1000 == 0 {
                ok &= emu.apply_params(&mut owned[k / 1000]).is_ok();
            }
            out.clear();
            let t = emu.time_s();
            emu.on_frame(&sync((k % 240 + 1) as u8), t, Some(1e-3), &mut out);
        }
        ok
    });
    assert!(ok, "apply_params on the FMU plant failed");
    assert_eq!(n.allocations, 0, "{n:?} on the emulator's cycle path");
    assert!((emu.time_s() - 3.0).abs() < 1e-9, "{}", emu.time_s());
}
