//! EMCY: the emergency object codec and common error codes.

use crate::cob::{self, NodeId};
use crate::{frame, CanFrame, CanOpenError};

/// Error reset or no error.
pub const NO_ERROR: u16 = 0x0000;
/// Generic error.
pub const GENERIC: u16 = 0x1000;
/// Continuous over-current, device output side.
pub const OVER_CURRENT: u16 = 0x2310;
/// DC link over-voltage.
pub const DC_LINK_OVER_VOLTAGE: u16 = 0x3210;
/// DC link under-voltage.
pub const DC_LINK_UNDER_VOLTAGE: u16 = 0x3220;
/// Excess ambient / device temperature.
pub const OVER_TEMPERATURE: u16 = 0x4210;
/// Device hardware.
pub const DEVICE_HARDWARE: u16 = 0x5000;
/// Incremental sensor 1 fault (CiA 402).
pub const INCREMENTAL_SENSOR_FAULT: u16 = 0x7305;
/// Communication, generic (used for the SYNC timeout, as CANopenNode does).
pub const COMMUNICATION: u16 = 0x8100;
/// CAN overrun (objects lost).
pub const CAN_OVERRUN: u16 = 0x8110;
/// Life guard error or heartbeat error.
pub const HEARTBEAT_ERROR: u16 = 0x8130;
/// Recovered from bus off.
pub const BUS_OFF_RECOVERED: u16 = 0x8140;
/// PDO not processed due to length error.
pub const PDO_LENGTH_ERROR: u16 = 0x8210;
/// PDO length exceeded.
pub const PDO_LENGTH_EXCEEDED: u16 = 0x8220;
/// RPDO timeout (deadline of the RPDO event timer missed).
pub const RPDO_TIMEOUT: u16 = 0x8250;
/// Following error (CiA 402).
pub const FOLLOWING_ERROR: u16 = 0x8611;

/// First manufacturer-specific byte (EMCY byte 3) of the communication errors, as
/// CANopenNode's error status bits; bytes 4..7 carry a little-endian info word.
pub mod manufacturer {
    /// RPDO timeout (info: RPDO number 1..=4).
    pub const RPDO_TIMEOUT: u8 = 0x17;
    /// SYNC timeout (info: us since the last SYNC).
    pub const SYNC_TIMEOUT: u8 = 0x18;
    /// Heartbeat consumer timeout (info: producer node id).
    pub const HEARTBEAT_CONSUMER: u8 = 0x1B;
}

/// Error register (0x1001) bits.
pub mod register {
    /// Generic error (set whenever any error is present).
    pub const GENERIC: u8 = 0x01;
    /// Current.
    pub const CURRENT: u8 = 0x02;
    /// Voltage.
    pub const VOLTAGE: u8 = 0x04;
    /// Temperature.
    pub const TEMPERATURE: u8 = 0x08;
    /// Communication error (overrun, error state).
    pub const COMMUNICATION: u8 = 0x10;
    /// Device profile specific.
    pub const DEVICE_PROFILE: u8 = 0x20;
    /// Manufacturer specific.
    pub const MANUFACTURER: u8 = 0x80;
}

/// Standard text of an EMCY error code (CiA 301 table 21, CiA 402 additions); the class for
/// codes without an entry of their own. RT-safe (static strings).
pub fn code_text(code: u16) -> &'static str {
    match code {
        0x0000 => "error reset or no error",
        0x1000 => "generic error",
        0x2310 => "continuous over-current (device output side)",
        0x3210 => "DC link over-voltage",
        0x3220 => "DC link under-voltage",
        0x4210 => "excess temperature device",
        0x5000 => "device hardware",
        0x6000 => "device software",
        0x7305 => "incremental sensor 1 fault",
        0x8100 => "communication (generic)",
        0x8110 => "CAN overrun (objects lost)",
        0x8120 => "CAN in error passive mode",
        0x8130 => "life guard error or heartbeat error",
        0x8140 => "recovered from bus off",
        0x8150 => "CAN-ID collision",
        0x8210 => "PDO not processed due to length error",
        0x8220 => "PDO length exceeded",
        0x8230 => "DAM MPDO not processed, destination object not available",
        0x8240 => "unexpected SYNC data length",
        0x8250 => "RPDO timeout",
        0x8611 => "following error",
        0x8612 => "reference limit",
        0x9000 => "external error",
        0xF000 => "additional functions",
        0xFF00..=0xFFFF => "device specific",
        c => match c >> 12 {
            0x1 => "generic error",
            0x2 => "current",
            0x3 => "voltage",
            0x4 => "temperature",
            0x5 => "device hardware",
            0x6 => "device software",
            0x7 => "additional modules",
            0x8 => "monitoring / communication",
            0x9 => "external error",
            _ => "unknown error code",
        },
    }
}

/// One emergency message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Emcy {
    /// Emergency error code.
    pub code: u16,
    /// Error register (object 0x1001) at the time of the error.
    pub register: u8,
    /// Manufacturer-specific error field.
    pub manufacturer: [u8; 5],
}

impl Emcy {
    /// An EMCY without manufacturer data. RT-safe.
    pub const fn new(code: u16, register: u8) -> Self {
        Emcy {
            code,
            register,
            manufacturer: [0; 5],
        }
    }

    /// The 8 payload bytes. RT-safe.
    pub fn to_bytes(&self) -> [u8; 8] {
        let c = self.code.to_le_bytes();
        let m = self.manufacturer;
        [c[0], c[1], self.register, m[0], m[1], m[2], m[3], m[4]]
    }

    /// Encodes this EMCY as sent by `node` (0x080 + node). RT-safe.
    pub fn encode(&self, node: NodeId) -> CanFrame {
        frame(cob::emcy(node), &self.to_bytes())
    }

    /// Decodes an EMCY frame (0x081..=0x0FF, 8 bytes) into (node, EMCY). RT-safe.
    pub fn decode(f: &CanFrame) -> Result<(u8, Emcy), CanOpenError> {
        if !f.is_classic_data() {
            return Err(CanOpenError::UnexpectedFrameKind);
        }
        let id = f.id();
        if !(0x081..=0x0FF).contains(&id) {
            return Err(CanOpenError::UnexpectedCobId(id));
        }
        let d: &[u8; 8] = f.data().try_into().map_err(|_| CanOpenError::WrongLength {
            expected: 8,
            got: f.len(),
        })?;
        let e = Emcy {
            code: u16::from_le_bytes([d[0], d[1]]),
            register: d[2],
            manufacturer: [d[3], d[4], d[5], d[6], d[7]],
        };
        // Range-checked above: 1..=127.
        Ok(((id & 0x7F) as u8, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let e = Emcy {
            code: OVER_CURRENT,
            register: register::GENERIC | register::CURRENT,
            manufacturer: [1, 2, 3, 4, 5],
        };
        let f = e.encode(NodeId::new(6).unwrap());
        assert_eq!(f.id(), 0x86);
        assert_eq!(f.data(), &[0x10, 0x23, 0x03, 1, 2, 3, 4, 5]);
        assert_eq!(Emcy::decode(&f).unwrap(), (6, e));
    }

    #[test]
    fn decode_rejects() {
        assert!(Emcy::decode(&CanFrame::new(0x80, &[0; 8]).unwrap()).is_err());
        assert!(Emcy::decode(&CanFrame::new(0x100, &[0; 8]).unwrap()).is_err());
        assert!(Emcy::decode(&CanFrame::new(0x81, &[0; 7]).unwrap()).is_err());
        assert!(Emcy::decode(&CanFrame::new_remote(0x81, 8).unwrap()).is_err());
    }

    #[test]
    fn codes() {
        assert_eq!(
            [
                NO_ERROR,
                OVER_CURRENT,
                DC_LINK_OVER_VOLTAGE,
                HEARTBEAT_ERROR,
                CAN_OVERRUN
            ],
            [0x0000, 0x2310, 0x3210, 0x8130, 0x8110]
        );
        assert_eq!(
            [PDO_LENGTH_ERROR, INCREMENTAL_SENSOR_FAULT, DEVICE_HARDWARE],
            [0x8210, 0x7305, 0x5000]
        );
    }
}

#[cfg(test)]
mod text_tests {
    use super::*;

    #[test]
    fn standard_texts_and_classes() {
        assert_eq!(
            code_text(HEARTBEAT_ERROR),
            "life guard error or heartbeat error"
        );
        assert_eq!(code_text(0x8250), "RPDO timeout");
        assert_eq!(code_text(0x3221), "voltage");
        assert_eq!(code_text(0xFF01), "device specific");
    }
}
