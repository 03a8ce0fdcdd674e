//! `isometric`: the X axis held at several poses while an emulated hand pushes known force
//! profiles (steps, ramps, a slow sine): the estimates at standstill, with the dither on.

use anyhow::Result;
use serde::Serialize;

use super::model_for;
use crate::experiment::analysis::{dither_felt, metrics_for, DitherFelt};
use crate::experiment::data::write_csv;
use crate::experiment::metrics::{plateaus, MetricsTable};
use crate::experiment::plot::{figure, Panel, Series, BLACK, BLUE, GREEN, GREY, RED};
use crate::experiment::run::{base_params, two_process_run};
use crate::experiment::{ExperimentOptions, Outcome};
use crate::reference::Reference;

/// The poses (rad) the arm is held at, one run each.
pub const POSES: [f64; 3] = [-0.2, 0.0, 0.2];
/// The arm reaches its pose by this time (s); the push starts at [`PUSH_START_S`].
const REACH_S: f64 = 2.0;
/// Start of the push profile (s).
pub const PUSH_START_S: f64 = 4.0;
/// Length of each run (s).
const DURATION_S: f64 = 40.5;
/// The emulated hand's effective mass (kg) and damping (N·s/m) (rig-physics `HandLoad`'s
/// defaults: an arm end point pushing isometrically).
const HAND_MASS_KG: f64 = 1.5;
const HAND_DAMPING_N_S_PER_M: f64 = 10.0;
/// Dither of this experiment unless `--set` says otherwise (see docs/estimation.md).
pub const DEFAULT_DITHER_NM: f64 = 3.0;
/// Dither frequency of this experiment unless `--set` says otherwise.
pub const DEFAULT_DITHER_HZ: f64 = 5.0;

/// The push (N, load convention), relative to [`PUSH_START_S`]: steps of 10 N and −15 N
/// (60 ms edges), a ramp 0 → 20 N → −20 N, a 0.1 Hz sine of 15 N, then 0.
pub fn push_points() -> Vec<(f64, f64)> {
    let e = 0.06;
    let mut p = vec![
        (0.0, 0.0),
        (e, 10.0),
        (5.0, 10.0),
        (5.0 + e, -15.0),
        (10.0, -15.0),
        (10.0 + e, 0.0),
        (12.0, 0.0),
        (17.0, 20.0),
        (19.0, 20.0),
        (25.0, -20.0),
        (26.0, -20.0),
        (27.0, 0.0),
    ];
    // Slow sine 27..37 s, sampled every 50 ms (the truth records the force applied).
    for k in 1..=200 {
        let t = k as f64 * 0.05;
        p.push((27.0 + t, 15.0 * (std::f64::consts::TAU * 0.1 * t).sin()));
    }
    p.into_iter().map(|(t, f)| (t + PUSH_START_S, f)).collect()
}

/// The segments of the push (s, absolute): steps, ramps, sine.
const SEGMENTS: [(&str, f64, f64); 3] = [
    ("steps", PUSH_START_S, PUSH_START_S + 10.0),
    ("ramps", PUSH_START_S + 12.0, PUSH_START_S + 27.0),
    ("sine", PUSH_START_S + 27.0, PUSH_START_S + 37.0),
];

/// One pose's results.
#[derive(Debug, Clone, Serialize)]
struct PoseResult {
    theta_rad: f64,
    /// Step plateaus (1.0..4.5 s after each step, 0 N included).
    plateaus: MetricsTable,
    /// RMSE (N) per segment and source: `segment -> source -> RMSE`.
    segments: std::collections::BTreeMap<String, std::collections::BTreeMap<String, f64>>,
    felt: DitherFelt,
}

/// The isometric experiment into `opts.out`.
pub(crate) fn isometric(opts: &ExperimentOptions) -> Result<Outcome> {
    let (model, model_note) = model_for(opts, 0)?;
    let mut base = base_params(opts)?;
    base.friction = model;
    base.controller = opts.controller;
    // On by default here (a `--set` of either parameter wins).
    if !opts.set.contains_key("dither_amplitude_nm") {
        base.dither.amplitude_nm = DEFAULT_DITHER_NM;
    }
    if !opts.set.contains_key("dither_freq_hz") {
        base.dither.frequency_hz = DEFAULT_DITHER_HZ;
    }
    // plant-emulator's LoadConfig::Hand (rig-physics `HandLoad`), by `--load-x @FILE`.
    let hand = serde_json::json!({"Hand": {
        "push": {"Points": push_points()},
        "mass_kg": HAND_MASS_KG,
        "damping_n_s_per_m": HAND_DAMPING_N_S_PER_M,
    }});
    let hand_path = opts.out.join("hand-load.json");
    std::fs::write(&hand_path, serde_json::to_string_pretty(&hand)?)?;
    let mut files = vec![hand_path.clone()];
    let mut results = Vec::new();
    let mut summary = format!(
        "isometric experiment (X axis held, emulated hand: steps, ramps, slow sine), g = {} rad/s, {model_note}\ndither {:.2} N·m at {:.2} Hz while held\n",
        opts.observer_g, base.dither.amplitude_nm, base.dither.frequency_hz
    );
    for (pi, &pose) in POSES.iter().enumerate() {
        let mut params = base.clone();
        params.references = vec![Reference::Hold { theta: 0.0 }; 2];
        if pose != 0.0 {
            // A quarter sine to the pose, then hold.
            params.references[0] = Reference::Sine {
                amplitude: pose,
                period_s: 4.0 * REACH_S,
                hold_after_s: REACH_S,
            };
        }
        let dir = opts.out.join(format!("pose-{pi}"));
        let j = two_process_run(
            opts,
            &dir,
            &["--load-x".to_string(), format!("@{}", hand_path.display())],
            params.clone(),
            DURATION_S,
        )?;
        let push = j.truth("x.weight_n")?;
        let samples = |s: f64| (s / j.dt).round() as usize;
        let start = samples(PUSH_START_S - 1.0);
        let plats: Vec<(usize, usize)> =
            plateaus(&push, 1e-9, samples(4.5), samples(1.0), samples(3.5))
                .into_iter()
                .filter(|p| p.0 >= start)
                .filter(|p| p.1 <= samples(PUSH_START_S + 12.0))
                .collect();
        let table = metrics_for(&j, "x", &plats)?;
        let t = j.t();
        let f_true = j.truth("x.force_true_n")?;
        let theta = j.truth("x.theta")?;
        let mut segments = std::collections::BTreeMap::new();
        let cols = [
            ("rtob", "f_dob_friction"),
            ("kalman", "f_kalman"),
            ("kalman_static", "f_static"),
            ("sensor", "f_sensor"),
        ];
        let mut series = Vec::new();
        for (_, c) in cols {
            series.push(j.cap(&format!("x.{c}"))?);
        }
        for (seg, a, b) in SEGMENTS {
            let mask: Vec<bool> = t.iter().map(|&x| (a + 1.0..=b).contains(&x)).collect();
            let mut row = std::collections::BTreeMap::new();
            for ((src, _), s) in cols.iter().zip(&series) {
                if let Ok(v) = rig_estimation::metrics::rmse_on_mask(s, &f_true, &mask) {
                    row.insert(src.to_string(), v);
                }
            }
            segments.insert(seg.to_string(), row);
        }
        // On the step plateaus: elsewhere the push's own changes would count as vibration.
        let felt = dither_felt(&j, "x", &plats, &params.dither, params.nominal.lever_m)?;
        let csv = dir.join("isometric.csv");
        write_csv(
            &csv,
            &[
                "t_s",
                "theta_rad",
                "force_true_n",
                "push_n",
                "f_dob_friction_n",
                "f_kalman_n",
                "f_static_n",
                "f_sensor_n",
            ],
            &[
                &t, &theta, &f_true, &push, &series[0], &series[1], &series[2], &series[3],
            ],
        )?;
        files.push(csv);
        let svg = dir.join("isometric.svg");
        figure(
            &svg,
            1100,
            420,
            &[
                Panel {
                    title: &format!("X axis held at {pose:+.2} rad, emulated hand pushing"),
                    x_label: "time (s)",
                    y_label: "force (N)",
                    series: vec![
                        Series {
                            label: "sensor",
                            x: &t,
                            y: &series[3],
                            color: GREY,
                            points: false,
                        },
                        Series {
                            label: "RTOB",
                            x: &t,
                            y: &series[0],
                            color: BLUE,
                            points: false,
                        },
                        Series {
                            label: "Kalman observer",
                            x: &t,
                            y: &series[1],
                            color: GREEN,
                            points: false,
                        },
                        Series {
                            label: "Kalman, period mean (standstill)",
                            x: &t,
                            y: &series[2],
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
        let mpath = dir.join("metrics.json");
        std::fs::write(&mpath, serde_json::to_string_pretty(&table)?)?;
        files.push(mpath);
        summary.push_str(&format!(
            "\npose {pose:+.2} rad: {} step plateaus (pose-{pi}/metrics.json):\n{}",
            plats.len(),
            table.render()
        ));
        for (seg, row) in &segments {
            let cells: Vec<String> = row.iter().map(|(k, v)| format!("{k} {v:.3}")).collect();
            summary.push_str(&format!("{seg} RMSE N: {}\n", cells.join(", ")));
        }
        summary.push_str(&felt.line());
        results.push(PoseResult {
            theta_rad: pose,
            plateaus: table,
            segments,
            felt,
        });
    }
    // The worst pose by the ratio to that pose's sensor.
    let worst = results
        .iter()
        .filter_map(|r| {
            let t = &r.plateaus;
            Some((
                r.theta_rad,
                t.kalman_static.rmse_plateau_n?,
                t.sensor.rmse_plateau_n?,
            ))
        })
        .max_by(|a, b| (a.1 / a.2).total_cmp(&(b.1 / b.2)));
    if let Some((pose, e, s)) = worst {
        summary.push_str(&format!(
            "benchmark: worst pose ({pose:+.2} rad): kalman_static plateau RMSE {e:.3} N vs the sensor's {s:.3} N: {:.2}x (target <= 1.5x): {}\n",
            e / s,
            if e <= 1.5 * s { "met" } else { "NOT met" }
        ));
    }
    let path = opts.out.join("isometric.json");
    std::fs::write(&path, serde_json::to_string_pretty(&results)?)?;
    files.push(path);
    Ok(Outcome {
        experiment: opts.experiment,
        out: opts.out.clone(),
        files,
        metrics: results.first().map(|r| r.plateaus),
        summary,
    })
}
