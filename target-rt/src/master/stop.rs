//! The stop sequence: quick stop, the wait for the drives to be safe, disable voltage.

use rig_cia402::PowerState;

use super::{Master, Phase, StopReason};

/// Position change (counts per cycle) below which a drive counts as at rest.
pub(super) const REST_COUNTS: u32 = 2;

/// Consecutive cycles at rest that end the wait for a quick-stopped drive.
pub(super) const REST_CYCLES: u32 = 5;

/// Where a stop is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum StopStage {
    /// Not stopped.
    None,
    /// Quick stop commanded at `since_us`; waiting for the drives to be safe.
    QuickStop { since_us: u64 },
    /// Disable voltage commanded.
    Disable,
}

impl Master {
    /// Stops the run, controlled: every drive that is enabled gets quick stop (controlword
    /// 0x0002: it ramps per its 0x605A), the others disable voltage, torque commands go to
    /// zero; once every drive is safe (SWITCH ON DISABLED, or QUICK STOP ACTIVE at rest, or not
    /// enabled) or after `quick_stop_timeout_us`, every drive gets disable voltage. Only the
    /// first reason is kept. RT-safe.
    pub fn stop(&mut self, reason: StopReason, now_us: u64) {
        if self.phase != Phase::Stopped {
            self.stop_reason = Some(reason);
            self.stop_cycle = Some(self.cycle);
            for n in self.drives_mut() {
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

    pub(super) fn begin_disable(&mut self, timed_out: bool) {
        for n in self.drives_mut() {
            n.sequencer.request_disable();
            n.command.controlword = n.sequencer.next(n.feedback.map_or(0, |f| f.statusword));
            n.command.target_torque = 0;
        }
        self.quick_stop_cycles = Some(self.cycle - self.stop_cycle.unwrap_or(self.cycle));
        self.quick_stop_timed_out = timed_out;
        self.stage = StopStage::Disable;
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
            && self.drives().all(|n| {
                n.lost.is_some()
                    || !matches!(
                        n.power_state(),
                        Some(PowerState::OperationEnabled | PowerState::QuickStopActive)
                    )
            })
    }
}
