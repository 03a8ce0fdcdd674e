//! `target-rt`'s command line: runs the controller against the rig on a CAN bus. The
//! `target-rt` binary is [`main_with`] with an empty registry; a user's binary passes its own.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::Parser;
use rig_can::url::BusUrl;
use target_rt::app::AppParams;
use target_rt::report::RunReport;

/// The rig controller: a fixed-period cycle, a CANopen master for CiA 402 drives, force observers.
#[derive(Parser, Debug)]
#[command(version, about, args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    cycle: rig_rt::CycleArgs,
    /// Stop after N cycles.
    #[arg(long, conflicts_with = "duration")]
    cycles: Option<u64>,
    /// Stop after S seconds of cycle time.
    #[arg(long)]
    duration: Option<f64>,
    /// Write the JSON run report here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Record the run (signals, CAN frames, events) to FILE, the format from its extension:
    /// .mcap, .mf4, .log (candump -L), .asc (repeatable; see docs/recording.md).
    #[arg(long = "record", value_name = "FILE")]
    record: Vec<PathBuf>,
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
    /// Realtime: sleep until this many us before each deadline, then spin to it, so that the
    /// cycle starts on time whenever the kernel's wake-up latency is below it (costs up to this
    /// much busy CPU per cycle; 0 = plain sleep) [default: 0, with --tuned 150]. See
    /// docs/performance.md.
    #[arg(long)]
    spin_us: Option<u64>,
    /// Realtime timing as tests/bench/timing.sh measures it against cyclictest: with two or
    /// more CPUs, the cycle thread on the last CPU this process may use (the rest of the
    /// process off it) and a 150 us spin tail (up to 15 % of that CPU at 1 kHz). Explicit
    /// --cpu / --spin-us win. Use it with the plant's --tuned (docs/performance.md).
    #[arg(long)]
    tuned: bool,
    /// Lockstep: poll the bus without sleeping for up to this many us before blocking, so
    /// that the plant's answer costs no sleep and wake-up (busy CPU; 0 = always block).
    #[arg(long, default_value_t = 50)]
    busy_poll_us: u64,
    /// Friction + gravity model (JSON) for the reaction torque observer.
    #[arg(long)]
    friction_model: Option<PathBuf>,
    #[command(flatten)]
    http: rig_http::HttpArgs,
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
    /// Control law: cascade (default), impedance, admittance, or one the binary registered
    /// (same as --set controller=NAME; docs/controllers.md).
    #[arg(long, value_name = "NAME")]
    controller: Option<String>,
    /// Run this FMI 3.0 / 2.0 co-simulation FMU as the controller, one doStep per cycle (needs
    /// target-rt built with feature `fmu`).
    #[arg(long, value_name = "FILE.fmu")]
    controller_fmu: Option<PathBuf>,
    /// Mapping of the controller FMU's variables (JSON; default: match by name, see
    /// docs/controllers.md).
    #[arg(long, value_name = "MAP.json", requires = "controller_fmu")]
    controller_mapping: Option<PathBuf>,
    /// CAN bitrate (bit/s) for the start-up bus budget check; the interface itself is set up outside.
    #[arg(long, default_value_t = target_rt::busplan::DEFAULT_BITRATE, value_parser = clap::value_parser!(u32).range(10_000..=1_000_000))]
    bitrate: u32,
    #[command(flatten)]
    canopen: CanOpenArgs,
    /// Online parameter changes at exact cycles (JSON: {"entries": [{"cycle": N or "t_s": S,
    /// "set": {NAME: VALUE}}]}; see target-rt/src/schedule.rs), validated at start.
    #[arg(long, value_name = "FILE.json")]
    param_schedule: Option<PathBuf>,
    /// Lockstep: park before cycle N until a SIGUSR1 (or a stop) releases it, one SIGUSR1 a
    /// hold; `/status` shows `held_at`. What `target-rt test` uses to send a signal, kill or
    /// foreign frame at an exact cycle. Repeatable.
    #[arg(long, value_name = "N")]
    hold_at_cycle: Vec<u64>,
}

/// The CANopen setup of the bench (docs/canopen.md, "Bringing up a real drive").
#[derive(clap::Args, Debug)]
struct CanOpenArgs {
    /// Drive node ids, one per axis, comma separated [default: 1,2,3 for the axes].
    #[arg(long, value_delimiter = ',', value_parser = clap::value_parser!(u8).range(1..=127))]
    drive_nodes: Option<Vec<u8>>,
    /// Force sensor node id (decimal or 0x..), or `none` for a bench without a sensor.
    #[arg(long, default_value = "0x10", value_name = "ID|none")]
    sensor_node: String,
    /// How long to wait for every boot-up after the NMT reset (ms).
    #[arg(long, default_value_t = 3000)]
    boot_timeout_ms: u64,
    /// How long the drives may take to reach OPERATION ENABLED after NMT start (ms).
    #[arg(long, default_value_t = 2000)]
    enable_timeout_ms: u64,
    /// Least time between the enable steps of a drive: NODE=MS. After each power-state
    /// change the enable sequence resends the previous controlword for MS before the next
    /// step (drives that drop commands sent too soon after a transition). Repeatable.
    #[arg(long, value_name = "NODE=MS")]
    enable_step_ms: Vec<String>,
    /// Timeout of one SDO transfer during bring-up (ms).
    #[arg(long, default_value_t = 1000)]
    sdo_timeout_ms: u64,
    /// Drive profile file (JSON): PDO mappings and scaling fallbacks (docs/canopen.md).
    #[arg(long, value_name = "FILE")]
    drive_profile: Option<PathBuf>,
    /// Clock the nodes' heartbeats are supervised on: `cycle` (the cycle's time base; in
    /// lockstep the plant's simulated time, as plant-emulator produces them) or `wall` (real
    /// drives, whose heartbeats run on their own clock, in lockstep).
    #[arg(long, default_value = "cycle", value_parser = ["cycle", "wall"])]
    heartbeat_clock: String,
    /// EMCY error classes (hex digit of the code's top nibble, comma separated) that stop the
    /// run as a fault; the others are logged as warnings. A fault in the statusword always stops.
    #[arg(long, value_delimiter = ',', default_value = "1,2,5,6,7,8,9")]
    emcy_fault_classes: Vec<String>,
    /// SYNC counter overflow written to 0x1019 (2..=240), or 0 for SYNC without a counter.
    #[arg(long, default_value_t = 240)]
    sync_counter: u8,
    /// Drive mode written to 0x6060: cst (torque, what the controller commands), csp / csv
    /// (RPDO1 maps 0x607A / 0x60FF; the drives hold their position until a controller uses
    /// `Master::set_command`); pv: profile velocity for a velocity controller on a drive
    /// without CSV (0x60FF streamed each cycle, ramped by the drive's 0x6083 / 0x6084).
    #[arg(long, default_value = "cst", value_parser = ["cst", "csp", "csv", "pv"])]
    drive_mode: String,
    /// CiA 302-style identity check: NODE=VENDOR[:PRODUCT[:REVISION[:SERIAL]]] (0x1018 sub
    /// 1..4, hex 0x.. or decimal; an empty field is not checked, e.g. 5=0xFB::0x10000), read
    /// before anything is written; a mismatch refuses naming both values. Repeatable; wins
    /// over the profile file's and a DCF's identity for that node.
    #[arg(long, value_name = "NODE=V[:P[:R[:S]]]")]
    expect_identity: Vec<String>,
    /// DCF for a node: NODE=FILE.dcf (CiA 306 text: its ParameterValue entries) or
    /// NODE=FILE.cdcf / .bin (concise DCF, CiA 302-3). Written at bring-up in the CiA 301
    /// order and read back (docs/canopen.md, "target-rt and vendor drives"); the text DCF's
    /// 0x1018 values are the identity expected. Repeatable.
    #[arg(long, value_name = "NODE=FILE")]
    dcf: Vec<String>,
}

/// `--expect-identity NODE=V[:P[:R[:S]]]`.
fn parse_expect_identity(spec: &str) -> Result<target_rt::master::ExpectedIdentity> {
    let (node, values) = spec.split_once('=').with_context(|| {
        format!("--expect-identity {spec}: NODE=VENDOR[:PRODUCT[:REVISION[:SERIAL]]]")
    })?;
    let node = parse_node_id(node).with_context(|| format!("--expect-identity {spec}"))?;
    let mut subs = [None; 4];
    let fields: Vec<&str> = values.split(':').collect();
    if fields.len() > 4 {
        bail!("--expect-identity {spec}: at most 4 values (vendor, product, revision, serial)");
    }
    for (k, f) in fields.iter().enumerate() {
        let f = f.trim();
        if f.is_empty() {
            continue;
        }
        let v = match f.strip_prefix("0x").or_else(|| f.strip_prefix("0X")) {
            Some(h) => u32::from_str_radix(h, 16),
            None => f.parse(),
        };
        subs[k] = Some(v.map_err(|_| {
            anyhow::anyhow!("--expect-identity {spec}: {f:?} is not a u32 (hex 0x.. or decimal)")
        })?);
    }
    if subs.iter().all(Option::is_none) {
        bail!("--expect-identity {spec}: no value to check");
    }
    Ok(target_rt::master::ExpectedIdentity {
        node,
        subs,
        source: target_rt::master::IdentitySource::Cli,
    })
}

/// Steps an enable may hold with `--enable-step-ms`: from FAULT, 0x0000 / 0x0080, then
/// SWITCH ON DISABLED, READY TO SWITCH ON, SWITCHED ON.
const ENABLE_HELD_STEPS: u64 = 4;

/// `--enable-step-ms NODE=MS`: (node, us). The held steps must fit the enable timeout, so
/// the whole enable stays bounded by it.
fn parse_enable_step(spec: &str, enable_timeout_ms: u64) -> Result<(u8, u64)> {
    let (node, ms) = spec
        .split_once('=')
        .with_context(|| format!("--enable-step-ms {spec}: NODE=MS"))?;
    let node = parse_node_id(node).with_context(|| format!("--enable-step-ms {spec}"))?;
    let ms: u64 = ms.trim().parse().map_err(|_| {
        anyhow::anyhow!("--enable-step-ms {spec}: {ms:?} is not a whole number of ms")
    })?;
    if ms.saturating_mul(ENABLE_HELD_STEPS) >= enable_timeout_ms {
        bail!(
            "--enable-step-ms {spec}: {ENABLE_HELD_STEPS} held steps of {ms} ms do not fit the enable timeout of {enable_timeout_ms} ms (--enable-timeout-ms)"
        );
    }
    Ok((node, ms * 1000))
}

/// A node id 1..=127, decimal or 0x...
fn parse_node_id(s: &str) -> Result<u8> {
    let s = s.trim();
    let v = match s.strip_prefix("0x") {
        Some(h) => u8::from_str_radix(h, 16),
        None => s.parse(),
    };
    match v {
        Ok(v) if (1..=127).contains(&v) => Ok(v),
        _ => bail!("{s:?} is not a node id 1..=127 (decimal or 0x..)"),
    }
}

/// `--dcf NODE=FILE`: a concise DCF by its extension (.cdcf, .bin), else a text DCF.
fn read_dcf(spec: &str) -> Result<target_rt::master::dcf::NodeDcf> {
    let (node, file) = spec
        .split_once('=')
        .with_context(|| format!("--dcf {spec}: NODE=FILE"))?;
    let node = parse_node_id(node).with_context(|| format!("--dcf {spec}"))?;
    let bytes = std::fs::read(file).with_context(|| format!("--dcf {spec}: reading {file}"))?;
    let concise = std::path::Path::new(file)
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("cdcf") || e.eq_ignore_ascii_case("bin"));
    let d = if concise {
        target_rt::master::dcf::parse_concise(&bytes, node)
    } else {
        target_rt::master::dcf::parse_text(&bytes, node)
    };
    d.with_context(|| format!("--dcf {spec}"))
}

impl CanOpenArgs {
    fn setup(&self) -> Result<target_rt::CanOpenSetup> {
        let mut c = target_rt::CanOpenSetup {
            drive_nodes: self.drive_nodes.clone(),
            ..Default::default()
        };
        c.sensor_node = match self.sensor_node.trim() {
            "none" => None,
            s => {
                let v = match s.strip_prefix("0x") {
                    Some(h) => u8::from_str_radix(h, 16),
                    None => s.parse(),
                };
                match v {
                    Ok(v) if (1..=127).contains(&v) => Some(v),
                    _ => bail!("--sensor-node {s}: a node id 1..=127 (decimal or 0x..) or none"),
                }
            }
        };
        if let Some(d) = &self.drive_nodes {
            let mut all: Vec<u8> = d.clone();
            all.extend(c.sensor_node);
            all.sort_unstable();
            if all.windows(2).any(|w| w[0] == w[1]) {
                bail!("--drive-nodes / --sensor-node: a node id is used twice");
            }
        }
        c.boot_timeout_us = self.boot_timeout_ms * 1000;
        c.enable_timeout_us = self.enable_timeout_ms * 1000;
        for spec in &self.enable_step_ms {
            let (node, us) = parse_enable_step(spec, self.enable_timeout_ms)?;
            if c.enable_step_us.iter().any(|(n, _)| *n == node) {
                bail!("--enable-step-ms {spec}: node {node} is given twice");
            }
            c.enable_step_us.push((node, us));
        }
        c.sdo_timeout_us = self.sdo_timeout_ms * 1000;
        c.heartbeat_wall_clock = self.heartbeat_clock == "wall";
        let mut classes = 0u16;
        for k in &self.emcy_fault_classes {
            match u8::from_str_radix(k.trim().trim_start_matches("0x"), 16) {
                Ok(v) if v < 16 => classes |= 1 << v,
                _ => bail!("--emcy-fault-classes {k}: a hex digit 0..F"),
            }
        }
        c.emcy_fault_classes = classes;
        if self.sync_counter == 1 || self.sync_counter > 240 {
            bail!(
                "--sync-counter {}: 0 (no counter) or 2..=240",
                self.sync_counter
            );
        }
        c.sync_counter_overflow = self.sync_counter;
        c.mode = match self.drive_mode.as_str() {
            "csp" => rig_cia402::ModeOfOperation::CyclicSyncPosition,
            "csv" => rig_cia402::ModeOfOperation::CyclicSyncVelocity,
            "pv" => rig_cia402::ModeOfOperation::ProfileVelocity,
            _ => rig_cia402::ModeOfOperation::CyclicSyncTorque,
        };
        if let Some(path) = &self.drive_profile {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading drive profile {}", path.display()))?;
            let (d, s) = target_rt::master::profile::parse(&text)
                .with_context(|| format!("drive profile {}", path.display()))?;
            c.drive_profile = d;
            c.sensor_profile = s;
        }
        // Identity: a DCF's 0x1018 over the profile file's, --expect-identity over both.
        for spec in &self.dcf {
            let d = read_dcf(spec)?;
            if c.dcf.iter().any(|x| x.node == d.node) {
                bail!("--dcf {spec}: node {} has a DCF already", d.node);
            }
            if d.identity.iter().any(Option::is_some) {
                let id = target_rt::master::ExpectedIdentity {
                    node: d.node,
                    subs: d.identity,
                    source: target_rt::master::IdentitySource::Dcf,
                };
                if !c.drive_profile.set_identity(id) {
                    bail!(
                        "--dcf {spec}: identities for at most {} nodes",
                        target_rt::master::MAX_IDENTITIES
                    );
                }
            }
            c.dcf.push(d);
        }
        for spec in &self.expect_identity {
            let id = parse_expect_identity(spec)?;
            if !c.drive_profile.set_identity(id) {
                bail!(
                    "--expect-identity {spec}: identities for at most {} nodes",
                    target_rt::master::MAX_IDENTITIES
                );
            }
        }
        Ok(c)
    }
}

#[derive(clap::Subcommand, Debug)]
enum Command {
    /// Run one of the paper's experiments against a lockstep plant and write CSV, plots and
    /// metrics.json into --out.
    Experiment(Box<ExperimentArgs>),
    /// Print the force estimate against the emulated sensor and the truth over every load
    /// plateau of a finished run (any load spec; plateaus are found in the truth).
    Summarize(SummarizeArgs),
    /// Run bench test files (TOML, docs/testing.md): each test a lockstep (or realtime)
    /// process pair on a private bus, assessed against the plant's truth; JUnit XML, an HTML
    /// report, per-test records. Exit 0 only when every test passes.
    Test(TestArgs),
}

#[derive(clap::Args, Debug)]
struct TestArgs {
    /// Test files (TOML).
    #[arg(required_unless_present = "schema")]
    files: Vec<PathBuf>,
    /// Tests run at the same time (each a process pair).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=64))]
    jobs: u64,
    /// Run only this test (0-based over the filtered list): one task of a cluster job array.
    #[arg(long)]
    index: Option<usize>,
    /// Print the number of tests (after --filter) and exit.
    #[arg(long)]
    count: bool,
    /// Only tests whose FILE-STEM/NAME contains this (`*` matches anything).
    #[arg(long)]
    filter: Option<String>,
    /// Override a target-rt parameter in every test, NAME=VALUE (repeatable).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    set: Vec<String>,
    /// Run every test against this controller FMU.
    #[arg(long, value_name = "FILE.fmu")]
    controller_fmu: Option<PathBuf>,
    /// Its mapping (JSON).
    #[arg(long, value_name = "MAP.json", requires = "controller_fmu")]
    controller_mapping: Option<PathBuf>,
    /// Write JUnit XML here.
    #[arg(long, value_name = "FILE")]
    junit: Option<PathBuf>,
    /// Per-test capture, truth, run report and result.json, and report.html.
    #[arg(long, default_value = "bench-report", value_name = "DIR")]
    report_dir: PathBuf,
    /// plant-emulator binary [default: next to target-rt].
    #[arg(long)]
    plant_bin: Option<PathBuf>,
    /// Print the JSON Schema of the test file format and exit.
    #[arg(long)]
    schema: bool,
    /// Run every test on this bus (e.g. socketcan:vcan0), one at a time [default: a private
    /// UDP multicast port on loopback per test].
    #[arg(long)]
    bus: Option<String>,
}

fn bench_test(a: TestArgs) -> Result<i32> {
    if a.schema {
        println!("{}", rig_bench::spec::json_schema());
        return Ok(0);
    }
    let opts = target_rt::experiment::bench::BenchOptions {
        files: a.files,
        jobs: a.jobs as usize,
        index: a.index,
        filter: a.filter,
        set: parse_set(&a.set)?,
        controller_fmu: a.controller_fmu,
        controller_mapping: a.controller_mapping,
        junit: a.junit,
        report_dir: a.report_dir,
        plant_bin: a.plant_bin,
        progress: target_rt::experiment::progress::enabled(),
        bus: a.bus,
    };
    if a.count {
        println!("{}", target_rt::experiment::bench::load(&opts)?.len());
        return Ok(0);
    }
    let out = target_rt::experiment::bench::run(&opts)?;
    for (r, t) in out.results.iter().zip(&out.times) {
        let why = match (&r.error, &r.first_violation) {
            (Some(e), _) => format!(": {e}"),
            (None, Some((n, v))) => format!(": {n}: {v}"),
            _ => String::new(),
        };
        println!(
            "{:5} {} ({t:.1} s){why}",
            r.verdict.to_string().to_uppercase(),
            r.name
        );
    }
    let n = |v: rig_bench::Verdict| out.results.iter().filter(|r| r.verdict == v).count();
    println!(
        "{} tests: {} passed, {} failed, {} errors; report {}",
        out.results.len(),
        n(rig_bench::Verdict::Pass),
        n(rig_bench::Verdict::Fail),
        n(rig_bench::Verdict::Error),
        opts.report_dir.display()
    );
    Ok(if out.all_pass() { 0 } else { 1 })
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
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
struct ExperimentArgs {
    #[command(subcommand)]
    sub: Option<ExperimentSub>,
    /// Which experiment.
    #[arg(value_enum, required = true)]
    name: Option<target_rt::experiment::Experiment>,
    /// Output folder.
    #[arg(long, required = true)]
    out: Option<PathBuf>,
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
    /// Controller of the weight experiments: cascade, impedance, admittance (the arm yields
    /// to the weights; writes admittance.json and <axis>-admittance.svg).
    #[arg(long, default_value = "cascade", value_parser = ["cascade", "impedance", "admittance"])]
    controller: String,
    /// Set an online parameter for the weight run, NAME=VALUE (repeatable).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    set: Vec<String>,
}

fn controller_choice(name: &str) -> Result<target_rt::controller::ControllerChoice> {
    use target_rt::controller::ControllerChoice as C;
    Ok(match name {
        "cascade" => C::Cascade,
        "impedance" => C::Impedance,
        "admittance" => C::Admittance,
        other => match target_rt::registry::find_controller(other) {
            Some(c) => c,
            None => bail!("unknown controller {other:?}"),
        },
    })
}

#[derive(clap::Subcommand, Debug)]
enum ExperimentSub {
    /// Run an experiment over a grid of parameters, one lockstep process pair per point
    /// (`--jobs` at a time, or one point per job-array task with `--index`), then merge the
    /// rows into results.csv / results.json and plot noise against lag. Syntax of --param:
    /// `NAME=v1,v2,...`, `NAME=LO..HI:N` (geometric), `NAME=lin:LO..HI:N`; names: observer_g
    /// (g), seed, encoder_counts, kt_error, or any online parameter (see docs/estimation.md).
    Sweep(SweepArgs),
    /// Merge the point rows of sweep folders (e.g. written by separate job-array tasks) into
    /// one table and plot; refuses gaps, conflicting duplicates and rows of another sweep.
    SweepMerge(SweepMergeArgs),
}

#[derive(clap::Args, Debug)]
struct SweepArgs {
    /// The experiment each point runs.
    #[arg(long, value_enum, default_value = "x-weights")]
    experiment: target_rt::experiment::Experiment,
    /// A swept parameter, NAME=VALUES (repeatable; cartesian product unless --zip).
    #[arg(long = "param", value_name = "NAME=VALUES")]
    params: Vec<String>,
    /// Pair the --param lists element by element instead of the cartesian product.
    #[arg(long)]
    zip: bool,
    /// A fixed online parameter for every point, NAME=VALUE (repeatable).
    #[arg(long = "set", value_name = "NAME=VALUE")]
    set: Vec<String>,
    /// Estimators drawn in the plot beside the sensor (the table has all).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "dob,rtob,momentum,kalman"
    )]
    estimators: Vec<String>,
    /// Points run at the same time (each a target-rt + plant-emulator pair).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=64))]
    jobs: u64,
    /// Output folder (points/, runs/, logs/, results.csv, results.json, noise-vs-lag.svg).
    #[arg(long, required_unless_present = "count")]
    out: Option<PathBuf>,
    /// Run only this point (0-based) and write out/points/NNNNN.json: one job-array task
    /// (e.g. --index $SLURM_ARRAY_TASK_ID). Needs --friction-model.
    #[arg(long)]
    index: Option<usize>,
    /// Print the number of points and exit (for --array=0-(N-1)).
    #[arg(long)]
    count: bool,
    /// Friction model for every point [default: identified once first, into out/friction-id].
    #[arg(long)]
    friction_model: Option<PathBuf>,
    /// Keep each point's capture.csv and truth.csv (large) in out/runs.
    #[arg(long)]
    keep_runs: bool,
    /// plant-emulator binary [default: next to target-rt].
    #[arg(long)]
    plant_bin: Option<PathBuf>,
    /// Noise seed of the plant (the same for every point unless `seed` is swept).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Cycle period (us).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(100..=100_000))]
    period_us: u64,
}

#[derive(clap::Args, Debug)]
struct SweepMergeArgs {
    /// Output folder for results.csv, results.json and noise-vs-lag.svg.
    #[arg(long)]
    out: PathBuf,
    /// Estimators drawn in the plot beside the sensor.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "dob,rtob,momentum,kalman"
    )]
    estimators: Vec<String>,
    /// Sweep folders holding points/*.json.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
}

fn parse_set(set: &[String]) -> Result<Vec<(String, serde_json::Value)>> {
    set.iter()
        .map(|kv| {
            let Some((name, value)) = kv.split_once('=') else {
                bail!("--set {kv}: expected NAME=VALUE");
            };
            let v = serde_json::from_str(value)
                .unwrap_or_else(|_| serde_json::Value::String(value.to_string()));
            Ok((name.trim().to_string(), v))
        })
        .collect()
}

fn sweep(a: SweepArgs) -> Result<()> {
    use clap::ValueEnum as _;
    use target_rt::experiment::{sweep as sw, Experiment, ExperimentOptions};
    let params = a
        .params
        .iter()
        .map(|p| sw::parse_param(p))
        .collect::<Result<Vec<_>>>()?;
    let pts = sw::points(&params, a.zip)?;
    if a.count {
        println!("{}", pts.len());
        return Ok(());
    }
    for e in &a.estimators {
        if !sw::SOURCES.iter().any(|(s, _)| s == e) || e == "sensor" {
            bail!("--estimators: unknown `{e}` (dob, rtob, momentum, kalman)");
        }
    }
    let set = parse_set(&a.set)?;
    let Some(out) = a.out.clone() else {
        bail!("--out is required");
    };
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let model_path = match (&a.friction_model, a.index) {
        (Some(p), _) => p.clone(),
        (None, Some(_)) => bail!("--index needs --friction-model (the same file for every task)"),
        (None, None) => {
            let dir = out.join("friction-id");
            let mut o = ExperimentOptions::new(Experiment::FrictionId, dir.clone());
            o.plant_bin = a.plant_bin.clone();
            o.seed = a.seed;
            o.period_us = a.period_us;
            o.set = set.iter().cloned().collect();
            println!("identifying the friction model first ({})", dir.display());
            target_rt::experiment::run_experiment(&o)?;
            dir.join(if matches!(a.experiment, Experiment::YWeights) {
                "friction-model-y.json"
            } else {
                "friction-model.json"
            })
        }
    };
    let model_text = std::fs::read_to_string(&model_path)
        .with_context(|| format!("reading {}", model_path.display()))?;
    let opts = sw::SweepOptions {
        spec: sw::SweepSpec {
            experiment: a.experiment,
            params,
            zip: a.zip,
            set,
            seed: a.seed,
            period_us: a.period_us,
            friction_model: model_text,
        },
        out: out.clone(),
        plant_bin: a.plant_bin.clone(),
        friction_model_path: model_path.clone(),
        jobs: a.jobs as usize,
        index: a.index,
        estimators: a.estimators.clone(),
        keep_runs: a.keep_runs,
    };
    if let Some(i) = a.index {
        let row = sw::run_point(&opts, i)?;
        println!(
            "point {i} of {}: {:?} -> {}",
            row.total,
            row.params,
            out.join("points").display()
        );
        return Ok(());
    }
    let name = a
        .experiment
        .to_possible_value()
        .map(|v| v.get_name().to_string())
        .unwrap_or_default();
    let args = |i: usize| -> Vec<String> {
        let mut v: Vec<String> = vec![
            "experiment".into(),
            "sweep".into(),
            "--experiment".into(),
            name.clone(),
            "--out".into(),
            out.display().to_string(),
            "--friction-model".into(),
            model_path.display().to_string(),
            "--seed".into(),
            a.seed.to_string(),
            "--period-us".into(),
            a.period_us.to_string(),
            "--index".into(),
            i.to_string(),
        ];
        for p in &a.params {
            v.push("--param".into());
            v.push(p.clone());
        }
        for s in &a.set {
            v.push("--set".into());
            v.push(s.clone());
        }
        if a.zip {
            v.push("--zip".into());
        }
        if a.keep_runs {
            v.push("--keep-runs".into());
        }
        if let Some(p) = &a.plant_bin {
            v.push("--plant-bin".into());
            v.push(p.display().to_string());
        }
        v
    };
    let (rows, wall) = sw::run_sweep(&opts, &args)?;
    println!(
        "sweep: {} points with --jobs {} in {wall:.1} s; wrote {}/results.csv, results.json, noise-vs-lag.svg",
        rows.len(),
        a.jobs,
        out.display()
    );
    Ok(())
}

fn experiment(a: ExperimentArgs) -> Result<()> {
    match a.sub {
        Some(ExperimentSub::Sweep(s)) => return sweep(s),
        Some(ExperimentSub::SweepMerge(m)) => {
            let rows = target_rt::experiment::sweep::merge(&m.inputs, &m.out, &m.estimators)?;
            println!(
                "merged {} points into {}/results.csv, results.json, noise-vs-lag.svg",
                rows.len(),
                m.out.display()
            );
            return Ok(());
        }
        None => {}
    }
    let (Some(name), Some(out)) = (a.name, a.out) else {
        bail!(
            "experiment: give an experiment name and --out, or a subcommand (sweep, sweep-merge)"
        );
    };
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
        plant_bin: a.plant_bin,
        bus,
        use_running_plant: a.use_running_plant,
        truth: a.truth,
        seed: a.seed,
        observer_g: a.observer_g,
        friction_model: a.friction_model,
        period_us: a.period_us,
        controller: controller_choice(&a.controller)?,
        set: parse_set(&a.set)?.into_iter().collect(),
        ..target_rt::experiment::ExperimentOptions::new(name, out)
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

/// target-rt's whole command line (`target-rt --help`) with the controllers and parameters of
/// `registry` added ([`crate::registry`]): a user's crate calls it from its `main` to build
/// its own target-rt binary. Exits the process with target-rt's exit code.
pub fn main_with(registry: crate::registry::Registry) -> ! {
    // The command line first: a controller FMU's parameters join the schema before it is
    // read (nothing in the parse reads it).
    let cli = Cli::parse();
    let registry = match fmu_params(&cli, registry) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("target-rt: error: {e:#}");
            std::process::exit(target_rt::report::exit::ABNORMAL);
        }
    };
    if let Err(e) = registry.install() {
        eprintln!("target-rt: error: {e}");
        std::process::exit(target_rt::report::exit::ABNORMAL);
    }
    match real_main(cli) {
        Ok(code) => std::process::exit(code),
        Err(e) => {
            eprintln!("target-rt: error: {e:#}");
            std::process::exit(target_rt::report::exit::ABNORMAL);
        }
    }
}

/// `registry` with the parameters of `--controller-fmu`'s FMU (docs/fmu.md, "A controller
/// FMU's parameters by name").
#[cfg(feature = "fmu")]
fn fmu_params(cli: &Cli, registry: crate::registry::Registry) -> Result<crate::registry::Registry> {
    let (None, Some(fmu)) = (&cli.command, &cli.controller_fmu) else {
        return Ok(registry);
    };
    let (vars, skipped) = target_rt::controller::fmu::fmu_param_vars(fmu)?;
    for (name, why) in skipped {
        eprintln!("target-rt: warning: FMU parameter {name:?} is not online: {why}");
    }
    Ok(registry.fmu_params(vars))
}

#[cfg(not(feature = "fmu"))]
fn fmu_params(
    _cli: &Cli,
    registry: crate::registry::Registry,
) -> Result<crate::registry::Registry> {
    Ok(registry)
}

/// Runs and returns the exit code (documented in `target_rt::report::exit` and the README).
fn real_main(cli: Cli) -> Result<i32> {
    rig_rt::logging::init();
    match cli.command {
        Some(Command::Experiment(a)) => return experiment(*a).map(|()| 0),
        Some(Command::Test(a)) => return bench_test(a),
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
    let tuning = rig_rt::Tuning::resolve(
        cli.tuned && cli.cycle.mode == rig_rt::Mode::Realtime,
        cli.cpu,
        cli.spin_us,
        rig_rt::tuned_cpu(),
    );
    if let Some(note) = &tuning.note {
        eprintln!("target-rt: {note}");
    }
    if let Some(cpu) = tuning.cpu {
        // Before any other thread starts, so that they inherit the mask.
        if let Err(e) = rig_rt::keep_off_cpu(cpu) {
            eprintln!("target-rt: warning: {e}");
        }
    }
    if cli.print_params_md {
        print!("{}", target_rt::params::markdown());
        return Ok(0);
    }
    let http = cli.http.options(target_rt::http::DEFAULT_HTTP_ADDR)?;
    let url = cli.cycle.bus_url()?;
    let max_cycles = match (cli.cycles, cli.duration) {
        (Some(c), _) => Some(c),
        (None, Some(d)) => {
            if !(d.is_finite() && d > 0.0) {
                bail!("--duration must be a positive number of seconds, got {d}");
            }
            Some((d * 1e6 / cli.cycle.period_us as f64).round() as u64)
        }
        (None, None) => None,
    };
    let mut params = AppParams {
        period_s: cli.cycle.period_us as f64 * 1e-6,
        ..AppParams::default()
    };
    if cli.controller_fmu.is_some() && cli.controller.is_some() {
        bail!("--controller and --controller-fmu exclude each other");
    }
    let mut settings = Vec::new();
    if let Some(c) = &cli.controller {
        settings.push(format!("controller={c}"));
    }
    settings.extend(cli.set.iter().cloned());
    target_rt::params::apply_set(&mut params, &settings)?;
    if let Some(v) = cli.comm_cycle_period_us {
        params.safety.comm_cycle_period_us = v;
    }
    if let Some(path) = &cli.friction_model {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading friction model {}", path.display()))?;
        params.friction = rig_estimation::FrictionModel::from_json_str(&text)
            .with_context(|| format!("parsing friction model {}", path.display()))?;
    }
    let canopen = cli.canopen.setup()?;
    if let Some(d) = &canopen.drive_nodes {
        if d.len() < usize::from(cli.axes) {
            bail!(
                "--drive-nodes names {} node(s) for --axes {}",
                d.len(),
                cli.axes
            );
        }
    }
    let drives = canopen.drives(usize::from(cli.axes));
    if let Some((node, _)) = canopen
        .enable_step_us
        .iter()
        .find(|(n, _)| !drives.contains(n))
    {
        bail!("--enable-step-ms: node {node} is not one of the drives {drives:?}");
    }
    let sensor = canopen.sensor_node;
    let opts = target_rt::RunOptions {
        url,
        mode: cli.cycle.mode,
        period_us: cli.cycle.period_us,
        max_cycles,
        axes: usize::from(cli.axes),
        rt_priority: (cli.rt_priority > 0).then_some(cli.rt_priority),
        cpu: tuning.cpu,
        spin_us: tuning.spin_us,
        busy_poll_us: cli.busy_poll_us,
        capture: cli.capture.clone(),
        record: cli.record.clone(),
        params,
        controller_fmu: cli
            .controller_fmu
            .clone()
            .map(|fmu| target_rt::ControllerFmuOptions {
                fmu,
                mapping: cli.controller_mapping.clone(),
            }),
        canopen,
        param_schedule: match &cli.param_schedule {
            Some(p) => Some(
                std::fs::read_to_string(p)
                    .with_context(|| format!("reading the parameter schedule {}", p.display()))?,
            ),
            None => None,
        },
        hold_at: {
            let mut h = cli.hold_at_cycle.clone();
            h.sort_unstable();
            h.dedup();
            h
        },
    };
    if !opts.hold_at.is_empty() {
        if opts.mode != target_rt::runner::Mode::Lockstep {
            anyhow::bail!("--hold-at-cycle needs --mode lockstep");
        }
        target_rt::signals::install_hold_release().context("installing the SIGUSR1 handler")?;
    }
    // Checked before the run: a cycle whose frames do not fit the period cannot keep it.
    let c = &opts.canopen;
    let lengths = target_rt::busplan::PdoLengths {
        drive_rpdo: target_rt::master::drive_rpdo1(&c.drive_profile, c.mode).byte_len(),
        drive_tpdo: c.drive_profile.tpdo1.byte_len(),
        sensor_tpdo: c.sensor_profile.tpdo1.map_or(8, |m| m.byte_len()),
    };
    let plan = target_rt::busplan::BusPlan::for_cycle_with(
        &drives,
        sensor,
        lengths,
        cli.bitrate,
        cli.cycle.period_us,
    )?;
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
        // The reason's name (scripts and tests grep for it), then its message: codes in hex.
        let name = report
            .stop_reason
            .map(|r| format!("{r:?}"))
            .and_then(|d| d.split([' ', '{']).next().map(str::to_string))
            .unwrap_or_else(|| "None".into());
        eprintln!(
            "target-rt: run ended abnormally (exit {}): phase {:?}, reason {name}: {}",
            report.exit_code, report.final_phase, report.outcome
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
    println!(
        "  controller {}: step us p50 {:.1} p99 {:.1} max {:.1} ({} steps){}",
        r.controller.name,
        r.controller.step_us.p50,
        r.controller.step_us.p99,
        r.controller.step_us.max,
        r.controller.steps,
        r.controller
            .fault_message
            .as_deref()
            .map_or_else(String::new, |m| format!(", FAULT: {m}"))
    );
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
    if let Some(rec) = &r.record {
        for f in &rec.files {
            println!("  record: {f}");
        }
        println!("  record dropped: {}", rec.losses());
    }
    if let Some(p) = report_path {
        println!("  report: {}", p.display());
    }
}
