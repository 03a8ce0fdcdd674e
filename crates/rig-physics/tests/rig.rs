//! Rig-level behaviour: loads, sensor statistics, determinism, input checks.

use rig_physics::load::PAPER_WEIGHTS_KG;
use rig_physics::{
    AxisConfig, AxisParams, AxisState, ForceProfile, FrictionParams, LoadConfig, PhysicsError, Rig,
    RigParams, RopeLoad, Schedule, STANDARD_GRAVITY,
};

fn one_axis(cfg: AxisConfig) -> RigParams {
    RigParams {
        axes: vec![cfg],
        substep_s: 1e-4,
        seed: 42,
    }
}

#[test]
fn rope_at_rest_gives_weight_cos_theta_and_sensor_sees_tray_gravity() {
    let theta0: f64 = 0.3;
    let m = 2.0;
    let mut cfg = AxisConfig::named("X");
    cfg.initial = AxisState {
        theta: theta0,
        omega: 0.0,
    };
    cfg.load = LoadConfig::Rope(RopeLoad {
        mass_kg: Schedule::constant(m),
        ..RopeLoad::default()
    });
    let p = cfg.axis;
    let mut rig = Rig::new(one_axis(cfg)).unwrap();
    // Current that balances gravity and rope: N Kt I = τg + τint.
    let tau = p.gravity_torque(theta0) + m * STANDARD_GRAVITY * p.lever_m() * theta0.cos();
    let i = tau / (p.ratio() * p.kt_nm_per_a);
    rig.advance(2.0, &[i]).unwrap();
    let t = rig.truth(0).unwrap();
    assert!((t.theta - theta0).abs() < 1e-4, "moved to {}", t.theta);
    let expect = m * STANDARD_GRAVITY * theta0.cos();
    assert!(
        (t.force_true_n - expect).abs() < 1e-3,
        "F_t {}",
        t.force_true_n
    );
    assert!((t.rope_tension_n - m * STANDARD_GRAVITY).abs() < 1e-3);
    assert!((t.weight_n - m * STANDARD_GRAVITY).abs() < 1e-12);
    assert!((t.tau_int - expect * p.lever_m()).abs() < 1e-3);
    // Sensor (before its dynamics): F_t − m_e g sin θ for the upright rocker.
    let fs = expect - p.tray_mass_kg * STANDARD_GRAVITY * theta0.sin();
    assert!((t.force_sensor_true_n - fs).abs() < 1e-3);
    // The reading adds the 0.3 N tare bias (noise averaged out).
    let n = 2000;
    let mut sum = 0.0;
    for _ in 0..n {
        rig.advance(1e-3, &[i]).unwrap();
        sum += rig.sample(0).unwrap().force_sensor_n;
    }
    assert!((sum / n as f64 - (fs + 0.3)).abs() < 0.02);
}

#[test]
fn falling_weight_accelerates_the_axis_with_the_exact_coupled_inertia() {
    let m = 3.0;
    let mut cfg = AxisConfig::named("X");
    cfg.axis = AxisParams {
        friction: FrictionParams::none(),
        gravity_mps2: STANDARD_GRAVITY,
        rocker_mass_kg: 0.0,
        tray_mass_kg: 0.0,
        ..AxisParams::default()
    };
    cfg.load = LoadConfig::Rope(RopeLoad {
        mass_kg: Schedule::constant(m),
        ..RopeLoad::default()
    });
    let p = cfg.axis;
    let mut rig = Rig::new(one_axis(cfg)).unwrap();
    rig.advance(1e-4, &[0.0]).unwrap();
    let t = rig.truth(0).unwrap();
    let l = p.lever_m();
    let expect = -m * STANDARD_GRAVITY * l / (p.total_inertia() + m * l * l);
    assert!(
        (t.alpha - expect).abs() < 1e-9,
        "alpha {} vs {expect}",
        t.alpha
    );
    // The weight falls, so the rope tension is below m g: T = m (g + a_tip).
    assert!((t.rope_tension_n - m * (STANDARD_GRAVITY + l * expect)).abs() < 1e-9);
}

#[test]
fn sensor_delay_bias_and_noise_in_the_rig() {
    let mut cfg = AxisConfig::named("X");
    // A 2 N step at 10 ms: 1.1 N·m, held by stiction, so the axis stays put.
    cfg.load = LoadConfig::Force(ForceProfile::Steps(
        Schedule::from_steps(0.0, &[(0.01, 2.0)], 0.0).unwrap(),
    ));
    // No tray: the sensor then sees F_t alone (no m_e L θ̈ term from the presliding wobble).
    cfg.axis.tray_mass_kg = 0.0;
    cfg.force_sensor.noise_std_n = 0.0;
    cfg.force_sensor.lsb_n = 0.0;
    cfg.force_sensor.bias_n = 0.0;
    let mut rig = Rig::new(one_axis(cfg)).unwrap();
    let mut readings = Vec::new();
    for _ in 0..400 {
        rig.advance(1e-4, &[0.0]).unwrap();
        readings.push((rig.time(), rig.sample(0).unwrap().force_sensor_n));
    }
    let first = readings.iter().find(|r| r.1 > 1e-6).unwrap().0;
    // The step enters the sensor in the substep ending at 10.1 ms; 1 ms (10 substeps) later
    // it shows.
    assert!((first - 0.0111).abs() < 1e-9, "first response at {first}");
    let tau = 1.0 / (std::f64::consts::TAU * 200.0);
    let at = |t: f64| readings.iter().find(|r| r.0 >= t - 1e-9).unwrap().1;
    let r63 = at(first + tau - 1e-4);
    assert!((r63 / 2.0 - 0.632).abs() < 0.01, "63 % point {}", r63 / 2.0);
    assert!(rig.truth(0).unwrap().theta.abs() < 1e-4);

    // Noise and bias, statistically, with a fixed seed, at 1 kHz over a held 2 N.
    rig.set_force_noise_std(0, 0.15).unwrap();
    rig.set_force_bias(0, 0.3).unwrap();
    let n = 20_000;
    let mut xs = Vec::with_capacity(n);
    for _ in 0..n {
        rig.advance(1e-3, &[0.0]).unwrap();
        xs.push(rig.sample(0).unwrap().force_sensor_n);
    }
    let mean = xs.iter().sum::<f64>() / n as f64;
    let std = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
    let true_fs = rig.truth(0).unwrap().force_sensor_true_n;
    assert!(
        (mean - (true_fs + 0.3)).abs() < 0.005,
        "bias {}",
        mean - true_fs
    );
    assert!((std - 0.15).abs() < 0.006, "std {std}");
}

fn run(seed: u64) -> Vec<(u64, u64, u64, i32)> {
    let mut params = RigParams {
        seed,
        ..RigParams::default()
    };
    params.axes[0].load = LoadConfig::Rope(RopeLoad::default());
    params.axes[0].axis.ripple_amplitude_nm = 0.15;
    params.axes[1].load = LoadConfig::Force(ForceProfile::sine_sweep_30n());
    let mut rig = Rig::new(params).unwrap();
    let mut out = Vec::new();
    for k in 0..3000 {
        let cmd = 0.3 * (k as f64 * 0.01).sin();
        rig.advance(1e-3, &[cmd, -cmd]).unwrap();
        for a in 0..2 {
            let m = rig.sample(a).unwrap();
            let t = rig.truth(a).unwrap();
            out.push((
                m.current_measured_a.to_bits(),
                m.force_sensor_n.to_bits(),
                t.theta.to_bits(),
                m.encoder_counts,
            ));
        }
    }
    out
}

#[test]
fn same_seed_is_bit_identical_and_clone_snapshots() {
    let a = run(7);
    assert_eq!(a, run(7));
    let b = run(8);
    assert_ne!(a, b);
    // Noise differs but the physics does not depend on the seed.
    assert!(a.iter().zip(&b).all(|(x, y)| x.2 == y.2 && x.3 == y.3));

    // A clone continues exactly like the original.
    let mut rig = Rig::new(RigParams::default()).unwrap();
    rig.advance(0.1, &[1.0, -1.0]).unwrap();
    let mut snap = rig.clone();
    rig.advance(0.1, &[0.5, 0.5]).unwrap();
    snap.advance(0.1, &[0.5, 0.5]).unwrap();
    assert_eq!(rig.truth(0).unwrap(), snap.truth(0).unwrap());
    assert_eq!(rig.sample(1).unwrap(), snap.sample(1).unwrap());
}

#[test]
fn advance_rounds_to_whole_substeps_and_checks_input() {
    let mut rig = Rig::new(RigParams::default()).unwrap();
    assert_eq!(rig.advance(1e-3, &[0.0, 0.0]).unwrap(), 10);
    assert_eq!(rig.advance(1.4e-4, &[0.0, 0.0]).unwrap(), 1);
    assert_eq!(rig.advance(0.4e-4, &[0.0, 0.0]).unwrap(), 0);
    assert_eq!(rig.substeps(), 11);
    assert!((rig.time() - 1.1e-3).abs() < 1e-15);
    assert_eq!(
        rig.advance(1e-3, &[0.0]),
        Err(PhysicsError::CommandCount {
            expected: 2,
            got: 1
        })
    );
    assert!(rig.advance(1e-3, &[f64::NAN, 0.0]).is_err());
    assert!(rig.advance(-1.0, &[0.0, 0.0]).is_err());
    assert!(rig.advance(f64::INFINITY, &[0.0, 0.0]).is_err());
    assert!(rig.advance(1e9, &[0.0, 0.0]).is_err());
    assert_eq!(rig.substeps(), 11);
    assert!(matches!(
        rig.truth(2),
        Err(PhysicsError::NoSuchAxis { index: 2, count: 2 })
    ));
    assert!(rig.sample(5).is_err());
    assert_eq!(rig.axis_name(1).unwrap(), "Y");
}

#[test]
fn validation_rejects_bad_rigs() {
    let p = RigParams {
        substep_s: 0.0,
        ..RigParams::default()
    };
    assert!(Rig::new(p).is_err());
    let mut p = RigParams::default();
    p.axes.clear();
    assert!(Rig::new(p).is_err());
    let mut p = RigParams::default();
    p.axes[1].axis.rotor_inertia_kgm2 = -1.0;
    assert!(Rig::new(p).is_err());
    // A 5 ms substep is too long for the stiff LuGre bristles.
    let p = RigParams {
        substep_s: 5e-3,
        ..RigParams::default()
    };
    assert!(matches!(Rig::new(p), Err(PhysicsError::Unstable { .. })));
    let mut rig = Rig::new(RigParams::with_z()).unwrap();
    assert_eq!(rig.axis_count(), 3);
    let bad = FrictionParams {
        sigma0_nm_per_rad: 1e9,
        ..FrictionParams::default()
    };
    assert!(rig.set_friction(0, bad).is_err());
    assert!(rig.set_friction(0, FrictionParams::none()).is_ok());
}

#[test]
fn encoder_and_current_measurements_follow_the_truth() {
    let mut params = one_axis(AxisConfig::named("X"));
    params.axes[0].axis.gravity_mps2 = 0.0;
    let mut rig = Rig::new(params).unwrap();
    rig.advance(0.2, &[0.5]).unwrap();
    let t = rig.truth(0).unwrap();
    let m = rig.sample(0).unwrap();
    let enc = rig.encoder(0).unwrap();
    let q = std::f64::consts::TAU / 10_000.0 / 60.0;
    let theta_meas = enc.counts_to_joint_rad(m.encoder_counts, 60.0);
    assert!(t.theta > 0.01);
    assert!(theta_meas <= t.theta && t.theta - theta_meas < q);
    assert!((m.current_measured_a - 0.5).abs() < 0.03);
    assert!((t.current_a - 0.5).abs() < 1e-9);
}

#[test]
fn paper_schedule_drives_the_rope_and_setters_apply() {
    let mut cfg = AxisConfig::named("X");
    cfg.load = LoadConfig::Rope(RopeLoad::default());
    let mut rig = Rig::new(one_axis(cfg)).unwrap();
    rig.advance(7.5, &[0.0]).unwrap();
    let w = rig.truth(0).unwrap().weight_n;
    assert!((w - PAPER_WEIGHTS_KG[1] * STANDARD_GRAVITY).abs() < 1e-9);
    rig.set_load(0, LoadConfig::None).unwrap();
    rig.advance(1e-3, &[0.0]).unwrap();
    assert_eq!(rig.truth(0).unwrap().weight_n, 0.0);
    let bad = LoadConfig::Rope(RopeLoad {
        pulley_loss: 2.0,
        ..RopeLoad::default()
    });
    assert!(rig.set_load(0, bad).is_err());
}

#[test]
fn params_round_trip_through_json_with_defaults() {
    let p = RigParams::default();
    let s = serde_json::to_string(&p).unwrap();
    let back: RigParams = serde_json::from_str(&s).unwrap();
    assert_eq!(p, back);
    // Missing fields take the nominal values.
    let partial: RigParams =
        serde_json::from_str(r#"{"axes":[{"name":"X","axis":{"kt_nm_per_a":0.3}}],"seed":3}"#)
            .unwrap();
    assert_eq!(partial.substep_s, 1e-4);
    assert_eq!(partial.axes[0].axis.kt_nm_per_a, 0.3);
    assert_eq!(partial.axes[0].axis.reducer_ratio, 30.0);
    assert_eq!(partial.axes[0].force_sensor.bias_n, 0.3);
}
