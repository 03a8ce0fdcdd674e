//! Hosts an external FMI 3.0 or 2.0 co-simulation FMU as the rig's mechanics.
//!
//! [`FmuPlant`] implements [`rig_physics::Plant`]: each axis command goes to an FMU input, the
//! FMU supplies the mechanics (θ, and optionally ω, α, current, forces, the brake torque) per
//! axis, an optional Boolean or Real input per axis takes the holding brake
//! ([`Plant::set_brake`]; without it the plant reports `Unsupported("brake")`), and the
//! emulator's own instruments (rig-physics encoder, current sensor and force sensor models,
//! seeded like `Rig`) turn that into [`Measurements`]. Which variables play which part, their
//! unit scales and the parameters to set at start come from an [`FmuMapping`] (JSON).
//!
//! Importing uses the `fmi` crate (0.8). Run the tests that need built FMUs with
//! `scripts/fmu/test.sh` (see `docs/fmu.md`).

//! Without the default `host` feature the crate is only [`params`]' naming and schema rules
//! ([`online_name`], [`param_spec`]): what target-rt and plant-emulator share also when
//! built without FMU hosting.

#[cfg(feature = "host")]
mod backend;
mod error;
#[cfg(feature = "host")]
mod instance;
pub mod mapping;
pub mod params;
#[cfg(feature = "host")]
mod runtime;

#[cfg(feature = "host")]
use rand::SeedableRng;
#[cfg(feature = "host")]
use rand_chacha::ChaCha8Rng;
use rig_physics::PhysicsError;
#[cfg(feature = "host")]
use rig_physics::{AxisTruth, CurrentSensorParams, Encoder, ForceSensor, Measurements, Plant};

#[cfg(feature = "host")]
pub use instance::FmuInstance;
pub use mapping::{AxisMap, FmuMapping, VarMap};
#[cfg(feature = "host")]
pub use params::read_parameters;
pub use params::{
    online_name, online_names, param_spec, FmuParam, FmuParams, FmuRole, FmuVar, ParamKind,
};

#[cfg(feature = "host")]
use backend::{Backend, VarType};

pub use error::FmuHostError;

#[cfg(feature = "host")]
/// A Boolean variable, or a Real / Float64 one standing for it (value = scale when true).
#[derive(Debug, Clone, Copy)]
enum BoolRef {
    Boolean(u32),
    Real(u32, f64),
}

#[cfg(feature = "host")]
/// Resolved value references of one axis.
#[derive(Debug, Clone)]
struct AxisRefs {
    name: String,
    command: (u32, f64),
    theta: (u32, f64),
    omega: Option<(u32, f64)>,
    alpha: Option<(u32, f64)>,
    current: Option<(u32, f64)>,
    force: Option<(u32, f64)>,
    force_sensor: Option<(u32, f64)>,
    tau_brake: Option<(u32, f64)>,
    brake: Option<BoolRef>,
    brake_engaged: Option<BoolRef>,
    motor_ratio: f64,
}

#[cfg(feature = "host")]
#[derive(Debug, Clone)]
struct Instruments {
    encoder: Encoder,
    current_sensor: CurrentSensorParams,
    force_sensor: ForceSensor,
    rng_current: ChaCha8Rng,
    rng_force: ChaCha8Rng,
}

#[cfg(feature = "host")]
/// An FMU as the plant. See the crate docs.
pub struct FmuPlant {
    backend: Backend,
    refs: Vec<AxisRefs>,
    instruments: Vec<Instruments>,
    truth: Vec<AxisTruth>,
    /// Output value references, in the order read each step.
    out_vrs: Vec<u32>,
    out_vals: Vec<f64>,
    /// Real inputs set each step: the commands, then the Real brake inputs.
    in_vrs: Vec<u32>,
    in_vals: Vec<f64>,
    /// Boolean brake inputs (set each step) and Boolean brake outputs.
    bool_in_vrs: Vec<u32>,
    bool_in_vals: Vec<bool>,
    bool_out_vrs: Vec<u32>,
    bool_out_vals: Vec<bool>,
    /// Brake command per axis (`set_brake`), handed to the FMU before the next step.
    brake_cmd: Vec<bool>,
    /// Brake command of the last step (the truth when no brake output is mapped).
    brake_applied: Vec<bool>,
    step_s: f64,
    start_time: f64,
    steps: u64,
    last_error: Option<FmuHostError>,
    /// The FMU's settable parameters (modelDescription.xml order) and the value last set
    /// into each (its start if never set).
    params: Vec<FmuParam>,
    param_values: Vec<f64>,
}

#[cfg(feature = "host")]
// SAFETY: the FMU instance and its loaded library are owned by this value and only touched
// through `&mut self`/`&self` methods, so never from two threads at once; FMI allows an
// instance to be used from another thread as long as calls are not concurrent. The raw
// pointers inside (`fmi3Instance`, library handles) are what makes `fmi`'s types `!Send`.
unsafe impl Send for FmuPlant {}

#[cfg(feature = "host")]
impl std::fmt::Debug for FmuPlant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FmuPlant")
            .field("fmi_version", &self.backend.version())
            .field("axes", &self.refs.len())
            .field("time", &self.time())
            .finish()
    }
}

#[cfg(feature = "host")]
impl FmuPlant {
    /// Imports the FMU at `fmu_path` (FMI 3.0 or 2.0, co-simulation), resolves the mapping's
    /// variables, instantiates it, sets the mapping's parameters and initializes it at
    /// `mapping.start_time`. Not RT-safe.
    pub fn load(
        fmu_path: impl AsRef<std::path::Path>,
        mapping: &FmuMapping,
    ) -> Result<FmuPlant, FmuHostError> {
        Self::load_with(fmu_path, mapping, &[])
    }

    /// As [`FmuPlant::load`], and then sets `values` (one per entry of
    /// [`read_parameters`]`(fmu_path).params`, in that order; a bool as 0 / 1, an integer
    /// rounded) before initialization wherever a value differs from the parameter's start,
    /// after the mapping's `parameters`. Empty `values`: the starts. Not RT-safe.
    pub fn load_with(
        fmu_path: impl AsRef<std::path::Path>,
        mapping: &FmuMapping,
        values: &[f64],
    ) -> Result<FmuPlant, FmuHostError> {
        mapping.validate()?;
        let fmu_params = read_parameters(fmu_path.as_ref())?.params;
        let param_values: Vec<f64> = if values.is_empty() {
            fmu_params.iter().map(|p| p.start.unwrap_or(0.0)).collect()
        } else if values.len() == fmu_params.len() {
            values.to_vec()
        } else {
            return Err(FmuHostError::ParamCount {
                expected: fmu_params.len(),
                got: values.len(),
            });
        };
        let mut backend = Backend::load(fmu_path.as_ref())?;
        let resolve = |backend: &Backend, v: &VarMap| -> Result<(u32, f64), FmuHostError> {
            Ok((backend.float_vr(&v.name)?, v.scale))
        };
        let resolve_bool = |backend: &Backend, v: &Option<VarMap>| match v {
            None => Ok(None),
            Some(v) => Ok::<_, FmuHostError>(Some(match backend.bool_or_float_vr(&v.name)? {
                (vr, VarType::Boolean) => BoolRef::Boolean(vr),
                (vr, VarType::Float) => BoolRef::Real(vr, v.scale),
            })),
        };
        let mut refs = Vec::with_capacity(mapping.axes.len());
        let mut instruments = Vec::with_capacity(mapping.axes.len());
        for (i, a) in mapping.axes.iter().enumerate() {
            let opt = |v: &Option<VarMap>| v.as_ref().map(|v| resolve(&backend, v)).transpose();
            refs.push(AxisRefs {
                name: a.name.clone(),
                command: resolve(&backend, &a.command)?,
                theta: resolve(&backend, &a.theta)?,
                omega: opt(&a.omega)?,
                alpha: opt(&a.alpha)?,
                current: opt(&a.current)?,
                force: opt(&a.force)?,
                force_sensor: opt(&a.force_sensor)?,
                tau_brake: opt(&a.tau_brake)?,
                brake: resolve_bool(&backend, &a.brake)?,
                brake_engaged: resolve_bool(&backend, &a.brake_engaged)?,
                motor_ratio: a.motor_ratio,
            });
            a.current_sensor.validate()?;
            let mut rng_current = ChaCha8Rng::seed_from_u64(mapping.seed);
            rng_current.set_stream(2 * i as u64);
            let mut rng_force = ChaCha8Rng::seed_from_u64(mapping.seed);
            rng_force.set_stream(2 * i as u64 + 1);
            instruments.push(Instruments {
                encoder: Encoder::new(a.encoder)?,
                current_sensor: a.current_sensor,
                force_sensor: ForceSensor::new(a.force_sensor_model, mapping.step_s)?,
                rng_current,
                rng_force,
            });
        }
        let mut params = Vec::with_capacity(mapping.parameters.len());
        for (name, &value) in &mapping.parameters {
            params.push((backend.float_vr(name)?, value));
        }
        let (mut ints, mut bools) = (Vec::new(), Vec::new());
        for (p, &v) in fmu_params.iter().zip(&param_values) {
            // Only what differs from the start (a parameter without one reads as 0).
            if p.start.unwrap_or(0.0) == v {
                continue;
            }
            match p.kind {
                ParamKind::Float => params.push((p.vr, v)),
                ParamKind::Int => ints.push((p.vr, v.round() as i32)),
                ParamKind::Bool => bools.push((p.vr, v != 0.0)),
            }
        }
        backend.initialize(&params, &ints, &bools, mapping.start_time)?;

        // Read order per axis (see `read_outputs`): θ, ω, α, current, force, force_sensor,
        // tau_brake, a Real brake_engaged; Boolean brake_engaged separately.
        let mut out_vrs = Vec::new();
        let mut bool_out_vrs = Vec::new();
        for r in &refs {
            out_vrs.push(r.theta.0);
            for o in [
                r.omega,
                r.alpha,
                r.current,
                r.force,
                r.force_sensor,
                r.tau_brake,
            ]
            .into_iter()
            .flatten()
            {
                out_vrs.push(o.0);
            }
            match r.brake_engaged {
                Some(BoolRef::Real(vr, _)) => out_vrs.push(vr),
                Some(BoolRef::Boolean(vr)) => bool_out_vrs.push(vr),
                None => {}
            }
        }
        let mut in_vrs: Vec<u32> = refs.iter().map(|r| r.command.0).collect();
        let mut bool_in_vrs = Vec::new();
        for r in &refs {
            match r.brake {
                Some(BoolRef::Real(vr, _)) => in_vrs.push(vr),
                Some(BoolRef::Boolean(vr)) => bool_in_vrs.push(vr),
                None => {}
            }
        }
        let n_axes = refs.len();
        let mut plant = FmuPlant {
            backend,
            in_vals: vec![0.0; in_vrs.len()],
            in_vrs,
            bool_in_vals: vec![false; bool_in_vrs.len()],
            bool_in_vrs,
            bool_out_vals: vec![false; bool_out_vrs.len()],
            bool_out_vrs,
            brake_cmd: vec![false; n_axes],
            brake_applied: vec![false; n_axes],
            out_vals: vec![0.0; out_vrs.len()],
            out_vrs,
            refs,
            instruments,
            truth: vec![AxisTruth::default(); n_axes],
            step_s: mapping.step_s,
            start_time: mapping.start_time,
            steps: 0,
            last_error: None,
            params: fmu_params,
            param_values,
        };
        // Initial outputs; no history yet for finite differences.
        plant.read_outputs(0.0, &[])?;
        Ok(plant)
    }

    /// FMI version of the hosted FMU ("2.0" or "3.0").
    pub fn fmi_version(&self) -> &'static str {
        self.backend.version()
    }

    /// The FMU's settable parameters, in modelDescription.xml order (the order of
    /// [`FmuPlant::set_param_values`] and [`Plant::set_model_params`]).
    pub fn parameters(&self) -> &[FmuParam] {
        &self.params
    }

    /// The value last set into each parameter (its start if never set).
    pub fn param_values(&self) -> &[f64] {
        &self.param_values
    }

    /// Sets every tunable parameter whose value in `values` differs from the one last set
    /// (one FMI set call each, one-element slices), to be in force from the next FMU step.
    /// A changed fixed parameter is [`FmuHostError::FixedParameter`] (the others of the
    /// call are still set). Integers are rounded, bools are `!= 0`. RT-safe: no allocation
    /// on the success path (FMU permitting).
    pub fn set_param_values(&mut self, values: &[f64]) -> Result<(), FmuHostError> {
        if values.len() != self.params.len() {
            return Err(FmuHostError::ParamCount {
                expected: self.params.len(),
                got: values.len(),
            });
        }
        let mut fixed = None;
        for (i, (p, &v)) in self.params.iter().zip(values).enumerate() {
            let last = &mut self.param_values[i];
            // Bitwise: a NaN never equals itself and would be set every step.
            if v.to_bits() == last.to_bits() {
                continue;
            }
            if !p.tunable {
                fixed.get_or_insert(i);
                continue;
            }
            match p.kind {
                ParamKind::Float => self.backend.set(&[p.vr], &[v])?,
                ParamKind::Int => self.backend.set_int(&[p.vr], &[v.round() as i32])?,
                ParamKind::Bool => self.backend.set_bool(&[p.vr], &[v != 0.0])?,
            }
            *last = v;
        }
        match fixed {
            Some(i) => Err(FmuHostError::FixedParameter(i)),
            None => Ok(()),
        }
    }

    /// The communication step \[s\].
    pub fn step_s(&self) -> f64 {
        self.step_s
    }

    /// Whether `axis` has a brake input in the mapping (else [`Plant::set_brake`] returns
    /// `PhysicsError::Unsupported("brake")` for it). RT-safe.
    pub fn has_brake(&self, axis: usize) -> bool {
        self.refs.get(axis).is_some_and(|r| r.brake.is_some())
    }

    /// Names of the axes without a brake input in the mapping (for a message at start: with
    /// such a plant a disabled axis is not held). Not RT-safe.
    pub fn axes_without_brake(&self) -> Vec<&str> {
        self.refs
            .iter()
            .filter(|r| r.brake.is_none())
            .map(|r| r.name.as_str())
            .collect()
    }

    /// Details of the last failed `advance` (the [`Plant`] interface can only return a
    /// [`PhysicsError`]).
    pub fn last_error(&self) -> Option<&FmuHostError> {
        self.last_error.as_ref()
    }

    /// Reads all mapped outputs into `truth`. `dt` > 0 enables the finite differences for
    /// unmapped ω / α. RT-safe (the buffers are preallocated).
    fn read_outputs(&mut self, dt: f64, commands: &[f64]) -> Result<(), FmuHostError> {
        self.backend.get(&self.out_vrs, &mut self.out_vals)?;
        if !self.bool_out_vrs.is_empty() {
            self.backend
                .get_bool(&self.bool_out_vrs, &mut self.bool_out_vals)?;
        }
        let t = self.time();
        let mut kb = 0;
        let mut k = 0;
        let mut next = |scale: f64| {
            let v = self.out_vals.get(k).copied().unwrap_or(f64::NAN) * scale;
            k += 1;
            v
        };
        for (i, r) in self.refs.iter().enumerate() {
            let prev = self.truth[i];
            let theta = next(r.theta.1);
            let omega = match r.omega {
                Some((_, s)) => next(s),
                None if dt > 0.0 => (theta - prev.theta) / dt,
                None => 0.0,
            };
            let alpha = match r.alpha {
                Some((_, s)) => next(s),
                None if dt > 0.0 => (omega - prev.omega) / dt,
                None => 0.0,
            };
            let current = match r.current {
                Some((_, s)) => next(s),
                None => commands.get(i).copied().unwrap_or(0.0),
            };
            let force = r.force.map_or(0.0, |(_, s)| next(s));
            let force_sensor = r.force_sensor.map_or(force, |(_, s)| next(s));
            let tau_brake = r.tau_brake.map_or(0.0, |(_, s)| next(s));
            let brake_engaged = match r.brake_engaged {
                Some(BoolRef::Real(_, s)) => next(s) > 0.5,
                Some(BoolRef::Boolean(_)) => {
                    let b = self.bool_out_vals.get(kb).copied().unwrap_or(false);
                    kb += 1;
                    b
                }
                None => self.brake_applied[i],
            };
            for v in [theta, omega, alpha, current, force, force_sensor, tau_brake] {
                if !v.is_finite() {
                    return Err(FmuHostError::NonFinite(format!("axis {i}")));
                }
            }
            self.truth[i] = AxisTruth {
                t,
                theta,
                omega,
                alpha,
                current_a: current,
                force_true_n: force,
                force_sensor_true_n: force_sensor,
                brake_engaged,
                tau_brake,
                ..AxisTruth::default()
            };
        }
        Ok(())
    }

    /// One communication step with `commands` held. RT-safe (no allocation on the success
    /// path here; what the FMU does inside is the FMU's business).
    fn step_once(&mut self, commands: &[f64]) -> Result<(), FmuHostError> {
        for ((v, c), r) in self.in_vals.iter_mut().zip(commands).zip(&self.refs) {
            *v = c * r.command.1;
        }
        // The brake inputs, in the order of `load`: Real ones after the commands.
        let (mut kr, mut kb) = (self.refs.len(), 0);
        for (r, &engaged) in self.refs.iter().zip(&self.brake_cmd) {
            match r.brake {
                Some(BoolRef::Real(_, s)) => {
                    self.in_vals[kr] = if engaged { s } else { 0.0 };
                    kr += 1;
                }
                Some(BoolRef::Boolean(_)) => {
                    self.bool_in_vals[kb] = engaged;
                    kb += 1;
                }
                None => {}
            }
        }
        self.backend.set(&self.in_vrs, &self.in_vals)?;
        if !self.bool_in_vrs.is_empty() {
            self.backend
                .set_bool(&self.bool_in_vrs, &self.bool_in_vals)?;
        }
        self.brake_applied.copy_from_slice(&self.brake_cmd);
        let t = self.time();
        self.backend.do_step(t, self.step_s)?;
        self.steps += 1;
        self.read_outputs(self.step_s, commands)?;
        for (ins, tr) in self.instruments.iter_mut().zip(&self.truth) {
            ins.force_sensor.update(tr.force_sensor_true_n);
        }
        Ok(())
    }
}

#[cfg(feature = "host")]
impl Plant for FmuPlant {
    /// RT-safe.
    fn axis_count(&self) -> usize {
        self.refs.len()
    }

    /// Start time + steps × step (no accumulated rounding). RT-safe.
    fn time(&self) -> f64 {
        self.start_time + self.steps as f64 * self.step_s
    }

    /// Runs `round(dt_total / step_s)` FMU steps with the commands held and returns how many
    /// ran. An FMU failure is reported as `PhysicsError::InvalidParameter { name: "fmu", .. }`
    /// with the details in [`FmuPlant::last_error`]. RT-safe on the success path (FMU
    /// permitting); the error path allocates.
    fn advance(&mut self, dt_total: f64, commands: &[f64]) -> Result<u64, PhysicsError> {
        if commands.len() != self.refs.len() {
            return Err(PhysicsError::CommandCount {
                expected: self.refs.len(),
                got: commands.len(),
            });
        }
        if !dt_total.is_finite() || commands.iter().any(|c| !c.is_finite()) {
            return Err(PhysicsError::NonFinite("advance input"));
        }
        if dt_total < 0.0 {
            return Err(PhysicsError::InvalidParameter {
                name: "dt_total",
                reason: "must be >= 0",
            });
        }
        let n_f = (dt_total / self.step_s).round();
        if n_f > rig_physics::rig::MAX_SUBSTEPS_PER_ADVANCE as f64 {
            return Err(PhysicsError::InvalidParameter {
                name: "dt_total",
                reason: "too many steps for one advance",
            });
        }
        let n = n_f as u64;
        for _ in 0..n {
            if let Err(e) = self.step_once(commands) {
                self.last_error = Some(e);
                return Err(PhysicsError::InvalidParameter {
                    name: "fmu",
                    reason: "FMU step failed (see FmuPlant::last_error)",
                });
            }
        }
        Ok(n)
    }

    /// RT-safe.
    fn truth(&self, axis: usize) -> Result<AxisTruth, PhysicsError> {
        self.truth
            .get(axis)
            .copied()
            .ok_or(PhysicsError::NoSuchAxis {
                index: axis,
                count: self.truth.len(),
            })
    }

    /// Engages or releases the brake of `axis` through its mapped brake input, set before the
    /// next FMU step. `PhysicsError::Unsupported("brake")` when the mapping has no brake input
    /// for the axis (a user's FMU without a brake). RT-safe.
    fn set_brake(&mut self, axis: usize, engaged: bool) -> Result<(), PhysicsError> {
        let count = self.refs.len();
        let r = self
            .refs
            .get(axis)
            .ok_or(PhysicsError::NoSuchAxis { index: axis, count })?;
        if r.brake.is_none() {
            return Err(PhysicsError::Unsupported("brake"));
        }
        self.brake_cmd[axis] = engaged;
        Ok(())
    }

    /// [`FmuPlant::set_param_values`]; a failure is reported as
    /// `PhysicsError::InvalidParameter { name: "fmu", .. }` with the details in
    /// [`FmuPlant::last_error`]. RT-safe on the success path.
    fn set_model_params(&mut self, values: &[f64]) -> Result<(), PhysicsError> {
        self.set_param_values(values).map_err(|e| {
            self.last_error = Some(e);
            PhysicsError::InvalidParameter {
                name: "fmu",
                reason: "setting an FMU parameter failed (see FmuPlant::last_error)",
            }
        })
    }

    /// Encoder counts of `motor_ratio × θ`, measured current, force-sensor reading. RT-safe.
    fn sample(&mut self, axis: usize) -> Result<Measurements, PhysicsError> {
        let count = self.truth.len();
        let (Some(tr), Some(ins), Some(r)) = (
            self.truth.get(axis),
            self.instruments.get_mut(axis),
            self.refs.get(axis),
        ) else {
            return Err(PhysicsError::NoSuchAxis { index: axis, count });
        };
        Ok(Measurements {
            encoder_counts: ins.encoder.counts(r.motor_ratio * tr.theta),
            current_measured_a: ins
                .current_sensor
                .measure(&mut ins.rng_current, tr.current_a),
            force_sensor_n: ins.force_sensor.measure(&mut ins.rng_force),
        })
    }
}
