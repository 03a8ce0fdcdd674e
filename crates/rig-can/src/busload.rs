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
}
