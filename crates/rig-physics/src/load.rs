//! External loads at the lever end: weights on a rope ([`RopeLoad`]) or a directly applied
//! tangential force ([`ForceProfile`]), both driven by time [`Schedule`]s.
//!
//! Sign convention (load convention, as τint in the axis equation): a positive tangential force
//! F_t opposes positive θ motion. A positive rope mass hangs on a horizontal rope that leaves the
//! tip towards −x (the far pulley on the negative side); a negative mass is the second rope that
//! leaves towards +x, so it pulls the other way.

use serde::{Deserialize, Serialize};

use crate::error::{finite, non_negative, positive, PhysicsError};

/// One step of a [`Schedule`]: from `t_start_s` on, the value moves to `value`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScheduleStep {
    /// Start of the step (start of its edge) \[s\].
    pub t_start_s: f64,
    /// Value after the edge.
    pub value: f64,
}

/// A piecewise-constant signal with raised-cosine edges.
///
/// Before the first step the value is `initial`. Step k starts its edge at `t_start_s` and
/// reaches its value `edge_s` later along `prev + (v − prev)·(1 − cos(π·x))/2`, x = (t − t_k)/edge.
/// Steps must be ordered and at least `edge_s` apart, so edges never overlap.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Schedule {
    /// Value before the first step.
    pub initial: f64,
    /// Steps in time order.
    pub steps: Vec<ScheduleStep>,
    /// Edge duration \[s\]; 0 gives hard steps.
    pub edge_s: f64,
}

impl Default for Schedule {
    fn default() -> Self {
        Self::constant(0.0)
    }
}

/// Default edge duration of the brief's weight schedules \[s\].
pub const DEFAULT_EDGE_S: f64 = 0.060;

/// The brief's weight sequence (section 6) \[kg\], one value per 5 s.
pub const PAPER_WEIGHTS_KG: [f64; 10] = [0.0, 1.0, 2.0, 3.0, 0.0, -1.0, -2.0, -3.0, 2.0, 0.0];

/// Duration of each step of the brief's weight sequence \[s\].
pub const PAPER_STEP_S: f64 = 5.0;

impl Schedule {
    /// A constant value.
    pub fn constant(value: f64) -> Self {
        Self {
            initial: value,
            steps: Vec::new(),
            edge_s: 0.0,
        }
    }

    /// Builds a schedule from `(t_start_s, value)` pairs and validates it.
    pub fn from_steps(
        initial: f64,
        steps: &[(f64, f64)],
        edge_s: f64,
    ) -> Result<Self, PhysicsError> {
        let s = Self {
            initial,
            steps: steps
                .iter()
                .map(|&(t_start_s, value)| ScheduleStep { t_start_s, value })
                .collect(),
            edge_s,
        };
        s.validate()?;
        Ok(s)
    }

    /// The brief's X/Y weight schedule: \[0, 1, 2, 3, 0, −1, −2, −3, 2, 0\] kg, 5 s each,
    /// 60 ms raised-cosine edges, starting at t = 0 (50 s in all). X and Y runs use the same
    /// schedule, one axis at a time.
    pub fn paper_weights() -> Self {
        Self {
            initial: 0.0,
            steps: PAPER_WEIGHTS_KG
                .iter()
                .enumerate()
                .map(|(k, &value)| ScheduleStep {
                    t_start_s: k as f64 * PAPER_STEP_S,
                    value,
                })
                .collect(),
            edge_s: DEFAULT_EDGE_S,
        }
    }

    /// Checks finiteness, order and that edges do not overlap.
    pub fn validate(&self) -> Result<(), PhysicsError> {
        finite("schedule.initial", self.initial)?;
        non_negative("schedule.edge_s", self.edge_s)?;
        let mut prev_t = f64::NEG_INFINITY;
        for s in &self.steps {
            finite("schedule.t_start_s", s.t_start_s)?;
            finite("schedule.value", s.value)?;
            if s.t_start_s - prev_t < self.edge_s || s.t_start_s <= prev_t {
                return Err(PhysicsError::InvalidParameter {
                    name: "schedule.steps",
                    reason: "steps must be in time order and at least edge_s apart",
                });
            }
            prev_t = s.t_start_s;
        }
        Ok(())
    }

    /// Value at time `t` \[s\]. RT-safe (binary search, no allocation).
    pub fn value_at(&self, t: f64) -> f64 {
        let idx = self.steps.partition_point(|s| s.t_start_s <= t);
        if idx == 0 {
            return self.initial;
        }
        let k = idx - 1;
        let step = self.steps[k];
        let prev = if k == 0 {
            self.initial
        } else {
            self.steps[k - 1].value
        };
        if self.edge_s <= 0.0 {
            return step.value;
        }
        let x = (t - step.t_start_s) / self.edge_s;
        if x >= 1.0 {
            step.value
        } else {
            prev + (step.value - prev) * 0.5 * (1.0 - (std::f64::consts::PI * x).cos())
        }
    }

    /// End of the last edge \[s\] (0 for a constant).
    pub fn end_s(&self) -> f64 {
        self.steps.last().map_or(0.0, |s| s.t_start_s + self.edge_s)
    }
}

/// Weights on a rope (brief sections 4 and 6).
///
/// With `a_tip = L(θ̈ cos θ − θ̇² sin θ)` the tip's horizontal acceleration, the weight on the
/// rope that leaves towards −x rises with the tip, so its tension is `T = m_w (g + a_tip)`.
/// (The brief writes `T = m_w (g − a_w)`; that matches this with `a_w` the weight's *downward*
/// acceleration. The sign chosen here is the one for which the rope mass adds inertia.) For a
/// negative mass (second rope) the inertial term keeps adding inertia: the signed tension is
/// `T = k·(m_w g + |m_w| a_tip)`, `τint = T L cos θ`, `F_t = T cos θ`, where
/// `k = 1 + loss·tanh(v_away/ε)` models pulley friction (the tip must pull harder while it lifts
/// the weight). The algebraic loop T ↔ θ̈ is solved exactly: `k |m_w| L² cos² θ` goes into the
/// effective inertia of the step. The rope is taken as rigid and never slack.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RopeLoad {
    /// Mass on the rope over time \[kg\]; negative = the second rope, pulling the other way.
    pub mass_kg: Schedule,
    /// Pulley loss fraction (`T_out = T_in·e^{±μφ}` ≈ 1 ± loss); brief: 1–3 %. Default 0.
    pub pulley_loss: f64,
    /// Weight speed over which the pulley loss changes sign \[m/s\] (a smooth sign function).
    pub pulley_eps_mps: f64,
}

impl Default for RopeLoad {
    fn default() -> Self {
        Self {
            mass_kg: Schedule::paper_weights(),
            pulley_loss: 0.0,
            pulley_eps_mps: 1e-3,
        }
    }
}

/// A directly applied tangential force F(t) at the lever end \[N\] (load convention).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ForceProfile {
    /// A constant force.
    Constant(f64),
    /// Steps with raised-cosine edges.
    Steps(Schedule),
    /// `offset + amplitude·sin(2π f t + phase)`: e.g. a smooth −30..+30 N sweep.
    Sine {
        /// Amplitude \[N\].
        amplitude_n: f64,
        /// Frequency \[Hz\].
        frequency_hz: f64,
        /// Offset \[N\].
        offset_n: f64,
        /// Phase \[rad\].
        phase_rad: f64,
    },
    /// Piecewise linear through `(t_s, force_n)` points in time order: held at the first
    /// value before the first point and at the last after it (steps with short edges, ramps,
    /// a sampled slow sine).
    Points(Vec<(f64, f64)>),
    /// A smooth one-way sweep: `from` until `t_start`, raised-cosine transition over
    /// `duration`, then `to`.
    Sweep {
        /// Start of the sweep \[s\].
        t_start_s: f64,
        /// Duration of the sweep \[s\].
        duration_s: f64,
        /// Force before \[N\].
        from_n: f64,
        /// Force after \[N\].
        to_n: f64,
    },
}

impl ForceProfile {
    /// The ±30 N sine sweep (20 s period) used for force-tracking checks.
    pub fn sine_sweep_30n() -> Self {
        ForceProfile::Sine {
            amplitude_n: 30.0,
            frequency_hz: 0.05,
            offset_n: 0.0,
            phase_rad: 0.0,
        }
    }

    /// Checks finiteness and positive durations.
    pub fn validate(&self) -> Result<(), PhysicsError> {
        match self {
            ForceProfile::Constant(f) => finite("force.constant", *f),
            ForceProfile::Steps(s) => s.validate(),
            ForceProfile::Points(pts) => {
                if pts.is_empty() {
                    return Err(PhysicsError::InvalidParameter {
                        name: "force.points",
                        reason: "needs at least one point",
                    });
                }
                let mut prev = f64::NEG_INFINITY;
                for &(t, f) in pts {
                    finite("force.points.t_s", t)?;
                    finite("force.points.force_n", f)?;
                    if t <= prev {
                        return Err(PhysicsError::InvalidParameter {
                            name: "force.points",
                            reason: "times must increase",
                        });
                    }
                    prev = t;
                }
                Ok(())
            }
            ForceProfile::Sine {
                amplitude_n,
                frequency_hz,
                offset_n,
                phase_rad,
            } => {
                finite("force.amplitude_n", *amplitude_n)?;
                non_negative("force.frequency_hz", *frequency_hz)?;
                finite("force.offset_n", *offset_n)?;
                finite("force.phase_rad", *phase_rad)
            }
            ForceProfile::Sweep {
                t_start_s,
                duration_s,
                from_n,
                to_n,
            } => {
                finite("force.t_start_s", *t_start_s)?;
                positive("force.duration_s", *duration_s)?;
                finite("force.from_n", *from_n)?;
                finite("force.to_n", *to_n)
            }
        }
    }

    /// Force at time `t` \[N\]. RT-safe.
    pub fn value_at(&self, t: f64) -> f64 {
        match self {
            ForceProfile::Constant(f) => *f,
            ForceProfile::Steps(s) => s.value_at(t),
            ForceProfile::Points(pts) => {
                let idx = pts.partition_point(|p| p.0 <= t);
                match (idx.checked_sub(1).and_then(|i| pts.get(i)), pts.get(idx)) {
                    (Some(&(t0, f0)), Some(&(t1, f1))) => f0 + (f1 - f0) * (t - t0) / (t1 - t0),
                    (Some(&(_, f0)), None) => f0,
                    (None, Some(&(_, f1))) => f1,
                    (None, None) => 0.0,
                }
            }
            ForceProfile::Sine {
                amplitude_n,
                frequency_hz,
                offset_n,
                phase_rad,
            } => {
                offset_n
                    + amplitude_n
                        * (2.0 * std::f64::consts::PI * frequency_hz * t + phase_rad).sin()
            }
            ForceProfile::Sweep {
                t_start_s,
                duration_s,
                from_n,
                to_n,
            } => {
                let x = ((t - t_start_s) / duration_s).clamp(0.0, 1.0);
                from_n + (to_n - from_n) * 0.5 * (1.0 - (std::f64::consts::PI * x).cos())
            }
        }
    }
}

/// What acts on the lever end of an axis.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub enum LoadConfig {
    /// Nothing.
    #[default]
    None,
    /// Weights on a rope.
    Rope(RopeLoad),
    /// A prescribed tangential force.
    Force(ForceProfile),
    /// A person's hand on the handle: an intended push plus the hand's own inertia and damping.
    Hand(HandLoad),
}

/// A hand pushing on the handle (isometric exercises): `F_t = push(t) + m_h a + b_h v` with the
/// handle's tangential acceleration `a = L θ̈` and velocity `v = L θ̇`. The hand moves with the
/// handle, so what it feels of a vibration is its inertial and damping force, part of F_t.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HandLoad {
    /// The force the person means to push with \[N\] (load convention).
    pub push: ForceProfile,
    /// Effective hand-forearm mass moving with the handle \[kg\].
    pub mass_kg: f64,
    /// Damping of the hand and arm \[N·s/m\].
    pub damping_n_s_per_m: f64,
}

impl Default for HandLoad {
    fn default() -> Self {
        // Effective mass and damping of a hand-forearm pushing isometrically, of the order
        // reported for the human arm end point (about 1–2 kg, 5–20 N·s/m).
        Self {
            push: ForceProfile::Constant(0.0),
            mass_kg: 1.5,
            damping_n_s_per_m: 10.0,
        }
    }
}

impl LoadConfig {
    /// Validates the contained schedule / parameters.
    pub fn validate(&self) -> Result<(), PhysicsError> {
        match self {
            LoadConfig::None => Ok(()),
            LoadConfig::Rope(r) => {
                r.mass_kg.validate()?;
                non_negative("rope.pulley_loss", r.pulley_loss)?;
                if r.pulley_loss >= 1.0 {
                    return Err(PhysicsError::InvalidParameter {
                        name: "rope.pulley_loss",
                        reason: "must be < 1",
                    });
                }
                positive("rope.pulley_eps_mps", r.pulley_eps_mps)
            }
            LoadConfig::Force(f) => f.validate(),
            LoadConfig::Hand(h) => {
                h.push.validate()?;
                non_negative("hand.mass_kg", h.mass_kg)?;
                non_negative("hand.damping_n_s_per_m", h.damping_n_s_per_m)
            }
        }
    }

    /// The load's torque as an affine function of θ̈ at time `t` and state (θ via its sin/cos,
    /// θ̇), for lever `lever_m` and gravity `g`. RT-safe.
    pub fn coupling(
        &self,
        t: f64,
        sin_t: f64,
        cos_t: f64,
        omega: f64,
        lever_m: f64,
        g: f64,
    ) -> LoadCoupling {
        match self {
            LoadConfig::None => LoadCoupling::default(),
            LoadConfig::Force(f) => {
                let force = f.value_at(t);
                LoadCoupling {
                    tau0: force * lever_m,
                    force0: force,
                    ..LoadCoupling::default()
                }
            }
            LoadConfig::Hand(h) => {
                let push = h.push.value_at(t);
                let force0 = push + h.damping_n_s_per_m * lever_m * omega;
                let force_per_alpha = h.mass_kg * lever_m;
                LoadCoupling {
                    tau0: force0 * lever_m,
                    inertia: force_per_alpha * lever_m,
                    force0,
                    force_per_alpha,
                    // The intended push is the nominal force (plateaus, "rel. err. W").
                    weight_n: push,
                    ..LoadCoupling::default()
                }
            }
            LoadConfig::Rope(r) => {
                let m = r.mass_kg.value_at(t);
                let am = m.abs();
                let k = if r.pulley_loss > 0.0 {
                    // The weight moves away from its pulley when the tip moves that way.
                    let v_away = m.signum() * lever_m * cos_t * omega;
                    1.0 + r.pulley_loss * (v_away / r.pulley_eps_mps).tanh()
                } else {
                    1.0
                };
                // T = k (m g + |m| a_tip), a_tip = L(α cos − ω² sin).
                let tension0 = k * (m * g - am * lever_m * omega * omega * sin_t);
                let tension_per_alpha = k * am * lever_m * cos_t;
                LoadCoupling {
                    tau0: tension0 * lever_m * cos_t,
                    inertia: tension_per_alpha * lever_m * cos_t,
                    tension0,
                    tension_per_alpha,
                    force0: tension0 * cos_t,
                    force_per_alpha: tension_per_alpha * cos_t,
                    weight_n: m * g,
                }
            }
        }
    }
}

/// A load linearised in the acceleration for one step: `τint = tau0 + inertia·θ̈`, and the
/// same for rope tension and tangential force.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LoadCoupling {
    /// Acceleration-independent part of τint \[N·m\].
    pub tau0: f64,
    /// Added inertia \[kg·m²\].
    pub inertia: f64,
    /// Acceleration-independent part of the rope tension \[N\].
    pub tension0: f64,
    /// Tension per unit θ̈ \[N·s²/rad\].
    pub tension_per_alpha: f64,
    /// Acceleration-independent part of the tangential force F_t \[N\].
    pub force0: f64,
    /// F_t per unit θ̈.
    pub force_per_alpha: f64,
    /// Weight `m_w g` (signed) \[N\].
    pub weight_n: f64,
}

impl LoadCoupling {
    /// Resolves the coupling for a known θ̈: (tension, F_t, τint). RT-safe.
    pub fn resolve(&self, alpha: f64) -> (f64, f64, f64) {
        (
            self.tension0 + self.tension_per_alpha * alpha,
            self.force0 + self.force_per_alpha * alpha,
            self.tau0 + self.inertia * alpha,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_steps_and_edges() {
        let s = Schedule::from_steps(0.0, &[(1.0, 2.0), (2.0, -1.0)], 0.1).unwrap();
        assert_eq!(s.value_at(0.5), 0.0);
        assert_eq!(s.value_at(1.0), 0.0);
        assert!((s.value_at(1.05) - 1.0).abs() < 1e-12);
        assert_eq!(s.value_at(1.1), 2.0);
        assert_eq!(s.value_at(1.9), 2.0);
        assert!((s.value_at(2.05) - 0.5).abs() < 1e-12);
        assert_eq!(s.value_at(10.0), -1.0);
        assert!((s.end_s() - 2.1).abs() < 1e-12);
        // Overlapping edges or disorder are rejected.
        assert!(Schedule::from_steps(0.0, &[(1.0, 2.0), (1.05, 1.0)], 0.1).is_err());
        assert!(Schedule::from_steps(0.0, &[(2.0, 2.0), (1.0, 1.0)], 0.0).is_err());
        assert!(Schedule::from_steps(0.0, &[(f64::NAN, 2.0)], 0.0).is_err());
    }

    #[test]
    fn paper_schedule() {
        let s = Schedule::paper_weights();
        s.validate().unwrap();
        let plateaus: Vec<f64> = (0..10).map(|k| s.value_at(k as f64 * 5.0 + 2.5)).collect();
        assert_eq!(plateaus, PAPER_WEIGHTS_KG.to_vec());
        assert_eq!(s.edge_s, 0.06);
        // Mid-edge of the 0 → 1 kg step at 5 s.
        assert!((s.value_at(5.03) - 0.5).abs() < 1e-9);
    }

    #[test]
    fn rope_at_rest_gives_weight_times_cos() {
        let load = LoadConfig::Rope(RopeLoad {
            mass_kg: Schedule::constant(2.0),
            ..RopeLoad::default()
        });
        let th: f64 = 0.3;
        let c = load.coupling(0.0, th.sin(), th.cos(), 0.0, 0.55, 9.81);
        let (t, f, tau) = c.resolve(0.0);
        assert!((t - 2.0 * 9.81).abs() < 1e-12);
        assert!((f - 2.0 * 9.81 * th.cos()).abs() < 1e-12);
        assert!((tau - f * 0.55).abs() < 1e-12);
        assert!((c.weight_n - 19.62).abs() < 1e-12);
        // The rope mass adds inertia m L² cos²θ, for either rope.
        assert!((c.inertia - 2.0 * 0.3025 * th.cos().powi(2)).abs() < 1e-12);
        let neg = LoadConfig::Rope(RopeLoad {
            mass_kg: Schedule::constant(-2.0),
            ..RopeLoad::default()
        });
        let cn = neg.coupling(0.0, th.sin(), th.cos(), 0.0, 0.55, 9.81);
        assert!((cn.inertia - c.inertia).abs() < 1e-15);
        assert!((cn.resolve(0.0).1 + f).abs() < 1e-12);
    }

    #[test]
    fn pulley_loss_raises_tension_while_lifting() {
        let load = LoadConfig::Rope(RopeLoad {
            mass_kg: Schedule::constant(1.0),
            pulley_loss: 0.02,
            pulley_eps_mps: 1e-3,
        });
        let lift = load.coupling(0.0, 0.0, 1.0, 1.0, 0.55, 10.0).resolve(0.0).0;
        let lower = load
            .coupling(0.0, 0.0, 1.0, -1.0, 0.55, 10.0)
            .resolve(0.0)
            .0;
        assert!((lift - 10.2).abs() < 1e-9 && (lower - 9.8).abs() < 1e-9);
    }

    #[test]
    fn force_profiles() {
        let sweep = ForceProfile::Sweep {
            t_start_s: 1.0,
            duration_s: 2.0,
            from_n: -30.0,
            to_n: 30.0,
        };
        assert_eq!(sweep.value_at(0.0), -30.0);
        assert!(sweep.value_at(2.0).abs() < 1e-9);
        assert_eq!(sweep.value_at(5.0), 30.0);
        let sine = ForceProfile::sine_sweep_30n();
        assert!((sine.value_at(5.0) - 30.0).abs() < 1e-9);
        let c =
            LoadConfig::Force(ForceProfile::Constant(10.0)).coupling(0.0, 0.0, 1.0, 0.0, 0.5, 9.8);
        assert_eq!(c.resolve(3.0), (0.0, 10.0, 5.0));
        assert!(ForceProfile::Sweep {
            t_start_s: 0.0,
            duration_s: 0.0,
            from_n: 0.0,
            to_n: 1.0
        }
        .validate()
        .is_err());
    }

    #[test]
    fn points_profile_is_piecewise_linear_and_validated() {
        let p = ForceProfile::Points(vec![(1.0, 0.0), (2.0, 10.0), (4.0, -10.0)]);
        p.validate().unwrap();
        assert_eq!(p.value_at(0.0), 0.0);
        assert!((p.value_at(1.5) - 5.0).abs() < 1e-12);
        assert!((p.value_at(3.0) - 0.0).abs() < 1e-12);
        assert_eq!(p.value_at(9.0), -10.0);
        assert!(ForceProfile::Points(vec![]).validate().is_err());
        assert!(ForceProfile::Points(vec![(1.0, 0.0), (1.0, 2.0)])
            .validate()
            .is_err());
        assert!(ForceProfile::Points(vec![(f64::NAN, 0.0)])
            .validate()
            .is_err());
    }

    #[test]
    fn hand_adds_its_inertia_and_damping_to_the_push() {
        let hand = LoadConfig::Hand(HandLoad {
            push: ForceProfile::Constant(20.0),
            mass_kg: 1.5,
            damping_n_s_per_m: 10.0,
        });
        hand.validate().unwrap();
        // L = 0.5, θ̇ = 2 rad/s: v = 1 m/s; θ̈ = 4: a = 2 m/s².
        let c = hand.coupling(0.0, 0.0, 1.0, 2.0, 0.5, 9.8);
        let (_, f, tau) = c.resolve(4.0);
        assert!((f - (20.0 + 10.0 + 3.0)).abs() < 1e-12);
        assert!((tau - 0.5 * f).abs() < 1e-12);
        assert!((c.inertia - 1.5 * 0.25).abs() < 1e-12);
        assert_eq!(c.weight_n, 20.0);
        assert!(LoadConfig::Hand(HandLoad {
            mass_kg: -1.0,
            ..HandLoad::default()
        })
        .validate()
        .is_err());
    }
}
