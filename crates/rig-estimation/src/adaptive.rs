//! Online adaptation of the torque constant and the friction: recursive least squares with
//! exponential forgetting on a filtered, differenced linear regression, with excitation gating,
//! a force-change gate and a bounded covariance.
//!
//! Joint model (load convention), with the identified friction `τ̂f(v)` ([`FrictionModel`]):
//!
//! `J θ̈ + τg(θ) = c N Ktn I − ρ τ̂f(v) − τext`,
//!
//! linear in `p = [c, ρ]` (Kt = c Ktn; the friction curve scaled, its shape kept: with an
//! unknown constant force only the friction's change at a velocity reversal is observable, so
//! its asymmetry cannot be adapted, and its slope at the velocities of a slow motion is the
//! Stribeck region's, which a separate viscous term would chase). Both sides go through the same low-pass `F = a/(s + a)` (θ̈ becomes
//! `a (ω − F ω)`: no differentiation of quantised data), `y = J F{θ̈} + F{τg}`,
//! `φ = F{[N Ktn I, −τc(v), −τb(v)]}`. The unknown external torque is removed by differencing
//! over a window of D samples, `Δy_k = y_k − y_{k−D}`, `Δφ_k = φ_k − φ_{k−D}`: exact while the
//! force is constant over the window (weights on a rope, an isometric push held), and a change
//! of the force shows as a residual larger than the model explains, which the force-change gate
//! excludes: a window is used only when no change was detected from its start to M samples
//! after its end (the update runs M samples late, so that the first samples of a force edge,
//! below the gate, never enter). What tells c from a force is how the current follows the pose
//! (gravity G, identified, anchors c: every torque in the model scales with Kt, so c is
//! relative to the identification); ρ shows across a velocity reversal.
//!
//! Update of one parameter i at a time (the other's row of K zeroed): `P ← Λ P Λ`
//! (forgetting, `Λ = diag(λ^−½)` on parameter i only), `K = P Δφ / (r + Δφᵀ P Δφ)`,
//! `p ← p + K (Δy − Δφᵀ p)`, `P ← (I − K Δφᵀ) P (I − K Δφᵀ)ᵀ + r K Kᵀ` (Joseph form, valid for
//! a masked K). Two kinds of window:
//!
//! - **c, fixed windows of D samples** with the speeds at their ends matched (within
//!   0.005 rad/s), both ends settled sliding: around a speed maximum the gravity term
//!   changes most; they update c only. Between two different speeds the friction's change is the
//!   Stribeck curve's, which the identified line does not follow; matched speeds cancel it.
//! - **ρ, reversal pairs.** On the plant's LuGre friction the joint sticks at a slow
//!   reversal (0.4 s on the paper's sine) and breaks away, so no fixed window has matched
//!   ends. A pair instead takes, per speed level `v_l` (five from 1.5 to 2.5 times the
//!   excitation threshold), the last settled sliding row of the approach to a reversal at `|v| ≥ v_l`
//!   and the first settled row after it, of the other sign, at the same `|v|` (within the
//!   speed match), however long the stick between: gravity, inertia and the constant force
//!   go out as in every window, and the friction's change is `τf(v_l) + τf(−v_l)` (both
//!   Coulomb levels plus the Stribeck level at that speed, twice): the information on ρ.
//!   Settled: sliding (|v| ≥ half the threshold) of one sign for 5/a, so that the filters
//!   have forgotten the stick and the breakaway. The levels keep the identified line's
//!   miss of the Stribeck curve small (it scales ρ by the ratio of the true to the model's
//!   friction jump at v_l). A pair is used M samples after its second row if a short-window
//!   (M samples) detector saw no force change since its first and its residual is within
//!   `2 gate + 3σ` (a force change while the joint stuck shows only there); its own forgetting λρ per pair (0.8: about
//!   one reversal's pairs of memory) lets ρ follow a drift.
//!
//! Excitation monitoring: only when the joint moves at `|v| ≥` the threshold at both ends of
//! a window (at standstill and near reversals the friction is in presliding / Stribeck,
//! where the model does not hold); otherwise p and P freeze (no forgetting: no wind-up).
//! Force-change gate, on the newest fixed window without a reversal inside (the stick and
//! the breakaway would read as a change): the residual jumping by more than the gate within
//! M samples, or `|e| > 4 gate + 3 √(Δφᵀ P Δφ)`. Anti-windup besides: no diagonal element of
//! P may exceed its prior (rows and columns scaled, which keeps P positive); p is projected
//! into physical bounds.
//!
//! RT-safe: fixed-size state (the window is a ring of [`MAX_WINDOW_SAMPLES`], the pairs
//! [`PAIR_LEVELS`] slots), no allocation,
//! non-finite input skipped.

use nalgebra::{SMatrix, SVector};

use crate::friction::FrictionModel;
use crate::EstimationError;

/// Number of adapted parameters: `[c, ρ]`.
pub const ADAPT_PARAMS: usize = 2;

/// Longest differencing window plus confirmation delay (samples): 2.5 s at 1 kHz.
pub const MAX_WINDOW_SAMPLES: usize = 2500;

type Vec2 = SVector<f64, ADAPT_PARAMS>;
type Mat2 = SMatrix<f64, ADAPT_PARAMS, ADAPT_PARAMS>;

/// Settings of the [`FrictionAdapter`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdaptParams {
    /// Nominal torque constant Ktn, N·m/A (motor side); c = 1 is Kt = Ktn.
    pub ktn: f64,
    /// Gear ratio N.
    pub gear_ratio: f64,
    /// Joint inertia J (nominal), kg·m².
    pub j_joint: f64,
    /// Sample period T, s.
    pub period_s: f64,
    /// Forgetting factor λ, in (0, 1]; the memory is about T / (1 − λ) of used samples.
    pub forgetting: f64,
    /// Excitation threshold: update only while |v| (joint, rad/s) is at least this at both ends
    /// of the window.
    pub excitation_rad_s: f64,
    /// Speed match: a window is used only when |v| at its ends differs by at most this
    /// (rad/s), so that the identified friction line's miss of the Stribeck curve cancels.
    pub speed_match_rad_s: f64,
    /// Cut-off a of the regression's low-pass, rad/s.
    pub filter_rad_s: f64,
    /// Differencing window D, samples.
    pub window_samples: usize,
    /// Confirmation delay M, samples: a window is used M samples after its end, if no force
    /// change was detected up to then (`D + M < MAX_WINDOW_SAMPLES`).
    pub confirm_samples: usize,
    /// Force-change gate (N·m): a change of the newest window's residual by more than this
    /// within M samples, or a residual beyond 4 times this plus 3 σ of what the parameters'
    /// uncertainty explains, marks a change of the external force; windows holding it are not
    /// used.
    pub force_gate_nm: f64,
    /// Variance r of the differenced residual, (N·m)².
    pub residual_var: f64,
    /// Prior standard deviations of `[c, ρ]` (also their covariance bound).
    pub prior_std: [f64; ADAPT_PARAMS],
    /// Reversal pairs on (ρ from matched |v| of opposite signs across a stick).
    pub reversal_pairs: bool,
    /// Reversal pairs: the longest span from the approach row to the departure row, samples.
    pub pair_max_samples: usize,
    /// Reversal pairs: forgetting factor of ρ per pair used, in (0, 1].
    pub pair_forgetting: f64,
}

impl AdaptParams {
    /// The rig's defaults for these nominal values: λ = 0.999 (1 s of used samples, about one
    /// and a half half-periods of the paper's sine), 0.02 rad/s excitation, ends matched within
    /// 0.005 rad/s, a = 10 rad/s, a 2 s window
    /// (it must span a reversal of the paper's 20 s sine with both ends at 0.02 rad/s), 100 ms
    /// of confirmation (a 60 ms weight edge), a 1 N·m force gate (1.8 N at the handle), prior
    /// ±5 % on Kt, ±20 % on the friction.
    pub fn rig_default(ktn: f64, gear_ratio: f64, j_joint: f64, period_s: f64) -> Self {
        Self {
            ktn,
            gear_ratio,
            j_joint,
            period_s,
            forgetting: 0.999,
            excitation_rad_s: 0.02,
            speed_match_rad_s: 0.005,
            filter_rad_s: 10.0,
            window_samples: ((2.0 / period_s).round() as usize).clamp(2, MAX_WINDOW_SAMPLES - 2),
            confirm_samples: ((0.1 / period_s).round() as usize).min(MAX_WINDOW_SAMPLES / 10),
            force_gate_nm: 1.0,
            residual_var: 0.04,
            prior_std: [0.05, 0.2],
            reversal_pairs: true,
            pair_max_samples: (6.0 / period_s).round() as usize,
            pair_forgetting: 0.8,
        }
    }

    /// Checks ranges (finite, positive; λ in (0, 1]; threshold ≥ 0; window in range).
    pub fn validate(&self) -> Result<(), EstimationError> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if ![
            self.ktn,
            self.gear_ratio,
            self.j_joint,
            self.period_s,
            self.filter_rad_s,
            self.force_gate_nm,
            self.residual_var,
        ]
        .into_iter()
        .all(pos)
            || !self.prior_std.into_iter().all(pos)
        {
            return Err(EstimationError::InvalidParameter(
                "adaptation parameters must be finite and > 0",
            ));
        }
        if !(self.forgetting > 0.0
            && self.forgetting <= 1.0
            && self.pair_forgetting > 0.0
            && self.pair_forgetting <= 1.0)
        {
            return Err(EstimationError::InvalidParameter(
                "forgetting factor must be in (0, 1]",
            ));
        }
        if !(self.excitation_rad_s.is_finite()
            && self.excitation_rad_s >= 0.0
            && self.speed_match_rad_s.is_finite()
            && self.speed_match_rad_s >= 0.0)
        {
            return Err(EstimationError::InvalidParameter(
                "excitation threshold must be finite and >= 0",
            ));
        }
        if self.window_samples < 2
            || self.window_samples.saturating_add(self.confirm_samples) >= MAX_WINDOW_SAMPLES
        {
            return Err(EstimationError::InvalidParameter(
                "window must be >= 2 samples and window + confirmation < MAX_WINDOW_SAMPLES",
            ));
        }
        Ok(())
    }
}

/// What the adapter believes after a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptEstimate {
    /// Adapted torque constant `c Ktn`, N·m/A.
    pub kt: f64,
    /// The identified friction model scaled by ρ (k and G as identified).
    pub friction: FrictionModel,
    /// Friction scale ρ.
    pub friction_scale: f64,
    /// The parameters were updated at this sample.
    pub active: bool,
}

/// One sample of the filtered regression.
#[derive(Debug, Clone, Copy)]
struct Row {
    y: f64,
    phi: [f64; ADAPT_PARAMS],
    /// The velocity (rad/s).
    v: f64,
    /// The gate's residual of the window ending here (NaN: not evaluated).
    gate_e: f64,
    /// Settled sliding: |v| at the threshold or above, one sign for 5/a at least (the
    /// filters have forgotten a stick and a breakaway).
    settled: bool,
}

/// Speed levels of the reversal pairs: 1.5 to 2.5 times the excitation threshold.
pub const PAIR_LEVELS: usize = 5;

/// A row kept for a reversal pair: the last settled sliding sample at or above a level.
#[derive(Debug, Clone, Copy)]
struct Slot {
    row: Row,
    sample: u64,
    /// Holds a row not yet paired.
    open: bool,
}

/// A reversal pair waiting for its confirmation (M samples after its departure row).
#[derive(Debug, Clone, Copy)]
struct Pending {
    r0: Row,
    r1: Row,
    /// Sample of the approach row, and of the departure row.
    s0: u64,
    s1: u64,
}

/// The online estimator of Kt and friction. RT-safe.
#[derive(Debug, Clone)]
pub struct FrictionAdapter {
    params: AdaptParams,
    base: FrictionModel,
    p: Vec2,
    cov: Mat2,
    ring: [Row; MAX_WINDOW_SAMPLES],
    /// Next slot of the ring; samples in it since the (re)start.
    head: usize,
    filled: usize,
    /// Filter states: regressor, gravity, velocity.
    phi_f: [f64; ADAPT_PARAMS],
    grav_f: f64,
    omega_f: f64,
    started: bool,
    /// Samples since the (re)start, and the last one at which a force change was detected.
    sample: u64,
    last_change: Option<u64>,
    active: bool,
    updates: u64,
    force_changes: u64,
    last_residual: f64,
    /// Continuous sliding (|v| ≥ half the threshold) of this sign since this sample.
    slide_sign: i8,
    slide_since: u64,
    /// Per speed level, the last settled row of each direction (index 0: v < 0).
    slots: [[Option<Slot>; 2]; PAIR_LEVELS],
    pending: [Option<Pending>; PAIR_LEVELS],
    pair_updates: u64,
    /// The last sample at which the short window (M samples) saw a force change.
    last_local_change: Option<u64>,
}

const C_BOUNDS: (f64, f64) = (0.5, 1.5);

fn diff(a: &Row, b: &Row) -> (f64, Vec2) {
    (a.y - b.y, Vec2::from_fn(|i, _| a.phi[i] - b.phi[i]))
}
const RHO_BOUNDS: (f64, f64) = (0.2, 3.0);

impl FrictionAdapter {
    /// Starts from the identified model `base` (c = ρ = 1).
    pub fn new(params: AdaptParams, base: FrictionModel) -> Result<Self, EstimationError> {
        params.validate()?;
        base.validate()?;
        let mut a = Self {
            params,
            base,
            p: Vec2::zeros(),
            cov: Mat2::zeros(),
            ring: [Row {
                y: 0.0,
                phi: [0.0; ADAPT_PARAMS],
                v: 0.0,
                gate_e: f64::NAN,
                settled: false,
            }; MAX_WINDOW_SAMPLES],
            head: 0,
            filled: 0,
            phi_f: [0.0; ADAPT_PARAMS],
            grav_f: 0.0,
            omega_f: 0.0,
            started: false,
            sample: 0,
            last_change: None,
            active: false,
            updates: 0,
            force_changes: 0,
            last_residual: 0.0,
            slide_sign: 0,
            slide_since: 0,
            slots: [[None; 2]; PAIR_LEVELS],
            pending: [None; PAIR_LEVELS],
            pair_updates: 0,
            last_local_change: None,
        };
        a.reset();
        Ok(a)
    }

    /// The settings.
    pub fn params(&self) -> &AdaptParams {
        &self.params
    }

    /// Changes λ and the excitation threshold (validated; the rest kept). RT-safe.
    pub fn set_tuning(
        &mut self,
        forgetting: f64,
        excitation_rad_s: f64,
    ) -> Result<(), EstimationError> {
        let p = AdaptParams {
            forgetting,
            excitation_rad_s,
            ..self.params
        };
        p.validate()?;
        self.params = p;
        Ok(())
    }

    /// Turns the reversal pairs on or off in place (what was learnt kept; off drops the rows
    /// and pairs held). RT-safe.
    pub fn set_reversal_pairs(&mut self, on: bool) {
        if !on {
            self.slots = [[None; 2]; PAIR_LEVELS];
            self.pending = [None; PAIR_LEVELS];
        }
        self.params.reversal_pairs = on;
    }

    /// Replaces the settings (validated; on error nothing changes) and starts from the
    /// identified model again. RT-safe (in place, no large value on the stack).
    pub fn set_params(&mut self, params: AdaptParams) -> Result<(), EstimationError> {
        params.validate()?;
        self.params = params;
        self.reset();
        Ok(())
    }

    /// The identified model the scales apply to.
    pub fn base(&self) -> &FrictionModel {
        &self.base
    }

    /// Swaps in a new identified model and starts from it again. RT-safe.
    pub fn set_base(&mut self, base: FrictionModel) {
        if base.validate().is_ok() {
            self.base = base;
            self.reset();
        }
    }

    /// Back to the identified model (c = ρ = 1) and the prior covariance. RT-safe.
    pub fn reset(&mut self) {
        self.p = Vec2::new(1.0, 1.0);
        self.cov = Mat2::zeros();
        for i in 0..ADAPT_PARAMS {
            let s = self.params.prior_std[i];
            self.cov[(i, i)] = s * s;
        }
        self.updates = 0;
        self.force_changes = 0;
        self.pair_updates = 0;
        self.restart();
    }

    /// Restarts the filters and the window only (after a gap in the data), keeping what was
    /// learnt. RT-safe.
    pub fn restart(&mut self) {
        self.started = false;
        self.active = false;
        self.head = 0;
        self.filled = 0;
        self.sample = 0;
        self.last_change = None;
        self.slide_sign = 0;
        self.slide_since = 0;
        self.slots = [[None; 2]; PAIR_LEVELS];
        self.pending = [None; PAIR_LEVELS];
        self.last_local_change = None;
    }

    /// Samples that updated the parameters so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Reversal pairs that updated ρ so far (included in [`Self::updates`]).
    pub fn pair_updates(&self) -> u64 {
        self.pair_updates
    }

    /// Force changes the gate detected so far.
    pub fn force_changes(&self) -> u64 {
        self.force_changes
    }

    /// The last a-priori differenced residual `Δy − Δφᵀ p` (N·m).
    pub fn last_residual(&self) -> f64 {
        self.last_residual
    }

    fn regressor(&self, current_a: f64, v: f64) -> [f64; ADAPT_PARAMS] {
        [
            self.params.gear_ratio * self.params.ktn * current_a,
            -self.base.friction(v),
        ]
    }

    /// One sample: the current applied over the last period (A), the joint angle (rad) and a
    /// joint velocity estimate (rad/s, e.g. the Kalman observer's). Non-finite input is
    /// skipped. RT-safe.
    pub fn step(&mut self, current_a: f64, theta: f64, omega: f64) -> AdaptEstimate {
        self.active = false;
        if !(current_a.is_finite() && theta.is_finite() && omega.is_finite()) {
            return self.estimate();
        }
        let pr = self.params;
        let phi = self.regressor(current_a, omega);
        let grav = self.base.gravity(theta);
        if !self.started {
            // Filters at steady state.
            self.started = true;
            self.phi_f = phi;
            self.grav_f = grav;
            self.omega_f = omega;
        }
        let h = pr.filter_rad_s * pr.period_s / (1.0 + pr.filter_rad_s * pr.period_s);
        for (f, u) in self.phi_f.iter_mut().zip(phi) {
            *f += h * (u - *f);
        }
        self.grav_f += h * (grav - self.grav_f);
        self.omega_f += h * (omega - self.omega_f);
        self.sample += 1;
        let excited = omega.abs() >= pr.excitation_rad_s && omega != 0.0;
        let sign: i8 = if omega > 0.0 { 1 } else { -1 };
        // Sliding (|v| ≥ half the threshold) of one sign since `slide_since`.
        let low = pr.excitation_rad_s.max(1e-3);
        if omega.abs() < 0.5 * low {
            self.slide_sign = 0;
        } else if sign != self.slide_sign {
            self.slide_sign = sign;
            self.slide_since = self.sample;
        }
        // 5 time constants: the current built up during a stick is 0.7 % left in F{I}.
        let settle = (5.0 / (pr.filter_rad_s * pr.period_s)).ceil() as u64;
        let settled = excited && self.slide_sign != 0 && self.sample - self.slide_since >= settle;
        // F{θ̈} = a (ω − F ω), exact for this backward-Euler filter.
        let row = Row {
            y: pr.j_joint * pr.filter_rad_s * (omega - self.omega_f) + self.grav_f,
            phi: self.phi_f,
            v: omega,
            gate_e: f64::NAN,
            settled,
        };
        let (d, m) = (pr.window_samples, pr.confirm_samples);
        let at = |back: usize, head: usize| (head + MAX_WINDOW_SAMPLES - back) % MAX_WINDOW_SAMPLES;
        self.ring[self.head] = row;
        let newest = self.head;
        self.head = (self.head + 1) % MAX_WINDOW_SAMPLES;
        self.filled = (self.filled + 1).min(MAX_WINDOW_SAMPLES);
        // The gate, on the newest window (shorter while the ring fills: a change in the first
        // D samples must be seen too). Only on a window whose ends are both settled sliding:
        // elsewhere the model does not hold (presliding, the stick and the breakaway at a
        // reversal would read as a force change), and every window used has such ends.
        let back = d.min(self.filled - 1);
        if back > 0 && settled && self.ring[at(back, newest)].settled {
            let (dy, dphi) = diff(&row, &self.ring[at(back, newest)]);
            let e = dy - dphi.dot(&self.p);
            let explained = dphi.dot(&(self.cov * dphi)).max(0.0);
            self.ring[newest].gate_e = e;
            // A force change is a jump of this residual within M samples (the model's misses
            // vary with the motion, slowly), or a residual beyond 4 gates plus 3 σ of what the
            // parameters' uncertainty explains (a change while the joint was not excited).
            let before = self.ring[at(m.max(1), newest)].gate_e;
            let jump = before.is_finite() && (e - before).abs() > pr.force_gate_nm;
            if jump || e.is_nan() || e.abs() > self.limit(explained) {
                self.mark_change();
            }
        }
        // The pairs' change detector, on the short window of M samples: a change shows
        // within about M + 1/a of when it happened, never D later when it leaves a long
        // window (which the gate above also flags), so a pair is not refused for a change
        // before its first row.
        let ms = m.max(1);
        if settled && self.filled > ms && self.ring[at(ms, newest)].settled {
            let (dy, dphi) = diff(&row, &self.ring[at(ms, newest)]);
            let e = dy - dphi.dot(&self.p);
            if e.is_nan() || e.abs() > pr.force_gate_nm {
                self.last_local_change = Some(self.sample);
            }
        }
        self.reversal_pairs(row, omega, sign, settled);
        // The update of c, on the window that ended M samples ago, if no change was seen from
        // its start until now.
        if self.filled <= d + m {
            return self.estimate();
        }
        let end = at(m, newest);
        let (r1, r0) = (self.ring[end], self.ring[at(d, end)]);
        let end_sample = self.sample - m as u64;
        let clean = self.last_change.is_none_or(|c| c + (d as u64) < end_sample);
        let matched = (r1.v.abs() - r0.v.abs()).abs() <= pr.speed_match_rad_s;
        if !(clean && matched && r1.settled && r0.settled) {
            return self.estimate();
        }
        // c only: ρ comes from the reversal pairs. A fixed window across a reversal whose
        // ends happen to match holds the stick's transient at neither end only by chance,
        // and on the plant it biased ρ by +8 % without drift.
        let (dy, dphi) = diff(&r1, &r0);
        let f = pr.forgetting;
        if self.update(dy, dphi, [true, false], [f, f]).is_some() {
            self.updates += 1;
        }
        self.estimate()
    }

    fn limit(&self, explained: f64) -> f64 {
        4.0 * self.params.force_gate_nm + 3.0 * explained.max(0.0).sqrt()
    }

    fn mark_change(&mut self) {
        if self.last_change.is_none_or(|c| c + 1 < self.sample) {
            self.force_changes += 1;
        }
        self.last_change = Some(self.sample);
    }

    /// The reversal pairs: per speed level, the last settled sliding row of the approach to a
    /// reversal, differenced with the first settled row after it at the same |v| (the other
    /// sign), however long the joint stuck in between. Gravity, inertia and the constant
    /// force go out as in every window; the friction's change is its Coulomb jump plus the
    /// Stribeck level at that speed, both ways: the information on ρ.
    fn reversal_pairs(&mut self, row: Row, omega: f64, sign: i8, settled: bool) {
        let pr = self.params;
        if !pr.reversal_pairs {
            return;
        }
        let low = pr.excitation_rad_s.max(1e-3);
        if settled {
            let (si, oi) = if sign > 0 { (1, 0) } else { (0, 1) };
            for l in 0..PAIR_LEVELS {
                let level = low * (1.5 + l as f64 / (PAIR_LEVELS - 1) as f64);
                if omega.abs() < level {
                    continue;
                }
                if let Some(o) = self.slots[l][oi] {
                    let fresh = self.sample - o.sample <= pr.pair_max_samples as u64;
                    let matched = (omega.abs() - o.row.v.abs()).abs() <= pr.speed_match_rad_s;
                    if o.open && fresh && matched && self.pending[l].is_none() {
                        self.pending[l] = Some(Pending {
                            r0: o.row,
                            r1: row,
                            s0: o.sample,
                            s1: self.sample,
                        });
                        self.slots[l][oi] = Some(Slot { open: false, ..o });
                    }
                }
                self.slots[l][si] = Some(Slot {
                    row,
                    sample: self.sample,
                    open: true,
                });
            }
        }
        // Confirmation: M samples after the departure row, if no force change was detected
        // since the approach row, and the pair's residual is within the gate's limit (a
        // change while the joint stuck shows only there).
        for l in 0..PAIR_LEVELS {
            let Some(pd) = self.pending[l] else {
                continue;
            };
            if self.sample < pd.s1 + pr.confirm_samples as u64 {
                continue;
            }
            self.pending[l] = None;
            if self.last_local_change.is_some_and(|c| c >= pd.s0) {
                continue;
            }
            let (dy, dphi) = diff(&pd.r1, &pd.r0);
            let e = dy - dphi.dot(&self.p);
            // Stricter than the gate's limit: a change while the joint stuck shows only here.
            let explained = dphi.dot(&(self.cov * dphi)).max(0.0);
            if e.is_nan() || e.abs() > 2.0 * pr.force_gate_nm + 3.0 * explained.sqrt() {
                self.mark_change();
                continue;
            }
            let lp = [pr.forgetting, pr.pair_forgetting];
            if self.update(dy, dphi, [false, true], lp).is_some() {
                self.updates += 1;
                self.pair_updates += 1;
            }
        }
    }

    /// RLS update of the parameters in `mask` (the others' rows of K zeroed), with the
    /// forgetting `lambda` on those directions; then the bounds. `None`: nothing changed.
    fn update(
        &mut self,
        dy: f64,
        dphi: Vec2,
        mask: [bool; ADAPT_PARAMS],
        lambda: [f64; ADAPT_PARAMS],
    ) -> Option<()> {
        let e = dy - dphi.dot(&self.p);
        let mut cov = self.cov;
        let mut f = Vec2::repeat(1.0);
        for i in 0..ADAPT_PARAMS {
            if mask[i] {
                f[i] = lambda[i].sqrt().recip();
            }
        }
        for r in 0..ADAPT_PARAMS {
            for c in 0..ADAPT_PARAMS {
                cov[(r, c)] *= f[r] * f[c];
            }
        }
        let pphi = cov * dphi;
        let s = self.params.residual_var + dphi.dot(&pphi);
        if !(e.is_finite() && s.is_finite() && s > 0.0) {
            return None;
        }
        self.last_residual = e;
        let mut k = Vec2::zeros();
        for i in 0..ADAPT_PARAMS {
            if mask[i] {
                k[i] = pphi[i] / s;
            }
        }
        let p = self.p + k * e;
        // Joseph form: valid for the masked gain too.
        let a = Mat2::identity() - k * dphi.transpose();
        let cov = a * cov * a.transpose() + k * k.transpose() * self.params.residual_var;
        self.cov = (cov + cov.transpose()) * 0.5;
        self.p = p;
        self.bound();
        self.active = true;
        Some(())
    }

    // No diagonal above its prior: D P D with D = diag(min(1, √(prior/Pii))) stays positive;
    // parameters into physical bounds; anything non-finite back to the prior.
    fn bound(&mut self) {
        let finite = self.p.iter().chain(self.cov.iter()).all(|v| v.is_finite());
        if !finite {
            let (u, f, pu) = (self.updates, self.force_changes, self.pair_updates);
            self.reset();
            (self.updates, self.force_changes, self.pair_updates) = (u, f, pu);
            return;
        }
        let mut d = [1.0; ADAPT_PARAMS];
        for (i, di) in d.iter_mut().enumerate() {
            let max = self.params.prior_std[i].powi(2);
            let pii = self.cov[(i, i)];
            if pii > max {
                *di = (max / pii).sqrt();
            } else if pii <= 0.0 {
                // Numerically lost: tiny but positive.
                self.cov[(i, i)] = max * 1e-12;
            }
        }
        for i in 0..ADAPT_PARAMS {
            for j in 0..ADAPT_PARAMS {
                self.cov[(i, j)] *= d[i] * d[j];
            }
        }
        self.p[0] = self.p[0].clamp(C_BOUNDS.0, C_BOUNDS.1);
        self.p[1] = self.p[1].clamp(RHO_BOUNDS.0, RHO_BOUNDS.1);
    }

    /// The current estimate. RT-safe.
    pub fn estimate(&self) -> AdaptEstimate {
        let b = &self.base;
        let r = self.p[1];
        AdaptEstimate {
            kt: self.p[0] * self.params.ktn,
            friction: FrictionModel {
                fc_pos: b.fc_pos * r,
                fc_neg: b.fc_neg * r,
                b_pos: b.b_pos * r,
                b_neg: b.b_neg * r,
                ..*b
            },
            friction_scale: r,
            active: self.active,
        }
    }

    /// Standard deviations of `[c, ρ]` from P.
    pub fn std_devs(&self) -> [f64; ADAPT_PARAMS] {
        let mut s = [0.0; ADAPT_PARAMS];
        for (i, v) in s.iter_mut().enumerate() {
            *v = self.cov[(i, i)].max(0.0).sqrt();
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: f64 = 1e-3;
    const N: f64 = 60.0;
    const KTN: f64 = 0.33;
    const J: f64 = 1.0;

    fn base() -> FrictionModel {
        FrictionModel {
            fc_pos: 2.4,
            b_pos: 2.6,
            fc_neg: 2.3,
            b_neg: 2.4,
            k: 200.0,
            k_cap: 200.0,
            gravity_amplitude: 10.9,
        }
    }

    fn scaled(m: FrictionModel, f: f64) -> FrictionModel {
        FrictionModel {
            fc_pos: m.fc_pos * f,
            fc_neg: m.fc_neg * f,
            b_pos: m.b_pos * f,
            b_neg: m.b_neg * f,
            ..m
        }
    }

    /// A position-controlled axis whose true model is the adapter's form with torque constant
    /// `kt_scale · Ktn` and friction `truth`; the encoder is quantised (10 000 counts per motor
    /// turn), the current noisy (5 mA, seeded). Returns the adapter after `seconds`.
    struct Rig {
        theta: f64,
        omega: f64,
        v_est: f64,
        last_q: f64,
        rng: u64,
    }

    impl Rig {
        fn new() -> Self {
            Self {
                theta: 0.0,
                omega: 0.0,
                v_est: 0.0,
                last_q: 0.0,
                rng: 0x9E37_79B9_7F4A_7C15,
            }
        }

        fn noise(&mut self) -> f64 {
            // xorshift, uniform in ±√3 (unit variance).
            self.rng ^= self.rng << 13;
            self.rng ^= self.rng >> 7;
            self.rng ^= self.rng << 17;
            ((self.rng >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 2.0 * 3f64.sqrt()
        }

        /// One period: returns (measured current, quantised angle, velocity estimate).
        fn period(
            &mut self,
            reference: (f64, f64),
            kt_scale: f64,
            truth: &FrictionModel,
            tau_ext: f64,
        ) -> (f64, f64, f64) {
            let (r, rv) = reference;
            let g = base().gravity_amplitude;
            let tau = 400.0 * (r - self.theta) + 40.0 * (rv - self.v_est) - g * self.theta.sin();
            let current = tau / (N * KTN);
            for _ in 0..10 {
                let dt = T / 10.0;
                let net = kt_scale * N * KTN * current
                    - truth.friction(self.omega)
                    - truth.gravity(self.theta)
                    - tau_ext;
                self.omega += net / J * dt;
                self.theta += self.omega * dt;
            }
            let q = 2.0 * std::f64::consts::PI / (10_000.0 * N);
            let meas = (self.theta / q).floor() * q;
            let v_raw = (meas - self.last_q) / T;
            self.last_q = meas;
            self.v_est += 0.2 * (v_raw - self.v_est);
            (current + 0.005 * self.noise(), meas, self.v_est)
        }
    }

    fn adapter() -> FrictionAdapter {
        FrictionAdapter::new(AdaptParams::rig_default(KTN, N, J, T), base()).unwrap()
    }

    fn ext_at(t: f64) -> f64 {
        // Weight-like steps of the external torque, 5 s each.
        [0.0, 8.0, 16.0, 4.0, -10.0, 12.0][((t / 5.0) as usize) % 6]
    }

    fn run(
        a: &mut FrictionAdapter,
        rig: &mut Rig,
        seconds: f64,
        t0: f64,
        kt_scale: f64,
        truth: &FrictionModel,
        moving: bool,
    ) -> AdaptEstimate {
        let mut est = a.estimate();
        let n = (seconds / T) as usize;
        for i in 0..n {
            let t = t0 + i as f64 * T;
            let w = 2.0 * std::f64::consts::PI / 4.0;
            let reference = if moving {
                (0.25 * (w * t).sin(), 0.25 * w * (w * t).cos())
            } else {
                (0.1, 0.0)
            };
            let (i_a, th, v) = rig.period(reference, kt_scale, truth, ext_at(t));
            est = a.step(i_a, th, v);
        }
        est
    }

    #[test]
    fn converges_to_a_drifted_kt_and_friction() {
        let truth = scaled(base(), 1.2);
        let mut a = adapter();
        let mut rig = Rig::new();
        let e = run(&mut a, &mut rig, 60.0, 0.0, 0.9, &truth, true);
        assert!((e.kt / KTN - 0.9).abs() < 0.01, "c = {}", e.kt / KTN);
        let r = e.friction_scale;
        assert!(
            (r - 1.2).abs() < 0.05,
            "rho {r}, pair updates {}",
            a.pair_updates()
        );
        assert!((e.friction.fc_pos - truth.fc_pos).abs() < 0.12);
        // Every step of the external torque (11 in 60 s) was seen by the gate.
        assert!(
            a.force_changes() >= 11,
            "force changes {}",
            a.force_changes()
        );
        assert!(a.updates() > 5_000, "updates {}", a.updates());
    }

    #[test]
    fn with_the_identified_model_true_it_stays_there() {
        let mut a = adapter();
        let mut rig = Rig::new();
        let e = run(&mut a, &mut rig, 40.0, 0.0, 1.0, &base(), true);
        assert!((e.kt / KTN - 1.0).abs() < 0.01, "c = {}", e.kt / KTN);
        assert!(
            (e.friction_scale - 1.0).abs() < 0.05,
            "rho {}, pair updates {}",
            e.friction_scale,
            a.pair_updates()
        );
    }

    #[test]
    fn freezes_at_standstill_and_the_covariance_stays_bounded() {
        let truth = scaled(base(), 1.2);
        let mut a = adapter();
        let mut rig = Rig::new();
        run(&mut a, &mut rig, 20.0, 0.0, 0.9, &truth, true);
        // Come to rest, then hold still for a minute while the external torque steps and Kt
        // and friction differ from the estimate: nothing may move.
        run(&mut a, &mut rig, 3.0, 20.0, 0.9, &truth, false);
        let before = a.estimate();
        let sd = a.std_devs();
        let updates = a.updates();
        let e = run(&mut a, &mut rig, 60.0, 23.0, 1.1, &base(), false);
        assert_eq!(a.updates(), updates);
        assert_eq!(e.kt, before.kt);
        assert_eq!(e.friction, before.friction);
        assert!(!e.active);
        assert_eq!(a.std_devs(), sd);
    }

    #[test]
    fn covariance_never_exceeds_the_prior_with_strong_forgetting() {
        let mut a = adapter();
        a.set_tuning(0.95, 0.0).unwrap();
        let prior = a.std_devs();
        let mut rig = Rig::new();
        // Constant velocity: no information on c or ρ; strong forgetting would wind P up.
        for i in 0..20_000 {
            let t = i as f64 * T;
            let (i_a, th, v) = rig.period((0.02 * t, 0.02), 1.0, &base(), 5.0);
            a.step(i_a, th, v);
            let sd = a.std_devs();
            for j in 0..ADAPT_PARAMS {
                assert!(
                    sd[j] <= prior[j] * (1.0 + 1e-9),
                    "{j}: {} > {}",
                    sd[j],
                    prior[j]
                );
            }
        }
        assert!(a.updates() > 0);
        let e = a.estimate();
        assert!(e.kt.is_finite() && (0.5..=1.5).contains(&(e.kt / KTN)));
    }

    #[test]
    fn bad_input_is_skipped_and_bad_settings_refused() {
        let mut a = adapter();
        let e0 = a.step(0.1, 0.0, 0.0);
        assert_eq!(a.step(f64::NAN, 0.0, 0.0), e0);
        assert_eq!(a.step(0.1, f64::INFINITY, 0.0), e0);
        assert_eq!(a.step(0.1, 0.0, f64::NAN), e0);
        for _ in 0..3000 {
            a.step(1e300, 1e300, 1e300);
        }
        let e = a.estimate();
        assert!(e.kt.is_finite() && e.friction.fc_pos.is_finite());
        assert!(a.set_tuning(0.0, 0.02).is_err());
        assert!(a.set_tuning(1.01, 0.02).is_err());
        assert!(a.set_tuning(0.999, -1.0).is_err());
        assert!(a.set_tuning(0.999, f64::NAN).is_err());
        let mut p = AdaptParams::rig_default(KTN, N, J, T);
        p.filter_rad_s = 0.0;
        assert!(FrictionAdapter::new(p, base()).is_err());
        p = AdaptParams::rig_default(KTN, N, J, T);
        p.window_samples = MAX_WINDOW_SAMPLES - p.confirm_samples;
        assert!(FrictionAdapter::new(p, base()).is_err());
    }

    /// The plant's LuGre friction (rig-physics, the emulator's own), scaled by `scale` in
    /// Fc, Fs and B as the drift test's plant_set steps do.
    fn lugre(scale: f64) -> rig_physics::FrictionParams {
        let p = rig_physics::FrictionParams::default();
        rig_physics::FrictionParams {
            fc_pos_nm: p.fc_pos_nm * scale,
            fc_neg_nm: p.fc_neg_nm * scale,
            fs_pos_nm: p.fs_pos_nm * scale,
            fs_neg_nm: p.fs_neg_nm * scale,
            b_nm_s_per_rad: p.b_nm_s_per_rad * scale,
            ..p
        }
    }

    /// What `target-rt experiment friction-id` identifies on that friction
    /// (examples/bench-tests/data/friction-model-x.json): a line per direction that misses the
    /// Stribeck curve by up to 0.35 N·m.
    fn identified() -> FrictionModel {
        FrictionModel {
            fc_pos: 2.388_701_938_572_048,
            b_pos: 2.607_717_069_845_149,
            fc_neg: 2.290_497_381_446_349,
            b_neg: 2.440_638_919_176_642,
            k: 200.0,
            k_cap: 200.0,
            gravity_amplitude: 10.897_670_195_375_943,
        }
    }

    impl Rig {
        /// One period with the plant's LuGre friction `fr` (10 substeps, as the emulator).
        fn period_lugre(
            &mut self,
            reference: (f64, f64),
            kt_scale: f64,
            fr: &mut rig_physics::Friction,
            tau_ext: f64,
        ) -> (f64, f64, f64) {
            let (r, rv) = reference;
            let g = identified().gravity_amplitude;
            let tau = 400.0 * (r - self.theta) + 40.0 * (rv - self.v_est) - g * self.theta.sin();
            let current = tau / (N * KTN);
            for _ in 0..10 {
                let dt = T / 10.0;
                let net = kt_scale * N * KTN * current
                    - fr.step(dt, self.omega)
                    - identified().gravity(self.theta)
                    - tau_ext;
                self.omega += net / J * dt;
                self.theta += self.omega * dt;
            }
            let q = 2.0 * std::f64::consts::PI / (10_000.0 * N);
            let meas = (self.theta / q).floor() * q;
            let v_raw = (meas - self.last_q) / T;
            self.last_q = meas;
            self.v_est += 0.2 * (v_raw - self.v_est);
            (current + 0.005 * self.noise(), meas, self.v_est)
        }
    }

    /// The drift test's motion and loads on the plant's friction: the paper's 20 s sine of
    /// 0.25 rad (0.079 rad/s at most, all of it in the Stribeck region), weight-like torque
    /// steps every 10 s away from the reversals, no drift for 30 s, then Kt −10 % and the
    /// friction +20 %. Returns (ρ at 30 s, the estimate at the end, the times the joint
    /// stuck at a reversal, s).
    fn lugre_run(a: &mut FrictionAdapter) -> (f64, AdaptEstimate, Vec<f64>) {
        let mut rig = Rig::new();
        let mut fr = rig_physics::Friction::new(lugre(1.0)).unwrap();
        let w = std::f64::consts::TAU / 20.0;
        let (mut rho30, mut est) = (f64::NAN, a.estimate());
        let (mut stuck, mut stuck_since) = (Vec::new(), None);
        for k in 0..120_000 {
            let t = k as f64 * T;
            if k == 30_000 {
                rho30 = a.estimate().friction_scale;
                fr.set_params(lugre(1.2)).unwrap();
            }
            let kt = if k < 30_000 { 1.0 } else { 0.9 };
            let ext = [0.0, 8.0, 16.0, 4.0, 10.0, 12.0][(((t + 8.0) / 10.0) as usize) % 6];
            let reference = (0.25 * (w * t).sin(), 0.25 * w * (w * t).cos());
            let (i_a, th, v) = rig.period_lugre(reference, kt, &mut fr, ext);
            est = a.step(i_a, th, v);
            // The truth's stick: |θ̇| below 1 mrad/s.
            match (rig.omega.abs() < 1e-3, stuck_since) {
                (true, None) => stuck_since = Some(t),
                (false, Some(t0)) => {
                    if t - t0 > 0.05 {
                        stuck.push(t - t0);
                    }
                    stuck_since = None;
                }
                _ => {}
            }
        }
        (rho30, est, stuck)
    }

    #[test]
    fn rho_follows_a_friction_drift_on_the_plants_lugre_friction() {
        let mut a =
            FrictionAdapter::new(AdaptParams::rig_default(KTN, N, J, T), identified()).unwrap();
        let (rho30, e, stuck) = lugre_run(&mut a);
        // The run is the hard case: the joint sticks at every reversal (11 in 120 s).
        let sticks = stuck.iter().filter(|&&s| s > 0.2).count();
        assert!(sticks >= 10, "stuck {stuck:?}");
        eprintln!(
            "rho at 30 s {rho30:.4}, at the end {:.4}; c {:.4}; pair updates {}, updates {}, \
             force changes {}; stuck {stuck:.2?} s",
            e.friction_scale,
            e.kt / KTN,
            a.pair_updates(),
            a.updates(),
            a.force_changes()
        );
        // Without drift ρ stays at the identified model (the line's Stribeck miss cancels
        // within the low levels), with it ρ follows to 1.2.
        assert!((rho30 - 1.0).abs() < 0.05, "rho before the drift {rho30}");
        assert!(
            (e.friction_scale - 1.2).abs() < 0.05 * 1.2,
            "rho after the drift {}",
            e.friction_scale
        );
        assert!((e.kt / KTN - 0.9).abs() < 0.01, "c = {}", e.kt / KTN);
        assert!(a.pair_updates() >= 20, "pair updates {}", a.pair_updates());
    }
}
