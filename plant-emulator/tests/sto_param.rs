//! STO from the plant's online parameter `node.<id>.sto_low` (what `PATCH /params` sets while
//! running: `rig_params::apply_batch` of the running schema, then
//! `Emulator::apply_params` at a SYNC boundary), on two `--node` drives built from the
//! Faulhaber EDS, from the plant's truth: enable refused while low (SWITCH ON DISABLED,
//! warning bit), released it enables and moves, dropped while enabled the motor torque is 0
//! in that tick and the drive faults with the profile's STO EMCY (0xFF10) or, without one,
//! 0x5400. Its own process: the entries are installed before the schema is first read.

use plant_emulator::drive::DriveParams;
use plant_emulator::eds_node::EdsNode;
use plant_emulator::emulator::Emulator;
use plant_emulator::params::PlantParams;
use rig_can::{CanFrame, Outbox};
use rig_canopen::NodeId;
use rig_params::{ParamSet, ParamValue};
use rig_physics::{Rig, RigParams};

fn eds_dir() -> std::path::PathBuf {
    std::env::var_os("RIG_EDS_DIR").map_or_else(
        || std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/eds"),
        std::path::PathBuf::from,
    )
}

/// An expedited SDO download of `len` bytes of `v`.
fn sdo(id: u8, index: u16, sub: u8, len: usize, v: u32) -> CanFrame {
    let cmd = match len {
        1 => 0x2F,
        2 => 0x2B,
        _ => 0x23,
    };
    let [lo, hi] = index.to_le_bytes();
    let d = v.to_le_bytes();
    CanFrame::new(
        0x600 + u16::from(id),
        &[cmd, lo, hi, sub, d[0], d[1], d[2], d[3]],
    )
    .expect("frame")
}

struct Bench {
    emu: Emulator,
    params: PlantParams,
    t: f64,
}

impl Bench {
    fn node(&self, id: u8) -> &EdsNode {
        self.emu
            .eds_nodes()
            .iter()
            .find(|n| n.core.id().get() == id)
            .expect("node")
    }

    fn statusword(&self, id: u8) -> u16 {
        self.node(id).core.od.get_u16(0x6041, 0).expect("0x6041")
    }

    fn write(&mut self, id: u8, index: u16, sub: u8, len: usize, v: u32) {
        let mut out = Outbox::default();
        self.emu
            .on_frame(&sdo(id, index, sub, len, v), self.t, Some(0.001), &mut out);
        let sdo_tx = 0x580 + u32::from(id);
        let answer = out.iter().find(|f| f.id() == sdo_tx).expect("SDO answer");
        assert_eq!(
            answer.data()[0],
            0x60,
            "0x{index:04X} on node {id}: {:02X?}",
            answer.data()
        );
    }

    /// 1 ms servo ticks; the EMCY codes node `id` sent.
    fn run(&mut self, id: u8, ticks: usize) -> Vec<u16> {
        let mut codes = Vec::new();
        for _ in 0..ticks {
            let mut out = Outbox::default();
            self.emu.servo_tick(0.001, &mut out);
            self.t += 0.001;
            for f in out.iter().filter(|f| f.id() == 0x80 + u32::from(id)) {
                codes.push(u16::from_le_bytes([f.data()[0], f.data()[1]]));
            }
        }
        codes
    }

    /// `PATCH /params {"node.<id>.sto_low": low}` while running, applied at the boundary.
    fn patch(&mut self, id: u8, low: bool) {
        let body = serde_json::json!({ format!("node.{id}.sto_low"): low });
        let next = rig_params::apply_batch(&self.params, body.as_object().expect("object"), true)
            .unwrap_or_else(|e| panic!("PATCH refused: {e:?}"));
        assert_eq!(
            next.get(&format!("node.{id}.sto_low")),
            Some(ParamValue::Bool(low))
        );
        self.params = next;
        self.emu
            .apply_params(&mut self.params.clone())
            .expect("apply");
    }
}

#[test]
fn sto_low_from_the_online_parameter() {
    plant_emulator::params::install_nodes(&[5, 6]).expect("install");
    let schema = PlantParams::schema();
    for id in [5, 6] {
        let s = schema
            .iter()
            .find(|s| s.name == format!("node.{id}.sto_low"))
            .expect("entry");
        assert!(s.writable_while_running);
    }
    let rig_params = RigParams::default();
    let rig = Rig::new(rig_params.clone()).expect("rig");
    let mut emu = Emulator::with_rig(rig, &DriveParams::for_rig(&rig_params), false).expect("emu");
    let file = eds_dir().join("faulhaber-mcbl300x-co-fw3150.67B.eds");
    let id = |n| NodeId::new(n).expect("id");
    emu.add_eds_node(EdsNode::from_file(id(5), &file).expect("node 5"))
        .expect("add 5");
    // Node 6: a profile with its own STO input (0x2DFF bit 0, set high below) and EMCY.
    let q = plant_emulator::quirks::Quirks::from_json(
        r#"{"sto": {"index": "0x2DFF", "bit": 0, "emcy_code": "0xFF10"}}"#,
        "sto.json",
    )
    .expect("profile");
    let n6 = EdsNode::from_file(id(6), &file)
        .expect("node 6")
        .with_quirks(q)
        .expect("quirks");
    emu.add_eds_node(n6).expect("add 6");
    emu.boot(0, &mut Outbox::default());
    let mut b = Bench {
        emu,
        params: PlantParams::default(),
        t: 0.0,
    };
    // A node that is no drive of this run has no entry: the PATCH is refused.
    let body = serde_json::json!({"node.7.sto_low": true});
    assert!(rig_params::apply_batch(&b.params, body.as_object().expect("object"), true).is_err());
    b.write(6, 0x2DFF, 0, 4, 1);
    for (node, code) in [(5u8, 0x5400u16), (6, 0xFF10)] {
        b.patch(node, true);
        b.write(node, 0x6060, 0, 1, 3);
        b.write(node, 0x6083, 0, 4, 20_000);
        b.write(node, 0x6084, 0, 4, 20_000);
        b.write(node, 0x6040, 0, 2, 0x06);
        b.run(node, 20);
        let sw = b.statusword(node);
        assert_eq!(
            sw & 0x4F,
            0x40,
            "node {node}: switch on disabled while low ({sw:04X})"
        );
        assert_ne!(sw & 0x80, 0, "node {node}: warning while low");
        b.patch(node, false);
        b.run(node, 5);
        assert_eq!(
            b.statusword(node) & 0x6F,
            0x21,
            "node {node}: ready once released"
        );
        for cw in [0x07, 0x0F] {
            b.write(node, 0x6040, 0, 2, cw);
            b.run(node, 2);
        }
        assert_eq!(b.statusword(node) & 0x6F, 0x27, "node {node}: enabled");
        b.write(node, 0x60FF, 0, 4, 5_000);
        b.run(node, 600);
        let axis = b.node(node).axis().expect("axis");
        assert!(
            axis.truth().1 > 4_000.0,
            "node {node}: moving {}",
            axis.truth().1
        );
        assert!(axis.motor_torque_nm().abs() > 0.0, "node {node}: torque on");
        b.patch(node, true);
        let emcy = b.run(node, 1);
        let axis = b.node(node).axis().expect("axis");
        assert_eq!(
            axis.motor_torque_nm(),
            0.0,
            "node {node}: torque off in the tick"
        );
        assert_eq!(emcy, [code], "node {node}: STO EMCY");
        assert_eq!(axis.cia402().fault_code(), code);
        // The fault reaction ends once the coasting axis is at rest.
        b.run(node, 3000);
        assert_eq!(b.statusword(node) & 0x4F, 0x08, "node {node}: fault");
        // Coasting: no torque while it stays low.
        assert_eq!(b.node(node).axis().expect("axis").motor_torque_nm(), 0.0);
    }
}
