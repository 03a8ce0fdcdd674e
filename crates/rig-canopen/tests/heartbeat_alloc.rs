//! `HeartbeatConsumer` runs on the master's cycle thread (`on_frame`, `check`, and `restart`
//! at NMT start, all documented RT-safe): no allocation (counting allocator on this test's
//! thread).

use rig_can::CanFrame;
use rig_canopen::heartbeat::HeartbeatConsumer;
use rig_canopen::NodeId;
use rig_rt::alloc_count::{self, CountingAlloc};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn the_heartbeat_consumer_does_not_allocate_on_the_cycle() {
    let mut c = HeartbeatConsumer::new();
    for node in [1u8, 2, 0x10] {
        c.add(NodeId::new(node).unwrap(), 300).unwrap();
    }
    let boot = CanFrame::new(0x701, &[0]).unwrap();
    let hb = CanFrame::new(0x702, &[5]).unwrap();
    let (n, lost) = alloc_count::count(|| {
        c.on_frame(&boot, 0);
        c.restart(250_000);
        c.on_frame(&hb, 300_000);
        let lost = c.check(551_000);
        c.arm(600_000);
        lost.len()
    });
    assert_eq!(n.allocations, 0, "{n:?}");
    // Nodes 1 and 0x10 were last stamped by the restart at 250 ms: overdue at 551 ms.
    assert_eq!(lost, 2);
}
