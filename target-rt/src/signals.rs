//! SIGINT / SIGTERM: a handler that only counts the signal in atomics (async-signal-safe);
//! the cycle polls [`SignalStop`] once per cycle. The first signal starts the controlled stop
//! (quick stop, then disable voltage, wind-down, report), a second one disables at once.

use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU32, AtomicU64, Ordering};
use std::sync::Arc;

use crate::master::StopReason;

/// A stop request the loop polls once per cycle (for signals or an HTTP command).
pub trait StopFlag {
    /// True when the run should end (controlled: quick stop, then disable).
    fn stop_requested(&self) -> bool;
    /// True when the drives must be disabled at once (a second signal). RT-safe.
    fn immediate(&self) -> bool {
        false
    }
    /// The reason to record for the stop. RT-safe.
    fn reason(&self) -> StopReason {
        StopReason::Requested
    }
}

impl StopFlag for std::sync::atomic::AtomicBool {
    fn stop_requested(&self) -> bool {
        self.load(std::sync::atomic::Ordering::Relaxed)
    }
}

static SIGNALS: AtomicU32 = AtomicU32::new(0);
static LAST_SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(signal: libc::c_int) {
    // Only lock-free atomics: async-signal-safe.
    LAST_SIGNAL.store(signal, Ordering::Relaxed);
    SIGNALS.fetch_add(1, Ordering::Release);
}

/// Installs the handler for SIGINT and SIGTERM (process-wide; call once, before threads
/// start, so that every thread inherits the disposition).
pub fn install() -> std::io::Result<()> {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed sigaction is a valid value; the handler only touches atomics.
        let rc = unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as usize;
            sa.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(sig, &sa, std::ptr::null_mut())
        };
        if rc != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

static HOLD_RELEASES: AtomicU64 = AtomicU64::new(0);

extern "C" fn on_release(_signal: libc::c_int) {
    HOLD_RELEASES.fetch_add(1, Ordering::Release);
}

/// Installs SIGUSR1 as the release of a lockstep hold (`--hold-at-cycle`): each SIGUSR1 lets
/// the loop go on past one hold. Only where holds are asked for (SIGUSR1 otherwise keeps its
/// default action).
pub fn install_hold_release() -> std::io::Result<()> {
    // SAFETY: as in `install`; the handler only touches an atomic.
    let rc = unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = on_release as extern "C" fn(libc::c_int) as usize;
        sa.sa_flags = libc::SA_RESTART;
        libc::sigemptyset(&mut sa.sa_mask);
        libc::sigaction(libc::SIGUSR1, &sa, std::ptr::null_mut())
    };
    if rc != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

/// SIGUSR1s received so far: the lockstep holds released. RT-safe.
pub fn hold_releases() -> u64 {
    HOLD_RELEASES.load(Ordering::Acquire)
}

/// Signals received so far and the last one's number (0 if none).
pub fn received() -> (u32, i32) {
    (
        SIGNALS.load(Ordering::Acquire),
        LAST_SIGNAL.load(Ordering::Relaxed),
    )
}

/// The process's stop flag: the signals above plus a programmatic flag (HTTP, callers).
#[derive(Debug, Clone, Default)]
pub struct SignalStop {
    /// Set to request a controlled stop without a signal.
    pub requested: Arc<AtomicBool>,
}

impl SignalStop {
    /// A flag that also reads `requested`.
    pub fn new(requested: Arc<AtomicBool>) -> Self {
        Self { requested }
    }
}

impl StopFlag for SignalStop {
    fn stop_requested(&self) -> bool {
        SIGNALS.load(Ordering::Acquire) > 0 || self.requested.load(Ordering::Relaxed)
    }
    fn immediate(&self) -> bool {
        SIGNALS.load(Ordering::Acquire) >= 2
    }
    fn reason(&self) -> StopReason {
        match received() {
            (0, _) => StopReason::Requested,
            (_, signal) => StopReason::Signal { signal },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_signal_requests_a_stop_second_disables_at_once() {
        let flag = SignalStop::default();
        assert!(!flag.stop_requested());
        assert_eq!(flag.reason(), StopReason::Requested);
        on_signal(libc::SIGTERM);
        assert!(flag.stop_requested());
        assert!(!flag.immediate());
        assert_eq!(flag.reason(), StopReason::Signal { signal: 15 });
        on_signal(libc::SIGINT);
        assert!(flag.immediate());
        assert_eq!(flag.reason(), StopReason::Signal { signal: 2 });
        SIGNALS.store(0, Ordering::Release);
    }
}
