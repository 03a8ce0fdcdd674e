//! NodeCore's frame path allocates nothing after construction: NMT (including reset
//! communication), SDO traffic (expedited, segmented, aborts, PDO remapping), RPDOs, SYNC,
//! poll with supervision timeouts and EMCYs, counted by a global allocator while armed.

use rig_rt::alloc_count::{self, CountingAlloc};

use rig_can::{CanFrame, Outbox};
use rig_canopen::node::{NodeCore, NodeEvent};
use rig_canopen::od::{Access, DataType, Entry, ObjectDictionary, Value};
use rig_canopen::pdo::{insert_pdo_objects, PdoDefault, PdoKind};
use rig_canopen::{NodeId, SdoAbort};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

const ID: u8 = 3;

fn od() -> ObjectDictionary {
    let node = NodeId::new(ID).unwrap();
    let mut od = ObjectDictionary::new();
    rig_canopen::objects::insert_communication_objects(&mut od, 0x192, 1, 2, 3, 4, "alloc", 100)
        .unwrap();
    for (i, dt, acc, v) in [
        (0x6040, DataType::U16, Access::Rw, Value::U16(0)),
        (0x6041, DataType::U16, Access::Ro, Value::U16(0x40)),
        (0x6064, DataType::I32, Access::Ro, Value::I32(0)),
    ] {
        od.insert(Entry::new(i, 0, dt, acc, v).pdo_mappable(true))
            .unwrap();
    }
    od.insert(Entry::domain(0x2002, 0, Access::Rw, 64)).unwrap();
    let r1 = PdoDefault::standard(PdoKind::Rpdo, 1, node, 1, &[(0x6040, 0, 16)]).unwrap();
    let t1 = PdoDefault::standard(PdoKind::Tpdo, 1, node, 1, &[(0x6041, 0, 16)]).unwrap();
    insert_pdo_objects(&mut od, node, &[r1], &[t1]).unwrap();
    od
}

fn f(id: u16, d: &[u8]) -> CanFrame {
    CanFrame::new(id, d).unwrap()
}

fn hook(_: u16, _: u8, _: &[u8]) -> Result<(), SdoAbort> {
    Ok(())
}

fn sdo_w32(index: u16, sub: u8, v: u32) -> CanFrame {
    let i = index.to_le_bytes();
    let b = v.to_le_bytes();
    f(
        0x600 + u16::from(ID),
        &[0x23, i[0], i[1], sub, b[0], b[1], b[2], b[3]],
    )
}

fn sdo_w8(index: u16, sub: u8, v: u8) -> CanFrame {
    let i = index.to_le_bytes();
    f(0x600 + u16::from(ID), &[0x2F, i[0], i[1], sub, v, 0, 0, 0])
}

#[test]
fn node_core_frame_path_does_not_allocate() {
    let mut n = NodeCore::new(NodeId::new(ID).unwrap(), od()).unwrap();
    let mut out = Outbox::default();
    // Frames are built before arming (CanFrame is Copy, but keep the test's own work out).
    let sdo = 0x600 + u16::from(ID);
    let script: Vec<CanFrame> = vec![
        f(0x000, &[0x82, 0]),                       // reset communication
        sdo_w32(0x1016, 1, 0x0001_000A),            // consumer: node 1, 10 ms
        sdo_w32(0x1006, 0, 1000),                   // SYNC supervision
        sdo_w32(0x1016, 2, 0x0001_0014),            // duplicate: abort
        sdo_w8(0x1003, 0, 1),                       // abort
        sdo_w8(0x1400, 5, 5),                       // RPDO deadline... (U16: size mismatch abort)
        f(sdo, &[0x2B, 0x00, 0x14, 5, 5, 0, 0, 0]), // 0x1400:5 = 5 ms
        f(sdo, &[0x40, 0x18, 0x10, 1, 0, 0, 0, 0]), // upload 0x1018:1
        f(sdo, &[0x40, 0x08, 0x10, 0, 0, 0, 0, 0]), // segmented upload 0x1008
        f(sdo, &[0x60, 0, 0, 0, 0, 0, 0, 0]),
        f(sdo, &[0x21, 0x02, 0x20, 0, 10, 0, 0, 0]), // segmented download 0x2002, 10 bytes
        f(sdo, &[0x00, 1, 2, 3, 4, 5, 6, 7]),
        f(sdo, &[0x1B, 8, 9, 10, 0, 0, 0, 0]),
        // Remap TPDO1: disable, clear, map, count, enable.
        sdo_w32(0x1800, 1, 0xC000_0180 | u32::from(ID)),
        sdo_w8(0x1A00, 0, 0),
        sdo_w32(0x1A00, 1, 0x6064_0020),
        sdo_w32(0x1A00, 2, 0x6041_0010),
        sdo_w8(0x1A00, 0, 2),
        sdo_w32(0x1800, 1, 0x4000_0180 | u32::from(ID)),
        sdo_w32(0x1A00, 1, 0x6FFF_0020), // refused
        f(0x701, &[0x7F]),               // heartbeat of the consumed producer
        f(0x000, &[0x01, 0]),            // start
        f(0x200 + u16::from(ID), &[0x0F, 0x00]),
        f(0x200 + u16::from(ID), &[0x0F]),    // too short: EMCY
        f(sdo, &[0xA1, 0, 0, 0, 0, 0, 0, 0]), // block upload: abort
        f(0x77F, &[0x05]),
    ];
    let mut events = 0usize;
    alloc_count::arm();
    let mut t = 0u64;
    n.boot(t, &mut out);
    for frame in &script {
        t += 1000;
        if n.is_sync(frame) {
            n.on_sync(t, &mut out);
        }
        if n.on_frame(frame, t, &mut out, &mut hook) != NodeEvent::None {
            events += 1;
        }
        n.on_sync(t, &mut out);
        n.apply_latched_rpdos();
        while n.poll(t, &mut out) != NodeEvent::None {
            events += 1;
        }
        out.clear();
    }
    // Silence: heartbeat, SYNC and RPDO deadlines run out; EMCYs, 0x1003, 0x1029 reaction.
    for _ in 0..100 {
        t += 1000;
        while n.poll(t, &mut out) != NodeEvent::None {
            events += 1;
        }
        out.clear();
    }
    let error_register = n.error_register();
    n.emcy(0, 0, &mut out);
    n.clear_communication_error(&mut out);
    n.on_frame(&f(0x000, &[0x82, 0]), t, &mut out, &mut hook);
    let counted = alloc_count::disarm();
    let allocations = counted.allocations;
    assert_eq!(allocations, 0, "allocations on the frame path");
    // The script did what it says (so the zero above means something).
    assert!(events >= 10, "{events} events");
    assert_eq!(error_register & 0x10, 0x10);
    assert!(n.stats.sdo_aborts_sent >= 5, "{:?}", n.stats);
    assert!(n.stats.comm_losses >= 2, "{:?}", n.stats);
    assert!(n.stats.tpdos > 0 && n.stats.rpdos >= 2, "{:?}", n.stats);
}

#[test]
fn the_counter_sees_allocations() {
    alloc_count::arm();
    let b = std::hint::black_box(Box::new(7u64));
    let counted = alloc_count::disarm();
    drop(b);
    assert!(counted.allocations >= 1);
}
