//! The emulator's bus loop: the only place where the sans-I/O [`Emulator`] meets a bus and a
//! clock.
//!
//! Realtime: the plant runs on its own clock (the monotonic clock since start). The physics and
//! the drives' servo advance in ticks of one period whether or not SYNCs arrive; a SYNC samples
//! and latches, it does not drive time. While the master is silent, a truth row is still
//! written every tick (`sync_event` = 0), so a dead master's consequences are recorded.
//!
//! Lockstep: each SYNC advances the plant by exactly one period (deterministic). A master
//! silent for longer than [`LoopConfig::master_timeout`] of wall time (after its first SYNC)
//! counts as lost: the drives get the loss (their 0x6007 reaction) and the plant free-runs on
//! the wall clock until SYNCs return, recording truth as in realtime.
//!
//! Lockstep end-of-answer marker: after everything the plant sends in answer to a SYNC (the
//! SYNC's frames, then the poll's heartbeats and delayed frames due), the loop sends the
//! marker [`rig_profile::LOCKSTEP_ANSWER_END_ID`] ([`Emulator::lockstep_answer_end`]), so the
//! master ends its feedback wait there and counts a TPDO not in the answer as lost at once.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rig_can::{BusStats, CanBus};
use rig_capture::CaptureSink;
use rig_rt::cycle::{CycleTiming, FrameSender, LoopState};

use crate::emulator::{BringUpClock, Emulator, MonotonicClock, SyncTruth};
use crate::http::PlantLink;

pub use rig_rt::cycle::Mode;

/// Loop configuration.
#[derive(Debug, Clone)]
pub struct LoopConfig {
    /// Mode and period (the servo tick; in lockstep the step per SYNC).
    pub timing: CycleTiming,
    /// Exit after this long without any frame (wall time); `None` runs until stopped.
    pub idle_exit: Option<Duration>,
    /// Lockstep only: a master that sent a SYNC once and then none for this long (wall time)
    /// is lost. `None` disables the check.
    pub master_timeout: Option<Duration>,
    /// Lockstep only: after a master timeout the plant free-runs at most this much of its own
    /// time (s), then waits for the master; `None` free-runs until SYNCs return. Bounded, a
    /// silence's truth does not depend on how long it lasted in wall time (bench tests).
    pub free_run_max_s: Option<f64>,
    /// Lockstep only: send the end-of-answer marker after each SYNC's answer (default on;
    /// off behaves like a plant that predates it, for the master's fallback).
    pub answer_end_marker: bool,
}

impl LoopConfig {
    /// Default lockstep master timeout (wall time).
    pub const DEFAULT_MASTER_TIMEOUT: Duration = Duration::from_millis(1000);
}

pub use rig_profile::TRUTH_AXIS_SIGNALS;

/// Header of the truth capture.
///
/// `sync_event` is 1 for a row written at a SYNC and 0 for a row written by the plant's own
/// clock while the master was silent (realtime, or lockstep after a master timeout); such a
/// row repeats the last SYNC's `sync` and `sync_counter`.
///
/// The last column, `faults`, holds the bits of the faults in force at that row
/// ([`crate::faults::bits`]: 1 drop, 2 delay, 4 duplicate, 8 stall, 16 sensor stuck, 32 sensor
/// bias, 64 sensor noise, 128 sensor spike, 256 encoder jump, 512 drive fault, 1024
/// `tpdo_drop_probability`).
pub fn truth_header(axis_names: &[&str]) -> Vec<String> {
    truth_header_with_nodes(axis_names, &[])
}

/// Signals of each `--node` drive's axis in the truth, after `faults`, as
/// `node<ID>.<signal>` (docs/canopen.md, "The truth of --node drives"): true position
/// (encoder counts), velocity (counts/s), acceleration (counts/s²), motor torque (N·m), the
/// statusword, the power state ([`crate::emulator::power_state_code`]), the mode in force
/// (0x6061) and the holding brake (1 engaged).
pub const EDS_TRUTH_SIGNALS: [&str; 8] = [
    "position_counts",
    "velocity_counts_s",
    "acceleration_counts_s2",
    "torque_nm",
    "statusword",
    "state",
    "mode",
    "brake",
];

/// [`truth_header`] with the columns of the `--node` drives `nodes`
/// ([`Emulator::eds_truth_nodes`]) after `faults`; without nodes the header is
/// [`truth_header`]'s, unchanged.
pub fn truth_header_with_nodes(axis_names: &[&str], nodes: &[u8]) -> Vec<String> {
    let mut h = vec![
        "sync".to_string(),
        "sync_counter".to_string(),
        "t_s".to_string(),
        "sync_event".to_string(),
    ];
    for a in axis_names {
        for s in TRUTH_AXIS_SIGNALS {
            h.push(format!("{a}.{s}"));
        }
    }
    h.push("faults".to_string());
    for n in nodes.iter().take(crate::emulator::MAX_EDS_TRUTH) {
        for s in EDS_TRUTH_SIGNALS {
            h.push(format!("node{n}.{s}"));
        }
    }
    h
}

/// Values per truth row at most (4 leading columns, 3 axes, `faults`).
pub const TRUTH_ROW_MAX: usize = 4 + 3 * TRUTH_AXIS_SIGNALS.len() + 1;

/// Values per truth row at most with the `--node` columns.
const TRUTH_ROW_ALL: usize =
    TRUTH_ROW_MAX + crate::emulator::MAX_EDS_TRUTH * EDS_TRUTH_SIGNALS.len();

fn truth_row(t: &SyncTruth, sync_event: bool, row: &mut [f64; TRUTH_ROW_ALL]) -> usize {
    row[0] = t.sync_index as f64;
    row[1] = f64::from(t.sync_counter);
    row[2] = t.t_s;
    row[3] = if sync_event { 1.0 } else { 0.0 };
    let mut k = 4;
    for axis in 0..t.axis_count {
        let a = &t.axes[axis];
        let m = &t.meas[axis];
        let vals = [
            a.theta,
            a.omega,
            a.alpha,
            a.current_a,
            t.target_current_a[axis],
            a.motor_torque_nm,
            a.tau_friction,
            a.tau_gravity,
            a.tau_int,
            a.force_true_n,
            a.force_sensor_true_n,
            m.force_sensor_n,
            a.rope_tension_n,
            a.weight_n,
            f64::from(m.encoder_counts),
            if a.brake_engaged { 1.0 } else { 0.0 },
            a.tau_brake,
            f64::from(t.statusword[axis]),
        ];
        for v in vals {
            if k < row.len() {
                row[k] = v;
                k += 1;
            }
        }
    }
    if k < row.len() {
        row[k] = f64::from(t.faults);
        k += 1;
    }
    for e in &t.eds[..t.eds_count.min(t.eds.len())] {
        let vals = [
            e.position_counts,
            e.velocity_counts_s,
            e.acceleration_counts_s2,
            e.torque_nm,
            f64::from(e.statusword),
            f64::from(e.state),
            f64::from(e.mode),
            if e.brake { 1.0 } else { 0.0 },
        ];
        for v in vals {
            if k < row.len() {
                row[k] = v;
                k += 1;
            }
        }
    }
    k
}

/// What the loop did.
#[derive(Debug, Clone, Copy)]
pub struct LoopStats {
    /// The bus's counters at the end.
    pub bus: BusStats,
    /// Frames not sent (refused by the bus or by a full outbox).
    pub send_errors: u64,
    /// Wall time of the loop (s).
    pub wall_time_s: f64,
}

// At a SYNC boundary, before the SYNC is handled: swap in a pending parameter snapshot. It is
// in force for the physics interval that ends at this SYNC, i.e. from truth row `sync` =
// (SYNCs so far + 1) on. RT-safe (see `Emulator::apply_params` for the one exception).
fn apply_pending(link: &mut PlantLink, emu: &mut Emulator) {
    let sync = emu.stats().syncs + 1;
    if let Some(a) = link
        .cycle_end
        .apply_pending(&mut link.current, sync, emu.time_s())
    {
        let ok = emu.apply_params(&mut link.current).is_ok();
        link.telemetry
            .common
            .note_params_applied(a.version, sync, ok);
    }
}

/// Runs until `stop` or the idle time-out, writing every truth row to `truth`. With the HTTP
/// side (`link`): online parameters swapped in at SYNC boundaries, every truth row pushed to
/// the sample sink, counters published to the telemetry atomics. The loop is RT-safe (no
/// allocation; lock-free rings and relaxed atomic stores only). Calls
/// [`rig_params::ParamsCycleEnd::start`] (not RT-safe) once before the loop.
pub fn run_loop<B: CanBus + ?Sized>(
    bus: &mut B,
    emu: &mut Emulator,
    cfg: &LoopConfig,
    stop: &AtomicBool,
    mut truth: Option<&mut CaptureSink>,
    mut link: Option<&mut PlantLink>,
) -> LoopStats {
    if let Some(l) = link.as_deref_mut() {
        l.cycle_end.start(&mut l.current);
        let ok = emu.apply_params(&mut l.current).is_ok();
        let v = l.cycle_end.applied_version();
        l.telemetry
            .common
            .note_params_applied(v, emu.stats().syncs + 1, ok);
        l.telemetry.common.state.set(LoopState::Running);
    }
    let mut http_row = [0.0f64; crate::http::MAX_HTTP_VALUES];
    let start = Instant::now();
    let clock = MonotonicClock(start);
    let mut tx = FrameSender::new();
    let mut row = [0.0f64; TRUTH_ROW_ALL];
    let mut last_rx = Instant::now();
    let mode = cfg.timing.mode;
    // The emulator's time is f64 seconds (its API); the loop converts at that boundary.
    let period_s = cfg.timing.period.as_secs_f64();
    let period = period_s.max(1e-5);
    // Wall time of the last SYNC (lockstep master supervision).
    let mut last_sync_wall: Option<Instant> = None;
    // Lockstep after a master timeout: the plant free-runs on the wall clock from this plant
    // time / wall instant until a SYNC arrives.
    let mut free_run: Option<(f64, Instant)> = None;
    // Wall time the plant did not replay after a stall of its own longer than
    // MAX_REPLAY_TICKS (s): its clock resumes that much behind the wall clock.
    let mut skipped_s = 0.0f64;
    // The emulator's clock: lockstep the plant's time, realtime the wall clock since start.
    let now_s = |emu: &Emulator, free_run: &Option<(f64, Instant)>, skipped_s: f64| match (
        mode, free_run,
    ) {
        (Mode::Lockstep, None) => emu.time_s(),
        (Mode::Lockstep, Some((t0, w0))) => t0 + w0.elapsed().as_secs_f64() - skipped_s,
        (Mode::Realtime, _) => start.elapsed().as_secs_f64() - skipped_s,
    };
    emu.set_timing(
        cfg.timing.lockstep(),
        u32::try_from(cfg.timing.period.get()).unwrap_or(u32::MAX),
    );
    let boot_us = (now_s(emu, &free_run, skipped_s) * 1e6) as u64;
    tx.send(bus, |out| emu.boot(boot_us, out));
    let lockstep_period = cfg.timing.lockstep().then_some(period_s);

    let mut push_truth = |tr: &SyncTruth,
                          sync_event: bool,
                          truth: &mut Option<&mut CaptureSink>,
                          link: &mut Option<&mut PlantLink>| {
        if let Some(sink) = truth.as_deref_mut() {
            let n = truth_row(tr, sync_event, &mut row);
            sink.push(&row[..n]);
        }
        if let Some(sink) = link.as_deref_mut().and_then(|l| l.sink.as_mut()) {
            let n = crate::http::http_values(tr, &mut http_row);
            // A full ring drops the sample and counts it; the loop never waits.
            let _ = sink.push(tr.sync_index, tr.t_s, &http_row[..n]);
        }
    };

    // Lockstep: the SYNC this pass answered, for its end-of-answer marker after the poll.
    let mut answered: Option<rig_can::CanFrame> = None;

    while !stop.load(Ordering::Relaxed) {
        // Wake for the next frame or the plant's next servo tick, whichever comes first.
        // A free run at its bound waits for the master like lockstep does.
        let capped = matches!((free_run, cfg.free_run_max_s),
            (Some((t0, _)), Some(max)) if emu.time_s() + period > t0 + max + 1e-9);
        let wait = if !capped && (mode == Mode::Realtime || free_run.is_some()) {
            let ahead = emu.time_s() + period - now_s(emu, &free_run, skipped_s);
            Duration::from_secs_f64(ahead.clamp(0.0, 0.005))
        } else if emu.bring_up_timer_pending() {
            Duration::from_millis(1)
        } else {
            Duration::from_millis(5)
        };
        // Realtime stall fault: the plant does not read the bus (frames queue in the
        // socket); its physics runs on by the servo ticks below. In lockstep the emulator
        // itself swallows the stall's SYNCs (deterministic).
        let stalled_rt = mode == Mode::Realtime && emu.stalled();
        let rx = if stalled_rt {
            std::thread::sleep(wait);
            // The master is not seen while stalled: rows below are the plant's own.
            last_sync_wall = None;
            Ok(None)
        } else {
            bus.recv_timeout(wait)
        };
        if mode == Mode::Realtime || free_run.is_some() {
            // The plant's own clock, before the frame just read: every servo tick up to now,
            // supervision included (Emulator::servo_tick), so a frame read after this process
            // stalled (SIGSTOP, a host hiccup) finds the drives where their own time took
            // them. A stall beyond MAX_REPLAY_TICKS is replayed that far; the rest is skipped.
            let mut now = now_s(emu, &free_run, skipped_s);
            if let (Some((t0, _)), Some(max)) = (free_run, cfg.free_run_max_s) {
                now = now.min(t0 + max + 1e-9);
            }
            let silent = last_sync_wall.is_none_or(|w| w.elapsed().as_secs_f64() > 2.0 * period);
            let mut ticks = 0u32;
            while emu.time_s() + period <= now {
                if ticks >= MAX_REPLAY_TICKS {
                    skipped_s += now - emu.time_s();
                    break;
                }
                let tr = emu.servo_tick(period, tx.batch());
                if silent {
                    push_truth(tr, false, &mut truth, &mut link);
                }
                tx.flush(bus);
                ticks += 1;
            }
        }
        // Lockstep before the first SYNC: the bring-up clock (the monotonic clock since start)
        // drives the `--node` quirk timers (a no-op otherwise).
        emu.advance_bring_up_clock(clock.since_start_us());
        match rx {
            Ok(Some(rx)) => {
                last_rx = Instant::now();
                let is_sync = emu.is_sync(&rx.frame);
                if is_sync {
                    last_sync_wall = Some(last_rx);
                    // A master that comes back makes lockstep SYNC-driven again.
                    if free_run.take().is_some() {
                        skipped_s = 0.0;
                    }
                    if let Some(l) = link.as_deref_mut() {
                        apply_pending(l, emu);
                    }
                }
                let t = now_s(emu, &free_run, skipped_s);
                if let Some(tr) = emu.on_frame(&rx.frame, t, lockstep_period, tx.batch()) {
                    push_truth(tr, true, &mut truth, &mut link);
                    if cfg.answer_end_marker && mode == Mode::Lockstep {
                        answered = Some(rx.frame);
                    }
                }
                tx.flush(bus);
                if let Some(l) = link.as_deref() {
                    if is_sync {
                        l.telemetry
                            .sync_exec
                            .record(last_rx.elapsed().as_nanos() as u64);
                    }
                }
            }
            Ok(None) => {}
            Err(_) => std::thread::sleep(Duration::from_millis(1)),
        }
        if mode == Mode::Lockstep && free_run.is_none() {
            if let (Some(limit), Some(at)) = (cfg.master_timeout, last_sync_wall) {
                if at.elapsed() > limit {
                    tx.send(bus, |out| emu.on_master_silent(out));
                    free_run = Some((emu.time_s(), Instant::now()));
                    skipped_s = 0.0;
                    last_sync_wall = None;
                }
            }
        }
        let t = now_s(emu, &free_run, skipped_s);
        emu.advance_bring_up_clock(clock.since_start_us());
        tx.send(bus, |out| {
            emu.poll(t, out);
            // Last in the answer: after the SYNC's frames and the poll's.
            if let Some(m) = answered.take().and_then(|s| emu.lockstep_answer_end(&s)) {
                out.push(m);
            }
        });
        if let Some(l) = link.as_deref() {
            l.telemetry.publish(emu, &bus.stats(), tx.send_errors());
        }
        if let Some(idle) = cfg.idle_exit {
            if last_rx.elapsed() > idle {
                break;
            }
        }
    }
    if let Some(l) = link {
        l.cycle_end.stop();
        l.telemetry.publish(emu, &bus.stats(), tx.send_errors());
        l.telemetry.common.state.set(LoopState::Finished);
    }
    LoopStats {
        bus: bus.stats(),
        send_errors: tx.send_errors(),
        wall_time_s: start.elapsed().as_secs_f64(),
    }
}

/// Most servo ticks replayed after this process fell behind its clock (10 s at 1 ms): far
/// beyond every supervision time, so the drives have reacted within the replay. The rest of a
/// longer gap is not simulated: the plant's clock resumes that much behind the wall clock.
pub const MAX_REPLAY_TICKS: u32 = 10_000;
