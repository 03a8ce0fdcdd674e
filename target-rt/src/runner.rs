//! The cycle loop: the only place where the master meets a bus and a clock.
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

use crate::master::{Master, Phase, StopReason};
use rig_rt::clock::Clock;
use rig_rt::cycle::{CycleTiming, FrameSender, LoopState};
use rig_rt::stats::LatencyHistogram;
use rig_rt::time::{Micros, Nanos};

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
#[derive(Debug)]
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
    fn new() -> Self {
        Self {
            cycles: 0,
            run_cycles: 0,
            overruns: 0,
            send_errors: 0,
            exec: LatencyHistogram::new(),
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
    fn publish(&self, stats: &LoopStats, master: &Master, bus: &BusStats) {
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

// Realtime: a cycle `late` past its deadline beyond the budget stops the run as a stall of
// this host (before any frame of the stall's aftermath is handed to the master, so that the
// drives' reaction to it is not taken for the cause). RT-safe.
fn check_stall(master: &mut Master, cfg: &LoopConfig, late: Nanos, budget: Nanos, now: Micros) {
    if cfg.stall_budget_periods > 0
        && late > budget
        && matches!(master.phase(), Phase::Enable | Phase::Run)
    {
        master.stop(
            StopReason::CycleStall {
                late_us: late.to_micros().get(),
                budget_us: budget.to_micros().get(),
            },
            now.get(),
        );
    }
}

// Every frame waiting in the socket, handed to the master (answers sent at once), without
// blocking. RT-safe.
fn drain<B: CanBus>(bus: &mut B, master: &mut Master, now: Micros, tx: &mut FrameSender) {
    while let Ok(Some(rx)) = bus.try_recv() {
        tx.send(bus, |out| master.on_frame(&rx.frame, now.get(), out));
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
pub fn hold<C: Clock, S: StopFlag + ?Sized, A: CycleApp>(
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
/// for the telemetry).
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
    let mut stats = LoopStats::new();
    let mut first_sync: Option<Nanos> = None;
    let mut recent_wakes = [Nanos::ZERO; RECENT_WAKES];
    let mut consecutive_overruns = 0u32;
    let mut was_stopped = false;
    let mut settled_cycles = 0u32;
    // Hard bound on the stop sequence (the master bounds its quick stop wait itself).
    let stop_cycle_cap = cfg.quick_stop_cycles_cap();
    let period = cfg.timing.period;
    let period_ns = period.max(Micros(1)).to_nanos();
    let lockstep = cfg.timing.lockstep();
    let mut tx = FrameSender::new();
    let start = clock.now();
    // Lockstep keeps bring-up on wall time, then counts cycles from its end.
    let mut lockstep_base = Micros::ZERO;
    let mut deadline = start;
    let mut k: u64 = 0;
    let mut holds = 0usize;
    // Lockstep's adaptive feedback wait (see `LoopConfig::lockstep_feedback_timeout`).
    let max_wait = Nanos::from_duration(cfg.lockstep_feedback_timeout);
    let silence_budget = Nanos::from_duration(cfg.lockstep_silence_budget);
    let mut silent = Nanos::ZERO;
    // Realtime: how far past a deadline a cycle may be (anywhere in its pass: asleep, waiting
    // for feedback or computing) before it counts as a stall of this host.
    let stall_budget = period_ns * u64::from(cfg.stall_budget_periods);

    loop {
        let bringup = matches!(master.phase(), Phase::WaitBoot | Phase::Configure);
        let lockstep_bringup = lockstep && bringup;
        let wake;
        // The master's time base: `k * T` (plus the bring-up in lockstep).
        let now;
        if lockstep {
            wake = clock.now();
            if lockstep_bringup {
                now = (wake - start).to_micros();
                lockstep_base = now;
            } else {
                now = lockstep_base + period * k;
            }
        } else {
            clock.sleep_to(deadline);
            wake = clock.now();
            let late = wake.saturating_sub(deadline);
            stats.wake_latency.record(late.get());
            telemetry.wake_latency.record(late.get());
            recent_wakes[(k as usize) % RECENT_WAKES] = late;
            now = period * k;
            check_stall(master, cfg, late, stall_budget, now);
        }

        master.set_wall_clock_us(wake.to_micros().get());
        // Fresh feedback only: whatever is waiting now arrived before this cycle's SYNC, so a
        // TPDO among it answers an earlier SYNC and counts as late (SDO answers, heartbeats
        // and EMCY are handled as usual).
        master.set_rx_late(true);
        drain(bus, master, now, &mut tx);
        master.set_rx_late(false);
        master.set_sync_enabled(!lockstep_bringup);
        tx.send(bus, |out| master.begin_cycle(now.get(), out));
        let sync_sent = clock.now();
        if !lockstep_bringup && first_sync.is_none() {
            first_sync = Some(wake);
        }
        let mut complete: Option<Nanos> = None;

        // Collect feedback.
        let lockstep_cyclic = lockstep && !lockstep_bringup;
        // Lockstep waits for the whole answer (deterministic whatever the host's load); only a
        // plant that stays silent over consecutive cycles shortens the wait, so a lost plant
        // ends the run within the silence budget.
        let first_wait = if silent > Nanos::ZERO {
            max_wait
                .min(silence_budget.saturating_sub(silent))
                .max(LOCKSTEP_SILENT_WAIT)
        } else {
            max_wait
        };
        let window_end = if lockstep_bringup {
            wake + Nanos(1_000_000)
        } else if lockstep {
            sync_sent + first_wait
        } else {
            deadline + Nanos((period_ns.get() as f64 * cfg.feedback_window) as u64)
        };
        loop {
            if !bringup && master.feedback_complete() {
                complete = Some(clock.now());
                break;
            }
            // Lockstep bring-up: on as soon as every answer is in (the window only bounds
            // the wait for one that does not come); realtime keeps its paced windows.
            if lockstep_bringup && master.bringup_settled() {
                break;
            }
            // The plant's whole answer is in (its marker comes after every frame of it): what
            // is missing was not sent. Deterministic: no wall time decides it.
            if lockstep_cyclic && master.answer_ended() {
                stats.answer_end_cycles += 1;
                break;
            }
            let t = clock.now();
            if t >= window_end {
                break;
            }
            match bus.recv_timeout((window_end - t).to_duration()) {
                Ok(Some(rx)) => {
                    if !lockstep {
                        // Stalled while waiting: the host's fault, whatever the frame says.
                        let late = clock.now().saturating_sub(deadline);
                        check_stall(master, cfg, late, stall_budget, now);
                    }
                    tx.send(bus, |out| master.on_frame(&rx.frame, now.get(), out));
                }
                Ok(None) => {}
                Err(_) => {
                    // A broken bus: stop waiting this cycle; lost feedback handling decides.
                    break;
                }
            }
        }
        if lockstep_cyclic {
            let t = clock.now();
            if master.feedback_any() {
                silent = Nanos::ZERO;
            } else {
                silent += t.saturating_sub(sync_sent);
            }
        } else if !lockstep {
            let late = clock.now().saturating_sub(deadline);
            check_stall(master, cfg, late, stall_budget, now);
        }
        // Whatever else is waiting (heartbeats, EMCY).
        drain(bus, master, now, &mut tx);
        if !bringup && master.phase() == Phase::Run {
            stats.feedback_run_cycles += 1;
        }
        if let Some(c) = complete {
            stats
                .feedback_latency
                .record(c.saturating_sub(sync_sent).get());
            if master.phase() == Phase::Run {
                stats.feedback_on_time_cycles += 1;
            }
        }
        master.end_cycle(now.get());

        if !lockstep_bringup {
            let t_s = (period * k).as_secs_f64();
            if lockstep {
                app.cycle_timing(0, 0);
            } else {
                app.cycle_timing(deadline.get(), wake.saturating_sub(deadline).get());
            }
            app.step(k, t_s, master);
            if master.phase() == Phase::Run {
                stats.run_cycles += 1;
            }
            k += 1;
            stats.cycles = k;
        }
        stats.send_errors = tx.send_errors();
        let done = clock.now();
        let exec = done.saturating_sub(wake);
        if !lockstep {
            // A stall anywhere in this pass counts like a late wake when judging the end.
            let slot = &mut recent_wakes[(k.wrapping_sub(1) as usize) % RECENT_WAKES];
            *slot = (*slot).max(done.saturating_sub(deadline));
        }
        stats.exec.record(exec.get());
        telemetry.exec.record(exec.get());
        telemetry.publish(&stats, master, &bus.stats());

        if !lockstep {
            deadline += period_ns;
            if done > deadline {
                stats.overruns += 1;
                consecutive_overruns += 1;
                if cfg.max_consecutive_overruns > 0
                    && consecutive_overruns >= cfg.max_consecutive_overruns
                    && matches!(master.phase(), Phase::Enable | Phase::Run)
                {
                    master.stop(
                        StopReason::Overruns {
                            count: consecutive_overruns,
                        },
                        now.get(),
                    );
                }
                // Far behind: resynchronise instead of bursting to catch up.
                if done > deadline + period_ns * 10 {
                    let behind = (done - deadline).get() / period_ns.get();
                    deadline += period_ns * behind;
                }
            } else {
                consecutive_overruns = 0;
            }
        }

        if lockstep && cfg.hold_at.get(holds) == Some(&k) {
            holds += 1;
            hold(clock, stop, telemetry, app, k, holds as u64);
        }
        // End conditions: a stop request or the bound starts the controlled stop; the loop
        // goes on until the master's stop settled (quick stop done, disable voltage reached),
        // then `wind_down_cycles` more, bounded by `stop_cycle_cap`.
        if stop.stop_requested() {
            master.stop(stop.reason(), now.get());
        }
        if stop.immediate() {
            master.disable_now(stop.reason(), now.get());
        }
        if cfg.max_cycles.is_some_and(|m| k >= m) {
            master.stop(StopReason::Requested, now.get());
        }
        if master.phase() == Phase::Stopped {
            if !was_stopped {
                was_stopped = true;
                stats.wake_latency_before_stop =
                    recent_wakes.iter().copied().max().unwrap_or(Nanos::ZERO);
            }
            stats.cycles_after_stop += 1;
            if master.stop_settled() {
                settled_cycles += 1;
            }
            if settled_cycles > cfg.wind_down_cycles || stats.cycles_after_stop > stop_cycle_cap {
                break;
            }
        }
    }
    stats.bus = bus.stats();
    stats.answer_end_markers = master.answer_end_markers();
    let end = clock.now();
    stats.wall_time_s = (end - start).as_secs_f64();
    stats.sync_wall_time_s = first_sync.map_or(0.0, |t| end.saturating_sub(t).as_secs_f64());
    app.stop(master);
    telemetry.publish(&stats, master, &stats.bus);
    telemetry.common.state.set(LoopState::Finished);
    stats
}
