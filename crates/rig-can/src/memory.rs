//! An in-process bus for tests: every port of a [`MemoryHub`] sees the frames the other ports
//! send, in order, never its own.
//!
//! Each port has a bounded queue allocated when it connects, so `send` and `try_recv` do not
//! allocate. A frame that finds a receiver's queue full is dropped for that receiver and counted
//! in its [`BusStats::rx_rejected`] (a real bus would have overrun the controller's FIFO too).

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use crate::{BusError, BusStats, CanBus, CanFrame, ReceivedFrame};

/// Frames each port can hold before it drops new ones.
pub const DEFAULT_PORT_CAPACITY: usize = 4096;

/// A clock returning nanoseconds, used to stamp delivered frames.
pub type Clock = Arc<dyn Fn() -> u64 + Send + Sync>;

struct Queue {
    port: u64,
    frames: VecDeque<ReceivedFrame>,
    overflowed: u64,
}

struct State {
    next_port: u64,
    queues: Vec<Queue>,
}

struct Inner {
    state: Mutex<State>,
    arrived: Condvar,
    clock: Clock,
    capacity: usize,
}

impl Inner {
    // A test that panicked while holding the lock must not make every other port panic too.
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// The shared medium. Cheap to clone (an `Arc` inside); clones are the same bus.
#[derive(Clone)]
pub struct MemoryHub {
    inner: Arc<Inner>,
}

impl Default for MemoryHub {
    fn default() -> Self {
        Self::new()
    }
}

impl core::fmt::Debug for MemoryHub {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("MemoryHub")
            .field("ports", &self.inner.lock().queues.len())
            .field("capacity", &self.inner.capacity)
            .finish()
    }
}

impl MemoryHub {
    /// A hub stamping frames with [`crate::monotonic_ns`], [`DEFAULT_PORT_CAPACITY`] per port.
    pub fn new() -> Self {
        Self::with_clock(Arc::new(crate::monotonic_ns), DEFAULT_PORT_CAPACITY)
    }

    /// A hub with an injected clock (for deterministic tests) and a per-port queue capacity
    /// (at least 1).
    pub fn with_clock(clock: Clock, capacity: usize) -> Self {
        Self {
            inner: Arc::new(Inner {
                state: Mutex::new(State {
                    next_port: 0,
                    queues: Vec::new(),
                }),
                arrived: Condvar::new(),
                clock,
                capacity: capacity.max(1),
            }),
        }
    }

    /// Attaches a new port. It receives only frames sent after this call. Allocates its queue.
    pub fn connect(&self) -> MemoryPort {
        let mut st = self.inner.lock();
        let port = st.next_port;
        st.next_port += 1;
        st.queues.push(Queue {
            port,
            frames: VecDeque::with_capacity(self.inner.capacity),
            overflowed: 0,
        });
        MemoryPort {
            hub: self.inner.clone(),
            port,
            tx_frames: 0,
            rx_frames: 0,
        }
    }

    /// Number of ports currently connected.
    pub fn port_count(&self) -> usize {
        self.inner.lock().queues.len()
    }
}

/// One node's connection to a [`MemoryHub`]. Disconnects when dropped.
pub struct MemoryPort {
    hub: Arc<Inner>,
    port: u64,
    tx_frames: u64,
    rx_frames: u64,
}

impl core::fmt::Debug for MemoryPort {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("MemoryPort")
            .field("port", &self.port)
            .finish()
    }
}

impl MemoryPort {
    fn pop(&mut self, st: &mut State) -> Option<ReceivedFrame> {
        let q = st.queues.iter_mut().find(|q| q.port == self.port)?;
        let f = q.frames.pop_front()?;
        self.rx_frames += 1;
        Some(f)
    }
}

impl Drop for MemoryPort {
    fn drop(&mut self) {
        let mut st = self.hub.lock();
        st.queues.retain(|q| q.port != self.port);
    }
}

impl CanBus for MemoryPort {
    /// Delivers to every other port. RT-safe: no allocation (queues are preallocated); takes
    /// the hub's mutex briefly.
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let timestamp_ns = (self.hub.clock)();
        let rx = ReceivedFrame {
            frame: *frame,
            timestamp_ns,
        };
        {
            let mut st = self.hub.lock();
            let cap = self.hub.capacity;
            for q in st.queues.iter_mut().filter(|q| q.port != self.port) {
                if q.frames.len() < cap {
                    q.frames.push_back(rx);
                } else {
                    q.overflowed += 1;
                }
            }
        }
        self.tx_frames += 1;
        self.hub.arrived.notify_all();
        Ok(())
    }

    /// RT-safe: no allocation.
    fn try_recv(&mut self) -> Result<Option<ReceivedFrame>, BusError> {
        let hub = self.hub.clone();
        let mut st = hub.lock();
        Ok(self.pop(&mut st))
    }

    /// Waits on the hub's condvar. RT-safe (bounded wait, no allocation).
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, BusError> {
        let hub = self.hub.clone();
        let deadline = Instant::now().checked_add(timeout);
        let mut st = hub.lock();
        loop {
            if let Some(f) = self.pop(&mut st) {
                return Ok(Some(f));
            }
            let left = match deadline {
                Some(d) => d.saturating_duration_since(Instant::now()),
                // A timeout too large for Instant: wait in long slices.
                None => Duration::from_secs(3600),
            };
            if left.is_zero() {
                return Ok(None);
            }
            st = hub
                .arrived
                .wait_timeout(st, left)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    fn stats(&self) -> BusStats {
        let st = self.hub.lock();
        let overflowed = st
            .queues
            .iter()
            .find(|q| q.port == self.port)
            .map_or(0, |q| q.overflowed);
        BusStats {
            tx_frames: self.tx_frames,
            rx_frames: self.rx_frames,
            rx_rejected: overflowed,
            ..BusStats::default()
        }
    }

    fn describe(&self) -> String {
        format!("memory bus, port {}", self.port)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU64, Ordering};

    fn f(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::new(id, data).unwrap()
    }

    #[test]
    fn delivers_to_others_not_to_sender_in_order() {
        let hub = MemoryHub::new();
        let mut a = hub.connect();
        let mut b = hub.connect();
        let mut c = hub.connect();
        for i in 0..10u8 {
            a.send(&f(0x100 + u16::from(i), &[i])).unwrap();
        }
        assert!(
            a.try_recv().unwrap().is_none(),
            "sender must not see its own frames"
        );
        for port in [&mut b, &mut c] {
            for i in 0..10u8 {
                let r = port.try_recv().unwrap().unwrap();
                assert_eq!(r.frame, f(0x100 + u16::from(i), &[i]));
            }
            assert!(port.try_recv().unwrap().is_none());
        }
        assert_eq!(a.stats().tx_frames, 10);
        assert_eq!(b.stats().rx_frames, 10);
        assert_eq!(b.stats().tx_frames, 0);
    }

    #[test]
    fn late_port_sees_only_later_frames_and_drop_disconnects() {
        let hub = MemoryHub::new();
        let mut a = hub.connect();
        a.send(&f(1, &[])).unwrap();
        let mut b = hub.connect();
        assert!(b.try_recv().unwrap().is_none());
        a.send(&f(2, &[])).unwrap();
        assert_eq!(b.try_recv().unwrap().unwrap().frame.id(), 2);
        assert_eq!(hub.port_count(), 2);
        drop(b);
        assert_eq!(hub.port_count(), 1);
        a.send(&f(3, &[])).unwrap();
    }

    #[test]
    fn injected_clock_stamps_frames() {
        let t = Arc::new(AtomicU64::new(1000));
        let t2 = t.clone();
        let hub = MemoryHub::with_clock(Arc::new(move || t2.load(Ordering::SeqCst)), 8);
        let mut a = hub.connect();
        let mut b = hub.connect();
        a.send(&f(1, &[])).unwrap();
        t.store(2500, Ordering::SeqCst);
        a.send(&f(2, &[])).unwrap();
        assert_eq!(b.try_recv().unwrap().unwrap().timestamp_ns, 1000);
        assert_eq!(b.try_recv().unwrap().unwrap().timestamp_ns, 2500);
    }

    #[test]
    fn full_queue_drops_and_counts() {
        let hub = MemoryHub::with_clock(Arc::new(|| 0), 3);
        let mut a = hub.connect();
        let mut b = hub.connect();
        for i in 0..5u16 {
            a.send(&f(i, &[])).unwrap();
        }
        assert_eq!(b.stats().rx_rejected, 2);
        let ids: Vec<u32> = std::iter::from_fn(|| b.try_recv().unwrap())
            .map(|r| r.frame.id())
            .collect();
        assert_eq!(ids, vec![0, 1, 2]);
    }

    #[test]
    fn recv_timeout_wakes_on_send_and_times_out_when_idle() {
        let hub = MemoryHub::new();
        let mut a = hub.connect();
        let mut b = hub.connect();
        let start = Instant::now();
        assert!(b.recv_timeout(Duration::from_millis(30)).unwrap().is_none());
        assert!(start.elapsed() >= Duration::from_millis(30));

        let sender = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            a.send(&f(0x7FF, &[1, 2, 3])).unwrap();
            a
        });
        let got = b.recv_timeout(Duration::from_secs(5)).unwrap().unwrap();
        assert_eq!(got.frame, f(0x7FF, &[1, 2, 3]));
        sender.join().unwrap();
    }

    #[test]
    fn works_as_boxed_trait_object() {
        let hub = MemoryHub::new();
        let mut a: Box<dyn CanBus> = Box::new(hub.connect());
        let mut b: Box<dyn CanBus> = Box::new(hub.connect());
        a.send(&f(5, &[9])).unwrap();
        assert_eq!(b.try_recv().unwrap().unwrap().frame.data(), &[9]);
        assert!(b.describe().contains("memory"));
    }
}
