//! One cycle ([`Master::begin_cycle`], [`Master::end_cycle`]) and the application's side of
//! it: feedback in SI units, torque and CSP / CSV commands.

use rig_can::{CanFrame, Outbox};
use rig_canopen::cob;
use rig_canopen::nmt::{encode_nmt, NmtCommand, NmtState};
use rig_canopen::sdo::SdoClientEvent;
use rig_cia402::{PowerState, Statusword};

use super::pdo::DriveCommandRaw;
use super::stop::{StopStage, REST_COUNTS, REST_CYCLES};
use super::supervision::{FIRST_FEEDBACK_FACTOR, FIRST_FEEDBACK_LOCKSTEP_CYCLES};
use super::{ConfigItem, DriveUnits, LossKind, Master, Phase, StopReason};

/// Feedback of one cycle, per axis, in SI units (motor side).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AxisFeedback {
    /// True when this cycle's TPDO arrived.
    pub fresh: bool,
    /// 0x6041 statusword.
    pub statusword: u16,
    /// Motor angle (rad) of the position fed back.
    pub motor_angle_rad: f64,
    /// Motor current (A) of 0x6078.
    pub current_a: f64,
    /// The position as fed back (position units).
    pub position_counts: i32,
    /// Cycles since the last fresh TPDO (0 when fresh).
    pub age_cycles: u32,
}

impl Master {
    /// Starts a cycle: checks the deadlines (SDO, boot and enable timeouts; a stop they cause
    /// is already in this cycle's RPDOs), queues the RPDOs computed last cycle, then SYNC,
    /// then any NMT / SDO requests the bring-up needs. Call [`Master::on_frame`] for every frame received until
    /// [`Master::feedback_complete`] or the cycle's deadline, then [`Master::end_cycle`]. RT-safe.
    pub fn begin_cycle(&mut self, now_us: u64, out: &mut Outbox) {
        if !self.reset_sent {
            out.push(encode_nmt(NmtCommand::ResetCommunication, 0));
            self.reset_sent = true;
            self.phase_since_us = now_us;
        }
        // Deadlines first (SDO timeouts, boot and enable timeouts, a persistent fault): a stop
        // they cause sets the stop controlword at once, so it goes out with this cycle's RPDOs
        // rather than one cycle after an RPDO that still enables (a `master` fuzz finding).
        let phase_at_start = self.phase;
        for idx in 0..self.nodes.len() {
            let n = &mut self.nodes[idx];
            let polled = n.sdo.poll(now_us);
            if let SdoClientEvent::Aborted(abort) | SdoClientEvent::Failed { abort, .. } = polled {
                if let SdoClientEvent::Failed { send, .. } = polled {
                    out.push(send);
                }
                self.sdo_failed(idx, abort, now_us);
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
                        .map_or((0, None, None), |n| {
                            (n.node, n.feedback.map(|f| f.statusword), n.last_emcy)
                        });
                    let (node, statusword, emcy_code) = node;
                    self.stop(
                        StopReason::EnableTimeout {
                            node,
                            statusword,
                            emcy_code,
                        },
                        now_us,
                    );
                }
            }
            Phase::Configure | Phase::Run | Phase::Stopped => {}
        }
        for n in self.nodes.iter_mut() {
            n.fresh = false;
            n.answered = false;
        }
        self.sensor_fresh = false;
        self.answer_end = false;
        let pdo_phase = matches!(self.phase, Phase::Enable | Phase::Run | Phase::Stopped);
        if pdo_phase {
            for n in self.drives_mut() {
                let Some(layout) = n.rpdo else { continue };
                // CSP / CSV without a command this cycle hold where the drive is, with no
                // velocity offset (the torque offset stays: zero unless running).
                if !std::mem::take(&mut n.command_set) {
                    n.target_position = n.feedback.map_or(0, |f| f.position);
                    n.target_velocity = 0;
                    n.velocity_offset = 0;
                }
                let raw = DriveCommandRaw {
                    controlword: n.command.controlword,
                    target_torque: n.command.target_torque,
                    mode: n.command.mode,
                    target_position: n.target_position,
                    target_velocity: n.target_velocity,
                    velocity_offset: n.velocity_offset,
                    torque_offset: n.torque_offset,
                };
                // RPDO2 first: the drive latches both at the SYNC, and RPDO1's controlword
                // then comes last, as with RPDO1 alone.
                if let Some(second) = n.rpdo2 {
                    let (buf, len) = second.encode(&raw);
                    let id = cob::RPDO_BASE[1] + u16::from(n.node);
                    if let Ok(f) = CanFrame::new(id, &buf[..len]) {
                        out.push(f);
                    }
                }
                let (buf, len) = layout.encode(&raw);
                let id = cob::RPDO_BASE[0] + u16::from(n.node);
                if let Ok(f) = CanFrame::new(id, &buf[..len]) {
                    out.push(f);
                }
            }
        }
        if self.sync_enabled {
            let sync = self.sync.next_frame();
            self.sync_counter = sync.data().first().copied().unwrap_or(0);
            self.note_sync_for_markers(self.sync_counter);
            out.push(sync);
            self.credit_sync();
        }
        // The master's own heartbeat, on the cycle's time base (lockstep: the plant's clock).
        if let Some(hb) = self.master_heartbeat.as_mut() {
            if let Some(f) = hb.poll(now_us, NmtState::Operational) {
                out.push(f);
            }
        }

        // The phase's requests, unless the deadlines above just stopped or advanced it.
        match (phase_at_start, self.phase) {
            (Phase::Configure, Phase::Configure) => self.configure(now_us, out),
            (Phase::Run, Phase::Run) => self.monitor_limits(now_us, out),
            _ => {}
        }
    }

    /// True once any node has answered this cycle's SYNC with its TPDO (the plant is alive
    /// this cycle). RT-safe.
    pub fn feedback_any(&self) -> bool {
        self.nodes.iter().any(|n| n.fresh || n.answered)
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
            let window_rate = self.cfg.feedback_loss_window_rate;
            let mut sparse = None;
            for n in self.nodes.iter_mut() {
                if phase == Phase::Run && n.is_drive {
                    n.loss_window.push(!n.fresh);
                    if sparse.is_none() && n.loss_window.exceeds(window_rate) {
                        sparse = Some((n.node, n.loss_window.missed()));
                    }
                }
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
                        // Wrapping: the bus may carry any i32, and an encoder count that
                        // wraps from i32::MAX to i32::MIN moved one count.
                        if n.rest_prev.is_some_and(|p| {
                            fb.position.wrapping_sub(p).unsigned_abs() <= REST_COUNTS
                        }) {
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
                        cob_id: cob::TPDO_BASE[0] + u16::from(node),
                        cycles: first_within,
                    },
                    now_us,
                );
            }
            if let Some(node) = lost {
                if phase == Phase::Run {
                    self.stop(StopReason::FeedbackLost { node }, now_us);
                }
            } else if let Some((node, missed)) = sparse {
                self.stop(
                    StopReason::FeedbackLossWindow {
                        node,
                        missed,
                        window: super::loss_window::LOSS_WINDOW_CYCLES,
                    },
                    now_us,
                );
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
                || self.drives().all(|n| {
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
        let running = self.phase == Phase::Run;
        for n in self.drives_mut() {
            let sw = n.feedback.map_or(0, |f| f.statusword);
            // Statusword bit 7: a warning (the drive stays enabled): counted and reported.
            let warning = n.fresh && sw & Statusword::WARNING != 0;
            if warning && !n.sw_warning_prev && running {
                n.sw_warnings += 1;
                n.sw_warning_first.get_or_insert(cycle);
            }
            if n.fresh {
                n.sw_warning_prev = warning;
            }
            n.command.controlword = n.sequencer.next_at(sw, now_us);
            if PowerState::from_statusword(sw) != Some(PowerState::OperationEnabled) {
                all_enabled = false;
            }
        }
        if self.phase == Phase::Enable && all_enabled {
            self.reached_run = true;
            self.set_phase(Phase::Run, now_us);
        }
        if self.phase == Phase::Run {
            let left = self
                .drives()
                .find(|n| n.power_state() != Some(PowerState::OperationEnabled))
                .map(|n| (n.node, n.last_emcy.unwrap_or(0)));
            if let Some((node, emcy_code)) = left {
                self.stop(StopReason::DriveFault { node, emcy_code }, now_us);
            }
        }
        self.cycle += 1;
    }

    /// Feedback of drive `axis` this cycle. RT-safe.
    pub fn axis_feedback(&self, axis: usize) -> Option<AxisFeedback> {
        let n = self.drive(axis)?;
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
        let Some(n) = self.drive_mut(axis) else {
            return;
        };
        if running {
            n.target_position = n.units.motor_rad_to_units(motor_angle_rad);
            n.target_velocity = n.units.motor_rad_to_units(motor_speed_rad_s);
            n.command_set = true;
        }
    }

    /// Sets the CSP / CSV feed-forwards of drive `axis` for the next RPDO (0x60B1 in motor
    /// rad/s, taken as position units per second like 0x60FF; 0x60B2 in motor N·m), where
    /// the mapping carries them; call after [`Master::set_command`] in the same cycle. Zero
    /// unless running. Returns the torque offset actually commanded after quantisation
    /// (N·m at the motor). RT-safe.
    pub fn set_offsets(
        &mut self,
        axis: usize,
        motor_velocity_offset_rad_s: f64,
        motor_torque_offset_nm: f64,
    ) -> f64 {
        let running = self.phase == Phase::Run;
        let Some(n) = self.drive_mut(axis) else {
            return 0.0;
        };
        let (v, t) = if running {
            (
                n.units.motor_rad_to_units(motor_velocity_offset_rad_s),
                n.units.torque_raw(motor_torque_offset_nm),
            )
        } else {
            (0, 0)
        };
        n.velocity_offset = v;
        n.torque_offset = t;
        n.units.torque_nm(t)
    }

    /// Sets the motor torque command of drive `axis` for the next RPDO (zero unless running).
    /// Returns the torque actually commanded after quantisation. RT-safe.
    pub fn set_motor_torque(&mut self, axis: usize, motor_torque_nm: f64) -> f64 {
        let running = self.phase == Phase::Run;
        let Some(n) = self.drive_mut(axis) else {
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
        self.drives()
            .nth(axis)
            .map_or_else(DriveUnits::default, |n| n.units)
    }
}
