//! Sensorless force estimation for the rig: disturbance observer (DOB), reaction torque
//! observer (RTOB), generalized-momentum observer, friction/gravity identification and the
//! evaluation metrics. Pure `f64` math, no I/O.
//!
//! Conventions (per axis, see the estimator brief): joint angle `theta`, motor angle
//! `theta_m = N * theta`, load convention
//! `J * theta_dd = N * Kt * I - tau_f(theta_d) - tau_g(theta) - tau_int`,
//! so a positive load torque (`tau_int > 0`, opposing positive motion) gives a positive
//! estimate. Gravity is `tau_g = -G * sin(theta)`.
//!
//! The per-cycle types ([`LowPass`], [`Dob`], [`ForceEstimator`], [`MomentumObserver`],
//! [`KalmanObserver`], [`FrictionAdapter`], [`Dither`], [`PeriodMean`], [`FrictionModel`] evaluation) are RT-safe: no allocation, no locks, no panics. The
//! offline parts ([`identify`], [`metrics`], JSON I/O) allocate.

mod adaptive;
mod dither;
mod dob;
mod force;
mod friction;
mod identify;
mod kalman;
mod lowpass;
pub mod metrics;
mod momentum;

pub use adaptive::{AdaptEstimate, AdaptParams, FrictionAdapter, ADAPT_PARAMS, MAX_WINDOW_SAMPLES};
pub use dither::{Dither, DitherParams, PeriodMean, MAX_PERIOD_SAMPLES};
pub use dob::{Dob, DobParams};
pub use force::{force, rtob_torque, ForceEstimate, ForceEstimator, ForceEstimatorParams};
pub use friction::{sigmoid, FrictionModel, DEFAULT_K_CAP};
pub use identify::{identify, identify_with, FrictionFit, IdentifyOptions, KFitMode, SweepPoint};
pub use kalman::{KalmanEstimate, KalmanModel, KalmanNoise, KalmanObserver, KalmanParams};
pub use lowpass::{Discretization, LowPass};
pub use momentum::MomentumObserver;

/// Errors of this crate. The per-cycle paths never return errors; only constructors,
/// identification, metrics and model-file parsing do.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimationError {
    /// A parameter is out of range (not finite, not positive, ...).
    #[error("invalid parameter: {0}")]
    InvalidParameter(&'static str),
    /// An input sample is NaN or infinite.
    #[error("non-finite input at index {index}")]
    NonFinite {
        /// Index of the offending sample.
        index: usize,
    },
    /// Too few usable points on one velocity branch for the fit.
    #[error("too few points on the {branch} branch: {got}, need at least {need}")]
    TooFewPoints {
        /// "positive" or "negative".
        branch: &'static str,
        /// Points found.
        got: usize,
        /// Points needed.
        need: usize,
    },
    /// The least-squares matrix is (numerically) rank deficient.
    #[error("singular least-squares problem: {0}")]
    Singular(&'static str),
    /// Two series that must have the same length do not.
    #[error("length mismatch: expected {expected}, got {got}")]
    LengthMismatch {
        /// Length of the first series.
        expected: usize,
        /// Length of the other series.
        got: usize,
    },
    /// Nothing to compute on (empty input, empty mask, no valid plateau).
    #[error("no data: {0}")]
    NoData(&'static str),
    /// A friction model file could not be parsed.
    #[error("friction model JSON: {0}")]
    Json(String),
}

#[cfg(test)]
pub(crate) mod sim {
    //! Exact kinematics for tests: piecewise-constant acceleration over each period.

    /// A rigid axis integrated exactly for a torque that is constant over each call.
    pub struct Axis {
        pub inertia: f64,
        pub theta: f64,
        pub omega: f64,
    }

    impl Axis {
        pub fn new(inertia: f64) -> Self {
            Self {
                inertia,
                theta: 0.0,
                omega: 0.0,
            }
        }

        /// Advances by `dt` with net torque `tau` constant over the interval.
        pub fn advance(&mut self, tau: f64, dt: f64) {
            let a = tau / self.inertia;
            self.theta += self.omega * dt + 0.5 * a * dt * dt;
            self.omega += a * dt;
        }
    }
}
