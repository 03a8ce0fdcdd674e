//! `target-rt`: runs the controller against the rig on a CAN bus.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::Parser;
use rig_can::url::BusUrl;
use target_rt::app::AppParams;
use target_rt::report::RunReport;
use target_rt::runner::Mode;

/// The rig controller: a fixed-period cycle, a CANopen master for CiA 402 drives, force observers.
#[derive(Parser, Debug)]
#[command(version, about, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    /// CAN bus: udp://GROUP:PORT (userspace, python-can compatible) or socketcan:IFNAME.
    #[arg(long, default_value = rig_can::DEFAULT_BUS_URL)]
    bus: String,
    /// realtime: paced by absolute deadlines; lockstep: unpaced, one plant period per SYNC.
    #[arg(long, value_enum, default_value_t = Mode::Realtime)]
    mode: Mode,
    /// Cycle period in microseconds.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(100..=100_000))]
    period_us: u64,
    /// Stop after N cycles.
    #[arg(long, conflicts_with = "duration")]
    cycles: Option<u64>,
    /// Stop after S seconds of cycle time.
    #[arg(long)]
    duration: Option<f64>,
    /// Write the JSON run report here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Write the per-cycle capture (CSV) here.
    #[arg(long)]
    capture: Option<PathBuf>,
    /// Number of drive axes (X, Y, Z).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u8).range(1..=3))]
    axes: u8,
    /// SCHED_FIFO priority of the cycle thread (needs root or CAP_SYS_NICE); 0 = none.
    #[arg(long, default_value_t = 80)]
    rt_priority: i32,
    /// Pin the cycle thread to this CPU and keep the rest of the process (HTTP, capture writer)
    /// off it.
    #[arg(long)]
    cpu: Option<usize>,
    /// Friction + gravity model (JSON) for the reaction torque observer.
    #[arg(long)]
    friction_model: Option<PathBuf>,
    /// HTTP control plane address IP:PORT, or `off` [default: 127.0.0.1:8701; if that is taken,
    /// the run goes on without HTTP].
    #[arg(long, value_name = "ADDR|off")]
    http: Option<String>,
    /// Bearer token for HTTP writes (else --http-token-file, else $RIG_HTTP_TOKEN); required
    /// for a non-loopback --http. Prefer the file: a token on the command line is visible in
    /// the process list.
    #[arg(long)]
    http_token: Option<String>,
    /// Read the HTTP bearer token from this file (first line).
    #[arg(long, value_name = "PATH")]
    http_token_file: Option<String>,
    /// A Host name the HTTP server answers to besides localhost and IP addresses (repeat for
    /// more), e.g. the machine's name on a lab network; other Host headers get 421.
    #[arg(long, value_name = "NAME")]
    http_allow_host: Vec<String>,
    /// The other rig process's HTTP origin (e.g. http://127.0.0.1:8701): this page also plots
    /// its stream, and pages from that origin may read (GET only) this server.
    #[arg(long, value_name = "URL")]
    http_peer: Option<String>,
    /// Keep the HTTP server up this long after the run ends, so that the live view shows the
    /// final status and the stop reason.
    #[arg(long, value_name = "SECS", default_value_t = 0.0)]
    http_linger_s: f64,
    /// Print the online parameters as a markdown table and exit.
    #[arg(long)]
    print_params_md: bool,
    /// Value written to every drive's 0x1006 communication cycle period (us) [default: the
    /// period]. For more SYNC tolerance on a jittery host use `--set sync_timeout_periods=N`
    /// (the drives' 0x2120) and keep 0x1006 the true period.
    #[arg(long)]
    comm_cycle_period_us: Option<u32>,
    /// Set an online parameter before the run, NAME=VALUE (repeatable; names and ranges as
    /// --print-params-md lists them, e.g. --set stall_budget_periods=10).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    set: Vec<String>,
    /// CAN bitrate (bit/s) for the start-up bus budget check; the interface itself is set up outside.
    #[arg(long, default_value_t = target_rt::busplan::DEFAULT_BITRATE, value_parser = clap::value_parser!(u32).range(10_000..=1_000_000))]
    bitrate: u32,
}

#[derive(clap::Subcommand, Debug)]
enum Command {
    /// Run one of the paper's experiments against a lockstep plant and write CSV, plots and
    /// metrics.json into --out.
    Experiment(ExperimentArgs),
    /// Print the force estimate against the emulated sensor and the truth over every load
    /// plateau of a finished run (any load spec; plateaus are found in the truth).
    Summarize(SummarizeArgs),
}

#[derive(clap::Args, Debug)]
struct SummarizeArgs {
    /// target-rt's capture of the run (`--capture`).
    #[arg(long)]
    capture: PathBuf,
    /// plant-emulator's truth of the run (`--truth`).
    #[arg(long)]
    truth: PathBuf,
    /// Cycle period of the run (us).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(100..=100_000))]
    period_us: u64,
    /// Also write the rows as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(clap::Args, Debug)]
struct ExperimentArgs {
    /// Which experiment.
    #[arg(value_enum)]
    name: target_rt::experiment::Experiment,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// plant-emulator binary [default: next to target-rt].
    #[arg(long)]
    plant_bin: Option<PathBuf>,
    /// Bus [default: a private UDP multicast port on loopback].
    #[arg(long)]
    bus: Option<String>,
    /// Use an already running plant-emulator (started with --mode lockstep and the
    /// experiment's loads) instead of starting one; give its --truth file with --truth.
    #[arg(long, requires = "truth")]
    use_running_plant: bool,
    /// The running plant's ground-truth CSV (with --use-running-plant).
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Noise seed of the plant.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Observer cut-off g (rad/s).
    #[arg(long, default_value_t = 100.0)]
    observer_g: f64,
    /// Friction model to use instead of identifying one first.
    #[arg(long)]
    friction_model: Option<PathBuf>,
    /// Cycle period (us).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(100..=100_000))]
    period_us: u64,
}

fn experiment(a: ExperimentArgs) -> Result<()> {
    if !(a.observer_g.is_finite() && a.observer_g > 0.0) {
        bail!(
            "--observer-g must be a positive number, got {}",
            a.observer_g
        );
    }
    let bus = match &a.bus {
        Some(b) => Some(b.parse::<BusUrl>().with_context(|| format!("--bus {b}"))?),
        None => None,
    };
    let opts = target_rt::experiment::ExperimentOptions {
        experiment: a.name,
        out: a.out,
        plant_bin: a.plant_bin,
        bus,
        use_running_plant: a.use_running_plant,
        truth: a.truth,
        seed: a.seed,
        observer_g: a.observer_g,
        friction_model: a.friction_model,
        period_us: a.period_us,
    };
    let started = std::time::Instant::now();
    let outcome = target_rt::experiment::run_experiment(&opts)?;
    print!("{}", outcome.summary);
    println!("wrote ({:.1} s):", started.elapsed().as_secs_f64());
    for f in &outcome.files {
        println!("  {}", f.display());
    }
    Ok(())
}

fn main() {
    match real_main() {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("target-rt: error: {e:#}");
            std::process::exit(target_rt::report::exit::ABNORMAL);
        }
    }
}

/// Runs and returns the exit code (documented in `target_rt::report::exit` and the README).
fn real_main() -> Result<i32> {
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Experiment(a)) => return experiment(a).map(|()| 0),
        Some(Command::Summarize(a)) => {
            let rows = target_rt::experiment::summary::summarize_files(
                &a.capture,
                &a.truth,
                a.period_us as f64 * 1e-6,
            )?;
            print!("{}", target_rt::experiment::summary::render(&rows));
            if let Some(path) = a.json {
                std::fs::write(&path, serde_json::to_string_pretty(&rows)?)
                    .with_context(|| format!("writing {}", path.display()))?;
            }
            return Ok(0);
        }
        None => {}
    }
    if let Some(cpu) = cli.cpu {
        // Before any other thread starts, so that they inherit the mask.
        if let Err(e) = rig_rt::keep_off_cpu(cpu) {
            eprintln!("target-rt: warning: {e}");
        }
    }
    if cli.print_params_md {
        print!("{}", target_rt::params::markdown());
        return Ok(0);
    }
    let http = target_rt::http::options_from_cli(
        cli.http.as_deref(),
        cli.http_token.clone(),
        cli.http_token_file.as_deref(),
        &cli.http_allow_host,
    )?
    .map(|h| {
        h.with_linger_s(cli.http_linger_s)
            .with_peer(cli.http_peer.as_deref())
    })
    .transpose()?;
    let url: BusUrl = cli
        .bus
        .parse()
        .with_context(|| format!("--bus {}", cli.bus))?;
    let max_cycles = match (cli.cycles, cli.duration) {
        (Some(c), _) => Some(c),
        (None, Some(d)) => {
            if !(d.is_finite() && d > 0.0) {
                bail!("--duration must be a positive number of seconds, got {d}");
            }
            Some((d * 1e6 / cli.period_us as f64).round() as u64)
        }
        (None, None) => None,
    };
    let mut params = AppParams {
        period_s: cli.period_us as f64 * 1e-6,
        ..AppParams::default()
    };
    if !cli.set.is_empty() {
        let mut batch = serde_json::Map::new();
        for kv in &cli.set {
            let Some((name, value)) = kv.split_once('=') else {
                bail!("--set {kv}: expected NAME=VALUE");
            };
            let v = serde_json::from_str(value)
                .unwrap_or_else(|_| serde_json::Value::String(value.to_string()));
            batch.insert(name.trim().to_string(), v);
        }
        let current = target_rt::params::TargetParams::from_app(&params);
        let next = rig_params::apply_batch(&current, &batch, false).map_err(|e| {
            anyhow::anyhow!(
                "--set: {}",
                e.errors
                    .iter()
                    .map(|x| x.to_string())
                    .collect::<Vec<_>>()
                    .join("; ")
            )
        })?;
        next.write_into(&mut params);
    }
    if let Some(v) = cli.comm_cycle_period_us {
        params.safety.comm_cycle_period_us = v;
    }
    if let Some(path) = &cli.friction_model {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading friction model {}", path.display()))?;
        params.friction = rig_estimation::FrictionModel::from_json_str(&text)
            .with_context(|| format!("parsing friction model {}", path.display()))?;
    }
    let opts = target_rt::RunOptions {
        url,
        mode: cli.mode,
        period_us: cli.period_us,
        max_cycles,
        axes: usize::from(cli.axes),
        rt_priority: (cli.rt_priority > 0).then_some(cli.rt_priority),
        cpu: cli.cpu,
        capture: cli.capture.clone(),
        params,
    };
    // Checked before the run: a cycle whose frames do not fit the period cannot keep it.
    let drives = &rig_profile::DRIVE_NODES[..usize::from(cli.axes)];
    let sensor = target_rt::master::MasterConfig::default().sensor;
    let plan = target_rt::busplan::BusPlan::for_cycle(drives, sensor, cli.bitrate, cli.period_us)?;
    if let Some(w) = plan.warning() {
        eprintln!("target-rt: warning: {w}");
    }
    // SIGINT / SIGTERM: a controlled stop (quick stop, disable, wind-down, report); a second
    // signal disables at once. Installed before the cycle and HTTP threads start.
    target_rt::signals::install().context("installing the SIGINT/SIGTERM handler")?;
    let stop = Arc::new(target_rt::signals::SignalStop::new(Arc::new(
        AtomicBool::new(false),
    )));
    let report = target_rt::run_with_http(opts, http, stop)?;
    let mut value = serde_json::to_value(&report)?;
    if let Some(obj) = value.as_object_mut() {
        obj.insert("bus_load".into(), plan.load().into());
    }
    let json = serde_json::to_string_pretty(&value)?;
    if let Some(path) = &cli.report {
        std::fs::write(path, &json)
            .with_context(|| format!("writing report {}", path.display()))?;
    }
    print_summary(&report, cli.report.as_deref());
    println!(
        "  bus load (planned) {:.1} % of the period at {} bit/s",
        plan.load() * 100.0,
        plan.bitrate
    );
    if report.exit_code != 0 {
        // The Debug name too: scripts and tests grep for it.
        eprintln!(
            "target-rt: run ended abnormally (exit {}): phase {:?}, reason {:?}: {}",
            report.exit_code, report.final_phase, report.stop_reason, report.outcome
        );
    }
    Ok(report.exit_code)
}

fn print_summary(r: &RunReport, report_path: Option<&std::path::Path>) {
    println!(
        "target-rt: {} cycles ({} running) at {} us, mode {:?}, {:.2} s wall",
        r.cycles, r.run_cycles, r.period_us, r.mode, r.wall_time_s
    );
    println!(
        "  overruns {}  missed feedback {}  late feedback {}  stop: {}",
        r.overruns,
        r.missed_feedback,
        r.late_feedback,
        r.stop_message.as_deref().unwrap_or("none")
    );
    if let (Some(c), timed_out) = (r.quick_stop_cycles, r.quick_stop_timed_out) {
        println!(
            "  quick stop: disable voltage after {c} cycles{}",
            if timed_out { " (timed out)" } else { "" }
        );
    }
    for l in &r.lost_nodes {
        println!("  lost node {} ({:?}) at cycle {}", l.node, l.kind, l.cycle);
    }
    if let Some(c) = r.abnormal_cause {
        println!(
            "  abnormal end: {c:?} (max wake latency before the stop {:.0} us)",
            r.wake_latency_before_stop_us
        );
    }
    for w in &r.warnings {
        println!("  warning: {w}");
    }
    println!("  outcome: {} (exit {})", r.outcome, r.exit_code);
    println!(
        "  exec us p50 {:.1} p99 {:.1} max {:.1} | wake latency us p50 {:.1} p99 {:.1} max {:.1}",
        r.exec_us.p50,
        r.exec_us.p99,
        r.exec_us.max,
        r.wake_latency_us.p50,
        r.wake_latency_us.p99,
        r.wake_latency_us.max
    );
    for d in &r.drives {
        println!(
            "  drive {}: NMT {} / {} (heard {} cycles ago){}",
            d.node,
            d.nmt_state,
            d.power_state,
            d.age_cycles
                .map_or_else(|| "never".into(), |a| a.to_string()),
            d.last_emcy.map_or_else(String::new, |c| format!(
                ", last EMCY 0x{c:04X} {}",
                target_rt::master::emcy_text(c)
            ))
        );
    }
    for t in &r.tracking {
        println!(
            "  tracking node {}: rms {:.2e} rad, max {:.2e} rad",
            t.node, t.rms_rad, t.max_abs_rad
        );
    }
    println!(
        "  bus {}: tx {} rx {} rejected {}",
        r.bus.url, r.bus.tx_frames, r.bus.rx_frames, r.bus.rx_rejected
    );
    if let Some(c) = &r.capture {
        println!(
            "  capture: {} ({} rows, {} dropped)",
            c.path.display(),
            c.rows,
            c.dropped
        );
    }
    if let Some(p) = report_path {
        println!("  report: {}", p.display());
    }
}
