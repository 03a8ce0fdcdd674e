//! The whole rig: a set of axes, each with its current loop, load and instruments, advanced
//! together at a fixed substep.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::axis::{Axis, AxisParams, AxisState};
use crate::current_loop::{CurrentLoop, CurrentLoopParams};
use crate::error::{non_negative, positive, PhysicsError};
use crate::friction::FrictionParams;
use crate::instruments::{
    CurrentSensorParams, Encoder, EncoderParams, ForceSensor, ForceSensorParams,
};
use crate::load::LoadConfig;

/// Longest substep accepted \[s\].
pub const MAX_SUBSTEP_S: f64 = 1e-2;

/// Most substeps one [`Rig::advance`] call may run (bounds the call's duration).
pub const MAX_SUBSTEPS_PER_ADVANCE: u64 = 10_000_000;

/// Configuration of one axis with everything attached to it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AxisConfig {
    /// Name, e.g. "X".
    pub name: String,
    /// Mechanics and friction.
    pub axis: AxisParams,
    /// State at t = 0.
    pub initial: AxisState,
    /// The drive's current loop.
    pub current_loop: CurrentLoopParams,
    /// What acts on the lever end.
    pub load: LoadConfig,
    /// Motor encoder.
    pub encoder: EncoderParams,
    /// Motor current measurement.
    pub current_sensor: CurrentSensorParams,
    /// Force sensor between rocker and tray.
    pub force_sensor: ForceSensorParams,
}

impl Default for AxisConfig {
    fn default() -> Self {
        Self::named("X")
    }
}

impl AxisConfig {
    /// Nominal axis with the given name, at rest at θ = 0, with no load.
    pub fn named(name: &str) -> Self {
        Self {
            name: name.to_owned(),
            axis: AxisParams::default(),
            initial: AxisState::default(),
            current_loop: CurrentLoopParams::default(),
            load: LoadConfig::None,
            encoder: EncoderParams::default(),
            current_sensor: CurrentSensorParams::default(),
            force_sensor: ForceSensorParams::default(),
        }
    }

    /// Validates all parts and checks integrator stability at `substep_s`.
    pub fn validate(&self, substep_s: f64) -> Result<(), PhysicsError> {
        self.axis.validate()?;
        self.axis.check_stability(substep_s)?;
        self.current_loop.validate()?;
        self.load.validate()?;
        Encoder::new(self.encoder)?;
        self.current_sensor.validate()?;
        self.force_sensor.validate()
    }
}

/// Rig configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RigParams {
    /// The axes, in command order.
    pub axes: Vec<AxisConfig>,
    /// Physics substep \[s\]. Default 1e-4 (10 kHz, brief section 6).
    pub substep_s: f64,
    /// Seed of all measurement noise.
    pub seed: u64,
}

impl Default for RigParams {
    /// X and Y nominal axes, 100 µs substep, seed 0.
    fn default() -> Self {
        Self {
            axes: vec![AxisConfig::named("X"), AxisConfig::named("Y")],
            substep_s: 1e-4,
            seed: 0,
        }
    }
}

impl RigParams {
    /// X, Y and a third rocker-type Z axis (the paper's Z is a screw; modelled here like the
    /// others so that a controller can exercise a third drive).
    pub fn with_z() -> Self {
        let mut p = Self::default();
        p.axes.push(AxisConfig::named("Z"));
        p
    }

    /// Validates the substep, that there is at least one axis, and every axis.
    pub fn validate(&self) -> Result<(), PhysicsError> {
        positive("substep_s", self.substep_s)?;
        if self.substep_s > MAX_SUBSTEP_S {
            return Err(PhysicsError::InvalidParameter {
                name: "substep_s",
                reason: "must be <= 10 ms",
            });
        }
        if self.axes.is_empty() {
            return Err(PhysicsError::InvalidParameter {
                name: "axes",
                reason: "need at least one axis",
            });
        }
        for a in &self.axes {
            a.validate(self.substep_s)?;
        }
        Ok(())
    }
}

/// Ground truth of one axis at the end of the last substep.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct AxisTruth {
    /// Time \[s\].
    pub t: f64,
    /// Joint angle θ \[rad\].
    pub theta: f64,
    /// Joint velocity θ̇ \[rad/s\].
    pub omega: f64,
    /// Joint acceleration θ̈ over the last substep \[rad/s²\].
    pub alpha: f64,
    /// Actual motor current \[A\].
    pub current_a: f64,
    /// Joint-side drive torque η·N·Kt·I \[N·m\].
    pub motor_torque_nm: f64,
    /// Friction τf (load convention) \[N·m\].
    pub tau_friction: f64,
    /// Gravity τg (load convention) \[N·m\].
    pub tau_gravity: f64,
    /// Interaction torque τint (load convention) \[N·m\].
    pub tau_int: f64,
    /// True tangential force at the lever end F_t \[N\] (`T cos θ` for a rope).
    pub force_true_n: f64,
    /// What the force sensor sees before its dynamics: `F_t + τg1/L + J1 θ̈/L` \[N\].
    pub force_sensor_true_n: f64,
    /// Signed rope tension T at the tip \[N\] (0 without a rope).
    pub rope_tension_n: f64,
    /// Weight `m_w g` on the rope (signed) \[N\].
    pub weight_n: f64,
    /// Whether the holding brake was engaged over the last substep.
    #[serde(default)]
    pub brake_engaged: bool,
    /// Brake torque reflected to the joint τb (load convention, like τf: positive opposes
    /// positive motion; mean over the last substep) \[N·m\]. 0 while released.
    #[serde(default)]
    pub tau_brake: f64,
}

/// Measured values of one axis, as the drive and the sensor node report them.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Measurements {
    /// Motor encoder count.
    pub encoder_counts: i32,
    /// Measured motor current \[A\].
    pub current_measured_a: f64,
    /// Force-sensor reading \[N\].
    pub force_sensor_n: f64,
}

#[derive(Debug, Clone)]
struct Channel {
    name: String,
    axis: Axis,
    current_loop: CurrentLoop,
    load: LoadConfig,
    encoder: Encoder,
    current_sensor: CurrentSensorParams,
    force_sensor: ForceSensor,
    rng_current: ChaCha8Rng,
    rng_force: ChaCha8Rng,
    truth: AxisTruth,
    // Cached from the axis parameters.
    lever_m: f64,
    gravity_mps2: f64,
    tray_gravity_coeff: f64,
    tray_mass_lever: f64,
}

impl Channel {
    fn new(
        cfg: &AxisConfig,
        substep_s: f64,
        seed: u64,
        index: usize,
    ) -> Result<Self, PhysicsError> {
        cfg.validate(substep_s)?;
        let axis = Axis::new(cfg.axis, cfg.initial)?;
        let mut rng_current = ChaCha8Rng::seed_from_u64(seed);
        rng_current.set_stream(2 * index as u64);
        let mut rng_force = ChaCha8Rng::seed_from_u64(seed);
        rng_force.set_stream(2 * index as u64 + 1);
        let mut ch = Self {
            name: cfg.name.clone(),
            axis,
            current_loop: CurrentLoop::new(cfg.current_loop)?,
            load: cfg.load.clone(),
            encoder: Encoder::new(cfg.encoder)?,
            current_sensor: cfg.current_sensor,
            force_sensor: ForceSensor::new(cfg.force_sensor, substep_s)?,
            rng_current,
            rng_force,
            truth: AxisTruth {
                theta: cfg.initial.theta,
                omega: cfg.initial.omega,
                ..AxisTruth::default()
            },
            lever_m: 0.0,
            gravity_mps2: 0.0,
            tray_gravity_coeff: 0.0,
            tray_mass_lever: 0.0,
        };
        ch.recache();
        Ok(ch)
    }

    fn recache(&mut self) {
        let p = self.axis.params();
        self.lever_m = p.lever_m();
        self.gravity_mps2 = p.gravity_mps2;
        self.tray_gravity_coeff = p.gravity_sign() * p.tray_mass_kg * p.gravity_mps2;
        self.tray_mass_lever = p.tray_mass_kg * self.lever_m;
    }

    /// One substep from time `t` to `t + dt`. RT-safe.
    #[inline]
    fn step(&mut self, t: f64, dt: f64, target_a: f64) {
        let current = self.current_loop.step(dt, target_a);
        let s = self.axis.state();
        let (sin_t, cos_t) = s.theta.sin_cos();
        let c = self
            .load
            .coupling(t, sin_t, cos_t, s.omega, self.lever_m, self.gravity_mps2);
        let tr = *self.axis.step_coupled(dt, current, c.tau0, c.inertia);
        let (tension, force_t, _) = c.resolve(tr.alpha);
        // Sensor between rocker and tray: τs/L = F_t + τg1/L + J1·θ̈/L (brief section 1).
        let f_sensor = force_t - self.tray_gravity_coeff * sin_t + self.tray_mass_lever * tr.alpha;
        self.force_sensor.update(f_sensor);
        self.truth = AxisTruth {
            t: t + dt,
            theta: tr.theta,
            omega: tr.omega,
            alpha: tr.alpha,
            current_a: current,
            motor_torque_nm: tr.motor_torque_nm,
            tau_friction: tr.tau_friction,
            tau_gravity: tr.tau_gravity,
            tau_int: tr.tau_int,
            force_true_n: force_t,
            force_sensor_true_n: f_sensor,
            rope_tension_n: tension,
            weight_n: c.weight_n,
            brake_engaged: tr.brake_engaged,
            tau_brake: tr.tau_brake,
        };
    }
}

/// The rig: axes advanced in lockstep at a fixed substep. `Clone` gives a snapshot (including
/// the noise generators' positions).
#[derive(Debug, Clone)]
pub struct Rig {
    channels: Vec<Channel>,
    substep_s: f64,
    steps: u64,
}

impl Rig {
    /// Builds a rig at t = 0 after validating `params` (ranges and integrator stability).
    /// Allocates everything `advance` and `sample` need.
    pub fn new(params: RigParams) -> Result<Self, PhysicsError> {
        params.validate()?;
        let channels = params
            .axes
            .iter()
            .enumerate()
            .map(|(i, cfg)| Channel::new(cfg, params.substep_s, params.seed, i))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            channels,
            substep_s: params.substep_s,
            steps: 0,
        })
    }

    /// Number of axes.
    pub fn axis_count(&self) -> usize {
        self.channels.len()
    }

    /// Name of axis `axis`.
    pub fn axis_name(&self, axis: usize) -> Result<&str, PhysicsError> {
        Ok(&self.channel(axis)?.name)
    }

    /// Substep \[s\].
    pub fn substep_s(&self) -> f64 {
        self.substep_s
    }

    /// Substeps run so far.
    pub fn substeps(&self) -> u64 {
        self.steps
    }

    /// Simulated time \[s\] = substeps × substep (no accumulated rounding). RT-safe.
    pub fn time(&self) -> f64 {
        self.steps as f64 * self.substep_s
    }

    /// Advances by `dt_total` seconds with `commands\[i\]` the target current \[A\] of axis i,
    /// held over the whole interval. Runs `round(dt_total / substep)` substeps (so 1 ms at
    /// 100 µs is exactly 10; a `dt_total` that is not a multiple of the substep is rounded to
    /// the nearest one, and the rig's clock follows the substeps actually run) and returns how
    /// many ran. Rejects a wrong number of commands, non-finite input, a negative interval or
    /// more than [`MAX_SUBSTEPS_PER_ADVANCE`] substeps. RT-safe: no allocation.
    pub fn advance(&mut self, dt_total: f64, commands: &[f64]) -> Result<u64, PhysicsError> {
        if commands.len() != self.channels.len() {
            return Err(PhysicsError::CommandCount {
                expected: self.channels.len(),
                got: commands.len(),
            });
        }
        if !dt_total.is_finite() {
            return Err(PhysicsError::NonFinite("dt_total"));
        }
        if dt_total < 0.0 {
            return Err(PhysicsError::InvalidParameter {
                name: "dt_total",
                reason: "must be >= 0",
            });
        }
        if commands.iter().any(|c| !c.is_finite()) {
            return Err(PhysicsError::NonFinite("current command"));
        }
        let n_f = (dt_total / self.substep_s).round();
        if n_f > MAX_SUBSTEPS_PER_ADVANCE as f64 {
            return Err(PhysicsError::InvalidParameter {
                name: "dt_total",
                reason: "too many substeps for one advance",
            });
        }
        let n = n_f as u64;
        let dt = self.substep_s;
        for _ in 0..n {
            let t = self.steps as f64 * dt;
            for (ch, &cmd) in self.channels.iter_mut().zip(commands) {
                ch.step(t, dt, cmd);
            }
            self.steps += 1;
        }
        Ok(n)
    }

    fn channel(&self, axis: usize) -> Result<&Channel, PhysicsError> {
        let count = self.channels.len();
        self.channels
            .get(axis)
            .ok_or(PhysicsError::NoSuchAxis { index: axis, count })
    }

    fn channel_mut(&mut self, axis: usize) -> Result<&mut Channel, PhysicsError> {
        let count = self.channels.len();
        self.channels
            .get_mut(axis)
            .ok_or(PhysicsError::NoSuchAxis { index: axis, count })
    }

    /// Engages (`true`) or releases the holding brake of `axis` from the next substep on.
    /// Brakes are released at construction. RT-safe.
    pub fn set_brake(&mut self, axis: usize, engaged: bool) -> Result<(), PhysicsError> {
        self.channel_mut(axis)?.axis.set_brake(engaged);
        Ok(())
    }

    /// Whether the brake of `axis` is commanded engaged. RT-safe.
    pub fn brake_engaged(&self, axis: usize) -> Result<bool, PhysicsError> {
        Ok(self.channel(axis)?.axis.brake_engaged())
    }

    /// Sets the brake holding torque of `axis` (motor side, finite and >= 0) \[N·m\]; the
    /// kinetic torque follows as `brake_kinetic_fraction` of it. RT-safe.
    pub fn set_brake_holding_torque(
        &mut self,
        axis: usize,
        holding_nm: f64,
    ) -> Result<(), PhysicsError> {
        self.channel_mut(axis)?
            .axis
            .set_brake_holding_torque(holding_nm)
    }

    /// Ground truth of `axis` after the last substep. RT-safe.
    pub fn truth(&self, axis: usize) -> Result<AxisTruth, PhysicsError> {
        Ok(self.channel(axis)?.truth)
    }

    /// Samples the instruments of `axis` now: encoder count of the motor angle, measured
    /// current and force reading, with noise drawn from the axis' own streams. RT-safe.
    pub fn sample(&mut self, axis: usize) -> Result<Measurements, PhysicsError> {
        let ch = self.channel_mut(axis)?;
        Ok(Measurements {
            encoder_counts: ch.encoder.counts(ch.axis.motor_angle()),
            current_measured_a: ch
                .current_sensor
                .measure(&mut ch.rng_current, ch.current_loop.actual_a()),
            force_sensor_n: ch.force_sensor.measure(&mut ch.rng_force),
        })
    }

    /// The axis model of `axis` (parameters, state, friction state).
    pub fn axis(&self, axis: usize) -> Result<&Axis, PhysicsError> {
        Ok(&self.channel(axis)?.axis)
    }

    /// The encoder of `axis` (for `counts_to_rad`).
    pub fn encoder(&self, axis: usize) -> Result<&Encoder, PhysicsError> {
        Ok(&self.channel(axis)?.encoder)
    }

    /// The load acting on `axis`.
    pub fn load(&self, axis: usize) -> Result<&LoadConfig, PhysicsError> {
        Ok(&self.channel(axis)?.load)
    }

    /// Replaces the load of `axis` (validated). Not RT-safe: the old load is dropped here.
    pub fn set_load(&mut self, axis: usize, load: LoadConfig) -> Result<(), PhysicsError> {
        load.validate()?;
        self.channel_mut(axis)?.load = load;
        Ok(())
    }

    /// Replaces the friction of `axis` (validated, stability checked). RT-safe.
    pub fn set_friction(
        &mut self,
        axis: usize,
        friction: FrictionParams,
    ) -> Result<(), PhysicsError> {
        let dt = self.substep_s;
        let ch = self.channel_mut(axis)?;
        let p = AxisParams {
            friction,
            ..*ch.axis.params()
        };
        p.check_stability(dt)?;
        ch.axis.set_friction(friction)
    }

    /// Replaces the mechanical parameters of `axis` (validated, stability checked), keeping
    /// its state. RT-safe.
    pub fn set_axis_params(&mut self, axis: usize, params: AxisParams) -> Result<(), PhysicsError> {
        let dt = self.substep_s;
        let ch = self.channel_mut(axis)?;
        params.check_stability(dt)?;
        ch.axis.set_params(params)?;
        ch.recache();
        Ok(())
    }

    /// Moves `axis` to `state` (bristles relaxed); e.g. to restart a run. RT-safe.
    pub fn set_axis_state(&mut self, axis: usize, state: AxisState) -> Result<(), PhysicsError> {
        if !state.theta.is_finite() || !state.omega.is_finite() {
            return Err(PhysicsError::NonFinite("axis state"));
        }
        self.channel_mut(axis)?.axis.set_state(state);
        Ok(())
    }

    /// Sets the current-measurement noise of `axis` \[A rms\]. RT-safe.
    pub fn set_current_noise_std(
        &mut self,
        axis: usize,
        noise_std_a: f64,
    ) -> Result<(), PhysicsError> {
        non_negative("current_sensor.noise_std_a", noise_std_a)?;
        self.channel_mut(axis)?.current_sensor.noise_std_a = noise_std_a;
        Ok(())
    }

    /// Sets the force-sensor noise of `axis` \[N rms\]. RT-safe.
    pub fn set_force_noise_std(
        &mut self,
        axis: usize,
        noise_std_n: f64,
    ) -> Result<(), PhysicsError> {
        self.channel_mut(axis)?
            .force_sensor
            .set_noise_std(noise_std_n)
    }

    /// Sets the force-sensor tare bias of `axis` \[N\]. RT-safe.
    pub fn set_force_bias(&mut self, axis: usize, bias_n: f64) -> Result<(), PhysicsError> {
        self.channel_mut(axis)?.force_sensor.set_bias(bias_n)
    }
}
