//! The CiA 402 side of an EDS node: the power state machine of rig-cia402 on 0x6040 / 0x6041,
//! an own rig-physics axis (no gravity, no end stops: a motor on its load) and a servo loop
//! following the mode's reference: profile position and profile velocity
//! ([`crate::profile_modes`]), homing against emulated limit switches and index pulses
//! ([`crate::homing`]), CSP and CSV; profile torque (0x6071 ramped with 0x6087) drives the
//! motor current directly; quick stop, halt and following error. Sans I/O, RT-safe
//! ([`EdsAxis::tick`] neither allocates nor blocks).
//!
//! Units: position units are encoder counts of the motor, `0x608F:1` per motor revolution
//! (4096 if the file has no 0x608F or it is 0); velocities counts/s, accelerations counts/s².
//! Torques per mille of 0x6076 (mN·m; [`DEFAULT_RATED_TORQUE_NM`] without it). After homing,
//! 0x6064 / 0x6063 read 0x607C at the home position (the plant's position shifted by a
//! constant). The feed constant / gear objects 0x6091 / 0x6092 are stored, not applied.

use rig_canopen::od::{ObjectDictionary, Value};
use rig_cia402::{Drive402, DriveConfig, Motion, StopRamp};
use rig_physics::{Axis, AxisParams, AxisState};

use crate::homing::{Homing, HomingParams, Switches};
use crate::profile_modes::{
    Limits, ProfilePosition, ProfileVelocity, Reference, CW_HALT, SW_TARGET_REACHED,
};

/// Counts per motor revolution without a usable 0x608F:1.
pub const DEFAULT_COUNTS_PER_REV: f64 = 4096.0;
/// EMCY / 0x603F code of a following error (CiA 402).
pub const FOLLOWING_ERROR_CODE: u16 = 0x8611;
/// Statusword bit 13: following error (PP, CSP).
pub const SW_FOLLOWING_ERROR: u16 = 1 << 13;
/// Quick-stop deceleration used when 0x6085 is missing or 0 (counts/s²).
pub const DEFAULT_QUICK_STOP_DECEL: f64 = 100_000.0;
/// Homing acceleration used when 0x609A and 0x6083 are missing or 0 (counts/s²).
pub const DEFAULT_HOMING_ACCEL: f64 = 10_000.0;
/// Motor rated torque used when 0x6076 is missing or 0 (N·m).
pub const DEFAULT_RATED_TORQUE_NM: f64 = 0.1;

/// The axis behind one EDS node.
#[derive(Debug, Clone)]
pub struct EdsAxis {
    drive: Drive402,
    axis: Axis,
    pp: ProfilePosition,
    pv: ProfileVelocity,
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
        })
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
        if self.last_cw != Some(cw) {
            self.last_cw = Some(cw);
            self.drive.on_controlword(cw);
        }
        let (plant_pos, vel, _) = self.truth();
        // Positions below are the published ones (0x6064's), shifted from the plant's by homing.
        let pos = plant_pos + self.offset;
        let g = |i, s| get_f64(od, i, s);
        let acceleration = g(0x6083, 0).unwrap_or(0.0);
        let lim = Limits {
            velocity: g(0x6081, 0).unwrap_or(0.0),
            acceleration,
            // A file without 0x6084 (Technosoft) decelerates with 0x6083.
            deceleration: g(0x6084, 0).filter(|d| *d > 0.0).unwrap_or(acceleration),
        };
        // Motor rated torque, N·m.
        let rated = g(0x6076, 0)
            .filter(|r| *r > 0.0)
            .map_or(DEFAULT_RATED_TORQUE_NM, |r| r / 1000.0);
        let mode = match od.get_value_any(0x6061, 0) {
            Ok(Value::I8(m)) => m,
            _ => 0,
        };
        let mut bits = 0u16;
        let mut fault = None;
        let motion = self.drive.motion();
        let following = motion == Motion::Follow;
        if following && (!self.was_following || mode != self.last_mode) {
            // Bumpless: the generators start where the axis is (on enable and on a mode
            // change while enabled).
            self.pp = ProfilePosition::at(pos);
            self.pp.reference.vel = vel;
            self.pv = ProfileVelocity::at(pos);
            self.pv.reference.vel = vel;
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
                    let target = g(0x607A, 0).unwrap_or(pos);
                    let window = window(od, 0x6067).unwrap_or(f64::INFINITY);
                    let wtime = g(0x6068, 0).unwrap_or(0.0) / 1000.0;
                    bits |= self.pp.tick(cw, target, &lim, pos, window, wtime, dt);
                    self.pp.reference
                }
                3 => {
                    let lim = Limits {
                        velocity: 0.0,
                        ..lim
                    };
                    let target = g(0x60FF, 0).unwrap_or(0.0);
                    let window = g(0x606D, 0).unwrap_or(f64::INFINITY);
                    let wtime = g(0x606E, 0).unwrap_or(0.0) / 1000.0;
                    let zero = g(0x606F, 0).unwrap_or(0.0);
                    bits |= self.pv.tick(cw, target, &lim, vel, window, wtime, zero, dt);
                    self.pv.reference
                }
                8 => {
                    let t = g(0x607A, 0).unwrap_or(pos);
                    let r = self.pp.reference;
                    let v = if dt > 0.0 { (t - r.pos) / dt } else { 0.0 };
                    self.pp.reference = Reference {
                        pos: t,
                        vel: v,
                        acc: 0.0,
                    };
                    self.pp.reference
                }
                9 => {
                    let mut r = self.pv.reference;
                    r.vel = g(0x60FF, 0).unwrap_or(0.0);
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
                6 => {
                    let hp = HomingParams {
                        method: g(0x6098, 0).unwrap_or(0.0) as i8,
                        fast: g(0x6099, 1).unwrap_or(0.0),
                        slow: g(0x6099, 2).unwrap_or(0.0),
                        acceleration: g(0x609A, 0)
                            .filter(|a| *a > 0.0)
                            .or((acceleration > 0.0).then_some(acceleration))
                            .unwrap_or(DEFAULT_HOMING_ACCEL),
                    };
                    let (b, found) = self.homing.tick(cw, &hp, &self.switches, plant_pos, dt);
                    bits |= b;
                    if let Some(home) = found {
                        // 0x6064 reads the home offset at the home position.
                        self.offset = g(0x607C, 0).unwrap_or(0.0) - home;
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
                    StopRamp::QuickStop => g(0x6085, 0)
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
        if following && matches!(mode, 1 | 8) {
            let window = window(od, 0x6065);
            let time = g(0x6066, 0).unwrap_or(0.0) / 1000.0;
            if let Some(w) = window {
                if (reference.pos - pos).abs() > w {
                    self.following_s += dt;
                    if self.following_s + 1e-9 >= time {
                        self.following_error = true;
                        self.drive.on_fault(FOLLOWING_ERROR_CODE);
                        fault = Some(FOLLOWING_ERROR_CODE);
                        let _ = od.set_value(0x603F, 0, Value::U16(FOLLOWING_ERROR_CODE));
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
        let current = if matches!(motion, Motion::Off) {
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
        let sw = self.drive.statusword(bits);
        let _ = od.set_value(0x6041, 0, Value::U16(sw));
        put_int(od, 0x6064, pos);
        put_int(od, 0x6063, pos);
        put_int(od, 0x606C, vel);
        if self.torque_published || !matches!(motion, Motion::Off) {
            self.torque_published = true;
            put_int(od, 0x6077, 1000.0 * self.motor_torque_nm() / rated);
        }
        // Digital inputs (CiA 402): bit 0 negative, bit 1 positive limit switch.
        if let Ok(Value::U32(di)) = od.get_value_any(0x60FD, 0) {
            let bits = u32::from(self.switches.negative(plant_pos))
                | u32::from(self.switches.positive(plant_pos)) << 1;
            let _ = od.set_value(0x60FD, 0, Value::U32((di & !3) | bits));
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
