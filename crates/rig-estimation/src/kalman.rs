//! Kalman-filter force observer: angle, velocity and the external torque as a random walk,
//! driven by the motor current, measured by the quantised encoder.

use nalgebra::{Matrix3, RowVector3, Vector3};

use crate::friction::FrictionModel;
use crate::EstimationError;

/// The figures the filter's tuning is derived from (nothing else is tuned by hand).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct KalmanNoise {
    /// Current measurement noise, A rms per sample (white), including the ADC quantum: it
    /// enters as a torque error `N Ktn σI` held over the period.
    pub current_noise_a: f64,
    /// Encoder increments per motor revolution: the joint-side quantum is
    /// `q = 2π / (counts · N)`, modelled as white measurement noise of variance `q²/12`.
    pub encoder_counts_per_rev: f64,
    /// Expected bandwidth of the external force, Hz. The force is a random walk (spectrum
    /// `qd/ω²`) whose intensity puts its crossover with the noise floor seen in torque terms
    /// at ωb = 2π f: `qd/ωb² = σ_τ² T + J² R T ωb⁴` (the current's white torque noise
    /// `σ_τ = N Ktn σI`, and the encoder noise of spectral density `R T` through `J s²`).
    /// With the encoder term alone this is the Butterworth bandwidth of the steady-state
    /// filter of the chain `θ̇ = ω, J ω̇ = −τd, τ̇d = w`.
    pub force_bandwidth_hz: f64,
}

impl KalmanNoise {
    /// The figures of this rig: 5 mA rms current noise plus the 12-bit/±6 A ADC quantum
    /// (`2.93 mA / √12`), 10 000 counts per revolution, forces up to 10 Hz (a person's arm
    /// and weights on a rope).
    pub fn rig_default() -> Self {
        Self {
            // √((5 mA)² + (12 A / 4096)² / 12), a literal so that schemas can use it as a
            // default (a test checks it).
            current_noise_a: 0.005_071_021_173_028_632,
            encoder_counts_per_rev: 10_000.0,
            force_bandwidth_hz: 10.0,
        }
    }
}

/// Parameters of a [`KalmanObserver`] (joint side unless noted).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct KalmanParams {
    /// Nominal torque constant Ktn, N·m/A (motor side).
    pub ktn: f64,
    /// Gear ratio N (θm = N θ).
    pub gear_ratio: f64,
    /// Nominal joint inertia J, kg·m² (`Jn N²`).
    pub j_joint: f64,
    /// Lever L from the joint axis to the force point, m.
    pub lever_m: f64,
    /// Sample period T, s.
    pub period_s: f64,
    /// The noise figures.
    pub noise: KalmanNoise,
}

impl KalmanParams {
    /// Checks that every value is finite and positive.
    pub fn validate(&self) -> Result<(), EstimationError> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        let n = &self.noise;
        for (v, what) in [
            (self.ktn, "ktn must be finite and > 0"),
            (self.gear_ratio, "gear_ratio must be finite and > 0"),
            (self.j_joint, "j_joint must be finite and > 0"),
            (self.lever_m, "lever_m must be finite and > 0"),
            (self.period_s, "period_s must be finite and > 0"),
            (n.current_noise_a, "current_noise_a must be finite and > 0"),
            (
                n.encoder_counts_per_rev,
                "encoder_counts_per_rev must be finite and > 0",
            ),
            (
                n.force_bandwidth_hz,
                "force_bandwidth_hz must be finite and > 0",
            ),
        ] {
            if !ok(v) {
                return Err(EstimationError::InvalidParameter(what));
            }
        }
        Ok(())
    }

    /// Joint-side encoder quantum, rad.
    pub fn angle_quantum(&self) -> f64 {
        std::f64::consts::TAU / (self.noise.encoder_counts_per_rev * self.gear_ratio)
    }
}

/// The discrete model and its steady-state gain (what [`KalmanObserver::new`] derives).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KalmanModel {
    /// State transition Φ of `x = [θ, ω, τd]` over one period (ZOH, exact).
    pub phi: Matrix3<f64>,
    /// Input vector Γ of the net model torque `u = N Ktn I − τf(ω) − τg(θ)`.
    pub gamma: Vector3<f64>,
    /// Process noise covariance Q per period.
    pub q: Matrix3<f64>,
    /// Measurement noise variance R = q²/12, rad².
    pub r: f64,
    /// Steady-state Kalman gain.
    pub gain: Vector3<f64>,
    /// Steady-state a-posteriori covariance.
    pub p: Matrix3<f64>,
    /// Riccati iterations until the gain settled.
    pub iterations: usize,
}

/// Most Riccati iterations [`KalmanModel::derive`] runs.
const MAX_RICCATI: usize = 200_000;

impl KalmanModel {
    /// Discretises the model and iterates the Riccati equation to the steady-state gain.
    /// Allocation-free (fixed-size matrices); bounded by 200 000 iterations of 3×3
    /// products (typically a few hundred).
    pub fn derive(p: &KalmanParams) -> Result<Self, EstimationError> {
        p.validate()?;
        let t = p.period_s;
        let c = -1.0 / p.j_joint; // ω̇ = (u − τd)/J
        let phi = Matrix3::new(1.0, t, c * t * t / 2.0, 0.0, 1.0, c * t, 0.0, 0.0, 1.0);
        let gamma = Vector3::new(t * t / (2.0 * p.j_joint), t / p.j_joint, 0.0);
        let quantum = p.angle_quantum();
        let r = quantum * quantum / 12.0;
        // Current noise: a torque error constant over the period, entering like the input.
        let sigma_tau = p.gear_ratio * p.ktn * p.noise.current_noise_a;
        // τd as a random walk crossing the noise floor at ωb (see
        // [`KalmanNoise::force_bandwidth_hz`]); R T is the measurement noise's spectral density.
        let wb = std::f64::consts::TAU * p.noise.force_bandwidth_hz;
        let qd = wb * wb * (sigma_tau * sigma_tau * t + p.j_joint.powi(2) * r * t * wb.powi(4));
        // Exact discretisation of white noise on the third state of the chain θ' = ω,
        // ω' = c τd, τd' = w.
        let (t2, t3, t4, t5) = (t * t, t * t * t, t.powi(4), t.powi(5));
        let q_rw = Matrix3::new(
            c * c * t5 / 20.0,
            c * c * t4 / 8.0,
            c * t3 / 6.0,
            c * c * t4 / 8.0,
            c * c * t3 / 3.0,
            c * t2 / 2.0,
            c * t3 / 6.0,
            c * t2 / 2.0,
            t,
        ) * qd;
        let q = q_rw + gamma * gamma.transpose() * sigma_tau * sigma_tau;
        let h = RowVector3::new(1.0, 0.0, 0.0);
        let mut post = Matrix3::from_diagonal(&Vector3::new(r, 1.0, qd));
        let mut gain = Vector3::zeros();
        let mut iterations = 0;
        for i in 1..=MAX_RICCATI {
            let prior = phi * post * phi.transpose() + q;
            let s = (h * prior * h.transpose())[(0, 0)] + r;
            let k = prior * h.transpose() / s;
            // Joseph form keeps P symmetric positive definite.
            let a = Matrix3::identity() - k * h;
            post = a * prior * a.transpose() + k * k.transpose() * r;
            let change = (k - gain).abs().max() / k.abs().max().max(f64::MIN_POSITIVE);
            gain = k;
            iterations = i;
            if change < 1e-13 && i > 10 {
                break;
            }
        }
        if !gain.iter().all(|v| v.is_finite()) {
            return Err(EstimationError::InvalidParameter(
                "noise figures give no finite Kalman gain",
            ));
        }
        Ok(Self {
            phi,
            gamma,
            q,
            r,
            gain,
            p: post,
            iterations,
        })
    }

    /// Predicted rms error of the torque estimate (N·m) if the noise were as modelled
    /// (quantisation as white noise): `√P₃₃`.
    pub fn predicted_torque_std(&self) -> f64 {
        self.p[(2, 2)].max(0.0).sqrt()
    }

    /// The closed-loop error matrix `(I − K H) Φ`: the estimation error evolves by it.
    pub fn error_dynamics(&self) -> Matrix3<f64> {
        let h = RowVector3::new(1.0, 0.0, 0.0);
        (Matrix3::identity() - self.gain * h) * self.phi
    }

    /// Predicted response of the torque estimate to a unit disturbance step with noise-free
    /// data: `out[j]` is the estimate `j` samples after the step (the step acts from the
    /// interval after sample 0). Offline helper (fills the slice).
    pub fn step_response(&self, out: &mut [f64]) {
        let a = self.error_dynamics();
        let mut e = Vector3::new(0.0, 0.0, 1.0);
        for (j, o) in out.iter_mut().enumerate() {
            if j > 0 {
                e = a * e;
            }
            *o = 1.0 - e[2];
        }
    }

    /// Samples after a disturbance step until the estimate first reaches 63.2 % of it
    /// (noise-free, from [`Self::step_response`]); `None` if not within 100 000 samples.
    pub fn time_constant_samples(&self) -> Option<usize> {
        let a = self.error_dynamics();
        let mut e = Vector3::new(0.0, 0.0, 1.0);
        for j in 1..100_000 {
            e = a * e;
            if 1.0 - e[2] >= 1.0 - (-1.0f64).exp() {
                return Some(j);
            }
        }
        None
    }
}

/// Everything one [`KalmanObserver::step`] returns (joint side).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct KalmanEstimate {
    /// Filtered joint angle, rad.
    pub theta: f64,
    /// Filtered joint velocity, rad/s.
    pub velocity: f64,
    /// External torque τd (load convention, friction and gravity models removed), N·m.
    pub tau_ext: f64,
    /// `tau_ext / L`, N.
    pub force: f64,
}

/// Steady-state Kalman force observer for one joint (load convention, joint side):
///
/// model `J θ̈ = N Ktn I − τf(θ̇) − τg(θ) − τd`, `τ̇d = w` (random walk), measurement
/// `y = θm / N` with quantisation noise `R = q²/12`;
///
/// predict `x⁻ = Φ x̂ + Γ (N Ktn I_k − τf(ω̂) − τg(θ̂))`, update `x̂ = x⁻ + K (y_k − θ⁻)`,
/// with Φ, Γ the exact ZOH discretisation and K the steady-state gain of the Riccati
/// equation for the stated noise figures ([`KalmanNoise`]). The friction and gravity models
/// enter as known inputs at the previous estimate (as in an EKF's prediction; their slope
/// is not used in the gain).
///
/// **Sample pairing** as for [`crate::Dob`]: the current applied over the period that just
/// ended goes with the position of this SYNC. **Start:** the first sample assumes rest and
/// steady state (`τ̂d = N Ktn I − τf(0) − τg(θ)`), like the other observers.
#[derive(Debug, Clone)]
pub struct KalmanObserver {
    params: KalmanParams,
    model: KalmanModel,
    friction: FrictionModel,
    /// Factor on Ktn in the drive torque (an adapted torque constant is `kt_scale · Ktn`).
    kt_scale: f64,
    started: bool,
    x: Vector3<f64>,
}

impl KalmanObserver {
    /// Builds the observer: validates, discretises, iterates the Riccati equation (see
    /// [`KalmanModel::derive`]: allocation-free but up to ~1 ms of arithmetic, so rebuild only
    /// when the parameters change).
    pub fn new(params: KalmanParams, friction: FrictionModel) -> Result<Self, EstimationError> {
        friction.validate()?;
        Ok(Self {
            model: KalmanModel::derive(&params)?,
            params,
            friction,
            kt_scale: 1.0,
            started: false,
            x: Vector3::zeros(),
        })
    }

    /// The parameters.
    pub fn params(&self) -> &KalmanParams {
        &self.params
    }

    /// The discrete model and gain in use.
    pub fn model(&self) -> &KalmanModel {
        &self.model
    }

    /// Swaps in a new (already validated) friction/gravity model. RT-safe.
    pub fn set_friction(&mut self, friction: FrictionModel) {
        self.friction = friction;
    }

    /// Scales Ktn in the drive torque (an adapted torque constant `c · Ktn`; the gain is not
    /// re-derived: its current-noise term moves by c², negligible for |c − 1| of a few
    /// 10 %). A non-finite or non-positive `c` is ignored. RT-safe.
    pub fn set_kt_scale(&mut self, c: f64) {
        if c.is_finite() && c > 0.0 {
            self.kt_scale = c;
        }
    }

    /// Forgets the state; the next sample starts afresh. RT-safe.
    pub fn reset(&mut self) {
        self.started = false;
        self.x = Vector3::zeros();
    }

    /// One sample: the current applied over the last period (A) and the motor angle of this
    /// SYNC (rad). A non-finite input is skipped and the last estimate returned. RT-safe (no
    /// allocation, fixed-size arithmetic).
    pub fn step(&mut self, current_a: f64, theta_m: f64) -> KalmanEstimate {
        if !(current_a.is_finite() && theta_m.is_finite()) {
            return self.estimate();
        }
        let p = &self.params;
        let y = theta_m / p.gear_ratio;
        let drive = p.gear_ratio * p.ktn * self.kt_scale * current_a;
        if !self.started {
            self.started = true;
            let tau = drive - self.friction.friction(0.0) - self.friction.gravity(y);
            self.x = Vector3::new(y, 0.0, tau);
            return self.estimate();
        }
        let u = drive - self.friction.friction(self.x[1]) - self.friction.gravity(self.x[0]);
        let prior = self.model.phi * self.x + self.model.gamma * u;
        let innovation = y - prior[0];
        self.x = prior + self.model.gain * innovation;
        self.estimate()
    }

    /// The current estimate. RT-safe.
    pub fn estimate(&self) -> KalmanEstimate {
        KalmanEstimate {
            theta: self.x[0],
            velocity: self.x[1],
            tau_ext: self.x[2],
            force: self.x[2] / self.params.lever_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::Axis;

    const T: f64 = 1e-3;
    const N: f64 = 60.0;
    const KT: f64 = 0.3296;
    const J: f64 = 0.966;
    const L: f64 = 0.55;

    fn params(noise: KalmanNoise) -> KalmanParams {
        KalmanParams {
            ktn: KT,
            gear_ratio: N,
            j_joint: J,
            lever_m: L,
            period_s: T,
            noise,
        }
    }

    /// A disturbance step on noise-free, exact kinematics: the estimate follows the
    /// predicted step response sample by sample, so its 63 % time is the predicted one.
    #[test]
    fn step_recovered_with_the_predicted_time_constant() {
        for bw in [1.0, 3.0, 10.0] {
            let noise = KalmanNoise {
                force_bandwidth_hz: bw,
                ..KalmanNoise::rig_default()
            };
            let mut kf = KalmanObserver::new(params(noise), FrictionModel::zero()).unwrap();
            let tau_pred = kf.model().time_constant_samples().unwrap();
            let mut pred = vec![0.0; 2000];
            kf.model().step_response(&mut pred);
            let mut axis = Axis::new(J);
            let tau_d = 5.5;
            let k0 = 200usize;
            kf.step(0.0, 0.0);
            let mut out = vec![0.0];
            for k in 1..=3000usize {
                let i = 0.3 * (k.min(1500) as f64 * 0.01).sin();
                let dist = if k > k0 { tau_d } else { 0.0 };
                axis.advance(N * KT * i - dist, T);
                out.push(kf.step(i, axis.theta * N).tau_ext);
            }
            for (j, p) in pred.iter().enumerate().take(1500) {
                let got = out[k0 + j] / tau_d;
                assert!((got - p).abs() < 1e-6, "bw {bw} j {j}: {got} vs {p}");
            }
            let cross = out.iter().position(|y| *y >= 0.632 * tau_d).unwrap() - k0;
            assert!(
                cross.abs_diff(tau_pred) <= 1,
                "bw {bw}: 63% after {cross}, predicted {tau_pred}"
            );
            assert!((out[3000] - tau_d).abs() < 1e-6, "bw {bw}: {}", out[3000]);
            for y in &out[..k0] {
                assert!(y.abs() < 1e-9);
            }
        }
    }

    /// The tuning follows the stated figures: the 63 % time of a step is 1-2.5 /ωb of the
    /// expected force bandwidth (first-order-like where the current noise dominates,
    /// Butterworth-like where the encoder does), a finer encoder keeps the bandwidth and
    /// lowers the predicted noise, more current noise makes the filter trust the model less
    /// (faster, noisier).
    #[test]
    fn tuning_follows_the_noise_figures() {
        let model = |n: KalmanNoise| KalmanModel::derive(&params(n)).unwrap();
        let base = KalmanNoise::rig_default();
        for bw in [1.0, 2.0, 5.0, 10.0, 20.0, 50.0] {
            let m = model(KalmanNoise {
                force_bandwidth_hz: bw,
                ..base
            });
            let tc = m.time_constant_samples().unwrap() as f64 * T;
            let wb = std::f64::consts::TAU * bw;
            assert!(
                (0.9..2.6).contains(&(tc * wb)),
                "bw {bw} Hz: 63% after {tc} s = {} / wb",
                tc * wb
            );
            assert!(m.iterations < MAX_RICCATI, "{} iterations", m.iterations);
            let eig = m.error_dynamics().complex_eigenvalues();
            assert!(eig.iter().all(|l| l.norm() < 1.0), "{eig:?}");
        }
        let m0 = model(base);
        let finer = model(KalmanNoise {
            encoder_counts_per_rev: 131_072.0,
            ..base
        });
        let (t0, t1) = (
            m0.time_constant_samples().unwrap(),
            finer.time_constant_samples().unwrap(),
        );
        assert!(t1.abs_diff(t0) <= t0 / 3 + 1, "{t1} vs {t0}");
        assert!(finer.predicted_torque_std() < m0.predicted_torque_std());
        // Where the encoder dominates the noise floor (high bandwidth) it matters most.
        let fast = |counts: f64| {
            model(KalmanNoise {
                force_bandwidth_hz: 50.0,
                encoder_counts_per_rev: counts,
                ..base
            })
            .predicted_torque_std()
        };
        assert!(
            fast(131_072.0) < 0.5 * fast(10_000.0),
            "{} vs {}",
            fast(131_072.0),
            fast(10_000.0)
        );
        let noisier = model(KalmanNoise {
            current_noise_a: 0.2,
            ..base
        });
        assert!(noisier.time_constant_samples().unwrap() <= t0);
        assert!(noisier.predicted_torque_std() > m0.predicted_torque_std());
    }

    /// A known disturbance (constant plus slow sine) with the model's friction and gravity
    /// on noise-free data: recovered to within the observer's lag.
    #[test]
    fn known_disturbance_recovered_on_noise_free_data() {
        let m = FrictionModel {
            fc_pos: 2.0,
            b_pos: 3.0,
            fc_neg: 1.8,
            b_neg: 2.8,
            k: 200.0,
            k_cap: 200.0,
            gravity_amplitude: 7.0,
        };
        let mut kf = KalmanObserver::new(params(KalmanNoise::rig_default()), m).unwrap();
        let (mut th, mut w, mut integ, mut i_cmd) = (0.2f64, 0.0f64, 0.0f64, 0.0f64);
        let sub = 100;
        let h = T / sub as f64;
        let load = |t: f64| 5.5 + if t > 1.0 { 1.0 * (t * 2.0).sin() } else { 0.0 };
        kf.step(0.0, th * N);
        let mut worst: f64 = 0.0;
        for k in 1..=4000 {
            let t = k as f64 * T;
            for _ in 0..sub {
                let acc = (N * KT * i_cmd - m.friction(w) - m.gravity(th) - load(t)) / J;
                w += acc * h;
                th += w * h;
            }
            let e = kf.step(i_cmd, th * N);
            if t > 1.5 {
                worst = worst.max((e.tau_ext - load(t)).abs());
                assert!((e.force - e.tau_ext / L).abs() < 1e-12);
            }
            let err = 0.3 - w;
            integ += err * T;
            i_cmd = (20.0 * err + 400.0 * integ).clamp(-20.0, 20.0);
        }
        assert!(w > 0.25);
        // Sine of 1 N·m at 2 rad/s: a lag of ~10 ms gives ~0.02 N·m.
        assert!(worst < 0.05, "worst error {worst} N·m");
    }

    #[test]
    fn default_current_noise_is_the_stated_figure() {
        let lsb: f64 = 12.0 / 4096.0;
        let expect = (0.005f64 * 0.005 + lsb * lsb / 12.0).sqrt();
        assert!((KalmanNoise::rig_default().current_noise_a - expect).abs() < 1e-15);
    }

    #[test]
    fn start_bad_input_and_reset() {
        let mut kf =
            KalmanObserver::new(params(KalmanNoise::rig_default()), FrictionModel::zero()).unwrap();
        let e = kf.step(1.0, 0.0);
        assert_eq!(e.tau_ext, N * KT);
        assert_eq!(kf.step(f64::NAN, 0.0), e);
        assert_eq!(kf.step(0.0, f64::INFINITY), e);
        kf.reset();
        assert_eq!(kf.step(2.0, 0.0).tau_ext, 2.0 * N * KT);
        let mut p = params(KalmanNoise::rig_default());
        p.noise.encoder_counts_per_rev = 0.0;
        assert!(KalmanObserver::new(p, FrictionModel::zero()).is_err());
        let mut p = params(KalmanNoise::rig_default());
        p.j_joint = f64::NAN;
        assert!(KalmanModel::derive(&p).is_err());
    }
}
