//! The emulator's cycle path allocates nothing after construction: a whole run through the
//! sans-I/O `Emulator` -- boot, NMT reset communication and reset node, SDO configuration (segmented upload,
//! supervision objects), the master's heartbeat, the CiA 402 enable by RPDO, lockstep SYNCs
//! with physics, servo ticks on the plant's own clock, a quick stop, a lost master and its
//! 0x6007 reaction, fault reset -- counted by a global allocator while armed. A second run
//! does the same with a fault scenario in force (every kind: drops, delays, duplicates, a
//! stall, sensor, encoder and drive faults) and the online fault parameters.

use rig_rt::alloc_count::{self, CountingAlloc};

use plant_emulator::drive::DriveParams;
use plant_emulator::emulator::Emulator;
use rig_can::{CanFrame, Outbox};
use rig_physics::{Rig, RigParams};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

fn f(id: u16, d: &[u8]) -> CanFrame {
    CanFrame::new(id, d).unwrap()
}

fn sdo_w(node: u8, index: u16, sub: u8, v: u32, len: u8) -> CanFrame {
    let ccs = 0x23 | ((4 - len) << 2);
    let i = index.to_le_bytes();
    let b = v.to_le_bytes();
    f(
        0x600 + u16::from(node),
        &[ccs, i[0], i[1], sub, b[0], b[1], b[2], b[3]],
    )
}

fn rpdo1(node: u8, cw: u16, torque: i16) -> CanFrame {
    let c = cw.to_le_bytes();
    let t = torque.to_le_bytes();
    f(0x200 + u16::from(node), &[c[0], c[1], t[0], t[1], 10])
}

struct Run {
    emu: Emulator,
    out: Outbox,
    t: f64,
    k: u8,
    sent: usize,
    /// EMCYs held in Stopped and sent on leaving it, on 0x1014's moved id.
    held_emcys: usize,
}

impl Run {
    fn frame(&mut self, fr: &CanFrame) {
        self.out.clear();
        self.emu.on_frame(fr, self.t, Some(1e-3), &mut self.out);
        self.sent += self.out.len();
    }
    fn sync(&mut self) {
        self.k = self.k % 240 + 1;
        self.out.clear();
        let t = self.emu.time_s();
        self.emu
            .on_frame(&f(0x080, &[self.k]), t, Some(1e-3), &mut self.out);
        self.t = self.emu.time_s();
        self.emu.poll(self.t, &mut self.out);
        self.sent += self.out.len();
    }
    fn cycle(&mut self, cw: u16, torque: i16) {
        for node in [1, 2] {
            self.frame(&rpdo1(node, cw, torque));
        }
        self.frame(&f(0x77F, &[0x05]));
        self.sync();
    }
}

/// A fault scenario over both passes of `scenario` (each is ~560 SYNCs): the one-shot kinds
/// once in each pass.
const FAULTS: &str = r#"{"faults": [
    {"sync": 10, "fault": {"kind": "drop", "frames": "tpdos:1", "probability": 0.5}, "duration_syncs": 3000},
    {"sync": 20, "fault": {"kind": "delay", "frames": "0x190", "syncs": 3}, "duration_syncs": 3000},
    {"sync": 30, "fault": {"kind": "duplicate", "frames": "heartbeat"}, "duration_syncs": 3000},
    {"sync": 40, "fault": {"kind": "sensor_noise", "std_n": 2}, "duration_syncs": 3000},
    {"sync": 50, "fault": {"kind": "sensor_bias", "axis": "x", "n": 3}, "duration_syncs": 3000},
    {"sync": 60, "fault": {"kind": "encoder_jump", "axis": "y", "counts": 100}, "duration_syncs": 3000},
    {"sync": 300, "fault": {"kind": "sensor_spike", "n": 30}},
    {"sync": 350, "fault": {"kind": "stall", "ms": 5}},
    {"sync": 400, "fault": {"kind": "sensor_stuck"}, "duration_syncs": 20},
    {"sync": 450, "fault": {"kind": "drive_fault", "node": 2, "emcy": "0x2310"}},
    {"sync": 700, "fault": {"kind": "sensor_spike", "n": 30}},
    {"sync": 800, "fault": {"kind": "stall", "ms": 5}},
    {"sync": 850, "fault": {"kind": "sensor_stuck"}, "duration_syncs": 20},
    {"sync": 900, "fault": {"kind": "drive_fault", "node": 2, "emcy": "0x2310"}}
]}"#;

fn scenario(run: &mut Run) {
    run.out.clear();
    run.emu.boot(0, &mut run.out);
    // NMT reset communication, then configuration by SDO.
    run.frame(&f(0x000, &[0x82, 0]));
    for node in [1u8, 2] {
        run.frame(&sdo_w(node, 0x1016, 1, (0x7F << 16) | 60, 4));
        run.frame(&sdo_w(node, 0x1006, 0, 1000, 4));
        run.frame(&sdo_w(node, 0x1400, 5, 10, 2));
        run.frame(&sdo_w(node, 0x6007, 0, 3, 2));
        // Segmented upload of the device name (0x1008): initiate + segments.
        run.frame(&f(
            0x600 + u16::from(node),
            &[0x40, 0x08, 0x10, 0, 0, 0, 0, 0],
        ));
        let mut toggle = 0u8;
        for _ in 0..6 {
            run.frame(&f(
                0x600 + u16::from(node),
                &[0x60 | toggle, 0, 0, 0, 0, 0, 0, 0],
            ));
            toggle ^= 0x10;
        }
        // A refused write (remapping a valid PDO) and a bad length.
        run.frame(&sdo_w(node, 0x1A00, 1, 0x6064_0020, 4));
        run.frame(&sdo_w(node, 0x6060, 0, 9, 2));
    }
    run.frame(&f(0x000, &[0x01, 0]));
    // Enable 6, 7, F, then run with torque, release the brake, move.
    for cw in [0x06, 0x07, 0x0F] {
        run.cycle(cw, 0);
    }
    for i in 0..400 {
        run.cycle(0x0F, if i < 200 { 2000 } else { -2000 });
    }
    // A wrong-length RPDO (EMCY), SDO controlword, quick stop by RPDO, re-enable.
    run.frame(&f(0x201, &[0x0F, 0, 0]));
    for _ in 0..100 {
        run.cycle(0x02, 0);
    }
    for cw in [0x06, 0x07, 0x0F] {
        run.cycle(cw, 0);
    }
    // The master goes silent: servo ticks on the plant's own clock, its heartbeat and SYNC
    // time out, and the lockstep timeout reaction on top.
    for _ in 0..200 {
        run.out.clear();
        run.emu.servo_tick(1e-3, &mut run.out);
        let t = run.emu.time_s();
        run.emu.poll(t, &mut run.out);
        run.sent += run.out.len();
    }
    run.out.clear();
    run.emu.on_master_silent(&mut run.out);
    // Back: fault reset, NMT reset communication again, SYNCs.
    for _ in 0..5 {
        run.cycle(0x80, 0);
    }
    run.frame(&f(0x000, &[0x82, 0]));
    run.frame(&f(0x000, &[0x01, 0]));
    for _ in 0..50 {
        run.cycle(0x00, 0);
    }
    // Issue 24 paths: 0x1014 moved, NMT stop of an enabled drive (EMCY held in Stopped,
    // servo ticks with actual values and supervision), NMT pre-operational (held EMCY sent).
    for node in [1u8, 2] {
        run.frame(&sdo_w(node, 0x1014, 0, 0x8000_0090 + u32::from(node), 4));
        run.frame(&sdo_w(node, 0x1014, 0, 0x0000_0090 + u32::from(node), 4));
        run.frame(&sdo_w(node, 0x6007, 0, 1, 2));
    }
    for cw in [0x06, 0x07, 0x0F] {
        run.cycle(cw, 0);
    }
    for _ in 0..30 {
        run.cycle(0x0F, 0);
    }
    run.frame(&f(0x000, &[0x02, 0]));
    for _ in 0..50 {
        run.out.clear();
        run.emu.servo_tick(1e-3, &mut run.out);
        run.sent += run.out.len();
    }
    run.frame(&f(0x000, &[0x80, 0]));
    run.held_emcys += run.out.iter().filter(|f| f.id() == 0x091).count();
    run.frame(&f(0x000, &[0x01, 0]));
    for _ in 0..5 {
        run.cycle(0x80, 0);
    }
    // NMT reset node: the whole dictionary back to power-on values, in place.
    run.frame(&f(0x000, &[0x81, 0]));
    run.frame(&f(0x000, &[0x01, 0]));
    for _ in 0..10 {
        run.cycle(0x00, 0);
    }
}

#[test]
fn the_emulator_cycle_path_does_not_allocate() {
    let rig = Rig::new(RigParams::default()).unwrap();
    let emu = Emulator::with_rig(rig, &[DriveParams::default(); 2], true).unwrap();
    let mut run = Run {
        emu,
        out: Outbox::default(),
        t: 0.0,
        k: 0,
        sent: 0,
        held_emcys: 0,
    };
    // Warm-up pass: anything lazily sized on first use is sized now.
    scenario(&mut run);
    let warm_sent = run.sent;
    assert!(warm_sent > 1000, "the scenario produced {warm_sent} frames");
    run.sent = 0;
    alloc_count::arm();
    scenario(&mut run);
    let counted = alloc_count::disarm();
    let n = counted.allocations;
    assert_eq!(n, 0, "{n} allocations on the emulator's cycle path");
    assert!(run.sent > 1000);
    // The scenario did what it says: the drives ran, stopped, and the master loss was seen.
    assert!(run.emu.stats().syncs > 1000);
    assert_eq!(run.emu.stats().master_timeouts, 2);
    assert!(run.emu.stats().servo_ticks >= 400);
    assert_eq!(run.held_emcys, 2, "both passes sent node 1's held EMCY");
}

#[test]
fn the_cycle_path_with_faults_in_force_does_not_allocate() {
    let rig = Rig::new(RigParams::default()).unwrap();
    let mut emu = Emulator::with_rig(rig, &[DriveParams::default(); 2], true).unwrap();
    let s = plant_emulator::faults::FaultScenario::parse(FAULTS).unwrap();
    emu.set_fault_scenario(s, Some(1e-3)).unwrap();
    // Online faults too (applied between SYNCs, as the bus loop does).
    let mut p = plant_emulator::params::PlantParams {
        tpdo_drop_probability: 0.05,
        fault_delay_cob_id: 0x182,
        fault_delay_syncs: 2,
        fault_duplicate_cob_id: 0x181,
        fault_sensor_noise_std_n: 1.0,
        ..Default::default()
    };
    emu.apply_params(&mut p).unwrap();
    let mut run = Run {
        emu,
        out: Outbox::default(),
        t: 0.0,
        k: 0,
        sent: 0,
        held_emcys: 0,
    };
    scenario(&mut run);
    let warm = run.emu.stats();
    assert!(warm.fault_dropped > 0 && warm.fault_delayed > 0 && warm.fault_duplicated > 0);
    alloc_count::arm();
    // One-shot online faults mid-run (PlantParams is edited in place: no allocation).
    p.fault_stall_ms = 3.0;
    p.fault_drive_node = 1;
    p.fault_drive_emcy_code = 0x5530;
    p.fault_encoder_offset_counts[0] = 77;
    run.emu.apply_params(&mut p).unwrap();
    scenario(&mut run);
    let counted = alloc_count::disarm();
    let n = counted.allocations;
    assert_eq!(
        n, 0,
        "{n} allocations on the cycle path with faults in force"
    );
    let s = run.emu.stats();
    assert!(s.faults_activated >= 14, "{s:?}");
    assert!(
        s.fault_swallowed > warm.fault_swallowed,
        "the second pass' stall"
    );
    assert!(s.fault_dropped > warm.fault_dropped && s.tpdo_dropped > warm.tpdo_dropped);
}

/// The counter itself works (a test that cannot fail proves nothing).
#[test]
fn the_counter_sees_allocations() {
    alloc_count::arm();
    let v: Vec<u8> = Vec::with_capacity(64);
    let counted = alloc_count::disarm();
    drop(v);
    assert!(counted.allocations >= 1);
}
