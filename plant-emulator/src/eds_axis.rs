//! The CiA 402 side of an EDS node: the power state machine of rig-cia402 on 0x6040 / 0x6041,
//! an own rig-physics axis (no gravity, no end stops: a motor on its load) and a servo loop
//! following the mode's reference: profile position and profile velocity
//! ([`crate::profile_modes`]), homing against emulated limit switches and index pulses
//! ([`crate::homing`]), CSP and CSV; profile torque (0x6071 ramped with 0x6087) and CST
//! (0x6071 + 0x60B2 each period) drive the motor current directly; quick stop, halt and following error. Sans I/O, RT-safe
//! ([`EdsAxis::tick`] neither allocates nor blocks).
//!
//! Units: the motor's encoder has `0x608F:1` counts per revolution (4096 if the file has no
//! 0x608F or it is 0); 0x6063 reads counts. Position units (0x6064, 0x607A, windows, 0x607C,
//! homing speeds, velocities per s, accelerations per s²) are counts x
//! [`user_units_per_count`] (0x6092 / (0x6091 x 0x608F), CiA 402's factor group; 1 when the
//! file gives no gear or feed).
//! Torques per mille of 0x6076 (mN·m; [`DEFAULT_RATED_TORQUE_NM`] without it). After homing,
//! 0x6064 / 0x6063 read 0x607C at the home position (the plant's position shifted by a
//! constant).

use rig_canopen::od::{ObjectDictionary, Value};
use rig_cia402::{Drive402, DriveConfig, Motion, PowerState, StopRamp};
use rig_physics::{Axis, AxisParams, AxisState};

use crate::homing::{Homing, HomingParams, Switches};
use crate::profile_modes::{
    Interpolated, Limits, ProfilePosition, ProfileVelocity, RampShape, Reference, CW_HALT,
    SW_TARGET_REACHED,
};
use crate::quirks::{EarlyCommand, Quirks};

/// Counts per motor revolution without a usable 0x608F:1.
pub const DEFAULT_COUNTS_PER_REV: f64 = 4096.0;
/// EMCY / 0x603F code of a following error (CiA 402).
pub const FOLLOWING_ERROR_CODE: u16 = 0x8611;
/// Statusword bit 13: following error (PP, CSP).
pub const SW_FOLLOWING_ERROR: u16 = 1 << 13;
/// Statusword bit 7: warning (set while an STO input is low).
pub const SW_WARNING: u16 = 1 << 7;
/// Controlword bit 4: new set-point (PP).
const CW_NEW_SET_POINT: u16 = 1 << 4;
/// Quick-stop deceleration used when 0x6085 is missing or 0 (counts/s²).
pub const DEFAULT_QUICK_STOP_DECEL: f64 = 100_000.0;
/// Homing acceleration used when 0x609A and 0x6083 are missing or 0 (counts/s²).
pub const DEFAULT_HOMING_ACCEL: f64 = 10_000.0;
/// EMCY / 0x603F code of an STO fault when the quirk profile names none (CiA 301: device
/// hardware, power section).
pub const DEFAULT_STO_EMCY: u16 = 0x5400;
/// Motor rated torque used when 0x6076 is missing or 0 (N·m).
pub const DEFAULT_RATED_TORQUE_NM: f64 = 0.1;

/// The axis behind one EDS node.
#[derive(Debug, Clone)]
pub struct EdsAxis {
    drive: Drive402,
    axis: Axis,
    pp: ProfilePosition,
    pv: ProfileVelocity,
    ip: Interpolated,
    /// Reference of the stop ramps and of holding (counts).
    stop: Reference,
    /// Counts per joint radian.
    counts_per_rad: f64,
    last_cw: Option<u16>,
    following_s: f64,
    following_error: bool,
    was_following: bool,
    /// A stop ramp (or the hold after it) runs from `stop`.
    stopping: bool,
    /// Integral of the position error (rad·s): friction leaves no standing error.
    integral: f64,
    homing: Homing,
    switches: Switches,
    /// Published position minus the plant's (set by homing), counts.
    offset: f64,
    /// Profile torque reference, per mille of the rated torque.
    torque: f64,
    /// The mode the generators were seated for.
    last_mode: i8,
    /// 0x6077 has been written (it keeps its file default until the drive first runs).
    torque_published: bool,
    homed: bool,
    /// The node's quirk profile (the well-behaved drive by default).
    quirks: Quirks,
    /// Bit n: `quirks.required_before_enable[n]` was written since the last boot.
    written: u32,
    /// Time since the power state last changed (s).
    since_transition_s: f64,
    last_state: PowerState,
    /// The refused enable attempt has had its EMCY.
    refusal_reported: bool,
    /// The STO input held low by the plant's online parameter `node.<id>.sto_low`.
    sto_param_low: bool,
}

/// Why the drive stays in SWITCH ON DISABLED (a quirk gate is closed).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EnableBlock {
    /// The STO input is low.
    StoLow,
    /// This `required_before_enable` object has not been written since the boot.
    NotWritten(u16, u8),
    /// This `switch_on_disabled_until` object does not hold its value yet.
    NotSet(u16, u8),
}

/// A window object (0x6065, 0x6067, UNSIGNED32 in CiA 402; some files say INTEGER32) as its
/// unsigned value; `None` for 0xFFFFFFFF (check off) or a missing object.
fn window(od: &ObjectDictionary, index: u16) -> Option<f64> {
    let v = get_f64(od, index, 0)?;
    let v = if v < 0.0 { v + 4_294_967_296.0 } else { v };
    (v < 4_294_967_295.0).then_some(v)
}

fn get_f64(od: &ObjectDictionary, index: u16, sub: u8) -> Option<f64> {
    Some(match od.get_value_any(index, sub).ok()? {
        Value::U8(v) => f64::from(v),
        Value::U16(v) => f64::from(v),
        Value::U32(v) => f64::from(v),
        Value::I8(v) => f64::from(v),
        Value::I16(v) => f64::from(v),
        Value::I32(v) => f64::from(v),
        Value::F32(v) => f64::from(v),
        Value::U64(v) => v as f64,
        Value::I64(v) => v as f64,
        Value::Bool(v) => f64::from(u8::from(v)),
    })
}

/// A ratio sub 1 / sub 2 of `index`; `None` if either is missing, 0 or not finite.
fn ratio(od: &ObjectDictionary, index: u16) -> Option<f64> {
    let n = get_f64(od, index, 1)?;
    let d = get_f64(od, index, 2).unwrap_or(1.0);
    let r = n / d;
    (n != 0.0 && d != 0.0 && r.is_finite()).then_some(r)
}

/// Position units per encoder count, CiA 402's factor group: feed constant 0x6092 /
/// (gear ratio 0x6091 x encoder resolution 0x608F). A stage the file leaves out (or 0) is
/// the identity: gear 1, feed = one position unit per count. RT-safe.
pub fn user_units_per_count(od: &ObjectDictionary) -> f64 {
    let enc = ratio(od, 0x608F).unwrap_or(DEFAULT_COUNTS_PER_REV);
    let gear = ratio(od, 0x6091).unwrap_or(1.0);
    let feed = ratio(od, 0x6092).unwrap_or(enc * gear);
    let u = feed / (gear * enc);
    if u.is_finite() && u > 0.0 {
        u
    } else {
        1.0
    }
}

/// The interpolation period (s): 0x60C2:1 x 10^0x60C2:2 s; else the SYNC period 0x1006; else
/// 1 ms.
fn ip_period_s(od: &ObjectDictionary) -> f64 {
    let units = get_f64(od, 0x60C2, 1).unwrap_or(0.0);
    let index = get_f64(od, 0x60C2, 2).unwrap_or(-3.0).clamp(-128.0, 63.0);
    if units > 0.0 {
        return units * 10f64.powi(index as i32);
    }
    match get_f64(od, 0x1006, 0) {
        Some(us) if us > 0.0 => us * 1e-6,
        _ => 1e-3,
    }
}

/// Writes `v` into an integer entry of whatever type the file declared (saturating).
fn put_int(od: &mut ObjectDictionary, index: u16, v: f64) {
    let Ok(old) = od.get_value_any(index, 0) else {
        return;
    };
    let v = if v.is_finite() { v.round() } else { 0.0 };
    let new = match old {
        Value::I32(_) => Value::I32(v as i32),
        Value::I16(_) => Value::I16(v as i16),
        Value::U32(_) => Value::U32(v as u32),
        Value::U16(_) => Value::U16(v as u16),
        Value::I8(_) => Value::I8(v as i8),
        Value::U8(_) => Value::U8(v as u8),
        Value::I64(_) => Value::I64(v as i64),
        Value::U64(_) => Value::U64(v as u64),
        Value::F32(_) => Value::F32(v as f32),
        Value::Bool(_) => return,
    };
    let _ = od.set_value(index, 0, new);
}

impl EdsAxis {
    /// An axis for a node with dictionary `od` (read for 0x608F). Not RT-safe.
    pub fn new(od: &ObjectDictionary) -> Option<Self> {
        let params = AxisParams {
            gravity_mps2: 0.0,
            limit_lower_rad: -1e9,
            limit_upper_rad: 1e9,
            ..AxisParams::default()
        };
        let cpr = get_f64(od, 0x608F, 1)
            .filter(|c| *c > 0.0)
            .unwrap_or(DEFAULT_COUNTS_PER_REV);
        let counts_per_rad = cpr * params.ratio() / core::f64::consts::TAU;
        let mut drive = Drive402::with_config(DriveConfig::default()).ok()?;
        drive.init_done();
        Some(Self {
            drive,
            axis: Axis::new(params, AxisState::default()).ok()?,
            pp: ProfilePosition::default(),
            pv: ProfileVelocity::default(),
            ip: Interpolated::default(),
            stop: Reference::default(),
            counts_per_rad,
            last_cw: None,
            following_s: 0.0,
            following_error: false,
            was_following: false,
            stopping: false,
            integral: 0.0,
            homing: Homing::default(),
            switches: Switches::for_counts_per_rev(cpr),
            offset: 0.0,
            torque: 0.0,
            last_mode: 0,
            torque_published: false,
            homed: false,
            quirks: Quirks::default(),
            written: 0,
            since_transition_s: f64::INFINITY,
            last_state: PowerState::SwitchOnDisabled,
            refusal_reported: false,
            sto_param_low: false,
        })
    }

    /// Sets the quirk profile (before a run). Not RT-safe (drops the old one).
    pub fn set_quirks(&mut self, quirks: Quirks) {
        self.quirks = quirks;
    }

    /// Notes an SDO download of (index, sub) for `required_before_enable`. RT-safe.
    pub fn on_written(&mut self, index: u16, sub: u8) {
        for (n, r) in self.quirks.required_before_enable.iter().enumerate() {
            if (r.index, r.sub) == (index, sub) {
                self.written |= 1 << n;
            }
        }
    }

    /// A boot (power-on, NMT reset): the required objects must be written again. RT-safe.
    pub fn on_boot(&mut self) {
        self.written = 0;
    }

    /// The first quirk gate keeping the drive in SWITCH ON DISABLED, if any. RT-safe.
    pub fn enable_block(&self, od: &ObjectDictionary) -> Option<EnableBlock> {
        if self.sto_low(od) {
            return Some(EnableBlock::StoLow);
        }
        for (n, r) in self.quirks.required_before_enable.iter().enumerate() {
            if self.written & (1 << n) == 0 {
                return Some(EnableBlock::NotWritten(r.index, r.sub));
            }
        }
        for v in &self.quirks.switch_on_disabled_until {
            if get_f64(od, v.index, v.sub) != Some(v.value as f64) {
                return Some(EnableBlock::NotSet(v.index, v.sub));
            }
        }
        None
    }

    /// Holds the STO input low (the online parameter `node.<id>.sto_low`), or releases it.
    /// RT-safe.
    pub fn set_sto_low(&mut self, low: bool) {
        self.sto_param_low = low;
    }

    /// True if the online parameter holds the STO input low, or the profile has an STO input
    /// and it reads low (a missing object reads low).
    fn sto_low(&self, od: &ObjectDictionary) -> bool {
        self.sto_param_low
            || self.quirks.sto.is_some_and(|s| {
                let v = get_f64(od, s.index, s.sub).map_or(0, |v| v as i64 as u64);
                v & (1 << s.bit) == 0
            })
    }

    /// Applies a changed controlword through the quirk gates and the transition delay.
    /// Returns an EMCY code for a refused enable (once per attempt). RT-safe.
    fn apply_controlword(&mut self, od: &ObjectDictionary, cw: u16) -> Option<u16> {
        if self.last_cw == Some(cw) {
            return None;
        }
        let delay = self.quirks.transition_delay_ms / 1000.0;
        if self.since_transition_s + 1e-9 < delay {
            if self.quirks.early_command == EarlyCommand::Ignore {
                self.last_cw = Some(cw);
            }
            return None;
        }
        // Shutdown (transition 2; bits 1, 2 set, 7 clear) is what leaves SWITCH ON DISABLED.
        let leaves = cw & 0x86 == 0x06;
        if self.drive.state() == PowerState::SwitchOnDisabled
            && leaves
            && self.enable_block(od).is_some()
        {
            // Retried every tick: the drive goes on once the gate opens.
            let report = !self.refusal_reported;
            self.refusal_reported = true;
            return self.quirks.enable_refused_emcy.filter(|_| report);
        }
        self.refusal_reported = false;
        self.last_cw = Some(cw);
        self.drive.on_controlword(cw);
        None
    }

    /// The emulated limit switches and index pulses (plant positions, counts).
    pub fn switches(&self) -> &Switches {
        &self.switches
    }

    /// Moves the emulated switches (before a run; plant positions, counts).
    pub fn set_switches(&mut self, switches: Switches) {
        self.switches = switches;
    }

    /// Published position (0x6064) minus the plant's, set by homing (counts).
    pub fn position_offset(&self) -> f64 {
        self.offset
    }

    /// True once a homing has found its home (kept over disable / enable).
    pub fn homed(&self) -> bool {
        self.homed
    }

    /// The plant's truth of the motor torque over the last tick (motor side, N·m).
    pub fn motor_torque_nm(&self) -> f64 {
        let p = self.axis.params();
        let g = p.efficiency * p.ratio();
        if g > 0.0 {
            self.axis.truth().motor_torque_nm / g
        } else {
            0.0
        }
    }

    /// The axis' holding brake is engaged (the plant's truth; no brake is modelled on an EDS
    /// axis yet, so false: disabled, it coasts).
    pub fn brake_engaged(&self) -> bool {
        self.axis.brake_engaged()
    }

    /// The plant's truth: (position counts, velocity counts/s, acceleration counts/s²).
    pub fn truth(&self) -> (f64, f64, f64) {
        let t = self.axis.truth();
        let s = self.axis.state();
        (
            s.theta * self.counts_per_rad,
            s.omega * self.counts_per_rad,
            t.alpha * self.counts_per_rad,
        )
    }

    /// The CiA 402 state machine.
    pub fn cia402(&self) -> &Drive402 {
        &self.drive
    }

    /// One servo period of `dt` s: reads the command objects from `od`, steps the physics,
    /// writes 0x6041, 0x6064, 0x606C (and 0x603F on a fault). Returns the code of a fault
    /// raised in this tick (for an EMCY). RT-safe.
    pub fn tick(&mut self, od: &mut ObjectDictionary, dt: f64) -> Option<u16> {
        let dt = if dt.is_finite() {
            dt.clamp(0.0, 0.1)
        } else {
            0.0
        };
        let cw = od.get_u16(0x6040, 0).unwrap_or(0);
        let mut fault = self.apply_controlword(od, cw);
        // STO low with the power stage on: the drive faults (torque is off at once).
        let sto_low = self.sto_low(od);
        if sto_low {
            let code = self.quirks.sto.map_or(DEFAULT_STO_EMCY, |s| s.emcy_code);
            if !matches!(
                self.drive.state(),
                PowerState::SwitchOnDisabled
                    | PowerState::NotReadyToSwitchOn
                    | PowerState::FaultReactionActive
                    | PowerState::Fault
            ) {
                self.drive.on_fault(code);
                let _ = od.set_value(0x603F, 0, Value::U16(code));
                fault = Some(code);
            }
        }
        let (plant_pos, vel, _) = self.truth();
        // Positions below are the published ones (0x6064's), shifted from the plant's by homing.
        let pos = plant_pos + self.offset;
        let g = |i, s| get_f64(od, i, s);
        // Objects in position units (or units/s, units/s²), as counts (/s, /s²).
        let u = user_units_per_count(od);
        let gc = |i, s| get_f64(od, i, s).map(|v| v / u);
        let acceleration = gc(0x6083, 0).unwrap_or(0.0);
        let lim = Limits {
            velocity: gc(0x6081, 0).unwrap_or(0.0),
            acceleration,
            // A file without 0x6084 (Technosoft) decelerates with 0x6083.
            deceleration: gc(0x6084, 0).filter(|d| *d > 0.0).unwrap_or(acceleration),
        };
        // Motor rated torque, N·m.
        let rated = g(0x6076, 0)
            .filter(|r| *r > 0.0)
            .map_or(DEFAULT_RATED_TORQUE_NM, |r| r / 1000.0);
        // 0x6086: the ramp shape of PP and PV (a type not modelled is refused at the write).
        let shape = g(0x6086, 0)
            .and_then(|t| RampShape::from_profile_type(t as i64))
            .unwrap_or_default();
        self.pp.shape = shape;
        self.pv.shape = shape;
        let mode = match od.get_value_any(0x6061, 0) {
            Ok(Value::I8(m)) => m,
            _ => 0,
        };
        let mut bits = 0u16;
        if sto_low {
            bits |= SW_WARNING;
        }
        let fe_code = self
            .quirks
            .following_error_emcy
            .unwrap_or(FOLLOWING_ERROR_CODE);
        let motion = self.drive.motion();
        let following = motion == Motion::Follow;
        if following && (!self.was_following || mode != self.last_mode) {
            // Bumpless: the generators start where the axis is (on enable and on a mode
            // change while enabled).
            self.pp = ProfilePosition::at(pos);
            self.pp.reference.vel = vel;
            self.pv = ProfileVelocity::at(pos);
            self.pv.reference.vel = vel;
            self.ip = Interpolated::at(pos, gc(0x60C1, 1));
            self.ip.reference.vel = vel;
            self.homing = Homing::at(plant_pos);
            self.homing.reference.vel = vel;
            if !self.was_following {
                self.torque = 0.0;
            }
            self.following_s = 0.0;
            self.following_error = false;
        }
        self.was_following = following;
        self.last_mode = mode;
        let mut torque_mode = false;
        let reference = match motion {
            Motion::Follow => match mode {
                1 => {
                    let target = gc(0x607A, 0).unwrap_or(pos);
                    let window = window(od, 0x6067).map_or(f64::INFINITY, |w| w / u);
                    let wtime = g(0x6068, 0).unwrap_or(0.0) / 1000.0;
                    // A drive that needs homing first takes no set-point before it.
                    let pp_cw = if self.quirks.homing_required_for_pp && !self.homed {
                        cw & !CW_NEW_SET_POINT
                    } else {
                        cw
                    };
                    bits |= self.pp.tick(pp_cw, target, &lim, pos, window, wtime, dt);
                    self.pp.reference
                }
                3 => {
                    let lim = Limits {
                        velocity: 0.0,
                        ..lim
                    };
                    let target = gc(0x60FF, 0).unwrap_or(0.0);
                    let window = gc(0x606D, 0).unwrap_or(f64::INFINITY);
                    let wtime = g(0x606E, 0).unwrap_or(0.0) / 1000.0;
                    let zero = gc(0x606F, 0).unwrap_or(0.0);
                    bits |= self.pv.tick(cw, target, &lim, vel, window, wtime, zero, dt);
                    self.pv.reference
                }
                8 => {
                    let t = gc(0x607A, 0).unwrap_or(pos);
                    let r = self.pp.reference;
                    let v = if dt > 0.0 { (t - r.pos) / dt } else { 0.0 };
                    self.pp.reference = Reference {
                        pos: t,
                        vel: v,
                        acc: 0.0,
                    };
                    self.pp.reference
                }
                7 => {
                    let setpoint = gc(0x60C1, 1).unwrap_or(pos);
                    bits |= self.ip.tick(cw, setpoint, ip_period_s(od), &lim, dt);
                    self.ip.reference
                }
                9 => {
                    let mut r = self.pv.reference;
                    r.vel = gc(0x60FF, 0).unwrap_or(0.0);
                    r.pos += r.vel * dt;
                    r.acc = 0.0;
                    self.pv.reference = r;
                    r
                }
                4 => {
                    torque_mode = true;
                    let halted = cw & CW_HALT != 0;
                    let max = g(0x6072, 0).filter(|m| *m > 0.0).unwrap_or(f64::INFINITY);
                    let goal = if halted {
                        0.0
                    } else {
                        g(0x6071, 0).unwrap_or(0.0).clamp(-max, max)
                    };
                    // 0x6087 = 0: no slope limit (a step).
                    let step = g(0x6087, 0)
                        .filter(|s| *s > 0.0)
                        .map_or(f64::INFINITY, |s| s * dt);
                    self.torque += (goal - self.torque).clamp(-step, step);
                    if self.torque == goal {
                        bits |= SW_TARGET_REACHED;
                    }
                    Reference { pos, vel, acc: 0.0 }
                }
                10 => {
                    // Cyclic synchronous torque: 0x6071 plus the torque offset 0x60B2 each
                    // servo period, clamped to 0x6072, no slope (the master's cycle ramps).
                    torque_mode = true;
                    let max = g(0x6072, 0).filter(|m| *m > 0.0).unwrap_or(f64::INFINITY);
                    self.torque = (g(0x6071, 0).unwrap_or(0.0) + g(0x60B2, 0).unwrap_or(0.0))
                        .clamp(-max, max);
                    Reference { pos, vel, acc: 0.0 }
                }
                6 => {
                    let hp = HomingParams {
                        method: g(0x6098, 0).unwrap_or(0.0) as i8,
                        fast: gc(0x6099, 1).unwrap_or(0.0),
                        slow: gc(0x6099, 2).unwrap_or(0.0),
                        acceleration: gc(0x609A, 0)
                            .filter(|a| *a > 0.0)
                            .or((acceleration > 0.0).then_some(acceleration))
                            .unwrap_or(DEFAULT_HOMING_ACCEL),
                    };
                    let (b, found) = self.homing.tick(cw, &hp, &self.switches, plant_pos, dt);
                    bits |= b;
                    if let Some(home) = found {
                        // 0x6064 reads the home offset at the home position.
                        self.offset = gc(0x607C, 0).unwrap_or(0.0) - home;
                        self.homed = true;
                    }
                    let r = self.homing.reference;
                    Reference {
                        pos: r.pos + self.offset,
                        ..r
                    }
                }
                // No mode or one without a generator: hold where the axis is.
                _ => Reference {
                    pos,
                    ..Reference::default()
                },
            },
            Motion::Stop(ramp) => {
                if !self.stopping {
                    self.stop = Reference { pos, vel, acc: 0.0 };
                    self.stopping = true;
                }
                let dec = match ramp {
                    StopRamp::QuickStop => gc(0x6085, 0)
                        .filter(|d| *d > 0.0)
                        .unwrap_or(DEFAULT_QUICK_STOP_DECEL),
                    _ => lim.deceleration.max(1.0),
                };
                let v0 = self.stop.vel;
                let dv = (-v0).clamp(-dec * dt, dec * dt);
                self.stop.pos += (v0 + 0.5 * dv) * dt;
                self.stop.vel = v0 + dv;
                self.stop.acc = if dt > 0.0 { dv / dt } else { 0.0 };
                if self.stop.vel == 0.0 && vel.abs() < 0.01 * self.counts_per_rad {
                    self.drive.stop_done();
                    self.stop.acc = 0.0;
                }
                self.stop
            }
            Motion::Hold => {
                if !self.stopping {
                    self.stop = Reference {
                        pos,
                        ..Reference::default()
                    };
                    self.stopping = true;
                }
                self.stop.vel = 0.0;
                self.stop.acc = 0.0;
                self.stop
            }
            Motion::Off => Reference {
                pos,
                ..Reference::default()
            },
        };
        // Following error (PP, CSP): 0x6065 window for 0x6066 ms.
        if following && matches!(mode, 1 | 7 | 8) {
            let window = window(od, 0x6065).map(|w| w / u);
            let time = g(0x6066, 0).unwrap_or(0.0) / 1000.0;
            if let Some(w) = window {
                if (reference.pos - pos).abs() > w {
                    self.following_s += dt;
                    if self.following_s + 1e-9 >= time {
                        self.following_error = true;
                        self.drive.on_fault(fe_code);
                        fault = Some(fe_code);
                        let _ = od.set_value(0x603F, 0, Value::U16(fe_code));
                    }
                } else {
                    self.following_s = 0.0;
                }
            }
        }
        if self.following_error {
            bits |= SW_FOLLOWING_ERROR;
        }
        if !matches!(motion, Motion::Stop(_) | Motion::Hold) {
            self.stopping = false;
        }
        // STO low: the power stage is off at once, the motor coasts.
        let current = if matches!(motion, Motion::Off) || sto_low {
            self.integral = 0.0;
            0.0
        } else if torque_mode && following {
            // Profile torque: the motor torque itself, no position loop.
            self.integral = 0.0;
            let kt = self.axis.params().kt_nm_per_a;
            if kt > 0.0 {
                rated * self.torque / 1000.0 / kt
            } else {
                0.0
            }
        } else {
            self.servo_current(&reference, dt)
        };
        let _ = self.axis.step(dt, current, 0.0);
        let (plant_pos, vel, _) = self.truth();
        let pos = plant_pos + self.offset;
        if cw & CW_HALT != 0 && following && !matches!(mode, 1 | 3 | 4 | 6) {
            bits &= !SW_TARGET_REACHED;
        }
        let state = self.drive.state();
        if state == self.last_state {
            self.since_transition_s += dt;
        } else {
            self.last_state = state;
            self.since_transition_s = 0.0;
        }
        let sw = self.drive.statusword(bits);
        let _ = od.set_value(0x6041, 0, Value::U16(sw));
        // 0x6063 in increments, 0x6064 / 0x606C in position units (CiA 402 factor group).
        put_int(od, 0x6064, pos * u);
        put_int(od, 0x6063, pos);
        put_int(od, 0x606C, vel * u);
        if self.torque_published || !matches!(motion, Motion::Off) {
            self.torque_published = true;
            put_int(od, 0x6077, 1000.0 * self.motor_torque_nm() / rated);
        }
        // Digital inputs (CiA 402): bit 0 negative, bit 1 positive limit switch, 2 home switch.
        if let Ok(Value::U32(di)) = od.get_value_any(0x60FD, 0) {
            let bits = u32::from(self.switches.negative(plant_pos))
                | u32::from(self.switches.positive(plant_pos)) << 1
                | u32::from(self.switches.home(plant_pos)) << 2;
            let _ = od.set_value(0x60FD, 0, Value::U32((di & !7) | bits));
        }
        fault
    }

    /// Torque feedforward J·a plus PD on the reference (joint side), as a motor current.
    fn servo_current(&mut self, r: &Reference, dt: f64) -> f64 {
        let j = self.axis.inertia();
        let s = self.axis.state();
        let k = self.counts_per_rad;
        let (kp, kd, ki) = (j * 2500.0, j * 100.0, j * 25_000.0);
        let e = (r.pos - self.offset) / k - s.theta;
        // Bounded so that a long block (an end of travel, a stall) does not wind it up.
        self.integral = (self.integral + e * dt).clamp(-0.01, 0.01);
        let tau = j * r.acc / k + kp * e + ki * self.integral + kd * (r.vel / k - s.omega);
        let p = self.axis.params();
        let gain = p.efficiency * p.ratio() * p.kt_nm_per_a;
        if gain > 0.0 && tau.is_finite() {
            tau / gain
        } else {
            0.0
        }
    }
}
