//! The plant's HTTP control plane: `rig_http`'s router over [`PlantParams`], the bus loop's
//! published [`PlantTelemetry`] and the ground-truth signals, served by axum on a small tokio
//! runtime whose threads are apart from the bus loop. The loop never waits on anything here.

use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;

use rig_http::{CaptureHub, ControlPlane, SignalInfo, ViewPane};
use serde_json::json;

use crate::params::PlantParams;
use crate::runner::Mode;

/// Default address of the plant's HTTP server.
pub const DEFAULT_HTTP_ADDR: &str = "127.0.0.1:8702";

/// Per-axis truth signals published over HTTP, with units.
pub const HTTP_AXIS_SIGNALS: [(&str, &str, &str); 9] = [
    ("theta", "rad", "true joint angle"),
    ("omega", "rad/s", "true joint velocity"),
    ("current_a", "A", "true motor current"),
    (
        "tau_friction",
        "N·m",
        "true friction torque (load convention)",
    ),
    ("tau_int", "N·m", "true interaction torque"),
    (
        "force_true_n",
        "N",
        "true interaction force at the lever end",
    ),
    (
        "force_sensor_n",
        "N",
        "force sensor reading (noise, bias, filter, delay)",
    ),
    ("weight_n", "N", "weight on the rope"),
    ("encoder_counts", "counts", "encoder reading"),
];

/// Most values one sample holds (3 axes).
pub const MAX_HTTP_VALUES: usize = 3 * HTTP_AXIS_SIGNALS.len();

/// The HTTP signal list for these axes: `<axis>.<signal>`.
pub fn http_signals(axis_names: &[&str]) -> Vec<SignalInfo> {
    let mut v = Vec::new();
    for a in axis_names.iter().take(3) {
        for (s, unit, desc) in HTTP_AXIS_SIGNALS {
            v.push(SignalInfo::new(&format!("{a}.{s}"), unit, desc));
        }
    }
    v
}

/// Fills `out` with the [`http_signals`] values of one SYNC; returns how many. RT-safe.
pub fn http_values(t: &crate::emulator::SyncTruth, out: &mut [f64; MAX_HTTP_VALUES]) -> usize {
    let mut n = 0;
    for axis in 0..t.axis_count.min(3) {
        let a = &t.axes[axis];
        let m = &t.meas[axis];
        for v in [
            a.theta,
            a.omega,
            a.current_a,
            a.tau_friction,
            a.tau_int,
            a.force_true_n,
            m.force_sensor_n,
            a.weight_n,
            f64::from(m.encoder_counts),
        ] {
            if let Some(slot) = out.get_mut(n) {
                *slot = v;
                n += 1;
            }
        }
    }
    n
}

pub use rig_rt::stats::AtomicHistogram;

/// `{p50, p99, max, mean, count}` (us) of a histogram, as /status shows it. Off the loop.
pub fn summary(h: &AtomicHistogram) -> serde_json::Value {
    serde_json::to_value(h.percentiles()).unwrap_or(serde_json::Value::Null)
}

/// Counters the bus loop publishes (relaxed atomic stores, RT-safe); read by the HTTP side.
#[derive(Debug, Default)]
pub struct PlantTelemetry {
    /// What every loop publishes: state, bus counters, send errors, parameters in force
    /// (`params_applied_at` is the SYNC index from which they are in force).
    pub common: rig_rt::LoopTelemetry,
    /// SYNCs handled (the truth capture's `sync` of the last one).
    pub syncs: AtomicU64,
    /// Frames received.
    pub frames_in: AtomicU64,
    /// Malformed frames.
    pub malformed_frames: AtomicU64,
    /// Physics errors.
    pub physics_errors: AtomicU64,
    /// TPDOs dropped by the impairment.
    pub tpdo_dropped: AtomicU64,
    /// Time from receiving a SYNC to having sent its answers.
    pub sync_exec: AtomicHistogram,
    /// Per drive: NMT, CiA 402 state, error register, last EMCY, brake (packed words).
    pub drives: [DriveTelemetry; crate::emulator::MAX_AXES],
    /// Drives published.
    pub drive_count: AtomicU8,
    /// Lockstep masters declared lost by the wall-clock timeout.
    pub master_timeouts: AtomicU64,
    /// Servo ticks of the plant's own clock.
    pub servo_ticks: AtomicU64,
}

const POWER_STATES: [rig_cia402::PowerState; 8] = rig_cia402::PowerState::ALL;

/// One drive's status as two relaxed atomic words (the loop stores, HTTP loads; a reader may
/// see the two words of different ticks, which /status tolerates).
#[derive(Debug, Default)]
pub struct DriveTelemetry {
    // statusword 0..16, last EMCY 16..32, error register 32..40, NMT heartbeat byte 40..48,
    // power state index 48..52, brake 52, mode 53..61, valid 63.
    word: AtomicU64,
    // node id 0..8, error code 0x603F 8..24.
    ids: AtomicU64,
}

impl DriveTelemetry {
    /// Stores `s`. RT-safe.
    pub fn store(&self, s: &crate::drive::DriveStatus, state: rig_cia402::PowerState, nmt: u8) {
        let ps = POWER_STATES.iter().position(|p| *p == state).unwrap_or(0) as u64;
        let w = u64::from(s.statusword)
            | u64::from(s.last_emcy) << 16
            | u64::from(s.error_register) << 32
            | u64::from(nmt) << 40
            | ps << 48
            | u64::from(s.brake_engaged) << 52
            | u64::from(s.mode as u8) << 53
            | 1 << 63;
        self.word.store(w, Ordering::Relaxed);
        self.ids.store(
            u64::from(s.node) | u64::from(s.error_code) << 8,
            Ordering::Relaxed,
        );
    }

    /// The status as JSON, `None` before the first store. Off the loop.
    pub fn to_json(&self) -> Option<serde_json::Value> {
        let w = self.word.load(Ordering::Relaxed);
        if w >> 63 == 0 {
            return None;
        }
        let ids = self.ids.load(Ordering::Relaxed);
        let state = POWER_STATES[((w >> 48) & 0x7) as usize];
        let nmt = rig_canopen::nmt::NmtState::from_heartbeat_byte((w >> 40) as u8)
            .map(rig_canopen::nmt::NmtState::name)
            .unwrap_or("unknown");
        let emcy = (w >> 16) as u16;
        Some(json!({
            "node": ids as u8,
            "nmt": nmt,
            "cia402": state.name(),
            "statusword": format!("0x{:04X}", w as u16),
            "error_register": format!("0x{:02X}", (w >> 32) as u8),
            "error_code": format!("0x{:04X}", (ids >> 8) as u16),
            "last_emcy": format!("0x{emcy:04X}"),
            "last_emcy_text": rig_canopen::emcy::code_text(emcy),
            "brake": if (w >> 52) & 1 == 1 { "engaged" } else { "released" },
            "mode": ((w >> 53) as u8) as i8,
        }))
    }
}

impl PlantTelemetry {
    /// Publishes the emulator's and the bus's counters. RT-safe.
    pub fn publish(
        &self,
        emu: &crate::emulator::Emulator,
        bus: &rig_can::BusStats,
        send_errors: u64,
    ) {
        let es = emu.stats();
        for (slot, d) in self.drives.iter().zip(emu.drives()) {
            slot.store(
                &d.status(),
                d.power_state(),
                d.core.nmt_state().heartbeat_byte(),
            );
        }
        self.drive_count
            .store(emu.drives().len() as u8, Ordering::Relaxed);
        self.master_timeouts
            .store(es.master_timeouts, Ordering::Relaxed);
        self.servo_ticks.store(es.servo_ticks, Ordering::Relaxed);
        self.syncs.store(es.syncs, Ordering::Relaxed);
        self.frames_in.store(es.frames_in, Ordering::Relaxed);
        self.malformed_frames
            .store(es.malformed_frames, Ordering::Relaxed);
        self.physics_errors
            .store(es.physics_errors, Ordering::Relaxed);
        self.tpdo_dropped.store(es.tpdo_dropped, Ordering::Relaxed);
        self.common.publish_bus(bus, send_errors);
    }
}

/// What `/status` and `/metrics` report.
pub struct PlantControl {
    telemetry: Arc<PlantTelemetry>,
    signals: Vec<SignalInfo>,
    mode: Mode,
    axes: usize,
    hub: CaptureHub,
}

impl std::fmt::Debug for PlantControl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlantControl")
            .field("mode", &self.mode)
            .field("axes", &self.axes)
            .finish_non_exhaustive()
    }
}

impl ControlPlane for PlantControl {
    fn status(&self) -> serde_json::Value {
        use std::sync::atomic::Ordering::Relaxed;
        let t = &self.telemetry;
        let c = &t.common;
        json!({
            "process": "plant-emulator",
            "state": c.state.get().as_str(),
            "mode": self.mode,
            "axes": self.axes,
            "syncs": t.syncs.load(Relaxed),
            "frames_in": t.frames_in.load(Relaxed),
            "malformed_frames": t.malformed_frames.load(Relaxed),
            "physics_errors": t.physics_errors.load(Relaxed),
            "tpdo_dropped": t.tpdo_dropped.load(Relaxed),
            "send_errors": c.send_errors.load(Relaxed),
            "params_version": c.params_version.load(Relaxed),
            "params_applied_sync": c.params_applied_at.load(Relaxed),
            "params_apply_errors": c.params_apply_errors.load(Relaxed),
            "sync_exec_us": summary(&t.sync_exec),
            "bus": {
                "tx_frames": c.tx_frames.load(Relaxed),
                "rx_frames": c.rx_frames.load(Relaxed),
                "rx_rejected": c.rx_rejected.load(Relaxed),
            },
            "samples_dropped": self.hub.overflow_count(),
            "master_timeouts": t.master_timeouts.load(Relaxed),
            "servo_ticks": t.servo_ticks.load(Relaxed),
            "drives": t.drives[..usize::from(t.drive_count.load(Relaxed)).min(t.drives.len())]
                .iter()
                .filter_map(DriveTelemetry::to_json)
                .collect::<Vec<_>>(),
        })
    }

    fn metrics_text(&self) -> String {
        use rig_http::prometheus::{Metrics, Summary};
        use std::sync::atomic::Ordering::Relaxed;
        let t = &self.telemetry;
        let mut m = Metrics::new("plant");
        for (name, help, v) in [
            ("syncs_total", "SYNCs handled.", &t.syncs),
            (
                "frames_in_total",
                "Frames received by the nodes.",
                &t.frames_in,
            ),
            (
                "malformed_frames_total",
                "Malformed frames.",
                &t.malformed_frames,
            ),
            ("physics_errors_total", "Physics errors.", &t.physics_errors),
            (
                "tpdo_dropped_total",
                "TPDOs dropped by the impairment.",
                &t.tpdo_dropped,
            ),
        ]
        .into_iter()
        .chain(t.common.bus_counters())
        {
            m.counter(name, help, v.load(Relaxed));
        }
        let e = t.sync_exec.percentiles();
        m.summary(
            "sync_exec_us",
            "SYNC handling time (microseconds).",
            Summary {
                p50: e.p50,
                p99: e.p99,
                max: e.max,
                sum: None,
                count: e.count,
            },
        );
        m.into_text()
    }

    fn signals(&self) -> Vec<SignalInfo> {
        self.signals.clone()
    }

    fn default_view(&self) -> Vec<ViewPane> {
        vec![
            ViewPane::new(
                "Force X: truth vs sensor",
                &["x.force_true_n", "x.force_sensor_n"],
                &["x.f_est"],
            ),
            ViewPane::new(
                "Force Y: truth vs sensor",
                &["y.force_true_n", "y.force_sensor_n"],
                &["y.f_est"],
            ),
            ViewPane::new("Drive currents", &["x.current_a", "y.current_a"], &[]),
        ]
    }
}

pub use rig_http::{HttpArgs, HttpOptions, HttpServer, TOKEN_ENV};

/// What the bus loop needs from the HTTP side.
pub struct PlantLink {
    /// Cycle end of the parameter channel.
    pub cycle_end: rig_params::ParamsCycleEnd<PlantParams>,
    /// The snapshot in force.
    pub current: Box<PlantParams>,
    /// Sample sink (`None` without a server: nobody would drain it).
    pub sink: Option<rig_http::SampleSink>,
    /// Published counters.
    pub telemetry: Arc<PlantTelemetry>,
}

impl std::fmt::Debug for PlantLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlantLink")
            .field("applied_version", &self.cycle_end.applied_version())
            .field("sink", &self.sink.is_some())
            .finish_non_exhaustive()
    }
}

/// Builds the parameter channel and capture hub and starts serving (unless binding the default
/// address failed). Returns the server and the loop's side.
pub fn start(
    opts: &HttpOptions,
    initial: PlantParams,
    axis_names: &[&str],
    mode: Mode,
) -> anyhow::Result<(Option<HttpServer>, PlantLink)> {
    let telemetry = Arc::new(PlantTelemetry::default());
    let axes = axis_names.len();
    let s = rig_http::cli::start(
        opts,
        initial,
        http_signals(axis_names),
        "plant-emulator",
        |signals, hub| PlantControl {
            telemetry: telemetry.clone(),
            signals,
            mode,
            axes,
            hub,
        },
    )?;
    let link = PlantLink {
        cycle_end: s.cycle_end,
        current: s.current,
        sink: s.sink,
        telemetry,
    };
    Ok((s.server, link))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_address_and_signals() {
        // The --http flags are tested in rig-http; without --http, this address.
        let d = HttpArgs::default().options(DEFAULT_HTTP_ADDR).unwrap();
        assert_eq!(d.map(|o| (o.addr.port(), o.optional)), Some((8702, true)));
        let s = http_signals(&["x", "y"]);
        assert_eq!(s.len(), 18);
        assert_eq!(s[9].name, "y.theta");
    }

    /// /status's drive badges come from the emulator's drives through the packed atomics.
    #[test]
    fn drive_status_round_trips_through_the_telemetry() {
        use rig_physics::{Rig, RigParams};
        let rig = Rig::new(RigParams::default()).unwrap();
        let mut emu = crate::emulator::Emulator::with_rig(rig, &[], true).unwrap();
        let mut out = rig_can::Outbox::default();
        emu.boot(0, &mut out);
        let t = PlantTelemetry::default();
        t.publish(&emu, &rig_can::BusStats::default(), 0);
        let d = t.drives[1].to_json().unwrap();
        assert_eq!(d["node"], 2);
        assert_eq!(d["nmt"], "pre_operational");
        assert_eq!(d["cia402"], "switch_on_disabled");
        assert_eq!(d["brake"], "engaged");
        assert_eq!(d["last_emcy"], "0x0000");
        assert_eq!(d["mode"], 10);
        assert!(t.drives[2].to_json().is_none(), "no third drive");
        assert_eq!(t.drive_count.load(Ordering::Relaxed), 2);
    }

    #[test]
    fn histogram_summary() {
        let h = AtomicHistogram::default();
        for us in 1..=100u64 {
            h.record(us * 1_000 - 500);
        }
        let s = summary(&h);
        assert_eq!(s["p50"], 50.0);
        assert_eq!(s["p99"], 99.0);
        assert_eq!(s["count"], 100);
    }
}
