//! Allocation-free latency statistics for the cycle thread.

use std::sync::atomic::{AtomicU64, Ordering};

use serde::Serialize;

/// Histogram bucket width in nanoseconds: 1 us resolution.
const BUCKET_NS: u64 = 1_000;
/// Buckets cover 0..100 ms; longer values land in the last bucket (max is still exact).
const BUCKETS: usize = 100_000;

/// Percentiles of a latency distribution, in microseconds.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct Percentiles {
    /// The median.
    pub p50: f64,
    /// The 99th percentile.
    pub p99: f64,
    /// The 99.9th percentile (one cycle in a thousand is later).
    pub p999: f64,
    /// The exact maximum.
    pub max: f64,
    /// The exact mean.
    pub mean: f64,
    /// Values recorded.
    pub count: u64,
}

/// A fixed-bucket histogram (1 us buckets up to 100 ms) with exact max and mean.
/// Allocated once at construction (and by `clone`); `record` is RT-safe.
#[derive(Clone)]
pub struct LatencyHistogram {
    buckets: Box<[u32]>,
    count: u64,
    sum_ns: u128,
    max_ns: u64,
}

impl std::fmt::Debug for LatencyHistogram {
    // The buckets are too many to print.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LatencyHistogram")
            .field("count", &self.count)
            .field("max_ns", &self.max_ns)
            .finish_non_exhaustive()
    }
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
            p999: self.quantile_us(0.999),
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

/// Buckets of an [`AtomicHistogram`] (1 us each); longer values land in the last one.
pub const ATOMIC_HISTOGRAM_BUCKETS: usize = 2_000;

/// A latency histogram a cycle thread records into and other threads (HTTP status, metrics)
/// read, lock-free:
/// 1 us buckets up to 2 ms (later values in the last bucket), exact max and mean.
pub struct AtomicHistogram {
    buckets: Box<[AtomicU64]>,
    count: AtomicU64,
    sum_ns: AtomicU64,
    max_ns: AtomicU64,
}

impl std::fmt::Debug for AtomicHistogram {
    // The buckets are too many to print.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AtomicHistogram")
            .field("count", &self.count.load(Ordering::Relaxed))
            .field("max_ns", &self.max_ns.load(Ordering::Relaxed))
            .finish_non_exhaustive()
    }
}

impl Default for AtomicHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl AtomicHistogram {
    /// Allocates the buckets (not RT-safe; call before the cycle starts).
    pub fn new() -> Self {
        Self {
            buckets: (0..ATOMIC_HISTOGRAM_BUCKETS)
                .map(|_| AtomicU64::new(0))
                .collect(),
            count: AtomicU64::new(0),
            sum_ns: AtomicU64::new(0),
            max_ns: AtomicU64::new(0),
        }
    }

    /// Records one value. RT-safe: a few relaxed atomic adds, no lock, no allocation.
    pub fn record(&self, value_ns: u64) {
        let idx = ((value_ns / 1_000) as usize).min(ATOMIC_HISTOGRAM_BUCKETS - 1);
        if let Some(b) = self.buckets.get(idx) {
            b.fetch_add(1, Ordering::Relaxed);
        }
        self.sum_ns.fetch_add(value_ns, Ordering::Relaxed);
        self.max_ns.fetch_max(value_ns, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
    }

    /// p50, p99, max and mean (us) of what was recorded so far. A quantile is the upper edge of
    /// its bucket, capped by the exact max. O(buckets): call it off the cycle.
    pub fn percentiles(&self) -> Percentiles {
        let count: u64 = self.buckets.iter().map(|b| b.load(Ordering::Relaxed)).sum();
        let max_ns = self.max_ns.load(Ordering::Relaxed);
        let q = |q: f64| -> f64 {
            if count == 0 {
                return 0.0;
            }
            let rank = ((q * count as f64).ceil() as u64).max(1);
            let mut seen = 0u64;
            for (i, b) in self.buckets.iter().enumerate() {
                seen += b.load(Ordering::Relaxed);
                if seen >= rank {
                    if i == ATOMIC_HISTOGRAM_BUCKETS - 1 {
                        // The overflow bucket has no upper edge: the exact max bounds it.
                        return max_ns as f64 / 1_000.0;
                    }
                    return ((i as u64 + 1) * 1_000).min(max_ns) as f64 / 1_000.0;
                }
            }
            max_ns as f64 / 1_000.0
        };
        let n = self.count.load(Ordering::Relaxed);
        Percentiles {
            p50: q(0.5),
            p99: q(0.99),
            p999: q(0.999),
            max: max_ns as f64 / 1_000.0,
            mean: if n == 0 {
                0.0
            } else {
                self.sum_ns.load(Ordering::Relaxed) as f64 / n as f64 / 1_000.0
            },
            count: n,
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

    #[test]
    fn atomic_histogram_percentiles() {
        let h = AtomicHistogram::new();
        assert_eq!(h.percentiles().count, 0);
        for us in 1..=100u64 {
            h.record(us * 1_000 - 500);
        }
        let p = h.percentiles();
        assert_eq!(p.count, 100);
        assert_eq!(p.p50, 50.0);
        assert_eq!(p.p99, 99.0);
        assert_eq!(p.max, 99.5);
        assert!((p.mean - 50.0).abs() < 1e-9, "{}", p.mean);
        // Beyond the last bucket: the max stays exact.
        h.record(5_000_000);
        assert_eq!(h.percentiles().max, 5_000.0);
    }
}
