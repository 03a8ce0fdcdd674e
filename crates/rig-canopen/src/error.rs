//! Error types: [`CanOpenError`] for codecs and configuration, [`SdoAbort`] for SDO.

use core::fmt;

/// Errors of the frame codecs and of the configuration helpers. `Copy`, so returning one on a
/// cycle-thread path does not allocate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum CanOpenError {
    /// A node id outside 1..=127.
    #[error("invalid node id {0} (must be 1..=127)")]
    InvalidNodeId(u8),
    /// The frame's COB-ID is not the one this decoder handles.
    #[error("unexpected COB-ID 0x{0:03X}")]
    UnexpectedCobId(u32),
    /// Remote, extended, error or FD frame where a classic data frame was expected.
    #[error("unexpected frame kind (remote, extended, error or FD)")]
    UnexpectedFrameKind,
    /// The payload length is not what the protocol defines.
    #[error("wrong payload length: expected {expected}, got {got}")]
    WrongLength {
        /// Expected number of bytes.
        expected: usize,
        /// Received number of bytes.
        got: usize,
    },
    /// An NMT command byte that CiA 301 does not define.
    #[error("unknown NMT command 0x{0:02X}")]
    UnknownNmtCommand(u8),
    /// A heartbeat state byte that CiA 301 does not define.
    #[error("unknown NMT state byte 0x{0:02X}")]
    UnknownNmtState(u8),
    /// A SYNC counter outside 1..=240 or an invalid overflow value.
    #[error("invalid SYNC counter or overflow value {0}")]
    InvalidSyncCounter(u8),
    /// A received PDO whose length differs from its mapping (EMCY 0x8210 when shorter,
    /// 0x8220 when longer: see [`CanOpenError::emcy_code`]).
    #[error("PDO length error: mapping needs {expected} bytes, got {got}")]
    PdoLength {
        /// Bytes the mapping needs.
        expected: usize,
        /// Bytes received.
        got: usize,
    },
    /// A PDO mapping that cannot be used (too many entries, more than 64 bits, not byte
    /// aligned, object missing or not mappable).
    #[error("invalid PDO mapping: {0}")]
    InvalidPdoMapping(&'static str),
    /// A PDO number outside 1..=4.
    #[error("invalid PDO number {0} (must be 1..=4)")]
    InvalidPdoNumber(u8),
    /// An object dictionary access failed.
    #[error("object dictionary 0x{index:04X}sub{sub}: {abort}")]
    Od {
        /// Object index.
        index: u16,
        /// Subindex.
        sub: u8,
        /// The SDO abort code the access produced.
        abort: SdoAbort,
    },
    /// The object dictionary already holds this entry.
    #[error("duplicate object dictionary entry 0x{index:04X}sub{sub}")]
    DuplicateEntry {
        /// Object index.
        index: u16,
        /// Subindex.
        sub: u8,
    },
    /// An entry whose value, limits or type do not agree.
    #[error("invalid object dictionary entry 0x{index:04X}sub{sub}: {reason}")]
    InvalidEntry {
        /// Object index.
        index: u16,
        /// Subindex.
        sub: u8,
        /// Why.
        reason: &'static str,
    },
    /// A fixed-capacity table or buffer is full.
    #[error("capacity exceeded: {0}")]
    Capacity(&'static str),
}

impl CanOpenError {
    /// The EMCY error code a device sends for this error, where CiA 301 defines one
    /// (0x8210 PDO too short, 0x8220 PDO too long). RT-safe.
    pub fn emcy_code(&self) -> Option<u16> {
        match *self {
            CanOpenError::PdoLength { expected, got } if got < expected => {
                Some(crate::emcy::PDO_LENGTH_ERROR)
            }
            CanOpenError::PdoLength { .. } => Some(crate::emcy::PDO_LENGTH_EXCEEDED),
            _ => None,
        }
    }
}

/// An SDO abort code (CiA 301 table 22). A newtype over the `u32` so that codes received from
/// other devices that this crate does not name survive unchanged.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct SdoAbort(pub u32);

impl SdoAbort {
    /// Toggle bit not alternated.
    pub const TOGGLE_BIT: SdoAbort = SdoAbort(0x0503_0000);
    /// SDO protocol timed out.
    pub const TIMEOUT: SdoAbort = SdoAbort(0x0504_0000);
    /// Client/server command specifier not valid or unknown.
    pub const UNKNOWN_COMMAND: SdoAbort = SdoAbort(0x0504_0001);
    /// Invalid block size (block mode).
    pub const INVALID_BLOCK_SIZE: SdoAbort = SdoAbort(0x0504_0002);
    /// Out of memory.
    pub const OUT_OF_MEMORY: SdoAbort = SdoAbort(0x0504_0005);
    /// Unsupported access to an object.
    pub const UNSUPPORTED_ACCESS: SdoAbort = SdoAbort(0x0601_0000);
    /// Attempt to read a write-only object.
    pub const WRITE_ONLY: SdoAbort = SdoAbort(0x0601_0001);
    /// Attempt to write a read-only (or constant) object.
    pub const READ_ONLY: SdoAbort = SdoAbort(0x0601_0002);
    /// Object does not exist in the object dictionary.
    pub const NO_OBJECT: SdoAbort = SdoAbort(0x0602_0000);
    /// Object cannot be mapped to the PDO.
    pub const NOT_MAPPABLE: SdoAbort = SdoAbort(0x0604_0041);
    /// The number and length of the objects to be mapped would exceed the PDO length.
    pub const PDO_LENGTH_EXCEEDED: SdoAbort = SdoAbort(0x0604_0042);
    /// General parameter incompatibility.
    pub const PARAMETER_INCOMPATIBLE: SdoAbort = SdoAbort(0x0604_0043);
    /// General internal incompatibility in the device.
    pub const INTERNAL_INCOMPATIBLE: SdoAbort = SdoAbort(0x0604_0047);
    /// Access failed due to a hardware error.
    pub const HARDWARE_ERROR: SdoAbort = SdoAbort(0x0606_0000);
    /// Data type does not match, length of service parameter does not match.
    pub const LENGTH_MISMATCH: SdoAbort = SdoAbort(0x0607_0010);
    /// Data type does not match, length of service parameter too high.
    pub const LENGTH_TOO_HIGH: SdoAbort = SdoAbort(0x0607_0012);
    /// Data type does not match, length of service parameter too low.
    pub const LENGTH_TOO_LOW: SdoAbort = SdoAbort(0x0607_0013);
    /// Sub-index does not exist.
    pub const NO_SUBINDEX: SdoAbort = SdoAbort(0x0609_0011);
    /// Invalid value for parameter (download only): value range exceeded.
    pub const VALUE_RANGE: SdoAbort = SdoAbort(0x0609_0030);
    /// Value of parameter written too high.
    pub const VALUE_TOO_HIGH: SdoAbort = SdoAbort(0x0609_0031);
    /// Value of parameter written too low.
    pub const VALUE_TOO_LOW: SdoAbort = SdoAbort(0x0609_0032);
    /// Maximum value is less than minimum value.
    pub const MAX_LESS_THAN_MIN: SdoAbort = SdoAbort(0x0609_0036);
    /// General error.
    pub const GENERAL: SdoAbort = SdoAbort(0x0800_0000);
    /// Data cannot be transferred or stored to the application.
    pub const CANNOT_TRANSFER: SdoAbort = SdoAbort(0x0800_0020);
    /// Data cannot be transferred because of local control.
    pub const LOCAL_CONTROL: SdoAbort = SdoAbort(0x0800_0021);
    /// Data cannot be transferred because of the present device state.
    pub const DEVICE_STATE: SdoAbort = SdoAbort(0x0800_0022);
    /// No data available.
    pub const NO_DATA: SdoAbort = SdoAbort(0x0800_0024);

    /// The raw 32-bit abort code. RT-safe.
    pub const fn code(self) -> u32 {
        self.0
    }

    /// CiA 301's text for this code, or `"unknown abort code"`. RT-safe.
    pub fn text(self) -> &'static str {
        match self.0 {
            0x0503_0000 => "toggle bit not alternated",
            0x0504_0000 => "SDO protocol timed out",
            0x0504_0001 => "client/server command specifier not valid or unknown",
            0x0504_0002 => "invalid block size",
            0x0504_0003 => "invalid sequence number",
            0x0504_0004 => "CRC error",
            0x0504_0005 => "out of memory",
            0x0601_0000 => "unsupported access to an object",
            0x0601_0001 => "attempt to read a write only object",
            0x0601_0002 => "attempt to write a read only object",
            0x0602_0000 => "object does not exist in the object dictionary",
            0x0604_0041 => "object cannot be mapped to the PDO",
            0x0604_0042 => "the number and length of the objects to be mapped would exceed PDO length",
            0x0604_0043 => "general parameter incompatibility reason",
            0x0604_0047 => "general internal incompatibility in the device",
            0x0606_0000 => "access failed due to a hardware error",
            0x0607_0010 => "data type does not match, length of service parameter does not match",
            0x0607_0012 => "data type does not match, length of service parameter too high",
            0x0607_0013 => "data type does not match, length of service parameter too low",
            0x0609_0011 => "sub-index does not exist",
            0x0609_0030 => "invalid value for parameter (value range exceeded)",
            0x0609_0031 => "value of parameter written too high",
            0x0609_0032 => "value of parameter written too low",
            0x0609_0036 => "maximum value is less than minimum value",
            0x060A_0023 => "resource not available: SDO connection",
            0x0800_0000 => "general error",
            0x0800_0020 => "data cannot be transferred or stored to the application",
            0x0800_0021 => "data cannot be transferred or stored to the application because of local control",
            0x0800_0022 => "data cannot be transferred or stored to the application because of the present device state",
            0x0800_0023 => "object dictionary dynamic generation fails or no object dictionary is present",
            0x0800_0024 => "no data available",
            _ => "unknown abort code",
        }
    }
}

impl fmt::Display for SdoAbort {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "SDO abort 0x{:08X}: {}", self.0, self.text())
    }
}

impl fmt::Debug for SdoAbort {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "SdoAbort(0x{:08X})", self.0)
    }
}

impl std::error::Error for SdoAbort {}

impl From<u32> for SdoAbort {
    fn from(code: u32) -> Self {
        SdoAbort(code)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn abort_code_and_text() {
        assert_eq!(SdoAbort::TOGGLE_BIT.code(), 0x0503_0000);
        assert_eq!(
            SdoAbort::NO_OBJECT.to_string(),
            "SDO abort 0x06020000: object does not exist in the object dictionary"
        );
        assert_eq!(SdoAbort(0x1234_5678).text(), "unknown abort code");
    }

    #[test]
    fn pdo_length_emcy_codes() {
        let short = CanOpenError::PdoLength {
            expected: 4,
            got: 2,
        };
        let long = CanOpenError::PdoLength {
            expected: 4,
            got: 6,
        };
        assert_eq!(short.emcy_code(), Some(0x8210));
        assert_eq!(long.emcy_code(), Some(0x8220));
        assert_eq!(CanOpenError::InvalidNodeId(0).emcy_code(), None);
    }
}
