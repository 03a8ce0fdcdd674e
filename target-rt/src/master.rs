//! The CANopen master, sans-I/O: brings the nodes up (NMT reset, boot-up, SDO configuration,
//! NMT start), runs the CiA 402 enable sequence, produces SYNC and the command RPDOs every
//! cycle, consumes feedback TPDOs, heartbeats and EMCY, and detects lost feedback.
//!
//! Time comes in as `now_us`; frames go out through an [`Outbox`]. Nothing here allocates after
//! construction, so every cycle method is RT-safe.

use rig_can::CanFrame;
use rig_canopen::heartbeat::HeartbeatConsumer;
use rig_canopen::nmt::{encode_nmt, NmtCommand, NmtState};
use rig_canopen::sdo::{SdoClient, SdoClientEvent};
use rig_canopen::sync::SyncProducer;
use rig_canopen::{classify, CobFunction, NodeId};
use rig_cia402::{EnableSequencer, ModeOfOperation, PowerState};
use rig_profile::{DriveRpdo1, DriveTpdo1, SensorTpdo1};

use rig_can::Outbox;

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
    /// Mode written to 0x6060.
    pub mode: ModeOfOperation,
}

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
            mode: ModeOfOperation::CyclicSyncTorque,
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
    Requested,
}

/// One SDO step of the configuration.
#[derive(Debug, Clone, Copy)]
enum SdoStep {
    Read {
        index: u16,
        sub: u8,
    },
    Write {
        index: u16,
        sub: u8,
        value: [u8; 4],
        len: u8,
    },
}

/// Units a drive reported during configuration.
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
}

impl Default for DriveUnits {
    fn default() -> Self {
        Self {
            rated_current_ma: rig_profile::RATED_CURRENT_MA,
            rated_torque_mnm: rig_profile::RATED_TORQUE_MNM,
            encoder_increments: 10_000,
            motor_revolutions: 1,
        }
    }
}

impl DriveUnits {
    /// Motor angle (rad) of a position in counts. RT-safe.
    pub fn counts_to_motor_rad(&self, counts: i32) -> f64 {
        let per_rev = self.encoder_increments.max(1) as f64 / self.motor_revolutions.max(1) as f64;
        f64::from(counts) * 2.0 * std::f64::consts::PI / per_rev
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
}

/// Per-node bookkeeping.
struct NodeLink {
    node: u8,
    node_id: NodeId,
    is_drive: bool,
    booted: bool,
    nmt: Option<NmtState>,
    sdo: SdoClient,
    steps: [Option<SdoStep>; 8],
    step: usize,
    sdo_busy: bool,
    configured: bool,
    // Drives only.
    sequencer: EnableSequencer,
    feedback: Option<DriveTpdo1>,
    fresh: bool,
    missing_streak: u32,
    units: DriveUnits,
    command: DriveRpdo1,
    last_emcy: Option<u16>,
}

impl NodeLink {
    fn new(node_id: NodeId, is_drive: bool, cfg: &MasterConfig) -> Self {
        let node = node_id.get();
        let hb = cfg.heartbeat_ms.to_le_bytes();
        let mut steps: [Option<SdoStep>; 8] = [None; 8];
        let mut n = 0;
        let mut add = |s: SdoStep| {
            steps[n] = Some(s);
            n += 1;
        };
        add(SdoStep::Read {
            index: 0x1000,
            sub: 0,
        });
        add(SdoStep::Write {
            index: 0x1017,
            sub: 0,
            value: [hb[0], hb[1], 0, 0],
            len: 2,
        });
        if is_drive {
            add(SdoStep::Write {
                index: 0x6060,
                sub: 0,
                value: [i8::from(cfg.mode) as u8, 0, 0, 0],
                len: 1,
            });
            add(SdoStep::Read {
                index: 0x6075,
                sub: 0,
            });
            add(SdoStep::Read {
                index: 0x6076,
                sub: 0,
            });
            add(SdoStep::Read {
                index: 0x608F,
                sub: 1,
            });
            add(SdoStep::Read {
                index: 0x608F,
                sub: 2,
            });
        }
        Self {
            node,
            node_id,
            is_drive,
            booted: false,
            nmt: None,
            sdo: SdoClient::new(),
            steps,
            step: 0,
            sdo_busy: false,
            configured: false,
            sequencer: EnableSequencer::new(),
            feedback: None,
            fresh: false,
            missing_streak: 0,
            units: DriveUnits::default(),
            command: DriveRpdo1 {
                controlword: 0,
                target_torque: 0,
                mode: i8::from(cfg.mode),
            },
            last_emcy: None,
        }
    }
}

/// A drive's state as the report shows it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DriveStatus {
    pub node: u8,
    pub nmt_state: String,
    pub power_state: String,
    pub statusword: Option<u16>,
    pub last_emcy: Option<u16>,
    pub units: DriveUnits,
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
    sensor_force_mn: [i32; 2],
    sensor_fresh: bool,
    missed_feedback: u64,
    unexpected_frames: u64,
    malformed_frames: u64,
    sync_counter: u8,
    reset_sent: bool,
    sync_enabled: bool,
    pdos_started: bool,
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
            sync: SyncProducer::new(rig_profile::SYNC_COUNTER_OVERFLOW, 0)?,
            heartbeat,
            stop_reason: None,
            sensor_force_mn: [0; 2],
            sensor_fresh: false,
            missed_feedback: 0,
            unexpected_frames: 0,
            malformed_frames: 0,
            sync_counter: 0,
            reset_sent: false,
            sync_enabled: true,
            pdos_started: false,
            cfg,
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

    /// Stops the run: disables every drive from the next RPDO on. RT-safe.
    pub fn stop(&mut self, reason: StopReason, now_us: u64) {
        if self.phase != Phase::Stopped {
            self.stop_reason = Some(reason);
            for n in self.nodes.iter_mut().filter(|n| n.is_drive) {
                n.sequencer.request_disable();
                n.command.target_torque = 0;
            }
            self.set_phase(Phase::Stopped, now_us);
        }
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
        }
        self.sensor_fresh = false;
        let pdo_phase = matches!(self.phase, Phase::Enable | Phase::Run | Phase::Stopped);
        if pdo_phase {
            for n in self.nodes.iter().filter(|n| n.is_drive) {
                if let Ok(f) = CanFrame::new(0x200 + u16::from(n.node), &n.command.encode()) {
                    out.push(f);
                }
            }
        }
        if self.sync_enabled {
            let sync = self.sync.next_frame();
            self.sync_counter = sync.data().first().copied().unwrap_or(0);
            out.push(sync);
        }

        match self.phase {
            Phase::WaitBoot => {
                if self.nodes.iter().all(|n| n.booted) {
                    self.set_phase(Phase::Configure, now_us);
                } else if now_us.saturating_sub(self.phase_since_us) > self.cfg.boot_timeout_us {
                    let missing = self.nodes.iter().find(|n| !n.booted).map_or(0, |n| n.node);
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
                if now_us.saturating_sub(self.phase_since_us) > self.cfg.enable_timeout_us {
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
            Phase::Run | Phase::Stopped => {}
        }
        for n in self.nodes.iter_mut() {
            let polled = n.sdo.poll(now_us);
            if let SdoClientEvent::Aborted(abort) | SdoClientEvent::Failed { abort, .. } = polled {
                if let SdoClientEvent::Failed { send, .. } = polled {
                    out.push(send);
                }
                if let Some(SdoStep::Read { index, sub } | SdoStep::Write { index, sub, .. }) =
                    n.steps.get(n.step).copied().flatten()
                {
                    self.stop_reason = Some(StopReason::SdoFailed {
                        node: n.node,
                        index,
                        sub,
                        abort_code: abort.code(),
                    });
                }
                n.sdo_busy = false;
            }
        }
        if matches!(self.stop_reason, Some(StopReason::SdoFailed { .. }))
            && self.phase != Phase::Stopped
        {
            self.phase = Phase::Stopped;
        }
    }

    fn configure(&mut self, now_us: u64, out: &mut Outbox) {
        for n in self.nodes.iter_mut() {
            if n.configured || n.sdo_busy {
                continue;
            }
            match n.steps.get(n.step).copied().flatten() {
                None => n.configured = true,
                Some(SdoStep::Read { index, sub }) => {
                    out.push(n.sdo.upload(n.node_id, index, sub, now_us));
                    n.sdo_busy = true;
                }
                Some(SdoStep::Write {
                    index,
                    sub,
                    value,
                    len,
                }) => {
                    // At most 4 bytes: cannot exceed the client's buffer.
                    if let Ok(f) =
                        n.sdo
                            .download(n.node_id, index, sub, &value[..usize::from(len)], now_us)
                    {
                        out.push(f);
                    }
                    n.sdo_busy = true;
                }
            }
        }
        if self.nodes.iter().all(|n| n.configured) {
            out.push(encode_nmt(NmtCommand::Start, 0));
            self.pdos_started = true;
            for n in self.nodes.iter_mut() {
                n.sequencer.request_enable();
                n.command.controlword = 0;
            }
            self.heartbeat.arm(now_us);
            self.set_phase(Phase::Enable, now_us);
        }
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
        match func {
            CobFunction::Heartbeat(node) => {
                let Some(idx) = self.index_of(node) else {
                    self.unexpected_frames += 1;
                    return;
                };
                match self.heartbeat.on_frame(f, now_us) {
                    Some((_, state)) => {
                        let n = &mut self.nodes[idx];
                        n.nmt = Some(state);
                        if state == NmtState::Initialising {
                            n.booted = true;
                            n.nmt = Some(NmtState::PreOperational);
                        }
                    }
                    None => {
                        // Not supervised (timeout 0): decode ourselves.
                        match rig_canopen::heartbeat::decode_heartbeat(f) {
                            Ok((_, state)) => {
                                let n = &mut self.nodes[idx];
                                if state == NmtState::Initialising {
                                    n.booted = true;
                                    n.nmt = Some(NmtState::PreOperational);
                                } else {
                                    n.nmt = Some(state);
                                }
                            }
                            Err(_) => self.malformed_frames += 1,
                        }
                    }
                }
            }
            CobFunction::Tpdo(1, node) => {
                let Some(idx) = self.index_of(node) else {
                    self.unexpected_frames += 1;
                    return;
                };
                if self.nodes[idx].is_drive {
                    match DriveTpdo1::decode(f.data()) {
                        Some(fb) => {
                            let n = &mut self.nodes[idx];
                            n.feedback = Some(fb);
                            n.fresh = true;
                        }
                        None => self.malformed_frames += 1,
                    }
                } else {
                    match SensorTpdo1::decode(f.data()) {
                        Some(s) => {
                            self.sensor_force_mn = s.force_mn;
                            self.sensor_fresh = true;
                            self.nodes[idx].fresh = true;
                        }
                        None => self.malformed_frames += 1,
                    }
                }
            }
            CobFunction::SdoTx(node) => {
                let Some(idx) = self.index_of(node) else {
                    self.unexpected_frames += 1;
                    return;
                };
                self.on_sdo(idx, f, now_us, out);
            }
            CobFunction::Emcy(node) => {
                let Some(idx) = self.index_of(node) else {
                    self.unexpected_frames += 1;
                    return;
                };
                match rig_canopen::emcy::Emcy::decode(f) {
                    Ok((_, e)) => {
                        self.nodes[idx].last_emcy = Some(e.code);
                        if e.code != 0 && self.nodes[idx].is_drive && self.phase == Phase::Run {
                            self.stop(
                                StopReason::DriveFault {
                                    node,
                                    emcy_code: e.code,
                                },
                                now_us,
                            );
                        }
                    }
                    Err(_) => self.malformed_frames += 1,
                }
            }
            // Our own traffic seen by another path, other masters' commands, other PDOs.
            _ => self.unexpected_frames += 1,
        }
    }

    fn on_sdo(&mut self, idx: usize, f: &CanFrame, now_us: u64, out: &mut Outbox) {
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
                if let Some(SdoStep::Read { index, sub }) = n.steps.get(n.step).copied().flatten() {
                    match (index, sub) {
                        (0x1000, 0) => {
                            let expected = if n.is_drive {
                                rig_profile::DEVICE_TYPE_SERVO_DRIVE
                            } else {
                                rig_profile::DEVICE_TYPE_FORCE_SENSOR
                            };
                            if value & 0xFFFF != expected & 0xFFFF {
                                let node = n.node;
                                self.stop(
                                    StopReason::WrongDeviceType {
                                        node,
                                        device_type: value,
                                    },
                                    now_us,
                                );
                                return;
                            }
                        }
                        (0x6075, 0) => n.units.rated_current_ma = value,
                        (0x6076, 0) => n.units.rated_torque_mnm = value,
                        (0x608F, 1) => n.units.encoder_increments = value,
                        (0x608F, 2) => n.units.motor_revolutions = value,
                        _ => {}
                    }
                }
                n.step += 1;
                n.sdo_busy = false;
            }
            SdoClientEvent::DownloadDone => {
                n.step += 1;
                n.sdo_busy = false;
            }
            SdoClientEvent::Aborted(abort) | SdoClientEvent::Failed { abort, .. } => {
                if let SdoClientEvent::Failed { send, .. } = event {
                    out.push(send);
                }
                let (index, sub) = match n.steps.get(n.step).copied().flatten() {
                    Some(SdoStep::Read { index, sub })
                    | Some(SdoStep::Write { index, sub, .. }) => (index, sub),
                    None => (0, 0),
                };
                let node = n.node;
                n.sdo_busy = false;
                self.stop(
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
            Phase::Enable | Phase::Run => self.nodes.iter().all(|n| n.fresh),
            // Winding down after NMT start: the drives still answer every SYNC.
            Phase::Stopped if self.pdos_started => self.nodes.iter().all(|n| n.fresh),
            // Nothing cyclic is expected before NMT start.
            _ => true,
        }
    }

    /// Closes the cycle: counts missing feedback, supervises heartbeats, advances the enable
    /// sequence. RT-safe.
    pub fn end_cycle(&mut self, now_us: u64) {
        if matches!(self.phase, Phase::Enable | Phase::Run) {
            let mut lost = None;
            let mut missed = 0;
            for n in self.nodes.iter_mut() {
                if n.fresh {
                    n.missing_streak = 0;
                } else {
                    missed += 1;
                    n.missing_streak += 1;
                    if n.is_drive && n.missing_streak >= self.cfg.feedback_loss_cycles {
                        lost = Some(n.node);
                    }
                }
            }
            // The first cycle after NMT start may legitimately see no PDO yet.
            if self.phase == Phase::Run {
                self.missed_feedback += missed;
            }
            if let Some(node) = lost {
                if self.phase == Phase::Run {
                    self.stop(StopReason::FeedbackLost { node }, now_us);
                }
            }
            let timed_out = self.heartbeat.check(now_us);
            let first_lost = timed_out.iter().next();
            if let Some(node) = first_lost {
                if self.phase == Phase::Run {
                    self.stop(StopReason::HeartbeatLost { node }, now_us);
                }
            }
        }
        // Next controlwords.
        let mut all_enabled = true;
        for n in self.nodes.iter_mut().filter(|n| n.is_drive) {
            let sw = n.feedback.map_or(0, |f| f.statusword);
            n.command.controlword = n.sequencer.next(sw);
            if PowerState::from_statusword(sw) != Some(PowerState::OperationEnabled) {
                all_enabled = false;
            }
        }
        if self.phase == Phase::Enable && all_enabled {
            self.set_phase(Phase::Run, now_us);
        }
        if self.phase == Phase::Run {
            if let Some(node) = self
                .nodes
                .iter()
                .filter(|n| n.is_drive)
                .find(|n| {
                    n.feedback
                        .map(|f| PowerState::from_statusword(f.statusword))
                        != Some(Some(PowerState::OperationEnabled))
                })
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
        })
    }

    /// The force sensor's last reading in newton (Fx, Fy) and whether it is from this cycle.
    pub fn sensor_force(&self) -> ([f64; 2], bool) {
        (
            [
                f64::from(self.sensor_force_mn[0]) / 1_000.0,
                f64::from(self.sensor_force_mn[1]) / 1_000.0,
            ],
            self.sensor_fresh,
        )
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
                last_emcy: n.last_emcy,
                units: n.units,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
