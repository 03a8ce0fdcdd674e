//! Allocation-free latency statistics for the cycle thread.

use serde::Serialize;

/// Histogram bucket width in nanoseconds: 1 us resolution.
const BUCKET_NS: u64 = 1_000;
/// Buckets cover 0..100 ms; longer values land in the last bucket (max is still exact).
const BUCKETS: usize = 100_000;

/// Percentiles of a latency distribution, in microseconds.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
    pub mean: f64,
    pub count: u64,
}

/// A fixed-bucket histogram (1 us buckets up to 100 ms) with exact max and mean.
/// Allocated once at construction; `record` is RT-safe.
pub struct LatencyHistogram {
    buckets: Box<[u32]>,
    count: u64,
    sum_ns: u128,
    max_ns: u64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    /// Allocates the buckets (not RT-safe; call before the cycle starts).
    pub fn new() -> Self {
        Self {
            buckets: vec![0u32; BUCKETS].into_boxed_slice(),
            count: 0,
            sum_ns: 0,
            max_ns: 0,
        }
    }

    /// Records one value. RT-safe: no allocation, O(1).
    pub fn record(&mut self, value_ns: u64) {
        let idx = ((value_ns / BUCKET_NS) as usize).min(BUCKETS - 1);
        self.buckets[idx] = self.buckets[idx].saturating_add(1);
        self.count += 1;
        self.sum_ns += u128::from(value_ns);
        self.max_ns = self.max_ns.max(value_ns);
    }

    /// Number of recorded values.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Clears all values. RT-safe.
    pub fn clear(&mut self) {
        self.buckets.iter_mut().for_each(|b| *b = 0);
        self.count = 0;
        self.sum_ns = 0;
        self.max_ns = 0;
    }

    /// Value at quantile `q` (0..=1) in microseconds: the upper edge of the bucket holding it,
    /// capped by the exact max. O(buckets); call off the hot path.
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (i, &n) in self.buckets.iter().enumerate() {
            seen += u64::from(n);
            if seen >= rank {
                if i == BUCKETS - 1 {
                    // The overflow bucket has no upper edge: the exact max bounds it.
                    return self.max_ns as f64 / 1_000.0;
                }
                let upper_ns = (i as u64 + 1) * BUCKET_NS;
                return upper_ns.min(self.max_ns) as f64 / 1_000.0;
            }
        }
        self.max_ns as f64 / 1_000.0
    }

    /// p50, p99, max and mean in microseconds.
    pub fn percentiles(&self) -> Percentiles {
        Percentiles {
            p50: self.quantile_us(0.50),
            p99: self.quantile_us(0.99),
            max: self.max_ns as f64 / 1_000.0,
            mean: if self.count == 0 {
                0.0
            } else {
                (self.sum_ns / u128::from(self.count)) as f64 / 1_000.0
            },
            count: self.count,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut h = LatencyHistogram::new();
        for us in 1..=100u64 {
            h.record(us * 1_000 - 500);
        }
        let p = h.percentiles();
        assert_eq!(p.count, 100);
        assert!((p.p50 - 50.0).abs() < 1.01, "{p:?}");
        assert!((p.p99 - 99.0).abs() < 1.01, "{p:?}");
        assert!((p.max - 99.5).abs() < 1e-9, "{p:?}");
        assert!((p.mean - 50.0).abs() < 1e-6, "{p:?}");
    }

    #[test]
    fn huge_values_keep_an_exact_max() {
        let mut h = LatencyHistogram::new();
        h.record(5_000_000_000);
        assert_eq!(h.percentiles().max, 5_000_000.0);
        assert_eq!(h.quantile_us(0.5), 5_000_000.0);
        h.clear();
        assert_eq!(h.percentiles(), Percentiles::default());
    }
}
