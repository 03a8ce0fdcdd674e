//! Standstill strategy: a torque dither that keeps the joint in gross sliding while it is held
//! still, and the demodulation of a force estimate over whole dither periods.
//!
//! At rest the friction torque can be anything in ±Fs, and no current-based estimate can tell it
//! from a static external force. A sinusoidal torque `d(t) = A sin(2π k / P)` large enough to
//! break away in both directions makes the joint slide back and forth; with a position loop that
//! removes the mean drift, the friction then averages to (Fs+ − Fs−)/2 over a period instead of
//! an unknown value in ±Fs (the classical dither linearisation of Coulomb friction). The mean of
//! an estimate over exactly P samples removes the dither's fundamental and all its harmonics
//! ([`PeriodMean`], a comb: zeros at every multiple of 1/(P T)), at a lag of P T / 2.
//!
//! Everything here is RT-safe: fixed-size state, no allocation, no panics on any input.

/// Longest dither period [`PeriodMean`] can average over (samples): 1 Hz at 1 kHz.
pub const MAX_PERIOD_SAMPLES: usize = 1000;

/// Dither settings (joint side).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DitherParams {
    /// Torque amplitude A at the joint (N·m); 0 = off.
    pub amplitude_nm: f64,
    /// Frequency (Hz); the period is rounded to a whole number of samples.
    pub frequency_hz: f64,
    /// Fade-in and fade-out time of the amplitude (s), so that switching it is no click.
    pub ramp_s: f64,
}

impl Default for DitherParams {
    fn default() -> Self {
        Self {
            amplitude_nm: 0.0,
            frequency_hz: 10.0,
            ramp_s: 0.25,
        }
    }
}

impl DitherParams {
    /// The period in whole samples for a sample time `period_s`, within 2..=MAX_PERIOD_SAMPLES.
    /// Non-finite or non-positive inputs give the longest period. RT-safe.
    pub fn period_samples(&self, period_s: f64) -> usize {
        let p = 1.0 / (self.frequency_hz * period_s);
        if !p.is_finite() || p <= 0.0 {
            return MAX_PERIOD_SAMPLES;
        }
        (p.round() as usize).clamp(2, MAX_PERIOD_SAMPLES)
    }
}

/// The dither generator: phase counter and amplitude envelope. RT-safe.
#[derive(Debug, Clone, Copy, Default)]
pub struct Dither {
    /// Sample index within the period.
    phase: usize,
    /// Envelope in [0, 1].
    envelope: f64,
}

impl Dither {
    /// Restarts at phase 0 with the envelope at 0. RT-safe.
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// The envelope in [0, 1] (1 = full amplitude).
    pub fn envelope(&self) -> f64 {
        self.envelope
    }

    /// One sample: the dither torque (N·m, joint side) to add to this cycle's command.
    /// `active` fades the amplitude in (or out when false) over `ramp_s`. Deterministic: a pure
    /// function of the sequence of calls. RT-safe.
    pub fn step(&mut self, p: &DitherParams, active: bool, period_s: f64) -> f64 {
        let amp = if p.amplitude_nm.is_finite() {
            p.amplitude_nm.max(0.0)
        } else {
            0.0
        };
        let on = active && amp > 0.0;
        let rate = if p.ramp_s > 0.0 && period_s > 0.0 {
            period_s / p.ramp_s
        } else {
            1.0
        };
        let target = if on { 1.0 } else { 0.0 };
        self.envelope = if self.envelope < target {
            (self.envelope + rate).min(target)
        } else {
            (self.envelope - rate).max(target)
        };
        if !self.envelope.is_finite() {
            self.envelope = 0.0;
        }
        let n = p.period_samples(period_s);
        if self.phase >= n {
            self.phase = 0;
        }
        // Restart the phase while fully off, so every episode starts at sin(0).
        if self.envelope == 0.0 {
            self.phase = 0;
            return 0.0;
        }
        let x = std::f64::consts::TAU * self.phase as f64 / n as f64;
        self.phase = (self.phase + 1) % n;
        self.envelope * amp * x.sin()
    }
}

/// The mean of the last P samples (P = the dither period): removes the dither and its harmonics
/// from an estimate. Fixed ring of [`MAX_PERIOD_SAMPLES`]; a change of P restarts it. RT-safe.
#[derive(Debug, Clone)]
pub struct PeriodMean {
    ring: [f64; MAX_PERIOD_SAMPLES],
    window: usize,
    /// Samples held (≤ window).
    len: usize,
    head: usize,
    sum: f64,
    /// Samples since the sum was recomputed (the running sum drifts by rounding).
    since_exact: usize,
}

impl Default for PeriodMean {
    fn default() -> Self {
        Self {
            ring: [0.0; MAX_PERIOD_SAMPLES],
            window: 1,
            len: 0,
            head: 0,
            sum: 0.0,
            since_exact: 0,
        }
    }
}

impl PeriodMean {
    /// Empties the window. RT-safe.
    pub fn reset(&mut self) {
        self.len = 0;
        self.head = 0;
        self.sum = 0.0;
        self.since_exact = 0;
    }

    /// Adds `x` and returns the mean over the last `window` samples (fewer right after a reset).
    /// A non-finite `x` is not added (the last mean is returned). RT-safe.
    pub fn step(&mut self, x: f64, window: usize) -> f64 {
        let window = window.clamp(1, MAX_PERIOD_SAMPLES);
        if window != self.window {
            self.window = window;
            self.reset();
        }
        if x.is_finite() {
            if self.len == self.window {
                // The oldest sample sits `window` slots behind head.
                let oldest = (self.head + MAX_PERIOD_SAMPLES - self.window) % MAX_PERIOD_SAMPLES;
                self.sum -= self.ring[oldest];
            } else {
                self.len += 1;
            }
            self.ring[self.head] = x;
            self.head = (self.head + 1) % MAX_PERIOD_SAMPLES;
            self.sum += x;
            self.since_exact += 1;
            if self.since_exact >= 4 * MAX_PERIOD_SAMPLES {
                self.since_exact = 0;
                self.sum = (0..self.len)
                    .map(|i| {
                        self.ring[(self.head + MAX_PERIOD_SAMPLES - 1 - i) % MAX_PERIOD_SAMPLES]
                    })
                    .sum();
            }
        }
        if self.len == 0 {
            0.0
        } else {
            self.sum / self.len as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn period_rounds_to_whole_samples() {
        let p = DitherParams {
            frequency_hz: 12.5,
            ..DitherParams::default()
        };
        assert_eq!(p.period_samples(1e-3), 80);
        let p = DitherParams {
            frequency_hz: 0.0,
            ..DitherParams::default()
        };
        assert_eq!(p.period_samples(1e-3), MAX_PERIOD_SAMPLES);
        let p = DitherParams {
            frequency_hz: 5000.0,
            ..DitherParams::default()
        };
        assert_eq!(p.period_samples(1e-3), 2);
    }

    #[test]
    fn dither_fades_in_and_out_and_is_off_when_inactive() {
        let p = DitherParams {
            amplitude_nm: 2.0,
            frequency_hz: 10.0,
            ramp_s: 0.1,
        };
        let mut d = Dither::default();
        for _ in 0..50 {
            assert_eq!(d.step(&p, false, 1e-3), 0.0);
        }
        let mut peak: f64 = 0.0;
        for k in 0..400 {
            let v = d.step(&p, true, 1e-3);
            assert!(
                v.abs() <= 2.0 * (k as f64 + 1.0) / 100.0 + 1e-12,
                "faster than the ramp"
            );
            if k >= 100 {
                peak = peak.max(v.abs());
            }
        }
        assert!((peak - 2.0).abs() < 1e-9, "full amplitude {peak}");
        for _ in 0..100 {
            d.step(&p, false, 1e-3);
        }
        assert_eq!(d.envelope(), 0.0);
        assert_eq!(d.step(&p, false, 1e-3), 0.0);
        // A bad amplitude is off, not NaN.
        let bad = DitherParams {
            amplitude_nm: f64::NAN,
            ..p
        };
        assert_eq!(Dither::default().step(&bad, true, 1e-3), 0.0);
    }

    #[test]
    fn period_mean_removes_the_dither_and_its_harmonics() {
        let p = DitherParams {
            amplitude_nm: 3.0,
            frequency_hz: 20.0,
            ramp_s: 0.0,
        };
        let n = p.period_samples(1e-3);
        let mut d = Dither::default();
        let mut m = PeriodMean::default();
        let mut out = 0.0;
        for k in 0..2000 {
            let s = d.step(&p, true, 1e-3);
            // A constant, the dither, its 3rd harmonic (a square-ish friction) and a slow ramp.
            let x = 5.0 + s + 0.7 * (3.0 * (s / 3.0).asin()).sin() + 1e-4 * k as f64;
            out = m.step(x, n);
        }
        // The ramp's mean over the last 50 samples lags it by 24.5 samples.
        let expect = 5.0 + 1e-4 * (1999.0 - 24.5);
        assert!((out - expect).abs() < 1e-9, "{out} vs {expect}");
    }

    #[test]
    fn period_mean_restarts_on_a_new_window_and_skips_bad_samples() {
        let mut m = PeriodMean::default();
        for _ in 0..10 {
            m.step(1.0, 4);
        }
        assert_eq!(m.step(f64::NAN, 4), 1.0);
        assert_eq!(m.step(3.0, 2), 3.0);
        assert_eq!(m.step(5.0, 2), 4.0);
        assert_eq!(m.step(7.0, 0), 7.0);
        // The running sum stays exact over many wraps.
        let mut m = PeriodMean::default();
        let mut last = 0.0;
        for k in 0..20_000 {
            last = m.step(1e6 + (k % 7) as f64 * 0.1, 7);
        }
        assert!((last - (1e6 + 0.3)).abs() < 1e-9, "{last}");
    }
}
