//! A sans-I/O CiA 301 CANopen stack.
//!
//! Plain deterministic code: no sockets, threads or clocks. Time comes in as `now_us: u64`
//! arguments, frames go in and out as [`rig_can::CanFrame`] values. The pieces:
//!
//! - [`cob`]: COB-IDs of the predefined connection set and [`cob::classify`].
//! - [`nmt`]: NMT commands, states and the [`nmt::NmtSlave`] state machine.
//! - [`heartbeat`]: heartbeat producer and consumer.
//! - [`sync`]: SYNC codec and producer.
//! - [`emcy`]: EMCY codec and common error codes.
//! - [`od`]: the [`od::ObjectDictionary`] (built once, then read and written without allocation).
//! - [`sdo`]: SDO server (drive side) and client (master side), expedited and segmented.
//! - [`pdo`]: PDO mapping, packing, transmission-type semantics, RPDO latch.
//! - [`objects`]: the standard communication objects (0x1000..0x1029).
//! - [`rules`]: the CiA 301 write rules of the communication area (PDO configuration, 0x1003,
//!   0x1005, 0x1016, 0x1029), enforced on every SDO download.
//! - [`node`]: the CiA 301 node aggregate ([`node::NodeCore`]: the services above over one
//!   dictionary, with supervision and EMCY bookkeeping), as every emulated node uses it.
//! - [`eds`]: a CiA 306 EDS writer.
//! - [`eds_read`]: a CiA 306 EDS / DCF reader building an [`od::ObjectDictionary`].
//!
//! Functions that the 1 kHz cycle thread may call say "RT-safe" in their docs: they neither
//! allocate nor block.

pub mod cob;
pub mod eds;
pub mod eds_read;
pub mod emcy;
mod error;
pub mod heartbeat;
pub mod nmt;
pub mod node;
pub mod objects;
pub mod od;
pub mod pdo;
pub mod rules;
pub mod sdo;
pub mod sync;

pub use cob::{classify, CobFunction, NodeId};
pub use error::{CanOpenError, SdoAbort};
pub use rig_can::CanFrame;

/// Builds a classic 11-bit data frame from parts this crate produced itself. RT-safe.
///
/// The id is masked to 11 bits and the payload clamped to 8 bytes first, so the only failure
/// modes of [`CanFrame::new`] cannot occur; the fallback arm is therefore dead code, kept so that
/// no path can panic.
pub(crate) fn frame(id: u16, data: &[u8]) -> CanFrame {
    let data = &data[..data.len().min(8)];
    match CanFrame::new(id & 0x7FF, data) {
        Ok(f) => f,
        // Unreachable (see above); an empty NMT frame would be harmless if it ever were.
        Err(_) => empty_frame(),
    }
}

/// Dead fallback of [`frame`]: loops over [`CanFrame::new`] with always-valid arguments.
fn empty_frame() -> CanFrame {
    loop {
        if let Ok(f) = CanFrame::new(0, &[]) {
            return f;
        }
    }
}

#[cfg(test)]
pub(crate) mod testutil {
    /// A small deterministic PRNG (xorshift64*) for fuzz-ish tests.
    pub struct Rng(pub u64);
    impl Rng {
        pub fn next_u64(&mut self) -> u64 {
            let mut x = self.0;
            x ^= x >> 12;
            x ^= x << 25;
            x ^= x >> 27;
            self.0 = x;
            x.wrapping_mul(0x2545_F491_4F6C_DD1D)
        }
        pub fn below(&mut self, n: u64) -> u64 {
            self.next_u64() % n
        }
    }
}
