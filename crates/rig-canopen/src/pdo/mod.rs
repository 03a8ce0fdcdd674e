//! PDOs, one concept per module: the mapping and its allocation-free packing ([`mapping`]),
//! communication parameters ([`comm`]), the standard PDO objects of an object dictionary
//! ([`objects`]), transmission-type semantics ([`trigger`]) and the synchronous RPDO latch
//! ([`latch`]). Everything is re-exported here, so `rig_canopen::pdo::X` paths stay as they
//! were.
//!
//! Only byte-aligned mapping entries (8, 16, 24, ... bits, at most the object's size) are
//! supported. Dummy entries (index 0x0001..=0x0007) are skipped on receive and sent as zeros.

pub mod comm;
pub mod latch;
pub mod mapping;
pub mod objects;
pub mod trigger;

pub use comm::{PdoComm, COB_ID_EXTENDED, COB_ID_INVALID, COB_ID_NO_RTR};
pub use latch::{RpdoLatch, RpdoPayload};
pub use mapping::{MapEntry, PdoMapping, MAX_MAPPED};
pub use objects::{insert_pdo_objects, PdoDefault};
pub use trigger::TpdoTrigger;

use crate::cob::{self, NodeId};
use crate::CanOpenError;

/// Receive or transmit PDO.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum PdoKind {
    /// Received by this node (0x1400.. / 0x1600..).
    Rpdo,
    /// Transmitted by this node (0x1800.. / 0x1A00..).
    Tpdo,
}

impl PdoKind {
    /// Communication parameter index of PDO `num` (1..=4). RT-safe.
    pub const fn comm_index(self, num: u8) -> Result<u16, CanOpenError> {
        if num < 1 || num > 4 {
            return Err(CanOpenError::InvalidPdoNumber(num));
        }
        Ok(match self {
            PdoKind::Rpdo => 0x1400,
            PdoKind::Tpdo => 0x1800,
        } + (num as u16 - 1))
    }
    /// Mapping parameter index of PDO `num` (1..=4). RT-safe.
    pub const fn mapping_index(self, num: u8) -> Result<u16, CanOpenError> {
        match self.comm_index(num) {
            Ok(i) => Ok(i + 0x200),
            Err(e) => Err(e),
        }
    }
    /// Default COB-ID of PDO `num` (1..=4) of `node` in the predefined connection set.
    pub const fn default_cob_id(self, num: u8, node: NodeId) -> Result<u16, CanOpenError> {
        let id = match self {
            PdoKind::Rpdo => cob::rpdo(num, node),
            PdoKind::Tpdo => cob::tpdo(num, node),
        };
        match id {
            Some(i) => Ok(i),
            None => Err(CanOpenError::InvalidPdoNumber(num)),
        }
    }
}

/// The object dictionary the PDO tests map from.
#[cfg(test)]
pub(crate) mod test_od {
    use crate::od::{Access, DataType, Entry, ObjectDictionary, Value};

    pub(crate) fn od_with_app_objects() -> ObjectDictionary {
        let mut od = ObjectDictionary::new();
        od.insert(
            Entry::new(0x6040, 0, DataType::U16, Access::Rw, Value::U16(0))
                .name("Controlword")
                .pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x6041, 0, DataType::U16, Access::Ro, Value::U16(0x0237))
                .name("Statusword")
                .pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x6064, 0, DataType::I32, Access::Ro, Value::I32(-5))
                .name("Position")
                .pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x607A, 0, DataType::I32, Access::Rw, Value::I32(0))
                .name("Target")
                .pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x6060, 0, DataType::I8, Access::Rw, Value::I8(0))
                .name("Mode")
                .pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x2000, 0, DataType::U32, Access::Rw, Value::U32(0)).name("Not mappable"),
        )
        .unwrap();
        od
    }
}
