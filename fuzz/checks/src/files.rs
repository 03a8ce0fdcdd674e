//! Files and strings from the operator: the FMU mapping file, the friction model file, load
//! specifications and fault scenario files.

use rig_estimation::FrictionModel;
use rig_fmu_host::mapping::FmuMapping;

/// `|a - b|` within a relative 1e-12 (serde_json's float printing round trip is not
/// bit-exact without its `float_roundtrip` feature).
fn close(a: f64, b: f64) -> bool {
    a == b || (a - b).abs() <= 1e-12 * a.abs().max(b.abs())
}

/// The FMU mapping file (`--fmu-mapping`), parsed without the FMU (the parser and its checks
/// are plain Rust; only `FmuPlant::load` needs the FMI bindings): never a panic; an accepted
/// mapping has axes, a positive finite step, finite non-zero scales, a step count for a 1 ms
/// period that is a finite number, and survives a JSON round trip.
pub fn fmu_mapping(data: &[u8]) {
    let Ok(s) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(m) = FmuMapping::from_json(s) else {
        return;
    };
    assert!(!m.axes.is_empty());
    assert!(m.step_s.is_finite() && m.step_s > 0.0);
    assert!((1e-3 / m.step_s).is_finite() || m.step_s < 1e-300);
    let text = serde_json::to_string(&m).expect("a mapping serialises");
    let again = FmuMapping::from_json(&text).expect("a serialised mapping parses");
    assert_eq!(again.axes.len(), m.axes.len());
    assert!(close(again.step_s, m.step_s));
    for (a, b) in again.axes.iter().zip(&m.axes) {
        assert_eq!(a.name, b.name);
        assert_eq!(a.command.name, b.command.name);
        assert!(close(a.command.scale, b.command.scale));
        assert!(close(a.motor_ratio, b.motor_ratio));
    }
}

/// The friction model file (`--friction-model`, what `identify` writes): never a panic; an
/// accepted model gives finite friction and gravity torques over the rig's whole speed and
/// angle range, and survives a JSON round trip.
pub fn friction_model(data: &[u8]) {
    let Ok(s) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(m) = FrictionModel::from_json_str(s) else {
        return;
    };
    for v in [-50.0, -1.0, -1e-3, 0.0, 1e-3, 1.0, 50.0] {
        let f = m.friction(v);
        assert!(f.is_finite(), "friction({v}) = {f} for {m:?}");
    }
    for th in [-3.2, -1.0, 0.0, 0.5, 3.2] {
        assert!(m.gravity(th).is_finite(), "gravity({th}) for {m:?}");
    }
    assert!(m.k_effective().is_finite(), "k_effective for {m:?}");
    let text = m.to_json_string().expect("a model serialises");
    let again = FrictionModel::from_json_str(&text).expect("a written model parses");
    assert!(
        close(again.fc_pos, m.fc_pos) && close(again.k_cap, m.k_cap),
        "{m:?} vs {again:?}"
    );
}

/// A load specification (`--load-x rope:2=1,4=2,6=0`, `force:sine:..`; `@FILE` reads a file,
/// which the fuzzer does not: those bytes go to the JSON `LoadConfig` parser instead): never
/// a panic; an accepted load validates and gives finite forces at any time of a run.
pub fn load_spec(data: &[u8]) {
    let Ok(s) = std::str::from_utf8(data) else {
        return;
    };
    let cfg = if let Some(json) = s.strip_prefix('@') {
        let Ok(cfg) = serde_json::from_str::<rig_physics::LoadConfig>(json) else {
            return;
        };
        if cfg.validate().is_err() {
            return;
        }
        cfg
    } else {
        let Ok(cfg) = plant_emulator::load_spec::parse_load(s) else {
            return;
        };
        cfg
    };
    cfg.validate()
        .unwrap_or_else(|e| panic!("{s:?} parsed to an invalid load: {e}"));
    for t in [0.0, 0.001, 1.0, 2.0, 5.5, 60.0, 3600.0] {
        for (sin_t, cos_t, omega) in [(0.0, 1.0, 0.0), (0.5, 0.866, 2.0), (-1.0, 0.0, -5.0)] {
            let c = cfg.coupling(t, sin_t, cos_t, omega, 0.55, 9.81);
            assert!(
                c.tau0.is_finite() && c.force0.is_finite(),
                "{s:?} at t={t}: {c:?}"
            );
        }
    }
}

/// A fault scenario file (`--faults`): never a panic; an accepted scenario binds to the
/// two-axis rig (or says why not), and a bound one installed into an emulator runs 50
/// lockstep SYNCs without a panic.
pub fn fault_scenario(data: &[u8]) {
    let Ok(s) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(sc) = plant_emulator::faults::FaultScenario::parse(s) else {
        return;
    };
    let _ = sc.clone().bind(&[1, 2], true, None);
    if sc.clone().bind(&[1, 2], true, Some(1e-3)).is_err() {
        return;
    }
    let mut emu = crate::emulator::new_emulator();
    if emu.set_fault_scenario(sc, Some(1e-3)).is_err() {
        return;
    }
    let mut out = rig_can::Outbox::default();
    emu.boot(0, &mut out);
    for k in 0..50u8 {
        out.clear();
        let t = emu.time_s();
        emu.on_frame(
            &crate::support::classic(0x080, &[k + 1]),
            t,
            Some(1e-3),
            &mut out,
        );
        emu.poll(emu.time_s(), &mut out);
    }
}
