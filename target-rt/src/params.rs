//! The online-editable parameters of target-rt: one typed schema ([`TargetParams`]) that
//! drives validation, `GET/PATCH /params`, `/openapi.json` and `--print-params-md`.
//!
//! The cycle reads the plain struct; the HTTP side edits it through [`rig_params::ParamSet`].
//! A validated snapshot is swapped in at a cycle boundary and applied by
//! [`crate::app::RigApp::apply_params`] (RT-safe).

use rig_estimation::Discretization;
use rig_params::ParamEnum;

use crate::app::{AppParams, EstimatorChoice, NominalAxis};
use crate::control::ControlGains;
use crate::controller::{AdmittanceParams, ControllerChoice, ImpedanceGains};
use crate::master::{IntruderAction, IntruderPolicy};
use crate::reference::Reference;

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

/// Every parameter target-rt exposes, flat, in schema order. Read by the cycle thread; edited
/// (as a whole new snapshot) by the HTTP side.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetParams {
    /// Cycle period (us). Read-only while running (set with `--period-us`).
    pub period_us: i64,
    /// Consecutive cycles without a drive's TPDO that count as lost feedback. Read-only while
    /// running: the master takes it at start.
    pub feedback_loss_cycles: i64,
    /// Position gain (1/s).
    pub kp_pos: f64,
    /// Velocity proportional gain (N·m·s/rad).
    pub kv: f64,
    /// Velocity integral gain (N·m/rad).
    pub ki: f64,
    /// Joint torque limit (N·m).
    pub torque_limit: f64,
    /// Velocity low-pass cut-off (Hz).
    pub velocity_filter_hz: f64,
    /// Gravity feedforward amplitude (N·m).
    pub gravity_ff: f64,
    /// Reference kind.
    pub ref_kind: RefKind,
    /// Reference amplitude (sine) or angle (hold), rad.
    pub ref_amplitude: f64,
    /// Reference period (s).
    pub ref_period_s: f64,
    /// Observer cut-off g (rad/s).
    pub observer_g: f64,
    /// Discretization of the observers' low-pass.
    pub discretization: Discretization,
    /// Nominal torque constant Ktn (N·m/A).
    pub ktn: f64,
    /// Nominal motor-side inertia Jn (kg·m²).
    pub jn: f64,
    /// Friction model: Coulomb level for v > 0 (N·m).
    pub fc_pos: f64,
    /// Friction model: viscous coefficient for v > 0 (N·m·s/rad).
    pub b_pos: f64,
    /// Friction model: Coulomb magnitude for v < 0 (N·m).
    pub fc_neg: f64,
    /// Friction model: viscous coefficient for v < 0 (N·m·s/rad).
    pub b_neg: f64,
    /// Friction model: sigmoid slope k (s/rad).
    pub k: f64,
    /// Gravity model amplitude G (N·m).
    pub gravity_amplitude: f64,
    /// Which estimate the `f_est` signal shows.
    pub estimator: EstimatorChoice,
    /// Kalman observer: expected external force bandwidth (Hz).
    pub kalman_bandwidth_hz: f64,
    /// Kalman observer: current measurement noise (A rms).
    pub kalman_current_noise_a: f64,
    /// Kalman observer: encoder increments per motor revolution it assumes.
    pub kalman_encoder_counts: i64,
    /// The RTOB's `f_est` subtracts the friction model.
    pub compensate_friction: bool,
    /// The RTOB's `f_est` subtracts the gravity model.
    pub compensate_gravity: bool,
    /// 0x6072 max torque written to the drives (per mille). Stopped only.
    pub max_torque_permille: i64,
    /// 0x6073 max current written to the drives (per mille). Stopped only.
    pub max_current_permille: i64,
    /// 0x6007 abort connection option code written to the drives. Stopped only.
    pub abort_connection_option: i64,
    /// 0x1016 consumer time of the master heartbeat (ms). Stopped only.
    pub consumer_time_ms: i64,
    /// RPDO1 deadline (periods). Stopped only.
    pub rpdo_deadline_periods: i64,
    /// 0x1006 value (us), 0 = the period. Stopped only.
    pub comm_cycle_period_us: i64,
    /// 0x2120 SYNC timeout in periods, 0 = not written. Stopped only.
    pub sync_timeout_periods: i64,
    /// Late-wake budget (periods). Stopped only.
    pub stall_budget_periods: i64,
    /// Consecutive overruns that stop the run. Stopped only.
    pub max_consecutive_overruns: i64,
    /// Motor torque rate limit (N·m/ms).
    pub torque_rate_limit: f64,
    /// Position commands: joint speed the commanded position may move at (rad/s).
    pub position_rate_limit: f64,
    /// Velocity commands: joint acceleration of the commanded velocity (rad/s²).
    pub velocity_rate_limit: f64,
    /// Feedback-loss fraction that fails the run.
    pub max_feedback_loss_rate: f64,
    /// Feedback-loss fraction over the loss window that stops the run. Stopped only.
    pub feedback_loss_window_rate: f64,
    /// Reset and enable a drive found in FAULT at bring-up. Stopped only.
    pub reset_faults: bool,
    /// Bumpless start: peak reference velocity of the blend (rad/s).
    pub start_velocity: f64,
    /// Bumpless start: peak reference acceleration of the blend (rad/s²).
    pub start_acceleration: f64,
    /// Bumpless start: shortest start window (s).
    pub start_min_s: f64,
    /// Bumpless start: the reference stays at the measured pose this long first (s).
    pub start_dwell_s: f64,
    /// Bumpless start: torque envelope half-width at the start (N·m).
    pub start_torque_margin: f64,
    /// Bumpless start: how long the envelope keeps its margin (s).
    pub start_torque_hold_s: f64,
    /// Bumpless start: then the growth of the envelope's half-width (N·m/s).
    pub start_torque_rate: f64,
    /// Which control law runs. Stopped only.
    pub controller: ControllerChoice,
    /// Impedance stiffness (N·m/rad).
    pub imp_stiffness: f64,
    /// Impedance damping (N·m·s/rad).
    pub imp_damping: f64,
    /// Admittance virtual inertia (kg·m²).
    pub adm_mass: f64,
    /// Admittance virtual damping (N·m·s/rad).
    pub adm_damping: f64,
    /// Admittance virtual stiffness (N·m/rad).
    pub adm_stiffness: f64,
    /// Admittance offset limit (rad).
    pub adm_max_offset: f64,
    /// Admittance force deadband (N).
    pub adm_deadband: f64,
    /// Controller step budget (us), 0 = off.
    pub controller_budget_us: i64,
    /// Consecutive controller overruns that stop the run.
    pub controller_max_overruns: i64,
    /// Controller FMU: value of the mapping's `tunable[0]` (unit the FMU's; unused without
    /// Standstill dither: joint torque amplitude (N·m); 0 = off.
    pub dither_amplitude_nm: f64,
    /// Standstill dither: frequency (Hz), rounded to a whole number of periods.
    pub dither_freq_hz: f64,
    /// Online adaptation of Kt and friction (`f_adaptive`) on.
    pub adapt_enable: bool,
    /// Adaptation: forgetting factor λ.
    pub adapt_forgetting: f64,
    /// Adaptation: excitation threshold (joint velocity, rad/s).
    pub adapt_excitation_rad_s: f64,
    /// Foreign RPDOs to the master's drives: stop or warn. Stopped only.
    pub intruder_rpdo: IntruderAction,
    /// A second SYNC producer: stop or warn. Stopped only.
    pub intruder_sync: IntruderAction,
    /// Foreign NMT commands: stop or warn. Stopped only.
    pub intruder_nmt: IntruderAction,
    /// Foreign SDO requests to the master's nodes: stop or warn. Stopped only.
    pub intruder_sdo: IntruderAction,
    /// Two devices answering for one node id, a second master heartbeat: stop or warn.
    /// Stopped only.
    pub intruder_duplicate: IntruderAction,
    /// The parameters of the binary's registry ([`crate::registry`]).
    pub ext: crate::registry::ExtValues,
}

// Defaults mirror `AppParams::default()` (a test checks it).
const NOMINAL_N: f64 = 60.0;
const DEFAULT_KTN: f64 = 0.32 * 1.03;
const DEFAULT_JN: f64 = 1.017 / (NOMINAL_N * NOMINAL_N) * 0.95;
const DEFAULT_G: f64 = 10.59 * 1.02;
// KalmanNoise::rig_default(): 5 mA rms and the 12-bit/±6 A ADC quantum.
const DEFAULT_KALMAN_CURRENT_NOISE: f64 = 0.005_071_021_173_028_632;

// The schema, `get` and `set`: one entry per parameter, in display order (see
// `rig_params::param_set!` and docs/design.md, "Adding a parameter").
rig_params::param_set! {
    impl ParamSet for TargetParams {
        period_us: i64 [100.0, 100_000.0] "us" = 1000, stopped,
            "Cycle period (set with --period-us)";
        feedback_loss_cycles: i64 [1.0, 1000.0] "cycles" = 10, stopped,
            "Consecutive cycles without a drive's TPDO after which feedback counts as lost and the drives are disabled";
        kp_pos: f64 [0.0, 200.0] "1/s" = 12.0, always,
            "Position gain: velocity command per rad of position error (cascade, and the csv controller's velocity command)";
        kv: f64 [0.0, 500.0] "N·m·s/rad" = 40.0, always,
            "Velocity loop proportional gain (joint side)";
        ki: f64 [0.0, 5000.0] "N·m/rad" = 300.0, always,
            "Velocity loop integral gain (joint side)";
        torque_limit: f64 [0.0, 200.0] "N·m" = 100.0, always,
            "Joint torque limit (with anti-windup)";
        velocity_filter_hz: f64 [0.0, 500.0] "Hz" = 60.0, always,
            "Cut-off of the velocity estimate's low-pass (0 = unfiltered)";
        gravity_ff: f64 [-100.0, 100.0] "N·m" = DEFAULT_G, always,
            "Gravity feedforward amplitude G of cascade, impedance, admittance, csp and csv (their 0x60B2 torque feed-forward): adds the holding torque -G sin(theta), which cancels the load torque tau_g = -G sin(theta) (G > 0: upright rocker, the plant's default; G < 0: hanging rocker). See docs/controllers.md, gravity convention";
        ref_kind: enum(RefKindNames) = "sine", always,
            "Joint reference of every axis: sine (ref_amplitude sin(2 pi t / ref_period_s)) or hold (constant ref_amplitude)";
        ref_amplitude: f64 [-1.0, 1.0] "rad" = 0.25, always,
            "Reference amplitude (sine) or angle (hold)";
        ref_period_s: f64 [0.05, 1000.0] "s" = 20.0, always,
            "Reference period (sine)";
        observer_g: f64 [1.0, 3000.0] "rad/s" = 100.0, always,
            "Observer cut-off g (DOB/RTOB), also the momentum observer gain K_O; a change restarts the observers";
        discretization: enum(DiscretizationNames) = "tustin", always,
            "Discretization of the observers' low-pass Q; a change restarts the observers";
        ktn: f64 [0.01, 10.0] "N·m/A" = DEFAULT_KTN, always,
            "Nominal torque constant Ktn of the observers; a change restarts the observers";
        jn: f64 [1e-6, 1.0] "kg·m²" = DEFAULT_JN, always,
            "Nominal motor-side inertia Jn of the observers; a change restarts the observers";
        fc_pos: f64 [0.0, 100.0] "N·m" = 0.0, always,
            "RTOB friction model: Coulomb level for v > 0 (joint side)";
        b_pos: f64 [-10.0, 100.0] "N·m·s/rad" = 0.0, always,
            "RTOB friction model: viscous coefficient for v > 0";
        fc_neg: f64 [0.0, 100.0] "N·m" = 0.0, always,
            "RTOB friction model: Coulomb magnitude for v < 0";
        b_neg: f64 [-10.0, 100.0] "N·m·s/rad" = 0.0, always,
            "RTOB friction model: viscous coefficient for v < 0";
        k: f64 [0.0, 10_000.0] "s/rad" = 0.0, always,
            "RTOB friction model: sigmoid slope k (capped by the model's k_cap)";
        gravity_amplitude: f64 [-100.0, 100.0] "N·m" = DEFAULT_G, always,
            "Gravity model amplitude G of the observers and of the start's holding torque -G sin(theta) (tau_g = -G sin(theta); G < 0: hanging rocker)";
        estimator: enum(EstimatorNames) = "rtob", always,
            "Which estimate the <axis>.f_est signal shows: rtob (with the compensations below), dob, momentum, kalman";
        kalman_bandwidth_hz: f64 [1.0, 200.0] "Hz" = 10.0, always,
            "Kalman observer: expected bandwidth of the external force; sets the torque random walk so that it crosses the noise floor there (see docs/estimation.md); a change restarts the Kalman observer";
        kalman_current_noise_a: f64 [1e-5, 1.0] "A" = DEFAULT_KALMAN_CURRENT_NOISE, always,
            "Kalman observer: rms noise of the measured motor current (incl. the ADC quantum); a change restarts the Kalman observer";
        kalman_encoder_counts: i64 [4.0, 16_777_216.0] "counts/rev" = 10_000, always,
            "Kalman observer: encoder increments per motor revolution (the drives' 0x608F:1), for the quantisation noise q^2/12; a change restarts the Kalman observer";
        compensate_friction: bool = true, always, "f_est (rtob) subtracts the friction model";
        compensate_gravity: bool = true, always, "f_est (rtob) subtracts the gravity model";
        max_torque_permille: i64 [0.0, 65_535.0] "‰" = 19_200, stopped,
            "0x6072 max torque written to every drive at bring-up (per mille of rated torque), read back, and re-read while running";
        max_current_permille: i64 [0.0, 65_535.0] "‰" = 6_000, stopped,
            "0x6073 max current written to every drive at bring-up (per mille of rated current), read back, and re-read while running";
        abort_connection_option: i64 [0.0, 3.0] "" = 3, stopped,
            "0x6007 abort connection option code written to every drive: 0 none, 1 fault, 2 disable voltage, 3 quick stop";
        consumer_time_ms: i64 [1.0, 65_535.0] "ms" = 60, stopped,
            "0x1016 sub1 consumer time of the master's heartbeat (node 0x7F, produced every 20 ms) written to every drive";
        rpdo_deadline_periods: i64 [0.0, 1000.0] "periods" = 12, stopped,
            "RPDO1 deadline 0x1400 sub5 written to every drive, in periods (rounded up to ms, at least 1 ms); 0 = not written";
        comm_cycle_period_us: i64 [0.0, 4_000_000_000.0] "us" = 0, stopped,
            "Value written to every drive's 0x1006 communication cycle period; 0 = the cycle period (keep it: give a jittery host more SYNC tolerance with sync_timeout_periods instead); --comm-cycle-period-us";
        sync_timeout_periods: i64 [0.0, 1000.0] "periods" = 12, stopped,
            "SYNC timeout written to every drive's 0x2120 (plant-emulator's manufacturer object; set 0 for drives without it), in periods: longer than stall_budget_periods, so that a stall of this host is stopped by target-rt first and the drives' SYNC supervision is the backup; 0 = not written (the drive's default, 1.5 x 0x1006)";
        stall_budget_periods: i64 [0.0, 1000.0] "periods" = 10, stopped,
            "Realtime: a cycle waking more than this many periods late ends the run with a controlled stop; 0 = off";
        max_consecutive_overruns: i64 [0.0, 100_000.0] "cycles" = 20, stopped,
            "Realtime: this many consecutive overruns end the run with a controlled stop; 0 = off";
        torque_rate_limit: f64 [0.001, 100.0] "N·m/ms" = 0.5, always,
            "Rate limit of the motor torque command (N·m per ms at the motor)";
        position_rate_limit: f64 [0.001, 100.0] "rad/s" = 1.0, always,
            "Position commands (CSP, --controller csp): the commanded joint position moves at most this fast (its step per cycle is this times the period), and the velocity feed-forward is at most this; the first command of a run is the measured position";
        velocity_rate_limit: f64 [0.001, 10_000.0] "rad/s²" = 20.0, always,
            "Velocity commands (CSV, --controller csv) and the CSP velocity feed-forward: the commanded joint velocity changes at most this fast; the first command of a run starts from rest";
        max_feedback_loss_rate: f64 [0.0, 1.0] "1" = 0.01, always,
            "Missed feedback TPDOs above this fraction of those expected in the run phase fail the run (non-zero exit)";
        feedback_loss_window_rate: f64 [0.0, 1.0] "1" = 0.5, stopped,
            "A drive's feedback missing in more than this fraction of the last 512 run-phase cycles stops the run (feedback that comes now and then, never feedback_loss_cycles in a row missing); 0 or 1 = off";
        reset_faults: bool = false, stopped,
            "A drive found in FAULT at bring-up (0x6041, before anything is written) is named with its 0x603F code and 0x1003 history and refused (stop reason fault_at_bringup, exit 4); true: it is fault-reset and enabled and the report says what was cleared. A drive found enabled or in QUICK STOP ACTIVE is always refused (drive_not_idle)";
        start_velocity: f64 [0.001, 5.0] "rad/s" = 0.18, always,
            "Bumpless start: peak velocity of the reference's blend from the measured pose (quintic, at rest at both ends) into the trajectory; the blend lasts at least max(15/8 |offset| / start_velocity, sqrt(5.77 |offset| / start_acceleration), start_min_s), longer while the trajectory's own motion during it would carry the blend past these limits";
        start_acceleration: f64 [0.001, 50.0] "rad/s²" = 0.6, always,
            "Bumpless start: peak acceleration of the reference's blend";
        start_min_s: f64 [0.0, 60.0] "s" = 0.5, always,
            "Bumpless start: shortest blend; the admittance offset ramps in over the dwell and the blend";
        start_dwell_s: f64 [0.0, 60.0] "s" = 0.5, always,
            "Bumpless start: the reference stays at the measured pose (where the brakes left the arm) this long before the blend starts, the whole controller holding it";
        start_torque_margin: f64 [0.0, 200.0] "N·m" = 1.5, always,
            "Bumpless start: from the first run-phase cycle every controller's command (built-in or FMU) is kept within the holding torque (the gravity model's -gravity_amplitude sin(theta) at the measured pose) +- this half-width, for start_torque_hold_s";
        start_torque_hold_s: f64 [0.0, 60.0] "s" = 0.0, always,
            "Bumpless start: how long the torque envelope keeps start_torque_margin";
        start_torque_rate: f64 [0.0, 10_000.0] "N·m/s" = 200.0, always,
            "Bumpless start: then the envelope's half-width grows at this rate; it ends when it reaches torque_limit (defaults: 100 N·m free 0.5 s after the start)";
        controller: enum(ControllerNames) = "cascade", stopped,
            "Control law in the cycle: cascade (position P / velocity PI, gravity feedforward), impedance (spring-damper to the reference), admittance (the force estimate f_est drives a virtual mass-damper-spring that offsets the reference, tracked by the cascade), fmu (the --controller-fmu FMU), csp (position commands: the reference passed through to the drives in CSP), csv (velocity commands: a kp_pos position loop, drives in CSV); --controller NAME. See docs/controllers.md";
        imp_stiffness: f64 [0.0, 5000.0] "N·m/rad" = 200.0, always,
            "Impedance controller: stiffness K of tau = K (theta_ref - theta) + D (omega_ref - omega) - gravity_ff sin(theta), limited to torque_limit";
        imp_damping: f64 [0.0, 500.0] "N·m·s/rad" = 20.0, always,
            "Impedance controller: damping D";
        adm_mass: f64 [0.01, 100.0] "kg·m²" = 2.0, always,
            "Admittance controller: virtual inertia M of M x'' + D x' + K x = -lever f_est (x offsets the reference)";
        adm_damping: f64 [0.0, 5000.0] "N·m·s/rad" = 60.0, always,
            "Admittance controller: virtual damping D";
        adm_stiffness: f64 [0.0, 10_000.0] "N·m/rad" = 120.0, always,
            "Admittance controller: virtual stiffness K (a steady push f deflects the arm by -lever f / K; 0 = no spring)";
        adm_max_offset: f64 [0.0, 1.0] "rad" = 0.3, always,
            "Admittance controller: largest offset x from the reference";
        adm_deadband: f64 [0.0, 50.0] "N" = 0.5, always,
            "Admittance controller: force estimates of at most this magnitude count as zero";
        controller_budget_us: i64 [0.0, 100_000.0] "us" = 500, always,
            "A controller step longer than this counts as a controller overrun (0 = not checked); the step time is part of the cycle's execution time";
        controller_max_overruns: i64 [1.0, 100_000.0] "cycles" = 5, always,
            "This many controller overruns in a row end the run with the controlled stop";
        dither_amplitude_nm: f64 [0.0, 20.0] "N·m" = 0.0, always,
            "Standstill dither: amplitude of the sinusoidal joint torque added to the command while an axis's reference holds still (faded in and out over 0.25 s); 0 = off. f_static averages f_kalman over one dither period (see docs/estimation.md)";
        dither_freq_hz: f64 [1.0, 100.0] "Hz" = 10.0, always,
            "Standstill dither: frequency; the period is rounded to whole cycles, and f_static averages over it";
        adapt_enable: bool = true, always,
            "Online adaptation of Kt and the friction scales (f_adaptive, kt_adaptive, ...; docs/estimation.md); off: they hold, f_adaptive keeps the last adapted model";
        adapt_forgetting: f64 [0.9, 1.0] "1" = 0.999, always,
            "Adaptation: forgetting factor lambda of the recursive least squares (memory about T / (1 - lambda) of excited samples)";
        adapt_excitation_rad_s: f64 [0.0, 1.0] "rad/s" = 0.02, always,
            "Adaptation: excitation threshold; Kt and friction update only while |joint velocity| is at least this at both ends of the 2 s window (frozen at standstill)";
        intruder_rpdo: enum(IntruderActionNames) = "stop", stopped,
            "An RPDO (0x200/0x300/0x400/0x500 + n) to one of target-rt's drives that it did not send (another master): stop (controlled stop naming the COB-ID) or warn (count, report, keep running)";
        intruder_sync: enum(IntruderActionNames) = "stop", stopped,
            "A SYNC (0x080) from someone else (a second SYNC producer): stop or warn";
        intruder_nmt: enum(IntruderActionNames) = "stop", stopped,
            "An NMT command (0x000) from someone else (another NMT master): stop or warn";
        intruder_sdo: enum(IntruderActionNames) = "stop", stopped,
            "An SDO request (0x600 + n) to one of target-rt's nodes from another SDO client: stop or warn (its responses are then not counted as duplicates; overlapping target-rt's own SDO it still fails that transfer)";
        intruder_duplicate: enum(IntruderActionNames) = "stop", stopped,
            "Two devices answering for one node id (two TPDO1 for one SYNC, an SDO response without a request) or target-rt's own heartbeat id 0x77F from someone else: stop or warn";
    }
    // The parameters of the binary's registry (crate::registry) follow these.
    extend ext with crate::registry::combine_schema;
}

impl Default for TargetParams {
    fn default() -> Self {
        Self::from_app(&AppParams::default())
    }
}

impl TargetParams {
    /// The parameters in force for `app` (e.g. built from the command line). Not RT-safe
    /// (only reads, but call it off the cycle).
    pub fn from_app(app: &AppParams) -> Self {
        let (ref_kind, ref_amplitude, ref_period_s) = match app.references.first() {
            Some(Reference::Hold { theta }) => (RefKind::Hold, *theta, 20.0),
            Some(Reference::Sine {
                amplitude,
                period_s,
                ..
            }) => (RefKind::Sine, *amplitude, *period_s),
            // A sweep is not editable online; show the sine defaults.
            Some(Reference::Sweep(_)) | None => (RefKind::Sine, 0.25, 20.0),
        };
        let g = &app.gains;
        let m = &app.friction;
        Self {
            period_us: (app.period_s * 1e6).round() as i64,
            feedback_loss_cycles: i64::from(app.feedback_loss_cycles),
            kp_pos: g.kp_pos,
            kv: g.kv,
            ki: g.ki,
            torque_limit: g.torque_limit,
            velocity_filter_hz: g.velocity_filter_hz,
            gravity_ff: g.gravity_ff,
            ref_kind,
            ref_amplitude,
            ref_period_s,
            observer_g: app.observer_g,
            discretization: app.discretization,
            ktn: app.nominal.ktn,
            jn: app.nominal.jn,
            fc_pos: m.fc_pos,
            b_pos: m.b_pos,
            fc_neg: m.fc_neg,
            b_neg: m.b_neg,
            k: m.k,
            gravity_amplitude: m.gravity_amplitude,
            estimator: app.estimator,
            kalman_bandwidth_hz: app.kalman.force_bandwidth_hz,
            kalman_current_noise_a: app.kalman.current_noise_a,
            kalman_encoder_counts: app.kalman.encoder_counts_per_rev.round() as i64,
            compensate_friction: app.compensate_friction,
            compensate_gravity: app.compensate_gravity,
            max_torque_permille: i64::from(app.safety.max_torque_permille),
            max_current_permille: i64::from(app.safety.max_current_permille),
            abort_connection_option: i64::from(app.safety.abort_connection_option),
            consumer_time_ms: i64::from(app.safety.consumer_time_ms),
            rpdo_deadline_periods: i64::from(app.safety.rpdo_deadline_periods),
            comm_cycle_period_us: i64::from(app.safety.comm_cycle_period_us),
            sync_timeout_periods: i64::from(app.safety.sync_timeout_periods),
            stall_budget_periods: i64::from(app.safety.stall_budget_periods),
            max_consecutive_overruns: i64::from(app.safety.max_consecutive_overruns),
            torque_rate_limit: app.safety.torque_rate_limit,
            position_rate_limit: app.safety.position_rate_limit,
            velocity_rate_limit: app.safety.velocity_rate_limit,
            max_feedback_loss_rate: app.safety.max_feedback_loss_rate,
            feedback_loss_window_rate: app.safety.feedback_loss_window_rate,
            reset_faults: app.safety.reset_faults,
            start_velocity: app.start.velocity,
            start_acceleration: app.start.acceleration,
            start_min_s: app.start.min_s,
            start_dwell_s: app.start.dwell_s,
            start_torque_margin: app.start.torque_margin,
            start_torque_hold_s: app.start.torque_hold_s,
            start_torque_rate: app.start.torque_rate,
            controller: app.controller,
            imp_stiffness: app.impedance.stiffness,
            imp_damping: app.impedance.damping,
            adm_mass: app.admittance.mass,
            adm_damping: app.admittance.damping,
            adm_stiffness: app.admittance.stiffness,
            adm_max_offset: app.admittance.max_offset,
            adm_deadband: app.admittance.deadband,
            controller_budget_us: i64::from(app.controller_budget_us),
            controller_max_overruns: i64::from(app.controller_max_overruns),
            dither_amplitude_nm: app.dither.amplitude_nm,
            dither_freq_hz: app.dither.frequency_hz,
            adapt_enable: app.adapt.enabled,
            adapt_forgetting: app.adapt.forgetting,
            adapt_excitation_rad_s: app.adapt.excitation_rad_s,
            intruder_rpdo: app.safety.intruder_policy.rpdo,
            intruder_sync: app.safety.intruder_policy.sync,
            intruder_nmt: app.safety.intruder_policy.nmt,
            intruder_sdo: app.safety.intruder_policy.sdo,
            intruder_duplicate: app.safety.intruder_policy.duplicate,
            ext: app.ext,
        }
    }

    /// The reference these parameters select, keeping `hold_after_s` of `previous` for a sine.
    /// RT-safe.
    pub fn reference(&self, previous: Option<&Reference>) -> Reference {
        match self.ref_kind {
            RefKind::Hold => Reference::Hold {
                theta: self.ref_amplitude,
            },
            RefKind::Sine => Reference::Sine {
                amplitude: self.ref_amplitude,
                period_s: self.ref_period_s,
                hold_after_s: match previous {
                    Some(Reference::Sine { hold_after_s, .. }) => *hold_after_s,
                    _ => f64::INFINITY,
                },
            },
        }
    }

    /// The Kalman observer's noise figures. RT-safe.
    pub fn kalman_noise(&self) -> rig_estimation::KalmanNoise {
        rig_estimation::KalmanNoise {
            current_noise_a: self.kalman_current_noise_a,
            encoder_counts_per_rev: self.kalman_encoder_counts as f64,
            force_bandwidth_hz: self.kalman_bandwidth_hz,
        }
    }

    /// Writes these values into `app` in place (no allocation: the reference list keeps its
    /// length). The period is not touched (read-only while running). RT-safe.
    pub fn write_into(&self, app: &mut AppParams) {
        app.gains = ControlGains {
            kp_pos: self.kp_pos,
            kv: self.kv,
            ki: self.ki,
            torque_limit: self.torque_limit,
            velocity_filter_hz: self.velocity_filter_hz,
            gravity_ff: self.gravity_ff,
        };
        for r in app.references.iter_mut() {
            *r = self.reference(Some(r));
        }
        app.observer_g = self.observer_g;
        app.discretization = self.discretization;
        app.nominal = NominalAxis {
            ktn: self.ktn,
            jn: self.jn,
            ..app.nominal
        };
        app.friction.fc_pos = self.fc_pos;
        app.friction.b_pos = self.b_pos;
        app.friction.fc_neg = self.fc_neg;
        app.friction.b_neg = self.b_neg;
        app.friction.k = self.k;
        app.friction.gravity_amplitude = self.gravity_amplitude;
        app.estimator = self.estimator;
        app.kalman = self.kalman_noise();
        app.compensate_friction = self.compensate_friction;
        app.compensate_gravity = self.compensate_gravity;
        app.feedback_loss_cycles = u32::try_from(self.feedback_loss_cycles).unwrap_or(u32::MAX);
        app.controller = self.controller;
        app.impedance = ImpedanceGains {
            stiffness: self.imp_stiffness,
            damping: self.imp_damping,
        };
        app.admittance = AdmittanceParams {
            mass: self.adm_mass,
            damping: self.adm_damping,
            stiffness: self.adm_stiffness,
            max_offset: self.adm_max_offset,
            deadband: self.adm_deadband,
        };
        app.controller_budget_us = u32::try_from(self.controller_budget_us).unwrap_or(500);
        app.controller_max_overruns = u32::try_from(self.controller_max_overruns).unwrap_or(5);
        app.start = crate::app::StartParams {
            velocity: self.start_velocity,
            acceleration: self.start_acceleration,
            min_s: self.start_min_s,
            dwell_s: self.start_dwell_s,
            torque_margin: self.start_torque_margin,
            torque_hold_s: self.start_torque_hold_s,
            torque_rate: self.start_torque_rate,
        };
        app.dither.amplitude_nm = self.dither_amplitude_nm;
        app.dither.frequency_hz = self.dither_freq_hz;
        app.adapt = crate::app::AdaptSettings {
            enabled: self.adapt_enable,
            forgetting: self.adapt_forgetting,
            excitation_rad_s: self.adapt_excitation_rad_s,
        };
        let s = &mut app.safety;
        s.max_torque_permille = u16::try_from(self.max_torque_permille).unwrap_or(u16::MAX);
        s.max_current_permille = u16::try_from(self.max_current_permille).unwrap_or(u16::MAX);
        s.abort_connection_option = i16::try_from(self.abort_connection_option).unwrap_or(3);
        s.consumer_time_ms = u16::try_from(self.consumer_time_ms).unwrap_or(u16::MAX);
        s.rpdo_deadline_periods = u32::try_from(self.rpdo_deadline_periods).unwrap_or(12);
        s.comm_cycle_period_us = u32::try_from(self.comm_cycle_period_us).unwrap_or(0);
        s.sync_timeout_periods = u32::try_from(self.sync_timeout_periods).unwrap_or(12);
        s.stall_budget_periods = u32::try_from(self.stall_budget_periods).unwrap_or(10);
        s.max_consecutive_overruns = u32::try_from(self.max_consecutive_overruns).unwrap_or(20);
        s.torque_rate_limit = self.torque_rate_limit;
        s.position_rate_limit = self.position_rate_limit;
        s.velocity_rate_limit = self.velocity_rate_limit;
        s.max_feedback_loss_rate = self.max_feedback_loss_rate;
        s.feedback_loss_window_rate = self.feedback_loss_window_rate;
        s.reset_faults = self.reset_faults;
        s.intruder_policy = IntruderPolicy {
            rpdo: self.intruder_rpdo,
            sync: self.intruder_sync,
            nmt: self.intruder_nmt,
            sdo: self.intruder_sdo,
            duplicate: self.intruder_duplicate,
        };
        app.ext = self.ext;
    }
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
    let current = TargetParams::from_app(app);
    let next = rig_params::apply_batch(&current, batch, false).map_err(|e| {
        anyhow::anyhow!(
            "{}",
            e.errors
                .iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join("; ")
        )
    })?;
    next.write_into(app);
    Ok(())
}

/// The markdown parameter table (`--print-params-md`).
pub fn markdown() -> String {
    rig_params::markdown_table::<TargetParams>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_params::{ParamSet, ParamValue};
    use serde_json::json;

    #[test]
    fn schema_is_consistent_with_the_app_defaults() {
        rig_params::check_schema_consistency(TargetParams::default()).unwrap();
    }

    #[test]
    fn wrong_types_are_refused() {
        let mut p = TargetParams::default();
        assert_eq!(p.get("nope"), None);
        assert!(p.set("nope", &ParamValue::F64(1.0)).is_err());
        assert!(p.set("kv", &ParamValue::Bool(true)).is_err());
    }

    #[test]
    fn batch_is_validated_and_read_only_entries_refused_while_running() {
        let p = TargetParams::default();
        let batch = json!({"kv": 50, "ref_amplitude": 0.1, "estimator": "momentum"});
        let next = rig_params::apply_batch(&p, batch.as_object().unwrap(), true).unwrap();
        assert_eq!(next.kv, 50.0);
        assert_eq!(next.ref_amplitude, 0.1);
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
    fn write_into_changes_the_app_in_place() {
        let mut app = AppParams::default();
        let mut p = TargetParams::from_app(&app);
        p.ref_amplitude = 0.1;
        p.kv = 33.0;
        p.fc_pos = 2.0;
        p.compensate_gravity = false;
        let cap = app.references.capacity();
        p.write_into(&mut app);
        assert_eq!(app.gains.kv, 33.0);
        assert_eq!(app.friction.fc_pos, 2.0);
        assert!(!app.compensate_gravity);
        assert_eq!(app.references.capacity(), cap);
        for r in &app.references {
            assert!(
                matches!(r, Reference::Sine { amplitude, period_s, hold_after_s }
                if *amplitude == 0.1 && *period_s == 20.0 && hold_after_s.is_infinite())
            );
        }
        p.ref_kind = RefKind::Hold;
        p.write_into(&mut app);
        assert_eq!(app.references[0], Reference::Hold { theta: 0.1 });
        assert_eq!(TargetParams::from_app(&app), p);
    }

    #[test]
    fn kalman_figures_round_trip_and_are_validated() {
        let mut app = AppParams::default();
        assert_eq!(app.kalman, rig_estimation::KalmanNoise::rig_default());
        let p = TargetParams::from_app(&app);
        assert_eq!(p.kalman_noise(), app.kalman);
        let batch = json!({"kalman_bandwidth_hz": 36.8, "kalman_encoder_counts": 131072, "estimator": "kalman"});
        let next = rig_params::apply_batch(&p, batch.as_object().unwrap(), true).unwrap();
        next.write_into(&mut app);
        assert_eq!(app.kalman.force_bandwidth_hz, 36.8);
        assert_eq!(app.kalman.encoder_counts_per_rev, 131_072.0);
        assert_eq!(app.estimator, EstimatorChoice::Kalman);
        let bad = json!({"kalman_bandwidth_hz": 0.5, "kalman_current_noise_a": 0});
        let err = rig_params::apply_batch(&p, bad.as_object().unwrap(), true).unwrap_err();
        assert_eq!(err.errors.len(), 2);
    }

    #[test]
    fn markdown_lists_every_parameter() {
        let md = markdown();
        for s in TargetParams::schema() {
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
