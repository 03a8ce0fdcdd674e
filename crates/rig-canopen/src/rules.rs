//! CiA 301 write rules of the communication area, applied to every SDO download by
//! [`ObjectDictionary::write_bytes_from_sdo_checked`] after the generic checks (existence,
//! access, length, limits) and before the application's hook.
//!
//! The rules follow CiA 301 v4.2 and the abort codes CANopenNode (`CO_PDO.c`, `CO_SYNC.c`,
//! `CO_HBconsumer.c`, `CO_Emergency.c`) uses:
//!
//! | object | rule | abort |
//! |---|---|---|
//! | 0x1003:0 | only 0 may be written (clears the history) | 0x06090030 |
//! | 0x1005 | bits 11..31 must be 0 (no 29-bit id, this node does not produce SYNC), the CAN id must not be restricted | 0x06090030 |
//! | 0x1014 | bits 11..30 must be 0 (no 29-bit id), the CAN id must not be restricted; while the EMCY is valid (bit 31 = 0) its CAN id cannot change (set bit 31 first) | 0x06090030 |
//! | 0x1016:n | bits 24..31 must be 0, node id 1..=127 when the time is not 0 | 0x06090030 |
//! | 0x1016:n | another entry with a non-zero time already monitors that node | 0x06040043 |
//! | 0x1029:1 | 0, 1 or 2 | 0x06090030 |
//! | PDO comm :1 | bits 11..29 must be 0; the CAN id of a valid PDO cannot change (only bit 31 may toggle); a valid COB-ID needs an unrestricted CAN id and a non-empty, valid mapping | 0x06090030 |
//! | PDO comm :2 | 241..=251 reserved; 252/253 (RTR only) not for RPDOs | 0x06090030 |
//! | TPDO comm :3 | inhibit time only while the PDO is invalid | 0x06090030 |
//! | mapping :0..8 | only while the PDO is invalid | 0x06010000 |
//! | mapping :1..8 | only while sub 0 is 0 | 0x06010000 |
//! | mapping :1..8 | the object exists | 0x06020000 / 0x06090011 |
//! | mapping :1..8 | mappable, readable (TPDO) / writable (RPDO), not longer than the object, whole bytes | 0x06040041 |
//! | mapping :1..8 | shorter than the object (partial mapping is not supported) | 0x06040043 |
//! | mapping :0 = n | entries 1..=n not empty and valid | 0x06040041 (or the entry's code) |
//! | mapping :0 = n | entries 1..=n total at most 64 bits | 0x06040042 |
//!
//! Everything here is RT-safe: lookups in the dictionary only, no allocation.

use crate::od::{DataType, ObjectDictionary};
use crate::pdo::{COB_ID_INVALID, MAX_MAPPED};
use crate::SdoAbort;

/// CAN ids CiA 301 reserves for NMT, SYNC/EMCY of node 0..127 ranges, TIME, SDO, LSS and NMT
/// error control (as CANopenNode's `CO_IS_RESTRICTED_CAN_ID`). RT-safe.
pub const fn is_restricted_can_id(id: u16) -> bool {
    id <= 0x7F
        || (id >= 0x101 && id <= 0x180)
        || (id >= 0x581 && id <= 0x5FF)
        || (id >= 0x601 && id <= 0x67F)
        || (id >= 0x6E0 && id <= 0x6FF)
        || id >= 0x701
}

/// True for an RPDO or TPDO communication parameter index. RT-safe.
const fn is_pdo_comm(index: u16) -> bool {
    matches!(index, 0x1400..=0x15FF | 0x1800..=0x19FF)
}

/// True for an RPDO or TPDO mapping parameter index. RT-safe.
const fn is_pdo_map(index: u16) -> bool {
    matches!(index, 0x1600..=0x17FF | 0x1A00..=0x1BFF)
}

/// True while the PDO whose communication record is `comm_index` is valid (COB-ID bit 31
/// clear). A missing record counts as invalid. RT-safe.
pub fn pdo_is_valid(od: &ObjectDictionary, comm_index: u16) -> bool {
    od.get_u32(comm_index, 1)
        .is_ok_and(|c| c & COB_ID_INVALID == 0)
}

fn u32_of(data: &[u8]) -> Option<u32> {
    Some(u32::from_le_bytes(data.try_into().ok()?))
}

/// The CiA 301 veto for an SDO download of `data` to (index, sub), given the dictionary's
/// current content. `Ok` for objects without rules. RT-safe.
pub fn check_sdo_write(
    od: &ObjectDictionary,
    index: u16,
    sub: u8,
    data: &[u8],
) -> Result<(), SdoAbort> {
    match index {
        0x1003 if sub == 0 => {
            if data.iter().all(|b| *b == 0) {
                Ok(())
            } else {
                Err(SdoAbort::VALUE_RANGE)
            }
        }
        0x1005 if sub == 0 => {
            let v = u32_of(data).ok_or(SdoAbort::LENGTH_MISMATCH)?;
            if v & 0xFFFF_F800 != 0 || is_restricted_can_id((v & 0x7FF) as u16) {
                Err(SdoAbort::VALUE_RANGE)
            } else {
                Ok(())
            }
        }
        0x1014 if sub == 0 => {
            let v = u32_of(data).ok_or(SdoAbort::LENGTH_MISMATCH)?;
            let can_id = (v & 0x7FF) as u16;
            let current = od.get_u32(0x1014, 0).unwrap_or(0x8000_0000);
            let valid_now = current & 0x8000_0000 == 0;
            let valid = v & 0x8000_0000 == 0;
            if v & 0x7FFF_F800 != 0
                || is_restricted_can_id(can_id)
                || (valid_now && valid && (current & 0x7FF) as u16 != can_id)
            {
                Err(SdoAbort::VALUE_RANGE)
            } else {
                Ok(())
            }
        }
        0x1016 if sub >= 1 => check_consumer_heartbeat(od, sub, data),
        0x1019 if sub == 0 => {
            let v = *data.first().ok_or(SdoAbort::LENGTH_MISMATCH)?;
            if v == 1 || v > 240 {
                Err(SdoAbort::VALUE_RANGE)
            } else if od.get_u32(0x1006, 0).unwrap_or(0) != 0 {
                // CiA 301: the overflow value may change only while SYNC production is off.
                Err(SdoAbort::DEVICE_STATE)
            } else {
                Ok(())
            }
        }
        0x1029 if sub == 1 => match data.first() {
            Some(0..=2) => Ok(()),
            _ => Err(SdoAbort::VALUE_RANGE),
        },
        i if is_pdo_comm(i) => check_pdo_comm(od, index, sub, data),
        i if is_pdo_map(i) => check_pdo_mapping(od, index, sub, data),
        _ => Ok(()),
    }
}

fn check_consumer_heartbeat(od: &ObjectDictionary, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
    let v = u32_of(data).ok_or(SdoAbort::LENGTH_MISMATCH)?;
    let node = ((v >> 16) & 0xFF) as u8;
    let time = (v & 0xFFFF) as u16;
    if v >> 24 != 0 {
        return Err(SdoAbort::VALUE_RANGE);
    }
    if node == 0 || time == 0 {
        return Ok(());
    }
    if node > 127 {
        return Err(SdoAbort::VALUE_RANGE);
    }
    let n = od.get_u8(0x1016, 0).unwrap_or(0);
    for other in 1..=n {
        if other == sub {
            continue;
        }
        let Ok(o) = od.get_u32(0x1016, other) else {
            continue;
        };
        if (o >> 16) & 0xFF == u32::from(node) && o & 0xFFFF != 0 {
            return Err(SdoAbort::PARAMETER_INCOMPATIBLE);
        }
    }
    Ok(())
}

fn check_pdo_comm(od: &ObjectDictionary, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
    let rpdo = index < 0x1800;
    let valid_now = pdo_is_valid(od, index);
    match sub {
        1 => {
            let v = u32_of(data).ok_or(SdoAbort::LENGTH_MISMATCH)?;
            let can_id = (v & 0x7FF) as u16;
            let valid = v & COB_ID_INVALID == 0;
            if v & 0x3FFF_F800 != 0 {
                return Err(SdoAbort::VALUE_RANGE);
            }
            if !valid {
                return Ok(());
            }
            let current = od.get_u32(index, 1).unwrap_or(COB_ID_INVALID);
            if valid_now && (current & 0x7FF) as u16 != can_id {
                return Err(SdoAbort::VALUE_RANGE);
            }
            if is_restricted_can_id(can_id) {
                return Err(SdoAbort::VALUE_RANGE);
            }
            // Enabling needs a configured, consistent mapping.
            let map = index + 0x200;
            let n = od.get_u8(map, 0).unwrap_or(0);
            if n == 0 || check_mapping_count(od, map, n).is_err() {
                return Err(SdoAbort::VALUE_RANGE);
            }
            Ok(())
        }
        2 => match data.first().copied() {
            Some(241..=251) => Err(SdoAbort::VALUE_RANGE),
            Some(252 | 253) if rpdo => Err(SdoAbort::VALUE_RANGE),
            _ => Ok(()),
        },
        3 if !rpdo && valid_now => Err(SdoAbort::VALUE_RANGE),
        _ => Ok(()),
    }
}

fn check_pdo_mapping(
    od: &ObjectDictionary,
    index: u16,
    sub: u8,
    data: &[u8],
) -> Result<(), SdoAbort> {
    let comm = index - 0x200;
    if pdo_is_valid(od, comm) {
        return Err(SdoAbort::UNSUPPORTED_ACCESS);
    }
    if sub == 0 {
        let n = data.first().copied().ok_or(SdoAbort::LENGTH_MISMATCH)?;
        return check_mapping_count(od, index, n);
    }
    if od.get_u8(index, 0).unwrap_or(0) != 0 {
        return Err(SdoAbort::UNSUPPORTED_ACCESS);
    }
    let m = u32_of(data).ok_or(SdoAbort::LENGTH_MISMATCH)?;
    if m == 0 {
        // Clearing an entry is always allowed.
        return Ok(());
    }
    check_mapping_entry(od, index < 0x1A00, m)
}

/// One non-zero mapping entry `m` (`index << 16 | sub << 8 | bits`) for an RPDO (`rpdo`) or a
/// TPDO. RT-safe.
pub fn check_mapping_entry(od: &ObjectDictionary, rpdo: bool, m: u32) -> Result<(), SdoAbort> {
    let (idx, s, bits) = ((m >> 16) as u16, (m >> 8) as u8, m as u8);
    if bits == 0 || bits & 7 != 0 {
        return Err(SdoAbort::NOT_MAPPABLE);
    }
    if (1..=7).contains(&idx) {
        // Dummy entries: RPDOs only, sub 0, the data type's exact size.
        let size = DataType::from_code(idx).and_then(DataType::size);
        return match size {
            Some(n) if rpdo && s == 0 && n * 8 == usize::from(bits) => Ok(()),
            _ => Err(SdoAbort::NOT_MAPPABLE),
        };
    }
    let e = od.entry(idx, s)?;
    let Some(size) = e.data_type.size() else {
        return Err(SdoAbort::NOT_MAPPABLE);
    };
    let direction_ok = if rpdo {
        e.access.writable()
    } else {
        e.access.readable()
    };
    let size_bits = size * 8;
    if !e.pdo_mappable || !direction_ok || usize::from(bits) > size_bits {
        return Err(SdoAbort::NOT_MAPPABLE);
    }
    if usize::from(bits) < size_bits {
        return Err(SdoAbort::PARAMETER_INCOMPATIBLE);
    }
    Ok(())
}

/// Activating `n` entries of the mapping at `map_index`: at most 8, each non-empty and valid,
/// at most 64 bits in total. RT-safe.
pub fn check_mapping_count(od: &ObjectDictionary, map_index: u16, n: u8) -> Result<(), SdoAbort> {
    if usize::from(n) > MAX_MAPPED {
        return Err(SdoAbort::PDO_LENGTH_EXCEEDED);
    }
    let rpdo = map_index < 0x1A00;
    let mut bits = 0u32;
    for sub in 1..=n {
        let m = od
            .get_u32(map_index, sub)
            .map_err(|_| SdoAbort::NOT_MAPPABLE)?;
        if m == 0 {
            return Err(SdoAbort::NOT_MAPPABLE);
        }
        check_mapping_entry(od, rpdo, m)?;
        bits += m & 0xFF;
    }
    if bits > 64 {
        return Err(SdoAbort::PDO_LENGTH_EXCEEDED);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::od::{Access, Entry, Value};
    use crate::pdo::{insert_pdo_objects, PdoDefault, PdoKind};
    use crate::NodeId;

    fn od() -> ObjectDictionary {
        let node = NodeId::new(1).unwrap();
        let mut od = ObjectDictionary::new();
        crate::objects::insert_communication_objects(&mut od, 0, 0, 0, 0, 0, "", 0).unwrap();
        od.insert(
            Entry::new(0x6041, 0, DataType::U16, Access::Ro, Value::U16(0)).pdo_mappable(true),
        )
        .unwrap();
        od.insert(
            Entry::new(0x6040, 0, DataType::U16, Access::Rw, Value::U16(0)).pdo_mappable(true),
        )
        .unwrap();
        let t1 = PdoDefault::standard(PdoKind::Tpdo, 1, node, 1, &[(0x6041, 0, 16)]).unwrap();
        insert_pdo_objects(&mut od, node, &[], &[t1]).unwrap();
        od
    }

    #[test]
    fn restricted_ids() {
        for id in [
            0x000, 0x07F, 0x101, 0x180, 0x581, 0x5FF, 0x601, 0x67F, 0x6E0, 0x701, 0x7FF,
        ] {
            assert!(is_restricted_can_id(id), "{id:#x}");
        }
        for id in [
            0x080, 0x0FF, 0x100, 0x181, 0x200, 0x580, 0x600, 0x680, 0x6DF, 0x700,
        ] {
            assert!(!is_restricted_can_id(id), "{id:#x}");
        }
    }

    /// 0x1014 as CiA 301 / CANopenNode: the CAN id changes only while bit 31 is set; no
    /// 29-bit id, no reserved bit, no restricted id.
    #[test]
    fn emcy_cob_id_rules() {
        let mut od = od();
        crate::objects::insert_emcy_cob_id(&mut od, NodeId::new(1).unwrap()).unwrap();
        assert_eq!(od.get_u32(0x1014, 0).unwrap(), 0x81);
        let w = |od: &mut ObjectDictionary, v: u32| {
            od.write_bytes_from_sdo(0x1014, 0, &v.to_le_bytes())
        };
        // Valid: the id is locked, the same value is fine.
        assert_eq!(w(&mut od, 0x0000_0091), Err(SdoAbort::VALUE_RANGE));
        w(&mut od, 0x0000_0081).unwrap();
        // Invalidate, change, re-validate.
        w(&mut od, 0x8000_0081).unwrap();
        w(&mut od, 0x8000_0091).unwrap();
        w(&mut od, 0x0000_0091).unwrap();
        assert_eq!(od.get_u32(0x1014, 0).unwrap(), 0x91);
        // 29-bit frame bit, reserved bit 30, a restricted id: refused in any state.
        for v in [
            0xA000_0091,
            0xC000_0091,
            0x8000_0701,
            0x0000_0701,
            0x8000_0000,
        ] {
            assert_eq!(w(&mut od, v), Err(SdoAbort::VALUE_RANGE), "{v:#x}");
        }
        assert_eq!(od.get_u32(0x1014, 0).unwrap(), 0x91);
    }

    #[test]
    fn pdo_rules_through_the_dictionary() {
        let mut od = od();
        let w32 = |od: &mut ObjectDictionary, i, s, v: u32| {
            od.write_bytes_from_sdo(i, s, &v.to_le_bytes())
        };
        // Valid TPDO1: CAN id locked, mapping locked; bit 31 toggles.
        assert_eq!(
            w32(&mut od, 0x1800, 1, 0x4000_0185),
            Err(SdoAbort::VALUE_RANGE)
        );
        assert_eq!(
            w32(&mut od, 0x1A00, 1, 0),
            Err(SdoAbort::UNSUPPORTED_ACCESS)
        );
        w32(&mut od, 0x1800, 1, 0xC000_0181).unwrap();
        assert!(!pdo_is_valid(&od, 0x1800));
        assert_eq!(
            w32(&mut od, 0x1A00, 1, 0),
            Err(SdoAbort::UNSUPPORTED_ACCESS)
        );
        od.write_bytes_from_sdo(0x1A00, 0, &[0]).unwrap();
        assert_eq!(
            w32(&mut od, 0x1800, 1, 0x4000_0181),
            Err(SdoAbort::VALUE_RANGE)
        );
        w32(&mut od, 0x1A00, 1, 0x6040_0010).unwrap();
        od.write_bytes_from_sdo(0x1A00, 0, &[1]).unwrap();
        // Restricted id refused when enabling, a free one accepted.
        assert_eq!(
            w32(&mut od, 0x1800, 1, 0x4000_0701),
            Err(SdoAbort::VALUE_RANGE)
        );
        w32(&mut od, 0x1800, 1, 0x4000_0191).unwrap();
        assert!(pdo_is_valid(&od, 0x1800));
        // RPDO2 (invalid, empty): a read-only object is refused, a dummy accepted.
        assert_eq!(
            w32(&mut od, 0x1601, 1, 0x6041_0010),
            Err(SdoAbort::NOT_MAPPABLE)
        );
        w32(&mut od, 0x1601, 1, 0x0006_0010).unwrap();
        assert_eq!(
            w32(&mut od, 0x1601, 2, 0x0006_0008),
            Err(SdoAbort::NOT_MAPPABLE)
        );
        // An empty entry inside the count.
        assert_eq!(
            od.write_bytes_from_sdo(0x1601, 0, &[2]),
            Err(SdoAbort::NOT_MAPPABLE)
        );
        od.write_bytes_from_sdo(0x1601, 0, &[1]).unwrap();
        // Application writes bypass the rules.
        od.set_u32(0x1800, 1, 0x4000_0185).unwrap();
    }
}
