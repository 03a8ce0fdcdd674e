//! The paper's experiments as runnable scenarios: each starts (or uses) a plant-emulator in
//! lockstep, runs target-rt's cycle, joins the capture with the plant's ground truth and writes
//! CSV, SVG plots and `metrics.json` into the output folder.
//!
//! - `friction-id`: constant-velocity sweeps in both directions, per-branch least squares,
//!   sigmoid blend, gravity term; the model goes to `friction-model.json` (Figure 10).
//! - `force-sweep`: -30 N to +30 N applied to the X axis while it moves slowly (Figure 11).
//! - `x-weights`, `y-weights`: square-wave weights on a rope (Figures 17, 18).
//! - `isometric`: the X axis held at three poses while an emulated hand pushes (beyond the
//!   paper: the standstill dither and its period-mean estimate).
//!
//! The pieces: [`launch`] starts the plant and waits for it to be ready, `run` runs both
//! processes once and joins their data ([`data`]), `scenarios` holds the experiments,
//! `analysis` and [`metrics`] what they compute, [`plot`] the figures, [`summary`] the
//! summaries of finished runs. [`sweep`] runs one experiment over a grid of parameters, one
//! lockstep process pair per point.

mod analysis;
pub mod bench;
pub mod data;
pub mod launch;
pub mod metrics;
pub mod plot;
pub mod progress;
pub mod record;
mod run;
mod scenarios;
pub mod summary;
pub mod sweep;

use std::path::PathBuf;

use anyhow::{Context, Result};
use rig_can::url::BusUrl;
use serde::Serialize;

use crate::controller::ControllerChoice;
use metrics::MetricsTable;
pub use run::load_model;
pub use scenarios::weights::AdmittancePlateau;

/// The experiments.
// The variants' doc comments are also the help of the possible values (`--help`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Experiment {
    /// Constant-velocity sweeps both ways: identifies the friction and gravity model
    /// (friction-model.json)
    FrictionId,
    /// -30 N to +30 N on the X axis while it moves slowly: every estimate against the force
    ForceSweep,
    /// Square-wave weights on a rope at the X axis: the estimates on the plateaus
    XWeights,
    /// The same weights at the Y axis
    YWeights,
    /// The X axis held at several poses while an emulated hand pushes steps, ramps and a slow
    /// sine (the standstill dither on)
    Isometric,
}

/// Options of an experiment run.
#[derive(Debug, Clone)]
pub struct ExperimentOptions {
    /// Which experiment.
    pub experiment: Experiment,
    /// Output folder.
    pub out: PathBuf,
    /// The plant-emulator binary (default: next to this executable).
    pub plant_bin: Option<PathBuf>,
    /// Bus to use (default: a private UDP multicast port on loopback).
    pub bus: Option<BusUrl>,
    /// Use a plant-emulator that is already running (lockstep) instead of starting one; its
    /// ground truth is then read from `truth`.
    pub use_running_plant: bool,
    /// The running plant's ground truth file (with `use_running_plant`).
    pub truth: Option<PathBuf>,
    /// Seed of both processes.
    pub seed: u64,
    /// Observer bandwidth g (rad/s).
    pub observer_g: f64,
    /// A friction model file to use instead of identifying one first.
    pub friction_model: Option<PathBuf>,
    /// Cycle period (us).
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
    /// Write each run's `capture.mcap` beside its CSVs (a sweep does only with `--keep-runs`:
    /// without it the CSVs go too).
    pub run_mcap: bool,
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
            run_mcap: true,
        }
    }
}

/// What an experiment produced.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    /// Which experiment.
    pub experiment: Experiment,
    /// Its output folder.
    pub out: PathBuf,
    /// The files written (JSON, CSV, SVG).
    pub files: Vec<PathBuf>,
    /// The force metrics (not for friction identification).
    pub metrics: Option<MetricsTable>,
    /// The text of `summary.txt`.
    pub summary: String,
}

/// Runs an experiment.
pub fn run_experiment(opts: &ExperimentOptions) -> Result<Outcome> {
    std::fs::create_dir_all(&opts.out)
        .with_context(|| format!("creating {}", opts.out.display()))?;
    run::speed_reset();
    let mut outcome = match opts.experiment {
        Experiment::FrictionId => {
            scenarios::friction_id::friction_id(opts, &opts.out).map(|(o, _)| o)
        }
        Experiment::ForceSweep => scenarios::force_sweep::force_sweep(opts),
        Experiment::XWeights => scenarios::weights::weights(opts, 0),
        Experiment::YWeights => scenarios::weights::weights(opts, 1),
        Experiment::Isometric => scenarios::isometric::isometric(opts),
    }?;
    outcome.summary.push_str(&run::speed_line());
    std::fs::write(outcome.out.join("summary.txt"), &outcome.summary)?;
    Ok(outcome)
}
