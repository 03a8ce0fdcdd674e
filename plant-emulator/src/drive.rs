//! An emulated CiA 402 servo drive: object dictionary, power state machine, operating modes
//! (CST, CSV, CSP) and its current command to the physics. Sans-I/O.

use rig_can::Outbox;
use rig_canopen::nmt::NmtState;
use rig_canopen::od::{Access, DataType, Entry, ObjectDictionary, ObjectKind, Value};
use rig_canopen::pdo::{insert_pdo_objects, PdoDefault, PdoKind};
use rig_canopen::{CanOpenError, NodeId, SdoAbort};
use rig_cia402::{Drive402, ModeOfOperation, PowerState};
use rig_physics::Measurements;

use crate::node::{NodeCore, NodeEvent};

/// Supported drive modes bit field (0x6502): CSP (bit 7), CSV (bit 8), CST (bit 9).
pub const SUPPORTED_MODES: u32 = (1 << 7) | (1 << 8) | (1 << 9);
/// EMCY code when the joint leaves its allowed range (CiA 402 "reference limit").
pub const EMCY_POSITION_LIMIT: u16 = 0x8612;
/// EMCY code when SYNC stops arriving while enabled (realtime only).
pub const EMCY_SYNC_LOST: u16 = 0x8130;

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
    /// CSV loop gains on the motor side: torque (N·m) per rad/s and per rad.
    pub csv_kp: f64,
    pub csv_ki: f64,
    /// CSP position gain (1/s).
    pub csp_kp: f64,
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
        }
    }
}

/// An emulated drive node.
pub struct DriveNode {
    pub core: NodeCore,
    axis: usize,
    params: DriveParams,
    drive: Drive402,
    target_current_a: f64,
    last_counts: Option<i32>,
    velocity_counts_s: f64,
    csv_integral: f64,
    last_fault_code: u16,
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
    od.insert(entry(
        0x6502,
        0,
        T::U32,
        Ro,
        Value::U32(SUPPORTED_MODES),
        "Supported drive modes",
    ))?;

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

impl DriveNode {
    /// A drive for `axis` (index into the plant's axes).
    pub fn new(node: NodeId, axis: usize, params: DriveParams) -> Result<Self, CanOpenError> {
        let od = drive_od(node, &params)?;
        let mut drive = Drive402::new();
        drive.init_done();
        Ok(Self {
            core: NodeCore::new(node, od)?,
            axis,
            params,
            drive,
            target_current_a: 0.0,
            last_counts: None,
            velocity_counts_s: 0.0,
            csv_integral: 0.0,
            last_fault_code: 0,
        })
    }

    /// Index of the plant axis this drive moves.
    pub fn axis(&self) -> usize {
        self.axis
    }
    /// CiA 402 power state.
    pub fn power_state(&self) -> PowerState {
        self.drive.state()
    }
    /// The current the drive asks its current loop for (A).
    pub fn target_current_a(&self) -> f64 {
        self.target_current_a
    }
    /// The drive's parameters.
    pub fn params(&self) -> &DriveParams {
        &self.params
    }

    fn statusword(&self) -> u16 {
        // Bit 9 remote: controlled over the bus.
        self.drive.statusword(1 << 9)
    }

    fn refresh_status(&mut self) {
        let sw = self.statusword();
        let _ = self.core.od.set_u16(0x6041, 0, sw);
        let _ = self.core.od.set_u16(0x603F, 0, self.drive.fault_code());
    }

    /// Raises a drive fault with an EMCY. RT-safe.
    pub fn fault(&mut self, code: u16, out: &mut Outbox) {
        if matches!(
            self.drive.state(),
            PowerState::Fault | PowerState::FaultReactionActive
        ) {
            return;
        }
        self.drive.on_fault(code);
        self.drive.fault_reaction_done();
        self.last_fault_code = code;
        self.target_current_a = 0.0;
        self.core.emcy(code, 0x01, out);
        self.refresh_status();
    }

    /// SDO write veto: only supported modes may be selected.
    fn sdo_hook(index: u16, sub: u8, data: &[u8]) -> Result<(), SdoAbort> {
        if index == 0x6060 && sub == 0 {
            let mode = data.first().copied().map(|b| b as i8);
            match mode.map(ModeOfOperation::try_from) {
                Some(Ok(
                    ModeOfOperation::CyclicSyncTorque
                    | ModeOfOperation::CyclicSyncVelocity
                    | ModeOfOperation::CyclicSyncPosition,
                )) => Ok(()),
                _ => Err(SdoAbort::VALUE_RANGE),
            }
        } else {
            Ok(())
        }
    }

    /// Handles a non-SYNC frame. RT-safe.
    pub fn on_frame(&mut self, f: &rig_can::CanFrame, now_us: u64, out: &mut Outbox) -> NodeEvent {
        let ev = self.core.on_frame(f, now_us, out, &mut Self::sdo_hook);
        match ev {
            NodeEvent::ResetApplication => {
                self.reset_application(now_us, out);
            }
            // Leaving operational: no more cyclic commands; a real drive would quick-stop.
            NodeEvent::NmtChanged(s)
                if s != NmtState::Operational && self.drive.power_enabled() =>
            {
                self.drive
                    .on_controlword(rig_cia402::Controlword::DISABLE_VOLTAGE.0);
                self.target_current_a = 0.0;
            }
            NodeEvent::RpdoApplied(_) => self.apply_commands(),
            _ => {}
        }
        self.refresh_status();
        ev
    }

    fn reset_application(&mut self, now_us: u64, out: &mut Outbox) {
        if let Ok(od) = drive_od(self.core.id(), &self.params) {
            self.core.od = od;
        }
        let _ = self.core.reload_pdos();
        self.drive = Drive402::new();
        self.drive.init_done();
        self.target_current_a = 0.0;
        self.csv_integral = 0.0;
        self.core.boot(now_us, out);
    }

    /// Reads the command objects and steps the state machine. RT-safe.
    fn apply_commands(&mut self) {
        let cw = self.core.od.get_u16(0x6040, 0).unwrap_or(0);
        self.drive.on_controlword(cw);
        if let Ok(mode) = self.core.od.get_i8(0x6060, 0) {
            if Self::sdo_hook(0x6060, 0, &[mode as u8]).is_ok() {
                let _ = self.core.od.set_i8(0x6061, 0, mode);
            }
        }
        if self.drive.state() == PowerState::QuickStopActive {
            // The emulated drive stops at once (no ramp): quick stop is done.
            self.drive.quick_stop_done();
        }
    }

    /// At SYNC, step 1: publish the measurements sampled at this SYNC and send TPDOs. RT-safe.
    pub fn on_sync_sample(&mut self, m: &Measurements, dt_s: f64, out: &mut Outbox) {
        let counts = m.encoder_counts;
        if let Some(prev) = self.last_counts {
            if dt_s > 0.0 {
                self.velocity_counts_s = f64::from(counts.wrapping_sub(prev)) / dt_s;
            }
        }
        self.last_counts = Some(counts);
        let ma = (m.current_measured_a * 1000.0 / f64::from(rig_profile::RATED_CURRENT_MA) * 1000.0)
            .round()
            .clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16;
        let torque_units = (m.current_measured_a * self.params.kt_nm_per_a * 1000.0 * 1000.0
            / f64::from(rig_profile::RATED_TORQUE_MNM))
        .round()
        .clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16;
        let _ = self.core.od.set_i32(0x6064, 0, counts);
        let _ = self
            .core
            .od
            .set_i32(0x606C, 0, self.velocity_counts_s.round() as i32);
        let _ = self.core.od.set_i16(0x6078, 0, ma);
        let _ = self.core.od.set_i16(0x6077, 0, torque_units);
        self.refresh_status();
        self.core.send_sync_tpdos(out);
    }

    /// At SYNC, step 2: apply the latched RPDOs and compute the current for the next period.
    /// `joint_angle_rad` is the drive's own view (from its encoder). RT-safe.
    pub fn on_sync_command(&mut self, joint_angle_rad: f64, dt_s: f64, out: &mut Outbox) {
        if self.core.apply_latched_rpdos() {
            self.apply_commands();
        }
        if self.drive.power_enabled() && joint_angle_rad.abs() > self.params.position_limit_rad {
            self.fault(EMCY_POSITION_LIMIT, out);
        }
        if self.drive.state() == PowerState::Fault && self.last_fault_code != 0 {
            // Fault reset clears the EMCY condition once the drive left Fault.
        }
        self.target_current_a = if self.drive.power_enabled() {
            self.mode_current(dt_s)
        } else {
            self.csv_integral = 0.0;
            0.0
        };
        if self.last_fault_code != 0 && self.drive.state() == PowerState::SwitchOnDisabled {
            // Left Fault by a fault reset: send the "error reset" EMCY.
            self.last_fault_code = 0;
            self.core.emcy(0x0000, 0x00, out);
        }
        self.refresh_status();
    }

    fn max_current_a(&self) -> f64 {
        let per_mille = f64::from(self.core.od.get_u16(0x6073, 0).unwrap_or(6000));
        per_mille * f64::from(rig_profile::RATED_CURRENT_MA) / 1000.0 / 1000.0
    }

    fn mode_current(&mut self, dt_s: f64) -> f64 {
        let kt = self.params.kt_nm_per_a.max(1e-9);
        let rated_torque = f64::from(rig_profile::RATED_TORQUE_MNM) / 1000.0;
        let max_torque =
            f64::from(self.core.od.get_u16(0x6072, 0).unwrap_or(19_200)) / 1000.0 * rated_torque;
        let mode = self.core.od.get_i8(0x6061, 0).unwrap_or(10);
        let cpr = f64::from(self.params.encoder_counts_per_rev.max(1));
        let counts_to_rad = 2.0 * std::f64::consts::PI / cpr;
        let torque = match ModeOfOperation::try_from(mode) {
            Ok(ModeOfOperation::CyclicSyncTorque) => {
                let raw = f64::from(self.core.od.get_i16(0x6071, 0).unwrap_or(0));
                raw / 1000.0 * rated_torque
            }
            Ok(ModeOfOperation::CyclicSyncVelocity) | Ok(ModeOfOperation::CyclicSyncPosition) => {
                let v_target = if mode == 8 {
                    let target = f64::from(self.core.od.get_i32(0x607A, 0).unwrap_or(0));
                    let actual = f64::from(self.last_counts.unwrap_or(0));
                    self.params.csp_kp * (target - actual)
                } else {
                    f64::from(self.core.od.get_i32(0x60FF, 0).unwrap_or(0))
                };
                let e = (v_target - self.velocity_counts_s) * counts_to_rad;
                self.csv_integral += self.params.csv_ki * e * dt_s;
                self.csv_integral = self.csv_integral.clamp(-max_torque, max_torque);
                self.params.csv_kp * e + self.csv_integral
            }
            _ => 0.0,
        };
        let torque = torque.clamp(-max_torque, max_torque);
        let limit = self.max_current_a();
        (torque / kt).clamp(-limit, limit)
    }
}
