//! An emulated CiA 402 servo drive: object dictionary, power state machine, operating modes
//! (CST, CSV, CSP) and its current command to the physics. Sans-I/O.

use rig_can::{CanFrame, Outbox};
use rig_canopen::nmt::NmtState;
use rig_canopen::od::{Access, DataType, Entry, ObjectDictionary, ObjectKind, Value};
use rig_canopen::pdo::{insert_pdo_objects, PdoDefault, PdoKind};
use rig_canopen::{CanOpenError, NodeId, SdoAbort};
use rig_cia402::{
    AbortConnectionOption, Command, DisableOption, Drive402, DriveConfig, FaultReactionOption,
    ModeOfOperation, Motion, PowerState, QuickStopOption, Statusword, StopRamp,
};
use rig_physics::Measurements;
use rig_profile::units;

use rig_canopen::emcy;
pub use rig_canopen::node::CommLoss;
use rig_canopen::node::{NodeCore, NodeEvent};

/// Supported drive modes bit field (0x6502): CSP (bit 7), CSV (bit 8), CST (bit 9).
pub const SUPPORTED_MODES: u32 = (1 << 7) | (1 << 8) | (1 << 9);
/// EMCY code when the joint leaves its allowed range (CiA 402 "reference limit").
pub const EMCY_POSITION_LIMIT: u16 = 0x8612;
/// Error code (0x603F) when NMT leaves Operational while enabled and 0x6007 = 1 (fault):
/// CiA 301 generic "communication" error.
pub const EMCY_NMT_LEFT_OPERATIONAL: u16 = 0x8100;

/// |velocity| below which the motor counts as at rest (encoder counts/s at the motor; 0.094
/// rad/s). With the velocity estimated over at least [`VELOCITY_WINDOW_S`], one count of
/// jitter is 1000 counts/s.
pub const REST_VELOCITY_COUNTS_S: f64 = 1500.0;
/// How long the motor must stay at rest before a stop counts as done (s).
pub const REST_TIME_S: f64 = 0.005;
/// Shortest time the velocity estimate differentiates the encoder over (s).
pub const VELOCITY_WINDOW_S: f64 = 0.001;
/// Bandwidth of the drive's own velocity loop during a stop ramp (rad/s): its gains follow
/// from the commissioned inertia (Kp = J·ω, Ki = J·ω²/4, position gain ω/5). Stiffer than
/// the CSV loop target-rt's controller is tuned against (csv_kp / J ≈ 36 rad/s), which a stop
/// never uses: a ramp must be followed whatever the load. At 1 ms ticks the delay of the
/// velocity window and the tick (about 1.5 ms) costs about 9° of phase at 100 rad/s.
pub const STOP_LOOP_BANDWIDTH_RAD_S: f64 = 100.0;
/// Time constant of the acceleration estimate behind the load observer (s): long enough to
/// average the velocity estimate's one-count steps (J·Δv/τ ≈ 9 mN·m at the motor per count
/// per ms), short against how fast a load's acceleration changes.
pub const LOAD_OBSERVER_TAU_S: f64 = 0.02;
/// After a position-limit fault and its reset, an axis re-enabled outside
/// `position_limit_rad` may move this much further out before it faults again (rad).
pub const POSITION_LIMIT_MARGIN_RAD: f64 = 0.02;

/// The CiA 301 error code of a communication loss (what NodeCore sends as EMCY and what
/// 0x603F holds when 0x6007 = 1 faults the drive). RT-safe.
pub const fn comm_loss_code(loss: CommLoss) -> u16 {
    match loss {
        CommLoss::Heartbeat { .. } => emcy::HEARTBEAT_ERROR,
        CommLoss::Sync => emcy::COMMUNICATION,
        CommLoss::RpdoTimeout { .. } => emcy::RPDO_TIMEOUT,
    }
}

/// What the drive knows of its motor (the drive's own parameters; for an emulated drive they
/// equal the plant's, as a commissioned drive's would).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DriveParams {
    /// Torque constant used to turn 0x6071 into a current (N·m/A).
    pub kt_nm_per_a: f64,
    /// Encoder counts per motor revolution (0x608F:1).
    pub encoder_counts_per_rev: u32,
    /// Gear ratio joint -> motor (for the CSP/CSV loops and the position limit).
    pub gear_ratio: f64,
    /// Joint angle beyond which the drive faults (rad).
    pub position_limit_rad: f64,
    /// CSV loop proportional gain on the motor side: torque (N·m) per rad/s of velocity
    /// error.
    pub csv_kp: f64,
    /// CSV loop integral gain on the motor side: torque (N·m) per rad of integrated velocity
    /// error.
    pub csv_ki: f64,
    /// CSP position gain (1/s).
    pub csp_kp: f64,
    /// Motor-side inertia the drive's stop ramps feed forward (kg·m²): rotor plus the
    /// reflected load, 1.8e-4 + 0.369 / 60² ≈ 2.8e-4 for this rig. Also sets how fast the
    /// "current limit" stop decelerates (max torque / inertia).
    pub inertia_kgm2: f64,
}

impl DriveParams {
    /// The drive parameters of each axis of `rig`, as a commissioned drive knows its motor:
    /// torque constant, encoder resolution and the gear ratio from the rig's axes.
    pub fn for_rig(rig: &rig_physics::RigParams) -> Vec<DriveParams> {
        rig.axes
            .iter()
            .map(|a| DriveParams {
                kt_nm_per_a: a.axis.kt_nm_per_a,
                encoder_counts_per_rev: a.encoder.counts_per_rev,
                gear_ratio: a.axis.belt_ratio * a.axis.reducer_ratio,
                ..DriveParams::default()
            })
            .collect()
    }
}

impl Default for DriveParams {
    fn default() -> Self {
        Self {
            kt_nm_per_a: 0.32,
            encoder_counts_per_rev: 10_000,
            gear_ratio: 60.0,
            position_limit_rad: 1.1,
            csv_kp: 0.01,
            csv_ki: 0.1,
            csp_kp: 20.0,
            inertia_kgm2: 2.8e-4,
        }
    }
}

/// What the power stage and the holding brake do (the drive's side of the brake sequence).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BrakeStage {
    /// Brake engaged, no torque.
    Engaged,
    /// Brake released, the drive holds the axis until the release delay (0x2111) passed;
    /// it does not follow the command value yet.
    Releasing,
    /// Brake released, the drive applies torque as its state asks.
    Released,
    /// Brake commanded, the drive keeps holding torque until the engage delay (0x2110)
    /// passed, then removes torque.
    Engaging,
}

/// A snapshot of one drive for the HTTP API and the run report (no allocation).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DriveStatus {
    /// Node id.
    pub node: u8,
    /// NMT state ([`NmtState::name`]): "initialising", "pre_operational", "operational", "stopped".
    pub nmt: &'static str,
    /// CiA 402 state ([`PowerState::name`]), e.g. "operation_enabled".
    pub cia402: &'static str,
    /// 0x6041.
    pub statusword: u16,
    /// 0x1001.
    pub error_register: u8,
    /// 0x603F.
    pub error_code: u16,
    /// Code of the last EMCY sent (0 if none).
    pub last_emcy: u16,
    /// The command to the physics brake.
    pub brake_engaged: bool,
    /// 0x6061.
    pub mode: i8,
}

/// An emulated CiA 402 servo drive node: CiA 301 core, power state machine, CSP/CSV/CST,
/// quick stop / fault reaction / disable ramps, holding brake, position limits and the
/// reaction to a lost master (0x6007).
///
/// # Calling protocol
///
/// Everything here is sans-I/O and RT-safe (no allocation, no panics on bus or SDO input).
///
/// - [`Self::on_frame`] for every received frame that is not SYNC.
/// - [`Self::poll`] often (every servo tick or every receive wake-up): heartbeat, SDO
///   timeout and NodeCore's supervision; a communication loss it reports is applied by
///   0x6007 ([`Self::on_communication_lost`]).
/// - At each SYNC, in this order: [`Self::on_sync_sample`] (actual values of the sample
///   taken at the SYNC into the OD, synchronous TPDOs), then [`Self::on_sync_latch`] (the
///   RPDOs received before this SYNC become the commands).
/// - [`Self::tick`] at every plant step, with the measurements after the step and the time
///   since the previous tick (0 is allowed: it recomputes the current with new commands).
///   This is the servo: it runs on the plant's clock whether or not SYNC arrives.
/// - Read [`Self::target_current_a`] and [`Self::brake_engaged`] after each tick and hand
///   them to the physics.
///
/// Lockstep, per SYNC: `plant.advance(T)`, `m = sample`, `on_sync_sample(&m, now_us)`,
/// `on_sync_latch()`, `tick(&m, T)`. Realtime: `tick` at the servo rate, the two SYNC
/// steps when a SYNC arrives (then a `tick(&m, 0.0)` to apply the new commands at once).
///
/// Brake and power stage: the brake is engaged whenever the power stage may not hold the
/// axis. Disabling by any path (state change, or a stop that ends disabled) first commands
/// the brake and keeps holding torque for the engage delay 0x2110, then removes torque; a
/// stop that ends in Switch On Disabled / Fault / Switched On / Ready to Switch On reports
/// the new state only after that delay. Only a fault reaction with 0x605E = 0 (coast)
/// removes torque at once. Enabling releases the brake and holds the axis for the release
/// delay 0x2111 before following the command value (statusword bit 12 = 0 until then).
///
/// Position limits: the hard limit `params.position_limit_rad` faults with EMCY 0x8612
/// while torque is applied. After the fault reset the axis may be re-enabled outside the
/// limit; it faults again only if it moves more than [`POSITION_LIMIT_MARGIN_RAD`] further
/// out than where it was enabled; once back inside, the normal limit applies again. The
/// software limits 0x607D (min < max; min >= max switches them off) clamp the CSP target
/// and zero a CSV/CST demand that pushes further beyond them (statusword bit 11).
#[derive(Debug, Clone)]
pub struct DriveNode {
    /// The CiA 301 side: NMT, SDO, PDOs, EMCY, heartbeat and the object dictionary.
    pub core: NodeCore,
    axis: usize,
    params: DriveParams,
    drive: Drive402,
    target_current_a: f64,
    /// Latest measurements handed to [`Self::on_sync_sample`] or [`Self::tick`].
    last_meas: Measurements,
    last_counts: Option<i32>,
    velocity_counts_s: f64,
    /// Counts and time accumulated for the velocity window.
    vel_window_counts: i32,
    vel_window_s: f64,
    /// Integral of the velocity controller (N·m), shared by CSV/CSP and the internal
    /// stop/hold control so that switching between them is bumpless.
    vel_integral_nm: f64,
    /// Velocity reference of the running stop ramp (counts/s), `None` when no stop runs.
    ramp_ref: Option<f64>,
    /// Where the stop ramp started (counts) and how far its reference has travelled since
    /// (counts): the ramp is a position profile the stop loop tracks, held at its end.
    ramp_start_counts: i32,
    ramp_travel_counts: f64,
    /// The direction the stop ramp decelerates from (+1 / -1; 0 from rest).
    ramp_sign: f64,
    /// The servo tick the ramp's feed-forward plans for (the last positive `dt`, s).
    ramp_tick_s: f64,
    /// Acceleration estimate while following (counts/s², low-passed with
    /// [`LOAD_OBSERVER_TAU_S`]) and the velocity it last saw; `None` restarts it.
    accel_counts_s2: f64,
    accel_prev_velocity: Option<f64>,
    /// Position the drive holds in Releasing/Engaging/Hold (counts).
    hold_counts: i32,
    /// Time at rest during a stop (s).
    rest_s: f64,
    at_rest: bool,
    brake: BrakeStage,
    brake_timer_s: f64,
    /// Engaging because a stop reached rest: call `stop_done` when the brake is engaged.
    engage_then_stop_done: bool,
    /// Torque demand after the torque slope (N·m), for 0x6087 in CST.
    torque_demand_nm: f64,
    /// Position-limit allowance after a re-enable outside the limit (rad).
    limit_allowance_rad: Option<f64>,
    internal_limit: bool,
    following_error: bool,
    /// 0x6007 = 0 swallowed a communication loss: statusword warning until re-enabled.
    comm_warning: bool,
    last_fault_code: u16,
    last_now_us: u64,
    /// A fault reset latched at SYNC: send the error-reset EMCY at the next tick.
    pending_error_reset: bool,
    /// The emulator's timing for 0x2130 (re-applied after NMT reset node).
    timing: Option<(bool, u32)>,
}

fn entry(index: u16, sub: u8, dt: DataType, access: Access, v: Value, name: &str) -> Entry {
    Entry::new(index, sub, dt, access, v).name(name)
}

/// Builds the drive's object dictionary (also what the EDS describes).
pub fn drive_od(node: NodeId, p: &DriveParams) -> Result<ObjectDictionary, CanOpenError> {
    use Access::{Ro, Rw};
    use DataType as T;
    let mut od = ObjectDictionary::new();
    rig_canopen::objects::insert_communication_objects(
        &mut od,
        rig_profile::DEVICE_TYPE_SERVO_DRIVE,
        0x0000_0EAA,
        0x0000_0402,
        0x0001_0000,
        u32::from(node.get()),
        "EULRR emulated servo drive",
        rig_profile::HEARTBEAT_MS,
    )?;
    rig_canopen::objects::insert_emcy_cob_id(&mut od, node)?;
    let map = |e: Entry| e.pdo_mappable(true);
    od.insert(entry(0x603F, 0, T::U16, Ro, Value::U16(0), "Error code"))?;
    od.insert(map(entry(
        0x6040,
        0,
        T::U16,
        Rw,
        Value::U16(0),
        "Controlword",
    )))?;
    od.insert(map(entry(
        0x6041,
        0,
        T::U16,
        Ro,
        Value::U16(0),
        "Statusword",
    )))?;
    od.insert(
        entry(
            0x605A,
            0,
            T::I16,
            Rw,
            Value::I16(2),
            "Quick stop option code",
        )
        .range(Value::I16(0), Value::I16(8)),
    )?;
    od.insert(map(entry(
        0x6060,
        0,
        T::I8,
        Rw,
        Value::I8(10),
        "Modes of operation",
    )))?; // No OD range: the SDO hook refuses unsupported modes with 0x06090030.
    od.insert(map(entry(
        0x6061,
        0,
        T::I8,
        Ro,
        Value::I8(10),
        "Modes of operation display",
    )))?;
    od.insert(map(entry(
        0x6064,
        0,
        T::I32,
        Ro,
        Value::I32(0),
        "Position actual value",
    )))?;
    od.insert(map(entry(
        0x606C,
        0,
        T::I32,
        Ro,
        Value::I32(0),
        "Velocity actual value",
    )))?;
    od.insert(map(entry(
        0x6071,
        0,
        T::I16,
        Rw,
        Value::I16(0),
        "Target torque",
    )))?;
    od.insert(entry(
        0x6072,
        0,
        T::U16,
        Rw,
        Value::U16(19_200),
        "Max torque",
    ))?;
    od.insert(entry(
        0x6073,
        0,
        T::U16,
        Rw,
        Value::U16(6_000),
        "Max current",
    ))?;
    od.insert(entry(
        0x6075,
        0,
        T::U32,
        Ro,
        Value::U32(rig_profile::RATED_CURRENT_MA),
        "Motor rated current",
    ))?;
    od.insert(entry(
        0x6076,
        0,
        T::U32,
        Ro,
        Value::U32(rig_profile::RATED_TORQUE_MNM),
        "Motor rated torque",
    ))?;
    od.insert(map(entry(
        0x6077,
        0,
        T::I16,
        Ro,
        Value::I16(0),
        "Torque actual value",
    )))?;
    od.insert(map(entry(
        0x6078,
        0,
        T::I16,
        Ro,
        Value::I16(0),
        "Current actual value",
    )))?;
    od.insert(map(entry(
        0x607A,
        0,
        T::I32,
        Rw,
        Value::I32(0),
        "Target position",
    )))?;
    od.insert_record(
        0x608F,
        ObjectKind::Record,
        "Position encoder resolution",
        [
            entry(
                0x608F,
                1,
                T::U32,
                Ro,
                Value::U32(p.encoder_counts_per_rev),
                "Encoder increments",
            ),
            entry(0x608F, 2, T::U32, Ro, Value::U32(1), "Motor revolutions"),
        ],
    )?;
    insert_drive_application_objects(&mut od, p)?;
    od.insert(map(entry(
        0x60FF,
        0,
        T::I32,
        Rw,
        Value::I32(0),
        "Target velocity",
    )))?;
    // CiA 402 offsets, added to the cyclic modes' set-points (velocity units as 0x60FF,
    // per mille of rated torque as 0x6071).
    od.insert(map(entry(
        0x60B1,
        0,
        T::I32,
        Rw,
        Value::I32(0),
        "Velocity offset",
    )))?;
    od.insert(map(entry(
        0x60B2,
        0,
        T::I16,
        Rw,
        Value::I16(0),
        "Torque offset",
    )))?;
    od.insert(entry(
        0x6502,
        0,
        T::U32,
        Ro,
        Value::U32(SUPPORTED_MODES),
        "Supported drive modes",
    ))?;
    // Stored for the master (CiA 402: the cyclic modes' interpolation period, value x 10^index
    // s); the drive follows each SYNC whatever it says.
    od.insert_record(
        0x60C2,
        ObjectKind::Record,
        "Interpolation time period",
        [
            entry(
                0x60C2,
                0,
                T::U8,
                Ro,
                Value::U8(2),
                "Highest sub-index supported",
            ),
            entry(
                0x60C2,
                1,
                T::U8,
                Rw,
                Value::U8(1),
                "Interpolation time period value",
            ),
            entry(
                0x60C2,
                2,
                T::I8,
                Rw,
                Value::I8(-3),
                "Interpolation time index",
            ),
        ],
    )?;

    let rpdos = [
        PdoDefault::standard(
            PdoKind::Rpdo,
            1,
            node,
            1,
            &[(0x6040, 0, 16), (0x6071, 0, 16), (0x6060, 0, 8)],
        )?,
        PdoDefault::standard(
            PdoKind::Rpdo,
            2,
            node,
            1,
            &[(0x607A, 0, 32), (0x60FF, 0, 32)],
        )?,
    ];
    let mut tpdos = [
        PdoDefault::standard(
            PdoKind::Tpdo,
            1,
            node,
            1,
            &[(0x6041, 0, 16), (0x6064, 0, 32), (0x6078, 0, 16)],
        )?,
        PdoDefault::standard(
            PdoKind::Tpdo,
            2,
            node,
            1,
            &[(0x606C, 0, 32), (0x6077, 0, 16), (0x6061, 0, 8)],
        )?,
    ];
    // TPDO2 is mapped but off by default (its power-on value, so that NMT reset communication
    // keeps it off): with it the 1 ms cycle would not fit 1 Mbit/s.
    tpdos[1].comm.cob_id |= 0x8000_0000;
    insert_pdo_objects(&mut od, node, &rpdos, &tpdos)?;
    // The emulator's timing, read by target-rt at bring-up to refuse a mode or lockstep
    // period mismatch; "unknown" (0xFF / 0) until DriveNode::set_timing_info fills it in.
    od.insert_record(
        0x2130,
        ObjectKind::Record,
        "Emulator timing",
        [
            entry(
                0x2130,
                1,
                T::U8,
                Ro,
                Value::U8(0xFF),
                "Timing mode (0 realtime, 1 lockstep, 0xFF unknown)",
            ),
            entry(
                0x2130,
                2,
                T::U32,
                Ro,
                Value::U32(0),
                "Lockstep period us (0 unknown)",
            ),
        ],
    )?;
    Ok(od)
}

/// Default quick stop deceleration 0x6085 (encoder counts/s² at the motor): 1e6 counts/s² is
/// 628 rad/s² at the motor, 10.5 rad/s² at the joint (gear 60): 1 rad/s at the joint stops in
/// about 0.1 s, well inside what 0x6072 (1.92 N·m) can do against the rig's inertia.
pub const DEFAULT_QUICK_STOP_DECEL: u32 = 1_000_000;
/// Default profile deceleration 0x6084 (the slow down ramp), counts/s²: half the quick stop.
pub const DEFAULT_PROFILE_DECEL: u32 = 500_000;
/// Default following error window 0x6065 (counts): one motor revolution (6° at the joint).
pub const DEFAULT_FOLLOWING_ERROR_WINDOW: u32 = 10_000;
/// Manufacturer object: holding brake engage delay (UNSIGNED16, ms). On a disable the drive
/// commands the brake and keeps holding torque this long before it removes torque.
pub const OBJ_BRAKE_ENGAGE_DELAY: u16 = 0x2110;
/// Manufacturer object: holding brake release delay (UNSIGNED16, ms). On an enable the drive
/// releases the brake, holds the axis, and follows the command value only after this long.
pub const OBJ_BRAKE_RELEASE_DELAY: u16 = 0x2111;
/// Default brake engage delay (ms).
pub const DEFAULT_BRAKE_ENGAGE_MS: u16 = 20;
/// Default brake release delay (ms).
pub const DEFAULT_BRAKE_RELEASE_MS: u16 = 20;
/// Fraction of the fault limit `position_limit_rad` at which the software position limits
/// 0x607D sit by default.
pub const SOFTWARE_LIMIT_FRACTION: f64 = 0.95;

/// Joint angle (rad) -> motor encoder counts, saturating. RT-safe.
pub fn joint_rad_to_counts(p: &DriveParams, rad: f64) -> i32 {
    let c = rad * p.gear_ratio * f64::from(p.encoder_counts_per_rev) / (2.0 * std::f64::consts::PI);
    if c.is_finite() {
        c.round().clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
    } else {
        0
    }
}

/// The CiA 402 application objects beyond the basic set: option codes, ramps, limits,
/// following error, digital outputs (brake) and the brake delays. Not RT-safe (builds the OD).
///
/// | object | type | access | range | default |
/// |---|---|---|---|---|
/// | 0x6007 abort connection option code | I16 | rw | 0..3 | 1 (fault) |
/// | 0x605B shutdown option code | I16 | rw | 0..1 | 0 (disable at once) |
/// | 0x605C disable operation option code | I16 | rw | 0..1 | 1 (slow down ramp) |
/// | 0x605E fault reaction option code | I16 | rw | 0..4 | 2 (quick stop ramp) |
/// | 0x6084 profile deceleration | U32 counts/s² | rw | 1.. | [`DEFAULT_PROFILE_DECEL`] |
/// | 0x6085 quick stop deceleration | U32 counts/s² | rw | 1.. | [`DEFAULT_QUICK_STOP_DECEL`] |
/// | 0x6087 torque slope | U32 ‰ rated torque/s | rw | any | 0 (= no limit) |
/// | 0x607D:1/2 software position limit | I32 counts | rw | any | ±0.95 × fault limit |
/// | 0x6065 following error window | U32 counts | rw | any | [`DEFAULT_FOLLOWING_ERROR_WINDOW`] (0xFFFFFFFF = off) |
/// | 0x60F4 following error actual value | I32 counts | ro, mappable | | 0 |
/// | 0x60FE:1 digital outputs, physical | U32 | ro, mappable | | bit 0 = set brake |
/// | 0x60FE:2 digital outputs, bit mask | U32 | ro | | 1 (bit 0 is driven) |
/// | 0x2110 brake engage delay | U16 ms | rw | 0..10000 | [`DEFAULT_BRAKE_ENGAGE_MS`] |
/// | 0x2111 brake release delay | U16 ms | rw | 0..10000 | [`DEFAULT_BRAKE_RELEASE_MS`] |
fn insert_drive_application_objects(
    od: &mut ObjectDictionary,
    p: &DriveParams,
) -> Result<(), CanOpenError> {
    use Access::{Ro, Rw};
    use DataType as T;
    let opt = |index: u16, default: i16, max: i16, name: &str| {
        entry(index, 0, T::I16, Rw, Value::I16(default), name).range(Value::I16(0), Value::I16(max))
    };
    od.insert(opt(0x6007, 1, 3, "Abort connection option code"))?;
    od.insert(opt(0x605B, 0, 1, "Shutdown option code"))?;
    od.insert(opt(0x605C, 1, 1, "Disable operation option code"))?;
    od.insert(opt(0x605E, 2, 4, "Fault reaction option code"))?;
    od.insert(
        entry(
            0x6084,
            0,
            T::U32,
            Rw,
            Value::U32(DEFAULT_PROFILE_DECEL),
            "Profile deceleration",
        )
        .range(Value::U32(1), Value::U32(u32::MAX)),
    )?;
    od.insert(
        entry(
            0x6085,
            0,
            T::U32,
            Rw,
            Value::U32(DEFAULT_QUICK_STOP_DECEL),
            "Quick stop deceleration",
        )
        .range(Value::U32(1), Value::U32(u32::MAX)),
    )?;
    od.insert(entry(0x6087, 0, T::U32, Rw, Value::U32(0), "Torque slope"))?;
    let lim = joint_rad_to_counts(p, p.position_limit_rad.abs() * SOFTWARE_LIMIT_FRACTION);
    od.insert_record(
        0x607D,
        ObjectKind::Array,
        "Software position limit",
        [
            entry(
                0x607D,
                1,
                T::I32,
                Rw,
                Value::I32(-lim),
                "Min position limit",
            ),
            entry(0x607D, 2, T::I32, Rw, Value::I32(lim), "Max position limit"),
        ],
    )?;
    od.insert(entry(
        0x6065,
        0,
        T::U32,
        Rw,
        Value::U32(DEFAULT_FOLLOWING_ERROR_WINDOW),
        "Following error window",
    ))?;
    od.insert(
        entry(
            0x60F4,
            0,
            T::I32,
            Ro,
            Value::I32(0),
            "Following error actual value",
        )
        .pdo_mappable(true),
    )?;
    od.insert_record(
        0x60FE,
        ObjectKind::Array,
        "Digital outputs",
        [
            entry(0x60FE, 1, T::U32, Ro, Value::U32(1), "Physical outputs").pdo_mappable(true),
            entry(0x60FE, 2, T::U32, Ro, Value::U32(1), "Bit mask"),
        ],
    )?;
    od.insert(
        entry(
            OBJ_BRAKE_ENGAGE_DELAY,
            0,
            T::U16,
            Rw,
            Value::U16(DEFAULT_BRAKE_ENGAGE_MS),
            "Brake engage delay ms",
        )
        .range(Value::U16(0), Value::U16(10_000)),
    )?;
    od.insert(
        entry(
            OBJ_BRAKE_RELEASE_DELAY,
            0,
            T::U16,
            Rw,
            Value::U16(DEFAULT_BRAKE_RELEASE_MS),
            "Brake release delay ms",
        )
        .range(Value::U16(0), Value::U16(10_000)),
    )?;
    Ok(())
}

fn ms_to_s(ms: u16) -> f64 {
    f64::from(ms) / 1000.0
}

impl DriveNode {
    /// A drive for `axis` (index into the plant's axes). Not RT-safe (builds the OD).
    pub fn new(node: NodeId, axis: usize, params: DriveParams) -> Result<Self, CanOpenError> {
        let od = drive_od(node, &params)?;
        let mut n = Self {
            core: NodeCore::new(node, od)?,
            axis,
            params,
            drive: Drive402::new(),
            target_current_a: 0.0,
            last_meas: Measurements::default(),
            last_counts: None,
            velocity_counts_s: 0.0,
            vel_window_counts: 0,
            vel_window_s: 0.0,
            vel_integral_nm: 0.0,
            ramp_ref: None,
            ramp_start_counts: 0,
            ramp_travel_counts: 0.0,
            ramp_sign: 0.0,
            ramp_tick_s: VELOCITY_WINDOW_S,
            accel_counts_s2: 0.0,
            accel_prev_velocity: None,
            hold_counts: 0,
            rest_s: 0.0,
            at_rest: false,
            brake: BrakeStage::Engaged,
            brake_timer_s: 0.0,
            engage_then_stop_done: false,
            torque_demand_nm: 0.0,
            limit_allowance_rad: None,
            internal_limit: false,
            following_error: false,
            comm_warning: false,
            last_fault_code: 0,
            last_now_us: 0,
            pending_error_reset: false,
            timing: None,
        };
        n.reset_drive();
        n.refresh_status();
        Ok(n)
    }

    /// Index of the plant axis this drive moves.
    pub fn axis(&self) -> usize {
        self.axis
    }
    /// CiA 402 power state. RT-safe.
    pub fn power_state(&self) -> PowerState {
        self.drive.state()
    }
    /// The current the drive asks its current loop for (A). RT-safe.
    pub fn target_current_a(&self) -> f64 {
        self.target_current_a
    }
    /// The command to the holding brake (true = engaged). RT-safe.
    pub fn brake_engaged(&self) -> bool {
        matches!(self.brake, BrakeStage::Engaged | BrakeStage::Engaging)
    }
    /// Where the brake sequence is. RT-safe.
    pub fn brake_stage(&self) -> BrakeStage {
        self.brake
    }
    /// The drive's velocity estimate (encoder counts/s at the motor). RT-safe.
    pub fn velocity_counts_s(&self) -> f64 {
        self.velocity_counts_s
    }
    /// The drive's parameters.
    pub fn params(&self) -> &DriveParams {
        &self.params
    }
    /// Fills in 0x2130 (emulator timing): sub1 = 1 lockstep / 0 realtime, sub2 = the
    /// lockstep period in us. target-rt reads it at bring-up and refuses to enable on a
    /// mismatch. Kept across NMT reset node (which rebuilds the OD). RT-safe.
    pub fn set_timing_info(&mut self, lockstep: bool, period_us: u32) {
        self.timing = Some((lockstep, period_us));
        let _ = self
            .core
            .od
            .set_value(0x2130, 1, Value::U8(u8::from(lockstep)));
        let _ = self.core.od.set_value(0x2130, 2, Value::U32(period_us));
    }
    /// The power state machine (read only).
    pub fn cia402(&self) -> &Drive402 {
        &self.drive
    }

    /// A snapshot for the HTTP API / report. RT-safe (no allocation).
    pub fn status(&self) -> DriveStatus {
        DriveStatus {
            node: self.core.id().get(),
            nmt: self.core.nmt_state().name(),
            cia402: self.drive.state().name(),
            statusword: self.statusword(),
            error_register: self.core.error_register(),
            error_code: self.drive.fault_code(),
            last_emcy: self.core.last_emcy(),
            brake_engaged: self.brake_engaged(),
            mode: self.core.od.get_i8(0x6061, 0).unwrap_or(0),
        }
    }

    // ---- configuration from the OD ----

    fn od_i16(&self, index: u16, default: i16) -> i16 {
        self.core.od.get_i16(index, 0).unwrap_or(default)
    }

    /// Re-reads the option codes into the state machine. RT-safe.
    fn load_options(&mut self) {
        if let Ok(o) = QuickStopOption::try_from(self.od_i16(0x605A, 2)) {
            self.drive.set_quick_stop_option(o);
        }
        if let Ok(o) = DisableOption::try_from(self.od_i16(0x605B, 0)) {
            self.drive.set_shutdown_option(o);
        }
        if let Ok(o) = DisableOption::try_from(self.od_i16(0x605C, 1)) {
            self.drive.set_disable_operation_option(o);
        }
        if let Ok(o) = FaultReactionOption::try_from(self.od_i16(0x605E, 2)) {
            self.drive.set_fault_reaction_option(o);
        }
    }

    /// The 0x6007 reaction in force. RT-safe.
    pub fn abort_connection_option(&self) -> AbortConnectionOption {
        AbortConnectionOption::try_from(self.od_i16(0x6007, 1)).unwrap_or_default()
    }

    fn reset_drive(&mut self) {
        let config = DriveConfig {
            combined_switch_on_enable: true,
            remote: true,
            ..DriveConfig::default()
        };
        self.drive = Drive402::with_config(config).unwrap_or_default();
        self.drive.init_done();
        self.load_options();
        self.target_current_a = 0.0;
        self.vel_integral_nm = 0.0;
        self.ramp_ref = None;
        self.accel_prev_velocity = None;
        self.brake = BrakeStage::Engaged;
        self.brake_timer_s = 0.0;
        self.engage_then_stop_done = false;
        self.torque_demand_nm = 0.0;
        self.comm_warning = false;
    }

    // ---- unit conversions (rig_profile::units: 0x6075 = 1000 mA, 0x6076 = 100 mN·m) ----

    fn counts_per_rad(&self) -> f64 {
        f64::from(self.params.encoder_counts_per_rev.max(1)) / (2.0 * std::f64::consts::PI)
    }
    /// 0x6072 (per mille of rated torque) in N·m at the motor.
    fn max_torque_nm(&self) -> f64 {
        units::per_mille_to_si(
            f64::from(self.core.od.get_u16(0x6072, 0).unwrap_or(19_200)),
            rig_profile::RATED_TORQUE_MNM,
        )
    }
    /// 0x6073 (per mille of rated current) in A.
    fn max_current_a(&self) -> f64 {
        let per_mille = f64::from(self.core.od.get_u16(0x6073, 0).unwrap_or(6000));
        units::per_mille_to_si(per_mille, rig_profile::RATED_CURRENT_MA)
    }
    fn joint_angle_rad(&self, counts: i32) -> f64 {
        f64::from(counts) / self.counts_per_rad() / self.params.gear_ratio.max(1e-9)
    }
    /// Deceleration of a stop ramp in counts/s².
    fn ramp_decel(&self, r: StopRamp) -> f64 {
        match r {
            StopRamp::SlowDown => f64::from(
                self.core
                    .od
                    .get_u32(0x6084, 0)
                    .unwrap_or(DEFAULT_PROFILE_DECEL)
                    .max(1),
            ),
            StopRamp::QuickStop => f64::from(
                self.core
                    .od
                    .get_u32(0x6085, 0)
                    .unwrap_or(DEFAULT_QUICK_STOP_DECEL)
                    .max(1),
            ),
            StopRamp::CurrentLimit => {
                self.max_torque_nm() / self.params.inertia_kgm2.max(1e-9) * self.counts_per_rad()
            }
        }
    }
    /// Software position limits 0x607D, `None` when switched off (min >= max).
    fn software_limits(&self) -> Option<(i32, i32)> {
        let min = self.core.od.get_i32(0x607D, 1).ok()?;
        let max = self.core.od.get_i32(0x607D, 2).ok()?;
        (min < max).then_some((min, max))
    }

    // ---- status ----

    fn statusword(&self) -> u16 {
        let state = self.drive.state();
        let mut extra = 0u16;
        let faulted = matches!(state, PowerState::Fault | PowerState::FaultReactionActive);
        let error_register = self.core.error_register();
        if !faulted && (error_register != 0 || self.comm_warning) {
            extra |= Statusword::WARNING;
        }
        if state == PowerState::QuickStopActive && self.at_rest {
            extra |= Statusword::TARGET_REACHED;
        }
        if self.internal_limit {
            extra |= Statusword::INTERNAL_LIMIT_ACTIVE;
        }
        if self.follows_command() {
            extra |= 1 << 12;
        }
        if self.following_error && self.mode() == Some(ModeOfOperation::CyclicSyncPosition) {
            extra |= 1 << 13;
        }
        self.drive.statusword(extra)
    }

    /// True when the drive follows the command value (statusword bit 12 in CSP/CSV/CST).
    fn follows_command(&self) -> bool {
        self.drive.motion() == Motion::Follow && self.brake == BrakeStage::Released
    }

    fn mode(&self) -> Option<ModeOfOperation> {
        ModeOfOperation::try_from(self.core.od.get_i8(0x6061, 0).unwrap_or(10)).ok()
    }

    fn refresh_status(&mut self) {
        let sw = self.statusword();
        let _ = self.core.od.set_u16(0x6041, 0, sw);
        let _ = self.core.od.set_u16(0x603F, 0, self.drive.fault_code());
        let _ = self
            .core
            .od
            .set_u32(0x60FE, 1, u32::from(self.brake_engaged()));
    }

    fn send_emcy(&mut self, code: u16, register: u8, out: &mut Outbox) {
        self.core.emcy(code, register, out);
    }

    /// Raises a drive fault with its EMCY (error register bit 0, generic): Fault Reaction
    /// Active with the 0x605E reaction, then Fault. Ignored while already faulted. RT-safe.
    pub fn fault(&mut self, code: u16, out: &mut Outbox) {
        self.raise_fault(code, 0, true, out);
    }

    fn raise_fault(&mut self, code: u16, register: u8, emcy: bool, out: &mut Outbox) {
        if matches!(
            self.drive.state(),
            PowerState::Fault | PowerState::FaultReactionActive
        ) {
            return;
        }
        self.drive.on_fault(code);
        self.last_fault_code = code;
        if emcy {
            self.send_emcy(code, register, out);
        }
        self.refresh_status();
    }

    // ---- SDO ----

    /// SDO write veto: only supported modes may be selected (0x06090030); the option codes,
    /// ramps and brake delays have OD ranges (0x06090031 / 0x06090032). RT-safe.
    fn sdo_hook(index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
        match (index, sub) {
            (0x6060, 0) => {
                let mode = data.first().copied().map(|b| b as i8);
                match mode.map(ModeOfOperation::try_from) {
                    Some(Ok(
                        ModeOfOperation::CyclicSyncTorque
                        | ModeOfOperation::CyclicSyncVelocity
                        | ModeOfOperation::CyclicSyncPosition,
                    )) => Ok(()),
                    _ => Err(SdoAbort::VALUE_RANGE),
                }
            }
            _ => Ok(()),
        }
    }

    // ---- frames and time ----

    /// Handles a non-SYNC frame: NMT, SDO (a write to 0x6040 / 0x6060 acts as an RPDO
    /// does; option codes take effect at once), RPDOs. RT-safe.
    pub fn on_frame(&mut self, f: &CanFrame, now_us: u64, out: &mut Outbox) -> NodeEvent {
        self.last_now_us = now_us;
        let ev = self.core.on_frame(f, now_us, out, &mut Self::sdo_hook);
        self.on_event(ev, out);
        self.refresh_status();
        ev
    }

    fn on_event(&mut self, ev: NodeEvent, out: &mut Outbox) {
        match ev {
            NodeEvent::ResetApplication => self.reset_application(self.last_now_us, out),
            NodeEvent::NmtChanged(s) if s != NmtState::Operational => {
                self.on_nmt_left_operational(out)
            }
            NodeEvent::RpdoApplied(_) => self.apply_commands(),
            NodeEvent::SdoWrite { index, sub } => {
                // Application objects keep their changed flag for us: consume it.
                self.core.od.take_changed(index, sub);
                match index {
                    0x6040 | 0x6060 => self.apply_commands(),
                    0x605A..=0x605E => self.load_options(),
                    _ => {}
                }
            }
            NodeEvent::CommunicationLost { loss, .. } => {
                // NodeCore sent the EMCY (and applied 0x1029); the drive applies 0x6007.
                // A 0x1029 NMT change is part of the same loss: no second reaction.
                self.abort_connection(comm_loss_code(loss), out);
            }
            _ => {}
        }
        self.flush_error_reset(out);
    }

    /// NMT left Operational: no more cyclic commands. A drive that may hold torque reacts
    /// as 0x6007 says (0: keeps its state). RT-safe.
    ///
    /// A fault here is the drive's own (no supervision announced it): it sends EMCY 0x8100
    /// (error register bit 4) and records it in 0x1001 / 0x1003; in Stopped the EMCY waits
    /// until the node leaves Stopped (NodeCore).
    fn on_nmt_left_operational(&mut self, out: &mut Outbox) {
        if self.drive.motion() != Motion::Off {
            if self.abort_connection_option() == AbortConnectionOption::Fault {
                self.raise_fault(
                    EMCY_NMT_LEFT_OPERATIONAL,
                    emcy::register::COMMUNICATION,
                    true,
                    out,
                );
            } else {
                self.abort_connection(EMCY_NMT_LEFT_OPERATIONAL, out);
            }
        }
    }

    /// Time-driven services (heartbeat, SDO timeout, NodeCore's supervision). RT-safe.
    pub fn poll(&mut self, now_us: u64, out: &mut Outbox) {
        self.last_now_us = now_us;
        // Bounded: NodeCore's event queue is finite; 16 is more than it holds.
        for _ in 0..16 {
            let ev = self.core.poll(now_us, out);
            if ev == NodeEvent::None {
                break;
            }
            self.on_event(ev, out);
        }
        self.refresh_status();
    }

    /// The master supervision alone (heartbeat consumer, SYNC timeout, RPDO deadlines) at
    /// `now_us`, with the 0x6007 reaction to a loss it detects: what the emulator runs at the
    /// start of every servo tick, in plant time. RT-safe.
    pub fn supervise(&mut self, now_us: u64, out: &mut Outbox) {
        for _ in 0..16 {
            let ev = self.core.supervise_at(now_us, out);
            if ev == NodeEvent::None {
                break;
            }
            self.on_event(ev, out);
        }
        self.refresh_status();
    }

    /// The master is lost (a heartbeat, SYNC or RPDO deadline missed, or the emulator's
    /// wall-clock timeout in lockstep): sends the EMCY of the loss (error register bit 4,
    /// communication) and applies 0x6007: 0 nothing (statusword warning), 1 fault (Fault
    /// Reaction Active with 0x605E, error code = the loss's), 2 disable voltage (brake, then
    /// torque off), 3 quick stop (0x605A). Losses that NodeCore detects itself are applied
    /// from [`Self::poll`] without a second EMCY. RT-safe.
    pub fn on_communication_lost(&mut self, loss: CommLoss, out: &mut Outbox) {
        self.send_emcy(comm_loss_code(loss), emcy::register::COMMUNICATION, out);
        self.abort_connection(comm_loss_code(loss), out);
    }

    fn abort_connection(&mut self, code: u16, out: &mut Outbox) {
        match self.abort_connection_option() {
            AbortConnectionOption::NoAction => self.comm_warning = true,
            AbortConnectionOption::Fault => self.raise_fault(code, 0, false, out),
            AbortConnectionOption::DisableVoltage => {
                self.drive.command(Command::DisableVoltage);
            }
            AbortConnectionOption::QuickStop => {
                if self.drive.state() == PowerState::OperationEnabled {
                    self.drive.command(Command::QuickStop);
                } else if self.drive.state() != PowerState::QuickStopActive {
                    self.drive.command(Command::DisableVoltage);
                }
            }
        }
        self.refresh_status();
    }

    fn reset_application(&mut self, now_us: u64, out: &mut Outbox) {
        // The whole dictionary back to its power-on values, in place (no allocation).
        self.core.od.restore_defaults(0x0000..=0xFFFF);
        if let Some((lockstep, period_us)) = self.timing {
            self.set_timing_info(lockstep, period_us);
        }
        let _ = self.core.reload_pdos();
        self.reset_drive();
        self.core.boot(now_us, out);
    }

    /// Reads the command objects (0x6040, 0x6060) and steps the state machine. RT-safe.
    fn apply_commands(&mut self) {
        let cw = self.core.od.get_u16(0x6040, 0).unwrap_or(0);
        let before = self.drive.state();
        self.drive.on_controlword(cw);
        if let Ok(mode) = self.core.od.get_i8(0x6060, 0) {
            if Self::sdo_hook(0x6060, 0, &[mode as u8]).is_ok() {
                let _ = self.core.od.set_i8(0x6061, 0, mode);
            }
        }
        if self.drive.state() == PowerState::OperationEnabled && before != self.drive.state() {
            self.comm_warning = false;
        }
        self.after_state_change(before);
        self.refresh_status();
    }

    /// Left Fault by a fault reset: the "error reset" EMCY is due.
    fn after_state_change(&mut self, before: PowerState) {
        if before == PowerState::Fault
            && self.drive.state() != PowerState::Fault
            && self.last_fault_code != 0
        {
            self.last_fault_code = 0;
            self.pending_error_reset = true;
        }
    }

    fn flush_error_reset(&mut self, out: &mut Outbox) {
        if self.pending_error_reset {
            self.pending_error_reset = false;
            self.send_emcy(0x0000, 0x00, out);
        }
    }

    /// SYNC step 1: the actual values of the sample `m` taken at this SYNC (time `now_us`)
    /// go into the OD (0x6064 position, 0x606C velocity as the servo last estimated it,
    /// 0x6078 current, 0x6077 torque); then NodeCore's SYNC handling (supervision,
    /// synchronous TPDOs). RT-safe.
    pub fn on_sync_sample(&mut self, m: &Measurements, now_us: u64, out: &mut Outbox) {
        self.last_now_us = now_us;
        self.last_meas = *m;
        let counts = m.encoder_counts;
        let (ma, torque_units) = self.actual_units(m);
        self.publish_actuals(counts, ma, torque_units);
        self.refresh_status();
        self.core.on_sync(self.last_now_us, out);
    }

    fn actual_units(&self, m: &Measurements) -> (i16, i16) {
        let ma = units::si_to_per_mille(m.current_measured_a, rig_profile::RATED_CURRENT_MA);
        let torque_units = units::si_to_per_mille(
            m.current_measured_a * self.params.kt_nm_per_a,
            rig_profile::RATED_TORQUE_MNM,
        );
        (ma, torque_units)
    }

    /// 0x6064 position, 0x606C velocity (the servo's estimate), 0x6078 current, 0x6077
    /// torque into the OD: at every servo tick and at SYNC, so SDO reads and event TPDOs
    /// follow the physics with or without SYNC.
    fn publish_actuals(&mut self, counts: i32, ma: i16, torque_units: i16) {
        let _ = self.core.od.set_i32(0x6064, 0, counts);
        let _ = self
            .core
            .od
            .set_i32(0x606C, 0, self.velocity_counts_s.round() as i32);
        let _ = self.core.od.set_i16(0x6078, 0, ma);
        let _ = self.core.od.set_i16(0x6077, 0, torque_units);
    }

    /// SYNC step 2: the RPDOs latched before this SYNC become the commands. RT-safe.
    /// (Without an `Outbox`: the error-reset EMCY of a fault reset latched here goes out
    /// at the next [`Self::tick`].)
    pub fn on_sync_latch(&mut self) {
        if self.core.apply_latched_rpdos() {
            self.apply_commands();
        }
    }

    fn estimate_velocity(&mut self, counts: i32, dt_s: f64) {
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        match self.last_counts {
            None => {
                self.vel_window_counts = counts;
                self.vel_window_s = 0.0;
            }
            Some(_) => {
                self.vel_window_s += dt;
                if self.vel_window_s >= VELOCITY_WINDOW_S * 0.999 {
                    self.velocity_counts_s =
                        f64::from(counts.wrapping_sub(self.vel_window_counts)) / self.vel_window_s;
                    self.vel_window_counts = counts;
                    self.vel_window_s = 0.0;
                }
            }
        }
        self.last_counts = Some(counts);
    }

    /// The servo update, at every plant step: velocity estimate from the encoder, state
    /// machine timers (stop ramps, brake delays, fault reaction), position limits, and the
    /// resulting [`Self::target_current_a`] and [`Self::brake_engaged`]. `dt_s` is the time
    /// since the previous tick; 0 (or a bad value) advances no timer and only recomputes
    /// the current. RT-safe.
    pub fn tick(&mut self, m: &Measurements, dt_s: f64, out: &mut Outbox) {
        self.servo(m, dt_s, out);
    }

    fn servo(&mut self, m: &Measurements, dt_s: f64, out: &mut Outbox) {
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        self.estimate_velocity(m.encoder_counts, dt);
        self.last_meas = *m;
        self.flush_error_reset(out);
        let counts = m.encoder_counts;
        self.check_position_limit(counts, out);

        self.observe_acceleration(dt);
        let before = self.drive.state();
        let torque = self.power_stage(counts, dt);
        self.after_state_change(before);
        self.flush_error_reset(out);
        let kt = self.params.kt_nm_per_a.max(1e-9);
        let limit = self.max_current_a();
        self.target_current_a = if torque.is_finite() {
            (torque / kt).clamp(-limit, limit)
        } else {
            0.0
        };
        let (ma, torque_units) = self.actual_units(m);
        self.publish_actuals(counts, ma, torque_units);
        self.refresh_status();
    }

    fn check_position_limit(&mut self, counts: i32, out: &mut Outbox) {
        let theta = self.joint_angle_rad(counts).abs();
        let limit = self.params.position_limit_rad.abs();
        if theta <= limit {
            self.limit_allowance_rad = None;
        } else if self.brake == BrakeStage::Engaged {
            // Not holding yet (being enabled now): where it is becomes the allowance.
            self.limit_allowance_rad = Some(theta + POSITION_LIMIT_MARGIN_RAD);
        }
        if !self.drive.power_enabled() {
            return;
        }
        let allowed = self.limit_allowance_rad.unwrap_or(limit).max(limit);
        if theta > allowed {
            self.fault(EMCY_POSITION_LIMIT, out);
        }
    }

    /// The brake sequence and the torque (N·m, motor side) of this tick.
    fn power_stage(&mut self, counts: i32, dt: f64) -> f64 {
        let motion = self.drive.motion();
        let coast = motion == Motion::Off && self.drive.state() == PowerState::FaultReactionActive;
        if coast {
            // 0x605E = 0: torque off and brake at once, then the reaction is done.
            self.brake = BrakeStage::Engaged;
            self.drive.stop_done();
        }
        if !matches!(motion, Motion::Stop(_)) {
            self.ramp_ref = None;
            if motion != Motion::Hold {
                self.at_rest = false;
                self.rest_s = 0.0;
            }
        }
        // Stage transitions.
        match (self.brake, motion) {
            (BrakeStage::Engaged, Motion::Off) => {}
            // Only an enabled drive that is to follow its command opens the brake. A stop
            // asked of an axis still on its brake (disabled, or enabled this very tick) is
            // done at once; a hold keeps the brake.
            (BrakeStage::Engaged, Motion::Stop(_)) => {
                self.drive.stop_done();
            }
            (BrakeStage::Engaged, Motion::Hold) => {}
            (BrakeStage::Engaged, Motion::Follow) => {
                self.start_release(counts);
            }
            (BrakeStage::Releasing | BrakeStage::Released, Motion::Off) => {
                self.start_engage(counts, false)
            }
            (BrakeStage::Engaging, Motion::Follow | Motion::Hold) => {
                self.engage_then_stop_done = false;
                self.brake = BrakeStage::Releasing;
                self.brake_timer_s = 0.0;
            }
            (BrakeStage::Engaging, Motion::Off) => self.engage_then_stop_done = false,
            _ => {}
        }
        match self.brake {
            BrakeStage::Engaged => {
                self.vel_integral_nm = 0.0;
                self.torque_demand_nm = 0.0;
                self.internal_limit = false;
                self.following_error = false;
                0.0
            }
            BrakeStage::Releasing => {
                self.brake_timer_s += dt;
                let delay = ms_to_s(
                    self.core
                        .od
                        .get_u16(OBJ_BRAKE_RELEASE_DELAY, 0)
                        .unwrap_or(DEFAULT_BRAKE_RELEASE_MS),
                );
                if self.brake_timer_s >= delay {
                    self.brake = BrakeStage::Released;
                    // Follow from this tick on.
                    return self.released_torque(motion, counts, dt);
                }
                self.hold_torque(counts, dt)
            }
            BrakeStage::Engaging => {
                self.brake_timer_s += dt;
                let delay = ms_to_s(
                    self.core
                        .od
                        .get_u16(OBJ_BRAKE_ENGAGE_DELAY, 0)
                        .unwrap_or(DEFAULT_BRAKE_ENGAGE_MS),
                );
                if self.brake_timer_s >= delay {
                    if self.engage_then_stop_done {
                        self.engage_then_stop_done = false;
                        self.drive.stop_done();
                    }
                    self.brake = BrakeStage::Engaged;
                    self.vel_integral_nm = 0.0;
                    self.torque_demand_nm = 0.0;
                    return 0.0;
                }
                self.hold_torque(counts, dt)
            }
            BrakeStage::Released => self.released_torque(motion, counts, dt),
        }
    }

    fn start_release(&mut self, counts: i32) {
        self.hold_counts = counts;
        self.brake = BrakeStage::Releasing;
        self.brake_timer_s = 0.0;
        self.engage_then_stop_done = false;
    }

    fn start_engage(&mut self, counts: i32, then_stop_done: bool) {
        if self.brake != BrakeStage::Engaging {
            self.hold_counts = counts;
            self.brake_timer_s = 0.0;
        }
        self.brake = BrakeStage::Engaging;
        self.engage_then_stop_done = then_stop_done;
    }

    /// Torque with the brake released, by motion.
    fn released_torque(&mut self, motion: Motion, counts: i32, dt: f64) -> f64 {
        match motion {
            Motion::Follow => self.mode_torque(counts, dt),
            Motion::Stop(r) => self.stop_torque(r, counts, dt),
            Motion::Hold => self.hold_torque(counts, dt),
            Motion::Off => 0.0,
        }
    }

    /// The velocity controller (the CSV loop, also used internally): torque for a velocity
    /// reference and an acceleration feed-forward (counts/s, counts/s²), bounded by 0x6072.
    fn velocity_control(&mut self, v_ref: f64, a_ref: f64, dt: f64) -> f64 {
        self.velocity_loop(self.params.csv_kp, self.params.csv_ki, v_ref, a_ref, dt)
    }

    /// The velocity loop with gains `kp` (N·m per rad/s) and `ki` (N·m per rad), motor side.
    fn velocity_loop(&mut self, kp: f64, ki: f64, v_ref: f64, a_ref: f64, dt: f64) -> f64 {
        let max_torque = self.max_torque_nm();
        let c = self.counts_per_rad();
        let e = (v_ref - self.velocity_counts_s) / c;
        self.vel_integral_nm = (self.vel_integral_nm + ki * e * dt).clamp(-max_torque, max_torque);
        let ff = self.params.inertia_kgm2 * a_ref / c;
        (kp * e + self.vel_integral_nm + ff).clamp(-max_torque, max_torque)
    }

    /// The stop ramp's velocity loop: as [`Self::velocity_loop`], with the integral held
    /// while the torque is at its limit in the error's direction (a ramp at the current limit
    /// must not wind it up and reverse the axis at the end). RT-safe.
    fn stop_loop(&mut self, kp: f64, ki: f64, v_ref: f64, a_ref: f64, dt: f64) -> f64 {
        let max_torque = self.max_torque_nm();
        let c = self.counts_per_rad();
        let e = (v_ref - self.velocity_counts_s) / c;
        let ff = self.params.inertia_kgm2 * a_ref / c;
        let unclamped = kp * e + self.vel_integral_nm + ff;
        let saturated =
            (unclamped >= max_torque && e > 0.0) || (unclamped <= -max_torque && e < 0.0);
        if !saturated {
            self.vel_integral_nm =
                (self.vel_integral_nm + ki * e * dt).clamp(-max_torque, max_torque);
        }
        (kp * e + self.vel_integral_nm + ff).clamp(-max_torque, max_torque)
    }

    /// The acceleration estimate behind the stop's load observer, once per servo tick while
    /// the drive follows its command with the brake released. A stop freezes it (its first
    /// tick reads it); anything else restarts it from 0. RT-safe.
    fn observe_acceleration(&mut self, dt: f64) {
        let motion = self.drive.motion();
        if self.brake != BrakeStage::Released || matches!(motion, Motion::Off | Motion::Hold) {
            self.accel_prev_velocity = None;
            self.accel_counts_s2 = 0.0;
            return;
        }
        if matches!(motion, Motion::Stop(_)) {
            self.accel_prev_velocity = None;
            return;
        }
        if dt <= 0.0 {
            return;
        }
        let v = self.velocity_counts_s;
        if let Some(v_prev) = self.accel_prev_velocity.replace(v) {
            let k = dt / (LOAD_OBSERVER_TAU_S + dt);
            let next = self.accel_counts_s2 + k * ((v - v_prev) / dt - self.accel_counts_s2);
            if next.is_finite() {
                self.accel_counts_s2 = next;
            }
        }
    }

    /// The load torque (N·m, motor side) as the drive observes it when a stop starts: the
    /// torque it commanded last tick minus the inertia's share (J·α̂). What the stop loop's
    /// integral starts from: the whole demand would count an accelerating torque twice (the
    /// ramp feeds J·a_ref forward) and the arm would speed on after the request. RT-safe.
    fn observed_load_nm(&self) -> f64 {
        let applied = self.target_current_a * self.params.kt_nm_per_a;
        let inertial = self.params.inertia_kgm2 * self.accel_counts_s2 / self.counts_per_rad();
        let load = applied - inertial;
        let max_torque = self.max_torque_nm();
        if load.is_finite() {
            load.clamp(-max_torque, max_torque)
        } else {
            0.0
        }
    }

    /// Holds `hold_counts` (position loop over the velocity loop).
    fn hold_torque(&mut self, counts: i32, dt: f64) -> f64 {
        let v_ref = self.params.csp_kp * f64::from(self.hold_counts.wrapping_sub(counts));
        let t = self.velocity_control(v_ref, 0.0, dt);
        self.torque_demand_nm = t;
        t
    }

    /// Decelerates on ramp `r`; at rest, either holds (quick stop 5-8: `stop_done` at once)
    /// or starts the brake sequence that ends the stop. The ramp is a position profile from
    /// where the request found the axis: the stop loop (stiff, [`STOP_LOOP_BANDWIDTH_RAD_S`])
    /// tracks it with J·a_ref fed forward and holds its end point (zero-speed hold) until at
    /// rest; its integral starts from the observed load ([`Self::observed_load_nm`]).
    fn stop_torque(&mut self, r: StopRamp, counts: i32, dt: f64) -> f64 {
        let decel = self.ramp_decel(r);
        if self.ramp_ref.is_none() {
            self.ramp_start_counts = counts;
            self.ramp_travel_counts = 0.0;
            // f64::signum(0.0) is 1: a stop from rest has no direction to keep.
            self.ramp_sign = if self.velocity_counts_s == 0.0 {
                0.0
            } else {
                self.velocity_counts_s.signum()
            };
            self.vel_integral_nm = self.observed_load_nm();
        }
        // The profile's velocity now (one tick later by `dt`), and the acceleration to feed
        // forward over the coming tick: the ramp's, or the remainder to 0 in that tick.
        let v_prev = *self.ramp_ref.get_or_insert(self.velocity_counts_s);
        let v_now = v_prev.signum() * (v_prev.abs() - decel * dt).max(0.0);
        let tick = self.ramp_tick_s;
        let a_ref = if v_now.abs() > decel * tick {
            -decel * v_now.signum()
        } else {
            -v_now / tick
        };
        self.ramp_ref = Some(v_now);
        self.ramp_travel_counts += 0.5 * (v_prev + v_now) * dt;
        if dt > 0.0 {
            self.ramp_tick_s = dt;
        }
        if v_now == 0.0 && self.velocity_counts_s.abs() < REST_VELOCITY_COUNTS_S {
            self.rest_s += dt;
        } else {
            self.rest_s = 0.0;
        }
        // The velocity estimate is the mean over the last tick: compare it with the profile's.
        let v_ref = if dt > 0.0 {
            0.5 * (v_prev + v_now)
        } else {
            v_now
        };
        let j = self.params.inertia_kgm2;
        let w = STOP_LOOP_BANDWIDTH_RAD_S;
        // Position error against the profile (counts), wrap-safe from the ramp's start.
        let pos_err =
            self.ramp_travel_counts - f64::from(counts.wrapping_sub(self.ramp_start_counts));
        let mut v_cmd = v_ref + w / 5.0 * pos_err;
        // A stop never asks to move back: an axis ahead of the profile (a load the ramp's
        // torque cannot hold, a current-limit ramp) is stopped where it is, not pulled back.
        if v_cmd * self.ramp_sign < 0.0 {
            v_cmd = 0.0;
        }
        let torque = self.stop_loop(j * w, j * w * w / 4.0, v_cmd, a_ref, dt);
        self.torque_demand_nm = torque;
        if self.rest_s >= REST_TIME_S {
            self.at_rest = true;
            self.hold_counts = counts;
            if self.drive.state() == PowerState::QuickStopActive
                && self.drive.config().quick_stop_option.stays_in_quick_stop()
            {
                self.drive.stop_done();
                self.ramp_ref = None;
            } else {
                self.start_engage(counts, true);
            }
        }
        torque
    }

    /// The torque the mode of operation asks for (Operation Enabled, brake released).
    fn mode_torque(&mut self, counts: i32, dt: f64) -> f64 {
        let max_torque = self.max_torque_nm();
        let limits = self.software_limits();
        let beyond_max = limits.is_some_and(|(_, max)| counts >= max);
        let beyond_min = limits.is_some_and(|(min, _)| counts <= min);
        // Zero a demand that pushes further out beyond a software limit.
        let pushes_out = |x: f64| (beyond_max && x > 0.0) || (beyond_min && x < 0.0);
        self.internal_limit = false;
        self.following_error = false;
        let _ = self.core.od.set_i32(0x60F4, 0, 0);
        match self.mode() {
            Some(ModeOfOperation::CyclicSyncTorque) => {
                // 0x60B2 torque offset adds to the target torque (CiA 402 CST).
                let raw = f64::from(self.core.od.get_i16(0x6071, 0).unwrap_or(0))
                    + f64::from(self.core.od.get_i16(0x60B2, 0).unwrap_or(0));
                let mut target = units::per_mille_to_si(raw, rig_profile::RATED_TORQUE_MNM)
                    .clamp(-max_torque, max_torque);
                if pushes_out(target) {
                    target = 0.0;
                    self.internal_limit = true;
                }
                // 0x6087 torque slope, per mille of rated torque per second; 0 = no limit.
                let slope = f64::from(self.core.od.get_u32(0x6087, 0).unwrap_or(0));
                self.torque_demand_nm = if slope > 0.0 {
                    let max_step =
                        units::per_mille_to_si(slope, rig_profile::RATED_TORQUE_MNM) * dt;
                    self.torque_demand_nm
                        + (target - self.torque_demand_nm).clamp(-max_step, max_step)
                } else {
                    target
                };
                // Keep the velocity integral aligned for a bumpless switch to a stop.
                self.vel_integral_nm = self.torque_demand_nm;
                self.torque_demand_nm
            }
            Some(ModeOfOperation::CyclicSyncVelocity) => {
                // CiA 402 CSV: velocity demand = target + 0x60B1 offset; 0x60B2 adds to
                // the velocity loop's torque.
                let mut v = f64::from(self.core.od.get_i32(0x60FF, 0).unwrap_or(0))
                    + self.velocity_offset();
                if pushes_out(v) {
                    v = 0.0;
                    self.internal_limit = true;
                }
                let t = self.velocity_control(v, 0.0, dt);
                let t = self.offset_torque(t, max_torque);
                self.torque_demand_nm = t;
                t
            }
            Some(ModeOfOperation::CyclicSyncPosition) => {
                let raw = self.core.od.get_i32(0x607A, 0).unwrap_or(0);
                let target = match limits {
                    Some((min, max)) if raw > max || raw < min => {
                        self.internal_limit = true;
                        raw.clamp(min, max)
                    }
                    _ => raw,
                };
                let err = target.wrapping_sub(counts);
                let _ = self.core.od.set_i32(0x60F4, 0, err);
                let window = self.core.od.get_u32(0x6065, 0).unwrap_or(u32::MAX);
                self.following_error = window != u32::MAX && err.unsigned_abs() > window;
                // CiA 402 CSP: 0x60B1 is the velocity feed-forward into the velocity loop,
                // 0x60B2 the torque feed-forward.
                let v = self.params.csp_kp * f64::from(err) + self.velocity_offset();
                let t = self.velocity_control(v, 0.0, dt);
                let t = self.offset_torque(t, max_torque);
                self.torque_demand_nm = t;
                t
            }
            _ => 0.0,
        }
    }

    /// 0x60B1 velocity offset (velocity units, as 0x60FF). RT-safe.
    fn velocity_offset(&self) -> f64 {
        f64::from(self.core.od.get_i32(0x60B1, 0).unwrap_or(0))
    }

    /// `torque` plus the 0x60B2 torque offset (per mille of rated torque), within 0x6072.
    /// RT-safe.
    fn offset_torque(&self, torque: f64, max_torque: f64) -> f64 {
        let raw = f64::from(self.core.od.get_i16(0x60B2, 0).unwrap_or(0));
        (torque + units::per_mille_to_si(raw, rig_profile::RATED_TORQUE_MNM))
            .clamp(-max_torque, max_torque)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NODE: u8 = 1;

    fn node() -> DriveNode {
        let mut d = DriveNode::new(NodeId::new(NODE).unwrap(), 0, DriveParams::default()).unwrap();
        d.core.boot(0, &mut Outbox::default());
        d
    }

    fn frame(id: u16, data: &[u8]) -> CanFrame {
        CanFrame::new(id, data).unwrap()
    }

    /// Expedited SDO download; returns the abort code (0 = accepted).
    fn sdo_write(d: &mut DriveNode, index: u16, sub: u8, value: &[u8]) -> u32 {
        let node = NodeId::new(NODE).unwrap();
        let req = rig_canopen::sdo::expedited_download_request(node, index, sub, value).unwrap();
        let mut out = Outbox::default();
        d.on_frame(&req, 0, &mut out);
        let reply = out
            .iter()
            .find(|f| f.id() == 0x580 + u32::from(NODE))
            .copied()
            .expect("SDO reply");
        let r = reply.data();
        if r[0] == 0x80 {
            u32::from_le_bytes([r[4], r[5], r[6], r[7]])
        } else {
            assert_eq!(r[0], 0x60);
            0
        }
    }

    fn cw(d: &mut DriveNode, v: u16) {
        assert_eq!(sdo_write(d, 0x6040, 0, &v.to_le_bytes()), 0);
    }

    fn sw(d: &DriveNode) -> u16 {
        d.core.od.get_u16(0x6041, 0).unwrap()
    }

    fn meas(counts: i32) -> Measurements {
        Measurements {
            encoder_counts: counts,
            ..Measurements::default()
        }
    }

    /// A frictionless motor with the drive's own inertia, driven by the drive's current.
    struct Motor {
        pos_counts: f64,
        vel_counts_s: f64,
    }

    impl Motor {
        fn step(&mut self, d: &mut DriveNode, dt: f64, out: &mut Outbox) {
            let p = *d.params();
            let c = f64::from(p.encoder_counts_per_rev) / (2.0 * std::f64::consts::PI);
            let torque = d.target_current_a() * p.kt_nm_per_a;
            self.vel_counts_s += torque / p.inertia_kgm2 * c * dt;
            self.pos_counts += self.vel_counts_s * dt;
            d.tick(&meas(self.pos_counts.round() as i32), dt, out);
        }
    }

    /// Enables by SDO (6, 7, F) in `mode` and ticks through the brake release delay with
    /// the motor at `v0`.
    fn enabled(mode: i8, v0: f64) -> (DriveNode, Motor, Outbox) {
        let mut d = node();
        let mut out = Outbox::default();
        assert_eq!(sdo_write(&mut d, 0x6060, 0, &[mode as u8]), 0);
        for c in [0x06, 0x07, 0x0F] {
            cw(&mut d, c);
        }
        assert_eq!(d.power_state(), PowerState::OperationEnabled);
        let mut m = Motor {
            pos_counts: 0.0,
            vel_counts_s: v0,
        };
        d.tick(&meas(0), 0.0, &mut out);
        for _ in 0..(DEFAULT_BRAKE_RELEASE_MS + 1) {
            // Keep the speed while the brake releases (as if the master held it).
            m.vel_counts_s = v0;
            m.step(&mut d, 1e-3, &mut out);
        }
        assert_eq!(d.brake_stage(), BrakeStage::Released);
        (d, m, out)
    }

    #[test]
    fn new_objects_have_their_defaults() {
        let d = node();
        let od = &d.core.od;
        assert_eq!(od.get_i16(0x6007, 0), Ok(1));
        assert_eq!(od.get_i16(0x605B, 0), Ok(0));
        assert_eq!(od.get_i16(0x605C, 0), Ok(1));
        assert_eq!(od.get_i16(0x605E, 0), Ok(2));
        assert_eq!(od.get_u32(0x6084, 0), Ok(DEFAULT_PROFILE_DECEL));
        assert_eq!(od.get_u32(0x6085, 0), Ok(DEFAULT_QUICK_STOP_DECEL));
        assert_eq!(od.get_u32(0x6087, 0), Ok(0));
        let max = od.get_i32(0x607D, 2).unwrap();
        assert_eq!(od.get_i32(0x607D, 1), Ok(-max));
        // Inside the fault limit of 1.1 rad (105 042 counts at gear 60).
        assert!(max > 90_000 && max < joint_rad_to_counts(d.params(), 1.1));
        assert_eq!(od.get_u32(0x60FE, 1), Ok(1), "brake engaged at power-on");
        assert!(d.brake_engaged());
        assert_eq!(
            od.get_u16(OBJ_BRAKE_ENGAGE_DELAY, 0),
            Ok(DEFAULT_BRAKE_ENGAGE_MS)
        );
        assert_eq!(
            od.get_u16(OBJ_BRAKE_RELEASE_DELAY, 0),
            Ok(DEFAULT_BRAKE_RELEASE_MS)
        );
    }

    #[test]
    fn option_code_writes_out_of_range_are_aborted() {
        let mut d = node();
        let too_high = SdoAbort::VALUE_TOO_HIGH.code();
        let too_low = SdoAbort::VALUE_TOO_LOW.code();
        for (index, bad_high, bad_low) in [
            (0x6007u16, 4i16, -1i16),
            (0x605A, 9, -1),
            (0x605B, 2, -1),
            (0x605C, 2, -1),
            (0x605E, 5, -1),
        ] {
            assert_eq!(
                sdo_write(&mut d, index, 0, &bad_high.to_le_bytes()),
                too_high
            );
            assert_eq!(sdo_write(&mut d, index, 0, &bad_low.to_le_bytes()), too_low);
        }
        assert_eq!(sdo_write(&mut d, 0x6085, 0, &0u32.to_le_bytes()), too_low);
        assert_eq!(
            sdo_write(&mut d, OBJ_BRAKE_ENGAGE_DELAY, 0, &10_001u16.to_le_bytes()),
            too_high
        );
        assert_eq!(
            sdo_write(&mut d, 0x60FE, 1, &0u32.to_le_bytes()),
            SdoAbort::READ_ONLY.code()
        );
        // Valid values are taken.
        assert_eq!(sdo_write(&mut d, 0x605E, 0, &0i16.to_le_bytes()), 0);
        assert_eq!(
            d.cia402().config().fault_reaction_option,
            FaultReactionOption::Coast
        );
    }

    #[test]
    fn sdo_only_enable_walk_and_mode() {
        let mut d = node();
        assert_eq!(sw(&d) & 0x4F, 0x40);
        cw(&mut d, 0x06);
        assert_eq!(sw(&d) & 0x6F, 0x21);
        cw(&mut d, 0x07);
        assert_eq!(sw(&d) & 0x6F, 0x23);
        cw(&mut d, 0x0F);
        assert_eq!(sw(&d) & 0x6F, 0x27);
        assert_eq!(d.power_state(), PowerState::OperationEnabled);
        assert_eq!(sdo_write(&mut d, 0x6060, 0, &[9]), 0);
        assert_eq!(d.core.od.get_i8(0x6061, 0), Ok(9));
        assert_eq!(
            sdo_write(&mut d, 0x6060, 0, &[1]),
            SdoAbort::VALUE_RANGE.code()
        );
        assert_eq!(d.core.od.get_i8(0x6061, 0), Ok(9));
        assert_eq!(d.status().mode, 9);
        assert_eq!(d.status().cia402, "operation_enabled");
    }

    /// Quick stop from `v0` with option `code`: the velocity decays at `decel` (checked over
    /// the first 20 ms), QSA is seen, then SOD (1-4) or held in QSA at rest (5-8).
    fn quick_stop_case(code: i16, decel: f64) {
        let v0 = 80_000.0;
        let (mut d, mut m, mut out) = enabled(10, v0);
        assert_eq!(sdo_write(&mut d, 0x605A, 0, &code.to_le_bytes()), 0);
        cw(&mut d, 0x02);
        assert_eq!(d.power_state(), PowerState::QuickStopActive, "code {code}");
        // As after a latch: recompute the current with the new command at once.
        d.tick(&meas(m.pos_counts.round() as i32), 0.0, &mut out);
        assert_eq!(sw(&d) & 0x6F, 0x07);
        let t = (0.02f64).min(0.8 * v0 / decel);
        let n = (t / 1e-3).round() as usize;
        for _ in 0..n {
            m.step(&mut d, 1e-3, &mut out);
        }
        let expect = v0 - decel * n as f64 * 1e-3;
        assert!(
            (m.vel_counts_s - expect).abs() < 0.05 * v0,
            "code {code}: v {} expected {expect}",
            m.vel_counts_s
        );
        assert_eq!(sw(&d) & (1 << 12), 0, "no longer follows the command");
        for _ in 0..1000 {
            m.step(&mut d, 1e-3, &mut out);
        }
        assert!(m.vel_counts_s.abs() < REST_VELOCITY_COUNTS_S, "code {code}");
        if code >= 5 {
            assert_eq!(d.power_state(), PowerState::QuickStopActive, "code {code}");
            assert!(!d.brake_engaged(), "holds with torque");
            assert_ne!(
                sw(&d) & Statusword::TARGET_REACHED,
                0,
                "target reached at rest"
            );
            // Transition 16 back to Operation Enabled.
            cw(&mut d, 0x0F);
            assert_eq!(d.power_state(), PowerState::OperationEnabled);
        } else {
            assert_eq!(d.power_state(), PowerState::SwitchOnDisabled, "code {code}");
            assert!(d.brake_engaged());
            assert_eq!(d.target_current_a(), 0.0);
        }
    }

    #[test]
    fn quick_stop_ramps_for_each_option_family() {
        let p = DriveParams::default();
        let cl = 1.92 / p.inertia_kgm2 * 10_000.0 / (2.0 * std::f64::consts::PI);
        for (code, decel) in [
            (1, f64::from(DEFAULT_PROFILE_DECEL)),
            (2, f64::from(DEFAULT_QUICK_STOP_DECEL)),
            (3, cl),
            (4, cl),
            (5, f64::from(DEFAULT_PROFILE_DECEL)),
            (6, f64::from(DEFAULT_QUICK_STOP_DECEL)),
            (7, cl),
            (8, cl),
        ] {
            quick_stop_case(code, decel);
        }
    }

    #[test]
    fn quick_stop_option_0_disables_at_once() {
        let (mut d, mut m, mut out) = enabled(10, 0.0);
        assert_eq!(sdo_write(&mut d, 0x605A, 0, &0i16.to_le_bytes()), 0);
        cw(&mut d, 0x02);
        assert_eq!(d.power_state(), PowerState::SwitchOnDisabled);
        m.step(&mut d, 1e-3, &mut out);
        assert!(d.brake_engaged());
    }

    #[test]
    fn fault_reaction_ramps_then_fault() {
        let v0 = 60_000.0;
        let (mut d, mut m, mut out) = enabled(10, v0);
        assert_eq!(sdo_write(&mut d, 0x605E, 0, &1i16.to_le_bytes()), 0);
        out.clear();
        d.fault(0x2310, &mut out);
        assert!(out.iter().any(|f| f.id() == 0x081), "EMCY");
        assert_eq!(d.power_state(), PowerState::FaultReactionActive);
        assert_eq!(sw(&d) & 0x4F, 0x0F);
        for _ in 0..20 {
            m.step(&mut d, 1e-3, &mut out);
        }
        let expect = v0 - f64::from(DEFAULT_PROFILE_DECEL) * 0.02;
        assert!(
            (m.vel_counts_s - expect).abs() < 0.05 * v0,
            "{}",
            m.vel_counts_s
        );
        assert!(!d.brake_engaged(), "the ramp holds the axis");
        for _ in 0..500 {
            m.step(&mut d, 1e-3, &mut out);
        }
        assert_eq!(d.power_state(), PowerState::Fault);
        assert!(d.brake_engaged());
        assert_eq!(d.target_current_a(), 0.0);
        assert_eq!(d.status().error_code, 0x2310);
        assert_eq!(d.core.od.get_u16(0x603F, 0), Ok(0x2310));

        // Coast: torque off and brake at the next tick.
        let (mut d, mut m, mut out) = enabled(10, v0);
        assert_eq!(sdo_write(&mut d, 0x605E, 0, &0i16.to_le_bytes()), 0);
        d.fault(0x2310, &mut out);
        m.step(&mut d, 1e-3, &mut out);
        assert_eq!(d.power_state(), PowerState::Fault);
        assert!(d.brake_engaged());
        assert_eq!(d.target_current_a(), 0.0);
    }

    #[test]
    fn brake_release_and_engage_delays_and_bit_12() {
        let mut d = node();
        let mut out = Outbox::default();
        assert_eq!(sdo_write(&mut d, 0x6071, 0, &1000i16.to_le_bytes()), 0);
        for c in [0x06, 0x07, 0x0F] {
            cw(&mut d, c);
        }
        d.tick(&meas(0), 0.0, &mut out);
        assert!(!d.brake_engaged(), "released at enable");
        assert_eq!(d.brake_stage(), BrakeStage::Releasing);
        for _ in 0..(DEFAULT_BRAKE_RELEASE_MS - 1) {
            d.tick(&meas(0), 1e-3, &mut out);
            assert_eq!(sw(&d) & (1 << 12), 0, "does not follow yet");
            assert!(d.target_current_a().abs() < 1e-6, "holds, no CST command");
        }
        d.tick(&meas(0), 1e-3, &mut out);
        d.tick(&meas(0), 1e-3, &mut out);
        assert_eq!(d.brake_stage(), BrakeStage::Released);
        assert_ne!(sw(&d) & (1 << 12), 0, "follows");
        assert!((d.target_current_a() - 0.1 / 0.32).abs() < 1e-9);
        assert_eq!(d.core.od.get_u32(0x60FE, 1), Ok(0));
        // Disable voltage: brake at once, holding torque for the engage delay, then off.
        cw(&mut d, 0x00);
        assert_eq!(d.power_state(), PowerState::SwitchOnDisabled);
        d.tick(&meas(0), 1e-3, &mut out);
        assert!(d.brake_engaged());
        assert_eq!(d.core.od.get_u32(0x60FE, 1), Ok(1));
        assert_eq!(d.brake_stage(), BrakeStage::Engaging);
        for _ in 0..DEFAULT_BRAKE_ENGAGE_MS {
            d.tick(&meas(-50), 1e-3, &mut out);
        }
        assert_eq!(d.brake_stage(), BrakeStage::Engaged);
        assert_eq!(d.target_current_a(), 0.0);
        assert_eq!(sw(&d) & (1 << 12), 0);
    }

    #[test]
    fn engaging_holds_against_a_disturbance() {
        let mut d = node();
        let mut out = Outbox::default();
        for c in [0x06, 0x07, 0x0F] {
            cw(&mut d, c);
        }
        for _ in 0..30 {
            d.tick(&meas(0), 1e-3, &mut out);
        }
        cw(&mut d, 0x06);
        d.tick(&meas(0), 1e-3, &mut out);
        // The axis sags: the drive pushes back while the brake engages.
        d.tick(&meas(-200), 1e-3, &mut out);
        assert_eq!(d.brake_stage(), BrakeStage::Engaging);
        assert!(d.target_current_a() > 0.0);
    }

    #[test]
    fn disable_operation_with_slow_down_ramp() {
        let v0 = 50_000.0;
        let (mut d, mut m, mut out) = enabled(10, v0);
        cw(&mut d, 0x07); // 0x605C = 1 by default
        assert_eq!(d.power_state(), PowerState::OperationEnabled);
        for _ in 0..10 {
            m.step(&mut d, 1e-3, &mut out);
        }
        assert!(m.vel_counts_s < v0 - 0.8 * f64::from(DEFAULT_PROFILE_DECEL) * 0.01);
        for _ in 0..500 {
            m.step(&mut d, 1e-3, &mut out);
        }
        assert_eq!(d.power_state(), PowerState::SwitchedOn);
        assert!(d.brake_engaged());
    }

    #[test]
    fn position_limit_fault_is_recoverable() {
        let mut d = node();
        let mut out = Outbox::default();
        let p = *d.params();
        for c in [0x06, 0x07, 0x0F] {
            cw(&mut d, c);
        }
        let outside = joint_rad_to_counts(&p, 1.12);
        d.tick(&meas(0), 1e-3, &mut out);
        out.clear();
        d.tick(&meas(outside), 1e-3, &mut out);
        assert_eq!(d.power_state(), PowerState::FaultReactionActive);
        assert!(out
            .iter()
            .any(|f| f.id() == 0x081 && f.data()[0..2] == EMCY_POSITION_LIMIT.to_le_bytes()));
        for _ in 0..200 {
            d.tick(&meas(outside), 1e-3, &mut out);
        }
        assert_eq!(d.power_state(), PowerState::Fault);
        // Fault reset, re-enable outside the limit: no new fault.
        assert_ne!(d.core.error_register(), 0);
        cw(&mut d, 0x00);
        cw(&mut d, 0x80);
        assert_eq!(d.core.error_register(), 0, "error reset EMCY sent");
        assert_eq!(d.status().error_code, 0);
        assert_eq!(d.power_state(), PowerState::SwitchOnDisabled);
        for c in [0x06, 0x07, 0x0F] {
            cw(&mut d, c);
        }
        for _ in 0..50 {
            d.tick(&meas(outside), 1e-3, &mut out);
        }
        assert_eq!(d.power_state(), PowerState::OperationEnabled);
        // CST torque outward is zeroed (beyond the software limit too), inward passes.
        assert_eq!(sdo_write(&mut d, 0x6071, 0, &1000i16.to_le_bytes()), 0);
        d.tick(&meas(outside), 1e-3, &mut out);
        assert_eq!(d.target_current_a(), 0.0);
        assert_ne!(sw(&d) & Statusword::INTERNAL_LIMIT_ACTIVE, 0);
        assert_eq!(sdo_write(&mut d, 0x6071, 0, &(-1000i16).to_le_bytes()), 0);
        d.tick(&meas(outside), 1e-3, &mut out);
        assert!(d.target_current_a() < 0.0);
        // Driven back inside: re-armed, faults again beyond the limit.
        d.tick(&meas(0), 1e-3, &mut out);
        assert_eq!(d.power_state(), PowerState::OperationEnabled);
        d.tick(&meas(outside), 1e-3, &mut out);
        assert_eq!(d.power_state(), PowerState::FaultReactionActive);
    }

    #[test]
    fn position_limit_faults_when_moving_further_out_after_reenable() {
        let mut d = node();
        let mut out = Outbox::default();
        let p = *d.params();
        let outside = joint_rad_to_counts(&p, 1.12);
        // Enabled while outside (e.g. after a reset): allowed up to 1.12 + margin.
        for c in [0x06, 0x07, 0x0F] {
            cw(&mut d, c);
        }
        d.tick(&meas(outside), 1e-3, &mut out);
        d.tick(&meas(joint_rad_to_counts(&p, 1.13)), 1e-3, &mut out);
        assert_eq!(d.power_state(), PowerState::OperationEnabled);
        d.tick(&meas(joint_rad_to_counts(&p, 1.15)), 1e-3, &mut out);
        assert_eq!(d.power_state(), PowerState::FaultReactionActive);
    }

    #[test]
    fn offsets_are_mappable_with_the_set_point_types() {
        let d = node();
        for (index, len) in [(0x60B1u16, 4usize), (0x60B2, 2)] {
            let e = d.core.od.entry(index, 0).unwrap();
            assert!(e.pdo_mappable, "0x{index:04X}");
            let want = if len == 4 {
                DataType::I32
            } else {
                DataType::I16
            };
            assert_eq!(e.data_type, want, "0x{index:04X}");
        }
        assert_eq!(d.core.od.get_i32(0x60B1, 0), Ok(0));
        assert_eq!(d.core.od.get_i16(0x60B2, 0), Ok(0));
    }

    /// CSV: 0x60B1 adds to 0x60FF; the motor settles at the sum.
    #[test]
    fn csv_adds_the_velocity_offset() {
        let (mut d, mut m, mut out) = enabled(9, 0.0);
        assert_eq!(sdo_write(&mut d, 0x60FF, 0, &3_000i32.to_le_bytes()), 0);
        assert_eq!(sdo_write(&mut d, 0x60B1, 0, &2_000i32.to_le_bytes()), 0);
        for _ in 0..2000 {
            m.step(&mut d, 1e-3, &mut out);
        }
        assert!(
            (m.vel_counts_s - 5_000.0).abs() < 100.0,
            "{}",
            m.vel_counts_s
        );
    }

    /// CSP at rest on its target: the torque demand is the 0x60B2 offset, and 0x60B1 feeds
    /// the velocity loop forward (at rest on target with an offset the motor moves).
    #[test]
    fn csp_adds_the_torque_and_velocity_offsets() {
        let (mut d, _m, mut out) = enabled(8, 0.0);
        // 100 per mille of the rated torque.
        assert_eq!(sdo_write(&mut d, 0x60B2, 0, &100i16.to_le_bytes()), 0);
        d.tick(&meas(0), 1e-3, &mut out);
        let rated = f64::from(rig_profile::RATED_TORQUE_MNM) * 1e-3;
        let torque = d.target_current_a() * d.params().kt_nm_per_a;
        assert!((torque - 0.1 * rated).abs() < 1e-3 * rated, "{torque}");
        // A negative offset gives a negative torque: signed.
        assert_eq!(sdo_write(&mut d, 0x60B2, 0, &(-100i16).to_le_bytes()), 0);
        d.tick(&meas(0), 1e-3, &mut out);
        let torque = d.target_current_a() * d.params().kt_nm_per_a;
        assert!((torque + 0.1 * rated).abs() < 1e-3 * rated, "{torque}");
        assert_eq!(sdo_write(&mut d, 0x60B2, 0, &0i16.to_le_bytes()), 0);
        // Velocity offset alone on target: the velocity loop pushes forward.
        let before = d.target_current_a();
        assert_eq!(sdo_write(&mut d, 0x60B1, 0, &5_000i32.to_le_bytes()), 0);
        d.tick(&meas(0), 1e-3, &mut out);
        assert!(
            d.target_current_a() > before + 1e-6,
            "{}",
            d.target_current_a()
        );
    }

    /// CST: 0x60B2 adds to 0x6071.
    #[test]
    fn cst_adds_the_torque_offset() {
        let (mut d, _m, mut out) = enabled(10, 0.0);
        assert_eq!(sdo_write(&mut d, 0x6071, 0, &200i16.to_le_bytes()), 0);
        assert_eq!(sdo_write(&mut d, 0x60B2, 0, &(-50i16).to_le_bytes()), 0);
        d.tick(&meas(0), 1e-3, &mut out);
        let rated = f64::from(rig_profile::RATED_TORQUE_MNM) * 1e-3;
        let torque = d.target_current_a() * d.params().kt_nm_per_a;
        assert!((torque - 0.15 * rated).abs() < 1e-3 * rated, "{torque}");
    }

    #[test]
    fn software_limit_clamps_csp_and_sets_bit_11() {
        let (mut d, _m, mut out) = enabled(8, 0.0);
        let max = d.core.od.get_i32(0x607D, 2).unwrap();
        assert_eq!(sdo_write(&mut d, 0x607A, 0, &(max + 5000).to_le_bytes()), 0);
        d.tick(&meas(0), 1e-3, &mut out);
        assert_eq!(d.core.od.get_i32(0x60F4, 0), Ok(max));
        assert_ne!(sw(&d) & Statusword::INTERNAL_LIMIT_ACTIVE, 0);
        assert_ne!(sw(&d) & (1 << 13), 0, "following error beyond 0x6065");
        assert_eq!(sdo_write(&mut d, 0x607A, 0, &100i32.to_le_bytes()), 0);
        d.tick(&meas(0), 1e-3, &mut out);
        assert_eq!(sw(&d) & Statusword::INTERNAL_LIMIT_ACTIVE, 0);
        assert_eq!(sw(&d) & (1 << 13), 0);
        assert_eq!(d.core.od.get_i32(0x60F4, 0), Ok(100));
        // CSV: a velocity outward at the limit is zeroed.
        assert_eq!(sdo_write(&mut d, 0x6060, 0, &[9]), 0);
        assert_eq!(sdo_write(&mut d, 0x60FF, 0, &50_000i32.to_le_bytes()), 0);
        d.tick(&meas(max + 10), 1e-3, &mut out);
        assert_ne!(sw(&d) & Statusword::INTERNAL_LIMIT_ACTIVE, 0);
    }

    #[test]
    fn torque_slope_limits_cst() {
        let (mut d, mut m, mut out) = enabled(10, 0.0);
        // 1000 per mille of rated torque per second = 0.1 N·m/s.
        assert_eq!(sdo_write(&mut d, 0x6087, 0, &1000u32.to_le_bytes()), 0);
        assert_eq!(sdo_write(&mut d, 0x6071, 0, &1000i16.to_le_bytes()), 0);
        for _ in 0..100 {
            m.step(&mut d, 1e-3, &mut out);
        }
        let torque = d.target_current_a() * 0.32;
        assert!((torque - 0.01).abs() < 1e-6, "{torque}");
        d.tick(&meas(m.pos_counts as i32), 0.0, &mut out);
        assert!(d.target_current_a().is_finite());
    }

    fn abort_case(option: i16) -> (DriveNode, Outbox) {
        let (mut d, _m, mut out) = enabled(10, 0.0);
        assert_eq!(sdo_write(&mut d, 0x6007, 0, &option.to_le_bytes()), 0);
        out.clear();
        d.on_communication_lost(CommLoss::Heartbeat { producer: 0x7F }, &mut out);
        for _ in 0..300 {
            d.tick(&meas(0), 1e-3, &mut out);
        }
        (d, out)
    }

    #[test]
    fn abort_connection_reactions() {
        let (d, out) = abort_case(0);
        assert_eq!(d.power_state(), PowerState::OperationEnabled);
        assert_ne!(sw(&d) & Statusword::WARNING, 0);
        assert!(out.iter().any(|f| f.id() == 0x081), "EMCY of the loss");

        let (d, _) = abort_case(1);
        assert_eq!(d.power_state(), PowerState::Fault);
        assert_eq!(d.status().error_code, emcy::HEARTBEAT_ERROR);
        assert!(d.brake_engaged());

        let (mut d, mut out) = abort_case(2);
        assert_eq!(d.power_state(), PowerState::SwitchOnDisabled);
        assert!(d.brake_engaged());
        assert_eq!(d.target_current_a(), 0.0);
        d.tick(&meas(0), 1e-3, &mut out);

        let (mut d, _m, mut out) = enabled(10, 0.0);
        assert_eq!(sdo_write(&mut d, 0x6007, 0, &3i16.to_le_bytes()), 0);
        d.on_communication_lost(CommLoss::Sync, &mut out);
        assert_eq!(d.power_state(), PowerState::QuickStopActive);
        for _ in 0..300 {
            d.tick(&meas(0), 1e-3, &mut out);
        }
        assert_eq!(d.power_state(), PowerState::SwitchOnDisabled);
    }

    #[test]
    fn nmt_leaving_operational_applies_0x6007() {
        let (mut d, _m, mut out) = enabled(10, 0.0);
        d.on_frame(&frame(0x000, &[0x01, 0]), 0, &mut out);
        assert_eq!(sdo_write(&mut d, 0x6007, 0, &3i16.to_le_bytes()), 0);
        d.on_frame(&frame(0x000, &[0x80, 0]), 0, &mut out);
        assert_eq!(d.power_state(), PowerState::QuickStopActive);
    }

    /// SDO upload of (index, sub); the 4 data bytes as u32 (None on abort).
    fn sdo_read(d: &mut DriveNode, index: u16, sub: u8) -> Option<u32> {
        let req = rig_canopen::sdo::upload_request(NodeId::new(NODE).unwrap(), index, sub);
        let mut out = Outbox::default();
        d.on_frame(&req, 0, &mut out);
        let r = out.iter().find(|f| f.id() == 0x581).copied()?;
        let r = r.data();
        (r[0] & 0xE0 == 0x40).then(|| u32::from_le_bytes([r[4], r[5], r[6], r[7]]))
    }

    fn emcy_codes(out: &Outbox, id: u32) -> Vec<u16> {
        out.iter()
            .filter(|f| f.id() == id)
            .map(|f| u16::from_le_bytes([f.data()[0], f.data()[1]]))
            .collect()
    }

    /// NMT Pre-operational to an enabled drive (0x6007 = 1): FAULT with 0x603F = 0x8100, and
    /// the CiA 301 bookkeeping: EMCY 0x8100, 0x1001 bits 0 and 4, 0x1003:1 = 0x8100.
    #[test]
    fn nmt_pre_operational_fault_sends_emcy_and_records_it() {
        let (mut d, _m, mut out) = enabled(10, 0.0);
        d.on_frame(&frame(0x000, &[0x01, 0]), 0, &mut out);
        out.clear();
        d.on_frame(&frame(0x000, &[0x80, 0]), 0, &mut out);
        assert_eq!(emcy_codes(&out, 0x081), vec![EMCY_NMT_LEFT_OPERATIONAL]);
        assert!(matches!(
            d.power_state(),
            PowerState::FaultReactionActive | PowerState::Fault
        ));
        assert_eq!(sdo_read(&mut d, 0x603F, 0), Some(0x8100));
        assert_eq!(sdo_read(&mut d, 0x1001, 0), Some(0x11));
        assert_eq!(sdo_read(&mut d, 0x1003, 0), Some(1));
        assert_eq!(sdo_read(&mut d, 0x1003, 1), Some(0x8100));
    }

    /// NMT Stopped to an enabled drive: the fault is recorded at once but its EMCY waits
    /// (CiA 301: no EMCY in Stopped) and goes out when the node leaves Stopped.
    #[test]
    fn nmt_stopped_fault_emcy_waits_until_stopped_is_left() {
        let (mut d, _m, mut out) = enabled(10, 0.0);
        d.on_frame(&frame(0x000, &[0x01, 0]), 0, &mut out);
        out.clear();
        d.on_frame(&frame(0x000, &[0x02, 0]), 0, &mut out);
        assert!(emcy_codes(&out, 0x081).is_empty(), "no EMCY in Stopped");
        assert_eq!(d.core.error_register(), 0x11);
        assert_eq!(d.core.od.get_u32(0x1003, 1).unwrap(), 0x8100);
        for _ in 0..50 {
            d.tick(&meas(0), 1e-3, &mut out);
            d.poll(0, &mut out);
        }
        assert!(emcy_codes(&out, 0x081).is_empty(), "still stopped");
        assert_eq!(d.power_state(), PowerState::Fault);
        d.on_frame(&frame(0x000, &[0x80, 0]), 0, &mut out);
        assert_eq!(emcy_codes(&out, 0x081), vec![EMCY_NMT_LEFT_OPERATIONAL]);
        // Sent once.
        out.clear();
        d.on_frame(&frame(0x000, &[0x01, 0]), 0, &mut out);
        assert!(emcy_codes(&out, 0x081).is_empty());
    }

    /// 0x1014: readable, writable by the CiA 301 rules, and the EMCY goes where it says (or
    /// nowhere with bit 31 set, the bookkeeping still done).
    #[test]
    fn emcy_cob_id_0x1014_moves_and_silences_the_emcy() {
        let mut d = node();
        let mut out = Outbox::default();
        d.on_frame(&frame(0x000, &[0x80, 0]), 0, &mut out);
        assert_eq!(sdo_read(&mut d, 0x1014, 0), Some(0x81));
        assert_eq!(
            sdo_write(&mut d, 0x1014, 0, &0x95u32.to_le_bytes()),
            SdoAbort::VALUE_RANGE.0
        );
        assert_eq!(
            sdo_write(&mut d, 0x1014, 0, &0x8000_0095u32.to_le_bytes()),
            0
        );
        out.clear();
        d.fault(0x2310, &mut out);
        assert!(
            out.iter().all(|f| !(0x81..=0xFF).contains(&f.id())),
            "bit 31: not sent"
        );
        assert_eq!(d.core.od.get_u32(0x1003, 1).unwrap(), 0x2310);
        assert_eq!(sdo_write(&mut d, 0x1014, 0, &0x95u32.to_le_bytes()), 0);
        assert_eq!(sdo_read(&mut d, 0x1014, 0), Some(0x95));
        out.clear();
        d.fault(0x2310, &mut out); // already faulted: ignored
        d.core.emcy(0x5000, 0, &mut out);
        assert_eq!(emcy_codes(&out, 0x095), vec![0x5000]);
        // Reset communication restores 0x80 + node id.
        d.on_frame(&frame(0x000, &[0x82, 0]), 0, &mut out);
        assert_eq!(sdo_read(&mut d, 0x1014, 0), Some(0x81));
    }

    /// A drive that is not enabled never opens its brake: a communication loss with 0x6007 =
    /// 1 and 0x605E = 2 (quick stop ramp) faults it straight through, brake engaged on every
    /// tick.
    #[test]
    fn fault_of_a_disabled_drive_keeps_the_brake() {
        for state_cw in [None, Some(0x06u16), Some(0x07)] {
            let mut d = node();
            let mut out = Outbox::default();
            if let Some(c) = state_cw {
                cw(&mut d, 0x06);
                cw(&mut d, c);
            }
            d.tick(&meas(0), 1e-3, &mut out);
            d.on_communication_lost(CommLoss::Sync, &mut out);
            for _ in 0..100 {
                d.tick(&meas(0), 1e-3, &mut out);
                assert!(d.brake_engaged(), "{state_cw:?}: brake opened");
                assert_eq!(d.target_current_a(), 0.0);
            }
            assert_eq!(d.power_state(), PowerState::Fault, "{state_cw:?}");
        }
    }

    /// Reset node: 0x6007 (and every application object) back to its power-on value (no
    /// store/restore objects), and the drive disabled with its brake engaged.
    #[test]
    fn reset_node_restores_0x6007_and_the_brake_stays() {
        let (mut d, _m, mut out) = enabled(10, 0.0);
        assert_eq!(sdo_write(&mut d, 0x6007, 0, &2i16.to_le_bytes()), 0);
        d.on_frame(&frame(0x000, &[0x81, 0]), 0, &mut out);
        assert_eq!(d.abort_connection_option(), AbortConnectionOption::Fault);
        assert!(d.brake_engaged());
        d.on_communication_lost(CommLoss::Sync, &mut out);
        for _ in 0..100 {
            d.tick(&meas(0), 1e-3, &mut out);
            assert!(d.brake_engaged());
        }
    }

    /// Actual values follow every servo tick (no SYNC): 0x6064, 0x606C, 0x6078, 0x6077.
    #[test]
    fn actual_values_follow_the_servo_tick() {
        let mut d = node();
        let mut out = Outbox::default();
        for k in 1..=10 {
            let m = Measurements {
                encoder_counts: 100 * k,
                current_measured_a: 0.5,
                ..Measurements::default()
            };
            d.tick(&m, 1e-3, &mut out);
            assert_eq!(sdo_read(&mut d, 0x6064, 0), Some((100 * k) as u32));
        }
        assert_eq!(sdo_read(&mut d, 0x606C, 0), Some(100_000));
        assert_eq!(sdo_read(&mut d, 0x6078, 0).map(|v| v as i16), Some(500));
        assert_eq!(sdo_read(&mut d, 0x6077, 0).map(|v| v as i16), Some(1600));
    }

    #[test]
    fn status_serializes_without_allocation_types() {
        let d = node();
        let s = d.status();
        assert_eq!(s.node, NODE);
        assert_eq!(s.cia402, "switch_on_disabled");
        assert!(s.brake_engaged);
        let j = serde_json::to_value(s).unwrap();
        assert_eq!(j["nmt"], "pre_operational");
        assert_eq!(j["mode"], 10);
    }

    // Mutation testing of the drive core (issue 33): what no test above pinned.

    /// CiA 402 profile objects: 0x6502 says CSP, CSV and CST (bits 7, 8, 9), 0x60C2 is
    /// 1 x 10^-3 s; TPDO2 is mapped but off at power-on; 0x2130 is "unknown" until the
    /// emulator fills it in, and set_timing_info writes both subs.
    #[test]
    fn profile_and_timing_objects() {
        let mut d = node();
        let od = &d.core.od;
        assert_eq!(od.get_u32(0x6502, 0), Ok(0x0000_0380));
        assert_eq!(SUPPORTED_MODES, 0x0380);
        assert_eq!(od.get_u8(0x60C2, 1), Ok(1));
        assert_eq!(od.get_i8(0x60C2, 2), Ok(-3));
        assert_eq!(od.get_u32(0x1800, 1).map(|v| v >> 31), Ok(0), "TPDO1 on");
        assert_eq!(od.get_u32(0x1801, 1).map(|v| v >> 31), Ok(1), "TPDO2 off");
        assert_eq!(od.get_u8(0x2130, 1), Ok(0xFF));
        assert_eq!(od.get_u32(0x2130, 2), Ok(0));
        d.set_timing_info(true, 2500);
        assert_eq!(d.core.od.get_u8(0x2130, 1), Ok(1));
        assert_eq!(d.core.od.get_u32(0x2130, 2), Ok(2500));
        d.set_timing_info(false, 0);
        assert_eq!(d.core.od.get_u8(0x2130, 1), Ok(0));
    }

    /// The CiA 301 codes of each communication loss.
    #[test]
    fn comm_loss_codes() {
        assert_eq!(comm_loss_code(CommLoss::Heartbeat { producer: 1 }), 0x8130);
        assert_eq!(comm_loss_code(CommLoss::Sync), 0x8100);
        assert_eq!(comm_loss_code(CommLoss::RpdoTimeout { rpdo: 1 }), 0x8250);
    }

    /// The names DriveStatus reports (the report's and the HTTP API's strings).
    #[test]
    fn state_names() {
        let nmt = [
            (NmtState::Initialising, "initialising"),
            (NmtState::PreOperational, "pre_operational"),
            (NmtState::Operational, "operational"),
            (NmtState::Stopped, "stopped"),
        ];
        for (s, name) in nmt {
            assert_eq!(s.name(), name);
        }
        let power = [
            (PowerState::NotReadyToSwitchOn, "not_ready_to_switch_on"),
            (PowerState::SwitchOnDisabled, "switch_on_disabled"),
            (PowerState::ReadyToSwitchOn, "ready_to_switch_on"),
            (PowerState::SwitchedOn, "switched_on"),
            (PowerState::OperationEnabled, "operation_enabled"),
            (PowerState::QuickStopActive, "quick_stop_active"),
            (PowerState::FaultReactionActive, "fault_reaction_active"),
            (PowerState::Fault, "fault"),
        ];
        for (s, name) in power {
            assert_eq!(s.name(), name);
        }
    }

    /// Joint angle to motor counts: rad x gear x counts/rev / 2 pi, rounded, saturating,
    /// 0 for a non-finite angle.
    #[test]
    fn joint_rad_to_counts_scales_and_saturates() {
        let p = DriveParams::default(); // gear 60, 10 000 counts/rev
        assert_eq!(joint_rad_to_counts(&p, 1.0), 95_493); // 600 000 / 2 pi = 95 492.97
        assert_eq!(joint_rad_to_counts(&p, -0.5), -47_746);
        assert_eq!(joint_rad_to_counts(&p, 0.0), 0);
        assert_eq!(joint_rad_to_counts(&p, 1e9), i32::MAX);
        assert_eq!(joint_rad_to_counts(&p, -1e9), i32::MIN);
        assert_eq!(joint_rad_to_counts(&p, f64::NAN), 0);
        let q = DriveParams {
            gear_ratio: 10.0,
            encoder_counts_per_rev: 4096,
            ..p
        };
        assert_eq!(joint_rad_to_counts(&q, 2.0), 13_038); // 81 920 / 2 pi = 13 037.97
    }

    /// A commissioned drive knows its motor: kt, counts/rev and belt x reducer of each axis.
    #[test]
    fn drive_params_for_rig_take_each_axis() {
        let mut rig = rig_physics::RigParams::default();
        assert!(rig.axes.len() >= 2);
        rig.axes[1].axis.kt_nm_per_a = 0.5;
        rig.axes[1].encoder.counts_per_rev = 4096;
        rig.axes[1].axis.belt_ratio = 3.0;
        rig.axes[1].axis.reducer_ratio = 10.0;
        let p = DriveParams::for_rig(&rig);
        assert_eq!(p.len(), rig.axes.len());
        assert_eq!(p[1].kt_nm_per_a, 0.5);
        assert_eq!(p[1].encoder_counts_per_rev, 4096);
        assert_eq!(p[1].gear_ratio, 30.0);
        let a0 = &rig.axes[0];
        assert_eq!(p[0].gear_ratio, a0.axis.belt_ratio * a0.axis.reducer_ratio);
        assert_eq!(
            p[0].position_limit_rad,
            DriveParams::default().position_limit_rad
        );
    }

    /// The axis index and parameters a drive was built with.
    #[test]
    fn axis_and_params_are_kept() {
        let p = DriveParams {
            gear_ratio: 30.0,
            ..DriveParams::default()
        };
        let d = DriveNode::new(NodeId::new(3).unwrap(), 2, p).unwrap();
        assert_eq!(d.axis(), 2);
        assert_eq!(d.params().gear_ratio, 30.0);
        assert_eq!(d.status().node, 3);
    }

    /// The velocity estimate differentiates the encoder over a 1 ms window: with 0.25 ms
    /// ticks it is updated at the 4th tick of a window, to counts moved / window.
    #[test]
    fn velocity_estimate_differentiates_over_one_ms() {
        let mut d = node();
        let mut out = Outbox::default();
        d.tick(&meas(0), 0.0, &mut out); // the window starts here
        for _ in 0..4 {
            d.tick(&meas(0), 2.5e-4, &mut out);
        }
        assert_eq!(d.velocity_counts_s(), 0.0);
        // 25 counts a tick = 100 000 counts/s, seen once the window is full.
        for k in 1..=3 {
            d.tick(&meas(25 * k), 2.5e-4, &mut out);
            assert_eq!(d.velocity_counts_s(), 0.0, "tick {k}: window not full");
        }
        d.tick(&meas(100), 2.5e-4, &mut out);
        let v = d.velocity_counts_s();
        assert!((v - 100_000.0).abs() < 1.0, "{v}");
        // A zero or bad dt advances no window.
        d.tick(&meas(150), 0.0, &mut out);
        d.tick(&meas(150), f64::NAN, &mut out);
        for k in 1..=3 {
            d.tick(&meas(150 + 50 * k), 2.5e-4, &mut out);
        }
        assert!((d.velocity_counts_s() - 100_000.0).abs() < 1.0);
        d.tick(&meas(350), 2.5e-4, &mut out);
        let v = d.velocity_counts_s();
        assert!((v - 250_000.0).abs() < 1.0, "{v}");
    }

    /// 0x607D min >= max switches the software limits off: a CSP target far out is not
    /// clamped and bit 11 stays clear.
    #[test]
    fn software_limits_off_when_min_is_not_below_max() {
        let (mut d, _m, mut out) = enabled(8, 0.0);
        assert_eq!(sdo_write(&mut d, 0x607D, 1, &0i32.to_le_bytes()), 0);
        assert_eq!(sdo_write(&mut d, 0x607D, 2, &0i32.to_le_bytes()), 0);
        assert_eq!(sdo_write(&mut d, 0x607A, 0, &50_000i32.to_le_bytes()), 0);
        d.tick(&meas(0), 1e-3, &mut out);
        assert_eq!(d.core.od.get_i32(0x60F4, 0), Ok(50_000));
        assert_eq!(sw(&d) & Statusword::INTERNAL_LIMIT_ACTIVE, 0);
    }

    /// 0x6007 = 3 (quick stop): a loss during a quick stop lets it go on (no disable
    /// voltage); a loss of a drive switched on but not enabled disables its voltage.
    #[test]
    fn quick_stop_abort_option_keeps_a_running_quick_stop() {
        let (mut d, _m, mut out) = enabled(10, 0.0);
        assert_eq!(sdo_write(&mut d, 0x6007, 0, &3i16.to_le_bytes()), 0);
        cw(&mut d, 0x0B); // quick stop
        assert_eq!(d.power_state(), PowerState::QuickStopActive);
        d.on_communication_lost(CommLoss::Sync, &mut out);
        assert_eq!(d.power_state(), PowerState::QuickStopActive);

        let mut d = node();
        assert_eq!(sdo_write(&mut d, 0x6007, 0, &3i16.to_le_bytes()), 0);
        cw(&mut d, 0x06);
        cw(&mut d, 0x07);
        assert_eq!(d.power_state(), PowerState::SwitchedOn);
        d.on_communication_lost(CommLoss::Sync, &mut out);
        assert_eq!(d.power_state(), PowerState::SwitchOnDisabled);
    }

    /// Statusword bit 7 (warning): set while 0x1001 holds an error and the drive is not
    /// faulted, clear without errors and in Fault (the fault bit says it there).
    #[test]
    fn warning_bit_follows_the_error_register_outside_fault() {
        let mut d = node();
        let mut out = Outbox::default();
        assert_eq!(sw(&d) & Statusword::WARNING, 0);
        d.core.emcy(0x4210, emcy::register::TEMPERATURE, &mut out);
        d.tick(&meas(0), 1e-3, &mut out);
        assert_ne!(sw(&d) & Statusword::WARNING, 0);
        d.fault(0x2310, &mut out);
        for _ in 0..10 {
            d.tick(&meas(0), 1e-3, &mut out);
        }
        assert_eq!(d.power_state(), PowerState::Fault);
        assert_ne!(d.core.error_register(), 0);
        assert_eq!(sw(&d) & Statusword::WARNING, 0);
    }
}
