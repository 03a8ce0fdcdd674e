//! target-rt's configuration: [`AppParams`], the one configuration type (its nested groups
//! are what the cycle and the controllers read), its defaults ([`AppParams::default`] and
//! the groups' `Default`, written once), and the schema of its online-editable fields,
//! which drives validation, `GET/PATCH /params`, `/openapi.json` and `--print-params-md`.
//!
//! The cycle reads the plain struct; the HTTP side edits it through [`rig_params::ParamSet`].
//! A validated snapshot is swapped in at a cycle boundary and applied by
//! [`crate::app::RigApp::apply_params`] (RT-safe, [`AppParams::assign`]).

use rig_estimation::{Discretization, DitherParams, FrictionModel, KalmanNoise};
use rig_params::ParamEnum;
use serde::{Deserialize, Serialize};

use crate::control::ControlGains;
use crate::controller::{AdmittanceParams, ControllerChoice, ImpedanceGains};
use crate::master::IntruderAction;
use crate::reference::Reference;

/// Which force estimate the `<axis>.f_est` signal shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EstimatorChoice {
    /// The RTOB with the compensations selected by `compensate_friction`/`compensate_gravity`.
    #[default]
    Rtob,
    /// The bare DOB with gravity compensation.
    Dob,
    /// The generalized-momentum observer.
    Momentum,
    /// The Kalman force observer (friction and gravity models as inputs).
    Kalman,
}

fn default_true() -> bool {
    true
}

fn default_feedback_loss_cycles() -> u32 {
    10
}

fn default_controller_budget_us() -> u32 {
    500
}

fn default_controller_max_overruns() -> u32 {
    5
}

/// Online adaptation of Kt and friction ([`rig_estimation::FrictionAdapter`]): the settings
/// users change.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AdaptSettings {
    /// Adapt (off: the adapted model holds).
    pub enabled: bool,
    /// Forgetting factor λ.
    pub forgetting: f64,
    /// Excitation threshold, joint velocity (rad/s).
    pub excitation_rad_s: f64,
    /// The friction scale from reversal pairs (off by default: docs/estimation.md).
    pub reversal_pairs: bool,
}

impl Default for AdaptSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            forgetting: 0.999,
            excitation_rad_s: 0.02,
            reversal_pairs: false,
        }
    }
}

/// Nominal (datasheet) model of one axis as target-rt believes it; deliberately not the
/// plant's truth: Kt +3 %, inertia -5 %, gravity +2 % (estimator brief, section 5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NominalAxis {
    /// Gear ratio N = belt x reducer.
    pub gear_ratio: f64,
    /// Nominal torque constant Ktn (N·m/A).
    pub ktn: f64,
    /// Nominal motor-side inertia Jn (kg·m²), `J / N²`.
    pub jn: f64,
    /// Lever L = l0 + l1 (m).
    pub lever_m: f64,
    /// Nominal gravity amplitude G (N·m), `tau_g = -G sin(theta)`.
    pub gravity: f64,
}

impl Default for NominalAxis {
    fn default() -> Self {
        let n = 60.0;
        Self {
            gear_ratio: n,
            ktn: 0.32 * 1.03,
            jn: 1.017 / (n * n) * 0.95,
            lever_m: 0.55,
            gravity: 10.59 * 1.02,
        }
    }
}

/// Everything the cycle application is configured with: the one configuration type of
/// target-rt. Its online parameters (name, unit, range, description) are declared on its
/// fields below (`param_set!`); their defaults are [`AppParams::default`]'s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AppParams {
    /// The nominal axis model the observers and the controller use (same for every axis).
    pub nominal: NominalAxis,
    /// Gains and limits of the cascade position loop.
    pub gains: ControlGains,
    /// Observer cut-off g (rad/s), also the momentum observer gain K_O.
    pub observer_g: f64,
    /// How the observers' low-pass Q(s) = g/(s+g) is discretised.
    pub discretization: Discretization,
    /// The friction + gravity model of the RTOB (identified or loaded).
    pub friction: FrictionModel,
    /// Reference of each axis.
    pub references: Vec<Reference>,
    /// Period (s).
    pub period_s: f64,
    /// Which estimate `f_est` shows.
    #[serde(default)]
    pub estimator: EstimatorChoice,
    /// Noise figures the Kalman observer's gain is derived from.
    #[serde(default = "KalmanNoise::rig_default")]
    pub kalman: KalmanNoise,
    /// The RTOB's `f_est` subtracts the friction model.
    #[serde(default = "default_true")]
    pub compensate_friction: bool,
    /// The RTOB's `f_est` subtracts the gravity model.
    #[serde(default = "default_true")]
    pub compensate_gravity: bool,
    /// Consecutive cycles without a drive's TPDO that count as lost feedback (the master's
    /// `feedback_loss_cycles`).
    #[serde(default = "default_feedback_loss_cycles")]
    pub feedback_loss_cycles: u32,
    /// Supervision and limits the master writes to every drive during bring-up.
    #[serde(default)]
    pub safety: SafetyParams,
    /// Which control law runs.
    #[serde(default)]
    pub controller: ControllerChoice,
    /// Gains of the impedance controller.
    #[serde(default)]
    pub impedance: ImpedanceGains,
    /// Virtual dynamics of the admittance controller.
    #[serde(default)]
    pub admittance: AdmittanceParams,
    /// A controller step longer than this (us) counts as an overrun; 0 = not checked.
    #[serde(default = "default_controller_budget_us")]
    pub controller_budget_us: u32,
    /// This many controller overruns in a row end the run with the controlled stop.
    #[serde(default = "default_controller_max_overruns")]
    pub controller_max_overruns: u32,
    /// The bumpless start.
    #[serde(default)]
    pub start: StartParams,
    /// Standstill dither: added to the torque command while an axis's reference holds still
    /// (off at amplitude 0, the default); `f_static` averages `f_kalman` over its period.
    #[serde(default)]
    pub dither: DitherParams,
    /// Online adaptation of Kt and friction (`f_adaptive`).
    #[serde(default)]
    pub adapt: AdaptSettings,
    /// Values of the binary's registered parameters and the controller FMU's `fmu.*`
    /// ([`crate::registry`]).
    #[serde(skip)]
    pub ext: crate::registry::ExtValues,
}

/// Fail-safe settings: what bring-up writes to the drives (and verifies), the cycle-stall
/// policy, the torque rate limit and the report's feedback-loss threshold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SafetyParams {
    /// 0x6072 max torque, per mille of rated torque.
    pub max_torque_permille: u16,
    /// 0x6073 max current, per mille of rated current.
    pub max_current_permille: u16,
    /// 0x6007 abort connection option code (0 none, 1 fault, 2 disable voltage, 3 quick stop).
    pub abort_connection_option: i16,
    /// 0x1016 sub1 consumer time of the master's heartbeat (ms).
    pub consumer_time_ms: u16,
    /// RPDO1 deadline 0x1400 sub5, in periods (rounded up to ms, at least 1 ms).
    pub rpdo_deadline_periods: u32,
    /// Value written to 0x1006 (us); 0 = the cycle period (CiA 301). The drives time out
    /// SYNC after 1.5 x 0x1006: a host whose wake latency exceeds half a period trips them.
    pub comm_cycle_period_us: u32,
    /// SYNC timeout written to 0x2120 (plant-emulator's manufacturer object), in periods;
    /// 0 = not written (the drive's default 1.5 x 0x1006).
    pub sync_timeout_periods: u32,
    /// Realtime: a wake more than this many periods late stops the run; 0 = off.
    pub stall_budget_periods: u32,
    /// Realtime: this many consecutive overruns stop the run; 0 = off.
    pub max_consecutive_overruns: u32,
    /// Motor torque rate limit (N·m per ms at the motor).
    pub torque_rate_limit: f64,
    /// Position commands (CSP): the joint speed the commanded position may move at (rad/s):
    /// its step per cycle is this times the period.
    pub position_rate_limit: f64,
    /// Velocity commands (CSV): the joint acceleration the commanded velocity may change at
    /// (rad/s²).
    pub velocity_rate_limit: f64,
    /// Missed feedback above this fraction of the expected TPDOs fails the run.
    pub max_feedback_loss_rate: f64,
    /// More than this fraction of a drive's feedback missing over the master's loss window
    /// stops the run (`MasterConfig::feedback_loss_window_rate`); 0 or 1 = off.
    pub feedback_loss_window_rate: f64,
    /// Per class of foreign traffic on the bus: stop (default) or warn.
    pub intruder_policy: crate::master::IntruderPolicy,
    /// A drive found in FAULT at bring-up is reset and enabled (reported); off: refused.
    pub reset_faults: bool,
}

impl Default for SafetyParams {
    fn default() -> Self {
        Self {
            max_torque_permille: 19_200,
            max_current_permille: 6_000,
            abort_connection_option: 3,
            consumer_time_ms: rig_profile::MASTER_CONSUMER_TIME_MS,
            rpdo_deadline_periods: 12,
            comm_cycle_period_us: 0,
            sync_timeout_periods: 12,
            stall_budget_periods: 10,
            max_consecutive_overruns: 20,
            torque_rate_limit: 0.5,
            position_rate_limit: 1.0,
            velocity_rate_limit: 20.0,
            max_feedback_loss_rate: 0.01,
            feedback_loss_window_rate: 0.5,
            intruder_policy: crate::master::IntruderPolicy::default(),
            reset_faults: false,
        }
    }
}

/// The bumpless start ([`crate::app`] module docs): how the run phase begins from the
/// measured state. Online parameters `start_*` (docs/parameters.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct StartParams {
    /// Peak reference velocity of the blend from the measured pose (rad/s).
    pub velocity: f64,
    /// Peak reference acceleration of the blend (rad/s²).
    pub acceleration: f64,
    /// Shortest blend (s).
    pub min_s: f64,
    /// The reference stays at the measured pose this long before the blend moves it (s):
    /// the arm is first held where the brakes left it, with the whole controller.
    pub dwell_s: f64,
    /// Half-width of the torque envelope around the holding torque (N·m), for the first
    /// `torque_hold_s` of the run phase.
    pub torque_margin: f64,
    /// How long the envelope keeps `torque_margin` (s).
    pub torque_hold_s: f64,
    /// Then the half-width grows by this (N·m/s); the envelope ends once it reaches
    /// `torque_limit`.
    pub torque_rate: f64,
}

impl Default for StartParams {
    fn default() -> Self {
        // The issue-24 criterion for the 0.5 s after the enable is 1.5 x hold + 2 N·m and
        // 0.2 rad/s. The arm is held where it is for 0.5 s (integrators preset to the holding
        // torque), then moved by the blend at most 0.18 rad/s, 0.6 rad/s²: moving it at all
        // takes the static friction (about 2.5 N·m), so no motion belongs in that window.
        // The envelope is only a net that opens at once (200 N·m/s from hold +- 1.5 N·m,
        // the default 100 N·m in 0.5 s): a load already on the arm at the enable (a push, a
        // weight) must meet the controller, not a clamp that lets it push the arm away.
        Self {
            velocity: 0.18,
            acceleration: 0.6,
            min_s: 0.5,
            dwell_s: 0.5,
            torque_margin: 1.5,
            torque_hold_s: 0.0,
            torque_rate: 200.0,
        }
    }
}

impl Default for AppParams {
    fn default() -> Self {
        let nominal = NominalAxis::default();
        let mut friction = FrictionModel::zero();
        friction.gravity_amplitude = nominal.gravity;
        Self {
            nominal,
            gains: ControlGains {
                gravity_ff: nominal.gravity,
                ..ControlGains::default()
            },
            observer_g: 100.0,
            discretization: Discretization::Tustin,
            friction,
            references: vec![crate::params::ReferenceView::DEFAULT.reference(None); 2],
            period_s: 1e-3,
            estimator: EstimatorChoice::Rtob,
            kalman: KalmanNoise::rig_default(),
            compensate_friction: true,
            compensate_gravity: true,
            feedback_loss_cycles: default_feedback_loss_cycles(),
            safety: SafetyParams::default(),
            controller: ControllerChoice::default(),
            impedance: ImpedanceGains::default(),
            admittance: AdmittanceParams::default(),
            controller_budget_us: default_controller_budget_us(),
            controller_max_overruns: default_controller_max_overruns(),
            start: StartParams::default(),
            dither: DitherParams::default(),
            adapt: AdaptSettings::default(),
            ext: crate::registry::ExtValues::default(),
        }
    }
}

impl AppParams {
    /// Copies the values of `from` (a snapshot of this run's parameters) into `self` in
    /// place: no allocation, each axis's reference is copied into the list, which keeps its
    /// length. The period is not changed (it is fixed for the run). RT-safe.
    pub fn assign(&mut self, from: &AppParams) {
        // Destructured whole: a new field must be given its place here.
        let AppParams {
            nominal,
            gains,
            observer_g,
            discretization,
            friction,
            references,
            period_s: _,
            estimator,
            kalman,
            compensate_friction,
            compensate_gravity,
            feedback_loss_cycles,
            safety,
            controller,
            impedance,
            admittance,
            controller_budget_us,
            controller_max_overruns,
            start,
            dither,
            adapt,
            ext,
        } = from;
        self.nominal = *nominal;
        self.gains = *gains;
        self.observer_g = *observer_g;
        self.discretization = *discretization;
        self.friction = *friction;
        for (r, new) in self.references.iter_mut().zip(references) {
            *r = *new;
        }
        self.estimator = *estimator;
        self.kalman = *kalman;
        self.compensate_friction = *compensate_friction;
        self.compensate_gravity = *compensate_gravity;
        self.feedback_loss_cycles = *feedback_loss_cycles;
        self.safety = *safety;
        self.controller = *controller;
        self.impedance = *impedance;
        self.admittance = *admittance;
        self.controller_budget_us = *controller_budget_us;
        self.controller_max_overruns = *controller_max_overruns;
        self.start = *start;
        self.dither = *dither;
        self.adapt = *adapt;
        self.ext = *ext;
    }
}

/// Kind of the joint reference that the parameters can select.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RefKind {
    /// `ref_amplitude * sin(2 pi t / ref_period_s)`.
    Sine,
    /// A constant angle `ref_amplitude`.
    Hold,
}

rig_params::param_enum! {
    /// The schema names of [`RefKind`].
    pub RefKindNames: RefKind { Sine => "sine", Hold => "hold" }
}

rig_params::param_enum! {
    /// The schema names of [`EstimatorChoice`].
    pub EstimatorNames: EstimatorChoice { Rtob => "rtob", Dob => "dob", Momentum => "momentum", Kalman => "kalman" }
}

rig_params::param_enum! {
    /// The schema names of [`Discretization`].
    pub DiscretizationNames: Discretization {
        Tustin => "tustin",
        Zoh => "zoh",
        BackwardEuler => "backward_euler",
    }
}

/// The schema names of [`ControllerChoice`]: the built-ins, then the controllers of the
/// binary's [`crate::registry::Registry`] (added to the schema's members at run time).
#[derive(Debug, Clone, Copy)]
pub struct ControllerNames;

impl ParamEnum for ControllerNames {
    type Value = ControllerChoice;
    const NAMES: &'static [&'static str] =
        &["cascade", "impedance", "admittance", "fmu", "csp", "csv"];
    fn name(v: ControllerChoice) -> &'static str {
        v.name()
    }
    fn from_name(s: &str) -> Option<ControllerChoice> {
        match s {
            "cascade" => Some(ControllerChoice::Cascade),
            "impedance" => Some(ControllerChoice::Impedance),
            "admittance" => Some(ControllerChoice::Admittance),
            "fmu" => Some(ControllerChoice::Fmu),
            "csp" => Some(ControllerChoice::Csp),
            "csv" => Some(ControllerChoice::Csv),
            other => crate::registry::find_controller(other),
        }
    }
}

/// The schema names of [`IntruderAction`] (its own `name`/`from_name`).
#[derive(Debug, Clone, Copy)]
pub struct IntruderActionNames;

impl ParamEnum for IntruderActionNames {
    type Value = IntruderAction;
    const NAMES: &'static [&'static str] = &["stop", "warn"];
    fn name(v: IntruderAction) -> &'static str {
        v.name()
    }
    fn from_name(s: &str) -> Option<IntruderAction> {
        IntruderAction::from_name(s)
    }
}

/// Names of [`RefKind`] in the schema.
pub const REF_KINDS: &[&str] = RefKindNames::NAMES;
/// Names of [`EstimatorChoice`] in the schema.
pub const ESTIMATORS: &[&str] = EstimatorNames::NAMES;
/// Names of [`Discretization`] in the schema.
pub const DISCRETIZATIONS: &[&str] = DiscretizationNames::NAMES;
/// Names of [`ControllerChoice`] in the schema.
pub const CONTROLLERS: &[&str] = ControllerNames::NAMES;

/// The reference the parameters `ref_kind`, `ref_amplitude` and `ref_period_s` describe:
/// every axis's, read from the first axis's [`Reference`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceView {
    /// Sine or hold.
    pub kind: RefKind,
    /// Amplitude (sine) or angle (hold), rad.
    pub amplitude: f64,
    /// Period of the sine (s).
    pub period_s: f64,
}

impl ReferenceView {
    /// The default reference of every axis: a 0.25 rad sine of 20 s; also what a sweep (not
    /// editable online) shows.
    pub const DEFAULT: Self = Self {
        kind: RefKind::Sine,
        amplitude: 0.25,
        period_s: 20.0,
    };

    /// The view of the axes' references (a hold shows the default period).
    pub fn of(references: &[Reference]) -> Self {
        match references.first() {
            Some(Reference::Hold { theta }) => Self {
                kind: RefKind::Hold,
                amplitude: *theta,
                ..Self::DEFAULT
            },
            Some(Reference::Sine {
                amplitude,
                period_s,
                ..
            }) => Self {
                kind: RefKind::Sine,
                amplitude: *amplitude,
                period_s: *period_s,
            },
            Some(Reference::Sweep(_)) | None => Self::DEFAULT,
        }
    }

    /// The reference of one axis, keeping `hold_after_s` of `previous` for a sine. RT-safe.
    pub fn reference(&self, previous: Option<&Reference>) -> Reference {
        match self.kind {
            RefKind::Hold => Reference::Hold {
                theta: self.amplitude,
            },
            RefKind::Sine => Reference::Sine {
                amplitude: self.amplitude,
                period_s: self.period_s,
                hold_after_s: match previous {
                    Some(Reference::Sine { hold_after_s, .. }) => *hold_after_s,
                    _ => f64::INFINITY,
                },
            },
        }
    }

    /// Every axis's reference becomes this one (in place: no allocation).
    fn write_all(&self, references: &mut [Reference]) {
        for r in references.iter_mut() {
            *r = self.reference(Some(r));
        }
    }
}

/// `ref_kind`: the kind of every axis's reference.
#[derive(Debug)]
pub struct RefKindOf;
/// `ref_amplitude`: the amplitude (sine) or angle (hold) of every axis's reference.
#[derive(Debug)]
pub struct RefAmplitude;
/// `ref_period_s`: the period of every axis's sine.
#[derive(Debug)]
pub struct RefPeriod;

macro_rules! reference_access {
    ($($access:ident: $ty:ty => $field:ident;)*) => {$(
        impl rig_params::ParamAccess for $access {
            type Field = Vec<Reference>;
            type Value = $ty;
            fn read(references: &Vec<Reference>) -> $ty {
                ReferenceView::of(references).$field
            }
            fn write(references: &mut Vec<Reference>, v: $ty) -> Result<(), &'static str> {
                let view = ReferenceView {
                    $field: v,
                    ..ReferenceView::of(references)
                };
                view.write_all(references);
                Ok(())
            }
        }
    )*};
}

reference_access! {
    RefKindOf: RefKind => kind;
    RefAmplitude: f64 => amplitude;
    RefPeriod: f64 => period_s;
}

/// `period_us`: the cycle period, kept in seconds. It is fixed for the run (`--period-us`
/// sets it and the cycle's timing): a write of another value is refused.
#[derive(Debug)]
pub struct PeriodUs;

impl rig_params::ParamAccess for PeriodUs {
    type Field = f64;
    type Value = i64;
    fn read(period_s: &f64) -> i64 {
        (period_s * 1e6).round() as i64
    }
    fn write(period_s: &mut f64, us: i64) -> Result<(), &'static str> {
        if us == Self::read(period_s) {
            Ok(())
        } else {
            Err("the period is set with --period-us")
        }
    }
}

// The schema, `get` and `set`: one entry per parameter, in display order, naming the field
// of `AppParams` it lives in; the defaults are `AppParams::default()`'s (see
// `rig_params::param_set!` and docs/design.md, "Adding a parameter").
rig_params::param_set! {
    impl ParamSet for AppParams {
        period_s as "period_us": i64 via PeriodUs [100.0, 100_000.0] "us", stopped,
            "Cycle period (set with --period-us)";
        feedback_loss_cycles: i64 [1.0, 1000.0] "cycles", stopped,
            "Consecutive cycles without a drive's TPDO after which feedback counts as lost and the drives are disabled";
        gains.kp_pos: f64 [0.0, 200.0] "1/s", always,
            "Position gain: velocity command per rad of position error (cascade, and the csv controller's velocity command)";
        gains.kv: f64 [0.0, 500.0] "N·m·s/rad", always,
            "Velocity loop proportional gain (joint side)";
        gains.ki: f64 [0.0, 5000.0] "N·m/rad", always,
            "Velocity loop integral gain (joint side)";
        gains.torque_limit: f64 [0.0, 200.0] "N·m", always,
            "Joint torque limit (with anti-windup)";
        gains.velocity_filter_hz: f64 [0.0, 500.0] "Hz", always,
            "Cut-off of the velocity estimate's low-pass (0 = unfiltered)";
        gains.gravity_ff: f64 [-100.0, 100.0] "N·m", always,
            "Gravity feedforward amplitude G of cascade, impedance, admittance, csp and csv (their 0x60B2 torque feed-forward): adds the holding torque -G sin(theta), which cancels the load torque tau_g = -G sin(theta) (G > 0: upright rocker, the plant's default; G < 0: hanging rocker). See docs/controllers.md, gravity convention";
        references as "ref_kind": enum(RefKindNames) via RefKindOf, always,
            "Joint reference of every axis: sine (ref_amplitude sin(2 pi t / ref_period_s)) or hold (constant ref_amplitude)";
        references as "ref_amplitude": f64 via RefAmplitude [-1.0, 1.0] "rad", always,
            "Reference amplitude (sine) or angle (hold)";
        references as "ref_period_s": f64 via RefPeriod [0.05, 1000.0] "s", always,
            "Reference period (sine)";
        observer_g: f64 [1.0, 3000.0] "rad/s", always,
            "Observer cut-off g (DOB/RTOB), also the momentum observer gain K_O; a change restarts the observers";
        discretization: enum(DiscretizationNames), always,
            "Discretization of the observers' low-pass Q; a change restarts the observers";
        nominal.ktn: f64 [0.01, 10.0] "N·m/A", always,
            "Nominal torque constant Ktn of the observers; a change restarts the observers";
        nominal.jn: f64 [1e-6, 1.0] "kg·m²", always,
            "Nominal motor-side inertia Jn of the observers; a change restarts the observers";
        friction.fc_pos: f64 [0.0, 100.0] "N·m", always,
            "RTOB friction model: Coulomb level for v > 0 (joint side)";
        friction.b_pos: f64 [-10.0, 100.0] "N·m·s/rad", always,
            "RTOB friction model: viscous coefficient for v > 0";
        friction.fc_neg: f64 [0.0, 100.0] "N·m", always,
            "RTOB friction model: Coulomb magnitude for v < 0";
        friction.b_neg: f64 [-10.0, 100.0] "N·m·s/rad", always,
            "RTOB friction model: viscous coefficient for v < 0";
        friction.k: f64 [0.0, 10_000.0] "s/rad", always,
            "RTOB friction model: sigmoid slope k (capped by the model's k_cap)";
        friction.gravity_amplitude: f64 [-100.0, 100.0] "N·m", always,
            "Gravity model amplitude G of the observers and of the start's holding torque -G sin(theta) (tau_g = -G sin(theta); G < 0: hanging rocker)";
        estimator: enum(EstimatorNames), always,
            "Which estimate the <axis>.f_est signal shows: rtob (with the compensations below), dob, momentum, kalman";
        kalman.force_bandwidth_hz as "kalman_bandwidth_hz": f64 [1.0, 200.0] "Hz", always,
            "Kalman observer: expected bandwidth of the external force; sets the torque random walk so that it crosses the noise floor there (see docs/estimation.md); a change restarts the Kalman observer";
        kalman.current_noise_a as "kalman_current_noise_a": f64 [1e-5, 1.0] "A", always,
            "Kalman observer: rms noise of the measured motor current (incl. the ADC quantum); a change restarts the Kalman observer";
        kalman.encoder_counts_per_rev as "kalman_encoder_counts": i64 [4.0, 16_777_216.0] "counts/rev", always,
            "Kalman observer: encoder increments per motor revolution (the drives' 0x608F:1), for the quantisation noise q^2/12; a change restarts the Kalman observer";
        compensate_friction: bool, always, "f_est (rtob) subtracts the friction model";
        compensate_gravity: bool, always, "f_est (rtob) subtracts the gravity model";
        safety.max_torque_permille: i64 [0.0, 65_535.0] "‰", stopped,
            "0x6072 max torque written to every drive at bring-up (per mille of rated torque), read back, and re-read while running";
        safety.max_current_permille: i64 [0.0, 65_535.0] "‰", stopped,
            "0x6073 max current written to every drive at bring-up (per mille of rated current), read back, and re-read while running";
        safety.abort_connection_option: i64 [0.0, 3.0] "", stopped,
            "0x6007 abort connection option code written to every drive: 0 none, 1 fault, 2 disable voltage, 3 quick stop";
        safety.consumer_time_ms: i64 [1.0, 65_535.0] "ms", stopped,
            "0x1016 sub1 consumer time of the master's heartbeat (node 0x7F, produced every 20 ms) written to every drive";
        safety.rpdo_deadline_periods: i64 [0.0, 1000.0] "periods", stopped,
            "RPDO1 deadline 0x1400 sub5 written to every drive, in periods (rounded up to ms, at least 1 ms); 0 = not written";
        safety.comm_cycle_period_us: i64 [0.0, 4_000_000_000.0] "us", stopped,
            "Value written to every drive's 0x1006 communication cycle period; 0 = the cycle period (keep it: give a jittery host more SYNC tolerance with sync_timeout_periods instead); --comm-cycle-period-us";
        safety.sync_timeout_periods: i64 [0.0, 1000.0] "periods", stopped,
            "SYNC timeout written to every drive's 0x2120 (plant-emulator's manufacturer object; set 0 for drives without it), in periods: longer than stall_budget_periods, so that a stall of this host is stopped by target-rt first and the drives' SYNC supervision is the backup; 0 = not written (the drive's default, 1.5 x 0x1006)";
        safety.stall_budget_periods: i64 [0.0, 1000.0] "periods", stopped,
            "Realtime: a cycle waking more than this many periods late ends the run with a controlled stop; 0 = off";
        safety.max_consecutive_overruns: i64 [0.0, 100_000.0] "cycles", stopped,
            "Realtime: this many consecutive overruns end the run with a controlled stop; 0 = off";
        safety.torque_rate_limit: f64 [0.001, 100.0] "N·m/ms", always,
            "Rate limit of the motor torque command (N·m per ms at the motor)";
        safety.position_rate_limit: f64 [0.001, 100.0] "rad/s", always,
            "Position commands (CSP, --controller csp): the commanded joint position moves at most this fast (its step per cycle is this times the period), and the velocity feed-forward is at most this; the first command of a run is the measured position";
        safety.velocity_rate_limit: f64 [0.001, 10_000.0] "rad/s²", always,
            "Velocity commands (CSV, --controller csv) and the CSP velocity feed-forward: the commanded joint velocity changes at most this fast; the first command of a run starts from rest";
        safety.max_feedback_loss_rate: f64 [0.0, 1.0] "1", always,
            "Missed feedback TPDOs above this fraction of those expected in the run phase fail the run (non-zero exit)";
        safety.feedback_loss_window_rate: f64 [0.0, 1.0] "1", stopped,
            "A drive's feedback missing in more than this fraction of the last 512 run-phase cycles stops the run (feedback that comes now and then, never feedback_loss_cycles in a row missing); 0 or 1 = off";
        safety.reset_faults: bool, stopped,
            "A drive found in FAULT at bring-up (0x6041, before anything is written) is named with its 0x603F code and 0x1003 history and refused (stop reason fault_at_bringup, exit 4); true: it is fault-reset and enabled and the report says what was cleared. A drive found enabled or in QUICK STOP ACTIVE is always refused (drive_not_idle)";
        start.velocity as "start_velocity": f64 [0.001, 5.0] "rad/s", always,
            "Bumpless start: peak velocity of the reference's blend from the measured pose (quintic, at rest at both ends) into the trajectory; the blend lasts at least max(15/8 |offset| / start_velocity, sqrt(5.77 |offset| / start_acceleration), start_min_s), longer while the trajectory's own motion during it would carry the blend past these limits";
        start.acceleration as "start_acceleration": f64 [0.001, 50.0] "rad/s²", always,
            "Bumpless start: peak acceleration of the reference's blend";
        start.min_s as "start_min_s": f64 [0.0, 60.0] "s", always,
            "Bumpless start: shortest blend; the admittance offset ramps in over the dwell and the blend";
        start.dwell_s as "start_dwell_s": f64 [0.0, 60.0] "s", always,
            "Bumpless start: the reference stays at the measured pose (where the brakes left the arm) this long before the blend starts, the whole controller holding it";
        start.torque_margin as "start_torque_margin": f64 [0.0, 200.0] "N·m", always,
            "Bumpless start: from the first run-phase cycle every controller's command (built-in or FMU) is kept within the holding torque (the gravity model's -gravity_amplitude sin(theta) at the measured pose) +- this half-width, for start_torque_hold_s";
        start.torque_hold_s as "start_torque_hold_s": f64 [0.0, 60.0] "s", always,
            "Bumpless start: how long the torque envelope keeps start_torque_margin";
        start.torque_rate as "start_torque_rate": f64 [0.0, 10_000.0] "N·m/s", always,
            "Bumpless start: then the envelope's half-width grows at this rate; it ends when it reaches torque_limit (defaults: 100 N·m free 0.5 s after the start)";
        controller: enum(ControllerNames), stopped,
            "Control law in the cycle: cascade (position P / velocity PI, gravity feedforward), impedance (spring-damper to the reference), admittance (the force estimate f_est drives a virtual mass-damper-spring that offsets the reference, tracked by the cascade), fmu (the --controller-fmu FMU), csp (position commands: the reference passed through to the drives in CSP), csv (velocity commands: a kp_pos position loop, drives in CSV); --controller NAME. See docs/controllers.md";
        impedance.stiffness as "imp_stiffness": f64 [0.0, 5000.0] "N·m/rad", always,
            "Impedance controller: stiffness K of tau = K (theta_ref - theta) + D (omega_ref - omega) - gravity_ff sin(theta), limited to torque_limit";
        impedance.damping as "imp_damping": f64 [0.0, 500.0] "N·m·s/rad", always,
            "Impedance controller: damping D";
        admittance.mass as "adm_mass": f64 [0.01, 100.0] "kg·m²", always,
            "Admittance controller: virtual inertia M of M x'' + D x' + K x = -lever f_est (x offsets the reference)";
        admittance.damping as "adm_damping": f64 [0.0, 5000.0] "N·m·s/rad", always,
            "Admittance controller: virtual damping D";
        admittance.stiffness as "adm_stiffness": f64 [0.0, 10_000.0] "N·m/rad", always,
            "Admittance controller: virtual stiffness K (a steady push f deflects the arm by -lever f / K; 0 = no spring)";
        admittance.max_offset as "adm_max_offset": f64 [0.0, 1.0] "rad", always,
            "Admittance controller: largest offset x from the reference";
        admittance.deadband as "adm_deadband": f64 [0.0, 50.0] "N", always,
            "Admittance controller: force estimates of at most this magnitude count as zero";
        controller_budget_us: i64 [0.0, 100_000.0] "us", always,
            "A controller step longer than this counts as a controller overrun (0 = not checked); the step time is part of the cycle's execution time";
        controller_max_overruns: i64 [1.0, 100_000.0] "cycles", always,
            "This many controller overruns in a row end the run with the controlled stop";
        dither.amplitude_nm as "dither_amplitude_nm": f64 [0.0, 20.0] "N·m", always,
            "Standstill dither: amplitude of the sinusoidal joint torque added to the command while an axis's reference holds still (faded in and out over 0.25 s); 0 = off. f_static averages f_kalman over one dither period (see docs/estimation.md)";
        dither.frequency_hz as "dither_freq_hz": f64 [1.0, 100.0] "Hz", always,
            "Standstill dither: frequency; the period is rounded to whole cycles, and f_static averages over it";
        adapt.enabled as "adapt_enable": bool, always,
            "Online adaptation of Kt and the friction scales (f_adaptive, kt_adaptive, ...; docs/estimation.md); off: they hold, f_adaptive keeps the last adapted model";
        adapt.forgetting as "adapt_forgetting": f64 [0.9, 1.0] "1", always,
            "Adaptation: forgetting factor lambda of the recursive least squares (memory about T / (1 - lambda) of excited samples)";
        adapt.excitation_rad_s as "adapt_excitation_rad_s": f64 [0.0, 1.0] "rad/s", always,
            "Adaptation: excitation threshold; Kt and friction update only while |joint velocity| is at least this at both ends of the 2 s window (frozen at standstill)";
        adapt.reversal_pairs as "adapt_reversal_pairs": bool, always,
            "Adaptation: the friction scale also from reversal pairs (settled sliding rows at matched |v| of opposite signs either side of a stick; docs/estimation.md); off by default";
        safety.intruder_policy.rpdo as "intruder_rpdo": enum(IntruderActionNames), stopped,
            "An RPDO (0x200/0x300/0x400/0x500 + n) to one of target-rt's drives that it did not send (another master): stop (controlled stop naming the COB-ID) or warn (count, report, keep running)";
        safety.intruder_policy.sync as "intruder_sync": enum(IntruderActionNames), stopped,
            "A SYNC (0x080) from someone else (a second SYNC producer): stop or warn";
        safety.intruder_policy.nmt as "intruder_nmt": enum(IntruderActionNames), stopped,
            "An NMT command (0x000) from someone else (another NMT master): stop or warn";
        safety.intruder_policy.sdo as "intruder_sdo": enum(IntruderActionNames), stopped,
            "An SDO request (0x600 + n) to one of target-rt's nodes from another SDO client: stop or warn (its responses are then not counted as duplicates; overlapping target-rt's own SDO it still fails that transfer)";
        safety.intruder_policy.duplicate as "intruder_duplicate": enum(IntruderActionNames), stopped,
            "Two devices answering for one node id (two TPDO1 for one SYNC, an SDO response without a request) or target-rt's own heartbeat id 0x77F from someone else: stop or warn";
    }
    // The parameters of the binary's registry (crate::registry) follow these.
    extend ext with crate::registry::combine_schema;
}

/// Applies `NAME=VALUE` settings (the `--set` syntax; a value that is not JSON is taken as a
/// string) to `app`, validated by the schema as stopped-time edits. Not RT-safe.
pub fn apply_set(app: &mut AppParams, settings: &[String]) -> anyhow::Result<()> {
    if settings.is_empty() {
        return Ok(());
    }
    let mut batch = serde_json::Map::new();
    for kv in settings {
        let Some((name, value)) = kv.split_once('=') else {
            anyhow::bail!("--set {kv}: expected NAME=VALUE");
        };
        let v = serde_json::from_str(value)
            .unwrap_or_else(|_| serde_json::Value::String(value.to_string()));
        batch.insert(name.trim().to_string(), v);
    }
    apply_map(app, &batch).map_err(|e| anyhow::anyhow!("--set: {e}"))
}

/// Applies a batch `{name: value}` to `app`, validated by the schema as stopped-time edits;
/// the error lists every refused parameter. Not RT-safe.
pub fn apply_map(
    app: &mut AppParams,
    batch: &serde_json::Map<String, serde_json::Value>,
) -> anyhow::Result<()> {
    if batch.is_empty() {
        return Ok(());
    }
    let next = rig_params::apply_batch(app, batch, false).map_err(|e| {
        anyhow::anyhow!(
            "{}",
            e.errors
                .iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join("; ")
        )
    })?;
    *app = next;
    Ok(())
}

/// The markdown parameter table (`--print-params-md`).
pub fn markdown() -> String {
    rig_params::markdown_table::<AppParams>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::reference::SweepPlan;
    use rig_params::{ParamSet, ParamValue};
    use serde_json::json;

    #[test]
    fn schema_is_consistent_with_the_app_defaults() {
        rig_params::check_schema_consistency(AppParams::default()).unwrap();
        let d = AppParams::default();
        for s in AppParams::schema() {
            assert_eq!(d.get(s.name).as_ref(), Some(&s.default), "{}", s.name);
        }
    }

    #[test]
    fn wrong_types_are_refused() {
        let mut p = AppParams::default();
        assert_eq!(p.get("nope"), None);
        assert!(p.set("nope", &ParamValue::F64(1.0)).is_err());
        assert!(p.set("kv", &ParamValue::Bool(true)).is_err());
    }

    #[test]
    fn batch_is_validated_and_read_only_entries_refused_while_running() {
        let p = AppParams::default();
        let batch = json!({"kv": 50, "ref_amplitude": 0.1, "estimator": "momentum"});
        let next = rig_params::apply_batch(&p, batch.as_object().unwrap(), true).unwrap();
        assert_eq!(next.gains.kv, 50.0);
        assert_eq!(ReferenceView::of(&next.references).amplitude, 0.1);
        assert_eq!(next.estimator, EstimatorChoice::Momentum);
        let bad = json!({"kv": -1, "period_us": 2000, "ref_kind": "square"});
        let err = rig_params::apply_batch(&p, bad.as_object().unwrap(), true).unwrap_err();
        let mut kinds: Vec<_> = err.errors.iter().map(|e| e.kind()).collect();
        kinds.sort_unstable();
        assert_eq!(
            kinds,
            ["not_in_enum", "out_of_range", "read_only_while_running"]
        );
    }

    #[test]
    fn the_period_is_the_command_lines() {
        let mut p = AppParams::default();
        assert_eq!(p.get("period_us"), Some(ParamValue::I64(1000)));
        p.set("period_us", &ParamValue::I64(1000)).unwrap();
        let e = p.set("period_us", &ParamValue::I64(2000)).unwrap_err();
        assert!(e.to_string().contains("--period-us"), "{e}");
        assert_eq!(p.period_s, 1e-3);
        let e = apply_set(&mut p, &["period_us=500".into()]).unwrap_err();
        assert!(e.to_string().contains("--period-us"), "{e}");
    }

    #[test]
    fn edits_write_the_nested_fields_in_place() {
        let mut app = AppParams::default();
        app.references[1] = Reference::Sine {
            amplitude: 0.25,
            period_s: 20.0,
            hold_after_s: 7.0,
        };
        let cap = app.references.capacity();
        let batch = json!({"ref_amplitude": 0.1, "kv": 33.0, "fc_pos": 2.0,
            "compensate_gravity": false, "max_torque_permille": 1000, "intruder_sdo": "warn",
            "start_dwell_s": 0.25, "adm_mass": 3.0, "imp_damping": 5.0, "adapt_enable": false});
        apply_map(&mut app, batch.as_object().unwrap()).unwrap();
        assert_eq!(app.gains.kv, 33.0);
        assert_eq!(app.friction.fc_pos, 2.0);
        assert!(!app.compensate_gravity);
        assert_eq!(app.safety.max_torque_permille, 1000);
        assert_eq!(app.safety.intruder_policy.sdo, IntruderAction::Warn);
        assert_eq!(app.start.dwell_s, 0.25);
        assert_eq!(app.admittance.mass, 3.0);
        assert_eq!(app.impedance.damping, 5.0);
        assert!(!app.adapt.enabled);
        assert_eq!(app.references.capacity(), cap);
        // Every axis follows; each sine keeps its own end of motion.
        for (r, hold_after) in app.references.iter().zip([f64::INFINITY, 7.0]) {
            assert_eq!(
                *r,
                Reference::Sine {
                    amplitude: 0.1,
                    period_s: 20.0,
                    hold_after_s: hold_after
                }
            );
        }
        apply_set(&mut app, &["ref_kind=hold".into()]).unwrap();
        assert_eq!(app.references, [Reference::Hold { theta: 0.1 }; 2]);
        assert_eq!(app.get("ref_period_s"), Some(ParamValue::F64(20.0)));
        apply_set(&mut app, &["ref_kind=sine".into(), "ref_period_s=5".into()]).unwrap();
        assert_eq!(
            app.references[0],
            Reference::Sine {
                amplitude: 0.1,
                period_s: 5.0,
                hold_after_s: f64::INFINITY
            }
        );
    }

    #[test]
    fn a_sweep_shows_the_default_sine_and_stays_until_the_reference_is_written() {
        let plan = SweepPlan::new(&[0.1, -0.1], 0.5, 1.0, 0.5, 1.0);
        let mut app = AppParams {
            references: vec![Reference::Sweep(plan); 2],
            ..AppParams::default()
        };
        assert_eq!(app.get("ref_kind"), Some(ParamValue::Enum("sine".into())));
        assert_eq!(app.get("ref_amplitude"), Some(ParamValue::F64(0.25)));
        apply_set(&mut app, &["kv=20".into()]).unwrap();
        assert_eq!(app.references[0], Reference::Sweep(plan));
        apply_set(&mut app, &["ref_amplitude=0.2".into()]).unwrap();
        assert_eq!(
            app.references[1],
            Reference::Sine {
                amplitude: 0.2,
                period_s: 20.0,
                hold_after_s: f64::INFINITY
            }
        );
    }

    #[test]
    fn kalman_figures_round_trip_and_are_validated() {
        let mut app = AppParams::default();
        assert_eq!(app.kalman, rig_estimation::KalmanNoise::rig_default());
        let batch = json!({"kalman_bandwidth_hz": 36.8, "kalman_encoder_counts": 131072, "estimator": "kalman"});
        let next = rig_params::apply_batch(&app, batch.as_object().unwrap(), true).unwrap();
        app.assign(&next);
        assert_eq!(app.kalman.force_bandwidth_hz, 36.8);
        assert_eq!(app.kalman.encoder_counts_per_rev, 131_072.0);
        assert_eq!(app.estimator, EstimatorChoice::Kalman);
        assert_eq!(
            app.get("kalman_encoder_counts"),
            Some(ParamValue::I64(131_072))
        );
        let bad = json!({"kalman_bandwidth_hz": 0.5, "kalman_current_noise_a": 0});
        let err = rig_params::apply_batch(&app, bad.as_object().unwrap(), true).unwrap_err();
        assert_eq!(err.errors.len(), 2);
    }

    #[test]
    fn assign_takes_every_parameter_of_a_snapshot() {
        let mut app = AppParams::default();
        // A value other than the default for every built-in parameter but the period (fixed)
        // and the reference kind (a hold has no period; the references are tested above).
        let edited = |s: &&rig_params::ParamSpec| !matches!(s.name, "period_us" | "ref_kind");
        let mut batch = serde_json::Map::new();
        for s in AppParams::schema().iter().filter(edited) {
            let v = match (&s.ty, &s.default) {
                (rig_params::ParamType::Bool, ParamValue::Bool(b)) => json!(!b),
                (rig_params::ParamType::Enum(m), ParamValue::Enum(d)) => {
                    json!(m
                        .iter()
                        .find(|x| **x != d.as_ref() && **x != "fmu")
                        .unwrap())
                }
                (rig_params::ParamType::I64, ParamValue::I64(d)) => {
                    let max = s.max.unwrap_or(1e9) as i64;
                    json!(if *d < max { d + 1 } else { d - 1 })
                }
                (_, d) => {
                    let x = d.as_f64().unwrap();
                    let (lo, hi) = (s.min.unwrap_or(x - 1.0), s.max.unwrap_or(x + 1.0));
                    json!(if x < hi {
                        (x + hi) / 2.0
                    } else {
                        (x + lo) / 2.0
                    })
                }
            };
            batch.insert(s.name.to_owned(), v);
        }
        let snapshot = rig_params::apply_batch(&app, &batch, false).unwrap();
        for s in AppParams::schema().iter().filter(edited) {
            assert_ne!(snapshot.get(s.name), app.get(s.name), "{}", s.name);
        }
        app.assign(&snapshot);
        assert_eq!(app, snapshot);
    }

    #[test]
    fn markdown_lists_every_parameter() {
        let md = markdown();
        for s in AppParams::schema() {
            assert!(md.contains(&format!("`{}`", s.name)), "{}", s.name);
        }
        assert!(md.contains("| `period_us` | i64 | us | [100, 100000] | 1000 | stopped only |"));
    }
}

#[cfg(test)]
mod docs_tests {
    /// docs/parameters.md carries this process's generated table (regenerate with
    /// `--print-params-md` when the schema changes).
    #[test]
    fn docs_parameters_md_has_the_current_table() {
        let doc = include_str!("../../docs/parameters.md");
        let table = super::markdown();
        assert!(
            doc.contains(table.trim()),
            "docs/parameters.md is out of date: paste the output of --print-params-md"
        );
    }
}
