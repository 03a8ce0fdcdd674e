//! CiA 402 profile position and profile velocity set-point generators (sans I/O, unit-agnostic:
//! positions in position units, velocities per second). Each tick turns the mode's objects
//! (target, profile velocity / acceleration / deceleration, windows) and the controlword bits
//! into a reference (position, velocity, acceleration) that a drive's servo loop follows, and
//! the mode-specific statusword bits.
//!
//! Profile position: a trapezoid computed online from the reference's own state, so that a
//! "change set immediately" target (controlword bit 5) blends from the current motion and a
//! halt (bit 8) brakes with the deceleration. Set-point handshake: a rising edge of bit 4 takes
//! 0x607A (relative to the last target with bit 6) and raises statusword bit 12 until bit 4
//! falls; without bit 5 a new set-point waits until the running one is reached (one buffered).
//! Target reached (bit 10): the actual position within 0x6067 of the target for 0x6068 ms.
//!
//! Profile velocity: the reference ramps to 0x60FF with 0x6083 / 0x6084; target reached (bit 10)
//! when the actual velocity is within 0x606D of the target for 0x606E ms; speed zero (bit 12)
//! when |actual| <= 0x606F. Halt ramps to zero with 0x6084.
//!
//! Both ramp linearly or along sin² ([`RampShape`], 0x6086): a sin² move is planned from the
//! reference's state (ramp, cruise, ramp) and planned again when the target, halt or the
//! profile changes. All RT-safe (no allocation).

/// Controlword bit 4: new set-point (PP).
pub const CW_NEW_SETPOINT: u16 = 1 << 4;
/// Controlword bit 5: change set immediately (PP).
pub const CW_CHANGE_IMMEDIATELY: u16 = 1 << 5;
/// Controlword bit 6: relative target (PP).
pub const CW_RELATIVE: u16 = 1 << 6;
/// Controlword bit 8: halt.
pub const CW_HALT: u16 = 1 << 8;
/// Statusword bit 10: target reached.
pub const SW_TARGET_REACHED: u16 = 1 << 10;
/// Statusword bit 12: set-point acknowledge (PP) / speed zero (PV).
pub const SW_BIT12: u16 = 1 << 12;

/// The reference a servo loop follows.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Reference {
    /// Position (units).
    pub pos: f64,
    /// Velocity (units/s).
    pub vel: f64,
    /// Acceleration over the last tick (units/s²).
    pub acc: f64,
}

/// Profile parameters (0x6081 / 0x60FF, 0x6083, 0x6084); non-positive values are treated as
/// "no motion" limits (the reference stays put).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Profile velocity 0x6081 (PP; units/s).
    pub velocity: f64,
    /// Profile acceleration 0x6083 (units/s²).
    pub acceleration: f64,
    /// Profile deceleration 0x6084 (units/s²).
    pub deceleration: f64,
}

/// A window check that must hold for a time (0x6067/0x6068, 0x606D/0x606E).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Window {
    held_s: f64,
}

impl Window {
    fn update(&mut self, inside: bool, time_s: f64, dt: f64) -> bool {
        if inside {
            self.held_s += dt;
        } else {
            self.held_s = 0.0;
        }
        inside && self.held_s + 1e-9 >= time_s
    }
}

/// Moves `r` one tick towards a velocity `v_target` with the acceleration limits (speeding up
/// with `acc`, slowing down with `dec`).
pub(crate) fn ramp_velocity(r: &mut Reference, v_target: f64, acc: f64, dec: f64, dt: f64) {
    let v0 = r.vel;
    let speeding_up = v_target.abs() > v0.abs() && v_target * v0 >= 0.0;
    let a = if speeding_up { acc } else { dec }.max(0.0);
    let dv = (v_target - v0).clamp(-a * dt, a * dt);
    let v1 = v0 + dv;
    r.pos += 0.5 * (v0 + v1) * dt;
    r.vel = v1;
    r.acc = if dt > 0.0 { dv / dt } else { 0.0 };
}

/// 0x6086 motion profile type: the shape of the velocity ramps (PP and PV).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum RampShape {
    /// 0: linear ramp (trapezoidal profile), the acceleration steps.
    #[default]
    Linear,
    /// 1: sin² ramp, the velocity follows sin² from one speed to the next: the acceleration
    /// rises from 0 to 0x6083 / 0x6084 at the ramp's middle and back, the jerk is bounded
    /// (at most π·a / T for a ramp of T s, 2·a² / Δv).
    Sin2,
}

impl RampShape {
    /// The shape of a 0x6086 value; `None` for a type not modelled (2 jerk-free, 3
    /// jerk-limited, reserved and manufacturer types).
    pub fn from_profile_type(v: i64) -> Option<Self> {
        match v {
            0 => Some(Self::Linear),
            1 => Some(Self::Sin2),
            _ => None,
        }
    }
}

/// One segment of a sin² plan: the velocity goes from `v0` to `v1` in `t` s along sin²
/// (constant if they are equal), from the position `x0` (along the motion).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Segment {
    x0: f64,
    v0: f64,
    v1: f64,
    t: f64,
}

impl Segment {
    /// A sin² ramp from `v0` to `v1` with peak acceleration `a` (> 0).
    fn ramp(x0: f64, v0: f64, v1: f64, a: f64) -> Self {
        let t = if a > 0.0 {
            std::f64::consts::PI * (v1 - v0).abs() / (2.0 * a)
        } else {
            0.0
        };
        Self { x0, v0, v1, t }
    }

    fn length(&self) -> f64 {
        0.5 * (self.v0 + self.v1) * self.t
    }

    /// (position, velocity) `tau` s in (clamped to the segment, continued at `v1` after it).
    fn at(&self, tau: f64) -> (f64, f64) {
        let over = (tau - self.t).max(0.0);
        let tau = tau.clamp(0.0, self.t);
        if self.t <= 0.0 {
            return (self.x0 + self.v1 * over, self.v1);
        }
        let dv = self.v1 - self.v0;
        let w = std::f64::consts::PI / self.t;
        let v = self.v0 + 0.5 * dv * (1.0 - (w * tau).cos());
        let x = self.x0 + self.v0 * tau + 0.5 * dv * (tau - (w * tau).sin() / w);
        (x + self.v1 * over, v)
    }
}

/// A sin² move along `dir` from `origin`: up to three segments (ramp, cruise, ramp), then at
/// rest at `end` (or, for a stop, wherever it comes to rest).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Plan {
    origin: f64,
    dir: f64,
    segs: [Segment; 3],
    n: usize,
    elapsed: f64,
    /// The position the plan ends at exactly (a move to a target), if any.
    end: Option<f64>,
    /// The plan only brakes a motion away from the target: plan again after it.
    replan: bool,
    /// What it was planned for: (target, halted, velocity, acceleration, deceleration).
    key: (f64, bool, f64, f64, f64),
}

impl Plan {
    fn duration(&self) -> f64 {
        self.segs[..self.n].iter().map(|s| s.t).sum()
    }

    /// A stop from `vel` with the peak deceleration `dec`.
    fn stop(pos: f64, vel: f64, dec: f64) -> Self {
        let dir = if vel < 0.0 { -1.0 } else { 1.0 };
        let mut p = Self {
            origin: pos,
            dir,
            n: 1,
            ..Self::default()
        };
        p.segs[0] = Segment::ramp(0.0, vel.abs(), 0.0, dec.max(1e-9));
        p
    }

    /// From (`pos`, `vel`) to rest at `target` with the profile velocity and the peak
    /// acceleration / deceleration of `lim`.
    fn to(pos: f64, vel: f64, target: f64, lim: &Limits) -> Self {
        let (a, d) = (lim.acceleration.max(1e-9), lim.deceleration.max(1e-9));
        let pi = std::f64::consts::PI;
        let dist = (target - pos).abs();
        let dir = if target < pos { -1.0 } else { 1.0 };
        let u0 = vel * dir;
        let mut p = Self {
            origin: pos,
            dir,
            end: Some(target),
            ..Self::default()
        };
        if u0 < 0.0 {
            // Moving away: brake first, then plan again.
            p = Self::stop(pos, vel, d);
            p.replan = true;
            return p;
        }
        if pi * u0 * u0 / (4.0 * d) >= dist {
            // Too fast to stop at the peak deceleration: the one sin² stop that ends there.
            let t = if u0 > 0.0 { 2.0 * dist / u0 } else { 0.0 };
            p.segs[0] = Segment {
                x0: 0.0,
                v0: u0,
                v1: 0.0,
                t,
            };
            p.n = 1;
            return p;
        }
        let reach = ((4.0 * dist / pi + u0 * u0 / a) / (1.0 / a + 1.0 / d)).sqrt();
        let vp = reach.min(lim.velocity.max(0.0));
        let first = if vp >= u0 {
            Segment::ramp(0.0, u0, vp, a)
        } else {
            Segment::ramp(0.0, u0, vp, d)
        };
        let mut last = Segment::ramp(0.0, vp, 0.0, d);
        let cruise_len = (dist - first.length() - last.length()).max(0.0);
        let cruise = Segment {
            x0: first.length(),
            v0: vp,
            v1: vp,
            t: if vp > 0.0 { cruise_len / vp } else { 0.0 },
        };
        last.x0 = cruise.x0 + cruise_len;
        p.segs = [first, cruise, last];
        p.n = 3;
        p
    }

    /// Advances by `dt`: the new (position, velocity) and whether the plan is over.
    fn step(&mut self, dt: f64) -> (f64, f64, bool) {
        self.elapsed += dt;
        let mut tau = self.elapsed;
        let n = self.n.clamp(1, 3);
        let mut seg = self.segs[n - 1];
        for (i, s) in self.segs[..n].iter().enumerate() {
            if tau <= s.t || i == n - 1 {
                seg = *s;
                break;
            }
            tau -= s.t;
        }
        let done = self.elapsed >= self.duration();
        // Past the last segment it goes on at its end velocity (a velocity ramp's target).
        let (x, v) = seg.at(tau);
        match (done, self.end) {
            (true, Some(e)) => (e, 0.0, true),
            _ => (self.origin + self.dir * x, self.dir * v, done),
        }
    }
}

/// Sets `r` to the new (position, velocity), the acceleration the mean over the tick.
fn advance(r: &mut Reference, pos: f64, vel: f64, dt: f64) {
    r.acc = if dt > 0.0 { (vel - r.vel) / dt } else { 0.0 };
    r.pos = pos;
    r.vel = vel;
}

/// Profile position generator.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ProfilePosition {
    /// The reference.
    pub reference: Reference,
    /// The ramp shape (0x6086), read at each tick.
    pub shape: RampShape,
    plan: Option<Plan>,
    target: Option<f64>,
    buffered: Option<f64>,
    last_cw: u16,
    ack: bool,
    window: Window,
}

impl ProfilePosition {
    /// A generator at rest at `pos` with no target.
    pub fn at(pos: f64) -> Self {
        Self {
            reference: Reference {
                pos,
                ..Reference::default()
            },
            ..Self::default()
        }
    }

    /// The target in force.
    pub fn target(&self) -> Option<f64> {
        self.target
    }

    /// One tick of `dt` s: `cw` the controlword, `target` 0x607A, `actual` 0x6064,
    /// `window` / `window_time_s` 0x6067 / 0x6068. Returns the statusword bits 10 and 12.
    /// RT-safe.
    #[allow(clippy::too_many_arguments)]
    pub fn tick(
        &mut self,
        cw: u16,
        target: f64,
        lim: &Limits,
        actual: f64,
        window: f64,
        window_time_s: f64,
        dt: f64,
    ) -> u16 {
        let rising = cw & CW_NEW_SETPOINT != 0 && self.last_cw & CW_NEW_SETPOINT == 0;
        self.last_cw = cw;
        if cw & CW_NEW_SETPOINT == 0 {
            self.ack = false;
        }
        if rising {
            let base = self.buffered.or(self.target).unwrap_or(self.reference.pos);
            let t = if cw & CW_RELATIVE != 0 {
                base + target
            } else {
                target
            };
            let running = self
                .target
                .is_some_and(|p| (p - self.reference.pos).abs() > 0.0)
                || self.reference.vel != 0.0;
            if cw & CW_CHANGE_IMMEDIATELY != 0 || !running {
                self.target = Some(t);
                self.buffered = None;
            } else {
                self.buffered = Some(t);
            }
            self.ack = true;
        }
        let r = &mut self.reference;
        if self.shape == RampShape::Sin2 {
            let halted = cw & CW_HALT != 0;
            let goal = self.target.filter(|_| !halted);
            let key = (
                goal.unwrap_or(f64::NAN),
                halted,
                lim.velocity,
                lim.acceleration,
                lim.deceleration,
            );
            let stale = match &self.plan {
                // A target, halt or profile change, or the end of a brake before a move.
                Some(p) => {
                    // The target's bits: no target is NaN.
                    p.key.0.to_bits() != key.0.to_bits()
                        || (p.key.1, p.key.2, p.key.3, p.key.4) != (key.1, key.2, key.3, key.4)
                        || (p.replan && p.elapsed >= p.duration())
                }
                None => goal.is_some_and(|t| t != r.pos || r.vel != 0.0) || r.vel != 0.0,
            };
            if stale {
                let mut p = match goal {
                    Some(t) => Plan::to(r.pos, r.vel, t, lim),
                    None => Plan::stop(r.pos, r.vel, lim.deceleration),
                };
                p.key = key;
                self.plan = Some(p);
            }
            if let Some(p) = self.plan.as_mut() {
                let (x, v, done) = p.step(dt);
                advance(r, x, v, dt);
                if done && !p.replan {
                    r.vel = 0.0;
                }
            } else {
                r.acc = 0.0;
            }
            if let Some(t) = goal {
                if r.pos == t && r.vel == 0.0 {
                    if let Some(b) = self.buffered.take() {
                        self.target = Some(b);
                    }
                }
            }
        } else if cw & CW_HALT != 0 {
            self.plan = None;
            ramp_velocity(r, 0.0, lim.acceleration, lim.deceleration, dt);
        } else if let Some(t) = self.target {
            self.plan = None;
            let rem = t - r.pos;
            let dec = lim.deceleration.max(0.0);
            // Fastest speed from which the deceleration still stops at the target.
            let v_stop = (2.0 * dec * rem.abs()).sqrt();
            let v_cmd = rem.signum() * lim.velocity.max(0.0).min(v_stop);
            ramp_velocity(r, v_cmd, lim.acceleration, lim.deceleration, dt);
            // Arrive exactly: the last step would overshoot, or the reference crawls in.
            let rem_after = t - r.pos;
            if rem_after * rem <= 0.0 || (rem_after.abs() < 1e-9 && r.vel.abs() < dec * dt) {
                let v0 = r.vel;
                r.pos = t;
                r.vel = 0.0;
                r.acc = if dt > 0.0 { -v0 / dt } else { 0.0 };
            }
            if r.pos == t && r.vel == 0.0 {
                if let Some(b) = self.buffered.take() {
                    self.target = Some(b);
                }
            }
        } else {
            r.acc = 0.0;
        }
        let reached = match self.target {
            Some(t) if cw & CW_HALT == 0 => {
                self.reference.pos == t
                    && self
                        .window
                        .update((actual - t).abs() <= window, window_time_s, dt)
            }
            // Halted: reached once at rest (CiA 402: bit 10 = 1 when the halt stopped the axis).
            _ => self.reference.vel == 0.0,
        };
        let mut sw = 0;
        if reached {
            sw |= SW_TARGET_REACHED;
        }
        if self.ack {
            sw |= SW_BIT12;
        }
        sw
    }
}

/// Profile velocity generator.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ProfileVelocity {
    /// The reference.
    pub reference: Reference,
    /// The ramp shape (0x6086), read at each tick.
    pub shape: RampShape,
    plan: Option<Plan>,
    window: Window,
}

impl ProfileVelocity {
    /// A generator at `pos`, at rest.
    pub fn at(pos: f64) -> Self {
        Self {
            reference: Reference {
                pos,
                ..Reference::default()
            },
            ..Self::default()
        }
    }

    /// One tick: `target` 0x60FF, `actual_vel` 0x606C, `window` / `window_time_s` 0x606D /
    /// 0x606E, `zero_threshold` 0x606F. Returns the statusword bits 10 and 12. RT-safe.
    #[allow(clippy::too_many_arguments)]
    pub fn tick(
        &mut self,
        cw: u16,
        target: f64,
        lim: &Limits,
        actual_vel: f64,
        window: f64,
        window_time_s: f64,
        zero_threshold: f64,
        dt: f64,
    ) -> u16 {
        let v = if cw & CW_HALT != 0 { 0.0 } else { target };
        if self.shape == RampShape::Sin2 {
            let r = &mut self.reference;
            let key = (v, false, 0.0, lim.acceleration, lim.deceleration);
            let stale = match &self.plan {
                Some(p) => p.key != key || (p.replan && p.elapsed >= p.duration()),
                None => r.vel != v,
            };
            if stale {
                // Through zero: brake to rest with the deceleration first.
                let (goal, replan) = if r.vel * v < 0.0 {
                    (0.0, true)
                } else {
                    (v, false)
                };
                let speeding_up = goal.abs() > r.vel.abs();
                let a = if speeding_up {
                    lim.acceleration
                } else {
                    lim.deceleration
                };
                let mut p = Plan {
                    origin: r.pos,
                    dir: 1.0,
                    n: 1,
                    replan,
                    key,
                    ..Plan::default()
                };
                p.segs[0] = Segment::ramp(0.0, r.vel, goal, a.max(1e-9));
                self.plan = Some(p);
            }
            if let Some(p) = self.plan.as_mut() {
                let (x, vel, _) = p.step(dt);
                advance(r, x, vel, dt);
            }
        } else {
            self.plan = None;
            ramp_velocity(
                &mut self.reference,
                v,
                lim.acceleration,
                lim.deceleration,
                dt,
            );
        }
        let mut sw = 0;
        if self
            .window
            .update((actual_vel - v).abs() <= window, window_time_s, dt)
        {
            sw |= SW_TARGET_REACHED;
        }
        if actual_vel.abs() <= zero_threshold {
            sw |= SW_BIT12;
        }
        sw
    }
}

/// Controlword bit 4 in interpolated position: enable ip mode.
pub const CW_ENABLE_IP: u16 = 1 << 4;

/// Interpolated position, sub-mode 0 (linear, 0x60C0 = 0): each new set-point 0x60C1:1 starts
/// a straight segment from where the reference is to the set-point, lasting one
/// interpolation period 0x60C2; at its end the reference holds. A master sending set-points
/// once per period thus gets a continuous piecewise-linear path. Bit 4 (enable ip mode) runs
/// it and raises statusword bit 12 (ip mode active); without bit 4 or with halt (bit 8) the
/// reference brakes with the deceleration and holds. RT-safe.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Interpolated {
    /// The reference the servo follows.
    pub reference: Reference,
    /// The set-point the running segment ends at.
    end: f64,
    /// Segment velocity (units/s).
    slope: f64,
    /// The set-point last seen (a change starts a segment).
    last_setpoint: Option<f64>,
}

impl Interpolated {
    /// At rest at `pos`; the current set-point `setpoint` is taken as already reached (a
    /// stale 0x60C1:1 from before the mode change does not move the axis).
    pub fn at(pos: f64, setpoint: Option<f64>) -> Self {
        Self {
            reference: Reference {
                pos,
                ..Reference::default()
            },
            end: pos,
            slope: 0.0,
            last_setpoint: setpoint,
        }
    }

    /// One tick: `setpoint` 0x60C1:1, `period_s` 0x60C2 (s, > 0). Returns statusword bit 12
    /// while interpolating. RT-safe.
    pub fn tick(&mut self, cw: u16, setpoint: f64, period_s: f64, lim: &Limits, dt: f64) -> u16 {
        let active = cw & CW_ENABLE_IP != 0 && cw & CW_HALT == 0;
        let r = &mut self.reference;
        if !active {
            // Not interpolating: brake to rest; a set-point seen meanwhile is not replayed.
            ramp_velocity(r, 0.0, lim.deceleration, lim.deceleration, dt);
            self.end = r.pos;
            self.slope = 0.0;
            self.last_setpoint = Some(setpoint);
            return 0;
        }
        if self.last_setpoint != Some(setpoint) {
            self.last_setpoint = Some(setpoint);
            self.end = setpoint;
            self.slope = if period_s > 0.0 {
                (setpoint - r.pos) / period_s
            } else {
                0.0
            };
        }
        let v0 = r.vel;
        let left = self.end - r.pos;
        let step = self.slope * dt;
        let (pos, vel) = if self.slope == 0.0 || step.abs() >= left.abs() {
            (self.end, 0.0)
        } else {
            (r.pos + step, self.slope)
        };
        // At the segment's end the velocity is that of the next one, if it comes in time.
        let v = if pos == self.end && vel == 0.0 && dt > 0.0 {
            (pos - r.pos) / dt
        } else {
            vel
        };
        r.pos = pos;
        r.vel = v;
        r.acc = if dt > 0.0 { (v - v0) / dt } else { 0.0 };
        SW_BIT12
    }
}

#[cfg(test)]
mod tests;
