//! Per-node bookkeeping ([`NodeLink`]).

use rig_canopen::nmt::NmtState;
use rig_canopen::sdo::SdoClient;
use rig_canopen::NodeId;
use rig_cia402::{EnableSequencer, PowerState};
use rig_profile::{DriveRpdo1, DriveTpdo1};

use super::bringup::{config_steps, NodeNote, PlannedMaps, SdoStep, MAX_STEPS};
use super::pdo::{self, DriveRpdoLayout, DriveTpdoLayout, MapEntry, PdoMap, SensorTpdoLayout};
use super::{DriveUnits, LossKind, MasterConfig, StopReason, TimingCheck};

/// EMCY codes kept per node for the report.
pub(super) const EMCY_HISTORY: usize = 8;

/// Notes kept per node.
pub(super) const MAX_NOTES: usize = 12;

/// Values read during configuration kept per node.
pub(super) const MAX_SEEN: usize = 80;

/// Per-node bookkeeping.
#[derive(Debug, Clone)]
pub(super) struct NodeLink {
    pub(super) node: u8,
    pub(super) node_id: NodeId,
    pub(super) is_drive: bool,
    pub(super) booted: bool,
    pub(super) nmt: Option<NmtState>,
    pub(super) sdo: SdoClient,
    pub(super) steps: [Option<SdoStep>; MAX_STEPS],
    /// The mappings written (drives): the profile's / the command kind's, less optional
    /// entries the drive lacks.
    pub(super) maps: PlannedMaps,
    pub(super) step: usize,
    pub(super) sdo_busy: bool,
    pub(super) configured: bool,
    // Drives only.
    pub(super) sequencer: EnableSequencer,
    /// Boot-ups during configuration (a late power-on boot-up, then the reset's): each
    /// restarts this node's SDO configuration, a few times at most.
    pub(super) config_restarts: u8,
    /// A boot-up came while an SDO transfer ran: restart when it completes.
    pub(super) restart_pending: bool,
    pub(super) feedback: Option<DriveTpdo1>,
    pub(super) fresh: bool,
    pub(super) missing_streak: u32,
    /// Missed feedback over the last cycles of the run phase.
    pub(super) loss_window: super::loss_window::LossWindow,
    /// Cycles since the last fresh TPDO (saturating).
    pub(super) feedback_age: u32,
    /// Master cycle at which any frame of this node was last received.
    pub(super) last_heard: Option<u64>,
    pub(super) units: DriveUnits,
    pub(super) command: DriveRpdo1,
    pub(super) last_emcy: Option<u16>,
    /// Error register (0x1001) carried by the last EMCY.
    pub(super) last_emcy_register: Option<u8>,
    pub(super) emcy_history: [u16; EMCY_HISTORY],
    pub(super) emcy_count: usize,
    pub(super) lost: Option<(LossKind, u64)>,
    /// Position of the previous fresh TPDO and how many cycles it has not moved.
    pub(super) rest_prev: Option<i32>,
    pub(super) rest_cycles: u32,
    /// A run-phase re-read of a limit in flight: (index, expected).
    pub(super) monitor: Option<(u16, u32)>,
    /// SYNCs sent since NMT start not yet answered by a TPDO1 (capped): a TPDO1 without
    /// credit is a second answer to one SYNC.
    pub(super) tpdo_credit: u32,
    /// A foreign SDO request to this node is open (policy warn): its response is not ours.
    pub(super) foreign_sdo_open: bool,
    /// 0x2130:1 / :2 as read.
    pub(super) plant_mode: Option<u8>,
    pub(super) plant_period_us: Option<u32>,
    pub(super) timing_check: TimingCheck,
    /// Time of the last heartbeat since NMT start, and consecutive intervals off 0x1017.
    pub(super) last_hb_us: Option<u64>,
    pub(super) hb_off: u8,
    /// Values uploaded during configuration: (index, sub, value).
    pub(super) seen: [(u16, u8, u32); MAX_SEEN],
    pub(super) seen_len: usize,
    pub(super) notes: [Option<NodeNote>; MAX_NOTES],
    /// How feedback is decoded and commands encoded (set by the map checks).
    pub(super) tpdo: Option<DriveTpdoLayout>,
    pub(super) rpdo: Option<DriveRpdoLayout>,
    /// RPDO2 (0x300 + node): the offsets RPDO1 has no room for (CSP velocity feed-forward).
    pub(super) rpdo2: Option<DriveRpdoLayout>,
    pub(super) sensor_layout: Option<SensorTpdoLayout>,
    /// The last feedback TPDO had a wrong length (answered, but not decodable).
    pub(super) answered: bool,
    /// Statusword read at bring-up, before anything was written.
    pub(super) found_statusword: Option<u16>,
    /// Found in FAULT at bring-up: its 0x603F.
    pub(super) found_fault: Option<u16>,
    /// Cycles since NMT start without any feedback TPDO (drives: bounded in Enable).
    pub(super) never_fresh_cycles: u32,
    pub(super) ever_fresh: bool,
    /// Why this node failed bring-up (the first reason), when it did.
    pub(super) failure: Option<StopReason>,
    /// CSP / CSV targets (position / velocity units) for RPDOs that map them.
    pub(super) target_position: i32,
    pub(super) target_velocity: i32,
    /// 0x60B1 / 0x60B2 for RPDOs that map them (velocity units, per mille of rated torque).
    pub(super) velocity_offset: i32,
    pub(super) torque_offset: i16,
    /// [`Master::set_command`] was called since the last RPDO.
    pub(super) command_set: bool,
    /// Rising edges of statusword bit 7 (warning) while enabled, and the cycle of the first.
    pub(super) sw_warnings: u32,
    pub(super) sw_warning_first: Option<u64>,
    pub(super) sw_warning_prev: bool,
}

impl NodeLink {
    pub(super) fn new(node_id: NodeId, is_drive: bool, cfg: &MasterConfig) -> Self {
        let node = node_id.get();
        let maps = PlannedMaps::new(cfg);
        let steps = config_steps(node, is_drive, cfg, &maps);
        Self {
            node,
            node_id,
            is_drive,
            booted: false,
            nmt: None,
            sdo: SdoClient::with_timeout(cfg.sdo_timeout_us),
            steps,
            maps,
            step: 0,
            sdo_busy: false,
            configured: false,
            config_restarts: 0,
            restart_pending: false,
            sequencer: {
                let mut seq = EnableSequencer::new();
                seq.set_max_fault_resets(Some(cfg.max_fault_resets));
                let step = cfg.enable_step_us.iter().find(|(n, _)| *n == node);
                seq.set_min_step_us(step.map_or(0, |(_, us)| *us));
                seq
            },
            feedback: None,
            fresh: false,
            missing_streak: 0,
            loss_window: super::loss_window::LossWindow::new(),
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
            rpdo2: None,
            sensor_layout: None,
            answered: false,
            found_statusword: None,
            found_fault: None,
            never_fresh_cycles: 0,
            ever_fresh: false,
            failure: None,
            target_position: 0,
            target_velocity: 0,
            velocity_offset: 0,
            torque_offset: 0,
            command_set: false,
            sw_warnings: 0,
            sw_warning_first: None,
            sw_warning_prev: false,
        }
    }

    /// A value uploaded during configuration (the latest). RT-safe.
    pub(super) fn value(&self, index: u16, sub: u8) -> Option<u32> {
        self.seen[..self.seen_len]
            .iter()
            .rev()
            .find(|e| e.0 == index && e.1 == sub)
            .map(|e| e.2)
    }

    /// 0x1003 entries read at bring-up, newest first. Allocates: for the report.
    pub(super) fn error_history(&self) -> Vec<super::EmcyEntry> {
        let count = self
            .value(super::bringup::OBJ_ERROR_HISTORY, 0)
            .unwrap_or(0)
            .min(u32::from(super::bringup::ERROR_HISTORY_READ)) as u8;
        (1..=count)
            .filter_map(|sub| self.value(super::bringup::OBJ_ERROR_HISTORY, sub))
            .map(|v| {
                let code = (v & 0xFFFF) as u16;
                super::EmcyEntry {
                    code,
                    name: super::emcy_text(code),
                }
            })
            .collect()
    }

    /// [`NodeLink::error_history`] in words. Allocates.
    pub(super) fn error_history_text(&self) -> String {
        let h = self.error_history();
        if h.is_empty() {
            return "empty or not readable".into();
        }
        h.iter()
            .map(|e| format!("0x{:04X} ({})", e.code, e.name))
            .collect::<Vec<_>>()
            .join(", ")
    }

    pub(super) fn remember(&mut self, index: u16, sub: u8, value: u32) {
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

    pub(super) fn note(&mut self, note: NodeNote) {
        if self.notes.contains(&Some(note)) {
            return;
        }
        if let Some(slot) = self.notes.iter_mut().find(|s| s.is_none()) {
            *slot = Some(note);
        }
    }

    /// A mapping read back (sub 0 and the entries probed), if complete. RT-safe.
    pub(super) fn read_back_map(&self, map_index: u16) -> Option<PdoMap> {
        let count = usize::try_from(self.value(map_index, 0)?).ok()?;
        let mut e = [MapEntry::default(); pdo::MAX_ENTRIES];
        if count > pdo::MAX_ENTRIES {
            return None;
        }
        for (k, slot) in e.iter_mut().enumerate().take(count) {
            *slot = MapEntry::decode(self.value(map_index, k as u8 + 1)?);
        }
        PdoMap::new(&e[..count]).ok()
    }

    /// After the SDO transfer that was running when the node booted again: configure it
    /// from the first step. RT-safe.
    pub(super) fn restart_if_pending(&mut self) {
        if self.restart_pending {
            self.restart_pending = false;
            self.step = 0;
            self.configured = false;
        }
    }

    /// The configuration step at the cursor, if any is left. RT-safe.
    pub(super) fn current_step(&self) -> Option<SdoStep> {
        self.steps.get(self.step).copied().flatten()
    }

    /// The object of the transfer in flight: a limit re-read, or the current step. RT-safe.
    pub(super) fn current_object(&self) -> (u16, u8) {
        if let Some((index, _)) = self.monitor {
            return (index, 0);
        }
        self.current_step().map_or((0, 0), SdoStep::object)
    }

    pub(super) fn power_state(&self) -> Option<PowerState> {
        self.feedback
            .and_then(|f| PowerState::from_statusword(f.statusword))
    }
}
