//! The cycle loop: where the master meets the real bus and the monotonic clock. The order of
//! one cycle is [`crate::cycle`]'s (the driver every caller shares); this file holds the
//! loop's bounds, statistics, telemetry and the lockstep hold.
//!
//! Realtime: wake at absolute deadlines `start + k*T`, send RPDOs then SYNC, collect feedback
//! until `deadline + feedback_window`, run the application, count overruns.
//! Lockstep: bring-up (boot, SDO configuration) runs without SYNC; from NMT start on, every
//! cycle sends SYNC and waits for the complete feedback, however long it takes, so the plant
//! advances exactly one period per SYNC and the run is deterministic and unpaced. The wait
//! also ends at the plant's end-of-answer marker ([`rig_profile::LOCKSTEP_ANSWER_END_ID`],
//! sent after everything it sends in answer to the SYNC): a TPDO not in the answer is lost
//! (counted, the loss policy applies) without a wall-clock guess. A plant that sends no marker
//! (an older or foreign one, or one that stopped answering) gets the wait as before.

use std::sync::atomic::Ordering;
use std::time::Duration;

use rig_can::{BusStats, CanBus};

use crate::cycle::{CycleDriver, CycleEnd, CycleIo, FeedbackWait, SocketBus};
use crate::master::Master;
use rig_rt::clock::Clock;
use rig_rt::cycle::{CycleTiming, LoopState};
use rig_rt::stats::LatencyHistogram;
use rig_rt::time::Nanos;

pub use rig_rt::cycle::Mode;
// Their homes are leaves below this module (signals, telemetry); named here as before.
pub use crate::signals::StopFlag;
pub use crate::telemetry::CycleTelemetry;

/// Bounds and timing of a run.
#[derive(Debug, Clone)]
pub struct LoopConfig {
    /// Mode and SYNC period.
    pub timing: CycleTiming,
    /// Stop after this many SYNC cycles.
    pub max_cycles: Option<u64>,
    /// Feedback must arrive within this fraction of the period after SYNC (realtime).
    pub feedback_window: f64,
    /// Lockstep: the longest wait for a cycle's complete feedback. The wait does not adapt to
    /// the answers' wall timing (an adaptive wait declared frames of a plant delayed by the
    /// host lost, and lockstep runs stopped being deterministic): it ends early only at the
    /// plant's end-of-answer marker ([`rig_profile::LOCKSTEP_ANSWER_END_ID`]) and for a silent
    /// plant ([`LoopConfig::lockstep_silence_budget`]).
    pub lockstep_feedback_timeout: Duration,
    /// Lockstep: wall time the plant may stay silent (no feedback frame at all) over
    /// consecutive cycles; then the loop waits no more and the master's loss count ends the
    /// run quickly.
    pub lockstep_silence_budget: Duration,
    /// Cycles to keep sending (disable commands) after the stop settled, so drives switch off
    /// cleanly.
    pub wind_down_cycles: u32,
    /// Realtime: a wake later than this many periods after its deadline stops the run
    /// (controlled); 0 = off.
    pub stall_budget_periods: u32,
    /// Realtime: this many consecutive overruns stop the run (controlled); 0 = off.
    pub max_consecutive_overruns: u32,
    /// Lockstep only, ascending: before cycle N (after cycle N - 1's step, before the stop
    /// check) the loop parks until released ([`crate::signals::hold_releases`]) or a stop is
    /// requested, so that a signal, a kill or a foreign frame lands at an exact cycle (bench
    /// tests). `/status` shows `held_at`.
    pub hold_at: Vec<u64>,
}

impl LoopConfig {
    /// Most cycles the loop runs after a stop: the master's quick stop bound (0.5 s) plus
    /// twice the wind-down, at least 100.
    pub fn quick_stop_cycles_cap(&self) -> u64 {
        500_000 / self.timing.period.get().max(1) + 2 * u64::from(self.wind_down_cycles) + 100
    }
}

/// [`LoopConfig::wind_down_cycles`] by default: long enough for the drives' stop (see
/// [`LoopConfig::default`]).
pub const DEFAULT_WIND_DOWN_CYCLES: u32 = 40;

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            timing: CycleTiming::default(),
            max_cycles: Some(2000),
            feedback_window: 0.8,
            lockstep_feedback_timeout: Duration::from_millis(500),
            lockstep_silence_budget: Duration::from_millis(500),
            // Long enough for the drives' stop: the quick stop ramp, rest detection (5 ms) and
            // the brake engage delay (0x2110, 20 ms) at a 1 ms period, so the plant is safe
            // before target-rt exits (the in-process harness measures it).
            wind_down_cycles: DEFAULT_WIND_DOWN_CYCLES,
            stall_budget_periods: 3,
            max_consecutive_overruns: 20,
            hold_at: Vec::new(),
        }
    }
}

/// The application that runs inside each SYNC cycle after the feedback arrived, with a
/// lifecycle: wired at construction, [`CycleApp::start`] on the cycle thread before the first
/// cycle, [`CycleApp::step`] every SYNC cycle, [`CycleApp::stop`] after the last one.
pub trait CycleApp {
    /// Before the first cycle, on the cycle thread. Not on the cycle path: may allocate.
    fn start(&mut self, _master: &mut Master) {}

    /// This cycle's timing, just before [`CycleApp::step`]: the deadline on the monotonic
    /// clock and how late the thread woke, in ns (both 0 in lockstep, which has no deadlines,
    /// so that lockstep captures stay deterministic). RT-safe.
    fn cycle_timing(&mut self, _deadline_ns: u64, _wake_latency_ns: u64) {}

    /// One control step at cycle `cycle` (time `t_s = cycle * period`). Must be RT-safe.
    fn step(&mut self, cycle: u64, t_s: f64, master: &mut Master);

    /// After the last cycle, on the cycle thread: release what was wired in. Not on the cycle
    /// path.
    fn stop(&mut self, _master: &mut Master) {}

    /// A lockstep hold is about to park the loop ([`LoopConfig::hold_at`]): ask the record
    /// writers to put everything recorded so far on disk, so that a kill while parked loses
    /// nothing. RT-safe: a request, no waiting.
    fn request_flush(&mut self) {}

    /// True once what [`CycleApp::request_flush`] asked for is written (true when nothing was
    /// asked or nothing records). RT-safe.
    fn flushed(&self) -> bool {
        true
    }
}

/// Statistics of a finished loop.
#[derive(Debug, Clone)]
pub struct LoopStats {
    /// SYNC cycles run (the capture's rows).
    pub cycles: u64,
    /// Of those, cycles in the run phase.
    pub run_cycles: u64,
    /// Realtime deadline overruns.
    pub overruns: u64,
    /// Frames not sent (refused by the bus or by a full outbox).
    pub send_errors: u64,
    /// Execution time of each loop pass (wake to done).
    pub exec: LatencyHistogram,
    /// The pass's own work: [`LoopStats::exec`] less the time blocked in the feedback wait's
    /// `recv_timeout` (which `exec` holds up to the window's end when feedback is missing).
    /// Begin, frame handling and sends, end, the application step and the capture / record
    /// pushes; a received frame's kernel receive and record tap are in the wait.
    pub compute: LatencyHistogram,
    /// Realtime wake-up latency (actual wake minus deadline).
    pub wake_latency: LatencyHistogram,
    /// The bus's counters at the end.
    pub bus: BusStats,
    /// Wall time of the whole loop (s).
    pub wall_time_s: f64,
    /// Largest wake latency over the last [`RECENT_WAKES`] cycles before the master stopped
    /// (realtime; 0 in lockstep): tells a host stall from a silent plant.
    pub wake_latency_before_stop: Nanos,
    /// Cycles from the stop to the end of the loop.
    pub cycles_after_stop: u64,
    /// SYNC sent to the cycle's feedback complete (the plant's answer as the master sees
    /// it, bus included), for the cycles whose feedback completed.
    pub feedback_latency: LatencyHistogram,
    /// Run-phase cycles whose feedback was complete inside the window (realtime) or before
    /// the lockstep timeout.
    pub feedback_on_time_cycles: u64,
    /// Run-phase cycles at the same point (the denominator of the share on time).
    pub feedback_run_cycles: u64,
    /// Lockstep: cycles whose feedback wait the plant's end-of-answer marker ended with
    /// feedback missing (counted lost at once instead of after the timeout).
    pub answer_end_cycles: u64,
    /// Lockstep: the plant's end-of-answer markers received (one per answered SYNC; 0 for a
    /// plant that sends none).
    pub answer_end_markers: u64,
    /// Wall time from the first SYNC cycle to the end of the loop (lockstep: without the
    /// bring-up), for cycles per second and the rig-time / wall-time ratio.
    pub sync_wall_time_s: f64,
}

impl LoopStats {
    /// Zeroed statistics (allocates the histograms: before the loop).
    pub(crate) fn new() -> Self {
        Self {
            cycles: 0,
            run_cycles: 0,
            overruns: 0,
            send_errors: 0,
            exec: LatencyHistogram::new(),
            compute: LatencyHistogram::new(),
            wake_latency: LatencyHistogram::new(),
            bus: BusStats::default(),
            wall_time_s: 0.0,
            wake_latency_before_stop: Nanos::ZERO,
            cycles_after_stop: 0,
            feedback_latency: LatencyHistogram::new(),
            feedback_on_time_cycles: 0,
            feedback_run_cycles: 0,
            answer_end_cycles: 0,
            answer_end_markers: 0,
            sync_wall_time_s: 0.0,
        }
    }
}

/// Cycles of wake latency kept to judge an abnormal end.
pub const RECENT_WAKES: usize = 32;

/// Lockstep: the wait per cycle once the plant's silence spent its budget: short, so the
/// master's loss count ends the run of a lost plant quickly, yet long enough for a plant that
/// only skipped some SYNCs (its stall fault) to be heard again.
pub const LOCKSTEP_SILENT_WAIT: Nanos = Nanos(5_000_000);

pub use rig_rt::stats::AtomicHistogram;

// The cycle's publishing half of the telemetry (its type lives in crate::telemetry).
impl CycleTelemetry {
    // Once per cycle. RT-safe: relaxed stores only.
    pub(crate) fn publish(&self, stats: &LoopStats, master: &Master, bus: &BusStats) {
        self.phase.store(master.phase().code(), Ordering::Relaxed);
        self.cycles.store(stats.cycles, Ordering::Relaxed);
        self.run_cycles.store(stats.run_cycles, Ordering::Relaxed);
        self.overruns.store(stats.overruns, Ordering::Relaxed);
        self.missed_feedback
            .store(master.missed_feedback(), Ordering::Relaxed);
        self.late_feedback
            .store(master.late_feedback(), Ordering::Relaxed);
        self.common.publish_bus(bus, stats.send_errors);
        self.live.publish(master);
    }
}

/// Longest a lockstep hold waits for its release (a runner that died): then the run goes on.
const HOLD_GUARD: Nanos = Nanos(60_000_000_000);

/// Longest a hold waits for the record writers' flush before it shows `held_at` anyway (a
/// writer stuck on a full disk must not keep the run parked).
const FLUSH_GUARD: Nanos = Nanos(10_000_000_000);

/// Parks the lockstep loop before cycle `k` until the `n`th release
/// ([`crate::signals::hold_releases`]) or a stop request. First the application's records are
/// flushed ([`CycleApp::request_flush`]) and only then `held_at` shows `k`: whoever acts on
/// the parked process (a SIGKILL) finds every row up to cycle `k - 1` on disk. Lockstep has
/// no deadlines: waiting here is what a slow plant does to it anyway. Allocation-free
/// (atomics and sleeps; `tests/hold_alloc.rs` counts it).
pub fn hold<C: Clock + ?Sized, S: StopFlag + ?Sized, A: CycleApp + ?Sized>(
    clock: &C,
    stop: &S,
    telemetry: &CycleTelemetry,
    app: &mut A,
    k: u64,
    n: u64,
) {
    app.request_flush();
    let start = clock.now();
    let (flush_until, until) = (start + FLUSH_GUARD, start + HOLD_GUARD);
    while !app.flushed() && !stop.stop_requested() && clock.now() < flush_until {
        std::thread::sleep(Duration::from_micros(200));
    }
    telemetry.held_at.store(k, Ordering::Release);
    while crate::signals::hold_releases() < n && !stop.stop_requested() && clock.now() < until {
        std::thread::sleep(Duration::from_micros(200));
    }
    telemetry.held_at.store(0, Ordering::Release);
}

/// Runs the cycle loop until the cycle bound, a stop request, or the master stopping, and
/// publishes its counters and latencies to `telemetry` every cycle. Calls the application's
/// [`CycleApp::start`] before the first cycle and [`CycleApp::stop`] after the last.
/// Allocates only before the loop starts; the loop itself is RT-safe (relaxed atomic stores
/// for the telemetry). The order of one cycle is [`CycleDriver::cycle`]'s.
pub fn run_loop<B: CanBus, C: Clock, A: CycleApp, S: StopFlag + ?Sized>(
    bus: &mut B,
    clock: &C,
    master: &mut Master,
    app: &mut A,
    cfg: &LoopConfig,
    stop: &S,
    telemetry: &CycleTelemetry,
) -> LoopStats {
    app.start(master);
    telemetry.common.state.set(LoopState::Running);
    let mut driver = CycleDriver::new(clock, FeedbackWait::UntilComplete);
    let mut io = CycleIo {
        bus: &mut SocketBus(bus),
        clock,
        master,
        app,
        stop,
        telemetry,
    };
    while driver.cycle(&mut io, cfg, true) == CycleEnd::Continue {}
    driver.finish(&mut io)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::master::MasterConfig;
    use rig_can::{BusError, CanFrame, ReceivedFrame};
    use std::sync::atomic::{AtomicBool, AtomicU64};
    use std::sync::Arc;

    /// Time moves only when the loop sleeps, waits on the bus or the application works.
    #[derive(Clone, Default)]
    struct StepClock(Arc<AtomicU64>);

    impl StepClock {
        fn advance(&self, ns: u64) {
            self.0.fetch_add(ns, Ordering::Relaxed);
        }
    }

    impl Clock for StepClock {
        fn now_ns(&self) -> u64 {
            self.0.load(Ordering::Relaxed)
        }
        fn sleep_until(&self, deadline_ns: u64) {
            self.0.fetch_max(deadline_ns, Ordering::Relaxed);
        }
    }

    /// A bus nobody answers on: each wait lasts its whole timeout.
    struct SilentBus(StepClock);

    impl CanBus for SilentBus {
        fn send(&mut self, _frame: &CanFrame) -> Result<(), BusError> {
            Ok(())
        }
        fn try_recv(&mut self) -> Result<Option<ReceivedFrame>, BusError> {
            Ok(None)
        }
        fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<ReceivedFrame>, BusError> {
            self.0.advance(timeout.as_nanos() as u64);
            Ok(None)
        }
        fn stats(&self) -> BusStats {
            BusStats::default()
        }
        fn describe(&self) -> String {
            "silent".into()
        }
    }

    /// An application step that takes 30 us.
    struct Work(StepClock);

    impl CycleApp for Work {
        fn step(&mut self, _cycle: u64, _t_s: f64, _master: &mut Master) {
            self.0.advance(30_000);
        }
    }

    #[test]
    fn compute_time_is_the_pass_without_the_feedback_wait() {
        let clock = StepClock::default();
        let mut bus = SilentBus(clock.clone());
        let mut master = Master::new(MasterConfig::default()).unwrap();
        let mut app = Work(clock.clone());
        let cfg = LoopConfig {
            max_cycles: Some(20),
            ..LoopConfig::default()
        };
        let stats = run_loop(
            &mut bus,
            &clock,
            &mut master,
            &mut app,
            &cfg,
            &AtomicBool::new(false),
            &CycleTelemetry::new(),
        );
        assert!(stats.cycles >= 20, "{}", stats.cycles);
        // The passes of the bring-up wait to the window's end (0.8 of 1 ms), every pass works
        // 30 us: exec holds both, compute only the work.
        let (e, c) = (stats.exec.percentiles(), stats.compute.percentiles());
        assert!((829.0..=831.0).contains(&e.p99), "exec {e:?}");
        assert!((29.0..=31.0).contains(&c.p50), "compute {c:?}");
        assert!((29.0..=31.0).contains(&c.max), "compute {c:?}");
        assert_eq!(c.count, e.count);
    }
}
