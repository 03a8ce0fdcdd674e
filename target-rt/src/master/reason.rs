//! Why the master stops ([`StopReason`]) and the messages that say so.

use rig_canopen::cob;
use rig_profile::objects as obj;

use super::{Phase, OBJ_PLANT_TIMING};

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

pub(super) fn mode_name(lockstep: u32) -> &'static str {
    match lockstep {
        0 => "realtime",
        1 => "lockstep",
        _ => "unknown",
    }
}

pub(super) fn nmt_command_name(cs: u8) -> &'static str {
    match cs {
        0x01 => "start",
        0x02 => "stop",
        0x80 => "enter pre-operational",
        0x81 => "reset node",
        0x82 => "reset communication",
        _ => "unknown command",
    }
}

/// The name of a 0x1018 sub-index.
pub(super) fn identity_name(sub: u8) -> &'static str {
    match sub {
        1 => "vendor-ID",
        2 => "product code",
        3 => "revision number",
        4 => "serial number",
        _ => "identity",
    }
}

pub(super) fn nmt_state_name(state: u8) -> &'static str {
    match state {
        0x00 => "BOOT-UP",
        0x04 => "STOPPED",
        0x05 => "OPERATIONAL",
        0x7F => "PRE-OPERATIONAL",
        _ => "an unknown state",
    }
}

/// Why the master stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum StopReason {
    /// A node sent no boot-up within the boot timeout after the NMT reset.
    BootTimeout {
        /// The first node without a boot-up.
        missing_node: u8,
    },
    /// An SDO transfer of bring-up or a limit re-read failed (abort or timeout).
    SdoFailed {
        /// The node id.
        node: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// SDO abort code.
        abort_code: u32,
    },
    /// An object the run needs does not exist on the node (found when mapping it: abort
    /// 0x06020000 / 0x06090011), e.g. 0x6040 / 0x6041 or the mode's target.
    MissingObject {
        /// The node id.
        node: u8,
        /// The missing object.
        index: u16,
        /// Its sub-index.
        sub: u8,
        /// The mapping parameter it was being mapped into, and the entry's sub-index.
        mapping: u16,
        /// The entry's sub-index in the mapping.
        map_sub: u8,
        /// SDO abort code.
        abort_code: u32,
    },
    /// 0x1000 names another device profile.
    WrongDeviceType {
        /// The node id.
        node: u8,
        /// 0x1000 as read.
        device_type: u32,
    },
    /// 0x1018 (identity) differs from what the profile file expects for this node id: another
    /// device (or another revision) answers at that id. Checked before anything is written.
    IdentityMismatch {
        /// The node id.
        node: u8,
        /// 0x1018 sub-index: 1 vendor-ID, 2 product code, 3 revision number, 4 serial number.
        sub: u8,
        /// The expected value.
        expected: u32,
        /// The node's value.
        read: u32,
        /// Where `expected` comes from.
        source: super::IdentitySource,
    },
    /// The drive accepted none of the master supervisions (0x1016:1 heartbeat consumer,
    /// 0x1006 SYNC period, 0x1400:5 RPDO deadline): it would not notice a lost master.
    NoMasterSupervision {
        /// The node id.
        node: u8,
    },
    /// A DCF value (`--dcf`) was refused by the node (SDO abort).
    DcfRefused {
        /// The node id.
        node: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The value written.
        value: u32,
        /// SDO abort code.
        abort_code: u32,
    },
    /// A drive was found in FAULT at bring-up (before anything was written) and
    /// `reset_faults` is off: it is not reset nor enabled.
    FaultAtBringup {
        /// The node id.
        node: u8,
        /// Its 0x603F error code (0: not readable).
        error_code: u16,
    },
    /// A drive was found enabled (OPERATION ENABLED) or in QUICK STOP ACTIVE at bring-up:
    /// another master may be driving it; it is not touched.
    DriveNotIdle {
        /// The node id.
        node: u8,
        /// Its statusword 0x6041.
        statusword: u16,
    },
    /// A drive did not reach OPERATION ENABLED within the enable timeout.
    EnableTimeout {
        /// The node id.
        node: u8,
        /// Its last statusword (None: no feedback TPDO arrived).
        statusword: Option<u16>,
        /// The last EMCY it sent (None: none since NMT start... or bring-up).
        emcy_code: Option<u16>,
    },
    /// A drive stayed in Fault through the bounded fault resets of the enable sequence.
    FaultPersists {
        /// The node id.
        node: u8,
        /// Fault resets sent.
        resets: u32,
        /// The last EMCY code (0: none).
        emcy_code: u16,
    },
    /// A drive's feedback TPDO stopped while running.
    FeedbackLost {
        /// The node id.
        node: u8,
    },
    /// More than `feedback_loss_window_rate` of a drive's feedback was missing over the last
    /// `window` cycles while running (sparse feedback that never missed
    /// `feedback_loss_cycles` in a row).
    FeedbackLossWindow {
        /// The node id.
        node: u8,
        /// Cycles without its feedback in the window.
        missed: u32,
        /// The window (cycles).
        window: u32,
    },
    /// A node's heartbeat timed out while running.
    HeartbeatLost {
        /// The node id.
        node: u8,
    },
    /// A drive left OPERATION ENABLED while running, or sent a fault-class EMCY.
    DriveFault {
        /// The node id.
        node: u8,
        /// The last EMCY code (0: none).
        emcy_code: u16,
    },
    /// The run's bound (cycles / duration) or a stop request (HTTP, library caller).
    Requested,
    /// The application's controller failed (a step error, a non-finite command, or its step
    /// time over budget too often); the report's `controller.fault` says which.
    ControllerFault,
    /// SIGINT / SIGTERM (the signal number).
    Signal {
        /// The signal number.
        signal: i32,
    },
    /// A value written during bring-up read back differently.
    VerifyMismatch {
        /// The node id.
        node: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// The value written.
        written: u32,
        /// The value read back.
        read: u32,
    },
    /// A limit (0x6072 / 0x6073) re-read while running no longer has the value written.
    LimitChanged {
        /// The node id.
        node: u8,
        /// Object index.
        index: u16,
        /// The value configured.
        expected: u32,
        /// The value read back.
        read: u32,
    },
    /// The cycle thread woke `late_us` after its deadline, beyond the budget.
    CycleStall {
        /// How late (us).
        late_us: u64,
        /// The budget (us).
        budget_us: u64,
    },
    /// `count` consecutive cycles overran their deadline.
    Overruns {
        /// How many.
        count: u32,
    },
    /// An RPDO to one of the master's nodes that it did not send (its own are not echoed).
    ForeignRpdo {
        /// The node id.
        node: u8,
        /// The frame's COB-ID.
        cob_id: u16,
    },
    /// A SYNC (0x080) received: a second SYNC producer.
    ForeignSync {
        /// The frame's COB-ID.
        cob_id: u16,
    },
    /// An NMT command (0x000) received: another NMT master.
    ForeignNmt {
        /// The NMT command specifier.
        command: u8,
        /// The node id.
        node: u8,
    },
    /// An SDO request (0x600 + n) to one of the master's nodes from another client.
    ForeignSdo {
        /// The node id.
        node: u8,
        /// The frame's COB-ID.
        cob_id: u16,
    },
    /// A second TPDO for one SYNC from one node: two devices answer for that node id.
    DuplicateTpdo {
        /// The node id.
        node: u8,
        /// The frame's COB-ID.
        cob_id: u16,
    },
    /// A second end-of-answer marker (0x1F000080) echoing one SYNC's counter (lockstep): a
    /// stranger forges the plant's marker, or two plants answer.
    DuplicateAnswerEnd {
        /// The SYNC counter both echoed.
        counter: u8,
    },
    /// An SDO response while no request of the master was open: a second device answers.
    DuplicateSdoResponse {
        /// The node id.
        node: u8,
        /// The frame's COB-ID.
        cob_id: u16,
    },
    /// The master's own heartbeat id (0x700 + 0x7F) from someone else: a second master.
    ForeignMasterHeartbeat {
        /// The frame's COB-ID.
        cob_id: u16,
    },
    /// A boot-up of a node after it was booted and configuration had begun: it reset under
    /// the master and lost its configuration (or a second node with its id booted).
    NodeReset {
        /// The node id.
        node: u8,
        /// The phase it came in.
        phase: Phase,
    },
    /// A node's heartbeat left OPERATIONAL after it had reported OPERATIONAL.
    NodeStateChanged {
        /// The node id.
        node: u8,
        /// The heartbeat's state byte.
        state: u8,
    },
    /// The plant and target-rt disagree on their timing (mode, lockstep period, time base).
    ConfigMismatch {
        /// The node id.
        node: u8,
        /// What differs.
        what: ConfigItem,
        /// The plant's value.
        plant: u32,
        /// target-rt's value.
        target: u32,
    },
    /// A feedback TPDO whose length is not that of its mapping.
    MalformedFeedback {
        /// The node id.
        node: u8,
        /// The frame's COB-ID.
        cob_id: u16,
        /// Its length.
        len: u8,
        /// The value configured.
        expected: u8,
    },
    /// No feedback TPDO at all for `cycles` cycles after NMT start.
    NoFeedback {
        /// The node id.
        node: u8,
        /// The frame's COB-ID.
        cob_id: u16,
        /// Cycles waited.
        cycles: u32,
    },
    /// A scaling object is missing and the profile file gives no value for it.
    UnknownScaling {
        /// The node id.
        node: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
    },
    /// 0x6502 does not list the configured mode.
    ModeNotSupported {
        /// The node id.
        node: u8,
        /// The configured mode.
        mode: i8,
        /// 0x6502 as read.
        supported: u32,
    },
    /// 0x6061 does not show the mode written to 0x6060.
    ModeNotAccepted {
        /// The node id.
        node: u8,
        /// The configured mode.
        mode: i8,
        /// 0x6061 as read.
        display: i8,
    },
    /// A PDO mapping (written or read back) target-rt cannot use.
    BadMapping {
        /// The node id.
        node: u8,
        /// Object index.
        index: u16,
        /// What differs.
        what: &'static str,
    },
    /// A CiA 404 channel's physical unit (0x6131) is not newton.
    WrongUnit {
        /// The node id.
        node: u8,
        /// Object index.
        index: u16,
        /// Sub-index.
        sub: u8,
        /// 0x6131 as read.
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

pub(super) fn scaling_object_name(index: u16) -> &'static str {
    match index {
        obj::MOTOR_RATED_CURRENT => "motor rated current",
        obj::MOTOR_RATED_TORQUE => "motor rated torque",
        obj::POSITION_ENCODER_RESOLUTION => "position encoder resolution",
        obj::AI_PHYSICAL_UNIT => "AI physical unit (CiA 404)",
        obj::AI_DECIMAL_DIGITS => "AI decimal digits (CiA 404)",
        obj::TPDO1_MAPPING => "force sensor TPDO1 mapping",
        _ => "scaling object",
    }
}

pub(super) fn scaling_profile_key(index: u16) -> &'static str {
    match index {
        obj::MOTOR_RATED_CURRENT => "drive.rated_current_ma",
        obj::MOTOR_RATED_TORQUE => "drive.rated_torque_mnm",
        obj::POSITION_ENCODER_RESOLUTION => "drive.encoder_increments / drive.motor_revolutions",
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

/// The CiA 402 name of a power state.
pub(super) fn power_state_name(s: rig_cia402::PowerState) -> &'static str {
    use rig_cia402::PowerState as P;
    match s {
        P::NotReadyToSwitchOn => "NOT READY TO SWITCH ON",
        P::SwitchOnDisabled => "SWITCH ON DISABLED",
        P::ReadyToSwitchOn => "READY TO SWITCH ON",
        P::SwitchedOn => "SWITCHED ON",
        P::OperationEnabled => "OPERATION ENABLED",
        P::QuickStopActive => "QUICK STOP ACTIVE",
        P::FaultReactionActive => "FAULT REACTION ACTIVE",
        P::Fault => "FAULT",
    }
}

/// What an object the master maps is (for a refusal naming it).
pub(super) fn needed_object_name(index: u16) -> &'static str {
    match index {
        obj::CONTROLWORD => "controlword",
        obj::STATUSWORD => "statusword",
        obj::TARGET_POSITION => "target position, CSP",
        obj::TARGET_VELOCITY => "target velocity, CSV",
        obj::TARGET_TORQUE => "target torque, CST",
        obj::MODES_OF_OPERATION => "modes of operation",
        0x6064 => "position actual value",
        0x6063 => "position actual internal value",
        0x60B1 => "velocity offset",
        0x60B2 => "torque offset",
        _ => "mapped by the profile file",
    }
}

pub(super) fn sdo_text(code: u32) -> &'static str {
    rig_canopen::SdoAbort(code).text()
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            StopReason::BootTimeout { missing_node } => write!(
                f,
                "node {missing_node}: no boot-up (heartbeat 0x{:03X}) after the NMT reset",
                cob::HEARTBEAT_BASE + u16::from(missing_node)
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
            StopReason::IdentityMismatch {
                node,
                sub,
                expected,
                read,
                source,
            } => {
                write!(
                    f,
                    "node {node}: identity 0x1018:{sub:02X} ({}) is 0x{read:08X}, ",
                    identity_name(sub)
                )?;
                match source {
                    super::IdentitySource::ProfileFile => write!(
                        f,
                        "the profile file expects 0x{expected:08X} (identity.\"{node}\")"
                    )?,
                    super::IdentitySource::Cli => {
                        write!(f, "--expect-identity expects 0x{expected:08X}")?
                    }
                    super::IdentitySource::Dcf => write!(
                        f,
                        "the DCF (--dcf {node}=...) expects 0x{expected:08X} (0x1018 ParameterValue)"
                    )?,
                }
                write!(
                    f,
                    ": another device answers at this node id; nothing was configured"
                )
            }
            StopReason::NoMasterSupervision { node } => write!(
                f,
                "node {node}: the drive has none of 0x1016:01 (heartbeat consumer), 0x1006 (SYNC period) and 0x1400:05 (RPDO deadline): it would not notice a lost master; refused before enable"
            ),
            StopReason::DcfRefused {
                node,
                index,
                sub,
                value,
                abort_code,
            } => write!(
                f,
                "node {node}: DCF value 0x{index:04X}:{sub:02X} = 0x{value:X} ({value}) refused with abort 0x{abort_code:08X} ({}); the drive is not enabled",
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
            StopReason::MissingObject {
                node,
                index,
                sub,
                mapping,
                map_sub,
                abort_code,
            } => write!(
                f,
                "node {node}: object 0x{index:04X}:{sub:02X} ({}) does not exist on this drive (abort 0x{abort_code:08X} mapping it into 0x{mapping:04X}:{map_sub:02X}): the run needs it; nothing was enabled",
                needed_object_name(index)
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
            StopReason::FaultAtBringup { node, error_code } => write!(
                f,
                "node {node}: found in FAULT at bring-up, 0x603F = 0x{error_code:04X} ({}); not reset nor enabled (set reset_faults=true to clear it)",
                emcy_text(error_code)
            ),
            StopReason::DriveNotIdle { node, statusword } => write!(
                f,
                "node {node}: found {} at bring-up (statusword 0x{statusword:04X}): another master may drive it; not touched",
                match rig_cia402::PowerState::from_statusword(statusword) {
                    Some(rig_cia402::PowerState::QuickStopActive) => "in QUICK STOP ACTIVE",
                    _ => "enabled (OPERATION ENABLED)",
                }
            ),
            StopReason::EnableTimeout {
                node,
                statusword,
                emcy_code,
            } => {
                write!(
                    f,
                    "node {node}: did not reach OPERATION ENABLED within the enable timeout (--enable-timeout-ms, default 2000 ms): "
                )?;
                match statusword {
                    None => write!(f, "no feedback TPDO (statusword) arrived")?,
                    Some(sw) => {
                        let state = rig_cia402::PowerState::from_statusword(sw);
                        write!(
                            f,
                            "it stayed in {} (statusword 0x{sw:04X}{})",
                            state.map_or("no CiA 402 state", power_state_name),
                            if sw & 0x0080 != 0 { ", bit 7 warning set" } else { "" }
                        )?;
                    }
                }
                match emcy_code {
                    Some(c) => write!(f, "; last EMCY 0x{c:04X} ({})", emcy_text(c))?,
                    None => write!(f, "; no EMCY")?,
                }
                let hint = match statusword.and_then(rig_cia402::PowerState::from_statusword) {
                    Some(rig_cia402::PowerState::SwitchOnDisabled) => {
                        "the drive did not take shutdown (0x06): typically STO / an enable input low, parameters the drive requires after boot not written (e.g. motor data), or a manufacturer enable object (drive manual; the EMCY code names the vendor's reason)"
                    }
                    Some(rig_cia402::PowerState::NotReadyToSwitchOn) => {
                        "the drive is still initialising"
                    }
                    Some(
                        rig_cia402::PowerState::ReadyToSwitchOn
                        | rig_cia402::PowerState::SwitchedOn,
                    ) => {
                        "the drive did not take switch on / enable operation: no power-stage supply, a drive that drops commands sent too soon after a transition (a least time between transitions: --enable-step-ms NODE=MS), or a commutation search or brake that needs a longer --enable-timeout-ms"
                    }
                    _ => "a drive that needs longer (commutation search, brake) needs a longer --enable-timeout-ms",
                };
                write!(f, ": {hint}")
            }
            StopReason::FeedbackLost { node } => write!(
                f,
                "node {node}: feedback TPDO1 (0x{:03X}, statusword 0x6041) lost",
                cob::TPDO_BASE[0] + u16::from(node)
            ),
            StopReason::FeedbackLossWindow {
                node,
                missed,
                window,
            } => write!(
                f,
                "node {node}: feedback TPDO1 (0x{:03X}) missing in {missed} of the last {window} cycles (above feedback_loss_window_rate)",
                cob::TPDO_BASE[0] + u16::from(node)
            ),
            StopReason::HeartbeatLost { node } => write!(
                f,
                "node {node}: heartbeat (0x{:03X}, 0x1017) timed out",
                cob::HEARTBEAT_BASE + u16::from(node)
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
            StopReason::DuplicateAnswerEnd { counter } => write!(
                f,
                "two end-of-answer markers 0x{:08X} for SYNC counter {counter}: a stranger forges the plant's marker, or two plants answer",
                rig_profile::LOCKSTEP_ANSWER_END_ID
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
                "node {node}: boot-up (0x{:03X}) in phase {phase:?}: the node reset under the master and lost its configuration, a second node answers for id {node}, or the drive sends its boot-up late (after it already answered SDO at bring-up)",
                cob::HEARTBEAT_BASE + u16::from(node)
            ),
            StopReason::NodeStateChanged { node, state } => write!(
                f,
                "node {node}: heartbeat 0x{:03X} reports {} (0x{state:02X}) after OPERATIONAL: the node left OPERATIONAL under the master, or a second node answers for id {node}",
                cob::HEARTBEAT_BASE + u16::from(node),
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
                    cob::HEARTBEAT_BASE + u16::from(node),
                    target / 1000
                ),
                ConfigItem::HeartbeatTimeBase => write!(
                    f,
                    "node {node}: time base differs: heartbeat 0x{:03X} every {} us of target-rt's lockstep time, 0x1017 = {} us (the plant's clock runs {:.2}x target-rt's): check --mode and --period-us of both, or for a real drive (heartbeats on its own clock) use --heartbeat-clock wall",
                    cob::HEARTBEAT_BASE + u16::from(node),
                    plant,
                    target,
                    f64::from(target) / f64::from(plant.max(1))
                ),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
            StopReason::EnableTimeout {
                node: 1,
                statusword: Some(0x0240),
                emcy_code: Some(0xFF10),
            },
            StopReason::FeedbackLost { node: 1 },
            StopReason::HeartbeatLost { node: 1 },
            StopReason::WrongDeviceType {
                node: 1,
                device_type: 5,
            },
            StopReason::IdentityMismatch {
                node: 1,
                sub: 2,
                expected: 3,
                read: 4,
                source: crate::master::IdentitySource::Cli,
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
}
