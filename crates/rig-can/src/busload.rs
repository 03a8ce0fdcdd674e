//! Bus-load arithmetic: how long frames occupy the wire, with worst-case bit stuffing.
//!
//! Every length here counts the whole frame from start-of-frame to the end of the 7-bit
//! end-of-frame field, **plus the 3-bit interframe space** (intermission) that must follow it,
//! plus the most stuff bits the frame can need. Classic frames, worst case:
//! - standard data frame: `47 + 8n` bits (SOF, 11-bit id, RTR, IDE, r0, DLC, data, CRC 15,
//!   CRC delimiter, ACK slot and delimiter, EOF 7, IFS 3) and `(34 + 8n - 1) / 4` stuff bits
//!   (the stuffed part is SOF through CRC: `34 + 8n` bits) — 135 bits for 8 bytes;
//! - extended data frame: `67 + 8n` bits and `(54 + 8n - 1) / 4` stuff bits — 160 for 8 bytes;
//! - remote frames carry no data field, whatever their DLC (`n = 0`).
//!
//! CAN FD frames are approximated at the nominal bitrate for the whole frame (bitrate switch is
//! not modelled: [`CanFrame`] carries no BRS flag): header 22 (standard) / 41 (extended) bits,
//! data, dynamic stuff bits `(header + 8n - 1) / 4`, 4-bit stuff count, CRC 17 (n <= 16) or 21
//! with its fixed stuff bits, 13 bits of delimiters, ACK, EOF and IFS.
//!
//! Error frames (as SocketCAN reports them) count as 23 bits: the longest superposed error flag
//! (12), the error delimiter (8) and the IFS (3). This says nothing about the frame the error
//! destroyed.

use std::time::Duration;

use crate::CanFrame;

/// Interframe space (intermission) included in every length here.
pub const IFS_BITS: u32 = 3;
/// Bits an error frame is counted as (see the module docs).
pub const ERROR_FRAME_BITS: u32 = 23;

/// Worst-case number of bits the frame occupies on the wire, stuff bits and the 3-bit
/// interframe space included. RT-safe.
pub fn frame_bits_worst_case(frame: &CanFrame) -> u32 {
    if frame.is_error() {
        return ERROR_FRAME_BITS;
    }
    // At most 64, so the arithmetic below cannot overflow.
    let n = if frame.is_remote() {
        0
    } else {
        frame.len() as u32
    };
    if frame.is_fd() {
        let header = if frame.is_extended() { 41 } else { 22 };
        let dynamic_stuff = (header + 8 * n - 1) / 4;
        let crc = if n <= 16 { 17 } else { 21 };
        let stuff_count = 4;
        let fixed_stuff = 1 + (stuff_count + crc - 1) / 4;
        let tail = 1 + 1 + 1 + 7 + IFS_BITS;
        return header + 8 * n + dynamic_stuff + stuff_count + crc + fixed_stuff + tail;
    }
    let (fixed, stuffed) = if frame.is_extended() {
        (67, 54)
    } else {
        (47, 34)
    };
    fixed + 8 * n + (stuffed + 8 * n - 1) / 4
}

/// Time the frame occupies a bus at `bitrate` bit/s, in nanoseconds, rounded up, worst case
/// (see [`frame_bits_worst_case`]). A bitrate of 0 gives `u64::MAX`. RT-safe.
pub fn frame_time_ns(frame: &CanFrame, bitrate: u32) -> u64 {
    if bitrate == 0 {
        return u64::MAX;
    }
    (u64::from(frame_bits_worst_case(frame)) * 1_000_000_000).div_ceil(u64::from(bitrate))
}

/// Accumulates worst-case frame bits over fixed, back-to-back windows and reports the load of
/// the last complete window: bits / (bitrate × window).
///
/// Feed it every frame seen on the bus (sent and received) with a timestamp on one clock.
/// A userspace bus has no real bitrate limit, so the raw load can exceed 1;
/// [`BusLoadMeter::load`] clamps to 0..=1, [`BusLoadMeter::raw_load`] does not.
#[derive(Clone, Debug)]
pub struct BusLoadMeter {
    bitrate: u32,
    window_ns: u64,
    window_start_ns: Option<u64>,
    bits: u64,
    last_raw_load: f64,
    frames: u64,
}

impl BusLoadMeter {
    /// A meter for a bus at `bitrate` bit/s over windows of `window` (at least 1 ns).
    pub fn new(bitrate: u32, window: Duration) -> Self {
        let window_ns = u64::try_from(window.as_nanos()).unwrap_or(u64::MAX).max(1);
        Self {
            bitrate,
            window_ns,
            window_start_ns: None,
            bits: 0,
            last_raw_load: 0.0,
            frames: 0,
        }
    }

    /// Counts one frame seen at `now_ns`. RT-safe.
    pub fn record(&mut self, frame: &CanFrame, now_ns: u64) {
        self.tick(now_ns);
        self.bits += u64::from(frame_bits_worst_case(frame));
        self.frames += 1;
    }

    /// Closes the windows that ended by `now_ns`. Call it now and then when the bus is idle so
    /// that the load falls back to zero. RT-safe.
    pub fn tick(&mut self, now_ns: u64) {
        let start = *self.window_start_ns.get_or_insert(now_ns);
        if now_ns < start {
            // A clock that stepped back: count the frame in the current window.
            return;
        }
        let elapsed_windows = (now_ns - start) / self.window_ns;
        if elapsed_windows == 0 {
            return;
        }
        // The window that just closed holds the bits; any later closed window was empty.
        self.last_raw_load = if elapsed_windows == 1 {
            self.bits_as_load(self.bits)
        } else {
            0.0
        };
        self.bits = 0;
        self.window_start_ns =
            Some(start.saturating_add(elapsed_windows.saturating_mul(self.window_ns)));
    }

    fn bits_as_load(&self, bits: u64) -> f64 {
        if self.bitrate == 0 {
            return if bits == 0 { 0.0 } else { f64::INFINITY };
        }
        bits as f64 / (f64::from(self.bitrate) * self.window_ns as f64 * 1e-9)
    }

    /// Load of the last complete window, clamped to 0..=1. RT-safe.
    pub fn load(&self) -> f64 {
        self.last_raw_load.clamp(0.0, 1.0)
    }

    /// Load of the last complete window, unclamped (above 1 means more traffic than a real bus
    /// at this bitrate could carry). RT-safe.
    pub fn raw_load(&self) -> f64 {
        self.last_raw_load
    }

    /// Load so far in the current, incomplete window, relative to the whole window. RT-safe.
    pub fn current_window_load(&self) -> f64 {
        self.bits_as_load(self.bits)
    }

    /// Frames recorded since creation.
    pub fn frames(&self) -> u64 {
        self.frames
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn std(n: usize) -> CanFrame {
        CanFrame::new(0x123, &[0x55; 8][..n]).unwrap()
    }
    fn ext(n: usize) -> CanFrame {
        CanFrame::new_extended(0x1ABC_DEF0, &[0x55; 8][..n]).unwrap()
    }

    #[test]
    fn classic_lengths_by_hand() {
        // 47 + 0 + 33/4=8
        assert_eq!(frame_bits_worst_case(&std(0)), 55);
        // 55 + 41/4=10
        assert_eq!(frame_bits_worst_case(&std(1)), 65);
        // 111 + 97/4=24
        assert_eq!(frame_bits_worst_case(&std(8)), 135);
        // 67 + 53/4=13
        assert_eq!(frame_bits_worst_case(&ext(0)), 80);
        // 75 + 61/4=15
        assert_eq!(frame_bits_worst_case(&ext(1)), 90);
        // 131 + 117/4=29
        assert_eq!(frame_bits_worst_case(&ext(8)), 160);
        // Remote frames have no data field.
        assert_eq!(
            frame_bits_worst_case(&CanFrame::new_remote(0x123, 8).unwrap()),
            55
        );
        let ext_rtr = CanFrame::new_remote_with(0x1000, true, 4).unwrap();
        assert_eq!(frame_bits_worst_case(&ext_rtr), 80);
        assert_eq!(
            frame_bits_worst_case(&CanFrame::new_error(0x40, &[0; 8]).unwrap()),
            23
        );
    }

    #[test]
    fn fd_lengths_by_hand() {
        // 22 + 64 + 85/4=21 + 4 + 17 + 6 + 13
        let f = CanFrame::new_fd(0x123, false, &[0; 8]).unwrap();
        assert_eq!(frame_bits_worst_case(&f), 147);
        // 41 + 512 + 552/4=138 + 4 + 21 + 7 + 13
        let f = CanFrame::new_fd(0x123, true, &[0; 64]).unwrap();
        assert_eq!(frame_bits_worst_case(&f), 736);
    }

    #[test]
    fn times_at_common_bitrates() {
        assert_eq!(frame_time_ns(&std(8), 1_000_000), 135_000);
        assert_eq!(frame_time_ns(&std(8), 500_000), 270_000);
        assert_eq!(frame_time_ns(&ext(8), 125_000), 1_280_000);
        // 55 bits at 3 bit/s = 18.33 s, rounded up.
        assert_eq!(frame_time_ns(&std(0), 3), 18_333_333_334);
        assert_eq!(frame_time_ns(&std(0), 0), u64::MAX);
    }

    #[test]
    fn meter_reports_load_of_last_window() {
        // 1 Mbit/s, 1 ms windows: 1000 bits per window.
        let mut m = BusLoadMeter::new(1_000_000, Duration::from_millis(1));
        assert_eq!(m.load(), 0.0);
        // Four 8-byte frames (4 × 135 = 540 bits) in the first window.
        for i in 0..4 {
            m.record(&std(8), 1_000_000 + i * 100_000);
        }
        assert_eq!(m.load(), 0.0, "window not complete yet");
        assert!((m.current_window_load() - 0.54).abs() < 1e-9);
        m.tick(2_000_000);
        assert!((m.load() - 0.54).abs() < 1e-9, "{}", m.load());
        // An empty window follows.
        m.tick(3_000_000);
        assert_eq!(m.load(), 0.0);
        // Overload: 10 frames in one window.
        for i in 0..10 {
            m.record(&std(8), 3_000_000 + i * 10_000);
        }
        m.tick(4_500_000);
        assert!((m.raw_load() - 1.35).abs() < 1e-9);
        assert_eq!(m.load(), 1.0);
        // A long idle gap: the closed windows after the busy one were empty.
        m.record(&std(8), 4_600_000);
        m.tick(10_000_000);
        assert_eq!(m.load(), 0.0);
        assert_eq!(m.frames(), 15);
    }
}
