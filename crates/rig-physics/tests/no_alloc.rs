//! `Rig::advance`, `Rig::sample` and `Rig::truth` must not allocate (they run on the 1 kHz
//! cycle thread). A counting allocator checks it on this test's thread.

use rig_rt::alloc_count::{self, CountingAlloc};

use rig_physics::{ForceProfile, LoadConfig, Rig, RigParams, RopeLoad};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn advance_and_sample_do_not_allocate() {
    let mut params = RigParams::with_z();
    params.axes[0].load = LoadConfig::Rope(RopeLoad {
        pulley_loss: 0.02,
        ..RopeLoad::default()
    });
    params.axes[0].axis.ripple_amplitude_nm = 0.15;
    params.axes[1].load = LoadConfig::Force(ForceProfile::sine_sweep_30n());
    let mut rig = Rig::new(params).unwrap();
    let cmds = [0.4, -0.3, 0.1];
    alloc_count::arm();
    let mut acc = 0.0;
    for _ in 0..2000 {
        rig.advance(1e-3, &cmds).unwrap();
        for a in 0..3 {
            let m = rig.sample(a).unwrap();
            acc += m.force_sensor_n + rig.truth(a).unwrap().theta;
        }
        // Error paths must not allocate either.
        assert!(rig.sample(9).is_err());
        assert!(rig.advance(1e-3, &cmds[..1]).is_err());
    }
    let counted = alloc_count::disarm();
    assert!(acc.is_finite());
    assert_eq!(counted.allocations, 0, "allocations on the hot path");
}

#[test]
fn brake_calls_and_braked_steps_do_not_allocate() {
    let mut rig = Rig::new(RigParams::with_z()).unwrap();
    let cmds = [0.4, -0.3, 0.1];
    alloc_count::arm();
    let mut acc = 0.0;
    for k in 0..2000 {
        for a in 0..3 {
            rig.set_brake(a, (k / 100 + a) % 2 == 0).unwrap();
            acc += f64::from(u8::from(rig.brake_engaged(a).unwrap()));
        }
        rig.advance(1e-3, &cmds).unwrap();
        acc += rig.truth(0).unwrap().tau_brake;
        assert!(rig.set_brake(9, true).is_err());
        rig.set_brake_holding_torque(1, 1.3).unwrap();
    }
    let counted = alloc_count::disarm();
    assert!(acc.is_finite());
    assert_eq!(counted.allocations, 0, "allocations on the brake path");
}
