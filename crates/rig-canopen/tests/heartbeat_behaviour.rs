//! Heartbeat producer and consumer behaviour that mutation testing found unpinned
//! (issue 33): consumer removal among several entries, producer restart, late polls.

use rig_can::CanFrame;
use rig_canopen::heartbeat::{encode_heartbeat, HeartbeatConsumer, HeartbeatProducer};
use rig_canopen::nmt::NmtState;
use rig_canopen::NodeId;

fn n(id: u8) -> NodeId {
    NodeId::new(id).expect("valid node id")
}

const OP: NmtState = NmtState::Operational;

#[test]
fn removing_one_node_keeps_the_others_monitored() {
    let mut c = HeartbeatConsumer::new();
    for id in [1, 2, 3] {
        c.add(n(id), 100).unwrap();
    }
    for id in [1, 2, 3] {
        c.on_frame(&encode_heartbeat(n(id), OP), 0);
    }
    c.remove(n(2));
    // The removed node is no longer tracked; the others still are.
    assert!(!c.is_alive(2));
    assert_eq!(c.state_of(2), None);
    assert!(c.is_alive(1) && c.is_alive(3));
    assert_eq!(c.state_of(1), Some(OP));
    // Only the remaining nodes time out.
    assert_eq!(c.check(100_001).as_slice(), &[1, 3]);
    // A heartbeat of the removed node is decoded but does not re-monitor it.
    c.on_frame(&encode_heartbeat(n(2), OP), 200_000);
    assert!(!c.is_alive(2));
    assert!(c.check(10_000_000).is_empty());
}

#[test]
fn removal_frees_exactly_one_slot() {
    let mut c = HeartbeatConsumer::new();
    for id in 1..=16 {
        c.add(n(id), 100).unwrap();
    }
    c.remove(n(5));
    c.add(n(20), 100).unwrap();
    // Only one slot was freed.
    assert!(c.add(n(21), 100).is_err());
    // Removing a node that is not monitored frees nothing.
    c.remove(n(99));
    assert!(c.add(n(21), 100).is_err());
}

#[test]
fn re_adding_a_node_replaces_its_entry_and_timeout() {
    let mut c = HeartbeatConsumer::new();
    c.add(n(1), 100).unwrap();
    c.add(n(2), 100).unwrap();
    c.on_frame(&encode_heartbeat(n(1), OP), 0);
    c.on_frame(&encode_heartbeat(n(2), OP), 0);
    // A rewrite of node 1's entry: new timeout, not heard yet.
    c.add(n(1), 300).unwrap();
    assert_eq!(c.state_of(1), None);
    assert!(!c.is_alive(1));
    assert!(c.is_alive(2));
    c.on_frame(&encode_heartbeat(n(1), OP), 0);
    assert_eq!(c.check(100_001).as_slice(), &[2]);
    assert!(c.check(300_000).is_empty());
    assert_eq!(c.check(300_001).as_slice(), &[1]);
}

#[test]
fn timeout_zero_tracks_state_but_never_times_out() {
    let mut c = HeartbeatConsumer::new();
    c.add(n(3), 0).unwrap();
    c.on_frame(&encode_heartbeat(n(3), NmtState::PreOperational), 5);
    assert_eq!(c.state_of(3), Some(NmtState::PreOperational));
    assert!(c.check(u64::MAX).is_empty());
    assert!(c.is_alive(3));
}

#[test]
fn consumer_ignores_frames_that_are_not_heartbeats() {
    let mut c = HeartbeatConsumer::new();
    c.add(n(4), 100).unwrap();
    c.on_frame(&encode_heartbeat(n(4), OP), 0);
    // A wrong length or a foreign id does not refresh node 4.
    assert_eq!(
        c.on_frame(&CanFrame::new(0x704, &[5, 0]).unwrap(), 90_000),
        None
    );
    assert_eq!(
        c.on_frame(&CanFrame::new(0x604, &[5]).unwrap(), 90_000),
        None
    );
    assert_eq!(c.check(100_001).as_slice(), &[4]);
}

#[test]
fn producer_restart_waits_a_full_period_again() {
    let mut p = HeartbeatProducer::new(n(2), 100);
    assert!(p.poll(0, OP).is_none());
    assert!(p.poll(100_000, OP).is_some());
    // A reset at 150 ms: the boot-up frame goes out elsewhere; the next heartbeat is one
    // period after the first poll that follows, not at the old phase (200 ms).
    p.restart();
    assert!(p.poll(150_000, OP).is_none());
    assert!(p.poll(200_000, OP).is_none());
    assert!(p.poll(249_999, OP).is_none());
    assert!(p.poll(250_000, OP).is_some());
    assert!(p.poll(349_999, OP).is_none());
    assert!(p.poll(350_000, OP).is_some());
}

#[test]
fn late_poll_sends_once_and_re_phases_never_bursts() {
    let mut p = HeartbeatProducer::new(n(7), 100);
    assert!(p.poll(0, OP).is_none());
    // 3.5 periods late: one frame, then the next a full period later.
    let f = p.poll(450_000, OP).expect("due");
    assert_eq!((f.id(), f.data()), (0x707, &[5u8][..]));
    for t in [450_000, 450_001, 500_000, 549_999] {
        assert!(p.poll(t, OP).is_none(), "burst at {t}");
    }
    assert!(p.poll(550_000, OP).is_some());
    // Exactly one period late (next due == now): still one frame only.
    assert!(p.poll(750_000, OP).is_some());
    assert!(p.poll(750_000, OP).is_none());
    assert!(p.poll(849_999, OP).is_none());
    assert!(p.poll(850_000, OP).is_some());
}

#[test]
fn slightly_late_poll_keeps_the_phase() {
    let mut p = HeartbeatProducer::new(n(7), 100);
    assert!(p.poll(0, OP).is_none());
    // 30 ms late but within the period: the next stays on the 100 ms grid.
    assert!(p.poll(130_000, OP).is_some());
    assert!(p.poll(199_999, OP).is_none());
    assert!(p.poll(200_000, OP).is_some());
}

#[test]
fn producer_period_getter_and_change() {
    let mut p = HeartbeatProducer::new(n(1), 20);
    assert_eq!(p.period_ms(), 20);
    assert!(p.poll(0, OP).is_none());
    p.set_period_ms(50);
    assert_eq!(p.period_ms(), 50);
    // The change restarts the timing: nothing at the old 20 ms due time.
    assert!(p.poll(20_000, OP).is_none());
    assert!(p.poll(69_999, OP).is_none());
    assert!(p.poll(70_000, OP).is_some());
}

#[test]
fn the_timed_out_set_reports_its_size() {
    let mut c = HeartbeatConsumer::new();
    c.add(n(1), 10).unwrap();
    c.add(n(2), 10).unwrap();
    c.arm(0);
    let none = c.check(10_000);
    assert!(none.is_empty());
    assert_eq!(none.len(), 0);
    let lost = c.check(10_001);
    assert!(!lost.is_empty());
    assert_eq!(lost.len(), 2);
    assert_eq!(lost.iter().collect::<Vec<_>>(), [1, 2]);
}
