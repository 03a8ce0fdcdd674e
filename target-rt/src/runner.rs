//! The cycle loop: the only place where the master meets a bus and a clock.
//!
//! Realtime: wake at absolute deadlines `start + k*T`, send RPDOs then SYNC, collect feedback
//! until `deadline + feedback_window`, run the application, count overruns.
//! Lockstep: bring-up (boot, SDO configuration) runs without SYNC; from NMT start on, every
//! cycle sends SYNC and waits for the complete feedback, however long it takes, so the plant
//! advances exactly one period per SYNC and the run is deterministic and unpaced.

use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::time::Duration;

use rig_can::{BusStats, CanBus};

use crate::master::{Master, Phase, StopReason};
use rig_can::Outbox;
use rig_rt::clock::Clock;
use rig_rt::stats::LatencyHistogram;

/// Timing mode of the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Paced by absolute deadlines on the monotonic clock.
    Realtime,
    /// Unpaced; one plant period per SYNC (the plant must run `--mode lockstep` too).
    Lockstep,
}

/// Bounds and timing of a run.
#[derive(Debug, Clone)]
pub struct LoopConfig {
    pub mode: Mode,
    pub period_us: u64,
    /// Stop after this many SYNC cycles.
    pub max_cycles: Option<u64>,
    /// Feedback must arrive within this fraction of the period after SYNC (realtime).
    pub feedback_window: f64,
    /// Lockstep: how long to wait for a cycle's feedback before counting it missing.
    pub lockstep_feedback_timeout: Duration,
    /// Cycles to keep sending (disable commands) after the stop settled, so drives switch off
    /// cleanly.
    pub wind_down_cycles: u32,
    /// Realtime: a wake later than this many periods after its deadline stops the run
    /// (controlled); 0 = off.
    pub stall_budget_periods: u32,
    /// Realtime: this many consecutive overruns stop the run (controlled); 0 = off.
    pub max_consecutive_overruns: u32,
}

impl LoopConfig {
    /// Most cycles the loop runs after a stop: the master's quick stop bound (0.5 s) plus
    /// twice the wind-down, at least 100.
    pub fn quick_stop_cycles_cap(&self) -> u64 {
        500_000 / self.period_us.max(1) + 2 * u64::from(self.wind_down_cycles) + 100
    }
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Realtime,
            period_us: 1000,
            max_cycles: Some(2000),
            feedback_window: 0.8,
            lockstep_feedback_timeout: Duration::from_millis(500),
            // Long enough for the drives' stop: the quick stop ramp, rest detection (5 ms) and
            // the brake engage delay (0x2110, 20 ms) at a 1 ms period, so the plant is safe
            // before target-rt exits (the in-process harness measures it).
            wind_down_cycles: 40,
            stall_budget_periods: 3,
            max_consecutive_overruns: 20,
        }
    }
}

/// The application that runs inside each SYNC cycle after the feedback arrived.
pub trait CycleApp {
    /// One control step at cycle `cycle` (time `t_s = cycle * period`). Must be RT-safe.
    fn step(&mut self, cycle: u64, t_s: f64, master: &mut Master);

    /// This cycle's timing, just before [`CycleApp::step`]: the deadline on the monotonic
    /// clock and how late the thread woke (both 0 in lockstep, which has no deadlines, so that
    /// lockstep captures stay deterministic). RT-safe.
    fn cycle_timing(&mut self, _deadline_ns: u64, _wake_latency_ns: u64) {}
}

/// Statistics of a finished loop.
pub struct LoopStats {
    pub cycles: u64,
    pub run_cycles: u64,
    pub overruns: u64,
    pub send_errors: u64,
    pub exec: LatencyHistogram,
    pub wake_latency: LatencyHistogram,
    pub bus: BusStats,
    pub wall_time_s: f64,
    pub outbox_overflow: u64,
    /// Largest wake latency (ns) over the last [`RECENT_WAKES`] cycles before the master
    /// stopped (realtime; 0 in lockstep): tells a host stall from a silent plant.
    pub wake_latency_before_stop_ns: u64,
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
    /// Wall time from the first SYNC cycle to the end of the loop (lockstep: without the
    /// bring-up), for cycles per second and the rig-time / wall-time ratio.
    pub sync_wall_time_s: f64,
}

/// Cycles of wake latency kept to judge an abnormal end.
pub const RECENT_WAKES: usize = 32;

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

// One batch per call (one `sendmmsg` on the UDP bus); nothing to do for an empty outbox.
fn send_all<B: CanBus>(bus: &mut B, out: &Outbox, errors: &mut u64) {
    if !out.is_empty() {
        *errors += bus.send_outbox(out);
    }
}

pub use rig_rt::stats::{AtomicHistogram, ATOMIC_HISTOGRAM_BUCKETS};

/// Where the cycle thread is, as published in [`CycleTelemetry::state`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CycleState {
    /// Not started yet.
    Starting = 0,
    /// In the loop.
    Running = 1,
    /// The loop ended.
    Finished = 2,
}

/// Counters the cycle publishes for `/status` and `/metrics`: atomics written by the cycle
/// (relaxed stores, RT-safe), read by the HTTP side.
#[derive(Default)]
pub struct CycleTelemetry {
    /// [`CycleState`] as u8.
    pub state: AtomicU8,
    /// Master [`Phase`] as u8 (0 wait_boot, 1 configure, 2 enable, 3 run, 4 stopped).
    pub phase: AtomicU8,
    /// Cycles counted (as in the capture's `cycle` column + 1).
    pub cycles: AtomicU64,
    /// Cycles in the run phase.
    pub run_cycles: AtomicU64,
    /// Realtime deadline overruns.
    pub overruns: AtomicU64,
    /// Feedback TPDOs missed in the run phase.
    pub missed_feedback: AtomicU64,
    /// Feedback TPDOs that arrived before the next SYNC was sent, answering an earlier one.
    pub late_feedback: AtomicU64,
    /// Frames that could not be sent.
    pub send_errors: AtomicU64,
    /// Bus frames sent.
    pub tx_frames: AtomicU64,
    /// Bus frames received.
    pub rx_frames: AtomicU64,
    /// Bus frames rejected (undecodable or invalid).
    pub rx_rejected: AtomicU64,
    /// Parameter version in force.
    pub params_version: AtomicU64,
    /// Cycle at which that version took effect.
    pub params_cycle: AtomicU64,
    /// Snapshots the application could not apply.
    pub params_apply_errors: AtomicU64,
    /// Wake-up latency (realtime): actual wake minus deadline.
    pub wake_latency: AtomicHistogram,
    /// Execution time of one cycle (wake to done).
    pub exec: AtomicHistogram,
    /// Drive states and the stop reason for the live view.
    pub live: crate::http::LiveStatus,
}

impl CycleTelemetry {
    /// Zeroed counters (allocates the histograms).
    pub fn new() -> Self {
        Self::default()
    }

    /// Records that parameter `version` took effect at `cycle`. RT-safe.
    pub fn note_params_applied(&self, version: u64, cycle: u64, ok: bool) {
        self.params_version.store(version, Ordering::Relaxed);
        self.params_cycle.store(cycle, Ordering::Relaxed);
        if !ok {
            self.params_apply_errors.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The published cycle state.
    pub fn cycle_state(&self) -> CycleState {
        match self.state.load(Ordering::Relaxed) {
            1 => CycleState::Running,
            2 => CycleState::Finished,
            _ => CycleState::Starting,
        }
    }

    /// The published master phase name (`wait_boot`, ..., `stopped`).
    pub fn phase_name(&self) -> &'static str {
        match self.phase.load(Ordering::Relaxed) {
            0 => "wait_boot",
            1 => "configure",
            2 => "enable",
            3 => "run",
            _ => "stopped",
        }
    }

    // Once per cycle. RT-safe: relaxed stores only.
    fn publish(&self, stats: &LoopStats, master: &Master, bus: BusStats) {
        let phase = match master.phase() {
            Phase::WaitBoot => 0,
            Phase::Configure => 1,
            Phase::Enable => 2,
            Phase::Run => 3,
            Phase::Stopped => 4,
        };
        self.phase.store(phase, Ordering::Relaxed);
        self.cycles.store(stats.cycles, Ordering::Relaxed);
        self.run_cycles.store(stats.run_cycles, Ordering::Relaxed);
        self.overruns.store(stats.overruns, Ordering::Relaxed);
        self.send_errors.store(stats.send_errors, Ordering::Relaxed);
        self.missed_feedback
            .store(master.missed_feedback(), Ordering::Relaxed);
        self.late_feedback
            .store(master.late_feedback(), Ordering::Relaxed);
        self.tx_frames.store(bus.tx_frames, Ordering::Relaxed);
        self.rx_frames.store(bus.rx_frames, Ordering::Relaxed);
        self.rx_rejected.store(bus.rx_rejected, Ordering::Relaxed);
        self.live.publish(master);
    }
}

/// Runs the cycle loop until the cycle bound, a stop request, or the master stopping.
/// Allocates only before the loop starts; the loop itself is RT-safe.
pub fn run_loop<B: CanBus, C: Clock, A: CycleApp, S: StopFlag + ?Sized>(
    bus: &mut B,
    clock: &C,
    master: &mut Master,
    app: &mut A,
    cfg: &LoopConfig,
    stop: &S,
) -> LoopStats {
    run_loop_with(bus, clock, master, app, cfg, stop, None)
}

/// [`run_loop`] that also publishes its counters and latencies to `telemetry` every cycle
/// (relaxed atomic stores: still RT-safe).
pub fn run_loop_with<B: CanBus, C: Clock, A: CycleApp, S: StopFlag + ?Sized>(
    bus: &mut B,
    clock: &C,
    master: &mut Master,
    app: &mut A,
    cfg: &LoopConfig,
    stop: &S,
    telemetry: Option<&CycleTelemetry>,
) -> LoopStats {
    if let Some(t) = telemetry {
        t.state.store(CycleState::Running as u8, Ordering::Relaxed);
    }
    let mut stats = LoopStats {
        cycles: 0,
        run_cycles: 0,
        overruns: 0,
        send_errors: 0,
        exec: LatencyHistogram::new(),
        wake_latency: LatencyHistogram::new(),
        bus: BusStats::default(),
        wall_time_s: 0.0,
        outbox_overflow: 0,
        wake_latency_before_stop_ns: 0,
        cycles_after_stop: 0,
        feedback_latency: LatencyHistogram::new(),
        feedback_on_time_cycles: 0,
        feedback_run_cycles: 0,
        sync_wall_time_s: 0.0,
    };
    let mut first_sync_ns: Option<u64> = None;
    let mut recent_wakes = [0u64; RECENT_WAKES];
    let mut consecutive_overruns = 0u32;
    let mut was_stopped = false;
    let mut settled_cycles = 0u32;
    // Hard bound on the stop sequence (the master bounds its quick stop wait itself).
    let stop_cycle_cap = cfg.quick_stop_cycles_cap();
    let period_ns = cfg.period_us.max(1) * 1_000;
    let mut out = Outbox::default();
    let start_ns = clock.now_ns();
    // Lockstep keeps bring-up on wall time, then counts cycles from its end.
    let mut lockstep_base_us = 0u64;
    let mut deadline_ns = start_ns;
    let mut k: u64 = 0;

    loop {
        let bringup = matches!(master.phase(), Phase::WaitBoot | Phase::Configure);
        let lockstep_bringup = cfg.mode == Mode::Lockstep && bringup;
        let wake_ns;
        let now_us;
        match cfg.mode {
            Mode::Realtime => {
                clock.sleep_until(deadline_ns);
                wake_ns = clock.now_ns();
                let late = wake_ns.saturating_sub(deadline_ns);
                stats.wake_latency.record(late);
                if let Some(t) = telemetry {
                    t.wake_latency.record(late);
                }
                recent_wakes[(k as usize) % RECENT_WAKES] = late;
                now_us = k * cfg.period_us;
                let budget_ns = u64::from(cfg.stall_budget_periods) * period_ns;
                if cfg.stall_budget_periods > 0
                    && late > budget_ns
                    && matches!(master.phase(), Phase::Enable | Phase::Run)
                {
                    master.stop(
                        StopReason::CycleStall {
                            late_us: late / 1_000,
                            budget_us: budget_ns / 1_000,
                        },
                        now_us,
                    );
                }
            }
            Mode::Lockstep => {
                wake_ns = clock.now_ns();
                if lockstep_bringup {
                    now_us = (wake_ns - start_ns) / 1_000;
                    lockstep_base_us = now_us;
                } else {
                    now_us = lockstep_base_us + k * cfg.period_us;
                }
            }
        }

        master.set_wall_clock_us(wake_ns / 1_000);
        // Fresh feedback only: whatever is waiting now arrived before this cycle's SYNC, so a
        // TPDO among it answers an earlier SYNC and counts as late (SDO answers, heartbeats
        // and EMCY are handled as usual).
        master.set_rx_late(true);
        while let Ok(Some(rx)) = bus.try_recv() {
            out.clear();
            master.on_frame(&rx.frame, now_us, &mut out);
            send_all(bus, &out, &mut stats.send_errors);
        }
        master.set_rx_late(false);
        out.clear();
        master.set_sync_enabled(!lockstep_bringup);
        master.begin_cycle(now_us, &mut out);
        send_all(bus, &out, &mut stats.send_errors);
        stats.outbox_overflow = out.overflowed();
        let sync_sent_ns = clock.now_ns();
        if !lockstep_bringup && first_sync_ns.is_none() {
            first_sync_ns = Some(wake_ns);
        }
        let mut complete_ns: Option<u64> = None;

        // Collect feedback.
        let window_end_ns = if lockstep_bringup {
            wake_ns + 1_000_000
        } else {
            match cfg.mode {
                Mode::Realtime => deadline_ns + (period_ns as f64 * cfg.feedback_window) as u64,
                Mode::Lockstep => wake_ns + cfg.lockstep_feedback_timeout.as_nanos() as u64,
            }
        };
        loop {
            if !bringup && master.feedback_complete() {
                complete_ns = Some(clock.now_ns());
                break;
            }
            let now = clock.now_ns();
            if now >= window_end_ns {
                break;
            }
            match bus.recv_timeout(Duration::from_nanos(window_end_ns - now)) {
                Ok(Some(rx)) => {
                    out.clear();
                    master.on_frame(&rx.frame, now_us, &mut out);
                    send_all(bus, &out, &mut stats.send_errors);
                }
                Ok(None) => {}
                Err(_) => {
                    // A broken bus: stop waiting this cycle; lost feedback handling decides.
                    break;
                }
            }
        }
        // Drain whatever else is waiting (heartbeats, EMCY) without blocking.
        while let Ok(Some(rx)) = bus.try_recv() {
            out.clear();
            master.on_frame(&rx.frame, now_us, &mut out);
            send_all(bus, &out, &mut stats.send_errors);
        }
        if !bringup && master.phase() == Phase::Run {
            stats.feedback_run_cycles += 1;
        }
        if let Some(c) = complete_ns {
            stats
                .feedback_latency
                .record(c.saturating_sub(sync_sent_ns));
            if master.phase() == Phase::Run {
                stats.feedback_on_time_cycles += 1;
            }
        }
        master.end_cycle(now_us);

        if !lockstep_bringup {
            let t_s = k as f64 * cfg.period_us as f64 * 1e-6;
            match cfg.mode {
                Mode::Realtime => {
                    app.cycle_timing(deadline_ns, wake_ns.saturating_sub(deadline_ns))
                }
                Mode::Lockstep => app.cycle_timing(0, 0),
            }
            app.step(k, t_s, master);
            if master.phase() == Phase::Run {
                stats.run_cycles += 1;
            }
            k += 1;
            stats.cycles = k;
        }
        let done_ns = clock.now_ns();
        stats.exec.record(done_ns.saturating_sub(wake_ns));
        if let Some(t) = telemetry {
            t.exec.record(done_ns.saturating_sub(wake_ns));
            t.publish(&stats, master, bus.stats());
        }

        if cfg.mode == Mode::Realtime {
            deadline_ns += period_ns;
            if done_ns > deadline_ns {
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
                        now_us,
                    );
                }
                // Far behind: resynchronise instead of bursting to catch up.
                if done_ns > deadline_ns + 10 * period_ns {
                    let behind = (done_ns - deadline_ns) / period_ns;
                    deadline_ns += behind * period_ns;
                }
            } else {
                consecutive_overruns = 0;
            }
        }

        // End conditions: a stop request or the bound starts the controlled stop; the loop
        // goes on until the master's stop settled (quick stop done, disable voltage reached),
        // then `wind_down_cycles` more, bounded by `stop_cycle_cap`.
        if stop.stop_requested() {
            master.stop(stop.reason(), now_us);
        }
        if stop.immediate() {
            master.disable_now(stop.reason(), now_us);
        }
        if cfg.max_cycles.is_some_and(|m| k >= m) {
            master.stop(StopReason::Requested, now_us);
        }
        if master.phase() == Phase::Stopped {
            if !was_stopped {
                was_stopped = true;
                stats.wake_latency_before_stop_ns = recent_wakes.iter().copied().max().unwrap_or(0);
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
    let end_ns = clock.now_ns();
    stats.wall_time_s = (end_ns - start_ns) as f64 * 1e-9;
    stats.sync_wall_time_s = first_sync_ns.map_or(0.0, |t| end_ns.saturating_sub(t) as f64 * 1e-9);
    if let Some(t) = telemetry {
        t.publish(&stats, master, stats.bus);
        t.state.store(CycleState::Finished as u8, Ordering::Relaxed);
    }
    stats
}
