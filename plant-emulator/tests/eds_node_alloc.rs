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
    homing_and_profile_torque_ticks_do_not_allocate();
    quirky_node_does_not_allocate();
    interpolated_position_does_not_allocate();
}

/// Interpolated position (Technosoft file, claims IP; the unit factor is read every tick): enabled and
/// fed set-points over SDO while armed, allocates nothing.
fn interpolated_position_does_not_allocate() {
    let dir = std::env::var_os("RIG_EDS_DIR").map_or_else(
        || std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/eds"),
        std::path::PathBuf::from,
    );
    let id = NodeId::new(6).expect("id");
    let mut n = EdsNode::from_file(id, &dir.join("technosoft-ipos.eds")).expect("node");
    let sdo = |cmd: u8, index: u16, sub: u8, v: u32| {
        let [lo, hi] = index.to_le_bytes();
        let d = v.to_le_bytes();
        CanFrame::new(0x606, &[cmd, lo, hi, sub, d[0], d[1], d[2], d[3]]).expect("frame")
    };
    let setup = [
        sdo(0x2F, 0x6060, 0, 7),
        sdo(0x2F, 0x60C2, 1, 10),
        sdo(0x2F, 0x60C2, 2, 0xFD),
        sdo(0x23, 0x6083, 0, 100_000),
        sdo(0x2B, 0x6040, 0, 0x06),
        sdo(0x2B, 0x6040, 0, 0x07),
        sdo(0x2B, 0x6040, 0, 0x0F),
        sdo(0x2B, 0x6040, 0, 0x1F),
    ];
    let mut out = Outbox::default();
    n.core.boot(0, &mut out);
    alloc_count::arm();
    for f in &setup {
        out.clear();
        n.on_frame(f, 0, &mut out);
        n.tick(0.001, &mut out);
        n.tick(0.001, &mut out);
    }
    for k in 1..=50u32 {
        out.clear();
        n.on_frame(&sdo(0x23, 0x60C1, 1, k * 50), 0, &mut out);
        for _ in 0..10 {
            out.clear();
            n.tick(0.001, &mut out);
        }
    }
    let counted = alloc_count::disarm();
    assert_eq!(
        counted.allocations, 0,
        "{} allocations",
        counted.allocations
    );
    let (pos, _, _) = n.axis().expect("axis").truth();
    assert!(
        (pos - 2500.0).abs() < 50.0,
        "followed the set-points: {pos}"
    );
}

/// A node with every quirk of a profile (delayed SDO answers, late boot-up, STO, required
/// objects, transition delay, halt-blocked mode change, homing before PP): its frame path,
/// poll and servo ticks allocate nothing, a refused enable and an STO fault included.
fn quirky_node_does_not_allocate() {
    let dir = std::env::var_os("RIG_EDS_DIR").map_or_else(
        || std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/eds"),
        std::path::PathBuf::from,
    );
    let q = plant_emulator::quirks::Quirks::from_json(
        r#"{"late_boot_up_ms": 5, "sdo_response_delay_ms": 2,
            "required_before_enable": [{"index": "0x2406"}],
            "sto": {"index": "0x2DFF", "bit": 0, "emcy_code": "0xFF10"},
            "enable_refused_emcy": "0xFF01", "halt_blocks_mode_change": true,
            "transition_delay_ms": 3, "homing_required_for_pp": true}"#,
        "q",
    )
    .expect("profile");
    let id = NodeId::new(3).expect("id");
    let mut n = EdsNode::from_file(id, &dir.join("faulhaber-mcbl300x-co-fw3150.67B.eds"))
        .expect("node")
        .with_quirks(q)
        .expect("objects");
    let sdo = |cmd: u8, index: u16, sub: u8, v: u32| {
        let [lo, hi] = index.to_le_bytes();
        let d = v.to_le_bytes();
        CanFrame::new(0x603, &[cmd, lo, hi, sub, d[0], d[1], d[2], d[3]]).expect("frame")
    };
    let steps = [
        sdo(0x2F, 0x6060, 0, 1),
        sdo(0x2B, 0x6040, 0, 0x06), // refused: STO low, 0x2406 not written
        sdo(0x23, 0x2406, 0, 500),
        sdo(0x23, 0x2DFF, 0, 1), // STO high
        sdo(0x2B, 0x6040, 0, 0x07),
        sdo(0x2B, 0x6040, 0, 0x0F),
        sdo(0x2B, 0x6040, 0, 0x10F),
        sdo(0x2F, 0x6060, 0, 3), // refused while halt is set
        sdo(0x2B, 0x6040, 0, 0x1F),
        sdo(0x23, 0x2DFF, 0, 0), // STO low while enabled: fault
    ];
    let mut out = Outbox::default();
    n.boot(0, &mut out);
    alloc_count::arm();
    let mut t = 0u64;
    for f in &steps {
        out.clear();
        n.on_frame(f, t, &mut out);
        for _ in 0..10 {
            t += 1000;
            out.clear();
            n.release(t, &mut out);
            n.poll(t, &mut out);
            n.tick(0.001, &mut out);
        }
    }
    let counted = alloc_count::disarm();
    assert_eq!(
        counted.allocations, 0,
        "{} allocations",
        counted.allocations
    );
    assert_eq!(
        n.axis().map(|a| a.cia402().fault_code()),
        Some(0xFF10),
        "the sequence reached the STO fault"
    );
}

/// The axis's servo tick in homing (Faulhaber file, method 17 to the switch and back, method
/// 11 with its reversal at the limit switch), in sin² profile position (maxon file) and in
/// profile torque (ZeroErr file), enabled over SDO while armed, allocates nothing. Called from
/// the one test above: the counter is global, a parallel test would count into it.
fn homing_and_profile_torque_ticks_do_not_allocate() {
    let dir = std::env::var_os("RIG_EDS_DIR").map_or_else(
        || std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/eds"),
        std::path::PathBuf::from,
    );
    let sdo = |id: u16, cmd: u8, index: u16, sub: u8, v: u32| {
        let [lo, hi] = index.to_le_bytes();
        let d = v.to_le_bytes();
        CanFrame::new(0x600 + id, &[cmd, lo, hi, sub, d[0], d[1], d[2], d[3]]).expect("frame")
    };
    for (file, setup) in [
        (
            "faulhaber-mcbl300x-co-fw3150.67B.eds",
            vec![
                (0x2F, 0x6060, 0, 6),
                (0x2F, 0x6098, 0, 17),
                (0x23, 0x6099, 1, 4000),
                (0x23, 0x6099, 2, 1000),
                (0x23, 0x609A, 0, 20_000),
            ],
        ),
        // Method 11: to the negative limit switch, reversal, over the home switch and back.
        (
            "faulhaber-mcbl300x-co-fw3150.67B.eds",
            vec![
                (0x2F, 0x6060, 0, 6),
                (0x2F, 0x6098, 0, 11),
                (0x23, 0x6099, 1, 4000),
                (0x23, 0x6099, 2, 1000),
                (0x23, 0x609A, 0, 20_000),
            ],
        ),
        // Profile position with the sin² ramp (0x6086 = 1).
        (
            "maxon-epos4-module-50-5.eds",
            vec![
                (0x2F, 0x6060, 0, 1),
                (0x2B, 0x6086, 0, 1),
                (0x23, 0x6081, 0, 20_000),
                (0x23, 0x6083, 0, 40_000),
                (0x23, 0x6084, 0, 30_000),
                (0x23, 0x607A, 0, 50_000),
            ],
        ),
        (
            "zeroerr-edriver-v1.5.eds",
            vec![
                (0x2F, 0x6060, 0, 4),
                (0x23, 0x6087, 0, 400),
                (0x2B, 0x6071, 0, 200),
            ],
        ),
    ] {
        let id = NodeId::new(4).expect("id");
        let mut n = EdsNode::from_file(id, &dir.join(file)).expect("node");
        let mut frames: Vec<CanFrame> = setup
            .iter()
            .map(|&(c, i, s, v)| sdo(4, c, i, s, v))
            .collect();
        for cw in [0x06, 0x07, 0x0F, 0x1F] {
            frames.push(sdo(4, 0x2B, 0x6040, 0, cw));
        }
        let mut out = Outbox::default();
        n.core.boot(0, &mut out);
        alloc_count::arm();
        for f in &frames {
            out.clear();
            n.on_frame(f, 0, &mut out);
            n.tick(0.001, &mut out);
        }
        for _ in 0..12_000 {
            out.clear();
            n.tick(0.001, &mut out);
        }
        let counted = alloc_count::disarm();
        assert_eq!(
            counted.allocations, 0,
            "{file}: {} allocations",
            counted.allocations
        );
        // It ran: homed (bits 10 and 12) or at the torque (bit 10).
        let sw = n.core.od.get_u16(0x6041, 0).expect("0x6041");
        let want = if file.starts_with("faulhaber") {
            0x1400
        } else {
            0x0400
        };
        assert_eq!(sw & want, want, "{file}: statusword {sw:04X}");
        if file.starts_with("maxon") {
            let p = n.axis().map_or(0.0, |a| a.truth().0);
            assert!((p - 50_000.0).abs() < 20.0, "{file}: moved to {p}");
        }
    }
}
