//! SYNC producer behaviour that mutation testing found unpinned (issue 33): the counter the
//! producer reports and its restart after an NMT reset.

use rig_canopen::sync::{decode_sync, SyncProducer};

/// The counter byte of the next frame.
fn next_counter(p: &mut SyncProducer) -> u8 {
    let f = p.next_frame();
    decode_sync(&f)
        .expect("the producer sends valid SYNC frames")
        .expect("a counter is configured")
}

#[test]
fn counter_reports_the_value_of_the_last_frame_sent() {
    let mut p = SyncProducer::new(4, 0).expect("overflow 4 is valid");
    // Before the first frame: 0 (CiA 301: the first SYNC after a reset carries 1).
    assert_eq!(p.counter(), 0);
    for want in [1u8, 2, 3, 4, 1, 2] {
        assert_eq!(next_counter(&mut p), want);
        assert_eq!(p.counter(), want);
    }
    // Without a counter (overflow 0) the reported value stays 0.
    let mut p = SyncProducer::new(0, 0).expect("overflow 0 is valid");
    assert!(p.next_frame().is_empty());
    assert_eq!(p.counter(), 0);
}

#[test]
fn reset_restarts_the_counter_at_one_and_the_period_at_the_next_poll() {
    let mut p = SyncProducer::new(240, 1000).expect("valid");
    for _ in 0..5 {
        p.next_frame();
    }
    assert_eq!(p.counter(), 5);
    p.reset();
    assert_eq!(p.counter(), 0);
    assert_eq!(next_counter(&mut p), 1);

    // The periodic schedule restarts too: after a reset the next poll sends at once,
    // whatever the old schedule said.
    let mut p = SyncProducer::new(0, 1000).expect("valid");
    assert!(p.poll(0).is_some());
    assert!(p.poll(500).is_none());
    p.reset();
    assert!(
        p.poll(500).is_some(),
        "a reset re-phases the period at the next poll"
    );
    assert!(p.poll(1499).is_none());
    assert!(p.poll(1500).is_some());
}

#[test]
fn counter_wraps_at_the_largest_overflow_value() {
    let mut p = SyncProducer::new(240, 0).expect("valid");
    // Bounded: 240 frames, then the wrap.
    for want in 1..=240u8 {
        assert_eq!(next_counter(&mut p), want);
    }
    assert_eq!(next_counter(&mut p), 1);
}
