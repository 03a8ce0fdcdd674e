//! The machine-readable run report (`--report FILE`).

use serde::Serialize;

use crate::master::{DriveStatus, Phase, StopReason};
use crate::runner::Mode;
use rig_rt::stats::Percentiles;
use rig_rt::RtSetup;

/// Bus counters in the report.
#[derive(Debug, Clone, Serialize)]
pub struct BusReport {
    pub url: String,
    pub tx_frames: u64,
    pub rx_frames: u64,
    pub rx_rejected: u64,
    pub rx_echo_dropped: u64,
    pub rx_error_frames: u64,
    pub send_errors: u64,
    pub unexpected_frames: u64,
    pub malformed_frames: u64,
}

/// Tracking quality of one axis over the run phase.
#[derive(Debug, Clone, Serialize)]
pub struct AxisTracking {
    pub node: u8,
    pub rms_rad: f64,
    pub max_abs_rad: f64,
    pub samples: u64,
}

/// Everything a run reports.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    pub mode: Mode,
    pub period_us: u64,
    pub cycles: u64,
    pub run_cycles: u64,
    pub overruns: u64,
    pub missed_feedback: u64,
    pub exec_us: Percentiles,
    pub wake_latency_us: Percentiles,
    pub drives: Vec<DriveStatus>,
    /// RMS over all axes of the joint position error (rad) while running.
    pub tracking_error_rms: f64,
    pub tracking: Vec<AxisTracking>,
    pub final_phase: Phase,
    pub stop_reason: Option<StopReason>,
    pub bus: BusReport,
    pub rt: RtSetup,
    pub wall_time_s: f64,
    pub capture: Option<rig_capture::CaptureSummary>,
}
