//! The CANopen master, sans-I/O: brings the nodes up (NMT reset, boot-up, SDO configuration,
//! NMT start), runs the CiA 402 enable sequence, produces SYNC and the command RPDOs every
//! cycle, consumes feedback TPDOs, heartbeats and EMCY, and detects lost feedback.
//!
//! Time comes in as `now_us`; frames go out through an [`Outbox`]. Nothing here allocates after
//! construction, so every cycle method is RT-safe.

use rig_can::CanFrame;
use rig_canopen::heartbeat::{HeartbeatConsumer, HeartbeatProducer};
use rig_canopen::nmt::{encode_nmt, NmtCommand, NmtState};
use rig_canopen::sdo::{SdoClient, SdoClientEvent};
use rig_canopen::sync::SyncProducer;
use rig_canopen::{classify, CobFunction, NodeId};
use rig_cia402::{EnableSequencer, ModeOfOperation, PowerState};
use rig_profile::{DriveRpdo1, DriveTpdo1};

use rig_can::Outbox;

pub mod pdo;
pub mod profile;

use pdo::{DriveCommandRaw, DriveRpdoLayout, DriveTpdoLayout, MapEntry, PdoMap, SensorTpdoLayout};
pub use profile::{DriveProfile, SensorProfile};

/// Most drives the master handles.
pub const MAX_DRIVES: usize = 3;

/// Static configuration of the master.
#[derive(Debug, Clone)]
pub struct MasterConfig {
    /// Drive node ids, one per axis.
    pub drives: Vec<u8>,
    /// Force sensor node id, if the rig has one.
    pub sensor: Option<u8>,
    /// Heartbeat producer time written to each node (ms).
    pub heartbeat_ms: u16,
    /// Heartbeat consumer timeout (ms); 0 disables heartbeat supervision.
    pub heartbeat_timeout_ms: u16,
    /// Consecutive cycles without a drive's TPDO after which feedback counts as lost.
    pub feedback_loss_cycles: u32,
    /// How long to wait for boot-ups after the NMT reset (us).
    pub boot_timeout_us: u64,
    /// How long to wait for operation enabled after NMT start (us).
    pub enable_timeout_us: u64,
    /// Fault reset edges the enable sequence sends a drive before it reports the fault as
    /// persistent ([`StopReason::FaultPersists`]) instead of resetting on.
    pub max_fault_resets: u32,
    /// Mode written to 0x6060.
    pub mode: ModeOfOperation,
    /// Node id of the master's own heartbeat (0x700 + id), produced from the first cycle on.
    pub master_node: u8,
    /// Period of the master's heartbeat (ms), on the cycle's time base; 0 = none.
    pub master_heartbeat_ms: u16,
    /// Consumer time (ms) written to each drive's 0x1016 sub1 for the master's heartbeat.
    pub consumer_time_ms: u16,
    /// 0x6007 abort connection option code written to each drive (0 none, 1 fault,
    /// 2 disable voltage, 3 quick stop).
    pub abort_connection_option: i16,
    /// Cycle period (us), written to each drive's 0x1006 (SYNC supervision).
    pub period_us: u32,
    /// RPDO1 deadline (0x1400 sub5 event timer, ms) written to each drive; 0 = not written.
    pub rpdo_deadline_ms: u16,
    /// SYNC timeout (us) written to each drive's 0x2120 (plant-emulator's manufacturer
    /// object); 0 = not written.
    pub sync_timeout_us: u32,
    /// 0x6072 max torque (per mille of rated torque) written, verified, and re-read while running.
    pub max_torque_permille: u16,
    /// 0x6073 max current (per mille of rated current) written, verified, and re-read.
    pub max_current_permille: u16,
    /// Longest wait for the drives to reach a safe state after a quick stop (us) before
    /// disable voltage is commanded anyway.
    pub quick_stop_timeout_us: u64,
    /// Interval (us) between two SDO re-reads of the limits 0x6072 / 0x6073 while running
    /// (round-robin over drives and objects); 0 = off.
    pub limit_check_interval_us: u64,
    /// What each class of foreign traffic does (stop or warn).
    pub intruder_policy: IntruderPolicy,
    /// This process's timing, checked against the plant's 0x2130 at bring-up and, in
    /// lockstep, against the plant's heartbeat rate while running; `None` = not checked.
    pub timing: Option<TimingConfig>,
    /// What the drives map and the scaling fallbacks (the profile file).
    pub drive_profile: DriveProfile,
    /// How the force sensor is read (the profile file).
    pub sensor_profile: SensorProfile,
    /// Timeout of one SDO transfer during bring-up (us).
    pub sdo_timeout_us: u64,
    /// Supervise heartbeats on the wall clock ([`Master::set_wall_clock_us`]) instead of the
    /// cycle's time base: for real drives in lockstep, whose heartbeats run on their own clock.
    pub heartbeat_wall_clock: bool,
    /// EMCY error classes (bit k = codes 0xk000..0xkFFF) that stop the run as a fault; the
    /// others are warnings (logged, reported); a fault in the statusword (bit 3) always stops.
    pub emcy_fault_classes: u16,
    /// SYNC counter overflow written to each node's 0x1019 (2..=240), or 0: SYNC without a
    /// counter and 0x1019 written 0.
    pub sync_counter_overflow: u8,
}

/// Default EMCY fault classes: generic 0x1, current 0x2, device hardware 0x5, software 0x6,
/// additional modules 0x7, monitoring 0x8, external 0x9. Warnings: voltage 0x3, temperature
/// 0x4, additional functions 0xF, and 0xFFxx device specific (class 0xF).
pub const DEFAULT_EMCY_FAULT_CLASSES: u16 =
    (1 << 1) | (1 << 2) | (1 << 5) | (1 << 6) | (1 << 7) | (1 << 8) | (1 << 9);

/// True when EMCY `code` belongs to a class in `classes`. RT-safe.
pub fn emcy_is_fault(code: u16, classes: u16) -> bool {
    code != 0 && classes & (1 << (code >> 12)) != 0
}

/// The timing target-rt runs with, for the configuration check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimingConfig {
    /// Lockstep (one plant period per SYNC) rather than realtime.
    pub lockstep: bool,
    /// The cycle period (us): in lockstep the plant's period must be the same.
    pub period_us: u32,
}

/// plant-emulator's manufacturer object with its timing (read-only): sub1 mode (0 realtime,
/// 1 lockstep, [`TIMING_MODE_UNKNOWN`] not filled in), sub2 lockstep period in us (0 unknown).
pub const OBJ_PLANT_TIMING: u16 = 0x2130;
/// 0x2130:1 before the plant filled it in: the check is skipped with a warning.
pub const TIMING_MODE_UNKNOWN: u8 = 0xFF;

/// What the master does on one class of foreign traffic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IntruderAction {
    /// Controlled stop naming the COB-ID (the default: the bus is the master's alone).
    #[default]
    Stop,
    /// Count it, report it (the run report's `intruders` and `warnings`), keep running.
    Warn,
}

impl IntruderAction {
    /// `stop` / `warn`.
    pub fn name(self) -> &'static str {
        match self {
            IntruderAction::Stop => "stop",
            IntruderAction::Warn => "warn",
        }
    }
    /// From `stop` / `warn`.
    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "stop" => Some(IntruderAction::Stop),
            "warn" => Some(IntruderAction::Warn),
            _ => None,
        }
    }
}

/// Per class of foreign traffic, stop or warn (parameters `intruder_rpdo`, `intruder_sync`,
/// `intruder_nmt`, `intruder_sdo`, `intruder_duplicate`). A drive that resets or leaves
/// OPERATIONAL under the master always stops: it has lost its configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct IntruderPolicy {
    /// RPDOs (0x200/0x300/0x400/0x500 + n) to one of the master's nodes: another master.
    pub rpdo: IntruderAction,
    /// SYNC (0x080) from someone else: a second SYNC producer.
    pub sync: IntruderAction,
    /// NMT commands (0x000) from someone else.
    pub nmt: IntruderAction,
    /// SDO requests (0x600 + n) to the master's nodes from another SDO client.
    pub sdo: IntruderAction,
    /// Two devices answering for one node id (two TPDO1 for one SYNC, two SDO responses to
    /// one request), or the master's own heartbeat id (0x77F) from someone else.
    pub duplicate: IntruderAction,
}

/// How often one kind of foreign frame was seen, and the first one.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct IntruderCount {
    pub count: u64,
    pub first_cob_id: Option<u16>,
    /// Master cycle of the first one.
    pub first_cycle: Option<u64>,
}

impl IntruderCount {
    fn note(&mut self, cob_id: u16, cycle: u64) {
        self.count += 1;
        if self.first_cob_id.is_none() {
            self.first_cob_id = Some(cob_id);
            self.first_cycle = Some(cycle);
        }
    }
}

/// Foreign and duplicate traffic seen on the bus (the report's `intruders`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct IntruderCounts {
    pub foreign_rpdo: IntruderCount,
    pub foreign_sync: IntruderCount,
    pub foreign_nmt: IntruderCount,
    pub foreign_sdo: IntruderCount,
    pub duplicate_tpdo: IntruderCount,
    pub duplicate_sdo_response: IntruderCount,
    pub foreign_master_heartbeat: IntruderCount,
    /// Boot-ups while waiting for boot-up beyond one per node (after the NMT reset).
    pub duplicate_bootups: u64,
}

/// What the bring-up configuration check compares.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ConfigItem {
    /// 0x2130:1, 0 realtime / 1 lockstep.
    TimingMode,
    /// 0x2130:2, the plant's lockstep period (us) against target-rt's period.
    LockstepPeriod,
    /// Lockstep: the plant's heartbeat interval measured on target-rt's time base (us; 0 =
    /// none within the consumer timeout) against the 0x1017 written (us).
    HeartbeatTimeBase,
}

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

fn mode_name(lockstep: u32) -> &'static str {
    match lockstep {
        0 => "realtime",
        1 => "lockstep",
        _ => "unknown",
    }
}

fn nmt_command_name(cs: u8) -> &'static str {
    match cs {
        0x01 => "start",
        0x02 => "stop",
        0x80 => "enter pre-operational",
        0x81 => "reset node",
        0x82 => "reset communication",
        _ => "unknown command",
    }
}

fn nmt_state_name(state: u8) -> &'static str {
    match state {
        0x00 => "BOOT-UP",
        0x04 => "STOPPED",
        0x05 => "OPERATIONAL",
        0x7F => "PRE-OPERATIONAL",
        _ => "an unknown state",
    }
}

/// Configuration restarts a node may cause by booting again during bring-up.
const MAX_CONFIG_RESTARTS: u8 = 3;

/// 0x1400 sub5 deadline (ms) for `periods` cycles of `period_us`, rounded up, at least 1 ms.
pub fn rpdo_deadline_ms(period_us: u64, periods: u32) -> u16 {
    let us = period_us.saturating_mul(u64::from(periods));
    u16::try_from(us.div_ceil(1000).max(1)).unwrap_or(u16::MAX)
}

/// Position change (counts per cycle) below which a drive counts as at rest.
const REST_COUNTS: i32 = 2;
/// Consecutive cycles at rest that end the wait for a quick-stopped drive.
const REST_CYCLES: u32 = 5;
/// EMCY codes kept per node for the report.
const EMCY_HISTORY: usize = 8;
/// Warning / error-reset EMCYs kept for the report.
const EMCY_LOG: usize = 16;
/// Realtime: cycles after NMT start, in units of `feedback_loss_cycles`, within which a node
/// must have sent its first feedback TPDO.
const FIRST_FEEDBACK_FACTOR: u32 = 10;
/// Lockstep: every SYNC is answered within its window, so a node silent for this many cycles
/// after NMT start will not answer (the first SYNC may precede the start).
const FIRST_FEEDBACK_LOCKSTEP_CYCLES: u32 = 3;

impl Default for MasterConfig {
    fn default() -> Self {
        Self {
            drives: vec![rig_profile::NODE_DRIVE_X, rig_profile::NODE_DRIVE_Y],
            sensor: Some(rig_profile::NODE_FORCE_SENSOR),
            heartbeat_ms: rig_profile::HEARTBEAT_MS,
            heartbeat_timeout_ms: 3 * rig_profile::HEARTBEAT_MS,
            feedback_loss_cycles: 10,
            boot_timeout_us: 3_000_000,
            enable_timeout_us: 2_000_000,
            max_fault_resets: 3,
            mode: ModeOfOperation::CyclicSyncTorque,
            master_node: rig_profile::NODE_MASTER,
            master_heartbeat_ms: rig_profile::MASTER_HEARTBEAT_MS,
            consumer_time_ms: rig_profile::MASTER_CONSUMER_TIME_MS,
            abort_connection_option: 3,
            period_us: 1000,
            rpdo_deadline_ms: rpdo_deadline_ms(1000, 12),
            sync_timeout_us: 12_000,
            max_torque_permille: 19_200,
            max_current_permille: 6_000,
            quick_stop_timeout_us: 500_000,
            limit_check_interval_us: 100_000,
            intruder_policy: IntruderPolicy::default(),
            timing: Some(TimingConfig {
                lockstep: false,
                period_us: 1000,
            }),
            drive_profile: DriveProfile::default(),
            sensor_profile: SensorProfile::default(),
            sdo_timeout_us: rig_canopen::sdo::DEFAULT_TIMEOUT_US,
            heartbeat_wall_clock: false,
            emcy_fault_classes: DEFAULT_EMCY_FAULT_CLASSES,
            sync_counter_overflow: rig_profile::SYNC_COUNTER_OVERFLOW,
        }
    }
}

/// Where the master is in bringing the rig up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// NMT reset communication sent; waiting for every node's boot-up.
    WaitBoot,
    /// SDO configuration of the nodes (pre-operational).
    Configure,
    /// NMT start sent; enabling the drives (CiA 402 sequence).
    Enable,
    /// Every drive in operation enabled: the control loop runs.
    Run,
    /// The drives were disabled after a fault or lost feedback; the run is over.
    Stopped,
}

/// Why the master stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum StopReason {
    BootTimeout {
        missing_node: u8,
    },
    SdoFailed {
        node: u8,
        index: u16,
        sub: u8,
        abort_code: u32,
    },
    WrongDeviceType {
        node: u8,
        device_type: u32,
    },
    EnableTimeout {
        node: u8,
    },
    /// A drive stayed in Fault through the bounded fault resets of the enable sequence.
    FaultPersists {
        node: u8,
        resets: u32,
        emcy_code: u16,
    },
    FeedbackLost {
        node: u8,
    },
    HeartbeatLost {
        node: u8,
    },
    DriveFault {
        node: u8,
        emcy_code: u16,
    },
    /// The run's bound (cycles / duration) or a stop request (HTTP, library caller).
    Requested,
    /// The application's controller failed (a step error, a non-finite command, or its step
    /// time over budget too often); the report's `controller.fault` says which.
    ControllerFault,
    /// SIGINT / SIGTERM (the signal number).
    Signal {
        signal: i32,
    },
    /// A value written during bring-up read back differently.
    VerifyMismatch {
        node: u8,
        index: u16,
        sub: u8,
        written: u32,
        read: u32,
    },
    /// A limit (0x6072 / 0x6073) re-read while running no longer has the value written.
    LimitChanged {
        node: u8,
        index: u16,
        expected: u32,
        read: u32,
    },
    /// The cycle thread woke `late_us` after its deadline, beyond the budget.
    CycleStall {
        late_us: u64,
        budget_us: u64,
    },
    /// `count` consecutive cycles overran their deadline.
    Overruns {
        count: u32,
    },
    /// An RPDO to one of the master's nodes that it did not send (its own are not echoed).
    ForeignRpdo {
        node: u8,
        cob_id: u16,
    },
    /// A SYNC (0x080) received: a second SYNC producer.
    ForeignSync {
        cob_id: u16,
    },
    /// An NMT command (0x000) received: another NMT master.
    ForeignNmt {
        command: u8,
        node: u8,
    },
    /// An SDO request (0x600 + n) to one of the master's nodes from another client.
    ForeignSdo {
        node: u8,
        cob_id: u16,
    },
    /// A second TPDO for one SYNC from one node: two devices answer for that node id.
    DuplicateTpdo {
        node: u8,
        cob_id: u16,
    },
    /// An SDO response while no request of the master was open: a second device answers.
    DuplicateSdoResponse {
        node: u8,
        cob_id: u16,
    },
    /// The master's own heartbeat id (0x700 + 0x7F) from someone else: a second master.
    ForeignMasterHeartbeat {
        cob_id: u16,
    },
    /// A boot-up of a node after it was booted and configuration had begun: it reset under
    /// the master and lost its configuration (or a second node with its id booted).
    NodeReset {
        node: u8,
        phase: Phase,
    },
    /// A node's heartbeat left OPERATIONAL after it had reported OPERATIONAL.
    NodeStateChanged {
        node: u8,
        state: u8,
    },
    /// The plant and target-rt disagree on their timing (mode, lockstep period, time base).
    ConfigMismatch {
        node: u8,
        what: ConfigItem,
        plant: u32,
        target: u32,
    },
    /// A feedback TPDO whose length is not that of its mapping.
    MalformedFeedback {
        node: u8,
        cob_id: u16,
        len: u8,
        expected: u8,
    },
    /// No feedback TPDO at all for `cycles` cycles after NMT start.
    NoFeedback {
        node: u8,
        cob_id: u16,
        cycles: u32,
    },
    /// A scaling object is missing and the profile file gives no value for it.
    UnknownScaling {
        node: u8,
        index: u16,
        sub: u8,
    },
    /// 0x6502 does not list the configured mode.
    ModeNotSupported {
        node: u8,
        mode: i8,
        supported: u32,
    },
    /// 0x6061 does not show the mode written to 0x6060.
    ModeNotAccepted {
        node: u8,
        mode: i8,
        display: i8,
    },
    /// A PDO mapping (written or read back) target-rt cannot use.
    BadMapping {
        node: u8,
        index: u16,
        what: &'static str,
    },
    /// A CiA 404 channel's physical unit (0x6131) is not newton.
    WrongUnit {
        node: u8,
        index: u16,
        sub: u8,
        unit: u32,
    },
}

/// CiA 303-2 unit code of the newton (0x6131 bits 16..23; bits 24..31 the decimal prefix).
pub const SI_NEWTON: u8 = 0x21;

/// Name of a signal number (for messages).
pub fn signal_name(signal: i32) -> &'static str {
    match signal {
        1 => "SIGHUP",
        2 => "SIGINT",
        3 => "SIGQUIT",
        15 => "SIGTERM",
        _ => "signal",
    }
}

/// Standard text of an EMCY error code (see [`rig_canopen::emcy::code_text`]). RT-safe.
pub fn emcy_text(code: u16) -> &'static str {
    rig_canopen::emcy::code_text(code)
}

fn scaling_object_name(index: u16) -> &'static str {
    match index {
        0x6075 => "motor rated current",
        0x6076 => "motor rated torque",
        0x608F => "position encoder resolution",
        0x6131 => "AI physical unit (CiA 404)",
        0x6132 => "AI decimal digits (CiA 404)",
        0x1A00 => "force sensor TPDO1 mapping",
        _ => "scaling object",
    }
}

fn scaling_profile_key(index: u16) -> &'static str {
    match index {
        0x6075 => "drive.rated_current_ma",
        0x6076 => "drive.rated_torque_mnm",
        0x608F => "drive.encoder_increments / drive.motor_revolutions",
        _ => "sensor.newton_per_unit",
    }
}

/// Name of a CiA 402 mode of operation.
pub fn mode_of_operation_name(mode: i8) -> &'static str {
    match mode {
        1 => "profile position",
        3 => "profile velocity",
        4 => "profile torque",
        6 => "homing",
        7 => "interpolated position",
        8 => "cyclic synchronous position",
        9 => "cyclic synchronous velocity",
        10 => "cyclic synchronous torque",
        _ => "unknown mode",
    }
}

fn sdo_text(code: u32) -> &'static str {
    rig_canopen::SdoAbort(code).text()
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            StopReason::BootTimeout { missing_node } => write!(
                f,
                "node {missing_node}: no boot-up (heartbeat 0x{:03X}) after the NMT reset",
                0x700 + u16::from(missing_node)
            ),
            StopReason::SdoFailed {
                node,
                index,
                sub,
                abort_code,
            } => write!(
                f,
                "node {node}: SDO transfer of object 0x{index:04X}:{sub:02X} failed with abort 0x{abort_code:08X} ({})",
                sdo_text(abort_code)
            ),
            StopReason::WrongDeviceType { node, device_type } => write!(
                f,
                "node {node}: device type 0x1000:00 is 0x{device_type:08X}: device profile {} (0x{:04X}) is not the one expected (CiA 402 drive 0x0192, CiA 404 sensor 0x0194 or 0, or the profile file's drive.device_profile)",
                device_type & 0xFFFF,
                device_type & 0xFFFF
            ),
            StopReason::MalformedFeedback {
                node,
                cob_id,
                len,
                expected,
            } => write!(
                f,
                "node {node}: feedback TPDO 0x{cob_id:03X} has {len} bytes, its mapping {expected}: the PDO mapping is not the one configured"
            ),
            StopReason::NoFeedback {
                node,
                cob_id,
                cycles,
            } => write!(
                f,
                "node {node}: no feedback TPDO 0x{cob_id:03X} in {cycles} cycles after NMT start (is the TPDO enabled, synchronous, and does the node accept this SYNC?)"
            ),
            StopReason::UnknownScaling { node, index, sub } => write!(
                f,
                "node {node}: object 0x{index:04X}:{sub:02X} ({}) is missing and the drive profile file gives no fallback ({}): refused before enable",
                scaling_object_name(index),
                scaling_profile_key(index)
            ),
            StopReason::ModeNotSupported {
                node,
                mode,
                supported,
            } => write!(
                f,
                "node {node}: mode {mode} ({}) is not among the supported drive modes 0x6502 = 0x{supported:08X}",
                mode_of_operation_name(mode)
            ),
            StopReason::ModeNotAccepted {
                node,
                mode,
                display,
            } => write!(
                f,
                "node {node}: wrote mode {mode} ({}) to 0x6060, but 0x6061 shows {display} ({})",
                mode_of_operation_name(mode),
                mode_of_operation_name(display)
            ),
            StopReason::WrongUnit {
                node,
                index,
                sub,
                unit,
            } => write!(
                f,
                "node {node}: 0x{index:04X}:{sub:02X} = 0x{unit:08X} is not newton (CiA 303-2 unit 0x{SI_NEWTON:02X} in bits 16..23): set sensor.newton_per_unit in the profile file"
            ),
            StopReason::BadMapping { node, index, what } => write!(
                f,
                "node {node}: PDO mapping 0x{index:04X}: {what}"
            ),
            StopReason::FaultPersists {
                node,
                resets,
                emcy_code,
            } => write!(
                f,
                "node {node}: still in FAULT after {resets} fault resets (last EMCY 0x{emcy_code:04X}, {})",
                emcy_text(emcy_code)
            ),
            StopReason::EnableTimeout { node } => write!(
                f,
                "node {node}: did not reach OPERATION ENABLED (statusword 0x6041) within the enable timeout (--enable-timeout-ms, default 2000 ms; a drive that needs longer, e.g. for a commutation search or its brake, needs a longer one)"
            ),
            StopReason::FeedbackLost { node } => write!(
                f,
                "node {node}: feedback TPDO1 (0x{:03X}, statusword 0x6041) lost",
                0x180 + u16::from(node)
            ),
            StopReason::HeartbeatLost { node } => write!(
                f,
                "node {node}: heartbeat (0x{:03X}, 0x1017) timed out",
                0x700 + u16::from(node)
            ),
            StopReason::DriveFault { node, emcy_code } => write!(
                f,
                "node {node}: drive left OPERATION ENABLED (statusword 0x6041), EMCY 0x{emcy_code:04X} ({})",
                emcy_text(emcy_code)
            ),
            StopReason::Requested => write!(f, "stop requested (run bound reached or stop command)"),
            StopReason::ControllerFault => write!(
                f,
                "the controller failed (step error, non-finite command or step time over budget; see the report's controller section)"
            ),
            StopReason::Signal { signal } => write!(
                f,
                "stop requested by {} (signal {signal})",
                signal_name(signal)
            ),
            StopReason::VerifyMismatch {
                node,
                index,
                sub,
                written,
                read,
            } => write!(
                f,
                "node {node}: object 0x{index:04X}:{sub:02X} read back 0x{read:X} ({read}) after writing 0x{written:X} ({written})"
            ),
            StopReason::LimitChanged {
                node,
                index,
                expected,
                read,
            } => write!(
                f,
                "node {node}: limit 0x{index:04X}:00 changed while running: {read}, configured {expected}"
            ),
            StopReason::CycleStall { late_us, budget_us } => write!(
                f,
                "cycle stalled: woke {late_us} us after its deadline (budget {budget_us} us)"
            ),
            StopReason::Overruns { count } => {
                write!(f, "{count} consecutive cycles overran their deadline")
            }
            StopReason::ForeignRpdo { node, cob_id } => write!(
                f,
                "foreign RPDO 0x{cob_id:03X} on the bus: another master is commanding node {node}"
            ),
            StopReason::ForeignSync { cob_id } => write!(
                f,
                "foreign SYNC 0x{cob_id:03X} on the bus: a second SYNC producer (another master?)"
            ),
            StopReason::ForeignNmt { command, node } => write!(
                f,
                "foreign NMT command 0x{command:02X} ({}) for node {node}{} on COB-ID 0x000: another NMT master is on the bus",
                nmt_command_name(command),
                if node == 0 { " (all nodes)" } else { "" }
            ),
            StopReason::ForeignSdo { node, cob_id } => write!(
                f,
                "foreign SDO request 0x{cob_id:03X} on the bus: another SDO client is accessing node {node}"
            ),
            StopReason::DuplicateTpdo { node, cob_id } => write!(
                f,
                "two TPDOs 0x{cob_id:03X} for one SYNC: a second device answers for node {node} (two plants on one bus?)"
            ),
            StopReason::DuplicateSdoResponse { node, cob_id } => write!(
                f,
                "SDO response 0x{cob_id:03X} without an open request: a second device answers for node {node} (two plants on one bus?)"
            ),
            StopReason::ForeignMasterHeartbeat { cob_id } => write!(
                f,
                "heartbeat 0x{cob_id:03X} of the master's own node id on the bus: a second master (another target-rt?)"
            ),
            StopReason::NodeReset { node, phase } => write!(
                f,
                "node {node}: boot-up (0x{:03X}) in phase {phase:?}: the node reset under the master and lost its configuration, or a second node answers for id {node}",
                0x700 + u16::from(node)
            ),
            StopReason::NodeStateChanged { node, state } => write!(
                f,
                "node {node}: heartbeat 0x{:03X} reports {} (0x{state:02X}) after OPERATIONAL: the node left OPERATIONAL under the master, or a second node answers for id {node}",
                0x700 + u16::from(node),
                nmt_state_name(state)
            ),
            StopReason::ConfigMismatch {
                node,
                what,
                plant,
                target,
            } => match what {
                ConfigItem::TimingMode => write!(
                    f,
                    "node {node}: timing mode differs: plant-emulator runs {}, target-rt {} (0x{OBJ_PLANT_TIMING:04X}:01): start both with the same --mode",
                    mode_name(plant),
                    mode_name(target)
                ),
                ConfigItem::LockstepPeriod => write!(
                    f,
                    "node {node}: lockstep period differs: plant-emulator {plant} us, target-rt {target} us (0x{OBJ_PLANT_TIMING:04X}:02): give both the same --period-us"
                ),
                ConfigItem::HeartbeatTimeBase if plant == 0 => write!(
                    f,
                    "node {node}: time base differs: no heartbeat 0x{:03X} within the consumer timeout of target-rt's lockstep time while its TPDOs arrive every cycle (0x1017 = {} ms): the plant's clock runs slower than target-rt's (plant in realtime, or a longer lockstep period?); check --mode and --period-us of both, or for a real drive (heartbeats on its own clock) use --heartbeat-clock wall",
                    0x700 + u16::from(node),
                    target / 1000
                ),
                ConfigItem::HeartbeatTimeBase => write!(
                    f,
                    "node {node}: time base differs: heartbeat 0x{:03X} every {} us of target-rt's lockstep time, 0x1017 = {} us (the plant's clock runs {:.2}x target-rt's): check --mode and --period-us of both, or for a real drive (heartbeats on its own clock) use --heartbeat-clock wall",
                    0x700 + u16::from(node),
                    plant,
                    target,
                    f64::from(target) / f64::from(plant.max(1))
                ),
            },
        }
    }
}

/// One SDO step of the configuration.
#[derive(Debug, Clone, Copy)]
enum SdoStep {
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
enum Need {
    /// Any abort refuses.
    Required,
    /// Skipped when the node does not have the object.
    IfPresent,
    /// Skipped on any abort (switching off PDOs the master does not use).
    BestEffort,
}

/// The evaluations between transfers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Check {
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
}

impl SdoStep {
    fn object(self) -> (u16, u8) {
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
        ModeOfOperation::CyclicSyncPosition => 0x607A,
        ModeOfOperation::CyclicSyncVelocity => 0x60FF,
        _ => return p.rpdo1,
    };
    if p.rpdo1 != DriveProfile::default().rpdo1 {
        return p.rpdo1;
    }
    PdoMap::new(&[
        MapEntry::new(0x6040, 0, 16),
        MapEntry::new(target, 0, 32),
        MapEntry::new(0x6060, 0, 8),
    ])
    .unwrap_or(p.rpdo1)
}

/// SDO aborts that mean "this object is not there" (an optional object is skipped).
fn is_absent(code: u32) -> bool {
    matches!(code, 0x0602_0000 | 0x0609_0011)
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
enum NodeNote {
    /// An optional object was skipped: (index, sub, abort code).
    Skipped(u16, u8, u32),
    /// A scaling fallback was used: the object that was missing.
    Fallback(u16),
    /// 0x6502 is missing: the mode was not checked against it.
    ModesUnchecked,
    /// The sensor's device type is 0 (no standard profile).
    DeviceTypeZero,
}

/// Notes kept per node.
const MAX_NOTES: usize = 12;
/// Values read during configuration kept per node.
const MAX_SEEN: usize = 64;

/// Most SDO steps of one node's configuration.
const MAX_STEPS: usize = 112;
/// SYNCs a node may be behind with its TPDO1, beyond `feedback_loss_cycles`, before a
/// further TPDO counts as a duplicate: a plant that stalls answers the SYNCs it missed in a
/// burst, and one that stalls longer is lost anyway.
const TPDO_CREDIT_SLACK: u32 = 2;

/// How a node was lost.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    /// Its feedback TPDO stopped (for `feedback_loss_cycles`).
    Feedback,
    /// Its heartbeat timed out.
    Heartbeat,
}

/// A node found lost, and when (master cycle count).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct LostNode {
    pub node: u8,
    pub kind: LossKind,
    pub cycle: u64,
}

/// Where a stop is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum StopStage {
    /// Not stopped.
    None,
    /// Quick stop commanded at `since_us`; waiting for the drives to be safe.
    QuickStop { since_us: u64 },
    /// Disable voltage commanded.
    Disable,
}

/// Units a drive reported during configuration (or the profile file's fallbacks).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DriveUnits {
    /// 0x6075, mA.
    pub rated_current_ma: u32,
    /// 0x6076, mN·m.
    pub rated_torque_mnm: u32,
    /// 0x608F:1, encoder increments per motor revolution.
    pub encoder_increments: u32,
    /// 0x608F:2, motor revolutions for those increments.
    pub motor_revolutions: u32,
    /// 0x6091:1 / :2 (motor revolutions : shaft revolutions), when the drive has it.
    pub gear_ratio: Option<(u32, u32)>,
    /// 0x6092:1 / :2 (feed : shaft revolutions), when the drive has it.
    pub feed_constant: Option<(u32, u32)>,
    /// Motor angle (rad) of one unit of the position fed back (0x6064 or 0x6063).
    pub motor_rad_per_unit: f64,
}

impl Default for DriveUnits {
    fn default() -> Self {
        Self {
            rated_current_ma: rig_profile::RATED_CURRENT_MA,
            rated_torque_mnm: rig_profile::RATED_TORQUE_MNM,
            encoder_increments: 10_000,
            motor_revolutions: 1,
            gear_ratio: None,
            feed_constant: None,
            motor_rad_per_unit: 2.0 * std::f64::consts::PI / 10_000.0,
        }
    }
}

/// Motor angle (rad) per position unit, CiA 402's factor group: position (increments) =
/// position (units) x encoder resolution x gear ratio / feed constant, so one unit is
/// `gear / feed` motor revolutions; without gear ratio and feed constant (or for 0x6063)
/// positions are increments, `motor_revolutions / encoder_increments` revolutions each.
/// `None` when a factor is zero.
pub fn motor_rad_per_unit(
    encoder: Option<(u32, u32)>,
    gear: Option<(u32, u32)>,
    feed: Option<(u32, u32)>,
) -> Option<f64> {
    let tau = 2.0 * std::f64::consts::PI;
    let ratio = |(a, b): (u32, u32)| (a > 0 && b > 0).then(|| f64::from(a) / f64::from(b));
    match (gear, feed) {
        (Some(g), Some(f)) => Some(tau * ratio(g)? / ratio(f)?),
        _ => encoder.and_then(ratio).map(|inc_per_rev| tau / inc_per_rev),
    }
}

impl DriveUnits {
    /// Motor angle (rad) of a position in position units. RT-safe.
    pub fn counts_to_motor_rad(&self, counts: i32) -> f64 {
        f64::from(counts) * self.motor_rad_per_unit
    }
    /// Motor current (A) of a 0x6078 value. RT-safe.
    pub fn current_a(&self, raw: i16) -> f64 {
        f64::from(raw) * self.rated_current_ma as f64 / 1_000.0 / 1_000.0
    }
    /// 0x6071 value for a motor torque (N·m), saturated to i16. RT-safe.
    pub fn torque_raw(&self, motor_torque_nm: f64) -> i16 {
        let per_unit = self.rated_torque_mnm.max(1) as f64 / 1_000.0 / 1_000.0;
        let raw = (motor_torque_nm / per_unit).round();
        raw.clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    }
    /// Motor torque (N·m) of a 0x6071 value. RT-safe.
    pub fn torque_nm(&self, raw: i16) -> f64 {
        f64::from(raw) * self.rated_torque_mnm as f64 / 1_000.0 / 1_000.0
    }
    /// Position units of a motor angle (rad), rounded and saturated. RT-safe.
    pub fn motor_rad_to_units(&self, rad: f64) -> i32 {
        let u = (rad / self.motor_rad_per_unit).round();
        u.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
    }
}

/// Per-node bookkeeping.
struct NodeLink {
    node: u8,
    node_id: NodeId,
    is_drive: bool,
    booted: bool,
    nmt: Option<NmtState>,
    sdo: SdoClient,
    steps: [Option<SdoStep>; MAX_STEPS],
    step: usize,
    sdo_busy: bool,
    configured: bool,
    // Drives only.
    sequencer: EnableSequencer,
    /// Boot-ups during configuration (a late power-on boot-up, then the reset's): each
    /// restarts this node's SDO configuration, a few times at most.
    config_restarts: u8,
    /// A boot-up came while an SDO transfer ran: restart when it completes.
    restart_pending: bool,
    feedback: Option<DriveTpdo1>,
    fresh: bool,
    missing_streak: u32,
    /// Cycles since the last fresh TPDO (saturating).
    feedback_age: u32,
    /// Master cycle at which any frame of this node was last received.
    last_heard: Option<u64>,
    units: DriveUnits,
    command: DriveRpdo1,
    last_emcy: Option<u16>,
    /// Error register (0x1001) carried by the last EMCY.
    last_emcy_register: Option<u8>,
    emcy_history: [u16; EMCY_HISTORY],
    emcy_count: usize,
    lost: Option<(LossKind, u64)>,
    /// Position of the previous fresh TPDO and how many cycles it has not moved.
    rest_prev: Option<i32>,
    rest_cycles: u32,
    /// A run-phase re-read of a limit in flight: (index, expected).
    monitor: Option<(u16, u32)>,
    /// SYNCs sent since NMT start not yet answered by a TPDO1 (capped): a TPDO1 without
    /// credit is a second answer to one SYNC.
    tpdo_credit: u32,
    /// A foreign SDO request to this node is open (policy warn): its response is not ours.
    foreign_sdo_open: bool,
    /// 0x2130:1 / :2 as read.
    plant_mode: Option<u8>,
    plant_period_us: Option<u32>,
    timing_check: TimingCheck,
    /// Time of the last heartbeat since NMT start, and consecutive intervals off 0x1017.
    last_hb_us: Option<u64>,
    hb_off: u8,
    /// Values uploaded during configuration: (index, sub, value).
    seen: [(u16, u8, u32); MAX_SEEN],
    seen_len: usize,
    notes: [Option<NodeNote>; MAX_NOTES],
    /// How feedback is decoded and commands encoded (set by the map checks).
    tpdo: Option<DriveTpdoLayout>,
    rpdo: Option<DriveRpdoLayout>,
    sensor_layout: Option<SensorTpdoLayout>,
    /// The last feedback TPDO had a wrong length (answered, but not decodable).
    answered: bool,
    /// Cycles since NMT start without any feedback TPDO (drives: bounded in Enable).
    never_fresh_cycles: u32,
    ever_fresh: bool,
    /// Why this node failed bring-up (the first reason), when it did.
    failure: Option<StopReason>,
    /// CSP / CSV targets (position / velocity units) for RPDOs that map them.
    target_position: i32,
    target_velocity: i32,
    /// [`Master::set_command`] was called since the last RPDO.
    command_set: bool,
    /// Rising edges of statusword bit 7 (warning) while enabled, and the cycle of the first.
    sw_warnings: u32,
    sw_warning_first: Option<u64>,
    sw_warning_prev: bool,
}

impl NodeLink {
    fn new(node_id: NodeId, is_drive: bool, cfg: &MasterConfig) -> Self {
        let node = node_id.get();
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
            index: 0x1000,
            sub: 0,
        });
        if is_drive && cfg.timing.is_some() {
            // Timing of the plant first: a mismatch refuses before anything is written.
            for sub in [1, 2] {
                add(SdoStep::Probe {
                    index: OBJ_PLANT_TIMING,
                    sub,
                });
            }
        }
        add(write(
            0x1017,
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
            let valid = if tpdo { 0x4000_0000 | cob } else { cob };
            add(write(comm, 1, 0x8000_0000 | valid, 4, false));
            add(write(map_index, 0, 0, 1, false));
            for (k, e) in map.entries().iter().enumerate() {
                add(write(map_index, k as u8 + 1, e.raw(), 4, false));
            }
            add(write(map_index, 0, map.entries().len() as u32, 1, false));
            add(write(comm, 2, 1, 1, false));
            add(write(comm, 1, valid, 4, false));
            add(verify(map_index, 0, map.entries().len() as u32, 1));
            for (k, e) in map.entries().iter().enumerate() {
                add(verify(map_index, k as u8 + 1, e.raw(), 4));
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
                index: 0x6502,
                sub: 0,
            });
            add(SdoStep::Check(Check::Modes));
            add(write(0x6060, 0, u32::from(mode as u8), 1, false));
            add(SdoStep::Read {
                index: 0x6061,
                sub: 0,
            });
            for (index, sub) in [
                (0x6075, 0),
                (0x6076, 0),
                (0x608F, 1),
                (0x608F, 2),
                (0x6091, 1),
                (0x6091, 2),
                (0x6092, 1),
                (0x6092, 2),
            ] {
                add(SdoStep::Probe { index, sub });
            }
            if p.write_pdos {
                pdo_sequence(
                    &mut add,
                    0x1800,
                    0x1A00,
                    0x180 + u32::from(n16),
                    &p.tpdo1,
                    true,
                );
                pdo_sequence(
                    &mut add,
                    0x1400,
                    0x1600,
                    0x200 + u32::from(n16),
                    &drive_rpdo1(p, cfg.mode),
                    false,
                );
                // Unused TPDOs off: their traffic is not the master's feedback.
                for k in 1..4u16 {
                    let cob = u32::from(0x180 + 0x100 * k + n16);
                    add(SdoStep::Write {
                        index: 0x1800 + k,
                        sub: 1,
                        value: (0xC000_0000 | cob).to_le_bytes(),
                        len: 4,
                        optional: Need::BestEffort,
                    });
                }
            } else {
                read_back(&mut add, 0x1800, 0x1A00);
                read_back(&mut add, 0x1400, 0x1600);
            }
            add(SdoStep::Check(Check::DriveMaps));
            add(SdoStep::Check(Check::DriveUnits));
        } else {
            let p = &cfg.sensor_profile;
            match &p.tpdo1 {
                Some(map) => {
                    pdo_sequence(&mut add, 0x1800, 0x1A00, 0x180 + u32::from(n16), map, true)
                }
                None => {
                    read_back(&mut add, 0x1800, 0x1A00);
                    // Every SYNC (an event-driven sensor would answer when it likes); a sensor
                    // that refuses keeps its own type (a warning).
                    add(SdoStep::Write {
                        index: 0x1800,
                        sub: 2,
                        value: [1, 0, 0, 0],
                        len: 1,
                        optional: Need::BestEffort,
                    });
                }
            }
            add(SdoStep::Check(Check::SensorMap));
            for index in [0x6131, 0x6132] {
                for sub in 1..=3 {
                    add(SdoStep::Probe { index, sub });
                }
            }
            add(SdoStep::Check(Check::SensorScaling));
        }
        // SYNC: the counter (0x1019, written while 0x1006 is still 0 after the reset), then
        // the period.
        add(write(
            0x1019,
            0,
            u32::from(cfg.sync_counter_overflow),
            1,
            true,
        ));
        add(verify(0x1019, 0, u32::from(cfg.sync_counter_overflow), 1));
        if is_drive {
            // Supervision of the master and the limits: written, then read back.
            let supervision: [(u16, u8, u32, u8, bool); 7] = [
                (
                    0x1016,
                    1,
                    (u32::from(cfg.master_node) << 16) | u32::from(cfg.consumer_time_ms),
                    4,
                    false,
                ),
                (
                    0x6007,
                    0,
                    u32::from(cfg.abort_connection_option as u16),
                    2,
                    false,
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
                (0x1006, 0, cfg.period_us, 4, false),
                // Not configured (0): leave the drive's own value.
                (
                    0x1400,
                    5,
                    u32::from(cfg.rpdo_deadline_ms),
                    if cfg.rpdo_deadline_ms == 0 { 0 } else { 2 },
                    true,
                ),
                (0x6072, 0, u32::from(cfg.max_torque_permille), 2, false),
                (0x6073, 0, u32::from(cfg.max_current_permille), 2, false),
            ];
            // All written, then all read back (a write skipped as absent skips its Verify).
            for &(index, sub, v, len, optional) in supervision.iter().filter(|e| e.3 > 0) {
                add(write(index, sub, v, len, optional));
            }
            for &(index, sub, v, len, _) in supervision.iter().filter(|e| e.3 > 0) {
                add(verify(index, sub, v, len));
            }
            if let Some((v, idx)) = interpolation_period(cfg.period_us) {
                add(write(0x60C2, 1, u32::from(v), 1, true));
                add(write(0x60C2, 2, u32::from(idx as u8), 1, true));
            }
        }
        // The sensor's 0x1006 is left alone: with it a sensor would supervise SYNC with its
        // own reaction (0x1029), which target-rt does not configure for it.
        Self {
            node,
            node_id,
            is_drive,
            booted: false,
            nmt: None,
            sdo: SdoClient::with_timeout(cfg.sdo_timeout_us),
            steps,
            step: 0,
            sdo_busy: false,
            configured: false,
            config_restarts: 0,
            restart_pending: false,
            sequencer: {
                let mut seq = EnableSequencer::new();
                seq.set_max_fault_resets(Some(cfg.max_fault_resets));
                seq
            },
            feedback: None,
            fresh: false,
            missing_streak: 0,
            feedback_age: 0,
            last_heard: None,
            units: DriveUnits::default(),
            command: DriveRpdo1 {
                controlword: 0,
                target_torque: 0,
                mode: i8::from(cfg.mode),
            },
            last_emcy: None,
            last_emcy_register: None,
            emcy_history: [0; EMCY_HISTORY],
            emcy_count: 0,
            lost: None,
            rest_prev: None,
            rest_cycles: 0,
            monitor: None,
            tpdo_credit: 0,
            foreign_sdo_open: false,
            plant_mode: None,
            plant_period_us: None,
            timing_check: TimingCheck::NotChecked,
            last_hb_us: None,
            hb_off: 0,
            seen: [(0, 0, 0); MAX_SEEN],
            seen_len: 0,
            notes: [None; MAX_NOTES],
            tpdo: None,
            rpdo: None,
            sensor_layout: None,
            answered: false,
            never_fresh_cycles: 0,
            ever_fresh: false,
            failure: None,
            target_position: 0,
            target_velocity: 0,
            command_set: false,
            sw_warnings: 0,
            sw_warning_first: None,
            sw_warning_prev: false,
        }
    }

    /// A value uploaded during configuration (the latest). RT-safe.
    fn value(&self, index: u16, sub: u8) -> Option<u32> {
        self.seen[..self.seen_len]
            .iter()
            .rev()
            .find(|e| e.0 == index && e.1 == sub)
            .map(|e| e.2)
    }

    fn remember(&mut self, index: u16, sub: u8, value: u32) {
        if let Some(e) = self.seen[..self.seen_len]
            .iter_mut()
            .find(|e| e.0 == index && e.1 == sub)
        {
            e.2 = value;
        } else if self.seen_len < MAX_SEEN {
            self.seen[self.seen_len] = (index, sub, value);
            self.seen_len += 1;
        }
    }

    fn note(&mut self, note: NodeNote) {
        if self.notes.contains(&Some(note)) {
            return;
        }
        if let Some(slot) = self.notes.iter_mut().find(|s| s.is_none()) {
            *slot = Some(note);
        }
    }

    /// A mapping read back (sub 0 and the entries probed), if complete. RT-safe.
    fn read_back_map(&self, map_index: u16) -> Option<PdoMap> {
        let count = usize::try_from(self.value(map_index, 0)?).ok()?;
        let mut e = [MapEntry::default(); pdo::MAX_ENTRIES];
        if count > pdo::MAX_ENTRIES {
            return None;
        }
        for (k, slot) in e.iter_mut().enumerate().take(count) {
            *slot = MapEntry::from_raw(self.value(map_index, k as u8 + 1)?);
        }
        PdoMap::new(&e[..count]).ok()
    }

    /// After the SDO transfer that was running when the node booted again: configure it
    /// from the first step. RT-safe.
    fn restart_if_pending(&mut self) {
        if self.restart_pending {
            self.restart_pending = false;
            self.step = 0;
            self.configured = false;
        }
    }

    fn current_object(&self) -> (u16, u8) {
        if let Some((index, _)) = self.monitor {
            return (index, 0);
        }
        self.steps
            .get(self.step)
            .copied()
            .flatten()
            .map_or((0, 0), SdoStep::object)
    }

    fn power_state(&self) -> Option<PowerState> {
        self.feedback
            .and_then(|f| PowerState::from_statusword(f.statusword))
    }
}

/// One EMCY code as the report shows it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EmcyEntry {
    pub code: u16,
    pub name: &'static str,
}

/// A drive's state as the report shows it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DriveStatus {
    pub node: u8,
    pub nmt_state: String,
    pub power_state: String,
    pub statusword: Option<u16>,
    /// Cycles since any frame of this node was last received (None: never heard).
    pub age_cycles: Option<u64>,
    /// Cycles since its last fresh feedback TPDO.
    pub feedback_age_cycles: u32,
    pub last_emcy: Option<u16>,
    /// Standard text of `last_emcy`.
    pub last_emcy_name: Option<&'static str>,
    /// The last EMCY codes received from this node (oldest first, at most 8).
    pub emcy: Vec<EmcyEntry>,
    /// How and when (cycle) the node was lost, if it was.
    pub lost: Option<LostNode>,
    pub units: DriveUnits,
    /// The bring-up check of the plant's timing (0x2130).
    pub timing_check: TimingCheck,
    /// 0x2130:1 as read (0 realtime, 1 lockstep, 0xFF unknown).
    pub plant_timing_mode: Option<u8>,
    /// 0x2130:2 as read (lockstep period, us; 0 unknown).
    pub plant_lockstep_period_us: Option<u32>,
}

/// What the live view shows of a drive ([`Master::drive_live`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriveLive {
    pub node: u8,
    pub nmt: Option<NmtState>,
    pub statusword: Option<u16>,
    pub last_emcy: Option<u16>,
    /// Error register of the last EMCY.
    pub error_register: Option<u8>,
    pub lost: Option<LossKind>,
}

/// Feedback of one cycle, per axis, in SI units (motor side).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AxisFeedback {
    /// True when this cycle's TPDO arrived.
    pub fresh: bool,
    pub statusword: u16,
    pub motor_angle_rad: f64,
    pub current_a: f64,
    pub position_counts: i32,
    /// Cycles since the last fresh TPDO (0 when fresh).
    pub age_cycles: u32,
}

/// The CANopen master.
pub struct Master {
    cfg: MasterConfig,
    nodes: Vec<NodeLink>,
    phase: Phase,
    phase_since_us: u64,
    sync: SyncProducer,
    heartbeat: HeartbeatConsumer,
    stop_reason: Option<StopReason>,
    /// The sensor's raw channel values and newton per raw unit.
    sensor_raw: [i32; 3],
    sensor_scale: [f64; 3],
    sensor_fresh: bool,
    wall_us: u64,
    nmt_start_cycle: Option<u64>,
    /// EMCYs that did not stop the run: (node, code, cycle), a ring of the last ones.
    emcy_log: [(u8, u16, u64); EMCY_LOG],
    emcy_logged: usize,
    missed_feedback: u64,
    unexpected_frames: u64,
    malformed_frames: u64,
    sync_counter: u8,
    reset_sent: bool,
    sync_enabled: bool,
    pdos_started: bool,
    master_heartbeat: Option<HeartbeatProducer>,
    stage: StopStage,
    /// Cycles from the stop to disable voltage being commanded (the quick stop's wait).
    quick_stop_cycles: Option<u64>,
    quick_stop_timed_out: bool,
    stop_cycle: Option<u64>,
    reached_run: bool,
    late_feedback: u64,
    rx_late: bool,
    cycle: u64,
    monitor_next_us: u64,
    monitor_cursor: usize,
    limit_checks: u64,
    intruders: IntruderCounts,
}

impl Master {
    /// A master for the configured nodes (allocates its node table once).
    pub fn new(cfg: MasterConfig) -> Result<Self, rig_canopen::CanOpenError> {
        let mut nodes = Vec::with_capacity(cfg.drives.len() + 1);
        for &d in cfg.drives.iter().take(MAX_DRIVES) {
            nodes.push(NodeLink::new(NodeId::new(d)?, true, &cfg));
        }
        if let Some(s) = cfg.sensor {
            nodes.push(NodeLink::new(NodeId::new(s)?, false, &cfg));
        }
        let mut heartbeat = HeartbeatConsumer::new();
        if cfg.heartbeat_timeout_ms > 0 {
            for n in &nodes {
                heartbeat.add(NodeId::new(n.node)?, cfg.heartbeat_timeout_ms)?;
            }
        }
        Ok(Self {
            nodes,
            phase: Phase::WaitBoot,
            phase_since_us: 0,
            sync: SyncProducer::new(cfg.sync_counter_overflow, 0)?,
            heartbeat,
            stop_reason: None,
            sensor_raw: [0; 3],
            sensor_scale: [0.0; 3],
            sensor_fresh: false,
            wall_us: 0,
            nmt_start_cycle: None,
            emcy_log: [(0, 0, 0); EMCY_LOG],
            emcy_logged: 0,
            missed_feedback: 0,
            unexpected_frames: 0,
            malformed_frames: 0,
            sync_counter: 0,
            reset_sent: false,
            sync_enabled: true,
            pdos_started: false,
            master_heartbeat: if cfg.master_heartbeat_ms > 0 {
                Some(HeartbeatProducer::new(
                    NodeId::new(cfg.master_node)?,
                    cfg.master_heartbeat_ms,
                ))
            } else {
                None
            },
            stage: StopStage::None,
            quick_stop_cycles: None,
            quick_stop_timed_out: false,
            stop_cycle: None,
            reached_run: false,
            late_feedback: 0,
            rx_late: false,
            cycle: 0,
            monitor_next_us: 0,
            monitor_cursor: 0,
            limit_checks: 0,
            intruders: IntruderCounts::default(),
            cfg,
        })
    }

    /// Feedback TPDOs received after the next SYNC was due (before this cycle's SYNC was sent,
    /// so they answer an earlier one), in the run phase.
    pub fn late_feedback(&self) -> u64 {
        self.late_feedback
    }
    /// Frames handed to [`Master::on_frame`] while this is set arrived before this cycle's
    /// SYNC: TPDOs among them are late (counted, not used as feedback). The runner sets it
    /// while draining the socket right before sending SYNC. RT-safe.
    pub fn set_rx_late(&mut self, late: bool) {
        self.rx_late = late;
    }
    /// Master cycle in which NMT start was sent (the end of bring-up), once it was.
    pub fn nmt_start_cycle(&self) -> Option<u64> {
        self.nmt_start_cycle
    }
    /// True once the run phase was reached (every drive in OPERATION ENABLED).
    pub fn reached_run(&self) -> bool {
        self.reached_run
    }
    /// Cycles from the stop until disable voltage was commanded (the quick stop's wait), and
    /// whether the wait ended by its timeout rather than every drive being safe.
    pub fn quick_stop_outcome(&self) -> (Option<u64>, bool) {
        (self.quick_stop_cycles, self.quick_stop_timed_out)
    }
    /// Master cycle count at the stop.
    pub fn stop_cycle(&self) -> Option<u64> {
        self.stop_cycle
    }
    /// Completed run-phase re-reads of 0x6072 / 0x6073.
    pub fn limit_checks(&self) -> u64 {
        self.limit_checks
    }
    /// Cycles closed so far ([`Master::end_cycle`] calls).
    pub fn cycle(&self) -> u64 {
        self.cycle
    }
    /// Every node found lost (feedback or heartbeat), in node order. Allocates: off the cycle.
    pub fn lost_nodes(&self) -> Vec<LostNode> {
        self.nodes
            .iter()
            .filter_map(|n| {
                n.lost.map(|(kind, cycle)| LostNode {
                    node: n.node,
                    kind,
                    cycle,
                })
            })
            .collect()
    }
    /// True when no drive can still be moving under power: the stop has reached disable
    /// voltage and every drive that is still heard reports a state without torque (or PDOs
    /// never started). RT-safe.
    pub fn stop_settled(&self) -> bool {
        if self.phase != Phase::Stopped {
            return false;
        }
        if !self.pdos_started {
            return true;
        }
        self.stage == StopStage::Disable
            && self.nodes.iter().filter(|n| n.is_drive).all(|n| {
                n.lost.is_some()
                    || !matches!(
                        n.power_state(),
                        Some(PowerState::OperationEnabled | PowerState::QuickStopActive)
                    )
            })
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }
    /// Why the master stopped, once it has.
    pub fn stop_reason(&self) -> Option<StopReason> {
        self.stop_reason
    }
    /// Feedback TPDOs that did not arrive within their cycle (in the enable and run phases).
    pub fn missed_feedback(&self) -> u64 {
        self.missed_feedback
    }
    /// Frames that were well-formed but not expected (other nodes, other services).
    pub fn unexpected_frames(&self) -> u64 {
        self.unexpected_frames
    }
    /// Frames with a wrong length or content for their COB-ID.
    pub fn malformed_frames(&self) -> u64 {
        self.malformed_frames
    }
    /// The SYNC counter value of the last SYNC sent.
    pub fn sync_counter(&self) -> u8 {
        self.sync_counter
    }
    /// Whether [`Master::begin_cycle`] sends SYNC (lockstep bring-up runs without). RT-safe.
    pub fn set_sync_enabled(&mut self, enabled: bool) {
        self.sync_enabled = enabled;
    }
    /// Number of drives.
    pub fn drive_count(&self) -> usize {
        self.nodes.iter().filter(|n| n.is_drive).count()
    }

    fn set_phase(&mut self, phase: Phase, now_us: u64) {
        self.phase = phase;
        self.phase_since_us = now_us;
    }

    /// Stops the run, controlled: every drive that is enabled gets quick stop (controlword
    /// 0x0002: it ramps per its 0x605A), the others disable voltage, torque commands go to
    /// zero; once every drive is safe (SWITCH ON DISABLED, or QUICK STOP ACTIVE at rest, or not
    /// enabled) or after `quick_stop_timeout_us`, every drive gets disable voltage. Only the
    /// first reason is kept. RT-safe.
    pub fn stop(&mut self, reason: StopReason, now_us: u64) {
        if self.phase != Phase::Stopped {
            self.stop_reason = Some(reason);
            self.stop_cycle = Some(self.cycle);
            for n in self.nodes.iter_mut().filter(|n| n.is_drive) {
                if matches!(
                    n.power_state(),
                    Some(PowerState::OperationEnabled | PowerState::QuickStopActive)
                ) {
                    n.sequencer.request_quick_stop();
                } else {
                    n.sequencer.request_disable();
                }
                // The next RPDO (queued by the next begin_cycle) must already carry the stop:
                // the controlword computed before it could still say enable operation.
                n.command.controlword = n.sequencer.next(n.feedback.map_or(0, |f| f.statusword));
                n.command.target_torque = 0;
                n.rest_cycles = 0;
            }
            self.stage = StopStage::QuickStop { since_us: now_us };
            self.set_phase(Phase::Stopped, now_us);
        }
    }

    /// Disables every drive at once (disable voltage from the next RPDO on), skipping or
    /// cutting short the quick stop: the second stop signal. Stops with `reason` if not
    /// stopped yet. RT-safe.
    pub fn disable_now(&mut self, reason: StopReason, now_us: u64) {
        self.stop(reason, now_us);
        if self.stage != StopStage::Disable {
            self.begin_disable(true);
        }
    }

    fn begin_disable(&mut self, timed_out: bool) {
        for n in self.nodes.iter_mut().filter(|n| n.is_drive) {
            n.sequencer.request_disable();
            n.command.controlword = n.sequencer.next(n.feedback.map_or(0, |f| f.statusword));
            n.command.target_torque = 0;
        }
        self.quick_stop_cycles = Some(self.cycle - self.stop_cycle.unwrap_or(self.cycle));
        self.quick_stop_timed_out = timed_out;
        self.stage = StopStage::Disable;
    }

    /// Starts a cycle: queues the RPDOs computed last cycle, then SYNC, then any NMT / SDO
    /// requests the bring-up needs. Call [`Master::on_frame`] for every frame received until
    /// [`Master::feedback_complete`] or the cycle's deadline, then [`Master::end_cycle`]. RT-safe.
    pub fn begin_cycle(&mut self, now_us: u64, out: &mut Outbox) {
        if !self.reset_sent {
            out.push(encode_nmt(NmtCommand::ResetCommunication, 0));
            self.reset_sent = true;
            self.phase_since_us = now_us;
        }
        for n in self.nodes.iter_mut() {
            n.fresh = false;
            n.answered = false;
        }
        self.sensor_fresh = false;
        let pdo_phase = matches!(self.phase, Phase::Enable | Phase::Run | Phase::Stopped);
        if pdo_phase {
            for n in self.nodes.iter_mut().filter(|n| n.is_drive) {
                let Some(layout) = n.rpdo else { continue };
                // CSP / CSV without a command this cycle hold where the drive is.
                if !std::mem::take(&mut n.command_set) {
                    n.target_position = n.feedback.map_or(0, |f| f.position);
                    n.target_velocity = 0;
                }
                let (buf, len) = layout.encode(&DriveCommandRaw {
                    controlword: n.command.controlword,
                    target_torque: n.command.target_torque,
                    mode: n.command.mode,
                    target_position: n.target_position,
                    target_velocity: n.target_velocity,
                });
                if let Ok(f) = CanFrame::new(0x200 + u16::from(n.node), &buf[..len]) {
                    out.push(f);
                }
            }
        }
        if self.sync_enabled {
            let sync = self.sync.next_frame();
            self.sync_counter = sync.data().first().copied().unwrap_or(0);
            out.push(sync);
            if self.pdos_started {
                let cap = self
                    .cfg
                    .feedback_loss_cycles
                    .saturating_add(TPDO_CREDIT_SLACK);
                for n in self.nodes.iter_mut() {
                    n.tpdo_credit = n.tpdo_credit.saturating_add(1).min(cap);
                }
            }
        }
        // The master's own heartbeat, on the cycle's time base (lockstep: the plant's clock).
        if let Some(hb) = self.master_heartbeat.as_mut() {
            if let Some(f) = hb.poll(now_us, NmtState::Operational) {
                out.push(f);
            }
        }

        match self.phase {
            Phase::WaitBoot => {
                if self.nodes.iter().all(|n| n.booted) {
                    self.set_phase(Phase::Configure, now_us);
                } else if now_us.saturating_sub(self.phase_since_us) > self.cfg.boot_timeout_us {
                    let missing = self.nodes.iter().find(|n| !n.booted).map_or(0, |n| n.node);
                    // Every missing node is named (warnings), the first in the reason.
                    for n in self.nodes.iter_mut().filter(|n| !n.booted) {
                        n.failure = Some(StopReason::BootTimeout {
                            missing_node: n.node,
                        });
                    }
                    self.stop(
                        StopReason::BootTimeout {
                            missing_node: missing,
                        },
                        now_us,
                    );
                }
            }
            Phase::Configure => self.configure(now_us, out),
            Phase::Enable => {
                let persistent = self
                    .nodes
                    .iter()
                    .find(|n| n.is_drive && n.sequencer.gave_up())
                    .map(|n| (n.node, n.sequencer.fault_resets(), n.last_emcy.unwrap_or(0)));
                if let Some((node, resets, emcy_code)) = persistent {
                    self.stop(
                        StopReason::FaultPersists {
                            node,
                            resets,
                            emcy_code,
                        },
                        now_us,
                    );
                } else if now_us.saturating_sub(self.phase_since_us) > self.cfg.enable_timeout_us {
                    let node = self
                        .nodes
                        .iter()
                        .find(|n| {
                            n.is_drive
                                && n.feedback.is_none_or(|f| {
                                    PowerState::from_statusword(f.statusword)
                                        != Some(PowerState::OperationEnabled)
                                })
                        })
                        .map_or(0, |n| n.node);
                    self.stop(StopReason::EnableTimeout { node }, now_us);
                }
            }
            Phase::Run => self.monitor_limits(now_us, out),
            Phase::Stopped => {}
        }
        for idx in 0..self.nodes.len() {
            let n = &mut self.nodes[idx];
            let polled = n.sdo.poll(now_us);
            if let SdoClientEvent::Aborted(abort) | SdoClientEvent::Failed { abort, .. } = polled {
                if let SdoClientEvent::Failed { send, .. } = polled {
                    out.push(send);
                }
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
        }
    }

    // Run phase: one SDO re-read of 0x6072 / 0x6073 every `limit_check_interval_us`,
    // round-robin over drives and the two objects. RT-safe.
    fn monitor_limits(&mut self, now_us: u64, out: &mut Outbox) {
        if self.cfg.limit_check_interval_us == 0 || now_us < self.monitor_next_us {
            return;
        }
        let drives = self.nodes.iter().filter(|n| n.is_drive).count();
        if drives == 0 {
            return;
        }
        let k = self.monitor_cursor % (2 * drives);
        let (index, expected) = if k.is_multiple_of(2) {
            (0x6072, u32::from(self.cfg.max_torque_permille))
        } else {
            (0x6073, u32::from(self.cfg.max_current_permille))
        };
        let Some(n) = self.nodes.iter_mut().filter(|n| n.is_drive).nth(k / 2) else {
            return;
        };
        if n.sdo_busy {
            return;
        }
        out.push(n.sdo.upload(n.node_id, index, 0, now_us));
        n.sdo_busy = true;
        n.monitor = Some((index, expected));
        self.monitor_cursor = self.monitor_cursor.wrapping_add(1);
        self.monitor_next_us = now_us + self.cfg.limit_check_interval_us;
    }

    fn configure(&mut self, now_us: u64, out: &mut Outbox) {
        for idx in 0..self.nodes.len() {
            loop {
                let n = &mut self.nodes[idx];
                if n.configured || n.sdo_busy {
                    break;
                }
                match n.steps.get(n.step).copied().flatten() {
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

    /// The time heartbeats are supervised on. RT-safe.
    fn hb_now(&self, now_us: u64) -> u64 {
        if self.cfg.heartbeat_wall_clock {
            self.wall_us
        } else {
            now_us
        }
    }

    /// The wall clock (us, any epoch) for heartbeat supervision with
    /// [`MasterConfig::heartbeat_wall_clock`]; the runner sets it every cycle. RT-safe.
    pub fn set_wall_clock_us(&mut self, wall_us: u64) {
        self.wall_us = wall_us;
    }

    /// A node failed bring-up: during configuration it is marked done and failed (the other
    /// nodes go on, so that every failing node is reported); otherwise the run stops. RT-safe.
    fn fail_node(&mut self, idx: usize, reason: StopReason, now_us: u64) {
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

    /// One evaluation step of node `idx`'s configuration. RT-safe.
    fn check(&mut self, idx: usize, check: Check) -> Result<(), StopReason> {
        let mode = i8::from(self.cfg.mode);
        let dp = self.cfg.drive_profile;
        let sp = self.cfg.sensor_profile;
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
            |n: &NodeLink, comm: u16| n.value(comm, 1).is_some_and(|v| v & 0x8000_0000 != 0);
        match check {
            Check::Modes => match n.value(0x6502, 0) {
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
                    (Some(dp.tpdo1), Some(drive_rpdo1(&dp, self.cfg.mode)))
                } else {
                    if disabled(n, 0x1800) {
                        return Err(StopReason::BadMapping {
                            node,
                            index: 0x1800,
                            what: "TPDO1 is disabled (COB-ID 0x1800:01 bit 31) and write_pdos is false",
                        });
                    }
                    if disabled(n, 0x1400) {
                        return Err(StopReason::BadMapping {
                            node,
                            index: 0x1400,
                            what: "RPDO1 is disabled (COB-ID 0x1400:01 bit 31) and write_pdos is false",
                        });
                    }
                    (n.read_back_map(0x1A00), n.read_back_map(0x1600))
                };
                let unreadable = "the mapping read back is incomplete or longer than 64 bits";
                let tmap = tmap.ok_or(StopReason::BadMapping {
                    node,
                    index: 0x1A00,
                    what: unreadable,
                })?;
                let rmap = rmap.ok_or(StopReason::BadMapping {
                    node,
                    index: 0x1600,
                    what: unreadable,
                })?;
                n.tpdo = Some(DriveTpdoLayout::from_map(&tmap).map_err(|e| bad(0x1A00, e))?);
                let rpdo = DriveRpdoLayout::from_map(&rmap).map_err(|e| bad(0x1600, e))?;
                let (needed, what) = match self.cfg.mode {
                    ModeOfOperation::CyclicSyncPosition => {
                        (0x607A, "RPDO1 does not map 0x607A target position (CSP)")
                    }
                    ModeOfOperation::CyclicSyncVelocity => {
                        (0x60FF, "RPDO1 does not map 0x60FF target velocity (CSV)")
                    }
                    _ => (0x6071, "RPDO1 does not map 0x6071 target torque (CST)"),
                };
                if !rpdo.has(needed) {
                    return Err(StopReason::BadMapping {
                        node,
                        index: 0x1600,
                        what,
                    });
                }
                n.rpdo = Some(rpdo);
            }
            Check::DriveUnits => {
                let layout = n.tpdo.ok_or(StopReason::BadMapping {
                    node,
                    index: 0x1A00,
                    what: "no TPDO1 layout",
                })?;
                let nonzero = |v: Option<u32>| v.filter(|&v| v > 0);
                let mut u = DriveUnits::default();
                u.rated_torque_mnm = match (nonzero(n.value(0x6076, 0)), dp.rated_torque_mnm) {
                    (Some(v), _) => v,
                    (None, Some(v)) => {
                        n.note(NodeNote::Fallback(0x6076));
                        v
                    }
                    (None, None) => {
                        return Err(StopReason::UnknownScaling {
                            node,
                            index: 0x6076,
                            sub: 0,
                        })
                    }
                };
                u.rated_current_ma = match (nonzero(n.value(0x6075, 0)), dp.rated_current_ma) {
                    (Some(v), _) => v,
                    (None, Some(v)) => {
                        n.note(NodeNote::Fallback(0x6075));
                        v
                    }
                    // Not fed back: nothing to scale.
                    (None, None) if layout.current.is_none() => u.rated_current_ma,
                    (None, None) => {
                        return Err(StopReason::UnknownScaling {
                            node,
                            index: 0x6075,
                            sub: 0,
                        })
                    }
                };
                let encoder = match (
                    nonzero(n.value(0x608F, 1)),
                    nonzero(n.value(0x608F, 2)).or(Some(1)),
                ) {
                    (Some(inc), Some(rev)) => Some((inc, rev)),
                    _ => dp.encoder_increments.map(|inc| {
                        n.note(NodeNote::Fallback(0x608F));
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
                u.gear_ratio = pair(n, 0x6091);
                u.feed_constant = pair(n, 0x6092);
                let per_unit = if let Some(units) = dp.position_units_per_motor_rev {
                    Some(2.0 * std::f64::consts::PI / units)
                } else if layout.position_internal {
                    motor_rad_per_unit(encoder, None, None)
                } else {
                    motor_rad_per_unit(encoder, u.gear_ratio, u.feed_constant)
                };
                u.motor_rad_per_unit = per_unit.ok_or(StopReason::UnknownScaling {
                    node,
                    index: 0x608F,
                    sub: 1,
                })?;
                n.units = u;
            }
            Check::SensorMap => {
                let map = match sp.tpdo1 {
                    Some(m) => Some(m),
                    None => {
                        if disabled(n, 0x1800) {
                            return Err(StopReason::BadMapping {
                                node,
                                index: 0x1800,
                                what: "the sensor's TPDO1 is disabled (COB-ID 0x1800:01 bit 31); map it with sensor.tpdo1 in the profile file",
                            });
                        }
                        n.read_back_map(0x1A00)
                    }
                };
                let map = map.ok_or(StopReason::BadMapping {
                    node,
                    index: 0x1A00,
                    what: "the mapping read back is incomplete or longer than 64 bits",
                })?;
                n.sensor_layout =
                    Some(SensorTpdoLayout::from_map(&map).map_err(|e| bad(0x1A00, e))?);
            }
            Check::SensorScaling => {
                let layout = n.sensor_layout.ok_or(StopReason::BadMapping {
                    node,
                    index: 0x1A00,
                    what: "no TPDO1 layout",
                })?;
                let plant_sensor = n.value(0x1000, 0).is_some_and(|v| v & 0xFFFF == 0x0194);
                for (k, ch) in layout.channels.iter().enumerate() {
                    let Some((e, _)) = ch else { continue };
                    let scale = if let Some(s) = sp.newton_per_unit {
                        s[k]
                    } else if e.index == rig_profile::OBJ_FORCE && plant_sensor {
                        // plant-emulator's manufacturer object: millinewton.
                        1e-3
                    } else {
                        let Some(unit) = n.value(0x6131, e.sub) else {
                            return Err(StopReason::UnknownScaling {
                                node,
                                index: 0x6131,
                                sub: e.sub,
                            });
                        };
                        if (unit >> 16) & 0xFF != u32::from(SI_NEWTON) {
                            return Err(StopReason::WrongUnit {
                                node,
                                index: 0x6131,
                                sub: e.sub,
                                unit,
                            });
                        }
                        let prefix = i32::from((unit >> 24) as u8 as i8);
                        let digits = n.value(0x6132, e.sub).map_or(0, |d| i32::from(d as u8));
                        if n.value(0x6132, e.sub).is_none() {
                            n.note(NodeNote::Fallback(0x6132));
                        }
                        10f64.powi(prefix - digits)
                    };
                    self.sensor_scale[k] = scale;
                }
            }
        }
        Ok(())
    }

    /// Handles one received frame. RT-safe.
    pub fn on_frame(&mut self, f: &CanFrame, now_us: u64, out: &mut Outbox) {
        if f.is_error() || f.is_extended() || f.is_remote() {
            self.unexpected_frames += 1;
            return;
        }
        let id = f.id() as u16;
        let Some(func) = classify(id) else {
            self.unexpected_frames += 1;
            return;
        };
        if let CobFunction::Heartbeat(node)
        | CobFunction::Tpdo(_, node)
        | CobFunction::SdoTx(node)
        | CobFunction::Emcy(node) = func
        {
            let cycle = self.cycle;
            if let Some(n) = self.nodes.iter_mut().find(|n| n.node == node) {
                n.last_heard = Some(cycle);
            }
        }
        if self.intruder(func, f, now_us) {
            return;
        }
        if let CobFunction::Tpdo(1, node) = func {
            if let Some(idx) = self.index_of(node) {
                if self.pdos_started {
                    let n = &mut self.nodes[idx];
                    if n.tpdo_credit == 0 {
                        // More answers than SYNCs: a second device with this node id.
                        let cycle = self.cycle;
                        self.intruders.duplicate_tpdo.note(id, cycle);
                        if self.cfg.intruder_policy.duplicate == IntruderAction::Stop {
                            self.stop(StopReason::DuplicateTpdo { node, cob_id: id }, now_us);
                        }
                        return;
                    }
                    n.tpdo_credit -= 1;
                }
            }
        }
        if self.rx_late {
            if let CobFunction::Tpdo(1, node) = func {
                if self.index_of(node).is_some() {
                    // Answers an earlier SYNC: not this cycle's feedback.
                    if self.phase == Phase::Run {
                        self.late_feedback += 1;
                    }
                    return;
                }
            }
        }
        match func {
            CobFunction::Heartbeat(node) => {
                let Some(idx) = self.index_of(node) else {
                    self.unexpected_frames += 1;
                    return;
                };
                let hb_now = self.hb_now(now_us);
                let state = match self.heartbeat.on_frame(f, hb_now) {
                    Some((_, state)) => state,
                    // Not supervised (timeout 0): decode ourselves.
                    None => match rig_canopen::heartbeat::decode_heartbeat(f) {
                        Ok((_, state)) => state,
                        Err(_) => {
                            self.malformed_frames += 1;
                            return;
                        }
                    },
                };
                self.on_heartbeat(idx, state, now_us);
            }
            CobFunction::Tpdo(1, node) => {
                let Some(idx) = self.index_of(node) else {
                    self.unexpected_frames += 1;
                    return;
                };
                let data = f.data();
                let n = &mut self.nodes[idx];
                let decoded = if n.is_drive {
                    n.tpdo.and_then(|l| l.decode(data)).map(|raw| {
                        n.feedback = Some(DriveTpdo1 {
                            statusword: raw.statusword,
                            position: raw.position,
                            current: raw.current,
                        });
                    })
                } else {
                    n.sensor_layout.and_then(|l| l.decode(data)).map(|raw| {
                        self.sensor_raw = raw;
                        self.sensor_fresh = true;
                    })
                };
                if decoded.is_some() {
                    n.fresh = true;
                    n.ever_fresh = true;
                } else {
                    self.malformed_frames += 1;
                    n.answered = true;
                    let expected = if n.is_drive {
                        n.tpdo.map_or(0, |l| l.len)
                    } else {
                        n.sensor_layout.map_or(0, |l| l.len)
                    };
                    // Named at once: waiting out the window every cycle tells nobody why.
                    if matches!(self.phase, Phase::Enable | Phase::Run) {
                        self.stop(
                            StopReason::MalformedFeedback {
                                node,
                                cob_id: id,
                                len: data.len() as u8,
                                expected,
                            },
                            now_us,
                        );
                    }
                }
            }
            CobFunction::SdoTx(node) => {
                let Some(idx) = self.index_of(node) else {
                    self.unexpected_frames += 1;
                    return;
                };
                if !self.nodes[idx].sdo_busy {
                    if self.nodes[idx].foreign_sdo_open {
                        // The answer to another client's request (policy warn).
                        self.nodes[idx].foreign_sdo_open = false;
                        self.unexpected_frames += 1;
                        return;
                    }
                    let cycle = self.cycle;
                    self.intruders.duplicate_sdo_response.note(id, cycle);
                    if self.cfg.intruder_policy.duplicate == IntruderAction::Stop {
                        self.stop(
                            StopReason::DuplicateSdoResponse { node, cob_id: id },
                            now_us,
                        );
                    }
                    return;
                }
                self.on_sdo(idx, f, now_us, out);
            }
            CobFunction::Emcy(node) => {
                let Some(idx) = self.index_of(node) else {
                    self.unexpected_frames += 1;
                    return;
                };
                match rig_canopen::emcy::Emcy::decode(f) {
                    Ok((_, e)) => {
                        let n = &mut self.nodes[idx];
                        n.last_emcy = Some(e.code);
                        n.last_emcy_register = Some(e.register);
                        n.emcy_history[n.emcy_count % EMCY_HISTORY] = e.code;
                        n.emcy_count += 1;
                        let fault = emcy_is_fault(e.code, self.cfg.emcy_fault_classes);
                        if fault && n.is_drive && self.phase == Phase::Run {
                            self.stop(
                                StopReason::DriveFault {
                                    node,
                                    emcy_code: e.code,
                                },
                                now_us,
                            );
                        } else if !fault {
                            // A warning or an error reset: logged; the statusword decides.
                            self.emcy_log[self.emcy_logged % EMCY_LOG] = (node, e.code, self.cycle);
                            self.emcy_logged += 1;
                        }
                    }
                    Err(_) => self.malformed_frames += 1,
                }
            }
            // Our own traffic seen by another path, other masters' commands, other PDOs.
            _ => self.unexpected_frames += 1,
        }
    }

    /// Frames nobody but the master may send, or that name the master's own node id: counted,
    /// and a stop unless the class's policy is `warn`. True when the frame was one. RT-safe.
    fn intruder(&mut self, func: CobFunction, f: &CanFrame, now_us: u64) -> bool {
        let id = f.id() as u16;
        let cycle = self.cycle;
        let p = self.cfg.intruder_policy;
        let (action, reason) = match func {
            CobFunction::Sync => {
                self.intruders.foreign_sync.note(id, cycle);
                // The drives answer any SYNC: its TPDOs are not duplicates.
                if self.pdos_started {
                    let cap = self
                        .cfg
                        .feedback_loss_cycles
                        .saturating_add(TPDO_CREDIT_SLACK);
                    for n in self.nodes.iter_mut() {
                        n.tpdo_credit = n.tpdo_credit.saturating_add(1).min(cap);
                    }
                }
                (p.sync, StopReason::ForeignSync { cob_id: id })
            }
            CobFunction::Nmt => {
                self.intruders.foreign_nmt.note(id, cycle);
                let d = f.data();
                let command = d.first().copied().unwrap_or(0);
                let node = d.get(1).copied().unwrap_or(0);
                (p.nmt, StopReason::ForeignNmt { command, node })
            }
            CobFunction::Rpdo(_, node) if self.index_of(node).is_some() => {
                self.intruders.foreign_rpdo.note(id, cycle);
                (p.rpdo, StopReason::ForeignRpdo { node, cob_id: id })
            }
            CobFunction::SdoRx(node) => {
                let Some(idx) = self.index_of(node) else {
                    return false;
                };
                self.intruders.foreign_sdo.note(id, cycle);
                self.nodes[idx].foreign_sdo_open = true;
                (p.sdo, StopReason::ForeignSdo { node, cob_id: id })
            }
            CobFunction::Heartbeat(node) if node == self.cfg.master_node => {
                self.intruders.foreign_master_heartbeat.note(id, cycle);
                (
                    p.duplicate,
                    StopReason::ForeignMasterHeartbeat { cob_id: id },
                )
            }
            _ => return false,
        };
        if action == IntruderAction::Stop {
            self.stop(reason, now_us);
        }
        true
    }

    /// A heartbeat (or boot-up) of node `idx`: boot-up bookkeeping, the NMT state sequence
    /// and, in lockstep, the plant's time base. RT-safe.
    fn on_heartbeat(&mut self, idx: usize, state: NmtState, now_us: u64) {
        let phase = self.phase;
        let n = &mut self.nodes[idx];
        let node = n.node;
        if state == NmtState::Initialising {
            // Before the master's NMT reset a boot-up says nothing about this run.
            if !self.reset_sent {
                return;
            }
            match phase {
                Phase::WaitBoot => {
                    if n.booted {
                        self.intruders.duplicate_bootups += 1;
                    }
                    n.booted = true;
                    n.nmt = Some(NmtState::PreOperational);
                }
                // A node started after the master's NMT reset sends its power-on boot-up, then
                // the reset's: it lost nothing yet that bring-up cannot redo, so its
                // configuration restarts (bounded; a node that keeps resetting is stopped).
                Phase::Configure if n.config_restarts < MAX_CONFIG_RESTARTS => {
                    n.nmt = Some(NmtState::PreOperational);
                    n.config_restarts += 1;
                    // A failure before the boot-up (a timeout while it rebooted) is redone.
                    n.failure = None;
                    self.intruders.duplicate_bootups += 1;
                    if n.sdo_busy {
                        n.restart_pending = true;
                    } else {
                        n.step = 0;
                        n.configured = false;
                    }
                }
                Phase::Configure | Phase::Enable | Phase::Run => {
                    n.nmt = Some(NmtState::PreOperational);
                    self.stop(StopReason::NodeReset { node, phase }, now_us);
                }
                Phase::Stopped => n.nmt = Some(NmtState::PreOperational),
            }
            return;
        }
        let was_operational = n.nmt == Some(NmtState::Operational);
        n.nmt = Some(state);
        if !self.pdos_started || !matches!(phase, Phase::Enable | Phase::Run) {
            return;
        }
        if was_operational && state != NmtState::Operational {
            self.stop(
                StopReason::NodeStateChanged {
                    node,
                    state: state.heartbeat_byte(),
                },
                now_us,
            );
            return;
        }
        // Lockstep: both clocks advance one period per SYNC, so the plant's heartbeat comes
        // every 0x1017 of this master's time; another rate means another time base.
        let lockstep =
            self.cfg.timing.is_some_and(|t| t.lockstep) && !self.cfg.heartbeat_wall_clock;
        let expected = u64::from(self.cfg.heartbeat_ms) * 1000;
        if lockstep && expected > 0 {
            if let Some(t0) = n.last_hb_us {
                let interval = now_us.saturating_sub(t0);
                let slack = 2 * u64::from(self.cfg.timing.map_or(0, |t| t.period_us));
                let ok =
                    interval + slack >= expected * 3 / 4 && interval <= expected * 4 / 3 + slack;
                n.hb_off = if ok { 0 } else { n.hb_off.saturating_add(1) };
                if n.hb_off >= 2 {
                    self.stop(
                        StopReason::ConfigMismatch {
                            node,
                            what: ConfigItem::HeartbeatTimeBase,
                            plant: u32::try_from(interval).unwrap_or(u32::MAX).max(1),
                            target: u32::try_from(expected).unwrap_or(u32::MAX),
                        },
                        now_us,
                    );
                    return;
                }
            }
            n.last_hb_us = Some(now_us);
        }
    }

    fn on_sdo(&mut self, idx: usize, f: &CanFrame, now_us: u64, out: &mut Outbox) {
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
                let step = n.steps.get(n.step).copied().flatten();
                if let Some(st) = step {
                    let (index, sub) = st.object();
                    n.remember(index, sub, value);
                }
                match step {
                    Some(SdoStep::Read { index, sub }) => match (index, sub) {
                        (0x1000, 0) => {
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
                        (0x6061, 0) => {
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
                    n.steps.get(n.step).copied().flatten()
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
                    Need::Required => false,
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
                        }) = n.steps.get(n.step).copied().flatten()
                        {
                            if (i, s) == (index, sub) {
                                n.step += 1;
                            }
                        }
                        n.restart_if_pending();
                        return;
                    }
                }
                let (index, sub) = n.current_object();
                n.monitor = None;
                let node = n.node;
                n.sdo_busy = false;
                self.fail_node(
                    idx,
                    StopReason::SdoFailed {
                        node,
                        index,
                        sub,
                        abort_code: abort.code(),
                    },
                    now_us,
                );
            }
        }
    }

    fn index_of(&self, node: u8) -> Option<usize> {
        self.nodes.iter().position(|n| n.node == node)
    }

    /// True once every node that owes a TPDO this cycle has sent it. RT-safe.
    pub fn feedback_complete(&self) -> bool {
        match self.phase {
            Phase::Enable | Phase::Run => self.nodes.iter().all(|n| n.fresh || n.answered),
            // Winding down after NMT start: the drives still answer every SYNC.
            Phase::Stopped if self.pdos_started => self.nodes.iter().all(|n| n.fresh || n.answered),
            // Nothing cyclic is expected before NMT start.
            _ => true,
        }
    }

    /// Closes the cycle: counts missing feedback, supervises heartbeats, advances the enable
    /// sequence and the stop sequence. RT-safe.
    pub fn end_cycle(&mut self, now_us: u64) {
        let phase = self.phase;
        let cyclic = matches!(phase, Phase::Enable | Phase::Run)
            || (phase == Phase::Stopped && self.pdos_started);
        if cyclic {
            let mut lost = None;
            let mut missed = 0;
            let cycle = self.cycle;
            let loss_cycles = self.cfg.feedback_loss_cycles;
            let lockstep = self.cfg.timing.is_some_and(|t| t.lockstep);
            let first_within = if lockstep {
                FIRST_FEEDBACK_LOCKSTEP_CYCLES
            } else {
                loss_cycles.saturating_mul(FIRST_FEEDBACK_FACTOR)
            };
            let mut silent = None;
            for n in self.nodes.iter_mut() {
                if phase == Phase::Enable && !n.ever_fresh {
                    n.never_fresh_cycles = n.never_fresh_cycles.saturating_add(1);
                    if n.never_fresh_cycles >= first_within && silent.is_none() {
                        silent = Some(n.node);
                    }
                }
                if n.fresh {
                    n.missing_streak = 0;
                    n.feedback_age = 0;
                    if let Some(fb) = n.feedback {
                        if n.rest_prev
                            .is_some_and(|p| (fb.position - p).abs() <= REST_COUNTS)
                        {
                            n.rest_cycles = n.rest_cycles.saturating_add(1);
                        } else {
                            n.rest_cycles = 0;
                        }
                        n.rest_prev = Some(fb.position);
                    }
                } else {
                    missed += 1;
                    n.missing_streak = n.missing_streak.saturating_add(1);
                    n.feedback_age = n.feedback_age.saturating_add(1);
                    n.rest_prev = None;
                    n.rest_cycles = 0;
                    if n.missing_streak >= loss_cycles && phase != Phase::Enable {
                        if n.lost.is_none() {
                            n.lost = Some((LossKind::Feedback, cycle));
                        }
                        if n.is_drive && lost.is_none() {
                            lost = Some(n.node);
                        }
                    }
                }
            }
            // The first cycle after NMT start may legitimately see no PDO yet.
            if phase == Phase::Run {
                self.missed_feedback += missed;
            }
            if let Some(node) = silent {
                self.stop(
                    StopReason::NoFeedback {
                        node,
                        cob_id: 0x180 + u16::from(node),
                        cycles: first_within,
                    },
                    now_us,
                );
            }
            if let Some(node) = lost {
                if phase == Phase::Run {
                    self.stop(StopReason::FeedbackLost { node }, now_us);
                }
            }
            let hb_now = self.hb_now(now_us);
            let timed_out = self.heartbeat.check(hb_now);
            // Lockstep on the cycle's time base: a node whose TPDOs are fresh is alive; its
            // clock is slower. On the wall clock a timeout is a timeout.
            let lockstep = lockstep && !self.cfg.heartbeat_wall_clock;
            for node in timed_out.iter() {
                if let Some(n) = self.nodes.iter_mut().find(|n| n.node == node) {
                    if n.lost.is_none() && !(lockstep && n.missing_streak == 0) {
                        n.lost = Some((LossKind::Heartbeat, cycle));
                    }
                }
            }
            let first_lost = timed_out.as_slice().first().copied();
            if let Some(node) = first_lost {
                if phase == Phase::Run {
                    let alive = self
                        .nodes
                        .iter()
                        .find(|n| n.node == node)
                        .is_some_and(|n| n.missing_streak == 0);
                    if lockstep && alive {
                        self.stop(
                            StopReason::ConfigMismatch {
                                node,
                                what: ConfigItem::HeartbeatTimeBase,
                                plant: 0,
                                target: u32::from(self.cfg.heartbeat_ms) * 1000,
                            },
                            now_us,
                        );
                    } else {
                        self.stop(StopReason::HeartbeatLost { node }, now_us);
                    }
                }
            }
        }
        // The stop sequence: quick stop until every drive is safe (or the timeout), then
        // disable voltage.
        if let StopStage::QuickStop { since_us } = self.stage {
            let timed_out = now_us.saturating_sub(since_us) >= self.cfg.quick_stop_timeout_us;
            let all_safe = !self.pdos_started
                || self.nodes.iter().filter(|n| n.is_drive).all(|n| {
                    n.lost.is_some()
                        || match n.power_state() {
                            Some(PowerState::QuickStopActive) => n.rest_cycles >= REST_CYCLES,
                            Some(
                                PowerState::OperationEnabled | PowerState::FaultReactionActive,
                            ) => false,
                            _ => true,
                        }
                });
            if all_safe || timed_out {
                self.begin_disable(!all_safe);
            }
        }
        // Next controlwords.
        let mut all_enabled = true;
        let cycle = self.cycle;
        for n in self.nodes.iter_mut().filter(|n| n.is_drive) {
            let sw = n.feedback.map_or(0, |f| f.statusword);
            // Statusword bit 7: a warning (the drive stays enabled): counted and reported.
            let warning = n.fresh && sw & 0x80 != 0;
            if warning && !n.sw_warning_prev && self.phase == Phase::Run {
                n.sw_warnings += 1;
                n.sw_warning_first.get_or_insert(cycle);
            }
            if n.fresh {
                n.sw_warning_prev = warning;
            }
            n.command.controlword = n.sequencer.next(sw);
            if PowerState::from_statusword(sw) != Some(PowerState::OperationEnabled) {
                all_enabled = false;
            }
        }
        if self.phase == Phase::Enable && all_enabled {
            self.reached_run = true;
            self.set_phase(Phase::Run, now_us);
        }
        if self.phase == Phase::Run {
            if let Some(node) = self
                .nodes
                .iter()
                .filter(|n| n.is_drive)
                .find(|n| n.power_state() != Some(PowerState::OperationEnabled))
                .map(|n| n.node)
            {
                let code = self
                    .nodes
                    .iter()
                    .find(|n| n.node == node)
                    .and_then(|n| n.last_emcy);
                self.stop(
                    StopReason::DriveFault {
                        node,
                        emcy_code: code.unwrap_or(0),
                    },
                    now_us,
                );
            }
        }
        self.cycle += 1;
    }

    /// Feedback of drive `axis` this cycle. RT-safe.
    pub fn axis_feedback(&self, axis: usize) -> Option<AxisFeedback> {
        let n = self.nodes.iter().filter(|n| n.is_drive).nth(axis)?;
        let fb = n.feedback?;
        Some(AxisFeedback {
            fresh: n.fresh,
            statusword: fb.statusword,
            motor_angle_rad: n.units.counts_to_motor_rad(fb.position),
            current_a: n.units.current_a(fb.current),
            position_counts: fb.position,
            age_cycles: n.feedback_age,
        })
    }

    /// The force sensor's last reading in newton (Fx, Fy, Fz; 0 for a channel not mapped, or
    /// without a sensor) and whether it is from this cycle. RT-safe.
    pub fn sensor_force(&self) -> ([f64; 3], bool) {
        let mut f = [0.0; 3];
        for (k, v) in f.iter_mut().enumerate() {
            *v = f64::from(self.sensor_raw[k]) * self.sensor_scale[k];
        }
        (f, self.sensor_fresh)
    }

    /// The force sensor's last raw channel values (as mapped, before scaling). RT-safe.
    pub fn sensor_raw(&self) -> [i32; 3] {
        self.sensor_raw
    }

    /// Newton per raw unit of each sensor channel (0 when not mapped or no sensor).
    pub fn sensor_scale(&self) -> [f64; 3] {
        self.sensor_scale
    }

    /// Sets the CSP / CSV target of drive `axis` (motor angle in rad, motor speed in rad/s)
    /// for the next RPDO; used when the drive profile maps 0x607A / 0x60FF (velocity units
    /// are taken as position units per second). Until it is called in a cycle (and while not
    /// running) the RPDO holds the drive's own position and zero velocity. RT-safe.
    pub fn set_command(&mut self, axis: usize, motor_angle_rad: f64, motor_speed_rad_s: f64) {
        let running = self.phase == Phase::Run;
        let Some(n) = self.nodes.iter_mut().filter(|n| n.is_drive).nth(axis) else {
            return;
        };
        if running {
            n.target_position = n.units.motor_rad_to_units(motor_angle_rad);
            n.target_velocity = n.units.motor_rad_to_units(motor_speed_rad_s);
            n.command_set = true;
        }
    }

    /// Sets the motor torque command of drive `axis` for the next RPDO (zero unless running).
    /// Returns the torque actually commanded after quantisation. RT-safe.
    pub fn set_motor_torque(&mut self, axis: usize, motor_torque_nm: f64) -> f64 {
        let running = self.phase == Phase::Run;
        let Some(n) = self.nodes.iter_mut().filter(|n| n.is_drive).nth(axis) else {
            return 0.0;
        };
        let raw = if running {
            n.units.torque_raw(motor_torque_nm)
        } else {
            0
        };
        n.command.target_torque = raw;
        n.units.torque_nm(raw)
    }

    /// Units drive `axis` reported.
    pub fn units(&self, axis: usize) -> DriveUnits {
        self.nodes
            .iter()
            .filter(|n| n.is_drive)
            .nth(axis)
            .map_or_else(DriveUnits::default, |n| n.units)
    }

    /// Drive `i`'s live state (in [`Master::drive_status`] order) for the HTTP status. RT-safe.
    pub fn drive_live(&self, i: usize) -> Option<DriveLive> {
        let n = self.nodes.iter().filter(|n| n.is_drive).nth(i)?;
        Some(DriveLive {
            node: n.node,
            nmt: n.nmt,
            statusword: n.feedback.map(|f| f.statusword),
            last_emcy: n.last_emcy,
            error_register: n.last_emcy_register,
            lost: n.lost.map(|(kind, _)| kind),
        })
    }

    /// Every drive's state (allocates: call off the cycle).
    pub fn drive_status(&self) -> Vec<DriveStatus> {
        self.nodes
            .iter()
            .filter(|n| n.is_drive)
            .map(|n| DriveStatus {
                node: n.node,
                nmt_state: n
                    .nmt
                    .map_or_else(|| "unknown".to_string(), |s| format!("{s:?}")),
                power_state: n
                    .feedback
                    .and_then(|f| PowerState::from_statusword(f.statusword))
                    .map_or_else(|| "unknown".to_string(), |s| format!("{s:?}")),
                statusword: n.feedback.map(|f| f.statusword),
                age_cycles: n.last_heard.map(|c| self.cycle.saturating_sub(c)),
                feedback_age_cycles: n.feedback_age,
                last_emcy: n.last_emcy,
                last_emcy_name: n.last_emcy.map(emcy_text),
                emcy: {
                    let count = n.emcy_count.min(EMCY_HISTORY);
                    (n.emcy_count - count..n.emcy_count)
                        .map(|i| {
                            let code = n.emcy_history[i % EMCY_HISTORY];
                            EmcyEntry {
                                code,
                                name: emcy_text(code),
                            }
                        })
                        .collect()
                },
                lost: n.lost.map(|(kind, cycle)| LostNode {
                    node: n.node,
                    kind,
                    cycle,
                }),
                units: n.units,
                timing_check: n.timing_check,
                plant_timing_mode: n.plant_mode,
                plant_lockstep_period_us: n.plant_period_us,
            })
            .collect()
    }

    /// Foreign and duplicate traffic seen so far.
    pub fn intruders(&self) -> &IntruderCounts {
        &self.intruders
    }

    /// What the run should warn about: unchecked timing, foreign traffic let through by a
    /// `warn` policy, duplicate boot-ups. Allocates: call off the cycle.
    pub fn warnings(&self) -> Vec<String> {
        let mut w = Vec::new();
        for n in self.nodes.iter().filter(|n| n.is_drive) {
            match n.timing_check {
                TimingCheck::Unknown => w.push(format!(
                    "node {}: the plant does not report its timing (0x{OBJ_PLANT_TIMING:04X}:01 = 0x{:02X}, :02 = {}): mode and lockstep period not checked",
                    n.node,
                    n.plant_mode.unwrap_or(TIMING_MODE_UNKNOWN),
                    n.plant_period_us.unwrap_or(0)
                )),
                TimingCheck::Absent => w.push(format!(
                    "node {}: no 0x{OBJ_PLANT_TIMING:04X} (not plant-emulator?): mode and lockstep period not checked",
                    n.node
                )),
                TimingCheck::Ok | TimingCheck::NotChecked => {}
            }
        }
        for n in &self.nodes {
            if let Some(f) = n.failure {
                if Some(f) != self.stop_reason {
                    w.push(format!("also failed bring-up: {f}"));
                }
            }
            for note in n.notes.iter().flatten() {
                let node = n.node;
                w.push(match *note {
                    NodeNote::Skipped(index, sub, code) => format!(
                        "node {node}: optional object 0x{index:04X}:{sub:02X} not written: abort 0x{code:08X} ({})",
                        sdo_text(code)
                    ),
                    NodeNote::Fallback(index) => format!(
                        "node {node}: no 0x{index:04X} ({}): the fallback ({}) is used",
                        scaling_object_name(index),
                        if index == 0x6132 {
                            "0 decimal digits"
                        } else {
                            scaling_profile_key(index)
                        }
                    ),
                    NodeNote::ModesUnchecked => format!(
                        "node {node}: no 0x6502 (supported drive modes): mode {} not checked before writing 0x6060",
                        i8::from(self.cfg.mode)
                    ),
                    NodeNote::DeviceTypeZero => {
                        format!("node {node}: device type 0x1000 is 0 (no standard device profile)")
                    }
                });
            }
        }
        for n in self.nodes.iter().filter(|n| n.sw_warnings > 0) {
            w.push(format!(
                "node {}: statusword warning (0x6041 bit 7) set {} time(s) while running, first at cycle {}",
                n.node,
                n.sw_warnings,
                n.sw_warning_first.unwrap_or(0)
            ));
        }
        let logged = self.emcy_logged.min(EMCY_LOG);
        for k in self.emcy_logged - logged..self.emcy_logged {
            let (node, code, cycle) = self.emcy_log[k % EMCY_LOG];
            w.push(if code == 0 {
                format!("node {node}: EMCY 0x0000 (error reset) at cycle {cycle}")
            } else {
                format!(
                    "node {node}: EMCY 0x{code:04X} ({}) at cycle {cycle}: class 0x{:X} is a warning (emcy_fault_classes), the run went on",
                    emcy_text(code),
                    code >> 12
                )
            });
        }
        if self.emcy_logged > EMCY_LOG {
            w.push(format!(
                "{} earlier warning / error-reset EMCYs not listed",
                self.emcy_logged - EMCY_LOG
            ));
        }
        let i = &self.intruders;
        for (what, c) in [
            ("foreign RPDO", &i.foreign_rpdo),
            ("foreign SYNC", &i.foreign_sync),
            ("foreign NMT command", &i.foreign_nmt),
            ("foreign SDO request", &i.foreign_sdo),
            ("duplicate TPDO", &i.duplicate_tpdo),
            ("unsolicited SDO response", &i.duplicate_sdo_response),
            ("foreign master heartbeat", &i.foreign_master_heartbeat),
        ] {
            if let (Some(cob), Some(cycle)) = (c.first_cob_id, c.first_cycle) {
                w.push(format!(
                    "{} {what} frame(s) on the bus, the first 0x{cob:03X} at cycle {cycle}",
                    c.count
                ));
            }
        }
        if i.duplicate_bootups > 0 {
            w.push(format!(
                "{} boot-up(s) beyond one per node after the NMT reset",
                i.duplicate_bootups
            ));
        }
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let mut x: u64 = 0xDEAD_BEEF_1234_5678;
        for i in 0..100_000u64 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let len = (x % 9) as usize;
            let data = x.to_le_bytes();
            let id = match x % 3 {
                0 => (x >> 16) as u16 & 0x7FF,
                1 => [0x181, 0x182, 0x190, 0x581, 0x582, 0x701, 0x081][(x >> 20) as usize % 7],
                _ => 0x700 + ((x >> 24) as u16 % 0x80),
            };
            out.clear();
            m.on_frame(&CanFrame::new(id, &data[..len]).unwrap(), i, &mut out);
            if i % 1000 == 0 {
                m.end_cycle(i);
                out.clear();
                m.begin_cycle(i, &mut out);
            }
        }
        assert!(m.malformed_frames() + m.unexpected_frames() > 0);
    }

    #[test]
    fn boot_timeout_names_the_missing_node() {
        let mut m = Master::new(MasterConfig::default()).unwrap();
        let mut out = Outbox::default();
        m.begin_cycle(0, &mut out);
        // Boot-ups of drive 1 and the sensor, not of drive 2.
        for id in [0x701u16, 0x710] {
            m.on_frame(&CanFrame::new(id, &[0]).unwrap(), 10, &mut out);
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

    #[test]
    fn units_convert_both_ways() {
        let u = DriveUnits::default();
        assert!((u.counts_to_motor_rad(10_000) - 2.0 * std::f64::consts::PI).abs() < 1e-12);
        assert!((u.current_a(1500) - 1.5).abs() < 1e-12);
        assert_eq!(u.torque_raw(0.1), 1000);
        assert_eq!(u.torque_raw(100.0), i16::MAX);
        assert!((u.torque_nm(1000) - 0.1).abs() < 1e-12);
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
                if self.silent || !self.operational {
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
                let cw = DriveRpdo1::decode(d).unwrap().controlword;
                let enabled = self.sw[i] & 0x6F == 0x27;
                self.sw[i] = match cw & 0x8F {
                    0x06 => 0x21,
                    0x07 => 0x23,
                    0x0F => 0x27,
                    0x02 | 0x82 if enabled || self.sw[i] & 0x6F == 0x07 => 0x07,
                    _ => 0x40,
                };
                if self.sw[i] != 0x27 && self.sw[i] != 0x07 {
                    self.velocity[i] = 0;
                }
            } else if (0x601..=0x67F).contains(&id) {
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
                    match self.refuse {
                        Some((i, s, code)) if i == index && s == sub => {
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
                self.m.set_rx_late(true);
                let late: Vec<CanFrame> = std::mem::take(&mut self.pending);
                for f in &late {
                    self.out.clear();
                    self.m.on_frame(f, now, &mut self.out);
                }
                self.m.set_rx_late(false);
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
                    self.m.on_frame(f, now, &mut self.out);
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

    #[test]
    fn a_missing_supervision_object_refuses_the_enable_with_a_clear_message() {
        let mut b = Bench::new(MasterConfig::default());
        b.refuse = Some((0x1016, 1, 0x0602_0000));
        b.run_until(Phase::Stopped, 200);
        let r = b.m.stop_reason().unwrap();
        assert_eq!(
            r,
            StopReason::SdoFailed {
                node: 1,
                index: 0x1016,
                sub: 1,
                abort_code: 0x0602_0000
            }
        );
        let msg = r.to_string();
        assert!(msg.contains("node 1"), "{msg}");
        assert!(msg.contains("0x1016:01"), "{msg}");
        assert!(msg.contains("0x06020000"), "{msg}");
        assert!(msg.contains("object does not exist"), "{msg}");
        assert!(!b.m.reached_run());
        // Never enabled: no RPDO ever asked for operation.
        assert!(!b.sent.iter().any(|f| (0x201..=0x202).contains(&f.id())));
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
    fn emcy_codes_have_names_and_every_reason_a_message() {
        assert_eq!(emcy_text(0x8130), "life guard error or heartbeat error");
        assert_eq!(emcy_text(0x8250), "RPDO timeout");
        assert_eq!(emcy_text(0x8612), "reference limit");
        assert_eq!(emcy_text(0x2399), "current");
        let m = StopReason::DriveFault {
            node: 2,
            emcy_code: 0x8130,
        }
        .to_string();
        assert!(
            m.contains("node 2") && m.contains("0x8130") && m.contains("heartbeat"),
            "{m}"
        );
        for r in [
            StopReason::BootTimeout { missing_node: 1 },
            StopReason::EnableTimeout { node: 1 },
            StopReason::FeedbackLost { node: 1 },
            StopReason::HeartbeatLost { node: 1 },
            StopReason::WrongDeviceType {
                node: 1,
                device_type: 5,
            },
            StopReason::LimitChanged {
                node: 1,
                index: 0x6072,
                expected: 1,
                read: 2,
            },
        ] {
            assert!(r.to_string().contains("node 1"), "{r}");
        }
        assert!(StopReason::CycleStall {
            late_us: 4200,
            budget_us: 3000
        }
        .to_string()
        .contains("4200 us"));
        assert!(StopReason::Signal { signal: 15 }
            .to_string()
            .contains("SIGTERM"));
    }

    #[test]
    fn emcy_history_is_reported_by_name() {
        let mut b = Bench::new(MasterConfig::default());
        b.run_until(Phase::Run, 200);
        let emcy = CanFrame::new(0x081, &[0x50, 0x82, 0x10, 0, 0, 0, 0, 0]).unwrap();
        b.out.clear();
        b.m.on_frame(&emcy, b.now_us, &mut b.out);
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

    #[test]
    fn factor_group_and_interpolation_period() {
        let tau = 2.0 * std::f64::consts::PI;
        let inc = motor_rad_per_unit(Some((10_000, 1)), None, None).unwrap();
        assert!((inc - tau / 10_000.0).abs() < 1e-15);
        let user = motor_rad_per_unit(Some((10_000, 1)), Some((60, 1)), Some((3600, 1))).unwrap();
        assert!((user - tau * 60.0 / 3600.0).abs() < 1e-15);
        assert!(motor_rad_per_unit(None, None, None).is_none());
        assert!(motor_rad_per_unit(Some((1, 1)), Some((0, 1)), Some((1, 1))).is_none());
        assert_eq!(interpolation_period(1000), Some((1, -3)));
        assert_eq!(interpolation_period(500), Some((5, -4)));
        assert_eq!(interpolation_period(250), Some((25, -5)));
        assert_eq!(interpolation_period(1234), None);
    }

    fn inject(b: &mut Bench, id: u16, data: &[u8]) {
        b.out.clear();
        b.m.on_frame(&CanFrame::new(id, data).unwrap(), b.now_us, &mut b.out);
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
}
