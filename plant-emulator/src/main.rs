//! `plant-emulator`: the emulated rig on a CAN bus.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::Parser;
use plant_emulator::drive::{drive_od, DriveParams};
use plant_emulator::emulator::Emulator;
use plant_emulator::load_spec::{parse_load, LOAD_SPEC_FORMS};
use plant_emulator::runner::{run_loop, truth_header_with_nodes, LoopConfig, Mode};
use rig_can::CanBus as _;
use rig_physics::{Rig, RigParams};
use rig_rt::Micros;

/// The emulated EULRR rig: CiA 402 drives and a force sensor on a CAN bus, with ground truth.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Cli {
    #[command(flatten)]
    cycle: rig_rt::CycleArgs,
    /// Seed of all measurement noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Number of axes (X, Y, Z).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u8).range(1..=3))]
    axes: u8,
    /// Rig parameters as JSON (a RigParams document); --axes and --seed override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Load on the X axis.
    #[arg(long, default_value = "none", help = format!("Load on the X axis: {LOAD_SPEC_FORMS}"))]
    load_x: String,
    /// Load on the Y axis.
    #[arg(long, default_value = "none", help = format!("Load on the Y axis: {LOAD_SPEC_FORMS}"))]
    load_y: String,
    /// Write the ground truth of every SYNC (CSV) here.
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Record the truth and the bus (signals, CAN frames, events) to FILE, the format from
    /// its extension: .mcap, .mf4, .log (candump -L), .asc (repeatable; docs/recording.md).
    #[arg(long = "record", value_name = "FILE")]
    record: Vec<PathBuf>,
    /// Exit after this many seconds without a frame.
    #[arg(long)]
    idle_exit_s: Option<f64>,
    /// Lockstep: a master silent this long (wall time, ms) after its first SYNC is lost; the
    /// drives apply their 0x6007 reaction and the plant free-runs on the wall clock until
    /// SYNCs return. 0 disables it.
    #[arg(long, default_value_t = LoopConfig::DEFAULT_MASTER_TIMEOUT.as_millis() as u64)]
    master_timeout_ms: u64,
    /// Lockstep: after a master timeout free-run at most this many seconds of plant time,
    /// then wait for the master (what `target-rt test` uses so that a silence's truth is the
    /// same whatever its wall-clock length). Default: free-run until SYNCs return.
    #[arg(long, value_name = "S")]
    free_run_max_s: Option<f64>,
    /// Lockstep: do not send the end-of-answer marker after each SYNC's answer (behave like a
    /// plant that predates it; target-rt then waits for the whole answer or its timeout).
    #[arg(long)]
    no_answer_marker: bool,
    /// Fault scenario (JSON, see docs/safety.md "Fault injection"): time-stamped drops,
    /// delays, duplicates, stalls, sensor, encoder and drive faults; applied at exact SYNC
    /// indices in lockstep, at plant time in realtime. A bad file is refused at start.
    #[arg(long, value_name = "FILE.json")]
    faults: Option<PathBuf>,
    /// A node built from a vendor's EDS or DCF: `ID=FILE.eds[,profile=QUIRKS.json]` (repeatable; id 1..=127, not
    /// one of the built-in nodes). Its whole object dictionary is served over SDO; see
    /// docs/canopen.md "Emulating your own drive" for what is modelled.
    #[arg(long = "node", value_name = "ID=FILE.eds[,profile=QUIRKS.json]")]
    nodes: Vec<String>,
    /// Run without the force sensor node.
    #[arg(long)]
    no_sensor: bool,
    /// SCHED_FIFO priority of the bus loop in realtime mode (needs root or CAP_SYS_NICE); 0 = none.
    #[arg(long, default_value_t = 70)]
    rt_priority: i32,
    /// Pin the bus loop to this CPU (realtime) and keep the rest of the process (HTTP, truth
    /// writer) off it.
    #[arg(long)]
    cpu: Option<usize>,
    /// Realtime timing as tests/bench/timing.sh measures it: with two or more CPUs, the bus
    /// loop on the last CPU this process may use (the rest of the process off it), beside
    /// target-rt --tuned's cycle at a lower SCHED_FIFO priority. An explicit --cpu wins.
    #[arg(long)]
    tuned: bool,
    /// Lockstep: poll the bus without sleeping for up to this many us before blocking, so
    /// that the master's next SYNC costs no sleep and wake-up (busy CPU; 0 = always block).
    #[arg(long, default_value_t = 50)]
    busy_poll_us: u64,
    /// Write the drive's and the sensor's EDS files into this folder and exit.
    #[arg(long)]
    write_eds: Option<PathBuf>,
    /// Write a DBC of the rig's CAN traffic (PDOs of every node, SYNC, EMCY, heartbeats, NMT;
    /// generated from rig-profile's layouts) to this file and exit.
    #[arg(long, value_name = "FILE")]
    write_dbc: Option<PathBuf>,
    #[command(flatten)]
    http: rig_http::HttpArgs,
    /// Print the online parameters as a markdown table and exit.
    #[arg(long)]
    print_params_md: bool,
    /// Print the drive's and the sensor's object dictionaries as markdown tables and exit.
    #[arg(long)]
    print_od_md: bool,
    /// Run an FMI 3.0 or 2.0 co-simulation FMU as the mechanics instead of the native rig;
    /// the drives, encoders, sensor models and the CAN side stay the emulator's.
    #[arg(long, value_name = "FILE.fmu")]
    plant_fmu: Option<PathBuf>,
    /// Mapping of the FMU's variables to the axes (JSON, see docs/fmu.md) [default: the mapping
    /// of our own rig_plant.fmu].
    #[arg(long, value_name = "FILE.json", requires = "plant_fmu")]
    fmu_mapping: Option<PathBuf>,
    /// Set an online parameter before the start: NAME=VALUE (repeatable; a value that is not
    /// JSON is a string), validated by the schema as a stopped-time edit. A plant FMU's fixed
    /// parameters (`fmu.<name>`) are set this way, before its initialization.
    #[arg(long = "set", value_name = "NAME=VALUE")]
    set: Vec<String>,
}

/// An emulator whose mechanics come from an FMU.
#[cfg(feature = "fmu")]
fn fmu_emulator(
    fmu: &std::path::Path,
    mapping: Option<&std::path::Path>,
    seed: u64,
    drive_params: &[DriveParams],
    with_sensor: bool,
    fmu_values: &[f64],
) -> Result<Emulator> {
    let mut mapping = read_mapping(mapping)?;
    mapping.seed = seed;
    let plant = rig_fmu_host::FmuPlant::load_with(fmu, &mapping, fmu_values)
        .with_context(|| format!("loading the plant FMU {}", fmu.display()))?;
    eprintln!(
        "plant-emulator: mechanics from {} (FMI {})",
        fmu.display(),
        plant.fmi_version()
    );
    for axis in plant.axes_without_brake() {
        eprintln!(
            "plant-emulator: warning: axis {axis} has no brake input in the FMU mapping: a \
             disabled axis is not held"
        );
    }
    Emulator::new(Box::new(plant), drive_params, with_sensor).context("building the CANopen nodes")
}

#[cfg(feature = "fmu")]
fn read_mapping(mapping: Option<&std::path::Path>) -> Result<rig_fmu_host::FmuMapping> {
    Ok(match mapping {
        Some(m) => rig_fmu_host::FmuMapping::from_file(m)
            .with_context(|| format!("reading the FMU mapping {}", m.display()))?,
        None => rig_fmu_host::FmuMapping::rig_plant(),
    })
}

/// `--plant-fmu`: its parameters join the schema as `fmu.<name>` (before anything reads
/// the schema), and the mapping's `parameters` become their values at start.
#[cfg(feature = "fmu")]
fn install_fmu_params(cli: &Cli) -> Result<Vec<String>> {
    let Some(fmu) = &cli.plant_fmu else {
        return Ok(Vec::new());
    };
    let found = rig_fmu_host::read_parameters(fmu)
        .with_context(|| format!("reading the parameters of {}", fmu.display()))?;
    if !found.skipped.is_empty() {
        let names: Vec<String> = found
            .skipped
            .iter()
            .map(|(n, why)| format!("{n} ({why})"))
            .collect();
        eprintln!(
            "plant-emulator: warning: plant FMU parameters not online: {}",
            names.join(", ")
        );
    }
    let names = rig_fmu_host::online_names(&found.params);
    plant_emulator::fmu_params::install(
        &plant_emulator::fmu_params::from_fmu(&found.params),
        &names,
    )?;
    Ok(found.params.into_iter().map(|p| p.name).collect())
}

#[cfg(not(feature = "fmu"))]
fn install_fmu_params(_cli: &Cli) -> Result<Vec<String>> {
    Ok(Vec::new())
}

/// The mapping's `parameters` as the start values of the `fmu.*` entries they name.
#[cfg(feature = "fmu")]
fn mapping_into_params(
    cli: &Cli,
    variables: &[String],
    initial: &mut plant_emulator::params::PlantParams,
) -> Result<()> {
    if cli.plant_fmu.is_none() {
        return Ok(());
    }
    let mapping = read_mapping(cli.fmu_mapping.as_deref())?;
    for (name, &v) in &mapping.parameters {
        if let Some(i) = variables.iter().position(|n| n == name) {
            initial.ext.fmu.set_raw(i, v);
        }
    }
    Ok(())
}

#[cfg(not(feature = "fmu"))]
fn mapping_into_params(
    _cli: &Cli,
    _variables: &[String],
    _initial: &mut plant_emulator::params::PlantParams,
) -> Result<()> {
    Ok(())
}

/// `--set NAME=VALUE ...` applied to `p` as one stopped-time batch.
fn apply_set(p: &mut plant_emulator::params::PlantParams, settings: &[String]) -> Result<()> {
    if settings.is_empty() {
        return Ok(());
    }
    let mut batch = serde_json::Map::new();
    for kv in settings {
        let Some((name, value)) = kv.split_once('=') else {
            bail!("--set {kv}: expected NAME=VALUE");
        };
        let v = serde_json::from_str(value)
            .unwrap_or_else(|_| serde_json::Value::String(value.to_string()));
        batch.insert(name.trim().to_string(), v);
    }
    let next = rig_params::apply_batch(p, &batch, false).map_err(|e| {
        anyhow::anyhow!(
            "--set: {}",
            e.errors
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join("; ")
        )
    })?;
    *p = next;
    Ok(())
}

/// Without the `fmu` feature: a clear error instead of a silent native plant.
#[cfg(not(feature = "fmu"))]
fn fmu_emulator(
    fmu: &std::path::Path,
    _mapping: Option<&std::path::Path>,
    _seed: u64,
    _drive_params: &[DriveParams],
    _with_sensor: bool,
    _fmu_values: &[f64],
) -> Result<Emulator> {
    bail!(
        "--plant-fmu {}: this plant-emulator was built without FMU support; rebuild with \
         `cargo build -p plant-emulator --features fmu` (needs libclang-dev)",
        fmu.display()
    )
}

/// `ID=FILE.eds[,profile=QUIRKS.json]` into a node.
fn parse_node_spec(spec: &str) -> Result<plant_emulator::eds_node::EdsNode> {
    let (id, rest) = spec
        .split_once('=')
        .with_context(|| format!("--node {spec}: expected ID=FILE.eds"))?;
    let id = id.trim();
    let id: u8 = match id.strip_prefix("0x").or_else(|| id.strip_prefix("0X")) {
        Some(h) => u8::from_str_radix(h, 16).ok(),
        None => id.parse().ok(),
    }
    .with_context(|| format!("--node {spec}: bad node id"))?;
    let id = rig_canopen::NodeId::new(id).with_context(|| format!("--node {spec}"))?;
    let mut parts = rest.split(',');
    let file = parts.next().unwrap_or("");
    let mut profile = None;
    for extra in parts {
        match extra.split_once('=') {
            Some(("profile", p)) if profile.is_none() => profile = Some(p),
            _ => bail!("--node {spec}: {extra:?}: expected profile=QUIRKS.json (once)"),
        }
    }
    let node = plant_emulator::eds_node::EdsNode::from_file(id, std::path::Path::new(file))
        .with_context(|| format!("--node {spec}"))?;
    match profile {
        Some(p) => node
            .with_quirks_file(std::path::Path::new(p))
            .with_context(|| format!("--node {spec}")),
        None => Ok(node),
    }
}

fn main() {
    if let Err(e) = real_main() {
        eprintln!("plant-emulator: error: {e:#}");
        std::process::exit(1);
    }
}

fn real_main() -> Result<()> {
    let cli = Cli::parse();
    rig_rt::logging::init();
    // Before anything reads the parameter schema: the drives' `node.<id>.sto_low`, then the
    // FMU's entries (its installation reads the schema).
    let eds_nodes = cli
        .nodes
        .iter()
        .map(|spec| parse_node_spec(spec).map(|n| (spec, n)))
        .collect::<Result<Vec<_>>>()?;
    let drive_ids: Vec<u8> = eds_nodes
        .iter()
        .filter(|(_, n)| n.axis().is_some())
        .map(|(_, n)| n.core.id().get())
        .collect();
    plant_emulator::params::install_nodes(&drive_ids)?;
    let fmu_variables = install_fmu_params(&cli)?;
    if cli.print_od_md {
        print!("{}", plant_emulator::od_doc::od_tables_markdown()?);
        return Ok(());
    }
    if let Some(dir) = &cli.write_eds {
        return write_eds(dir);
    }
    if let Some(path) = &cli.write_dbc {
        return write_dbc(path);
    }
    let tuning = rig_rt::Tuning::resolve(
        cli.tuned && cli.cycle.mode == Mode::Realtime,
        cli.cpu,
        Some(0),
        rig_rt::tuned_cpu(),
    );
    if let Some(note) = &tuning.note {
        eprintln!("plant-emulator: {}", note.replace(", spin tail 0 us", ""));
    }
    let cpu = tuning.cpu;
    if let Some(cpu) = cpu {
        // Before any other thread starts, so that they inherit the mask; the bus loop (this
        // thread) pins itself to `cpu` later.
        if let Err(e) = rig_rt::keep_off_cpu(cpu) {
            eprintln!("plant-emulator: warning: {e}");
        }
    }
    if cli.print_params_md {
        print!("{}", plant_emulator::params::markdown());
        return Ok(());
    }
    let http = cli.http.options(plant_emulator::http::DEFAULT_HTTP_ADDR)?;
    let url = cli.cycle.bus_url()?;
    let mut params = match &cli.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            serde_json::from_str::<RigParams>(&text)
                .with_context(|| format!("parsing rig parameters {}", path.display()))?
        }
        None => RigParams::default(),
    };
    params.seed = cli.seed;
    let axes = usize::from(cli.axes);
    if params.axes.len() < axes {
        let names = ["X", "Y", "Z"];
        while params.axes.len() < axes {
            params
                .axes
                .push(rig_physics::AxisConfig::named(names[params.axes.len()]));
        }
    }
    params.axes.truncate(axes);
    for (i, spec) in [&cli.load_x, &cli.load_y].iter().enumerate() {
        if i < params.axes.len() && spec.as_str() != "none" {
            params.axes[i].load = parse_load(spec).map_err(anyhow::Error::msg)?;
        }
    }
    let drive_params = DriveParams::for_rig(&params);
    let mut initial = plant_emulator::params::PlantParams::from_rig_params(&params);
    mapping_into_params(&cli, &fmu_variables, &mut initial)?;
    apply_set(&mut initial, &cli.set)?;
    let mut emu = match &cli.plant_fmu {
        Some(fmu) => fmu_emulator(
            fmu,
            cli.fmu_mapping.as_deref(),
            cli.seed,
            &drive_params,
            !cli.no_sensor,
            initial.ext.fmu.as_slice(),
        )?,
        None => {
            let rig = Rig::new(params.clone()).context("invalid rig parameters")?;
            Emulator::with_rig(rig, &drive_params, !cli.no_sensor)
                .context("building the CANopen nodes")?
        }
    };
    for (spec, node) in eds_nodes {
        emu.add_eds_node(node)
            .with_context(|| format!("--node {spec}"))?;
    }
    if !cli.set.is_empty() {
        // Without the HTTP side nothing else applies them. A copy: a switch to a `mass`
        // load takes the start-up load out of the snapshot, which the HTTP side still needs.
        emu.apply_params(&mut initial.clone()).context("--set")?;
    }
    emu.seed_impairments(cli.seed);
    if let Some(path) = &cli.faults {
        let lockstep_period =
            (cli.cycle.mode == Mode::Lockstep).then_some(Micros(cli.cycle.period_us).as_secs_f64());
        let scenario = plant_emulator::faults::FaultScenario::from_file(path)
            .map_err(|e| anyhow::anyhow!("--faults {e}"))?;
        let n = scenario.entries.len();
        emu.set_fault_scenario(scenario, lockstep_period)
            .map_err(|e| anyhow::anyhow!("--faults {}: {e}", path.display()))?;
        eprintln!(
            "plant-emulator: fault scenario {} ({n} entries)",
            path.display()
        );
    }
    let bus = rig_can::url::open_bus(&url).with_context(|| format!("opening bus {url}"))?;
    let axis_names = ["x", "y", "z"];
    let header = truth_header_with_nodes(&axis_names[..axes], &emu.eds_truth_nodes());
    let record = record_options(&cli, &header, &bus.describe());
    let mut capture = rig_record::start_capture(cli.truth.as_deref(), &record, 1 << 16)
        .context("creating the truth / record files")?;
    let mut bus = capture.tap_bus(bus);
    let mut sink = capture.sink.take();
    if cli.cycle.mode == Mode::Lockstep {
        bus.set_busy_poll(std::time::Duration::from_micros(cli.busy_poll_us));
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("installing signal handlers")?;
    }
    let idle_exit = match cli.idle_exit_s {
        Some(s) if !(s.is_finite() && s > 0.0) => bail!("--idle-exit-s must be positive"),
        Some(s) => Some(Duration::from_secs_f64(s)),
        None => None,
    };
    let cfg = LoopConfig {
        timing: cli.cycle.timing(),
        idle_exit,
        master_timeout: (cli.master_timeout_ms > 0)
            .then(|| Duration::from_millis(cli.master_timeout_ms)),
        free_run_max_s: match cli.free_run_max_s {
            Some(s) if !(s.is_finite() && s >= 0.0) => {
                bail!("--free-run-max-s must be a non-negative number")
            }
            s => s,
        },
        answer_end_marker: !cli.no_answer_marker,
    };
    eprintln!(
        "plant-emulator: {} axes on {} ({:?}), nodes {:?}{}",
        axes,
        bus.describe(),
        cli.cycle.mode,
        &rig_profile::DRIVE_NODES[..axes],
        if cli.no_sensor {
            ""
        } else {
            " + force sensor 0x10"
        }
    );
    // Before the RT setup below: threads inherit the creating thread's scheduling policy.
    let (server, mut link) = match &http {
        Some(h) => {
            let (server, link) =
                plant_emulator::http::start(h, initial, &axis_names[..axes], cli.cycle.mode)?;
            (server, Some(link))
        }
        None => (None, None),
    };
    if cli.cycle.mode == Mode::Realtime && cli.rt_priority > 0 {
        let rt = rig_rt::setup_current_thread(Some(cli.rt_priority), true, cpu);
        for note in &rt.notes {
            eprintln!("plant-emulator: {note}");
        }
    }
    let stats = run_loop(
        &mut bus,
        &mut emu,
        &cfg,
        &stop,
        sink.as_mut(),
        link.as_mut(),
    );
    if let Some(s) = server {
        s.shutdown();
    }
    drop(sink);
    let captured = capture.finish().context("finishing the truth capture")?;
    if let Some(s) = captured.csv {
        eprintln!(
            "plant-emulator: truth {} ({} rows, {} dropped)",
            s.path.display(),
            s.rows,
            s.dropped
        );
    }
    if let Some(r) = captured.record {
        print_record(&r);
    }
    let es = emu.stats();
    eprintln!(
        "plant-emulator: {} SYNCs, {} frames in, {} malformed, bus tx {} rx {} rejected {}, {:.2} s",
        es.syncs, es.frames_in, es.malformed_frames, stats.bus.tx_frames, stats.bus.rx_frames, stats.bus.rx_rejected, stats.wall_time_s
    );
    Ok(())
}

// Units of the truth columns (`<axis>.<signal>`): in rig-record, which labels a run's MCAP
// (target-rt test) with them too.
use rig_record::run_mcap::PLANT_TRUTH_UNITS as TRUTH_UNITS;

fn record_options(cli: &Cli, header: &[String], bus: &str) -> rig_record::RecordOptions {
    let mut metadata = std::collections::BTreeMap::new();
    metadata.insert("process".into(), "plant-emulator".into());
    metadata.insert("version".into(), env!("CARGO_PKG_VERSION").into());
    metadata.insert(
        "mode".into(),
        format!("{:?}", cli.cycle.mode).to_lowercase(),
    );
    metadata.insert("period_us".into(), cli.cycle.period_us.to_string());
    metadata.insert("axes".into(), cli.axes.to_string());
    metadata.insert("seed".into(), cli.seed.to_string());
    metadata.insert("bus".into(), bus.to_string());
    if let Some(c) = &cli.config {
        metadata.insert("config".into(), c.display().to_string());
    }
    if let Some(f) = &cli.faults {
        metadata.insert("faults".into(), f.display().to_string());
    }
    rig_record::RecordOptions {
        files: cli.record.clone(),
        source: "plant".into(),
        header: header.to_vec(),
        units: rig_record::units_for(header, &TRUTH_UNITS),
        metadata,
        lockstep_period_ns: (cli.cycle.mode == Mode::Lockstep)
            .then(|| Micros(cli.cycle.period_us).to_nanos().get()),
        iface: "can0".into(),
        frame_capacity: 1 << 16,
    }
}

fn print_record(r: &rig_record::RecordReport) {
    for f in &r.files {
        eprintln!("plant-emulator: record {f}");
    }
    eprintln!("plant-emulator: record dropped {}", r.losses());
}

fn write_eds(dir: &std::path::Path) -> Result<()> {
    use rig_canopen::eds::{write_eds, write_eds_node_relative, Commissioning, EdsInfo};
    use rig_canopen::od::ObjectDictionary;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let write = |name: &str, text: String| -> Result<()> {
        let path = dir.join(name);
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
        println!("{}", path.display());
        Ok(())
    };
    let commissioning = |node: u8, name: &str| Commissioning {
        node_id: node,
        node_name: name.into(),
        baudrate_kbit: 1000,
        net_number: 0,
        network_name: "EULRR rig".into(),
    };
    // The drive: one EDS for every drive node, its node-relative defaults (PDO and EMCY COB-IDs,
    // ...) as $NODEID+x, found by comparing the dictionaries built for nodes 1..3; then one
    // concrete file per node, with [DeviceComissioning] naming it.
    let drives: Vec<(u8, ObjectDictionary)> = rig_profile::DRIVE_NODES
        .iter()
        .map(|&n| {
            Ok((
                n,
                drive_od(rig_canopen::NodeId::new(n)?, &DriveParams::default())?,
            ))
        })
        .collect::<Result<_>>()?;
    let refs: Vec<(u8, &ObjectDictionary)> = drives.iter().map(|(n, od)| (*n, od)).collect();
    let drive_info = |file_name: String, commissioning: Option<Commissioning>| EdsInfo {
        file_name,
        description: "EULRR emulated CiA 402 servo drive".into(),
        product_name: "EULRR emulated servo drive".into(),
        commissioning,
        ..Default::default()
    };
    let text = write_eds_node_relative(&refs, &drive_info("eulrr-drive.eds".into(), None))?;
    write("eulrr-drive.eds", text)?;
    for (axis, (n, od)) in ["X", "Y", "Z"].iter().zip(&drives) {
        let name = format!("eulrr-drive-node{n}.eds");
        let c = commissioning(*n, &format!("{axis}-axis drive"));
        write(&name, write_eds(od, &drive_info(name.clone(), Some(c))))?;
    }
    // The sensor: the same, from its own id and a second one (only to tell which defaults are
    // node-relative).
    let sensor_node = rig_profile::NODE_FORCE_SENSOR;
    let sensors: Vec<(u8, ObjectDictionary)> = [sensor_node, sensor_node + 1]
        .iter()
        .map(|&n| {
            let od = plant_emulator::sensor::sensor_od(rig_canopen::NodeId::new(n)?)?;
            Ok((n, od))
        })
        .collect::<Result<_>>()?;
    let refs: Vec<(u8, &ObjectDictionary)> = sensors.iter().map(|(n, od)| (*n, od)).collect();
    let sensor_info = |file_name: String, commissioning: Option<Commissioning>| EdsInfo {
        file_name,
        description: "EULRR emulated force sensor".into(),
        product_name: "EULRR emulated force sensor".into(),
        commissioning,
        ..Default::default()
    };
    let text = write_eds_node_relative(&refs, &sensor_info("eulrr-force-sensor.eds".into(), None))?;
    write("eulrr-force-sensor.eds", text)?;
    let name = format!("eulrr-force-sensor-node{sensor_node}.eds");
    let c = commissioning(sensor_node, "force sensor");
    write(
        &name,
        write_eds(&sensors[0].1, &sensor_info(name.clone(), Some(c))),
    )?;
    Ok(())
}

fn write_dbc(path: &std::path::Path) -> Result<()> {
    let text = rig_profile::dbc::write_dbc(&rig_profile::dbc::DbcOptions::default());
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    println!("{}", path.display());
    Ok(())
}
