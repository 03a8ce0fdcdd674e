//! CAN frames and the buses that carry them, behind one trait.
//!
//! Backends: [`udp`] (userspace CAN over UDP multicast, byte-compatible with python-can's
//! `udp_multicast` interface, pinned to loopback), [`socketcan`] (Linux SocketCAN), [`shm`]
//! (shared memory between the processes of one host, Linux) and [`memory`] (in-process, for
//! tests). [`open_bus`] picks one from a URL.

pub mod busload;
pub mod frame;
pub mod memory;
pub mod outbox;
mod poll;
pub mod shm;
#[cfg(target_os = "linux")]
pub mod socketcan;
pub mod text;
pub mod udp;
pub mod url;

pub use busload::{frame_bits_worst_case, frame_time_ns};
pub use frame::{CanFrame, ReceivedFrame};
pub use memory::{MemoryHub, MemoryPort};
pub use outbox::{Outbox, OUTBOX_CAPACITY};
pub use udp::{UdpConfig, UdpMulticastBus};
pub use url::{open_bus, BusUrl};

use std::time::Duration;

/// Errors of the bus layer. Variants carry only `&'static str` or `Copy` data on the paths the
/// cycle thread uses, so that they do not allocate.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// A frame that cannot be encoded or a datagram that does not decode to one (identifier
    /// out of range, payload too long, malformed msgpack); says which rule failed.
    #[error("invalid CAN frame: {0}")]
    InvalidFrame(&'static str),
    /// A `--bus` URL that does not parse. Only at startup, so it may allocate.
    #[error("invalid bus URL {url:?}: {reason}")]
    InvalidUrl {
        /// The URL as given.
        url: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The bus cannot be opened here: no kernel CAN, interface missing or down, no loopback.
    /// Only when opening.
    #[error("bus unavailable: {0}")]
    Unavailable(String),
    /// A socket call failed (send, receive, socket options).
    #[error("bus I/O error: {0}")]
    Io(#[from] std::io::Error),
}

/// Counters every bus keeps. Plain values; a bus may expose them through atomics.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BusStats {
    /// Frames handed to the medium.
    pub tx_frames: u64,
    /// Frames received from other nodes and returned to the caller.
    pub rx_frames: u64,
    /// Incoming datagrams / frames that could not be decoded or failed validation.
    pub rx_rejected: u64,
    /// Own frames seen again (multicast loop) and dropped. Where the UDP bus's kernel filter
    /// drops them before they reach this process, each sent frame counts here when it is sent
    /// (the loop always hands it back, and the filter always drops it).
    pub rx_echo_dropped: u64,
    /// Error frames received (SocketCAN).
    pub rx_error_frames: u64,
}

/// A CAN bus endpoint. Implementations are used from one thread at a time.
pub trait CanBus: Send {
    /// Sends one frame. Validates it first; never blocks for long. RT-safe for every backend.
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError>;

    /// Sends every frame of `out` in order and returns how many could not be sent (each one
    /// that failed is skipped, the rest still go out, as with [`CanBus::send`] one by one).
    /// Backends may hand the whole batch to the kernel in one system call. RT-safe.
    fn send_outbox(&mut self, out: &Outbox) -> u64 {
        let mut failed = 0;
        for f in out.iter() {
            if self.send(f).is_err() {
                failed += 1;
            }
        }
        failed
    }

    /// Returns the next received frame, if one is waiting. Never blocks. RT-safe.
    /// Undecodable input is counted in [`BusStats::rx_rejected`] and skipped, never an error.
    fn try_recv(&mut self) -> Result<Option<ReceivedFrame>, BusError>;

    /// Waits up to `timeout` for the next received frame. RT-safe (a bounded blocking wait).
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, BusError>;

    /// Lets [`CanBus::recv_timeout`] poll without sleeping for up to `spin` before it blocks
    /// (busy polling: a frame that arrives within it costs no sleep and no wake-up, the price
    /// is CPU). For unpaced lockstep runs, where the peer answers within microseconds; keep
    /// it 0 (the default) when the peer shares this CPU at a lower priority. Backends
    /// without it ignore the call.
    fn set_busy_poll(&mut self, _spin: Duration) {}

    /// Counters so far.
    fn stats(&self) -> BusStats;

    /// A short human-readable description, e.g. `udp://239.74.163.2:43113 on 127.0.0.1`.
    fn describe(&self) -> String;
}

impl<B: CanBus + ?Sized> CanBus for Box<B> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        (**self).send(frame)
    }
    fn send_outbox(&mut self, out: &Outbox) -> u64 {
        (**self).send_outbox(out)
    }
    fn try_recv(&mut self) -> Result<Option<ReceivedFrame>, BusError> {
        (**self).try_recv()
    }
    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, BusError> {
        (**self).recv_timeout(timeout)
    }
    fn set_busy_poll(&mut self, spin: Duration) {
        (**self).set_busy_poll(spin)
    }
    fn stats(&self) -> BusStats {
        (**self).stats()
    }
    fn describe(&self) -> String {
        (**self).describe()
    }
}

/// The default bus: python-can's `udp_multicast` defaults.
pub const DEFAULT_BUS_URL: &str = "udp://239.74.163.2:43113";

/// `CLOCK_MONOTONIC` in nanoseconds: the clock every bus here stamps received frames with.
/// RT-safe (one vDSO call, no allocation).
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// `CLOCK_REALTIME` in nanoseconds since the Unix epoch (for the wall-clock `timestamp` field
/// that python-can peers expect). RT-safe.
pub fn realtime_ns() -> u64 {
    clock_ns(libc::CLOCK_REALTIME)
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; clock_gettime only writes into it.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    if rc != 0 {
        // Cannot happen for these two clocks on Linux; a zero is safer than a panic.
        return 0;
    }
    let secs = u64::try_from(ts.tv_sec).unwrap_or(0);
    let nanos = u64::try_from(ts.tv_nsec).unwrap_or(0);
    secs.saturating_mul(1_000_000_000).saturating_add(nanos)
}
