//! Reference trajectories for the joint position loop. Pure functions of time.

use serde::{Deserialize, Serialize};

/// A joint reference: position (rad), velocity (rad/s) at time t.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Reference {
    /// Hold a fixed angle.
    Hold { theta: f64 },
    /// `amplitude * sin(2 pi t / period)` until `hold_after_s`, then hold the value reached.
    Sine {
        amplitude: f64,
        period_s: f64,
        hold_after_s: f64,
    },
    /// Piecewise constant-velocity sweeps (friction identification): see [`SweepPlan`].
    Sweep(SweepPlan),
}

/// One constant-velocity pass: accelerate, cruise at `velocity` for `cruise_s`, decelerate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SweepPlan {
    /// Joint velocities (rad/s) of the passes, in order; a zero ends the list.
    pub velocities: [f64; 16],
    pub count: usize,
    /// Ramp time to reach each velocity (s).
    pub ramp_s: f64,
    /// Constant-velocity time of each pass (s).
    pub cruise_s: f64,
    /// Pause at standstill between passes (s).
    pub pause_s: f64,
}

/// Where a sweep is at time t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SweepPhase {
    pub pass: usize,
    /// True while cruising at constant velocity (the samples friction identification uses).
    pub cruising: bool,
    pub velocity: f64,
}

impl SweepPlan {
    /// A plan from a list of velocities (at most 16 are used).
    pub fn new(velocities: &[f64], ramp_s: f64, cruise_s: f64, pause_s: f64) -> Self {
        let mut v = [0.0; 16];
        let count = velocities.len().min(16);
        v[..count].copy_from_slice(&velocities[..count]);
        Self {
            velocities: v,
            count,
            ramp_s,
            cruise_s,
            pause_s,
        }
    }

    fn pass_len(&self) -> f64 {
        2.0 * self.ramp_s + self.cruise_s + self.pause_s
    }

    /// Total duration of all passes (s).
    pub fn duration_s(&self) -> f64 {
        self.count as f64 * self.pass_len()
    }

    /// Velocity profile and phase at time t. Each pass starts where the previous one ended.
    pub fn phase(&self, t: f64) -> SweepPhase {
        let len = self.pass_len();
        if self.count == 0 || len <= 0.0 || t < 0.0 {
            return SweepPhase {
                pass: 0,
                cruising: false,
                velocity: 0.0,
            };
        }
        let pass = ((t / len) as usize).min(self.count);
        if pass >= self.count {
            return SweepPhase {
                pass: self.count,
                cruising: false,
                velocity: 0.0,
            };
        }
        let v = self.velocities[pass];
        let tau = t - pass as f64 * len;
        let (velocity, cruising) = if tau < self.ramp_s {
            (v * tau / self.ramp_s, false)
        } else if tau < self.ramp_s + self.cruise_s {
            (v, true)
        } else if tau < 2.0 * self.ramp_s + self.cruise_s {
            (v * (1.0 - (tau - self.ramp_s - self.cruise_s) / self.ramp_s), false)
        } else {
            (0.0, false)
        };
        SweepPhase {
            pass,
            cruising,
            velocity,
        }
    }

    /// Position reached at time t, integrating the velocity profile exactly (trapezoids).
    pub fn position(&self, t: f64) -> f64 {
        let len = self.pass_len();
        if self.count == 0 || len <= 0.0 || t <= 0.0 {
            return 0.0;
        }
        let full = ((t / len) as usize).min(self.count);
        let mut x = 0.0;
        for p in 0..full {
            x += self.velocities[p] * (self.ramp_s + self.cruise_s);
        }
        if full < self.count {
            let v = self.velocities[full];
            let tau = t - full as f64 * len;
            let r = self.ramp_s;
            let c = self.cruise_s;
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
            Reference::Sweep(plan) => (plan.position(t), plan.phase(t).velocity),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sweep_position_is_the_integral_of_its_velocity() {
        let plan = SweepPlan::new(&[0.1, -0.2, 0.05], 0.5, 2.0, 0.3);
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
        let plan = SweepPlan::new(&[0.1], 0.5, 2.0, 0.3);
        assert!(!plan.phase(0.2).cruising);
        let p = plan.phase(1.0);
        assert!(p.cruising && (p.velocity - 0.1).abs() < 1e-12);
        assert!(!plan.phase(2.8).cruising);
        assert_eq!(plan.phase(10.0).pass, 1);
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
