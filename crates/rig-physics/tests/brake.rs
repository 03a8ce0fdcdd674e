//! The motor holding brake: holding, slipping, stopping, energy, release and determinism.

use rig_physics::{
    AxisConfig, AxisParams, AxisState, AxisTruth, ForceProfile, FrictionParams, GravityConvention,
    LoadConfig, PhysicsError, Plant, Rig, RigParams, RopeLoad, Schedule,
};

const DT: f64 = 1e-4;

fn one_axis(cfg: AxisConfig) -> RigParams {
    RigParams {
        axes: vec![cfg],
        substep_s: DT,
        seed: 7,
    }
}

fn at(theta: f64, omega: f64) -> AxisState {
    AxisState { theta, omega }
}

/// Frictionless, gravity-free axis (analytic checks).
fn ideal() -> AxisParams {
    AxisParams {
        friction: FrictionParams::none(),
        gravity_mps2: 0.0,
        ..AxisParams::default()
    }
}

/// Runs `n` substeps with current `i` and returns the truth after each.
fn run(rig: &mut Rig, n: usize, i: f64) -> Vec<AxisTruth> {
    (0..n)
        .map(|_| {
            rig.advance(DT, &[i]).unwrap();
            rig.truth(0).unwrap()
        })
        .collect()
}

#[test]
fn default_holding_torque_covers_the_worst_static_load_with_margin() {
    let p = AxisParams::default();
    let g = p.gravity_coefficient();
    let rope = 3.0 * p.gravity_mps2 * p.lever_m();
    let worst = (g * g + rope * rope).sqrt();
    assert!((worst - 19.34).abs() < 0.01, "worst {worst}");
    assert!((p.brake_holding_torque_joint() - 78.0).abs() < 1e-9);
    assert!(p.brake_holding_torque_joint() > 4.0 * worst);
    assert!((p.brake_kinetic_torque_joint() - 62.4).abs() < 1e-9);
}

#[test]
fn engaged_brake_holds_the_upright_rocker_at_0_25_rad_for_5_s() {
    let mut cfg = AxisConfig::named("X");
    cfg.initial = at(0.25, 0.0);
    // With the default weights on the rope (the paper schedule, 0..±3 kg), the constant
    // heaviest weight, and none.
    let loads = [
        LoadConfig::None,
        LoadConfig::Rope(RopeLoad::default()),
        LoadConfig::Rope(RopeLoad {
            mass_kg: Schedule::constant(3.0),
            ..RopeLoad::default()
        }),
        LoadConfig::Rope(RopeLoad {
            mass_kg: Schedule::constant(-3.0),
            ..RopeLoad::default()
        }),
    ];
    for (k, load) in loads.into_iter().enumerate() {
        let mut cfg = cfg.clone();
        cfg.load = load;
        let p = cfg.axis;
        // Without the brake the rocker falls (the failure this feature fixes).
        let mut free = Rig::new(one_axis(cfg.clone())).unwrap();
        let mut rig = Rig::new(one_axis(cfg)).unwrap();
        assert!(!rig.brake_engaged(0).unwrap());
        rig.set_brake(0, true).unwrap();
        assert!(rig.brake_engaged(0).unwrap());
        let seconds = if k == 1 { 50 } else { 5 };
        for ms in 0..seconds * 1000 {
            rig.advance(1e-3, &[0.0]).unwrap();
            free.advance(1e-3, &[0.0]).unwrap();
            let t = rig.truth(0).unwrap();
            assert!(
                (t.theta - 0.25).abs() <= 1e-6,
                "load {k}: crept to {} at {ms} ms",
                t.theta
            );
            // Locked exactly: no creep, no chatter.
            assert_eq!(t.theta, 0.25);
            assert_eq!(t.omega, 0.0);
            assert_eq!(t.alpha, 0.0);
            assert!(t.brake_engaged);
            // Locked: the brake carries everything else (J·0 = τnet − τb).
            let tau_net = t.motor_torque_nm - t.tau_friction - t.tau_gravity - t.tau_int;
            assert!((t.tau_brake - tau_net).abs() < 1e-9);
            assert!(t.tau_brake.abs() <= p.brake_holding_torque_joint());
        }
        let moved = (free.truth(0).unwrap().theta - 0.25).abs();
        assert!(moved > 0.2, "load {k}: the free rocker moved only {moved}");
        let t = rig.truth(0).unwrap();
        if k == 0 {
            // Upright gravity pulls towards +θ, so the brake pushes back: +G sin θ (load
            // convention, LuGre bristles relaxed at rest).
            let expect = p.gravity_coefficient() * 0.25f64.sin();
            assert!((t.tau_brake - expect).abs() < 1e-12, "{}", t.tau_brake);
        }
    }
}

#[test]
fn load_beyond_holding_slips_against_the_kinetic_torque_then_locks() {
    let p = ideal();
    let cs = p.brake_holding_torque_joint();
    let ck = p.brake_kinetic_torque_joint();
    let j = p.total_inertia();
    let l = p.lever_m();
    // 1.5·C_s for 0.05 s, then 0.9·C_k (below the kinetic level: it decelerates).
    let f1 = 1.5 * cs / l;
    let f2 = 0.9 * ck / l;
    let mut cfg = AxisConfig::named("X");
    cfg.axis = p;
    cfg.load = LoadConfig::Force(ForceProfile::Steps(
        Schedule::from_steps(f1, &[(0.05, f2)], 0.0).unwrap(),
    ));
    let mut rig = Rig::new(one_axis(cfg)).unwrap();
    rig.set_brake(0, true).unwrap();
    // Phase 1: a positive force pushes towards −θ; it breaks away at once and slips with
    // J α = −1.5 C_s + C_k.
    let a1 = (-1.5 * cs + ck) / j;
    let tr = run(&mut rig, 500, 0.0);
    for t in &tr {
        assert!(t.omega < 0.0);
        assert_eq!(t.tau_brake, -ck, "kinetic torque must oppose the motion");
        assert!((t.alpha - a1).abs() < 1e-9);
    }
    let w1 = tr.last().unwrap().omega;
    assert!((w1 - a1 * 0.05).abs() < 1e-9);
    // Phase 2: 0.9 C_k remains: it decelerates at (C_k − 0.9 C_k)/J and locks.
    let a2 = 0.1 * ck / j;
    let t_stop = -w1 / a2;
    let tr = run(&mut rig, 20_000, 0.0);
    let k_stop = tr.iter().position(|t| t.omega == 0.0).unwrap();
    assert!(
        ((k_stop as f64 + 1.0) * DT - t_stop).abs() <= 1.5 * DT,
        "stopped after {k_stop} substeps, expected {t_stop} s"
    );
    for t in &tr[..k_stop] {
        assert!(t.omega < 0.0);
        assert_eq!(t.tau_brake, -ck);
        assert!((t.alpha - a2).abs() < 1e-9);
    }
    let theta_stop = tr[k_stop].theta;
    for t in &tr[k_stop..] {
        assert_eq!(t.omega, 0.0);
        assert_eq!(t.theta, theta_stop);
    }
    for t in &tr[k_stop + 1..] {
        // Held with the static brake torque equal to the load.
        assert!((t.tau_brake + 0.9 * ck).abs() < 1e-9);
    }
}

#[test]
fn static_and_kinetic_levels_give_hysteresis() {
    // A load between C_k and C_s: held from rest, but a slipping axis keeps slipping.
    let p = ideal();
    let cs = p.brake_holding_torque_joint();
    let ck = p.brake_kinetic_torque_joint();
    let f = 0.5 * (cs + ck) / p.lever_m();
    let mut cfg = AxisConfig::named("X");
    cfg.axis = p;
    cfg.load = LoadConfig::Force(ForceProfile::Constant(-f));
    let mut rig = Rig::new(one_axis(cfg.clone())).unwrap();
    rig.set_brake(0, true).unwrap();
    for t in run(&mut rig, 10_000, 0.0) {
        assert_eq!((t.theta, t.omega), (0.0, 0.0));
    }
    cfg.initial = at(0.0, 0.1);
    let mut rig = Rig::new(one_axis(cfg)).unwrap();
    rig.set_brake(0, true).unwrap();
    let tr = run(&mut rig, 4000, 0.0);
    let expect = (0.5 * (cs + ck) - ck) / p.total_inertia();
    for t in &tr {
        assert!(t.omega > 0.1);
        assert!((t.alpha - expect).abs() < 1e-9);
    }
}

#[test]
fn engaging_at_speed_stops_within_the_computed_time_and_angle() {
    // Analytic: no friction, no gravity, ω0 = 2 rad/s: t = ω0 J / C_k, Δθ = ω0² J / (2 C_k).
    let p = ideal();
    let ck = p.brake_kinetic_torque_joint();
    let j = p.total_inertia();
    let w0 = 2.0;
    let mut cfg = AxisConfig::named("X");
    cfg.axis = p;
    cfg.initial = at(0.1, w0);
    let mut rig = Rig::new(one_axis(cfg)).unwrap();
    rig.set_brake(0, true).unwrap();
    let tr = run(&mut rig, 10_000, 0.0);
    let k = tr.iter().position(|t| t.omega == 0.0).unwrap();
    let t_stop = w0 * j / ck;
    let d_stop = w0 * w0 * j / (2.0 * ck);
    assert!(((k as f64 + 1.0) * DT - t_stop).abs() <= DT, "{k}");
    // Symplectic Euler: within one substep of travel.
    assert!(
        (tr[k].theta - 0.1 - d_stop).abs() <= w0 * DT,
        "{}",
        tr[k].theta
    );
    assert!(tr[k..]
        .iter()
        .all(|t| t.omega == 0.0 && t.theta == tr[k].theta));

    // The real case: the upright rocker with the heaviest weight pulling it over has been
    // falling for 0.2 s since the drive was disabled; then the brake is applied. Gravity and
    // rope (at most 19.34 N·m together) and LuGre friction act too, so the stop takes at most
    // ω J'/(C_k − 19.34) and ω² J'/(2 (C_k − 19.34)), J' = J + m_w L².
    let mut cfg = AxisConfig::named("X");
    cfg.initial = at(0.25, 0.0);
    cfg.load = heavy_rope();
    let p = cfg.axis;
    let mut rig = Rig::new(one_axis(cfg)).unwrap();
    rig.advance(0.2, &[0.0]).unwrap();
    let s = rig.truth(0).unwrap();
    assert!(s.omega > 1.0, "{}", s.omega);
    rig.set_brake(0, true).unwrap();
    let tr = run(&mut rig, 10_000, 0.0);
    let k = tr.iter().position(|t| t.omega == 0.0).unwrap();
    let decel = p.brake_kinetic_torque_joint() - 19.34;
    let j = p.total_inertia() + 3.0 * p.lever_m() * p.lever_m();
    assert!((k as f64 + 1.0) * DT <= s.omega * j / decel + DT);
    assert!(tr[k].theta - s.theta <= s.omega * s.omega * j / (2.0 * decel) + s.omega * DT);
    assert!(tr[k..]
        .iter()
        .all(|t| t.omega == 0.0 && t.theta == tr[k].theta));
    assert!(tr[k].theta < 0.5, "{}", tr[k].theta);
}

/// The heaviest weight of the paper schedule on the rope that pulls the upright rocker over.
fn heavy_rope() -> LoadConfig {
    LoadConfig::Rope(RopeLoad {
        mass_kg: Schedule::constant(-3.0),
        ..RopeLoad::default()
    })
}

fn pendulum_energy(p: &AxisParams, s: &AxisTruth) -> f64 {
    0.5 * p.total_inertia() * s.omega * s.omega + p.gravity_coefficient() * (1.0 - s.theta.cos())
}

#[test]
fn brake_never_does_positive_work_and_dissipates_energy() {
    // Frictionless hanging pendulum with a weak brake (C_s = 3 N·m < G = 10.6 N·m): it slips,
    // reverses through the brake several times, loses energy and finally locks.
    let p = AxisParams {
        friction: FrictionParams::none(),
        gravity_convention: GravityConvention::Hanging,
        brake_holding_torque_nm: 0.05,
        ..AxisParams::default()
    };
    let mut cfg = AxisConfig::named("X");
    cfg.axis = p;
    cfg.initial = at(1.0, 3.0);
    let mut rig = Rig::new(one_axis(cfg)).unwrap();
    rig.set_brake(0, true).unwrap();
    let e0 = pendulum_energy(&p, &rig.truth(0).unwrap());
    let mut prev = rig.truth(0).unwrap();
    let mut reversals = 0;
    let mut last_sign = 1.0;
    let mut locks = 0;
    let mut e_max = e0;
    for _ in 0..100_000 {
        rig.advance(DT, &[0.0]).unwrap();
        let t = rig.truth(0).unwrap();
        // Work of the brake over the step: −τb·Δθ (load convention) must be <= 0.
        assert!(
            t.tau_brake * (t.theta - prev.theta) >= 0.0,
            "brake did positive work"
        );
        assert!(t.tau_brake.abs() <= p.brake_holding_torque_joint() + 1e-9);
        if t.omega != 0.0 && t.omega.signum() != last_sign {
            reversals += 1;
            last_sign = t.omega.signum();
        }
        if t.omega == 0.0 && prev.omega != 0.0 {
            locks += 1;
        }
        e_max = e_max.max(pendulum_energy(&p, &t));
        prev = t;
    }
    assert!(reversals >= 2, "only {reversals} reversals, {locks} locks");
    // Symplectic Euler alone keeps the energy within ~1e-3 (see the axis tests); the brake
    // only removes energy.
    assert!(
        e_max <= e0 * (1.0 + 1e-3),
        "energy rose to {e_max} from {e0}"
    );
    let e1 = pendulum_energy(&p, &prev);
    assert!(e1 < 0.5 * e0, "{e1} vs {e0}");
    // Locked where gravity is within the holding torque.
    assert_eq!(prev.omega, 0.0);
    assert!(p.gravity_coefficient() * prev.theta.sin().abs() <= p.brake_holding_torque_joint());
}

fn scenario() -> RigParams {
    let mut p = RigParams::with_z();
    p.axes[0].load = LoadConfig::Rope(RopeLoad {
        pulley_loss: 0.02,
        ..RopeLoad::default()
    });
    p.axes[0].initial = at(0.25, 0.0);
    p.axes[0].axis.ripple_amplitude_nm = 0.15;
    p.axes[1].load = LoadConfig::Force(ForceProfile::sine_sweep_30n());
    p.axes[2].initial = at(-0.3, 0.5);
    p
}

fn cmd(k: usize) -> [f64; 3] {
    [0.4 * (k as f64 * 0.003).sin(), -0.3, 0.1]
}

#[test]
fn a_released_brake_changes_nothing() {
    // Calling set_brake(false) (brakes are released at construction) is bitwise a no-op.
    let mut a = Rig::new(scenario()).unwrap();
    let mut b = Rig::new(scenario()).unwrap();
    for k in 0..3000 {
        if k % 7 == 0 {
            for axis in 0..3 {
                b.set_brake(axis, false).unwrap();
            }
        }
        a.advance(1e-3, &cmd(k)).unwrap();
        b.advance(1e-3, &cmd(k)).unwrap();
        for axis in 0..3 {
            let ta = a.truth(axis).unwrap();
            assert_eq!(ta, b.truth(axis).unwrap());
            assert!(!ta.brake_engaged);
            assert_eq!(ta.tau_brake, 0.0);
            assert_eq!(a.sample(axis).unwrap(), b.sample(axis).unwrap());
        }
    }
}

#[test]
fn releasing_restores_the_free_trajectory_exactly() {
    // Held at 0.25 rad for 1 s, then released: the fall is bit for bit the fall of a rig that
    // starts there unbraked (the LuGre bristles stay relaxed while locked at rest).
    let mut cfg = AxisConfig::named("X");
    cfg.initial = at(0.25, 0.0);
    cfg.load = heavy_rope();
    let mut held = Rig::new(one_axis(cfg.clone())).unwrap();
    held.set_brake(0, true).unwrap();
    held.advance(1.0, &[0.0]).unwrap();
    held.set_brake(0, false).unwrap();
    let mut free = Rig::new(one_axis(cfg)).unwrap();
    for _ in 0..10_000 {
        held.advance(DT, &[0.0]).unwrap();
        free.advance(DT, &[0.0]).unwrap();
        let h = held.truth(0).unwrap();
        let f = free.truth(0).unwrap();
        assert_eq!(AxisTruth { t: 0.0, ..h }, AxisTruth { t: 0.0, ..f });
    }
    assert!(
        held.truth(0).unwrap().theta > 0.8,
        "{}",
        held.truth(0).unwrap().theta
    );
}

#[test]
fn braked_runs_are_deterministic() {
    let go = || {
        let mut rig = Rig::new(scenario()).unwrap();
        let mut out = Vec::new();
        for k in 0..4000 {
            // Toggle brakes mid-motion on every axis at different times.
            if k % 500 == 0 {
                for axis in 0..3 {
                    rig.set_brake(axis, (k / 500 + axis) % 2 == 0).unwrap();
                }
            }
            rig.advance(1e-3, &cmd(k)).unwrap();
            for axis in 0..3 {
                out.push(rig.truth(axis).unwrap());
                out.push(AxisTruth {
                    theta: f64::from(rig.sample(axis).unwrap().encoder_counts),
                    ..AxisTruth::default()
                });
            }
        }
        out
    };
    let a = go();
    let b = go();
    assert!(a.iter().zip(&b).all(|(x, y)| x == y));
    assert!(a.iter().any(|t| t.brake_engaged && t.tau_brake != 0.0));
}

#[test]
fn brake_through_the_plant_trait_and_input_checks() {
    let mut plant: Box<dyn Plant> = Box::new(Rig::new(RigParams::default()).unwrap());
    plant.set_brake(1, true).unwrap();
    plant.advance(1e-3, &[0.0, 0.0]).unwrap();
    assert!(plant.truth(1).unwrap().brake_engaged);
    assert!(!plant.truth(0).unwrap().brake_engaged);
    assert_eq!(
        plant.set_brake(2, true),
        Err(PhysicsError::NoSuchAxis { index: 2, count: 2 })
    );
    let mut rig = Rig::new(RigParams::default()).unwrap();
    assert!(rig.brake_engaged(5).is_err());
    assert!(rig.set_brake_holding_torque(0, -1.0).is_err());
    assert!(rig.set_brake_holding_torque(0, f64::NAN).is_err());
    rig.set_brake_holding_torque(0, 0.5).unwrap();
    assert_eq!(
        rig.axis(0).unwrap().params().brake_holding_torque_joint(),
        30.0
    );
    for bad in [
        AxisParams {
            brake_holding_torque_nm: -0.1,
            ..AxisParams::default()
        },
        AxisParams {
            brake_holding_torque_nm: f64::INFINITY,
            ..AxisParams::default()
        },
        AxisParams {
            brake_kinetic_fraction: 0.0,
            ..AxisParams::default()
        },
        AxisParams {
            brake_kinetic_fraction: 1.1,
            ..AxisParams::default()
        },
    ] {
        assert!(bad.validate().is_err());
        assert!(rig.set_axis_params(0, bad).is_err());
    }
}

#[test]
fn a_zero_holding_torque_brake_is_no_brake() {
    let mut cfg = AxisConfig::named("X");
    cfg.initial = at(0.25, 0.0);
    cfg.axis.brake_holding_torque_nm = 0.0;
    let mut a = Rig::new(one_axis(cfg.clone())).unwrap();
    let mut b = Rig::new(one_axis(cfg)).unwrap();
    b.set_brake(0, true).unwrap();
    for _ in 0..5000 {
        a.advance(DT, &[0.0]).unwrap();
        b.advance(DT, &[0.0]).unwrap();
        let (ta, tb) = (a.truth(0).unwrap(), b.truth(0).unwrap());
        assert_eq!((ta.theta, ta.omega), (tb.theta, tb.omega));
        assert_eq!(tb.tau_brake, 0.0);
    }
}

#[test]
fn old_json_without_brake_fields_still_parses() {
    let mut v = serde_json::to_value(AxisParams::default()).unwrap();
    let obj = v.as_object_mut().unwrap();
    assert!(obj.remove("brake_holding_torque_nm").is_some());
    assert!(obj.remove("brake_kinetic_fraction").is_some());
    let p: AxisParams = serde_json::from_value(v).unwrap();
    assert_eq!(p, AxisParams::default());
    let mut t = serde_json::to_value(AxisTruth::default()).unwrap();
    let obj = t.as_object_mut().unwrap();
    obj.remove("brake_engaged");
    obj.remove("tau_brake");
    let t: AxisTruth = serde_json::from_value(t).unwrap();
    assert_eq!(t, AxisTruth::default());
}
