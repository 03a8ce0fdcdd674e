//! SYNC: codec and producer.

use crate::{cob, frame, CanFrame, CanOpenError};

/// Largest SYNC counter value (and overflow value) CiA 301 allows.
pub const MAX_COUNTER: u8 = 240;

/// Encodes a SYNC frame: no payload, or a one-byte counter. A counter outside 1..=240 is
/// clamped into that range. RT-safe.
pub fn encode_sync(counter: Option<u8>) -> CanFrame {
    match counter {
        None => frame(cob::SYNC, &[]),
        Some(c) => frame(cob::SYNC, &[c.clamp(1, MAX_COUNTER)]),
    }
}

/// Decodes a SYNC frame (COB-ID 0x080) into its counter, if it has one. RT-safe.
pub fn decode_sync(f: &CanFrame) -> Result<Option<u8>, CanOpenError> {
    decode_sync_with_cob(f, u32::from(cob::SYNC))
}

/// Like [`decode_sync`] for a SYNC COB-ID configured in 0x1005 (bits 0..10). RT-safe.
pub fn decode_sync_with_cob(f: &CanFrame, cob_id: u32) -> Result<Option<u8>, CanOpenError> {
    if !f.is_classic_data() {
        return Err(CanOpenError::UnexpectedFrameKind);
    }
    if f.id() != cob_id & 0x7FF {
        return Err(CanOpenError::UnexpectedCobId(f.id()));
    }
    match f.data() {
        [] => Ok(None),
        [c] if (1..=MAX_COUNTER).contains(c) => Ok(Some(*c)),
        [c] => Err(CanOpenError::InvalidSyncCounter(*c)),
        d => Err(CanOpenError::WrongLength {
            expected: 1,
            got: d.len(),
        }),
    }
}

/// Produces SYNC frames, with a counter when the overflow value (object 0x1019) is 2..=240.
#[derive(Clone, Debug)]
pub struct SyncProducer {
    overflow: u8,
    counter: u8,
    period_us: u64,
    next_due_us: Option<u64>,
}

impl SyncProducer {
    /// `overflow` 0 means no counter; 2..=240 makes the counter run 1..=overflow. Other values
    /// are reserved by CiA 301 and rejected. `period_us` is used by [`SyncProducer::poll`]
    /// (0 = only [`SyncProducer::next_frame`]).
    pub fn new(overflow: u8, period_us: u64) -> Result<Self, CanOpenError> {
        if overflow == 1 || overflow > MAX_COUNTER {
            return Err(CanOpenError::InvalidSyncCounter(overflow));
        }
        Ok(SyncProducer {
            overflow,
            counter: 0,
            period_us,
            next_due_us: None,
        })
    }

    /// The counter value of the last frame sent (0 before the first or without counter).
    /// RT-safe.
    pub fn counter(&self) -> u8 {
        self.counter
    }

    /// Restarts the counter at 1 (as after an NMT reset). RT-safe.
    pub fn reset(&mut self) {
        self.counter = 0;
        self.next_due_us = None;
    }

    /// The next SYNC frame, advancing the counter. For a caller that times SYNC itself.
    /// RT-safe.
    pub fn next_frame(&mut self) -> CanFrame {
        if self.overflow == 0 {
            return encode_sync(None);
        }
        self.counter = if self.counter >= self.overflow {
            1
        } else {
            self.counter + 1
        };
        encode_sync(Some(self.counter))
    }

    /// Returns a SYNC frame when one is due (the first at the first call, then every
    /// `period_us`). A late call sends one frame and re-phases, it never bursts. RT-safe.
    pub fn poll(&mut self, now_us: u64) -> Option<CanFrame> {
        if self.period_us == 0 {
            return None;
        }
        let due = self.next_due_us.unwrap_or(now_us);
        if now_us < due {
            return None;
        }
        let mut next = due.saturating_add(self.period_us);
        if next <= now_us {
            next = now_us.saturating_add(self.period_us);
        }
        self.next_due_us = Some(next);
        Some(self.next_frame())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codec() {
        let f = encode_sync(None);
        assert_eq!((f.id(), f.len()), (0x80, 0));
        assert_eq!(decode_sync(&f).unwrap(), None);
        let f = encode_sync(Some(17));
        assert_eq!(f.data(), &[17]);
        assert_eq!(decode_sync(&f).unwrap(), Some(17));
        assert_eq!(encode_sync(Some(0)).data(), &[1]);
        assert_eq!(encode_sync(Some(250)).data(), &[240]);
        assert!(decode_sync(&CanFrame::new(0x80, &[0]).unwrap()).is_err());
        assert!(decode_sync(&CanFrame::new(0x80, &[241]).unwrap()).is_err());
        assert!(decode_sync(&CanFrame::new(0x80, &[1, 2]).unwrap()).is_err());
        assert!(decode_sync(&CanFrame::new(0x81, &[]).unwrap()).is_err());
        assert!(decode_sync(&CanFrame::new_remote(0x80, 0).unwrap()).is_err());
        assert_eq!(
            decode_sync_with_cob(&CanFrame::new(0x90, &[]).unwrap(), 0x4000_0090).unwrap(),
            None
        );
    }

    #[test]
    fn producer_counter_wraps_at_overflow() {
        assert!(SyncProducer::new(1, 0).is_err());
        assert!(SyncProducer::new(241, 0).is_err());
        let mut p = SyncProducer::new(3, 0).unwrap();
        let seq: Vec<u8> = (0..7).map(|_| p.next_frame().data()[0]).collect();
        assert_eq!(seq, [1, 2, 3, 1, 2, 3, 1]);
        let mut p = SyncProducer::new(0, 0).unwrap();
        assert!(p.next_frame().is_empty());
    }

    #[test]
    fn producer_poll_period() {
        let mut p = SyncProducer::new(0, 1000).unwrap();
        assert!(p.poll(5).is_some());
        assert!(p.poll(500).is_none());
        assert!(p.poll(1004).is_none());
        assert!(p.poll(1005).is_some());
        // Very late: one frame, then re-phased.
        assert!(p.poll(10_000).is_some());
        assert!(p.poll(10_500).is_none());
        assert!(p.poll(11_000).is_some());
    }
}
