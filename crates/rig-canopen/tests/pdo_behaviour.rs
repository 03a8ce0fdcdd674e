//! PDO behaviour that mutation testing found unpinned (issue 33): the PDO number range, the
//! COB-ID bits of CiA 301, synchronous transmission types, TPDO type 254 and event-driven
//! TPDOs without an event timer, trigger reset, mapping entries longer than their object,
//! mapping objects with fewer subs, and the mapping notation.

use rig_canopen::od::{Access, DataType, Entry, ObjectDictionary, ObjectKind, Value};
use rig_canopen::pdo::{
    insert_pdo_objects, MapEntry, PdoComm, PdoDefault, PdoKind, PdoMapping, TpdoTrigger,
    COB_ID_EXTENDED, COB_ID_INVALID, COB_ID_NO_RTR,
};
use rig_canopen::{CanOpenError, NodeId};

fn node(id: u8) -> NodeId {
    NodeId::new(id).expect("valid node id")
}

/// Controlword (U16, rw), statusword (U16, ro), target (I32, rw): all PDO-mappable.
fn od() -> ObjectDictionary {
    let mut od = ObjectDictionary::new();
    for e in [
        Entry::new(0x6040, 0, DataType::U16, Access::Rw, Value::U16(0)),
        Entry::new(0x6041, 0, DataType::U16, Access::Ro, Value::U16(0x0237)),
        Entry::new(0x607A, 0, DataType::I32, Access::Rw, Value::I32(0)),
    ] {
        od.insert(e.pdo_mappable(true)).expect("insert");
    }
    od
}

fn comm(cob_id: u32, transmission_type: u8) -> PdoComm {
    PdoComm {
        cob_id,
        transmission_type,
        inhibit_time: 0,
        event_timer: 0,
    }
}

#[test]
fn pdo_numbers_are_1_to_4() {
    for kind in [PdoKind::Rpdo, PdoKind::Tpdo] {
        for num in [0u8, 5, 255] {
            assert_eq!(
                kind.comm_index(num),
                Err(CanOpenError::InvalidPdoNumber(num))
            );
            assert!(kind.mapping_index(num).is_err());
            assert!(kind.default_cob_id(num, node(1)).is_err());
        }
    }
    let r: Vec<u16> = (1..=4)
        .map(|n| PdoKind::Rpdo.comm_index(n).expect("1..=4"))
        .collect();
    assert_eq!(r, [0x1400, 0x1401, 0x1402, 0x1403]);
    let t: Vec<u16> = (1..=4)
        .map(|n| PdoKind::Tpdo.mapping_index(n).expect("1..=4"))
        .collect();
    assert_eq!(t, [0x1A00, 0x1A01, 0x1A02, 0x1A03]);
}

#[test]
fn cob_id_bits_are_those_of_cia301() {
    // Bit 31 invalid, bit 30 no RTR, bit 29 29-bit frame (CiA 301 PDO COB-ID entry).
    assert_eq!(COB_ID_INVALID, 0x8000_0000);
    assert_eq!(COB_ID_NO_RTR, 0x4000_0000);
    assert_eq!(COB_ID_EXTENDED, 0x2000_0000);
    // The predefined TPDOs refuse RTR, the RPDOs carry no such bit; an unmapped PDO is invalid.
    let t = PdoDefault::standard(PdoKind::Tpdo, 2, node(5), 1, &[(0x6041, 0, 16)])
        .expect("valid TPDO2");
    assert_eq!(t.comm.cob_id, 0x4000_0285);
    let r = PdoDefault::standard(PdoKind::Rpdo, 2, node(5), 1, &[(0x6040, 0, 16)])
        .expect("valid RPDO2");
    assert_eq!(r.comm.cob_id, 0x0000_0305);
    let e = PdoDefault::standard(PdoKind::Tpdo, 4, node(5), 255, &[]).expect("unmapped TPDO4");
    assert_eq!(e.comm.cob_id, 0xC000_0485);
    assert!(!e.comm.is_valid());
    assert_eq!(e.comm.can_id(), 0x485);
}

#[test]
fn synchronous_transmission_types_are_0_to_240() {
    for t in [0u8, 1, 2, 239, 240] {
        assert!(comm(0x181, t).is_synchronous(), "type {t}");
    }
    for t in [241u8, 251, 252, 253, 254, 255] {
        assert!(!comm(0x181, t).is_synchronous(), "type {t}");
    }
}

#[test]
fn type_254_is_event_driven_like_255() {
    let c = PdoComm {
        cob_id: 0x181,
        transmission_type: 254,
        inhibit_time: 0,
        event_timer: 0,
    };
    let mut t = TpdoTrigger::from_comm(&c);
    assert_eq!(t.transmission_type(), 254);
    assert!(!t.poll(0), "no event, no timer: nothing to send");
    t.on_event();
    assert!(t.poll(10));
    assert!(!t.poll(20), "one event, one frame");
    // Types below 254 never fire from poll, even with an event pending.
    for ty in [0u8, 1, 240, 252, 253] {
        let mut t = TpdoTrigger::new(ty);
        assert_eq!(t.transmission_type(), ty);
        t.on_event();
        assert!(!t.poll(1_000_000), "type {ty}");
    }
}

#[test]
fn without_event_timer_an_event_driven_tpdo_is_sent_on_events_only() {
    let mut t = TpdoTrigger::new(255);
    // Bounded: 100 polls 1 ms apart, no event, no timer: never sent.
    for i in 0..100u64 {
        assert!(!t.poll(i * 1000), "poll {i}");
    }
    t.on_event();
    assert!(t.poll(100_000));
    for i in 101..200u64 {
        assert!(!t.poll(i * 1000), "poll {i}");
    }
}

#[test]
fn reset_restarts_the_sync_count_and_drops_pending_events_and_inhibit() {
    // Every 3rd SYNC: after two SYNCs, a reset restarts the count.
    let mut t = TpdoTrigger::new(3);
    assert!(!t.on_sync());
    assert!(!t.on_sync());
    t.reset();
    assert!(!t.on_sync());
    assert!(!t.on_sync());
    assert!(t.on_sync());

    // Type 0: a pending event is dropped by the reset.
    let mut t = TpdoTrigger::new(0);
    t.on_event();
    t.reset();
    assert!(!t.on_sync());

    // Type 255 with an inhibit time: the reset forgets the last transmission, so the
    // inhibit time does not hold back the first frame after it.
    let c = PdoComm {
        cob_id: 0x181,
        transmission_type: 255,
        inhibit_time: 100, // 10 ms
        event_timer: 0,
    };
    let mut t = TpdoTrigger::from_comm(&c);
    t.on_event();
    assert!(t.poll(0));
    t.on_event();
    t.reset();
    assert!(!t.poll(1000), "the pending event was dropped");
    t.on_event();
    assert!(t.poll(2000), "not inhibited after a reset");
}

#[test]
fn an_entry_longer_than_its_object_is_refused_on_receive_and_writes_nothing() {
    let mut od = od();
    od.set_u16(0x6040, 0, 0x1234).expect("set");
    // 32 bits into the 16-bit controlword.
    let m = PdoMapping::from_entries(&[(0x607A, 0, 32), (0x6040, 0, 32)]).expect("mapping");
    assert!(m.validate(&od, PdoKind::Rpdo).is_err());
    assert_eq!(
        m.unpack(&mut od, &[1, 2, 3, 4, 5, 6, 7, 8]),
        Err(CanOpenError::InvalidPdoMapping(
            "entry longer than its object"
        ))
    );
    // All or nothing: neither object changed.
    assert_eq!(od.get_u16(0x6040, 0), Ok(0x1234));
    assert_eq!(od.get_i32(0x607A, 0), Ok(0));
}

#[test]
fn an_invalid_dummy_entry_is_refused() {
    let od = od();
    // 0x0006 is UNSIGNED16: a 16-bit dummy is valid in an RPDO, an 8-bit one is not.
    let ok = PdoMapping::from_entries(&[(0x0006, 0, 16)]).expect("mapping");
    assert_eq!(ok.validate(&od, PdoKind::Rpdo), Ok(()));
    let bad = PdoMapping::from_entries(&[(0x0006, 0, 8)]).expect("mapping");
    assert!(bad.validate(&od, PdoKind::Rpdo).is_err());
    // Index 0x0008 is not a dummy: it is looked up and does not exist.
    let not_dummy = PdoMapping::from_entries(&[(0x0008, 0, 8)]).expect("mapping");
    assert!(not_dummy.validate(&od, PdoKind::Rpdo).is_err());
}

/// A mapping object with only subs 0..=2 (some devices support fewer than 8 entries).
fn od_with_short_mapping_object() -> ObjectDictionary {
    let mut od = od();
    od.insert_record(
        0x1A00,
        ObjectKind::Record,
        "TPDO1 mapping parameter",
        [
            Entry::new(0x1A00, 0, DataType::U8, Access::Rw, Value::U8(0)),
            Entry::new(0x1A00, 1, DataType::U32, Access::Rw, Value::U32(0)),
            Entry::new(0x1A00, 2, DataType::U32, Access::Rw, Value::U32(0)),
        ],
    )
    .expect("insert record");
    od
}

#[test]
fn a_mapping_object_with_fewer_subs_takes_what_fits_and_refuses_what_does_not() {
    let mut od = od_with_short_mapping_object();
    let two = PdoMapping::from_entries(&[(0x6041, 0, 16), (0x607A, 0, 32)]).expect("mapping");
    assert_eq!(two.to_od(&mut od, 0x1A00), Ok(()));
    assert_eq!(PdoMapping::from_od(&od, 0x1A00), Ok(two));
    assert_eq!(od.get_u8(0x1A00, 0), Ok(2));

    // A third entry has no sub to go to: refused, naming sub 3, and the count is unchanged.
    let three = PdoMapping::from_entries(&[(0x6041, 0, 16), (0x607A, 0, 32), (0x6040, 0, 16)])
        .expect("mapping");
    assert!(matches!(
        three.to_od(&mut od, 0x1A00),
        Err(CanOpenError::Od {
            index: 0x1A00,
            sub: 3,
            ..
        })
    ));
    assert_eq!(od.get_u8(0x1A00, 0), Ok(2));
}

#[test]
fn at_most_four_pdos_of_each_kind() {
    let n = node(3);
    let r = |num| PdoDefault::standard(PdoKind::Rpdo, num, n, 255, &[]).expect("RPDO default");
    let t = |num| PdoDefault::standard(PdoKind::Tpdo, num, n, 255, &[]).expect("TPDO default");
    let four_r = [r(1), r(2), r(3), r(4)];
    let four_t = [t(1), t(2), t(3), t(4)];
    let mut od4 = od();
    assert_eq!(insert_pdo_objects(&mut od4, n, &four_r, &four_t), Ok(()));
    assert!(od4.contains_object(0x1403) && od4.contains_object(0x1A03));

    let five_r = [r(1), r(2), r(3), r(4), r(4)];
    let five_t = [t(1), t(2), t(3), t(4), t(4)];
    assert_eq!(
        insert_pdo_objects(&mut od(), n, &five_r, &four_t),
        Err(CanOpenError::InvalidPdoNumber(5))
    );
    assert_eq!(
        insert_pdo_objects(&mut od(), n, &four_r, &five_t),
        Err(CanOpenError::InvalidPdoNumber(5))
    );
}

#[test]
fn mapping_len_counts_entries() {
    let m = PdoMapping::from_entries(&[(0x6041, 0, 16), (0x607A, 0, 32), (0x6040, 0, 8)])
        .expect("mapping");
    assert_eq!(m.len(), 3);
    assert_eq!(m.entries().len(), 3);
    assert_eq!(PdoMapping::new().len(), 0);
}

#[test]
fn map_entry_notation_parses_and_displays() {
    assert_eq!(
        MapEntry::parse("6064:00:32"),
        Some(MapEntry::new(0x6064, 0, 32))
    );
    assert_eq!(
        MapEntry::parse("0x1A00:0B:8"),
        Some(MapEntry::new(0x1A00, 0x0B, 8))
    );
    assert_eq!(
        MapEntry::parse(" 6041 : 00 : 16 "),
        Some(MapEntry::new(0x6041, 0, 16))
    );
    for bad in [
        "",
        "6064",
        "6064:00",
        "6064:00:32:1",
        "G064:00:32",
        "6064:100:32",
        "6064:00:256",
    ] {
        assert_eq!(MapEntry::parse(bad), None, "{bad:?}");
    }
    assert_eq!(
        MapEntry::new(0x6064, 0, 32).to_string(),
        "0x6064:00 (32 bit)"
    );
    assert_eq!(
        MapEntry::new(0x1A00, 0x0B, 8).to_string(),
        "0x1A00:0B (8 bit)"
    );
}

#[test]
fn entries_of_sub_indexed_objects_keep_their_subindex() {
    // CiA 301 mapping entry: index (bits 16..31), subindex (8..15), length (0..7).
    assert_eq!(MapEntry::new(0x2001, 0x02, 16).encode(), 0x2001_0210);
    assert_eq!(MapEntry::new(0x6064, 0xFF, 32).encode(), 0x6064_FF20);
    assert_eq!(
        MapEntry::decode(0x2001_0210),
        MapEntry::new(0x2001, 0x02, 16)
    );

    // A TPDO mapping an array element (0x2001:2) as the mapping object stores it, and the
    // element (not sub 1) is what the TPDO carries.
    let mut od = od();
    od.insert_record(
        0x2001,
        ObjectKind::Array,
        "Analogue inputs",
        [
            Entry::new(0x2001, 1, DataType::U16, Access::Ro, Value::U16(0x1111)).pdo_mappable(true),
            Entry::new(0x2001, 2, DataType::U16, Access::Ro, Value::U16(0x2222)).pdo_mappable(true),
        ],
    )
    .expect("insert array");
    let n = node(3);
    let t1 =
        PdoDefault::standard(PdoKind::Tpdo, 1, n, 255, &[(0x2001, 2, 16)]).expect("TPDO1 default");
    insert_pdo_objects(&mut od, n, &[], &[t1]).expect("insert PDO objects");
    assert_eq!(od.get_u32(0x1A00, 1), Ok(0x2001_0210));
    let m = PdoMapping::from_od(&od, 0x1A00).expect("mapping from the dictionary");
    assert_eq!(m.entries(), &[MapEntry::new(0x2001, 2, 16)]);
    let mut out = [0u8; 8];
    assert_eq!(m.pack(&od, &mut out), Ok(2));
    assert_eq!(&out[..2], &[0x22, 0x22]);
}
