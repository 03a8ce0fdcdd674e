//! The live status the cycle publishes every cycle (`CycleTelemetry::live`: drive states and
//! the stop reason) allocates nothing: `LiveStatus::publish` over a master, then a stop with
//! its reason, counted by a global allocator while armed.

use rig_rt::alloc_count::{self, CountingAlloc};
use target_rt::master::{Master, MasterConfig, StopReason};
use target_rt::telemetry::LiveStatus;

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn publishing_the_live_status_does_not_allocate() {
    let mut m = Master::new(MasterConfig::default()).unwrap();
    let live = LiveStatus::default();
    live.publish(&m);
    alloc_count::arm();
    for _ in 0..1000 {
        live.publish(&m);
    }
    m.stop(StopReason::Requested, 1_000);
    for _ in 0..10 {
        live.publish(&m);
    }
    let counted = alloc_count::disarm();
    assert_eq!(counted.allocations, 0, "{counted:?}");
    // What was published is there (read off the cycle).
    assert_eq!(live.stop_reason(), Some(StopReason::Requested));
    assert_eq!(
        live.drives_json().len(),
        MasterConfig::default().drives.len()
    );
}
