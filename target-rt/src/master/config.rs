//! The master's static configuration and its defaults.

use rig_cia402::ModeOfOperation;

use super::{DriveProfile, SensorProfile};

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
    /// Run phase: more than this fraction of a drive's feedback missing over the last
    /// [`LOSS_WINDOW_CYCLES`](super::loss_window::LOSS_WINDOW_CYCLES) cycles stops the run
    /// ([`StopReason::FeedbackLossWindow`](super::StopReason::FeedbackLossWindow)); 0 or 1 = off.
    pub feedback_loss_window_rate: f64,
    /// How long to wait for boot-ups after the NMT reset (us).
    pub boot_timeout_us: u64,
    /// How long to wait for operation enabled after NMT start (us).
    pub enable_timeout_us: u64,
    /// Least time (us) a drive's enable sequence holds each step after a power-state change
    /// (`--enable-step-ms NODE=MS`), for drives that drop commands sent too soon after a
    /// transition: (node, us); a node not listed has none.
    pub enable_step_us: Vec<(u8, u64)>,
    /// Fault reset edges the enable sequence sends a drive before it reports the fault as
    /// persistent ([`StopReason::FaultPersists`](super::StopReason::FaultPersists)) instead
    /// of resetting on.
    pub max_fault_resets: u32,
    /// A drive found in FAULT at bring-up is fault-reset and enabled (and the report says
    /// what was cleared); off: bring-up refuses it ([`StopReason::FaultAtBringup`](super::StopReason::FaultAtBringup)).
    pub reset_faults: bool,
    /// Mode written to 0x6060 at bring-up (from the controller's command kind; never
    /// switched during a run).
    pub mode: ModeOfOperation,
    /// CSP: the RPDOs carry 0x60B1 velocity offset (the controller's velocity feed-forward).
    pub velocity_offset: bool,
    /// CSP / CSV: the RPDOs carry 0x60B2 torque offset (the controller's torque feed-forward).
    pub torque_offset: bool,
    /// Node id of the master's own heartbeat (0x700 + id), produced from the first cycle on.
    pub master_node: u8,
    /// Period of the master's heartbeat (ms), on the cycle's time base; 0 = none.
    pub master_heartbeat_ms: u16,
    /// Consumer time (ms) written to each drive's 0x1016 sub1 for the master's heartbeat.
    pub consumer_time_ms: u16,
    /// 0x6007 abort connection option code written to each drive (0 none, 1 fault,
    /// 2 disable voltage, 3 quick stop).
    pub abort_connection_option: i16,
    /// DCF values per node (`--dcf`), written and read back at bring-up after the identity
    /// check and before target-rt's own configuration.
    pub dcf: Vec<super::dcf::NodeDcf>,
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
    /// Supervise heartbeats on the wall clock
    /// ([`Master::set_wall_clock_us`](super::Master::set_wall_clock_us)) instead of the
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

/// 0x1400 sub5 deadline (ms) for `periods` cycles of `period_us`, rounded up, at least 1 ms.
pub fn rpdo_deadline_ms(period_us: u64, periods: u32) -> u16 {
    let us = period_us.saturating_mul(u64::from(periods));
    u16::try_from(us.div_ceil(1000).max(1)).unwrap_or(u16::MAX)
}

impl Default for MasterConfig {
    fn default() -> Self {
        Self {
            drives: vec![rig_profile::NODE_DRIVE_X, rig_profile::NODE_DRIVE_Y],
            sensor: Some(rig_profile::NODE_FORCE_SENSOR),
            heartbeat_ms: rig_profile::HEARTBEAT_MS,
            heartbeat_timeout_ms: 3 * rig_profile::HEARTBEAT_MS,
            feedback_loss_cycles: 10,
            feedback_loss_window_rate: 0.5,
            boot_timeout_us: 3_000_000,
            enable_timeout_us: 2_000_000,
            enable_step_us: Vec::new(),
            max_fault_resets: 3,
            reset_faults: false,
            mode: ModeOfOperation::CyclicSyncTorque,
            velocity_offset: false,
            torque_offset: false,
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
            dcf: Vec::new(),
        }
    }
}
