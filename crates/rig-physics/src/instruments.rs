//! Instruments: incremental encoder, motor-current measurement and the force sensor.
//!
//! Noise is drawn at measurement time from a caller-supplied RNG (the rig owns one seeded
//! `ChaCha8Rng` stream per instrument), so runs with the same seed are bit-identical.

use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::error::{non_negative, positive, PhysicsError};

/// Encoder parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct EncoderParams {
    /// Counts per motor revolution (after ×4 decoding). Brief: 2500 ppr × 4 = 10 000.
    pub counts_per_rev: u32,
    /// Count reported at motor angle 0.
    pub offset_counts: i32,
}

impl Default for EncoderParams {
    fn default() -> Self {
        Self {
            counts_per_rev: 10_000,
            offset_counts: 0,
        }
    }
}

/// An incremental encoder on the motor shaft (stateless).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Encoder {
    params: EncoderParams,
}

impl Encoder {
    /// An encoder; `counts_per_rev` must be > 0.
    pub fn new(params: EncoderParams) -> Result<Self, PhysicsError> {
        if params.counts_per_rev == 0 {
            return Err(PhysicsError::InvalidParameter {
                name: "encoder.counts_per_rev",
                reason: "must be > 0",
            });
        }
        Ok(Self { params })
    }

    /// Parameters in use.
    pub fn params(&self) -> &EncoderParams {
        &self.params
    }

    /// Count for motor angle `motor_rad`: `floor(θm·CPR/2π) + offset`, a multi-turn count (it
    /// does not wrap per revolution). Like a 32-bit hardware counter it wraps modulo 2³² only
    /// beyond ±2³¹ counts (±214 748 revolutions at 10 000 CPR). RT-safe.
    pub fn counts(&self, motor_rad: f64) -> i32 {
        let c = (motor_rad * f64::from(self.params.counts_per_rev) / std::f64::consts::TAU).floor();
        // `as i64` saturates on huge/NaN input; truncation to i32 is the counter wrap.
        (c as i64).wrapping_add(i64::from(self.params.offset_counts)) as i32
    }

    /// Motor angle of the lower edge of count `counts` \[rad\]. RT-safe.
    pub fn counts_to_rad(&self, counts: i32) -> f64 {
        f64::from(counts.wrapping_sub(self.params.offset_counts)) * std::f64::consts::TAU
            / f64::from(self.params.counts_per_rev)
    }

    /// Joint angle for `counts` with total ratio `ratio` (θ = θm / N) \[rad\]. RT-safe.
    pub fn counts_to_joint_rad(&self, counts: i32, ratio: f64) -> f64 {
        self.counts_to_rad(counts) / ratio
    }
}

/// Current-measurement parameters. Brief: 12-bit over ±6 A, 5 mA rms noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CurrentSensorParams {
    /// ADC resolution \[bits\], 1..=24.
    pub bits: u32,
    /// Full scale ± \[A\].
    pub range_a: f64,
    /// Gaussian noise before quantisation \[A rms\].
    pub noise_std_a: f64,
}

impl Default for CurrentSensorParams {
    fn default() -> Self {
        Self {
            bits: 12,
            range_a: 6.0,
            noise_std_a: 0.005,
        }
    }
}

impl CurrentSensorParams {
    /// Checks bits in 1..=24, range > 0, noise ≥ 0.
    pub fn validate(&self) -> Result<(), PhysicsError> {
        if !(1..=24).contains(&self.bits) {
            return Err(PhysicsError::InvalidParameter {
                name: "current_sensor.bits",
                reason: "must be in 1..=24",
            });
        }
        positive("current_sensor.range_a", self.range_a)?;
        non_negative("current_sensor.noise_std_a", self.noise_std_a)
    }

    /// One LSB \[A\]: `2·range / 2^bits`.
    pub fn lsb_a(&self) -> f64 {
        2.0 * self.range_a / f64::from(1u32 << self.bits)
    }

    /// Measures `actual_a`: adds noise, rounds to the ADC code, clamps to the code range
    /// `\[−2^(bits−1), 2^(bits−1) − 1\]`. RT-safe.
    pub fn measure<R: Rng + ?Sized>(&self, rng: &mut R, actual_a: f64) -> f64 {
        let noise: f64 = if self.noise_std_a > 0.0 {
            self.noise_std_a * rng.sample::<f64, _>(StandardNormal)
        } else {
            0.0
        };
        let lsb = self.lsb_a();
        let half = f64::from(1u32 << (self.bits - 1));
        let code = ((actual_a + noise) / lsb).round().clamp(-half, half - 1.0);
        code * lsb
    }
}

/// Force-sensor parameters (brief sections 5–6, ATI-like).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ForceSensorParams {
    /// First-order low-pass cut-off \[Hz\]; 0 disables the filter. Brief: 200.
    pub cutoff_hz: f64,
    /// Pure delay \[s\], rounded to whole substeps. Brief: 1 ms.
    pub delay_s: f64,
    /// Gaussian noise \[N rms\]. Brief: 0.15.
    pub noise_std_n: f64,
    /// Quantisation step \[N\]; 0 disables. Brief: 1/16.
    pub lsb_n: f64,
    /// Tare bias added to every reading \[N\]. Brief: 0.3.
    pub bias_n: f64,
}

impl Default for ForceSensorParams {
    fn default() -> Self {
        Self {
            cutoff_hz: 200.0,
            delay_s: 1e-3,
            noise_std_n: 0.15,
            lsb_n: 1.0 / 16.0,
            bias_n: 0.3,
        }
    }
}

impl ForceSensorParams {
    /// Checks that all values are finite and non-negative (bias may have any sign).
    pub fn validate(&self) -> Result<(), PhysicsError> {
        non_negative("force_sensor.cutoff_hz", self.cutoff_hz)?;
        non_negative("force_sensor.delay_s", self.delay_s)?;
        non_negative("force_sensor.noise_std_n", self.noise_std_n)?;
        non_negative("force_sensor.lsb_n", self.lsb_n)?;
        crate::error::finite("force_sensor.bias_n", self.bias_n)?;
        if self.delay_s > 1.0 {
            return Err(PhysicsError::InvalidParameter {
                name: "force_sensor.delay_s",
                reason: "must be <= 1 s",
            });
        }
        Ok(())
    }
}

/// The force sensor's dynamic part: low-pass state and a preallocated delay line. It is fed
/// the true sensor force every substep ([`ForceSensor::update`]); noise, quantisation and bias
/// are applied when it is read ([`ForceSensor::measure`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ForceSensor {
    params: ForceSensorParams,
    substep_s: f64,
    lpf_decay: f64,
    lpf: f64,
    delay_line: Vec<f64>,
    head: usize,
    output: f64,
}

impl ForceSensor {
    /// A sensor updated every `substep_s` seconds, at rest with zero force. Allocates the
    /// delay line (`round(delay/substep)` samples).
    pub fn new(params: ForceSensorParams, substep_s: f64) -> Result<Self, PhysicsError> {
        params.validate()?;
        positive("substep_s", substep_s)?;
        let mut s = Self {
            params,
            substep_s,
            lpf_decay: 0.0,
            lpf: 0.0,
            delay_line: Vec::new(),
            head: 0,
            output: 0.0,
        };
        s.configure();
        Ok(s)
    }

    fn configure(&mut self) {
        self.lpf_decay = if self.params.cutoff_hz > 0.0 {
            (-std::f64::consts::TAU * self.params.cutoff_hz * self.substep_s).exp()
        } else {
            0.0
        };
        // Bounded by validate (delay ≤ 1 s) and by positive substep; the cast saturates anyway.
        let n = (self.params.delay_s / self.substep_s).round() as usize;
        self.delay_line = vec![self.output; n];
        self.head = 0;
    }

    /// Parameters in use.
    pub fn params(&self) -> &ForceSensorParams {
        &self.params
    }

    /// Delay in whole substeps.
    pub fn delay_substeps(&self) -> usize {
        self.delay_line.len()
    }

    /// Sets the noise level \[N rms\] (must be finite and ≥ 0). RT-safe.
    pub fn set_noise_std(&mut self, noise_std_n: f64) -> Result<(), PhysicsError> {
        non_negative("force_sensor.noise_std_n", noise_std_n)?;
        self.params.noise_std_n = noise_std_n;
        Ok(())
    }

    /// Sets the tare bias \[N\]. RT-safe.
    pub fn set_bias(&mut self, bias_n: f64) -> Result<(), PhysicsError> {
        crate::error::finite("force_sensor.bias_n", bias_n)?;
        self.params.bias_n = bias_n;
        Ok(())
    }

    /// Feeds one substep of true sensor force \[N\]: low-pass (exact first-order discretisation),
    /// then the delay line. RT-safe.
    pub fn update(&mut self, force_n: f64) {
        self.lpf = force_n + (self.lpf - force_n) * self.lpf_decay;
        if self.delay_line.is_empty() {
            self.output = self.lpf;
        } else {
            // `head` always indexes the oldest sample.
            let slot = self.head % self.delay_line.len();
            self.output = self.delay_line[slot];
            self.delay_line[slot] = self.lpf;
            self.head = (slot + 1) % self.delay_line.len();
        }
    }

    /// Filtered and delayed force without noise, bias or quantisation \[N\].
    pub fn clean_output(&self) -> f64 {
        self.output
    }

    /// A reading: `quantise(output + bias + noise)`. RT-safe.
    pub fn measure<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        let p = &self.params;
        let noise: f64 = if p.noise_std_n > 0.0 {
            p.noise_std_n * rng.sample::<f64, _>(StandardNormal)
        } else {
            0.0
        };
        let raw = self.output + p.bias_n + noise;
        if p.lsb_n > 0.0 {
            (raw / p.lsb_n).round() * p.lsb_n
        } else {
            raw
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn encoder_quantises_by_floor_and_round_trips() {
        let e = Encoder::new(EncoderParams::default()).unwrap();
        let q = std::f64::consts::TAU / 10_000.0;
        assert_eq!(e.counts(0.0), 0);
        assert_eq!(e.counts(0.99 * q), 0);
        assert_eq!(e.counts(1.01 * q), 1);
        assert_eq!(e.counts(-0.01 * q), -1);
        // Multi-turn: 3.5 revolutions.
        assert_eq!(e.counts(3.5 * std::f64::consts::TAU), 35_000);
        assert!((e.counts_to_rad(35_000) - 3.5 * std::f64::consts::TAU).abs() < 1e-9);
        assert!(
            (e.counts_to_joint_rad(6_000, 60.0) - 0.6 * std::f64::consts::TAU / 60.0).abs() < 1e-12
        );
        let off = Encoder::new(EncoderParams {
            offset_counts: 100,
            ..Default::default()
        })
        .unwrap();
        assert_eq!(off.counts(0.0), 100);
        assert_eq!(off.counts_to_rad(100), 0.0);
        // Pathological input does not panic.
        let _ = e.counts(f64::NAN);
        let _ = e.counts(1e300);
        assert!(Encoder::new(EncoderParams {
            counts_per_rev: 0,
            offset_counts: 0
        })
        .is_err());
    }

    #[test]
    fn current_sensor_quantisation_and_noise() {
        let p = CurrentSensorParams {
            noise_std_a: 0.0,
            ..Default::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let lsb = 12.0 / 4096.0;
        assert_eq!(p.lsb_a(), lsb);
        assert_eq!(p.measure(&mut rng, 1.0), (1.0 / lsb).round() * lsb);
        assert_eq!(p.measure(&mut rng, 100.0), 2047.0 * lsb);
        assert_eq!(p.measure(&mut rng, -100.0), -6.0);
        let p = CurrentSensorParams::default();
        let n = 50_000;
        let xs: Vec<f64> = (0..n).map(|_| p.measure(&mut rng, 0.5)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let std = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!((mean - 0.5).abs() < 2e-4, "mean {mean}");
        // 5 mA noise plus quantisation (lsb²/12) ≈ 5.07 mA.
        assert!((std - 0.00507).abs() < 0.0002, "std {std}");
    }

    #[test]
    fn force_sensor_delay_and_lowpass() {
        let p = ForceSensorParams {
            noise_std_n: 0.0,
            lsb_n: 0.0,
            bias_n: 0.0,
            ..Default::default()
        };
        let dt = 1e-5;
        let mut s = ForceSensor::new(p, dt).unwrap();
        assert_eq!(s.delay_substeps(), 100);
        let mut out = Vec::new();
        for _ in 0..1000 {
            s.update(1.0);
            out.push(s.clean_output());
        }
        // Nothing before the 1 ms delay has passed.
        assert!(out[..100].iter().all(|&x| x == 0.0));
        assert!(out[100] > 0.0);
        // 63 % one time constant (1/(2π·200) ≈ 0.796 ms) after the delay.
        let k = 100 + (1.0 / (std::f64::consts::TAU * 200.0) / dt).round() as usize;
        assert!((out[k - 1] - 0.632).abs() < 0.01, "got {}", out[k - 1]);
    }

    #[test]
    fn force_sensor_bias_noise_quantisation() {
        let mut s = ForceSensor::new(ForceSensorParams::default(), 1e-4).unwrap();
        for _ in 0..1000 {
            s.update(5.0);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 40_000;
        let xs: Vec<f64> = (0..n).map(|_| s.measure(&mut rng)).collect();
        assert!(xs
            .iter()
            .all(|x| (x * 16.0 - (x * 16.0).round()).abs() < 1e-9));
        let mean = xs.iter().sum::<f64>() / n as f64;
        let std = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!((mean - 5.3).abs() < 0.005, "mean {mean}");
        assert!((std - 0.151).abs() < 0.004, "std {std}");
        s.set_bias(-1.0).unwrap();
        s.set_noise_std(0.0).unwrap();
        assert_eq!(s.measure(&mut rng), 4.0);
        assert!(s.set_noise_std(-1.0).is_err());
    }
}
