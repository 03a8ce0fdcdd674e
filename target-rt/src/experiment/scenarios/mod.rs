//! The experiments themselves, one module each: run both processes, analyse, write the
//! CSV, SVG and JSON outputs and the summary.

pub(super) mod force_sweep;
pub(super) mod friction_id;
pub(super) mod isometric;
pub(super) mod weights;

use anyhow::Result;
use rig_estimation::FrictionModel;

use super::run::load_model;
use super::ExperimentOptions;

/// The model to use in a force experiment: the given file, or a fresh identification.
pub(super) fn model_for(opts: &ExperimentOptions, axis: usize) -> Result<(FrictionModel, String)> {
    if let Some(path) = &opts.friction_model {
        return Ok((load_model(path)?, format!("model from {}", path.display())));
    }
    let dir = opts.out.join("friction-id");
    let (_, models) = friction_id::friction_id(opts, &dir)?;
    Ok((
        models[axis],
        format!("model identified first in {}", dir.display()),
    ))
}
