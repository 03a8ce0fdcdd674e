//! One rocker axis: motor → belt → reducer → rocker (+ tray), with friction, gravity,
//! optional torque ripple and hard joint limits.
//!
//! `J θ̈ = η·N·Kt·I + τ_ripple + τ_limit − τf − τg − τint − τb`, `J = N²·Jm + J_L`
//! (brief section 1; all torques joint side, τf, τg, τint and the brake τb in load convention).
//! Integration: semi-implicit (symplectic) Euler, ω first, then θ with the new ω.
//!
//! The holding brake sits on the motor shaft and is a dry-friction element (static capacity
//! `η·N·T_hold` at the joint, kinetic `kinetic_fraction` of it). It is solved as a constraint
//! in the velocity update (no stiff spring): see [`Axis::step_coupled`].

use serde::{Deserialize, Serialize};

use crate::error::{finite, non_negative, positive, PhysicsError};
use crate::friction::{Friction, FrictionParams};

/// Standard gravity \[m/s²\].
pub const STANDARD_GRAVITY: f64 = 9.80665;

/// How the rocker stands; sets the sign of gravity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum GravityConvention {
    /// Upright rocker (brief's assumption): `τg = −G·sin θ`, gravity pulls away from θ = 0.
    #[default]
    Upright,
    /// Hanging rocker: `τg = +G·sin θ`, gravity pulls back to θ = 0.
    Hanging,
}

/// Parameters of one rocker axis. Defaults are the brief's nominal values (section 5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AxisParams {
    /// Motor torque constant Kt \[N·m/A\]. Brief: 0.32.
    pub kt_nm_per_a: f64,
    /// Motor rotor inertia Jm \[kg·m²\]. Brief: 1.8e-4 (1.8 kg·cm²).
    pub rotor_inertia_kgm2: f64,
    /// Belt ratio. Brief: 2.
    pub belt_ratio: f64,
    /// Reducer ratio. Brief: 30.
    pub reducer_ratio: f64,
    /// Transmission efficiency η in (0, 1]: the joint receives `η·N·Kt·I`. A constant factor in
    /// both power-flow directions (a simplification; real gears lose more when back-driven).
    /// Default 1.0 (losses are then all in the friction model).
    pub efficiency: f64,
    /// Rocker mass \[kg\]. Brief: 3.
    pub rocker_mass_kg: f64,
    /// Rocker centre of mass from the pivot l_c \[m\]. Brief: 0.25.
    pub rocker_com_m: f64,
    /// Tray + grip + sensor mass m_e beyond the force sensor \[kg\], at the lever end. Brief: 0.6.
    pub tray_mass_kg: f64,
    /// Fixed rod length l0 \[m\]. Brief: 0.40.
    pub l0_m: f64,
    /// Extension of the movable rod l1 \[m\]. Brief: 0.15. Lever `L = l0 + l1`.
    pub l1_m: f64,
    /// Extra joint-side inertia (e.g. the rocker's own distributed inertia about its COM)
    /// \[kg·m²\]. Default 0: rocker and tray are point masses.
    pub extra_inertia_kgm2: f64,
    /// Gravitational acceleration \[m/s²\]; 0 switches gravity off.
    pub gravity_mps2: f64,
    /// Upright or hanging.
    pub gravity_convention: GravityConvention,
    /// Torque-ripple amplitude, joint side \[N·m\]: `A·sin(N·θ + φ)`, once per motor revolution.
    /// Default 0.
    pub ripple_amplitude_nm: f64,
    /// Torque-ripple phase φ \[rad\].
    pub ripple_phase_rad: f64,
    /// Lower hard limit \[rad\].
    pub limit_lower_rad: f64,
    /// Upper hard limit \[rad\].
    pub limit_upper_rad: f64,
    /// Stiffness of the end stops \[N·m/rad\].
    pub limit_stiffness_nm_per_rad: f64,
    /// Damping of the end stops while in contact \[N·m·s/rad\].
    pub limit_damping_nm_s_per_rad: f64,
    /// Joint friction.
    pub friction: FrictionParams,
    /// Holding torque of the motor brake, motor side \[N·m\] (reaches the joint as
    /// `η·N·T_hold`). Default 1.3 N·m (a typical holding brake of a 400 W servo motor):
    /// 78 N·m at the joint, 4.0 times the worst-case static load of this rig, which is
    /// `√(G² + (m_w·g·L)²) = √(10.59² + 16.18²) = 19.34 N·m` at θ = atan(G / m_w g L) = 0.58 rad
    /// (rocker + tray gravity G plus the heaviest rope weight m_w = 3 kg of the paper schedule),
    /// i.e. 0.32 N·m on the motor shaft. 0 makes the brake do nothing.
    pub brake_holding_torque_nm: f64,
    /// Kinetic (slipping) brake torque as a fraction of the holding torque, in (0, 1].
    /// Default 0.8.
    pub brake_kinetic_fraction: f64,
}

impl Default for AxisParams {
    fn default() -> Self {
        Self {
            kt_nm_per_a: 0.32,
            rotor_inertia_kgm2: 1.8e-4,
            belt_ratio: 2.0,
            reducer_ratio: 30.0,
            efficiency: 1.0,
            rocker_mass_kg: 3.0,
            rocker_com_m: 0.25,
            tray_mass_kg: 0.6,
            l0_m: 0.40,
            l1_m: 0.15,
            extra_inertia_kgm2: 0.0,
            gravity_mps2: STANDARD_GRAVITY,
            gravity_convention: GravityConvention::Upright,
            ripple_amplitude_nm: 0.0,
            ripple_phase_rad: 0.0,
            limit_lower_rad: -1.2,
            limit_upper_rad: 1.2,
            limit_stiffness_nm_per_rad: 2e4,
            limit_damping_nm_s_per_rad: 200.0,
            friction: FrictionParams::default(),
            brake_holding_torque_nm: 1.3,
            brake_kinetic_fraction: 0.8,
        }
    }
}

impl AxisParams {
    /// Total ratio N = belt × reducer (motor angle = N·θ).
    pub fn ratio(&self) -> f64 {
        self.belt_ratio * self.reducer_ratio
    }

    /// Lever L = l0 + l1 \[m\].
    pub fn lever_m(&self) -> f64 {
        self.l0_m + self.l1_m
    }

    /// Joint-side load inertia `J_L = m_r·l_c² + m_e·L² + extra` \[kg·m²\].
    pub fn load_inertia(&self) -> f64 {
        let l = self.lever_m();
        self.rocker_mass_kg * self.rocker_com_m * self.rocker_com_m
            + self.tray_mass_kg * l * l
            + self.extra_inertia_kgm2
    }

    /// Total joint-side inertia `J = N²·Jm + J_L` \[kg·m²\].
    pub fn total_inertia(&self) -> f64 {
        let n = self.ratio();
        n * n * self.rotor_inertia_kgm2 + self.load_inertia()
    }

    /// Tray inertia beyond the sensor `J1 = m_e·L²` \[kg·m²\].
    pub fn tray_inertia(&self) -> f64 {
        let l = self.lever_m();
        self.tray_mass_kg * l * l
    }

    /// Gravity coefficient `G = g·(m_r·l_c + m_e·L)` \[N·m\] (brief section 4, with the rocker
    /// as one mass at l_c).
    pub fn gravity_coefficient(&self) -> f64 {
        self.gravity_mps2
            * (self.rocker_mass_kg * self.rocker_com_m + self.tray_mass_kg * self.lever_m())
    }

    /// Static (holding) capacity of the brake at the joint `η·N·T_hold` \[N·m\].
    pub fn brake_holding_torque_joint(&self) -> f64 {
        self.efficiency * self.ratio() * self.brake_holding_torque_nm
    }

    /// Kinetic (slipping) brake torque at the joint \[N·m\].
    pub fn brake_kinetic_torque_joint(&self) -> f64 {
        self.brake_kinetic_fraction * self.brake_holding_torque_joint()
    }

    /// Sign s of gravity: `τg = −s·G·sin θ` (s = 1 upright, −1 hanging).
    pub fn gravity_sign(&self) -> f64 {
        match self.gravity_convention {
            GravityConvention::Upright => 1.0,
            GravityConvention::Hanging => -1.0,
        }
    }

    /// Gravity load torque `τg(θ) = −s·G·sin θ` \[N·m\]. RT-safe.
    pub fn gravity_torque(&self, theta: f64) -> f64 {
        -self.gravity_sign() * self.gravity_coefficient() * theta.sin()
    }

    /// Tray gravity `τg1(θ) = −s·m_e·g·L·sin θ` \[N·m\]. RT-safe.
    pub fn tray_gravity_torque(&self, theta: f64) -> f64 {
        -self.gravity_sign() * self.tray_mass_kg * self.gravity_mps2 * self.lever_m() * theta.sin()
    }

    /// Checks ranges: positive inertias, ratios, Kt and lever; η in (0, 1]; limits ordered.
    pub fn validate(&self) -> Result<(), PhysicsError> {
        positive("axis.kt_nm_per_a", self.kt_nm_per_a)?;
        non_negative("axis.rotor_inertia_kgm2", self.rotor_inertia_kgm2)?;
        positive("axis.belt_ratio", self.belt_ratio)?;
        positive("axis.reducer_ratio", self.reducer_ratio)?;
        positive("axis.efficiency", self.efficiency)?;
        if self.efficiency > 1.0 {
            return Err(PhysicsError::InvalidParameter {
                name: "axis.efficiency",
                reason: "must be <= 1",
            });
        }
        non_negative("axis.rocker_mass_kg", self.rocker_mass_kg)?;
        non_negative("axis.rocker_com_m", self.rocker_com_m)?;
        non_negative("axis.tray_mass_kg", self.tray_mass_kg)?;
        non_negative("axis.l0_m", self.l0_m)?;
        non_negative("axis.l1_m", self.l1_m)?;
        positive("axis.lever_m", self.lever_m())?;
        non_negative("axis.extra_inertia_kgm2", self.extra_inertia_kgm2)?;
        positive("axis.total_inertia", self.total_inertia())?;
        non_negative("axis.gravity_mps2", self.gravity_mps2)?;
        finite("axis.ripple_amplitude_nm", self.ripple_amplitude_nm)?;
        finite("axis.ripple_phase_rad", self.ripple_phase_rad)?;
        finite("axis.limit_lower_rad", self.limit_lower_rad)?;
        finite("axis.limit_upper_rad", self.limit_upper_rad)?;
        if self.limit_lower_rad >= self.limit_upper_rad {
            return Err(PhysicsError::InvalidParameter {
                name: "axis.limit_*_rad",
                reason: "lower limit must be below upper limit",
            });
        }
        non_negative(
            "axis.limit_stiffness_nm_per_rad",
            self.limit_stiffness_nm_per_rad,
        )?;
        non_negative(
            "axis.limit_damping_nm_s_per_rad",
            self.limit_damping_nm_s_per_rad,
        )?;
        non_negative("axis.brake_holding_torque_nm", self.brake_holding_torque_nm)?;
        positive("axis.brake_kinetic_fraction", self.brake_kinetic_fraction)?;
        if self.brake_kinetic_fraction > 1.0 {
            return Err(PhysicsError::InvalidParameter {
                name: "axis.brake_kinetic_fraction",
                reason: "must be <= 1",
            });
        }
        self.friction.validate()
    }

    /// Checks that the explicit parts of the integrator are stable at substep `dt`:
    /// `ωn·dt < 1` for the end stops and the LuGre bristles, `c·dt/J < 1` for their damping.
    pub fn check_stability(&self, dt: f64) -> Result<(), PhysicsError> {
        positive("substep_s", dt)?;
        let j = self.total_inertia();
        let checks = [
            (
                "end-stop stiffness (omega_n*dt)",
                (self.limit_stiffness_nm_per_rad / j).sqrt() * dt,
            ),
            (
                "end-stop damping (c*dt/J)",
                self.limit_damping_nm_s_per_rad * dt / j,
            ),
            (
                "friction damping (c*dt/J)",
                self.friction.max_damping() * dt / j,
            ),
            (
                "LuGre bristle stiffness (omega_n*dt)",
                match self.friction.kind {
                    crate::friction::FrictionModelKind::LuGre => {
                        (self.friction.sigma0_nm_per_rad / j).sqrt() * dt
                    }
                    _ => 0.0,
                },
            ),
        ];
        for (what, value) in checks {
            if value >= 1.0 {
                return Err(PhysicsError::Unstable {
                    what,
                    value,
                    limit: 1.0,
                });
            }
        }
        Ok(())
    }
}

/// Kinematic state of an axis (joint side).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct AxisState {
    /// Joint angle θ \[rad\].
    pub theta: f64,
    /// Joint velocity θ̇ \[rad/s\].
    pub omega: f64,
}

/// Ground truth of the last step: the torques applied over it and the resulting state.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct AxisStepTruth {
    /// θ after the step \[rad\].
    pub theta: f64,
    /// θ̇ after the step \[rad/s\].
    pub omega: f64,
    /// θ̈ over the step \[rad/s²\].
    pub alpha: f64,
    /// Motor current used \[A\].
    pub current_a: f64,
    /// Drive torque at the joint `η·N·Kt·I` \[N·m\].
    pub motor_torque_nm: f64,
    /// Ripple torque (joint side) \[N·m\].
    pub ripple_torque_nm: f64,
    /// End-stop torque (drive convention: acts like motor torque) \[N·m\].
    pub limit_torque_nm: f64,
    /// Friction τf (load convention) \[N·m\].
    pub tau_friction: f64,
    /// Gravity τg (load convention) \[N·m\].
    pub tau_gravity: f64,
    /// Interaction torque τint actually applied, including its inertial part \[N·m\].
    pub tau_int: f64,
    /// Brake torque τb at the joint (load convention, mean over the step) \[N·m\]; 0 while
    /// the brake is released.
    pub tau_brake: f64,
    /// Whether the brake was engaged during the step.
    pub brake_engaged: bool,
    /// sin θ at the start of the step (reused by loads and sensors).
    pub sin_theta: f64,
    /// cos θ at the start of the step.
    pub cos_theta: f64,
}

/// One rocker axis: parameters, state and friction state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Axis {
    params: AxisParams,
    state: AxisState,
    friction: Friction,
    truth: AxisStepTruth,
    /// Brake command (released at construction).
    #[serde(default)]
    brake_engaged: bool,
    // Cached from params so that step does not recompute them.
    inertia: f64,
    gravity_coeff: f64,
    drive_gain: f64,
    ratio: f64,
    #[serde(default)]
    brake_static_nm: f64,
    #[serde(default)]
    brake_kinetic_nm: f64,
}

impl Axis {
    /// An axis at `initial` with relaxed friction bristles. Validates `params`.
    pub fn new(params: AxisParams, initial: AxisState) -> Result<Self, PhysicsError> {
        params.validate()?;
        finite("initial.theta", initial.theta)?;
        finite("initial.omega", initial.omega)?;
        let friction = Friction::new(params.friction)?;
        let mut axis = Self {
            params,
            state: initial,
            friction,
            truth: AxisStepTruth {
                theta: initial.theta,
                omega: initial.omega,
                sin_theta: initial.theta.sin(),
                cos_theta: initial.theta.cos(),
                ..AxisStepTruth::default()
            },
            brake_engaged: false,
            inertia: 0.0,
            gravity_coeff: 0.0,
            drive_gain: 0.0,
            ratio: 0.0,
            brake_static_nm: 0.0,
            brake_kinetic_nm: 0.0,
        };
        axis.recache();
        Ok(axis)
    }

    fn recache(&mut self) {
        let p = &self.params;
        self.inertia = p.total_inertia();
        self.gravity_coeff = p.gravity_sign() * p.gravity_coefficient();
        self.ratio = p.ratio();
        self.drive_gain = p.efficiency * self.ratio * p.kt_nm_per_a;
        self.brake_static_nm = p.brake_holding_torque_joint();
        self.brake_kinetic_nm = p.brake_kinetic_torque_joint();
    }

    /// Parameters in use.
    pub fn params(&self) -> &AxisParams {
        &self.params
    }

    /// Replaces all parameters (validated), keeping state and bristle deflection. RT-safe.
    pub fn set_params(&mut self, params: AxisParams) -> Result<(), PhysicsError> {
        params.validate()?;
        self.friction.set_params(params.friction)?;
        self.params = params;
        self.recache();
        Ok(())
    }

    /// Replaces the friction parameters (validated). RT-safe.
    pub fn set_friction(&mut self, friction: FrictionParams) -> Result<(), PhysicsError> {
        self.friction.set_params(friction)?;
        self.params.friction = friction;
        Ok(())
    }

    /// Sets the brake's holding torque (motor side, finite and >= 0) \[N·m\]. RT-safe.
    pub fn set_brake_holding_torque(&mut self, holding_nm: f64) -> Result<(), PhysicsError> {
        non_negative("axis.brake_holding_torque_nm", holding_nm)?;
        self.params.brake_holding_torque_nm = holding_nm;
        self.recache();
        Ok(())
    }

    /// Engages (`true`) or releases the holding brake from the next step on. RT-safe.
    pub fn set_brake(&mut self, engaged: bool) {
        self.brake_engaged = engaged;
    }

    /// Whether the brake is commanded engaged.
    pub fn brake_engaged(&self) -> bool {
        self.brake_engaged
    }

    /// Current state.
    pub fn state(&self) -> AxisState {
        self.state
    }

    /// Sets the state (e.g. to restart a run); friction bristles relax.
    pub fn set_state(&mut self, state: AxisState) {
        self.state = state;
        self.friction.reset();
    }

    /// The friction element (bristle state).
    pub fn friction(&self) -> &Friction {
        &self.friction
    }

    /// Total joint-side inertia J \[kg·m²\].
    pub fn inertia(&self) -> f64 {
        self.inertia
    }

    /// Ground truth of the last step.
    pub fn truth(&self) -> &AxisStepTruth {
        &self.truth
    }

    /// Motor angle N·θ \[rad\].
    pub fn motor_angle(&self) -> f64 {
        self.ratio * self.state.theta
    }

    /// Advances by `dt` with motor current `motor_current_a` and a given interaction torque
    /// `tau_int` (load convention). RT-safe.
    pub fn step(&mut self, dt: f64, motor_current_a: f64, tau_int: f64) -> &AxisStepTruth {
        self.step_coupled(dt, motor_current_a, tau_int, 0.0)
    }

    /// Like [`Axis::step`], for a load whose torque is affine in the acceleration:
    /// `τint = tau_int0 + load_inertia·θ̈` (e.g. a rope with a hanging mass). The algebraic
    /// loop is solved exactly by adding `load_inertia` to J for this step. RT-safe.
    ///
    /// With the brake engaged, the brake torque is chosen inside the velocity update as a
    /// constraint (Moreau-style time stepping of dry friction), so it neither chatters nor
    /// creeps and never does positive work. With τnet the sum of all other torques (drive
    /// convention) and `C_s`, `C_k` the static and kinetic capacities at the joint:
    /// - moving (ω ≠ 0) and still moving the same way after a step with the kinetic torque
    ///   `−sign(ω)·C_k`: it slips with that torque;
    /// - otherwise the velocity reaches zero within the step (or is zero): the torque that stops
    ///   it in this step, `τreq = −(J ω / dt + τnet)`, is applied if `|τreq| ≤ C_s` and the
    ///   axis is locked (ω = 0 exactly, θ unchanged); if not, it breaks away in the direction
    ///   of τnet against `sign(τreq)·C_k`.
    pub fn step_coupled(
        &mut self,
        dt: f64,
        motor_current_a: f64,
        tau_int0: f64,
        load_inertia: f64,
    ) -> &AxisStepTruth {
        let p = &self.params;
        let theta = self.state.theta;
        let omega = self.state.omega;
        let (sin_t, cos_t) = theta.sin_cos();

        let tau_m = self.drive_gain * motor_current_a;
        let tau_r = if p.ripple_amplitude_nm != 0.0 {
            p.ripple_amplitude_nm * (self.ratio * theta + p.ripple_phase_rad).sin()
        } else {
            0.0
        };
        let tau_lim = end_stop_torque(p, theta, omega);
        let tau_g = -self.gravity_coeff * sin_t;
        let tau_f = self.friction.step(dt, omega);

        let j_eff = self.inertia + load_inertia;
        let (alpha, omega1, theta1, tau_b) = if self.brake_engaged {
            let tau_net = tau_m + tau_r + tau_lim - tau_f - tau_g - tau_int0;
            brake_step(
                dt,
                theta,
                omega,
                tau_net,
                j_eff,
                self.brake_static_nm,
                self.brake_kinetic_nm,
            )
        } else {
            let alpha = (tau_m + tau_r + tau_lim - tau_f - tau_g - tau_int0) / j_eff;
            let omega1 = omega + alpha * dt;
            (alpha, omega1, theta + omega1 * dt, 0.0)
        };
        self.state = AxisState {
            theta: theta1,
            omega: omega1,
        };
        self.truth = AxisStepTruth {
            theta: theta1,
            omega: omega1,
            alpha,
            current_a: motor_current_a,
            motor_torque_nm: tau_m,
            ripple_torque_nm: tau_r,
            limit_torque_nm: tau_lim,
            tau_friction: tau_f,
            tau_gravity: tau_g,
            tau_int: tau_int0 + load_inertia * alpha,
            tau_brake: tau_b,
            brake_engaged: self.brake_engaged,
            sin_theta: sin_t,
            cos_theta: cos_t,
        };
        &self.truth
    }
}

/// One velocity/position update with the brake engaged: returns `(α, ω₁, θ₁, τb)` with τb
/// in load convention (`J α = τnet − τb`). `c_static` ≥ `c_kinetic` ≥ 0 are the capacities at
/// the joint. See [`Axis::step_coupled`]. RT-safe.
#[inline]
fn brake_step(
    dt: f64,
    theta: f64,
    omega: f64,
    tau_net: f64,
    j: f64,
    c_static: f64,
    c_kinetic: f64,
) -> (f64, f64, f64, f64) {
    if omega != 0.0 {
        // Slipping: the kinetic torque opposes the motion.
        let tau_b = omega.signum() * c_kinetic;
        let alpha = (tau_net - tau_b) / j;
        let omega1 = omega + alpha * dt;
        if omega1 * omega > 0.0 {
            return (alpha, omega1, theta + omega1 * dt, tau_b);
        }
    }
    // The velocity is zero or reaches zero within this step. Drive-convention torque that the
    // brake must supply to end the step at rest:
    let tau_req = -(j * omega / dt + tau_net);
    if tau_req.abs() <= c_static {
        // Locked: ω exactly 0, θ unchanged (no creep).
        (-omega / dt, 0.0, theta, -tau_req)
    } else {
        // Breaks away (or passes through zero) towards τnet, against the kinetic torque. ω₁
        // has the sign of −τreq, so τb opposes the motion over the step.
        let tau_b = -tau_req.signum() * c_kinetic;
        let alpha = (tau_net - tau_b) / j;
        let omega1 = omega + alpha * dt;
        (alpha, omega1, theta + omega1 * dt, tau_b)
    }
}

/// Spring-damper end stops; they only push (never pull the axis into the stop). RT-safe.
fn end_stop_torque(p: &AxisParams, theta: f64, omega: f64) -> f64 {
    if theta > p.limit_upper_rad {
        let t = -p.limit_stiffness_nm_per_rad * (theta - p.limit_upper_rad)
            - p.limit_damping_nm_s_per_rad * omega;
        t.min(0.0)
    } else if theta < p.limit_lower_rad {
        let t = -p.limit_stiffness_nm_per_rad * (theta - p.limit_lower_rad)
            - p.limit_damping_nm_s_per_rad * omega;
        t.max(0.0)
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ideal() -> AxisParams {
        AxisParams {
            friction: FrictionParams::none(),
            gravity_mps2: 0.0,
            ..AxisParams::default()
        }
    }

    #[test]
    fn nominal_derived_values() {
        let p = AxisParams::default();
        assert_eq!(p.ratio(), 60.0);
        assert!((p.lever_m() - 0.55).abs() < 1e-12);
        assert!((p.load_inertia() - (3.0 * 0.0625 + 0.6 * 0.3025)).abs() < 1e-12);
        assert!((p.total_inertia() - (0.648 + 0.369)).abs() < 1e-9);
        assert!((p.gravity_coefficient() - STANDARD_GRAVITY * 1.08).abs() < 1e-9);
        assert!((p.tray_inertia() - 0.1815).abs() < 1e-12);
        p.validate().unwrap();
        p.check_stability(1e-4).unwrap();
    }

    #[test]
    fn constant_torque_gives_analytic_acceleration() {
        let p = ideal();
        let mut ax = Axis::new(p, AxisState::default()).unwrap();
        let expect = 60.0 * 0.32 * 0.5 / p.total_inertia();
        let dt = 1e-4;
        for _ in 0..1000 {
            let t = ax.step(dt, 0.5, 0.0);
            assert!((t.alpha - expect).abs() < 1e-12);
        }
        let s = ax.state();
        assert!((s.omega - expect * 0.1).abs() < 1e-9);
        // Symplectic Euler: θ_n = α dt² n(n+1)/2.
        assert!((s.theta - expect * dt * dt * 1000.0 * 1001.0 / 2.0).abs() < 1e-12);
        // Efficiency scales the drive torque.
        let mut ax = Axis::new(
            AxisParams {
                efficiency: 0.8,
                ..p
            },
            AxisState::default(),
        )
        .unwrap();
        assert!((ax.step(dt, 0.5, 0.0).alpha - 0.8 * expect).abs() < 1e-12);
    }

    #[test]
    fn a_kt_drift_online_scales_the_drive_torque_and_keeps_the_state() {
        let p = ideal();
        let mut ax = Axis::new(p, AxisState::default()).unwrap();
        let dt = 1e-4;
        for _ in 0..100 {
            ax.step(dt, 0.5, 0.0);
        }
        let before = ax.state();
        // Kt 10 % down mid-run (a warm motor): same current, 10 % less torque from the next step.
        ax.set_params(AxisParams {
            kt_nm_per_a: 0.9 * p.kt_nm_per_a,
            ..p
        })
        .unwrap();
        assert_eq!(ax.state(), before);
        let expect = 0.9 * 60.0 * 0.32 * 0.5 / p.total_inertia();
        assert!((ax.step(dt, 0.5, 0.0).alpha - expect).abs() < 1e-12);
    }

    #[test]
    fn interaction_torque_opposes_drive() {
        let mut ax = Axis::new(ideal(), AxisState::default()).unwrap();
        let t = ax.step(1e-4, 1.0, 19.2);
        assert!(t.alpha.abs() < 1e-12);
    }

    fn pendulum_energy(p: &AxisParams, s: AxisState) -> f64 {
        0.5 * p.total_inertia() * s.omega * s.omega
            + p.gravity_coefficient() * (1.0 - s.theta.cos())
    }

    #[test]
    fn symplectic_integrator_has_bounded_energy_drift() {
        // A frictionless hanging pendulum: energy must oscillate, not drift.
        let p = AxisParams {
            friction: FrictionParams::none(),
            gravity_convention: GravityConvention::Hanging,
            ..AxisParams::default()
        };
        let s0 = AxisState {
            theta: 0.8,
            omega: 0.0,
        };
        let mut ax = Axis::new(p, s0).unwrap();
        let e0 = pendulum_energy(&p, s0);
        let mut max_early: f64 = 0.0;
        let mut max_late: f64 = 0.0;
        let n = 1_000_000; // 100 s, about 30 periods
        for k in 0..n {
            ax.step(1e-4, 0.0, 0.0);
            let err = (pendulum_energy(&p, ax.state()) - e0).abs() / e0;
            if k < n / 10 {
                max_early = max_early.max(err);
            } else if k >= n - n / 10 {
                max_late = max_late.max(err);
            }
        }
        assert!(max_early < 1e-3, "early error {max_early}");
        assert!(max_late < 1e-3, "late error {max_late}");
        // No secular growth: the late error band is no wider than the early one (+10 %).
        assert!(max_late < 1.1 * max_early + 1e-9);
        // The motion stays within the initial amplitude (no energy pumped in).
        assert!(ax.state().theta.abs() < 0.8 + 1e-3);
    }

    #[test]
    fn stiction_holds_below_breakaway_and_slides_above() {
        let p = AxisParams {
            gravity_mps2: 0.0,
            ..AxisParams::default()
        };
        let n_kt = 60.0 * 0.32;
        // 2.4 N·m: above Fc+ (2.0) but below Fs (2.6): presliding only (the LuGre bristles
        // deflect nonlinearly near Fs, about 0.15 mrad here), then it stops for good.
        let mut ax = Axis::new(p, AxisState::default()).unwrap();
        for _ in 0..10_000 {
            ax.step(1e-4, 2.4 / n_kt, 0.0);
        }
        let s1 = ax.state();
        for _ in 0..10_000 {
            ax.step(1e-4, 2.4 / n_kt, 0.0);
        }
        let s = ax.state();
        assert!(s.theta.abs() < 5e-4, "crept to {}", s.theta);
        assert!(s.omega.abs() < 1e-9);
        assert!((s.theta - s1.theta).abs() < 1e-9, "still creeping");
        // 2.9 N·m: above Fs: breaks away and slides.
        let mut ax = Axis::new(p, AxisState::default()).unwrap();
        for _ in 0..20_000 {
            ax.step(1e-4, 2.9 / n_kt, 0.0);
        }
        assert!(ax.state().theta > 0.05, "only reached {}", ax.state().theta);
        // Once sliding, 2.4 N·m keeps it moving (Coulomb < applied < static): hysteresis.
        let mut ax = Axis::new(
            p,
            AxisState {
                theta: 0.0,
                omega: 0.5,
            },
        )
        .unwrap();
        for _ in 0..50_000 {
            ax.step(1e-4, 2.4 / n_kt, 0.0);
        }
        let v = ax.state().omega;
        // Steady state: g(v) + B v = 2.4.
        assert!(v > 0.05, "stopped: v = {v}");
        assert!((p.friction.steady_state_friction(v) - 2.4).abs() < 1e-3);
    }

    #[test]
    fn end_stop_holds_the_axis_near_the_limit() {
        let p = ideal();
        let mut ax = Axis::new(p, AxisState::default()).unwrap();
        for _ in 0..50_000 {
            ax.step(1e-4, 3.0, 0.0);
        }
        let s = ax.state();
        // 57.6 N·m against 2e4 N·m/rad: about 2.9 mrad inside the stop.
        assert!(s.theta > 1.2 && s.theta < 1.21, "theta {}", s.theta);
        assert!(s.omega.abs() < 1e-3);
    }

    #[test]
    fn ripple_has_one_period_per_motor_revolution() {
        let p = AxisParams {
            ripple_amplitude_nm: 0.15,
            ..ideal()
        };
        let quarter = std::f64::consts::FRAC_PI_2 / 60.0;
        let mut ax = Axis::new(
            p,
            AxisState {
                theta: quarter,
                omega: 0.0,
            },
        )
        .unwrap();
        assert!((ax.step(1e-4, 0.0, 0.0).ripple_torque_nm - 0.15).abs() < 1e-9);
    }

    #[test]
    fn brake_step_cases() {
        let (dt, j, cs, ck) = (1e-4, 1.0, 10.0, 8.0);
        // At rest, within the holding torque: locked exactly, brake carries τnet.
        assert_eq!(
            brake_step(dt, 0.3, 0.0, 9.0, j, cs, ck),
            (0.0, 0.0, 0.3, 9.0)
        );
        // At rest, beyond it: breaks away towards τnet against the kinetic torque.
        let (a, w, th, tb) = brake_step(dt, 0.3, 0.0, -12.0, j, cs, ck);
        assert_eq!((a, tb), (-4.0, -8.0));
        assert!(w < 0.0 && th < 0.3 && tb * w > 0.0);
        // Slipping on: kinetic torque opposes ω.
        let (a, w, _, tb) = brake_step(dt, 0.0, 1.0, 0.0, j, cs, ck);
        assert_eq!((a, tb), (-8.0, 8.0));
        assert!(w > 0.0 && w < 1.0);
        // Reaching zero within the step, τnet within holding: locked, with a stopping torque
        // no larger than the kinetic one.
        let w0 = 5e-4;
        let (a, w, th, tb) = brake_step(dt, 0.0, w0, 0.0, j, cs, ck);
        assert_eq!((w, th), (0.0, 0.0));
        assert!((a + w0 / dt).abs() < 1e-12 && tb > 0.0 && tb <= ck);
        // Reaching zero with τnet beyond holding the other way: passes through zero and slips
        // back, the brake opposing the new motion (no positive work).
        let (_, w, th, tb) = brake_step(dt, 0.0, w0, -20.0, j, cs, ck);
        assert!(w < 0.0 && th < 0.0);
        assert_eq!(tb, -ck);
        assert!(tb * (th - 0.0) >= 0.0);
    }

    #[test]
    fn validation_and_stability_checks() {
        let bad = AxisParams {
            rotor_inertia_kgm2: 0.0,
            rocker_mass_kg: 0.0,
            tray_mass_kg: 0.0,
            ..AxisParams::default()
        };
        assert!(bad.validate().is_err());
        let p = AxisParams::default();
        assert!(matches!(
            p.check_stability(1e-2),
            Err(PhysicsError::Unstable { .. })
        ));
        assert!(p.check_stability(0.0).is_err());
        assert!(Axis::new(
            p,
            AxisState {
                theta: f64::NAN,
                omega: 0.0
            }
        )
        .is_err());
    }
}
