//! Real-time plumbing shared by both processes' cycle threads: an injected [`clock::Clock`]
//! (monotonic with absolute sleeps, or a mock), typed [`time`], the [`cycle`] scaffold both
//! loops stand on (mode, loop state, frame sending, published counters), best-effort
//! [`thread`] setup (SCHED_FIFO, mlockall, affinity) and allocation-free latency [`stats`].

pub mod alloc_count;
pub mod clock;
pub mod cycle;
pub mod logging;
pub mod stats;
pub mod thread;
pub mod time;

pub use clock::{monotonic_now_ns, Clock, MockClock, MonotonicClock, SpinTailClock};
pub use cycle::{
    AtomicLoopState, BusArgError, CycleArgs, CycleTiming, FrameSender, LoopState, LoopTelemetry,
    Mode,
};
pub use stats::{AtomicHistogram, LatencyHistogram, Percentiles};
pub use thread::{
    keep_off_cpu, prefault_stack, setup_current_thread, tuned_cpu, KeepOffCpuError, RtSetup,
    Tuning, PREFAULT_STACK_BYTES, TUNED_SPIN_US,
};
pub use time::{Micros, Nanos};
