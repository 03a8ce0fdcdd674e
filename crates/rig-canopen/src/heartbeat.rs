//! Heartbeat: producer (object 0x1017) and consumer (object 0x1016 style entries).

use crate::cob::{self, NodeId};
use crate::nmt::NmtState;
use crate::{frame, CanFrame, CanOpenError};

/// Encodes a heartbeat frame of `node` in `state`. RT-safe.
pub fn encode_heartbeat(node: NodeId, state: NmtState) -> CanFrame {
    frame(cob::heartbeat(node), &[state.heartbeat_byte()])
}

/// Decodes a heartbeat or boot-up frame (0x701..=0x77F, one byte) into (node, state). RT-safe.
pub fn decode_heartbeat(f: &CanFrame) -> Result<(u8, NmtState), CanOpenError> {
    if !f.is_classic_data() {
        return Err(CanOpenError::UnexpectedFrameKind);
    }
    let id = f.id();
    if !(0x701..=0x77F).contains(&id) {
        return Err(CanOpenError::UnexpectedCobId(id));
    }
    let d = f.data();
    if d.len() != 1 {
        return Err(CanOpenError::WrongLength {
            expected: 1,
            got: d.len(),
        });
    }
    // The range check above keeps this in 1..=127.
    let node = (id & 0x7F) as u8;
    Ok((node, NmtState::from_heartbeat_byte(d[0])?))
}

/// Sends this node's heartbeat every `period_ms` (object 0x1017; 0 = off).
#[derive(Clone, Debug)]
pub struct HeartbeatProducer {
    node: NodeId,
    period_ms: u16,
    next_due_us: Option<u64>,
}

impl HeartbeatProducer {
    /// A producer for `node`; the first heartbeat goes out one period after the first poll
    /// (the boot-up frame precedes it).
    pub fn new(node: NodeId, period_ms: u16) -> Self {
        HeartbeatProducer {
            node,
            period_ms,
            next_due_us: None,
        }
    }
    /// The period in ms (0 = off). RT-safe.
    pub fn period_ms(&self) -> u16 {
        self.period_ms
    }
    /// Changes the period (after an SDO write of 0x1017) and restarts the timing. RT-safe.
    pub fn set_period_ms(&mut self, period_ms: u16) {
        self.period_ms = period_ms;
        self.next_due_us = None;
    }
    /// Restarts the timing, e.g. after a reset and boot-up. RT-safe.
    pub fn restart(&mut self) {
        self.next_due_us = None;
    }

    /// Returns a heartbeat frame when one is due. Nothing while the period is 0 or the node is
    /// Initialising (its boot-up frame comes from [`crate::nmt::NmtSlave::boot`]). A late
    /// call sends one frame and re-phases, it never bursts. RT-safe.
    pub fn poll(&mut self, now_us: u64, state: NmtState) -> Option<CanFrame> {
        if self.period_ms == 0 || state == NmtState::Initialising {
            return None;
        }
        let period_us = u64::from(self.period_ms) * 1000;
        let due = match self.next_due_us {
            Some(d) => d,
            None => {
                self.next_due_us = Some(now_us.saturating_add(period_us));
                return None;
            }
        };
        if now_us < due {
            return None;
        }
        let mut next = due.saturating_add(period_us);
        if next <= now_us {
            next = now_us.saturating_add(period_us);
        }
        self.next_due_us = Some(next);
        Some(encode_heartbeat(self.node, state))
    }
}

/// Most nodes one [`HeartbeatConsumer`] monitors.
pub const CONSUMER_CAPACITY: usize = 16;

#[derive(Clone, Copy, Debug)]
struct Monitored {
    node: u8,
    timeout_us: u64,
    last_seen_us: Option<u64>,
    state: Option<NmtState>,
    timed_out: bool,
}

/// Monitors the heartbeats of up to [`CONSUMER_CAPACITY`] nodes.
///
/// As in CiA 301, monitoring of a node starts with its first heartbeat (or with
/// [`HeartbeatConsumer::arm`], to also catch a node that never appears). A loss is reported
/// once; hearing the node again re-arms it.
#[derive(Clone, Debug)]
pub struct HeartbeatConsumer {
    entries: [Option<Monitored>; CONSUMER_CAPACITY],
}

impl Default for HeartbeatConsumer {
    fn default() -> Self {
        Self::new()
    }
}

/// Nodes that timed out in one [`HeartbeatConsumer::check`] call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TimedOut {
    nodes: [u8; CONSUMER_CAPACITY],
    len: usize,
}

impl TimedOut {
    /// The node ids. RT-safe.
    pub fn as_slice(&self) -> &[u8] {
        &self.nodes[..self.len]
    }
    /// True when no node timed out. RT-safe.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// Number of nodes. RT-safe.
    pub fn len(&self) -> usize {
        self.len
    }
    /// Iterates over the node ids. RT-safe.
    pub fn iter(&self) -> impl Iterator<Item = u8> + '_ {
        self.as_slice().iter().copied()
    }
}

impl HeartbeatConsumer {
    /// An empty consumer.
    pub fn new() -> Self {
        HeartbeatConsumer {
            entries: [None; CONSUMER_CAPACITY],
        }
    }

    /// Monitors `node` with `timeout_ms` (replacing an existing entry for it; 0 disables the
    /// timeout but still tracks the state). RT-safe.
    pub fn add(&mut self, node: NodeId, timeout_ms: u16) -> Result<(), CanOpenError> {
        let m = Monitored {
            node: node.get(),
            timeout_us: u64::from(timeout_ms) * 1000,
            last_seen_us: None,
            state: None,
            timed_out: false,
        };
        if let Some(e) = self.find_mut(node.get()) {
            *e = m;
            return Ok(());
        }
        match self.entries.iter_mut().find(|e| e.is_none()) {
            Some(slot) => {
                *slot = Some(m);
                Ok(())
            }
            None => Err(CanOpenError::Capacity("heartbeat consumer table full")),
        }
    }

    /// Stops monitoring `node`. RT-safe.
    pub fn remove(&mut self, node: NodeId) {
        for e in self.entries.iter_mut() {
            if e.is_some_and(|m| m.node == node.get()) {
                *e = None;
            }
        }
    }

    /// Starts the timeout of every monitored node not heard yet at `now_us`, so that a node
    /// that never sends is reported too. RT-safe.
    pub fn arm(&mut self, now_us: u64) {
        for m in self.entries.iter_mut().flatten() {
            if m.last_seen_us.is_none() {
                m.last_seen_us = Some(now_us);
            }
        }
    }

    /// Starts every monitored node's timeout afresh at `now_us`, heard or not, and clears
    /// earlier timeouts: for a change of time base (a lockstep master supervises bring-up on
    /// wall time, then on cycle time, while a lockstep plant's heartbeat timer only runs from
    /// its first SYNC). The states heard stay. RT-safe.
    pub fn restart(&mut self, now_us: u64) {
        for m in self.entries.iter_mut().flatten() {
            m.last_seen_us = Some(now_us);
            m.timed_out = false;
        }
    }

    fn find_mut(&mut self, node: u8) -> Option<&mut Monitored> {
        self.entries.iter_mut().flatten().find(|m| m.node == node)
    }

    /// Processes a frame. Returns (node, state) for any valid heartbeat or boot-up frame
    /// (boot-up: [`NmtState::Initialising`]), monitored or not; `None` for other frames.
    /// RT-safe.
    pub fn on_frame(&mut self, f: &CanFrame, now_us: u64) -> Option<(u8, NmtState)> {
        let (node, state) = decode_heartbeat(f).ok()?;
        if let Some(m) = self.find_mut(node) {
            m.last_seen_us = Some(now_us);
            m.state = Some(state);
            m.timed_out = false;
        }
        Some((node, state))
    }

    /// Last state heard from `node`. RT-safe.
    pub fn state_of(&self, node: u8) -> Option<NmtState> {
        self.entries
            .iter()
            .flatten()
            .find(|m| m.node == node)
            .and_then(|m| m.state)
    }

    /// True while `node` is monitored, has been heard and has not timed out. RT-safe.
    pub fn is_alive(&self, node: u8) -> bool {
        self.entries
            .iter()
            .flatten()
            .any(|m| m.node == node && m.state.is_some() && !m.timed_out)
    }

    /// Nodes whose heartbeat is overdue at `now_us`; each loss is reported once. RT-safe.
    pub fn check(&mut self, now_us: u64) -> TimedOut {
        let mut out = TimedOut {
            nodes: [0; CONSUMER_CAPACITY],
            len: 0,
        };
        for m in self.entries.iter_mut().flatten() {
            let Some(last) = m.last_seen_us else { continue };
            if m.timed_out || m.timeout_us == 0 {
                continue;
            }
            if now_us.saturating_sub(last) > m.timeout_us {
                m.timed_out = true;
                // At most CONSUMER_CAPACITY entries exist, so this always fits.
                if let Some(slot) = out.nodes.get_mut(out.len) {
                    *slot = m.node;
                    out.len += 1;
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::Rng;

    fn n(id: u8) -> NodeId {
        NodeId::new(id).unwrap()
    }

    #[test]
    fn codec() {
        let f = encode_heartbeat(n(9), NmtState::Operational);
        assert_eq!((f.id(), f.data()), (0x709, &[5u8][..]));
        assert_eq!(decode_heartbeat(&f).unwrap(), (9, NmtState::Operational));
        assert!(decode_heartbeat(&CanFrame::new(0x700, &[5]).unwrap()).is_err());
        assert!(decode_heartbeat(&CanFrame::new(0x709, &[]).unwrap()).is_err());
        assert!(decode_heartbeat(&CanFrame::new(0x709, &[5, 0]).unwrap()).is_err());
        assert!(decode_heartbeat(&CanFrame::new(0x709, &[0x33]).unwrap()).is_err());
        assert!(decode_heartbeat(&CanFrame::new(0x7E5, &[0]).unwrap()).is_err());
    }

    #[test]
    fn producer_period_and_off() {
        let mut p = HeartbeatProducer::new(n(2), 100);
        let op = NmtState::Operational;
        assert!(p.poll(0, op).is_none()); // starts the timing
        assert!(p.poll(99_999, op).is_none());
        let f = p.poll(100_000, op).unwrap();
        assert_eq!((f.id(), f.data()), (0x702, &[5u8][..]));
        assert!(p.poll(150_000, op).is_none());
        assert_eq!(
            p.poll(200_000, NmtState::PreOperational).unwrap().data(),
            &[0x7F]
        );
        assert!(p.poll(300_000, NmtState::Initialising).is_none());
        p.set_period_ms(0);
        assert!(p.poll(1_000_000, op).is_none());
        assert!(p.poll(9_000_000, op).is_none());
        p.set_period_ms(10);
        assert!(p.poll(9_000_000, op).is_none());
        assert!(p.poll(9_010_000, op).is_some());
    }

    #[test]
    fn consumer_times_out_once_per_loss() {
        let mut c = HeartbeatConsumer::new();
        c.add(n(4), 150).unwrap();
        // Not heard yet and not armed: no timeout.
        assert!(c.check(10_000_000).is_empty());
        let hb = encode_heartbeat(n(4), NmtState::Operational);
        assert_eq!(
            c.on_frame(&hb, 10_000_000),
            Some((4, NmtState::Operational))
        );
        assert!(c.is_alive(4));
        assert!(c.check(10_150_000).is_empty());
        assert_eq!(c.check(10_150_001).as_slice(), &[4]);
        assert!(!c.is_alive(4));
        // Reported once only.
        assert!(c.check(10_300_000).is_empty());
        assert!(c.check(20_000_000).is_empty());
        // Heard again: re-armed, a second loss is reported again.
        c.on_frame(&hb, 20_000_000);
        assert!(c.is_alive(4));
        assert!(c.check(20_100_000).is_empty());
        assert_eq!(c.check(20_200_000).iter().collect::<Vec<_>>(), vec![4]);
        assert!(c.check(20_300_000).is_empty());
    }

    #[test]
    fn consumer_restart_starts_every_timeout_afresh() {
        let mut c = HeartbeatConsumer::new();
        c.add(n(1), 100).unwrap();
        c.add(n(2), 100).unwrap();
        // Node 1 heard long ago (a boot-up), node 2 never; node 1 already reported lost.
        c.on_frame(&CanFrame::new(0x701, &[0]).unwrap(), 0);
        assert_eq!(c.check(500_000).as_slice(), &[1]);
        c.restart(1_000_000);
        // Neither is overdue before a full timeout from the restart; then both are reported.
        assert!(c.check(1_100_000).is_empty());
        assert_eq!(c.check(1_100_001).as_slice(), &[1, 2]);
        // The state heard stays (node 2 was never heard: not alive).
        assert_eq!(c.state_of(1), Some(NmtState::Initialising));
        assert!(!c.is_alive(2));
    }

    #[test]
    fn consumer_arm_catches_silent_node_and_boot_up() {
        let mut c = HeartbeatConsumer::new();
        c.add(n(1), 100).unwrap();
        c.add(n(2), 100).unwrap();
        c.arm(0);
        let boot = CanFrame::new(0x702, &[0]).unwrap();
        assert_eq!(c.on_frame(&boot, 50_000), Some((2, NmtState::Initialising)));
        assert_eq!(c.state_of(2), Some(NmtState::Initialising));
        assert_eq!(c.check(100_001).as_slice(), &[1]);
        assert_eq!(c.check(150_001).as_slice(), &[2]);
        // Unmonitored nodes are reported by on_frame but never time out.
        assert_eq!(
            c.on_frame(&CanFrame::new(0x77F, &[4]).unwrap(), 0),
            Some((127, NmtState::Stopped))
        );
        assert!(c.check(u64::MAX).is_empty());
    }

    #[test]
    fn consumer_capacity_and_replace() {
        let mut c = HeartbeatConsumer::new();
        for id in 1..=16 {
            c.add(n(id), 100).unwrap();
        }
        assert!(c.add(n(17), 100).is_err());
        c.add(n(16), 500).unwrap(); // replace is fine when full
        c.remove(n(1));
        c.add(n(17), 100).unwrap();
    }

    #[test]
    fn fuzz_no_panic() {
        let mut rng = Rng(99);
        let mut c = HeartbeatConsumer::new();
        c.add(n(5), 10).unwrap();
        for i in 0..20_000u64 {
            let id = 0x700 + rng.below(0x100) as u16;
            let len = rng.below(9) as usize;
            let d = rng.next_u64().to_le_bytes();
            let f = CanFrame::new(id, &d[..len]).unwrap();
            let _ = c.on_frame(&f, i * 1000);
            let _ = c.check(i * 1000);
        }
    }
}
