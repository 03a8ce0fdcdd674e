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
//! - `csp` ([`CspPassThrough`]): position commands (CSP): the reference itself, with its
//!   velocity and the holding torque `-G sin(theta)` fed forward; the drive's own position
//!   loop tracks it.
//! - `csv` ([`CsvPosition`]): velocity commands (CSV) from a position P loop,
//!   `omega_ref + kp_pos (theta_ref - theta)`, with the holding torque fed forward.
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
//! [`AxisCommand`] is one of three kinds (joint side, SI units):
//!
//! - [`AxisCommand::Torque`] (N·m): cyclic synchronous torque (CST, 0x6060 = 10, 0x6071);
//! - [`AxisCommand::Position`] (rad, with a velocity feed-forward in rad/s and a torque
//!   feed-forward in N·m): cyclic synchronous position (CSP, 8; 0x607A, 0x60B1, 0x60B2);
//! - [`AxisCommand::Velocity`] (rad/s, with a torque feed-forward in N·m): cyclic
//!   synchronous velocity (CSV, 9; 0x60FF, 0x60B2).
//!
//! A controller declares its kind with [`Controller::command_kind`] (asked once `configure`
//! returned): the drives' mode of operation and the RPDO mapping follow it, set at bring-up
//! and never switched during a run. A `step` that returns another kind is a
//! [`ControllerFault::WrongKind`]. The safety envelope applies to every kind (see
//! docs/safety.md): stale feedback holds the last command, position and velocity commands
//! are step / rate limited (`position_rate_limit`, `velocity_rate_limit`), the torque
//! feed-forward goes through the torque envelope and the torque rate limit, and the first
//! position command of a run is the measured position.

pub mod admittance;
pub mod cascade;
#[cfg(feature = "fmu")]
pub mod fmu;
pub mod impedance;
pub mod motion;

pub use admittance::{Admittance, AdmittanceParams, AdmittanceState};
pub use cascade::Cascade;
pub use impedance::{Impedance, ImpedanceGains};
pub use motion::{CspPassThrough, CsvPosition};

use serde::{Deserialize, Serialize};

use crate::params::AppParams;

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
    /// CSP pass-through of the reference (position commands, [`CspPassThrough`]).
    Csp,
    /// Position P loop commanding velocity with gravity torque feed-forward (CSV,
    /// [`CsvPosition`]).
    Csv,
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
            ControllerChoice::Csp => "csp",
            ControllerChoice::Csv => "csv",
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

/// What the controller asks of one axis (joint side; the master converts to the drive's
/// units through the gear ratio and the drive's scaling).
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum AxisCommand {
    /// Joint torque (N·m), cyclic synchronous torque (0x6071).
    Torque(f64),
    /// Cyclic synchronous position: the joint angle to be at (rad, 0x607A), a velocity
    /// feed-forward (rad/s, 0x60B1) and a torque feed-forward (N·m, 0x60B2). A feed-forward
    /// the controller did not declare ([`CommandKind::Position`]) is not sent.
    Position {
        /// Joint angle (rad).
        position: f64,
        /// Joint velocity feed-forward (rad/s).
        velocity_ff: f64,
        /// Joint torque feed-forward (N·m).
        torque_ff: f64,
    },
    /// Cyclic synchronous velocity: the joint velocity (rad/s, 0x60FF) and a torque
    /// feed-forward (N·m, 0x60B2; sent only if declared, [`CommandKind::Velocity`]).
    Velocity {
        /// Joint velocity (rad/s).
        velocity: f64,
        /// Joint torque feed-forward (N·m).
        torque_ff: f64,
    },
}

impl AxisCommand {
    /// The joint torque of a torque command. RT-safe.
    pub fn torque(self) -> Option<f64> {
        match self {
            AxisCommand::Torque(t) => Some(t),
            _ => None,
        }
    }

    /// True when every value is finite. RT-safe.
    pub fn is_finite(self) -> bool {
        match self {
            AxisCommand::Torque(t) => t.is_finite(),
            AxisCommand::Position {
                position,
                velocity_ff,
                torque_ff,
            } => position.is_finite() && velocity_ff.is_finite() && torque_ff.is_finite(),
            AxisCommand::Velocity {
                velocity,
                torque_ff,
            } => velocity.is_finite() && torque_ff.is_finite(),
        }
    }

    /// True when this command is of kind `kind`. RT-safe.
    pub fn is_kind(self, kind: CommandKind) -> bool {
        matches!(
            (self, kind),
            (AxisCommand::Torque(_), CommandKind::Torque)
                | (AxisCommand::Position { .. }, CommandKind::Position { .. })
                | (AxisCommand::Velocity { .. }, CommandKind::Velocity { .. })
        )
    }
}

impl Default for AxisCommand {
    fn default() -> Self {
        AxisCommand::Torque(0.0)
    }
}

/// What a controller commands for the whole run ([`Controller::command_kind`]): it picks
/// the drives' mode of operation (0x6060) and the RPDO mapping at bring-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum CommandKind {
    /// Torque (CST), the default.
    #[default]
    Torque,
    /// Position (CSP); the flags say which feed-forwards the RPDOs carry (0x60B1, 0x60B2).
    Position {
        /// Velocity feed-forward used (0x60B1 mapped).
        velocity_ff: bool,
        /// Torque feed-forward used (0x60B2 mapped).
        torque_ff: bool,
    },
    /// Velocity (CSV); the flag says whether the torque feed-forward is carried (0x60B2).
    Velocity {
        /// Torque feed-forward used (0x60B2 mapped).
        torque_ff: bool,
    },
}

impl CommandKind {
    /// The CiA 402 mode of operation of this kind.
    pub fn mode(self) -> rig_cia402::ModeOfOperation {
        match self {
            CommandKind::Torque => rig_cia402::ModeOfOperation::CyclicSyncTorque,
            CommandKind::Position { .. } => rig_cia402::ModeOfOperation::CyclicSyncPosition,
            CommandKind::Velocity { .. } => rig_cia402::ModeOfOperation::CyclicSyncVelocity,
        }
    }

    /// `torque`, `position`, `velocity`.
    pub fn name(self) -> &'static str {
        match self {
            CommandKind::Torque => "torque",
            CommandKind::Position { .. } => "position",
            CommandKind::Velocity { .. } => "velocity",
        }
    }

    /// The offsets the RPDOs carry: (0x60B1 velocity offset, 0x60B2 torque offset).
    pub fn offsets(self) -> (bool, bool) {
        match self {
            CommandKind::Torque => (false, false),
            CommandKind::Position {
                velocity_ff,
                torque_ff,
            } => (velocity_ff, torque_ff),
            CommandKind::Velocity { torque_ff } => (false, torque_ff),
        }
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
    /// A command of another kind than [`Controller::command_kind`] declared.
    WrongKind {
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
            ControllerFault::WrongKind { axis } => write!(
                f,
                "controller command of axis {axis} is not of the kind the controller declared"
            ),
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

    /// What this controller commands (torque, position or velocity, with which
    /// feed-forwards), fixed once `configure` returned: it sets the drives' mode of
    /// operation and RPDO mapping for the whole run. Default: torque. Not RT-safe.
    fn command_kind(&self) -> CommandKind {
        CommandKind::Torque
    }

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
        ControllerChoice::Csp => Box::new(CspPassThrough::default()),
        ControllerChoice::Csv => Box::new(CsvPosition::default()),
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
