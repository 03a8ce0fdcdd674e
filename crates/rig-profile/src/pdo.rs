//! The PDO layouts target-rt expects, as the emulated drives' EDS documents them.
//! Encoding and decoding are plain functions so that both sides can be tested against them.

/// Drive TPDO1 (0x180 + node, every SYNC): statusword 0x6041 (u16), position actual 0x6064
/// (i32, encoder counts), current actual 0x6078 (i16, per mille of rated current 0x6075).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriveTpdo1 {
    /// 0x6041 statusword.
    pub statusword: u16,
    /// 0x6064 position actual value (encoder counts).
    pub position: i32,
    /// 0x6078 current actual value (per mille of 0x6075).
    pub current: i16,
}

impl DriveTpdo1 {
    /// Decodes 8 bytes; `None` on a wrong length. RT-safe.
    pub fn decode(data: &[u8]) -> Option<Self> {
        if data.len() != 8 {
            return None;
        }
        Some(Self {
            statusword: u16::from_le_bytes([data[0], data[1]]),
            position: i32::from_le_bytes([data[2], data[3], data[4], data[5]]),
            current: i16::from_le_bytes([data[6], data[7]]),
        })
    }
    /// Encodes to 8 bytes. RT-safe.
    pub fn encode(&self) -> [u8; 8] {
        let mut b = [0u8; 8];
        b[0..2].copy_from_slice(&self.statusword.to_le_bytes());
        b[2..6].copy_from_slice(&self.position.to_le_bytes());
        b[6..8].copy_from_slice(&self.current.to_le_bytes());
        b
    }
}

/// Drive RPDO1 (0x200 + node, synchronous: applied at the next SYNC): controlword 0x6040 (u16),
/// target torque 0x6071 (i16, per mille of rated torque 0x6076), modes of operation 0x6060 (i8).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DriveRpdo1 {
    /// 0x6040 controlword.
    pub controlword: u16,
    /// 0x6071 target torque (per mille of 0x6076).
    pub target_torque: i16,
    /// 0x6060 modes of operation.
    pub mode: i8,
}

impl DriveRpdo1 {
    /// Length of the mapped payload.
    pub const LEN: usize = 5;
    /// Decodes 5 bytes; `None` on a wrong length. RT-safe.
    pub fn decode(data: &[u8]) -> Option<Self> {
        if data.len() != Self::LEN {
            return None;
        }
        Some(Self {
            controlword: u16::from_le_bytes([data[0], data[1]]),
            target_torque: i16::from_le_bytes([data[2], data[3]]),
            mode: data[4] as i8,
        })
    }
    /// Encodes to 5 bytes. RT-safe.
    pub fn encode(&self) -> [u8; Self::LEN] {
        let mut b = [0u8; Self::LEN];
        b[0..2].copy_from_slice(&self.controlword.to_le_bytes());
        b[2..4].copy_from_slice(&self.target_torque.to_le_bytes());
        b[4] = self.mode as u8;
        b
    }
}

/// Force sensor TPDO1 (0x180 + node, every SYNC): Fx, Fy as i32 in millinewton
/// (objects 0x2100:1 and 0x2100:2).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SensorTpdo1 {
    /// Fx, Fy (0x2100:1, :2) in millinewton.
    pub force_mn: [i32; 2],
}

impl SensorTpdo1 {
    /// Decodes 8 bytes; `None` on a wrong length. RT-safe.
    pub fn decode(data: &[u8]) -> Option<Self> {
        if data.len() != 8 {
            return None;
        }
        Some(Self {
            force_mn: [
                i32::from_le_bytes([data[0], data[1], data[2], data[3]]),
                i32::from_le_bytes([data[4], data[5], data[6], data[7]]),
            ],
        })
    }
    /// Encodes to 8 bytes. RT-safe.
    pub fn encode(&self) -> [u8; 8] {
        let mut b = [0u8; 8];
        b[0..4].copy_from_slice(&self.force_mn[0].to_le_bytes());
        b[4..8].copy_from_slice(&self.force_mn[1].to_le_bytes());
        b
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_round_trip_little_endian() {
        let t = DriveTpdo1 {
            statusword: 0x0237,
            position: -123_456,
            current: -1500,
        };
        let b = t.encode();
        assert_eq!(&b[0..2], &[0x37, 0x02]);
        assert_eq!(DriveTpdo1::decode(&b), Some(t));
        assert_eq!(DriveTpdo1::decode(&b[..7]), None);
        let r = DriveRpdo1 {
            controlword: 0x000F,
            target_torque: -32768,
            mode: 10,
        };
        assert_eq!(DriveRpdo1::decode(&r.encode()), Some(r));
        assert_eq!(DriveRpdo1::decode(&[0; 8]), None);
        let s = SensorTpdo1 {
            force_mn: [29_430, -1],
        };
        assert_eq!(SensorTpdo1::decode(&s.encode()), Some(s));
    }
}
