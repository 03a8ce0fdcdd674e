//! Injected time. Control logic takes time from a [`Clock`], never from the wall clock, so that
//! lockstep runs are deterministic and tests can drive time by hand.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// A monotonic time source in nanoseconds with an absolute sleep.
pub trait Clock: Send {
    /// Nanoseconds since an arbitrary fixed origin. RT-safe.
    fn now_ns(&self) -> u64;
    /// Sleeps until `deadline_ns` on this clock's time line (returns at once if it has passed).
    /// RT-safe (a kernel sleep; no allocation).
    fn sleep_until(&self, deadline_ns: u64);
}

/// `CLOCK_MONOTONIC` with `clock_nanosleep(TIMER_ABSTIME)`: no drift from relative sleeps.
#[derive(Debug, Default, Clone, Copy)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        monotonic_now_ns()
    }

    fn sleep_until(&self, deadline_ns: u64) {
        let ts = libc::timespec {
            tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
        };
        loop {
            // SAFETY: `ts` is a valid timespec; the remainder pointer may be null for TIMER_ABSTIME.
            let rc = unsafe {
                libc::clock_nanosleep(
                    libc::CLOCK_MONOTONIC,
                    libc::TIMER_ABSTIME,
                    &ts,
                    std::ptr::null_mut(),
                )
            };
            // EINTR: a signal woke us early; an absolute deadline makes retrying exact.
            if rc != libc::EINTR {
                break;
            }
        }
    }
}

/// Reads `CLOCK_MONOTONIC` in nanoseconds. RT-safe (vDSO call).
pub fn monotonic_now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    (ts.tv_sec as u64)
        .saturating_mul(1_000_000_000)
        .saturating_add(ts.tv_nsec as u64)
}

/// A clock that only moves when told to; `sleep_until` jumps to the deadline. Shared handles see
/// the same time.
#[derive(Debug, Default, Clone)]
pub struct MockClock {
    now: Arc<AtomicU64>,
}

impl MockClock {
    /// A mock clock at `start_ns`.
    pub fn new(start_ns: u64) -> Self {
        Self {
            now: Arc::new(AtomicU64::new(start_ns)),
        }
    }
    /// Moves time forward by `dt_ns`.
    pub fn advance(&self, dt_ns: u64) {
        self.now.fetch_add(dt_ns, Ordering::SeqCst);
    }
    /// Sets the time (never backwards).
    pub fn set(&self, t_ns: u64) {
        self.now.fetch_max(t_ns, Ordering::SeqCst);
    }
}

impl Clock for MockClock {
    fn now_ns(&self) -> u64 {
        self.now.load(Ordering::SeqCst)
    }
    fn sleep_until(&self, deadline_ns: u64) {
        self.set(deadline_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mock_clock_sleep_jumps_to_deadline_and_never_goes_back() {
        let c = MockClock::new(100);
        c.sleep_until(250);
        assert_eq!(c.now_ns(), 250);
        c.sleep_until(200);
        assert_eq!(c.now_ns(), 250);
        c.advance(5);
        assert_eq!(c.clone().now_ns(), 255);
    }

    #[test]
    fn monotonic_clock_sleeps_to_absolute_deadline() {
        let c = MonotonicClock;
        let t0 = c.now_ns();
        let deadline = t0 + 2_000_000;
        c.sleep_until(deadline);
        assert!(c.now_ns() >= deadline);
    }
}
