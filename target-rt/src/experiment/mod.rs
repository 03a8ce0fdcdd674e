//! The paper's experiments as runnable scenarios: each starts (or uses) a plant-emulator in
//! lockstep, runs target-rt's cycle, joins the capture with the plant's ground truth and writes
//! CSV, SVG plots and `metrics.json` into the output folder.
//!
//! - `friction-id`: constant-velocity sweeps in both directions, per-branch least squares,
//!   sigmoid blend, gravity term; the model goes to `friction-model.json` (Figure 10).
//! - `force-sweep`: -30 N to +30 N applied to the X axis while it moves slowly (Figure 11).
//! - `x-weights`, `y-weights`: square-wave weights on a rope (Figures 17, 18).
//!
//! [`sweep`] runs one of them over a grid of parameters, one lockstep process pair per point.

pub mod data;
pub mod metrics;
pub mod plot;
pub mod progress;
pub mod summary;
pub mod sweep;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use rig_can::url::BusUrl;
use rig_estimation::{identify_with, FrictionModel, IdentifyOptions, SweepPoint};
use serde::Serialize;

use crate::app::AppParams;
use crate::controller::{AdmittanceParams, AdmittanceState, ControllerChoice};
use crate::reference::{Reference, SweepPlan};
use crate::runner::Mode;
use crate::RunOptions;
use data::{write_csv, Joined, Table};
use metrics::{plateaus, source_metrics, MetricsTable};
use plot::{figure, Panel, Series, BLUE, GREEN, GREY, ORANGE, PURPLE, RED};

/// The experiments.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Experiment {
    FrictionId,
    ForceSweep,
    XWeights,
    YWeights,
}

/// Options of an experiment run.
#[derive(Debug, Clone)]
pub struct ExperimentOptions {
    pub experiment: Experiment,
    pub out: PathBuf,
    /// The plant-emulator binary (default: next to this executable).
    pub plant_bin: Option<PathBuf>,
    /// Bus to use (default: a private UDP multicast port on loopback).
    pub bus: Option<BusUrl>,
    /// Use a plant-emulator that is already running (lockstep) instead of starting one; its
    /// ground truth is then read from `truth`.
    pub use_running_plant: bool,
    pub truth: Option<PathBuf>,
    pub seed: u64,
    pub observer_g: f64,
    pub friction_model: Option<PathBuf>,
    pub period_us: u64,
    /// Online parameters of target-rt set before the runs (as `--set NAME=VALUE`).
    pub set: serde_json::Map<String, serde_json::Value>,
    /// A RigParams JSON for the plant (`plant-emulator --config`), e.g. another encoder.
    pub plant_config: Option<PathBuf>,
    /// Show a progress bar with the time left (only if stderr is a terminal).
    pub progress: bool,
    /// Controller of the weight experiments (friction identification and the force sweep
    /// always track with the cascade). With `admittance` the arm yields to the weights and
    /// `admittance.json` / `<axis>-admittance.svg` compare it with the configured dynamics.
    pub controller: ControllerChoice,
}

impl ExperimentOptions {
    /// The defaults of the command line for `experiment` into `out`.
    pub fn new(experiment: Experiment, out: PathBuf) -> Self {
        Self {
            experiment,
            out,
            plant_bin: None,
            bus: None,
            use_running_plant: false,
            truth: None,
            seed: 1,
            observer_g: 100.0,
            friction_model: None,
            period_us: 1000,
            set: serde_json::Map::new(),
            plant_config: None,
            progress: true,
            controller: ControllerChoice::default(),
        }
    }
}

/// Nominal tray mass (kg) behind the sensor, for the "estimated sensor reading".
const TRAY_MASS_KG: f64 = 0.6;
const GRAVITY: f64 = 9.81;

struct PlantProc(Child);
impl Drop for PlantProc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn plant_bin(opts: &ExperimentOptions) -> Result<PathBuf> {
    if let Some(p) = &opts.plant_bin {
        return Ok(p.clone());
    }
    let exe = std::env::current_exe().context("locating target-rt")?;
    let p = exe.with_file_name("plant-emulator");
    if !p.exists() {
        bail!(
            "plant-emulator not found next to {} (build it: cargo build -p plant-emulator), or pass --plant-bin",
            exe.display()
        );
    }
    Ok(p)
}

/// Rig time and wall time of this thread's runs since [`speed_reset`] (experiments run their
/// passes on the calling thread).
#[derive(Clone, Copy, Default)]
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

fn speed_reset() {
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
fn speed_line() -> String {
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
fn two_process_run(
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
    let mut plant = None;
    if !opts.use_running_plant {
        let log = std::fs::File::create(dir.join("plant.log"))?;
        let child = Command::new(plant_bin(opts)?)
            .arg("--bus")
            .arg(bus.to_string())
            .args([
                "--mode",
                "lockstep",
                "--rt-priority",
                "0",
                "--idle-exit-s",
                "2",
            ])
            .arg("--period-us")
            .arg(opts.period_us.to_string())
            .arg("--seed")
            .arg(opts.seed.to_string())
            .arg("--truth")
            .arg(&truth_path)
            .args(
                opts.plant_config
                    .iter()
                    .flat_map(|c| [std::ffi::OsStr::new("--config"), c.as_os_str()]),
            )
            .args(plant_args)
            .stdout(Stdio::null())
            .stderr(Stdio::from(log))
            .spawn()
            .context("starting plant-emulator")?;
        let mut child = PlantProc(child);
        wait_plant_ready(&mut child, &dir.join("plant.log"))?;
        plant = Some(child);
    }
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
        bail!(
            "the run ended abnormally: {:?} (see {})",
            report.stop_reason,
            dir.display()
        );
    }
    if let Some(mut p) = plant.take() {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
        loop {
            if p.0.try_wait()?.is_some() {
                break;
            }
            if std::time::Instant::now() > deadline {
                bail!("plant-emulator did not exit after the run");
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    } else {
        // A running plant flushes its truth when it exits (use --idle-exit-s).
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
        while Table::read(&truth_path).map_or(true, |t| t.rows < report.cycles as usize) {
            if std::time::Instant::now() > deadline {
                bail!("{} never held the whole run", truth_path.display());
            }
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
    }
    speed_add(rig_s, started.elapsed().as_secs_f64(), sync_wall_s);
    let capture = Table::read(&capture_path)?;
    let truth = Table::read(&truth_path)?;
    Joined::new(capture, truth, opts.period_us as f64 * 1e-6)
}

/// Waits until the plant says it is on the bus (its nodes boot right after), so that the
/// master's NMT reset reaches a listening plant; fails if the plant exits first.
fn wait_plant_ready(plant: &mut PlantProc, log: &Path) -> Result<()> {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    loop {
        if std::fs::read_to_string(log).is_ok_and(|t| t.contains(" axes on ")) {
            return Ok(());
        }
        if let Some(status) = plant.0.try_wait()? {
            bail!(
                "plant-emulator exited ({status}) before it was ready; see {}",
                log.display()
            );
        }
        if std::time::Instant::now() > deadline {
            bail!("plant-emulator not ready after 10 s; see {}", log.display());
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

fn base_params(opts: &ExperimentOptions) -> Result<AppParams> {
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

/// What an experiment produced.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    pub experiment: Experiment,
    pub out: PathBuf,
    pub files: Vec<PathBuf>,
    pub metrics: Option<MetricsTable>,
    pub summary: String,
}

/// Runs an experiment.
pub fn run_experiment(opts: &ExperimentOptions) -> Result<Outcome> {
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    speed_reset();
    let mut outcome = match opts.experiment {
        Experiment::FrictionId => friction_id(opts, &opts.out).map(|(o, _)| o),
        Experiment::ForceSweep => force_sweep(opts),
        Experiment::XWeights => weights(opts, 0),
        Experiment::YWeights => weights(opts, 1),
    }?;
    outcome.summary.push_str(&speed_line());
    std::fs::write(outcome.out.join("summary.txt"), &outcome.summary)?;
    Ok(outcome)
}

/// Sweep velocities (joint rad/s): the brief's ±{0.01 ... 0.8}, alternating sign so the
/// passes cancel out and stay inside the joint range.
const SWEEP_SPEEDS: [f64; 7] = [0.01, 0.02, 0.05, 0.1, 0.2, 0.4, 0.8];

fn sweep_plan() -> SweepPlan {
    let mut v = Vec::new();
    for s in SWEEP_SPEEDS {
        v.push(s);
        v.push(-s);
    }
    SweepPlan::new(&v, 0.3, 3.0, 0.3, 0.6)
}

/// Per-pass averages used for the table and the plot.
#[derive(Debug, Clone, Serialize)]
struct PassRow {
    velocity: f64,
    dob_torque: f64,
    true_friction: f64,
    model_friction: f64,
    samples: usize,
}

fn friction_id(opts: &ExperimentOptions, dir: &Path) -> Result<(Outcome, [FrictionModel; 2])> {
    let plan = sweep_plan();
    let mut params = base_params(opts)?;
    params.references = vec![Reference::Sweep(plan); 2];
    let duration = plan.duration_s() + 0.5;
    let j = two_process_run(opts, dir, &[], params, duration)?;
    let t = j.t();
    let mut models = [FrictionModel::zero(), FrictionModel::zero()];
    let mut files = Vec::new();
    let mut summary = String::new();
    for (axis, name) in ["x", "y"].iter().enumerate() {
        let omega = j.cap(&format!("{name}.omega"))?;
        let tau = j.cap(&format!("{name}.tau_dis"))?;
        let theta = j.cap(&format!("{name}.theta"))?;
        let true_f = j.truth(&format!("{name}.tau_friction"))?;
        // Samples of each pass's steady cruise (after a settling time), then an equal number
        // per pass: the paper averages per sweep (eq 8), so every velocity weighs the same,
        // while the spread of angles inside a pass still identifies the gravity term.
        let mut per_pass: Vec<Vec<usize>> = vec![Vec::new(); plan.count];
        for (k, &tk) in t.iter().enumerate() {
            let ph = plan.phase(tk);
            let settle = (0.4 * plan.cruise[ph.pass.min(plan.count - 1)]).min(0.5);
            if ph.cruising && ph.since_cruise_start > settle {
                per_pass[ph.pass].push(k);
            }
        }
        let per = per_pass
            .iter()
            .filter(|p| !p.is_empty())
            .map(Vec::len)
            .min()
            .unwrap_or(0);
        let mut points = Vec::new();
        let mut passes: Vec<(f64, f64, f64, f64, usize)> =
            vec![(0.0, 0.0, 0.0, 0.0, 0); plan.count];
        for (pass, idx) in per_pass.iter().enumerate() {
            for &k in idx {
                let p = &mut passes[pass];
                p.0 += omega[k];
                p.1 += tau[k];
                p.2 += true_f[k];
                p.3 += theta[k];
                p.4 += 1;
            }
            if idx.is_empty() || per == 0 {
                continue;
            }
            for i in 0..per {
                let k = idx[i * idx.len() / per];
                points.push(SweepPoint {
                    velocity: omega[k],
                    torque: tau[k],
                    theta_mean: theta[k],
                });
            }
        }
        let fit = identify_with(&points, &IdentifyOptions::default())
            .with_context(|| format!("identifying the {name} axis friction"))?;
        let model = fit.model;
        models[axis] = model;
        let rows: Vec<PassRow> = passes
            .iter()
            .filter(|p| p.4 > 0)
            .map(|p| {
                let n = p.4 as f64;
                let v = p.0 / n;
                PassRow {
                    velocity: v,
                    // Gravity removed with the identified G so the points compare to friction.
                    dob_torque: p.1 / n - model.gravity(p.3 / n),
                    true_friction: p.2 / n,
                    model_friction: model.friction(v),
                    samples: p.4,
                }
            })
            .collect();
        let path = dir.join(if axis == 0 {
            "friction-model.json".to_string()
        } else {
            format!("friction-model-{name}.json")
        });
        std::fs::write(&path, model.to_json_string()?)?;
        files.push(path);
        let csv = dir.join(format!("friction-{name}.csv"));
        let cols: Vec<Vec<f64>> = vec![
            rows.iter().map(|r| r.velocity).collect(),
            rows.iter().map(|r| r.dob_torque).collect(),
            rows.iter().map(|r| r.true_friction).collect(),
            rows.iter().map(|r| r.model_friction).collect(),
        ];
        write_csv(
            &csv,
            &[
                "velocity_rad_s",
                "dob_friction_nm",
                "true_friction_nm",
                "model_friction_nm",
            ],
            &cols.iter().map(Vec::as_slice).collect::<Vec<_>>(),
        )?;
        files.push(csv);
        let vgrid: Vec<f64> = (0..=400).map(|i| -0.9 + 1.8 * i as f64 / 400.0).collect();
        let mgrid: Vec<f64> = vgrid.iter().map(|&v| model.friction(v)).collect();
        let svg = dir.join(format!("friction-{name}.svg"));
        figure(
            &svg,
            900,
            520,
            &[Panel {
                title: &format!(
                    "Friction identification, {} axis (Figure 10)",
                    name.to_uppercase()
                ),
                x_label: "joint velocity (rad/s)",
                y_label: "friction torque (N·m)",
                series: vec![
                    Series {
                        label: "identified model (LS + sigmoid)",
                        x: &vgrid,
                        y: &mgrid,
                        color: BLUE,
                        points: false,
                    },
                    Series {
                        label: "DOB sweep means - gravity",
                        x: &cols[0],
                        y: &cols[1],
                        color: ORANGE,
                        points: true,
                    },
                    Series {
                        label: "true plant friction (mean per pass)",
                        x: &cols[0],
                        y: &cols[2],
                        color: GREEN,
                        points: true,
                    },
                ],
            }],
        )?;
        files.push(svg);
        summary.push_str(&format!(
            "{} axis: Fc+ {:.3} N·m, B+ {:.3}, Fc- {:.3}, B- {:.3}, k {:.1} s/rad{}, G {:.3} N·m; fit rms {:.3} N·m ({} + {} samples)\n",
            name.to_uppercase(),
            model.fc_pos,
            model.b_pos,
            model.fc_neg,
            model.b_neg,
            model.k,
            if fit.k_at_cap { " (at cap)" } else { "" },
            model.gravity_amplitude,
            fit.rms,
            fit.n_pos,
            fit.n_neg
        ));
        summary.push_str(&format!(
            "  {:>9} {:>11} {:>11} {:>11}\n",
            "v rad/s", "DOB N·m", "true N·m", "model N·m"
        ));
        for r in &rows {
            summary.push_str(&format!(
                "  {:>9.3} {:>11.3} {:>11.3} {:>11.3}\n",
                r.velocity, r.dob_torque, r.true_friction, r.model_friction
            ));
        }
    }
    std::fs::write(dir.join("summary.txt"), &summary)?;
    Ok((
        Outcome {
            experiment: Experiment::FrictionId,
            out: dir.to_path_buf(),
            files,
            metrics: None,
            summary,
        },
        models,
    ))
}

/// The model to use in a force experiment: the given file, or a fresh identification.
fn model_for(opts: &ExperimentOptions, axis: usize) -> Result<(FrictionModel, String)> {
    if let Some(path) = &opts.friction_model {
        return Ok((load_model(path)?, format!("model from {}", path.display())));
    }
    let dir = opts.out.join("friction-id");
    let (_, models) = friction_id(opts, &dir)?;
    Ok((
        models[axis],
        format!("model identified first in {}", dir.display()),
    ))
}

fn metrics_for(j: &Joined, name: &str, plats: &[(usize, usize)]) -> Result<MetricsTable> {
    let truth = j.truth(&format!("{name}.force_true_n"))?;
    let weight = j.truth(&format!("{name}.weight_n"))?;
    let m = |col: &str| -> Result<_> {
        let est = j.cap(&format!("{name}.{col}"))?;
        Ok(source_metrics(&est, &truth, &weight, plats, j.dt))
    };
    Ok(MetricsTable {
        dob: m("f_dob")?,
        dob_friction: m("f_dob_friction")?,
        momentum: m("f_momentum")?,
        kalman: m("f_kalman")?,
        sensor: m("f_sensor")?,
    })
}

fn benchmark_lines(t: &MetricsTable, g: f64) -> String {
    let mut s = String::new();
    if let (Some(e), Some(sn)) = (t.dob_friction.rmse_plateau_n, t.sensor.rmse_plateau_n) {
        let ratio = e / sn;
        s.push_str(&format!(
            "benchmark: dob_friction plateau RMSE / sensor plateau RMSE = {:.3} / {:.3} = {:.3} (target <= 0.95): {}\n",
            e,
            sn,
            ratio,
            if ratio <= 0.95 { "met" } else { "NOT met" }
        ));
    }
    if let Some(lag) = t.dob_friction.lag_ms {
        s.push_str(&format!(
            "benchmark: dob_friction lag {:.1} ms at g = {} rad/s (target <= 15 ms): {}\n",
            lag,
            g,
            if lag <= 15.0 { "met" } else { "NOT met" }
        ));
    }
    if let (Some(e), Some(sn)) = (t.dob_friction.rmse_plateau_n, t.dob.rmse_plateau_n) {
        s.push_str(&format!(
            "friction compensation: plateau RMSE {:.3} N with, {:.3} N without ({})\n",
            e,
            sn,
            if e < sn {
                "improves"
            } else {
                "does NOT improve"
            }
        ));
    }
    s
}

fn write_metrics(dir: &Path, t: &MetricsTable) -> Result<PathBuf> {
    let path = dir.join("metrics.json");
    std::fs::write(&path, serde_json::to_string_pretty(t)?)?;
    Ok(path)
}

fn weights(opts: &ExperimentOptions, axis: usize) -> Result<Outcome> {
    let name = ["x", "y"][axis];
    let (model, model_note) = model_for(opts, axis)?;
    let mut params = base_params(opts)?;
    params.friction = model;
    params.controller = opts.controller;
    let sine = Reference::Sine {
        amplitude: 0.25,
        period_s: 20.0,
        hold_after_s: 40.0,
    };
    params.references = vec![Reference::Hold { theta: 0.0 }; 2];
    params.references[axis] = sine;
    let load_flag = if axis == 0 { "--load-x" } else { "--load-y" };
    let dir = opts.out.clone();
    let j = two_process_run(
        opts,
        &dir,
        &[load_flag.to_string(), "paper".to_string()],
        params.clone(),
        50.5,
    )?;
    let weight = j.truth(&format!("{name}.weight_n"))?;
    let samples = |s: f64| (s / j.dt).round() as usize;
    let plats = plateaus(&weight, 1e-9, samples(4.5), samples(1.0), samples(3.5));
    let table = metrics_for(&j, name, &plats)?;
    let mut files = vec![write_metrics(&dir, &table)?];
    // The same figures on the plateaus while the rocker moves (before the hold at 40 s):
    // at standstill stiction is indistinguishable from a static force.
    let hold_start = samples(40.0);
    let moving: Vec<(usize, usize)> = plats
        .iter()
        .copied()
        .filter(|p| p.1 <= hold_start)
        .collect();
    let static_: Vec<(usize, usize)> = plats
        .iter()
        .copied()
        .filter(|p| p.0 >= hold_start)
        .collect();
    let table_moving = metrics_for(&j, name, &moving)?;
    let table_static = metrics_for(&j, name, &static_)?;
    let moving_path = dir.join("metrics-moving.json");
    std::fs::write(&moving_path, serde_json::to_string_pretty(&table_moving)?)?;
    files.push(moving_path);
    let static_path = dir.join("metrics-static.json");
    std::fs::write(&static_path, serde_json::to_string_pretty(&table_static)?)?;
    files.push(static_path);

    let t = j.t();
    let f_true = j.truth(&format!("{name}.force_true_n"))?;
    let theta = j.truth(&format!("{name}.theta"))?;
    let est = j.cap(&format!("{name}.f_dob_friction"))?;
    let dob = j.cap(&format!("{name}.f_dob"))?;
    let mom = j.cap(&format!("{name}.f_momentum"))?;
    let kal = j.cap(&format!("{name}.f_kalman"))?;
    let sensor = j.cap(&format!("{name}.f_sensor"))?;
    let csv = dir.join(format!("{name}-weights.csv"));
    write_csv(
        &csv,
        &[
            "t_s",
            "theta_rad",
            "force_true_n",
            "weight_n",
            "f_dob_n",
            "f_dob_friction_n",
            "f_momentum_n",
            "f_kalman_n",
            "f_sensor_n",
        ],
        &[
            &t, &theta, &f_true, &weight, &dob, &est, &mom, &kal, &sensor,
        ],
    )?;
    files.push(csv);
    let svg = dir.join(format!("{name}-weights.svg"));
    let fig = if axis == 0 { 17 } else { 18 };
    figure(
        &svg,
        1100,
        420,
        &[
            Panel {
                title: &format!(
                    "{} axis, weights on a rope (Figure {fig})",
                    name.to_uppercase()
                ),
                x_label: "time (s)",
                y_label: "force (N)",
                series: vec![
                    Series {
                        label: "sensor",
                        x: &t,
                        y: &sensor,
                        color: GREY,
                        points: false,
                    },
                    Series {
                        label: "DOB, no friction comp.",
                        x: &t,
                        y: &dob,
                        color: ORANGE,
                        points: false,
                    },
                    Series {
                        label: "DOB - friction - gravity (RTOB)",
                        x: &t,
                        y: &est,
                        color: BLUE,
                        points: false,
                    },
                    Series {
                        label: "Kalman observer",
                        x: &t,
                        y: &kal,
                        color: GREEN,
                        points: false,
                    },
                    Series {
                        label: "true force",
                        x: &t,
                        y: &f_true,
                        color: RED,
                        points: false,
                    },
                    Series {
                        label: "weight m·g",
                        x: &t,
                        y: &weight,
                        color: PURPLE,
                        points: false,
                    },
                ],
            },
            Panel {
                title: "rocker position",
                x_label: "time (s)",
                y_label: "angle (rad)",
                series: vec![Series {
                    label: "theta",
                    x: &t,
                    y: &theta,
                    color: GREEN,
                    points: false,
                }],
            },
        ],
    )?;
    files.push(svg);
    let summary = format!(
        "{} axis weight experiment, g = {} rad/s, {model_note}\nall {} plateaus (metrics.json):\n{}{}\n{} plateaus while moving, t < 40 s (metrics-moving.json):\n{}{}\n{} plateaus at standstill, t >= 40 s (metrics-static.json):\n{}",
        name.to_uppercase(),
        opts.observer_g,
        plats.len(),
        table.render(),
        benchmark_lines(&table, opts.observer_g),
        moving.len(),
        table_moving.render(),
        benchmark_lines(&table_moving, opts.observer_g),
        static_.len(),
        table_static.render(),
    );
    let mut summary = summary;
    if params.controller == ControllerChoice::Admittance {
        let (text, mut more) = admittance_outputs(&j, &dir, name, &params, &plats)?;
        summary.push_str(&text);
        files.append(&mut more);
    }
    std::fs::write(dir.join("summary.txt"), &summary)?;
    Ok(Outcome {
        experiment: opts.experiment,
        out: dir,
        files,
        metrics: Some(table),
        summary,
    })
}

/// One weight plateau under the admittance controller.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct AdmittancePlateau {
    pub t_start_s: f64,
    pub t_end_s: f64,
    /// Mean true force at the lever end (N).
    pub force_true_n: f64,
    /// Mean of theta - theta_ref (rad): how far the arm yielded.
    pub deflection_rad: f64,
    /// What the configured dynamics give for the true force: `-L (F -+ deadband) / K` (rad).
    pub expected_rad: f64,
}

/// The admittance figures: per plateau the yield against `-L F / K`, and the whole run's
/// angle against the configured dynamics driven by the true force.
fn admittance_outputs(
    j: &Joined,
    dir: &Path,
    name: &str,
    params: &AppParams,
    plats: &[(usize, usize)],
) -> Result<(String, Vec<PathBuf>)> {
    let t = j.t();
    let f_true = j.truth(&format!("{name}.force_true_n"))?;
    let theta = j.truth(&format!("{name}.theta"))?;
    let theta_ref = j.cap(&format!("{name}.theta_ref"))?;
    let f_est = j.cap(&format!("{name}.f_dob_friction"))?;
    let a: AdmittanceParams = params.admittance;
    let lever = params.nominal.lever_m;
    let push = |f: f64| {
        let db = a.deadband.abs();
        let f = if f.abs() <= db {
            0.0
        } else {
            f - db.copysign(f)
        };
        -lever * f
    };
    // The configured dynamics driven by the true force (what an ideal estimate would give).
    let mut st = AdmittanceState::default();
    let configured: Vec<f64> = f_true
        .iter()
        .zip(&theta_ref)
        .map(|(&f, &r)| {
            st.step(&a, push(f), j.dt);
            r + st.x
        })
        .collect();
    let mean = |v: &[f64], p: (usize, usize)| {
        let s = &v[p.0..p.1.min(v.len())];
        s.iter().sum::<f64>() / s.len().max(1) as f64
    };
    let dev: Vec<f64> = theta.iter().zip(&theta_ref).map(|(a, b)| a - b).collect();
    let rows: Vec<AdmittancePlateau> = plats
        .iter()
        .map(|&p| {
            let f = mean(&f_true, p);
            AdmittancePlateau {
                t_start_s: p.0 as f64 * j.dt,
                t_end_s: p.1 as f64 * j.dt,
                force_true_n: f,
                deflection_rad: mean(&dev, p),
                expected_rad: if a.stiffness > 0.0 {
                    (push(f) / a.stiffness).clamp(-a.max_offset, a.max_offset)
                } else {
                    f64::NAN
                },
            }
        })
        .collect();
    let json_path = dir.join("admittance.json");
    std::fs::write(
        &json_path,
        serde_json::to_string_pretty(&serde_json::json!({
            "params": a,
            "lever_m": lever,
            "plateaus": rows,
        }))?,
    )?;
    let mut text = format!(
        "admittance M {} kg·m², D {} N·m·s/rad, K {} N·m/rad, deadband {} N (admittance.json):\n  {:>7} {:>7} {:>9} {:>11} {:>11}\n",
        a.mass, a.damping, a.stiffness, a.deadband, "t0 s", "t1 s", "F true N", "yield rad", "-L F/K rad"
    );
    for r in &rows {
        text.push_str(&format!(
            "  {:>7.1} {:>7.1} {:>9.2} {:>11.4} {:>11.4}\n",
            r.t_start_s, r.t_end_s, r.force_true_n, r.deflection_rad, r.expected_rad
        ));
    }
    let svg = dir.join(format!("{name}-admittance.svg"));
    figure(
        &svg,
        1100,
        420,
        &[
            Panel {
                title: &format!(
                    "{} axis, admittance controller: the arm yields to the weights",
                    name.to_uppercase()
                ),
                x_label: "time (s)",
                y_label: "angle (rad)",
                series: vec![
                    Series {
                        label: "reference",
                        x: &t,
                        y: &theta_ref,
                        color: GREY,
                        points: false,
                    },
                    Series {
                        label: "configured M-D-K response to the true force",
                        x: &t,
                        y: &configured,
                        color: RED,
                        points: false,
                    },
                    Series {
                        label: "measured angle",
                        x: &t,
                        y: &theta,
                        color: BLUE,
                        points: false,
                    },
                ],
            },
            Panel {
                title: "force at the lever end",
                x_label: "time (s)",
                y_label: "force (N)",
                series: vec![
                    Series {
                        label: "true force",
                        x: &t,
                        y: &f_true,
                        color: RED,
                        points: false,
                    },
                    Series {
                        label: "RTOB estimate (drives the admittance)",
                        x: &t,
                        y: &f_est,
                        color: BLUE,
                        points: false,
                    },
                ],
            },
        ],
    )?;
    Ok((text, vec![json_path, svg]))
}

/// Second difference of a signal (central), smoothed by a moving average of `w` samples.
fn acceleration(x: &[f64], dt: f64, w: usize) -> Vec<f64> {
    let n = x.len();
    let mut a = vec![0.0; n];
    for k in 1..n.saturating_sub(1) {
        a[k] = (x[k + 1] - 2.0 * x[k] + x[k - 1]) / (dt * dt);
    }
    let h = w / 2;
    (0..n)
        .map(|k| {
            let lo = k.saturating_sub(h);
            let hi = (k + h + 1).min(n);
            a[lo..hi].iter().sum::<f64>() / (hi - lo) as f64
        })
        .collect()
}

fn force_sweep(opts: &ExperimentOptions) -> Result<Outcome> {
    let (model, model_note) = model_for(opts, 0)?;
    let mut params = base_params(opts)?;
    params.friction = model;
    // The axis moves slowly so friction stays kinetic most of the time (a held axis in
    // stiction hides up to Fs from any current-based estimate).
    params.references = vec![
        Reference::Sine {
            amplitude: 0.15,
            period_s: 5.0,
            hold_after_s: f64::INFINITY,
        },
        Reference::Hold { theta: 0.0 },
    ];
    let dir = opts.out.clone();
    let j = two_process_run(
        opts,
        &dir,
        &[
            "--load-x".to_string(),
            "force:sweep:2:20:-30:30".to_string(),
        ],
        params,
        24.0,
    )?;
    let t = j.t();
    let lever = 0.55;
    let theta = j.cap("x.theta")?;
    let est = j.cap("x.f_dob_friction")?;
    let sensor = j.cap("x.f_sensor")?;
    let f_true = j.truth("x.force_true_n")?;
    let alpha = acceleration(&theta, j.dt, 21);
    // Estimated sensor reading: what the sensor between rocker and tray would show, F_t -
    // m_e g sin(theta) + m_e L theta_dd (the tray terms of Table 1).
    let est_sensor: Vec<f64> = (0..est.len())
        .map(|k| est[k] - TRAY_MASS_KG * GRAVITY * theta[k].sin() + TRAY_MASS_KG * lever * alpha[k])
        .collect();
    let mut table = metrics_for(&j, "x", &[])?;
    // A cross-correlation lag of a slow ramp is ill-conditioned (the error correlates with
    // the motion, not the delay): reported for the step experiments only.
    for m in [
        &mut table.dob,
        &mut table.dob_friction,
        &mut table.momentum,
        &mut table.kalman,
        &mut table.sensor,
    ] {
        m.lag_ms = None;
    }
    let mut files = vec![write_metrics(&dir, &table)?];
    let sweep_mask: Vec<bool> = t.iter().map(|&x| (2.5..=21.5).contains(&x)).collect();
    let rmse_est_sensor =
        rig_estimation::metrics::rmse_on_mask(&est_sensor, &sensor, &sweep_mask).ok();
    let csv = dir.join("force-sweep.csv");
    write_csv(
        &csv,
        &[
            "t_s",
            "theta_rad",
            "force_true_n",
            "f_sensor_n",
            "f_est_n",
            "f_est_sensor_reading_n",
        ],
        &[&t, &theta, &f_true, &sensor, &est, &est_sensor],
    )?;
    files.push(csv);
    let svg = dir.join("force-sweep.svg");
    figure(
        &svg,
        1000,
        460,
        &[
            Panel {
                title:
                    "Force sweep -30..+30 N, X axis (Figure 11): estimated sensor reading vs sensor",
                x_label: "emulated sensor (N)",
                y_label: "estimated sensor reading (N)",
                series: vec![
                    Series {
                        label: "estimate",
                        x: &sensor,
                        y: &est_sensor,
                        color: BLUE,
                        points: true,
                    },
                    Series {
                        label: "identity",
                        x: &sensor,
                        y: &sensor,
                        color: RED,
                        points: false,
                    },
                ],
            },
            Panel {
                title: "over time",
                x_label: "time (s)",
                y_label: "force (N)",
                series: vec![
                    Series {
                        label: "sensor",
                        x: &t,
                        y: &sensor,
                        color: GREY,
                        points: false,
                    },
                    Series {
                        label: "estimated sensor reading",
                        x: &t,
                        y: &est_sensor,
                        color: BLUE,
                        points: false,
                    },
                    Series {
                        label: "true force",
                        x: &t,
                        y: &f_true,
                        color: RED,
                        points: false,
                    },
                ],
            },
        ],
    )?;
    files.push(svg);
    let summary = format!(
        "force sweep, g = {} rad/s, {model_note}\n{}estimated sensor reading vs emulated sensor over the sweep: RMSE {} N\n",
        opts.observer_g,
        table.render(),
        rmse_est_sensor.map_or("-".into(), |v| format!("{v:.3}"))
    );
    std::fs::write(dir.join("summary.txt"), &summary)?;
    Ok(Outcome {
        experiment: Experiment::ForceSweep,
        out: dir,
        files,
        metrics: Some(table),
        summary,
    })
}
