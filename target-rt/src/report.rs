//! The machine-readable run report (`--report FILE`).

use serde::Serialize;

use crate::master::{DriveStatus, IntruderCounts, IntruderPolicy, LostNode, Phase, StopReason};
use crate::runner::Mode;
use rig_rt::stats::Percentiles;
use rig_rt::RtSetup;

/// Bus counters in the report: the JSON object `bus`, one key per field, counted over the
/// whole run (bring-up and stop included).
#[derive(Debug, Clone, Serialize)]
pub struct BusReport {
    /// `bus.url`: the bus as the endpoint describes itself, e.g.
    /// `udp://239.74.163.2:43113 on 127.0.0.1` or the SocketCAN interface.
    pub url: String,
    /// `bus.tx_frames`: frames handed to the medium.
    pub tx_frames: u64,
    /// `bus.rx_frames`: frames received from other nodes and passed to the master.
    pub rx_frames: u64,
    /// `bus.rx_rejected`: datagrams / frames the bus could not decode or validate (dropped).
    pub rx_rejected: u64,
    /// `bus.rx_echo_dropped`: the master's own frames seen again (multicast loop) and dropped.
    pub rx_echo_dropped: u64,
    /// `bus.rx_error_frames`: CAN error frames received (SocketCAN only; 0 on UDP).
    pub rx_error_frames: u64,
    /// `bus.send_errors`: frames not sent, refused by the bus or by a full outbox.
    pub send_errors: u64,
    /// `bus.unexpected_frames`: well-formed frames the master did not expect (other nodes,
    /// other services).
    pub unexpected_frames: u64,
    /// `bus.malformed_frames`: frames with a wrong length or content for their COB-ID.
    pub malformed_frames: u64,
}

/// Tracking quality of one axis over the run phase: one element of the JSON array `tracking`.
/// The error is the joint position reference minus the measured joint position.
#[derive(Debug, Clone, Serialize)]
pub struct AxisTracking {
    /// `node`: the CANopen node-ID of the axis's drive.
    pub node: u8,
    /// `rms_rad`: RMS of the position error (rad) over the run-phase steps.
    pub rms_rad: f64,
    /// `max_abs_rad`: largest absolute position error (rad) over the same steps.
    pub max_abs_rad: f64,
    /// `samples`: run-phase controller steps that contributed (0: both values are 0).
    pub samples: u64,
}

/// Why a realtime run ended abnormally.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AbnormalCause {
    /// The cycle thread ran late before the stop: past the stall budget (whatever the stop
    /// reason), or past the feedback window before a loss of feedback or heartbeat.
    HostStalled,
    /// The cycle kept its timing but the feedback stopped: the plant (or the bus) went silent.
    PlantSilent,
}

/// Exit codes of `target-rt` (also in the report's `exit_code`).
pub mod exit {
    /// The run reached its bound (or a stop command) and stopped cleanly.
    pub const OK: i32 = 0;
    /// Abnormal end: fault, lost node, bring-up failure, never reached the run phase, feedback
    /// loss rate above the threshold, or an error before the run.
    pub const ABNORMAL: i32 = 1;
    /// Stopped by a signal but the controlled stop was cut short (a second signal) or the
    /// drives did not reach a safe state within the quick stop bound.
    pub const SIGNAL_UNCLEAN: i32 = 3;
    /// Bring-up refused a drive by the state it was found in: FAULT (without
    /// `reset_faults`), enabled or in QUICK STOP ACTIVE (`fault_at_bringup`,
    /// `drive_not_idle`). Nothing was written to it.
    pub const DRIVE_STATE_REFUSED: i32 = 4;
    /// Stopped by a signal, controlled stop completed: 128 + the signal (130 SIGINT, 143
    /// SIGTERM), the shell convention.
    pub const fn signal(signal: i32) -> i32 {
        128 + signal
    }
}

/// Everything a run reports: the JSON document of `--report`, one key per field (nested
/// objects for the structured fields).
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// The process exit code for this outcome (see [`exit`]).
    pub exit_code: i32,
    /// `ok`, or what made the run fail, in words.
    pub outcome: String,
    /// The stop reason as a sentence naming node, object and code.
    pub stop_message: Option<String>,
    /// Whether every drive reached OPERATION ENABLED.
    pub reached_run: bool,
    /// Master cycle of the NMT start (master cycles, as `lost_nodes[].cycle`, count the
    /// bring-up too; `cycles` does not in lockstep).
    pub nmt_start_cycle: Option<u64>,
    /// Feedback TPDOs that arrived after their cycle (before the next SYNC went out).
    pub late_feedback: u64,
    /// Missed feedback over the TPDOs expected in the run phase.
    pub feedback_loss_rate: f64,
    /// The limit on `feedback_loss_rate` (a fraction, from the safety parameters): above it
    /// the run is abnormal even if it stopped cleanly.
    pub max_feedback_loss_rate: f64,
    /// Every node found lost, not only the first.
    pub lost_nodes: Vec<LostNode>,
    /// Realtime abnormal ends: host stall or silent plant.
    pub abnormal_cause: Option<AbnormalCause>,
    /// With `host_stalled`: what the drives reported of it (their SYNC / RPDO / heartbeat
    /// supervision EMCY), as consequences, not causes.
    pub abnormal_consequences: Vec<String>,
    /// Largest lateness over the 32 cycles before the stop (us): a late wake, or a pass that
    /// ended past its deadline (stalled while waiting or computing).
    pub wake_latency_before_stop_us: f64,
    /// Cycles from the stop until disable voltage was commanded.
    pub quick_stop_cycles: Option<u64>,
    /// The quick stop wait ended by its timeout (or a second signal), not by safe drives.
    pub quick_stop_timed_out: bool,
    /// SYNC loop passes from the stop to the end of the loop (the controlled stop's length).
    pub cycles_after_stop: u64,
    /// Run-phase re-reads of 0x6072 / 0x6073 completed.
    pub limit_checks: u64,
    /// `realtime` or `lockstep` (`--mode`).
    pub mode: Mode,
    /// The SYNC period (us, `--period-us`).
    pub period_us: u64,
    /// SYNC cycles run (the capture's rows; in lockstep without the bring-up).
    pub cycles: u64,
    /// Of those, cycles in the run phase (all drives OPERATION ENABLED).
    pub run_cycles: u64,
    /// Realtime cycles that finished after their deadline (0 in lockstep).
    pub overruns: u64,
    /// Feedback TPDOs that did not arrive within their cycle (enable and run phases).
    pub missed_feedback: u64,
    /// Execution time of each loop pass, wake to done (us percentiles).
    pub exec_us: Percentiles,
    /// The pass's own work (us percentiles): `exec_us` less the time blocked waiting for
    /// feedback, which `exec_us` holds up to the feedback window's end when a TPDO is missing.
    pub compute_us: Percentiles,
    /// Realtime wake-up latency, actual wake minus deadline (us percentiles; empty in
    /// lockstep).
    pub wake_latency_us: Percentiles,
    /// Per configured drive at the end of the run: NMT and CiA 402 state, EMCY history,
    /// feedback age, units and the plant timing check.
    pub drives: Vec<DriveStatus>,
    /// RMS over all axes of the joint position error (rad) while running.
    pub tracking_error_rms: f64,
    /// The same per axis, with the largest error.
    pub tracking: Vec<AxisTracking>,
    /// The master's phase when the loop ended (`stopped` after a controlled stop).
    pub final_phase: Phase,
    /// Why the master stopped (`null`: it never did, an abnormal end).
    pub stop_reason: Option<StopReason>,
    /// The bus counters.
    pub bus: BusReport,
    /// Foreign and duplicate traffic seen on the bus (see [`IntruderCounts`]).
    pub intruders: IntruderCounts,
    /// What each class of it did (stop / warn).
    pub intruder_policy: IntruderPolicy,
    /// What the run could not check or let through: unchecked plant timing (0x2130),
    /// foreign traffic under a `warn` policy, duplicate boot-ups.
    pub warnings: Vec<String>,
    /// What the cycle thread's real-time setup achieved (priority, memory lock, CPU).
    pub rt: RtSetup,
    /// Wall time of the whole cycle loop, bring-up included (s).
    pub wall_time_s: f64,
    /// Cycle speed and punctuality.
    pub timing: TimingReport,
    /// What the capture wrote (`null` without `--capture`).
    pub capture: Option<rig_capture::CaptureSummary>,
    /// What `--record` wrote and lost (absent without it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub record: Option<rig_record::RecordReport>,
    /// The controller in the cycle: name, step times, the fault that stopped the run.
    pub controller: ControllerReport,
    /// The bumpless start: the ramp's parameters and, per axis, the start offset, the
    /// holding torque, the blend and what the torque envelope did.
    pub start: StartReport,
}

/// The report's `start` object.
#[derive(Debug, Clone, Serialize, Default)]
pub struct StartReport {
    /// The ramp in force at the end of the run (`start_*` parameters).
    pub ramp: Option<crate::app::StartParams>,
    /// Per configured drive (`null`: the axis never ran).
    pub axes: Vec<Option<crate::app::AxisStart>>,
}

/// What the report says about the controller: the report's `controller` object, one key per
/// field.
#[derive(Debug, Clone, Serialize, Default)]
pub struct ControllerReport {
    /// `cascade`, `impedance`, `admittance` or `fmu`.
    pub name: String,
    /// Duration of its steps (us; wall time, includes the FMU's doStep and get/set).
    pub step_us: Percentiles,
    /// Steps timed.
    pub steps: u64,
    /// The fault that ended the run with the controlled stop.
    pub fault: Option<crate::controller::ControllerFault>,
    /// The fault in words.
    pub fault_message: Option<String>,
}

/// How fast and how punctual the cycle was: the report's `timing` object, one key per field
/// (tests/bench/timing.sh reads these).
#[derive(Debug, Clone, Serialize)]
pub struct TimingReport {
    /// SYNC sent to the cycle's feedback complete (us): the plant's answer plus the bus.
    pub feedback_latency_us: Percentiles,
    /// Run-phase cycles whose feedback was complete in time (inside the feedback window in
    /// realtime), and their share of the run-phase cycles.
    pub feedback_on_time_cycles: u64,
    /// `feedback_on_time_cycles` over the run-phase cycles (0 to 1; 0 without a run phase).
    pub feedback_on_time_share: f64,
    /// Wall time from the first SYNC to the end (lockstep: without the bring-up).
    pub sync_wall_time_s: f64,
    /// SYNC cycles per second of that wall time.
    pub cycles_per_s: f64,
    /// Rig time (cycles x period) over that wall time: 1 in realtime, the speed-up in lockstep.
    pub rig_time_per_wall_time: f64,
    /// Lockstep: the plant's end-of-answer markers received (one per answered SYNC; 0 for a
    /// plant that sends none, which then gets the wait for the whole answer).
    pub answer_end_markers: u64,
    /// Lockstep: cycles whose feedback wait the marker ended with feedback missing (lost at
    /// once rather than after `lockstep_feedback_timeout`).
    pub answer_end_cycles: u64,
    /// Realtime spin tail before each deadline (us; 0 = plain sleep).
    pub spin_us: f64,
    /// Sleeps that had time left to spin, and those whose kernel wake-up already came after
    /// the deadline (tail too short for the machine's wake-up latency).
    pub spun_wakes: u64,
    /// Sleeps whose kernel wake-up came after the deadline (see `spun_wakes`).
    pub late_kernel_wakes: u64,
}

impl TimingReport {
    /// From a finished loop.
    pub fn new(
        stats: &crate::runner::LoopStats,
        period_us: u64,
        clock: &rig_rt::SpinTailClock,
    ) -> Self {
        let cycles_per_s = if stats.sync_wall_time_s > 0.0 {
            stats.cycles as f64 / stats.sync_wall_time_s
        } else {
            0.0
        };
        Self {
            feedback_latency_us: stats.feedback_latency.percentiles(),
            feedback_on_time_cycles: stats.feedback_on_time_cycles,
            feedback_on_time_share: if stats.feedback_run_cycles > 0 {
                stats.feedback_on_time_cycles as f64 / stats.feedback_run_cycles as f64
            } else {
                0.0
            },
            sync_wall_time_s: stats.sync_wall_time_s,
            cycles_per_s,
            rig_time_per_wall_time: cycles_per_s * period_us as f64 * 1e-6,
            answer_end_markers: stats.answer_end_markers,
            answer_end_cycles: stats.answer_end_cycles,
            spin_us: clock.spin_ns() as f64 * 1e-3,
            spun_wakes: clock.spun(),
            late_kernel_wakes: clock.late_wakes(),
        }
    }
}

impl RunReport {
    /// Sets `exit_code` and `outcome` from the rest of the report.
    pub fn judge(&mut self) {
        let (code, outcome) = self.verdict();
        self.exit_code = code;
        self.outcome = outcome;
    }

    fn verdict(&self) -> (i32, String) {
        let reason = match self.stop_reason {
            Some(r) => r,
            None => return (exit::ABNORMAL, "the run ended without a stop reason".into()),
        };
        if self.final_phase != Phase::Stopped {
            return (
                exit::ABNORMAL,
                format!("ended in phase {:?}", self.final_phase),
            );
        }
        if let Some(m) = &self.controller.fault_message {
            return (exit::ABNORMAL, format!("controller fault: {m}"));
        }
        match reason {
            StopReason::Requested | StopReason::Signal { .. } => {}
            StopReason::FaultAtBringup { .. } | StopReason::DriveNotIdle { .. } => {
                return (
                    exit::DRIVE_STATE_REFUSED,
                    format!("refused at bring-up: {reason}"),
                )
            }
            other => return (exit::ABNORMAL, format!("stopped: {other}")),
        }
        if self.feedback_loss_rate > self.max_feedback_loss_rate {
            return (
                exit::ABNORMAL,
                format!(
                    "feedback loss {:.3} % above the limit {:.3} %",
                    self.feedback_loss_rate * 100.0,
                    self.max_feedback_loss_rate * 100.0
                ),
            );
        }
        if let StopReason::Signal { signal } = reason {
            if self.quick_stop_timed_out {
                return (
                    exit::SIGNAL_UNCLEAN,
                    format!("{reason}; the controlled stop was cut short"),
                );
            }
            return (
                exit::signal(signal),
                format!("{reason}; controlled stop completed"),
            );
        }
        if !self.reached_run || self.run_cycles == 0 {
            return (exit::ABNORMAL, "the run phase was never reached".into());
        }
        (exit::OK, "ok".into())
    }
}
