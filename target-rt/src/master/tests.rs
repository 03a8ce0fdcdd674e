//! The master against a hand-driven rig ([`Bench`]): bring-up, run, stops, intruders.

use super::*;
use pdo::{DriveCommandRaw, DriveRpdoLayout, MapEntry};
use rig_can::{CanFrame, Outbox};
use rig_cia402::ModeOfOperation;
use rig_profile::{DriveRpdo1, DriveTpdo1};
use supervision::FIRST_FEEDBACK_LOCKSTEP_CYCLES;

/// The default configuration for a lockstep run at `period_us`.
fn lockstep_config(period_us: u32) -> MasterConfig {
    MasterConfig {
        timing: Some(TimingConfig {
            lockstep: true,
            period_us,
        }),
        ..MasterConfig::default()
    }
}

#[test]
fn random_frames_are_counted_never_panic() {
    let mut m = Master::new(MasterConfig::default()).unwrap();
    let mut out = Outbox::default();
    m.begin_cycle(0, &mut out);
    let own: Vec<u8> = (1..=127u8).filter(|&n| m.index_of(n).is_some()).collect();
    assert!(!own.is_empty());
    let foreign: Vec<u8> = (1..=127u8)
        .filter(|n| !own.contains(n) && *n != m.cfg.master_node)
        .collect();
    let mut x: u64 = 0xDEAD_BEEF_1234_5678;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    // Frames whose meaning is fixed, counted exactly: any function of a node that is not the
    // master's, and remote frames, are unexpected; a heartbeat or EMCY of one of the master's
    // nodes with the wrong length is malformed. None of them is answered or changes the phase.
    let (mut unexpected, mut malformed) = (0u64, 0u64);
    for i in 0..50_000u64 {
        let r = next();
        let data = r.to_le_bytes();
        let f = match r % 4 {
            0 | 1 => {
                let bases = [
                    0x080, 0x180, 0x200, 0x280, 0x300, 0x380, 0x400, 0x480, 0x500,
                ];
                let base = [bases[(r >> 8) as usize % bases.len()], 0x580, 0x600, 0x700]
                    [(r >> 12) as usize % 4];
                let node = foreign[(r >> 20) as usize % foreign.len()];
                unexpected += 1;
                CanFrame::new(base + u16::from(node), &data[..(r >> 40) as usize % 9]).unwrap()
            }
            2 => {
                unexpected += 1;
                CanFrame::new_remote((r >> 16) as u16 & 0x7FF, (r >> 32) as u8 % 9).unwrap()
            }
            _ => {
                let node = own[(r >> 20) as usize % own.len()];
                malformed += 1;
                if r & 0x100 == 0 {
                    // Heartbeat: anything but 1 byte.
                    let len = [0, 2, 3, 4, 5, 6, 7, 8][(r >> 40) as usize % 8];
                    CanFrame::new(0x700 + u16::from(node), &data[..len]).unwrap()
                } else {
                    // EMCY: anything but 8 bytes.
                    CanFrame::new(0x080 + u16::from(node), &data[..(r >> 40) as usize % 8]).unwrap()
                }
            }
        };
        out.clear();
        m.on_frame(&f, i, Arrival::InCycle, &mut out);
        assert!(out.is_empty(), "{f:?} was answered");
        if i % 1000 == 0 {
            m.end_cycle(i);
            out.clear();
            m.begin_cycle(i, &mut out);
        }
    }
    assert_eq!(m.unexpected_frames(), unexpected);
    assert_eq!(m.malformed_frames(), malformed);
    assert_eq!(m.phase(), Phase::WaitBoot);
    assert_eq!(m.stop_reason(), None);
    // The master still works: the boot-ups of its nodes start the configuration.
    m.end_cycle(50_000);
    out.clear();
    m.begin_cycle(50_000, &mut out);
    for &n in &own {
        m.on_frame(
            &CanFrame::new(0x700 + u16::from(n), &[0]).unwrap(),
            50_010,
            Arrival::InCycle,
            &mut out,
        );
    }
    m.end_cycle(50_010);
    out.clear();
    m.begin_cycle(51_000, &mut out);
    assert_eq!(m.phase(), Phase::Configure);
    assert!(!out.is_empty(), "no configuration SDO after the boot-ups");
    // And the fully random mix (every id, length and kind) never panics.
    for i in 0..50_000u64 {
        let r = next();
        let data = r.to_le_bytes();
        let len = (r % 9) as usize;
        let id = match (r >> 4) % 3 {
            0 => (r >> 16) as u16 & 0x7FF,
            1 => [0x181, 0x182, 0x190, 0x581, 0x582, 0x701, 0x081][(r >> 20) as usize % 7],
            _ => 0x700 + ((r >> 24) as u16 % 0x80),
        };
        out.clear();
        m.on_frame(
            &CanFrame::new(id, &data[..len]).unwrap(),
            60_000 + i,
            Arrival::InCycle,
            &mut out,
        );
        if i % 1000 == 0 {
            m.end_cycle(60_000 + i);
            out.clear();
            m.begin_cycle(60_000 + i, &mut out);
        }
    }
    assert!(m.malformed_frames() + m.unexpected_frames() > unexpected + malformed);
}

#[test]
fn boot_timeout_names_the_missing_node() {
    let mut m = Master::new(MasterConfig::default()).unwrap();
    let mut out = Outbox::default();
    m.begin_cycle(0, &mut out);
    // Boot-ups of drive 1 and the sensor, not of drive 2.
    for id in [0x701u16, 0x710] {
        m.on_frame(
            &CanFrame::new(id, &[0]).unwrap(),
            10,
            Arrival::InCycle,
            &mut out,
        );
    }
    m.end_cycle(10);
    out.clear();
    m.begin_cycle(4_000_000, &mut out);
    assert_eq!(m.phase(), Phase::Stopped);
    assert_eq!(
        m.stop_reason(),
        Some(StopReason::BootTimeout { missing_node: 2 })
    );
}

/// A hand-driven rig: answers SDO from an object table, NMT, SYNC (TPDOs with a CiA 402
/// state per drive) and RPDOs (controlwords), one cycle per call, 1 ms apart.
struct Bench {
    m: Master,
    out: Outbox,
    now_us: u64,
    od: std::collections::HashMap<(u8, u16, u8), u32>,
    /// Objects whose download is refused with this abort code (0x06020000 as the drives
    /// did before they had the supervision objects).
    refuse: Option<(u16, u8, u32)>,
    /// More refused downloads (index, sub, abort code).
    refuse_also: Vec<(u16, u8, u32)>,
    /// A write of this object stores something else (a drive that clamps).
    clamp: Option<(u16, u8, u32)>,
    sw: [u16; 2],
    pos: [i32; 2],
    velocity: [i32; 2],
    silent: bool,
    tpdo_late: bool,
    /// NMT start seen: the nodes answer SYNC with TPDOs (not before: pre-operational).
    operational: bool,
    /// Every TPDO and SDO response twice (a second plant with the same node ids).
    twin: bool,
    /// Heartbeat period of the nodes (us of the bench's time); 0 = none.
    hb_every_us: u64,
    /// The master's wall clock runs at bench time / this (0: not set).
    wall_div: u64,
    /// A lockstep plant: bring-up cycles take this much of the master's (wall) time, no
    /// SYNC goes out before NMT start, and the nodes' heartbeat timer counts SYNCs only
    /// (0: off, the bench's one clock).
    lockstep_bringup_us: u64,
    /// SYNCs answered (the lockstep plant's clock, in periods of 1 ms).
    syncs: u64,
    pending: Vec<CanFrame>,
    sent: Vec<CanFrame>,
    /// SDO requests go unanswered.
    mute_sdo: bool,
    /// The drives stay SWITCHED ON when told to enable operation.
    hold_switched_on: bool,
    /// No TPDO answers this SYNC (heartbeats and SDO go on).
    drop_tpdos: bool,
}

impl Bench {
    fn new(cfg: MasterConfig) -> Self {
        let mut od = std::collections::HashMap::new();
        for node in [1u8, 2, 0x10] {
            let dt = if node == 0x10 {
                rig_profile::DEVICE_TYPE_FORCE_SENSOR
            } else {
                rig_profile::DEVICE_TYPE_SERVO_DRIVE
            };
            od.insert((node, 0x1000, 0), dt);
            od.insert((node, 0x6075, 0), rig_profile::RATED_CURRENT_MA);
            od.insert((node, 0x6076, 0), rig_profile::RATED_TORQUE_MNM);
            od.insert((node, 0x608F, 1), 10_000);
            od.insert((node, 0x608F, 2), 1);
            od.insert((node, 0x6061, 0), 10);
            od.insert((node, 0x6502, 0), 0x380);
        }
        // The sensor's TPDO1 as plant-emulator maps it (read back by the master).
        od.insert((0x10, 0x1800, 1), 0x4000_0190);
        od.insert((0x10, 0x1A00, 0), 2);
        od.insert((0x10, 0x1A00, 1), 0x2100_0120);
        od.insert((0x10, 0x1A00, 2), 0x2100_0220);
        Self {
            m: Master::new(cfg).unwrap(),
            out: Outbox::default(),
            now_us: 0,
            od,
            refuse: None,
            refuse_also: Vec::new(),
            clamp: None,
            sw: [0x40; 2],
            pos: [0; 2],
            velocity: [0; 2],
            silent: false,
            tpdo_late: false,
            operational: false,
            twin: false,
            hb_every_us: 100_000,
            wall_div: 0,
            lockstep_bringup_us: 0,
            syncs: 0,
            pending: Vec::new(),
            sent: Vec::new(),
            mute_sdo: false,
            hold_switched_on: false,
            drop_tpdos: false,
        }
    }

    fn answer(&mut self, f: &CanFrame) {
        let before = self.pending.len();
        self.answer_once(f);
        if self.twin {
            let copies: Vec<CanFrame> = self.pending[before..].to_vec();
            self.pending.extend(copies);
        }
    }

    fn answer_once(&mut self, f: &CanFrame) {
        let id = f.id() as u16;
        let d = f.data();
        if id == 0x000 && d.first() == Some(&0x01) {
            self.operational = true;
        } else if id == 0x000 && d.first() == Some(&0x82) {
            self.operational = false;
            for node in [1u16, 2, 0x10] {
                self.pending
                    .push(CanFrame::new(0x700 + node, &[0]).unwrap());
            }
        } else if id == 0x080 {
            self.syncs += 1;
            if self.silent || self.drop_tpdos || !self.operational {
                return;
            }
            for i in 0..2 {
                self.pos[i] += self.velocity[i];
                let tp = DriveTpdo1 {
                    statusword: self.sw[i],
                    position: self.pos[i],
                    current: 0,
                };
                self.pending
                    .push(CanFrame::new(0x181 + i as u16, &tp.encode()).unwrap());
            }
            let s = rig_profile::SensorTpdo1 { force_mn: [0, 0] };
            self.pending
                .push(CanFrame::new(0x190, &s.encode()).unwrap());
        } else if (0x201..=0x202).contains(&id) {
            let i = usize::from(id - 0x201);
            // The controlword leads every RPDO1 mapping the master writes.
            let cw = u16::from_le_bytes([d[0], d[1]]);
            let enabled = self.sw[i] & 0x6F == 0x27;
            self.sw[i] = match cw & 0x8F {
                0x06 => 0x21,
                0x07 => 0x23,
                0x0F if self.hold_switched_on => 0x23,
                0x0F => 0x27,
                0x02 | 0x82 if enabled || self.sw[i] & 0x6F == 0x07 => 0x07,
                _ => 0x40,
            };
            if self.sw[i] != 0x27 && self.sw[i] != 0x07 {
                self.velocity[i] = 0;
            }
        } else if (0x601..=0x67F).contains(&id) && !self.mute_sdo {
            let node = (id - 0x600) as u8;
            let index = u16::from_le_bytes([d[1], d[2]]);
            let sub = d[3];
            let mut r = [0u8; 8];
            r[1..4].copy_from_slice(&d[1..4]);
            if d[0] == 0x40 {
                match self.od.get(&(node, index, sub)) {
                    Some(v) => {
                        r[0] = 0x43;
                        r[4..8].copy_from_slice(&v.to_le_bytes());
                    }
                    None => {
                        r[0] = 0x80;
                        r[4..8].copy_from_slice(&0x0602_0000u32.to_le_bytes());
                    }
                }
            } else if d[0] & 0xE0 == 0x20 {
                let n = 4 - usize::from((d[0] >> 2) & 3);
                let mut v = [0u8; 4];
                v[..n].copy_from_slice(&d[4..4 + n]);
                let refused = self
                    .refuse
                    .iter()
                    .chain(self.refuse_also.iter())
                    .find(|(i, s, _)| (*i, *s) == (index, sub))
                    .copied();
                match refused {
                    Some((_, _, code)) => {
                        r[0] = 0x80;
                        r[4..8].copy_from_slice(&code.to_le_bytes());
                    }
                    _ => {
                        let mut value = u32::from_le_bytes(v);
                        if let Some((i, s, c)) = self.clamp {
                            if i == index && s == sub {
                                value = value.min(c);
                            }
                        }
                        self.od.insert((node, index, sub), value);
                        if index == 0x6060 {
                            self.od.insert((node, 0x6061, 0), value);
                        }
                        r[0] = 0x60;
                    }
                }
            }
            self.pending
                .push(CanFrame::new(0x580 + u16::from(node), &r).unwrap());
        }
    }

    fn cycle(&mut self) {
        let bringup = matches!(self.m.phase(), Phase::WaitBoot | Phase::Configure);
        let lockstep_plant = self.lockstep_bringup_us > 0;
        self.now_us += if lockstep_plant && bringup {
            self.lockstep_bringup_us
        } else {
            1000
        };
        let now = self.now_us;
        if let Some(wall) = now.checked_div(self.wall_div) {
            self.m.set_wall_clock_us(wall);
        }
        if lockstep_plant {
            self.m.set_sync_enabled(!bringup);
        }
        let hb_clock = if lockstep_plant {
            self.syncs * 1000
        } else {
            now
        };
        let hb_due = hb_clock > 0 && !(lockstep_plant && bringup);
        if !self.silent
            && self.hb_every_us > 0
            && hb_due
            && hb_clock.is_multiple_of(self.hb_every_us)
        {
            let state = if self.operational { 0x05 } else { 0x7F };
            for node in [1u16, 2, 0x10] {
                self.pending
                    .push(CanFrame::new(0x700 + node, &[state]).unwrap());
            }
        }
        if self.tpdo_late {
            // Last cycle's answers arrive only now, before this cycle's SYNC.
            let late: Vec<CanFrame> = std::mem::take(&mut self.pending);
            for f in &late {
                self.out.clear();
                self.m.on_frame(f, now, Arrival::Late, &mut self.out);
            }
        }
        self.out.clear();
        self.m.begin_cycle(now, &mut self.out);
        let mut frames: Vec<CanFrame> = self.out.iter().copied().collect();
        loop {
            for f in &frames {
                self.sent.push(*f);
                self.answer(f);
            }
            if self.tpdo_late {
                break;
            }
            let rx: Vec<CanFrame> = std::mem::take(&mut self.pending);
            if rx.is_empty() {
                break;
            }
            frames.clear();
            for f in &rx {
                self.out.clear();
                self.m.on_frame(f, now, Arrival::InCycle, &mut self.out);
                frames.extend(self.out.iter().copied());
            }
        }
        self.m.end_cycle(now);
    }

    fn run_until(&mut self, phase: Phase, max: usize) {
        for _ in 0..max {
            if self.m.phase() == phase {
                return;
            }
            self.cycle();
        }
        panic!(
            "phase {:?} not reached: {:?} / {:?}",
            phase,
            self.m.phase(),
            self.m.stop_reason()
        );
    }
}

#[test]
fn bring_up_writes_and_verifies_supervision_and_limits() {
    let mut b = Bench::new(MasterConfig::default());
    b.run_until(Phase::Run, 200);
    let master = u32::from(rig_profile::NODE_MASTER);
    for node in [1u8, 2] {
        assert_eq!(b.od[&(node, 0x1016, 1)], (master << 16) | 60);
        assert_eq!(b.od[&(node, 0x6007, 0)], 3);
        assert_eq!(b.od[&(node, 0x1006, 0)], 1000);
        assert_eq!(b.od[&(node, 0x1400, 5)], 12);
        assert_eq!(b.od[&(node, 0x2120, 0)], 12_000);
        assert_eq!(b.od[&(node, 0x6072, 0)], 19_200);
        assert_eq!(b.od[&(node, 0x6073, 0)], 6_000);
    }
    // The sensor gets no drive objects.
    assert!(!b.od.contains_key(&(0x10, 0x1016, 1)));
    assert!(b.m.reached_run());
    assert_eq!(rpdo_deadline_ms(250, 2), 1);
    assert_eq!(rpdo_deadline_ms(1500, 10), 15);
}

#[test]
fn master_heartbeat_goes_out_every_20_ms_from_the_first_cycle() {
    let mut b = Bench::new(MasterConfig::default());
    for _ in 0..100 {
        b.cycle();
    }
    let hb: Vec<_> = b
        .sent
        .iter()
        .filter(|f| f.id() == 0x700 + u32::from(rig_profile::NODE_MASTER))
        .collect();
    // Cycles 1..100 ms: due at 21, 41, 61, 81 ms (the first poll schedules).
    assert_eq!(hb.len(), 4, "{hb:?}");
    assert_eq!(hb[0].data(), &[0x05]);
}

/// A drive without one of the supervision objects (vendor files: no 0x1006 in the maxon
/// EPOS4 file, no 0x6007 in the ZeroErr one) gets the documented fallback and a warning that
/// says what it means; one that accepts none of the three master supervisions is refused.
#[test]
fn a_missing_supervision_object_is_a_warning_and_all_missing_refuse() {
    for (index, sub, says) in [
        (0x1016, 1, "does not supervise the master's heartbeat"),
        (0x1006, 0, "does not supervise SYNC"),
        (
            0x6007,
            0,
            "reaction to a lost master (abort connection) is unknown",
        ),
        (0x6072, 0, "the drive's own limit applies"),
    ] {
        let mut b = Bench::new(MasterConfig::default());
        b.refuse = Some((index, sub, 0x0602_0000));
        b.run_until(Phase::Run, 300);
        assert!(b.m.reached_run(), "{index:04X}: {:?}", b.m.stop_reason());
        let w = b.m.warnings().join("\n");
        let want = format!("node 1: optional object 0x{index:04X}:{sub:02X} not written");
        assert!(w.contains(&want) && w.contains(says), "{w}");
    }
    let mut b = Bench::new(MasterConfig::default());
    b.refuse_also = vec![
        (0x1016, 1, 0x0602_0000),
        (0x1006, 0, 0x0602_0000),
        (0x1400, 5, 0x0609_0011),
    ];
    b.run_until(Phase::Stopped, 300);
    let r = b.m.stop_reason().unwrap();
    assert_eq!(r, StopReason::NoMasterSupervision { node: 1 });
    assert!(
        r.to_string().contains("would not notice a lost master"),
        "{r}"
    );
    assert!(!b.m.reached_run());
    // Never enabled: no RPDO ever asked for operation.
    assert!(!b.sent.iter().any(|f| (0x201..=0x202).contains(&f.id())));
}

/// Optional PDO entries a drive does not have are left out (warned), the rest of the
/// configuration follows the shorter mapping; an object the run needs is refused by name.
#[test]
fn optional_entries_are_left_out_and_needed_objects_refused_by_name() {
    // No 0x6078: TPDO1 = statusword, position (6 bytes), read back so (the bench's TPDOs
    // keep 8 bytes: only the bring-up is looked at).
    let mut b = Bench::new(MasterConfig::default());
    b.refuse = Some((0x1A00, 3, 0x0602_0000));
    b.run_until(Phase::Enable, 300);
    assert_eq!(b.m.stop_reason(), None);
    assert_eq!(b.od.get(&(1, 0x1A00, 0)), Some(&2));
    let w = b.m.warnings().join("\n");
    assert!(
        w.contains("0x6078 (current actual value) not mappable"),
        "{w}"
    );
    // CSP with feed-forwards on a drive without 0x60B2 and 0x60B1 not mappable.
    let csp = MasterConfig {
        mode: ModeOfOperation::CyclicSyncPosition,
        velocity_offset: true,
        torque_offset: true,
        ..MasterConfig::default()
    };
    let mut b = Bench::new(csp.clone());
    b.od.insert((1, 0x6061, 0), 8);
    b.od.insert((2, 0x6061, 0), 8);
    b.refuse_also = vec![(0x1600, 3, 0x0602_0000), (0x1601, 1, 0x0604_0041)];
    b.run_until(Phase::Run, 300);
    assert!(b.m.reached_run(), "{:?}", b.m.stop_reason());
    assert_eq!(b.od.get(&(1, 0x1600, 0)), Some(&2));
    // RPDO2 left invalid with nothing mapped.
    assert_eq!(b.od.get(&(1, 0x1601, 0)), Some(&0));
    assert!(b
        .od
        .get(&(1, 0x1401, 1))
        .is_some_and(|v| v & 0x8000_0000 != 0));
    let w = b.m.warnings().join("\n");
    assert!(w.contains("0x60B2 (torque offset) not mappable"), "{w}");
    assert!(
        w.contains("0x60B1 (velocity offset) not mappable (abort 0x06040041"),
        "{w}"
    );
    // No 0x607A: refused naming it.
    let mut b = Bench::new(csp);
    b.refuse = Some((0x1600, 2, 0x0602_0000));
    b.run_until(Phase::Stopped, 300);
    let r = b.m.stop_reason().unwrap();
    assert!(
        matches!(
            r,
            StopReason::MissingObject {
                node: 1,
                index: 0x607A,
                sub: 0,
                mapping: 0x1600,
                map_sub: 2,
                ..
            }
        ),
        "{r:?}"
    );
    assert!(
        r.to_string()
            .contains("0x607A:00 (target position, CSP) does not exist"),
        "{r}"
    );
    assert!(!b.m.reached_run());
}

/// `--dcf`: the values are written in the plan's order before target-rt's own
/// configuration and read back; a value the drive stores differently, or refuses, stops the
/// bring-up naming object, value written and value read / abort code.
#[test]
fn a_dcf_is_written_read_back_and_refused_on_a_difference() {
    let w = |index: u16, sub: u8, value: u32, len: u8| super::dcf::DcfWrite {
        index,
        sub,
        value,
        len,
        verify: true,
    };
    let cfg = MasterConfig {
        dcf: vec![super::dcf::NodeDcf {
            node: 2,
            writes: vec![w(0x6081, 0, 1000, 4), w(0x607C, 0, 0xFFFB, 2)],
            identity: [None; 4],
        }],
        ..MasterConfig::default()
    };
    let mut b = Bench::new(cfg.clone());
    b.run_until(Phase::Run, 300);
    assert!(b.m.reached_run(), "{:?}", b.m.stop_reason());
    assert_eq!(b.od.get(&(2, 0x6081, 0)), Some(&1000));
    assert_eq!(b.od.get(&(2, 0x607C, 0)), Some(&0xFFFB));
    // Not node 1's.
    assert_eq!(b.od.get(&(1, 0x6081, 0)), None);
    // Written before target-rt's heartbeat (0x1017), and read back.
    let downloads: Vec<(u16, u8)> = b
        .sent
        .iter()
        .filter(|f| f.id() == 0x602 && f.data()[0] & 0xE0 == 0x20)
        .map(|f| (u16::from_le_bytes([f.data()[1], f.data()[2]]), f.data()[3]))
        .collect();
    let at = |o: (u16, u8)| downloads.iter().position(|d| *d == o).unwrap();
    assert!(at((0x6081, 0)) < at((0x607C, 0)) && at((0x607C, 0)) < at((0x1017, 0)));
    let uploads = b
        .sent
        .iter()
        .filter(|f| f.id() == 0x602 && f.data()[0] == 0x40 && f.data()[1..3] == [0x81, 0x60])
        .count();
    assert_eq!(uploads, 1);

    let mut b = Bench::new(cfg.clone());
    b.clamp = Some((0x6081, 0, 500));
    b.run_until(Phase::Stopped, 300);
    let r = b.m.stop_reason().unwrap();
    assert_eq!(
        r,
        StopReason::VerifyMismatch {
            node: 2,
            index: 0x6081,
            sub: 0,
            written: 1000,
            read: 500
        }
    );
    let mut b = Bench::new(cfg);
    b.refuse = Some((0x607C, 0, 0x0609_0030));
    b.run_until(Phase::Stopped, 300);
    let r = b.m.stop_reason().unwrap();
    assert_eq!(
        r,
        StopReason::DcfRefused {
            node: 2,
            index: 0x607C,
            sub: 0,
            value: 0xFFFB,
            abort_code: 0x0609_0030
        }
    );
    let msg = r.to_string();
    assert!(
        msg.contains("DCF value 0x607C:00 = 0xFFFB") && msg.contains("0x06090030"),
        "{msg}"
    );
    assert!(!b.m.reached_run());
}

#[test]
fn a_read_back_mismatch_refuses_the_enable() {
    let mut b = Bench::new(MasterConfig::default());
    b.clamp = Some((0x6072, 0, 10_000));
    b.run_until(Phase::Stopped, 200);
    let r = b.m.stop_reason().unwrap();
    assert_eq!(
        r,
        StopReason::VerifyMismatch {
            node: 1,
            index: 0x6072,
            sub: 0,
            written: 19_200,
            read: 10_000
        }
    );
    assert!(r.to_string().contains("0x6072:00"), "{r}");
    assert!(!b.m.reached_run());
}

#[test]
fn limits_are_re_read_while_running_and_a_change_stops() {
    let mut b = Bench::new(MasterConfig::default());
    b.run_until(Phase::Run, 200);
    for _ in 0..450 {
        b.cycle();
    }
    assert_eq!(b.m.phase(), Phase::Run, "{:?}", b.m.stop_reason());
    // One SDO per 100 ms.
    assert!(
        (4..=5).contains(&b.m.limit_checks()),
        "{}",
        b.m.limit_checks()
    );
    b.od.insert((2, 0x6073, 0), 1_000);
    b.run_until(Phase::Stopped, 500);
    assert_eq!(
        b.m.stop_reason(),
        Some(StopReason::LimitChanged {
            node: 2,
            index: 0x6073,
            expected: 6_000,
            read: 1_000
        })
    );
}

/// Runs cycles until the master stops; returns the reason and the controlwords of the RPDOs
/// sent in the cycle that stopped it.
fn stop_cycle_controlwords(b: &mut Bench, max: usize) -> (StopReason, Vec<u16>) {
    for _ in 0..max {
        let from = b.sent.len();
        b.cycle();
        if let Some(r) = b.m.stop_reason() {
            let cws = b.sent[from..]
                .iter()
                .filter(|f| (0x201..=0x202).contains(&f.id()))
                .map(|f| DriveRpdo1::decode(f.data()).unwrap().controlword)
                .collect();
            return (r, cws);
        }
    }
    panic!("no stop in {max} cycles ({:?})", b.m.phase());
}

fn enables_operation(cw: u16) -> bool {
    cw & 0x8F == 0x0F
}

#[test]
fn an_sdo_timeout_in_the_run_phase_stops_in_the_rpdos_of_that_cycle() {
    // The limit re-read (every 100 ms) goes unanswered: its timeout, found at the start of a
    // cycle, quick-stops the drives in that cycle's RPDOs, not one cycle later.
    let mut b = Bench::new(MasterConfig::default());
    b.run_until(Phase::Run, 200);
    b.mute_sdo = true;
    let (reason, cws) = stop_cycle_controlwords(&mut b, 2000);
    assert!(
        matches!(
            reason,
            StopReason::SdoFailed {
                abort_code: 0x0504_0000,
                ..
            }
        ),
        "{reason:?}"
    );
    assert_eq!(cws.len(), 2, "both drives get the RPDO of the stop cycle");
    assert!(!cws.iter().any(|&cw| enables_operation(cw)), "{cws:04X?}");
}

#[test]
fn an_enable_timeout_never_sends_enable_operation_in_its_cycle() {
    // Drives that stay SWITCHED ON: the enable phase times out; that cycle's RPDOs carry the
    // stop, not the enable operation of the sequence.
    let mut b = Bench::new(MasterConfig::default());
    b.hold_switched_on = true;
    let (reason, cws) = stop_cycle_controlwords(&mut b, 5000);
    assert!(
        matches!(
            reason,
            StopReason::EnableTimeout {
                statusword: Some(_),
                ..
            }
        ),
        "{reason:?}"
    );
    // The message names the state reached and the statusword.
    let msg = reason.to_string();
    assert!(
        msg.contains("it stayed in SWITCHED ON (statusword 0x"),
        "{msg}"
    );
    assert!(msg.contains("no EMCY"), "{msg}");
    assert_eq!(cws.len(), 2);
    assert!(!cws.iter().any(|&cw| enables_operation(cw)), "{cws:04X?}");
}

#[test]
fn stop_quick_stops_waits_for_rest_then_disables() {
    let mut b = Bench::new(MasterConfig::default());
    b.run_until(Phase::Run, 200);
    b.velocity = [5, -5];
    for _ in 0..10 {
        b.cycle();
    }
    b.m.stop(StopReason::Signal { signal: 15 }, b.now_us);
    b.cycle();
    // The next RPDO carries quick stop and zero torque.
    b.sent.clear();
    b.cycle();
    let rpdo = b.sent.iter().find(|f| f.id() == 0x201).unwrap();
    let cmd = DriveRpdo1::decode(rpdo.data()).unwrap();
    assert_eq!(cmd.controlword, 0x0002);
    assert_eq!(cmd.target_torque, 0);
    assert_eq!(b.sw[0] & 0x6F, 0x07, "quick stop active");
    assert!(!b.m.stop_settled());
    // The drive keeps moving for a while: no disable yet.
    for _ in 0..20 {
        b.cycle();
    }
    assert_eq!(b.sw[0] & 0x6F, 0x07);
    assert!(!b.m.stop_settled());
    // At rest: after REST_CYCLES still cycles the master disables voltage.
    b.velocity = [0, 0];
    let mut n = 0;
    while !b.m.stop_settled() {
        b.cycle();
        n += 1;
        assert!(n < 20);
    }
    assert_eq!(b.sw, [0x40, 0x40]);
    let (cycles, timed_out) = b.m.quick_stop_outcome();
    assert!(!timed_out);
    assert!(cycles.unwrap() > 20, "{cycles:?}");
    assert_eq!(b.m.stop_reason(), Some(StopReason::Signal { signal: 15 }));
}

#[test]
fn quick_stop_wait_is_bounded_and_disable_now_skips_it() {
    let mut b = Bench::new(MasterConfig::default());
    b.run_until(Phase::Run, 200);
    b.velocity = [5, 5];
    b.m.stop(StopReason::Requested, b.now_us);
    let mut n = 0;
    while !b.m.stop_settled() {
        b.cycle();
        n += 1;
        assert!(n < 600);
    }
    let (cycles, timed_out) = b.m.quick_stop_outcome();
    assert!(timed_out);
    assert!((499..=502).contains(&cycles.unwrap()), "{cycles:?}");

    let mut b = Bench::new(MasterConfig::default());
    b.run_until(Phase::Run, 200);
    b.velocity = [5, 5];
    b.m.stop(StopReason::Signal { signal: 2 }, b.now_us);
    b.cycle();
    b.m.disable_now(StopReason::Signal { signal: 2 }, b.now_us);
    b.cycle();
    b.cycle();
    assert_eq!(b.sw, [0x40, 0x40]);
    assert!(b.m.stop_settled());
    assert!(b.m.quick_stop_outcome().1);
}

#[test]
fn feedback_before_sync_is_late_not_fresh() {
    let mut b = Bench::new(MasterConfig::default());
    b.run_until(Phase::Run, 200);
    b.tpdo_late = true;
    for _ in 0..3 {
        b.cycle();
    }
    assert!(b.m.late_feedback() >= 4, "{}", b.m.late_feedback());
    assert!(b.m.missed_feedback() >= 6);
    let fb = b.m.axis_feedback(0).unwrap();
    assert!(!fb.fresh);
    assert_eq!(fb.age_cycles, 3);
}

#[test]
fn every_lost_node_is_reported() {
    let mut b = Bench::new(MasterConfig::default());
    b.run_until(Phase::Run, 200);
    for _ in 0..5 {
        b.cycle();
    }
    b.silent = true;
    b.run_until(Phase::Stopped, 50);
    assert_eq!(
        b.m.stop_reason(),
        Some(StopReason::FeedbackLost { node: 1 })
    );
    b.cycle();
    let lost: Vec<u8> = b.m.lost_nodes().iter().map(|l| l.node).collect();
    assert_eq!(lost, [1, 2, 0x10]);
    // Lost drives do not hold up the stop.
    assert!(b.m.stop_settled());
    let st = b.m.drive_status();
    assert!(st[0].age_cycles.unwrap() >= 10, "{:?}", st[0]);
}

#[test]
fn emcy_history_is_reported_by_name() {
    let mut b = Bench::new(MasterConfig::default());
    b.run_until(Phase::Run, 200);
    let emcy = CanFrame::new(0x081, &[0x50, 0x82, 0x10, 0, 0, 0, 0, 0]).unwrap();
    b.out.clear();
    b.m.on_frame(&emcy, b.now_us, Arrival::InCycle, &mut b.out);
    assert_eq!(
        b.m.stop_reason(),
        Some(StopReason::DriveFault {
            node: 1,
            emcy_code: 0x8250
        })
    );
    let st = b.m.drive_status();
    assert_eq!(st[0].last_emcy_name, Some("RPDO timeout"));
    assert_eq!(st[0].emcy.len(), 1);
}

#[test]
fn warning_emcys_are_logged_fault_classes_stop() {
    let mut b = Bench::new(MasterConfig::default());
    b.run_until(Phase::Run, 200);
    // 0x3220 DC link under-voltage (class 3) and an error reset: the run goes on.
    inject(&mut b, 0x081, &[0x20, 0x32, 0x05, 0, 0, 0, 0, 0]);
    inject(&mut b, 0x081, &[0x00, 0x00, 0x00, 0, 0, 0, 0, 0]);
    for _ in 0..20 {
        b.cycle();
    }
    assert_eq!(b.m.phase(), Phase::Run, "{:?}", b.m.stop_reason());
    let w = b.m.warnings().join("\n");
    assert!(w.contains("node 1: EMCY 0x3220"), "{w}");
    assert!(w.contains("class 0x3 is a warning"), "{w}");
    assert!(w.contains("node 1: EMCY 0x0000 (error reset)"), "{w}");
    // 0x2310 over-current (class 2): a fault.
    inject(&mut b, 0x082, &[0x10, 0x23, 0x03, 0, 0, 0, 0, 0]);
    assert_eq!(
        b.m.stop_reason(),
        Some(StopReason::DriveFault {
            node: 2,
            emcy_code: 0x2310
        })
    );
    assert!(emcy_is_fault(0x8612, DEFAULT_EMCY_FAULT_CLASSES));
    assert!(!emcy_is_fault(0x4210, DEFAULT_EMCY_FAULT_CLASSES));
    assert!(!emcy_is_fault(0x0000, DEFAULT_EMCY_FAULT_CLASSES));
}

#[test]
fn malformed_feedback_is_named_at_once() {
    let mut b = Bench::new(MasterConfig::default());
    b.run_until(Phase::Enable, 200);
    // A 6-byte TPDO1 (vendor default: statusword + position) for an 8-byte mapping.
    inject(&mut b, 0x182, &[0x40, 0x02, 0, 0, 0, 0]);
    let r = b.m.stop_reason().unwrap();
    assert_eq!(
        r,
        StopReason::MalformedFeedback {
            node: 2,
            cob_id: 0x182,
            len: 6,
            expected: 8
        }
    );
    assert!(
        r.to_string().contains("0x182 has 6 bytes, its mapping 8"),
        "{r}"
    );
}

#[test]
fn silent_feedback_after_start_is_named() {
    let cfg = lockstep_config(1000);
    let mut b = Bench::new(cfg);
    b.run_until(Phase::Enable, 200);
    b.silent = true;
    b.run_until(Phase::Stopped, 10);
    assert!(
        matches!(
            b.m.stop_reason(),
            Some(StopReason::NoFeedback {
                node: 1,
                cob_id: 0x181,
                cycles: FIRST_FEEDBACK_LOCKSTEP_CYCLES
            })
        ),
        "{:?}",
        b.m.stop_reason()
    );
}

#[test]
fn the_pdo_mapping_is_written_the_cia301_way_and_read_back() {
    let mut b = Bench::new(MasterConfig::default());
    b.run_until(Phase::Run, 300);
    // Order of the writes to drive 1's TPDO1.
    let writes: Vec<(u16, u8, u32)> = b
        .sent
        .iter()
        .filter(|f| f.id() == 0x601 && f.data()[0] & 0xE0 == 0x20)
        .map(|f| {
            let d = f.data();
            (
                u16::from_le_bytes([d[1], d[2]]),
                d[3],
                u32::from_le_bytes([d[4], d[5], d[6], d[7]]),
            )
        })
        .filter(|w| w.0 == 0x1800 || w.0 == 0x1A00)
        .collect();
    let (one, one_map, ty) = (0x1800u16, 0x1A00u16, 2u8);
    assert_eq!(
        writes,
        vec![
            (one, 1, 0xC000_0181),
            (one_map, 0, 0),
            (one_map, 1, 0x6041_0010),
            (one_map, 2, 0x6064_0020),
            (one_map, 3, 0x6078_0010),
            (one_map, 0, 3),
            (one, ty, 1),
            (one, 1, 0x4000_0181),
        ]
    );
    // A drive that keeps another mapping is refused, naming the entry.
    let mut b = Bench::new(MasterConfig::default());
    b.clamp = Some((0x1A00, 3, 0x6077_0010));
    b.run_until(Phase::Stopped, 300);
    assert_eq!(
        b.m.stop_reason(),
        Some(StopReason::VerifyMismatch {
            node: 1,
            index: 0x1A00,
            sub: 3,
            written: 0x6078_0010,
            read: 0x6077_0010
        })
    );
    // Every failing node is reported: node 2 in the warnings.
    let w = b.m.warnings().join("\n");
    assert!(
        w.contains("also failed bring-up: node 2: object 0x1A00:03"),
        "{w}"
    );
}

#[test]
fn missing_scaling_objects_refuse_or_use_the_profile() {
    let mut b = Bench::new(MasterConfig::default());
    b.od.remove(&(1, 0x6076, 0));
    b.run_until(Phase::Stopped, 300);
    let r = b.m.stop_reason().unwrap();
    assert_eq!(
        r,
        StopReason::UnknownScaling {
            node: 1,
            index: 0x6076,
            sub: 0
        }
    );
    assert!(r.to_string().contains("drive.rated_torque_mnm"), "{r}");
    assert!(!b
        .sent
        .iter()
        .any(|f| f.id() == 0x000 && f.data()[0] == 0x01));
    let mut cfg = MasterConfig::default();
    cfg.drive_profile.rated_torque_mnm = Some(250);
    let mut b = Bench::new(cfg);
    b.od.remove(&(1, 0x6076, 0));
    // User units: 0x6064 in 0.1 degree of a 60:1 joint.
    b.od.insert((2, 0x6091, 1), 60);
    b.od.insert((2, 0x6091, 2), 1);
    b.od.insert((2, 0x6092, 1), 3600);
    b.od.insert((2, 0x6092, 2), 1);
    b.run_until(Phase::Run, 300);
    assert_eq!(b.m.units(0).rated_torque_mnm, 250);
    let per = b.m.units(1).motor_rad_per_unit;
    assert!((per - 2.0 * std::f64::consts::PI * 60.0 / 3600.0).abs() < 1e-12);
    assert!(b.m.warnings().iter().any(|w| w.contains("no 0x6076")));
}

#[test]
fn modes_are_checked_against_0x6502_and_0x6061() {
    let mut b = Bench::new(MasterConfig::default());
    b.od.insert((2, 0x6502, 0), 1 << 7); // CSP only
    b.run_until(Phase::Stopped, 300);
    assert_eq!(
        b.m.stop_reason(),
        Some(StopReason::ModeNotSupported {
            node: 2,
            mode: 10,
            supported: 0x80
        })
    );
    let mut b = Bench::new(MasterConfig::default());
    b.clamp = Some((0x6060, 0, 8)); // the drive stores (and displays) another mode
    b.run_until(Phase::Stopped, 300);
    let r = b.m.stop_reason().unwrap();
    assert_eq!(
        r,
        StopReason::ModeNotAccepted {
            node: 1,
            mode: 10,
            display: 8
        }
    );
    assert!(r
        .to_string()
        .contains("0x6061 shows 8 (cyclic synchronous position)"));
}

#[test]
fn csp_and_csv_map_their_target_and_hold_without_a_command() {
    let p = DriveProfile::default();
    let csp = drive_rpdo1(&p, ModeOfOperation::CyclicSyncPosition);
    assert_eq!(csp.entries()[1], MapEntry::new(0x607A, 0, 32));
    let csv = drive_rpdo1(&p, ModeOfOperation::CyclicSyncVelocity);
    assert_eq!(csv.entries()[1], MapEntry::new(0x60FF, 0, 32));
    assert_eq!(drive_rpdo1(&p, ModeOfOperation::CyclicSyncTorque), p.rpdo1);
    let l = DriveRpdoLayout::from_map(&csp).unwrap();
    let (buf, len) = l.encode(&DriveCommandRaw {
        controlword: 0x0F,
        target_position: -2,
        mode: 8,
        ..Default::default()
    });
    assert_eq!(&buf[..len], &[0x0F, 0, 0xFE, 0xFF, 0xFF, 0xFF, 8]);
    let u = DriveUnits::default();
    assert_eq!(u.motor_rad_to_units(2.0 * std::f64::consts::PI), 10_000);
}

/// SDO downloads of the bring-up to `node`: (index, sub, value).
fn sdo_writes(b: &Bench, node: u16) -> Vec<(u16, u8, u32)> {
    b.sent
        .iter()
        .filter(|f| f.id() == 0x600 + u32::from(node) && f.data()[0] & 0xE0 == 0x20)
        .map(|f| {
            let d = f.data();
            (
                u16::from_le_bytes([d[1], d[2]]),
                d[3],
                u32::from_le_bytes([d[4], d[5], d[6], d[7]]),
            )
        })
        .collect()
}

/// The last frame sent with `id`.
fn last_sent(b: &Bench, id: u32) -> Option<Vec<u8>> {
    b.sent
        .iter()
        .rev()
        .find(|f| f.id() == id)
        .map(|f| f.data().to_vec())
}

/// CSP with both feed-forwards: 0x6060 = 8 by SDO, RPDO1 = controlword, 0x607A, 0x60B2
/// (the mode is not mapped: fixed for the run), RPDO2 at 0x300 + node = 0x60B1; the
/// commands land in them in the drive's units; without a command the drive's position is
/// held with no velocity offset, and nothing but zero offsets go out before the run.
#[test]
fn csp_with_feed_forwards_maps_and_sends_the_offsets() {
    let cfg = MasterConfig {
        mode: ModeOfOperation::CyclicSyncPosition,
        velocity_offset: true,
        torque_offset: true,
        ..MasterConfig::default()
    };
    let (r1, r2) = drive_rpdo_maps(&cfg);
    assert_eq!(
        r1.entries(),
        &[
            MapEntry::new(0x6040, 0, 16),
            MapEntry::new(0x607A, 0, 32),
            MapEntry::new(0x60B2, 0, 16)
        ]
    );
    assert_eq!(
        r2.map(|m| m.entries().to_vec()),
        Some(vec![MapEntry::new(0x60B1, 0, 32)])
    );
    let mut b = Bench::new(cfg);
    b.pos = [1234, -50];
    b.run_until(Phase::Enable, 300);
    let w = sdo_writes(&b, 1);
    assert!(w.contains(&(0x6060, 0, 8)), "{w:x?}");
    let rpdo1: Vec<u32> = w
        .iter()
        .filter(|x| x.0 == 0x1600 && x.1 > 0)
        .map(|x| x.2)
        .collect();
    assert_eq!(rpdo1, vec![0x6040_0010, 0x607A_0020, 0x60B2_0010]);
    let rpdo2: Vec<u32> = w
        .iter()
        .filter(|x| x.0 == 0x1601 && x.1 > 0)
        .map(|x| x.2)
        .collect();
    assert_eq!(rpdo2, vec![0x60B1_0020]);
    assert!(
        w.contains(&(0x1401, 1, 0x301)),
        "RPDO2 enabled at 0x301: {w:x?}"
    );
    // Enabling (after the first feedback): nothing commanded, the drive's position held,
    // zero offsets.
    b.cycle();
    b.cycle();
    assert_eq!(b.m.phase(), Phase::Enable);
    let d = last_sent(&b, 0x201).unwrap();
    assert_eq!(d.len(), 8);
    assert_eq!(i32::from_le_bytes([d[2], d[3], d[4], d[5]]), 1234);
    assert_eq!(i16::from_le_bytes([d[6], d[7]]), 0);
    assert_eq!(last_sent(&b, 0x301), Some(vec![0, 0, 0, 0]));
    b.run_until(Phase::Run, 300);
    // 0.5 rev of the motor = 5 000 units; 1 rev/s = 10 000 units/s; 0.1 of the rated torque.
    let rated_nm = f64::from(rig_profile::RATED_TORQUE_MNM) * 1e-3;
    b.m.set_command(0, std::f64::consts::PI, 0.0);
    let t =
        b.m.set_offsets(0, 2.0 * std::f64::consts::PI, -0.1 * rated_nm);
    assert!((t + 0.1 * rated_nm).abs() < 1e-9, "{t}");
    b.cycle();
    let d = last_sent(&b, 0x201).unwrap();
    assert_eq!(i32::from_le_bytes([d[2], d[3], d[4], d[5]]), 5_000);
    assert_eq!(i16::from_le_bytes([d[6], d[7]]), -100);
    let d = last_sent(&b, 0x301).unwrap();
    assert_eq!(i32::from_le_bytes([d[0], d[1], d[2], d[3]]), 10_000);
    // RPDO2 goes out before RPDO1 (the controlword last).
    let k2 = b.sent.iter().rposition(|f| f.id() == 0x301).unwrap();
    let k1 = b.sent.iter().rposition(|f| f.id() == 0x201).unwrap();
    assert!(k2 < k1);
    // A cycle without a command: the drive's position, no velocity offset.
    b.cycle();
    let d = last_sent(&b, 0x201).unwrap();
    assert_eq!(i32::from_le_bytes([d[2], d[3], d[4], d[5]]), 1234);
    assert_eq!(last_sent(&b, 0x301), Some(vec![0, 0, 0, 0]));
}

/// CSV with a torque feed-forward: RPDO1 = controlword, 0x60FF, 0x60B2; no RPDO2. Without
/// feed-forwards CSP / CSV keep their mapping (controlword, target, mode) and CST is the
/// profile's.
#[test]
fn csv_maps_the_torque_offset_and_the_defaults_stay() {
    let cfg = MasterConfig {
        mode: ModeOfOperation::CyclicSyncVelocity,
        torque_offset: true,
        velocity_offset: true,
        ..MasterConfig::default()
    };
    let (r1, r2) = drive_rpdo_maps(&cfg);
    assert_eq!(
        r1.entries(),
        &[
            MapEntry::new(0x6040, 0, 16),
            MapEntry::new(0x60FF, 0, 32),
            MapEntry::new(0x60B2, 0, 16)
        ]
    );
    assert!(r2.is_none(), "CSV adds 0x60B1 to 0x60FF itself: no RPDO2");
    let mut b = Bench::new(cfg);
    b.run_until(Phase::Run, 300);
    assert!(sdo_writes(&b, 2).contains(&(0x6060, 0, 9)));
    b.m.set_command(1, 0.0, -std::f64::consts::PI);
    b.m.set_offsets(1, 0.0, 0.0);
    b.cycle();
    let d = last_sent(&b, 0x202).unwrap();
    assert_eq!(i32::from_le_bytes([d[2], d[3], d[4], d[5]]), -5_000);
    assert!(last_sent(&b, 0x302).is_none());
    // No feed-forwards: the mappings of before.
    for mode in [
        ModeOfOperation::CyclicSyncPosition,
        ModeOfOperation::CyclicSyncVelocity,
    ] {
        let cfg = MasterConfig {
            mode,
            ..MasterConfig::default()
        };
        assert_eq!(
            drive_rpdo_maps(&cfg),
            (drive_rpdo1(&cfg.drive_profile, mode), None)
        );
    }
    let cst = MasterConfig {
        torque_offset: true,
        ..MasterConfig::default()
    };
    assert_eq!(drive_rpdo_maps(&cst), (cst.drive_profile.rpdo1, None));
}

/// A profile's own RPDO1 that lacks the declared torque offset is refused at bring-up.
#[test]
fn a_profile_rpdo_without_the_declared_offset_is_refused() {
    let mut cfg = MasterConfig {
        mode: ModeOfOperation::CyclicSyncVelocity,
        torque_offset: true,
        ..MasterConfig::default()
    };
    cfg.drive_profile.rpdo1 =
        pdo::PdoMap::new(&[MapEntry::new(0x6040, 0, 16), MapEntry::new(0x60FF, 0, 32)]).unwrap();
    let mut b = Bench::new(cfg);
    b.run_until(Phase::Stopped, 300);
    assert!(
        matches!(b.m.stop_reason(), Some(StopReason::BadMapping { what, .. }) if what.contains("0x60B2")),
        "{:?}",
        b.m.stop_reason()
    );
}

/// The drives' mode follows the controller's command kind; a torque controller keeps
/// `--drive-mode`; a conflicting `--drive-mode` is refused.
#[test]
fn the_mode_follows_the_command_kind() {
    use crate::controller::CommandKind;
    let mut c = MasterConfig::default();
    crate::apply_command_kind(&mut c, CommandKind::Torque).unwrap();
    assert_eq!(
        (c.mode, c.velocity_offset, c.torque_offset),
        (ModeOfOperation::CyclicSyncTorque, false, false)
    );
    crate::apply_command_kind(
        &mut c,
        CommandKind::Position {
            velocity_ff: true,
            torque_ff: false,
        },
    )
    .unwrap();
    assert_eq!(
        (c.mode, c.velocity_offset, c.torque_offset),
        (ModeOfOperation::CyclicSyncPosition, true, false)
    );
    let mut c = MasterConfig::default();
    crate::apply_command_kind(&mut c, CommandKind::Velocity { torque_ff: true }).unwrap();
    assert_eq!(
        (c.mode, c.torque_offset),
        (ModeOfOperation::CyclicSyncVelocity, true)
    );
    let mut c = MasterConfig {
        mode: ModeOfOperation::CyclicSyncPosition,
        ..MasterConfig::default()
    };
    assert!(crate::apply_command_kind(&mut c, CommandKind::Velocity { torque_ff: true }).is_err());
    crate::apply_command_kind(&mut c, CommandKind::Torque).unwrap();
    assert_eq!(c.mode, ModeOfOperation::CyclicSyncPosition);
}

/// Lockstep twice as fast as the wall clock: a drive's heartbeats every 100 ms of wall time
/// come every 200 cycles. On the cycle clock that is a time-base mismatch; with
/// `heartbeat_wall_clock` they are on time, and a real silence is still a lost node.
#[test]
fn wall_clock_heartbeat_supervision_in_lockstep() {
    let cfg = lockstep_config(1000);
    let mut b = Bench::new(cfg.clone());
    b.hb_every_us = 200_000;
    b.run_until(Phase::Run, 300);
    b.run_until(Phase::Stopped, 1500);
    assert!(matches!(
        b.m.stop_reason(),
        Some(StopReason::ConfigMismatch {
            what: ConfigItem::HeartbeatTimeBase,
            ..
        })
    ));
    let mut b = Bench::new(MasterConfig {
        heartbeat_wall_clock: true,
        ..cfg
    });
    b.hb_every_us = 200_000;
    b.wall_div = 2;
    b.run_until(Phase::Run, 300);
    for _ in 0..3000 {
        b.cycle();
    }
    assert_eq!(b.m.phase(), Phase::Run, "{:?}", b.m.stop_reason());
    b.hb_every_us = 0;
    b.run_until(Phase::Stopped, 1500);
    assert!(
        matches!(b.m.stop_reason(), Some(StopReason::HeartbeatLost { .. })),
        "{:?}",
        b.m.stop_reason()
    );
}

fn inject(b: &mut Bench, id: u16, data: &[u8]) {
    b.out.clear();
    b.m.on_frame(
        &CanFrame::new(id, data).unwrap(),
        b.now_us,
        Arrival::InCycle,
        &mut b.out,
    );
}

/// Every kind of foreign frame, injected while running, stops with a reason naming it.
#[test]
fn foreign_frames_stop_with_the_cob_id() {
    let rpdo = DriveRpdo1 {
        controlword: 0x0F,
        target_torque: 500,
        mode: 10,
    }
    .encode();
    let tp = DriveTpdo1 {
        statusword: 0x27,
        position: 0,
        current: 0,
    }
    .encode();
    let cases: [(u16, &[u8], StopReason, &str); 9] = [
        (
            0x201,
            &rpdo,
            StopReason::ForeignRpdo {
                node: 1,
                cob_id: 0x201,
            },
            "foreign RPDO 0x201 on the bus: another master is commanding node 1",
        ),
        (
            0x080,
            &[7],
            StopReason::ForeignSync { cob_id: 0x080 },
            "foreign SYNC 0x080",
        ),
        (
            0x000,
            &[0x81, 0],
            StopReason::ForeignNmt {
                command: 0x81,
                node: 0,
            },
            "foreign NMT command 0x81 (reset node) for node 0 (all nodes) on COB-ID 0x000",
        ),
        (
            0x602,
            &[0x40, 0x41, 0x60, 0, 0, 0, 0, 0],
            StopReason::ForeignSdo {
                node: 2,
                cob_id: 0x602,
            },
            "foreign SDO request 0x602",
        ),
        (
            0x582,
            &[0x4B, 0x41, 0x60, 0, 0x27, 0, 0, 0],
            StopReason::DuplicateSdoResponse {
                node: 2,
                cob_id: 0x582,
            },
            "SDO response 0x582 without an open request",
        ),
        (
            0x181,
            &tp,
            StopReason::DuplicateTpdo {
                node: 1,
                cob_id: 0x181,
            },
            "two TPDOs 0x181 for one SYNC",
        ),
        (
            0x77F,
            &[0x05],
            StopReason::ForeignMasterHeartbeat { cob_id: 0x77F },
            "heartbeat 0x77F",
        ),
        (
            0x701,
            &[0x00],
            StopReason::NodeReset {
                node: 1,
                phase: Phase::Run,
            },
            "boot-up (0x701) in phase Run",
        ),
        (
            0x702,
            &[0x7F],
            StopReason::NodeStateChanged {
                node: 2,
                state: 0x7F,
            },
            "heartbeat 0x702 reports PRE-OPERATIONAL",
        ),
    ];
    for (id, data, reason, text) in cases {
        let mut b = Bench::new(MasterConfig::default());
        b.run_until(Phase::Run, 200);
        // Past the first heartbeats (OPERATIONAL seen).
        for _ in 0..120 {
            b.cycle();
        }
        assert_eq!(b.m.phase(), Phase::Run, "{:?}", b.m.stop_reason());
        if id == 0x181 {
            // The one SYNC of slack (the plant may answer the SYNC sent just before NMT
            // start) takes the first.
            inject(&mut b, id, data);
            assert_eq!(b.m.stop_reason(), None);
        }
        inject(&mut b, id, data);
        assert_eq!(b.m.stop_reason(), Some(reason), "frame 0x{id:03X}");
        let msg = reason.to_string();
        assert!(msg.contains(text), "{msg}");
        // The stop is the controlled one: quick stop on the next RPDO.
        b.cycle();
        b.sent.clear();
        b.cycle();
        let cmd = b.sent.iter().find(|f| f.id() == 0x201).unwrap();
        assert_eq!(DriveRpdo1::decode(cmd.data()).unwrap().controlword, 0x0002);
    }
}

#[test]
fn warn_policy_counts_and_keeps_running() {
    let warn = IntruderAction::Warn;
    let cfg = MasterConfig {
        intruder_policy: IntruderPolicy {
            rpdo: warn,
            sync: warn,
            nmt: warn,
            sdo: warn,
            duplicate: warn,
        },
        ..MasterConfig::default()
    };
    let mut b = Bench::new(cfg);
    b.run_until(Phase::Run, 200);
    for _ in 0..3 {
        inject(&mut b, 0x080, &[1]);
        inject(&mut b, 0x202, &[0x0F, 0, 0, 0, 10]);
        inject(&mut b, 0x000, &[0x01, 2]);
        // Another client's SDO and the drive's answer to it: not a duplicate.
        inject(&mut b, 0x601, &[0x40, 0x41, 0x60, 0, 0, 0, 0, 0]);
        inject(&mut b, 0x581, &[0x4B, 0x41, 0x60, 0, 0x27, 0, 0, 0]);
        b.cycle();
    }
    for _ in 0..50 {
        b.cycle();
    }
    assert_eq!(b.m.phase(), Phase::Run, "{:?}", b.m.stop_reason());
    let i = *b.m.intruders();
    assert_eq!(i.foreign_sync.count, 3);
    assert_eq!(i.foreign_sync.first_cob_id, Some(0x080));
    assert_eq!(i.foreign_rpdo.first_cob_id, Some(0x202));
    assert_eq!(i.foreign_nmt.count, 3);
    assert_eq!(i.foreign_sdo.first_cob_id, Some(0x601));
    assert_eq!(i.duplicate_sdo_response.count, 0);
    let w = b.m.warnings().join("\n");
    assert!(
        w.contains("3 foreign SYNC frame(s) on the bus, the first 0x080"),
        "{w}"
    );
    assert!(w.contains("first 0x202"), "{w}");
}

#[test]
fn two_plants_on_one_bus_never_enable() {
    let mut b = Bench::new(MasterConfig::default());
    b.twin = true;
    b.run_until(Phase::Stopped, 200);
    let r = b.m.stop_reason().unwrap();
    assert!(
        matches!(r, StopReason::DuplicateSdoResponse { cob_id, .. } if cob_id == 0x581 || cob_id == 0x582 || cob_id == 0x590),
        "{r:?}"
    );
    assert!(b.m.intruders().duplicate_bootups >= 3);
    assert!(!b.m.reached_run());
    // With SDO duplicates let through, the TPDOs give it away after NMT start.
    let mut b = Bench::new(MasterConfig {
        intruder_policy: IntruderPolicy {
            duplicate: IntruderAction::Warn,
            ..IntruderPolicy::default()
        },
        ..MasterConfig::default()
    });
    b.twin = true;
    for _ in 0..100 {
        b.cycle();
    }
    assert!(b.m.intruders().duplicate_tpdo.count > 0);
    assert_eq!(b.m.intruders().duplicate_tpdo.first_cob_id, Some(0x181));
}

#[test]
fn boot_ups_before_the_reset_do_not_count() {
    let mut b = Bench::new(MasterConfig::default());
    for id in [0x701u16, 0x702, 0x710] {
        inject(&mut b, id, &[0]);
    }
    assert_eq!(b.m.phase(), Phase::WaitBoot);
    b.run_until(Phase::Run, 200);
    assert_eq!(b.m.intruders().duplicate_bootups, 0);
}

#[test]
fn plant_timing_is_checked_at_bring_up() {
    let lockstep = lockstep_config;
    // Mode: the plant is lockstep, the target realtime.
    let mut b = Bench::new(MasterConfig::default());
    for node in [1u8, 2] {
        b.od.insert((node, OBJ_PLANT_TIMING, 1), 1);
        b.od.insert((node, OBJ_PLANT_TIMING, 2), 1000);
    }
    b.run_until(Phase::Stopped, 200);
    let r = b.m.stop_reason().unwrap();
    assert_eq!(
        r,
        StopReason::ConfigMismatch {
            node: 1,
            what: ConfigItem::TimingMode,
            plant: 1,
            target: 0
        }
    );
    assert!(
        r.to_string()
            .contains("timing mode differs: plant-emulator runs lockstep, target-rt realtime"),
        "{r}"
    );
    // Refused before anything was written.
    assert!(!b.od.contains_key(&(1, 0x1016, 1)));
    // Lockstep period.
    let mut b = Bench::new(lockstep(1000));
    for node in [1u8, 2] {
        b.od.insert((node, OBJ_PLANT_TIMING, 1), 1);
        b.od.insert((node, OBJ_PLANT_TIMING, 2), 2000);
    }
    b.run_until(Phase::Stopped, 200);
    let r = b.m.stop_reason().unwrap();
    assert_eq!(
        r,
        StopReason::ConfigMismatch {
            node: 1,
            what: ConfigItem::LockstepPeriod,
            plant: 2000,
            target: 1000
        }
    );
    assert!(
        r.to_string()
            .contains("plant-emulator 2000 us, target-rt 1000 us"),
        "{r}"
    );
    // Agreeing, unknown (0xFF) and absent: enabled; the last two warn.
    for (mode, check) in [
        (Some(1), TimingCheck::Ok),
        (Some(0xFF), TimingCheck::Unknown),
        (None, TimingCheck::Absent),
    ] {
        let mut b = Bench::new(lockstep(1000));
        if let Some(mode) = mode {
            for node in [1u8, 2] {
                b.od.insert((node, OBJ_PLANT_TIMING, 1), mode);
                b.od.insert((node, OBJ_PLANT_TIMING, 2), 1000);
            }
        }
        b.run_until(Phase::Run, 200);
        let st = b.m.drive_status();
        assert_eq!(st[0].timing_check, check);
        let w = b.m.warnings();
        assert_eq!(w.is_empty(), check == TimingCheck::Ok, "{w:?}");
    }
}

/// The vcan guest's failure: bring-up took 205 ms of wall time after the boot-ups, and
/// a lockstep plant's first heartbeat comes 100 SYNCs after the start. The boot-up must
/// not count against the heartbeat timeout of the run's time base.
#[test]
fn a_long_lockstep_bring_up_does_not_time_out_the_first_heartbeat() {
    let mut b = Bench::new(lockstep_config(1000));
    // Bring-up cycles of 4 ms of wall time: ~250 ms from the boot-ups to NMT start, so
    // that boot-up + 300 ms falls after the enable phase, before the first heartbeat.
    b.lockstep_bringup_us = 4_000;
    b.run_until(Phase::Configure, 400);
    let boot = b.now_us;
    b.run_until(Phase::Enable, 400);
    assert!(
        (200_000..300_000).contains(&(b.now_us - boot)),
        "{boot} {}",
        b.now_us
    );
    b.run_until(Phase::Run, 400);
    let t0 = b.now_us;
    for _ in 0..1000 {
        b.cycle();
    }
    assert_eq!(b.m.phase(), Phase::Run, "{:?}", b.m.stop_reason());
    assert!(b.now_us - t0 >= 1_000_000);
    // A plant that stops sending heartbeats is still caught.
    b.hb_every_us = 0;
    b.run_until(Phase::Stopped, 500);
    assert!(
        matches!(
            b.m.stop_reason(),
            Some(StopReason::ConfigMismatch {
                what: ConfigItem::HeartbeatTimeBase,
                ..
            })
        ),
        "{:?}",
        b.m.stop_reason()
    );
}

#[test]
fn lockstep_time_base_mismatch_is_named_not_a_lost_heartbeat() {
    let cfg = lockstep_config(1000);
    // The plant's clock runs twice as fast: heartbeats every 50 ms of target time.
    let mut b = Bench::new(cfg.clone());
    b.hb_every_us = 50_000;
    b.run_until(Phase::Run, 200);
    b.run_until(Phase::Stopped, 400);
    let r = b.m.stop_reason().unwrap();
    assert!(
        matches!(
            r,
            StopReason::ConfigMismatch {
                what: ConfigItem::HeartbeatTimeBase,
                plant: 50_000,
                target: 100_000,
                ..
            }
        ),
        "{r:?}"
    );
    assert!(r.to_string().contains("2.00x"), "{r}");
    // Slower (a realtime plant behind a fast lockstep loop): no heartbeat in time.
    let mut b = Bench::new(cfg.clone());
    b.hb_every_us = 0;
    b.run_until(Phase::Run, 200);
    b.run_until(Phase::Stopped, 600);
    let r = b.m.stop_reason().unwrap();
    assert!(
        matches!(
            r,
            StopReason::ConfigMismatch {
                what: ConfigItem::HeartbeatTimeBase,
                plant: 0,
                ..
            }
        ),
        "{r:?}"
    );
    assert!(b.m.lost_nodes().is_empty());
    // Matching time bases run on.
    let mut b = Bench::new(cfg);
    b.run_until(Phase::Run, 200);
    for _ in 0..600 {
        b.cycle();
    }
    assert_eq!(b.m.phase(), Phase::Run, "{:?}", b.m.stop_reason());
}

/// Found by the `master` fuzz target: feedback positions far apart (any i32 can come from the
/// bus) overflowed the rest detector's difference (a panic with overflow checks). A wrap from
/// i32::MAX to i32::MIN is one count: at rest.
#[test]
fn feedback_positions_at_the_ends_of_i32_do_not_overflow() {
    let mut b = Bench::new(lockstep_config(1000));
    b.run_until(Phase::Run, 200);
    for pos in [i32::MIN, i32::MAX, i32::MIN, 0, i32::MAX] {
        b.pos = [pos; 2];
        b.cycle();
    }
    assert_eq!(b.m.phase(), Phase::Run, "{:?}", b.m.stop_reason());
}

/// CiA 302-style boot check: the identity the profile file expects for a node is read before
/// anything is written; a difference refuses naming both values, a match brings the rig up.
#[test]
fn an_unexpected_identity_is_refused_before_configuring() {
    let expect = |serial: u32| {
        let mut cfg = MasterConfig::default();
        cfg.drive_profile.identities[0] = Some(ExpectedIdentity {
            node: 2,
            subs: [Some(0xFB), Some(0x30), None, Some(serial)],
            source: crate::master::IdentitySource::ProfileFile,
        });
        cfg
    };
    let bench = |cfg| {
        let mut b = Bench::new(cfg);
        b.od.insert((2, 0x1018, 1), 0xFB);
        b.od.insert((2, 0x1018, 2), 0x30);
        b.od.insert((2, 0x1018, 4), 1234);
        b
    };
    let mut b = bench(expect(1234));
    b.run_until(Phase::Run, 300);
    assert!(b.m.reached_run(), "{:?}", b.m.stop_reason());

    let mut b = bench(expect(4321));
    b.run_until(Phase::Stopped, 300);
    let r = b.m.stop_reason().unwrap();
    assert_eq!(
        r,
        StopReason::IdentityMismatch {
            node: 2,
            sub: 4,
            expected: 4321,
            read: 1234,
            source: crate::master::IdentitySource::ProfileFile,
        }
    );
    let msg = r.to_string();
    for part in [
        "node 2",
        "0x1018:04",
        "serial number",
        "0x000004D2",
        "0x000010E1",
    ] {
        assert!(msg.contains(part), "{part}: {msg}");
    }
    // Nothing was written to node 2 (no SDO download request to it).
    assert!(
        !b.sent
            .iter()
            .any(|f| f.id() == 0x602 && f.data().first().is_some_and(|c| c & 0xE0 == 0x20)),
        "node 2 configured despite the mismatch"
    );
    assert!(!b.m.reached_run());
}

/// A drive found faulted, reacting to a fault, enabled or quick-stopping at bring-up is
/// refused before the master sends NMT start or any controlword; `reset_faults` lets a fault
/// (never an enabled drive) through, noted with its 0x603F.
#[test]
fn drives_found_faulted_or_enabled_at_bring_up_are_refused() {
    let never_started = |b: &Bench| {
        !b.sent
            .iter()
            .any(|f| f.id() == 0x000 && f.data()[0] == 0x01)
            && !b.sent.iter().any(|f| (0x201..=0x202).contains(&f.id()))
    };
    for (sw, fault) in [
        (0x0008u32, true),
        (0x000F, true),
        (0x0027, false),
        (0x0007, false),
    ] {
        let mut b = Bench::new(MasterConfig::default());
        b.od.insert((2, 0x6041, 0), sw);
        b.od.insert((2, 0x603F, 0), 0x2310);
        b.run_until(Phase::Stopped, 300);
        let want = if fault {
            StopReason::FaultAtBringup {
                node: 2,
                error_code: 0x2310,
            }
        } else {
            StopReason::DriveNotIdle {
                node: 2,
                statusword: sw as u16,
            }
        };
        assert_eq!(b.m.stop_reason(), Some(want), "statusword 0x{sw:04X}");
        assert!(never_started(&b), "statusword 0x{sw:04X}");

        let mut b = Bench::new(MasterConfig {
            reset_faults: true,
            ..MasterConfig::default()
        });
        b.od.insert((2, 0x6041, 0), sw);
        b.od.insert((2, 0x603F, 0), 0x2310);
        if fault {
            b.run_until(Phase::Run, 300);
        } else {
            b.run_until(Phase::Stopped, 300);
            assert!(
                matches!(
                    b.m.stop_reason(),
                    Some(StopReason::DriveNotIdle { node: 2, .. })
                ),
                "reset_faults never lets an enabled drive through: {:?}",
                b.m.stop_reason()
            );
            assert!(never_started(&b), "statusword 0x{sw:04X}");
        }
    }
    // An idle drive (SWITCH ON DISABLED) passes.
    let mut b = Bench::new(MasterConfig::default());
    b.od.insert((2, 0x6041, 0), 0x0040);
    b.run_until(Phase::Run, 300);
}

/// Feedback that comes every fifth cycle never misses `feedback_loss_cycles` (10) in a row;
/// the loss window (more than half of 512 cycles missing) stops the run, naming the node.
#[test]
fn sparse_feedback_stops_on_the_loss_window() {
    for (rate, stops) in [(0.5, true), (0.0, false)] {
        let mut b = Bench::new(MasterConfig {
            feedback_loss_window_rate: rate,
            ..MasterConfig::default()
        });
        b.run_until(Phase::Run, 300);
        let mut stopped_at = None;
        for i in 0..2000u32 {
            b.drop_tpdos = i % 5 != 0;
            b.cycle();
            if b.m.phase() != Phase::Run {
                stopped_at = Some(i);
                break;
            }
        }
        if stops {
            let at = stopped_at.expect("the loss window stops the run");
            assert!(
                (loss_window::LOSS_WINDOW_CYCLES..loss_window::LOSS_WINDOW_CYCLES + 5)
                    .contains(&(at + 1)),
                "stopped after {} cycles: {:?}",
                at + 1,
                b.m.stop_reason()
            );
            match b.m.stop_reason() {
                Some(StopReason::FeedbackLossWindow {
                    node: 1,
                    missed,
                    window,
                }) => {
                    assert_eq!(window, loss_window::LOSS_WINDOW_CYCLES);
                    assert!(
                        missed > window / 2 && missed <= window * 4 / 5 + 1,
                        "{missed}"
                    );
                }
                r => panic!("{r:?}"),
            }
        } else {
            assert_eq!(stopped_at, None, "off: {:?}", b.m.stop_reason());
        }
    }
}

/// One lockstep bring-up pass by hand, the answers handed over one at a time: whether the
/// master still waits on one of them after each.
fn pass_settling(b: &mut Bench) -> Vec<bool> {
    b.now_us += 100;
    let now = b.now_us;
    b.m.set_sync_enabled(false);
    b.out.clear();
    b.m.begin_cycle(now, &mut b.out);
    let mut settled = vec![b.m.bringup_settled()];
    let mut frames: Vec<CanFrame> = b.out.iter().copied().collect();
    while !frames.is_empty() {
        for f in &frames {
            b.answer(f);
        }
        frames.clear();
        for f in std::mem::take(&mut b.pending) {
            b.out.clear();
            b.m.on_frame(&f, now, Arrival::InCycle, &mut b.out);
            frames.extend(b.out.iter().copied());
            settled.push(b.m.bringup_settled());
        }
    }
    b.m.end_cycle(now);
    settled
}

#[test]
fn bring_up_settles_only_when_every_answer_is_in() {
    let mut b = Bench::new(lockstep_config(1000));
    b.hb_every_us = 0;
    // The NMT reset: settled only with the third node's boot-up.
    assert_eq!(pass_settling(&mut b), [false, false, false, true]);
    assert_eq!(b.m.phase(), Phase::WaitBoot);
    // Into configuration: nothing asked yet.
    assert_eq!(pass_settling(&mut b), [true]);
    assert_eq!(b.m.phase(), Phase::Configure);
    // One SDO request per node: settled with the last of the three answers, not before.
    for _ in 0..5 {
        let s = pass_settling(&mut b);
        assert_eq!(s, [false, false, false, true], "{:?}", b.m.phase());
    }
    // A node that does not answer: the pass is not settled (the window bounds the wait).
    b.mute_sdo = true;
    let s = pass_settling(&mut b);
    assert!(s.iter().all(|x| !x), "{s:?}");
    b.mute_sdo = false;
    // Once started, bring-up waits on nothing.
    let mut b = Bench::new(MasterConfig::default());
    b.run_until(Phase::Run, 400);
    assert!(b.m.bringup_settled());
}

#[test]
fn the_answer_end_marker_counts_only_for_the_sync_just_sent() {
    let marker = |d: &[u8]| CanFrame::new_extended(rig_profile::LOCKSTEP_ANSWER_END_ID, d).unwrap();
    let mut m = Master::new(lockstep_config(1000)).unwrap();
    let mut out = Outbox::default();
    m.begin_cycle(0, &mut out);
    m.end_cycle(0);
    out.clear();
    let earlier = m.sync_counter();
    assert_ne!(earlier, 0, "the rig's SYNC carries a counter");
    // Drained before the next cycle's SYNC: the earlier answer's marker.
    m.on_frame(&marker(&[earlier]), 0, Arrival::Late, &mut out);
    assert!(!m.answer_ended());
    m.begin_cycle(1000, &mut out);
    out.clear();
    let c = m.sync_counter();
    assert_ne!(c, earlier);
    assert!(!m.answer_ended());
    // The counter of a SYNC two back, another, none, a remote frame with the marker's id:
    // not this answer's (a second marker for the SYNC just before would be a duplicate:
    // `a_second_marker_for_the_sync_before_is_a_duplicate_too`).
    m.on_frame(
        &marker(&[earlier.wrapping_sub(1)]),
        0,
        Arrival::InCycle,
        &mut out,
    );
    m.on_frame(&marker(&[c.wrapping_add(1)]), 0, Arrival::InCycle, &mut out);
    m.on_frame(&marker(&[]), 0, Arrival::InCycle, &mut out);
    let remote = CanFrame::new_remote_with(rig_profile::LOCKSTEP_ANSWER_END_ID, true, 1).unwrap();
    m.on_frame(&remote, 0, Arrival::InCycle, &mut out);
    assert!(!m.answer_ended());
    m.on_frame(&marker(&[c]), 0, Arrival::InCycle, &mut out);
    assert!(m.answer_ended());
    assert_eq!(
        m.answer_end_markers(),
        5,
        "every marker is counted (a remote frame is none)"
    );
    assert!(out.is_empty(), "a marker is never answered");
    assert_eq!(m.intruders().duplicate_answer_end.count, 0);
    // The next cycle starts without it.
    m.end_cycle(1000);
    out.clear();
    m.begin_cycle(2000, &mut out);
    assert!(!m.answer_ended());
    assert_ne!(m.sync_counter(), c);
    // A SYNC without a counter cannot be told from an earlier one: its markers are ignored.
    let mut m = Master::new(MasterConfig {
        sync_counter_overflow: 0,
        ..lockstep_config(1000)
    })
    .unwrap();
    out.clear();
    m.begin_cycle(0, &mut out);
    m.on_frame(&marker(&[]), 0, Arrival::InCycle, &mut out);
    m.on_frame(&marker(&[0]), 0, Arrival::InCycle, &mut out);
    assert!(!m.answer_ended());
}

/// A second marker echoing one SYNC's counter (a stranger forging 0x1F000080, or two plants)
/// is a duplicate: the default policy stops the run naming it; `warn` runs on, and markers
/// end no wait from then on (a forged one may have cut the real answer short).
#[test]
fn a_second_answer_end_marker_for_one_sync_is_a_duplicate() {
    let marker = |c: u8| CanFrame::new_extended(rig_profile::LOCKSTEP_ANSWER_END_ID, &[c]).unwrap();
    for policy in [IntruderAction::Stop, IntruderAction::Warn] {
        let mut cfg = lockstep_config(1000);
        cfg.intruder_policy.duplicate = policy;
        let mut b = Bench::new(cfg);
        b.run_until(Phase::Run, 400);
        // The marker drained late for the SYNC in force, then a second one at the next SYNC's
        // drain: both echo one counter.
        let mut out = Outbox::default();
        let c = b.m.sync_counter();
        b.m.on_frame(&marker(c), 1, Arrival::Late, &mut out);
        assert_eq!(b.m.intruders().duplicate_answer_end.count, 0);
        b.m.on_frame(&marker(c), 1, Arrival::Late, &mut out);
        let i = b.m.intruders().duplicate_answer_end;
        assert_eq!(i.count, 1, "{policy:?}");
        assert_eq!(i.first_cob_id, Some(rig_profile::LOCKSTEP_ANSWER_END_ID));
        assert!(b.m.answer_markers_distrusted());
        match policy {
            IntruderAction::Stop => {
                assert_eq!(b.m.phase(), Phase::Stopped);
                assert_eq!(
                    b.m.stop_reason(),
                    Some(StopReason::DuplicateAnswerEnd { counter: c })
                );
            }
            _ => {
                assert_eq!(b.m.phase(), Phase::Run);
                // The next SYNC's own, single marker ends no wait any more.
                b.m.begin_cycle(b.now_us, &mut out);
                let next = b.m.sync_counter();
                b.m.on_frame(&marker(next), b.now_us, Arrival::InCycle, &mut out);
                assert!(!b.m.answer_ended());
                assert_eq!(b.m.intruders().duplicate_answer_end.count, 1);
                assert!(b
                    .m
                    .warnings()
                    .iter()
                    .any(|w| w.contains("duplicate end-of-answer marker")
                        && w.contains("0x1F000080")));
            }
        }
    }
}

/// A forger faster than the plant: its marker ends the wait for SYNC N, the next SYNC goes
/// out, and then the plant's real marker for SYNC N arrives. Two markers for one SYNC are a
/// duplicate whichever cycle the second lands in; one late real marker (no forger) is not.
#[test]
fn a_second_marker_for_the_sync_before_is_a_duplicate_too() {
    let marker = |c: u8| CanFrame::new_extended(rig_profile::LOCKSTEP_ANSWER_END_ID, &[c]).unwrap();
    let mut b = Bench::new(lockstep_config(1000));
    b.run_until(Phase::Run, 400);
    let mut out = Outbox::default();
    // No forger: the plant's marker for SYNC N comes only after SYNC N + 1 went out.
    let n = b.m.sync_counter();
    b.m.begin_cycle(b.now_us, &mut out);
    assert_ne!(b.m.sync_counter(), n);
    b.m.on_frame(&marker(n), b.now_us, Arrival::InCycle, &mut out);
    assert_eq!(b.m.intruders().duplicate_answer_end.count, 0);
    assert!(
        !b.m.answer_ended(),
        "a marker for the SYNC before ends no wait"
    );
    assert_eq!(b.m.phase(), Phase::Run);
    // The forger's marker for SYNC N + 1 ends its wait; the real one follows a SYNC later.
    let n1 = b.m.sync_counter();
    b.m.on_frame(&marker(n1), b.now_us, Arrival::InCycle, &mut out);
    assert!(b.m.answer_ended());
    b.m.begin_cycle(b.now_us, &mut out);
    b.m.on_frame(&marker(n1), b.now_us, Arrival::InCycle, &mut out);
    assert_eq!(b.m.intruders().duplicate_answer_end.count, 1);
    assert_eq!(b.m.phase(), Phase::Stopped);
    assert_eq!(
        b.m.stop_reason(),
        Some(StopReason::DuplicateAnswerEnd { counter: n1 })
    );
}

/// The plant answers a stranger's SYNC too, with a marker echoing that SYNC's counter: when
/// an own SYNC earlier had the same counter (and its marker), that answer is no duplicate.
#[test]
fn the_marker_answering_a_foreign_sync_is_no_duplicate() {
    let marker = |c: u8| CanFrame::new_extended(rig_profile::LOCKSTEP_ANSWER_END_ID, &[c]).unwrap();
    let mut cfg = lockstep_config(1000);
    cfg.intruder_policy.sync = IntruderAction::Warn;
    let mut b = Bench::new(cfg);
    b.run_until(Phase::Run, 400);
    let mut out = Outbox::default();
    let c = b.m.sync_counter();
    b.m.on_frame(&marker(c), b.now_us, Arrival::InCycle, &mut out);
    b.m.begin_cycle(b.now_us, &mut out);
    // A stranger's SYNC with the counter of the SYNC before, and the plant's answer to it.
    let foreign = CanFrame::new(0x080, &[c]).unwrap();
    b.m.on_frame(&foreign, b.now_us, Arrival::InCycle, &mut out);
    assert_eq!(b.m.intruders().foreign_sync.count, 1);
    b.m.on_frame(&marker(c), b.now_us, Arrival::InCycle, &mut out);
    assert_eq!(b.m.intruders().duplicate_answer_end.count, 0);
    assert_eq!(b.m.phase(), Phase::Run);
    // A third marker for that counter is one too many.
    b.m.on_frame(&marker(c), b.now_us, Arrival::InCycle, &mut out);
    assert_eq!(b.m.intruders().duplicate_answer_end.count, 1);
}

/// One phase mapping: the code round-trips, the name is the report's serde name.
#[test]
fn phase_codes_and_names_agree_with_the_report() {
    for (k, p) in Phase::ALL.into_iter().enumerate() {
        assert_eq!(usize::from(p.code()), k);
        assert_eq!(Phase::from_code(p.code()), p);
        assert_eq!(serde_json::to_value(p).unwrap(), p.name());
    }
    assert_eq!(Phase::from_code(200), Phase::Stopped);
}

/// `enable_step_us` holds node 1's enable steps for 10 ms each on the cycle's time base
/// (the previous controlword resent meanwhile); node 2, without one, steps at once.
#[test]
fn an_enable_step_time_holds_each_step_of_that_node_only() {
    let cfg = MasterConfig {
        enable_step_us: vec![(1, 10_000)],
        ..MasterConfig::default()
    };
    let mut b = Bench::new(cfg);
    b.run_until(Phase::Run, 400);
    let words = |id: u32| -> Vec<u16> {
        b.sent
            .iter()
            .filter(|f| f.id() == id)
            .map(|f| u16::from_le_bytes([f.data()[0], f.data()[1]]))
            .collect()
    };
    let first = |w: &[u16], cw: u16| w.iter().position(|&x| x == cw).expect("sent");
    let held = words(0x201);
    let quick = words(0x202);
    for (from, to) in [(0x06, 0x07), (0x07, 0x0F)] {
        let gap = first(&held, to) - first(&held, from);
        assert!(
            gap >= 10,
            "node 1: {from:#04X} -> {to:#04X} after {gap} cycles: {held:04X?}"
        );
        let gap = first(&quick, to) - first(&quick, from);
        assert!(
            gap <= 2,
            "node 2: {from:#04X} -> {to:#04X} after {gap} cycles"
        );
        // Held: between the two steps only the earlier one is sent.
        let (i, j) = (first(&held, from), first(&held, to));
        assert!(held[i..j].iter().all(|&x| x == from), "{held:04X?}");
    }
}
