//! The emulator's bus loop: the only place where the sans-I/O [`Emulator`] meets a bus and a
//! clock. Lockstep: time is the plant's own (one period per SYNC). Realtime: time is the
//! monotonic clock since start.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use rig_can::{BusStats, CanBus, Outbox};
use rig_capture::CaptureSink;

use crate::emulator::{Emulator, SyncTruth};
use crate::http::PlantLink;

/// Timing mode of the plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Physics free-runs against the wall clock and samples on SYNC.
    Realtime,
    /// Each SYNC advances the physics by exactly one period.
    Lockstep,
}

/// Loop configuration.
#[derive(Debug, Clone)]
pub struct LoopConfig {
    pub mode: Mode,
    pub period_s: f64,
    /// Exit after this long without any frame (wall time); `None` runs until stopped.
    pub idle_exit: Option<Duration>,
}

/// Truth capture columns per axis.
pub const TRUTH_AXIS_SIGNALS: [&str; 15] = [
    "theta",
    "omega",
    "alpha",
    "current_a",
    "target_current_a",
    "motor_torque_nm",
    "tau_friction",
    "tau_gravity",
    "tau_int",
    "force_true_n",
    "force_sensor_true_n",
    "force_sensor_n",
    "rope_tension_n",
    "weight_n",
    "encoder_counts",
];

/// Header of the truth capture.
pub fn truth_header(axis_names: &[&str]) -> Vec<String> {
    let mut h = vec![
        "sync".to_string(),
        "sync_counter".to_string(),
        "t_s".to_string(),
    ];
    for a in axis_names {
        for s in TRUTH_AXIS_SIGNALS {
            h.push(format!("{a}.{s}"));
        }
    }
    h
}

fn truth_row(t: &SyncTruth, row: &mut [f64; 48]) -> usize {
    row[0] = t.sync_index as f64;
    row[1] = f64::from(t.sync_counter);
    row[2] = t.t_s;
    let mut k = 3;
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
    pub bus: BusStats,
    pub send_errors: u64,
    pub wall_time_s: f64,
}

fn send_all<B: CanBus + ?Sized>(bus: &mut B, out: &Outbox, errors: &mut u64) {
    for f in out.iter() {
        if bus.send(f).is_err() {
            *errors += 1;
        }
    }
}

/// Runs until `stop` or the idle time-out. The loop is RT-safe (no allocation).
pub fn run_loop<B: CanBus + ?Sized>(
    bus: &mut B,
    emu: &mut Emulator,
    cfg: &LoopConfig,
    stop: &AtomicBool,
    truth: Option<&mut CaptureSink>,
) -> LoopStats {
    run_loop_with(bus, emu, cfg, stop, truth, None)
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
        link.telemetry.note_params_applied(a.version, sync, ok);
    }
}

/// [`run_loop`] with the HTTP side: online parameters swapped in at SYNC boundaries, every
/// SYNC's truth pushed to the sample sink, counters published to the telemetry atomics. The
/// loop stays RT-safe: lock-free rings and relaxed atomic stores only. Calls
/// [`rig_params::ParamsCycleEnd::start`] (not RT-safe) once before the loop.
pub fn run_loop_with<B: CanBus + ?Sized>(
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
            .note_params_applied(v, emu.stats().syncs + 1, ok);
        l.telemetry.state.store(1, Ordering::Relaxed);
    }
    let mut http_row = [0.0f64; crate::http::MAX_HTTP_VALUES];
    let start = std::time::Instant::now();
    let mut out = Outbox::default();
    let mut send_errors = 0;
    let mut row = [0.0f64; 48];
    let mut last_rx = std::time::Instant::now();
    let now_s = |emu: &Emulator| match cfg.mode {
        Mode::Lockstep => emu.time_s(),
        Mode::Realtime => start.elapsed().as_secs_f64(),
    };
    out.clear();
    emu.boot((now_s(emu) * 1e6) as u64, &mut out);
    send_all(bus, &out, &mut send_errors);
    let lockstep_period = (cfg.mode == Mode::Lockstep).then_some(cfg.period_s);

    while !stop.load(Ordering::Relaxed) {
        match bus.recv_timeout(Duration::from_millis(5)) {
            Ok(Some(rx)) => {
                last_rx = std::time::Instant::now();
                out.clear();
                let is_sync = rx.frame.id() == 0x080;
                if is_sync {
                    if let Some(l) = link.as_deref_mut() {
                        apply_pending(l, emu);
                    }
                }
                let t = now_s(emu);
                if let Some(tr) = emu.on_frame(&rx.frame, t, lockstep_period, &mut out) {
                    if let Some(sink) = truth.as_deref_mut() {
                        let n = truth_row(tr, &mut row);
                        sink.push(&row[..n]);
                    }
                    if let Some(sink) = link.as_deref_mut().and_then(|l| l.sink.as_mut()) {
                        let n = crate::http::http_values(tr, &mut http_row);
                        // A full ring drops the sample and counts it; the loop never waits.
                        let _ = sink.push(tr.sync_index, tr.t_s, &http_row[..n]);
                    }
                }
                send_all(bus, &out, &mut send_errors);
                if let Some(l) = link.as_deref() {
                    if is_sync {
                        l.telemetry
                            .sync_exec
                            .record(last_rx.elapsed().as_nanos() as u64);
                    }
                    l.telemetry.publish(&emu.stats(), &bus.stats(), send_errors);
                }
            }
            Ok(None) => {}
            Err(_) => std::thread::sleep(Duration::from_millis(1)),
        }
        out.clear();
        emu.poll(now_s(emu), &mut out);
        send_all(bus, &out, &mut send_errors);
        if let Some(idle) = cfg.idle_exit {
            if last_rx.elapsed() > idle {
                break;
            }
        }
    }
    if let Some(l) = link {
        l.cycle_end.stop();
        l.telemetry.publish(&emu.stats(), &bus.stats(), send_errors);
        l.telemetry.state.store(2, Ordering::Relaxed);
    }
    LoopStats {
        bus: bus.stats(),
        send_errors,
        wall_time_s: start.elapsed().as_secs_f64(),
    }
}
