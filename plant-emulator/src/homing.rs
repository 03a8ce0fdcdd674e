//! CiA 402 homing (mode 6) against emulated limit switches and encoder index pulses (sans I/O,
//! unit-agnostic like [`crate::profile_modes`]; positions are the plant's, not shifted by a
//! home offset).
//!
//! Methods (0x6098): 1 / 2 negative / positive limit switch then the first index pulse off
//! it; 17 / 18 the same, home on the switch edge; 33 / 34 the next index pulse in the negative
//! / positive direction; 35 and 37 the current position; 3..6 and 19..22 on the home switch
//! (0x60FD bit 2, active between two edges, either of which may be at infinity): 3 / 4 read
//! it as a positive home switch (active above its lower edge) and home on the first index
//! pulse below / above that edge, 5 / 6 as a negative one (active below its upper edge) with
//! the index above / below, 19..22 the same on the edge itself. The side the axis starts on (the switch's state) sets the first
//! direction; the final approach to the edge runs at 0x6099:2 in the method's direction. A
//! search that reaches a limit switch (the method's polarity does not match the switch) ends
//! in a homing error. 7..14 and 23..30 (CiA 402-2's figures) read it as a cam: 7 / 8 home on
//! the index below / above its lower edge, 9 / 10 below / above its upper edge, first moving
//! positive and reversing at the positive limit switch; 11 / 12 above / below the upper
//! edge, 13 / 14 above / below the lower edge, first moving negative and reversing at the
//! negative limit switch; 23..30 the same on the edge itself. The edge counts when it is
//! crossed in the direction the figure ends with (7, 9, 12, 14: negative); crossed the other
//! way, the drive reverses; starting on the switch, it first moves towards that edge. A
//! second limit switch, or an index search that reaches one, is a homing error. Any other
//! method (15, 16, 31, 32, ...) ends at once with a homing error (statusword bit 13). The
//! search for a switch runs at 0x6099:1, the search for the edge and the index (and the
//! return to the home found) at 0x6099:2, ramped with 0x609A; methods 7..14 and 23..30 run
//! at 0x6099:1 until they turn for the final approach to their edge, which counts only when
//! the axis crosses it at 0x6099:2 (within 2 %; else the drive backs off and comes again).
//! A rising edge of controlword bit 4 starts homing, a falling edge or halt (bit 8) interrupts
//! it (the reference decelerates to rest). Statusword: bit 10 target reached (homed and at
//! rest, or interrupted / not started and at rest), bit 12 homing attained, bit 13 homing
//! error. RT-safe (no allocation).

use crate::profile_modes::SW_TARGET_REACHED;
use crate::profile_modes::{ramp_velocity, Reference, CW_HALT, CW_NEW_SETPOINT, SW_BIT12};

/// Statusword bit 13 in homing mode: homing error.
pub const SW_HOMING_ERROR: u16 = 1 << 13;
/// Statusword bit 12 in homing mode: homing attained.
pub const SW_HOMING_ATTAINED: u16 = SW_BIT12;

/// The emulated switches and index pulses of one axis (plant positions).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Switches {
    /// The negative limit switch is active at and below this position.
    pub negative_limit: f64,
    /// The positive limit switch is active at and above this position.
    pub positive_limit: f64,
    /// Index pulses at `index_phase + k * index_period` (one per motor revolution).
    pub index_period: f64,
    /// Position of the index pulse nearest above 0.
    pub index_phase: f64,
    /// The home switch (0x60FD bit 2) is active at and between `home_low` and `home_high`
    /// (either may be infinite: a switch active on one side of one edge).
    pub home_low: f64,
    /// The upper edge of the home switch.
    pub home_high: f64,
}

impl Switches {
    /// Limit switches at ±2 revolutions of the start position, an index a quarter turn in,
    /// a home switch (a cam) active from 1.1 to 1.2 revolutions: none of them where the axis
    /// starts, and every home the methods define lies between the limit switches.
    pub fn for_counts_per_rev(cpr: f64) -> Self {
        Self {
            negative_limit: -2.0 * cpr,
            positive_limit: 2.0 * cpr,
            index_period: cpr,
            index_phase: 0.25 * cpr,
            home_low: 1.1 * cpr,
            home_high: 1.2 * cpr,
        }
    }

    /// True if the home switch is active at `pos`. RT-safe.
    pub fn home(&self, pos: f64) -> bool {
        pos >= self.home_low && pos <= self.home_high
    }

    /// True if the negative limit switch is active at `pos`. RT-safe.
    pub fn negative(&self, pos: f64) -> bool {
        pos <= self.negative_limit
    }

    /// True if the positive limit switch is active at `pos`. RT-safe.
    pub fn positive(&self, pos: f64) -> bool {
        pos >= self.positive_limit
    }

    /// The index pulse passed moving from `from` to `to` in direction `dir` (sign), if any:
    /// the last one passed. RT-safe.
    pub fn index_between(&self, from: f64, to: f64, dir: f64) -> Option<f64> {
        if self.index_period.is_nan() || self.index_period <= 0.0 || (to - from) * dir <= 0.0 {
            return None;
        }
        let k = |p: f64| ((p - self.index_phase) / self.index_period).floor();
        let (kf, kt) = (k(from), k(to));
        if kf == kt {
            return None;
        }
        Some(self.index_phase + self.index_period * kf.max(kt))
    }
}

/// Homing parameters (0x6098, 0x6099:1/2, 0x609A).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomingParams {
    /// 0x6098.
    pub method: i8,
    /// 0x6099:1, speed during the search for a switch (units/s).
    pub fast: f64,
    /// 0x6099:2, speed during the search for zero (units/s).
    pub slow: f64,
    /// 0x609A (units/s²).
    pub acceleration: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
enum Phase {
    /// Not started, or interrupted.
    #[default]
    Idle,
    /// Towards the limit switch of `dir` at the fast speed.
    Search { dir: f64, index: bool },
    /// Off the switch in `dir` at the slow speed until it releases.
    Leave { dir: f64, index: bool },
    /// To the next index pulse in `dir` at the slow speed.
    Index { dir: f64 },
    /// Home-switch methods: at the fast speed in `dir` until the home switch reads `want`.
    Seek {
        dir: f64,
        want: bool,
        approach: f64,
        index: bool,
        edge: f64,
    },
    /// Home-switch methods: at the slow speed in `dir` until the home switch leaves `from`
    /// (at `edge`), then the edge or the next index pulse is home.
    Approach {
        dir: f64,
        from: bool,
        index: bool,
        edge: f64,
    },
    /// Methods 7..14, 23..30: in `dir` until the edge sought (`low` or the upper one) is
    /// crossed in the direction `approach`; a crossing the other way reverses, a limit switch
    /// in the initial direction `initial` reverses once. `slow` on the final approach.
    Sweep {
        dir: f64,
        low: bool,
        approach: f64,
        initial: f64,
        index: bool,
        slow: bool,
        reversed: bool,
    },
    /// Back to the home found, then done.
    Return { home: f64 },
    /// Homing attained.
    Done,
    /// Homing error.
    Error,
}

/// The homing generator.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Homing {
    /// The reference (plant positions).
    pub reference: Reference,
    phase: Phase,
    last_cw: u16,
    prev_actual: Option<f64>,
}

impl Homing {
    /// A generator at rest at `pos`, not started.
    pub fn at(pos: f64) -> Self {
        Self {
            reference: Reference {
                pos,
                ..Reference::default()
            },
            ..Self::default()
        }
    }

    /// True once homing is attained (until the next start).
    pub fn attained(&self) -> bool {
        self.phase == Phase::Done
    }

    /// One tick of `dt` s: `cw` the controlword, `actual` the axis position. Returns the
    /// statusword bits 10, 12, 13 and the home position when it is found in this tick (the
    /// owner maps it to 0x607C). RT-safe.
    pub fn tick(
        &mut self,
        cw: u16,
        p: &HomingParams,
        sw: &Switches,
        actual: f64,
        dt: f64,
    ) -> (u16, Option<f64>) {
        let start = cw & CW_NEW_SETPOINT != 0 && self.last_cw & CW_NEW_SETPOINT == 0;
        let dropped = cw & CW_NEW_SETPOINT == 0 && self.last_cw & CW_NEW_SETPOINT != 0;
        self.last_cw = cw;
        let prev = self.prev_actual.replace(actual).unwrap_or(actual);
        let mut found = None;
        let active = !matches!(self.phase, Phase::Idle | Phase::Done | Phase::Error);
        if start && cw & CW_HALT == 0 {
            self.phase = match p.method {
                1 | 17 => {
                    let index = p.method == 1;
                    if sw.negative(actual) {
                        Phase::Leave { dir: 1.0, index }
                    } else {
                        Phase::Search { dir: -1.0, index }
                    }
                }
                2 | 18 => {
                    let index = p.method == 2;
                    if sw.positive(actual) {
                        Phase::Leave { dir: -1.0, index }
                    } else {
                        Phase::Search { dir: 1.0, index }
                    }
                }
                3..=6 | 19..=22 => {
                    // (approach direction, the switch state the approach starts from):
                    // 3 / 4 positive home switch, home below / above its edge; 5 / 6 negative
                    // home switch, home above / below it; 19..22 the same on the edge.
                    let (approach, from) = match (p.method - 3) % 16 {
                        0 => (-1.0, true),
                        1 => (1.0, false),
                        2 => (1.0, true),
                        _ => (-1.0, false),
                    };
                    let index = p.method <= 6;
                    // A positive home switch's edge is its lower one, a negative one's the upper.
                    let edge = if (p.method - 3) % 16 < 2 {
                        sw.home_low
                    } else {
                        sw.home_high
                    };
                    if sw.home(actual) == from {
                        Phase::Approach {
                            dir: approach,
                            from,
                            index,
                            edge,
                        }
                    } else {
                        Phase::Seek {
                            dir: -approach,
                            want: from,
                            approach,
                            index,
                            edge,
                        }
                    }
                }
                7..=14 | 23..=30 => {
                    // CiA 402-2's figures: (initial direction, the lower edge?, direction of
                    // the last crossing of that edge).
                    let (initial, low, approach) = match (p.method - 7) % 16 {
                        0 => (1.0, true, -1.0),
                        1 => (1.0, true, 1.0),
                        2 => (1.0, false, -1.0),
                        3 => (1.0, false, 1.0),
                        4 => (-1.0, false, 1.0),
                        5 => (-1.0, false, -1.0),
                        6 => (-1.0, true, 1.0),
                        _ => (-1.0, true, -1.0),
                    };
                    let on = sw.home(actual);
                    Phase::Sweep {
                        // On the switch: towards the edge sought.
                        dir: match (on, low) {
                            (true, true) => -1.0,
                            (true, false) => 1.0,
                            _ => initial,
                        },
                        low,
                        approach,
                        initial,
                        index: p.method <= 14,
                        slow: false,
                        reversed: false,
                    }
                }
                33 => Phase::Index { dir: -1.0 },
                34 => Phase::Index { dir: 1.0 },
                35 | 37 => {
                    found = Some(actual);
                    Phase::Done
                }
                _ => Phase::Error,
            };
        } else if active && (dropped || cw & CW_HALT != 0) {
            self.phase = Phase::Idle;
        }
        // The reference runs at no more than the zero-search speed (0x6099:2) and the axis
        // has followed it down (within 2 %).
        let crawling = self.reference.vel.abs() <= p.slow.abs() * (1.0 + 1e-9)
            && dt > 0.0
            && (actual - prev).abs() / dt <= p.slow.abs() * 1.02;
        // Switch and index events from the actual position.
        match self.phase {
            Phase::Search { dir, index } => {
                let on = if dir < 0.0 {
                    sw.negative(actual)
                } else {
                    sw.positive(actual)
                };
                if on {
                    self.phase = Phase::Leave { dir: -dir, index };
                }
            }
            Phase::Leave { dir, index } => {
                // Moving off the switch of the other direction.
                let (on, edge) = if dir > 0.0 {
                    (sw.negative(actual), sw.negative_limit)
                } else {
                    (sw.positive(actual), sw.positive_limit)
                };
                if !on {
                    if index {
                        // An index pulse right at the edge counts from the edge on.
                        self.phase = Phase::Index { dir };
                        if let Some(h) = sw.index_between(edge, actual, dir) {
                            found = Some(h);
                            self.phase = Phase::Return { home: h };
                        }
                    } else {
                        found = Some(edge);
                        self.phase = Phase::Return { home: edge };
                    }
                }
            }
            Phase::Index { dir } => {
                if let Some(h) = sw.index_between(prev, actual, dir) {
                    found = Some(h);
                    self.phase = Phase::Return { home: h };
                }
            }
            Phase::Seek {
                want,
                approach,
                index,
                edge,
                ..
            } if sw.home(actual) == want => {
                self.phase = Phase::Approach {
                    dir: approach,
                    from: want,
                    index,
                    edge,
                };
            }
            Phase::Sweep {
                low,
                approach,
                index,
                ref mut dir,
                ref mut slow,
                ..
            } => {
                let (was, now) = (sw.home(prev), sw.home(actual));
                let moved = (actual - prev).signum();
                if was != now && actual != prev {
                    // Moving up onto the switch or down off it: the lower edge.
                    if ((moved > 0.0) == now) == low {
                        if moved == approach && !crawling {
                            // Crossed faster than the zero search: back off it at the search
                            // speed (room to settle) and come again.
                            *dir = -approach;
                            *slow = false;
                        } else if moved == approach {
                            let edge = if low { sw.home_low } else { sw.home_high };
                            if index {
                                self.phase = Phase::Index { dir: approach };
                                if let Some(h) = sw.index_between(edge, actual, approach) {
                                    found = Some(h);
                                    self.phase = Phase::Return { home: h };
                                }
                            } else {
                                found = Some(edge);
                                self.phase = Phase::Return { home: edge };
                            }
                        } else {
                            // Passed it the other way: back over it in the method's direction,
                            // the final approach.
                            *dir = approach;
                            *slow = true;
                        }
                    }
                }
            }
            Phase::Approach {
                dir,
                from,
                index,
                edge,
            } if sw.home(actual) != from => {
                if index {
                    self.phase = Phase::Index { dir };
                    if let Some(h) = sw.index_between(edge, actual, dir) {
                        found = Some(h);
                        self.phase = Phase::Return { home: h };
                    }
                } else {
                    found = Some(edge);
                    self.phase = Phase::Return { home: edge };
                }
            }
            _ => {}
        }
        let at_limit =
            |dir: f64| (dir < 0.0 && sw.negative(actual)) || (dir > 0.0 && sw.positive(actual));
        match self.phase {
            // A home-switch search that runs into a limit switch has missed its switch.
            Phase::Seek { dir, .. } | Phase::Approach { dir, .. } if at_limit(dir) => {
                self.phase = Phase::Error;
            }
            // Methods 7..14, 23..30 reverse at the limit switch of their initial direction,
            // once; the other one (or the same one again) means the switch was missed.
            Phase::Sweep {
                ref mut dir,
                initial,
                ref mut reversed,
                ..
            } if at_limit(*dir) => {
                if *dir == initial && !*reversed {
                    *dir = -*dir;
                    *reversed = true;
                } else {
                    self.phase = Phase::Error;
                }
            }
            // An index search that reaches a limit switch found no index before it.
            Phase::Index { dir } if at_limit(dir) => {
                self.phase = Phase::Error;
            }
            _ => {}
        }
        let acc = p.acceleration.max(0.0);
        let r = &mut self.reference;
        match self.phase {
            Phase::Search { dir, .. } | Phase::Seek { dir, .. } => {
                ramp_velocity(r, dir * p.fast.abs(), acc, acc, dt)
            }
            Phase::Approach { dir, .. }
            | Phase::Sweep {
                dir, slow: true, ..
            } => ramp_velocity(r, dir * p.slow.abs(), acc, acc, dt),
            Phase::Sweep { dir, .. } => ramp_velocity(r, dir * p.fast.abs(), acc, acc, dt),
            Phase::Leave { dir, .. } | Phase::Index { dir } => {
                ramp_velocity(r, dir * p.slow.abs(), acc, acc, dt)
            }
            Phase::Return { home } => {
                let rem = home - r.pos;
                let v_stop = (2.0 * acc * rem.abs()).sqrt();
                ramp_velocity(r, rem.signum() * p.slow.abs().min(v_stop), acc, acc, dt);
                let after = home - r.pos;
                if after * rem <= 0.0 || (after.abs() < 1e-9 && r.vel.abs() < acc * dt) {
                    let v0 = r.vel;
                    r.pos = home;
                    r.vel = 0.0;
                    r.acc = if dt > 0.0 { -v0 / dt } else { 0.0 };
                    self.phase = Phase::Done;
                }
            }
            Phase::Idle | Phase::Done | Phase::Error => ramp_velocity(r, 0.0, acc, acc, dt),
        }
        let at_rest = self.reference.vel == 0.0;
        let bits = match self.phase {
            Phase::Done if at_rest => SW_HOMING_ATTAINED | SW_TARGET_REACHED,
            Phase::Done => SW_HOMING_ATTAINED,
            Phase::Error if at_rest => SW_HOMING_ERROR | SW_TARGET_REACHED,
            Phase::Error => SW_HOMING_ERROR,
            Phase::Idle if at_rest => SW_TARGET_REACHED,
            _ => 0,
        };
        (bits, found)
    }
}

#[cfg(test)]
mod tests;
