//! `target-rt test`: runs bench test files (the format is rig-bench's, docs/testing.md). Each
//! test is its own process pair (plant-emulator started by [`super::launch`], this executable
//! as target-rt) on a private UDP bus port, `--jobs` at a time or one (`--index`) per cluster
//! job-array task, as sweeps do; then the verdicts, JUnit XML and the HTML report.
//!
//! Determinism: timed parameter changes go through `--param-schedule` (an exact cycle) and
//! timed faults through the plant's `--faults` scenario (an exact SYNC), so a lockstep test
//! gives the same records for the same seed. Signals, kills and foreign frames (live steps)
//! land at an exact cycle in lockstep too: target-rt parks before that cycle
//! (`--hold-at-cycle`), the runner acts on the parked process and releases it (SIGUSR1). In
//! realtime they are sent when `/status` shows the cycle reached.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use rig_bench::spec::{Mode, Process, Signal, TestSpec};
use rig_bench::{Event, RunData, TestResult, Verdict};

use super::launch::{PlantProcess, EXIT_TIMEOUT, READY_TIMEOUT};

/// Options of `target-rt test`.
#[derive(Debug, Clone, Default)]
pub struct BenchOptions {
    /// Test files.
    pub files: Vec<PathBuf>,
    /// Tests at the same time.
    pub jobs: usize,
    /// Run only this test (0-based, over the filtered list): one job-array task.
    pub index: Option<usize>,
    /// Only tests whose `FILE-STEM/NAME` contains this (`*` matches anything).
    pub filter: Option<String>,
    /// target-rt online parameters for every test, after the test's own.
    pub set: Vec<(String, serde_json::Value)>,
    /// This controller FMU for every test.
    pub controller_fmu: Option<PathBuf>,
    /// Its mapping.
    pub controller_mapping: Option<PathBuf>,
    /// Write JUnit XML here.
    pub junit: Option<PathBuf>,
    /// Per-test records and report.html.
    pub report_dir: PathBuf,
    /// plant-emulator [default: next to this executable].
    pub plant_bin: Option<PathBuf>,
    /// Show a progress bar (on a terminal).
    pub progress: bool,
    /// Run every test on this bus (e.g. `socketcan:vcan0`), one at a time, instead of a
    /// private UDP port each.
    pub bus: Option<String>,
}

/// One test to run.
#[derive(Debug, Clone)]
pub struct Case {
    /// The file as given.
    pub file: String,
    /// Its folder (relative paths in the test are relative to it).
    pub dir: PathBuf,
    /// The test.
    pub spec: TestSpec,
    /// Where the test and its steps are in the file (for errors found later).
    pub lines: rig_bench::spec::Lines,
}

impl Case {
    /// `FILE-STEM/NAME`.
    pub fn id(&self) -> String {
        let stem = Path::new(&self.file)
            .file_stem()
            .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
        format!("{stem}/{}", self.spec.name)
    }
}

fn wildcard(pattern: &str, text: &str) -> bool {
    let parts: Vec<&str> = pattern.split('*').collect();
    if parts.len() == 1 {
        return text.contains(pattern);
    }
    let mut pos = 0;
    for (i, p) in parts.iter().enumerate() {
        if p.is_empty() {
            continue;
        }
        match text[pos..].find(p) {
            Some(k) if i > 0 || k == 0 || !pattern.starts_with(p) => pos += k + p.len(),
            _ => return false,
        }
    }
    pattern.ends_with('*') || parts.last().is_none_or(|l| text.ends_with(l))
}

fn known_signals() -> Vec<String> {
    let axes = ["x", "y", "z"];
    let mut v = crate::app::capture_header(&axes);
    v.extend(rig_bench::truth_signals(&axes));
    v
}

/// The test files: a folder stands for its `*.toml` (sorted); other files that are not
/// `.toml` (a shell glob's data files) are skipped with a note.
fn expand(paths: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut v: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("reading {}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x == "toml"))
                .collect();
            v.sort();
            out.extend(v);
        } else if p.extension().is_some_and(|x| x == "toml") || !p.exists() {
            out.push(p.clone());
        } else {
            eprintln!(
                "target-rt test: skipping {} (not a .toml test file)",
                p.display()
            );
        }
    }
    Ok(out)
}

/// Applies `batch` to `app` as target-rt would (`running`: a mid-run edit). The message of a
/// refusal names every bad entry; an unknown name also lists the known parameters.
fn apply_params(
    app: &mut crate::app::AppParams,
    batch: &serde_json::Map<String, serde_json::Value>,
    running: bool,
) -> std::result::Result<(), String> {
    use crate::app::AppParams;
    let next = rig_params::apply_batch(app, batch, running).map_err(|e| {
        let mut msg = e
            .errors
            .iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join("; ");
        if e.errors
            .iter()
            .any(|x| matches!(x, rig_params::ParamError::UnknownName { .. }))
        {
            let known: Vec<&str> = <AppParams as rig_params::ParamSet>::schema()
                .iter()
                .map(|s| s.name)
                .collect();
            msg.push_str(&format!("; known: {}", known.join(", ")));
        }
        msg
    })?;
    *app = next;
    Ok(())
}

type Batch = serde_json::Map<String, serde_json::Value>;

/// A batch split into its controller FMU parameters (`fmu.*`) and the rest.
fn split_fmu(batch: &Batch) -> (Batch, Batch) {
    let (fmu, rest): (Vec<_>, Vec<_>) = batch
        .iter()
        .map(|(k, v)| (k.clone(), v.clone()))
        .partition(|(k, _)| k.starts_with("fmu."));
    (rest.into_iter().collect(), fmu.into_iter().collect())
}

/// The controller FMU a test runs (`--controller-fmu` of `target-rt test`, else the test's
/// `controller.fmu`, relative to its file) and its `fmu.*` schema entries, read from its
/// modelDescription.xml as the run's target-rt will. `None` without a controller FMU.
fn controller_fmu_specs(
    opts: &BenchOptions,
    dir: &Path,
    t: &TestSpec,
) -> std::result::Result<Option<(PathBuf, Vec<rig_params::ParamSpec>)>, String> {
    let path = match (&opts.controller_fmu, &t.controller.fmu) {
        (Some(f), _) => f.clone(),
        (None, Some(f)) => rel(dir, f),
        (None, None) => return Ok(None),
    };
    #[cfg(feature = "fmu")]
    {
        let (vars, _skipped) = crate::controller::fmu::fmu_param_vars(&path)
            .map_err(|e| format!("controller FMU {}: {e}", path.display()))?;
        Ok(Some((path, crate::registry::fmu_specs(&vars))))
    }
    #[cfg(not(feature = "fmu"))]
    {
        Ok(Some((path, Vec::new())))
    }
}

/// Checks the `fmu.*` entries of a batch against the controller FMU's schema (`running`: a
/// mid-run edit, where fixed ones are refused as the cycle would). The message names every
/// bad entry and, for an unknown name, lists the FMU's parameters.
fn check_fmu_params(
    fmu: &Batch,
    specs: Option<&(PathBuf, Vec<rig_params::ParamSpec>)>,
    running: bool,
) -> std::result::Result<(), String> {
    if fmu.is_empty() {
        return Ok(());
    }
    let Some((path, specs)) = specs else {
        let names: Vec<&str> = fmu.keys().map(String::as_str).collect();
        return Err(format!(
            "{}: controller FMU parameters, but the test has no controller FMU (controller.fmu)",
            names.join(", ")
        ));
    };
    let mut errors = Vec::new();
    let mut unknown = false;
    for (name, v) in fmu {
        let Some(spec) = specs.iter().find(|s| s.name == name) else {
            errors.push(rig_params::ParamError::UnknownName { name: name.clone() }.to_string());
            unknown = true;
            continue;
        };
        if let Err(e) = rig_params::validate(spec, v) {
            errors.push(e.to_string());
        } else if running && !spec.writable_while_running {
            errors.push(
                rig_params::ParamError::ReadOnlyWhileRunning { name: name.clone() }.to_string(),
            );
        }
    }
    if errors.is_empty() {
        return Ok(());
    }
    let mut msg = errors.join("; ");
    if unknown {
        let known: Vec<&str> = specs.iter().map(|s| s.name).collect();
        msg.push_str(&format!(
            "; the parameters of controller FMU {}: {}",
            path.display(),
            if known.is_empty() {
                "none (or no FMU support in this build)".to_string()
            } else {
                known.join(", ")
            }
        ));
    }
    Err(msg)
}

/// Reads and checks every file before anything runs: malformed files, unknown signals and
/// parameters are refused naming the file, the line and the field. A controller FMU's
/// parameters (`fmu.<name>`) are checked against that FMU's schema.
pub fn load(opts: &BenchOptions) -> Result<Vec<Case>> {
    let known = known_signals();
    let mut cases = Vec::new();
    // The overrides must be valid parameters too (`fmu.*` ones: per test, with its FMU).
    let mut probe = crate::app::AppParams::default();
    let global: Batch = opts.set.iter().cloned().collect();
    let (global, global_fmu) = split_fmu(&global);
    apply_params(&mut probe, &global, false).map_err(|e| anyhow::anyhow!("--set: {e}"))?;
    for f in &expand(&opts.files)? {
        let name = f.display().to_string();
        let text = std::fs::read_to_string(f).with_context(|| format!("reading {name}"))?;
        let parsed = rig_bench::parse_suite(&name, &text)?;
        rig_bench::check_signals(&parsed, &known)?;
        for (i, t) in parsed.suite.test.iter().enumerate() {
            let line = parsed.lines.get(i).map_or(0, |l| l.test);
            let mut p = crate::app::AppParams::default();
            let own: Batch = t.controller.set.clone().into_iter().collect();
            let (own, own_fmu) = split_fmu(&own);
            let dir = f.parent().map_or_else(PathBuf::new, Path::to_path_buf);
            let uses_fmu = !own_fmu.is_empty()
                || !global_fmu.is_empty()
                || t.step
                    .iter()
                    .any(|s| s.set.keys().any(|k| k.starts_with("fmu.")));
            let fmu_specs = if uses_fmu {
                controller_fmu_specs(opts, &dir, t).map_err(|e| {
                    parsed.error(
                        line,
                        format!("test `{}`: field `controller.fmu`: {e}", t.name),
                    )
                })?
            } else {
                None
            };
            check_fmu_params(&global_fmu, fmu_specs.as_ref(), false)
                .map_err(|e| anyhow::anyhow!("--set: test `{}` of {name}: {e}", t.name))?;
            apply_params(&mut p, &own, false)
                .and_then(|()| check_fmu_params(&own_fmu, fmu_specs.as_ref(), false))
                .map_err(|e| {
                    parsed.error(
                        line,
                        format!("test `{}`: field `controller.set`: {e}", t.name),
                    )
                })?;
            for (si, s) in t.step.iter().enumerate() {
                if s.set.is_empty() {
                    continue;
                }
                let batch: Batch = s.set.clone().into_iter().collect();
                let (batch, batch_fmu) = split_fmu(&batch);
                // A running edit: what the cycle would refuse mid-run is refused here.
                apply_params(&mut p.clone(), &batch, true)
                    .and_then(|()| check_fmu_params(&batch_fmu, fmu_specs.as_ref(), true))
                    .map_err(|e| {
                        let sl = parsed.lines.get(i).and_then(|l| l.steps.get(si)).copied();
                        parsed.error(
                            sl.unwrap_or(line),
                            format!("test `{}`: step {}: field `set`: {e}", t.name, si + 1),
                        )
                    })?;
            }
            let case = Case {
                file: name.clone(),
                dir: f.parent().map_or_else(PathBuf::new, Path::to_path_buf),
                spec: t.clone(),
                lines: parsed.lines.get(i).cloned().unwrap_or_default(),
            };
            if opts
                .filter
                .as_deref()
                .is_none_or(|pat| wildcard(pat, &case.id()))
            {
                cases.push(case);
            }
        }
    }
    let mut ids: Vec<String> = cases.iter().map(Case::id).collect();
    ids.sort();
    if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
        bail!(
            "two tests are both {} (file stem and name must be unique)",
            w[0]
        );
    }
    Ok(cases)
}

/// The plant's online parameter names, from `plant-emulator --print-params-md` (the table's
/// first column, in backticks); with a plant FMU (`fmu`, `--plant-fmu`) its `fmu.*` too.
fn plant_param_names(plant_bin: &Path, fmu: Option<&Path>) -> Result<Vec<String>> {
    let mut cmd = Command::new(plant_bin);
    cmd.arg("--print-params-md");
    if let Some(f) = fmu {
        cmd.arg("--plant-fmu").arg(f);
    }
    let out = cmd
        .stdin(Stdio::null())
        .output()
        .with_context(|| format!("running {} --print-params-md", plant_bin.display()))?;
    if !out.status.success() {
        bail!("{} --print-params-md failed", plant_bin.display());
    }
    let text = String::from_utf8_lossy(&out.stdout);
    Ok(text
        .lines()
        .filter_map(|l| l.strip_prefix("| `"))
        .filter_map(|l| l.split('`').next())
        .map(str::to_string)
        .collect())
}

/// Refuses, before anything runs, a plant parameter (`plant.set`, a step's `plant_set`) the
/// plant does not have, naming the file, the line, the field and the known ones. Values are
/// checked by the plant itself (a refusal there is the test's error).
fn check_plant_params<'a>(cases: impl Iterator<Item = &'a Case>, plant_bin: &Path) -> Result<()> {
    let mut by_fmu: BTreeMap<Option<PathBuf>, Vec<String>> = BTreeMap::new();
    for c in cases {
        let t = &c.spec;
        let fmu = t.plant.fmu.as_deref().map(|f| rel(&c.dir, f));
        let mut known: Option<Vec<String>> = by_fmu.get(&fmu).cloned();
        let uses = std::iter::once((c.lines.test, "plant.set".to_string(), &t.plant.set)).chain(
            t.step.iter().enumerate().map(|(si, s)| {
                let line = c.lines.steps.get(si).copied().unwrap_or(c.lines.test);
                (
                    line,
                    format!("step {}: field `plant_set`", si + 1),
                    &s.plant_set,
                )
            }),
        );
        for (line, field, set) in uses {
            let Some(bad) = set.keys().find(|k| {
                let names = known.get_or_insert_with(|| {
                    plant_param_names(plant_bin, fmu.as_deref()).unwrap_or_default()
                });
                !names.is_empty() && !names.contains(k)
            }) else {
                if let Some(k) = &known {
                    by_fmu.insert(fmu.clone(), k.clone());
                }
                continue;
            };
            let names = known.as_deref().unwrap_or_default().join(", ");
            let field = if field == "plant.set" {
                "field `plant.set`".to_string()
            } else {
                field
            };
            bail!(
                "{}:{line}: test `{}`: {field}: unknown plant parameter `{bad}`; known: {names}",
                c.file,
                t.name
            );
        }
    }
    Ok(())
}

/// The outcome of a suite run.
#[derive(Debug)]
pub struct SuiteOutcome {
    /// Each test's result, in file order.
    pub results: Vec<TestResult>,
    /// Each test's wall time (s).
    pub times: Vec<f64>,
}

impl SuiteOutcome {
    /// True when every test passed.
    pub fn all_pass(&self) -> bool {
        self.results.iter().all(|r| r.verdict == Verdict::Pass)
    }
}

/// Runs the tests and writes the records, JUnit and the report.
pub fn run(opts: &BenchOptions) -> Result<SuiteOutcome> {
    let cases = load(opts)?;
    if cases.is_empty() {
        bail!("no test matches");
    }
    let selected: Vec<(usize, Case)> = match opts.index {
        Some(i) => match cases.get(i) {
            Some(c) => vec![(i, c.clone())],
            None => bail!(
                "--index {i}: there are {} tests (0..{})",
                cases.len(),
                cases.len()
            ),
        },
        None => cases.into_iter().enumerate().collect(),
    };
    let plant_bin = match &opts.plant_bin {
        Some(p) => p.clone(),
        None => {
            let o =
                super::ExperimentOptions::new(super::Experiment::XWeights, opts.report_dir.clone());
            super::launch::plant_bin(&o)?
        }
    };
    check_plant_params(selected.iter().map(|(_, c)| c), &plant_bin)?;
    std::fs::create_dir_all(&opts.report_dir)
        .with_context(|| format!("creating {}", opts.report_dir.display()))?;
    let exe = std::env::current_exe().context("locating target-rt")?;
    let bar = opts
        .progress
        .then(|| super::progress::count_bar(selected.len() as u64, "test", "tests"));
    let slots: Mutex<Vec<Option<(TestResult, f64)>>> = Mutex::new(vec![None; selected.len()]);
    // Lockstep tests `jobs` at a time; then each realtime test alone (its timing is the test).
    let (lockstep, realtime): (Vec<usize>, Vec<usize>) =
        (0..selected.len()).partition(|&k| selected[k].1.spec.mode == Mode::Lockstep);
    // One shared bus (--bus): one test at a time.
    let jobs = if opts.bus.is_some() {
        1
    } else {
        opts.jobs.clamp(1, 64)
    };
    for (order, jobs) in [(lockstep, jobs), (realtime, 1)] {
        let next = AtomicUsize::new(0);
        std::thread::scope(|s| {
            for _ in 0..jobs.min(order.len()) {
                s.spawn(|| {
                    while let Some(&k) = order.get(next.fetch_add(1, Ordering::SeqCst)) {
                        let (i, case) = &selected[k];
                        let started = Instant::now();
                        let r = run_case(opts, &plant_bin, &exe, *i, case);
                        let wall = started.elapsed().as_secs_f64();
                        if let Some(b) = &bar {
                            b.inc(1);
                            b.set_message(format!("{} {}", r.verdict, r.name));
                        }
                        if let Ok(mut v) = slots.lock() {
                            v[k] = Some((r, wall));
                        }
                    }
                });
            }
        });
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let (results, times): (Vec<TestResult>, Vec<f64>) = slots
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a test thread panicked"))?
        .into_iter()
        .flatten()
        .unzip();
    if let Some(path) = &opts.junit {
        std::fs::write(path, rig_bench::junit::junit(&results, &times))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let versions = vec![
        (
            "target-rt".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        ),
        (
            "files".to_string(),
            opts.files
                .iter()
                .map(|f| f.display().to_string())
                .collect::<Vec<_>>()
                .join(" "),
        ),
        (
            "overrides".to_string(),
            opts.set
                .iter()
                .map(|(k, v)| format!("{k}={v}"))
                .chain(
                    opts.controller_fmu
                        .iter()
                        .map(|f| format!("controller FMU {}", f.display())),
                )
                .collect::<Vec<_>>()
                .join(" "),
        ),
    ];
    let html = rig_bench::html::report("Bench tests", &results, &versions);
    let name = match opts.index {
        Some(i) => format!("report-{i:04}.html"),
        None => "report.html".into(),
    };
    std::fs::write(opts.report_dir.join(&name), html)
        .with_context(|| format!("writing {}", opts.report_dir.join(&name).display()))?;
    Ok(SuiteOutcome { results, times })
}

/// How long after the last SYNC the truth record of a test with signal, kill or inject steps
/// goes on (the drives' reaction to a silent master), in plant time.
pub const TRUTH_TAIL_S: f64 = 1.0;

/// The lockstep plant's master timeout (plant-emulator's default `--master-timeout-ms`), s.
const PLANT_MASTER_TIMEOUT_S: f64 = 1.0;

/// The truth up to `tail_s` after its last SYNC row. After the master's end the plant writes
/// rows on its own clock until its idle exit, as many and as timed as the wall clock makes
/// them: cut at the last SYNC (`tail_s` = 0) the record is the same for the same run.
pub fn trim_truth(text: &str, tail_s: f64) -> String {
    let mut lines = text.lines();
    let Some(header) = lines.next() else {
        return String::new();
    };
    let cols: Vec<&str> = header.split(',').collect();
    let (Some(ti), Some(ei)) = (
        cols.iter().position(|c| *c == "t_s"),
        cols.iter().position(|c| *c == "sync_event"),
    ) else {
        return text.to_string();
    };
    let rows: Vec<&str> = lines.collect();
    let cell = |l: &str, i: usize| l.split(',').nth(i).and_then(|v| v.parse::<f64>().ok());
    let last_sync = rows
        .iter()
        .filter(|l| cell(l, ei) == Some(1.0))
        .filter_map(|l| cell(l, ti))
        .fold(f64::NEG_INFINITY, f64::max);
    let mut out = String::with_capacity(text.len());
    out.push_str(header);
    out.push('\n');
    for l in rows {
        if cell(l, ti).is_some_and(|t| t <= last_sync + tail_s + 1e-9) {
            out.push_str(l);
            out.push('\n');
        }
    }
    out
}

/// A command's arguments for the report, without what differs between runs of the same
/// test (the private bus port, the record's folder).
// The command line as the record shows it: the private bus and HTTP port (chosen per run) and
// the test's folder masked, so that the same files give the same record.
fn shown_args(cmd: &Command, bus: &str, dir: &Path) -> String {
    let d = format!("{}/", dir.display());
    cmd.get_args()
        .map(|a| {
            let a = a.to_string_lossy();
            if a == bus {
                "<private bus>".to_string()
            } else if a.starts_with("127.0.0.1:") {
                "<private http>".to_string()
            } else {
                a.replace(&d, "")
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// A loopback port nobody listens on now.
fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free port")?;
    Ok(l.local_addr()?.port())
}

/// One HTTP/1.1 request on loopback; the JSON body of the answer.
fn http(port: u16, method: &str, path: &str, body: Option<&str>) -> Option<serde_json::Value> {
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_millis(300)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    let body = body.unwrap_or("");
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    let (_, b) = out.split_once("\r\n\r\n")?;
    serde_json::from_str(b).ok()
}

fn bus_port(index: usize) -> u16 {
    // Private per run (pid) and per test; clear of the experiments' 46000.. and tests' 44000...
    20_000 + (std::process::id() % 600) as u16 * 40 + (index % 40) as u16
}

fn rel(dir: &Path, p: &str) -> PathBuf {
    let p = Path::new(p);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        dir.join(p)
    }
}

fn tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let v: Vec<&str> = text.lines().collect();
    v[v.len().saturating_sub(lines)..].join("\n")
}

/// PATCHes the plant's online parameters and returns once the plant shows the new version (it
/// takes the snapshot at its next SYNC: with target-rt parked at a hold, exactly the SYNC after
/// the release). The PATCH answers only when the plant's cycle took it, so it runs on its own
/// thread; a refusal (unknown name, out of range) is the error, with the plant's message.
fn plant_patch(port: u16, set: &BTreeMap<String, serde_json::Value>) -> Result<()> {
    let version = || http(port, "GET", "/params", None).and_then(|v| v["version"].as_u64());
    let before = version().context("reading the plant's parameters")?;
    let body = serde_json::to_string(set)?;
    let sent = body.clone();
    let patch = std::thread::spawn(move || http(port, "PATCH", "/params", Some(&sent)));
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let done = patch.is_finished();
        if version().is_some_and(|v| v > before) {
            return Ok(());
        }
        if done {
            let answer = patch
                .join()
                .ok()
                .flatten()
                .unwrap_or(serde_json::Value::Null);
            bail!("the plant refused {body}: {answer}");
        }
        if Instant::now() > deadline {
            bail!("the plant did not take {body} within 10 s");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Sends one frame from a third node on `bus`.
fn inject(bus: &str, f: &rig_bench::spec::Frame) -> Result<()> {
    let url = bus.parse().context("bus URL")?;
    let mut b = rig_can::url::open_bus(&url).context("opening the injector's bus")?;
    let frame = rig_can::CanFrame::new(f.id, &f.data).context("frame")?;
    rig_can::CanBus::send(&mut *b, &frame).context("sending")?;
    Ok(())
}

#[cfg(unix)]
fn send(pid: u32, sig: i32) -> bool {
    let Ok(pid) = i32::try_from(pid) else {
        return false;
    };
    // SAFETY: kill(2) on a pid of our own child; no memory is touched.
    unsafe { libc::kill(pid, sig) == 0 }
}

/// Runs one test; never fails: what goes wrong is an error verdict.
fn run_case(
    opts: &BenchOptions,
    plant_bin: &Path,
    exe: &Path,
    index: usize,
    case: &Case,
) -> TestResult {
    let t = &case.spec;
    let stem = Path::new(&case.file)
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    let dir = opts.report_dir.join(&stem).join(&t.name);
    let mut setup: Vec<(String, String)> = Vec::new();
    let result = (|| -> Result<(RunData, Option<String>)> {
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        execute(opts, plant_bin, exe, index, case, &dir, &mut setup)
    })();
    let (data, error) = match result {
        Ok((d, e)) => (d, e),
        Err(e) => (RunData::default(), Some(format!("{e:#}"))),
    };
    let r = rig_bench::judge(&case.file, t, &data, error, setup);
    if let Ok(json) = serde_json::to_string_pretty(&r) {
        let _ = std::fs::write(dir.join("result.json"), json);
    }
    r
}

fn execute(
    opts: &BenchOptions,
    plant_bin: &Path,
    exe: &Path,
    index: usize,
    case: &Case,
    dir: &Path,
    setup: &mut Vec<(String, String)>,
) -> Result<(RunData, Option<String>)> {
    let t = &case.spec;
    let period_s = t.period_us as f64 * 1e-6;
    let cycles = t
        .cycles
        .unwrap_or_else(|| (t.duration_s.unwrap_or(1.0) / period_s).round() as u64);
    let cycle_of = |at: f64| (at / period_s).round() as u64;
    let mode = match t.mode {
        Mode::Lockstep => "lockstep",
        Mode::Realtime => "realtime",
    };
    let bus = match &opts.bus {
        Some(b) => b.clone(),
        None => format!("udp://239.74.163.2:{}", bus_port(index)),
    };
    // Timed faults: the plant's scenario, at exact SYNCs in lockstep (cycle c sends SYNC c + 1).
    let mut faults = Vec::new();
    let mut schedule = Vec::new();
    let mut events = Vec::new();
    let mut live = Vec::new();
    let mut nfault = 0;
    for (i, s) in t.step.iter().enumerate() {
        let Some(at) = s.at else { continue };
        let names = |detail: String, t_s: f64| -> Vec<Event> {
            std::iter::once(format!("step {}", i + 1))
                .chain(s.name.iter().map(|n| format!("step {n}")))
                .map(|name| Event {
                    name,
                    t_s,
                    detail: detail.clone(),
                })
                .collect()
        };
        let t_exact = cycle_of(at) as f64 * period_s;
        if let Some(f) = &s.fault {
            nfault += 1;
            let mut e = serde_json::Map::new();
            match t.mode {
                Mode::Lockstep => {
                    e.insert("sync".into(), (cycle_of(at) + 1).into());
                    if let Some(d) = s.duration {
                        e.insert(
                            "duration_syncs".into(),
                            ((d / period_s).round() as u64).into(),
                        );
                    }
                }
                Mode::Realtime => {
                    e.insert("at".into(), at.into());
                    if let Some(d) = s.duration {
                        e.insert("duration".into(), d.into());
                    }
                }
            }
            e.insert("fault".into(), f.clone());
            faults.push(serde_json::Value::Object(e));
            let detail = format!("fault {f}");
            events.push(Event {
                name: format!("fault {nfault}"),
                t_s: t_exact,
                detail: detail.clone(),
            });
            events.extend(names(detail, t_exact));
        } else if !s.set.is_empty() {
            schedule.push(serde_json::json!({"cycle": cycle_of(at), "set": s.set}));
            events.extend(names(
                format!("set {}", serde_json::to_string(&s.set)?),
                t_exact,
            ));
        } else {
            live.push((i, s.clone()));
        }
    }
    // Live steps that silence or disturb the master (all but a plant parameter change): the
    // truth then keeps the drives' reaction after the last SYNC.
    let disruptive = live.iter().any(|(_, s)| s.plant_set.is_empty());
    // The plant.
    let fmu_controller = opts.controller_fmu.is_some() || t.controller.fmu.is_some();
    let truth = dir.join("truth.csv");
    let mut pcmd = Command::new(plant_bin);
    let prio = i32::from(t.rt_priority);
    pcmd.arg("--bus")
        .arg(&bus)
        .args(["--mode", mode, "--rt-priority"])
        .arg(if prio > 0 { (prio - 10).max(1) } else { 0 }.to_string())
        .arg("--idle-exit-s")
        // With live steps the truth keeps TRUTH_TAIL_S of the plant's own clock after the
        // master's end: its free run (from the 1 s master timeout on) must outlast that.
        // A controller FMU may take seconds to load before target-rt's first frame (a Python
        // runtime on a loaded host): the plant must not give up on it meanwhile.
        .arg(match (t.mode, !disruptive, fmu_controller) {
            (Mode::Lockstep, true, false) => "2",
            (Mode::Lockstep, false, false) => "4",
            (Mode::Realtime, _, false) => "3",
            (_, _, true) => "15",
        })
        .arg("--period-us")
        .arg(t.period_us.to_string())
        .arg("--seed")
        .arg(t.seed.to_string())
        .arg("--truth")
        .arg(&truth);
    if t.mode == Mode::Lockstep && disruptive {
        // The plant's free run after a master timeout, bounded in plant time: the truth of a
        // silence is then the same whatever its wall-clock length. Within a SIGSTOP it must
        // end before the master returns (the stall minus the 1 s master timeout, halved).
        let window = live
            .iter()
            .filter(|(_, s)| s.signal == Some(Signal::Stop))
            .map(|(_, s)| s.stop_ms.unwrap_or(0) as f64 * 1e-3 - PLANT_MASTER_TIMEOUT_S)
            .filter(|w| *w > 0.0)
            .fold(f64::INFINITY, f64::min);
        let max = TRUTH_TAIL_S.min(window / 2.0);
        pcmd.arg("--free-run-max-s").arg(format!("{max}"));
    }
    let plant_http = if t.plant.set.is_empty() && live.iter().all(|(_, s)| s.plant_set.is_empty()) {
        None
    } else {
        Some(free_port()?)
    };
    match plant_http {
        Some(p) => pcmd.arg("--http").arg(format!("127.0.0.1:{p}")),
        None => pcmd.args(["--http", "off"]),
    };
    let p = &t.plant;
    for (flag, v) in [("--load-x", &p.load_x), ("--load-y", &p.load_y)] {
        if let Some(v) = v {
            pcmd.arg(flag).arg(v);
        }
    }
    for (flag, v) in [
        ("--config", &p.config),
        ("--plant-fmu", &p.fmu),
        ("--fmu-mapping", &p.fmu_mapping),
    ] {
        if let Some(v) = v {
            pcmd.arg(flag).arg(rel(&case.dir, v));
        }
    }
    if !faults.is_empty() {
        let path = dir.join("faults.json");
        std::fs::write(
            &path,
            serde_json::to_string_pretty(&serde_json::json!({
                "description": format!("timed faults of bench test {}", t.name),
                "faults": faults
            }))?,
        )?;
        pcmd.arg("--faults").arg(&path);
    }
    pcmd.args(&p.args);
    setup.push(("plant-emulator".into(), shown_args(&pcmd, &bus, dir)));
    let mut plant = PlantProcess::spawn(pcmd, &dir.join("plant.log"))?;
    if let Err(e) = plant.wait_ready(READY_TIMEOUT) {
        bail!("the plant did not start: {e}: {}", tail(plant.log(), 5));
    }
    // Plant parameters before the first SYNC: the PATCH waits for the plant's cycle to take
    // it, but the new version is visible at once, and the cycle takes it at its first SYNC.
    if let Some(port) = plant_http.filter(|_| !p.set.is_empty()) {
        let body = serde_json::to_string(&p.set)?;
        std::thread::spawn(move || http(port, "PATCH", "/params", Some(&body)));
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            let v = http(port, "GET", "/params", None);
            let version = v.as_ref().and_then(|v| v["version"].as_u64()).unwrap_or(0);
            if version > 0 {
                break;
            }
            if Instant::now() > deadline {
                bail!(
                    "the plant's parameters {:?} were not taken (see {})",
                    p.set,
                    plant.log().display()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    // target-rt.
    let capture = dir.join("capture.csv");
    let report = dir.join("report.json");
    let mut cmd = Command::new(exe);
    cmd.arg("--bus")
        .arg(&bus)
        .args(["--mode", mode, "--rt-priority"])
        .arg(prio.to_string())
        .arg("--cycles")
        .arg(cycles.to_string())
        .arg("--period-us")
        .arg(t.period_us.to_string())
        .arg("--capture")
        .arg(&capture)
        .arg("--report")
        .arg(&report);
    let target_http = if live.is_empty() {
        None
    } else {
        Some(free_port()?)
    };
    match target_http {
        Some(p) => cmd.arg("--http").arg(format!("127.0.0.1:{p}")),
        None => cmd.args(["--http", "off"]),
    };
    let c = &t.controller;
    let mut sets: BTreeMap<String, serde_json::Value> = c.set.clone();
    for (k, v) in &opts.set {
        sets.insert(k.clone(), v.clone());
    }
    for (k, v) in &sets {
        let v = match v {
            serde_json::Value::String(s) => s.clone(),
            v => v.to_string(),
        };
        cmd.arg("--set").arg(format!("{k}={v}"));
    }
    match (&opts.controller_fmu, &c.fmu) {
        (Some(f), _) => {
            cmd.arg("--controller-fmu").arg(f);
            if let Some(m) = &opts.controller_mapping {
                cmd.arg("--controller-mapping").arg(m);
            }
        }
        (None, Some(f)) => {
            cmd.arg("--controller-fmu").arg(rel(&case.dir, f));
            if let Some(m) = &c.mapping {
                cmd.arg("--controller-mapping").arg(rel(&case.dir, m));
            }
        }
        (None, None) => {
            if let Some(n) = &c.name {
                cmd.arg("--controller").arg(n);
            }
        }
    }
    if let Some(f) = &c.friction_model {
        cmd.arg("--friction-model").arg(rel(&case.dir, f));
    }
    if !schedule.is_empty() {
        let path = dir.join("param-schedule.json");
        std::fs::write(
            &path,
            serde_json::to_string_pretty(&serde_json::json!({"entries": schedule}))?,
        )?;
        cmd.arg("--param-schedule").arg(&path);
    }
    // Live steps in time order; in lockstep each gets its hold (see below).
    live.sort_by(|a, b| {
        a.1.at
            .partial_cmp(&b.1.at)
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let held = t.mode == Mode::Lockstep && !live.is_empty();
    if held {
        for (_, s) in &live {
            cmd.arg("--hold-at-cycle")
                .arg(cycle_of(s.at.unwrap_or(0.0)).to_string());
        }
    }
    cmd.args(&c.args);
    setup.push(("target-rt".into(), shown_args(&cmd, &bus, dir)));
    setup.push(("seed".into(), t.seed.to_string()));
    setup.push(("mode".into(), mode.into()));
    setup.push(("cycles".into(), cycles.to_string()));
    let log = std::fs::File::create(dir.join("target.log"))?;
    let mut target = cmd
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .context("starting target-rt")?;
    let target_pid = target.id();
    let plant_pid = plant.pid();
    let run_s = cycles as f64 * period_s;
    let limit = Duration::from_secs_f64(match t.mode {
        Mode::Lockstep => 60.0 + 20.0 * run_s,
        Mode::Realtime => 30.0 + 2.0 * run_s,
    });
    let started = Instant::now();
    // Live steps, in time order. Lockstep: target-rt parks before the step's cycle
    // (`--hold-at-cycle`), the step acts on the parked process, a SIGUSR1 releases it: the
    // signal, kill or frame lands at that exact cycle. Realtime: sent when /status shows the
    // cycle.
    let mut observed: Vec<(usize, f64)> = Vec::new();
    if let Some(port) = target_http {
        let hold_of = |j: usize| -> Option<u64> {
            live.get(j)
                .filter(|_| held)
                .map(|(_, s)| cycle_of(s.at.unwrap_or(0.0)))
        };
        'steps: for (j, (i, s)) in live.iter().enumerate() {
            let at = s.at.unwrap_or(0.0);
            let hold = hold_of(j);
            // Steps that share a cycle share its hold: the first waits, the last releases.
            let waited = j > 0 && hold.is_some() && hold_of(j - 1) == hold;
            let release = hold.is_some() && hold_of(j + 1) != hold;
            loop {
                if target.try_wait()?.is_some() || started.elapsed() > limit {
                    break 'steps;
                }
                let st = http(port, "GET", "/status", None);
                let cyc = st.as_ref().and_then(|v| v["cycles"].as_u64());
                let reached = match (hold, &st) {
                    (Some(_), Some(_)) if waited => true,
                    (Some(n), Some(v)) => v["held_at"].as_u64() == Some(n),
                    (None, _) => cyc.is_some_and(|c| c as f64 * period_s >= at),
                    _ => false,
                };
                if let (true, Some(cyc)) = (reached, cyc) {
                    let sent = if !s.plant_set.is_empty() {
                        let port = plant_http.context("the plant's HTTP")?;
                        plant_patch(port, &s.plant_set)
                            .with_context(|| format!("step {}: field `plant_set`", i + 1))?;
                        true
                    } else {
                        match (s.signal, s.kill) {
                            (Some(Signal::Term), _) => send(target_pid, libc::SIGTERM),
                            (Some(Signal::Int), _) => send(target_pid, libc::SIGINT),
                            (Some(Signal::Stop), _) => {
                                let ok = send(target_pid, libc::SIGSTOP);
                                std::thread::sleep(Duration::from_millis(s.stop_ms.unwrap_or(0)));
                                ok && send(target_pid, libc::SIGCONT)
                            }
                            (None, Some(Process::Target)) => send(target_pid, libc::SIGKILL),
                            (None, Some(Process::Plant)) => send(plant_pid, libc::SIGKILL),
                            _ => match &s.inject {
                                Some(f) => inject(&bus, f).is_ok(),
                                None => false,
                            },
                        }
                    };
                    if !sent {
                        bail!("step {}: the signal could not be sent", i + 1);
                    }
                    if release && s.kill != Some(Process::Target) {
                        // Let the frame or signal arrive before the next SYNC; one release
                        // per hold (a stop request also ends it: the count stays aligned).
                        std::thread::sleep(Duration::from_millis(20));
                        send(target_pid, libc::SIGUSR1);
                    }
                    observed.push((*i, cyc as f64 * period_s));
                    continue 'steps;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    }
    let status = loop {
        if let Some(s) = target.try_wait()? {
            break s;
        }
        if started.elapsed() > limit {
            let _ = target.kill();
            let _ = target.wait();
            bail!(
                "target-rt did not finish within {:.0} s (see {})",
                limit.as_secs_f64(),
                dir.join("target.log").display()
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    if !disruptive {
        // Its record ends at the last SYNC anyway (`trim_truth`): no need to wait for the
        // idle exit (2 s or more of wall time per test).
        send(plant_pid, libc::SIGTERM);
    }
    let plant_status = plant.wait_exit(EXIT_TIMEOUT).ok();
    use std::os::unix::process::ExitStatusExt;
    let process = serde_json::json!({
        "target_exit_code": status.code(),
        "target_signal": status.signal(),
        "plant_exit_code": plant_status.and_then(|s| s.code()),
        "plant_signal": plant_status.and_then(|s| s.signal()),
    });
    let report_json: serde_json::Value = std::fs::read_to_string(&report)
        .ok()
        .and_then(|s| serde_json::from_str(&s).ok())
        .unwrap_or(serde_json::Value::Null);
    let cap_text = std::fs::read_to_string(&capture).unwrap_or_default();
    // Without live steps the record ends at the last SYNC: the same seed and files give the
    // same bytes. With them (not reproducible to the cycle anyway) the drives' reaction to a
    // silent master is kept.
    let tail_s = if disruptive { TRUTH_TAIL_S } else { 0.0 };
    let truth_text = trim_truth(&std::fs::read_to_string(&truth).unwrap_or_default(), tail_s);
    // The record: the same seed and files give the same bytes (see `trim_truth`).
    std::fs::write(&truth, &truth_text)?;
    let mut data = RunData::load(
        period_s,
        &cap_text,
        &truth_text,
        serde_json::json!({"report": report_json, "process": process}),
        Vec::new(),
    )?;
    // The run phase from the capture.
    if let Some(run) = data.joined.col("running") {
        let time = &data.joined.time;
        if let Some(k) = run.iter().position(|&r| r == 1.0) {
            events.push(Event {
                name: "start".into(),
                t_s: time[k],
                detail: "run phase".into(),
            });
            let end = run[k..].iter().position(|&r| r != 1.0).map(|j| k + j);
            let t_stop = end.map_or_else(
                || time.last().copied().unwrap_or(0.0) + period_s,
                |e| time[e],
            );
            events.push(Event {
                name: "stop".into(),
                t_s: t_stop,
                detail: "run phase ended".into(),
            });
        }
    }
    // Signals and kills: the master went silent at the last SYNC the plant saw after the send.
    for (i, t_obs) in observed {
        let s = &t.step[i];
        let silent = matches!(s.signal, Some(Signal::Stop)) || s.kill == Some(Process::Target);
        let mut t_ev = t_obs;
        if silent {
            if let Some(ev) = data.truth.col("truth.sync_event") {
                let time = &data.truth.time;
                // The send came after /status showed t_obs: the silence starts at or after it.
                // Within 0.5 s of cycle time of the send; else no silence was seen.
                if let Some(k) = (1..ev.len()).find(|&k| {
                    ev[k] == 0.0
                        && ev[k - 1] == 1.0
                        && time[k - 1] >= t_obs - period_s
                        && time[k - 1] <= t_obs + 0.5
                }) {
                    t_ev = time[k - 1];
                }
            }
        }
        let what = match (s.signal, s.kill) {
            _ if !s.plant_set.is_empty() => format!(
                "plant set {} (at cycle time {t_obs:.3} s)",
                serde_json::to_string(&s.plant_set).unwrap_or_default()
            ),
            (Some(sig), _) => format!("{sig:?} to target-rt (sent at cycle time {t_obs:.3} s)"),
            (None, Some(p)) => format!("SIGKILL to {p:?} (sent at cycle time {t_obs:.3} s)"),
            _ => format!("frame {:?} injected at cycle time {t_obs:.3} s", s.inject),
        };
        for name in std::iter::once(format!("step {}", i + 1))
            .chain(s.name.iter().map(|n| format!("step {n}")))
        {
            events.push(Event {
                name,
                t_s: t_ev,
                detail: what.clone(),
            });
        }
    }
    data.events = events;
    let waits = rig_bench::assess::wait_events(t, &data).map_err(anyhow::Error::msg)?;
    data.events.extend(waits);
    data.events.sort_by(|a, b| {
        a.t_s
            .partial_cmp(&b.t_s)
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    // A test that could not start is an error, not a failure: no run phase and nothing in the
    // test about the stop or the exit.
    let expects_stop = t.assess.iter().any(|a| {
        a.field.as_deref().is_some_and(|f| {
            f.starts_with("stop")
                || f.starts_with("process.")
                || f == "exit_code"
                || f == "final_phase"
                || f == "outcome"
        })
    });
    // The run's MCAP beside the CSVs (the records as they are now, truth trimmed). A failure
    // to write it leaves the CSVs and the verdict as they are: said on stderr.
    let mut meta: BTreeMap<String, String> = setup.iter().cloned().collect();
    meta.insert("process".into(), "target-rt test".into());
    meta.insert("version".into(), env!("CARGO_PKG_VERSION").into());
    meta.insert("test".into(), t.name.clone());
    meta.insert("file".into(), case.file.clone());
    meta.insert("period_us".into(), t.period_us.to_string());
    let run_events: Vec<rig_record::run_mcap::RunEvent> = data
        .events
        .iter()
        .map(|e| rig_record::run_mcap::RunEvent {
            t_s: e.t_s,
            name: e.name.clone(),
            detail: e.detail.clone(),
        })
        .collect();
    // From the columns `RunData` parsed (no second parse): the capture's are the first of
    // `joined`, the truth's are `truth`'s without their `truth.` prefix.
    let cap_width = cap_text
        .lines()
        .next()
        .map_or(0, |h| h.split(',').count())
        .min(data.joined.names.len());
    let capture_cols = super::record::Columns {
        header: data.joined.names[..cap_width]
            .iter()
            .map(String::as_str)
            .collect(),
        cols: data.joined.cols[..cap_width]
            .iter()
            .map(Vec::as_slice)
            .collect(),
        cut_last_line: super::record::cut_last_line(&cap_text, data.joined.rows()),
    };
    let truth_cols = super::record::Columns {
        header: data
            .truth
            .names
            .iter()
            .map(|n| n.strip_prefix("truth.").unwrap_or(n))
            .collect(),
        cols: data.truth.cols.iter().map(Vec::as_slice).collect(),
        cut_last_line: super::record::cut_last_line(&truth_text, data.truth.rows()),
    };
    if let Err(e) = super::record::write(dir, capture_cols, truth_cols, &run_events, meta) {
        eprintln!("target-rt test: {}: {e:#}", t.name);
    }
    let mut error = None;
    if data.event("start").is_none() && !expects_stop {
        error = Some(format!(
            "the run never reached its run phase (target-rt exit {:?}): {}",
            status.code(),
            tail(&dir.join("target.log"), 4)
        ));
    }
    Ok((data, error))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_truth_record_ends_a_second_after_the_last_sync() {
        let t = "sync,t_s,sync_event\n1,0.001,1\n2,0.002,1\n2,0.5,0\n2,1.002,0\n2,1.003,0\n";
        assert_eq!(
            trim_truth(t, 1.0),
            "sync,t_s,sync_event\n1,0.001,1\n2,0.002,1\n2,0.5,0\n2,1.002,0\n"
        );
        assert_eq!(
            trim_truth(t, 0.0),
            "sync,t_s,sync_event\n1,0.001,1\n2,0.002,1\n"
        );
        assert_eq!(trim_truth("", 0.0), "");
    }

    #[test]
    fn an_unknown_parameter_names_the_known_ones() {
        let mut p = crate::app::AppParams::default();
        let batch = serde_json::json!({"kp_poz": 1, "kp_pos": 1e9});
        let e = apply_params(&mut p, batch.as_object().unwrap(), false).unwrap_err();
        assert!(e.contains("unknown parameter `kp_poz`"), "{e}");
        assert!(e.contains("`kp_pos` = 1000000000 is out of range"), "{e}");
        assert!(e.contains("; known: ") && e.contains(" kp_pos,"), "{e}");
        let ok = serde_json::json!({"kp_pos": 20});
        apply_params(&mut p, ok.as_object().unwrap(), true).unwrap();
        assert_eq!(p.gains.kp_pos, 20.0);
    }

    #[test]
    fn filters() {
        assert!(wildcard("weights", "paper/x_weights"));
        assert!(wildcard("paper/*", "paper/x_weights"));
        assert!(wildcard("*weights", "paper/x_weights"));
        assert!(!wildcard("faults/*", "paper/x_weights"));
        assert!(wildcard("p*/x*", "paper/x_weights"));
    }
}
