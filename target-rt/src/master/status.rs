//! What the run report, the HTTP status and the live view show of the master.

use rig_canopen::nmt::NmtState;
use rig_cia402::PowerState;
use rig_profile::objects as obj;

use super::bringup::{NodeNote, OBJ_PLANT_TIMING, TIMING_MODE_UNKNOWN};
use super::node::EMCY_HISTORY;
use super::reason::{scaling_object_name, scaling_profile_key, sdo_text};
use super::supervision::EMCY_LOG;
use super::{emcy_text, DriveUnits, IntruderCounts, LossKind, LostNode, Master, TimingCheck};

/// One EMCY code as the report shows it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EmcyEntry {
    /// The EMCY error code.
    pub code: u16,
    /// Its standard text.
    pub name: &'static str,
}

/// A drive's state as bring-up found it, before anything was written.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FoundAtBringup {
    /// 0x6041 as read.
    pub statusword: u16,
    /// Its CiA 402 power state.
    pub power_state: String,
    /// In FAULT: 0x603F.
    pub fault_code: Option<u16>,
    /// Standard text of `fault_code`.
    pub fault_text: Option<&'static str>,
    /// 0x1003:0, the number of errors in the history.
    pub error_count: Option<u32>,
    /// 0x1003:1.. as read (newest first; error code in the low 16 bits).
    pub error_history: Vec<EmcyEntry>,
    /// The fault was reset at the enable (`reset_faults`).
    pub fault_cleared: bool,
}

/// A drive's state as the report shows it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DriveStatus {
    /// The drive's node id.
    pub node: u8,
    /// NMT state from its heartbeat (`unknown` before the first).
    pub nmt_state: String,
    /// CiA 402 power state from its statusword (`unknown` before the first).
    pub power_state: String,
    /// The last statusword received.
    pub statusword: Option<u16>,
    /// Cycles since any frame of this node was last received (None: never heard).
    pub age_cycles: Option<u64>,
    /// Cycles since its last fresh feedback TPDO.
    pub feedback_age_cycles: u32,
    /// The last EMCY code received.
    pub last_emcy: Option<u16>,
    /// Standard text of `last_emcy`.
    pub last_emcy_name: Option<&'static str>,
    /// The last EMCY codes received from this node (oldest first, at most 8).
    pub emcy: Vec<EmcyEntry>,
    /// How and when (cycle) the node was lost, if it was.
    pub lost: Option<LostNode>,
    /// The units used for its feedback and commands.
    pub units: DriveUnits,
    /// The bring-up check of the plant's timing (0x2130).
    pub timing_check: TimingCheck,
    /// 0x2130:1 as read (0 realtime, 1 lockstep, 0xFF unknown).
    pub plant_timing_mode: Option<u8>,
    /// 0x2130:2 as read (lockstep period, us; 0 unknown).
    pub plant_lockstep_period_us: Option<u32>,
    /// What bring-up found before writing anything (`null`: not read).
    pub found_at_bringup: Option<FoundAtBringup>,
    /// Values of the node's DCF (`--dcf`) written and read back: all of them once its
    /// configuration completed, else 0.
    pub dcf_values: usize,
    /// TPDO1 / RPDO1 mappings written, `INDEX:SUB:BITS` (optional entries the drive lacks
    /// left out; empty with `write_pdos: false`).
    pub tpdo1: Vec<String>,
    /// See `tpdo1`.
    pub rpdo1: Vec<String>,
}

/// What the live view shows of a drive ([`Master::drive_live`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriveLive {
    /// The drive's node id.
    pub node: u8,
    /// NMT state from its heartbeat.
    pub nmt: Option<NmtState>,
    /// The last statusword received.
    pub statusword: Option<u16>,
    /// The last EMCY code received.
    pub last_emcy: Option<u16>,
    /// Error register of the last EMCY.
    pub error_register: Option<u8>,
    /// How it was lost, if it was.
    pub lost: Option<LossKind>,
}

impl Master {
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

    /// Drive `i`'s live state (in [`Master::drive_status`] order) for the HTTP status. RT-safe.
    pub fn drive_live(&self, i: usize) -> Option<DriveLive> {
        let n = self.drive(i)?;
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
        self.drives()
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
                found_at_bringup: n.found_statusword.map(|sw| FoundAtBringup {
                    statusword: sw,
                    power_state: PowerState::from_statusword(sw)
                        .map_or_else(|| "unknown".to_string(), |s| format!("{s:?}")),
                    fault_code: n.found_fault,
                    fault_text: n.found_fault.map(emcy_text),
                    error_count: n.value(super::bringup::OBJ_ERROR_HISTORY, 0),
                    error_history: n.error_history(),
                    fault_cleared: n.found_fault.is_some() && self.cfg.reset_faults,
                }),
                dcf_values: if n.configured && n.failure.is_none() {
                    self.cfg
                        .dcf
                        .iter()
                        .find(|d| d.node == n.node)
                        .map_or(0, |d| d.writes.len())
                } else {
                    0
                },
                tpdo1: if self.cfg.drive_profile.write_pdos {
                    map_text(&n.maps.tpdo1)
                } else {
                    Vec::new()
                },
                rpdo1: if self.cfg.drive_profile.write_pdos {
                    map_text(&n.maps.rpdo1)
                } else {
                    Vec::new()
                },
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
        for n in self.drives() {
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
                        "node {node}: optional object 0x{index:04X}:{sub:02X} not written: abort 0x{code:08X} ({}){}",
                        sdo_text(code),
                        absent_consequence(index, sub)
                    ),
                    NodeNote::FeedbackDropped(index, code) => format!(
                        "node {node}: 0x{index:04X} ({}) not mappable (abort 0x{code:08X}, {}): left out of TPDO1; the capture has no {} feedback from this drive",
                        if index == obj::CURRENT_ACTUAL { "current actual value" } else { "torque actual value" },
                        sdo_text(code),
                        if index == obj::CURRENT_ACTUAL { "current" } else { "torque" }
                    ),
                    NodeNote::OffsetDropped(index, code) => format!(
                        "node {node}: 0x{index:04X} ({}) not mappable (abort 0x{code:08X}, {}): left out of the RPDOs; the controller's {} feed-forward is not sent to this drive",
                        if index == 0x60B2 { "torque offset" } else { "velocity offset" },
                        sdo_text(code),
                        if index == 0x60B2 { "torque" } else { "velocity" }
                    ),
                    NodeNote::TorqueUnscaled => format!(
                        "node {node}: no 0x6076 (motor rated torque): torque is not scaled (this run neither commands nor feeds back torque)"
                    ),
                    NodeNote::Fallback(index) => format!(
                        "node {node}: no 0x{index:04X} ({}): the fallback ({}) is used",
                        scaling_object_name(index),
                        if index == obj::AI_DECIMAL_DIGITS {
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
                    NodeNote::FaultCleared(code) => format!(
                        "node {node}: found in FAULT at bring-up, 0x603F = 0x{code:04X} ({}), error history {}; cleared by fault reset (reset_faults)",
                        emcy_text(code),
                        n.error_history_text()
                    ),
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
            ("duplicate end-of-answer marker", &i.duplicate_answer_end),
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

/// What a drive without a supervision or limit object means for the run (the documented
/// fallback of docs/canopen.md, "target-rt and vendor drives"); empty for other objects.
fn absent_consequence(index: u16, sub: u8) -> &'static str {
    match (index, sub) {
        (rig_canopen::objects::COMMUNICATION_CYCLE_PERIOD, 0) => {
            ": the drive does not supervise SYNC (no SYNC timeout); a lost master is caught by its heartbeat consumer (0x1016) and the RPDO deadline (0x1400:05) only"
        }
        (obj::ABORT_CONNECTION_OPTION, 0) => {
            ": the drive's own reaction to a lost master (abort connection) is unknown; check it in the drive's manual"
        }
        (rig_canopen::objects::CONSUMER_HEARTBEAT, _) => {
            ": the drive does not supervise the master's heartbeat; a lost master is caught by SYNC (0x1006) and the RPDO deadline only"
        }
        (obj::MAX_TORQUE, 0) | (obj::MAX_CURRENT, 0) => {
            ": the master's limit is not in the drive; the drive's own limit applies"
        }
        _ => "",
    }
}

/// A mapping as `INDEX:SUB:BITS` entries (the profile file's notation). Allocates.
fn map_text(m: &super::pdo::PdoMap) -> Vec<String> {
    m.entries()
        .iter()
        .map(|e| format!("{:04X}:{:02X}:{}", e.index, e.sub, e.bits))
        .collect()
}
