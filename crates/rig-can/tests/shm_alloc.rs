//! The shared-memory bus's hot path allocates nothing: a batch sent with `send_outbox`, single
//! sends, receives with `recv_timeout` (busy poll on and off, and through the futex) and
//! `try_recv`.

use std::time::Duration;

use rig_can::shm::ShmBus;
use rig_can::{CanBus, CanFrame, Outbox};

#[global_allocator]
static ALLOC: rig_rt::alloc_count::CountingAlloc = rig_rt::alloc_count::CountingAlloc;

#[test]
fn send_outbox_and_receives_allocate_nothing() {
    let name = format!("alloc-{}", std::process::id());
    let mut a = ShmBus::open(&name).unwrap();
    let mut b = ShmBus::open(&name).unwrap();
    let mut out = Outbox::default();
    for i in 0..3u16 {
        out.push(CanFrame::new(0x180 + i, &[i as u8; 8]).unwrap());
    }
    let single = CanFrame::new(0x80, &[]).unwrap();
    // Warm-up outside the count.
    assert_eq!(a.send_outbox(&out), 0);
    for _ in 0..3 {
        b.recv_timeout(Duration::from_secs(2)).unwrap().unwrap();
    }
    let (n, got) = rig_rt::alloc_count::count(|| {
        let mut got = 0;
        for round in 0..200 {
            b.set_busy_poll(Duration::from_micros(if round % 2 == 0 { 50 } else { 0 }));
            if a.send_outbox(&out) != 0 || a.send(&single).is_err() {
                return got;
            }
            while let Ok(Some(_)) = b.recv_timeout(Duration::from_millis(500)) {
                got += 1;
                if got % 4 == 0 {
                    break;
                }
            }
            while let Ok(Some(_)) = b.try_recv() {
                got += 1;
            }
            // Nothing waiting: a timed-out futex wait.
            if round % 50 == 0
                && b.recv_timeout(Duration::from_micros(200))
                    .unwrap()
                    .is_some()
            {
                return got;
            }
            let _ = a.try_recv();
        }
        got
    });
    assert_eq!(got, 800);
    assert_eq!(n.allocations, 0, "{n:?}");
}
