//! The application inside each cycle: per axis, the force estimators (DOB, RTOB, momentum
//! observer, Kalman observer) and the velocity estimate, then the [`Controller`] (one call per
//! cycle), then the torque rate limit; it also captures the signals and the tracking error.
//! Everything here is allocation-free after construction and RT-safe per cycle.

use rig_capture::CaptureSink;
use rig_estimation::{
    AdaptParams, Dither, DobParams, ForceEstimator, ForceEstimatorParams, FrictionAdapter,
    KalmanObserver, KalmanParams, MomentumObserver, PeriodMean,
};
use serde::Serialize;

use crate::control::VelocityFilter;
use crate::controller::{
    AxisCommand, AxisInput, CommandKind, Controller, ControllerChoice, ControllerConfig,
    ControllerError, ControllerFault, CycleInput, MAX_AXES,
};
use crate::master::{Master, Phase};
pub use crate::params::{
    AdaptSettings, AppParams, EstimatorChoice, NominalAxis, SafetyParams, StartParams,
};
use crate::reference::Reference;
use crate::telemetry::CycleTelemetry;
use rig_params::ParamsCycleEnd;
use std::sync::Arc;

/// Errors of building the application.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    /// The observers could not be built.
    #[error(transparent)]
    Estimation(#[from] rig_estimation::EstimationError),
    /// The controller could not be set up.
    #[error(transparent)]
    Controller(#[from] ControllerError),
}

impl StartParams {
    /// Half-width of the torque envelope `t` s after the axis started (N·m). RT-safe.
    pub fn envelope_half_width(&self, t: f64) -> f64 {
        (self.torque_margin + self.torque_rate * (t - self.torque_hold_s).max(0.0)).max(0.0)
    }

    /// Blend duration (s) for an offset of `d` rad: the quintic's peak velocity
    /// `15/8 d/T` and acceleration `10/sqrt(3) d/T²` within the limits, at least `min_s`.
    /// RT-safe.
    pub fn blend_s(&self, d: f64) -> f64 {
        let d = d.abs();
        let by_v = if self.velocity > 0.0 {
            1.875 * d / self.velocity
        } else {
            0.0
        };
        let by_a = if self.acceleration > 0.0 {
            (5.773_502_691_896_258 * d / self.acceleration).sqrt()
        } else {
            0.0
        };
        by_v.max(by_a).max(self.min_s.max(0.0))
    }

    /// Blend duration (s) for a blend from `theta0` (at rest) into `reference`, starting at
    /// run time `t_b`: the shortest of [`Self::blend_s`] of the offset then, grown by half
    /// at a time, for which the blended reference (sampled [`BLEND_CHECK_SAMPLES`] times) stays
    /// within [`Self::blend_bounds`]: the start limits, raised only for a trajectory faster
    /// than them. The trajectory keeps moving during the blend, so
    /// the offset at its start alone under-sizes it (a start from 0 into the default sine
    /// peaked at 0.29 rad/s with 0.18 rad/s asked). At most [`BLEND_MAX_GROWTHS`] growths.
    /// RT-safe (bounded loops, no allocation); it runs once per axis start.
    pub fn blend_for(&self, reference: &Reference, theta0: f64, t_b: f64) -> f64 {
        let mut t_blend = self.blend_s(reference.at(t_b).0 - theta0);
        if t_blend <= 0.0 {
            return t_blend;
        }
        for _ in 0..BLEND_MAX_GROWTHS {
            let peaks = WindowPeaks::of(reference, theta0, t_b, t_blend);
            let (v_max, a_max) = self.bounds_for(peaks.trajectory);
            let (v, a) = peaks.blend;
            if v <= v_max * (1.0 + 1e-9) + 1e-12 && a <= a_max * 1.02 + 1e-9 {
                break;
            }
            t_blend *= 1.5;
        }
        t_blend
    }

    /// The velocity and acceleration a blend over `[t_b, t_b + t_blend]` may reach: the start
    /// limit where the trajectory's own peak there stays within it, else that peak plus the
    /// limit (a trajectory faster than the start limit is joined at its speed, the blend
    /// adding at most the limit). RT-safe.
    pub fn blend_bounds(&self, reference: &Reference, t_b: f64, t_blend: f64) -> (f64, f64) {
        self.bounds_for(WindowPeaks::of(reference, 0.0, t_b, t_blend).trajectory)
    }

    /// [`Self::blend_bounds`] from the trajectory's peak velocity and acceleration.
    fn bounds_for(&self, (rv, ra): (f64, f64)) -> (f64, f64) {
        let bound = |limit: f64, own: f64| if own <= limit { limit } else { own + limit };
        (bound(self.velocity, rv), bound(self.acceleration, ra))
    }
}

/// Samples of the blend [`StartParams::blend_for`] checks.
pub const BLEND_CHECK_SAMPLES: usize = 100;
/// Growths by half of the blend [`StartParams::blend_for`] tries (1.5^12: 130 times the first
/// guess) before it settles for the longest.
pub const BLEND_MAX_GROWTHS: usize = 12;

/// Peak |velocity| and |acceleration| (finite differences over [`BLEND_CHECK_SAMPLES`]
/// steps) of the trajectory and of the blend into it, over one blend window; one pass, each
/// reference point evaluated once.
#[derive(Debug, Clone, Copy, PartialEq)]
struct WindowPeaks {
    trajectory: (f64, f64),
    blend: (f64, f64),
}

impl WindowPeaks {
    /// The peaks of a blend from `theta0` over `[t_b, t_b + t_blend]`. RT-safe.
    fn of(reference: &Reference, theta0: f64, t_b: f64, t_blend: f64) -> Self {
        let dt = t_blend / BLEND_CHECK_SAMPLES as f64;
        let mut trajectory = PeakTracker::default();
        let mut blend = PeakTracker::default();
        for k in 0..=BLEND_CHECK_SAMPLES {
            let tau = k as f64 / BLEND_CHECK_SAMPLES as f64;
            let (r, rv) = reference.at(t_b + tau * t_blend);
            trajectory.push(rv, dt);
            blend.push(blend_point(theta0, r, rv, tau, t_blend).1, dt);
        }
        Self {
            trajectory: trajectory.peaks(),
            blend: blend.peaks(),
        }
    }
}

/// Running peak of |v| and of |dv/dt| by finite differences.
#[derive(Debug, Default, Clone, Copy)]
struct PeakTracker {
    v_peak: f64,
    a_peak: f64,
    prev: Option<f64>,
}

impl PeakTracker {
    fn push(&mut self, v: f64, dt: f64) {
        self.v_peak = self.v_peak.max(v.abs());
        if let Some(p) = self.prev {
            self.a_peak = self.a_peak.max(((v - p) / dt).abs());
        }
        self.prev = Some(v);
    }

    fn peaks(&self) -> (f64, f64) {
        (self.v_peak, self.a_peak)
    }
}

/// The blended reference (position, velocity) at `tau` in [0, 1] of a blend of `t_blend` s
/// from `theta0` into the trajectory point (`r`, `rv`). RT-safe.
fn blend_point(theta0: f64, r: f64, rv: f64, tau: f64, t_blend: f64) -> (f64, f64) {
    let (q, dq) = smoothstep5(tau);
    let gap = r - theta0;
    (theta0 + q * gap, q * rv + dq / t_blend * gap)
}

/// Quintic smoothstep on [0, 1] and its derivative (zero slope and curvature at both ends).
fn smoothstep5(tau: f64) -> (f64, f64) {
    let t = tau.clamp(0.0, 1.0);
    let q = t * t * t * (10.0 - 15.0 * t + 6.0 * t * t);
    let dq = 30.0 * t * t * (1.0 - t) * (1.0 - t);
    (q, dq)
}

/// What the start of one axis was (the report's `start.axes`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct AxisStart {
    /// Run time at which this axis started (s; later than 0 if its first run-phase feedback
    /// was missing).
    pub t0_s: f64,
    /// Measured joint angle at the start (rad).
    pub theta0_rad: f64,
    /// The reference at the start (rad).
    pub reference0_rad: f64,
    /// Start offset: measured minus reference (rad); the blend removes it.
    pub offset_rad: f64,
    /// Holding torque at the start: the gravity model's `-G sin(theta0)` (N·m).
    pub hold_torque_nm: f64,
    /// Time the reference stayed at the measured pose before the blend (s).
    pub dwell_s: f64,
    /// Length of the blend (s).
    pub blend_s: f64,
    /// Largest |command - holding torque| while the envelope was in force (N·m).
    pub max_torque_above_hold_nm: f64,
    /// Cycles in which the envelope clipped the controller's command.
    pub envelope_clipped_cycles: u64,
}

/// Per-axis signals of one cycle (also what the capture writes).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AxisSignals {
    /// Joint reference angle (rad; the measured angle outside the run phase).
    pub theta_ref: f64,
    /// Joint angle from the encoder (rad).
    pub theta: f64,
    /// Filtered joint velocity of the controller (rad/s; 0 outside the run phase).
    pub omega: f64,
    /// Motor current reported by the drive (A).
    pub current_a: f64,
    /// Joint torque commanded, after quantisation to the drive's units (N·m).
    pub torque_cmd: f64,
    /// DOB with gravity compensation, no friction compensation (N).
    pub f_dob: f64,
    /// DOB with friction and gravity compensation: the RTOB (N).
    pub f_dob_friction: f64,
    /// Generalized-momentum observer with friction and gravity compensation (N).
    pub f_momentum: f64,
    /// Kalman force observer (friction and gravity models as inputs) (N).
    pub f_kalman: f64,
    /// Emulated force sensor (N).
    pub f_sensor: f64,
    /// The drive's last statusword 0x6041 (as a number, for the capture).
    pub statusword: f64,
    /// 1 when this cycle's feedback arrived in time, 0 when it did not (command held).
    pub fresh: f64,
    /// Cycles since this axis's last fresh feedback (0 = fresh).
    pub feedback_age: f64,
    /// The estimate selected by `AppParams::estimator` (N); HTTP only, not in the CSV capture.
    pub f_est: f64,
    /// Raw DOB output on the joint side, `N * tau_dis_hat` (N·m): friction identification
    /// regresses on it.
    pub tau_dis: f64,
    /// The standstill estimate: `f_kalman` averaged over one dither period (N).
    pub f_static: f64,
    /// Dither torque added to this cycle's command (N·m, joint side, before the rate limit).
    pub dither_nm: f64,
    /// Kalman force observer with the adapted Kt and friction (N).
    pub f_adaptive: f64,
    /// Adapted torque constant (N·m/A).
    pub kt_adaptive: f64,
    /// Adapted Coulomb friction Fc+ (N·m).
    pub fc_pos_adaptive: f64,
    /// Adapted Coulomb friction magnitude Fc− (N·m).
    pub fc_neg_adaptive: f64,
    /// Adapted viscous friction B+ (N·m·s/rad).
    pub b_pos_adaptive: f64,
    /// Adapted viscous friction B− (N·m·s/rad).
    pub b_neg_adaptive: f64,
    /// 1 when the adaptation updated at this cycle (excited, no force change in its window).
    pub adapt_active: f64,
}

/// Signal names per axis, in capture order.
pub const AXIS_SIGNALS: [&str; 23] = [
    "theta_ref",
    "theta",
    "omega",
    "current_a",
    "torque_cmd",
    "f_dob",
    "f_dob_friction",
    "f_momentum",
    "f_sensor",
    "statusword",
    "fresh",
    "tau_dis",
    "feedback_age",
    "f_kalman",
    "f_static",
    "dither_nm",
    "f_adaptive",
    "kt_adaptive",
    "fc_pos_adaptive",
    "fc_neg_adaptive",
    "b_pos_adaptive",
    "b_neg_adaptive",
    "adapt_active",
];

impl AxisSignals {
    fn values(&self) -> [f64; 23] {
        [
            self.theta_ref,
            self.theta,
            self.omega,
            self.current_a,
            self.torque_cmd,
            self.f_dob,
            self.f_dob_friction,
            self.f_momentum,
            self.f_sensor,
            self.statusword,
            self.fresh,
            self.tau_dis,
            self.feedback_age,
            self.f_kalman,
            self.f_static,
            self.dither_nm,
            self.f_adaptive,
            self.kt_adaptive,
            self.fc_pos_adaptive,
            self.fc_neg_adaptive,
            self.b_pos_adaptive,
            self.b_neg_adaptive,
            self.adapt_active,
        ]
    }
}

/// Capture header for `axes` axes: `cycle,t_s,sync,running,x.theta_ref,...,params_version`.
/// The last column is the parameter version in force in that cycle.
pub fn capture_header(axis_names: &[&str]) -> Vec<String> {
    let mut h = vec![
        "cycle".to_string(),
        "t_s".to_string(),
        "sync".to_string(),
        "running".to_string(),
    ];
    for a in axis_names {
        for s in AXIS_SIGNALS {
            h.push(format!("{a}.{s}"));
        }
    }
    h.push("params_version".to_string());
    // Realtime only (0 in lockstep): the cycle's deadline on CLOCK_MONOTONIC and its wake-up
    // latency, so that benchmarks can attribute every cycle to what ran beside it.
    h.push("deadline_mono_s".to_string());
    h.push("wake_latency_us".to_string());
    // The force sensor's raw channels as mapped (the scaled values are `<axis>.f_sensor`).
    for c in ["fx", "fy", "fz"] {
        h.push(format!("sensor.raw_{c}"));
    }
    h
}

/// [`capture_header`] followed by the controller's signals, `ctrl.<name>`.
pub fn capture_header_with(
    axis_names: &[&str],
    controller: &[crate::registry::ControllerSignal],
) -> Vec<String> {
    let mut h = capture_header(axis_names);
    h.extend(controller.iter().map(|s| format!("ctrl.{}", s.name)));
    h
}

/// The controller's signals as HTTP signals (`ctrl.<name>`), after [`http_signals`].
pub fn controller_http_signals(
    controller: &[crate::registry::ControllerSignal],
) -> Vec<rig_http::SignalInfo> {
    controller
        .iter()
        .take(crate::registry::MAX_CONTROLLER_SIGNALS)
        .map(|s| rig_http::SignalInfo::new(&format!("ctrl.{}", s.name), &s.unit, &s.description))
        .collect()
}

/// Per-axis signals published over HTTP (`/signals`, `/stream`, captures), with units.
pub const HTTP_AXIS_SIGNALS: [(&str, &str, &str); 17] = [
    ("theta_ref", "rad", "joint reference angle"),
    ("theta", "rad", "joint angle from the encoder"),
    (
        "omega",
        "rad/s",
        "filtered joint velocity of the controller",
    ),
    ("current_a", "A", "motor current reported by the drive"),
    (
        "torque_cmd",
        "N·m",
        "joint torque commanded (after quantisation)",
    ),
    (
        "f_dob",
        "N",
        "DOB force with gravity compensation, no friction compensation",
    ),
    (
        "f_dob_friction",
        "N",
        "RTOB force: DOB with friction and gravity compensation",
    ),
    ("f_momentum", "N", "generalized-momentum observer force"),
    ("f_kalman", "N", "Kalman force observer"),
    (
        "f_static",
        "N",
        "standstill estimate: f_kalman averaged over one dither period",
    ),
    (
        "f_adaptive",
        "N",
        "Kalman force observer with the adapted Kt and friction",
    ),
    ("kt_adaptive", "N·m/A", "adapted torque constant"),
    ("fc_pos_adaptive", "N·m", "adapted Coulomb friction Fc+"),
    (
        "fc_neg_adaptive",
        "N·m",
        "adapted Coulomb friction magnitude Fc-",
    ),
    ("b_pos_adaptive", "N·m·s/rad", "adapted viscous friction B+"),
    (
        "f_est",
        "N",
        "the estimate selected by the `estimator` parameter",
    ),
    ("f_sensor", "N", "force sensor reading"),
];

/// Most values one HTTP sample holds: `running`, `params_version`, then 3 axes, then the
/// controller's own signals.
pub const MAX_HTTP_VALUES: usize =
    2 + 3 * HTTP_AXIS_SIGNALS.len() + crate::registry::MAX_CONTROLLER_SIGNALS;

/// The HTTP signal list for these axes: `running`, `params_version`, then `<axis>.<signal>`.
pub fn http_signals(axis_names: &[&str]) -> Vec<rig_http::SignalInfo> {
    let mut v = vec![
        rig_http::SignalInfo::new("running", "1", "1 while the master is in the run phase"),
        rig_http::SignalInfo::new("params_version", "1", "parameter version in force"),
    ];
    for a in axis_names.iter().take(3) {
        for (s, unit, desc) in HTTP_AXIS_SIGNALS {
            v.push(rig_http::SignalInfo::new(&format!("{a}.{s}"), unit, desc));
        }
    }
    v
}

impl AxisSignals {
    fn http_values(&self) -> [f64; 17] {
        [
            self.theta_ref,
            self.theta,
            self.omega,
            self.current_a,
            self.torque_cmd,
            self.f_dob,
            self.f_dob_friction,
            self.f_momentum,
            self.f_kalman,
            self.f_static,
            self.f_adaptive,
            self.kt_adaptive,
            self.fc_pos_adaptive,
            self.fc_neg_adaptive,
            self.b_pos_adaptive,
            self.f_est,
            self.f_sensor,
        ]
    }
}

/// The cycle side of the online parameters: the snapshot channel end and the snapshot in force.
pub struct ParamsLink {
    /// Cycle end of the channel.
    pub cycle_end: ParamsCycleEnd<AppParams>,
    /// The snapshot in force.
    pub current: Box<AppParams>,
}

impl std::fmt::Debug for ParamsLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParamsLink")
            .field("applied_version", &self.cycle_end.applied_version())
            .finish_non_exhaustive()
    }
}

/// What a run wires the application to, fixed at construction ([`RigApp::wired`]); each
/// slot may stay empty.
#[derive(Default)]
pub struct AppIo {
    /// The CSV capture (`--capture`): one row per cycle.
    pub capture: Option<CaptureSink>,
    /// The online parameters: pending snapshots are swapped in at the start of each cycle.
    pub params: Option<ParamsLink>,
    /// The HTTP sample sink: each cycle pushes the [`http_signals`] values.
    pub http: Option<rig_http::SampleSink>,
    /// The published counters (applied parameter version and cycle).
    pub telemetry: Option<Arc<CycleTelemetry>>,
}

impl std::fmt::Debug for AppIo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AppIo")
            .field("capture", &self.capture.is_some())
            .field("params", &self.params)
            .field("http", &self.http.is_some())
            .field("telemetry", &self.telemetry.is_some())
            .finish()
    }
}

#[derive(Clone)]
struct AxisApp {
    velocity: VelocityFilter,
    estimator: ForceEstimator,
    momentum: MomentumObserver,
    kalman: KalmanObserver,
    /// Online Kt and friction, and the Kalman observer that uses them.
    adapter: FrictionAdapter,
    kalman_adaptive: KalmanObserver,
    dither: Dither,
    static_mean: PeriodMean,
    /// This cycle's dither torque (N·m, joint side).
    dither_torque: f64,
    last_motor_torque: f64,
    /// Motor torque commanded last cycle (N·m, motor side): the rate limit's reference.
    last_motor_cmd: f64,
    /// Position / velocity commanded last cycle (joint rad, rad/s): the step and rate
    /// limits' reference; `None` before this axis's first run-phase command (the first
    /// position command then starts from the measured angle, the velocity from rest).
    last_motion: Option<(f64, f64)>,
    last_theta: Option<f64>,
    /// A gap (missed feedback or late wake) since the last fresh step: observers and the
    /// velocity estimate restart at the next fresh sample.
    gap: bool,
    signals: AxisSignals,
    /// Set at this axis's first fresh run-phase cycle.
    start: Option<AxisStart>,
    err_sq: f64,
    err_max: f64,
    samples: u64,
}

/// The per-cycle application.
pub struct RigApp {
    params: AppParams,
    axes: Vec<AxisApp>,
    /// The outputs and inputs wired at construction.
    io: AppIo,
    row: Vec<f64>,
    run_start: Option<u64>,
    params_version: u64,
    deadline_mono_s: f64,
    wake_latency_us: f64,
    /// Wake latency of the previous cycle (ns) and whether this cycle's sample interval
    /// differs from the period by more than half a period (realtime late wake).
    prev_wake_latency_ns: u64,
    late_wake: bool,
    /// Late-wake gaps seen.
    timing_gaps: u64,
    controller: Box<dyn Controller>,
    /// What the controller commands (declared at configure; fixed for the run).
    command_kind: CommandKind,
    /// Parameter changes at exact cycles (`--param-schedule`).
    schedule: crate::schedule::ParamSchedule,
    /// The controller's per-cycle input and output (preallocated, one per axis).
    inputs: [AxisInput; MAX_AXES],
    commands: [AxisCommand; MAX_AXES],
    /// `start` was called and `stop` not yet.
    controller_running: bool,
    /// The first fault (the run was stopped for it).
    controller_fault: Option<ControllerFault>,
    /// A fault found outside `step` (e.g. applying parameters), acted on at the next step.
    pending_fault: Option<ControllerFault>,
    controller_overruns: u32,
    /// Duration of every controller step.
    controller_step: rig_rt::stats::LatencyHistogram,
    /// The controller's published signals ([`Controller::signals`]), written after each
    /// step: this many in the capture row and the HTTP sample.
    ctrl_values: [f64; crate::registry::MAX_CONTROLLER_SIGNALS],
    ctrl_capture: usize,
    ctrl_http: usize,
    /// The capture flush a lockstep hold asked for
    /// ([`crate::runner::CycleApp::request_flush`]).
    flush_ticket: Option<rig_capture::FlushTicket>,
}

impl std::fmt::Debug for RigApp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RigApp")
            .field("axes", &self.axes.len())
            .field("controller", &self.controller.name())
            .field("io", &self.io)
            .field("run_start", &self.run_start)
            .field("params_version", &self.params_version)
            .finish_non_exhaustive()
    }
}

/// Builds the estimator of one axis.
fn make_estimator(p: &AppParams) -> Result<ForceEstimator, rig_estimation::EstimationError> {
    ForceEstimator::new(
        ForceEstimatorParams {
            dob: DobParams {
                ktn: p.nominal.ktn,
                jn: p.nominal.jn,
                g: p.observer_g,
                period_s: p.period_s,
                discretization: p.discretization,
            },
            gear_ratio: p.nominal.gear_ratio,
            lever_m: p.nominal.lever_m,
            compensate_friction: p.compensate_friction,
            compensate_gravity: p.compensate_gravity,
        },
        p.friction,
    )
}

fn make_momentum(p: &AppParams) -> Result<MomentumObserver, rig_estimation::EstimationError> {
    let j = p.nominal.jn * p.nominal.gear_ratio.powi(2);
    MomentumObserver::new(j, p.observer_g, p.period_s)
}

fn make_kalman(p: &AppParams) -> Result<KalmanObserver, rig_estimation::EstimationError> {
    KalmanObserver::new(
        KalmanParams {
            ktn: p.nominal.ktn,
            gear_ratio: p.nominal.gear_ratio,
            j_joint: p.nominal.jn * p.nominal.gear_ratio.powi(2),
            lever_m: p.nominal.lever_m,
            period_s: p.period_s,
            noise: p.kalman,
        },
        p.friction,
    )
}

fn adapt_params(p: &AppParams) -> AdaptParams {
    AdaptParams {
        forgetting: p.adapt.forgetting,
        excitation_rad_s: p.adapt.excitation_rad_s,
        reversal_pairs: p.adapt.reversal_pairs,
        ..AdaptParams::rig_default(
            p.nominal.ktn,
            p.nominal.gear_ratio,
            p.nominal.jn * p.nominal.gear_ratio.powi(2),
            p.period_s,
        )
    }
}

impl RigApp {
    /// Builds the application for `axes` axes with the built-in controller
    /// `params.controller` (allocates; call before the cycle starts).
    pub fn new(
        params: AppParams,
        axes: usize,
        capture: Option<CaptureSink>,
    ) -> Result<Self, AppError> {
        let controller = crate::controller::builtin(
            params.controller,
            &ControllerConfig {
                axes,
                period_s: params.period_s,
                params: &params,
            },
        )?;
        Self::with_controller(params, axes, capture, controller)
    }

    /// Builds the application with a configured `controller` (e.g. an FMU). Allocates; call
    /// before the cycle starts.
    pub fn with_controller(
        params: AppParams,
        axes: usize,
        capture: Option<CaptureSink>,
        controller: Box<dyn Controller>,
    ) -> Result<Self, AppError> {
        if axes > MAX_AXES {
            return Err(ControllerError::Config(format!("{axes} axes, at most {MAX_AXES}")).into());
        }
        let mut list = Vec::with_capacity(axes);
        for _ in 0..axes {
            list.push(AxisApp {
                velocity: VelocityFilter::default(),
                estimator: make_estimator(&params)?,
                momentum: make_momentum(&params)?,
                kalman: make_kalman(&params)?,
                adapter: FrictionAdapter::new(adapt_params(&params), params.friction)?,
                kalman_adaptive: make_kalman(&params)?,
                dither: Dither::default(),
                static_mean: PeriodMean::default(),
                dither_torque: 0.0,
                last_motor_torque: 0.0,
                last_motor_cmd: 0.0,
                last_motion: None,
                last_theta: None,
                gap: false,
                signals: AxisSignals::default(),
                start: None,
                err_sq: 0.0,
                err_max: 0.0,
                samples: 0,
            });
        }
        Ok(Self {
            row: Vec::with_capacity(7 + axes * AXIS_SIGNALS.len()),
            params,
            axes: list,
            io: AppIo {
                capture,
                ..AppIo::default()
            },
            run_start: None,
            params_version: 0,
            deadline_mono_s: 0.0,
            wake_latency_us: 0.0,
            prev_wake_latency_ns: 0,
            late_wake: false,
            timing_gaps: 0,
            command_kind: controller.command_kind(),
            controller,
            schedule: Default::default(),
            inputs: [AxisInput::default(); MAX_AXES],
            commands: [AxisCommand::default(); MAX_AXES],
            controller_running: false,
            controller_fault: None,
            pending_fault: None,
            controller_overruns: 0,
            controller_step: rig_rt::stats::LatencyHistogram::new(),
            ctrl_values: [0.0; crate::registry::MAX_CONTROLLER_SIGNALS],
            ctrl_capture: 0,
            ctrl_http: 0,
            flush_ticket: None,
        })
    }

    /// A copy with the whole state (observers, controller, statistics), for snapshots of a
    /// run such as the fuzz bench's after its warm-up. `None` when the application is wired to
    /// anything outside it (capture, parameter channel, HTTP sink, published counters: a copy
    /// would share or lose them) or its controller cannot be copied
    /// ([`Controller::try_clone`]). Not RT-safe (allocates).
    pub fn try_clone(&self) -> Option<Self> {
        let AppIo {
            capture: None,
            params: None,
            http: None,
            telemetry: None,
        } = &self.io
        else {
            return None;
        };
        Some(Self {
            params: self.params.clone(),
            axes: self.axes.clone(),
            io: AppIo::default(),
            // The same capacity: the cycle fills the row without allocating.
            row: {
                let mut row = Vec::with_capacity(self.row.capacity());
                row.extend_from_slice(&self.row);
                row
            },
            run_start: self.run_start,
            params_version: self.params_version,
            deadline_mono_s: self.deadline_mono_s,
            wake_latency_us: self.wake_latency_us,
            prev_wake_latency_ns: self.prev_wake_latency_ns,
            late_wake: self.late_wake,
            timing_gaps: self.timing_gaps,
            controller: self.controller.try_clone()?,
            command_kind: self.command_kind,
            schedule: Default::default(),
            inputs: self.inputs,
            commands: self.commands,
            controller_running: self.controller_running,
            controller_fault: self.controller_fault,
            pending_fault: self.pending_fault,
            controller_overruns: self.controller_overruns,
            controller_step: self.controller_step.clone(),
            ctrl_values: self.ctrl_values,
            ctrl_capture: self.ctrl_capture,
            ctrl_http: self.ctrl_http,
            flush_ticket: None,
        })
    }

    /// The signals the controller in the cycle publishes (at most
    /// [`crate::registry::MAX_CONTROLLER_SIGNALS`] are carried).
    pub fn controller_signals(&self) -> &[crate::registry::ControllerSignal] {
        let s = self.controller.signals();
        &s[..s.len().min(crate::registry::MAX_CONTROLLER_SIGNALS)]
    }

    /// Wires the capture after construction (its header then knows the controller's
    /// signals, [`capture_header_with`]); from now on each row ends with them. Allocates;
    /// call before the cycle starts.
    pub fn attach_capture(&mut self, sink: CaptureSink) {
        self.ctrl_capture = self.controller_signals().len();
        // cycle, t_s, sync, running, the axes, params_version, deadline, wake, 3 raw sensor.
        self.row =
            Vec::with_capacity(10 + self.axes.len() * AXIS_SIGNALS.len() + self.ctrl_capture);
        self.io.capture = Some(sink);
    }

    /// The HTTP sample carries this many controller signals (as announced when the server
    /// started: [`controller_http_signals`]); missing values are 0. Before the cycle.
    pub fn set_http_controller_signals(&mut self, n: usize) {
        self.ctrl_http = n.min(crate::registry::MAX_CONTROLLER_SIGNALS);
    }

    /// Name of the controller in the cycle.
    pub fn controller_name(&self) -> &'static str {
        self.controller.name()
    }

    /// What the controller in the cycle commands: the master's mode of operation and RPDO
    /// mapping follow it ([`crate::master_config`]).
    pub fn command_kind(&self) -> CommandKind {
        self.command_kind
    }

    /// The fault that stopped the run, if a controller fault did.
    pub fn controller_fault(&self) -> Option<ControllerFault> {
        self.controller_fault
    }

    /// Durations of the controller's steps.
    pub fn controller_step_times(&self) -> &rig_rt::stats::LatencyHistogram {
        &self.controller_step
    }

    /// Builds the application wired to `io` for a run: the capture, the HTTP sample sink, the
    /// published counters and the online parameters. The parameter channel starts here
    /// ([`ParamsCycleEnd::start`]: from now on stopped-only parameters are read-only) and its
    /// snapshot in force is applied, so that [`RigApp::params`] is what the master is to be
    /// configured from; a `controller` edited before (it is stopped-only) is built here.
    /// Allocates; call before the cycle starts.
    pub fn wired(
        params: AppParams,
        axes: usize,
        controller: Box<dyn Controller>,
        io: AppIo,
    ) -> Result<Self, AppError> {
        let AppIo {
            capture,
            params: link,
            http,
            telemetry,
        } = io;
        let mut app = Self::with_controller(params, axes, capture, controller)?;
        app.io.http = http;
        app.io.telemetry = telemetry;
        if let Some(link) = link {
            app.start_params(link)?;
        }
        Ok(app)
    }

    // Starts the parameter channel and applies the snapshot in force (see `wired`).
    fn start_params(&mut self, mut link: ParamsLink) -> Result<(), AppError> {
        link.cycle_end.start(&mut link.current);
        self.params_version = link.cycle_end.applied_version();
        let before = self.params.controller;
        let r = self.apply_params(&link.current);
        let wanted = self.params.controller;
        self.io.params = Some(link);
        r?;
        if wanted != before {
            if wanted == ControllerChoice::Fmu || before == ControllerChoice::Fmu {
                return Err(ControllerError::Config(format!(
                    "controller {} -> {}: an FMU controller is chosen with --controller-fmu",
                    before.name(),
                    wanted.name()
                ))
                .into());
            }
            self.controller = crate::controller::builtin(
                wanted,
                &ControllerConfig {
                    axes: self.axes.len(),
                    period_s: self.params.period_s,
                    params: &self.params,
                },
            )?;
            self.command_kind = self.controller.command_kind();
        }
        Ok(())
    }

    /// Applies a parameter snapshot: gains, reference, friction model and compensation flags in
    /// place; a change of `observer_g`, `discretization`, `ktn` or `jn` rebuilds the observers
    /// (their state restarts as at the first sample); so does a change of the Kalman noise
    /// figures for the Kalman observer (its Riccati iteration: allocation-free, about 2 000
    /// iterations and under 0.1 ms at the schema's lowest bandwidth, 1 Hz). The period is not changed. If the new
    /// observers cannot be built (the schema's ranges rule that out) they keep their old
    /// configuration and the error is returned. RT-safe: no allocation (the reference list
    /// keeps its length; observers are plain values built on the stack).
    pub fn apply_params(&mut self, p: &AppParams) -> Result<(), rig_estimation::EstimationError> {
        let old = &self.params;
        let rebuild = p.observer_g != old.observer_g
            || p.discretization != old.discretization
            || p.nominal.ktn != old.nominal.ktn
            || p.nominal.jn != old.nominal.jn;
        let rebuild_kalman = rebuild || p.kalman != old.kalman;
        self.params.assign(p);
        // Built on the stack (the Riccati iteration is allocation-free but not short: only on
        // a change of its inputs).
        let kalman = if rebuild_kalman {
            Some(make_kalman(&self.params)?)
        } else {
            None
        };
        let rebuilt = if rebuild {
            Some((make_estimator(&self.params)?, make_momentum(&self.params)?))
        } else {
            None
        };
        if let Err(f) = self.controller.apply_params(&self.params) {
            self.pending_fault.get_or_insert(f);
        }
        for a in self.axes.iter_mut() {
            if let Some((est, mom)) = rebuilt.as_ref() {
                a.estimator = est.clone();
                a.momentum = mom.clone();
            } else {
                a.estimator.set_model(self.params.friction);
                a.estimator.set_compensation(
                    self.params.compensate_friction,
                    self.params.compensate_gravity,
                );
            }
            match kalman.as_ref() {
                Some(k) => a.kalman = k.clone(),
                None => a.kalman.set_friction(self.params.friction),
            }
            // The adaptation starts from the identified model again when it or the nominal
            // model changes; λ and the threshold apply in place.
            if rebuild || *a.adapter.base() != self.params.friction {
                a.adapter.set_base(self.params.friction);
                a.adapter.set_params(adapt_params(&self.params))?;
            } else {
                a.adapter.set_tuning(
                    self.params.adapt.forgetting,
                    self.params.adapt.excitation_rad_s,
                )?;
                a.adapter
                    .set_reversal_pairs(self.params.adapt.reversal_pairs);
            }
            if let Some(k) = kalman.as_ref() {
                a.kalman_adaptive = k.clone();
            }
            let e = a.adapter.estimate();
            a.kalman_adaptive
                .set_kt_scale(e.kt / self.params.nominal.ktn);
            a.kalman_adaptive.set_friction(e.friction);
        }
        Ok(())
    }

    /// Sets the parameter changes at exact cycles ([`crate::schedule`]). Call before the cycle.
    pub fn set_schedule(&mut self, schedule: crate::schedule::ParamSchedule) {
        self.schedule = schedule;
    }

    // At the cycle boundary: swap in a pending snapshot and apply it. RT-safe.
    fn apply_pending(&mut self, cycle: u64, t_s: f64) {
        // Out of `self` while `apply_params` borrows it; an empty schedule does not allocate.
        let mut schedule = std::mem::take(&mut self.schedule);
        if let Some(p) = schedule.due(cycle) {
            let _ = self.apply_params(p);
        }
        self.schedule = schedule;
        // Out of `io` while `apply_params` borrows all of `self`; put back below.
        let Some(mut link) = self.io.params.take() else {
            return;
        };
        if let Some(applied) = link.cycle_end.apply_pending(&mut link.current, cycle, t_s) {
            let ok = self.apply_params(&link.current).is_ok();
            self.params_version = applied.version;
            if let Some(t) = self.io.telemetry.as_ref() {
                t.common.note_params_applied(applied.version, cycle, ok);
            }
        }
        self.io.params = Some(link);
    }

    /// The parameters in force.
    pub fn params(&self) -> &AppParams {
        &self.params
    }

    /// Signals of axis `axis` from the last cycle.
    pub fn signals(&self, axis: usize) -> Option<AxisSignals> {
        self.axes.get(axis).map(|a| a.signals)
    }

    /// How each axis started (`None` for an axis that never ran).
    pub fn starts(&self) -> Vec<Option<AxisStart>> {
        self.axes.iter().map(|a| a.start).collect()
    }

    /// RMS and max |error| (rad) and sample count of the position tracking per axis.
    pub fn tracking(&self) -> Vec<(f64, f64, u64)> {
        self.axes
            .iter()
            .map(|a| {
                let rms = if a.samples > 0 {
                    (a.err_sq / a.samples as f64).sqrt()
                } else {
                    0.0
                };
                (rms, a.err_max, a.samples)
            })
            .collect()
    }
}

impl crate::runner::CycleApp for RigApp {
    /// Ends what [`RigApp::wired`] connected: the parameter channel is marked stopped (later
    /// patches apply at once), the capture and HTTP sinks are released so that their writers
    /// can finish, a controller still running is stopped.
    fn stop(&mut self, _master: &mut Master) {
        if let Some(l) = self.io.params.as_mut() {
            l.cycle_end.stop();
        }
        self.io.capture = None;
        self.io.http = None;
        if self.controller_running {
            self.controller.stop();
            self.controller_running = false;
        }
    }

    fn request_flush(&mut self) {
        self.flush_ticket = self.io.capture.as_ref().map(CaptureSink::request_flush);
    }

    fn flushed(&self) -> bool {
        match (&self.io.capture, self.flush_ticket) {
            (Some(sink), Some(t)) => sink.flushed(t),
            _ => true,
        }
    }

    fn cycle_timing(&mut self, deadline_ns: u64, wake_latency_ns: u64) {
        self.deadline_mono_s = deadline_ns as f64 * 1e-9;
        self.wake_latency_us = wake_latency_ns as f64 * 1e-3;
        // The plant samples at our SYNC: the interval since the last sample is the period
        // plus the change in wake latency. More than half a period off is a gap.
        let half_period_ns = (self.params.period_s * 0.5e9) as u64;
        self.late_wake = wake_latency_ns.abs_diff(self.prev_wake_latency_ns) > half_period_ns;
        if self.late_wake {
            self.timing_gaps += 1;
        }
        self.prev_wake_latency_ns = wake_latency_ns;
    }

    fn step(&mut self, cycle: u64, t_s: f64, master: &mut Master) {
        // The cycle boundary: a new snapshot is in force from this cycle's computation on,
        // so this cycle's capture row already shows it.
        self.apply_pending(cycle, t_s);
        let mut running = master.phase() == Phase::Run;
        if running && self.run_start.is_none() {
            self.run_start = Some(cycle);
            for a in self.axes.iter_mut() {
                a.velocity.reset();
                a.estimator.reset();
                a.momentum.reset();
                a.kalman.reset();
                a.adapter.reset();
                a.kalman_adaptive.reset();
                a.dither.reset();
                a.static_mean.reset();
            }
        }
        let t_run = self.run_start.map_or(0.0, |k0| {
            (cycle.saturating_sub(k0)) as f64 * self.params.period_s
        });
        let (sensor, _) = master.sensor_force();
        let p = &self.params;
        let n = p.nominal.gear_ratio;
        let lever = p.nominal.lever_m;
        let n_axes = self.axes.len();
        // First the measurements and estimates of every axis, then one controller call, then
        // the commands.
        for (i, a) in self.axes.iter_mut().enumerate() {
            let input = &mut self.inputs[i];
            input.fresh = false;
            input.restarted = false;
            let Some(fb) = master.axis_feedback(i) else {
                continue;
            };
            let theta = fb.motor_angle_rad / n;
            // Never resume from stale state: without this cycle's feedback hold the last
            // command (rate-limited) and step nothing; after a gap, restart the observers and
            // the velocity estimates so a position jump never reads as a velocity.
            if !fb.fresh || self.late_wake {
                a.gap = true;
            }
            if !fb.fresh {
                let hold = if running { a.last_motor_cmd } else { 0.0 };
                let commanded = if self.command_kind == CommandKind::Torque {
                    master.set_motor_torque(i, hold) * n
                } else {
                    // Blind: the position held (no velocity feed-forward), the velocity ramped
                    // to rest, the torque feed-forward held.
                    let dv = p.safety.velocity_rate_limit * p.period_s;
                    if let (true, Some((pos, vel))) = (running, a.last_motion) {
                        let vel = match self.command_kind {
                            CommandKind::Velocity { .. } => vel - vel.clamp(-dv, dv),
                            _ => 0.0,
                        };
                        a.last_motion = Some((pos, vel));
                        master.set_command(i, pos * n, vel * n);
                    }
                    master.set_offsets(i, 0.0, hold) * n
                };
                a.last_motor_cmd = commanded / n;
                a.signals.torque_cmd = commanded;
                a.signals.fresh = 0.0;
                a.signals.feedback_age = f64::from(fb.age_cycles);
                a.signals.statusword = f64::from(fb.statusword);
                continue;
            }
            if a.gap {
                a.gap = false;
                a.estimator.reset();
                a.momentum.reset();
                a.kalman.reset();
                a.adapter.restart();
                a.kalman_adaptive.reset();
                a.static_mean.reset();
                a.last_theta = None;
                a.velocity.restart();
                input.restarted = true;
            }
            let est = a.estimator.step(fb.current_a, fb.motor_angle_rad);
            // Momentum observer: torque applied over the last period, backward-difference velocity.
            let theta_d = a.last_theta.map_or(0.0, |prev| (theta - prev) / p.period_s);
            a.last_theta = Some(theta);
            let tau_motor_joint = n * p.nominal.ktn * fb.current_a;
            let r = a
                .momentum
                .step(tau_motor_joint, theta_d, est.tau_friction, est.tau_gravity);
            let kal = a.kalman.step(fb.current_a, fb.motor_angle_rad);
            let f_kalman = kal.force;
            // The adaptation regresses on the Kalman observer's velocity; its model feeds the
            // second Kalman observer from this sample on.
            if p.adapt.enabled {
                let e = a.adapter.step(fb.current_a, theta, kal.velocity);
                a.kalman_adaptive.set_kt_scale(e.kt / p.nominal.ktn);
                a.kalman_adaptive.set_friction(e.friction);
            }
            let adapted = a.adapter.estimate();
            let f_adaptive = a
                .kalman_adaptive
                .step(fb.current_a, fb.motor_angle_rad)
                .force;
            let f_static = a
                .static_mean
                .step(f_kalman, p.dither.period_samples(p.period_s));
            let reference = p
                .references
                .get(i)
                .copied()
                .unwrap_or(Reference::Hold { theta: 0.0 });
            // The bumpless start: from this axis's first fresh run-phase cycle the reference
            // is blended from the measured pose (at rest) into the trajectory.
            // Holding torque: the drive torque that balances the gravity model's load
            // torque (load convention, `J theta'' = tau_motor - tau_g`).
            let hold_torque = crate::control::holding_torque(p.friction.gravity_amplitude, theta);
            let mut start_blend = 0.0;
            let (theta_ref, omega_ref) = if running {
                let (r, rv) = reference.at(t_run);
                let st = match a.start {
                    Some(st) => st,
                    None => {
                        let st = AxisStart {
                            t0_s: t_run,
                            theta0_rad: theta,
                            reference0_rad: r,
                            offset_rad: theta - r,
                            hold_torque_nm: hold_torque,
                            dwell_s: p.start.dwell_s.max(0.0),
                            blend_s: p.start.blend_for(
                                &reference,
                                theta,
                                t_run + p.start.dwell_s.max(0.0),
                            ),
                            ..AxisStart::default()
                        };
                        a.start = Some(st);
                        st
                    }
                };
                let t = t_run - st.t0_s - st.dwell_s;
                if t < 0.0 {
                    start_blend = 1.0;
                    (st.theta0_rad, 0.0)
                } else if t < st.blend_s {
                    let tau = t / st.blend_s;
                    start_blend = 1.0 - smoothstep5(tau).0;
                    blend_point(st.theta0_rad, r, rv, tau, st.blend_s)
                } else {
                    (r, rv)
                }
            } else {
                (theta, 0.0)
            };
            // The dither runs only while the reference holds still (a commanded standstill).
            a.dither_torque = a
                .dither
                .step(&p.dither, running && omega_ref == 0.0, p.period_s);
            let omega = if running {
                a.velocity
                    .step(theta, p.gains.velocity_filter_hz, p.period_s)
            } else {
                a.velocity.reset();
                0.0
            };
            let f_dob = (est.tau_dis_joint - est.tau_gravity) / lever;
            let f_momentum = r / lever;
            let f_est = match p.estimator {
                EstimatorChoice::Rtob => est.force,
                EstimatorChoice::Dob => f_dob,
                EstimatorChoice::Momentum => f_momentum,
                EstimatorChoice::Kalman => f_kalman,
            };
            let f_sensor = sensor.get(i).copied().unwrap_or(0.0);
            *input = AxisInput {
                fresh: true,
                restarted: input.restarted,
                theta,
                omega,
                current_a: fb.current_a,
                f_est,
                f_dob,
                f_rtob: est.rtob_force,
                f_momentum,
                f_kalman,
                f_sensor,
                theta_ref,
                omega_ref,
                hold_torque,
                start_blend,
            };
            a.signals = AxisSignals {
                theta_ref,
                theta,
                omega,
                current_a: fb.current_a,
                torque_cmd: a.signals.torque_cmd,
                f_dob,
                f_dob_friction: est.rtob_force,
                f_momentum,
                f_kalman,
                f_sensor,
                statusword: f64::from(fb.statusword),
                fresh: 1.0,
                feedback_age: f64::from(fb.age_cycles),
                f_est,
                tau_dis: est.tau_dis_joint,
                f_static,
                dither_nm: a.dither_torque,
                f_adaptive,
                kt_adaptive: adapted.kt,
                fc_pos_adaptive: adapted.friction.fc_pos,
                fc_neg_adaptive: adapted.friction.fc_neg,
                b_pos_adaptive: adapted.friction.b_pos,
                b_neg_adaptive: adapted.friction.b_neg,
                adapt_active: if adapted.active && p.adapt.enabled {
                    1.0
                } else {
                    0.0
                },
            };
        }

        // The controller: started at the first run-phase cycle, stopped when the run ends.
        // A fault stops the run (controlled stop): no command from this cycle reaches a drive.
        for c in self.commands.iter_mut() {
            *c = AxisCommand::default();
        }
        if running {
            let input = CycleInput {
                cycle,
                t_run,
                dt: p.period_s,
                lever_m: lever,
                axes: &self.inputs[..n_axes],
            };
            if !self.controller_running {
                self.controller.start(&input);
                self.controller_running = true;
            }
            let t0 = std::time::Instant::now();
            let mut result = match self.pending_fault.take() {
                Some(f) => Err(f),
                None => self.controller.step(&input, &mut self.commands[..n_axes]),
            };
            let step_ns = u64::try_from(t0.elapsed().as_nanos()).unwrap_or(u64::MAX);
            self.controller_step.record(step_ns);
            let budget_ns = u64::from(p.controller_budget_us) * 1_000;
            if budget_ns > 0 && step_ns > budget_ns {
                self.controller_overruns += 1;
                if self.controller_overruns >= p.controller_max_overruns.max(1) && result.is_ok() {
                    result = Err(ControllerFault::Overrun {
                        step_us: step_ns / 1_000,
                        budget_us: u64::from(p.controller_budget_us),
                        count: self.controller_overruns,
                    });
                }
            } else {
                self.controller_overruns = 0;
            }
            if result.is_ok() {
                for (i, c) in self.commands[..n_axes].iter().enumerate() {
                    if self.inputs[i].fresh && !c.is_finite() {
                        result = Err(ControllerFault::NonFinite { axis: i });
                        break;
                    }
                    if self.inputs[i].fresh && !c.is_kind(self.command_kind) {
                        result = Err(ControllerFault::WrongKind { axis: i });
                        break;
                    }
                }
            }
            if result.is_ok() {
                let n = self.controller_signals().len();
                self.controller.read_signals(&mut self.ctrl_values[..n]);
            }
            if let Err(f) = result {
                self.controller_fault.get_or_insert(f);
                master.stop(
                    crate::master::StopReason::ControllerFault,
                    (t_s * 1e6).round() as u64,
                );
                running = false;
            }
        }
        if !running && self.controller_running {
            self.controller.stop();
            self.controller_running = false;
        }

        for (i, a) in self.axes.iter_mut().enumerate() {
            let input = &self.inputs[i];
            if !input.fresh {
                continue;
            }
            // The torque command, or the torque feed-forward of a position / velocity one:
            // the same envelope and rate limit apply.
            let torque = match self.commands[i] {
                AxisCommand::Torque(t) => t,
                AxisCommand::Position { torque_ff, .. }
                | AxisCommand::Velocity { torque_ff, .. } => torque_ff,
            };
            // The standstill dither (0 unless asked) is part of the command the envelope bounds.
            let torque = if running {
                torque + a.dither_torque
            } else {
                torque
            };
            let hold = input.hold_torque;
            // The start envelope around whatever controller runs (a safety net: the blend
            // and the integrator preset start bumpless): the command stays within the holding
            // torque +- `start_torque_margin` for `start_torque_hold_s`, then opens fast.
            let half = a.start.map_or(f64::INFINITY, |st| {
                p.start.envelope_half_width(t_run - st.t0_s)
            });
            let in_envelope = running && half < p.gains.torque_limit.abs() && hold.is_finite();
            let torque = if in_envelope {
                let c = torque.clamp(hold - half, hold + half);
                if c != torque {
                    if let Some(st) = a.start.as_mut() {
                        st.envelope_clipped_cycles += 1;
                    }
                }
                c
            } else if running {
                torque
            } else if self.run_start.is_none() && master.phase() == Phase::Enable {
                // Enabling: hold the arm where the brakes left it.
                hold
            } else {
                0.0
            };
            // Torque rate limit at the motor (N·m per ms).
            let max_step = p.safety.torque_rate_limit * p.period_s * 1e3;
            let wanted = torque / n;
            let limited = if running {
                wanted.clamp(a.last_motor_cmd - max_step, a.last_motor_cmd + max_step)
            } else {
                wanted
            };
            let commanded = if self.command_kind == CommandKind::Torque {
                master.set_motor_torque(i, limited) * n
            } else {
                let vff = motion_command(i, a, self.commands[i], input, running, p, master);
                master.set_offsets(i, vff * n, limited) * n
            };
            a.last_motor_cmd = commanded / n;
            a.last_motor_torque = commanded;
            a.signals.torque_cmd = commanded;
            if in_envelope {
                if let Some(st) = a.start.as_mut() {
                    st.max_torque_above_hold_nm =
                        st.max_torque_above_hold_nm.max((commanded - hold).abs());
                }
            }
            if running {
                let e = input.theta_ref - input.theta;
                a.err_sq += e * e;
                a.err_max = a.err_max.max(e.abs());
                a.samples += 1;
            }
        }
        if let Some(sink) = self.io.capture.as_mut() {
            self.row.clear();
            self.row.push(cycle as f64);
            self.row.push(t_s);
            self.row.push(f64::from(master.sync_counter()));
            self.row.push(if running { 1.0 } else { 0.0 });
            for a in &self.axes {
                self.row.extend_from_slice(&a.signals.values());
            }
            self.row.push(self.params_version as f64);
            self.row.push(self.deadline_mono_s);
            self.row.push(self.wake_latency_us);
            for raw in master.sensor_raw() {
                self.row.push(f64::from(raw));
            }
            self.row
                .extend_from_slice(&self.ctrl_values[..self.ctrl_capture]);
            sink.push(&self.row);
        }
        if let Some(sink) = self.io.http.as_mut() {
            // A fixed array: no allocation on the cycle.
            let mut vals = [0.0f64; MAX_HTTP_VALUES];
            vals[0] = if running { 1.0 } else { 0.0 };
            vals[1] = self.params_version as f64;
            let mut n = 2;
            for a in self.axes.iter().take(3) {
                for v in a.signals.http_values() {
                    vals[n] = v;
                    n += 1;
                }
            }
            for v in &self.ctrl_values[..self.ctrl_http] {
                vals[n] = *v;
                n += 1;
            }
            // A full ring drops the sample and counts it; the cycle never waits.
            let _ = sink.push(cycle, t_s, &vals[..n]);
        }
    }
}

/// The position / velocity command of axis `i` through the step and rate limits (joint
/// units; the first of a run starts from the measured angle, at rest), sent to the master;
/// returns the velocity feed-forward (rad/s) for 0x60B1. Nothing while not running (the
/// master then holds where the drive is). RT-safe.
fn motion_command(
    i: usize,
    a: &mut AxisApp,
    cmd: AxisCommand,
    input: &AxisInput,
    running: bool,
    p: &AppParams,
    master: &mut Master,
) -> f64 {
    if !running {
        a.last_motion = None;
        return 0.0;
    }
    let n = p.nominal.gear_ratio;
    let (pos0, vel0) = a.last_motion.unwrap_or((input.theta, 0.0));
    let dp = p.safety.position_rate_limit.abs() * p.period_s;
    let dv = p.safety.velocity_rate_limit.abs() * p.period_s;
    match cmd {
        AxisCommand::Position {
            position,
            velocity_ff,
            ..
        } => {
            let pos = position.clamp(pos0 - dp, pos0 + dp);
            // The feed-forward is a velocity of the position: while the step limit holds the
            // position back, the limited motion's own velocity; never faster than the limit.
            let vmax = p.safety.position_rate_limit.abs();
            let wanted = if pos != position && p.period_s > 0.0 {
                (pos - pos0) / p.period_s
            } else {
                velocity_ff
            };
            let vff = wanted.clamp(vel0 - dv, vel0 + dv).clamp(-vmax, vmax);
            a.last_motion = Some((pos, vff));
            master.set_command(i, pos * n, 0.0);
            vff
        }
        AxisCommand::Velocity { velocity, .. } => {
            let vel = velocity.clamp(vel0 - dv, vel0 + dv);
            a.last_motion = Some((input.theta, vel));
            master.set_command(i, input.theta * n, vel * n);
            0.0
        }
        // Another kind stopped the run (`ControllerFault::WrongKind`): hold.
        _ => {
            master.set_command(i, pos0 * n, 0.0);
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::ControllerChoice;

    /// The default envelope starts at hold +- 1.5 N·m and frees the default 100 N·m torque
    /// limit within 0.5 s of the start; a 0.1 rad offset blends in about 1 s.
    #[test]
    fn the_default_start_envelope_is_short() {
        let s = StartParams::default();
        assert_eq!(s.envelope_half_width(0.0), 1.5);
        assert!((s.envelope_half_width(0.1) - 21.5).abs() < 1e-9);
        assert!(s.envelope_half_width(0.5) >= AppParams::default().gains.torque_limit);
        let t = s.blend_s(0.1);
        assert!((1.0..1.1).contains(&t), "{t}");
        assert_eq!(s.dwell_s, 0.5);
        assert!(1.875 * 0.1 / t <= s.velocity + 1e-12);
    }

    /// On a 1 ms grid, the blend from rest into the default sine, one 3x as fast and the
    /// friction test's (0.3 rad, 4 s: 0.47 rad/s) keeps the reference within
    /// [`StartParams::blend_bounds`] (the start limits for the default sine), from any start
    /// pose in the range, and ends within 12 s (10.3 s from -0.4 rad into the default sine at
    /// 0.18 rad/s). The offset alone sized a start from 0 too short.
    #[test]
    fn the_blend_into_a_moving_trajectory_keeps_the_start_limits() {
        let s = StartParams::default();
        let default_sine = AppParams::default().references[0];
        let sine = |amplitude, period_s| Reference::Sine {
            amplitude,
            period_s,
            hold_after_s: f64::INFINITY,
        };
        for reference in [default_sine, sine(0.25, 6.0), sine(0.3, 4.0)] {
            let t_b = s.dwell_s;
            let first_guess = s.blend_s(reference.at(t_b).0);
            if reference == default_sine {
                let (v, _) = WindowPeaks::of(&reference, 0.0, t_b, first_guess).blend;
                assert!(v > 0.24, "the offset-sized blend was too fast: {v}");
            }
            for k in -8..=8 {
                let theta0 = 0.05 * f64::from(k);
                let t_blend = s.blend_for(&reference, theta0, t_b);
                assert!(t_blend < 12.0, "from {theta0}: a {t_blend} s blend");
                let (v_max, a_max) = s.blend_bounds(&reference, t_b, t_blend);
                let dt = 1e-3;
                let steps = (t_blend / dt).floor() as usize;
                let mut prev: Option<(f64, f64)> = None;
                for i in 0..=steps {
                    let tau = i as f64 * dt / t_blend;
                    let (r, rv) = reference.at(t_b + tau * t_blend);
                    let (theta, v) = blend_point(theta0, r, rv, tau, t_blend);
                    assert!(
                        v.abs() <= v_max * 1.01,
                        "from {theta0}: {v} rad/s at {tau} of {t_blend} s"
                    );
                    if let Some((pt, pv)) = prev {
                        let a = (v - pv) / dt;
                        assert!(
                            a.abs() <= a_max * 1.05,
                            "from {theta0}: {a} rad/s² at {tau} of {t_blend} s"
                        );
                        // The velocity is the position's own derivative.
                        assert!(((theta - pt) / dt - v).abs() < 0.01, "{theta} {pt} {v}");
                    }
                    prev = Some((theta, v));
                }
                let (r_end, _) = reference.at(t_b + t_blend);
                let (theta_end, _) = blend_point(theta0, r_end, 0.0, 1.0, t_blend);
                assert!(
                    (theta_end - r_end).abs() < 1e-12,
                    "the blend ends on the trajectory"
                );
                if reference == default_sine {
                    // The default sine (at most 0.079 rad/s) never lifts the bound.
                    assert_eq!(v_max, s.velocity);
                }
            }
        }
    }

    #[test]
    fn an_unwired_app_copies_and_a_wired_one_does_not() {
        for choice in [
            ControllerChoice::Cascade,
            ControllerChoice::Impedance,
            ControllerChoice::Admittance,
        ] {
            let params = AppParams {
                controller: choice,
                ..AppParams::default()
            };
            let app = RigApp::new(params, 2, None).unwrap();
            let copy = app.try_clone().expect("a built-in controller copies");
            assert_eq!(copy.controller_name(), app.controller_name());
        }
        let app = RigApp::new(AppParams::default(), 2, None).unwrap();
        let wired = RigApp::wired(
            AppParams::default(),
            2,
            app.controller.try_clone().unwrap(),
            AppIo {
                telemetry: Some(Arc::new(CycleTelemetry::new())),
                ..AppIo::default()
            },
        )
        .unwrap();
        assert!(
            wired.try_clone().is_none(),
            "a copy would share the counters"
        );
    }
}
