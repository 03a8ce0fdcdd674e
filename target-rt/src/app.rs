//! The application inside each cycle: per axis, the force estimators (DOB, RTOB, momentum
//! observer) and the joint controller; it also captures the signals and the tracking error.
//! Everything here is allocation-free after construction and RT-safe per cycle.

use rig_capture::CaptureSink;
use rig_estimation::{
    Discretization, DobParams, ForceEstimator, ForceEstimatorParams, FrictionModel,
    MomentumObserver,
};
use serde::{Deserialize, Serialize};

use crate::control::{ControlGains, JointController};
use crate::master::{Master, Phase};
use crate::reference::Reference;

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

/// Everything the cycle application is configured with.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AppParams {
    pub nominal: NominalAxis,
    pub gains: ControlGains,
    /// Observer cut-off g (rad/s), also the momentum observer gain K_O.
    pub observer_g: f64,
    pub discretization: Discretization,
    /// The friction + gravity model of the RTOB (identified or loaded).
    pub friction: FrictionModel,
    /// Reference of each axis.
    pub references: Vec<Reference>,
    /// Period (s).
    pub period_s: f64,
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
            references: vec![
                Reference::Sine {
                    amplitude: 0.25,
                    period_s: 20.0,
                    hold_after_s: f64::INFINITY,
                };
                2
            ],
            period_s: 1e-3,
        }
    }
}

/// Per-axis signals of one cycle (also what the capture writes).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AxisSignals {
    pub theta_ref: f64,
    pub theta: f64,
    pub omega: f64,
    pub current_a: f64,
    pub torque_cmd: f64,
    /// DOB with gravity compensation, no friction compensation (N).
    pub f_dob: f64,
    /// DOB with friction and gravity compensation: the RTOB (N).
    pub f_dob_friction: f64,
    /// Generalized-momentum observer with friction and gravity compensation (N).
    pub f_momentum: f64,
    /// Emulated force sensor (N).
    pub f_sensor: f64,
    pub statusword: f64,
    pub fresh: f64,
}

/// Signal names per axis, in capture order.
pub const AXIS_SIGNALS: [&str; 11] = [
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
];

impl AxisSignals {
    fn values(&self) -> [f64; 11] {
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
        ]
    }
}

/// Capture header for `axes` axes: `cycle,t_s,sync,phase,x.theta_ref,...`.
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
    h
}

struct AxisApp {
    controller: JointController,
    estimator: ForceEstimator,
    momentum: MomentumObserver,
    last_motor_torque: f64,
    last_theta: Option<f64>,
    signals: AxisSignals,
    err_sq: f64,
    err_max: f64,
    samples: u64,
}

/// The per-cycle application.
pub struct RigApp {
    params: AppParams,
    axes: Vec<AxisApp>,
    capture: Option<CaptureSink>,
    row: Vec<f64>,
    run_start: Option<u64>,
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
            compensate_friction: true,
            compensate_gravity: true,
        },
        p.friction,
    )
}

impl RigApp {
    /// Builds the application for `axes` axes (allocates; call before the cycle starts).
    pub fn new(
        params: AppParams,
        axes: usize,
        capture: Option<CaptureSink>,
    ) -> Result<Self, rig_estimation::EstimationError> {
        let mut list = Vec::with_capacity(axes);
        for _ in 0..axes {
            let j = params.nominal.jn * params.nominal.gear_ratio.powi(2);
            list.push(AxisApp {
                controller: JointController::default(),
                estimator: make_estimator(&params)?,
                momentum: MomentumObserver::new(j, params.observer_g, params.period_s)?,
                last_motor_torque: 0.0,
                last_theta: None,
                signals: AxisSignals::default(),
                err_sq: 0.0,
                err_max: 0.0,
                samples: 0,
            });
        }
        Ok(Self {
            row: Vec::with_capacity(4 + axes * AXIS_SIGNALS.len()),
            params,
            axes: list,
            capture,
            run_start: None,
        })
    }

    /// The parameters in force.
    pub fn params(&self) -> &AppParams {
        &self.params
    }

    /// Signals of axis `axis` from the last cycle.
    pub fn signals(&self, axis: usize) -> Option<AxisSignals> {
        self.axes.get(axis).map(|a| a.signals)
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

    /// Takes the capture sink back (to finish the writer).
    pub fn take_capture(&mut self) -> Option<CaptureSink> {
        self.capture.take()
    }

    /// Cycle index at which the run phase began.
    pub fn run_start(&self) -> Option<u64> {
        self.run_start
    }
}

impl crate::runner::CycleApp for RigApp {
    fn step(&mut self, cycle: u64, t_s: f64, master: &mut Master) {
        let running = master.phase() == Phase::Run;
        if running && self.run_start.is_none() {
            self.run_start = Some(cycle);
            for a in self.axes.iter_mut() {
                a.controller.reset();
                a.estimator.reset();
                a.momentum.reset();
            }
        }
        let t_run = self
            .run_start
            .map_or(0.0, |k0| (cycle.saturating_sub(k0)) as f64 * self.params.period_s);
        let (sensor, _) = master.sensor_force();
        let p = &self.params;
        let n = p.nominal.gear_ratio;
        let lever = p.nominal.lever_m;
        for (i, a) in self.axes.iter_mut().enumerate() {
            let Some(fb) = master.axis_feedback(i) else {
                continue;
            };
            let theta = fb.motor_angle_rad / n;
            let est = a.estimator.step(fb.current_a, fb.motor_angle_rad);
            // Momentum observer: torque applied over the last period, backward-difference velocity.
            let theta_d = a.last_theta.map_or(0.0, |prev| (theta - prev) / p.period_s);
            a.last_theta = Some(theta);
            let tau_motor_joint = n * p.nominal.ktn * fb.current_a;
            let r = a
                .momentum
                .step(tau_motor_joint, theta_d, est.tau_friction, est.tau_gravity);
            let reference = p.references.get(i).copied().unwrap_or(Reference::Hold { theta: 0.0 });
            let (theta_ref, omega_ref) = if running {
                reference.at(t_run)
            } else {
                (theta, 0.0)
            };
            let out = if running {
                a.controller.step(&p.gains, theta, theta_ref, omega_ref, p.period_s)
            } else {
                a.controller.reset();
                Default::default()
            };
            let commanded = master.set_motor_torque(i, out.torque / n) * n;
            a.last_motor_torque = commanded;
            if running {
                let e = theta_ref - theta;
                a.err_sq += e * e;
                a.err_max = a.err_max.max(e.abs());
                a.samples += 1;
            }
            a.signals = AxisSignals {
                theta_ref,
                theta,
                omega: out.velocity,
                current_a: fb.current_a,
                torque_cmd: commanded,
                f_dob: (est.tau_dis_joint - est.tau_gravity) / lever,
                f_dob_friction: est.rtob_force,
                f_momentum: r / lever,
                f_sensor: sensor.get(i).copied().unwrap_or(0.0),
                statusword: f64::from(fb.statusword),
                fresh: if fb.fresh { 1.0 } else { 0.0 },
            };
        }
        if let Some(sink) = self.capture.as_mut() {
            self.row.clear();
            self.row.push(cycle as f64);
            self.row.push(t_s);
            self.row.push(f64::from(master.sync_counter()));
            self.row.push(if running { 1.0 } else { 0.0 });
            for a in &self.axes {
                self.row.extend_from_slice(&a.signals.values());
            }
            sink.push(&self.row);
        }
    }
}
