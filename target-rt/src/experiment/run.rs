//! One lockstep run of both processes (the plant started by [`super::launch`] or one already
//! running), the experiment's parameters, and the rig/wall speed of an experiment's runs.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use rig_estimation::FrictionModel;

use super::data::{Joined, Table};
use super::launch::{start_plant, EXIT_TIMEOUT};
use super::{progress, ExperimentOptions};
use crate::app::AppParams;
use crate::runner::Mode;
use crate::RunOptions;

/// Rig time and wall time of this thread's runs since [`speed_reset`] (experiments run their
/// passes on the calling thread).
#[derive(Debug, Clone, Copy, Default)]
struct Speed {
    rig_s: f64,
    /// Each run from the plant's start to its exit.
    wall_s: f64,
    /// Each run's SYNC phase only (without process start and bring-up).
    sync_wall_s: f64,
    runs: u32,
}

thread_local! {
    static SPEED: std::cell::Cell<Speed> = const { std::cell::Cell::new(Speed { rig_s: 0.0, wall_s: 0.0, sync_wall_s: 0.0, runs: 0 }) };
}

pub(super) fn speed_reset() {
    SPEED.with(|s| s.set(Speed::default()));
}

fn speed_add(rig_s: f64, wall_s: f64, sync_wall_s: f64) {
    SPEED.with(|s| {
        let mut v = s.get();
        v.rig_s += rig_s;
        v.wall_s += wall_s;
        v.sync_wall_s += sync_wall_s;
        v.runs += 1;
        s.set(v);
    });
}

/// The summary's last line: rig time over wall time of the experiment's runs.
pub(super) fn speed_line() -> String {
    let v = SPEED.with(|s| s.get());
    let r = |w: f64| if w > 0.0 { v.rig_s / w } else { 0.0 };
    format!(
        "speed: {:.1} s of rig time in {:.1} s of wall time over {} run(s): rig/wall {:.1}x end to end, {:.1}x in the SYNC phase\n",
        v.rig_s,
        v.wall_s,
        v.runs,
        r(v.wall_s),
        r(v.sync_wall_s)
    )
}

/// One lockstep two-process run; returns the joined data.
pub(super) fn two_process_run(
    opts: &ExperimentOptions,
    dir: &Path,
    plant_args: &[String],
    params: AppParams,
    duration_s: f64,
) -> Result<Joined> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let started = std::time::Instant::now();
    let bus = match &opts.bus {
        Some(b) => b.clone(),
        None => format!(
            "udp://239.74.163.2:{}",
            46_000 + (std::process::id() % 1000) as u16 * 3 + (dir.as_os_str().len() % 3) as u16
        )
        .parse()
        .context("private bus URL")?,
    };
    let truth_path = if opts.use_running_plant {
        opts.truth
            .clone()
            .context("--use-running-plant needs --truth FILE (the running plant's --truth)")?
    } else {
        dir.join("truth.csv")
    };
    let plant = if opts.use_running_plant {
        None
    } else {
        Some(start_plant(
            opts,
            &bus,
            &truth_path,
            plant_args,
            &dir.join("plant.log"),
        )?)
    };
    let capture_path = dir.join("capture.csv");
    let cycles = (duration_s * 1e6 / opts.period_us as f64).round() as u64;
    let telemetry = Arc::new(crate::runner::CycleTelemetry::new());
    let _bar = opts.progress.then(|| {
        progress::CycleProgress::start(&format!("{}", dir.display()), cycles, telemetry.clone())
    });
    let report = crate::run_observed(
        RunOptions {
            url: bus,
            mode: Mode::Lockstep,
            period_us: opts.period_us,
            max_cycles: Some(cycles),
            axes: 2,
            rt_priority: None,
            cpu: None,
            spin_us: 0,
            // Unpaced: the plant's answer is microseconds away.
            busy_poll_us: 50,
            capture: Some(capture_path.clone()),
            params,
            controller_fmu: None,
            canopen: Default::default(),
            param_schedule: None,
            hold_at: Vec::new(),
            record: Vec::new(),
        },
        Arc::new(AtomicBool::new(false)),
        telemetry,
    )?;
    std::fs::write(
        dir.join("report.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    let rig_s = report.cycles as f64 * report.period_us as f64 * 1e-6;
    let sync_wall_s = report.timing.sync_wall_time_s;
    if !matches!(
        report.stop_reason,
        Some(crate::master::StopReason::Requested)
    ) {
        let why = report
            .stop_reason
            .as_ref()
            .map_or_else(|| "no stop reason".to_string(), ToString::to_string);
        bail!("the run ended abnormally: {why} (see {})", dir.display());
    }
    match plant {
        Some(mut p) => {
            // Every SYNC of the run was answered, so its truth rows are written: end the plant
            // now rather than after its idle exit (2 s of wall time per run).
            p.terminate();
            p.wait_exit(EXIT_TIMEOUT)?;
        }
        None => wait_truth_rows(&truth_path, report.cycles as usize)?,
    }
    speed_add(rig_s, started.elapsed().as_secs_f64(), sync_wall_s);
    let capture = Table::read(&capture_path)?;
    let truth = Table::read(&truth_path)?;
    if opts.run_mcap {
        write_mcap(dir, &capture, &truth, opts, plant_args, &report);
    }
    Joined::new(capture, truth, opts.period_us as f64 * 1e-6)
}

/// The run's `capture.mcap` beside its CSVs (capture and truth as channels of one file), from
/// the tables the analysis reads (no second parse). A failure leaves the CSVs, which the
/// analysis reads, and is said on stderr.
fn write_mcap(
    dir: &Path,
    capture: &Table,
    truth: &Table,
    opts: &ExperimentOptions,
    plant_args: &[String],
    report: &crate::report::RunReport,
) {
    fn columns(t: &Table) -> Option<super::record::Columns<'_>> {
        let cols = t.columns.iter().map(|c| t.data.get(c).map(Vec::as_slice));
        Some(super::record::Columns {
            header: t.columns.iter().map(String::as_str).collect(),
            cols: cols.collect::<Option<Vec<_>>>()?,
            // Table::read refuses a cut line: nothing left out.
            cut_last_line: false,
        })
    }
    let mut meta = std::collections::BTreeMap::new();
    meta.insert("process".to_string(), "target-rt experiment".to_string());
    meta.insert("version".into(), env!("CARGO_PKG_VERSION").into());
    meta.insert("mode".into(), "lockstep".into());
    meta.insert("period_us".into(), opts.period_us.to_string());
    meta.insert("cycles".into(), report.cycles.to_string());
    meta.insert("plant_args".into(), plant_args.join(" "));
    let result = match (columns(capture), columns(truth)) {
        (Some(c), Some(t)) => super::record::write(dir, c, t, &[], meta).map(|_| ()),
        _ => Err(anyhow::anyhow!("a table without one of its columns")),
    };
    if let Err(e) = result {
        eprintln!("target-rt: {}: {e:#}", dir.display());
    }
}

/// The application parameters of a run: the defaults with the experiment's period and
/// observer gain, `--set` applied, and the `--friction-model` file if given.
pub(super) fn base_params(opts: &ExperimentOptions) -> Result<AppParams> {
    let mut p = AppParams {
        period_s: opts.period_us as f64 * 1e-6,
        observer_g: opts.observer_g,
        ..AppParams::default()
    };
    crate::params::apply_map(&mut p, &opts.set).map_err(|e| anyhow::anyhow!("parameters: {e}"))?;
    if let Some(path) = &opts.friction_model {
        p.friction = load_model(path)?;
    }
    Ok(p)
}

/// Reads a friction model file.
pub fn load_model(path: &Path) -> Result<FrictionModel> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    FrictionModel::from_json_str(&text).with_context(|| format!("parsing {}", path.display()))
}

/// Waits until a plant this process did not start has flushed `rows` truth rows (it writes
/// them when it exits: use --idle-exit-s). Polls, since that plant is not our child.
fn wait_truth_rows(truth_path: &Path, rows: usize) -> Result<()> {
    let deadline = std::time::Instant::now() + EXIT_TIMEOUT;
    while Table::read(truth_path).map_or(true, |t| t.rows < rows) {
        if std::time::Instant::now() > deadline {
            bail!("{} never held the whole run", truth_path.display());
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    Ok(())
}
