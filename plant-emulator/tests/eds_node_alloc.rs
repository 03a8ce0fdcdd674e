//! An EDS node's frame path allocates nothing after construction: SDO uploads, accepted and
//! refused 0x6060 writes, NMT start and SYNC, counted by a global allocator while armed.

use rig_rt::alloc_count::{self, CountingAlloc};

use plant_emulator::eds_node::EdsNode;
use rig_can::{CanFrame, Outbox};
use rig_canopen::NodeId;

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn eds_node_frame_path_does_not_allocate() {
    let dir = std::env::var_os("RIG_EDS_DIR").map_or_else(
        || std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/eds"),
        std::path::PathBuf::from,
    );
    let id = NodeId::new(4).expect("id");
    let mut n = EdsNode::from_file(id, &dir.join("zeroerr-edriver-v1.5.eds")).expect("node");
    let sdo = |cmd: u8, index: u16, sub: u8, data: [u8; 4]| {
        let [lo, hi] = index.to_le_bytes();
        CanFrame::new(
            0x604,
            &[cmd, lo, hi, sub, data[0], data[1], data[2], data[3]],
        )
        .expect("frame")
    };
    let frames = [
        sdo(0x40, 0x1000, 0, [0; 4]),
        sdo(0x40, 0x6502, 0, [0; 4]),
        sdo(0x2F, 0x6060, 0, [8, 0, 0, 0]),
        sdo(0x2F, 0x6060, 0, [6, 0, 0, 0]), // homing: not claimed by this file
        sdo(0x40, 0x1008, 0, [0; 4]),
        CanFrame::new(0, &[0x01, 4]).expect("frame"),
        CanFrame::new(0x80, &[]).expect("frame"),
    ];
    let mut out = Outbox::default();
    n.core.boot(0, &mut out);
    alloc_count::arm();
    for round in 0..3u64 {
        for f in &frames {
            out.clear();
            n.tick(0.001, &mut out);
            if f.id() == 0x80 {
                n.on_sync(round * 1000, &mut out);
            } else {
                n.on_frame(f, round * 1000, &mut out);
            }
        }
    }
    let counted = alloc_count::disarm();
    assert_eq!(
        counted.allocations, 0,
        "{} allocations",
        counted.allocations
    );
    // The accepted mode took; the refused one (homing) did not replace it.
    assert_eq!(
        n.core.od.get_value_any(0x6061, 0),
        Ok(rig_canopen::od::Value::I8(8))
    );
}
