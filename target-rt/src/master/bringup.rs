//! Bring-up: the SDO steps that configure each node (built once, in [`NodeLink::new`]), the
//! checks between them, and the handling of their answers.

use rig_can::{CanFrame, Outbox};
use rig_canopen::nmt::{encode_nmt, NmtCommand};
use rig_canopen::pdo::{COB_ID_INVALID, COB_ID_NO_RTR};
use rig_canopen::sdo::SdoClientEvent;
use rig_canopen::{cob, objects as comm, SdoAbort};
use rig_cia402::{ModeOfOperation, PowerState};
use rig_profile::objects as obj;

use super::node::NodeLink;
use super::pdo::{self, DriveRpdoLayout, DriveTpdoLayout, MapEntry, PdoMap, SensorTpdoLayout};
use super::reason::SI_NEWTON;
use super::units::{motor_rad_per_unit, DriveUnits};
use super::{ConfigItem, DriveProfile, Master, MasterConfig, Phase, StopReason};

/// plant-emulator's manufacturer object with its timing (read-only): sub1 mode (0 realtime,
/// 1 lockstep, [`TIMING_MODE_UNKNOWN`] not filled in), sub2 lockstep period in us (0 unknown).
pub const OBJ_PLANT_TIMING: u16 = obj::PLANT_TIMING;

/// 0x2130:1 before the plant filled it in: the check is skipped with a warning.
pub const TIMING_MODE_UNKNOWN: u8 = 0xFF;

/// Outcome of a drive's 0x2130 timing check.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TimingCheck {
    /// Not (yet) read, or no check configured.
    NotChecked,
    /// Mode (and in lockstep the period) agree.
    Ok,
    /// 0x2130 holds "unknown": the plant did not fill it in; not checked (a warning).
    Unknown,
    /// The drive has no 0x2130 (a third-party drive); not checked (a warning).
    Absent,
}

/// Configuration restarts a node may cause by booting again during bring-up.
pub(super) const MAX_CONFIG_RESTARTS: u8 = 3;

/// One SDO step of the configuration.
#[derive(Debug, Clone, Copy)]
pub(super) enum SdoStep {
    Read {
        index: u16,
        sub: u8,
    },
    /// `optional`: an abort "object / sub-index does not exist" (or, for
    /// [`Need::BestEffort`], any abort) skips it and its Verify with a warning.
    Write {
        index: u16,
        sub: u8,
        value: [u8; 4],
        len: u8,
        optional: Need,
    },
    /// Read back a value written earlier; a difference refuses the enable.
    Verify {
        index: u16,
        sub: u8,
        expected: u32,
        len: u8,
    },
    /// Read an object that may not exist (an abort skips it: a third-party drive).
    Probe {
        index: u16,
        sub: u8,
    },
    /// No transfer: evaluate what was read so far.
    Check(Check),
}

/// How much a write matters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Need {
    /// Any abort refuses.
    Required,
    /// Skipped when the node does not have the object.
    IfPresent,
    /// Skipped on any abort (switching off PDOs the master does not use).
    BestEffort,
    /// A DCF value (`--dcf`): any abort refuses, naming the value.
    Dcf,
}

/// The evaluations between transfers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Check {
    /// 0x6502 against the configured mode.
    Modes,
    /// The drive's PDO layouts (as written or read back).
    DriveMaps,
    /// Position, current and torque scaling.
    DriveUnits,
    /// The sensor's TPDO layout.
    SensorMap,
    /// The sensor's channel scaling.
    SensorScaling,
    /// The drive's state before anything is written: FAULT, enabled, QUICK STOP ACTIVE.
    DriveState,
    /// At least one way for the drive to notice a lost master was accepted (0x1016:1
    /// heartbeat, 0x1006 SYNC, 0x1400:5 RPDO deadline).
    Supervision,
}

impl SdoStep {
    pub(super) fn object(self) -> (u16, u8) {
        match self {
            SdoStep::Read { index, sub }
            | SdoStep::Write { index, sub, .. }
            | SdoStep::Verify { index, sub, .. }
            | SdoStep::Probe { index, sub } => (index, sub),
            SdoStep::Check(_) => (0, 0),
        }
    }
}

/// The RPDO1 mapping written: the profile's, or for CSP / CSV (when the profile keeps the
/// default torque mapping) controlword, the target of the mode (32 bit), mode.
pub fn drive_rpdo1(p: &DriveProfile, mode: ModeOfOperation) -> PdoMap {
    let target = match mode {
        ModeOfOperation::CyclicSyncPosition => obj::TARGET_POSITION,
        ModeOfOperation::CyclicSyncVelocity | ModeOfOperation::ProfileVelocity => {
            obj::TARGET_VELOCITY
        }
        _ => return p.rpdo1,
    };
    if p.rpdo1 != DriveProfile::default().rpdo1 {
        return p.rpdo1;
    }
    PdoMap::new(&[
        MapEntry::new(obj::CONTROLWORD, 0, 16),
        MapEntry::new(target, 0, 32),
        MapEntry::new(obj::MODES_OF_OPERATION, 0, 8),
    ])
    .unwrap_or(p.rpdo1)
}

/// The RPDO mappings written for `cfg`: RPDO1 ([`drive_rpdo1`], but for CSP / CSV with a
/// torque feed-forward on the default profile controlword, target, 0x60B2: 0x6060 is set by
/// SDO at bring-up and fixed for the run) and, for a CSP velocity feed-forward, RPDO2 with
/// 0x60B1 (RPDO1 has no room for it). A profile's own RPDO1 is kept (it must map what the
/// mode and the feed-forwards need: checked at bring-up).
pub fn drive_rpdo_maps(cfg: &MasterConfig) -> (PdoMap, Option<PdoMap>) {
    let p = &cfg.drive_profile;
    let target = match cfg.mode {
        ModeOfOperation::CyclicSyncPosition => obj::TARGET_POSITION,
        ModeOfOperation::CyclicSyncVelocity | ModeOfOperation::ProfileVelocity => {
            obj::TARGET_VELOCITY
        }
        _ => return (p.rpdo1, None),
    };
    if p.rpdo1 != DriveProfile::default().rpdo1 {
        return (p.rpdo1, None);
    }
    let rpdo1 = if cfg.torque_offset {
        PdoMap::new(&[
            MapEntry::new(obj::CONTROLWORD, 0, 16),
            MapEntry::new(target, 0, 32),
            MapEntry::new(pdo::OBJ_TORQUE_OFFSET, 0, 16),
        ])
        .unwrap_or(p.rpdo1)
    } else {
        drive_rpdo1(p, cfg.mode)
    };
    let rpdo2 = (cfg.velocity_offset && cfg.mode == ModeOfOperation::CyclicSyncPosition)
        .then(|| PdoMap::new(&[MapEntry::new(pdo::OBJ_VELOCITY_OFFSET, 0, 32)]).ok())
        .flatten();
    (rpdo1, rpdo2)
}

/// The drive mappings a node's configuration writes: at first those of the profile and the
/// command kind ([`drive_rpdo_maps`]); an optional entry the drive lacks (feedback 0x6078 /
/// 0x6077, the feed-forwards 0x60B1 / 0x60B2) is taken out when the drive refuses it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct PlannedMaps {
    pub(super) tpdo1: PdoMap,
    pub(super) rpdo1: PdoMap,
    /// RPDO2; an empty mapping: left invalid (its only entry was dropped).
    pub(super) rpdo2: Option<PdoMap>,
}

impl PlannedMaps {
    pub(super) fn new(cfg: &MasterConfig) -> Self {
        let (rpdo1, rpdo2) = drive_rpdo_maps(cfg);
        Self {
            tpdo1: cfg.drive_profile.tpdo1,
            rpdo1,
            rpdo2,
        }
    }
}

/// SDO aborts that mean "this object is not there" (an optional object is skipped).
pub(super) fn is_absent(code: u32) -> bool {
    code == SdoAbort::NO_OBJECT.0 || code == SdoAbort::NO_SUBINDEX.0
}

/// 0x60C2 (interpolation time period): `value * 10^index` s for `period_us`, if exact.
pub fn interpolation_period(period_us: u32) -> Option<(u8, i8)> {
    let (mut v, mut idx) = (period_us, -6i8);
    while v >= 10 && v % 10 == 0 {
        v /= 10;
        idx += 1;
    }
    u8::try_from(v).ok().filter(|&v| v > 0).map(|v| (v, idx))
}

/// A warning of one node's bring-up or run (kept in a small fixed list).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum NodeNote {
    /// An optional object was skipped: (index, sub, abort code).
    Skipped(u16, u8, u32),
    /// A scaling fallback was used: the object that was missing.
    Fallback(u16),
    /// 0x6502 is missing: the mode was not checked against it.
    ModesUnchecked,
    /// The sensor's device type is 0 (no standard profile).
    DeviceTypeZero,
    /// Found in FAULT at bring-up with this 0x603F; `reset_faults` clears it.
    FaultCleared(u16),
    /// TPDO1 feedback entry (0x6078 / 0x6077) left out: the drive has no such object.
    FeedbackDropped(u16, u32),
    /// A feed-forward the controller declared (0x60B1 / 0x60B2) left out of the RPDOs: the
    /// drive has no such object; the controller's feed-forward is not sent.
    OffsetDropped(u16, u32),
    /// No 0x6076 and the run neither commands nor feeds back torque: torque is not scaled.
    TorqueUnscaled,
}

/// 0x1003 entries read at bring-up (newest first).
pub const ERROR_HISTORY_READ: u8 = 4;

/// 0x603F error code (CiA 402).
pub const OBJ_ERROR_CODE: u16 = 0x603F;
/// 0x1003 pre-defined error field (CiA 301).
pub const OBJ_ERROR_HISTORY: u16 = 0x1003;

/// Most SDO steps of one node's configuration.
pub(super) const MAX_STEPS: usize = 112 + 2 * super::dcf::MAX_DCF_WRITES;

impl Master {
    /// True when the bring-up waits on nothing it asked for: before configuration every node
    /// has booted, during it no node has an SDO transfer in flight (the next step goes out with
    /// the next [`Master::begin_cycle`]); true in every later phase. The lockstep runner ends
    /// a bring-up pass here instead of waiting out its window. RT-safe.
    pub fn bringup_settled(&self) -> bool {
        match self.phase {
            Phase::WaitBoot => self.nodes.iter().all(|n| n.booted),
            Phase::Configure => self.nodes.iter().all(|n| !n.sdo_busy),
            Phase::Enable | Phase::Run | Phase::Stopped => true,
        }
    }

    pub(super) fn configure(&mut self, now_us: u64, out: &mut Outbox) {
        for idx in 0..self.nodes.len() {
            loop {
                let n = &mut self.nodes[idx];
                if n.configured || n.sdo_busy {
                    break;
                }
                match n.current_step() {
                    None => n.configured = true,
                    Some(SdoStep::Verify { index, sub, .. })
                        if n.notes.iter().flatten().any(
                            |x| matches!(x, NodeNote::Skipped(i, s, _) if (*i, *s) == (index, sub)),
                        ) =>
                    {
                        n.step += 1;
                        continue;
                    }
                    Some(SdoStep::Check(check)) => {
                        match self.check(idx, check) {
                            Ok(()) => self.nodes[idx].step += 1,
                            Err(reason) => self.fail_node(idx, reason, now_us),
                        }
                        continue;
                    }
                    Some(
                        SdoStep::Read { index, sub }
                        | SdoStep::Verify { index, sub, .. }
                        | SdoStep::Probe { index, sub },
                    ) => {
                        out.push(n.sdo.upload(n.node_id, index, sub, now_us));
                        n.sdo_busy = true;
                    }
                    Some(SdoStep::Write {
                        index,
                        sub,
                        value,
                        len,
                        ..
                    }) => {
                        // At most 4 bytes: cannot exceed the client's buffer.
                        if let Ok(f) = n.sdo.download(
                            n.node_id,
                            index,
                            sub,
                            &value[..usize::from(len)],
                            now_us,
                        ) {
                            out.push(f);
                        }
                        n.sdo_busy = true;
                    }
                }
                break;
            }
        }
        if self.phase != Phase::Configure || !self.nodes.iter().all(|n| n.configured) {
            return;
        }
        // Every node is through: refuse with the first failure (the others are reported as
        // warnings), or start.
        if let Some(reason) = self.nodes.iter().find_map(|n| n.failure) {
            self.stop(reason, now_us);
            return;
        }
        out.push(encode_nmt(NmtCommand::Start, 0));
        self.pdos_started = true;
        self.nmt_start_cycle = Some(self.cycle);
        for n in self.nodes.iter_mut() {
            n.sequencer.request_enable();
            n.command.controlword = 0;
            // This cycle's SYNC went out just before the start: a plant that answers
            // SYNCs on its own tick may answer it already operational.
            n.tpdo_credit = 1;
            n.last_hb_us = None;
        }
        // Each node's timeout runs from the start, on the time base of the run: in lockstep,
        // bring-up ran on wall time and a plant's heartbeat timer only runs from its first
        // SYNC, so a boot-up heard during a long bring-up must not count against it.
        let hb_now = self.hb_now(now_us);
        self.heartbeat.restart(hb_now);
        self.monitor_next_us = now_us + self.cfg.limit_check_interval_us;
        self.set_phase(Phase::Enable, now_us);
    }

    /// A node failed bring-up: during configuration it is marked done and failed (the other
    /// nodes go on, so that every failing node is reported); otherwise the run stops. RT-safe.
    pub(super) fn fail_node(&mut self, idx: usize, reason: StopReason, now_us: u64) {
        if self.phase == Phase::Configure {
            let n = &mut self.nodes[idx];
            if n.failure.is_none() {
                n.failure = Some(reason);
            }
            n.configured = true;
            n.sdo_busy = false;
            n.monitor = None;
        } else {
            self.stop(reason, now_us);
        }
    }

    /// The one path of a failed SDO transfer of node `idx` (an abort that is not a skip, a
    /// timeout, a transfer the client gave up on), in bring-up or a limit re-read: the object
    /// in flight is named and the failure goes through [`Master::fail_node`] (so through
    /// [`Master::stop`], which keeps the first reason). RT-safe.
    pub(super) fn sdo_failed(&mut self, idx: usize, abort: SdoAbort, now_us: u64) {
        let n = &mut self.nodes[idx];
        let (index, sub) = n.current_object();
        n.monitor = None;
        n.sdo_busy = false;
        let reason = StopReason::SdoFailed {
            node: n.node,
            index,
            sub,
            abort_code: abort.code(),
        };
        self.fail_node(idx, reason, now_us);
    }

    /// One evaluation step of node `idx`'s configuration. RT-safe.
    pub(super) fn check(&mut self, idx: usize, check: Check) -> Result<(), StopReason> {
        let mode = i8::from(self.cfg.mode);
        let dp = self.cfg.drive_profile;
        let sp = self.cfg.sensor_profile;
        let reset_faults = self.cfg.reset_faults;
        let n = &mut self.nodes[idx];
        let node = n.node;
        let bad = |index: u16, e: pdo::MapError| StopReason::BadMapping {
            node,
            index,
            what: match e {
                pdo::MapError::Missing(what) => what,
                pdo::MapError::TooLong => "the entries exceed 64 bits",
                pdo::MapError::TooManyEntries => "more than 8 entries",
                pdo::MapError::NotBytes(_) => "an entry is not whole bytes",
                pdo::MapError::UnknownRpdoObject(_) => {
                    "an entry is not a controlword, target, mode or dummy"
                }
            },
        };
        let disabled =
            |n: &NodeLink, comm: u16| n.value(comm, 1).is_some_and(|v| v & COB_ID_INVALID != 0);
        match check {
            Check::DriveState => {
                let Some(sw) = n.value(obj::STATUSWORD, 0) else {
                    return Ok(());
                };
                let sw = sw as u16;
                let code = n.value(OBJ_ERROR_CODE, 0).map_or(0, |c| c as u16);
                let state = PowerState::from_statusword(sw);
                n.found_statusword = Some(sw);
                match state {
                    Some(PowerState::Fault | PowerState::FaultReactionActive) => {
                        n.found_fault = Some(code);
                        if reset_faults {
                            n.note(NodeNote::FaultCleared(code));
                        } else {
                            return Err(StopReason::FaultAtBringup {
                                node,
                                error_code: code,
                            });
                        }
                    }
                    Some(PowerState::OperationEnabled | PowerState::QuickStopActive) => {
                        return Err(StopReason::DriveNotIdle {
                            node,
                            statusword: sw,
                        });
                    }
                    _ => {}
                }
            }
            Check::Supervision => {
                let skipped = |index: u16, sub: u8| {
                    n.notes.iter().flatten().any(
                        |x| matches!(x, NodeNote::Skipped(i, s, _) if (*i, *s) == (index, sub)),
                    )
                };
                let heartbeat =
                    self.cfg.consumer_time_ms > 0 && !skipped(comm::CONSUMER_HEARTBEAT, 1);
                let sync = !skipped(comm::COMMUNICATION_CYCLE_PERIOD, 0);
                let rpdo = self.cfg.rpdo_deadline_ms > 0 && !skipped(obj::RPDO1_COMM, 5);
                if !(heartbeat || sync || rpdo) {
                    return Err(StopReason::NoMasterSupervision { node });
                }
            }
            Check::Modes => match n.value(obj::SUPPORTED_DRIVE_MODES, 0) {
                Some(supported) => {
                    let bit = u32::try_from(i32::from(mode) - 1).ok().filter(|b| *b < 32);
                    if bit.is_none_or(|b| supported & (1 << b) == 0) {
                        return Err(StopReason::ModeNotSupported {
                            node,
                            mode,
                            supported,
                        });
                    }
                }
                None => n.note(NodeNote::ModesUnchecked),
            },
            Check::DriveMaps => {
                let (tmap, rmap) = if dp.write_pdos {
                    (Some(n.maps.tpdo1), Some(n.maps.rpdo1))
                } else {
                    if disabled(n, obj::TPDO1_COMM) {
                        return Err(StopReason::BadMapping {
                            node,
                            index: obj::TPDO1_COMM,
                            what: "TPDO1 is disabled (COB-ID 0x1800:01 bit 31) and write_pdos is false",
                        });
                    }
                    if disabled(n, obj::RPDO1_COMM) {
                        return Err(StopReason::BadMapping {
                            node,
                            index: obj::RPDO1_COMM,
                            what: "RPDO1 is disabled (COB-ID 0x1400:01 bit 31) and write_pdos is false",
                        });
                    }
                    (
                        n.read_back_map(obj::TPDO1_MAPPING),
                        n.read_back_map(obj::RPDO1_MAPPING),
                    )
                };
                let unreadable = "the mapping read back is incomplete or longer than 64 bits";
                let tmap = tmap.ok_or(StopReason::BadMapping {
                    node,
                    index: obj::TPDO1_MAPPING,
                    what: unreadable,
                })?;
                let rmap = rmap.ok_or(StopReason::BadMapping {
                    node,
                    index: obj::RPDO1_MAPPING,
                    what: unreadable,
                })?;
                n.tpdo =
                    Some(DriveTpdoLayout::from_map(&tmap).map_err(|e| bad(obj::TPDO1_MAPPING, e))?);
                let rpdo =
                    DriveRpdoLayout::from_map(&rmap).map_err(|e| bad(obj::RPDO1_MAPPING, e))?;
                let (needed, what) = match self.cfg.mode {
                    ModeOfOperation::CyclicSyncPosition => (
                        obj::TARGET_POSITION,
                        "RPDO1 does not map 0x607A target position (CSP)",
                    ),
                    ModeOfOperation::CyclicSyncVelocity | ModeOfOperation::ProfileVelocity => (
                        obj::TARGET_VELOCITY,
                        "RPDO1 does not map 0x60FF target velocity (CSV / PV)",
                    ),
                    _ => (
                        obj::TARGET_TORQUE,
                        "RPDO1 does not map 0x6071 target torque (CST)",
                    ),
                };
                if !rpdo.has(needed) {
                    return Err(StopReason::BadMapping {
                        node,
                        index: obj::RPDO1_MAPPING,
                        what,
                    });
                }
                // The feed-forwards the controller declared must reach the drive.
                let rpdo2 = match n.maps.rpdo2.filter(|m| !m.entries().is_empty()) {
                    Some(m) if dp.write_pdos => Some(
                        DriveRpdoLayout::second(&m).map_err(|e| bad(obj::RPDO1_MAPPING + 1, e))?,
                    ),
                    _ => None,
                };
                let carries = |index: u16| rpdo.has(index) || rpdo2.is_some_and(|l| l.has(index));
                let dropped = |index: u16| {
                    n.notes
                        .iter()
                        .flatten()
                        .any(|x| matches!(x, NodeNote::OffsetDropped(i, _) if *i == index))
                };
                if self.cfg.torque_offset
                    && !carries(pdo::OBJ_TORQUE_OFFSET)
                    && !dropped(pdo::OBJ_TORQUE_OFFSET)
                {
                    return Err(StopReason::BadMapping {
                        node,
                        index: obj::RPDO1_MAPPING,
                        what: "RPDO1 does not map 0x60B2 torque offset (the controller feeds torque forward)",
                    });
                }
                if self.cfg.velocity_offset
                    && self.cfg.mode == ModeOfOperation::CyclicSyncPosition
                    && !carries(pdo::OBJ_VELOCITY_OFFSET)
                    && !dropped(pdo::OBJ_VELOCITY_OFFSET)
                {
                    return Err(StopReason::BadMapping {
                        node,
                        index: obj::RPDO1_MAPPING,
                        what: "no RPDO maps 0x60B1 velocity offset (the controller feeds velocity forward)",
                    });
                }
                n.rpdo = Some(rpdo);
                n.rpdo2 = rpdo2;
            }
            Check::DriveUnits => {
                let layout = n.tpdo.ok_or(StopReason::BadMapping {
                    node,
                    index: obj::TPDO1_MAPPING,
                    what: "no TPDO1 layout",
                })?;
                let nonzero = |v: Option<u32>| v.filter(|&v| v > 0);
                let mut u = DriveUnits::default();
                u.rated_torque_mnm = match (
                    nonzero(n.value(obj::MOTOR_RATED_TORQUE, 0)),
                    dp.rated_torque_mnm,
                ) {
                    (Some(v), _) => v,
                    (None, Some(v)) => {
                        n.note(NodeNote::Fallback(obj::MOTOR_RATED_TORQUE));
                        v
                    }
                    // Not commanded nor fed back (CSP / CSV without a torque offset):
                    // nothing to scale (a warning).
                    (None, None)
                        if self.cfg.mode != ModeOfOperation::CyclicSyncTorque
                            && !n.rpdo.is_some_and(|l| l.has(pdo::OBJ_TORQUE_OFFSET))
                            && !n.rpdo2.is_some_and(|l| l.has(pdo::OBJ_TORQUE_OFFSET))
                            && layout.torque.is_none() =>
                    {
                        n.note(NodeNote::TorqueUnscaled);
                        u.rated_torque_mnm
                    }
                    (None, None) => {
                        return Err(StopReason::UnknownScaling {
                            node,
                            index: obj::MOTOR_RATED_TORQUE,
                            sub: 0,
                        })
                    }
                };
                u.rated_current_ma = match (
                    nonzero(n.value(obj::MOTOR_RATED_CURRENT, 0)),
                    dp.rated_current_ma,
                ) {
                    (Some(v), _) => v,
                    (None, Some(v)) => {
                        n.note(NodeNote::Fallback(obj::MOTOR_RATED_CURRENT));
                        v
                    }
                    // Not fed back: nothing to scale.
                    (None, None) if layout.current.is_none() => u.rated_current_ma,
                    (None, None) => {
                        return Err(StopReason::UnknownScaling {
                            node,
                            index: obj::MOTOR_RATED_CURRENT,
                            sub: 0,
                        })
                    }
                };
                let encoder = match (
                    nonzero(n.value(obj::POSITION_ENCODER_RESOLUTION, 1)),
                    nonzero(n.value(obj::POSITION_ENCODER_RESOLUTION, 2)).or(Some(1)),
                ) {
                    (Some(inc), Some(rev)) => Some((inc, rev)),
                    _ => dp.encoder_increments.map(|inc| {
                        n.note(NodeNote::Fallback(obj::POSITION_ENCODER_RESOLUTION));
                        (inc, dp.motor_revolutions.unwrap_or(1))
                    }),
                };
                if let Some((inc, rev)) = encoder {
                    u.encoder_increments = inc;
                    u.motor_revolutions = rev;
                }
                let pair = |n: &NodeLink, index: u16| match (n.value(index, 1), n.value(index, 2)) {
                    (Some(a), Some(b)) => Some((a, b)),
                    _ => None,
                };
                u.gear_ratio = pair(n, obj::GEAR_RATIO);
                u.feed_constant = pair(n, obj::FEED_CONSTANT);
                let per_unit = if let Some(units) = dp.position_units_per_motor_rev {
                    Some(rig_profile::units::TAU / units)
                } else if layout.position_internal {
                    motor_rad_per_unit(encoder, None, None)
                } else {
                    motor_rad_per_unit(encoder, u.gear_ratio, u.feed_constant)
                };
                u.motor_rad_per_unit = per_unit.ok_or(StopReason::UnknownScaling {
                    node,
                    index: obj::POSITION_ENCODER_RESOLUTION,
                    sub: 1,
                })?;
                n.units = u;
            }
            Check::SensorMap => {
                let map = match sp.tpdo1 {
                    Some(m) => Some(m),
                    None => {
                        if disabled(n, obj::TPDO1_COMM) {
                            return Err(StopReason::BadMapping {
                                node,
                                index: obj::TPDO1_COMM,
                                what: "the sensor's TPDO1 is disabled (COB-ID 0x1800:01 bit 31); map it with sensor.tpdo1 in the profile file",
                            });
                        }
                        n.read_back_map(obj::TPDO1_MAPPING)
                    }
                };
                let map = map.ok_or(StopReason::BadMapping {
                    node,
                    index: obj::TPDO1_MAPPING,
                    what: "the mapping read back is incomplete or longer than 64 bits",
                })?;
                n.sensor_layout =
                    Some(SensorTpdoLayout::from_map(&map).map_err(|e| bad(obj::TPDO1_MAPPING, e))?);
            }
            Check::SensorScaling => {
                let layout = n.sensor_layout.ok_or(StopReason::BadMapping {
                    node,
                    index: obj::TPDO1_MAPPING,
                    what: "no TPDO1 layout",
                })?;
                let plant_sensor = n
                    .value(comm::DEVICE_TYPE, 0)
                    .is_some_and(|v| v & 0xFFFF == u32::from(obj::PROFILE_CIA404));
                for (k, ch) in layout.channels.iter().enumerate() {
                    let Some((e, _)) = ch else { continue };
                    let scale = if let Some(s) = sp.newton_per_unit {
                        s[k]
                    } else if e.index == rig_profile::OBJ_FORCE && plant_sensor {
                        // plant-emulator's manufacturer object: millinewton.
                        1e-3
                    } else {
                        let Some(unit) = n.value(obj::AI_PHYSICAL_UNIT, e.sub) else {
                            return Err(StopReason::UnknownScaling {
                                node,
                                index: obj::AI_PHYSICAL_UNIT,
                                sub: e.sub,
                            });
                        };
                        if (unit >> 16) & 0xFF != u32::from(SI_NEWTON) {
                            return Err(StopReason::WrongUnit {
                                node,
                                index: obj::AI_PHYSICAL_UNIT,
                                sub: e.sub,
                                unit,
                            });
                        }
                        let prefix = i32::from((unit >> 24) as u8 as i8);
                        let digits = n
                            .value(obj::AI_DECIMAL_DIGITS, e.sub)
                            .map_or(0, |d| i32::from(d as u8));
                        if n.value(obj::AI_DECIMAL_DIGITS, e.sub).is_none() {
                            n.note(NodeNote::Fallback(obj::AI_DECIMAL_DIGITS));
                        }
                        10f64.powi(prefix - digits)
                    };
                    self.sensor_scale[k] = scale;
                }
            }
        }
        Ok(())
    }

    pub(super) fn on_sdo(&mut self, idx: usize, f: &CanFrame, now_us: u64, out: &mut Outbox) {
        let timing = self.cfg.timing;
        let n = &mut self.nodes[idx];
        let event = n.sdo.on_frame(f, now_us);
        match event {
            SdoClientEvent::None => {}
            SdoClientEvent::Send(frame) => out.push(frame),
            SdoClientEvent::UploadDone { data } => {
                let bytes = data.as_slice();
                let mut v = [0u8; 4];
                let k = bytes.len().min(4);
                v[..k].copy_from_slice(&bytes[..k]);
                let value = u32::from_le_bytes(v);
                n.sdo_busy = false;
                if let Some((index, expected)) = n.monitor.take() {
                    let node = n.node;
                    self.limit_checks += 1;
                    if value & 0xFFFF != expected & 0xFFFF {
                        self.stop(
                            StopReason::LimitChanged {
                                node,
                                index,
                                expected,
                                read: value,
                            },
                            now_us,
                        );
                    }
                    return;
                }
                let step = n.current_step();
                if let Some(st) = step {
                    let (index, sub) = st.object();
                    n.remember(index, sub, value);
                }
                match step {
                    Some(SdoStep::Read { index, sub }) => match (index, sub) {
                        (comm::DEVICE_TYPE, 0) => {
                            let profile = value & 0xFFFF;
                            let ok = if n.is_drive {
                                profile == u32::from(self.cfg.drive_profile.device_profile)
                            } else {
                                // CiA 404, or 0 (no standard profile: many sensors).
                                if value == 0 {
                                    n.note(NodeNote::DeviceTypeZero);
                                }
                                profile == rig_profile::DEVICE_TYPE_FORCE_SENSOR & 0xFFFF
                                    || value == 0
                            };
                            if !ok {
                                let node = n.node;
                                self.fail_node(
                                    idx,
                                    StopReason::WrongDeviceType {
                                        node,
                                        device_type: value,
                                    },
                                    now_us,
                                );
                                return;
                            }
                        }
                        (comm::IDENTITY, sub @ 1..=4) => {
                            let node = n.node;
                            let expected = self
                                .cfg
                                .drive_profile
                                .identity(node)
                                .and_then(|i| i.subs[usize::from(sub - 1)]);
                            let source = self
                                .cfg
                                .drive_profile
                                .identity(node)
                                .map_or(super::IdentitySource::ProfileFile, |i| i.source);
                            if let Some(expected) = expected.filter(|e| *e != value) {
                                self.fail_node(
                                    idx,
                                    StopReason::IdentityMismatch {
                                        node,
                                        sub,
                                        expected,
                                        read: value,
                                        source,
                                    },
                                    now_us,
                                );
                                return;
                            }
                        }
                        (obj::MODES_OF_OPERATION_DISPLAY, 0) => {
                            let mode = i8::from(self.cfg.mode);
                            let display = value as u8 as i8;
                            if display != mode {
                                let node = n.node;
                                self.fail_node(
                                    idx,
                                    StopReason::ModeNotAccepted {
                                        node,
                                        mode,
                                        display,
                                    },
                                    now_us,
                                );
                                return;
                            }
                        }
                        _ => {}
                    },
                    Some(SdoStep::Probe {
                        index: OBJ_PLANT_TIMING,
                        sub,
                    }) => {
                        if let Some(t) = timing {
                            let node = n.node;
                            let target_mode = u32::from(t.lockstep);
                            if sub == 1 {
                                let mode = (value & 0xFF) as u8;
                                n.plant_mode = Some(mode);
                                if mode > 1 {
                                    n.timing_check = TimingCheck::Unknown;
                                } else if u32::from(mode) != target_mode {
                                    self.stop(
                                        StopReason::ConfigMismatch {
                                            node,
                                            what: ConfigItem::TimingMode,
                                            plant: u32::from(mode),
                                            target: target_mode,
                                        },
                                        now_us,
                                    );
                                    return;
                                } else {
                                    n.timing_check = TimingCheck::Ok;
                                }
                            } else {
                                n.plant_period_us = Some(value);
                                if t.lockstep && n.plant_mode == Some(1) {
                                    if value == 0 || value == u32::MAX {
                                        n.timing_check = TimingCheck::Unknown;
                                    } else if value != t.period_us {
                                        self.stop(
                                            StopReason::ConfigMismatch {
                                                node,
                                                what: ConfigItem::LockstepPeriod,
                                                plant: value,
                                                target: t.period_us,
                                            },
                                            now_us,
                                        );
                                        return;
                                    }
                                }
                            }
                        }
                    }
                    Some(SdoStep::Verify {
                        index,
                        sub,
                        expected,
                        len,
                    }) => {
                        let mask = if len >= 4 {
                            u32::MAX
                        } else {
                            (1u32 << (8 * u32::from(len))) - 1
                        };
                        if value & mask != expected & mask {
                            let node = n.node;
                            self.fail_node(
                                idx,
                                StopReason::VerifyMismatch {
                                    node,
                                    index,
                                    sub,
                                    written: expected,
                                    read: value,
                                },
                                now_us,
                            );
                            return;
                        }
                    }
                    _ => {}
                }
                n.step += 1;
                n.restart_if_pending();
            }
            SdoClientEvent::DownloadDone => {
                n.step += 1;
                n.sdo_busy = false;
                n.restart_if_pending();
            }
            SdoClientEvent::Aborted(abort) | SdoClientEvent::Failed { abort, .. } => {
                if let SdoClientEvent::Failed { send, .. } = event {
                    out.push(send);
                }
                let step = if n.monitor.is_none() {
                    n.current_step()
                } else {
                    None
                };
                let aborted = matches!(event, SdoClientEvent::Aborted(_));
                if let (true, Some(SdoStep::Probe { index, .. })) = (aborted, step) {
                    // The object does not exist on this node: skip it (checks that need it
                    // use a fallback or refuse).
                    if index == OBJ_PLANT_TIMING && n.timing_check == TimingCheck::NotChecked {
                        n.timing_check = TimingCheck::Absent;
                    }
                    n.sdo_busy = false;
                    n.step += 1;
                    n.restart_if_pending();
                    return;
                }
                let skip = |need: Need| match need {
                    Need::Required | Need::Dcf => false,
                    Need::IfPresent => is_absent(abort.code()),
                    Need::BestEffort => true,
                };
                if let (
                    true,
                    Some(SdoStep::Write {
                        index,
                        sub,
                        optional,
                        ..
                    }),
                ) = (aborted, step)
                {
                    if skip(optional) {
                        // An optional object this node does not have: skipped with its Verify.
                        n.note(NodeNote::Skipped(index, sub, abort.code()));
                        n.sdo_busy = false;
                        n.step += 1;
                        if let Some(SdoStep::Verify {
                            index: i, sub: s, ..
                        }) = n.current_step()
                        {
                            if (i, s) == (index, sub) {
                                n.step += 1;
                            }
                        }
                        n.restart_if_pending();
                        return;
                    }
                }
                if let (
                    true,
                    Some(SdoStep::Write {
                        index,
                        sub,
                        value,
                        optional: Need::Dcf,
                        ..
                    }),
                ) = (aborted, step)
                {
                    let n = &mut self.nodes[idx];
                    n.sdo_busy = false;
                    let node = n.node;
                    self.fail_node(
                        idx,
                        StopReason::DcfRefused {
                            node,
                            index,
                            sub,
                            value: u32::from_le_bytes(value),
                            abort_code: abort.code(),
                        },
                        now_us,
                    );
                    return;
                }
                if let (
                    true,
                    Some(SdoStep::Write {
                        index, sub, value, ..
                    }),
                ) = (aborted, step)
                {
                    // A mapping entry naming an object the node does not have: an optional
                    // feedback entry is dropped, anything else the run needs is refused
                    // naming the object (not only the mapping sub-index).
                    let code = abort.code();
                    let entry = MapEntry::decode(u32::from_le_bytes(value));
                    // An optional entry the drive lacks or cannot map is left out.
                    if (is_absent(code) || code == SdoAbort::NOT_MAPPABLE.0)
                        && is_mapping_index(index)
                        && (1..=8).contains(&sub)
                        && self.drop_optional_entry(idx, index, entry, code)
                    {
                        return;
                    }
                    if is_absent(code)
                        && is_mapping_index(index)
                        && (1..=8).contains(&sub)
                        && needed_object(entry.index)
                    {
                        let n = &mut self.nodes[idx];
                        n.sdo_busy = false;
                        let node = n.node;
                        self.fail_node(
                            idx,
                            StopReason::MissingObject {
                                node,
                                index: entry.index,
                                sub: entry.sub,
                                mapping: index,
                                map_sub: sub,
                                abort_code: abort.code(),
                            },
                            now_us,
                        );
                        return;
                    }
                }
                self.sdo_failed(idx, abort, now_us);
            }
        }
    }
}

/// 0x1600..0x17FF (RPDO) or 0x1A00..0x1BFF (TPDO) mapping parameters.
pub(super) fn is_mapping_index(index: u16) -> bool {
    (0x1600..=0x17FF).contains(&index) || (0x1A00..=0x1BFF).contains(&index)
}

/// Feedback entries of TPDO1 the run can do without (current and torque actual values).
pub(super) fn optional_feedback(index: u16) -> bool {
    index == obj::CURRENT_ACTUAL || index == obj::TORQUE_ACTUAL
}

/// Objects the run needs when mapped (a drive without one is refused naming it; any other
/// mapped object a profile file names fails as that mapping's SDO abort).
pub(super) fn needed_object(index: u16) -> bool {
    matches!(
        index,
        obj::CONTROLWORD
            | obj::STATUSWORD
            | obj::POSITION_ACTUAL
            | obj::POSITION_INTERNAL
            | obj::TARGET_POSITION
            | obj::TARGET_VELOCITY
            | obj::TARGET_TORQUE
            | obj::MODES_OF_OPERATION
    )
}

/// RPDO entries the run can do without (the controller's feed-forwards).
pub(super) fn optional_command(index: u16) -> bool {
    index == pdo::OBJ_TORQUE_OFFSET || index == pdo::OBJ_VELOCITY_OFFSET
}

/// `map` without `entry` (RT-safe).
fn without(map: &PdoMap, entry: MapEntry) -> Option<PdoMap> {
    let mut kept = [MapEntry::default(); pdo::MAX_ENTRIES];
    let mut len = 0;
    for e in map.entries().iter().filter(|e| **e != entry) {
        kept[len] = *e;
        len += 1;
    }
    PdoMap::new(&kept[..len]).ok()
}

impl Master {
    /// Node `idx` refused mapping entry `entry` as an object it does not have: when the
    /// entry is optional (TPDO1 feedback 0x6078 / 0x6077, an RPDO feed-forward 0x60B1 /
    /// 0x60B2), it is left out of the mapping (a warning), the remaining steps are rebuilt
    /// for the shorter mapping (the steps done so far are the same in both: the entries
    /// before it are unchanged, an RPDO2 left empty stays invalid) and the configuration goes
    /// on; false otherwise. RT-safe (fixed-size arrays only).
    fn drop_optional_entry(
        &mut self,
        idx: usize,
        map_index: u16,
        entry: MapEntry,
        code: u32,
    ) -> bool {
        let n = &mut self.nodes[idx];
        if !n.is_drive || !self.cfg.drive_profile.write_pdos {
            return false;
        }
        let mut maps = n.maps;
        let note = match map_index {
            obj::TPDO1_MAPPING if optional_feedback(entry.index) => {
                let Some(m) = without(&maps.tpdo1, entry) else {
                    return false;
                };
                maps.tpdo1 = m;
                NodeNote::FeedbackDropped(entry.index, code)
            }
            obj::RPDO1_MAPPING if optional_command(entry.index) => {
                let Some(m) = without(&maps.rpdo1, entry) else {
                    return false;
                };
                maps.rpdo1 = m;
                NodeNote::OffsetDropped(entry.index, code)
            }
            i if i == obj::RPDO1_MAPPING + 1 && optional_command(entry.index) => {
                let Some(m) = maps.rpdo2.and_then(|m| without(&m, entry)) else {
                    return false;
                };
                maps.rpdo2 = Some(m);
                NodeNote::OffsetDropped(entry.index, code)
            }
            _ => return false,
        };
        n.maps = maps;
        n.steps = config_steps(n.node, true, &self.cfg, &maps);
        n.note(note);
        n.sdo_busy = false;
        n.restart_if_pending();
        true
    }
}

/// The SDO steps of node `node`'s configuration, in order: device type, the plant's timing,
/// heartbeat, modes, scaling, the PDOs (written the CiA 301 way, or read back), SYNC, and for
/// drives the supervision of the master and the limits, written and then read back.
///
/// `maps` are the drive's mappings to write ([`PlannedMaps`]; `Master::drop_optional_entry`
/// rebuilds the steps with fewer entries, the steps before the dropped entry the same).
pub(super) fn config_steps(
    node: u8,
    is_drive: bool,
    cfg: &MasterConfig,
    maps: &PlannedMaps,
) -> [Option<SdoStep>; MAX_STEPS] {
    let n16 = u16::from(node);
    let hb = cfg.heartbeat_ms.to_le_bytes();
    let mut steps: [Option<SdoStep>; MAX_STEPS] = [None; MAX_STEPS];
    let mut n = 0;
    let mut add = |s: SdoStep| {
        if n < MAX_STEPS {
            steps[n] = Some(s);
            n += 1;
        }
    };
    let write = |index: u16, sub: u8, v: u32, len: u8, optional: bool| SdoStep::Write {
        index,
        sub,
        value: v.to_le_bytes(),
        len,
        optional: if optional {
            Need::IfPresent
        } else {
            Need::Required
        },
    };
    let verify = |index: u16, sub: u8, expected: u32, len: u8| SdoStep::Verify {
        index,
        sub,
        expected,
        len,
    };
    add(SdoStep::Read {
        index: comm::DEVICE_TYPE,
        sub: 0,
    });
    // CiA 302-style: the identity the profile file expects, before anything is written.
    if let Some(id) = cfg.drive_profile.identity(node) {
        for (k, v) in id.subs.iter().enumerate() {
            if v.is_some() {
                add(SdoStep::Read {
                    index: comm::IDENTITY,
                    sub: k as u8 + 1,
                });
            }
        }
    }
    if is_drive && cfg.timing.is_some() {
        // Timing of the plant first: a mismatch refuses before anything is written.
        for sub in [1, 2] {
            add(SdoStep::Probe {
                index: OBJ_PLANT_TIMING,
                sub,
            });
        }
    }
    if is_drive {
        // The drive's state as found, before anything is written: a drive left in FAULT is
        // named with its 0x603F and 0x1003 history, an enabled one is not touched.
        for (index, sub) in [
            (obj::STATUSWORD, 0),
            (OBJ_ERROR_CODE, 0),
            (OBJ_ERROR_HISTORY, 0),
        ] {
            add(SdoStep::Probe { index, sub });
        }
        for sub in 1..=ERROR_HISTORY_READ {
            add(SdoStep::Probe {
                index: OBJ_ERROR_HISTORY,
                sub,
            });
        }
        add(SdoStep::Check(Check::DriveState));
    }
    // The node's DCF: its values in the CiA 301 order (dcf::plan), then read back; before
    // target-rt's own configuration, which wins for the objects it writes itself.
    if let Some(d) = cfg.dcf.iter().find(|d| d.node == node) {
        for w in &d.writes {
            add(SdoStep::Write {
                index: w.index,
                sub: w.sub,
                value: w.value.to_le_bytes(),
                len: w.len,
                optional: Need::Dcf,
            });
        }
        for w in d.writes.iter().filter(|w| w.verify) {
            add(verify(w.index, w.sub, w.value, w.len));
        }
    }
    add(write(
        comm::PRODUCER_HEARTBEAT,
        0,
        u32::from_le_bytes([hb[0], hb[1], 0, 0]),
        2,
        false,
    ));
    // The CiA 301 PDO sequence: invalid, sub 0 = 0, entries, sub 0 = n, type, valid.
    let pdo_sequence = |add: &mut dyn FnMut(SdoStep),
                        comm: u16,
                        map_index: u16,
                        cob: u32,
                        map: &PdoMap,
                        tpdo: bool| {
        let valid = if tpdo { COB_ID_NO_RTR | cob } else { cob };
        add(write(comm, 1, COB_ID_INVALID | valid, 4, false));
        add(write(map_index, 0, 0, 1, false));
        if map.entries().is_empty() {
            // Every entry dropped: the PDO stays invalid.
            return;
        }
        for (k, e) in map.entries().iter().enumerate() {
            add(write(map_index, k as u8 + 1, e.encode(), 4, false));
        }
        add(write(map_index, 0, map.entries().len() as u32, 1, false));
        add(write(comm, 2, 1, 1, false));
        add(write(comm, 1, valid, 4, false));
        add(verify(map_index, 0, map.entries().len() as u32, 1));
        for (k, e) in map.entries().iter().enumerate() {
            add(verify(map_index, k as u8 + 1, e.encode(), 4));
        }
        add(verify(comm, 2, 1, 1));
    };
    let read_back = |add: &mut dyn FnMut(SdoStep), comm: u16, map_index: u16| {
        add(SdoStep::Read {
            index: comm,
            sub: 1,
        });
        add(SdoStep::Read {
            index: map_index,
            sub: 0,
        });
        for sub in 1..=pdo::MAX_ENTRIES as u8 {
            add(SdoStep::Probe {
                index: map_index,
                sub,
            });
        }
    };
    if is_drive {
        let p = &cfg.drive_profile;
        let mode = i8::from(cfg.mode);
        add(SdoStep::Probe {
            index: obj::SUPPORTED_DRIVE_MODES,
            sub: 0,
        });
        add(SdoStep::Check(Check::Modes));
        add(write(
            obj::MODES_OF_OPERATION,
            0,
            u32::from(mode as u8),
            1,
            false,
        ));
        add(SdoStep::Read {
            index: obj::MODES_OF_OPERATION_DISPLAY,
            sub: 0,
        });
        for (index, sub) in [
            (obj::MOTOR_RATED_CURRENT, 0),
            (obj::MOTOR_RATED_TORQUE, 0),
            (obj::POSITION_ENCODER_RESOLUTION, 1),
            (obj::POSITION_ENCODER_RESOLUTION, 2),
            (obj::GEAR_RATIO, 1),
            (obj::GEAR_RATIO, 2),
            (obj::FEED_CONSTANT, 1),
            (obj::FEED_CONSTANT, 2),
        ] {
            add(SdoStep::Probe { index, sub });
        }
        if p.write_pdos {
            pdo_sequence(
                &mut add,
                obj::TPDO1_COMM,
                obj::TPDO1_MAPPING,
                u32::from(cob::TPDO_BASE[0] + n16),
                &maps.tpdo1,
                true,
            );
            pdo_sequence(
                &mut add,
                obj::RPDO1_COMM,
                obj::RPDO1_MAPPING,
                u32::from(cob::RPDO_BASE[0] + n16),
                &maps.rpdo1,
                false,
            );
            if let Some(m) = maps.rpdo2 {
                pdo_sequence(
                    &mut add,
                    obj::RPDO1_COMM + 1,
                    obj::RPDO1_MAPPING + 1,
                    u32::from(cob::RPDO_BASE[1] + n16),
                    &m,
                    false,
                );
            }
            // Unused TPDOs off: their traffic is not the master's feedback.
            for k in 1..4u16 {
                let cob = u32::from(cob::TPDO_BASE[usize::from(k)] + n16);
                add(SdoStep::Write {
                    index: obj::TPDO1_COMM + k,
                    sub: 1,
                    value: (COB_ID_INVALID | COB_ID_NO_RTR | cob).to_le_bytes(),
                    len: 4,
                    optional: Need::BestEffort,
                });
            }
        } else {
            read_back(&mut add, obj::TPDO1_COMM, obj::TPDO1_MAPPING);
            read_back(&mut add, obj::RPDO1_COMM, obj::RPDO1_MAPPING);
        }
        add(SdoStep::Check(Check::DriveMaps));
        add(SdoStep::Check(Check::DriveUnits));
    } else {
        let p = &cfg.sensor_profile;
        match &p.tpdo1 {
            Some(map) => pdo_sequence(
                &mut add,
                obj::TPDO1_COMM,
                obj::TPDO1_MAPPING,
                u32::from(cob::TPDO_BASE[0] + n16),
                map,
                true,
            ),
            None => {
                read_back(&mut add, obj::TPDO1_COMM, obj::TPDO1_MAPPING);
                // Every SYNC (an event-driven sensor would answer when it likes); a sensor
                // that refuses keeps its own type (a warning).
                add(SdoStep::Write {
                    index: obj::TPDO1_COMM,
                    sub: 2,
                    value: [1, 0, 0, 0],
                    len: 1,
                    optional: Need::BestEffort,
                });
            }
        }
        add(SdoStep::Check(Check::SensorMap));
        for index in [obj::AI_PHYSICAL_UNIT, obj::AI_DECIMAL_DIGITS] {
            for sub in 1..=3 {
                add(SdoStep::Probe { index, sub });
            }
        }
        add(SdoStep::Check(Check::SensorScaling));
    }
    // SYNC: the counter (0x1019, written while 0x1006 is still 0 after the reset), then
    // the period.
    add(write(
        comm::SYNC_COUNTER_OVERFLOW,
        0,
        u32::from(cfg.sync_counter_overflow),
        1,
        true,
    ));
    add(verify(
        comm::SYNC_COUNTER_OVERFLOW,
        0,
        u32::from(cfg.sync_counter_overflow),
        1,
    ));
    if is_drive {
        // Supervision of the master and the limits: written, then read back.
        let supervision: [(u16, u8, u32, u8, bool); 7] = [
            (
                comm::CONSUMER_HEARTBEAT,
                1,
                (u32::from(cfg.master_node) << 16) | u32::from(cfg.consumer_time_ms),
                4,
                true,
            ),
            // Absent (e.g. the ZeroErr file): the drive's own reaction is unknown (a warning).
            (
                obj::ABORT_CONNECTION_OPTION,
                0,
                u32::from(cfg.abort_connection_option as u16),
                2,
                true,
            ),
            // The SYNC timeout before the period that arms SYNC supervision (else the
            // drive supervises 1.5 x 0x1006 until 0x2120 comes).
            (
                rig_canopen::objects::SYNC_TIMEOUT,
                0,
                cfg.sync_timeout_us,
                if cfg.sync_timeout_us == 0 { 0 } else { 4 },
                true,
            ),
            // Absent (e.g. the maxon EPOS4 file): no SYNC supervision in the drive; the
            // heartbeat and the RPDO deadline remain (a warning says so).
            (comm::COMMUNICATION_CYCLE_PERIOD, 0, cfg.period_us, 4, true),
            // Not configured (0): leave the drive's own value.
            (
                obj::RPDO1_COMM,
                5,
                u32::from(cfg.rpdo_deadline_ms),
                if cfg.rpdo_deadline_ms == 0 { 0 } else { 2 },
                true,
            ),
            // Absent: the drive's own limit applies (a warning).
            (
                obj::MAX_TORQUE,
                0,
                u32::from(cfg.max_torque_permille),
                2,
                true,
            ),
            (
                obj::MAX_CURRENT,
                0,
                u32::from(cfg.max_current_permille),
                2,
                true,
            ),
        ];
        // All written, then all read back (a write skipped as absent skips its Verify).
        for &(index, sub, v, len, optional) in supervision.iter().filter(|e| e.3 > 0) {
            add(write(index, sub, v, len, optional));
        }
        for &(index, sub, v, len, _) in supervision.iter().filter(|e| e.3 > 0) {
            add(verify(index, sub, v, len));
        }
        add(SdoStep::Check(Check::Supervision));
        if let Some((v, idx)) = interpolation_period(cfg.period_us) {
            add(write(
                obj::INTERPOLATION_TIME_PERIOD,
                1,
                u32::from(v),
                1,
                true,
            ));
            add(write(
                obj::INTERPOLATION_TIME_PERIOD,
                2,
                u32::from(idx as u8),
                1,
                true,
            ));
        }
    }
    // The sensor's 0x1006 is left alone: with it a sensor would supervise SYNC with its
    // own reaction (0x1029), which target-rt does not configure for it.
    steps
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_period_is_value_and_index() {
        assert_eq!(interpolation_period(1000), Some((1, -3)));
        assert_eq!(interpolation_period(500), Some((5, -4)));
        assert_eq!(interpolation_period(250), Some((25, -5)));
        assert_eq!(interpolation_period(1234), None);
    }
}
