//! The CANopen master, sans-I/O: brings the nodes up (NMT reset, boot-up, SDO configuration,
//! NMT start), runs the CiA 402 enable sequence, produces SYNC and the command RPDOs every
//! cycle, consumes feedback TPDOs, heartbeats and EMCY, and detects lost feedback.
//!
//! Time comes in as `now_us`; frames go out through an [`Outbox`](rig_can::Outbox). Nothing here allocates after
//! construction, so every cycle method is RT-safe. [`Master`] documents how to drive it.
//!
//! The modules, by concept: [`config`] (what the master is told), [`reason`] (why it stops,
//! and the messages), `bringup` (the SDO configuration steps and their checks), `supervision`
//! (received frames: feedback, heartbeats, EMCY, foreign traffic, limit re-reads), `stop` (the
//! quick stop / disable sequence), `cyclic` (one cycle, feedback and commands), [`status`]
//! (what reports and the live view show), [`units`] (drive units), [`pdo`] and [`profile`]
//! (PDO layouts and the profile file).

use rig_canopen::heartbeat::{HeartbeatConsumer, HeartbeatProducer};
use rig_canopen::sync::SyncProducer;
use rig_canopen::NodeId;

mod bringup;
pub mod config;
mod cyclic;
pub mod dcf;
pub mod loss_window;
mod node;
pub mod pdo;
pub mod profile;
pub mod reason;
pub mod status;
mod stop;
mod supervision;
pub mod units;

#[cfg(test)]
mod tests;

pub use bringup::{
    drive_rpdo1, drive_rpdo_maps, interpolation_period, TimingCheck, OBJ_PLANT_TIMING,
    TIMING_MODE_UNKNOWN,
};
pub use config::{
    emcy_is_fault, rpdo_deadline_ms, IntruderAction, IntruderPolicy, MasterConfig, TimingConfig,
    DEFAULT_EMCY_FAULT_CLASSES, MAX_DRIVES,
};
pub use cyclic::AxisFeedback;
pub use profile::{DriveProfile, ExpectedIdentity, IdentitySource, SensorProfile, MAX_IDENTITIES};
pub use reason::{
    emcy_text, mode_of_operation_name, signal_name, ConfigItem, StopReason, SI_NEWTON,
};
pub use status::{DriveLive, DriveStatus, EmcyEntry, FoundAtBringup};
pub use supervision::{IntruderCount, IntruderCounts, LossKind, LostNode};
pub use units::{motor_rad_per_unit, DriveUnits};

use node::NodeLink;
use stop::StopStage;
use supervision::EMCY_LOG;

/// When a frame handed to [`Master::on_frame`] arrived, relative to this cycle's SYNC.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arrival {
    /// Waiting before this cycle's SYNC was sent (the drain before SYNC): a feedback TPDO
    /// among such frames answers an earlier SYNC and counts as late, not as feedback; an
    /// end-of-answer marker ends no wait.
    Late,
    /// Received after this cycle's SYNC (the feedback window and the drain after it).
    InCycle,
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

impl Phase {
    /// Every phase, in the order of [`Phase::code`].
    pub const ALL: [Phase; 5] = [
        Phase::WaitBoot,
        Phase::Configure,
        Phase::Enable,
        Phase::Run,
        Phase::Stopped,
    ];

    /// The phase as published (`/status`, `/metrics`' `target_rt_phase`): 0 wait_boot,
    /// 1 configure, 2 enable, 3 run, 4 stopped. RT-safe.
    pub const fn code(self) -> u8 {
        match self {
            Phase::WaitBoot => 0,
            Phase::Configure => 1,
            Phase::Enable => 2,
            Phase::Run => 3,
            Phase::Stopped => 4,
        }
    }

    /// The phase of a [`Phase::code`] (anything above 3 reads as stopped).
    pub const fn from_code(code: u8) -> Phase {
        match code {
            0 => Phase::WaitBoot,
            1 => Phase::Configure,
            2 => Phase::Enable,
            3 => Phase::Run,
            _ => Phase::Stopped,
        }
    }

    /// The phase's name, as the report serializes it (`wait_boot`, ..., `stopped`).
    pub const fn name(self) -> &'static str {
        match self {
            Phase::WaitBoot => "wait_boot",
            Phase::Configure => "configure",
            Phase::Enable => "enable",
            Phase::Run => "run",
            Phase::Stopped => "stopped",
        }
    }
}

/// SYNCs whose end-of-answer markers are tracked for duplicates (at most half the SYNC
/// counter's period are searched, so one value names one SYNC).
pub const MARKER_HISTORY: usize = 120;

/// The CANopen master of the rig: one per process, driving every node of the bus.
///
/// `Master` is a sans-I/O state machine: it owns no socket, no clock and no thread. The
/// caller moves frames between it and the bus, tells it the time, and calls it once per
/// cycle; everything it wants to send goes into the caller's [`Outbox`](rig_can::Outbox).
/// Nothing allocates after [`Master::new`], so the cycle methods are RT-safe.
///
/// # Calling protocol
///
/// Every cycle, in this order. [`crate::cycle::CycleDriver`] is this protocol written once:
/// every caller (the runner, the test harness, the benches, the fuzz checks) drives the master
/// through it rather than spelling the order out.
///
/// 1. With [`MasterConfig::heartbeat_wall_clock`], [`Master::set_wall_clock_us`].
/// 2. Frames that arrived since the last cycle: [`Master::on_frame`] for each with
///    [`Arrival::Late`] (a TPDO among them answers an earlier SYNC: counted as late, not
///    used as feedback).
/// 3. [`Master::begin_cycle`]: the RPDOs computed last cycle, SYNC (unless
///    [`Master::set_sync_enabled`]`(false)`, for a lockstep bring-up), the master's heartbeat,
///    then the NMT and SDO requests of bring-up. Send the outbox in order.
/// 4. [`Master::on_frame`] with [`Arrival::InCycle`] for every frame received, sending what
///    it queues, until [`Master::feedback_complete`] or the cycle's feedback deadline.
/// 5. [`Master::end_cycle`]: missing feedback, heartbeat timeouts, the enable and stop
///    sequences, the next controlwords. It closes the cycle ([`Master::cycle`] counts them).
/// 6. The application, in [`Phase::Run`]: [`Master::axis_feedback`] and
///    [`Master::sensor_force`] in, [`Master::set_motor_torque`] (or
///    [`Master::set_command`] for CSP / CSV) out; the commands go out with the next
///    `begin_cycle`. Outside the run phase the commands are zero (or hold position).
///
/// `now_us` is the cycle's time base, monotonic, the same for every call of one cycle
/// (lockstep: one period per SYNC).
///
/// # Phases and stops
///
/// [`Master::phase`] goes `WaitBoot` (NMT reset sent, boot-ups awaited) -> `Configure` (the SDO
/// steps of every node) -> `Enable` (NMT start sent, the CiA 402 enable sequence) -> `Run`,
/// and from any of them to `Stopped`. Every stop, the master's own (a lost node, a fault, a
/// failed bring-up) or the caller's ([`Master::stop`], [`Master::disable_now`]), goes through
/// [`Master::stop`], which keeps the first [`StopReason`] only. A stop is controlled: quick
/// stop, the wait until every drive is safe, then disable voltage. Keep calling the cycle until
/// [`Master::stop_settled`]; then the drives cannot move under power any more, and the caller
/// may leave. [`Master::stop_reason`] says why, [`Master::warnings`] and
/// [`Master::drive_status`] what else was seen (they allocate: call them off the cycle).
///
/// `Clone` copies the whole state (a snapshot, e.g. the fuzz bench's after its warm-up; not
/// RT-safe: the node table is allocated).
#[derive(Debug, Clone)]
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
    /// The plant's end-of-answer marker for this cycle's SYNC arrived (lockstep).
    answer_end: bool,
    answer_end_markers: u64,
    /// The counters of the last [`MARKER_HISTORY`] SYNCs sent (newest at
    /// `marker_history_next - 1`) and whether a marker echoing each was taken: a second marker
    /// for one SYNC is a duplicate, even when it comes after later SYNCs went out (a forger
    /// faster than the plant ends every wait before the real answer, whose marker then echoes
    /// an earlier SYNC).
    marker_history: [(u8, bool); MARKER_HISTORY],
    marker_history_next: usize,
    /// A duplicate marker was seen: markers no longer end a wait (`warn` policy).
    answer_markers_distrusted: bool,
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
            answer_end: false,
            answer_end_markers: 0,
            marker_history: [(0, false); MARKER_HISTORY],
            marker_history_next: 0,
            answer_markers_distrusted: false,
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
    /// True once the plant's end-of-answer marker
    /// ([`rig_profile::LOCKSTEP_ANSWER_END_ID`]) for this cycle's SYNC arrived: the plant sent
    /// all it will send in answer, so a TPDO still missing is lost (lockstep). RT-safe.
    pub fn answer_ended(&self) -> bool {
        self.answer_end
    }
    /// End-of-answer markers received (lockstep plants send one per answered SYNC), whether
    /// or not they ended a wait: a complete answer ends it before its marker arrives.
    pub fn answer_end_markers(&self) -> u64 {
        self.answer_end_markers
    }
    /// True once a second end-of-answer marker for one SYNC was seen: from then on markers
    /// end no wait (the run goes on at the wall-clock wait, if the `duplicate` policy lets it).
    pub fn answer_markers_distrusted(&self) -> bool {
        self.answer_markers_distrusted
    }
    // The plant's end-of-answer marker: taken only for the SYNC just sent, i.e. not while
    // draining before it and only if it echoes that SYNC's counter (a SYNC without a counter
    // cannot be told from an earlier one: its markers are ignored and the wait is as before).
    // A second marker echoing the counter of the SYNC in force (this cycle's, or while
    // draining, the previous one) is a stranger's or a second plant's: the `duplicate`
    // intruder policy applies and markers are distrusted from then on, since a forged one
    // may have ended a wait before the real answer. RT-safe.
    pub(super) fn on_answer_end(&mut self, f: &rig_can::CanFrame, now_us: u64, arrival: Arrival) {
        self.answer_end_markers += 1;
        let current = self.sync_counter;
        let [counter] = *f.data() else {
            return;
        };
        if counter == 0 {
            return;
        }
        // Newest first, and at most half a counter period back: the counter wraps, so an
        // older SYNC with the same value is one period back.
        let n = MARKER_HISTORY;
        let depth = n.min((usize::from(self.cfg.sync_counter_overflow) / 2).max(1));
        let Some(slot) = (1..=depth)
            .map(|back| (self.marker_history_next + n - back) % n)
            .find(|&i| self.marker_history[i].0 == counter)
        else {
            return;
        };
        if std::mem::replace(&mut self.marker_history[slot].1, true) {
            let cycle = self.cycle;
            self.intruders
                .duplicate_answer_end
                .note(rig_profile::LOCKSTEP_ANSWER_END_ID, cycle);
            self.answer_markers_distrusted = true;
            if self.cfg.intruder_policy.duplicate == IntruderAction::Stop {
                self.stop(StopReason::DuplicateAnswerEnd { counter }, now_us);
            }
            return;
        }
        if counter == current && arrival == Arrival::InCycle && !self.answer_markers_distrusted {
            self.answer_end = true;
        }
    }

    /// A SYNC with `counter` went out: its marker is awaited (RT-safe).
    pub(super) fn note_sync_for_markers(&mut self, counter: u8) {
        self.marker_history[self.marker_history_next] = (counter, false);
        self.marker_history_next = (self.marker_history_next + 1) % MARKER_HISTORY;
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
        self.drives().count()
    }

    fn set_phase(&mut self, phase: Phase, now_us: u64) {
        self.phase = phase;
        self.phase_since_us = now_us;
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

    /// Index of node `node` in the node table (drives in axis order, then the sensor). RT-safe.
    fn index_of(&self, node: u8) -> Option<usize> {
        self.nodes.iter().position(|n| n.node == node)
    }

    /// Node `node`'s link, if it is one of the master's. RT-safe.
    fn node_mut(&mut self, node: u8) -> Option<&mut NodeLink> {
        self.nodes.iter_mut().find(|n| n.node == node)
    }

    /// The drives' links, in axis order. RT-safe.
    fn drives(&self) -> impl Iterator<Item = &NodeLink> {
        self.nodes.iter().filter(|n| n.is_drive)
    }

    /// The drives' links, in axis order, mutable. RT-safe.
    fn drives_mut(&mut self) -> impl Iterator<Item = &mut NodeLink> {
        self.nodes.iter_mut().filter(|n| n.is_drive)
    }

    /// Drive `axis` (the order of [`MasterConfig::drives`]). RT-safe.
    fn drive(&self, axis: usize) -> Option<&NodeLink> {
        self.drives().nth(axis)
    }

    /// Drive `axis`, mutable. RT-safe.
    fn drive_mut(&mut self, axis: usize) -> Option<&mut NodeLink> {
        self.drives_mut().nth(axis)
    }
}
