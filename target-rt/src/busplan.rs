//! Start-up bus budget: does one cycle's planned PDO traffic fit the cycle period?
//!
//! One cycle puts on the wire: one RPDO1 per drive (5 bytes), the SYNC (1-byte counter), one
//! TPDO1 per drive (8 bytes) and the force sensor's TPDO1 (8 bytes): the default mappings;
//! [`BusPlan::for_cycle_with`] takes those of a drive profile file. Frame lengths are the
//! worst case of [`rig_can::busload`] (stuff bits and the 3-bit interframe space included), so
//! a plan that fits here fits on a real bus at that bitrate, heartbeats and SDO aside (those
//! are sporadic: about 3 frames per 100 ms).
//!
//! Sans-I/O: plain arithmetic, computed once before the cycle thread starts.

use rig_can::{frame_bits_worst_case, CanFrame};
use rig_canopen::cob;
use rig_profile::pdo::DriveRpdo1;

/// The bitrate a rig bus runs at unless told otherwise (bit/s).
pub const DEFAULT_BITRATE: u32 = 1_000_000;

/// Why a plan cannot be computed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BusPlanError {
    /// A bitrate of zero carries nothing.
    #[error("bitrate must be positive")]
    ZeroBitrate,
    /// A period of zero leaves no time for any frame.
    #[error("cycle period must be positive")]
    ZeroPeriod,
    /// A node id that CANopen does not allow (1..=127).
    #[error("node id {0} is outside 1..=127")]
    BadNode(u8),
    /// A planned frame could not be built (cannot happen for valid node ids).
    #[error("cannot build the planned frame with COB-ID {0:#05x}")]
    Frame(u16),
}

/// Payload bytes of the cyclic PDOs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoLengths {
    /// Each drive's command RPDO1 (bytes; 5 with the default mapping).
    pub drive_rpdo: usize,
    /// Each drive's feedback TPDO1 (bytes; 8 with the default mapping).
    pub drive_tpdo: usize,
    /// The sensor's mapping is read back at bring-up: 8 (the worst case) unless a profile
    /// file maps it.
    pub sensor_tpdo: usize,
}

impl Default for PdoLengths {
    fn default() -> Self {
        Self {
            drive_rpdo: DriveRpdo1::LEN,
            drive_tpdo: 8,
            sensor_tpdo: 8,
        }
    }
}

/// One cycle's planned traffic against the period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusPlan {
    /// Bus bitrate (bit/s).
    pub bitrate: u32,
    /// Cycle period (ns).
    pub period_ns: u64,
    /// Frames per cycle.
    pub frames: u32,
    /// Worst-case bits per cycle.
    pub bits: u64,
    /// Worst-case wire time per cycle (ns), rounded up.
    pub wire_ns: u64,
}

impl BusPlan {
    /// Plans a cycle for `drives` (node ids) and an optional force `sensor` node with the
    /// default PDO lengths (RPDO1 5, TPDO1 8, sensor 8 bytes). Not RT-safe (called once at
    /// start-up; builds a handful of frames).
    pub fn for_cycle(
        drives: &[u8],
        sensor: Option<u8>,
        bitrate: u32,
        period_us: u64,
    ) -> Result<Self, BusPlanError> {
        Self::for_cycle_with(drives, sensor, PdoLengths::default(), bitrate, period_us)
    }

    /// [`BusPlan::for_cycle`] with the PDO lengths of the mappings target-rt writes (a drive
    /// profile file changes them).
    pub fn for_cycle_with(
        drives: &[u8],
        sensor: Option<u8>,
        lengths: PdoLengths,
        bitrate: u32,
        period_us: u64,
    ) -> Result<Self, BusPlanError> {
        if bitrate == 0 {
            return Err(BusPlanError::ZeroBitrate);
        }
        if period_us == 0 {
            return Err(BusPlanError::ZeroPeriod);
        }
        let node_ok = |n: u8| {
            if (1..=127).contains(&n) {
                Ok(u16::from(n))
            } else {
                Err(BusPlanError::BadNode(n))
            }
        };
        // Build the real frames so that the lengths come from the same arithmetic as the
        // run-time meter; payload values do not matter for the worst case.
        let mut frames: Vec<CanFrame> = Vec::with_capacity(2 * drives.len() + 2);
        for &d in drives {
            let d = node_ok(d)?;
            frames.push(std_frame(cob::RPDO_BASE[0] + d, lengths.drive_rpdo)?);
            frames.push(std_frame(cob::TPDO_BASE[0] + d, lengths.drive_tpdo)?);
        }
        frames.push(std_frame(cob::SYNC, 1)?);
        if let Some(s) = sensor {
            frames.push(std_frame(
                cob::TPDO_BASE[0] + node_ok(s)?,
                lengths.sensor_tpdo,
            )?);
        }
        let bits: u64 = frames
            .iter()
            .map(|f| u64::from(frame_bits_worst_case(f)))
            .sum();
        let wire_ns = (bits * 1_000_000_000).div_ceil(u64::from(bitrate));
        Ok(Self {
            bitrate,
            period_ns: period_us.saturating_mul(1000),
            frames: u32::try_from(frames.len()).unwrap_or(u32::MAX),
            bits,
            wire_ns,
        })
    }

    /// Planned wire time as a fraction of the period (above 1 does not fit). RT-safe.
    pub fn load(&self) -> f64 {
        self.wire_ns as f64 / self.period_ns as f64
    }

    /// Whether the planned traffic fits in one period. RT-safe.
    pub fn fits(&self) -> bool {
        self.wire_ns <= self.period_ns
    }

    /// How much longer than the period the traffic takes (ns); 0 when it fits. RT-safe.
    pub fn excess_ns(&self) -> u64 {
        self.wire_ns.saturating_sub(self.period_ns)
    }

    /// The start-up warning for a plan that does not fit, `None` when it fits. Not RT-safe.
    pub fn warning(&self) -> Option<String> {
        if self.fits() {
            return None;
        }
        let wire_us = self.wire_ns as f64 / 1000.0;
        let period_us = self.period_ns as f64 / 1000.0;
        let excess_us = self.excess_ns() as f64 / 1000.0;
        let min_period_us = self.wire_ns.div_ceil(1000);
        let min_bitrate = (self.bits * 1_000_000_000).div_ceil(self.period_ns);
        Some(format!(
            "planned bus traffic does not fit the cycle: {} frames, {} bits worst case take \
             {wire_us:.1} us at {} bit/s, {excess_us:.1} us more than the {period_us:.1} us \
             period (load {:.0} %); use --period-us {min_period_us} or more, or a bitrate of at \
             least {min_bitrate} bit/s",
            self.frames,
            self.bits,
            self.bitrate,
            self.load() * 100.0,
        ))
    }
}

fn std_frame(id: u16, len: usize) -> Result<CanFrame, BusPlanError> {
    let data = [0u8; 8];
    CanFrame::new(id, &data[..len.min(8)]).map_err(|_| BusPlanError::Frame(id))
}

#[cfg(test)]
mod tests {

    #[test]
    fn profile_lengths_change_the_plan() {
        let d = BusPlan::for_cycle(&[1, 2], Some(0x10), 1_000_000, 1000).unwrap();
        let same =
            BusPlan::for_cycle_with(&[1, 2], Some(0x10), PdoLengths::default(), 1_000_000, 1000)
                .unwrap();
        assert_eq!(d, same);
        let vendor = PdoLengths {
            drive_rpdo: 7,
            drive_tpdo: 6,
            sensor_tpdo: 6,
        };
        let v = BusPlan::for_cycle_with(&[1, 2], Some(0x10), vendor, 1_000_000, 1000).unwrap();
        assert_eq!(v.frames, d.frames);
        assert!(v.bits != d.bits);
    }

    use super::*;

    // Hand-computed classic standard frames, worst case: 47 + 8n bits + (34 + 8n - 1) / 4 stuff.
    // SYNC n=1: 55 + 41/4=10 -> 65. RPDO1 n=5: 87 + 73/4=18 -> 105. TPDO1 n=8: 111 + 24 -> 135.
    const SYNC: u64 = 65;
    const RPDO: u64 = 105;
    const TPDO: u64 = 135;

    #[test]
    fn two_drives_and_sensor_at_1_mbit() {
        let p = BusPlan::for_cycle(&[1, 2], Some(0x10), 1_000_000, 1000).unwrap();
        assert_eq!(p.frames, 6);
        assert_eq!(p.bits, SYNC + 2 * RPDO + 3 * TPDO);
        assert_eq!(p.bits, 680);
        assert_eq!(p.wire_ns, 680_000);
        assert!((p.load() - 0.68).abs() < 1e-12);
        assert!(p.fits());
        assert_eq!(p.excess_ns(), 0);
        assert_eq!(p.warning(), None);
    }

    #[test]
    fn three_drives_no_sensor() {
        let p = BusPlan::for_cycle(&[1, 2, 3], None, 1_000_000, 1000).unwrap();
        assert_eq!(p.frames, 7);
        assert_eq!(p.bits, SYNC + 3 * RPDO + 3 * TPDO);
        assert_eq!(p.bits, 785);
    }

    #[test]
    fn half_bitrate_does_not_fit_and_says_by_how_much() {
        let p = BusPlan::for_cycle(&[1, 2], Some(0x10), 500_000, 1000).unwrap();
        assert_eq!(p.wire_ns, 1_360_000);
        assert!(!p.fits());
        assert_eq!(p.excess_ns(), 360_000);
        assert!((p.load() - 1.36).abs() < 1e-12);
        let w = p.warning().unwrap();
        assert!(w.contains("1360.0 us at 500000 bit/s"), "{w}");
        assert!(w.contains("360.0 us more than the 1000.0 us period"), "{w}");
        assert!(w.contains("load 136 %"), "{w}");
        assert!(w.contains("--period-us 1360"), "{w}");
        assert!(w.contains("680000 bit/s"), "{w}");
    }

    #[test]
    fn exact_fit_is_a_fit() {
        // 680 bits in 680 us at 1 Mbit/s.
        let p = BusPlan::for_cycle(&[1, 2], Some(0x10), 1_000_000, 680).unwrap();
        assert!(p.fits());
        assert_eq!(p.load(), 1.0);
        let p = BusPlan::for_cycle(&[1, 2], Some(0x10), 1_000_000, 679).unwrap();
        assert!(!p.fits());
        assert_eq!(p.excess_ns(), 1000);
    }

    #[test]
    fn odd_bitrate_rounds_wire_time_up() {
        // 680 bits at 3 bit/s = 226.666.. s.
        let p = BusPlan::for_cycle(&[1, 2], Some(0x10), 3, 1000).unwrap();
        assert_eq!(p.wire_ns, 226_666_666_667);
    }

    #[test]
    fn rejects_bad_input() {
        assert_eq!(
            BusPlan::for_cycle(&[1], None, 0, 1000),
            Err(BusPlanError::ZeroBitrate)
        );
        assert_eq!(
            BusPlan::for_cycle(&[1], None, 1_000_000, 0),
            Err(BusPlanError::ZeroPeriod)
        );
        assert_eq!(
            BusPlan::for_cycle(&[0], None, 1_000_000, 1000),
            Err(BusPlanError::BadNode(0))
        );
        assert_eq!(
            BusPlan::for_cycle(&[1], Some(200), 1_000_000, 1000),
            Err(BusPlanError::BadNode(200))
        );
    }
}
