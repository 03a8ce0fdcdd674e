//! The control law as a plug-in: the [`Controller`] trait, its typed per-cycle input
//! ([`CycleInput`], [`AxisInput`]) and output ([`AxisCommand`]), and the built-in
//! implementations, selected by name (`controller` parameter, `--controller NAME`):
//!
//! - `cascade` ([`Cascade`], the default): position P cascaded with velocity PI, gravity
//!   feedforward, torque limit with anti-windup ([`crate::control`]).
//! - `impedance` ([`Impedance`]): a virtual spring-damper to the reference,
//!   `tau = K (theta_ref - theta) + D (omega_ref - omega) - G sin(theta)` (the holding torque,
//!   [`crate::control::holding_torque`]).
//! - `admittance` ([`Admittance`]): the force estimate drives a virtual mass-damper-spring
//!   whose position offsets the reference; the cascade tracks the result (the patient pushes,
//!   the robot follows).
//! - `fmu` (feature `fmu`, `--controller-fmu FILE.fmu`): an FMI 2.0 / 3.0 co-simulation FMU
//!   stepped once per cycle (`fmu::FmuController`).
//!
//! # Lifecycle and contract
//!
//! [`Controller::configure`] runs once before the cycle starts (may allocate, open files,
//! instantiate an FMU). [`Controller::start`] runs at the first cycle of the run phase,
//! [`Controller::step`] once per run-phase cycle, [`Controller::stop`] when the run phase
//! ends; [`Controller::apply_params`] when an online parameter snapshot comes into force (at a
//! cycle boundary, before that cycle's step). `start`, `step`, `stop` and `apply_params` are
//! called on the cycle thread and must be RT-safe: no allocation, no lock, no blocking, no
//! logging, bounded time. The application around the controller keeps the safety behaviour
//! whatever the controller does: an axis without this cycle's feedback holds its last
//! (rate-limited) command and its command from `step` is ignored, the torque is rate limited
//! and limited by the drives, and a [`ControllerFault`] from `step` ends the run with the
//! controlled stop (no torque command from that cycle).
//!
//! # Commands
//!
//! [`AxisCommand`] has one variant today, [`AxisCommand::Torque`] (joint side N·m, what the
//! CiA 402 drives run in cyclic synchronous torque mode). Position and velocity variants (CSP
//! / CSV) come with the master's CSP / CSV support; the enum is `#[non_exhaustive]` so that
//! adding them does not break controllers written against it.

pub mod admittance;
pub mod cascade;
#[cfg(feature = "fmu")]
pub mod fmu;
pub mod impedance;

pub use admittance::{Admittance, AdmittanceParams, AdmittanceState};
pub use cascade::Cascade;
pub use impedance::{Impedance, ImpedanceGains};

use serde::{Deserialize, Serialize};

use crate::app::AppParams;

/// At most this many axes (X, Y, Z).
pub const MAX_AXES: usize = 3;

/// Which control law runs in the cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControllerChoice {
    /// Position P / velocity PI cascade with gravity feedforward.
    #[default]
    Cascade,
    /// Joint impedance (spring-damper to the reference).
    Impedance,
    /// Admittance driven by the force estimate, tracked by the cascade.
    Admittance,
    /// A co-simulation FMU (`--controller-fmu`, feature `fmu`).
    Fmu,
    /// Registered controller number N of the binary's [`crate::registry::Registry`].
    Custom(u8),
}

impl ControllerChoice {
    /// The schema / command-line name.
    pub fn name(self) -> &'static str {
        match self {
            ControllerChoice::Cascade => "cascade",
            ControllerChoice::Impedance => "impedance",
            ControllerChoice::Admittance => "admittance",
            ControllerChoice::Fmu => "fmu",
            ControllerChoice::Custom(i) => crate::registry::controller_name(i).unwrap_or("custom"),
        }
    }
}

/// What one axis offers the controller in one cycle (joint side, SI units).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AxisInput {
    /// This cycle's feedback arrived. A stale axis holds its last command whatever `step`
    /// returns for it; controllers should not advance its state.
    pub fresh: bool,
    /// The observers and the velocity estimate restarted this cycle (after a gap).
    pub restarted: bool,
    /// Joint angle from the encoder (rad).
    pub theta: f64,
    /// Filtered joint velocity (rad/s; backward difference, low-pass `velocity_filter_hz`).
    pub omega: f64,
    /// Motor current reported by the drive (A).
    pub current_a: f64,
    /// The force estimate selected by the `estimator` parameter (N, lever end; positive
    /// opposes positive theta, as the plant's `force_true_n`).
    pub f_est: f64,
    /// DOB with gravity compensation (N).
    pub f_dob: f64,
    /// RTOB: DOB with friction and gravity compensation (N).
    pub f_rtob: f64,
    /// Generalized-momentum observer (N).
    pub f_momentum: f64,
    /// Kalman force observer (N).
    pub f_kalman: f64,
    /// Emulated force sensor (N).
    pub f_sensor: f64,
    /// Reference angle (rad).
    pub theta_ref: f64,
    /// Reference velocity (rad/s), the derivative of `theta_ref`.
    pub omega_ref: f64,
    /// Holding torque at the measured pose: target-rt's gravity model (N·m). Integrators
    /// start from it ([`Controller::start`]).
    pub hold_torque: f64,
    /// Share of the start still to blend in: 1 at the first run-phase cycle, falling to 0 at
    /// the end of the start window (0 afterwards). The references already carry the blend;
    /// a controller that adds its own offset scales it by `1 - start_blend`.
    pub start_blend: f64,
}

/// The typed view of one cycle.
#[derive(Debug, Clone, Copy)]
pub struct CycleInput<'a> {
    /// Cycle index.
    pub cycle: u64,
    /// Time since the run phase began (s).
    pub t_run: f64,
    /// Cycle period (s).
    pub dt: f64,
    /// Nominal lever length (m): joint torque = force × lever.
    pub lever_m: f64,
    /// One entry per axis.
    pub axes: &'a [AxisInput],
}

/// What the controller asks of one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum AxisCommand {
    /// Joint torque (N·m), cyclic synchronous torque. Position / velocity (CSP / CSV)
    /// variants come with the master's CSP / CSV support.
    Torque(f64),
}

impl AxisCommand {
    /// The joint torque of a torque command. RT-safe.
    pub fn torque(self) -> Option<f64> {
        match self {
            AxisCommand::Torque(t) => Some(t),
        }
    }
}

impl Default for AxisCommand {
    fn default() -> Self {
        AxisCommand::Torque(0.0)
    }
}

/// What `configure` needs.
#[derive(Debug, Clone, Copy)]
pub struct ControllerConfig<'a> {
    /// Number of axes (at most [`MAX_AXES`]).
    pub axes: usize,
    /// Cycle period (s).
    pub period_s: f64,
    /// The parameters in force at the start.
    pub params: &'a AppParams,
}

/// A controller could not be set up (before the run).
#[derive(Debug, thiserror::Error)]
pub enum ControllerError {
    /// A configuration problem, in words.
    #[error("controller: {0}")]
    Config(String),
    /// The FMU could not be loaded, mapped or initialized.
    #[error("controller FMU: {0}")]
    Fmu(String),
}

/// Why a controller's step failed: the run ends with the controlled stop. `Copy` and
/// allocation-free, so that the cycle can carry it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ControllerFault {
    /// An FMI call (`doStep`, get or set) returned an error status.
    FmiError {
        /// Which call (`"doStep"`, `"get"`, `"set"`).
        call: &'static str,
    },
    /// A command came out NaN or infinite.
    NonFinite {
        /// The axis.
        axis: usize,
    },
    /// The step took longer than `controller_budget_us` for `count` cycles in a row.
    Overrun {
        /// Duration of the last step (us).
        step_us: u64,
        /// The budget (us).
        budget_us: u64,
        /// Consecutive overruns.
        count: u32,
    },
}

impl std::fmt::Display for ControllerFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ControllerFault::FmiError { call } => write!(f, "controller FMU call {call} failed"),
            ControllerFault::NonFinite { axis } => {
                write!(f, "controller command of axis {axis} is not finite")
            }
            ControllerFault::Overrun {
                step_us,
                budget_us,
                count,
            } => write!(
                f,
                "controller step took {step_us} us, over the budget of {budget_us} us, {count} cycles in a row"
            ),
        }
    }
}

/// A control law in target-rt's cycle. See the module docs for the lifecycle and the
/// RT-safety contract.
pub trait Controller: Send {
    /// Name for reports and `/status` (`cascade`, `impedance`, ...).
    fn name(&self) -> &'static str;

    /// Once before the cycle starts. Not RT-safe (may allocate, load files).
    fn configure(&mut self, cfg: &ControllerConfig<'_>) -> Result<(), ControllerError>;

    /// At the first cycle of the run phase: clear internal state; integrators start at the
    /// axes' `hold_torque` (the arm at rest, as the brakes left it). RT-safe.
    fn start(&mut self, input: &CycleInput<'_>);

    /// Once per run-phase cycle: writes one command per axis into `out` (`out.len()` equals
    /// `input.axes.len()`). RT-safe.
    fn step(
        &mut self,
        input: &CycleInput<'_>,
        out: &mut [AxisCommand],
    ) -> Result<(), ControllerFault>;

    /// When the run phase ends (stop of any kind). RT-safe.
    fn stop(&mut self);

    /// A new parameter snapshot is in force from this cycle on. RT-safe.
    fn apply_params(&mut self, params: &AppParams) -> Result<(), ControllerFault>;

    /// A copy of this controller with its whole state, for snapshots of a run (the fuzz
    /// bench's); `None` (the default) if it cannot be copied (an FMU instance). Not RT-safe.
    fn try_clone(&self) -> Option<Box<dyn Controller>> {
        None
    }

    /// The internal signals this controller publishes, fixed once `configure` returned
    /// (capture columns and HTTP signals `ctrl.<name>`; at most
    /// [`crate::registry::MAX_CONTROLLER_SIGNALS`]). Default: none. Not RT-safe.
    fn signals(&self) -> &[crate::registry::ControllerSignal] {
        &[]
    }

    /// Writes the current values of [`Controller::signals`] into `out` (as many as it
    /// names), after each `step`. RT-safe: must not allocate.
    fn read_signals(&self, _out: &mut [f64]) {}
}

/// Builds one of the built-in controllers (`choice` other than `Fmu`). Not RT-safe.
pub fn builtin(
    choice: ControllerChoice,
    cfg: &ControllerConfig<'_>,
) -> Result<Box<dyn Controller>, ControllerError> {
    let mut c: Box<dyn Controller> = match choice {
        ControllerChoice::Cascade => Box::new(Cascade::default()),
        ControllerChoice::Impedance => Box::new(Impedance::default()),
        ControllerChoice::Admittance => Box::new(Admittance::default()),
        ControllerChoice::Custom(i) => crate::registry::make_controller(i).ok_or_else(|| {
            ControllerError::Config(format!("no registered controller number {i}"))
        })?,
        ControllerChoice::Fmu => {
            return Err(ControllerError::Config(
                "controller = fmu needs --controller-fmu FILE.fmu (and target-rt built with feature fmu)"
                    .into(),
            ))
        }
    };
    c.configure(cfg)?;
    Ok(c)
}

/// Checks the axis count of a configuration.
fn check_axes(cfg: &ControllerConfig<'_>) -> Result<(), ControllerError> {
    if cfg.axes == 0 || cfg.axes > MAX_AXES {
        return Err(ControllerError::Config(format!(
            "{} axes (1 to {MAX_AXES} supported)",
            cfg.axes
        )));
    }
    Ok(())
}
