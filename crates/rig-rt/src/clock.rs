//! Injected time. Control logic takes time from a [`Clock`], never from the wall clock, so that
//! lockstep runs are deterministic and tests can drive time by hand.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use crate::time::Nanos;

/// A monotonic time source in nanoseconds with an absolute sleep.
pub trait Clock: Send {
    /// Nanoseconds since an arbitrary fixed origin. RT-safe.
    fn now_ns(&self) -> u64;
    /// Sleeps until `deadline_ns` on this clock's time line (returns at once if it has passed).
    /// RT-safe (a kernel sleep; no allocation).
    fn sleep_until(&self, deadline_ns: u64);

    /// [`Clock::now_ns`] as [`Nanos`]. RT-safe.
    fn now(&self) -> Nanos {
        Nanos(self.now_ns())
    }
    /// [`Clock::sleep_until`] a [`Nanos`] deadline. RT-safe.
    fn sleep_to(&self, deadline: Nanos) {
        self.sleep_until(deadline.0);
    }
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

/// [`MonotonicClock`] whose absolute sleep ends early by a spin tail: it sleeps in the kernel
/// until `deadline - spin`, then polls the clock until the deadline. The thread's start then
/// depends on the kernel's wake-up latency only when that is longer than the tail; the price is
/// up to `spin` of busy CPU per sleep. `spin = 0` is [`MonotonicClock`].
#[derive(Debug, Default)]
pub struct SpinTailClock {
    spin_ns: u64,
    /// Sleeps whose kernel wake-up came after the deadline itself (the tail was too short).
    late_wakes: AtomicU64,
    /// Sleeps that had time left to spin.
    spun: AtomicU64,
}

impl SpinTailClock {
    /// A clock with a spin tail of `spin_ns`.
    pub fn new(spin_ns: u64) -> Self {
        Self {
            spin_ns,
            late_wakes: AtomicU64::new(0),
            spun: AtomicU64::new(0),
        }
    }
    /// The tail in nanoseconds.
    pub fn spin_ns(&self) -> u64 {
        self.spin_ns
    }
    /// Sleeps whose kernel wake-up was already past the deadline (spin tail too short).
    pub fn late_wakes(&self) -> u64 {
        self.late_wakes.load(Ordering::Relaxed)
    }
    /// Sleeps that woke before the deadline and spun to it.
    pub fn spun(&self) -> u64 {
        self.spun.load(Ordering::Relaxed)
    }
}

impl Clock for SpinTailClock {
    fn now_ns(&self) -> u64 {
        monotonic_now_ns()
    }

    /// RT-safe: a kernel sleep, then a bounded busy wait (at most the tail) reading the vDSO
    /// clock; relaxed counter updates.
    fn sleep_until(&self, deadline_ns: u64) {
        if self.spin_ns == 0 {
            return MonotonicClock.sleep_until(deadline_ns);
        }
        let wake_at = deadline_ns.saturating_sub(self.spin_ns);
        if monotonic_now_ns() < wake_at {
            MonotonicClock.sleep_until(wake_at);
        }
        let mut now = monotonic_now_ns();
        if now >= deadline_ns {
            self.late_wakes.fetch_add(1, Ordering::Relaxed);
            return;
        }
        self.spun.fetch_add(1, Ordering::Relaxed);
        while now < deadline_ns {
            std::hint::spin_loop();
            now = monotonic_now_ns();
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
    fn spin_tail_clock_returns_at_the_deadline_not_before() {
        let c = SpinTailClock::new(200_000);
        for _ in 0..20 {
            let deadline = c.now_ns() + 1_000_000;
            c.sleep_until(deadline);
            let now = c.now_ns();
            assert!(now >= deadline);
        }
        assert_eq!(c.spun() + c.late_wakes(), 20);
        // A passed deadline returns at once and counts as late.
        let before = c.late_wakes();
        c.sleep_until(c.now_ns().saturating_sub(1));
        assert_eq!(c.late_wakes(), before + 1);
        // Without a tail it is the plain clock.
        let plain = SpinTailClock::new(0);
        let d = plain.now_ns() + 500_000;
        plain.sleep_until(d);
        assert!(plain.now_ns() >= d);
        assert_eq!(plain.spun(), 0);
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
