//! A shared-memory bus for processes on one host: `shm://NAME`.
//!
//! The medium is a broadcast ring ([`ring`]) in the file `/dev/shm/rig-can.NAME`, mapped by
//! every node. Semantics as on the other buses: every node sees every frame sent after it
//! joined, in one send order, with timestamps (`CLOCK_MONOTONIC` at send: one clock for the
//! whole host); own frames are not returned (counted in [`BusStats::rx_echo_dropped`]); each
//! reader can fall [`ring::DEFAULT_CAPACITY`] frames behind, beyond that it loses the oldest and
//! counts them in [`BusStats::rx_rejected`]; a send never blocks.
//!
//! Waiting: [`CanBus::recv_timeout`] spins on the ring for the busy-poll time (no system call
//! while the peer answers within it), then sleeps on a futex in the segment. A sender calls
//! `futex_wake` only when a reader announced that it sleeps, so a busy-polled exchange makes no
//! system call at all.
//!
//! Crash safety: every node holds a shared OFD lock on the segment for as long as it is open
//! (the kernel drops it when the process dies). A node that opens the segment and finds no
//! lock held re-creates it, so a stale segment from a killed run never wedges a new one; a
//! live segment of another layout is refused with a clear error. Opens are serialised by a
//! second lock byte, and the last node to leave removes the file.

pub mod ring;

use std::ffi::CString;
use std::fs::File;
use std::os::fd::{AsRawFd, FromRawFd, RawFd};
use std::os::unix::fs::MetadataExt;
use std::sync::atomic::AtomicU32;
use std::time::{Duration, Instant};

use ring::{Header, Poll, Ring, Slot};

use crate::{BusError, BusStats, CanBus, CanFrame, Outbox, ReceivedFrame};

/// Where segments live (tmpfs; what `shm_open` uses on Linux).
pub const SHM_DIR: &str = "/dev/shm";
/// Longest bus name.
pub const NAME_MAX: usize = 64;

/// Checks a bus name: 1..=64 characters of `A-Z a-z 0-9 _ - .`, not starting with `.`.
pub fn validate_name(name: &str) -> Result<(), &'static str> {
    if name.is_empty() {
        return Err("empty shared-memory bus name");
    }
    if name.len() > NAME_MAX {
        return Err("shared-memory bus name longer than 64 characters");
    }
    if name.starts_with('.') {
        return Err("shared-memory bus name starts with `.`");
    }
    if !name
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
    {
        return Err("shared-memory bus name has a character other than A-Z a-z 0-9 _ - .");
    }
    Ok(())
}

/// The segment file of bus `name`.
pub fn segment_path(name: &str) -> String {
    format!("{SHM_DIR}/rig-can.{name}")
}

// Lock bytes of the segment file (OFD locks: per open file, dropped when the process dies).
const OPEN_LOCK: i64 = 0;
const USER_LOCK: i64 = 1;

fn ofd_lock(fd: RawFd, start: i64, kind: libc::c_int, wait: bool) -> std::io::Result<bool> {
    // SAFETY: flock is plain C data; all-zero is a valid value before the fields are set.
    let mut fl: libc::flock = unsafe { std::mem::zeroed() };
    fl.l_type = kind as libc::c_short;
    fl.l_whence = libc::SEEK_SET as libc::c_short;
    fl.l_start = start;
    fl.l_len = 1;
    let cmd = if wait {
        libc::F_OFD_SETLKW
    } else {
        libc::F_OFD_SETLK
    };
    loop {
        // SAFETY: a valid fd and a valid flock for the duration of the call.
        let rc = unsafe { libc::fcntl(fd, cmd, &mut fl) };
        if rc == 0 {
            return Ok(true);
        }
        let e = std::io::Error::last_os_error();
        match e.raw_os_error() {
            Some(libc::EINTR) => continue,
            Some(libc::EAGAIN) | Some(libc::EACCES) if !wait => return Ok(false),
            _ => return Err(e),
        }
    }
}

fn io_ctx(what: String) -> impl FnOnce(std::io::Error) -> BusError {
    move |e| BusError::Io(std::io::Error::new(e.kind(), format!("{what}: {e}")))
}

/// The mapping of a segment; unmapped on drop.
struct Mapping {
    ptr: *mut u8,
    len: usize,
}

// SAFETY: the mapping is plain shared memory accessed only through atomics.
unsafe impl Send for Mapping {}

impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: `ptr`/`len` are exactly what mmap returned; nothing borrows it any more
        // (views are created per call from `&self`).
        unsafe { libc::munmap(self.ptr.cast(), self.len) };
    }
}

/// A node on a shared-memory bus.
pub struct ShmBus {
    name: String,
    file: File,
    map: Mapping,
    capacity: u32,
    node: u64,
    cursor: u64,
    /// The sequence seen pending (reserved, not yet published) and since when.
    pending_since: Option<(u64, u64)>,
    stats: BusStats,
    busy_poll: Duration,
    /// Frames lost because this reader fell a ring behind.
    lost: u64,
    /// Reservations skipped as a dead sender's.
    abandoned: u64,
}

impl core::fmt::Debug for ShmBus {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ShmBus")
            .field("name", &self.name)
            .field("node", &self.node)
            .field("cursor", &self.cursor)
            .field("stats", &self.stats)
            .finish()
    }
}

impl ShmBus {
    /// Joins bus `name`, creating (or re-creating a stale) segment. Not RT-safe.
    pub fn open(name: &str) -> Result<Self, BusError> {
        validate_name(name).map_err(|r| BusError::InvalidUrl {
            url: format!("shm://{name}"),
            reason: r.to_owned(),
        })?;
        let path = segment_path(name);
        let cpath = CString::new(path.clone())
            .map_err(|_| BusError::Unavailable(format!("{path}: NUL in the path")))?;
        let capacity = ring::DEFAULT_CAPACITY;
        let len = ring::segment_len(capacity);
        // A node leaving last unlinks the file while we may wait for the open lock on it:
        // retry on the new file then.
        for _ in 0..100 {
            // SAFETY: a valid NUL-terminated path; the returned fd is owned by `file` below.
            let fd = unsafe {
                libc::open(
                    cpath.as_ptr(),
                    libc::O_RDWR | libc::O_CREAT | libc::O_CLOEXEC,
                    0o600 as libc::c_uint,
                )
            };
            if fd < 0 {
                let e = std::io::Error::last_os_error();
                return Err(BusError::Unavailable(format!(
                    "cannot open the shared-memory segment {path}: {e}"
                )));
            }
            // SAFETY: `fd` is a freshly opened descriptor that nothing else owns.
            let file = unsafe { File::from_raw_fd(fd) };
            ofd_lock(fd, OPEN_LOCK, libc::F_WRLCK, true)
                .map_err(io_ctx(format!("locking {path}")))?;
            let same = match (file.metadata(), std::fs::metadata(&path)) {
                (Ok(a), Ok(b)) => a.ino() == b.ino() && a.dev() == b.dev(),
                _ => false,
            };
            if !same {
                continue; // unlinked under us; `file` closes and drops its locks
            }
            let bus = Self::attach(name, &path, file, capacity, len);
            // The open lock is released with the fd on error, or here on success.
            if let Ok(b) = &bus {
                let _ = ofd_lock(b.file.as_raw_fd(), OPEN_LOCK, libc::F_UNLCK, false);
            }
            return bus;
        }
        Err(BusError::Unavailable(format!(
            "the shared-memory segment {path} kept being removed while opening it"
        )))
    }

    fn attach(
        name: &str,
        path: &str,
        file: File,
        capacity: u32,
        len: usize,
    ) -> Result<Self, BusError> {
        let fd = file.as_raw_fd();
        // Nobody holds the user lock: no live node, the segment (if any) is stale.
        let fresh = ofd_lock(fd, USER_LOCK, libc::F_WRLCK, false)
            .map_err(io_ctx(format!("locking {path}")))?;
        if fresh {
            // Truncating to 0 first zeroes whatever a killed run left.
            file.set_len(0)
                .and_then(|_| file.set_len(len as u64))
                .map_err(io_ctx(format!("sizing {path}")))?;
        } else {
            let size = file
                .metadata()
                .map_err(io_ctx(format!("reading {path}")))?
                .len();
            if size != len as u64 {
                return Err(BusError::Unavailable(format!(
                    "shared-memory bus {name:?} ({path}) is in use by a live node with another \
                     layout ({size} bytes, this build expects {len}); stop that run or use \
                     another bus name"
                )));
            }
        }
        // SAFETY: mapping `len` bytes of a file of at least that size, shared, read-write.
        let ptr = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                len,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                fd,
                0,
            )
        };
        if ptr == libc::MAP_FAILED {
            let e = std::io::Error::last_os_error();
            return Err(BusError::Unavailable(format!("cannot map {path}: {e}")));
        }
        let map = Mapping {
            ptr: ptr.cast(),
            len,
        };
        let mut bus = Self {
            name: name.to_owned(),
            file,
            map,
            capacity,
            node: 0,
            cursor: 0,
            pending_since: None,
            stats: BusStats::default(),
            busy_poll: Duration::ZERO,
            lost: 0,
            abandoned: 0,
        };
        {
            let r = bus.ring();
            if fresh {
                r.initialise();
            } else if let Err(why) = r.check() {
                return Err(BusError::Unavailable(format!(
                    "shared-memory bus {name:?} ({path}) is in use by a live node but {why}; \
                     stop that run or use another bus name"
                )));
            }
            let (node, cursor) = (r.join(), r.tail());
            bus.node = node;
            bus.cursor = cursor;
        }
        // From exclusive (fresh) or none to shared: held while this node lives.
        ofd_lock(fd, USER_LOCK, libc::F_RDLCK, false)
            .map_err(io_ctx(format!("locking {path}")))
            .and_then(|ok| {
                if ok {
                    Ok(())
                } else {
                    Err(BusError::Unavailable(format!("{path}: user lock refused")))
                }
            })?;
        Ok(bus)
    }

    fn ring(&self) -> Ring<'_> {
        let hdr = std::mem::size_of::<Header>();
        // SAFETY: the mapping is page-aligned, `segment_len(capacity)` long and lives as
        // long as `self`; Header and Slot are atomics only (any bit pattern is valid), and
        // the header size is a multiple of the slot alignment.
        let (header, slots) = unsafe {
            let header = &*(self.map.ptr as *const Header);
            let slots = std::slice::from_raw_parts(
                self.map.ptr.add(hdr) as *const Slot,
                self.capacity as usize,
            );
            (header, slots)
        };
        // Cannot fail: DEFAULT_CAPACITY is a power of two; a fallback would be worse.
        Ring::new(header, slots).expect("power-of-two capacity")
    }

    /// This node's id on the bus.
    pub fn node_id(&self) -> u64 {
        self.node
    }

    /// Frames lost because this node fell a whole ring behind.
    pub fn lost_frames(&self) -> u64 {
        self.lost
    }

    /// Reservations skipped because their sender never published them (it died mid-send).
    pub fn abandoned_frames(&self) -> u64 {
        self.abandoned
    }

    fn wake(word: &AtomicU32) {
        // SAFETY: futex on a valid, aligned u32 in a shared mapping (not FUTEX_PRIVATE: the
        // waiters are other processes); no timeout or second address used.
        unsafe {
            libc::syscall(
                libc::SYS_futex,
                word.as_ptr(),
                libc::FUTEX_WAKE,
                i32::MAX,
                std::ptr::null::<libc::timespec>(),
                std::ptr::null::<u32>(),
                0,
            );
        }
    }

    fn publish(&mut self, frame: &CanFrame, now: u64) -> bool {
        let waiters = self.ring().publish(self.node, frame, now);
        self.stats.tx_frames += 1;
        // Never returned to us: the reader skips our own frames.
        self.stats.rx_echo_dropped += 1;
        waiters
    }

    fn poll_once(&mut self) -> Option<ReceivedFrame> {
        loop {
            let p = self.ring().poll(self.cursor);
            match p {
                Poll::Empty => return None,
                Poll::Pending => {
                    let now = crate::monotonic_ns();
                    match self.pending_since {
                        Some((seq, since)) if seq == self.cursor => {
                            if now.saturating_sub(since) < ring::STALE_RESERVATION_NS {
                                return None;
                            }
                            self.abandoned += 1;
                            self.stats.rx_rejected += 1;
                            self.cursor += 1;
                            self.pending_since = None;
                        }
                        _ => {
                            self.pending_since = Some((self.cursor, now));
                            return None;
                        }
                    }
                }
                Poll::Lapped { resume } => {
                    let n = resume.saturating_sub(self.cursor);
                    self.lost += n;
                    self.stats.rx_rejected += n;
                    self.cursor = resume.max(self.cursor + 1);
                }
                Poll::Frame {
                    sender,
                    frame,
                    timestamp_ns,
                } => {
                    self.cursor += 1;
                    if sender == self.node {
                        continue; // counted when sent
                    }
                    match frame {
                        Some(frame) => {
                            self.stats.rx_frames += 1;
                            return Some(ReceivedFrame {
                                frame,
                                timestamp_ns,
                            });
                        }
                        None => self.stats.rx_rejected += 1,
                    }
                }
            }
        }
    }

    fn futex_wait(&mut self, left: Duration) {
        let r = self.ring();
        let seen = r.begin_wait();
        let word = r.wake_word().as_ptr();
        // Checked again after announcing ourselves: a frame published before the sender
        // could see us is found here, one after it comes with a wake.
        let ready = self.ring().poll(self.cursor) != Poll::Empty;
        if !ready {
            let ts = libc::timespec {
                tv_sec: left.as_secs().min(i32::MAX as u64) as libc::time_t,
                tv_nsec: libc::c_long::from(left.subsec_nanos() as i32),
            };
            // SAFETY: futex on a valid, aligned u32 in the shared mapping; relative timeout.
            unsafe {
                libc::syscall(
                    libc::SYS_futex,
                    word,
                    libc::FUTEX_WAIT,
                    seen,
                    &ts as *const libc::timespec,
                    std::ptr::null::<u32>(),
                    0,
                );
            }
        }
        self.ring().end_wait();
    }
}

impl Drop for ShmBus {
    fn drop(&mut self) {
        // The last node out removes the file. Under the open lock, so that nobody joins the
        // file between our check and the unlink (a joiner re-checks the path's inode).
        let fd = self.file.as_raw_fd();
        if ofd_lock(fd, OPEN_LOCK, libc::F_WRLCK, true).unwrap_or(false)
            && ofd_lock(fd, USER_LOCK, libc::F_WRLCK, false).unwrap_or(false)
        {
            let _ = std::fs::remove_file(segment_path(&self.name));
        }
        // Locks go with the file.
    }
}

impl CanBus for ShmBus {
    /// Publishes into the ring; a futex wake only if a reader sleeps. RT-safe (no
    /// allocation, never blocks).
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        if self.publish(frame, crate::monotonic_ns()) {
            Self::wake(self.ring().bump_wake());
        }
        Ok(())
    }

    /// Publishes every frame in order, then at most one wake. RT-safe.
    fn send_outbox(&mut self, out: &Outbox) -> u64 {
        let now = crate::monotonic_ns();
        let mut wake = false;
        for f in out.iter() {
            wake |= self.publish(f, now);
        }
        if wake {
            Self::wake(self.ring().bump_wake());
        }
        0
    }

    /// RT-safe: reads the ring, no system call.
    fn try_recv(&mut self) -> Result<Option<ReceivedFrame>, BusError> {
        Ok(self.poll_once())
    }

    /// Spins for the busy-poll time, then sleeps on the futex. RT-safe (bounded wait).
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, BusError> {
        if let Some(f) = self.poll_once() {
            return Ok(Some(f));
        }
        let start = Instant::now();
        let spin = self.busy_poll.min(timeout);
        if !spin.is_zero() {
            let mut n = 0u32;
            loop {
                for _ in 0..32 {
                    std::hint::spin_loop();
                }
                if let Some(f) = self.poll_once() {
                    return Ok(Some(f));
                }
                if start.elapsed() >= spin {
                    break;
                }
                n = n.wrapping_add(1);
                if n.is_multiple_of(64) {
                    // Lets a peer on this CPU run now and then. SAFETY: no preconditions.
                    unsafe { libc::sched_yield() };
                }
            }
        }
        loop {
            let left = timeout.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Ok(None);
            }
            // A pending reservation is re-checked at least every millisecond.
            let slice = if self.pending_since.is_some() {
                left.min(Duration::from_millis(1))
            } else {
                left
            };
            self.futex_wait(slice);
            if let Some(f) = self.poll_once() {
                return Ok(Some(f));
            }
        }
    }

    fn set_busy_poll(&mut self, spin: Duration) {
        self.busy_poll = spin;
    }

    fn stats(&self) -> BusStats {
        self.stats
    }

    fn describe(&self) -> String {
        format!(
            "shm://{} ({}, node {})",
            self.name,
            segment_path(&self.name),
            self.node
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::Ordering;

    fn name(tag: &str) -> String {
        format!("unit-{}-{tag}", std::process::id())
    }

    fn f(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::new(id, data).unwrap()
    }

    #[test]
    fn names_are_checked() {
        for ok in ["a", "rig-1", "x.y_z", &"n".repeat(64)] {
            assert!(validate_name(ok).is_ok(), "{ok}");
        }
        for bad in ["", ".hidden", "a/b", "a b", "ä", &"n".repeat(65), ".."] {
            assert!(validate_name(bad).is_err(), "{bad}");
        }
        assert!(ShmBus::open("../etc").is_err());
    }

    #[test]
    fn two_nodes_exchange_frames_without_echo_and_the_last_removes_the_file() {
        let n = name("pair");
        let mut a = ShmBus::open(&n).unwrap();
        let mut b = ShmBus::open(&n).unwrap();
        assert_ne!(a.node_id(), b.node_id());
        let mut out = Outbox::default();
        for i in 0..3u16 {
            out.push(f(0x180 + i, &[i as u8; 8]));
        }
        assert_eq!(a.send_outbox(&out), 0);
        b.send(&f(0x200, &[7])).unwrap();
        for i in 0..3u16 {
            let r = b.try_recv().unwrap().unwrap();
            assert_eq!(r.frame, f(0x180 + i, &[i as u8; 8]));
            assert!(r.timestamp_ns > 0);
        }
        assert!(b.try_recv().unwrap().is_none(), "own frame echoed");
        assert_eq!(a.try_recv().unwrap().unwrap().frame.id(), 0x200);
        assert!(a.try_recv().unwrap().is_none());
        assert_eq!(a.stats().tx_frames, 3);
        assert_eq!(a.stats().rx_echo_dropped, 3);
        assert_eq!(b.stats().rx_frames, 3);
        assert!(a.describe().starts_with(&format!("shm://{n}")));
        drop(a);
        assert!(std::path::Path::new(&segment_path(&n)).exists());
        drop(b);
        assert!(!std::path::Path::new(&segment_path(&n)).exists());
    }

    #[test]
    fn a_stale_segment_is_recreated_and_a_live_foreign_one_refused() {
        let n = name("stale");
        let path = segment_path(&n);
        // A killed run's leftovers: wrong size, garbage, nobody holding the lock.
        std::fs::write(&path, vec![0xAB; 1000]).unwrap();
        let mut a = ShmBus::open(&n).unwrap();
        let mut b = ShmBus::open(&n).unwrap();
        a.send(&f(1, &[])).unwrap();
        assert_eq!(b.try_recv().unwrap().unwrap().frame.id(), 1);
        drop((a, b));

        // A stale segment of the right size and layout (a killed run's: a hole left by a
        // sender killed mid-send, frames nobody read): re-created, so a new run starts clean.
        let a = ShmBus::open(&n).unwrap();
        a.ring().header().tail.fetch_add(5, Ordering::Relaxed);
        let raw = std::fs::read(&path).unwrap();
        drop(a);
        std::fs::write(&path, &raw).unwrap();
        let mut a = ShmBus::open(&n).unwrap();
        let mut b = ShmBus::open(&n).unwrap();
        assert_eq!(a.cursor, 0, "stale segment not re-created");
        a.send(&f(2, &[])).unwrap();
        assert_eq!(b.try_recv().unwrap().unwrap().frame.id(), 2);

        // A live node's segment changed under it to another version: a newcomer refuses.
        a.ring()
            .header()
            .version
            .store(ring::VERSION + 7, Ordering::Relaxed);
        let err = ShmBus::open(&n).unwrap_err().to_string();
        assert!(err.contains("in use by a live node"), "{err}");
        assert!(err.contains("another version"), "{err}");
        a.ring()
            .header()
            .version
            .store(ring::VERSION, Ordering::Relaxed);
        drop((a, b));
    }

    #[test]
    fn a_dead_senders_hole_is_skipped_after_the_stale_time() {
        let n = name("hole");
        let mut a = ShmBus::open(&n).unwrap();
        let mut b = ShmBus::open(&n).unwrap();
        // A sender reserved a sequence and died.
        a.ring().header().tail.fetch_add(1, Ordering::AcqRel);
        a.send(&f(3, &[])).unwrap();
        assert!(
            b.try_recv().unwrap().is_none(),
            "order kept behind the hole"
        );
        // Pretend the hole was first seen long ago.
        let (seq, _) = b.pending_since.unwrap();
        b.pending_since = Some((seq, 0));
        assert_eq!(b.try_recv().unwrap().unwrap().frame.id(), 3);
        assert_eq!(b.abandoned_frames(), 1);
        assert_eq!(b.stats().rx_rejected, 1);
    }

    #[test]
    fn a_slow_reader_loses_the_oldest_and_counts_them() {
        let n = name("lap");
        let mut a = ShmBus::open(&n).unwrap();
        let mut b = ShmBus::open(&n).unwrap();
        let total = ring::DEFAULT_CAPACITY as u64 + 10;
        for i in 0..total {
            a.send(&f((i % 0x800) as u16, &[])).unwrap();
        }
        let mut got = 0u64;
        let first = b.try_recv().unwrap().unwrap();
        assert_eq!(first.frame.id() as u64, 10);
        got += 1;
        while b.try_recv().unwrap().is_some() {
            got += 1;
        }
        assert_eq!(got, ring::DEFAULT_CAPACITY as u64);
        assert_eq!(b.lost_frames(), 10);
        assert_eq!(b.stats().rx_rejected, 10);
    }

    #[test]
    fn recv_timeout_sleeps_until_a_send_and_times_out_when_idle() {
        let n = name("wake");
        let mut a = ShmBus::open(&n).unwrap();
        let mut b = ShmBus::open(&n).unwrap();
        let t = Instant::now();
        assert!(b.recv_timeout(Duration::from_millis(30)).unwrap().is_none());
        assert!(t.elapsed() >= Duration::from_millis(30));
        for spin in [0u64, 200] {
            b.set_busy_poll(Duration::from_micros(spin));
            let sender = std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(20));
                a.send(&f(0x7FF, &[1, 2])).unwrap();
                a
            });
            let got = b.recv_timeout(Duration::from_secs(5)).unwrap().unwrap();
            assert_eq!(got.frame, f(0x7FF, &[1, 2]));
            a = sender.join().unwrap();
        }
        assert_eq!(b.ring().header().waiters.load(Ordering::Relaxed), 0);
    }
}
