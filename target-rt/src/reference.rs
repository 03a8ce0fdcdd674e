//! Reference trajectories for the joint position loop. Pure functions of time.

use serde::{Deserialize, Serialize};

/// A joint reference: position (rad), velocity (rad/s) at time t.
// Copy on purpose: the cycle reads references without allocating, so no Box for the sweep.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Reference {
    /// Hold a fixed angle.
    Hold {
        /// The angle held (rad).
        theta: f64,
    },
    /// `amplitude * sin(2 pi t / period)` until `hold_after_s`, then hold the value reached.
    Sine {
        /// Peak angle (rad).
        amplitude: f64,
        /// Period of the sine (s).
        period_s: f64,
        /// Run time after which the angle is held (s).
        hold_after_s: f64,
    },
    /// Piecewise constant-velocity sweeps (friction identification): see [`SweepPlan`].
    Sweep(SweepPlan),
}

/// Constant-velocity passes: each accelerates, cruises at its velocity, decelerates, pauses.
/// A pass cruises for `cruise_s` or until it has travelled `max_travel_rad`, whichever is
/// shorter, so fast passes stay inside the joint range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SweepPlan {
    /// Joint velocities (rad/s) of the passes, in order.
    pub velocities: [f64; 16],
    /// Cruise time of each pass (s).
    pub cruise: [f64; 16],
    /// Passes used: the first `count` entries of `velocities` and `cruise` (at most 16).
    pub count: usize,
    /// Ramp time to reach each velocity (s).
    pub ramp_s: f64,
    /// Pause at standstill after each pass (s).
    pub pause_s: f64,
}

/// Where a sweep is at time t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweepPhase {
    /// Index of the current pass (0-based; `count` once all passes are done).
    pub pass: usize,
    /// True while cruising at constant velocity (the samples friction identification uses).
    pub cruising: bool,
    /// Time since the cruise of this pass began (s); negative before it.
    pub since_cruise_start: f64,
    /// The profile's joint velocity at t (rad/s): ramping, cruising, 0 in the pause and after
    /// the last pass.
    pub velocity: f64,
}

impl SweepPlan {
    /// A plan from a list of velocities (at most 16 are used).
    pub fn new(
        velocities: &[f64],
        ramp_s: f64,
        cruise_s: f64,
        pause_s: f64,
        max_travel_rad: f64,
    ) -> Self {
        let mut v = [0.0; 16];
        let mut c = [0.0; 16];
        let count = velocities.len().min(16);
        for i in 0..count {
            v[i] = velocities[i];
            let speed = velocities[i].abs();
            c[i] = if speed > 0.0 && max_travel_rad > 0.0 {
                cruise_s.min((max_travel_rad / speed - ramp_s).max(0.0))
            } else {
                cruise_s
            };
        }
        Self {
            velocities: v,
            cruise: c,
            count,
            ramp_s,
            pause_s,
        }
    }

    fn pass_len(&self, i: usize) -> f64 {
        2.0 * self.ramp_s + self.cruise[i] + self.pause_s
    }

    /// Total duration of all passes (s).
    pub fn duration_s(&self) -> f64 {
        (0..self.count).map(|i| self.pass_len(i)).sum()
    }

    /// The pass at time t and the time into it; `None` after the last pass.
    fn locate(&self, t: f64) -> Option<(usize, f64)> {
        if t < 0.0 {
            return None;
        }
        let mut t0 = 0.0;
        for i in 0..self.count {
            let len = self.pass_len(i);
            if t < t0 + len {
                return Some((i, t - t0));
            }
            t0 += len;
        }
        None
    }

    /// Velocity profile and phase at time t. RT-safe.
    pub fn phase(&self, t: f64) -> SweepPhase {
        let Some((pass, tau)) = self.locate(t) else {
            return SweepPhase {
                pass: self.count,
                cruising: false,
                since_cruise_start: -1.0,
                velocity: 0.0,
            };
        };
        let v = self.velocities[pass];
        let (r, c) = (self.ramp_s, self.cruise[pass]);
        let velocity = if tau < r {
            v * tau / r
        } else if tau < r + c {
            v
        } else if tau < 2.0 * r + c {
            v * (1.0 - (tau - r - c) / r)
        } else {
            0.0
        };
        SweepPhase {
            pass,
            cruising: tau >= r && tau < r + c,
            since_cruise_start: tau - r,
            velocity,
        }
    }

    /// Position reached at time t, integrating the velocity profile exactly. RT-safe.
    pub fn position(&self, t: f64) -> f64 {
        if t <= 0.0 {
            return 0.0;
        }
        let mut x = 0.0;
        let mut t0 = 0.0;
        for i in 0..self.count {
            let v = self.velocities[i];
            let (r, c) = (self.ramp_s, self.cruise[i]);
            let len = self.pass_len(i);
            if t >= t0 + len {
                x += v * (r + c);
                t0 += len;
                continue;
            }
            let tau = t - t0;
            x += if tau < r {
                0.5 * v * tau * tau / r
            } else if tau < r + c {
                0.5 * v * r + v * (tau - r)
            } else if tau < 2.0 * r + c {
                let d = tau - r - c;
                0.5 * v * r + v * c + v * (d - 0.5 * d * d / r)
            } else {
                v * (r + c)
            };
            return x;
        }
        x
    }
}

impl Reference {
    /// Position and velocity at time t. RT-safe.
    pub fn at(&self, t: f64) -> (f64, f64) {
        match *self {
            Reference::Hold { theta } => (theta, 0.0),
            Reference::Sine {
                amplitude,
                period_s,
                hold_after_s,
            } => {
                if period_s <= 0.0 {
                    return (0.0, 0.0);
                }
                let w = 2.0 * std::f64::consts::PI / period_s;
                if t >= hold_after_s {
                    (amplitude * (w * hold_after_s).sin(), 0.0)
                } else {
                    (amplitude * (w * t).sin(), amplitude * w * (w * t).cos())
                }
            }
            Reference::Sweep(ref plan) => (plan.position(t), plan.phase(t).velocity),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sweep_position_is_the_integral_of_its_velocity() {
        let plan = SweepPlan::new(&[0.1, -0.2, 0.05], 0.5, 2.0, 0.3, 10.0);
        let dt = 1e-4;
        let mut x = 0.0;
        let mut t = 0.0;
        while t < plan.duration_s() + 0.5 {
            let v0 = plan.phase(t).velocity;
            let v1 = plan.phase(t + dt).velocity;
            x += 0.5 * (v0 + v1) * dt;
            t += dt;
            assert!((plan.position(t) - x).abs() < 1e-3, "t={t}");
        }
        let expected = 0.1 * 2.5 - 0.2 * 2.5 + 0.05 * 2.5;
        assert!((plan.position(100.0) - expected).abs() < 1e-9);
    }

    #[test]
    fn sweep_reports_cruise_phases() {
        let plan = SweepPlan::new(&[0.1], 0.5, 2.0, 0.3, 10.0);
        assert!(!plan.phase(0.2).cruising);
        let p = plan.phase(1.0);
        assert!(p.cruising && (p.velocity - 0.1).abs() < 1e-12);
        assert!(!plan.phase(2.8).cruising);
        assert_eq!(plan.phase(10.0).pass, 1);
    }

    #[test]
    fn fast_passes_are_travel_limited() {
        let plan = SweepPlan::new(&[0.8, -0.8], 0.2, 5.0, 0.1, 0.4);
        // 0.4 rad at 0.8 rad/s: 0.5 s minus the ramp's share.
        assert!((plan.cruise[0] - 0.3).abs() < 1e-12);
        let end = plan.duration_s();
        assert!(plan.position(end).abs() < 1e-12, "passes cancel out");
        let peak = plan.position(plan.pass_len(0));
        assert!((peak - 0.8 * 0.5).abs() < 1e-12);
    }

    #[test]
    fn sine_holds_after_its_time() {
        let r = Reference::Sine {
            amplitude: 0.25,
            period_s: 20.0,
            hold_after_s: 5.0,
        };
        assert!((r.at(5.0).0 - 0.25).abs() < 1e-12);
        assert_eq!(r.at(7.0), (r.at(5.0).0, 0.0));
        assert!((r.at(0.0).1 - 0.25 * 2.0 * std::f64::consts::PI / 20.0).abs() < 1e-12);
    }
}
