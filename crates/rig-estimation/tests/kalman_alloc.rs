//! `KalmanObserver::step`/`reset`/`set_friction` run on the cycle thread: no allocation
//! (counting allocator on this test's thread).

mod common;

use rig_estimation::FrictionModel;
use rig_rt::alloc_count::{self, CountingAlloc};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn kalman_step_does_not_allocate() {
    let model = FrictionModel {
        fc_pos: 2.0,
        b_pos: 3.0,
        fc_neg: 1.8,
        b_neg: 2.8,
        k: 200.0,
        k_cap: 200.0,
        gravity_amplitude: 7.0,
    };
    let mut kf = common::rig_observer(model);
    alloc_count::arm();
    let mut acc = 0.0;
    for k in 0..5000 {
        let e = kf.step(0.5 * (k as f64 * 0.01).sin(), 1e-3 * k as f64);
        acc += e.force + e.velocity;
        if k % 1000 == 999 {
            kf.reset();
            kf.set_friction(model);
        }
        acc += kf.step(f64::NAN, 0.0).force;
    }
    let counted = alloc_count::disarm();
    assert!(acc.is_finite());
    assert_eq!(counted.allocations, 0, "allocations on the hot path");
}
