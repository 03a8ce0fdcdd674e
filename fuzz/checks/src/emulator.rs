//! plant-emulator's `Emulator` under random frame sequences with times.

use arbitrary::{Arbitrary, Unstructured};
use plant_emulator::drive::DriveParams;
use plant_emulator::emulator::Emulator;
use rig_can::udp::codec::validate_outgoing;
use rig_can::{CanFrame, Outbox};
use rig_cia402::PowerState;
use rig_physics::{Rig, RigParams};

use crate::canopen::OdChecker;
use crate::support::classic;

/// The two-axis rig with its force sensor, as plant-emulator runs it.
pub fn new_emulator() -> Emulator {
    let rig = Rig::new(RigParams::default()).expect("default rig");
    Emulator::with_rig(rig, &[DriveParams::default(); 2], true).expect("emulator")
}

/// Where the inputs go.
#[derive(Arbitrary, Debug, Clone, Copy)]
enum Node {
    Drive1,
    Drive2,
    Sensor,
    All,
}

impl Node {
    fn id(self) -> u8 {
        match self {
            Node::Drive1 => 1,
            Node::Drive2 => 2,
            Node::Sensor => rig_profile::NODE_FORCE_SENSOR,
            Node::All => 0,
        }
    }
}

/// One step of the input sequence.
#[derive(Arbitrary, Debug)]
enum Op {
    /// Any classic frame.
    Frame { id: u16, data: Vec<u8> },
    /// A frame the emulator must ignore (extended, remote, FD or error).
    Odd { kind: u8, id: u32, data: Vec<u8> },
    /// The bus SYNC (lockstep: one period of physics).
    Sync { counter: u8 },
    /// RPDO1 (controlword, target torque, mode) with any length.
    Rpdo {
        node: Node,
        controlword: u16,
        torque: i16,
        mode: i8,
        len: u8,
    },
    /// NMT command.
    Nmt { cs: u8, node: Node },
    /// An SDO request (8 bytes) to a node.
    Sdo { node: Node, data: [u8; 8] },
    /// The master's heartbeat (node 0x7F) with any state byte.
    MasterHeartbeat(u8),
    /// A servo tick on the plant's own clock.
    Tick { dt_us: u16 },
    /// Time-driven services after `ms`.
    Poll { ms: u8 },
    /// The lockstep master timeout.
    MasterSilent,
}

/// CiA 402 transitions a drive may take on one command (with the numbers of the standard).
fn commanded(a: PowerState) -> &'static [PowerState] {
    use PowerState::*;
    match a {
        NotReadyToSwitchOn => &[SwitchOnDisabled], // 1
        SwitchOnDisabled => &[ReadyToSwitchOn],    // 2
        // 3+4: "switch on + enable operation" (0x000F) chains both in one command.
        ReadyToSwitchOn => &[SwitchedOn, OperationEnabled, SwitchOnDisabled], // 3, 3+4, 7
        SwitchedOn => &[OperationEnabled, ReadyToSwitchOn, SwitchOnDisabled], // 4, 6, 10
        OperationEnabled => &[
            SwitchedOn,
            ReadyToSwitchOn,
            SwitchOnDisabled,
            QuickStopActive,
        ], // 5, 8, 9, 11
        QuickStopActive => &[SwitchOnDisabled, OperationEnabled],             // 12, 16
        FaultReactionActive => &[Fault],                                      // 14
        Fault => &[SwitchOnDisabled],                                         // 15
    }
}

/// Transitions a drive takes on its own (no command): 1, 12 (quick stop done), 14.
fn automatic(a: PowerState) -> Option<PowerState> {
    use PowerState::*;
    match a {
        NotReadyToSwitchOn => Some(SwitchOnDisabled),
        QuickStopActive => Some(SwitchOnDisabled),
        FaultReactionActive => Some(Fault),
        _ => None,
    }
}

fn closure(mut s: PowerState, out: &mut Vec<PowerState>) {
    out.push(s);
    while let Some(n) = automatic(s) {
        if out.contains(&n) {
            break;
        }
        out.push(n);
        s = n;
    }
}

/// True if one input may take a drive from `a` to `b`: at most one commanded transition
/// (or a fault, 13, from anywhere), each followed by the drive's own transitions.
pub fn legal(a: PowerState, b: PowerState) -> bool {
    let mut ok = Vec::with_capacity(16);
    closure(a, &mut ok);
    for s in ok.clone() {
        for n in commanded(s) {
            closure(*n, &mut ok);
        }
    }
    closure(PowerState::FaultReactionActive, &mut ok);
    ok.contains(&b)
}

fn states(emu: &Emulator) -> [Option<PowerState>; 3] {
    let mut s = [None; 3];
    for (i, d) in emu.drives().iter().enumerate().take(3) {
        s[i] = Some(d.power_state());
    }
    s
}

/// Runs one input on `emu` (RT-safe: counted), returns true if it was an NMT reset node.
fn apply(emu: &mut Emulator, op: &Op, t: &mut f64, out: &mut Outbox) -> bool {
    let p = Some(1e-3);
    let frame = |emu: &mut Emulator, f: &CanFrame, out: &mut Outbox| {
        emu.on_frame(f, *t, p, out);
    };
    match op {
        Op::Frame { id, data } => frame(emu, &classic(*id, data), out),
        Op::Odd { kind, id, data } => {
            let d = &data[..data.len().min(8)];
            let f = match kind % 4 {
                0 => CanFrame::new_extended(id & 0x1FFF_FFFF, d),
                1 => CanFrame::new_remote((*id as u16) & 0x7FF, (*kind >> 4) % 9),
                2 => CanFrame::new_fd(id & 0x7FF, false, d),
                _ => CanFrame::new_error(id & 0x1FFF_FFFF, d),
            };
            if let Ok(f) = f {
                frame(emu, &f, out);
            }
        }
        Op::Sync { counter } => {
            let f = if *counter == 0 {
                classic(0x080, &[])
            } else {
                classic(0x080, &[*counter])
            };
            emu.on_frame(&f, emu.time_s(), p, out);
            *t = emu.time_s();
            emu.poll(*t, out);
        }
        Op::Rpdo {
            node,
            controlword,
            torque,
            mode,
            len,
        } => {
            let c = controlword.to_le_bytes();
            let q = torque.to_le_bytes();
            let d = [c[0], c[1], q[0], q[1], *mode as u8, 0, 0, 0];
            let n = if len % 8 == 0 {
                5
            } else {
                usize::from(len % 9)
            };
            frame(emu, &classic(0x200 + u16::from(node.id()), &d[..n]), out);
        }
        Op::Nmt { cs, node } => {
            let cs = [0x01, 0x02, 0x80, 0x81, 0x82][usize::from(cs % 5)];
            frame(emu, &classic(0, &[cs, node.id()]), out);
            return cs == 0x81;
        }
        Op::Sdo { node, data } => frame(emu, &classic(0x600 + u16::from(node.id()), data), out),
        Op::MasterHeartbeat(b) => frame(emu, &classic(0x77F, &[*b]), out),
        Op::Tick { dt_us } => {
            emu.servo_tick(f64::from(dt_us % 5000 + 1) * 1e-6, out);
        }
        Op::Poll { ms } => {
            *t += f64::from(*ms) * 1e-3;
            emu.poll(*t, out);
        }
        Op::MasterSilent => emu.on_master_silent(out),
    }
    false
}

/// A short warm-up (boot, NMT reset communication, an SDO segmented upload, the enable by
/// RPDO, SYNCs with torque, a quick stop, NMT reset node): whatever is sized on first use is
/// sized before the counted part.
fn warm_up(emu: &mut Emulator, t: &mut f64, out: &mut Outbox) {
    out.clear();
    emu.boot(0, out);
    let mut ops = vec![Op::Nmt {
        cs: 4,
        node: Node::All,
    }];
    for node in [Node::Drive1, Node::Drive2, Node::Sensor] {
        ops.push(Op::Sdo {
            node,
            data: [0x40, 0x08, 0x10, 0, 0, 0, 0, 0],
        });
        for k in 0..4u8 {
            ops.push(Op::Sdo {
                node,
                data: [0x60 | ((k & 1) << 4), 0, 0, 0, 0, 0, 0, 0],
            });
        }
        ops.push(Op::Sdo {
            node,
            data: [0x2B, 0x00, 0x14, 5, 10, 0, 0, 0],
        });
    }
    ops.push(Op::Nmt {
        cs: 0,
        node: Node::All,
    });
    for cw in [0x06u16, 0x07, 0x0F, 0x0F, 0x0F, 0x02, 0x02, 0x00, 0x80] {
        for node in [Node::Drive1, Node::Drive2] {
            ops.push(Op::Rpdo {
                node,
                controlword: cw,
                torque: 500,
                mode: 10,
                len: 0,
            });
        }
        ops.push(Op::MasterHeartbeat(5));
        ops.push(Op::Sync { counter: 1 });
    }
    ops.push(Op::Tick { dt_us: 999 });
    ops.push(Op::Poll { ms: 30 });
    ops.push(Op::MasterSilent);
    ops.push(Op::Nmt {
        cs: 3,
        node: Node::All,
    });
    ops.push(Op::Sync { counter: 0 });
    for op in &ops {
        out.clear();
        apply(emu, op, t, out);
    }
}

/// The emulator right after [`warm_up`], its clock, and one [`OdChecker`] per node that has
/// checked its dictionary there.
struct Snapshot {
    emu: Emulator,
    t: f64,
    checkers: Vec<OdChecker>,
}

impl Snapshot {
    fn new() -> Self {
        let mut emu = new_emulator();
        let mut out = Outbox::default();
        let mut t = 0.0;
        warm_up(&mut emu, &mut t, &mut out);
        let mut checkers = Vec::new();
        check_ods(&emu, &mut checkers);
        Self { emu, t, checkers }
    }

    fn get(&self) -> (Emulator, f64, Vec<OdChecker>) {
        let emu = self.emu.try_clone().expect("the native rig clones");
        (emu, self.t, self.checkers.clone())
    }
}

thread_local! {
    // Building and warming up an emulator costs as much as a long input: once per thread.
    static SNAPSHOT: Snapshot = Snapshot::new();
}

/// The invariants of every node's dictionary (drives, then the sensor), one checker each.
fn check_ods(emu: &Emulator, checkers: &mut Vec<OdChecker>) {
    let ods = emu
        .drives()
        .iter()
        .map(|d| &d.core.od)
        .chain(emu.sensor().map(|s| &s.core.od));
    for (i, od) in ods.enumerate() {
        if checkers.len() <= i {
            checkers.push(OdChecker::new());
        }
        checkers[i].check(od);
    }
}

/// Random frame sequences with times into the emulator (lockstep, 1 ms): never a panic;
/// no allocation after the warm-up; every frame it sends is valid for python-can; each
/// node's object dictionary keeps its invariants; a drive never leaves the CiA 402 state
/// graph (at most one commanded transition per input, plus its own). Each input starts
/// from a copy of one warmed-up emulator ([`Emulator::try_clone`]); [`snapshot_is_fresh`]
/// holds the copy to be the same as a fresh one.
pub fn frames(data: &[u8]) {
    let mut u = Unstructured::new(data);
    let Ok(ops) = Vec::<Op>::arbitrary(&mut u) else {
        return;
    };
    let (mut emu, mut t, mut checkers) = SNAPSHOT.with(Snapshot::get);
    run_ops(&mut emu, &mut t, &mut checkers, &ops, None);
}

/// Runs `ops` (at most 400) with every check; appends each op's frames to `sent` if given.
fn run_ops(
    emu: &mut Emulator,
    t: &mut f64,
    checkers: &mut Vec<OdChecker>,
    ops: &[Op],
    mut sent: Option<&mut Vec<CanFrame>>,
) {
    let mut out = Outbox::default();
    for op in ops.iter().take(400) {
        let before = states(emu);
        out.clear();
        let (n, reset) = crate::support::allocations(|| apply(emu, op, t, &mut out));
        assert_eq!(n, 0, "{n} allocations on {op:?}");
        for f in out.iter() {
            validate_outgoing(f).unwrap_or_else(|e| panic!("sent an invalid frame {f:?}: {e}"));
            assert!(!f.is_extended() && !f.is_fd() && f.len() <= 8, "{f:?}");
        }
        if let Some(v) = sent.as_mut() {
            v.extend(out.iter().copied());
        }
        let after = states(emu);
        for (a, b) in before.iter().zip(after.iter()) {
            if let (Some(a), Some(b)) = (a, b) {
                assert!(
                    legal(*a, *b) || (reset && *b == PowerState::SwitchOnDisabled),
                    "drive went {a:?} -> {b:?} on {op:?}"
                );
            }
        }
        check_ods(emu, checkers);
        assert!(emu.time_s().is_finite());
        let truth = emu.last_truth();
        assert!(truth.t_s.is_finite());
    }
}

/// The snapshot [`frames`] starts from behaves as a freshly built and warmed-up emulator:
/// on `data`'s ops both send the same frames and end in the same drive states and
/// dictionaries (values of every entry). Panics otherwise (or on any check of [`frames`]).
pub fn snapshot_is_fresh(data: &[u8]) {
    let mut u = Unstructured::new(data);
    let Ok(ops) = Vec::<Op>::arbitrary(&mut u) else {
        return;
    };
    let mut fresh = new_emulator();
    let mut t_fresh = 0.0;
    warm_up(&mut fresh, &mut t_fresh, &mut Outbox::default());
    let (mut snap, mut t_snap, mut checkers) = SNAPSHOT.with(Snapshot::get);
    assert_eq!(t_fresh.to_bits(), t_snap.to_bits(), "the clocks differ");
    let (mut a, mut b) = (Vec::new(), Vec::new());
    run_ops(
        &mut fresh,
        &mut t_fresh,
        &mut Vec::new(),
        &ops,
        Some(&mut a),
    );
    run_ops(&mut snap, &mut t_snap, &mut checkers, &ops, Some(&mut b));
    assert_eq!(a, b, "the snapshot sent other frames than a fresh emulator");
    assert_eq!(states(&fresh), states(&snap), "drive states differ");
    assert_eq!(fresh.time_s().to_bits(), snap.time_s().to_bits());
    let values = |e: &Emulator| -> Vec<Vec<u8>> {
        e.drives()
            .iter()
            .map(|d| &d.core.od)
            .chain(e.sensor().map(|s| &s.core.od))
            .flat_map(|od| od.entries().map(|x| x.value.to_vec()).collect::<Vec<_>>())
            .collect()
    };
    assert!(values(&fresh) == values(&snap), "dictionaries differ");
}
