//! target-rt's HTTP control plane: `rig_http`'s router over [`AppParams`], the cycle's
//! published [`CycleTelemetry`] and its signals, served by axum on a small tokio runtime whose
//! threads are apart from the cycle thread. The cycle never waits on anything here: it swaps in
//! parameter snapshots, pushes samples into a lock-free ring and stores atomics.

use std::sync::Arc;

use rig_http::{CaptureHub, ControlPlane, SignalInfo, ViewPane};
use serde_json::json;

use crate::app::AppParams;
use crate::telemetry::CycleTelemetry;
use rig_rt::cycle::Mode;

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
        ]
        .into_iter()
        .chain(t.common.bus_counters())
        {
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
