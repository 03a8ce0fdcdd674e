//! The emulated rig as one sans-I/O state machine: the physics plant, one CiA 402 drive per
//! axis and the force sensor node. Frames and time go in; frames and ground truth come out.
//!
//! At SYNC k (both timing modes): advance the physics from the last SYNC to now with the
//! currents in force, sample every instrument, send the TPDOs, then apply the RPDOs latched
//! before this SYNC, which set the currents for the next period (CiA 301 synchronous PDOs).

use rig_can::{CanFrame, Outbox};
use rig_canopen::sync::decode_sync_with_cob;
use rig_canopen::{CanOpenError, NodeId};
use rig_physics::{AxisParams, AxisTruth, LoadConfig, Measurements, PhysicsError, Plant, Rig};
use rig_physics::{RopeLoad, Schedule};

use crate::drive::{DriveNode, DriveParams};
use crate::eds_node::EdsNode;
use crate::faults::{FaultEngine, FaultScenario};
use crate::params::{LoadMode, PlantParams, LOAD_AXES};
use crate::sensor::SensorNode;
use rig_canopen::node::{CommLoss, NodeEvent};

/// Most axes.
pub const MAX_AXES: usize = 3;
/// Longest physics step one realtime SYNC makes (s); the servo ticks replay longer gaps.
pub const MAX_SYNC_STEP_S: f64 = 0.1;

/// Counters of the emulator.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct EmulatorStats {
    /// Frames handed to [`Emulator::on_frame`], whatever became of them.
    pub frames_in: u64,
    /// SYNCs handled (any node's SYNC COB-ID); the truth's `sync` index of the last one.
    pub syncs: u64,
    /// Frames that could not be decoded (a SYNC of the wrong length).
    pub malformed_frames: u64,
    /// Error, remote, extended-ID and CAN FD frames, not looked at.
    pub ignored_frames: u64,
    /// Physics steps or samples the plant refused (the sample then reads zero).
    pub physics_errors: u64,
    /// TPDOs not sent because of the `tpdo_drop_probability` impairment.
    pub tpdo_dropped: u64,
    /// Frames not sent because of a drop fault (scenario or `fault_drop_cob_id`).
    pub fault_dropped: u64,
    /// Frames held by a delay fault.
    pub fault_delayed: u64,
    /// Extra copies sent by a duplicate fault.
    pub fault_duplicated: u64,
    /// Frames not sent or not read because the plant was stalled.
    pub fault_swallowed: u64,
    /// Scenario entries started.
    pub faults_activated: u64,
    /// Brake commands the plant could not take (it has no brake, e.g. a user's FMU).
    pub brake_unsupported: u64,
    /// Lockstep masters declared lost by the wall-clock timeout.
    pub master_timeouts: u64,
    /// Servo ticks of the plant's own clock (realtime, or lockstep without a master).
    pub servo_ticks: u64,
}

/// Most `--node` axes in the truth (the first ones with a CiA 402 axis, in `--node` order).
pub const MAX_EDS_TRUTH: usize = 8;

/// The truth of one `--node` drive's axis (its own physics axis, [`crate::eds_axis`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EdsAxisTruth {
    /// The node id.
    pub node: u8,
    /// True motor position, encoder counts of the plant (not shifted by homing).
    pub position_counts: f64,
    /// True motor velocity (counts/s).
    pub velocity_counts_s: f64,
    /// True motor acceleration over the last tick (counts/s²).
    pub acceleration_counts_s2: f64,
    /// Motor torque applied over the last tick (motor side, N·m).
    pub torque_nm: f64,
    /// The drive's statusword (0x6041 as published).
    pub statusword: u16,
    /// The power state machine's state ([`power_state_code`]).
    pub state: u8,
    /// The mode in force (0x6061).
    pub mode: i8,
    /// The axis' holding brake is engaged.
    pub brake: bool,
}

/// The truth's code of a CiA 402 power state: 0 NOT READY TO SWITCH ON, 1 SWITCH ON
/// DISABLED, 2 READY TO SWITCH ON, 3 SWITCHED ON, 4 OPERATION ENABLED, 5 QUICK STOP ACTIVE,
/// 6 FAULT REACTION ACTIVE, 7 FAULT.
pub fn power_state_code(s: rig_cia402::PowerState) -> u8 {
    use rig_cia402::PowerState as P;
    match s {
        P::NotReadyToSwitchOn => 0,
        P::SwitchOnDisabled => 1,
        P::ReadyToSwitchOn => 2,
        P::SwitchedOn => 3,
        P::OperationEnabled => 4,
        P::QuickStopActive => 5,
        P::FaultReactionActive => 6,
        P::Fault => 7,
    }
}

/// Ground truth and measurements of one SYNC, for capture (never sent on the bus).
#[derive(Debug, Clone, Copy, Default)]
pub struct SyncTruth {
    /// SYNCs handled so far, this one included (1 for the first SYNC): the truth's `sync`.
    pub sync_index: u64,
    /// The SYNC's counter byte (0 when the SYNC carries none).
    pub sync_counter: u8,
    /// Plant time after the step (s).
    pub t_s: f64,
    /// The plant's true state per axis (the first `axis_count` are valid).
    pub axes: [AxisTruth; MAX_AXES],
    /// What the instruments read per axis, faults (sensor, encoder) included.
    pub meas: [Measurements; MAX_AXES],
    /// Current each drive commands into the plant for the next interval (A).
    pub target_current_a: [f64; MAX_AXES],
    /// Each drive's statusword (0x6041) after the step.
    pub statusword: [u16; MAX_AXES],
    /// Axes of the plant in use (at most [`MAX_AXES`]).
    pub axis_count: usize,
    /// Active faults at this row ([`crate::faults::bits`]); the truth's `faults` column.
    pub faults: u32,
    /// The `--node` axes (the first `eds_count` are valid).
    pub eds: [EdsAxisTruth; MAX_EDS_TRUTH],
    /// `--node` axes in `eds`.
    pub eds_count: usize,
}

/// The plant behind the emulator: the native rig (whose parameters can be edited online) or
/// any other [`Plant`] (e.g. an FMU).
enum PlantSlot {
    Native(Box<Rig>),
    Hosted(Box<dyn Plant>),
}

impl PlantSlot {
    fn get(&self) -> &dyn Plant {
        match self {
            PlantSlot::Native(r) => r.as_ref(),
            PlantSlot::Hosted(p) => p.as_ref(),
        }
    }
    fn get_mut(&mut self) -> &mut dyn Plant {
        match self {
            PlantSlot::Native(r) => r.as_mut(),
            PlantSlot::Hosted(p) => p.as_mut(),
        }
    }
}

/// Why a parameter snapshot could not be applied (in full) to the plant.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ApplyError {
    /// The plant is not the native rig and a native physics entry changed: only the bus
    /// impairment and the plant's own parameters (a plant FMU's `fmu.*`) were applied.
    #[error("the plant is not the native rig: physics parameters cannot be edited")]
    NotNative,
    /// The physics refused a value (e.g. an unstable friction/inertia combination).
    #[error("physics refused the parameters: {0}")]
    Physics(#[from] PhysicsError),
}

/// The emulator.
pub struct Emulator {
    plant: PlantSlot,
    drives: Vec<DriveNode>,
    sensor: Option<SensorNode>,
    /// Nodes built from vendor EDS files (`--node`): served, not yet bound to an axis.
    eds_nodes: Vec<EdsNode>,
    stats: EmulatorStats,
    commands: [f64; MAX_AXES],
    last: SyncTruth,
    /// Every impairment: frame faults, stall, sensor and encoder faults, drive faults.
    faults: FaultEngine,
    scratch: Outbox,
    load_in_force: [(LoadMode, f64); LOAD_AXES],
    /// Brake command in force in the plant per axis (`None` before the first).
    brakes: [Option<bool>; MAX_AXES],
    /// A hosted plant: the native-only entries of the first snapshot applied (a change of
    /// them later is [`ApplyError::NotNative`]).
    hosted_physics: Option<[f64; 20]>,
    /// Lockstep timing ([`Self::set_timing`]).
    lockstep: bool,
    /// Lockstep: the first SYNC that moves time has come (the bring-up clock is frozen).
    time_synced: bool,
}

// By hand: the plant is a trait object; its axis count and time say which one it is.
impl std::fmt::Debug for Emulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let plant = self.plant.get();
        f.debug_struct("Emulator")
            .field("native", &matches!(self.plant, PlantSlot::Native(_)))
            .field("plant_axes", &plant.axis_count())
            .field("plant_time_s", &plant.time())
            .field("drives", &self.drives)
            .field("sensor", &self.sensor)
            .field("stats", &self.stats)
            .field("commands", &self.commands)
            .field("faults", &self.faults)
            .field("brakes", &self.brakes)
            .finish_non_exhaustive()
    }
}

impl Emulator {
    /// Builds drives for every plant axis (node ids from `rig_profile::DRIVE_NODES`) and the
    /// force sensor if `with_sensor`.
    pub fn new(
        plant: Box<dyn Plant>,
        drive_params: &[DriveParams],
        with_sensor: bool,
    ) -> Result<Self, CanOpenError> {
        Self::build(PlantSlot::Hosted(plant), drive_params, with_sensor)
    }

    /// As [`Emulator::new`] for the native rig, whose parameters [`Emulator::apply_params`]
    /// can then change online.
    pub fn with_rig(
        rig: Rig,
        drive_params: &[DriveParams],
        with_sensor: bool,
    ) -> Result<Self, CanOpenError> {
        Self::build(PlantSlot::Native(Box::new(rig)), drive_params, with_sensor)
    }

    fn build(
        plant: PlantSlot,
        drive_params: &[DriveParams],
        with_sensor: bool,
    ) -> Result<Self, CanOpenError> {
        let axes = plant.get().axis_count().min(MAX_AXES);
        let mut drives = Vec::with_capacity(axes);
        for axis in 0..axes {
            let p = drive_params.get(axis).copied().unwrap_or_default();
            drives.push(DriveNode::new(
                NodeId::new(rig_profile::DRIVE_NODES[axis])?,
                axis,
                p,
            )?);
        }
        let sensor = if with_sensor {
            Some(SensorNode::new(NodeId::new(
                rig_profile::NODE_FORCE_SENSOR,
            )?)?)
        } else {
            None
        };
        let mut emu = Self {
            plant,
            drives,
            sensor,
            eds_nodes: Vec::new(),
            stats: EmulatorStats::default(),
            commands: [0.0; MAX_AXES],
            last: SyncTruth {
                axis_count: axes,
                ..SyncTruth::default()
            },
            faults: FaultEngine::default(),
            scratch: Outbox::default(),
            load_in_force: [(LoadMode::Cli, 0.0); LOAD_AXES],
            brakes: [None; MAX_AXES],
            hosted_physics: None,
            lockstep: false,
            time_synced: false,
        };
        // Power-on: every drive starts disabled, its brake engaged before the first step.
        for axis in 0..emu.drives.len() {
            emu.take_commands(axis);
        }
        Ok(emu)
    }

    /// A copy of this emulator in its current state (a snapshot, e.g. for fuzzing), or
    /// `None` if the plant is not the native rig (a hosted plant cannot be copied).
    pub fn try_clone(&self) -> Option<Self> {
        let PlantSlot::Native(rig) = &self.plant else {
            return None;
        };
        Some(Self {
            plant: PlantSlot::Native(rig.clone()),
            drives: self.drives.clone(),
            sensor: self.sensor.clone(),
            eds_nodes: self.eds_nodes.clone(),
            stats: self.stats,
            commands: self.commands,
            last: self.last,
            faults: self.faults.clone(),
            scratch: self.scratch.clone(),
            load_in_force: self.load_in_force,
            brakes: self.brakes,
            hosted_physics: self.hosted_physics,
            lockstep: self.lockstep,
            time_synced: self.time_synced,
        })
    }

    /// Seeds the bus-impairment generators (use the run's `--seed` for reproducible drops
    /// and noise bursts).
    pub fn seed_impairments(&mut self, seed: u64) {
        self.faults.seed(seed);
    }

    /// Checks a fault scenario against this rig and installs it; `lockstep_period_s` is the
    /// lockstep period (times become SYNC indices) or `None` in realtime. Not RT-safe.
    pub fn set_fault_scenario(
        &mut self,
        scenario: FaultScenario,
        lockstep_period_s: Option<f64>,
    ) -> Result<(), crate::faults::ScenarioError> {
        let drives: Vec<u8> = self.drives.iter().map(|d| d.core.id().get()).collect();
        let bound = scenario.bind(&drives, self.sensor.is_some(), lockstep_period_s)?;
        self.faults.configure(bound, lockstep_period_s);
        Ok(())
    }

    /// The fault engine (state and counters).
    pub fn faults(&self) -> &FaultEngine {
        &self.faults
    }

    /// True while a stall fault is in force: the plant answers nothing. The realtime bus loop
    /// then stops reading the bus too. RT-safe.
    pub fn stalled(&self) -> bool {
        self.faults.stalled()
    }

    /// The native rig, if the plant is one.
    pub fn rig_mut(&mut self) -> Option<&mut Rig> {
        match &mut self.plant {
            PlantSlot::Native(r) => Some(r.as_mut()),
            PlantSlot::Hosted(_) => None,
        }
    }

    /// Applies a parameter snapshot to every axis of the native rig (friction, inertia, noise,
    /// sensor bias, loads) and the TPDO drop probability. Call it between SYNCs; it takes
    /// effect for the physics interval that ends at the next SYNC. `p` is `&mut` because a
    /// switch back to `cli` moves the start-up load out of it (no clone on the cycle).
    ///
    /// RT-safe (the rig setters used are RT-safe) except at a load-mode change: leaving a
    /// scheduled load frees its schedule on this thread (one deallocation, no allocation).
    /// Read-only-while-running entries (encoder resolution, sensor cut-off) are not applied.
    /// Stops at the first value the physics refuses (e.g. an unstable sigma0/inertia pair) and
    /// returns it; entries of earlier axes stay applied.
    ///
    /// A hosted plant (an FMU) takes its own parameters (`p.fmu`, through
    /// [`Plant::set_model_params`]: in force from its next step, RT-safe) and the bus
    /// impairment; a change of a native-only entry is [`ApplyError::NotNative`].
    pub fn apply_params(&mut self, p: &mut PlantParams) -> Result<(), ApplyError> {
        self.faults.set_online(p.online_faults());
        for n in self.eds_nodes.iter_mut() {
            n.set_sto_low(p.ext.sto_low(n.core.id().get()));
        }
        let axes = self.drives.len();
        let mut load_in_force = self.load_in_force;
        let rig = match &mut self.plant {
            PlantSlot::Native(rig) => rig,
            PlantSlot::Hosted(plant) => {
                plant.set_model_params(p.ext.fmu.as_slice())?;
                let now = p.native_physics();
                let first = *self.hosted_physics.get_or_insert(now);
                // Bitwise: the same snapshot values, not a tolerance.
                let same = first
                    .iter()
                    .zip(&now)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                return if same {
                    Ok(())
                } else {
                    Err(ApplyError::NotNative)
                };
            }
        };
        for axis in 0..axes {
            let cur: AxisParams = *rig.axis(axis)?.params();
            let want = AxisParams {
                kt_nm_per_a: p.kt_nm_per_a,
                rotor_inertia_kgm2: p.rotor_inertia_kgm2,
                extra_inertia_kgm2: p.extra_inertia_kgm2,
                friction: p.friction(cur.friction),
                ..cur
            };
            if want != cur {
                rig.set_axis_params(axis, want)?;
            }
            rig.set_current_noise_std(axis, p.current_noise_std_a)?;
            rig.set_force_noise_std(axis, p.force_noise_std_n)?;
            rig.set_force_bias(axis, p.force_bias_n)?;
            if axis < LOAD_AXES {
                let want = (p.load_mode[axis], p.load_mass_kg[axis]);
                let changed = match want.0 {
                    LoadMode::Cli => load_in_force[axis].0 != LoadMode::Cli,
                    LoadMode::Mass => load_in_force[axis] != want,
                };
                if changed {
                    let load = match want.0 {
                        LoadMode::Cli => std::mem::take(&mut p.cli_loads[axis]),
                        // A constant schedule has no steps: no allocation.
                        LoadMode::Mass => LoadConfig::Rope(RopeLoad {
                            mass_kg: Schedule::constant(want.1),
                            pulley_loss: 0.0,
                            pulley_eps_mps: 1e-3,
                        }),
                    };
                    rig.set_load(axis, load)?;
                    load_in_force[axis] = want;
                    self.load_in_force = load_in_force;
                }
            }
        }
        Ok(())
    }

    /// Power-on: every node sends its boot-up. RT-safe.
    pub fn boot(&mut self, now_us: u64, out: &mut Outbox) {
        self.scratch.clear();
        for d in self.drives.iter_mut() {
            d.core.boot(now_us, &mut self.scratch);
        }
        if let Some(s) = self.sensor.as_mut() {
            s.core.boot(now_us, &mut self.scratch);
        }
        for n in self.eds_nodes.iter_mut() {
            n.boot(now_us, &mut self.scratch);
        }
        self.emit(out);
    }

    // Sends `self.scratch` through the fault engine into `out`. RT-safe.
    fn emit(&mut self, out: &mut Outbox) {
        let t = self.plant.get().time();
        self.faults.emit(&self.scratch, out, self.stats.syncs, t);
        self.scratch.clear();
    }

    /// Counters so far.
    pub fn stats(&self) -> EmulatorStats {
        let f = self.faults.stats();
        EmulatorStats {
            tpdo_dropped: f.tpdo_dropped,
            fault_dropped: f.dropped,
            fault_delayed: f.delayed,
            fault_duplicated: f.duplicated,
            fault_swallowed: f.swallowed,
            faults_activated: f.activated,
            ..self.stats
        }
    }
    /// The drives.
    pub fn drives(&self) -> &[DriveNode] {
        &self.drives
    }
    /// Adds a node built from an EDS (before [`Self::boot`]). Refuses an id already in use.
    /// Not RT-safe.
    pub fn add_eds_node(&mut self, node: EdsNode) -> Result<(), crate::eds_node::EdsNodeError> {
        let id = node.core.id();
        let taken = self.drives.iter().any(|d| d.core.id() == id)
            || self.sensor.as_ref().is_some_and(|s| s.core.id() == id)
            || self.eds_nodes.iter().any(|n| n.core.id() == id);
        if taken {
            return Err(crate::eds_node::EdsNodeError::IdInUse(id.get()));
        }
        self.eds_nodes.push(node);
        Ok(())
    }
    /// The nodes built from EDS files.
    pub fn eds_nodes(&self) -> &[EdsNode] {
        &self.eds_nodes
    }
    /// The sensor node.
    pub fn sensor(&self) -> Option<&SensorNode> {
        self.sensor.as_ref()
    }
    /// Truth of the last SYNC.
    pub fn last_truth(&self) -> &SyncTruth {
        &self.last
    }
    /// Mutable access to the plant (parameter edits between SYNCs).
    pub fn plant_mut(&mut self) -> &mut dyn Plant {
        self.plant.get_mut()
    }
    /// Simulated time of the plant (s).
    pub fn time_s(&self) -> f64 {
        self.plant.get().time()
    }

    /// Handles one received frame. `now_s` is the emulator's time of arrival: in lockstep the
    /// time of the last SYNC, in realtime the wall clock since start. Returns the truth of the
    /// SYNC when the frame was one. RT-safe.
    pub fn on_frame(
        &mut self,
        f: &CanFrame,
        now_s: f64,
        lockstep_period_s: Option<f64>,
        out: &mut Outbox,
    ) -> Option<&SyncTruth> {
        self.stats.frames_in += 1;
        if !f.is_classic_data() {
            self.stats.ignored_frames += 1;
            return None;
        }
        let now_us = (now_s.max(0.0) * 1e6) as u64;
        self.faults.note_period(lockstep_period_s);
        if self.is_sync(f) {
            return match decode_sync_with_cob(f, f.id()) {
                Ok(counter) => {
                    let dt = match lockstep_period_s {
                        // Lockstep: only the bus SYNC (the first drive's COB-ID) moves time.
                        Some(p) if self.is_time_sync(f) => {
                            self.time_synced = true;
                            p
                        }
                        Some(_) => 0.0,
                        // Realtime: the plant's own ticks keep it close to `now_s`; the SYNC
                        // samples at its arrival (bounded after a stall; ticks replay the rest).
                        None => (now_s - self.plant.get().time()).clamp(0.0, MAX_SYNC_STEP_S),
                    };
                    self.on_sync(f, counter.unwrap_or(0), dt, now_us, out);
                    Some(&self.last)
                }
                Err(_) => {
                    self.stats.malformed_frames += 1;
                    None
                }
            };
        }
        if self.faults.stalled() {
            // A stalled plant does not read the bus.
            self.faults.note_swallowed();
            return None;
        }
        self.scratch.clear();
        for d in self.drives.iter_mut() {
            d.on_frame(f, now_us, &mut self.scratch);
        }
        if let Some(s) = self.sensor.as_mut() {
            s.on_frame(f, now_us, &mut self.scratch);
        }
        for n in self.eds_nodes.iter_mut() {
            n.on_frame(f, now_us, &mut self.scratch);
        }
        self.emit(out);
        None
    }

    /// Tells every drive the timing mode and lockstep period, which they report in 0x2130 so
    /// that a master can refuse a mismatch at bring-up. RT-safe.
    pub fn set_timing(&mut self, lockstep: bool, period_us: u32) {
        self.lockstep = lockstep;
        for d in self.drives.iter_mut() {
            d.set_timing_info(lockstep, period_us);
        }
    }

    /// Lockstep's bring-up clock: until the first SYNC that moves time, the quirk timers of
    /// the `--node` drives (boot delay, late boot-up, SDO response delay) run on
    /// `since_start_us`, the monotonic time since the plant started (injected by the bus
    /// loop); from that SYNC on their clock is frozen at its last value plus the plant's
    /// SYNC-driven time. Realtime (whose plant time is the monotonic clock already) and
    /// after the first SYNC: nothing. The plant's physics time and the truth are not
    /// touched, so lockstep captures stay deterministic. RT-safe.
    pub fn advance_bring_up_clock(&mut self, since_start_us: u64) {
        if !self.lockstep || self.time_synced {
            return;
        }
        for n in self.eds_nodes.iter_mut() {
            n.set_quirk_offset_us(since_start_us);
        }
    }

    /// Lockstep before the first SYNC with a quirk timer of a `--node` drive pending: the
    /// bus loop wakes at 1 ms rather than 5 ms for it. RT-safe.
    pub fn bring_up_timer_pending(&self) -> bool {
        self.lockstep
            && !self.time_synced
            && self.eds_nodes.iter().any(EdsNode::quirk_timer_pending)
    }

    /// The node ids of the `--node` drives in the truth (those with a CiA 402 axis, at most
    /// [`MAX_EDS_TRUTH`]). Not RT-safe.
    pub fn eds_truth_nodes(&self) -> Vec<u8> {
        self.eds_nodes
            .iter()
            .filter(|n| n.axis().is_some())
            .take(MAX_EDS_TRUTH)
            .map(|n| n.core.id().get())
            .collect()
    }

    // The `--node` axes' truth into `self.last`. RT-safe.
    fn fill_eds_truth(&mut self) {
        let mut k = 0;
        for n in self.eds_nodes.iter() {
            if k >= MAX_EDS_TRUTH {
                break;
            }
            let Some(a) = n.axis() else { continue };
            let (position, velocity, acceleration) = a.truth();
            let mode = match n.core.od.get_value_any(0x6061, 0) {
                Ok(rig_canopen::od::Value::I8(m)) => m,
                _ => 0,
            };
            self.last.eds[k] = EdsAxisTruth {
                node: n.core.id().get(),
                position_counts: position,
                velocity_counts_s: velocity,
                acceleration_counts_s2: acceleration,
                torque_nm: a.motor_torque_nm(),
                statusword: n.core.od.get_u16(0x6041, 0).unwrap_or(0),
                state: power_state_code(a.cia402().state()),
                mode,
                brake: a.brake_engaged(),
            };
            k += 1;
        }
        self.last.eds_count = k;
    }

    /// True if `f` is a SYNC for any node (each node's 0x1005). RT-safe.
    pub fn is_sync(&self, f: &CanFrame) -> bool {
        self.drives.iter().any(|d| d.core.is_sync(f))
            || self.sensor.as_ref().is_some_and(|s| s.core.is_sync(f))
            || self.eds_nodes.iter().any(|n| n.core.is_sync(f))
    }

    /// Lockstep: the end-of-answer marker to send after everything this plant sent in answer
    /// to `sync` (a SYNC just handled): CAN-ID [`rig_profile::LOCKSTEP_ANSWER_END_ID`]
    /// (29-bit), data = the SYNC's data (its counter), so the master tells this answer from an
    /// earlier one's. Sent also when faults dropped or delayed frames of the answer (that is
    /// its point: the master counts them lost at once). `None` for a SYNC that did not move
    /// lockstep time and while a stall fault is in force: a stalled plant is silent, marker
    /// included, like a hung process, so the master's silent-plant handling sees it. Frame
    /// faults never act on the marker (it is no node's frame). RT-safe.
    pub fn lockstep_answer_end(&self, sync: &CanFrame) -> Option<CanFrame> {
        if self.faults.stalled() || !self.is_time_sync(sync) {
            return None;
        }
        CanFrame::new_extended(rig_profile::LOCKSTEP_ANSWER_END_ID, sync.data()).ok()
    }

    // The SYNC that drives lockstep time: the first drive's (or the sensor's without drives).
    fn is_time_sync(&self, f: &CanFrame) -> bool {
        match self.drives.first() {
            Some(d) => d.core.is_sync(f),
            None => self.sensor.as_ref().is_some_and(|s| s.core.is_sync(f)),
        }
    }

    /// One servo tick of the plant's own clock (no SYNC): advances the physics by `dt_s` with
    /// the currents in force, samples the instruments and runs every drive's servo update.
    /// Returns the truth after the tick (its `sync_index` is the last SYNC's). RT-safe.
    ///
    /// The drives' supervision (SYNC timeout, heartbeat consumer, RPDO deadline) runs first,
    /// at the plant time this tick reaches: a tick replayed after the plant process itself
    /// stalled sees the master as silent as it was, and the drive reacts in the tick its
    /// deadline falls in, not when the host let the plant run. Heartbeats and event-driven
    /// TPDOs stay with [`Self::poll`] (the loop's clock).
    pub fn servo_tick(&mut self, dt_s: f64, out: &mut Outbox) -> &SyncTruth {
        self.stats.servo_ticks += 1;
        let t = self.plant.get().time();
        self.faults.advance(self.stats.syncs, false, t);
        self.scratch.clear();
        self.inject_drive_faults();
        if !self.faults.stalled() {
            let dt = if dt_s.is_finite() { dt_s.max(0.0) } else { 0.0 };
            let now_us = ((t + dt).max(0.0) * 1e6) as u64;
            for d in self.drives.iter_mut() {
                d.supervise(now_us, &mut self.scratch);
            }
            if let Some(s) = self.sensor.as_mut() {
                // Bounded: the node's event queue holds 16.
                for _ in 0..16 {
                    if s.core.supervise_at(now_us, &mut self.scratch) == NodeEvent::None {
                        break;
                    }
                }
            }
            for n in self.eds_nodes.iter_mut() {
                n.release(now_us, &mut self.scratch);
                if n.booting() {
                    continue;
                }
                for _ in 0..16 {
                    if n.core.supervise_at(now_us, &mut self.scratch) == NodeEvent::None {
                        break;
                    }
                }
                n.tick(dt, &mut self.scratch);
            }
        }
        self.step(dt_s, false);
        if let Some(s) = self.sensor.as_mut() {
            let mut forces = [0.0; MAX_AXES];
            for (f, m) in forces.iter_mut().zip(self.last.meas.iter()) {
                *f = m.force_sensor_n;
            }
            s.publish(&forces[..self.drives.len().min(MAX_AXES)]);
        }
        self.emit(out);
        self.last.t_s = self.plant.get().time();
        self.last.faults = self.faults.mask();
        self.fill_eds_truth();
        &self.last
    }

    // Raises the drive faults due (into `self.scratch`). RT-safe.
    fn inject_drive_faults(&mut self) {
        while let Some((node, code)) = self.faults.take_drive_fault() {
            if let Some(d) = self.drives.iter_mut().find(|d| d.core.id().get() == node) {
                d.fault(code, &mut self.scratch);
            }
        }
    }

    /// The master is lost without any bus-level sign (lockstep: no SYNC for the wall-clock
    /// timeout): every drive applies its reaction to a communication loss (0x6007). RT-safe.
    pub fn on_master_silent(&mut self, out: &mut Outbox) {
        self.stats.master_timeouts += 1;
        self.scratch.clear();
        for d in self.drives.iter_mut() {
            d.on_communication_lost(CommLoss::Sync, &mut self.scratch);
        }
        self.emit(out);
    }

    /// Time-driven services (heartbeats, SDO timeouts) at `now_s`. RT-safe.
    ///
    /// A stalled plant runs no service (its nodes are silent). Delayed frames now due go out.
    pub fn poll(&mut self, now_s: f64, out: &mut Outbox) {
        let t = self.plant.get().time();
        self.faults.advance(self.stats.syncs, false, t);
        self.scratch.clear();
        self.inject_drive_faults();
        if !self.faults.stalled() {
            let now_us = (now_s.max(0.0) * 1e6) as u64;
            for d in self.drives.iter_mut() {
                d.poll(now_us, &mut self.scratch);
            }
            if let Some(s) = self.sensor.as_mut() {
                s.core.poll(now_us, &mut self.scratch);
            }
            for n in self.eds_nodes.iter_mut() {
                n.poll(now_us, &mut self.scratch);
            }
        }
        self.emit(out);
    }

    // Advances the physics by `dt` with the currents and brakes in force, samples every
    // instrument into `self.last` (through the sensor and encoder faults; `at_sync`: the
    // sample a SYNC sends) and runs each drive's servo tick on the new sample; the drives'
    // frames go to `self.scratch`. RT-safe.
    fn step(&mut self, dt: f64, at_sync: bool) {
        let axes = self.drives.len();
        if dt > 0.0
            && self
                .plant
                .get_mut()
                .advance(dt, &self.commands[..axes])
                .is_err()
        {
            self.stats.physics_errors += 1;
        }
        for axis in 0..axes {
            let mut m = match self.plant.get_mut().sample(axis) {
                Ok(m) => m,
                Err(_) => {
                    self.stats.physics_errors += 1;
                    Measurements::default()
                }
            };
            if let Ok(t) = self.plant.get().truth(axis) {
                self.last.axes[axis] = t;
            }
            m.force_sensor_n = self.faults.sensor(axis, m.force_sensor_n, at_sync);
            m.encoder_counts = m
                .encoder_counts
                .wrapping_add(self.faults.encoder_offset(axis));
            self.last.meas[axis] = m;
            self.drives[axis].tick(&m, dt, &mut self.scratch);
            self.take_commands(axis);
        }
    }

    // The drive's current and brake command for the next interval. RT-safe.
    fn take_commands(&mut self, axis: usize) {
        let d = &self.drives[axis];
        self.commands[axis] = d.target_current_a();
        self.last.target_current_a[axis] = self.commands[axis];
        self.last.statusword[axis] = d.status().statusword;
        let brake = d.brake_engaged();
        if self.brakes[axis] != Some(brake) {
            match self.plant.get_mut().set_brake(axis, brake) {
                Ok(()) => self.brakes[axis] = Some(brake),
                Err(_) => {
                    // A plant without a brake (a user's FMU): counted once per change.
                    self.stats.brake_unsupported += 1;
                    self.brakes[axis] = Some(brake);
                }
            }
        }
    }

    fn on_sync(&mut self, f: &CanFrame, counter: u8, dt: f64, now_us: u64, out: &mut Outbox) {
        self.stats.syncs += 1;
        let k = self.stats.syncs;
        let axes = self.drives.len();
        let t0 = self.plant.get().time();
        self.faults.advance(k, true, t0);
        self.scratch.clear();
        self.inject_drive_faults();
        self.step(dt, true);
        if self.faults.stalled() {
            // The plant's clock runs on; its nodes neither answer nor latch.
            self.emit(out);
            self.finish_sync(counter);
            return;
        }
        let mut forces = [0.0; MAX_AXES];
        // `axis` indexes the plant, the drives and the truth arrays alike.
        #[allow(clippy::needless_range_loop)]
        for axis in 0..axes {
            let m = self.last.meas[axis];
            forces[axis] = m.force_sensor_n;
            if !self.drives[axis].core.is_sync(f) {
                continue;
            }
            self.drives[axis].on_sync_sample(&m, now_us, &mut self.scratch);
        }
        if let Some(s) = self.sensor.as_mut().filter(|s| s.core.is_sync(f)) {
            s.on_sync_at(now_us, &forces[..axes], &mut self.scratch);
        }
        for n in self.eds_nodes.iter_mut() {
            // Their axes advance with the plant's time, SYNC or not.
            n.tick(dt, &mut self.scratch);
            if n.core.is_sync(f) {
                n.on_sync(now_us, &mut self.scratch);
            }
        }
        // The RPDOs latched before this SYNC set the commands for the next period.
        for axis in 0..axes {
            if !self.drives[axis].core.is_sync(f) {
                continue;
            }
            let m = self.last.meas[axis];
            self.drives[axis].on_sync_latch();
            self.drives[axis].tick(&m, 0.0, &mut self.scratch);
            self.take_commands(axis);
        }
        self.emit(out);
        self.finish_sync(counter);
    }

    fn finish_sync(&mut self, counter: u8) {
        self.last.sync_index = self.stats.syncs;
        self.last.sync_counter = counter;
        self.last.t_s = self.plant.get().time();
        self.last.faults = self.faults.mask();
        self.fill_eds_truth();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_physics::{Rig, RigParams};

    fn emulator() -> Emulator {
        let rig = Rig::new(RigParams::default()).unwrap();
        Emulator::new(Box::new(rig), &[DriveParams::default(); 2], true).unwrap()
    }

    fn frame(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::new(id, data).unwrap()
    }

    #[test]
    fn boots_answers_sdo_and_runs_sync_in_lockstep() {
        let mut e = emulator();
        let mut out = Outbox::default();
        e.boot(0, &mut out);
        let ids: Vec<u32> = out.iter().map(|f| f.id()).collect();
        assert_eq!(ids, vec![0x701, 0x702, 0x710]);
        // SDO upload of 0x1000 from drive 1.
        out.clear();
        e.on_frame(
            &frame(0x601, &[0x40, 0x00, 0x10, 0, 0, 0, 0, 0]),
            0.0,
            Some(1e-3),
            &mut out,
        );
        let reply = out.iter().next().copied().unwrap();
        assert_eq!(reply.id(), 0x581);
        assert_eq!(
            &reply.data()[4..8],
            &rig_profile::DEVICE_TYPE_SERVO_DRIVE.to_le_bytes()
        );
        // Pre-operational: SYNC advances physics but sends no PDO.
        out.clear();
        e.on_frame(&frame(0x080, &[1]), 0.0, Some(1e-3), &mut out);
        assert!(out.is_empty());
        assert!((e.time_s() - 1e-3).abs() < 1e-12);
        // NMT start, then SYNC: TPDO1 of both drives and the sensor.
        out.clear();
        e.on_frame(&frame(0x000, &[0x01, 0]), 0.001, Some(1e-3), &mut out);
        e.on_frame(&frame(0x080, &[2]), 0.001, Some(1e-3), &mut out);
        let ids: Vec<u32> = out.iter().map(|f| f.id()).collect();
        assert_eq!(ids, vec![0x181, 0x182, 0x190]);
        let tpdo = rig_profile::DriveTpdo1::decode(out.iter().next().unwrap().data()).unwrap();
        assert_eq!(tpdo.statusword & 0x6F, 0x40, "switch on disabled");
    }

    #[test]
    fn synchronous_rpdo_takes_effect_at_the_next_sync() {
        let mut e = emulator();
        let mut out = Outbox::default();
        e.boot(0, &mut out);
        e.on_frame(&frame(0x000, &[0x01, 0]), 0.0, Some(1e-3), &mut out);
        // Enable sequence 6, 7, F, each latched and applied at the following SYNC.
        for (k, cw) in [0x06u16, 0x07, 0x0F].iter().enumerate() {
            let rpdo = rig_profile::DriveRpdo1 {
                controlword: *cw,
                target_torque: 0,
                mode: 10,
            };
            e.on_frame(&frame(0x201, &rpdo.encode()), 0.0, Some(1e-3), &mut out);
            // Not applied before SYNC.
            if k == 0 {
                assert_eq!(
                    e.drives()[0].power_state(),
                    rig_cia402::PowerState::SwitchOnDisabled
                );
            }
            e.on_frame(&frame(0x080, &[k as u8 + 1]), 0.0, Some(1e-3), &mut out);
        }
        assert_eq!(
            e.drives()[0].power_state(),
            rig_cia402::PowerState::OperationEnabled
        );
        assert_eq!(
            e.drives()[1].power_state(),
            rig_cia402::PowerState::SwitchOnDisabled
        );
        // The brake releases first: no torque follows the command until its release delay.
        let hold = crate::drive::DEFAULT_BRAKE_RELEASE_MS as u8 + 2;
        for k in 0..hold {
            e.on_frame(&frame(0x080, &[k + 4]), 0.0, Some(1e-3), &mut out);
        }
        assert!(!e.drives()[0].brake_engaged());
        // Torque command: 1000 units = 0.1 N·m -> 0.3125 A at Kt 0.32, applied from the next SYNC.
        let rpdo = rig_profile::DriveRpdo1 {
            controlword: 0x0F,
            target_torque: 1000,
            mode: 10,
        };
        e.on_frame(&frame(0x201, &rpdo.encode()), 0.0, Some(1e-3), &mut out);
        assert_eq!(e.drives()[0].target_current_a(), 0.0);
        e.on_frame(&frame(0x080, &[hold + 4]), 0.0, Some(1e-3), &mut out);
        assert!((e.drives()[0].target_current_a() - 0.1 / 0.32).abs() < 1e-9);
    }

    #[test]
    fn wrong_length_rpdo_gives_emcy_and_is_ignored() {
        let mut e = emulator();
        let mut out = Outbox::default();
        e.boot(0, &mut out);
        e.on_frame(&frame(0x000, &[0x01, 0]), 0.0, Some(1e-3), &mut out);
        out.clear();
        e.on_frame(&frame(0x201, &[0x0F, 0, 0]), 0.0, Some(1e-3), &mut out);
        let emcy = out.iter().next().copied().unwrap();
        assert_eq!(emcy.id(), 0x081);
        assert_eq!(&emcy.data()[0..2], &0x8210u16.to_le_bytes());
    }

    /// Realtime: SYNC every 1 ms with a servo tick between, drive 1 enabled in CST with a
    /// torque command and SYNC timeout 0x2120 = `sync_timeout_us` (0: off, 0x1006 is 0).
    /// Returns the emulator and the plant time of the last SYNC.
    fn enabled_realtime(sync_timeout_us: u32) -> (Emulator, f64) {
        let mut e = emulator();
        let mut out = Outbox::default();
        e.boot(0, &mut out);
        e.on_frame(&frame(0x000, &[0x01, 0]), 0.0, None, &mut out);
        let v = sync_timeout_us.to_le_bytes();
        let w = [0x23, 0x20, 0x21, 0, v[0], v[1], v[2], v[3]];
        e.on_frame(&frame(0x601, &w), 0.0, None, &mut out);
        let mut t = 0.0;
        for k in 0..60u32 {
            let cw = [0x06u16, 0x07, 0x0F][(k as usize).min(2)];
            let rpdo = rig_profile::DriveRpdo1 {
                controlword: cw,
                target_torque: if k > 30 { 1000 } else { 0 },
                mode: 10,
            };
            e.on_frame(&frame(0x201, &rpdo.encode()), t, None, &mut out);
            t += 1e-3;
            e.servo_tick(1e-3, &mut out);
            e.on_frame(&frame(0x080, &[]), t, None, &mut out);
        }
        assert_eq!(
            e.drives()[0].power_state(),
            rig_cia402::PowerState::OperationEnabled
        );
        (e, t)
    }

    /// The plant's own stall (the runner replays the missed ticks): supervision runs in every
    /// replayed tick, so the drive leaves OPERATION ENABLED within its SYNC timeout + one tick
    /// of plant time after the last SYNC, however late the host let the plant run.
    #[test]
    fn replayed_servo_ticks_run_the_supervision() {
        let (mut e, t_sync) = enabled_realtime(13_000);
        let mut out = Outbox::default();
        let mut left = None;
        for _ in 0..2000 {
            let tr = *e.servo_tick(1e-3, &mut out);
            if left.is_none() && tr.statusword[0] & 0x6F != 0x27 {
                left = Some(tr.t_s);
            }
            assert!(tr.statusword[1] & 0x6F != 0x27);
        }
        let after = left.expect("left operation enabled") - t_sync;
        assert!(
            after <= 0.013 + 0.001 + 1e-9,
            "{after} s after the last SYNC"
        );
        assert!(after > 0.013 - 1e-9, "{after}: not before the timeout");
        let emcy = out
            .iter()
            .find(|f| f.id() == 0x081)
            .expect("EMCY of the loss");
        assert_eq!(&emcy.data()[0..2], &0x8100u16.to_le_bytes());
        assert_eq!(e.drives()[0].power_state(), rig_cia402::PowerState::Fault);
        assert!(e.drives()[0].brake_engaged());
    }

    /// Without SYNC the actual values still follow the physics: an event-driven TPDO (type
    /// 255) mapping 0x6064 fires on change, respecting its inhibit time.
    #[test]
    fn event_tpdo_of_position_fires_without_sync() {
        let (mut e, _) = enabled_realtime(0);
        let mut out = Outbox::default();
        // TPDO2 of node 1: 0x6064 only, type 255, inhibit 2 ms (20 x 100 us), then valid.
        for req in [
            [0x23u8, 0x01, 0x18, 1, 0x81, 0x02, 0, 0x80], // COB-ID 0x281 invalid
            [0x2F, 0x01, 0x1A, 0, 0, 0, 0, 0],
            [0x23, 0x01, 0x1A, 1, 0x20, 0, 0x64, 0x60],
            [0x2F, 0x01, 0x1A, 0, 1, 0, 0, 0],
            [0x2F, 0x01, 0x18, 2, 255, 0, 0, 0],
            [0x2B, 0x01, 0x18, 3, 20, 0, 0, 0],
            [0x23, 0x01, 0x18, 1, 0x81, 0x02, 0, 0],
        ] {
            out.clear();
            e.on_frame(&frame(0x601, &req), e.time_s(), None, &mut out);
            let r = out.iter().find(|f| f.id() == 0x581).expect("SDO reply");
            assert_eq!(r.data()[0], 0x60, "{req:x?}: {:x?}", r.data());
        }
        out.clear();
        let mut sent = Vec::new();
        for _ in 0..200 {
            e.servo_tick(1e-3, &mut out);
            let t = e.time_s();
            e.poll(t, &mut out);
            for f in out.iter().filter(|f| f.id() == 0x281) {
                sent.push((t, i32::from_le_bytes(f.data()[0..4].try_into().unwrap())));
            }
            out.clear();
        }
        assert!(sent.len() > 20, "{} TPDOs", sent.len());
        assert!(
            sent.windows(2).all(|w| w[1].0 - w[0].0 >= 0.002 - 1e-9),
            "inhibit"
        );
        assert!(sent.windows(2).all(|w| w[1].1 != w[0].1), "only on change");
        // And an SDO read gives the encoder of the last tick.
        out.clear();
        e.on_frame(
            &frame(0x601, &[0x40, 0x64, 0x60, 0, 0, 0, 0, 0]),
            e.time_s(),
            None,
            &mut out,
        );
        let r = out.iter().find(|f| f.id() == 0x581).expect("SDO reply");
        let counts = i32::from_le_bytes(r.data()[4..8].try_into().unwrap());
        assert_eq!(counts, e.last_truth().meas[0].encoder_counts);
        assert!(
            (counts - sent[0].1).abs() > 100,
            "moved {}",
            counts - sent[0].1
        );
    }

    /// Random frames of every shape: counted or ignored, never a panic, and the nodes still work.
    #[test]
    fn random_frames_never_panic() {
        let mut e = emulator();
        let mut out = Outbox::default();
        e.boot(0, &mut out);
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        for i in 0..200_000u64 {
            let r = next();
            let len = (r % 9) as usize;
            let mut data = [0u8; 8];
            for (j, b) in data.iter_mut().enumerate() {
                *b = (r >> (8 * j)) as u8;
            }
            // Bias towards ids our nodes listen to.
            let id = match r % 4 {
                0 => (r >> 16) as u16 & 0x7FF,
                1 => {
                    [0x000, 0x080, 0x201, 0x202, 0x301, 0x601, 0x602, 0x610][(r >> 20) as usize % 8]
                }
                _ => 0x600 + ((r >> 24) as u16 % 0x20),
            };
            out.clear();
            let f = CanFrame::new(id, &data[..len]).unwrap();
            e.on_frame(&f, i as f64 * 1e-3, Some(1e-3), &mut out);
            e.poll(i as f64 * 1e-3, &mut out);
        }
        // Still answers an SDO read of 0x1000 afterwards (after an NMT reset to be sure of state).
        out.clear();
        e.on_frame(&frame(0x000, &[0x81, 0]), 0.0, Some(1e-3), &mut out);
        out.clear();
        e.on_frame(
            &frame(0x601, &[0x40, 0x00, 0x10, 0, 0, 0, 0, 0]),
            0.0,
            Some(1e-3),
            &mut out,
        );
        let reply = out
            .iter()
            .find(|f| f.id() == 0x581)
            .copied()
            .expect("SDO reply");
        assert_eq!(
            &reply.data()[4..8],
            &rig_profile::DEVICE_TYPE_SERVO_DRIVE.to_le_bytes()
        );
    }
}

#[cfg(test)]
mod params_tests {
    use super::*;
    use rig_canopen::nmt::{encode_nmt, NmtCommand};
    use rig_canopen::sync::encode_sync;
    use rig_physics::RigParams;

    fn operational() -> Emulator {
        let rig = Rig::new(RigParams::default()).unwrap();
        let mut emu = Emulator::with_rig(rig, &[], true).unwrap();
        let mut out = Outbox::default();
        emu.boot(0, &mut out);
        out.clear();
        emu.on_frame(&encode_nmt(NmtCommand::Start, 0), 0.0, Some(1e-3), &mut out);
        emu
    }

    fn sync(emu: &mut Emulator, k: u8) -> (usize, SyncTruth) {
        let mut out = Outbox::default();
        let t = emu.time_s();
        let tr = *emu
            .on_frame(&encode_sync(Some(k)), t, Some(1e-3), &mut out)
            .unwrap();
        (out.len(), tr)
    }

    #[test]
    fn tpdo_drop_probability_skips_tpdos_reproducibly() {
        let mut emu = operational();
        let (sent, _) = sync(&mut emu, 1);
        // Two drives and the force sensor answer every SYNC.
        assert_eq!(sent, 3);
        let mut p = PlantParams {
            tpdo_drop_probability: 1.0,
            ..PlantParams::default()
        };
        emu.apply_params(&mut p).unwrap();
        assert_eq!(sync(&mut emu, 2).0, 0);
        assert_eq!(emu.stats().tpdo_dropped, 3);
        p.tpdo_drop_probability = 0.5;
        emu.apply_params(&mut p).unwrap();
        let run = |seed: u64| {
            let mut e = operational();
            e.seed_impairments(seed);
            e.apply_params(&mut p.clone()).unwrap();
            (1..=200u8).map(|k| sync(&mut e, k).0).collect::<Vec<_>>()
        };
        let a = run(7);
        assert_eq!(a, run(7), "same seed, same drops");
        assert_ne!(a, run(8));
        let sent: usize = a.iter().sum();
        assert!((200..400).contains(&sent), "{sent} of 600 sent at p = 0.5");
    }

    #[test]
    fn load_and_physics_parameters_reach_the_rig() {
        let mut emu = operational();
        let (_, tr) = sync(&mut emu, 1);
        assert_eq!(tr.axes[0].weight_n, 0.0);
        let mut p = PlantParams::default();
        p.load_mode[0] = LoadMode::Mass;
        p.load_mass_kg[0] = 2.0;
        p.b_nm_s_per_rad = 5.0;
        p.extra_inertia_kgm2 = 0.5;
        emu.apply_params(&mut p).unwrap();
        let (_, tr) = sync(&mut emu, 2);
        assert!((tr.axes[0].weight_n - 2.0 * 9.80665).abs() < 1e-9);
        assert_eq!(tr.axes[1].weight_n, 0.0);
        let rig = emu.rig_mut().unwrap();
        let a = *rig.axis(1).unwrap().params();
        assert_eq!(a.friction.b_nm_s_per_rad, 5.0);
        assert_eq!(a.extra_inertia_kgm2, 0.5);
        // A Kt drift reaches the physics only: the drives keep converting with their own Kt.
        p.kt_nm_per_a = 0.288;
        emu.apply_params(&mut p).unwrap();
        let rig = emu.rig_mut().unwrap();
        assert_eq!(rig.axis(0).unwrap().params().kt_nm_per_a, 0.288);
        assert_eq!(emu.drives[0].params().kt_nm_per_a, 0.32);
        // Back to the start-up load (none here).
        p.load_mode[0] = LoadMode::Cli;
        emu.apply_params(&mut p).unwrap();
        assert_eq!(sync(&mut emu, 3).1.axes[0].weight_n, 0.0);
        // An unstable combination is refused by the physics.
        p.sigma1_nm_s_per_rad = 1e5;
        assert!(matches!(
            emu.apply_params(&mut p),
            Err(ApplyError::Physics(_))
        ));
    }
}

#[cfg(test)]
mod reset_tests {
    use super::*;
    use rig_physics::{Rig, RigParams};

    /// TPDO2 is off at power-on and stays off after NMT reset communication (the master sends
    /// one at every start), so each SYNC carries exactly TPDO1 of each drive and the sensor's.
    #[test]
    fn tpdo2_stays_disabled_across_reset_communication() {
        let rig = Rig::new(RigParams::default()).unwrap();
        let mut e = Emulator::new(Box::new(rig), &[DriveParams::default(); 2], true).unwrap();
        let mut out = Outbox::default();
        e.boot(0, &mut out);
        for cmd in [0x82u8, 0x01] {
            e.on_frame(
                &CanFrame::new(0x000, &[cmd, 0]).unwrap(),
                0.0,
                Some(1e-3),
                &mut out,
            );
        }
        out.clear();
        e.on_frame(
            &CanFrame::new(0x080, &[1]).unwrap(),
            0.0,
            Some(1e-3),
            &mut out,
        );
        let ids: Vec<u32> = out.iter().map(|f| f.id()).collect();
        assert_eq!(ids, vec![0x181, 0x182, 0x190]);
    }
}

#[cfg(test)]
mod fault_tests {
    use super::*;
    use crate::faults::{bits, FaultScenario};
    use rig_canopen::nmt::{encode_nmt, NmtCommand};
    use rig_canopen::sync::encode_sync;
    use rig_physics::RigParams;

    /// Two drives and the sensor, operational, with `scenario` bound for lockstep at 1 ms.
    fn emu(scenario: &str) -> Emulator {
        let rig = Rig::new(RigParams::default()).unwrap();
        let mut e = Emulator::with_rig(rig, &[], true).unwrap();
        let s = FaultScenario::parse(scenario).unwrap();
        e.set_fault_scenario(s, Some(1e-3)).unwrap();
        let mut out = Outbox::default();
        e.boot(0, &mut out);
        e.on_frame(&encode_nmt(NmtCommand::Start, 0), 0.0, Some(1e-3), &mut out);
        e
    }

    /// One SYNC: the frames sent and the truth.
    fn sync(e: &mut Emulator) -> (Vec<CanFrame>, SyncTruth) {
        let mut out = Outbox::default();
        let k = (e.stats().syncs % 240) as u8 + 1;
        let t = e.time_s();
        let tr = *e
            .on_frame(&encode_sync(Some(k)), t, Some(1e-3), &mut out)
            .unwrap();
        (out.iter().copied().collect(), tr)
    }

    fn ids(f: &[CanFrame]) -> Vec<u32> {
        f.iter().map(|f| f.id()).collect()
    }

    #[test]
    fn drop_of_a_nodes_tpdos_for_n_syncs_at_an_exact_sync() {
        let mut e = emu(
            r#"{"faults": [{"sync": 3, "fault": {"kind": "drop", "frames": "tpdos:1"}, "duration_syncs": 4}]}"#,
        );
        let mut seen = Vec::new();
        for _ in 0..8 {
            let (f, tr) = sync(&mut e);
            seen.push((tr.sync_index, ids(&f), tr.faults));
        }
        for (k, ids, mask) in seen {
            if (3..=6).contains(&k) {
                assert_eq!(ids, vec![0x182, 0x190], "sync {k}");
                assert_eq!(mask, bits::DROP);
            } else {
                assert_eq!(ids, vec![0x181, 0x182, 0x190], "sync {k}");
                assert_eq!(mask, 0);
            }
        }
        assert_eq!(e.stats().fault_dropped, 4);
        assert_eq!(e.stats().faults_activated, 1);
    }

    #[test]
    fn drop_with_a_probability_is_seeded() {
        let run = |seed| {
            let mut e = emu(
                r#"{"faults": [{"at": 0, "fault": {"kind": "drop", "frames": "0x190", "probability": 0.5}}]}"#,
            );
            e.seed_impairments(seed);
            (0..200).map(|_| sync(&mut e).0.len()).collect::<Vec<_>>()
        };
        let a = run(3);
        assert_eq!(a, run(3));
        assert_ne!(a, run(4));
        let dropped = a.iter().filter(|&&n| n == 2).count();
        assert!((60..140).contains(&dropped), "{dropped} of 200");
    }

    #[test]
    fn delay_holds_frames_n_syncs_and_keeps_their_order() {
        let mut e = emu(
            r#"{"faults": [{"sync": 2, "fault": {"kind": "delay", "frames": "0x181", "syncs": 2}, "duration_syncs": 2}]}"#,
        );
        let mut rows = Vec::new();
        for _ in 0..6 {
            let (f, tr) = sync(&mut e);
            let positions: Vec<(u32, u16)> = f
                .iter()
                .filter(|f| f.id() == 0x181)
                .map(|f| {
                    (
                        f.id(),
                        rig_profile::DriveTpdo1::decode(f.data())
                            .unwrap()
                            .statusword,
                    )
                })
                .collect();
            rows.push((tr.sync_index, ids(&f), positions.len()));
        }
        // SYNC 2 and 3: node 1's TPDO held (due at 4 and 5). SYNC 4: the one of 2 goes out
        // first; the rule has ended, but the one of 4 queues behind the one of 3 (order kept);
        // SYNC 5: those two, then the one of 5 straight through.
        assert_eq!(rows[0].1, vec![0x181, 0x182, 0x190]);
        assert_eq!(rows[1].1, vec![0x182, 0x190]);
        assert_eq!(rows[2].1, vec![0x182, 0x190]);
        assert_eq!(rows[3].1, vec![0x181, 0x182, 0x190]);
        assert_eq!(rows[4].1, vec![0x181, 0x181, 0x181, 0x182, 0x190]);
        assert_eq!(rows[5].1, vec![0x181, 0x182, 0x190]);
        assert_eq!(rows.iter().map(|r| r.2).sum::<usize>(), 6, "none lost");
        assert_eq!(e.stats().fault_delayed, 3);
    }

    #[test]
    fn duplicate_sends_twice() {
        let mut e = emu(
            r#"{"faults": [{"sync": 1, "fault": {"kind": "duplicate", "frames": "sensor_tpdo"}, "duration_syncs": 1}]}"#,
        );
        assert_eq!(ids(&sync(&mut e).0), vec![0x181, 0x182, 0x190, 0x190]);
        assert_eq!(ids(&sync(&mut e).0), vec![0x181, 0x182, 0x190]);
        assert_eq!(e.stats().fault_duplicated, 1);
    }

    #[test]
    fn stall_swallows_syncs_while_the_physics_runs_on() {
        let mut e = emu(r#"{"faults": [{"sync": 3, "fault": {"kind": "stall", "ms": 5}}]}"#);
        let mut out = Outbox::default();
        for k in 1..=10u64 {
            let (f, tr) = sync(&mut e);
            assert_eq!(tr.sync_index, k);
            assert!(
                (tr.t_s - k as f64 * 1e-3).abs() < 1e-9,
                "plant time runs on"
            );
            if (3..8).contains(&k) {
                assert!(f.is_empty(), "sync {k}: {:?}", ids(&f));
                assert_eq!(tr.faults, bits::STALL);
                // Nothing is read either: an SDO request gets no answer.
                out.clear();
                e.on_frame(
                    &CanFrame::new(0x601, &[0x40, 0x00, 0x10, 0, 0, 0, 0, 0]).unwrap(),
                    e.time_s(),
                    Some(1e-3),
                    &mut out,
                );
                e.poll(e.time_s(), &mut out);
                assert!(out.is_empty());
            } else {
                assert_eq!(ids(&f), vec![0x181, 0x182, 0x190], "sync {k}");
            }
        }
        assert_eq!(e.stats().fault_swallowed, 5, "the five SDO requests");
    }

    #[test]
    fn the_answer_end_marker_follows_lossy_answers_and_not_a_stall() {
        // Every TPDO dropped from SYNC 2 on, a stall at SYNCs 4..6.
        let mut e = emu(
            r#"{"faults": [{"sync": 2, "fault": {"kind": "drop", "frames": "tpdos"}},
                           {"sync": 4, "fault": {"kind": "stall", "ms": 2}}]}"#,
        );
        for k in 1..=7u8 {
            let (f, _) = sync(&mut e);
            let s = encode_sync(Some(k));
            let m = e.lockstep_answer_end(&s);
            if (4..6).contains(&k) {
                assert_eq!(m, None, "sync {k}: a stalled plant is silent");
                continue;
            }
            let m = m.expect("marker");
            assert!(m.is_extended(), "{m:?}");
            assert_eq!(m.id(), rig_profile::LOCKSTEP_ANSWER_END_ID);
            assert_eq!(m.data(), &[k], "echoes the SYNC counter");
            if k == 1 {
                assert_eq!(ids(&f), vec![0x181, 0x182, 0x190]);
            } else {
                assert!(f.is_empty(), "sync {k}: {:?}", ids(&f));
            }
        }
        // A SYNC without counter: an empty marker; a frame that is no SYNC: none.
        let m = e.lockstep_answer_end(&encode_sync(None)).unwrap();
        assert!(m.data().is_empty());
        let rpdo = CanFrame::new(0x201, &[0; 5]).unwrap();
        assert_eq!(e.lockstep_answer_end(&rpdo), None);
    }

    #[test]
    fn sensor_faults_stuck_bias_noise_spike() {
        let sensor_n = |f: &[CanFrame]| {
            let s = f.iter().find(|f| f.id() == 0x190).unwrap();
            rig_profile::SensorTpdo1::decode(s.data()).unwrap().force_mn[0] as f64 * 1e-3
        };
        // Bias: +5 N on x from SYNC 2 to 3; spike 100 N at SYNC 5; noise 3 N rms 10..210;
        // stuck from 300.
        let mut e = emu(r#"{"faults": [
                {"sync": 2, "fault": {"kind": "sensor_bias", "axis": "x", "n": 5}, "duration_syncs": 2},
                {"sync": 5, "fault": {"kind": "sensor_spike", "n": 100}},
                {"sync": 10, "fault": {"kind": "sensor_noise", "std_n": 3}, "duration_syncs": 200},
                {"sync": 300, "fault": {"kind": "sensor_stuck"}}
            ]}"#);
        let mut rows = Vec::new();
        for _ in 0..400 {
            let (f, tr) = sync(&mut e);
            rows.push((sensor_n(&f), tr));
        }
        let raw = |i: usize| rows[i].1.axes[0].force_sensor_true_n;
        // Measured minus true: the instrument's noise is 0.15 N rms at most a few sigma.
        let err = |i: usize| rows[i].0 - raw(i);
        assert!(err(0).abs() < 1.5);
        assert!((err(1) - 5.0).abs() < 1.5 && (err(2) - 5.0).abs() < 1.5);
        assert_eq!(rows[1].1.faults, bits::SENSOR_BIAS);
        assert!(err(3).abs() < 1.5);
        assert!((err(4) - 100.0).abs() < 1.5, "spike {}", err(4));
        assert_eq!(rows[4].1.faults, bits::SENSOR_SPIKE);
        assert!(err(5).abs() < 1.5);
        let var: f64 = (9..209).map(|i| err(i) * err(i)).sum::<f64>() / 200.0;
        assert!((4.0..16.0).contains(&var), "noise variance {var}");
        assert_eq!(rows[9].1.faults, bits::SENSOR_NOISE);
        assert_eq!(rows[250].1.faults, 0);
        // Stuck: the value of the moment it stuck, while the truth moves (the 0.15 N noise).
        let held = rows[299].0;
        assert!(rows[299..].iter().all(|r| r.0 == held));
        assert!(rows[299..]
            .iter()
            .all(|r| r.1.meas[0].force_sensor_n == rows[298].1.meas[0].force_sensor_n));
        assert!(rows[299..].iter().any(|r| r.1.faults == bits::SENSOR_STUCK));
    }

    #[test]
    fn encoder_jump_offsets_the_reading_not_the_physics() {
        let mut e = emu(
            r#"{"faults": [{"sync": 4, "fault": {"kind": "encoder_jump", "axis": "y", "counts": 1234}}]}"#,
        );
        let mut rows = Vec::new();
        for _ in 0..6 {
            let (f, tr) = sync(&mut e);
            let pos = |id| {
                rig_profile::DriveTpdo1::decode(f.iter().find(|f| f.id() == id).unwrap().data())
                    .unwrap()
                    .position
            };
            rows.push((pos(0x181), pos(0x182), tr));
        }
        assert_eq!(rows[2].1, rows[0].1);
        assert_eq!(
            rows[3].1 - rows[2].1,
            1234,
            "{} -> {}",
            rows[2].1,
            rows[3].1
        );
        assert_eq!(rows[5].1 - rows[2].1, 1234);
        assert_eq!(rows[5].0, rows[0].0, "x untouched");
        assert_eq!(rows[5].2.meas[1].encoder_counts, rows[5].1);
        assert!(rows[5].2.axes[1].theta.abs() < 1e-6, "the true angle stays");
        assert_eq!(rows[5].2.faults, bits::ENCODER_JUMP);
    }

    #[test]
    fn drive_fault_sends_its_emcy_and_faults_the_drive() {
        let mut e = emu(
            r#"{"faults": [{"sync": 3, "fault": {"kind": "drive_fault", "node": 1, "emcy": "0x2310"}}]}"#,
        );
        sync(&mut e);
        sync(&mut e);
        let (f, tr) = sync(&mut e);
        let emcy = f.iter().find(|f| f.id() == 0x081).expect("EMCY of node 1");
        assert_eq!(&emcy.data()[0..2], &0x2310u16.to_le_bytes());
        assert_eq!(tr.faults, bits::DRIVE_FAULT);
        assert!(matches!(
            e.drives()[0].power_state(),
            rig_cia402::PowerState::Fault | rig_cia402::PowerState::FaultReactionActive
        ));
        assert_eq!(
            e.drives()[1].power_state(),
            rig_cia402::PowerState::SwitchOnDisabled
        );
        assert_eq!(sync(&mut e).1.faults, 0);
    }

    #[test]
    fn online_fault_parameters_drop_stall_and_fault() {
        let mut e = emu(r#"{"faults": []}"#);
        let mut p = PlantParams {
            fault_drop_cob_id: 0x182,
            ..PlantParams::default()
        };
        e.apply_params(&mut p).unwrap();
        assert_eq!(ids(&sync(&mut e).0), vec![0x181, 0x190]);
        p.fault_drop_cob_id = 0;
        p.fault_stall_ms = 2.0;
        e.apply_params(&mut p).unwrap();
        assert!(sync(&mut e).0.is_empty());
        assert!(sync(&mut e).0.is_empty());
        assert_eq!(sync(&mut e).0.len(), 3);
        // The same value again does not re-trigger.
        e.apply_params(&mut p).unwrap();
        assert_eq!(sync(&mut e).0.len(), 3);
        p.fault_drive_node = 2;
        p.fault_drive_emcy_code = 0x5530;
        e.apply_params(&mut p).unwrap();
        let (f, tr) = sync(&mut e);
        assert!(f
            .iter()
            .any(|f| f.id() == 0x082 && f.data()[0..2] == 0x5530u16.to_le_bytes()));
        assert_eq!(tr.faults, bits::DRIVE_FAULT);
        p.fault_encoder_offset_counts[0] = -50;
        e.apply_params(&mut p).unwrap();
        assert_eq!(sync(&mut e).1.faults, bits::ENCODER_JUMP);
    }

    #[test]
    fn same_scenario_same_seed_same_truth() {
        let scenario = r#"{"faults": [
            {"sync": 5, "fault": {"kind": "sensor_noise", "std_n": 2}, "duration_syncs": 50},
            {"sync": 20, "fault": {"kind": "drop", "frames": "tpdos", "probability": 0.3}, "duration_syncs": 30},
            {"at": 0.06, "fault": {"kind": "stall", "ms": 3}}
        ]}"#;
        let run = || {
            let mut e = emu(scenario);
            e.seed_impairments(9);
            (0..100)
                .map(|_| {
                    let (f, tr) = sync(&mut e);
                    (ids(&f), tr.meas[0].force_sensor_n.to_bits(), tr.faults)
                })
                .collect::<Vec<_>>()
        };
        let a = run();
        assert_eq!(a, run());
        assert_eq!(a[59].2, bits::STALL, "at 0.06 s = SYNC 60 in lockstep");
    }
}

/// A monotonic clock, injected where the plant's logic needs the time since start (lockstep's
/// bring-up clock, [`Emulator::advance_bring_up_clock`]): the bus loop's is
/// [`MonotonicClock`], unit tests use a mock.
pub trait BringUpClock {
    /// Time since the plant started (µs), never decreasing.
    fn since_start_us(&self) -> u64;
}

/// [`BringUpClock`] on [`std::time::Instant`] (the monotonic clock).
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock(pub std::time::Instant);

impl BringUpClock for MonotonicClock {
    fn since_start_us(&self) -> u64 {
        u64::try_from(self.0.elapsed().as_micros()).unwrap_or(u64::MAX)
    }
}

/// Lockstep's bring-up clock for the quirk timers of `--node` drives, with a mock clock.
#[cfg(test)]
mod bring_up_clock_tests {
    use super::*;
    use rig_physics::{Rig, RigParams};
    use std::cell::Cell;

    /// A clock the test sets.
    struct MockClock(Cell<u64>);

    impl BringUpClock for MockClock {
        fn since_start_us(&self) -> u64 {
            self.0.get()
        }
    }

    const NODE: u8 = 40;

    fn maxon() -> std::path::PathBuf {
        let dir = std::env::var_os("RIG_EDS_DIR").map_or_else(
            || std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/eds"),
            std::path::PathBuf::from,
        );
        std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e} (set RIG_EDS_DIR)", dir.display()))
            .filter_map(|e| e.ok().map(|e| e.path()))
            .find(|p| {
                p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("maxon"))
            })
            .expect("the maxon EDS")
    }

    /// A lockstep emulator (one built-in drive) with the maxon file as node 40 and `quirks`,
    /// booted at plant time 0.
    fn lockstep(quirks: &str) -> Emulator {
        let rig = Rig::new(RigParams::default()).expect("rig");
        let mut e = Emulator::new(Box::new(rig), &[DriveParams::default(); 1], false).expect("emu");
        let q = crate::quirks::Quirks::from_json(quirks, "q.json").expect("quirks");
        let n = EdsNode::from_file(NodeId::new(NODE).expect("id"), &maxon())
            .expect("maxon")
            .with_quirks(q)
            .expect("objects");
        e.add_eds_node(n).expect("added");
        e.set_timing(true, 1000);
        e.boot(0, &mut Outbox::default());
        e
    }

    fn ids(out: &Outbox) -> Vec<u32> {
        out.iter().map(|f| f.id()).collect()
    }

    fn sdo_request() -> CanFrame {
        CanFrame::new(0x600 + u16::from(NODE), &[0x40, 0x00, 0x10, 0, 0, 0, 0, 0]).expect("frame")
    }

    /// What the bus loop does between frames, with the clock at `wall_us`: the bring-up clock
    /// advanced, then the poll at the plant's time (lockstep: the last SYNC's).
    fn idle(e: &mut Emulator, clock: &MockClock, wall_us: u64, out: &mut Outbox) {
        clock.0.set(wall_us);
        e.advance_bring_up_clock(clock.since_start_us());
        let t = e.time_s();
        e.poll(t, out);
    }

    fn sync(e: &mut Emulator, out: &mut Outbox) -> SyncTruth {
        let s = CanFrame::new(0x80, &[]).expect("sync");
        *e.on_frame(&s, e.time_s(), Some(0.001), out)
            .expect("a SYNC")
    }

    #[test]
    fn boot_delay_and_late_boot_up_run_before_the_first_sync() {
        let clock = MockClock(Cell::new(0));
        let mut e = lockstep(r#"{"boot_delay_ms": 300}"#);
        let mut out = Outbox::default();
        for ms in 0..300 {
            idle(&mut e, &clock, ms * 1000, &mut out);
            e.on_frame(&sdo_request(), e.time_s(), Some(0.001), &mut out);
        }
        assert!(
            !ids(&out).iter().any(|&id| id == 0x728 || id == 0x5A8),
            "silent: {:?}",
            ids(&out)
        );
        assert!(e.bring_up_timer_pending(), "the boot delay is pending");
        assert_eq!(e.time_s(), 0.0, "the plant's time stands still");
        idle(&mut e, &clock, 300_000, &mut out);
        assert!(
            ids(&out).contains(&0x728),
            "boot-up at 300 ms: {:?}",
            ids(&out)
        );
        assert!(!e.bring_up_timer_pending());

        // Late boot-up: SDO served at once, the boot-up message 800 ms of bring-up clock later.
        let mut e = lockstep(r#"{"late_boot_up_ms": 800}"#);
        let mut out = Outbox::default();
        idle(&mut e, &clock, 10_000, &mut out);
        e.on_frame(&sdo_request(), e.time_s(), Some(0.001), &mut out);
        assert_eq!(ids(&out), [0x5A8], "SDO served before the boot-up");
        out.clear();
        idle(&mut e, &clock, 799_000, &mut out);
        assert!(!ids(&out).contains(&0x728));
        idle(&mut e, &clock, 800_000, &mut out);
        assert_eq!(ids(&out), [0x728]);
    }

    #[test]
    fn sdo_delay_runs_on_the_monotonic_clock_then_on_syncs() {
        let clock = MockClock(Cell::new(0));
        let mut e = lockstep(r#"{"sdo_response_delay_ms": 2}"#);
        let mut out = Outbox::default();
        idle(&mut e, &clock, 50_000, &mut out);
        out.clear();
        e.on_frame(&sdo_request(), e.time_s(), Some(0.001), &mut out);
        idle(&mut e, &clock, 51_999, &mut out);
        assert!(out.is_empty(), "held: {:?}", ids(&out));
        idle(&mut e, &clock, 52_000, &mut out);
        assert_eq!(ids(&out), [0x5A8], "2 ms of bring-up clock later");
        out.clear();
        // From the first SYNC on, the wall clock no longer moves the quirk timers: an answer
        // needs 2 ms of plant time (two SYNCs), whatever the wall clock does in between.
        sync(&mut e, &mut out);
        out.clear();
        e.on_frame(&sdo_request(), e.time_s(), Some(0.001), &mut out);
        idle(&mut e, &clock, 10_000_000, &mut out);
        assert!(
            !ids(&out).contains(&0x5A8),
            "not on wall time: {:?}",
            ids(&out)
        );
        sync(&mut e, &mut out);
        idle(&mut e, &clock, 20_000_000, &mut out);
        assert!(
            !ids(&out).contains(&0x5A8),
            "1 ms of plant time: {:?}",
            ids(&out)
        );
        sync(&mut e, &mut out);
        idle(&mut e, &clock, 20_000_001, &mut out);
        assert!(
            ids(&out).contains(&0x5A8),
            "2 ms of plant time: {:?}",
            ids(&out)
        );
    }

    #[test]
    fn the_sync_phase_does_not_depend_on_the_bring_up_time() {
        // Two runs whose bring-ups took different wall times give the same truth rows and
        // frames from the first SYNC on.
        let run = |bring_up_ms: u64| {
            let clock = MockClock(Cell::new(0));
            let mut e = lockstep(r#"{"boot_delay_ms": 100, "sdo_response_delay_ms": 2}"#);
            let mut out = Outbox::default();
            for ms in 0..=bring_up_ms {
                idle(&mut e, &clock, ms * 1000, &mut out);
            }
            let mut rows = Vec::new();
            for k in 0..50u64 {
                out.clear();
                let tr = sync(&mut e, &mut out);
                if k == 10 {
                    e.on_frame(&sdo_request(), e.time_s(), Some(0.001), &mut out);
                }
                idle(&mut e, &clock, bring_up_ms * 1000 + 1000 * k + 7, &mut out);
                let frames: Vec<(u32, Vec<u8>)> =
                    out.iter().map(|f| (f.id(), f.data().to_vec())).collect();
                rows.push((
                    tr.t_s.to_bits(),
                    tr.eds[0].position_counts.to_bits(),
                    frames,
                ));
            }
            rows
        };
        let a = run(150);
        assert_eq!(a, run(900));
        assert!(
            a.iter()
                .any(|(_, _, f)| f.iter().any(|(id, _)| *id == 0x5A8)),
            "the SDO answer came in the SYNC phase"
        );
    }

    #[test]
    fn realtime_ignores_the_bring_up_clock() {
        let clock = MockClock(Cell::new(0));
        let mut e = lockstep(r#"{"boot_delay_ms": 300}"#);
        e.set_timing(false, 1000);
        let mut out = Outbox::default();
        idle(&mut e, &clock, 5_000_000, &mut out);
        assert!(
            out.is_empty(),
            "realtime: the node's time is the plant's: {:?}",
            ids(&out)
        );
        assert!(!e.bring_up_timer_pending());
    }

    #[test]
    fn the_truth_carries_the_node_axis() {
        let mut e = lockstep("{}");
        assert_eq!(e.eds_truth_nodes(), [NODE]);
        let mut out = Outbox::default();
        let tr = sync(&mut e, &mut out);
        assert_eq!(tr.eds_count, 1);
        assert_eq!(tr.eds[0].node, NODE);
        assert_eq!(tr.eds[0].state, 1, "SWITCH ON DISABLED");
        assert_eq!(tr.eds[0].statusword & 0x4F, 0x40);
    }
}
