//! A fixed-capacity list of frames to send, so that the cycle never allocates.

use crate::CanFrame;

/// Most frames one cycle queues.
pub const OUTBOX_CAPACITY: usize = 64;

/// Frames queued for sending, in order.
#[derive(Clone)]
pub struct Outbox {
    frames: [Option<CanFrame>; OUTBOX_CAPACITY],
    len: usize,
    overflowed: u64,
}

impl Default for Outbox {
    fn default() -> Self {
        Self {
            frames: [None; OUTBOX_CAPACITY],
            len: 0,
            overflowed: 0,
        }
    }
}

// Only the queued frames: the rest of the array is stale.
impl std::fmt::Debug for Outbox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Outbox")
            .field("frames", &&self.frames[..self.len])
            .field("overflowed", &self.overflowed)
            .finish()
    }
}

impl Outbox {
    /// Queues a frame; a full outbox counts an overflow. RT-safe.
    pub fn push(&mut self, f: CanFrame) {
        if self.len < OUTBOX_CAPACITY {
            self.frames[self.len] = Some(f);
            self.len += 1;
        } else {
            self.overflowed += 1;
        }
    }
    /// Queued frames in order. RT-safe.
    pub fn iter(&self) -> impl Iterator<Item = &CanFrame> {
        self.frames[..self.len].iter().flatten()
    }
    /// Number of queued frames.
    pub fn len(&self) -> usize {
        self.len
    }
    /// True when nothing is queued.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// Empties the outbox. RT-safe.
    pub fn clear(&mut self) {
        self.len = 0;
    }
    /// Frames dropped because the outbox was full.
    pub fn overflowed(&self) -> u64 {
        self.overflowed
    }
}
