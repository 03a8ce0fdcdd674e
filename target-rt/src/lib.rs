//! target-rt: the hard-timed controller of the rig.
//!
//! Sans-I/O pieces ([`master`], [`control`], [`reference`](mod@reference), [`app`]) are plain
//! deterministic code; [`runner`] is the one place where they meet a bus ([`rig_can::CanBus`]) and a clock
//! ([`rig_rt::clock::Clock`]).
//!
//! # Failing safe
//!
//! - **Stops.** Every stop ([`master::Master::stop`]: the run bound, SIGINT/SIGTERM, a fault, a
//!   lost node, a stall) is controlled: drives in OPERATION ENABLED get quick stop (controlword
//!   0x0002, torque 0; the drive ramps per its 0x605A) until each is SWITCH ON DISABLED, or
//!   QUICK STOP ACTIVE at rest (position within 2 counts for 5 cycles), or lost, bounded by
//!   0.5 s; then disable voltage, then [`runner::LoopConfig::wind_down_cycles`] wind-down
//!   cycles ([`runner::DEFAULT_WIND_DOWN_CYCLES`] by default). A second signal disables at once.
//!   The signal handler ([`signals`]) only counts in atomics.
//! - **Exit codes** ([`report::exit`]): 0 bound reached, stopped cleanly; 1 abnormal (fault,
//!   lost node, bring-up failure, run phase never reached, feedback loss above
//!   `max_feedback_loss_rate`, error); 3 signal but the quick stop was cut short or timed out;
//!   128 + signal (130 SIGINT, 143 SIGTERM) signal with a completed controlled stop.
//! - **Bring-up** maps every drive's TPDO1 / RPDO1 the CiA 301 way after the NMT reset and
//!   decodes by the mapping read back, takes the units from the drive (0x608F / 0x6091 /
//!   0x6092 / 0x6075 / 0x6076, or the drive profile file), checks the mode against 0x6502 and
//!   0x6061, sets 0x1019 / 0x60C2, and refuses before enable naming node, object and abort code
//!   (every failing node is listed); see docs/canopen.md. It
//!   writes to every drive and reads back (a mismatch refuses the enable):
//!   0x1016:1 = (0x7F << 16) | `consumer_time_ms` (60), 0x6007 = `abort_connection_option` (3),
//!   0x1006 = the period in us (or `comm_cycle_period_us`), 0x2120 (SYNC timeout, the plant's
//!   manufacturer object) = `sync_timeout_periods` (12) periods in us, 0x1400:5 =
//!   `rpdo_deadline_periods` (12) periods in ms (at least 1), 0x6072 / 0x6073 =
//!   `max_torque_permille` (19200) /
//!   `max_current_permille` (6000). While running one SDO every 100 ms re-reads 0x6072/0x6073
//!   round-robin. The master produces its heartbeat (node 0x7F, 20 ms) from the first cycle,
//!   on the cycle's time base. In lockstep that time base is `k * T` after bring-up, the
//!   plant's simulated clock advances by T per SYNC, so consumer time, SYNC timeout and RPDO
//!   deadline are all counted in simulated time on both sides (during lockstep bring-up there
//!   is no SYNC and the plant's clock stands still, so nothing can time out).
//! - **Cycle stalls** (realtime): a cycle more than `stall_budget_periods` (10) past its
//!   deadline (at the wake, before each feedback frame and after the window: a stall of this
//!   process is named before any frame of its aftermath reaches the master) or
//!   `max_consecutive_overruns` (20) overruns in a row stop the run. The drives' SYNC timeout
//!   and RPDO deadline (12 periods) are longer, so a stall of this host is stopped by target-rt
//!   itself first and the drives' supervision is the backup for a dead or stopped target-rt;
//!   the report's `abnormal_cause` says `host_stalled` (always for a stall over the budget,
//!   whatever the drives did meanwhile; their EMCY about it are `abnormal_consequences`) or
//!   `plant_silent`. (This 2-core VM
//!   shows wake latencies up to ~4 ms idle and ~12 ms under load: see docs/safety.md.)
//! - **Bumpless start** ([`app`]): the reference is blended from the measured pose, the
//!   enable and the integrators start at the holding torque, and a torque envelope around
//!   any controller bounds the start (`start_*` parameters; report `start`).
//! - **Drive state at bring-up**: a drive found in FAULT is refused naming its 0x603F and
//!   0x1003 (exit 4) unless `reset_faults`; one found enabled or in QUICK STOP ACTIVE is
//!   refused.
//! - **Lockstep waits** ([`runner::LoopConfig`]): adaptive per cycle, with a 1 s silence
//!   budget, so a lost plant ends the run in about a second.
//! - **Fresh feedback only**: the socket is drained right before SYNC is sent; TPDOs read then
//!   answer an earlier SYNC and count as `late_feedback`. Without this cycle's feedback the
//!   application holds its last torque and steps nothing; after any gap (missing feedback, a
//!   wake-latency change above T/2) observers restart and the velocity is not differentiated
//!   across the gap. Torque commands are rate limited (`torque_rate_limit`, 0.5 N·m/ms at the
//!   motor).
//! - **Controller faults** ([`controller`]): an `Err` from the controller's step, a NaN or
//!   infinite command, or `controller_max_overruns` steps in a row longer than
//!   `controller_budget_us` stop the run with the controlled stop from that cycle (no command
//!   of it reaches a drive); the report's `controller.fault` names it and the exit code is 1.
//! - **Foreign traffic** (the sans-I/O master, so UDP and SocketCAN alike: the UDP bus drops
//!   its own echo and a SocketCAN raw socket does not receive its own frames, as rig-can's
//!   vcan test checks, so anything below is someone else's): an RPDO to one of its nodes
//!   (`ForeignRpdo`), any SYNC (`ForeignSync`), any NMT command (`ForeignNmt`), an SDO request
//!   to one of its nodes (`ForeignSdo`), more TPDO1s from a node than SYNCs on the bus (credit
//!   of `feedback_loss_cycles` + 2 SYNCs for a plant that answers a stall in a burst:
//!   `DuplicateTpdo`), an SDO response without an open request (`DuplicateSdoResponse`), the
//!   heartbeat 0x77F (`ForeignMasterHeartbeat`) each end the run with a controlled stop naming
//!   the COB-ID, or with `intruder_rpdo` / `intruder_sync` / `intruder_nmt` / `intruder_sdo` /
//!   `intruder_duplicate` = `warn` are counted (report `intruders`, `warnings`) and let through.
//!   A boot-up after configuration began (`NodeReset`) or a heartbeat leaving OPERATIONAL
//!   (`NodeStateChanged`) always stops; boot-ups before the NMT reset are ignored, extra ones
//!   while waiting for boot-up are counted (`duplicate_bootups`).
//! - **Configuration check**: before writing anything, bring-up reads the plant's 0x2130
//!   (sub1 mode 0 realtime / 1 lockstep, sub2 lockstep period us) and refuses with
//!   `ConfigMismatch` when mode or (lockstep) period differ; 0xFF / 0 ("unknown", not filled in)
//!   or a missing object skip the check with a warning. In lockstep the plant's heartbeat rate
//!   on target-rt's time base is checked as well (two intervals off 0x1017 by more than 25 %,
//!   or a heartbeat timeout while the node's TPDOs are fresh): `ConfigMismatch` with
//!   `heartbeat_time_base` instead of an exit 0 with a 2x time base or a `HeartbeatLost`.

// The command line (`target-rt`'s own main and a user's, [`main_with`]) names this crate
// by its name, as a binary would.
extern crate self as target_rt;

pub mod app;
pub mod busplan;
mod cli;
pub use cli::main_with;
pub use registry::Registry;

pub mod control;
pub mod controller;
pub mod experiment;
pub mod http;
pub mod master;
pub mod params;

pub mod reference;
pub mod registry;
pub mod report;

pub mod cycle;
pub mod runner;
pub mod schedule;
pub mod signals;
pub mod telemetry;

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::Context;
use rig_can::url::BusUrl;

use crate::app::{AppIo, AppParams, RigApp};
use crate::master::{Master, MasterConfig};
use crate::report::{AxisTracking, BusReport, RunReport};
use crate::runner::{run_loop, CycleTelemetry, LoopConfig, Mode};
use rig_rt::clock::SpinTailClock;
use rig_rt::cycle::CycleTiming;
use rig_rt::time::{Micros, Nanos};

/// Everything one run needs.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The bus to open (`--bus`: UDP multicast or SocketCAN).
    pub url: BusUrl,
    /// Realtime or lockstep (`--mode`; the plant must run the same).
    pub mode: Mode,
    /// The SYNC period (us, `--period-us`).
    pub period_us: u64,
    /// Stop (controlled) after this many SYNC cycles (`--cycles`, or `--duration` over the
    /// period); `None`: run until a stop command or signal.
    pub max_cycles: Option<u64>,
    /// Drive axes controlled (X, Y, Z: 1..=3).
    pub axes: usize,
    /// SCHED_FIFO priority of the cycle thread; `None`: the default scheduler.
    pub rt_priority: Option<i32>,
    /// CPU the cycle thread is pinned to (the rest of the process keeps off it, see main).
    pub cpu: Option<usize>,
    /// Realtime: the cycle thread sleeps until this long before each deadline and spins to it
    /// ([`rig_rt::SpinTailClock`]); 0 = a plain kernel sleep.
    pub spin_us: u64,
    /// Lockstep: the bus polls without sleeping for up to this long before it blocks
    /// ([`rig_can::CanBus::set_busy_poll`]); ignored in realtime.
    pub busy_poll_us: u64,
    /// Where to write the per-cycle CSV capture (`--capture`); `None`: no capture.
    pub capture: Option<PathBuf>,
    /// Record files (`--record`: MCAP, MF4, candump log, ASC; [`rig_record`]).
    pub record: Vec<PathBuf>,
    /// The cycle application's parameters at the start (online parameters may change them).
    pub params: AppParams,
    /// A controller FMU instead of the built-in controller (`--controller-fmu`, feature `fmu`).
    pub controller_fmu: Option<ControllerFmuOptions>,
    /// Node ids, bring-up timeouts, drive profile (the CANopen setup of the bench).
    pub canopen: CanOpenSetup,
    /// Parameter changes at exact cycles (`--param-schedule`, JSON text; [`schedule`]).
    pub param_schedule: Option<String>,
    /// Lockstep holds before these cycles (`--hold-at-cycle`, ascending; [`LoopConfig::hold_at`]).
    pub hold_at: Vec<u64>,
}

/// The controller FMU and its mapping file.
#[derive(Debug, Clone)]
pub struct ControllerFmuOptions {
    /// The `.fmu` (FMI 3.0 or 2.0 co-simulation).
    pub fmu: PathBuf,
    /// The mapping (JSON); without it, variables are matched by name (docs/controllers.md).
    pub mapping: Option<PathBuf>,
}

/// Builds the controller a run with `opts` uses (the FMU, else `params.controller`) and the
/// parameters in force with it (an FMU's Real parameters as initialized fill `fmu.*`). Not RT-safe.
pub fn build_controller(
    opts: &RunOptions,
) -> anyhow::Result<(Box<dyn controller::Controller>, AppParams)> {
    let params = opts.params.clone();
    fn cfg<'a>(opts: &RunOptions, p: &'a AppParams) -> controller::ControllerConfig<'a> {
        controller::ControllerConfig {
            axes: opts.axes,
            period_s: opts.period_us as f64 * 1e-6,
            params: p,
        }
    }
    match &opts.controller_fmu {
        None => {
            let c = controller::builtin(params.controller, &cfg(opts, &params))?;
            Ok((c, params))
        }
        #[cfg(feature = "fmu")]
        Some(f) => {
            let mut params = params;
            params.controller = controller::ControllerChoice::Fmu;
            let mut c =
                controller::fmu::FmuController::load(&f.fmu, f.mapping.as_deref(), &params)?;
            c.fill_params(&mut params)?;
            controller::Controller::configure(&mut c, &cfg(opts, &params))?;
            Ok((Box::new(c), params))
        }
        #[cfg(not(feature = "fmu"))]
        Some(f) => anyhow::bail!(
            "--controller-fmu {}: this target-rt is built without FMU support (cargo build -p target-rt --features fmu)",
            f.fmu.display()
        ),
    }
}

/// How the bench's CANopen nodes are set up (startup flags; docs/canopen.md).
#[derive(Debug, Clone)]
pub struct CanOpenSetup {
    /// Drive node ids, one per axis; `None`: 1, 2, 3 for the axes.
    pub drive_nodes: Option<Vec<u8>>,
    /// Force sensor node id; `None`: no sensor.
    pub sensor_node: Option<u8>,
    /// How long to wait for every boot-up after the NMT reset (us).
    pub boot_timeout_us: u64,
    /// How long the drives may take to reach OPERATION ENABLED after NMT start (us).
    pub enable_timeout_us: u64,
    /// See [`MasterConfig::enable_step_us`] (`--enable-step-ms`).
    pub enable_step_us: Vec<(u8, u64)>,
    /// Timeout of one SDO transfer during bring-up (us).
    pub sdo_timeout_us: u64,
    /// Heartbeats supervised on the wall clock (real drives in lockstep).
    pub heartbeat_wall_clock: bool,
    /// PDO mappings and scaling fallbacks of the drives (`--drive-profile`).
    pub drive_profile: master::DriveProfile,
    /// How the force sensor's TPDO is mapped and scaled (the profile file's `sensor`).
    pub sensor_profile: master::SensorProfile,
    /// See [`MasterConfig::emcy_fault_classes`].
    pub emcy_fault_classes: u16,
    /// See [`MasterConfig::sync_counter_overflow`].
    pub sync_counter_overflow: u8,
    /// Mode written to 0x6060 (CST unless a controller commands position / velocity).
    pub mode: rig_cia402::ModeOfOperation,
    /// DCF values per node (`--dcf`; [`master::dcf`]).
    pub dcf: Vec<master::dcf::NodeDcf>,
}

impl Default for CanOpenSetup {
    fn default() -> Self {
        let m = MasterConfig::default();
        Self {
            drive_nodes: None,
            sensor_node: m.sensor,
            boot_timeout_us: m.boot_timeout_us,
            enable_timeout_us: m.enable_timeout_us,
            enable_step_us: m.enable_step_us,
            sdo_timeout_us: m.sdo_timeout_us,
            heartbeat_wall_clock: m.heartbeat_wall_clock,
            drive_profile: m.drive_profile,
            sensor_profile: m.sensor_profile,
            emcy_fault_classes: m.emcy_fault_classes,
            sync_counter_overflow: m.sync_counter_overflow,
            mode: m.mode,
            dcf: m.dcf,
        }
    }
}

impl CanOpenSetup {
    /// The drive node ids for `axes` axes.
    pub fn drives(&self, axes: usize) -> Vec<u8> {
        match &self.drive_nodes {
            Some(v) => v.iter().copied().take(axes.min(3)).collect(),
            None => rig_profile::DRIVE_NODES[..axes.min(3)].to_vec(),
        }
    }
}

impl RunOptions {
    /// Defaults for `url`: realtime, 1 ms, unbounded, two axes, no RT priority, no capture.
    /// Code that builds options should start from here so that new fields get defaults.
    pub fn new(url: BusUrl) -> Self {
        Self {
            url,
            mode: Mode::Realtime,
            period_us: 1000,
            max_cycles: None,
            axes: 2,
            rt_priority: None,
            cpu: None,
            spin_us: 0,
            busy_poll_us: 0,
            capture: None,
            record: Vec::new(),
            params: AppParams::default(),
            controller_fmu: None,
            canopen: CanOpenSetup::default(),
            param_schedule: None,
            hold_at: Vec::new(),
        }
    }
}

/// Opens the bus, runs the cycle on a dedicated thread and returns the report.
pub fn run(opts: RunOptions, stop: Arc<AtomicBool>) -> anyhow::Result<RunReport> {
    run_with_http(opts, None, stop)
}

/// [`run`] publishing the cycle's counters into `telemetry` (e.g. for a progress bar).
pub fn run_observed(
    opts: RunOptions,
    stop: Arc<AtomicBool>,
    telemetry: Arc<CycleTelemetry>,
) -> anyhow::Result<RunReport> {
    run_with_stop(opts, None, stop, Some(telemetry))
}

/// [`run_with_http`] with any stop flag (e.g. [`signals::SignalStop`]).
pub fn run_with_http<S: runner::StopFlag + Send + Sync + 'static>(
    opts: RunOptions,
    http: Option<http::HttpOptions>,
    stop: Arc<S>,
) -> anyhow::Result<RunReport> {
    run_with_stop(opts, http, stop, None)
}

/// [`run`] with the HTTP control plane (`None`: without): parameters are edited online and
/// swapped in at a cycle boundary, signals stream out, `/status` reads the cycle's counters.
/// The server runs on its own threads and stops when the run ends.
fn run_with_stop<S: runner::StopFlag + Send + Sync + 'static>(
    opts: RunOptions,
    http: Option<http::HttpOptions>,
    stop: Arc<S>,
    telemetry: Option<Arc<CycleTelemetry>>,
) -> anyhow::Result<RunReport> {
    let mut bus =
        rig_can::url::open_bus(&opts.url).with_context(|| format!("opening bus {}", opts.url))?;
    if opts.mode == Mode::Lockstep {
        bus.set_busy_poll(std::time::Duration::from_micros(opts.busy_poll_us));
    }
    let axis_names = ["x", "y", "z"];
    let names = &axis_names[..opts.axes.min(3)];
    let telemetry = telemetry.unwrap_or_else(|| Arc::new(CycleTelemetry::new()));
    let (controller, start_params) =
        build_controller(&opts).context("setting up the controller")?;
    let http_ctrl = app::controller_http_signals(controller.signals());
    let http_ctrl_count = http_ctrl.len();
    let served = match &http {
        Some(h) => Some(http::start_with(
            h,
            start_params.clone(),
            telemetry.clone(),
            names,
            http_ctrl,
            opts.mode,
            opts.period_us,
        )?),
        None => None,
    };
    let (server, link, http_sink) = match served {
        Some(s) => (s.server, Some(s.link), s.sink),
        None => (None, None, None),
    };
    // Parameters edited before the cycle starts (stopped-only ones included) are in force
    // from the start: the master is configured from them.
    let app = RigApp::wired(
        start_params,
        opts.axes,
        controller,
        AppIo {
            capture: None,
            params: link,
            http: http_sink,
            telemetry: Some(telemetry.clone()),
        },
    )
    .context("building the application (estimators, initial parameters)")?;
    let mut app = app;
    app.set_http_controller_signals(http_ctrl_count);
    // After wiring: the controller in force (a `controller` patched before the start is
    // built there) names the capture's last columns.
    let header = app::capture_header_with(names, app.controller_signals());
    let mut capture = rig_record::start_capture(
        opts.capture.as_deref(),
        &record_options(&opts, header, &bus.describe()),
        1 << 16,
    )
    .context("creating the capture / record files")?;
    let mut bus = capture.tap_bus(bus);
    if let Some(sink) = capture.sink.take() {
        app.attach_capture(sink);
    }
    if let Some(text) = &opts.param_schedule {
        app.set_schedule(schedule::ParamSchedule::parse(text, app.params())?);
    }
    let feedback_loss_cycles = app.params().feedback_loss_cycles;
    let safety = app.params().safety;
    let mut master_cfg = master_config(&opts, feedback_loss_cycles, &safety);
    apply_command_kind(&mut master_cfg, app.command_kind())?;
    let drives = master_cfg.drives.clone();
    let mut master = Master::new(master_cfg).context("configuring the CANopen master")?;
    let loop_cfg = loop_config(&opts, &safety);
    let feedback_window = loop_cfg.feedback_window;
    let prio = opts.rt_priority;
    let cpu = opts.cpu;
    // Lockstep has no deadlines to spin for.
    let spin_ns = match opts.mode {
        Mode::Realtime => opts.spin_us * 1_000,
        Mode::Lockstep => 0,
    };
    let clock = Arc::new(SpinTailClock::new(spin_ns));
    let clock_stats = Arc::clone(&clock);
    let handle = std::thread::Builder::new()
        .name("cycle".into())
        .spawn(move || {
            let mut app = app;
            let rt = rig_rt::setup_current_thread(prio, prio.is_some(), cpu);
            let stats = run_loop(
                &mut bus,
                &*clock,
                &mut master,
                &mut app,
                &loop_cfg,
                &*stop,
                &telemetry,
            );
            (stats, master, app, rig_can::CanBus::describe(&bus), rt)
        })
        .context("starting the cycle thread")?;
    let (stats, master, app, bus_desc, rt) = handle
        .join()
        .map_err(|_| anyhow::anyhow!("the cycle thread panicked"))?;
    if let Some(s) = server {
        s.shutdown();
    }
    // The application's stop released the capture sink: the writer can finish.
    let captured = capture.finish().context("finishing the capture")?;
    let capture = captured.csv;
    let tracking: Vec<AxisTracking> = app
        .tracking()
        .into_iter()
        .zip(drives.iter())
        .map(|((rms, max, n), &node)| AxisTracking {
            node,
            rms_rad: rms,
            max_abs_rad: max,
            samples: n,
        })
        .collect();
    let total: f64 = tracking
        .iter()
        .map(|t| t.rms_rad * t.rms_rad * t.samples as f64)
        .sum();
    let count: u64 = tracking.iter().map(|t| t.samples).sum();
    let expected_feedback = stats.run_cycles * (drives.len() as u64 + 1);
    let feedback_loss_rate = if expected_feedback > 0 {
        master.missed_feedback() as f64 / expected_feedback as f64
    } else {
        0.0
    };
    let stop_reason = master.stop_reason();
    let (quick_stop_cycles, quick_stop_timed_out) = master.quick_stop_outcome();
    // Realtime, an abnormal end: did the host stall (a cycle past its deadline beyond the
    // stall budget, or beyond the feedback window for a loss) or did the plant go silent? A
    // stall of this process is the cause whatever the drives did meanwhile: their own
    // reaction (SYNC / RPDO timeout EMCY, leaving OPERATION ENABLED) is a consequence.
    let realtime = opts.mode == Mode::Realtime;
    let period_ns = Micros(opts.period_us).to_nanos().get();
    let window = Nanos((period_ns as f64 * feedback_window) as u64);
    let stall_budget = Nanos(period_ns.saturating_mul(u64::from(safety.stall_budget_periods)));
    let stalled = safety.stall_budget_periods > 0 && stats.wake_latency_before_stop > stall_budget;
    let abnormal_cause = match stop_reason {
        None
        | Some(master::StopReason::Requested)
        | Some(master::StopReason::Signal { .. })
        | Some(master::StopReason::ControllerFault) => None,
        _ if !realtime => None,
        Some(master::StopReason::CycleStall { .. }) => Some(report::AbnormalCause::HostStalled),
        _ if stalled => Some(report::AbnormalCause::HostStalled),
        Some(
            master::StopReason::FeedbackLost { .. }
            | master::StopReason::FeedbackLossWindow { .. }
            | master::StopReason::HeartbeatLost { .. }
            | master::StopReason::Overruns { .. },
        ) => Some(if stats.wake_latency_before_stop > window {
            report::AbnormalCause::HostStalled
        } else {
            report::AbnormalCause::PlantSilent
        }),
        // The drive's own supervision (SYNC, RPDO deadline, heartbeat: EMCY 0x81xx / 0x82xx).
        Some(master::StopReason::DriveFault { emcy_code, .. })
            if matches!(emcy_code >> 8, 0x81 | 0x82) =>
        {
            Some(if stats.wake_latency_before_stop > window {
                report::AbnormalCause::HostStalled
            } else {
                report::AbnormalCause::PlantSilent
            })
        }
        _ => None,
    };
    let drive_status = master.drive_status();
    // What the drives reported of a host stall (their supervision's EMCY).
    let consequences: Vec<String> = if abnormal_cause == Some(report::AbnormalCause::HostStalled) {
        drive_status
            .iter()
            .flat_map(|d| {
                d.emcy
                    .iter()
                    .filter(|e| matches!(e.code >> 8, 0x81 | 0x82))
                    .map(move |e| format!("node {}: EMCY 0x{:04X} ({})", d.node, e.code, e.name))
            })
            .collect()
    } else {
        Vec::new()
    };
    let mut rep = RunReport {
        exit_code: 0,
        outcome: String::new(),
        stop_message: stop_reason.map(|r| r.to_string()),
        reached_run: master.reached_run(),
        nmt_start_cycle: master.nmt_start_cycle(),
        late_feedback: master.late_feedback(),
        feedback_loss_rate,
        max_feedback_loss_rate: safety.max_feedback_loss_rate,
        lost_nodes: master.lost_nodes(),
        abnormal_cause,
        abnormal_consequences: consequences,
        wake_latency_before_stop_us: stats.wake_latency_before_stop.as_micros_f64(),
        quick_stop_cycles,
        quick_stop_timed_out,
        cycles_after_stop: stats.cycles_after_stop,
        limit_checks: master.limit_checks(),
        mode: opts.mode,
        period_us: opts.period_us,
        cycles: stats.cycles,
        run_cycles: stats.run_cycles,
        overruns: stats.overruns,
        missed_feedback: master.missed_feedback(),
        exec_us: stats.exec.percentiles(),
        compute_us: stats.compute.percentiles(),
        wake_latency_us: stats.wake_latency.percentiles(),
        drives: drive_status,
        tracking_error_rms: if count > 0 {
            (total / count as f64).sqrt()
        } else {
            0.0
        },
        tracking,
        final_phase: master.phase(),
        stop_reason,
        bus: BusReport {
            url: bus_desc,
            tx_frames: stats.bus.tx_frames,
            rx_frames: stats.bus.rx_frames,
            rx_rejected: stats.bus.rx_rejected,
            rx_echo_dropped: stats.bus.rx_echo_dropped,
            rx_error_frames: stats.bus.rx_error_frames,
            send_errors: stats.send_errors,
            unexpected_frames: master.unexpected_frames(),
            malformed_frames: master.malformed_frames(),
        },
        intruders: *master.intruders(),
        intruder_policy: safety.intruder_policy,
        warnings: master.warnings(),
        rt,
        wall_time_s: stats.wall_time_s,
        timing: report::TimingReport::new(&stats, opts.period_us, &clock_stats),
        capture,
        record: captured.record,
        controller: report::ControllerReport {
            name: app.controller_name().to_string(),
            step_us: app.controller_step_times().percentiles(),
            steps: app.controller_step_times().count(),
            fault: app.controller_fault(),
            fault_message: app.controller_fault().map(|f| f.to_string()),
        },
        start: report::StartReport {
            ramp: Some(app.params().start),
            axes: app.starts(),
        },
    };
    rep.judge();
    Ok(rep)
}

/// The master's configuration for a run with `opts` (drives, supervision written at bring-up,
/// limits, intruder policy, timing check), as [`run`] builds it; `feedback_loss_cycles` and
/// `safety` are the values in force at the start (after the initial parameter snapshot).
pub fn master_config(
    opts: &RunOptions,
    feedback_loss_cycles: u32,
    safety: &app::SafetyParams,
) -> MasterConfig {
    let c = &opts.canopen;
    MasterConfig {
        drives: c.drives(opts.axes),
        sensor: c.sensor_node,
        boot_timeout_us: c.boot_timeout_us,
        enable_timeout_us: c.enable_timeout_us,
        enable_step_us: c.enable_step_us.clone(),
        sdo_timeout_us: c.sdo_timeout_us,
        heartbeat_wall_clock: c.heartbeat_wall_clock,
        drive_profile: c.drive_profile,
        sensor_profile: c.sensor_profile,
        emcy_fault_classes: c.emcy_fault_classes,
        sync_counter_overflow: c.sync_counter_overflow,
        mode: c.mode,
        dcf: c.dcf.clone(),
        feedback_loss_cycles,
        feedback_loss_window_rate: safety.feedback_loss_window_rate,
        consumer_time_ms: safety.consumer_time_ms,
        abort_connection_option: safety.abort_connection_option,
        period_us: if safety.comm_cycle_period_us > 0 {
            safety.comm_cycle_period_us
        } else {
            u32::try_from(opts.period_us).unwrap_or(u32::MAX)
        },
        rpdo_deadline_ms: if safety.rpdo_deadline_periods == 0 {
            0
        } else {
            master::rpdo_deadline_ms(opts.period_us, safety.rpdo_deadline_periods)
        },
        max_torque_permille: safety.max_torque_permille,
        max_current_permille: safety.max_current_permille,
        sync_timeout_us: u32::try_from(
            opts.period_us
                .saturating_mul(u64::from(safety.sync_timeout_periods)),
        )
        .unwrap_or(u32::MAX),
        intruder_policy: safety.intruder_policy,
        reset_faults: safety.reset_faults,
        timing: Some(master::TimingConfig {
            lockstep: opts.mode == Mode::Lockstep,
            period_us: u32::try_from(opts.period_us).unwrap_or(u32::MAX),
        }),
        ..MasterConfig::default()
    }
}

/// The drives' mode of operation (0x6060) and the RPDO offsets (0x60B1 / 0x60B2) follow the
/// controller's command kind: chosen before the run, never switched during it. A torque
/// controller keeps `--drive-mode` (in CSP / CSV the drives then hold their position); a
/// position or velocity controller with another `--drive-mode` than CST or its own is refused.
pub fn apply_command_kind(
    cfg: &mut MasterConfig,
    kind: controller::CommandKind,
) -> anyhow::Result<()> {
    use rig_cia402::ModeOfOperation as M;
    if kind == controller::CommandKind::Torque {
        return Ok(());
    }
    let want = kind.mode();
    // `--drive-mode pv`: velocity commands streamed into 0x60FF of profile velocity, for
    // drives without CSV (the drive ramps them with its 0x6083 / 0x6084).
    if cfg.mode == M::ProfileVelocity && want == M::CyclicSyncVelocity {
        (cfg.velocity_offset, cfg.torque_offset) = kind.offsets();
        return Ok(());
    }
    if cfg.mode != M::CyclicSyncTorque && cfg.mode != want {
        anyhow::bail!(
            "--drive-mode {:?} but the controller commands {} ({:?})",
            cfg.mode,
            kind.name(),
            want
        );
    }
    cfg.mode = want;
    (cfg.velocity_offset, cfg.torque_offset) = kind.offsets();
    Ok(())
}

/// The cycle loop's configuration for a run with `opts`, as [`run`] builds it.
pub fn loop_config(opts: &RunOptions, safety: &app::SafetyParams) -> LoopConfig {
    LoopConfig {
        timing: CycleTiming {
            mode: opts.mode,
            period: Micros(opts.period_us),
        },
        max_cycles: opts.max_cycles,
        stall_budget_periods: safety.stall_budget_periods,
        max_consecutive_overruns: safety.max_consecutive_overruns,
        hold_at: opts.hold_at.clone(),
        ..LoopConfig::default()
    }
}

/// What `--record` writes beside the capture's columns: units and the run's description.
fn record_options(opts: &RunOptions, header: Vec<String>, bus: &str) -> rig_record::RecordOptions {
    let table: Vec<(&str, &str)> = app::HTTP_AXIS_SIGNALS
        .iter()
        .map(|(n, u, _)| (*n, *u))
        .collect();
    let mut metadata = std::collections::BTreeMap::new();
    metadata.insert("process".into(), "target-rt".into());
    metadata.insert("version".into(), env!("CARGO_PKG_VERSION").into());
    metadata.insert("mode".into(), format!("{:?}", opts.mode).to_lowercase());
    metadata.insert("period_us".into(), opts.period_us.to_string());
    metadata.insert("axes".into(), opts.axes.to_string());
    metadata.insert("bus".into(), bus.to_string());
    metadata.insert(
        "params".into(),
        serde_json::to_string(&opts.params).unwrap_or_default(),
    );
    rig_record::RecordOptions {
        files: opts.record.clone(),
        source: "target".into(),
        units: rig_record::units_for(&header, &table),
        header,
        metadata,
        lockstep_period_ns: (opts.mode == Mode::Lockstep)
            .then(|| Micros(opts.period_us).to_nanos().get()),
        iface: "can0".into(),
        frame_capacity: 1 << 16,
    }
}
