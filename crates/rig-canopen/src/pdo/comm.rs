//! PDO communication parameters (0x1400.. / 0x1800..): [`PdoComm`] and the COB-ID bits.

use crate::od::ObjectDictionary;
use crate::CanOpenError;

/// COB-ID bit 31: PDO does not exist / is not valid.
pub const COB_ID_INVALID: u32 = 1 << 31;
/// COB-ID bit 30: no RTR allowed on this PDO.
pub const COB_ID_NO_RTR: u32 = 1 << 30;
/// COB-ID bit 29: 29-bit identifier.
pub const COB_ID_EXTENDED: u32 = 1 << 29;

/// Communication parameters of one PDO (0x1400.. / 0x1800..).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PdoComm {
    /// COB-ID (sub 1); bit 31 set = invalid.
    pub cob_id: u32,
    /// Transmission type (sub 2): 0 acyclic sync, 1..=240 every n-th SYNC, 252/253 RTR,
    /// 254/255 event-driven.
    pub transmission_type: u8,
    /// Inhibit time in 100 us (sub 3).
    pub inhibit_time: u16,
    /// Event timer in ms (sub 5; 0 = off).
    pub event_timer: u16,
}

impl PdoComm {
    /// True when bit 31 of the COB-ID is clear. RT-safe.
    pub const fn is_valid(&self) -> bool {
        self.cob_id & COB_ID_INVALID == 0
    }
    /// The 11-bit CAN id. RT-safe.
    pub const fn can_id(&self) -> u16 {
        (self.cob_id & 0x7FF) as u16
    }
    /// True for synchronous transmission types (0..=240). RT-safe.
    pub const fn is_synchronous(&self) -> bool {
        self.transmission_type <= 240
    }

    /// Reads sub 1 and 2 (required) and 3 and 5 (0 when absent) of `comm_index`. RT-safe.
    pub fn from_od(od: &ObjectDictionary, comm_index: u16) -> Result<Self, CanOpenError> {
        let odr = |sub, abort| CanOpenError::Od {
            index: comm_index,
            sub,
            abort,
        };
        Ok(PdoComm {
            cob_id: od.get_u32(comm_index, 1).map_err(|a| odr(1, a))?,
            transmission_type: od.get_u8(comm_index, 2).map_err(|a| odr(2, a))?,
            inhibit_time: od.get_u16(comm_index, 3).unwrap_or(0),
            event_timer: od.get_u16(comm_index, 5).unwrap_or(0),
        })
    }

    /// Writes these parameters to `comm_index` from the application. RT-safe.
    pub fn to_od(&self, od: &mut ObjectDictionary, comm_index: u16) -> Result<(), CanOpenError> {
        let odr = |sub, abort| CanOpenError::Od {
            index: comm_index,
            sub,
            abort,
        };
        od.set_u32(comm_index, 1, self.cob_id)
            .map_err(|a| odr(1, a))?;
        od.set_u8(comm_index, 2, self.transmission_type)
            .map_err(|a| odr(2, a))?;
        if od.contains(comm_index, 3) {
            od.set_u16(comm_index, 3, self.inhibit_time)
                .map_err(|a| odr(3, a))?;
        }
        if od.contains(comm_index, 5) {
            od.set_u16(comm_index, 5, self.event_timer)
                .map_err(|a| odr(5, a))?;
        }
        Ok(())
    }
}
