//! The Master's cycle protocol, written once: a sans-I/O driver that owns the per-cycle order
//! (time base, the drain before SYNC, `begin_cycle`, the feedback wait, the drain after it,
//! `end_cycle`, the application step, overruns, the lockstep hold, the end conditions).
//!
//! The driver owns no socket and no clock: the bus sits behind [`CycleBus`] (poll, receive
//! with a timeout, send a batch) and the clock behind [`rig_rt::clock::Clock`] (now,
//! sleep-until). Its callers:
//!
//! - `runner::run_loop`: a real bus ([`SocketBus`] over UDP / SocketCAN / shm) and the
//!   monotonic clock;
//! - rig-tests' lockstep `Pair` (tests/tests/harness.rs): an in-memory pair with the emulator
//!   and a mock clock, [`FeedbackWait::UntilQuiet`];
//! - the cycle-cost bench and the fuzz checks' master bench: in-memory pairs, mock clock.
//!
//! (The master's own unit tests in `master/tests.rs` still step a scripted plant by hand.)
//!
//! # RT-safety
//!
//! [`CycleDriver::new`] allocates (the latency histograms); [`CycleDriver::cycle`] does not
//! allocate, lock, await or log (counted: `tests/driver_alloc.rs`), provided the bus, the
//! clock, the application and the stop flag do not. A lockstep hold
//! ([`LoopConfig::hold_at`]) sleeps, which lockstep can afford (it has no deadlines).

use rig_can::{BusStats, CanBus, CanFrame, Outbox};
use rig_rt::cycle::LoopState;
use rig_rt::time::Micros;

// The clock trait, the mock clock and the time type of the driver's API, for callers that do
// not depend on rig-rt themselves.
pub use rig_rt::clock::{Clock, MockClock};
pub use rig_rt::time::Nanos;

use crate::master::{Arrival, Master, Phase, StopReason};
use crate::runner::{
    hold, CycleApp, CycleTelemetry, LoopConfig, LoopStats, StopFlag, LOCKSTEP_SILENT_WAIT,
    RECENT_WAKES,
};

/// What a bus gave the driver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Received {
    /// A frame.
    Frame(CanFrame),
    /// Nothing yet (a timeout, or nothing waiting): the wait goes on while the window lasts.
    Nothing,
    /// Nothing will come this cycle: a broken bus, or an in-memory exchange gone quiet. The
    /// wait ends; lost feedback handling decides.
    Ended,
}

/// The bus as the cycle driver sees it. RT-safe implementations only.
pub trait CycleBus {
    /// A frame already waiting, without blocking.
    fn poll(&mut self) -> Received;
    /// The next frame, waiting up to `timeout`.
    fn recv_timeout(&mut self, timeout: Nanos) -> Received;
    /// Sends `out` in order; returns the frames that could not be sent.
    fn send(&mut self, out: &Outbox) -> u64;
    /// The bus's counters so far.
    fn stats(&self) -> BusStats {
        BusStats::default()
    }
    /// The master as it is before every send and receive: for simulated buses whose faults
    /// depend on its phase (test filters) or that check it between frames (the fuzz checks).
    /// Real buses ignore it. RT-safe.
    fn observe(&mut self, _master: &Master) {}
}

/// A [`CanBus`] (UDP, SocketCAN, shm, memory) as a [`CycleBus`].
#[derive(Debug)]
pub struct SocketBus<'a, B: CanBus + ?Sized>(pub &'a mut B);

impl<B: CanBus + ?Sized> CycleBus for SocketBus<'_, B> {
    fn poll(&mut self) -> Received {
        match self.0.try_recv() {
            Ok(Some(rx)) => Received::Frame(rx.frame),
            Ok(None) => Received::Nothing,
            Err(_) => Received::Ended,
        }
    }
    fn recv_timeout(&mut self, timeout: Nanos) -> Received {
        match self.0.recv_timeout(timeout.to_duration()) {
            Ok(Some(rx)) => Received::Frame(rx.frame),
            Ok(None) => Received::Nothing,
            Err(_) => Received::Ended,
        }
    }
    fn send(&mut self, out: &Outbox) -> u64 {
        if out.is_empty() {
            0
        } else {
            self.0.send_outbox(out)
        }
    }
    fn stats(&self) -> BusStats {
        self.0.stats()
    }
}

/// When a cycle's feedback wait ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FeedbackWait {
    /// At complete feedback, a settled bring-up pass (lockstep), the plant's end-of-answer
    /// marker (lockstep), the window's end or a bus that ended: the runner's wait.
    UntilComplete,
    /// Only when the bus says [`Received::Ended`] (or the window ends): for in-memory pairs
    /// whose exchange runs until it is quiet, so that answers to what the master sent after its
    /// feedback was complete still land in this cycle.
    UntilQuiet,
}

/// Whether the loop goes on after a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CycleEnd {
    /// Call [`CycleDriver::cycle`] again.
    Continue,
    /// The stop settled and the wind-down is over (or the stop bound was hit): call
    /// [`CycleDriver::finish`].
    Done,
}

/// What one cycle is driven with: the bus, the clock, the master, the application, the stop
/// flag and the telemetry it publishes to.
pub struct CycleIo<'a, B: ?Sized, C: ?Sized, A: ?Sized, S: ?Sized> {
    /// The bus.
    pub bus: &'a mut B,
    /// The clock (monotonic, or a mock).
    pub clock: &'a C,
    /// The master.
    pub master: &'a mut Master,
    /// The application.
    pub app: &'a mut A,
    /// The stop request polled every cycle.
    pub stop: &'a S,
    /// Where the counters go every cycle.
    pub telemetry: &'a CycleTelemetry,
}

impl<B: ?Sized, C: ?Sized, A: ?Sized, S: ?Sized> std::fmt::Debug for CycleIo<'_, B, C, A, S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CycleIo")
            .field("phase", &self.master.phase())
            .finish_non_exhaustive()
    }
}

// A host stall or an overrun an in-memory caller simulates (lockstep has neither).
#[derive(Debug, Default, Clone, Copy)]
struct Simulated {
    late: Option<(Nanos, u32)>,
    overrun: Option<u32>,
}

/// The cycle protocol's state between cycles; see the module doc.
#[derive(Debug, Clone)]
pub struct CycleDriver {
    stats: LoopStats,
    wait: FeedbackWait,
    start: Nanos,
    deadline: Nanos,
    first_sync: Option<Nanos>,
    recent_wakes: [Nanos; RECENT_WAKES],
    consecutive_overruns: u32,
    was_stopped: bool,
    settled_cycles: u32,
    lockstep_base: Micros,
    now: Micros,
    k: u64,
    holds: usize,
    silent: Nanos,
    out: Outbox,
    send_errors: u64,
    simulated: Simulated,
}

// Realtime: a cycle `late` past its deadline beyond the budget stops the run as a stall of
// this host (before any frame of the stall's aftermath is handed to the master, so that the
// drives' reaction to it is not taken for the cause). RT-safe.
fn check_stall(master: &mut Master, budget_periods: u32, late: Nanos, budget: Nanos, now: Micros) {
    if budget_periods > 0 && late > budget && matches!(master.phase(), Phase::Enable | Phase::Run) {
        master.stop(
            StopReason::CycleStall {
                late_us: late.to_micros().get(),
                budget_us: budget.to_micros().get(),
            },
            now.get(),
        );
    }
}

impl CycleDriver {
    /// A driver whose time starts now on `clock`. Allocates (the histograms): before the loop.
    pub fn new<C: Clock + ?Sized>(clock: &C, wait: FeedbackWait) -> Self {
        let start = clock.now();
        Self {
            stats: LoopStats::new(),
            wait,
            start,
            deadline: start,
            first_sync: None,
            recent_wakes: [Nanos::ZERO; RECENT_WAKES],
            consecutive_overruns: 0,
            was_stopped: false,
            settled_cycles: 0,
            lockstep_base: Micros::ZERO,
            now: Micros::ZERO,
            k: 0,
            holds: 0,
            silent: Nanos::ZERO,
            out: Outbox::default(),
            send_errors: 0,
            simulated: Simulated::default(),
        }
    }

    /// Application cycles run so far (the runner's `k`, the capture's rows).
    pub fn k(&self) -> u64 {
        self.k
    }

    /// The master's time base of the last cycle (`now_us`).
    pub fn now(&self) -> Micros {
        self.now
    }

    /// The statistics so far.
    pub fn stats(&self) -> &LoopStats {
        &self.stats
    }

    /// For in-memory callers: the next cycle's wake counts `late` past its deadline, judged by
    /// the realtime stall rule with a budget of `budget_periods` periods (0 = off). RT-safe.
    pub fn simulate_late_wake(&mut self, late: Nanos, budget_periods: u32) {
        self.simulated.late = Some((late, budget_periods));
    }

    /// For in-memory callers: the next cycle counts as an overrun, judged by the realtime
    /// overrun rule with `max_consecutive` (0 = off). RT-safe.
    pub fn simulate_overrun(&mut self, max_consecutive: u32) {
        self.simulated.overrun = Some(max_consecutive);
    }

    // `fill`'s frames onto the bus, failures counted. RT-safe.
    fn send<B: CycleBus + ?Sized>(
        &mut self,
        bus: &mut B,
        master: &mut Master,
        fill: impl FnOnce(&mut Master, &mut Outbox),
    ) {
        self.out.clear();
        fill(master, &mut self.out);
        if !self.out.is_empty() {
            bus.observe(master);
            self.send_errors += bus.send(&self.out);
        }
    }

    // Every frame waiting, handed to the master (answers sent at once), without blocking.
    // RT-safe.
    fn drain<B: CycleBus + ?Sized>(
        &mut self,
        bus: &mut B,
        master: &mut Master,
        now: Micros,
        arrival: Arrival,
    ) {
        loop {
            bus.observe(master);
            let Received::Frame(f) = bus.poll() else {
                return;
            };
            self.send(bus, master, |m, out| {
                m.on_frame(&f, now.get(), arrival, out)
            });
        }
    }

    /// One cycle, in the protocol's order. `sync`: send SYNC (as the mode allows; `false`
    /// runs a cycle without it, as a caller simulating a plant on its own clock does). RT-safe
    /// (see the module doc).
    pub fn cycle<B, C, A, S>(
        &mut self,
        io: &mut CycleIo<'_, B, C, A, S>,
        cfg: &LoopConfig,
        sync: bool,
    ) -> CycleEnd
    where
        B: CycleBus + ?Sized,
        C: Clock + ?Sized,
        A: CycleApp + ?Sized,
        S: StopFlag + ?Sized,
    {
        let (clock, stop, telemetry) = (io.clock, io.stop, io.telemetry);
        let bus = &mut *io.bus;
        let master = &mut *io.master;
        let app = &mut *io.app;
        let lockstep = cfg.timing.lockstep();
        let period = cfg.timing.period;
        let period_ns = period.max(Micros(1)).to_nanos();
        // Realtime: how far past a deadline a cycle may be (anywhere in its pass: asleep,
        // waiting for feedback or computing) before it counts as a stall of this host.
        let stall_budget = period_ns * u64::from(cfg.stall_budget_periods);
        let until_complete = self.wait == FeedbackWait::UntilComplete;
        let bringup = matches!(master.phase(), Phase::WaitBoot | Phase::Configure);
        let lockstep_bringup = lockstep && bringup;
        let k = self.k;
        let wake;
        // The master's time base: `k * T` (plus the bring-up in lockstep).
        let now;
        if lockstep {
            wake = clock.now();
            if lockstep_bringup {
                now = (wake - self.start).to_micros();
                self.lockstep_base = now;
            } else {
                now = self.lockstep_base + period * k;
            }
            if let Some((late, budget_periods)) = self.simulated.late.take() {
                let budget = period_ns * u64::from(budget_periods);
                check_stall(master, budget_periods, late, budget, now);
            }
        } else {
            clock.sleep_to(self.deadline);
            wake = clock.now();
            let late = wake.saturating_sub(self.deadline);
            self.stats.wake_latency.record(late.get());
            telemetry.wake_latency.record(late.get());
            self.recent_wakes[(k as usize) % RECENT_WAKES] = late;
            now = period * k;
            check_stall(master, cfg.stall_budget_periods, late, stall_budget, now);
        }
        self.now = now;

        master.set_wall_clock_us(wake.to_micros().get());
        // Fresh feedback only: whatever is waiting now arrived before this cycle's SYNC, so a
        // TPDO among it answers an earlier SYNC and counts as late (SDO answers, heartbeats
        // and EMCY are handled as usual).
        self.drain(bus, master, now, Arrival::Late);
        master.set_sync_enabled(sync && !lockstep_bringup);
        self.send(bus, master, |m, out| m.begin_cycle(now.get(), out));
        let sync_sent = clock.now();
        if !lockstep_bringup && self.first_sync.is_none() {
            self.first_sync = Some(wake);
        }
        let mut complete: Option<Nanos> = None;
        // Time blocked in the feedback wait (not the cycle's own work: see `LoopStats::compute`).
        let mut waited = Nanos::ZERO;

        // Collect feedback.
        let lockstep_cyclic = lockstep && !lockstep_bringup;
        // Lockstep waits for the whole answer (deterministic whatever the host's load); only a
        // plant that stays silent over consecutive cycles shortens the wait, so a lost plant
        // ends the run within the silence budget.
        let max_wait = Nanos::from_duration(cfg.lockstep_feedback_timeout);
        let silence_budget = Nanos::from_duration(cfg.lockstep_silence_budget);
        let first_wait = if self.silent > Nanos::ZERO {
            max_wait
                .min(silence_budget.saturating_sub(self.silent))
                .max(LOCKSTEP_SILENT_WAIT)
        } else {
            max_wait
        };
        let window_end = if lockstep_bringup {
            wake + Nanos(1_000_000)
        } else if lockstep {
            sync_sent + first_wait
        } else {
            self.deadline + Nanos((period_ns.get() as f64 * cfg.feedback_window) as u64)
        };
        loop {
            if !bringup && complete.is_none() && master.feedback_complete() {
                complete = Some(clock.now());
                if until_complete {
                    break;
                }
            }
            if until_complete {
                // Lockstep bring-up: on as soon as every answer is in (the window only bounds
                // the wait for one that does not come); realtime keeps its paced windows.
                if lockstep_bringup && master.bringup_settled() {
                    break;
                }
                // The plant's whole answer is in (its marker comes after every frame of it):
                // what is missing was not sent. Deterministic: no wall time decides it.
                if lockstep_cyclic && master.answer_ended() {
                    self.stats.answer_end_cycles += 1;
                    break;
                }
            }
            let t = clock.now();
            if t >= window_end {
                break;
            }
            bus.observe(master);
            let got = bus.recv_timeout(window_end - t);
            let back = clock.now();
            waited += back.saturating_sub(t);
            match got {
                Received::Frame(f) => {
                    if !lockstep {
                        // Stalled while waiting: the host's fault, whatever the frame says.
                        let late = back.saturating_sub(self.deadline);
                        check_stall(master, cfg.stall_budget_periods, late, stall_budget, now);
                    }
                    self.send(bus, master, |m, out| {
                        m.on_frame(&f, now.get(), Arrival::InCycle, out)
                    });
                }
                Received::Nothing => {}
                // A broken bus (or a quiet in-memory one): stop waiting this cycle; lost
                // feedback handling decides.
                Received::Ended => break,
            }
        }
        if lockstep_cyclic {
            let t = clock.now();
            if master.feedback_any() {
                self.silent = Nanos::ZERO;
            } else {
                self.silent += t.saturating_sub(sync_sent);
            }
        } else if !lockstep {
            let late = clock.now().saturating_sub(self.deadline);
            check_stall(master, cfg.stall_budget_periods, late, stall_budget, now);
        }
        // Whatever else is waiting (heartbeats, EMCY).
        self.drain(bus, master, now, Arrival::InCycle);
        if !bringup && master.phase() == Phase::Run {
            self.stats.feedback_run_cycles += 1;
        }
        if let Some(c) = complete {
            self.stats
                .feedback_latency
                .record(c.saturating_sub(sync_sent).get());
            if master.phase() == Phase::Run {
                self.stats.feedback_on_time_cycles += 1;
            }
        }
        master.end_cycle(now.get());

        if !lockstep_bringup {
            let t_s = (period * k).as_secs_f64();
            if lockstep {
                app.cycle_timing(0, 0);
            } else {
                app.cycle_timing(
                    self.deadline.get(),
                    wake.saturating_sub(self.deadline).get(),
                );
            }
            app.step(k, t_s, master);
            if master.phase() == Phase::Run {
                self.stats.run_cycles += 1;
            }
            self.k += 1;
            self.stats.cycles = self.k;
        }
        let k = self.k;
        // Refused by the bus, or by the full outbox (its count is cumulative).
        self.stats.send_errors = self.send_errors + self.out.overflowed();
        let done = clock.now();
        let exec = done.saturating_sub(wake);
        if !lockstep {
            // A stall anywhere in this pass counts like a late wake when judging the end.
            let slot = &mut self.recent_wakes[(k.wrapping_sub(1) as usize) % RECENT_WAKES];
            *slot = (*slot).max(done.saturating_sub(self.deadline));
        }
        self.stats.exec.record(exec.get());
        self.stats.compute.record(exec.saturating_sub(waited).get());
        telemetry.exec.record(exec.get());
        telemetry.publish(&self.stats, master, &bus.stats());

        let (overrun, max_overruns) = if lockstep {
            match self.simulated.overrun.take() {
                Some(max) => (true, max),
                None => (false, 0),
            }
        } else {
            self.deadline += period_ns;
            (done > self.deadline, cfg.max_consecutive_overruns)
        };
        if overrun {
            self.stats.overruns += 1;
            self.consecutive_overruns += 1;
            if max_overruns > 0
                && self.consecutive_overruns >= max_overruns
                && matches!(master.phase(), Phase::Enable | Phase::Run)
            {
                master.stop(
                    StopReason::Overruns {
                        count: self.consecutive_overruns,
                    },
                    now.get(),
                );
            }
            // Far behind: resynchronise instead of bursting to catch up.
            if !lockstep && done > self.deadline + period_ns * 10 {
                let behind = (done - self.deadline).get() / period_ns.get();
                self.deadline += period_ns * behind;
            }
        } else {
            self.consecutive_overruns = 0;
        }

        if lockstep && cfg.hold_at.get(self.holds) == Some(&k) {
            self.holds += 1;
            hold(clock, stop, telemetry, app, k, self.holds as u64);
        }
        // End conditions: a stop request or the bound starts the controlled stop; the loop
        // goes on until the master's stop settled (quick stop done, disable voltage reached),
        // then `wind_down_cycles` more, bounded by `quick_stop_cycles_cap`.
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
            if !self.was_stopped {
                self.was_stopped = true;
                self.stats.wake_latency_before_stop = self
                    .recent_wakes
                    .iter()
                    .copied()
                    .max()
                    .unwrap_or(Nanos::ZERO);
            }
            self.stats.cycles_after_stop += 1;
            if master.stop_settled() {
                self.settled_cycles += 1;
            }
            if self.settled_cycles > cfg.wind_down_cycles
                || self.stats.cycles_after_stop > cfg.quick_stop_cycles_cap()
            {
                return CycleEnd::Done;
            }
        }
        CycleEnd::Continue
    }

    /// After the last cycle: the final counters, [`CycleApp::stop`], the telemetry marked
    /// finished. Not on the cycle path.
    pub fn finish<B, C, A, S>(self, io: &mut CycleIo<'_, B, C, A, S>) -> LoopStats
    where
        B: CycleBus + ?Sized,
        C: Clock + ?Sized,
        A: CycleApp + ?Sized,
        S: StopFlag + ?Sized,
    {
        let mut stats = self.stats;
        stats.bus = io.bus.stats();
        stats.answer_end_markers = io.master.answer_end_markers();
        let end = io.clock.now();
        stats.wall_time_s = (end - self.start).as_secs_f64();
        stats.sync_wall_time_s = self
            .first_sync
            .map_or(0.0, |t| end.saturating_sub(t).as_secs_f64());
        io.app.stop(io.master);
        io.telemetry.publish(&stats, io.master, &stats.bus);
        io.telemetry.common.state.set(LoopState::Finished);
        stats
    }
}
