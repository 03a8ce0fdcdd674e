//! `friction-id`: constant-velocity sweeps in both directions, per-branch least squares,
//! sigmoid blend, gravity term; the model goes to `friction-model.json` (Figure 10).

use std::path::Path;

use anyhow::{Context, Result};
use rig_estimation::{identify_with, FrictionModel, IdentifyOptions};
use serde::Serialize;

use crate::experiment::analysis::{cruise_samples, equal_per_pass, pass_sums};
use crate::experiment::data::write_csv;
use crate::experiment::plot::{figure, Panel, Series, BLUE, GREEN, ORANGE};
use crate::experiment::run::{base_params, two_process_run};
use crate::experiment::{Experiment, ExperimentOptions, Outcome};
use crate::reference::{Reference, SweepPlan};

/// Sweep velocities (joint rad/s): the brief's ±{0.01 ... 0.8}, alternating sign so the
/// passes cancel out and stay inside the joint range.
const SWEEP_SPEEDS: [f64; 7] = [0.01, 0.02, 0.05, 0.1, 0.2, 0.4, 0.8];

/// The passes of the sweep, at [`SWEEP_SPEEDS`] alternating in sign.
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

/// Friction identification (Figure 10) into `dir`: constant-velocity sweeps in both
/// directions on both axes; returns the outcome and the identified model of each axis.
pub(crate) fn friction_id(
    opts: &ExperimentOptions,
    dir: &Path,
) -> Result<(Outcome, [FrictionModel; 2])> {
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
        let per_pass = cruise_samples(&plan, &t);
        let points = equal_per_pass(&per_pass, &omega, &tau, &theta);
        let passes = pass_sums(&per_pass, &omega, &tau, &true_f, &theta);
        let fit = identify_with(&points, &IdentifyOptions::default())
            .with_context(|| format!("identifying the {name} axis friction"))?;
        let model = fit.model;
        models[axis] = model;
        let rows: Vec<PassRow> = passes
            .iter()
            .filter(|p| p.samples > 0)
            .map(|p| {
                let v = p.mean(p.omega);
                PassRow {
                    velocity: v,
                    // Gravity removed with the identified G so the points compare to friction.
                    dob_torque: p.mean(p.tau_dis) - model.gravity(p.mean(p.theta)),
                    true_friction: p.mean(p.true_friction),
                    model_friction: model.friction(v),
                    samples: p.samples,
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
