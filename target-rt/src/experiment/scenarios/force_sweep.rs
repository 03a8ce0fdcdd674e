//! `force-sweep`: -30 N to +30 N applied to the X axis while it moves slowly (Figure 11).

use anyhow::Result;

use super::model_for;
use crate::experiment::analysis::{acceleration, metrics_for, write_metrics};
use crate::experiment::data::write_csv;
use crate::experiment::plot::{figure, Panel, Series, BLUE, GREY, RED};
use crate::experiment::run::{base_params, two_process_run};
use crate::experiment::{Experiment, ExperimentOptions, Outcome};
use crate::reference::Reference;

/// Nominal tray mass (kg) behind the sensor, for the "estimated sensor reading".
const TRAY_MASS_KG: f64 = 0.6;
const GRAVITY: f64 = 9.81;

/// The force sweep (Figure 11) into `opts.out`.
pub(crate) fn force_sweep(opts: &ExperimentOptions) -> Result<Outcome> {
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
        &mut table.kalman_static,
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
