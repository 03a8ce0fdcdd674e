//! The UDP bus's hot path allocates nothing: a batch sent with `send_outbox`, received with
//! `recv_timeout` (busy poll on and off) and `try_recv`, echoes filtered by the kernel.

use std::time::Duration;

use rig_can::{CanBus, CanFrame, Outbox, UdpConfig, UdpMulticastBus};

#[global_allocator]
static ALLOC: rig_rt::alloc_count::CountingAlloc = rig_rt::alloc_count::CountingAlloc;

#[test]
fn send_outbox_and_receives_allocate_nothing() {
    let cfg = UdpConfig::loopback(47_310);
    let mut a = UdpMulticastBus::open(&cfg).unwrap();
    let mut b = UdpMulticastBus::open(&cfg).unwrap();
    let mut out = Outbox::default();
    for i in 0..3u16 {
        out.push(CanFrame::new(0x180 + i, &[i as u8; 8]).unwrap());
    }
    // Warm-up outside the count.
    assert_eq!(a.send_outbox(&out), 0);
    for _ in 0..3 {
        b.recv_timeout(Duration::from_secs(2)).unwrap().unwrap();
    }
    let (n, got) = rig_rt::alloc_count::count(|| {
        let mut got = 0;
        for round in 0..200 {
            b.set_busy_poll(Duration::from_micros(if round % 2 == 0 { 50 } else { 0 }));
            if a.send_outbox(&out) != 0 {
                return got;
            }
            while let Ok(Some(_)) = b.recv_timeout(Duration::from_millis(500)) {
                got += 1;
                if got % 3 == 0 {
                    break;
                }
            }
            while let Ok(Some(_)) = b.try_recv() {
                got += 1;
            }
            let _ = a.try_recv();
        }
        got
    });
    assert_eq!(got, 600);
    assert_eq!(n.allocations, 0, "{n:?}");
}
