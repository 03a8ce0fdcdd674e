//! The shared-memory bus's medium, sans I/O: a multi-producer broadcast ring of frame slots
//! with sequence numbers, over memory that the caller provides (a mapped file for
//! [`super::ShmBus`], heap memory in the tests).
//!
//! A sender reserves the next sequence number with one `fetch_add` on `tail` (that is the
//! bus's arbitration: one total order of frames for every node) and writes the slot
//! `seq % capacity` under a per-slot seqlock stamp: `(seq + 1) | BUSY` while writing, `seq + 1`
//! once published. Every reader keeps its own cursor and reads without writing to the ring,
//! so readers never slow senders and a sender never waits: a reader that falls a whole ring
//! behind loses the overwritten frames and counts them (a bounded queue's overflow).
//!
//! A sender that dies between reserving and publishing would leave a hole that readers wait
//! on; [`Ring::poll`] reports it as [`Poll::Pending`] with the time it was first seen, and the
//! caller skips it after [`STALE_RESERVATION_NS`].
//!
//! All shared fields are atomics, so a racing or hostile writer can produce wrong frames
//! (rejected by validation) but no undefined behaviour.

use std::sync::atomic::{fence, AtomicU32, AtomicU64, Ordering};

use crate::frame::FD_MAX_LEN;
use crate::CanFrame;

/// `"RIGCANSH"`: marks an initialised segment.
pub const MAGIC: u64 = u64::from_be_bytes(*b"RIGCANSH");
/// Layout version; a segment of another version is re-created or refused.
pub const VERSION: u32 = 1;
/// Slots of a segment (a power of two): frames a reader may fall behind before it loses some.
pub const DEFAULT_CAPACITY: u32 = 4096;
/// A reservation not published after this long (ns) is taken for a dead sender's and skipped.
/// Far above any preemption of the few stores a publish takes, even on a loaded machine.
pub const STALE_RESERVATION_NS: u64 = 500_000_000;

const BUSY: u64 = 1 << 63;
const F_EXTENDED: u64 = 1;
const F_REMOTE: u64 = 2;
const F_ERROR: u64 = 4;
const F_FD: u64 = 8;

/// The segment's header. `tail` and the wake-up words sit on cache lines of their own, so
/// that polling readers and the futex do not share a line with the constants.
#[repr(C, align(64))]
#[derive(Debug)]
pub struct Header {
    /// [`MAGIC`], written last when the segment is initialised.
    pub magic: AtomicU64,
    /// [`VERSION`].
    pub version: AtomicU32,
    /// Number of slots (a power of two).
    pub capacity: AtomicU32,
    /// Next node id to hand out (ids start at 1; 0 marks no sender).
    pub next_node: AtomicU64,
    _pad0: [u64; 5],
    /// Next sequence number to reserve.
    pub tail: AtomicU64,
    _pad1: [u64; 7],
    /// Futex word: bumped by a sender that saw waiters.
    pub wake: AtomicU32,
    /// Readers inside (or about to enter) a futex wait.
    pub waiters: AtomicU32,
    _pad2: [u64; 15],
}

impl Header {
    /// A zeroed header (what a fresh mapping holds).
    pub fn zeroed() -> Self {
        Self {
            magic: AtomicU64::new(0),
            version: AtomicU32::new(0),
            capacity: AtomicU32::new(0),
            next_node: AtomicU64::new(0),
            _pad0: [0; 5],
            tail: AtomicU64::new(0),
            _pad1: [0; 7],
            wake: AtomicU32::new(0),
            waiters: AtomicU32::new(0),
            _pad2: [0; 15],
        }
    }
}

/// One frame slot: the stamp, the sender, the frame and its send time, in atomics.
#[repr(C, align(128))]
#[derive(Debug, Default)]
pub struct Slot {
    stamp: AtomicU64,
    sender: AtomicU64,
    /// id (bits 0-31), flags (32-39), len (40-47).
    meta: AtomicU64,
    timestamp_ns: AtomicU64,
    data: [AtomicU64; FD_MAX_LEN / 8],
}

// The slots follow the header in the mapping: it must keep them aligned.
const _: () = assert!(std::mem::size_of::<Header>().is_multiple_of(std::mem::align_of::<Slot>()));
const _: () = assert!(std::mem::size_of::<Slot>() == 128);

/// Bytes a segment of `capacity` slots needs.
pub fn segment_len(capacity: u32) -> usize {
    std::mem::size_of::<Header>() + capacity as usize * std::mem::size_of::<Slot>()
}

/// What [`Ring::poll`] found at a cursor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Poll {
    /// Nothing sent at or after the cursor yet.
    Empty,
    /// The frame at the cursor (advance by one). `frame` is `None` when the slot did not hold
    /// a valid frame (counted as rejected).
    Frame {
        /// Node that sent it.
        sender: u64,
        /// The frame, if valid.
        frame: Option<CanFrame>,
        /// Send time on the sender's clock.
        timestamp_ns: u64,
    },
    /// The cursor's slot is reserved by a sender that has not published it yet.
    Pending,
    /// The cursor's frames were overwritten: continue at `resume`; `resume - cursor` frames
    /// were lost.
    Lapped {
        /// Where to continue.
        resume: u64,
    },
}

/// A view of a ring: the header and its slots.
#[derive(Clone, Copy, Debug)]
pub struct Ring<'a> {
    header: &'a Header,
    slots: &'a [Slot],
    mask: u64,
}

impl<'a> Ring<'a> {
    /// A view over `slots` (length a power of two, at least 2). `None` otherwise.
    pub fn new(header: &'a Header, slots: &'a [Slot]) -> Option<Self> {
        let n = slots.len();
        if n < 2 || !n.is_power_of_two() {
            return None;
        }
        Some(Self {
            header,
            slots,
            mask: n as u64 - 1,
        })
    }

    /// The header.
    pub fn header(&self) -> &'a Header {
        self.header
    }

    /// Writes a fresh header for these slots (the caller holds the segment exclusively) and
    /// clears every slot.
    pub fn initialise(&self) {
        let h = self.header;
        h.magic.store(0, Ordering::Relaxed);
        for s in self.slots {
            s.stamp.store(0, Ordering::Relaxed);
        }
        h.version.store(VERSION, Ordering::Relaxed);
        h.capacity.store(self.slots.len() as u32, Ordering::Relaxed);
        h.next_node.store(1, Ordering::Relaxed);
        h.tail.store(0, Ordering::Relaxed);
        h.wake.store(0, Ordering::Relaxed);
        h.waiters.store(0, Ordering::Relaxed);
        h.magic.store(MAGIC, Ordering::Release);
    }

    /// Checks a header written by another process: magic, version, capacity.
    pub fn check(&self) -> Result<(), &'static str> {
        let h = self.header;
        if h.magic.load(Ordering::Acquire) != MAGIC {
            return Err("not an initialised rig-can shared-memory segment");
        }
        if h.version.load(Ordering::Relaxed) != VERSION {
            return Err("segment layout of another version");
        }
        if h.capacity.load(Ordering::Relaxed) as usize != self.slots.len() {
            return Err("segment of another capacity");
        }
        Ok(())
    }

    /// A new node id (never 0).
    pub fn join(&self) -> u64 {
        self.header.next_node.fetch_add(1, Ordering::Relaxed).max(1)
    }

    /// The next sequence number to be sent: a new reader's cursor (it sees only later frames).
    pub fn tail(&self) -> u64 {
        self.header.tail.load(Ordering::Acquire)
    }

    /// Publishes one frame from `sender`. Returns true when a reader may be asleep on the
    /// futex (the caller then wakes it). Never waits; RT-safe (a few atomic stores).
    pub fn publish(&self, sender: u64, frame: &CanFrame, timestamp_ns: u64) -> bool {
        let seq = self.header.tail.fetch_add(1, Ordering::AcqRel);
        let slot = &self.slots[(seq & self.mask) as usize];
        slot.stamp
            .store((seq.wrapping_add(1)) | BUSY, Ordering::Relaxed);
        // Readers that see a field below also see BUSY (seqlock write side).
        fence(Ordering::Release);
        let mut flags = 0;
        if frame.is_extended() {
            flags |= F_EXTENDED;
        }
        if frame.is_remote() {
            flags |= F_REMOTE;
        }
        if frame.is_error() {
            flags |= F_ERROR;
        }
        if frame.is_fd() {
            flags |= F_FD;
        }
        let meta = u64::from(frame.id()) | flags << 32 | (frame.len() as u64) << 40;
        slot.sender.store(sender, Ordering::Relaxed);
        slot.meta.store(meta, Ordering::Relaxed);
        slot.timestamp_ns.store(timestamp_ns, Ordering::Relaxed);
        let mut bytes = [0u8; FD_MAX_LEN];
        let d = frame.data();
        bytes[..d.len()].copy_from_slice(d);
        for (w, chunk) in slot.data.iter().zip(bytes.chunks_exact(8)) {
            let mut b = [0u8; 8];
            b.copy_from_slice(chunk);
            w.store(u64::from_le_bytes(b), Ordering::Relaxed);
        }
        slot.stamp.store(seq.wrapping_add(1), Ordering::Release);
        // Dekker with `begin_wait`: either the waiter sees this frame or we see the waiter.
        fence(Ordering::SeqCst);
        self.header.waiters.load(Ordering::Relaxed) != 0
    }

    /// Bumps the futex word; the caller then issues the futex wake.
    pub fn bump_wake(&self) -> &'a AtomicU32 {
        self.header.wake.fetch_add(1, Ordering::Release);
        &self.header.wake
    }

    /// Announces a reader about to sleep; returns the futex word's value to wait on. The
    /// reader must poll once more after this and before it sleeps.
    pub fn begin_wait(&self) -> u32 {
        self.header.waiters.fetch_add(1, Ordering::Relaxed);
        fence(Ordering::SeqCst);
        self.header.wake.load(Ordering::Acquire)
    }

    /// Ends what [`Ring::begin_wait`] began.
    pub fn end_wait(&self) {
        // Saturating: a corrupt count must not wrap to "always waiters".
        let _ = self
            .header
            .waiters
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |w| w.checked_sub(1));
    }

    /// The futex word, for the wait.
    pub fn wake_word(&self) -> &'a AtomicU32 {
        &self.header.wake
    }

    /// Reads the frame at `cursor` without changing the ring. RT-safe.
    pub fn poll(&self, cursor: u64) -> Poll {
        let tail = self.header.tail.load(Ordering::Acquire);
        if cursor >= tail {
            return Poll::Empty;
        }
        let cap = self.mask + 1;
        if tail - cursor > cap {
            return Poll::Lapped { resume: tail - cap };
        }
        let slot = &self.slots[(cursor & self.mask) as usize];
        let want = cursor.wrapping_add(1);
        let a = slot.stamp.load(Ordering::Acquire);
        if a == want {
            let sender = slot.sender.load(Ordering::Relaxed);
            let meta = slot.meta.load(Ordering::Relaxed);
            let timestamp_ns = slot.timestamp_ns.load(Ordering::Relaxed);
            let mut bytes = [0u8; FD_MAX_LEN];
            for (w, chunk) in slot.data.iter().zip(bytes.chunks_exact_mut(8)) {
                chunk.copy_from_slice(&w.load(Ordering::Relaxed).to_le_bytes());
            }
            // Seqlock read side: the stamp unchanged means the fields above were not torn.
            fence(Ordering::Acquire);
            if slot.stamp.load(Ordering::Relaxed) != a {
                return Poll::Lapped { resume: want };
            }
            return Poll::Frame {
                sender,
                frame: decode(meta, &bytes),
                timestamp_ns,
            };
        }
        if a & !BUSY > want {
            // A later lap's frame (or one being written) is in the slot.
            return Poll::Lapped { resume: want };
        }
        Poll::Pending
    }
}

fn decode(meta: u64, bytes: &[u8; FD_MAX_LEN]) -> Option<CanFrame> {
    let id = meta as u32;
    let flags = (meta >> 32) & 0xFF;
    let len = ((meta >> 40) & 0xFF) as usize;
    if len > FD_MAX_LEN {
        return None;
    }
    let extended = flags & F_EXTENDED != 0;
    if flags & F_ERROR != 0 {
        return CanFrame::new_error(id, &bytes[..len]).ok();
    }
    if flags & F_REMOTE != 0 {
        if flags & F_FD != 0 {
            return None; // CAN FD has no remote frames
        }
        return CanFrame::new_remote_with(id, extended, u8::try_from(len).ok()?).ok();
    }
    CanFrame::build(id, extended, false, flags & F_FD != 0, &bytes[..len]).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Mem {
        header: Header,
        slots: Vec<Slot>,
    }

    fn mem(cap: usize) -> Mem {
        let m = Mem {
            header: Header::zeroed(),
            slots: (0..cap).map(|_| Slot::default()).collect(),
        };
        Ring::new(&m.header, &m.slots).unwrap().initialise();
        m
    }

    fn ring(m: &Mem) -> Ring<'_> {
        Ring::new(&m.header, &m.slots).unwrap()
    }

    fn f(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::new(id, data).unwrap()
    }

    #[test]
    fn rejects_bad_capacities_and_checks_headers() {
        let h = Header::zeroed();
        let s: Vec<Slot> = (0..3).map(|_| Slot::default()).collect();
        assert!(Ring::new(&h, &s).is_none());
        assert!(Ring::new(&h, &s[..1]).is_none());
        let m = Mem {
            header: Header::zeroed(),
            slots: (0..4).map(|_| Slot::default()).collect(),
        };
        let r = ring(&m);
        assert!(r.check().is_err(), "zeroed header accepted");
        r.initialise();
        assert!(r.check().is_ok());
        m.header.version.store(VERSION + 1, Ordering::Relaxed);
        assert_eq!(r.check(), Err("segment layout of another version"));
        m.header.version.store(VERSION, Ordering::Relaxed);
        let bigger: Vec<Slot> = (0..8).map(|_| Slot::default()).collect();
        assert!(Ring::new(&m.header, &bigger).unwrap().check().is_err());
    }

    #[test]
    fn frames_round_trip_in_send_order_with_sender_and_time() {
        let m = mem(16);
        let r = ring(&m);
        let (a, b) = (r.join(), r.join());
        assert_ne!(a, b);
        let frames = [
            f(0x7FF, &[1, 2, 3, 4, 5, 6, 7, 8]),
            CanFrame::new_extended(0x1ABC_DEF0, &[9]).unwrap(),
            CanFrame::new_remote_with(0x123, false, 6).unwrap(),
            CanFrame::new_fd(0x55, true, &[0xA5; 64]).unwrap(),
            CanFrame::new_error(0x40, &[0, 1, 2, 3, 4, 5, 6, 7]).unwrap(),
            f(0, &[]),
        ];
        let start = r.tail();
        for (i, fr) in frames.iter().enumerate() {
            let sender = if i % 2 == 0 { a } else { b };
            assert!(!r.publish(sender, fr, 100 + i as u64), "no waiters yet");
        }
        for (i, fr) in frames.iter().enumerate() {
            match r.poll(start + i as u64) {
                Poll::Frame {
                    sender,
                    frame,
                    timestamp_ns,
                } => {
                    assert_eq!(frame, Some(*fr), "frame {i}");
                    assert_eq!(sender, if i % 2 == 0 { a } else { b });
                    assert_eq!(timestamp_ns, 100 + i as u64);
                }
                other => panic!("frame {i}: {other:?}"),
            }
        }
        assert_eq!(r.poll(start + frames.len() as u64), Poll::Empty);
    }

    #[test]
    fn a_reader_a_lap_behind_is_told_where_to_resume() {
        let m = mem(4);
        let r = ring(&m);
        let s = r.join();
        for i in 0..10u16 {
            r.publish(s, &f(i, &[]), 0);
        }
        // Cursor 0: frames 0..6 were overwritten by 4..10.
        assert_eq!(r.poll(0), Poll::Lapped { resume: 6 });
        match r.poll(6) {
            Poll::Frame { frame, .. } => assert_eq!(frame.unwrap().id(), 6),
            other => panic!("{other:?}"),
        }
        // A slot already holding a later lap (tail not re-read in between) is a lap too.
        m.slots[1].stamp.store(10, Ordering::Relaxed);
        assert_eq!(r.poll(5), Poll::Lapped { resume: 6 });
    }

    #[test]
    fn a_reserved_unpublished_slot_is_pending_and_later_frames_wait() {
        let m = mem(8);
        let r = ring(&m);
        let s = r.join();
        // A sender that reserved sequence 0 and died before publishing.
        m.header.tail.store(1, Ordering::Relaxed);
        assert_eq!(r.poll(0), Poll::Pending);
        // One caught mid-write.
        m.slots[0].stamp.store(1 | BUSY, Ordering::Relaxed);
        assert_eq!(r.poll(0), Poll::Pending);
        r.publish(s, &f(2, &[]), 0);
        assert_eq!(r.poll(0), Poll::Pending, "order is kept behind the hole");
        assert!(matches!(r.poll(1), Poll::Frame { .. }));
    }

    #[test]
    fn invalid_slot_contents_decode_to_none_not_a_panic() {
        let m = mem(4);
        let r = ring(&m);
        let cases = [
            (0x800, 0u64, 0u64),              // standard id above 0x7FF
            (1, 0, 9),                        // classic payload above 8
            (1, F_FD, 13),                    // no such FD length
            (1, F_FD | F_REMOTE, 0),          // FD remote
            (1, F_REMOTE, 9),                 // remote dlc above 8
            (u32::MAX as u64, F_EXTENDED, 0), // extended id above 29 bits
            (1, 0, 255),                      // length beyond the slot
        ];
        for (i, (id, flags, len)) in cases.into_iter().enumerate() {
            let seq = r.tail();
            r.publish(1, &f(1, &[]), 0);
            let slot = &m.slots[(seq & 3) as usize];
            slot.meta
                .store(id | flags << 32 | len << 40, Ordering::Relaxed);
            match r.poll(seq) {
                Poll::Frame { frame, .. } => assert_eq!(frame, None, "case {i}"),
                other => panic!("case {i}: {other:?}"),
            }
        }
    }

    #[test]
    fn waiters_are_seen_by_senders() {
        let m = mem(4);
        let r = ring(&m);
        let w = r.begin_wait();
        assert!(r.publish(1, &f(1, &[]), 0), "a waiter must be reported");
        assert_ne!(r.bump_wake().load(Ordering::Relaxed), w, "futex word moved");
        r.end_wait();
        r.end_wait(); // an extra end does not wrap
        assert_eq!(m.header.waiters.load(Ordering::Relaxed), 0);
        assert!(!r.publish(1, &f(1, &[]), 0));
    }

    #[test]
    fn concurrent_senders_give_every_reader_one_total_order() {
        let m = mem(1 << 12);
        let r = ring(&m);
        let start = r.tail();
        const PER: u16 = 1000;
        std::thread::scope(|s| {
            for t in 0..3u16 {
                s.spawn(move || {
                    let me = r.join();
                    for i in 0..PER {
                        r.publish(me, &f(t, &i.to_le_bytes()), 0);
                    }
                });
            }
            let mut orders = Vec::new();
            for _ in 0..2 {
                orders.push(s.spawn(move || {
                    let mut got = Vec::new();
                    let mut cur = start;
                    while got.len() < 3 * PER as usize {
                        match r.poll(cur) {
                            Poll::Frame { frame, .. } => {
                                let fr = frame.unwrap();
                                got.push((
                                    fr.id(),
                                    u16::from_le_bytes([fr.data()[0], fr.data()[1]]),
                                ));
                                cur += 1;
                            }
                            Poll::Empty | Poll::Pending => std::hint::spin_loop(),
                            Poll::Lapped { .. } => panic!("lapped with a large ring"),
                        }
                    }
                    got
                }));
            }
            let orders: Vec<_> = orders.into_iter().map(|h| h.join().unwrap()).collect();
            assert_eq!(orders[0], orders[1], "readers disagree on the order");
            for t in 0..3u32 {
                let mine: Vec<u16> = orders[0].iter().filter(|x| x.0 == t).map(|x| x.1).collect();
                assert_eq!(mine, (0..PER).collect::<Vec<_>>(), "sender {t} reordered");
            }
        });
    }
}
