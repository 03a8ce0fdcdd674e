//! The CAN frame value type shared by every bus and codec.

use crate::BusError;

/// Largest payload of a classic CAN frame.
pub const CLASSIC_MAX_LEN: usize = 8;
/// Largest payload of a CAN FD frame.
pub const FD_MAX_LEN: usize = 64;
/// Largest standard (11-bit) identifier.
pub const STANDARD_ID_MAX: u32 = 0x7FF;
/// Largest extended (29-bit) identifier.
pub const EXTENDED_ID_MAX: u32 = 0x1FFF_FFFF;

/// One CAN frame. `Copy` and allocation-free so that it can cross the cycle thread.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct CanFrame {
    id: u32,
    extended: bool,
    remote: bool,
    error: bool,
    fd: bool,
    len: u8,
    data: [u8; FD_MAX_LEN],
}

impl CanFrame {
    /// A classic data frame with an 11-bit id. RT-safe.
    pub fn new(id: u16, data: &[u8]) -> Result<Self, BusError> {
        Self::build(u32::from(id), false, false, false, data)
    }

    /// A classic data frame with a 29-bit id. RT-safe.
    pub fn new_extended(id: u32, data: &[u8]) -> Result<Self, BusError> {
        Self::build(id, true, false, false, data)
    }

    /// A CAN FD data frame. RT-safe.
    pub fn new_fd(id: u32, extended: bool, data: &[u8]) -> Result<Self, BusError> {
        Self::build(id, extended, false, true, data)
    }

    /// A remote (RTR) frame asking for `dlc` bytes. RT-safe.
    pub fn new_remote(id: u16, dlc: u8) -> Result<Self, BusError> {
        if usize::from(dlc) > CLASSIC_MAX_LEN {
            return Err(BusError::InvalidFrame("remote frame dlc above 8"));
        }
        let mut f = Self::build(u32::from(id), false, false, false, &[])?;
        f.remote = true;
        f.len = dlc;
        Ok(f)
    }

    /// A remote (RTR) frame with an 11-bit (`extended == false`) or 29-bit id asking for `dlc`
    /// bytes. RT-safe.
    pub fn new_remote_with(id: u32, extended: bool, dlc: u8) -> Result<Self, BusError> {
        if usize::from(dlc) > CLASSIC_MAX_LEN {
            return Err(BusError::InvalidFrame("remote frame dlc above 8"));
        }
        let mut f = Self::build(id, extended, true, false, &[])?;
        f.len = dlc;
        Ok(f)
    }

    /// An error frame as SocketCAN reports it (`id` holds the CAN_ERR_* class bits, `data` the
    /// details). RT-safe.
    pub fn new_error(class: u32, data: &[u8]) -> Result<Self, BusError> {
        let mut f = Self::build(0, false, false, false, data)?;
        f.id = class & EXTENDED_ID_MAX;
        f.error = true;
        Ok(f)
    }

    /// Builds and validates a frame the way python-can validates a message. RT-safe.
    pub fn build(
        id: u32,
        extended: bool,
        remote: bool,
        fd: bool,
        data: &[u8],
    ) -> Result<Self, BusError> {
        let max_id = if extended {
            EXTENDED_ID_MAX
        } else {
            STANDARD_ID_MAX
        };
        if id > max_id {
            return Err(BusError::InvalidFrame(if extended {
                "extended id above 0x1FFFFFFF"
            } else {
                "standard id above 0x7FF"
            }));
        }
        let max_len = if fd { FD_MAX_LEN } else { CLASSIC_MAX_LEN };
        if data.len() > max_len {
            return Err(BusError::InvalidFrame(if fd {
                "CAN FD payload above 64 bytes"
            } else {
                "classic CAN payload above 8 bytes"
            }));
        }
        if fd && !is_valid_fd_len(data.len()) {
            return Err(BusError::InvalidFrame(
                "CAN FD payload length is not a valid DLC length",
            ));
        }
        if fd && remote {
            return Err(BusError::InvalidFrame("CAN FD has no remote frames"));
        }
        let mut buf = [0u8; FD_MAX_LEN];
        buf[..data.len()].copy_from_slice(data);
        Ok(Self {
            id,
            extended,
            remote,
            error: false,
            fd,
            // Checked above: at most 64.
            len: data.len() as u8,
            data: buf,
        })
    }

    /// Arbitration id (11 or 29 bits; for an error frame, the error class bits).
    pub fn id(&self) -> u32 {
        self.id
    }
    /// True for a 29-bit identifier.
    pub fn is_extended(&self) -> bool {
        self.extended
    }
    /// True for a remote transmission request.
    pub fn is_remote(&self) -> bool {
        self.remote
    }
    /// True for an error frame.
    pub fn is_error(&self) -> bool {
        self.error
    }
    /// True for a CAN FD frame.
    pub fn is_fd(&self) -> bool {
        self.fd
    }
    /// True for a classic data frame: an 11-bit identifier, not remote, error or FD (what
    /// CANopen's services carry). RT-safe.
    pub fn is_classic_data(&self) -> bool {
        !self.extended && !self.remote && !self.error && !self.fd
    }
    /// Payload length in bytes (for a remote frame: the requested dlc).
    pub fn len(&self) -> usize {
        usize::from(self.len)
    }
    /// True when the frame carries no payload.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// The payload (empty for a remote frame).
    pub fn data(&self) -> &[u8] {
        if self.remote {
            &[]
        } else {
            &self.data[..usize::from(self.len)]
        }
    }
}

impl core::fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if self.extended {
            write!(f, "{:08X}", self.id)?;
        } else {
            write!(f, "{:03X}", self.id)?;
        }
        if self.error {
            write!(f, " ERR")?;
        }
        if self.remote {
            return write!(f, " R{}", self.len);
        }
        write!(f, " [{}]", self.len)?;
        for b in self.data() {
            write!(f, " {b:02X}")?;
        }
        Ok(())
    }
}

/// CAN FD payload lengths that a DLC can express.
pub fn is_valid_fd_len(len: usize) -> bool {
    len <= 8 || matches!(len, 12 | 16 | 20 | 24 | 32 | 48 | 64)
}

/// A frame as received, with the receive time in nanoseconds on the bus's clock
/// (kernel timestamp for SocketCAN, `CLOCK_MONOTONIC` read at receive for UDP, the injected
/// clock for the in-memory bus).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReceivedFrame {
    /// The frame.
    pub frame: CanFrame,
    /// Receive time (ns) on the bus's clock, as above.
    pub timestamp_ns: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classic_data_is_standard_id_data_and_nothing_else() {
        let data = [1u8, 2, 3];
        assert!(CanFrame::new(0x181, &data).unwrap().is_classic_data());
        for other in [
            CanFrame::new_extended(0x181, &data).unwrap(),
            CanFrame::new_fd(0x181, false, &data).unwrap(),
            CanFrame::new_remote(0x181, 3).unwrap(),
            CanFrame::new_error(0x004, &[0; 8]).unwrap(),
        ] {
            assert!(!other.is_classic_data(), "{other:?}");
        }
    }
}
