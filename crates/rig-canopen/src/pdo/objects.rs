//! The PDO objects of an object dictionary: [`PdoDefault`] and [`insert_pdo_objects`].

use super::{PdoComm, PdoKind, PdoMapping, COB_ID_INVALID, COB_ID_NO_RTR, MAX_MAPPED};
use crate::cob::NodeId;
use crate::od::{Access, DataType, Entry, ObjectDictionary, ObjectKind, Value};
use crate::CanOpenError;

/// Defaults of one PDO for [`insert_pdo_objects`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PdoDefault {
    /// Communication parameters.
    pub comm: PdoComm,
    /// Mapping.
    pub mapping: PdoMapping,
}

impl PdoDefault {
    /// PDO `num` of `node` with the predefined COB-ID, valid when `mapping` is not empty.
    pub fn standard(
        kind: PdoKind,
        num: u8,
        node: NodeId,
        transmission_type: u8,
        mapping: &[(u16, u8, u8)],
    ) -> Result<Self, CanOpenError> {
        let mapping = PdoMapping::from_entries(mapping)?;
        let mut cob_id = u32::from(kind.default_cob_id(num, node)?);
        if mapping.is_empty() {
            cob_id |= COB_ID_INVALID;
        }
        if kind == PdoKind::Tpdo {
            cob_id |= COB_ID_NO_RTR;
        }
        Ok(PdoDefault {
            comm: PdoComm {
                cob_id,
                transmission_type,
                inhibit_time: 0,
                event_timer: 0,
            },
            mapping,
        })
    }
}

fn insert_one(
    od: &mut ObjectDictionary,
    kind: PdoKind,
    num: u8,
    d: &PdoDefault,
) -> Result<(), CanOpenError> {
    let (dir, who) = match kind {
        PdoKind::Rpdo => ("RPDO", "RPDO"),
        PdoKind::Tpdo => ("TPDO", "TPDO"),
    };
    let ci = kind.comm_index(num)?;
    let c = d.comm;
    od.insert_record(
        ci,
        ObjectKind::Record,
        format!("{dir}{num} communication parameter"),
        [
            Entry::new(ci, 0, DataType::U8, Access::Ro, Value::U8(5))
                .name("Highest sub-index supported"),
            Entry::new(ci, 1, DataType::U32, Access::Rw, Value::U32(c.cob_id))
                .name(format!("COB-ID used by {who}")),
            Entry::new(
                ci,
                2,
                DataType::U8,
                Access::Rw,
                Value::U8(c.transmission_type),
            )
            .name("Transmission type"),
            Entry::new(ci, 3, DataType::U16, Access::Rw, Value::U16(c.inhibit_time))
                .name("Inhibit time"),
            Entry::new(ci, 5, DataType::U16, Access::Rw, Value::U16(c.event_timer))
                .name("Event timer"),
        ],
    )?;
    d.mapping.validate(od, kind)?;
    let mi = kind.mapping_index(num)?;
    let mut subs = vec![Entry::new(
        mi,
        0,
        DataType::U8,
        Access::Rw,
        Value::U8(d.mapping.count()),
    )
    .name("Number of mapped application objects")
    .range(Value::U8(0), Value::U8(MAX_MAPPED as u8))];
    for sub in 1..=MAX_MAPPED as u8 {
        let v = d
            .mapping
            .entries()
            .get(usize::from(sub - 1))
            .map_or(0, |e| e.encode());
        subs.push(
            Entry::new(mi, sub, DataType::U32, Access::Rw, Value::U32(v))
                .name(format!("Application object {sub}")),
        );
    }
    od.insert_record(
        mi,
        ObjectKind::Record,
        format!("{dir}{num} mapping parameter"),
        subs,
    )
}

/// Inserts the communication and mapping objects of RPDO1..4 (0x1400..0x1403,
/// 0x1600..0x1603) and TPDO1..4 (0x1800..0x1803, 0x1A00..0x1A03). `rpdos[i]` / `tpdos[i]`
/// give PDO i+1's defaults; missing ones get the predefined COB-ID marked invalid, type 255
/// and no mapping. Mapped objects must already be in `od` and be mappable. Not RT-safe.
pub fn insert_pdo_objects(
    od: &mut ObjectDictionary,
    node: NodeId,
    rpdos: &[PdoDefault],
    tpdos: &[PdoDefault],
) -> Result<(), CanOpenError> {
    if rpdos.len() > 4 || tpdos.len() > 4 {
        return Err(CanOpenError::InvalidPdoNumber(5));
    }
    for (kind, list) in [(PdoKind::Rpdo, rpdos), (PdoKind::Tpdo, tpdos)] {
        for num in 1..=4u8 {
            let d = match list.get(usize::from(num - 1)) {
                Some(d) => *d,
                None => PdoDefault::standard(kind, num, node, 255, &[])?,
            };
            insert_one(od, kind, num, &d)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pdo::test_od::od_with_app_objects;

    #[test]
    fn standard_objects_and_od_round_trip() {
        let mut od = od_with_app_objects();
        let node = NodeId::new(3).unwrap();
        let r1 = PdoDefault::standard(
            PdoKind::Rpdo,
            1,
            node,
            1,
            &[(0x6040, 0, 16), (0x607A, 0, 32)],
        )
        .unwrap();
        let t1 = PdoDefault::standard(
            PdoKind::Tpdo,
            1,
            node,
            1,
            &[(0x6041, 0, 16), (0x6064, 0, 32)],
        )
        .unwrap();
        insert_pdo_objects(&mut od, node, &[r1], &[t1]).unwrap();
        for i in [
            0x1400, 0x1403, 0x1600, 0x1603, 0x1800, 0x1803, 0x1A00, 0x1A03,
        ] {
            assert!(od.contains_object(i), "{i:04X}");
        }
        let c = PdoComm::from_od(&od, 0x1400).unwrap();
        assert_eq!(
            c,
            PdoComm {
                cob_id: 0x203,
                transmission_type: 1,
                inhibit_time: 0,
                event_timer: 0
            }
        );
        assert!(c.is_valid());
        let c4 = PdoComm::from_od(&od, 0x1803).unwrap();
        assert!(!c4.is_valid());
        assert_eq!(c4.can_id(), 0x483);
        assert_eq!(PdoMapping::from_od(&od, 0x1A00).unwrap(), t1.mapping);
        assert_eq!(od.get_u8(0x1A00, 0).unwrap(), 2);
        assert_eq!(od.get_u32(0x1A00, 2).unwrap(), 0x6064_0020);
        assert!(PdoMapping::from_od(&od, 0x1A01).unwrap().is_empty());
        // to_od then from_od gives the same mapping.
        let m = PdoMapping::from_entries(&[(0x6064, 0, 32)]).unwrap();
        m.to_od(&mut od, 0x1A00).unwrap();
        assert_eq!(PdoMapping::from_od(&od, 0x1A00).unwrap(), m);
        assert_eq!(od.get_u32(0x1A00, 2).unwrap(), 0);
        let mut c = PdoComm::from_od(&od, 0x1800).unwrap();
        c.event_timer = 100;
        c.to_od(&mut od, 0x1800).unwrap();
        assert_eq!(PdoComm::from_od(&od, 0x1800).unwrap().event_timer, 100);
        // An unmappable default is refused.
        let mut od2 = od_with_app_objects();
        let bad = PdoDefault::standard(PdoKind::Tpdo, 1, node, 1, &[(0x2000, 0, 32)]).unwrap();
        assert!(insert_pdo_objects(&mut od2, node, &[], &[bad]).is_err());
    }
}
