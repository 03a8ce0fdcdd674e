//! target-rt's HTTP control plane: `rig_http`'s router over [`AppParams`], the cycle's
//! published [`CycleTelemetry`] and its signals, served by axum on a small tokio runtime whose
//! threads are apart from the cycle thread. The cycle never waits on anything here: it swaps in
//! parameter snapshots, pushes samples into a lock-free ring and stores atomics.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};

use rig_http::{CaptureHub, ControlPlane, SignalInfo, ViewPane};
use serde_json::json;

use crate::app::AppParams;
use crate::master::{DriveLive, LossKind, Master, StopReason};
use crate::runner::{CycleTelemetry, Mode};

/// Drives the live status shows.
pub const MAX_LIVE_DRIVES: usize = 4;

/// Drive states and the stop reason as the cycle last published them (for `/status`).
#[derive(Debug, Default)]
pub struct LiveStatus {
    // Per drive: node 0..8, NMT heartbeat byte 8..16 (valid 16), statusword 17..33 (valid
    // 33), last EMCY 34..50 (valid 50), its error register 51..59 (valid 59), lost 60..62
    // (1 feedback, 2 heartbeat), published 63.
    drives: [AtomicU64; MAX_LIVE_DRIVES],
    count: AtomicU8,
    stop_set: AtomicBool,
    // Written once by the cycle with try_lock (never waits), read by HTTP.
    stop: Mutex<Option<StopReason>>,
}

fn opt_bits(v: Option<u64>, shift: u32, width: u32) -> u64 {
    v.map_or(0, |x| ((x & ((1 << width) - 1)) | 1 << width) << shift)
}

fn get_bits(w: u64, shift: u32, width: u32) -> Option<u64> {
    ((w >> (shift + width)) & 1 == 1).then(|| (w >> shift) & ((1 << width) - 1))
}

impl LiveStatus {
    /// Stores the master's drive states and, once, its stop reason. RT-safe: relaxed stores
    /// and one `try_lock` (never waits) when the master has stopped.
    pub fn publish(&self, master: &Master) {
        let mut n = 0;
        while n < MAX_LIVE_DRIVES {
            let Some(d) = master.drive_live(n) else { break };
            self.store(n, &d);
            n += 1;
        }
        self.count.store(n as u8, Ordering::Relaxed);
        self.note_stop(master.stop_reason());
    }

    /// Stores drive `i`'s state (ignored past [`MAX_LIVE_DRIVES`]). RT-safe.
    pub fn store(&self, i: usize, d: &DriveLive) {
        let lost = match d.lost {
            None => 0,
            Some(LossKind::Feedback) => 1,
            Some(LossKind::Heartbeat) => 2,
        };
        let w = u64::from(d.node)
            | opt_bits(d.nmt.map(|s| u64::from(s.heartbeat_byte())), 8, 8)
            | opt_bits(d.statusword.map(u64::from), 17, 16)
            | opt_bits(d.last_emcy.map(u64::from), 34, 16)
            | opt_bits(d.error_register.map(u64::from), 51, 8)
            | lost << 60
            | 1 << 63;
        if let Some(slot) = self.drives.get(i) {
            slot.store(w, Ordering::Relaxed);
        }
    }

    /// Records the stop reason the first time there is one. RT-safe: one `try_lock`, retried
    /// at the next call if the HTTP side held the lock.
    pub fn note_stop(&self, reason: Option<StopReason>) {
        if let (false, Some(r)) = (self.stop_set.load(Ordering::Relaxed), reason) {
            if let Ok(mut g) = self.stop.try_lock() {
                *g = Some(r);
                self.stop_set.store(true, Ordering::Relaxed);
            }
        }
    }

    /// Why the run stopped, once the master has stopped. Off the cycle.
    pub fn stop_reason(&self) -> Option<StopReason> {
        self.stop.lock().ok().and_then(|g| *g)
    }

    /// The drives as `/status` shows them. Off the cycle.
    pub fn drives_json(&self) -> Vec<serde_json::Value> {
        let n = usize::from(self.count.load(Ordering::Relaxed)).min(MAX_LIVE_DRIVES);
        self.drives[..n]
            .iter()
            .map(|a| a.load(Ordering::Relaxed))
            .filter(|w| w >> 63 == 1)
            .map(|w| {
                let nmt = get_bits(w, 8, 8)
                    .and_then(|b| rig_canopen::nmt::NmtState::from_heartbeat_byte(b as u8).ok());
                let sw = get_bits(w, 17, 16).map(|s| s as u16);
                let state = sw.and_then(rig_cia402::PowerState::from_statusword);
                let emcy = get_bits(w, 34, 16).map(|c| c as u16);
                json!({
                    "node": w as u8,
                    "nmt": nmt.map_or_else(|| "unknown".to_owned(), |s| snake(&format!("{s:?}"))),
                    "cia402": state.map_or_else(|| "unknown".to_owned(), |s| snake(&format!("{s:?}"))),
                    "statusword": sw.map(|s| format!("0x{s:04X}")),
                    "error_register": get_bits(w, 51, 8).map(|r| format!("0x{r:02X}")),
                    "last_emcy": emcy.map(|c| format!("0x{c:04X}")),
                    "last_emcy_text": emcy.map(crate::master::emcy_text),
                    "lost": match (w >> 60) & 3 { 1 => Some("feedback"), 2 => Some("heartbeat"), _ => None },
                })
            })
            .collect()
    }
}

/// `OperationEnabled` -> `operation_enabled`.
fn snake(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 4);
    for (i, c) in s.chars().enumerate() {
        if c.is_ascii_uppercase() {
            if i > 0 {
                out.push('_');
            }
            out.push(c.to_ascii_lowercase());
        } else {
            out.push(c);
        }
    }
    out
}

/// Default address of target-rt's HTTP server.
pub const DEFAULT_HTTP_ADDR: &str = "127.0.0.1:8701";

pub use rig_http::{HttpArgs, HttpOptions, HttpServer, TOKEN_ENV};

/// What `/status` and `/metrics` report, read from the cycle's atomics.
pub struct TargetControl {
    telemetry: Arc<CycleTelemetry>,
    signals: Vec<SignalInfo>,
    mode: Mode,
    period_us: u64,
    axes: usize,
    hub: CaptureHub,
}

impl TargetControl {
    /// A control plane over `telemetry` publishing `signals` (the hub's layout).
    pub fn new(
        telemetry: Arc<CycleTelemetry>,
        signals: Vec<SignalInfo>,
        mode: Mode,
        period_us: u64,
        axes: usize,
        hub: CaptureHub,
    ) -> Self {
        Self {
            telemetry,
            signals,
            mode,
            period_us,
            axes,
            hub,
        }
    }
}

impl std::fmt::Debug for TargetControl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TargetControl")
            .field("mode", &self.mode)
            .field("period_us", &self.period_us)
            .field("axes", &self.axes)
            .finish_non_exhaustive()
    }
}

fn percentiles_json(p: &rig_rt::stats::Percentiles) -> serde_json::Value {
    json!({"p50": p.p50, "p99": p.p99, "max": p.max, "mean": p.mean, "count": p.count})
}

impl ControlPlane for TargetControl {
    fn status(&self) -> serde_json::Value {
        use std::sync::atomic::Ordering::Relaxed;
        let t = &self.telemetry;
        let c = &t.common;
        json!({
            "process": "target-rt",
            "state": c.state.get().as_str(),
            "phase": t.phase_name(),
            "mode": self.mode,
            "period_us": self.period_us,
            "axes": self.axes,
            "cycles": t.cycles.load(Relaxed),
            "run_cycles": t.run_cycles.load(Relaxed),
            "held_at": t.held_at.load(std::sync::atomic::Ordering::Acquire),
            "overruns": t.overruns.load(Relaxed),
            "missed_feedback": t.missed_feedback.load(Relaxed),
            "late_feedback": t.late_feedback.load(Relaxed),
            "send_errors": c.send_errors.load(Relaxed),
            "params_version": c.params_version.load(Relaxed),
            "params_applied_cycle": c.params_applied_at.load(Relaxed),
            "params_apply_errors": c.params_apply_errors.load(Relaxed),
            "exec_us": percentiles_json(&t.exec.percentiles()),
            "wake_latency_us": percentiles_json(&t.wake_latency.percentiles()),
            "bus": {
                "tx_frames": c.tx_frames.load(Relaxed),
                "rx_frames": c.rx_frames.load(Relaxed),
                "rx_rejected": c.rx_rejected.load(Relaxed),
            },
            "samples_dropped": self.hub.overflow_count(),
            "drives": t.live.drives_json(),
            "stop_reason": t.live.stop_reason(),
            "stop_message": t.live.stop_reason().map(|r| r.to_string()),
        })
    }

    fn default_view(&self) -> Vec<ViewPane> {
        let ctrl: Vec<&str> = self
            .signals
            .iter()
            .map(|s| s.name.as_str())
            .filter(|n| n.starts_with("ctrl."))
            .collect();
        let mut panes = vec![
            ViewPane::new(
                "Joint angle: reference vs measured",
                &["x.theta_ref", "x.theta", "y.theta_ref", "y.theta"],
                &[],
            ),
            ViewPane::new(
                "Force X: estimates vs sensor",
                &["x.f_est", "x.f_dob", "x.f_momentum", "x.f_sensor"],
                &["x.force_true_n"],
            ),
            ViewPane::new(
                "Force Y: estimate vs sensor",
                &["y.f_est", "y.f_sensor"],
                &["y.force_true_n"],
            ),
        ];
        if !ctrl.is_empty() {
            panes.push(ViewPane::new("Controller signals", &ctrl, &[]));
        }
        panes
    }

    fn metrics_text(&self) -> String {
        use rig_http::prometheus::{Metrics, Summary};
        use std::sync::atomic::Ordering::Relaxed;
        let t = &self.telemetry;
        let mut m = Metrics::new("target_rt");
        for (name, help, v) in [
            ("cycles_total", "Cycles run.", &t.cycles),
            (
                "run_cycles_total",
                "Cycles in the run phase.",
                &t.run_cycles,
            ),
            ("overruns_total", "Realtime deadline overruns.", &t.overruns),
            (
                "missed_feedback_total",
                "Feedback TPDOs missed in the run phase.",
                &t.missed_feedback,
            ),
            (
                "late_feedback_total",
                "Feedback TPDOs that arrived after their cycle (before the next SYNC).",
                &t.late_feedback,
            ),
            (
                "send_errors_total",
                "Frames that could not be sent.",
                &t.common.send_errors,
            ),
            (
                "bus_tx_frames_total",
                "CAN frames sent.",
                &t.common.tx_frames,
            ),
            (
                "bus_rx_frames_total",
                "CAN frames received.",
                &t.common.rx_frames,
            ),
            (
                "bus_rx_rejected_total",
                "CAN frames rejected as undecodable or invalid.",
                &t.common.rx_rejected,
            ),
        ] {
            m.counter(name, help, v.load(Relaxed));
        }
        m.gauge(
            "phase",
            "Master phase (0 wait_boot, 1 configure, 2 enable, 3 run, 4 stopped).",
            t.phase.load(Relaxed),
        );
        for (name, h) in [("wake_latency_us", &t.wake_latency), ("exec_us", &t.exec)] {
            let p = h.percentiles();
            m.summary(
                name,
                &format!("Cycle {name} (microseconds)."),
                Summary {
                    p50: p.p50,
                    p99: p.p99,
                    max: p.max,
                    sum: Some(p.mean * p.count as f64),
                    count: p.count,
                },
            );
        }
        m.into_text()
    }

    fn signals(&self) -> Vec<SignalInfo> {
        self.signals.clone()
    }
}

/// target-rt's started control plane.
pub struct TargetHttp {
    /// The server, if it is running.
    pub server: Option<HttpServer>,
    /// Cycle side of the parameter channel and its first snapshot.
    pub link: crate::app::ParamsLink,
    /// Sample sink for the cycle (`None` without a server).
    pub sink: Option<rig_http::SampleSink>,
}

impl std::fmt::Debug for TargetHttp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TargetHttp")
            .field("serving", &self.server.is_some())
            .field("link", &self.link)
            .field("sink", &self.sink.is_some())
            .finish()
    }
}

/// Starts target-rt's HTTP side for `initial` parameters: everything [`TargetHttp`] holds.
pub fn start(
    opts: &HttpOptions,
    initial: AppParams,
    telemetry: Arc<CycleTelemetry>,
    axis_names: &[&str],
    mode: Mode,
    period_us: u64,
) -> anyhow::Result<TargetHttp> {
    start_with(
        opts,
        initial,
        telemetry,
        axis_names,
        Vec::new(),
        mode,
        period_us,
    )
}

/// [`start`] with the controller's own signals after the axes' (`ctrl.<name>`,
/// [`crate::app::controller_http_signals`]).
pub fn start_with(
    opts: &HttpOptions,
    initial: AppParams,
    telemetry: Arc<CycleTelemetry>,
    axis_names: &[&str],
    controller_signals: Vec<SignalInfo>,
    mode: Mode,
    period_us: u64,
) -> anyhow::Result<TargetHttp> {
    let axes = axis_names.len();
    let mut signals = crate::app::http_signals(axis_names);
    signals.extend(controller_signals);
    let s = rig_http::cli::start(opts, initial, signals, "target-rt", |signals, hub| {
        TargetControl::new(telemetry, signals, mode, period_us, axes, hub)
    })?;
    Ok(TargetHttp {
        server: s.server,
        link: crate::app::ParamsLink {
            cycle_end: s.cycle_end,
            current: s.current,
        },
        sink: s.sink,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// /status's drive badges and stop reason come through the packed atomics.
    #[test]
    fn live_drives_and_stop_reason_round_trip() {
        use rig_canopen::nmt::NmtState;
        let l = LiveStatus::default();
        assert!(l.drives_json().is_empty() && l.stop_reason().is_none());
        l.store(
            0,
            &DriveLive {
                node: 1,
                nmt: Some(NmtState::Operational),
                statusword: Some(0x1237),
                last_emcy: None,
                error_register: None,
                lost: None,
            },
        );
        l.store(
            1,
            &DriveLive {
                node: 2,
                nmt: Some(NmtState::PreOperational),
                statusword: Some(0x0208),
                last_emcy: Some(0x2310),
                error_register: Some(0x03),
                lost: Some(LossKind::Heartbeat),
            },
        );
        l.count.store(2, Ordering::Relaxed);
        let d = l.drives_json();
        assert_eq!(
            d[0],
            json!({"node": 1, "nmt": "operational", "cia402": "operation_enabled",
                "statusword": "0x1237", "error_register": null, "last_emcy": null,
                "last_emcy_text": null, "lost": null})
        );
        assert_eq!(d[1]["nmt"], "pre_operational");
        assert_eq!(d[1]["cia402"], "fault");
        assert_eq!(d[1]["error_register"], "0x03");
        assert_eq!(d[1]["last_emcy"], "0x2310");
        assert_eq!(d[1]["last_emcy_text"], crate::master::emcy_text(0x2310));
        assert_eq!(d[1]["lost"], "heartbeat");
        // The first stop reason stays.
        l.note_stop(None);
        l.note_stop(Some(StopReason::DriveFault {
            node: 2,
            emcy_code: 0x2310,
        }));
        l.note_stop(Some(StopReason::Requested));
        assert_eq!(
            l.stop_reason(),
            Some(StopReason::DriveFault {
                node: 2,
                emcy_code: 0x2310
            })
        );
    }

    #[test]
    fn status_and_metrics_read_the_published_counters() {
        use std::sync::atomic::Ordering::Relaxed;
        let t = Arc::new(CycleTelemetry::new());
        t.cycles.store(1234, Relaxed);
        t.common.params_applied_at.store(77, Relaxed);
        t.phase.store(3, Relaxed);
        t.wake_latency.record(20_000);
        let sigs = crate::app::http_signals(&["x"]);
        let (hub, _sink) = CaptureHub::new(sigs.clone(), 16);
        let c = TargetControl::new(t, sigs, Mode::Realtime, 1000, 1, hub);
        let s = c.status();
        assert_eq!(s["cycles"], 1234);
        assert_eq!(s["phase"], "run");
        assert_eq!(s["state"], "starting");
        assert_eq!(s["params_applied_cycle"], 77);
        assert_eq!(s["wake_latency_us"]["max"], 20.0);
        let m = c.metrics_text();
        assert!(m.contains("target_rt_cycles_total 1234\n"), "{m}");
        assert!(
            m.contains("target_rt_wake_latency_us{quantile=\"1\"} 20\n"),
            "{m}"
        );
        assert_eq!(c.signals().len(), 2 + crate::app::HTTP_AXIS_SIGNALS.len());
        // The --http flags are tested in rig-http; without --http, this address.
        let d = HttpArgs::default().options(DEFAULT_HTTP_ADDR);
        assert_eq!(d.unwrap().unwrap().addr.port(), 8701);
    }
}
