//! Supervision of what the nodes send: feedback TPDOs, heartbeats and the NMT state, EMCY,
//! foreign and duplicate traffic, and the run-phase re-reads of the limits.

use rig_can::{CanFrame, Outbox};
use rig_canopen::nmt::NmtState;
use rig_canopen::{classify, CobFunction};
use rig_profile::objects as obj;
use rig_profile::DriveTpdo1;

use super::bringup::MAX_CONFIG_RESTARTS;
use super::node::EMCY_HISTORY;
use super::{emcy_is_fault, Arrival, ConfigItem, IntruderAction, Master, Phase, StopReason};

/// How often one kind of foreign frame was seen, and the first one.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct IntruderCount {
    /// How many.
    pub count: u64,
    /// COB-ID of the first one.
    pub first_cob_id: Option<u32>,
    /// Master cycle of the first one.
    pub first_cycle: Option<u64>,
}

impl IntruderCount {
    pub(super) fn note(&mut self, cob_id: impl Into<u32>, cycle: u64) {
        self.count += 1;
        if self.first_cob_id.is_none() {
            self.first_cob_id = Some(cob_id.into());
            self.first_cycle = Some(cycle);
        }
    }
}

/// Foreign and duplicate traffic seen on the bus (the report's `intruders`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct IntruderCounts {
    /// RPDOs to the master's nodes that it did not send.
    pub foreign_rpdo: IntruderCount,
    /// SYNCs from another producer.
    pub foreign_sync: IntruderCount,
    /// NMT commands from another master.
    pub foreign_nmt: IntruderCount,
    /// SDO requests to the master's nodes from another client.
    pub foreign_sdo: IntruderCount,
    /// TPDO1s beyond one per SYNC from one node.
    pub duplicate_tpdo: IntruderCount,
    /// SDO responses without an open request of the master.
    pub duplicate_sdo_response: IntruderCount,
    /// Heartbeats with the master's own node id.
    pub foreign_master_heartbeat: IntruderCount,
    /// End-of-answer markers beyond one per SYNC (lockstep): someone forges the plant's
    /// marker, or two plants answer.
    pub duplicate_answer_end: IntruderCount,
    /// Boot-ups while waiting for boot-up beyond one per node (after the NMT reset).
    pub duplicate_bootups: u64,
}

/// Warning / error-reset EMCYs kept for the report.
pub(super) const EMCY_LOG: usize = 16;

/// Realtime: cycles after NMT start, in units of `feedback_loss_cycles`, within which a node
/// must have sent its first feedback TPDO.
pub(super) const FIRST_FEEDBACK_FACTOR: u32 = 10;

/// Lockstep: every SYNC is answered within its window, so a node silent for this many cycles
/// after NMT start will not answer (the first SYNC may precede the start).
pub(super) const FIRST_FEEDBACK_LOCKSTEP_CYCLES: u32 = 3;

/// SYNCs a node may be behind with its TPDO1, beyond `feedback_loss_cycles`, before a
/// further TPDO counts as a duplicate: a plant that stalls answers the SYNCs it missed in a
/// burst, and one that stalls longer is lost anyway.
pub(super) const TPDO_CREDIT_SLACK: u32 = 2;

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
    /// The node id.
    pub node: u8,
    /// What was lost.
    pub kind: LossKind,
    /// Master cycle at which it was found lost.
    pub cycle: u64,
}

impl Master {
    // Run phase: one SDO re-read of 0x6072 / 0x6073 every `limit_check_interval_us`,
    // round-robin over drives and the two objects. RT-safe.
    pub(super) fn monitor_limits(&mut self, now_us: u64, out: &mut Outbox) {
        if self.cfg.limit_check_interval_us == 0 || now_us < self.monitor_next_us {
            return;
        }
        let drives = self.drives().count();
        if drives == 0 {
            return;
        }
        let k = self.monitor_cursor % (2 * drives);
        let (index, expected) = if k.is_multiple_of(2) {
            (obj::MAX_TORQUE, u32::from(self.cfg.max_torque_permille))
        } else {
            (obj::MAX_CURRENT, u32::from(self.cfg.max_current_permille))
        };
        let Some(n) = self.drive_mut(k / 2) else {
            return;
        };
        if n.sdo_busy {
            return;
        }
        // A drive without the limit object (skipped at bring-up, a warning) has nothing to
        // re-read.
        if n.notes
            .iter()
            .flatten()
            .any(|x| matches!(x, super::bringup::NodeNote::Skipped(i, 0, _) if *i == index))
        {
            self.monitor_cursor = self.monitor_cursor.wrapping_add(1);
            return;
        }
        out.push(n.sdo.upload(n.node_id, index, 0, now_us));
        n.sdo_busy = true;
        n.monitor = Some((index, expected));
        self.monitor_cursor = self.monitor_cursor.wrapping_add(1);
        self.monitor_next_us = now_us + self.cfg.limit_check_interval_us;
    }

    /// Handles one received frame that arrived as `arrival` says. RT-safe.
    pub fn on_frame(&mut self, f: &CanFrame, now_us: u64, arrival: Arrival, out: &mut Outbox) {
        if f.is_extended() && f.id() == rig_profile::LOCKSTEP_ANSWER_END_ID && !f.is_remote() {
            self.on_answer_end(f, now_us, arrival);
            return;
        }
        if !f.is_classic_data() {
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
            if let Some(n) = self.node_mut(node) {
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
        if arrival == Arrival::Late {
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
                let Some(idx) = self.own_node(node) else {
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
                let Some(idx) = self.own_node(node) else {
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
                let Some(idx) = self.own_node(node) else {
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
                let Some(idx) = self.own_node(node) else {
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

    /// A SYNC went out (or a foreign one was seen): after NMT start every node owes one more
    /// TPDO1 (capped, see [`TPDO_CREDIT_SLACK`]). RT-safe.
    pub(super) fn credit_sync(&mut self) {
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

    /// The index of `node` among the master's nodes; a frame of any other node is counted as
    /// unexpected. RT-safe.
    fn own_node(&mut self, node: u8) -> Option<usize> {
        let idx = self.index_of(node);
        if idx.is_none() {
            self.unexpected_frames += 1;
        }
        idx
    }

    /// Frames nobody but the master may send, or that name the master's own node id: counted,
    /// and a stop unless the class's policy is `warn`. True when the frame was one. RT-safe.
    pub(super) fn intruder(&mut self, func: CobFunction, f: &CanFrame, now_us: u64) -> bool {
        let id = f.id() as u16;
        let cycle = self.cycle;
        let p = self.cfg.intruder_policy;
        let (action, reason) = match func {
            CobFunction::Sync => {
                self.intruders.foreign_sync.note(id, cycle);
                // The drives answer any SYNC: its TPDOs are not duplicates, and the plant's
                // end-of-answer marker for it (echoing its counter) is not a second marker for
                // an own SYNC with that counter.
                self.credit_sync();
                if let [counter] = *f.data() {
                    self.note_sync_for_markers(counter);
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
    pub(super) fn on_heartbeat(&mut self, idx: usize, state: NmtState, now_us: u64) {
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
}
