//! `target-rt experiment sweep`: one experiment over a grid of parameters, every point an
//! independent lockstep process pair (target-rt + plant-emulator) on its own bus address, so
//! that points run in parallel here (`--jobs N`) or as the tasks of a cluster job array
//! (`--index I`, one point per task, the same command), and `sweep-merge` joins their rows.
//!
//! A point is a pure function of its parameters: lockstep runs are deterministic, every point
//! gets the same plant seed and the same friction model file, and nothing measured against a
//! clock enters the results. So the merged table of `--jobs 2` equals that of `--jobs 1` and
//! of a job array, byte for byte (wall times go to `timing.json`, not into the table).
//!
//! Parameter syntax (`--param NAME=VALUES`, repeatable; the points are the cartesian product,
//! or with `--zip` the lists side by side):
//! - `v1,v2,...`: a list, e.g. `observer_g=20,50,100`;
//! - `LO..HI:N`: N points from LO to HI, geometric if both are > 0, e.g. `observer_g=20..500:6`;
//! - `lin:LO..HI:N`: N evenly spaced points, e.g. `kt_error=lin:-0.1..0.1:5`.
//!
//! Names: `observer_g` (or `g`), `seed` (plant noise seed), `encoder_counts` (the plant's
//! encoder counts per motor revolution and the Kalman observer's model of it), `kt_error`
//! (relative error of the nominal torque constant against the plant's 0.32 N·m/A:
//! `ktn = 0.32 (1 + e)`, default 0.03), or any online parameter of target-rt (see
//! docs/parameters.md), e.g. `kalman_bandwidth_hz=2..50:8`.

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use super::plot::{figure_with_legend, Panel, Series, BLUE, GREEN, GREY, ORANGE, PURPLE, RED};
use super::{run_experiment, Experiment, ExperimentOptions};

/// The plant's true torque constant (rig-physics' default), N·m/A: `kt_error` is relative to it.
pub const PLANT_KT: f64 = 0.32;

/// The force sources a row reports (`f_<name>` in the capture), sensor last.
pub const SOURCES: [(&str, &str); 6] = [
    ("dob", "dob"),
    ("rtob", "dob_friction"),
    ("momentum", "momentum"),
    ("kalman", "kalman"),
    ("static", "kalman_static"),
    ("sensor", "sensor"),
];

/// One swept parameter and its values (JSON, inside the spec: `{"name": .., "values": [..]}`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweptParam {
    /// `name`: the parameter, `g` already expanded to `observer_g` (see the module docs).
    pub name: String,
    /// `values`: its values in sweep order, in the parameter's own unit.
    pub values: Vec<f64>,
}

/// Parses `NAME=VALUES` (see the module docs).
pub fn parse_param(s: &str) -> Result<SweptParam> {
    let Some((name, spec)) = s.split_once('=') else {
        bail!("--param {s}: expected NAME=VALUES");
    };
    let name = match name.trim() {
        "g" => "observer_g".to_string(),
        "" => bail!("--param {s}: empty name"),
        n => n.to_string(),
    };
    let spec = spec.trim();
    let (linear, spec) = match spec.strip_prefix("lin:") {
        Some(rest) => (true, rest),
        None => (false, spec),
    };
    let num = |t: &str| -> Result<f64> {
        let v: f64 = t
            .trim()
            .parse()
            .with_context(|| format!("--param {s}: `{t}` is not a number"))?;
        if !v.is_finite() {
            bail!("--param {s}: `{t}` is not finite");
        }
        Ok(v)
    };
    let values = if let Some((lo, rest)) = spec.split_once("..") {
        let (hi, n) = rest
            .split_once(':')
            .with_context(|| format!("--param {s}: a range needs a count, LO..HI:N"))?;
        let (lo, hi) = (num(lo)?, num(hi)?);
        let n: usize = n
            .trim()
            .parse()
            .with_context(|| format!("--param {s}: bad count `{n}`"))?;
        if n == 0 || n > 10_000 {
            bail!("--param {s}: the count must be 1..=10000");
        }
        if n == 1 {
            vec![lo]
        } else if !linear && lo > 0.0 && hi > 0.0 {
            let r = (hi / lo).ln() / (n - 1) as f64;
            (0..n).map(|i| lo * (r * i as f64).exp()).collect()
        } else {
            (0..n)
                .map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64)
                .collect()
        }
    } else {
        spec.split(',').map(num).collect::<Result<Vec<_>>>()?
    };
    if values.is_empty() {
        bail!("--param {s}: no values");
    }
    Ok(SweptParam { name, values })
}

/// The points of the grid: each a list of (name, value) in `--param` order.
pub fn points(params: &[SweptParam], zip: bool) -> Result<Vec<Vec<(String, f64)>>> {
    if params.is_empty() {
        return Ok(vec![Vec::new()]);
    }
    let mut names: Vec<&str> = params.iter().map(|p| p.name.as_str()).collect();
    names.sort_unstable();
    if names.windows(2).any(|w| w[0] == w[1]) {
        bail!("a parameter is swept twice");
    }
    if zip {
        let n = params[0].values.len();
        if params.iter().any(|p| p.values.len() != n) {
            bail!("--zip needs lists of the same length");
        }
        return Ok((0..n)
            .map(|i| {
                params
                    .iter()
                    .map(|p| (p.name.clone(), p.values[i]))
                    .collect()
            })
            .collect());
    }
    let mut out: Vec<Vec<(String, f64)>> = vec![Vec::new()];
    for p in params {
        let mut next = Vec::with_capacity(out.len() * p.values.len());
        for prefix in &out {
            for &v in &p.values {
                let mut row = prefix.clone();
                row.push((p.name.clone(), v));
                next.push(row);
            }
        }
        out = next;
    }
    if out.len() > 100_000 {
        bail!("{} points: too many", out.len());
    }
    Ok(out)
}

/// Everything a sweep is defined by (identical for every task of one sweep).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
/// Its canonical JSON (one key per field) is hashed into [`SweepSpec::id`].
pub struct SweepSpec {
    /// `experiment`: what each point runs (`--experiment`).
    pub experiment: Experiment,
    /// `params`: the swept parameters in `--param` order.
    pub params: Vec<SweptParam>,
    /// `zip`: the lists are paired element by element instead of the cartesian product.
    pub zip: bool,
    /// Fixed online parameters (`--set`), in order.
    pub set: Vec<(String, serde_json::Value)>,
    /// `seed`: the plant's noise seed of every point (unless `seed` is swept).
    pub seed: u64,
    /// `period_us`: the cycle period of every point (us).
    pub period_us: u64,
    /// The friction model file's content (every point uses the same model).
    pub friction_model: String,
}

impl SweepSpec {
    /// A short fingerprint (FNV-1a of the canonical JSON): rows of different sweeps are never
    /// merged.
    pub fn id(&self) -> String {
        let text = serde_json::to_string(self).unwrap_or_default();
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in text.bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
        format!("{h:016x}")
    }
}

/// One point's results: its parameters and the figures of every source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
/// JSON: `points/NNNNN.json` and the elements of `results.json`, one key per field.
pub struct Row {
    /// `sweep_id`: [`SweepSpec::id`] of the sweep it belongs to (merge refuses others).
    pub sweep_id: String,
    /// `index`: the point's 0-based position in the grid (`--index`).
    pub index: usize,
    /// `total`: the points in the grid (merge refuses gaps).
    pub total: usize,
    /// `params`: the point's `[name, value]` pairs in `--param` order.
    pub params: Vec<(String, f64)>,
    /// `<source>.<figure>` -> value (None where undefined), sorted by name.
    pub metrics: BTreeMap<String, Option<f64>>,
}

/// Options of a sweep run (the command line).
#[derive(Debug, Clone)]
pub struct SweepOptions {
    /// What defines the sweep (the same in every task).
    pub spec: SweepSpec,
    /// The output folder (`--out`): points/, runs/, logs/ and the merged results.
    pub out: PathBuf,
    /// The plant-emulator binary (`--plant-bin`; `None`: next to target-rt).
    pub plant_bin: Option<PathBuf>,
    /// The friction model file every point uses (its content is in `spec`).
    pub friction_model_path: PathBuf,
    /// Points run at the same time (`--jobs`, each a worker process pair).
    pub jobs: usize,
    /// Run only this point (a job-array task) into `out/points/<index>.json`.
    pub index: Option<usize>,
    /// Sources drawn in the plot (all are in the table).
    pub estimators: Vec<String>,
    /// Keep each point's capture and truth CSV files.
    pub keep_runs: bool,
}

fn point_path(out: &Path, index: usize) -> PathBuf {
    out.join("points").join(format!("{index:05}.json"))
}

/// Runs one point (in this process) and writes its row.
pub fn run_point(o: &SweepOptions, index: usize) -> Result<Row> {
    if matches!(
        o.spec.experiment,
        Experiment::FrictionId | Experiment::Isometric
    ) {
        bail!("the sweep runs x-weights, y-weights or force-sweep");
    }
    let pts = points(&o.spec.params, o.spec.zip)?;
    let Some(point) = pts.get(index) else {
        bail!("--index {index}: the sweep has {} points", pts.len());
    };
    let dir = o.out.join("runs").join(format!("{index:05}"));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut e = ExperimentOptions::new(o.spec.experiment, dir.clone());
    e.plant_bin = o.plant_bin.clone();
    e.seed = o.spec.seed;
    e.period_us = o.spec.period_us;
    e.friction_model = Some(o.friction_model_path.clone());
    e.progress = false;
    e.run_mcap = o.keep_runs;
    for (k, v) in &o.spec.set {
        e.set.insert(k.clone(), v.clone());
    }
    // Its own bus: a group per point and a port per process, so that concurrent points (here
    // or in other sweeps on the machine) never share one.
    e.bus = Some(
        format!(
            "udp://239.74.{}.{}:{}",
            164 + (index / 250) % 10,
            1 + index % 250,
            40_000 + std::process::id() % 20_000
        )
        .parse()
        .context("point bus URL")?,
    );
    for (name, v) in point {
        match name.as_str() {
            "observer_g" => e.observer_g = *v,
            "seed" => {
                if !(*v >= 0.0 && v.fract() == 0.0) {
                    bail!("seed must be a non-negative integer, got {v}");
                }
                e.seed = *v as u64;
            }
            "kt_error" => {
                e.set
                    .insert("ktn".into(), serde_json::json!(PLANT_KT * (1.0 + v)));
            }
            "encoder_counts" => {
                if !(*v >= 4.0 && *v <= 16_777_216.0 && v.fract() == 0.0) {
                    bail!("encoder_counts must be an integer in 4..=16777216, got {v}");
                }
                let counts = *v as u64;
                let cfg = dir.join("rig-config.json");
                let axis =
                    |n: &str| serde_json::json!({"name": n, "encoder": {"counts_per_rev": counts}});
                std::fs::write(
                    &cfg,
                    serde_json::to_string_pretty(
                        &serde_json::json!({"axes": [axis("X"), axis("Y")]}),
                    )?,
                )?;
                e.plant_config = Some(cfg);
                e.set
                    .insert("kalman_encoder_counts".into(), serde_json::json!(counts));
            }
            other => {
                e.set.insert(other.to_string(), serde_json::json!(v));
            }
        }
    }
    run_experiment(&e).with_context(|| format!("sweep point {index} ({point:?})"))?;
    let mut metrics = BTreeMap::new();
    let read = |file: &str| -> Result<serde_json::Value> {
        let p = dir.join(file);
        let t = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
        Ok(serde_json::from_str(&t)?)
    };
    // Weights: the figures on the plateaus while the rocker moves, and the whole-run RMSE.
    let moving = read(if matches!(o.spec.experiment, Experiment::ForceSweep) {
        "metrics.json"
    } else {
        "metrics-moving.json"
    })?;
    let all = read("metrics.json")?;
    for (src, key) in SOURCES {
        for (fig, json_key, table) in [
            ("noise_n", "noise_std_n", &moving),
            ("lag_ms", "lag_ms", &moving),
            ("plateau_rmse_n", "rmse_plateau_n", &moving),
            ("rel_error_true", "plateau_rel_error_true", &moving),
            ("rmse_n", "rmse_n", &all),
            ("plateau_rmse_all_n", "rmse_plateau_n", &all),
        ] {
            metrics.insert(format!("{src}.{fig}"), table[key][json_key].as_f64());
        }
    }
    // Weights: the standstill plateaus and what the patient feels of the dither.
    if !matches!(o.spec.experiment, Experiment::ForceSweep) {
        let stat = read("metrics-static.json")?;
        for (src, key) in SOURCES {
            metrics.insert(
                format!("{src}.static_plateau_rmse_n"),
                stat[key]["rmse_plateau_n"].as_f64(),
            );
        }
        let felt = read("dither.json")?;
        for k in [
            "felt_force_rms_n",
            "felt_force_peak_n",
            "handle_accel_rms_mps2",
            "current_ripple_rms_a",
        ] {
            metrics.insert(format!("dither.{k}"), felt[k].as_f64());
        }
    }
    if !o.keep_runs {
        for f in ["capture.csv", "truth.csv", super::record::RUN_MCAP] {
            let _ = std::fs::remove_file(dir.join(f));
        }
    }
    let row = Row {
        sweep_id: o.spec.id(),
        index,
        total: pts.len(),
        params: point.clone(),
        metrics,
    };
    let path = point_path(&o.out, index);
    std::fs::create_dir_all(path.parent().unwrap_or(&o.out))?;
    std::fs::write(&path, serde_json::to_string_pretty(&row)?)?;
    Ok(row)
}

/// Runs the whole sweep: `jobs` worker processes (this executable with `--index`), then the
/// merge. Returns the merged rows and the wall time.
pub fn run_sweep(
    o: &SweepOptions,
    args_for_index: &dyn Fn(usize) -> Vec<String>,
) -> Result<(Vec<Row>, f64)> {
    let pts = points(&o.spec.params, o.spec.zip)?;
    std::fs::create_dir_all(o.out.join("logs"))?;
    let exe = std::env::current_exe().context("locating target-rt")?;
    let started = Instant::now();
    let bar = super::progress::points_bar(pts.len() as u64, "sweep");
    let mut pending: Vec<usize> = (0..pts.len()).rev().collect();
    let mut running: Vec<(usize, std::process::Child)> = Vec::new();
    let mut failed = Vec::new();
    let mut per_point = BTreeMap::new();
    let mut starts = BTreeMap::new();
    while !pending.is_empty() || !running.is_empty() {
        while running.len() < o.jobs.max(1) {
            let Some(i) = pending.pop() else { break };
            let log = std::fs::File::create(o.out.join("logs").join(format!("{i:05}.log")))?;
            let child = Command::new(&exe)
                .args(args_for_index(i))
                .stdin(Stdio::null())
                .stdout(log.try_clone()?)
                .stderr(log)
                .spawn()
                .context("starting a sweep worker")?;
            starts.insert(i, Instant::now());
            running.push((i, child));
        }
        let mut k = 0;
        while k < running.len() {
            if let Some(status) = running[k].1.try_wait()? {
                let (i, _) = running.swap_remove(k);
                if !status.success() {
                    failed.push(i);
                }
                if let Some(t0) = starts.get(&i) {
                    per_point.insert(i, t0.elapsed().as_secs_f64());
                }
                bar.inc(1);
            } else {
                k += 1;
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    std::fs::write(
        o.out.join("timing.json"),
        serde_json::to_string_pretty(&serde_json::json!({
            "jobs": o.jobs,
            "points": pts.len(),
            "wall_s": wall,
            "point_wall_s": per_point,
        }))?,
    )?;
    if !failed.is_empty() {
        failed.sort_unstable();
        bail!(
            "{} of {} points failed: {:?} (see {}/logs)",
            failed.len(),
            pts.len(),
            failed,
            o.out.display()
        );
    }
    let rows = merge(std::slice::from_ref(&o.out), &o.out, &o.estimators)?;
    Ok((rows, wall))
}

/// Reads every `points/*.json` under `inputs` (sweep folders), checks that they form one
/// complete sweep, and writes `results.csv`, `results.json` and `noise-vs-lag.svg` into
/// `out`. Returns the rows in index order.
pub fn merge(inputs: &[PathBuf], out: &Path, estimators: &[String]) -> Result<Vec<Row>> {
    let mut rows: BTreeMap<usize, Row> = BTreeMap::new();
    for dir in inputs {
        let pdir = dir.join("points");
        let entries =
            std::fs::read_dir(&pdir).with_context(|| format!("reading {}", pdir.display()))?;
        for e in entries {
            let path = e?.path();
            if path.extension().and_then(|x| x.to_str()) != Some("json") {
                continue;
            }
            let text = std::fs::read_to_string(&path)
                .with_context(|| format!("reading {}", path.display()))?;
            let row: Row = serde_json::from_str(&text)
                .with_context(|| format!("parsing {}", path.display()))?;
            if let Some(prev) = rows.get(&row.index) {
                if *prev != row {
                    bail!(
                        "point {} appears twice with different results ({})",
                        row.index,
                        path.display()
                    );
                }
            }
            rows.insert(row.index, row);
        }
    }
    let Some(first) = rows.values().next() else {
        bail!("no points found in {inputs:?}");
    };
    let (id, total) = (first.sweep_id.clone(), first.total);
    for r in rows.values() {
        if r.sweep_id != id || r.total != total {
            bail!(
                "point {} belongs to another sweep ({} of {} points, expected {id} of {total})",
                r.index,
                r.sweep_id,
                r.total
            );
        }
    }
    let missing: Vec<usize> = (0..total).filter(|i| !rows.contains_key(i)).collect();
    if !missing.is_empty() {
        bail!("{} of {total} points missing: {missing:?}", missing.len());
    }
    let rows: Vec<Row> = rows.into_values().collect();
    std::fs::create_dir_all(out)?;
    write_csv(&out.join("results.csv"), &rows)?;
    std::fs::write(
        out.join("results.json"),
        serde_json::to_string_pretty(&rows)? + "\n",
    )?;
    plot(&out.join("noise-vs-lag.svg"), &rows, estimators)?;
    Ok(rows)
}

fn fmt(v: Option<f64>) -> String {
    v.map_or_else(String::new, |x| format!("{x}"))
}

fn write_csv(path: &Path, rows: &[Row]) -> Result<()> {
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
    );
    let first = &rows[0];
    let mut header = vec!["index".to_string()];
    header.extend(first.params.iter().map(|(n, _)| n.clone()));
    header.extend(first.metrics.keys().cloned());
    writeln!(f, "{}", header.join(","))?;
    for r in rows {
        let mut cells = vec![r.index.to_string()];
        cells.extend(r.params.iter().map(|(_, v)| format!("{v}")));
        cells.extend(r.metrics.values().map(|v| fmt(*v)));
        writeln!(f, "{}", cells.join(","))?;
    }
    f.flush()?;
    Ok(())
}

fn plot(path: &Path, rows: &[Row], estimators: &[String]) -> Result<()> {
    let colors = [ORANGE, BLUE, PURPLE, GREEN, RED, GREY];
    let mut data: Vec<(String, Vec<f64>, Vec<f64>, plotters::style::RGBColor)> = Vec::new();
    for ((src, _), color) in SOURCES.iter().zip(colors) {
        if *src != "sensor" && !estimators.iter().any(|e| e == src) {
            continue;
        }
        let mut x = Vec::new();
        let mut y = Vec::new();
        for r in rows {
            let lag = r.metrics.get(&format!("{src}.lag_ms")).copied().flatten();
            let noise = r.metrics.get(&format!("{src}.noise_n")).copied().flatten();
            if let (Some(l), Some(n)) = (lag, noise) {
                if n > 0.0 {
                    x.push(l);
                    y.push(n.log10());
                }
            }
        }
        let label = if *src == "rtob" {
            "rtob (DOB - friction - gravity)".to_string()
        } else {
            (*src).to_string()
        };
        data.push((label, x, y, color));
    }
    let swept: Vec<&str> = rows[0].params.iter().map(|(n, _)| n.as_str()).collect();
    let title = format!(
        "noise against lag, one point per run (swept: {})",
        if swept.is_empty() {
            "nothing".to_string()
        } else {
            swept.join(", ")
        }
    );
    figure_with_legend(
        path,
        900,
        560,
        &[Panel {
            title: &title,
            x_label: "lag to the true force (ms)",
            y_label: "log10 noise std on the plateaus (N)",
            series: data
                .iter()
                .map(|(l, x, y, c)| Series {
                    label: l,
                    x,
                    y,
                    color: *c,
                    points: true,
                })
                .collect(),
        }],
        plotters::prelude::SeriesLabelPosition::UpperRight,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_lists_and_ranges() {
        let p = parse_param("g=20,50,100").unwrap();
        assert_eq!(p.name, "observer_g");
        assert_eq!(p.values, vec![20.0, 50.0, 100.0]);
        let p = parse_param("observer_g=20..500:3").unwrap();
        assert!((p.values[1] - 100.0).abs() < 1e-9, "{:?}", p.values);
        assert!((p.values[2] - 500.0).abs() < 1e-9);
        let p = parse_param("kt_error=lin:-0.1..0.1:5").unwrap();
        assert_eq!(p.values.len(), 5);
        assert!((p.values[2]).abs() < 1e-12);
        for bad in ["g", "=1", "g=", "g=a,b", "g=1..2", "g=1..2:0", "g=nan"] {
            assert!(parse_param(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn grid_is_a_product_or_a_zip() {
        let a = parse_param("a=1,2").unwrap();
        let b = parse_param("b=10,20,30").unwrap();
        let p = points(&[a.clone(), b.clone()], false).unwrap();
        assert_eq!(p.len(), 6);
        assert_eq!(p[4], vec![("a".to_string(), 2.0), ("b".to_string(), 20.0)]);
        assert!(points(&[a.clone(), b], true).is_err());
        let c = parse_param("c=5,6").unwrap();
        let z = points(&[a.clone(), c], true).unwrap();
        assert_eq!(z.len(), 2);
        assert_eq!(z[1], vec![("a".to_string(), 2.0), ("c".to_string(), 6.0)]);
        assert!(points(&[a.clone(), a], false).is_err());
        assert_eq!(points(&[], false).unwrap().len(), 1);
    }

    fn row(index: usize, total: usize, v: f64) -> Row {
        let mut metrics = BTreeMap::new();
        for (s, _) in SOURCES {
            metrics.insert(format!("{s}.lag_ms"), Some(10.0 + v));
            metrics.insert(format!("{s}.noise_n"), Some(0.1 * (1.0 + v)));
        }
        Row {
            sweep_id: "abc".into(),
            index,
            total,
            params: vec![("observer_g".into(), v)],
            metrics,
        }
    }

    #[test]
    fn merge_joins_partial_folders_and_refuses_gaps_and_conflicts() {
        let base = std::env::temp_dir().join(format!("sweep-merge-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&base);
        let write = |dir: &str, r: &Row| {
            let p = point_path(&base.join(dir), r.index);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, serde_json::to_string(r).unwrap()).unwrap();
        };
        write("a", &row(0, 3, 0.0));
        write("a", &row(2, 3, 2.0));
        write("b", &row(1, 3, 1.0));
        let est = vec!["kalman".to_string()];
        let out = base.join("m");
        let rows = merge(&[base.join("a"), base.join("b")], &out, &est).unwrap();
        assert_eq!(rows.iter().map(|r| r.index).collect::<Vec<_>>(), [0, 1, 2]);
        let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
        assert!(csv.starts_with("index,observer_g,dob.lag_ms,"), "{csv}");
        assert_eq!(csv.lines().count(), 4);
        assert!(out.join("noise-vs-lag.svg").exists());
        // A gap, a conflicting duplicate, another sweep.
        assert!(merge(&[base.join("a")], &out, &est).is_err());
        write("c", &row(1, 3, 1.5));
        assert!(merge(
            &[base.join("a"), base.join("b"), base.join("c")],
            &out,
            &est
        )
        .is_err());
        let mut other = row(1, 3, 1.0);
        other.sweep_id = "zzz".into();
        write("d", &other);
        assert!(merge(&[base.join("a"), base.join("d")], &out, &est).is_err());
        let _ = std::fs::remove_dir_all(&base);
    }
}
