//! Typed time for the cycle loops: [`Nanos`] on a clock's time line (deadlines, wake-ups,
//! latencies) and [`Micros`] on the control time base (the master's `now_us`, the period).
//! Conversions are explicit so that a loop cannot add microseconds to nanoseconds.

use std::ops::{Add, AddAssign, Mul, Sub};
use std::time::Duration;

/// Nanoseconds (on a [`crate::Clock`]'s time line, or a span of them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Nanos(pub u64);

/// Microseconds (the control time base, or a span of it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct Micros(pub u64);

impl Nanos {
    /// Zero.
    pub const ZERO: Self = Self(0);

    /// The raw count.
    pub const fn get(self) -> u64 {
        self.0
    }
    /// `self - other`, 0 if `other` is later.
    pub const fn saturating_sub(self, other: Self) -> Self {
        Self(self.0.saturating_sub(other.0))
    }
    /// Whole microseconds (truncated).
    pub const fn to_micros(self) -> Micros {
        Micros(self.0 / 1_000)
    }
    /// As a [`Duration`].
    pub const fn to_duration(self) -> Duration {
        Duration::from_nanos(self.0)
    }
    /// From a [`Duration`], saturating at `u64::MAX` ns.
    pub fn from_duration(d: Duration) -> Self {
        Self(u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
    }
    /// Seconds, `ns * 1e-9`.
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-9
    }
    /// Microseconds as a float, `ns * 1e-3`.
    pub fn as_micros_f64(self) -> f64 {
        self.0 as f64 * 1e-3
    }
}

impl Micros {
    /// Zero.
    pub const ZERO: Self = Self(0);

    /// The raw count.
    pub const fn get(self) -> u64 {
        self.0
    }
    /// In nanoseconds (saturating).
    pub const fn to_nanos(self) -> Nanos {
        Nanos(self.0.saturating_mul(1_000))
    }
    /// Seconds, `us * 1e-6` (the expression both processes always used: lockstep captures
    /// stay byte-identical).
    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-6
    }
    /// As a [`Duration`].
    pub const fn to_duration(self) -> Duration {
        Duration::from_micros(self.0)
    }
}

macro_rules! arithmetic {
    ($t:ident) => {
        impl Add for $t {
            type Output = Self;
            fn add(self, rhs: Self) -> Self {
                Self(self.0 + rhs.0)
            }
        }
        impl AddAssign for $t {
            fn add_assign(&mut self, rhs: Self) {
                self.0 += rhs.0;
            }
        }
        impl Sub for $t {
            type Output = Self;
            fn sub(self, rhs: Self) -> Self {
                Self(self.0 - rhs.0)
            }
        }
        impl Mul<u64> for $t {
            type Output = Self;
            fn mul(self, rhs: u64) -> Self {
                Self(self.0 * rhs)
            }
        }
    };
}
arithmetic!(Nanos);
arithmetic!(Micros);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversions() {
        assert_eq!(Micros(1_500).to_nanos(), Nanos(1_500_000));
        assert_eq!(Nanos(1_999).to_micros(), Micros(1));
        assert_eq!(Nanos(5).saturating_sub(Nanos(7)), Nanos::ZERO);
        assert_eq!(Micros(1000) * 3 + Micros(1), Micros(3001));
        assert_eq!(Nanos(10) - Nanos(4), Nanos(6));
        assert_eq!(
            Nanos::from_duration(Duration::from_millis(2)),
            Nanos(2_000_000)
        );
        assert_eq!(Micros(250).to_duration(), Duration::from_micros(250));
        // The same float as `k as f64 * period_us as f64 * 1e-6`.
        let (k, p) = (12_345u64, 333u64);
        assert_eq!((Micros(p) * k).as_secs_f64(), k as f64 * p as f64 * 1e-6);
        assert_eq!(Micros(333).as_secs_f64(), 333.0 * 1e-6);
    }
}
