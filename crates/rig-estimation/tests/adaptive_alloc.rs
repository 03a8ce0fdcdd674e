//! `FrictionAdapter::step`/`reset`/`restart`/`set_tuning`/`set_base` and
//! `KalmanObserver::set_kt_scale` run on the cycle thread: no allocation (counting allocator
//! on this test's thread).

mod common;

use rig_estimation::{AdaptParams, FrictionAdapter, FrictionModel};
use rig_rt::alloc_count::{self, CountingAlloc};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn adapter_step_does_not_allocate() {
    let model = FrictionModel {
        fc_pos: 2.4,
        b_pos: 2.6,
        fc_neg: 2.3,
        b_neg: 2.4,
        k: 200.0,
        k_cap: 200.0,
        gravity_amplitude: 10.9,
    };
    let mut a =
        FrictionAdapter::new(AdaptParams::rig_default(0.33, 60.0, 0.97, 1e-3), model).unwrap();
    let mut kf = common::rig_observer(model);
    alloc_count::arm();
    let mut acc = 0.0;
    for k in 0..10_000 {
        let t = k as f64 * 1e-3;
        let e = a.step(
            0.5 * (t * 3.0).sin(),
            0.2 * (t * 1.5).sin(),
            0.3 * (t * 1.5).cos(),
        );
        kf.set_kt_scale(e.kt / 0.33);
        kf.set_friction(e.friction);
        acc += kf.step(0.5, 60.0 * 0.2 * (t * 1.5).sin()).force + e.kt;
        acc += a.step(f64::NAN, 0.0, 0.0).kt;
        if k % 2500 == 2499 {
            a.restart();
            a.set_tuning(0.999, 0.01).unwrap();
        }
        if k == 7000 {
            a.reset();
            a.set_base(model);
        }
    }
    let counted = alloc_count::disarm();
    assert!(acc.is_finite());
    assert_eq!(counted.allocations, 0, "allocations on the hot path");
}
