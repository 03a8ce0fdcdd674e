//! `Dither::step` and `PeriodMean::step` run on the cycle thread: no allocation (counting
//! allocator on this test's thread), including parameter changes, restarts and bad input.

use rig_estimation::{Dither, DitherParams, PeriodMean};
use rig_rt::alloc_count::{self, CountingAlloc};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn dither_and_period_mean_do_not_allocate() {
    let mut p = DitherParams {
        amplitude_nm: 3.0,
        frequency_hz: 10.0,
        ramp_s: 0.25,
    };
    let mut d = Dither::default();
    let mut m = PeriodMean::default();
    alloc_count::arm();
    let mut acc = 0.0;
    for k in 0..20_000u32 {
        if k == 5_000 {
            p.frequency_hz = 23.0;
        }
        if k == 12_000 {
            p.amplitude_nm = f64::NAN;
        }
        let active = (k / 3_000) % 2 == 0;
        let s = d.step(&p, active, 1e-3);
        let x = if k % 777 == 0 { f64::NAN } else { 10.0 + s };
        acc += m.step(x, p.period_samples(1e-3));
        if k % 4_001 == 4_000 {
            d.reset();
            m.reset();
        }
    }
    let counted = alloc_count::disarm();
    assert!(acc.is_finite());
    assert_eq!(counted.allocations, 0, "allocations on the hot path");
}
