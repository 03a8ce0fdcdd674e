//! `x-weights`, `y-weights`: square-wave weights on a rope (Figures 17, 18), and with the
//! admittance controller how far the arm yields.

use std::path::{Path, PathBuf};

use anyhow::Result;
use serde::Serialize;

use super::model_for;
use crate::app::AppParams;
use crate::controller::{AdmittanceParams, AdmittanceState, ControllerChoice};
use crate::experiment::analysis::{benchmark_lines, dither_felt, metrics_for, write_metrics};
use crate::experiment::data::{write_csv, Joined};
use crate::experiment::metrics::plateaus;
use crate::experiment::plot::{
    figure, Panel, Series, BLACK, BLUE, GREEN, GREY, ORANGE, PURPLE, RED,
};
use crate::experiment::run::{base_params, two_process_run};
use crate::experiment::{ExperimentOptions, Outcome};
use crate::reference::Reference;

/// The weight experiment of `axis` (0: X, Figure 17; 1: Y, Figure 18) into `opts.out`.
pub(crate) fn weights(opts: &ExperimentOptions, axis: usize) -> Result<Outcome> {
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
    let felt = dither_felt(&j, name, &static_, &params.dither, params.nominal.lever_m)?;
    let dither_path = dir.join("dither.json");
    std::fs::write(&dither_path, serde_json::to_string_pretty(&felt)?)?;
    files.push(dither_path);

    let t = j.t();
    let f_true = j.truth(&format!("{name}.force_true_n"))?;
    let theta = j.truth(&format!("{name}.theta"))?;
    let est = j.cap(&format!("{name}.f_dob_friction"))?;
    let dob = j.cap(&format!("{name}.f_dob"))?;
    let mom = j.cap(&format!("{name}.f_momentum"))?;
    let kal = j.cap(&format!("{name}.f_kalman"))?;
    let stat = j.cap(&format!("{name}.f_static"))?;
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
            "f_static_n",
            "f_sensor_n",
        ],
        &[
            &t, &theta, &f_true, &weight, &dob, &est, &mom, &kal, &stat, &sensor,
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
                        label: "Kalman, period mean (standstill)",
                        x: &t,
                        y: &stat,
                        color: BLACK,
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
        "{} axis weight experiment, g = {} rad/s, {model_note}\nall {} plateaus (metrics.json):\n{}{}\n{} plateaus while moving, t < 40 s (metrics-moving.json):\n{}{}\n{} plateaus at standstill, t >= 40 s (metrics-static.json):\n{}{}",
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
        felt.line(),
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
    /// Start of the plateau (s).
    pub t_start_s: f64,
    /// End of the plateau (s).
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
