//! The generators closed around a rig-physics axis (no gravity): the assertions are on the
//! plant's truth (θ, θ̇), not on the reference.
use super::*;
use rig_physics::{Axis, AxisParams, AxisState};

const DT: f64 = 0.001;

/// A servo loop: torque feedforward J·a plus PD on the reference, into the axis's current.
struct Servo {
    axis: Axis,
}

impl Servo {
    fn new() -> Self {
        let p = AxisParams {
            gravity_mps2: 0.0,
            // A motor on its load, no rocker end stops.
            limit_lower_rad: -1e6,
            limit_upper_rad: 1e6,
            ..AxisParams::default()
        };
        Servo {
            axis: Axis::new(p, AxisState::default()).expect("axis"),
        }
    }
    fn step(&mut self, r: &Reference) -> (f64, f64, f64) {
        let j = self.axis.inertia();
        let s = self.axis.state();
        let (kp, kd) = (j * 2500.0, j * 100.0);
        let tau = j * r.acc + kp * (r.pos - s.theta) + kd * (r.vel - s.omega);
        let p = self.axis.params();
        let gain = p.efficiency * p.ratio() * p.kt_nm_per_a;
        let t = *self.axis.step(DT, tau / gain, 0.0);
        (t.theta, t.omega, t.alpha)
    }
}

/// Mean acceleration of the truth between 10 % and 90 % of `v` (rising through them).
fn ramp_acceleration(omegas: &[f64], v: f64) -> f64 {
    let t10 = omegas
        .iter()
        .position(|w| w.abs() >= 0.1 * v.abs())
        .expect("10 %");
    let t90 = omegas
        .iter()
        .position(|w| w.abs() >= 0.9 * v.abs())
        .expect("90 %");
    (omegas[t90] - omegas[t10]).abs() / ((t90 - t10) as f64 * DT)
}

#[test]
fn profile_position_trapezoid_from_truth() {
    let lim = Limits {
        velocity: 1.0,
        acceleration: 4.0,
        deceleration: 3.0,
    };
    let (window, window_time) = (0.002, 0.01);
    let mut s = Servo::new();
    let mut pp = ProfilePosition::at(0.0);
    let mut omegas = Vec::new();
    let mut reached_at = None;
    let mut acked = false;
    for k in 0..4000 {
        // New set-point for 20 ticks, then bit 4 falls (the master saw the acknowledge).
        let cw = if (5..25).contains(&k) {
            CW_NEW_SETPOINT
        } else {
            0
        };
        let theta = s.axis.state().theta;
        let sw = pp.tick(cw, 2.0, &lim, theta, window, window_time, DT);
        acked |= sw & SW_BIT12 != 0;
        if k >= 25 {
            assert_eq!(sw & SW_BIT12, 0, "acknowledge stays after bit 4 fell");
        }
        let (_, w, _) = s.step(&pp.reference);
        omegas.push(w);
        if sw & SW_TARGET_REACHED != 0 && k > 10 && reached_at.is_none() {
            reached_at = Some((k, s.axis.state().theta));
        }
    }
    assert!(acked);
    let peak = omegas.iter().cloned().fold(0.0, f64::max);
    assert!((peak - 1.0).abs() <= 0.02, "cruise velocity {peak}");
    let a = ramp_acceleration(&omegas, 1.0);
    assert!((a - 4.0).abs() <= 0.02 * 4.0, "acceleration {a}");
    // Deceleration: the falling ramp, read backwards from the end.
    let last_fast = omegas.iter().rposition(|w| *w >= 0.9).expect("fast");
    let last_slow = omegas.iter().rposition(|w| *w >= 0.1).expect("slow");
    let d = (omegas[last_fast] - omegas[last_slow]) / ((last_slow - last_fast) as f64 * DT);
    assert!((d - 3.0).abs() <= 0.02 * 3.0, "deceleration {d}");
    let (k, theta) = reached_at.expect("target reached");
    eprintln!("PP truth: cruise {peak:.4} rad/s (1.0), acc {a:.4} (4.0), dec {d:.4} (3.0), reached at tick {k}, θ {theta:.5}");
    assert!((theta - 2.0).abs() <= window, "reached at θ = {theta}");
    // Ideal move: 0.125 + 0.1667 s of ramps, 1.854 s cruise = 2.15 s; bit 10 after it.
    assert!((2100..2400).contains(&k), "target reached at tick {k}");
}

#[test]
fn change_immediately_relative_and_buffered_set_points() {
    let lim = Limits {
        velocity: 2.0,
        acceleration: 10.0,
        deceleration: 10.0,
    };
    let mut s = Servo::new();
    let mut pp = ProfilePosition::at(0.0);
    let run =
        |pp: &mut ProfilePosition, s: &mut Servo, cw_of: &dyn Fn(usize) -> u16, target: f64, n| {
            let mut sw = 0;
            for k in 0..n {
                let theta = s.axis.state().theta;
                sw = pp.tick(cw_of(k), target, &lim, theta, 0.002, 0.0, DT);
                s.step(&pp.reference);
            }
            sw
        };
    // Absolute 1.0, then at 200 ms "change immediately" to 0.5: the truth ends at 0.5.
    run(
        &mut pp,
        &mut s,
        &|k| if k < 5 { CW_NEW_SETPOINT } else { 0 },
        1.0,
        200,
    );
    assert!(
        s.axis.state().theta > 0.1,
        "moving: θ {}",
        s.axis.state().theta
    );
    let sw = run(
        &mut pp,
        &mut s,
        &|k| {
            if k < 5 {
                CW_NEW_SETPOINT | CW_CHANGE_IMMEDIATELY
            } else {
                0
            }
        },
        0.5,
        1500,
    );
    assert!(sw & SW_TARGET_REACHED != 0);
    assert!(
        (s.axis.state().theta - 0.5).abs() < 0.002,
        "θ {}",
        s.axis.state().theta
    );
    // Relative +0.3 from the last target, then a buffered absolute 0.0 taken after it.
    run(
        &mut pp,
        &mut s,
        &|k| {
            if k < 5 {
                CW_NEW_SETPOINT | CW_RELATIVE
            } else {
                0
            }
        },
        0.3,
        100,
    );
    run(
        &mut pp,
        &mut s,
        &|k| if k < 5 { CW_NEW_SETPOINT } else { 0 },
        0.0,
        10,
    );
    assert_eq!(pp.target(), Some(0.8), "buffered, not yet in force");
    let sw = run(&mut pp, &mut s, &|_| 0, 0.0, 3000);
    assert_eq!(pp.target(), Some(0.0));
    assert!(sw & SW_TARGET_REACHED != 0);
    assert!(
        s.axis.state().theta.abs() < 0.002,
        "θ {}",
        s.axis.state().theta
    );
}

#[test]
fn halt_brakes_with_the_deceleration_from_truth() {
    let lim = Limits {
        velocity: 1.0,
        acceleration: 5.0,
        deceleration: 2.5,
    };
    let mut s = Servo::new();
    let mut pp = ProfilePosition::at(0.0);
    let mut omegas = Vec::new();
    let mut last_sw = 0;
    for k in 0..2000 {
        let mut cw = if k < 5 { CW_NEW_SETPOINT } else { 0 };
        if k >= 600 {
            cw |= CW_HALT;
        }
        let theta = s.axis.state().theta;
        last_sw = pp.tick(cw, 10.0, &lim, theta, 0.002, 0.0, DT);
        let (_, w, _) = s.step(&pp.reference);
        if k >= 600 {
            omegas.push(w);
        }
    }
    assert!(
        (omegas[0] - 1.0).abs() < 0.02,
        "cruising at the halt: {}",
        omegas[0]
    );
    let i90 = omegas.iter().position(|w| *w <= 0.9).expect("90 %");
    let i10 = omegas.iter().position(|w| *w <= 0.1).expect("10 %");
    let d = (omegas[i90] - omegas[i10]) / ((i10 - i90) as f64 * DT);
    assert!((d - 2.5).abs() <= 0.02 * 2.5, "halt deceleration {d}");
    eprintln!("halt truth: deceleration {d:.4} rad/s² (2.5)");
    assert!(s.axis.state().omega.abs() < 1e-3);
    assert!(
        s.axis.state().theta < 10.0 - 5.0,
        "stopped short of the target"
    );
    assert!(last_sw & SW_TARGET_REACHED != 0, "bit 10 once halted");
}

#[test]
fn profile_velocity_ramps_window_and_speed_zero_from_truth() {
    let lim = Limits {
        velocity: 0.0,
        acceleration: 3.0,
        deceleration: 6.0,
    };
    let mut s = Servo::new();
    let mut pv = ProfileVelocity::at(0.0);
    let mut omegas = Vec::new();
    let mut sws = Vec::new();
    for k in 0..3000 {
        let target = if k < 1500 { 1.5 } else { 0.0 };
        let w = s.axis.state().omega;
        let sw = pv.tick(0, target, &lim, w, 0.01, 0.02, 0.005, DT);
        sws.push(sw);
        let (_, w, _) = s.step(&pv.reference);
        omegas.push(w);
    }
    let a = ramp_acceleration(&omegas[..1500], 1.5);
    assert!((a - 3.0).abs() <= 0.02 * 3.0, "acceleration {a}");
    let v = omegas[1400];
    assert!((v - 1.5).abs() <= 0.02 * 1.5, "velocity {v}");
    assert!(sws[1400] & SW_TARGET_REACHED != 0 && sws[1400] & SW_BIT12 == 0);
    assert!(
        sws[100] & SW_TARGET_REACHED == 0,
        "not reached while ramping"
    );
    let down = &omegas[1500..];
    let i90 = down.iter().position(|w| *w <= 0.9 * 1.5).expect("90 %");
    let i10 = down.iter().position(|w| *w <= 0.1 * 1.5).expect("10 %");
    let d = (down[i90] - down[i10]) / ((i10 - i90) as f64 * DT);
    assert!((d - 6.0).abs() <= 0.02 * 6.0, "deceleration {d}");
    assert!(sws[2999] & SW_BIT12 != 0, "speed zero at rest");
    eprintln!("PV truth: acc {a:.4} (3.0), velocity {v:.4} (1.5), dec {d:.4} (6.0)");
}

/// Peak |acceleration| of a truth series (θ, θ̇, θ̈), and peak |jerk| where |θ̇| >= `moving`:
/// at standstill the joint's static friction holds the axis until the servo's torque breaks
/// it away, and the catching up steps the acceleration whatever the profile.
fn peaks(t: &[(f64, f64, f64)], moving: f64) -> (f64, f64) {
    let a = t.iter().fold(0.0f64, |m, x| m.max(x.2.abs()));
    let j = t
        .windows(2)
        .filter(|w| w[0].1.abs() >= moving && w[1].1.abs() >= moving)
        .fold(0.0f64, |m, w| m.max(((w[1].2 - w[0].2) / DT).abs()));
    (a, j)
}

/// Runs a PP move to `target` with `shape` around the servo; returns the truth (θ, θ̇, θ̈)
/// per tick and the last statusword bits.
fn pp_move(
    shape: RampShape,
    lim: &Limits,
    target: f64,
    ticks: usize,
) -> (Vec<(f64, f64, f64)>, u16) {
    let mut s = Servo::new();
    let mut pp = ProfilePosition::at(0.0);
    pp.shape = shape;
    let mut t = Vec::new();
    let mut bits = 0;
    for k in 0..ticks {
        let cw = if k < 3 { 0x1F } else { 0x0F };
        let actual = t.last().map_or(0.0, |x: &(f64, f64, f64)| x.0);
        bits = pp.tick(cw, target, lim, actual, 0.002, 0.01, DT);
        t.push(s.step(&pp.reference));
    }
    (t, bits)
}

/// sin² profile position (0x6086 = 1) from the truth: the peak acceleration and deceleration
/// are 0x6083 / 0x6084 (within 2 %), the cruise 0x6081, the jerk stays within the sin² bound
/// 2·a² / v (a trapezoid of the same move exceeds it tenfold: the test can tell them apart),
/// the move ends at the target with bit 10 (window 0.002 for 10 ms), without overshoot.
#[test]
fn sin2_profile_position_bounds_the_jerk_from_truth() {
    let lim = Limits {
        velocity: 1.0,
        acceleration: 4.0,
        deceleration: 3.0,
    };
    let (t, bits) = pp_move(RampShape::Sin2, &lim, 2.0, 4000);
    let alphas: Vec<f64> = t.iter().map(|x| x.2).collect();
    let (_, jerk) = peaks(&t, 0.05);
    let acc = alphas.iter().cloned().fold(0.0, f64::max);
    let dec = -alphas.iter().cloned().fold(0.0, f64::min);
    let cruise = t.iter().map(|x| x.1).fold(0.0, f64::max);
    let bound = 2.0 * 4.0f64.powi(2) / 1.0;
    let reference_jerk = {
        let mut pp = ProfilePosition::at(0.0);
        pp.shape = RampShape::Sin2;
        let mut last = 0.0;
        let mut m = 0.0f64;
        for k in 0..4000 {
            pp.tick(
                if k < 3 { 0x1F } else { 0x0F },
                2.0,
                &lim,
                pp.reference.pos,
                0.002,
                0.01,
                DT,
            );
            m = m.max(((pp.reference.acc - last) / DT).abs());
            last = pp.reference.acc;
        }
        m
    };
    assert!(
        reference_jerk <= 1.01 * bound,
        "reference jerk {reference_jerk}"
    );
    eprintln!("sin2 PP truth: acc {acc:.4} (4), dec {dec:.4} (3), cruise {cruise:.4}, jerk {jerk:.2} (bound {bound}; reference {reference_jerk:.2})");
    assert!((acc - 4.0).abs() <= 0.08, "peak acceleration {acc}");
    assert!((dec - 3.0).abs() <= 0.06, "peak deceleration {dec}");
    assert!((cruise - 1.0).abs() <= 0.02, "cruise {cruise}");
    assert!(jerk <= 1.05 * bound, "jerk {jerk} (bound {bound})");
    let end = t.last().expect("ran").0;
    assert!((end - 2.0).abs() <= 0.002, "at {end}");
    let max = t.iter().map(|x| x.0).fold(f64::MIN, f64::max);
    assert!(max <= 2.0 + 0.002, "overshoot to {max}");
    assert_ne!(bits & SW_TARGET_REACHED, 0, "target reached");
    // The trapezoid of the same move: its acceleration steps, the jerk is far beyond.
    let (t, _) = pp_move(RampShape::Linear, &lim, 2.0, 4000);
    let (_, jerk) = peaks(&t, 0.05);
    assert!(jerk > 10.0 * bound, "trapezoid jerk {jerk}");
    // A short move (no cruise): still the peak acceleration, at rest on the target.
    let (t, bits) = pp_move(RampShape::Sin2, &lim, 0.1, 3000);
    let acc = t.iter().map(|x| x.2).fold(0.0, f64::max);
    let peak_v = t.iter().map(|x| x.1).fold(0.0, f64::max);
    assert!(peak_v < 1.0, "no cruise: {peak_v}");
    assert!(
        (acc - 4.0).abs() <= 0.08,
        "short move: peak acceleration {acc}"
    );
    assert!((t.last().expect("ran").0 - 0.1).abs() <= 0.002);
    assert_ne!(bits & SW_TARGET_REACHED, 0, "short move: target reached");
}

/// sin² profile velocity from the truth: up to 0x60FF with the peak acceleration 0x6083,
/// down through zero to a reverse speed with the peak deceleration 0x6084 (both within 2 %),
/// the jerk within the sin² bound (2·a² / Δv of each ramp, 5 % for the servo); bit 10 at the
/// target velocity.
#[test]
fn sin2_profile_velocity_from_truth() {
    let lim = Limits {
        velocity: 0.0,
        acceleration: 5.0,
        deceleration: 2.5,
    };
    let mut s = Servo::new();
    let mut pv = ProfileVelocity::at(0.0);
    pv.shape = RampShape::Sin2;
    let mut t = Vec::new();
    let mut bits = 0;
    let mut reference_jerk = 0.0f64;
    for k in 0..3000 {
        let target = if k < 1000 { 1.5 } else { -1.0 };
        let vel = t.last().map_or(0.0, |x: &(f64, f64, f64)| x.1);
        let last = pv.reference.acc;
        bits = pv.tick(0x0F, target, &lim, vel, 0.01, 0.01, 0.001, DT);
        reference_jerk = reference_jerk.max(((pv.reference.acc - last) / DT).abs());
        t.push(s.step(&pv.reference));
    }
    // The reference: within the largest ramp's bound (2·a² / Δv, 0 -> -1 at 0x6083).
    assert!(
        reference_jerk <= 1.01 * 50.0,
        "reference jerk {reference_jerk}"
    );
    let (acc, j_up) = peaks(&t[..1000], 0.05);
    // The deceleration while moving forward (through zero the friction's sign flips).
    let dec = -t[1000..]
        .iter()
        .filter(|x| x.1 >= 0.05)
        .map(|x| x.2)
        .fold(0.0, f64::min);
    // Away from the zero crossing, where the friction's sign flips (10 % of the speed).
    let (_, j_down) = peaks(&t[1000..], 0.1);
    eprintln!("sin2 PV truth: acc {acc:.4} (5), dec {dec:.4} (2.5), jerk {j_up:.1} / {j_down:.1}");
    assert!((acc - 5.0).abs() <= 0.1, "peak acceleration {acc}");
    assert!((dec - 2.5).abs() <= 0.05, "peak deceleration {dec}");
    assert!(j_up <= 1.05 * 2.0 * 25.0 / 1.5, "jerk up {j_up}");
    // Through zero: two ramps, 1.5 -> 0 with 0x6084, 0 -> -1 with 0x6083 (the larger bound).
    let bound = f64::max(2.0 * 2.5 * 2.5 / 1.5, 2.0 * 5.0 * 5.0 / 1.0);
    assert!(j_down <= 1.05 * bound, "jerk down {j_down} (bound {bound})");
    let v = t.last().expect("ran").1;
    assert!((v + 1.0).abs() <= 0.01, "velocity {v}");
    assert_ne!(bits & SW_TARGET_REACHED, 0, "target reached");
}
