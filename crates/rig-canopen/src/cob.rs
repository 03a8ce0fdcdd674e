//! COB-IDs of the CiA 301 predefined connection set.

use crate::CanOpenError;

/// NMT module control (master to all).
pub const NMT: u16 = 0x000;
/// SYNC.
pub const SYNC: u16 = 0x080;
/// EMCY base (+ node id).
pub const EMCY_BASE: u16 = 0x080;
/// TIME stamp.
pub const TIME: u16 = 0x100;
/// TPDO1..4 bases (+ node id), indexed by PDO number - 1.
pub const TPDO_BASE: [u16; 4] = [0x180, 0x280, 0x380, 0x480];
/// RPDO1..4 bases (+ node id), indexed by PDO number - 1.
pub const RPDO_BASE: [u16; 4] = [0x200, 0x300, 0x400, 0x500];
/// SDO server to client base (+ node id).
pub const SDO_TX_BASE: u16 = 0x580;
/// SDO client to server base (+ node id).
pub const SDO_RX_BASE: u16 = 0x600;
/// Heartbeat / boot-up base (+ node id).
pub const HEARTBEAT_BASE: u16 = 0x700;

/// A CANopen node id, 1..=127.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct NodeId(u8);

impl NodeId {
    /// Checks that `id` is in 1..=127. RT-safe.
    pub const fn new(id: u8) -> Result<Self, CanOpenError> {
        if id >= 1 && id <= 127 {
            Ok(NodeId(id))
        } else {
            Err(CanOpenError::InvalidNodeId(id))
        }
    }
    /// The raw id. RT-safe.
    pub const fn get(self) -> u8 {
        self.0
    }
}

impl TryFrom<u8> for NodeId {
    type Error = CanOpenError;
    fn try_from(id: u8) -> Result<Self, CanOpenError> {
        NodeId::new(id)
    }
}

impl core::fmt::Display for NodeId {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// EMCY COB-ID of `node`. RT-safe.
pub const fn emcy(node: NodeId) -> u16 {
    EMCY_BASE + node.0 as u16
}
/// TPDO`num` (1..=4) COB-ID of `node`; `None` for another `num`. RT-safe.
pub const fn tpdo(num: u8, node: NodeId) -> Option<u16> {
    if num >= 1 && num <= 4 {
        Some(TPDO_BASE[(num - 1) as usize] + node.0 as u16)
    } else {
        None
    }
}
/// RPDO`num` (1..=4) COB-ID of `node`; `None` for another `num`. RT-safe.
pub const fn rpdo(num: u8, node: NodeId) -> Option<u16> {
    if num >= 1 && num <= 4 {
        Some(RPDO_BASE[(num - 1) as usize] + node.0 as u16)
    } else {
        None
    }
}
/// SDO server-to-client COB-ID of `node` (0x580 + node). RT-safe.
pub const fn sdo_tx(node: NodeId) -> u16 {
    SDO_TX_BASE + node.0 as u16
}
/// SDO client-to-server COB-ID of `node` (0x600 + node). RT-safe.
pub const fn sdo_rx(node: NodeId) -> u16 {
    SDO_RX_BASE + node.0 as u16
}
/// Heartbeat / boot-up COB-ID of `node` (0x700 + node). RT-safe.
pub const fn heartbeat(node: NodeId) -> u16 {
    HEARTBEAT_BASE + node.0 as u16
}

/// What a COB-ID of the predefined connection set carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CobFunction {
    /// NMT module control (0x000).
    Nmt,
    /// SYNC (0x080).
    Sync,
    /// EMCY of a node (0x080 + node).
    Emcy(u8),
    /// TPDO (number 1..=4, node).
    Tpdo(u8, u8),
    /// RPDO (number 1..=4, node).
    Rpdo(u8, u8),
    /// SDO server to client (0x580 + node).
    SdoTx(u8),
    /// SDO client to server (0x600 + node).
    SdoRx(u8),
    /// Heartbeat or boot-up (0x700 + node).
    Heartbeat(u8),
}

/// Classifies an 11-bit COB-ID; `None` for ids outside the predefined connection set (TIME,
/// LSS, node id 0 in a per-node range, ids above 0x7FF). RT-safe.
pub fn classify(id: u16) -> Option<CobFunction> {
    if id == NMT {
        return Some(CobFunction::Nmt);
    }
    if id == SYNC {
        return Some(CobFunction::Sync);
    }
    if id > 0x7FF {
        return None;
    }
    let base = id & 0x780;
    let node = (id & 0x7F) as u8;
    if node == 0 {
        return None;
    }
    Some(match base {
        0x080 => CobFunction::Emcy(node),
        0x180 => CobFunction::Tpdo(1, node),
        0x200 => CobFunction::Rpdo(1, node),
        0x280 => CobFunction::Tpdo(2, node),
        0x300 => CobFunction::Rpdo(2, node),
        0x380 => CobFunction::Tpdo(3, node),
        0x400 => CobFunction::Rpdo(3, node),
        0x480 => CobFunction::Tpdo(4, node),
        0x500 => CobFunction::Rpdo(4, node),
        0x580 => CobFunction::SdoTx(node),
        0x600 => CobFunction::SdoRx(node),
        0x700 => CobFunction::Heartbeat(node),
        _ => return None,
    })
}

/// Classifies a frame: like [`classify`] but `None` for extended, remote, error or FD frames.
/// RT-safe.
pub fn classify_frame(frame: &rig_can::CanFrame) -> Option<CobFunction> {
    if !frame.is_classic_data() {
        return None;
    }
    u16::try_from(frame.id()).ok().and_then(classify)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_id_range() {
        assert!(NodeId::new(0).is_err());
        assert!(NodeId::new(128).is_err());
        assert_eq!(NodeId::new(1).unwrap().get(), 1);
        assert_eq!(NodeId::new(127).unwrap().get(), 127);
    }

    #[test]
    fn cob_ids() {
        let n = NodeId::new(5).unwrap();
        assert_eq!(emcy(n), 0x85);
        assert_eq!(tpdo(1, n), Some(0x185));
        assert_eq!(tpdo(4, n), Some(0x485));
        assert_eq!(tpdo(5, n), None);
        assert_eq!(rpdo(1, n), Some(0x205));
        assert_eq!(rpdo(4, n), Some(0x505));
        assert_eq!(rpdo(0, n), None);
        assert_eq!(sdo_tx(n), 0x585);
        assert_eq!(sdo_rx(n), 0x605);
        assert_eq!(heartbeat(n), 0x705);
    }

    #[test]
    fn classify_all_ranges() {
        use CobFunction::*;
        assert_eq!(classify(0x000), Some(Nmt));
        assert_eq!(classify(0x080), Some(Sync));
        assert_eq!(classify(0x081), Some(Emcy(1)));
        assert_eq!(classify(0x0FF), Some(Emcy(127)));
        assert_eq!(classify(0x100), None);
        assert_eq!(classify(0x181), Some(Tpdo(1, 1)));
        assert_eq!(classify(0x180), None);
        assert_eq!(classify(0x27F), Some(Rpdo(1, 127)));
        assert_eq!(classify(0x2A0), Some(Tpdo(2, 0x20)));
        assert_eq!(classify(0x301), Some(Rpdo(2, 1)));
        assert_eq!(classify(0x385), Some(Tpdo(3, 5)));
        assert_eq!(classify(0x405), Some(Rpdo(3, 5)));
        assert_eq!(classify(0x485), Some(Tpdo(4, 5)));
        assert_eq!(classify(0x505), Some(Rpdo(4, 5)));
        assert_eq!(classify(0x585), Some(SdoTx(5)));
        assert_eq!(classify(0x605), Some(SdoRx(5)));
        assert_eq!(classify(0x705), Some(Heartbeat(5)));
        assert_eq!(classify(0x7E5), None); // LSS
        assert_eq!(classify(0x800), None);
        // Every (function, node) pair round-trips.
        let n = NodeId::new(42).unwrap();
        for num in 1..=4 {
            assert_eq!(classify(tpdo(num, n).unwrap()), Some(Tpdo(num, 42)));
            assert_eq!(classify(rpdo(num, n).unwrap()), Some(Rpdo(num, 42)));
        }
    }

    #[test]
    fn classify_frame_rejects_remote_and_extended() {
        let f = rig_can::CanFrame::new(0x185, &[1]).unwrap();
        assert_eq!(classify_frame(&f), Some(CobFunction::Tpdo(1, 5)));
        let r = rig_can::CanFrame::new_remote(0x185, 1).unwrap();
        assert_eq!(classify_frame(&r), None);
        let e = rig_can::CanFrame::new_extended(0x185, &[1]).unwrap();
        assert_eq!(classify_frame(&e), None);
    }
}
