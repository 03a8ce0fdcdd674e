//! The cycle loop: the only place where the master meets a bus and a clock.
//!
//! Realtime: wake at absolute deadlines `start + k*T`, send RPDOs then SYNC, collect feedback
//! until `deadline + feedback_window`, run the application, count overruns.
//! Lockstep: bring-up (boot, SDO configuration) runs without SYNC; from NMT start on, every
//! cycle sends SYNC and waits for the complete feedback, however long it takes, so the plant
//! advances exactly one period per SYNC and the run is deterministic and unpaced.

use std::time::Duration;

use rig_can::{BusStats, CanBus};

use rig_rt::clock::Clock;
use crate::master::{Master, Phase};
use rig_can::Outbox;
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
    /// Cycles to keep sending (disable commands) after the end, so drives switch off cleanly.
    pub wind_down_cycles: u32,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Realtime,
            period_us: 1000,
            max_cycles: Some(2000),
            feedback_window: 0.8,
            lockstep_feedback_timeout: Duration::from_millis(500),
            wind_down_cycles: 10,
        }
    }
}

/// The application that runs inside each SYNC cycle after the feedback arrived.
pub trait CycleApp {
    /// One control step at cycle `cycle` (time `t_s = cycle * period`). Must be RT-safe.
    fn step(&mut self, cycle: u64, t_s: f64, master: &mut Master);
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
}

/// A stop request the loop polls once per cycle (for signals or an HTTP command).
pub trait StopFlag {
    /// True when the run should end.
    fn stop_requested(&self) -> bool;
}

impl StopFlag for std::sync::atomic::AtomicBool {
    fn stop_requested(&self) -> bool {
        self.load(std::sync::atomic::Ordering::Relaxed)
    }
}

fn send_all<B: CanBus>(bus: &mut B, out: &Outbox, errors: &mut u64) {
    for f in out.iter() {
        if bus.send(f).is_err() {
            *errors += 1;
        }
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
    };
    let period_ns = cfg.period_us.max(1) * 1_000;
    let mut out = Outbox::default();
    let start_ns = clock.now_ns();
    // Lockstep keeps bring-up on wall time, then counts cycles from its end.
    let mut lockstep_base_us = 0u64;
    let mut deadline_ns = start_ns;
    let mut k: u64 = 0;
    let mut wind_down_left: Option<u32> = None;
    let mut cycles_after_stop = 0u32;

    loop {
        let bringup = matches!(master.phase(), Phase::WaitBoot | Phase::Configure);
        let lockstep_bringup = cfg.mode == Mode::Lockstep && bringup;
        let wake_ns;
        let now_us;
        match cfg.mode {
            Mode::Realtime => {
                clock.sleep_until(deadline_ns);
                wake_ns = clock.now_ns();
                stats.wake_latency.record(wake_ns.saturating_sub(deadline_ns));
                now_us = k * cfg.period_us;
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

        out.clear();
        master.set_sync_enabled(!lockstep_bringup);
        master.begin_cycle(now_us, &mut out);
        send_all(bus, &out, &mut stats.send_errors);
        stats.outbox_overflow = out.overflowed();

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
        master.end_cycle(now_us);

        if !lockstep_bringup {
            let t_s = k as f64 * cfg.period_us as f64 * 1e-6;
            app.step(k, t_s, master);
            if master.phase() == Phase::Run {
                stats.run_cycles += 1;
            }
            k += 1;
            stats.cycles = k;
        }
        let done_ns = clock.now_ns();
        stats.exec.record(done_ns.saturating_sub(wake_ns));

        if cfg.mode == Mode::Realtime {
            deadline_ns += period_ns;
            if done_ns > deadline_ns {
                stats.overruns += 1;
                // Far behind: resynchronise instead of bursting to catch up.
                if done_ns > deadline_ns + 10 * period_ns {
                    let behind = (done_ns - deadline_ns) / period_ns;
                    deadline_ns += behind * period_ns;
                }
            }
        }

        // End conditions.
        if let Some(left) = wind_down_left.as_mut() {
            if *left == 0 {
                break;
            }
            *left -= 1;
            continue;
        }
        let bound_hit = cfg.max_cycles.is_some_and(|m| k >= m);
        if bound_hit || stop.stop_requested() {
            master.stop(crate::master::StopReason::Requested, now_us);
            wind_down_left = Some(cfg.wind_down_cycles);
            continue;
        }
        if master.phase() == Phase::Stopped {
            // A fault or a lost node: keep commanding "disabled" briefly, then end.
            cycles_after_stop += 1;
            if cycles_after_stop > cfg.wind_down_cycles {
                break;
            }
        }
    }
    stats.bus = bus.stats();
    stats.wall_time_s = (clock.now_ns() - start_ns) as f64 * 1e-9;
    stats
}
