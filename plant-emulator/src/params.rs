//! The online-editable parameters of the plant: one typed schema ([`PlantParams`]) that drives
//! validation, `GET/PATCH /params`, `/openapi.json` and `--print-params-md`.
//!
//! Physics parameters apply to every axis alike. A validated snapshot is swapped in at a SYNC
//! boundary (before the physics advance of that SYNC) and applied by
//! [`crate::emulator::Emulator::apply_params`].

use rig_params::ParamEnum;
use rig_physics::{FrictionModelKind, LoadConfig, RigParams};

/// Most axes whose load the parameters hold.
pub const LOAD_AXES: usize = 3;

rig_params::param_enum! {
    /// The schema names of [`FrictionModelKind`].
    pub FrictionKindNames: FrictionModelKind { LuGre => "lugre", Static => "static", None => "none" }
}

rig_params::param_enum! {
    /// The schema names of [`LoadMode`].
    pub LoadModeNames: LoadMode { Cli => "cli", Mass => "mass" }
}

/// Names of [`FrictionModelKind`] in the schema.
pub const FRICTION_KINDS: &[&str] = FrictionKindNames::NAMES;
/// Names of [`LoadMode`] in the schema.
pub const LOAD_MODES: &[&str] = LoadModeNames::NAMES;

/// What acts on one axis' lever.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoadMode {
    /// The load given at start (`--load-x`/`--load-y` or `--config`), schedule included.
    Cli,
    /// A constant weight of `load_<axis>_mass_kg` on the rope (negative: the other rope).
    Mass,
}

/// Every parameter the plant exposes, in schema order. Applied to every axis.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantParams {
    /// Friction model kind.
    pub friction_kind: FrictionModelKind,
    /// Coulomb level for v > 0 (N·m).
    pub fc_pos_nm: f64,
    /// Coulomb magnitude for v < 0 (N·m).
    pub fc_neg_nm: f64,
    /// Static (breakaway) level for v > 0 (N·m).
    pub fs_pos_nm: f64,
    /// Static (breakaway) magnitude for v < 0 (N·m).
    pub fs_neg_nm: f64,
    /// Stribeck velocity (rad/s).
    pub vs_rad_s: f64,
    /// Viscous coefficient B (N·m·s/rad).
    pub b_nm_s_per_rad: f64,
    /// LuGre bristle stiffness σ0 (N·m/rad).
    pub sigma0_nm_per_rad: f64,
    /// LuGre bristle damping σ1 (N·m·s/rad).
    pub sigma1_nm_s_per_rad: f64,
    /// Motor torque constant Kt of the physics (N·m/A); the drives' own conversion is fixed.
    pub kt_nm_per_a: f64,
    /// Motor rotor inertia Jm (kg·m²).
    pub rotor_inertia_kgm2: f64,
    /// Extra joint-side inertia (kg·m²).
    pub extra_inertia_kgm2: f64,
    /// Current measurement noise (A rms).
    pub current_noise_std_a: f64,
    /// Force sensor noise (N rms).
    pub force_noise_std_n: f64,
    /// Force sensor tare bias (N).
    pub force_bias_n: f64,
    /// Force sensor low-pass cut-off (Hz); read-only while running (it reallocates the
    /// sensor's delay line).
    pub force_cutoff_hz: f64,
    /// Encoder counts per motor revolution; read-only while running.
    pub encoder_counts_per_rev: i64,
    /// Load mode per axis (x, y, z).
    pub load_mode: [LoadMode; LOAD_AXES],
    /// Constant weight per axis for [`LoadMode::Mass`] (kg).
    pub load_mass_kg: [f64; LOAD_AXES],
    /// Probability that a TPDO is not sent (bus impairment), from the seeded RNG.
    pub tpdo_drop_probability: f64,
    /// Fault injection (see [`crate::faults`]): COB-ID whose frames are dropped (0 = none).
    pub fault_drop_cob_id: i64,
    /// Probability of each drop of `fault_drop_cob_id`.
    pub fault_drop_probability: f64,
    /// COB-ID whose frames are delayed (0 = none).
    pub fault_delay_cob_id: i64,
    /// Delay of `fault_delay_cob_id` in SYNCs.
    pub fault_delay_syncs: i64,
    /// COB-ID whose frames are sent twice (0 = none).
    pub fault_duplicate_cob_id: i64,
    /// One-shot: a change to a non-zero value stalls the plant this long (ms).
    pub fault_stall_ms: f64,
    /// The force sensor holds its last value.
    pub fault_sensor_stuck: bool,
    /// Bias step on the force reading (N).
    pub fault_sensor_bias_n: f64,
    /// Extra force noise (N rms).
    pub fault_sensor_noise_std_n: f64,
    /// One-shot: a change to a non-zero value adds one spike of this size (N).
    pub fault_sensor_spike_n: f64,
    /// Encoder reading offset per axis (counts; a change is a jump by the difference).
    pub fault_encoder_offset_counts: [i64; LOAD_AXES],
    /// One-shot drive fault: node (0 = none) ...
    pub fault_drive_node: i64,
    /// ... and its EMCY code; fires when the pair changes to non-zero values.
    pub fault_drive_emcy_code: i64,
    /// The start-up loads, kept so that switching back to `cli` moves one in without
    /// allocating on the cycle. Not a schema entry.
    pub cli_loads: [LoadConfig; LOAD_AXES],
    /// The entries completed at start: a plant FMU's own parameters and the EDS nodes' inputs.
    pub ext: Extension,
}

/// The schema's entries known only at start (the `extend` clause): `fmu.<name>` of a plant
/// FMU (`--plant-fmu`, see [`crate::fmu_params`]) and `node.<id>.sto_low` of each `--node`
/// drive ([`install_nodes`]). `Copy`: a snapshot carries it without allocating.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Extension {
    /// A plant FMU's own parameters; empty otherwise.
    pub fmu: crate::fmu_params::FmuValues,
    /// Bit `id`: the STO input of EDS node `id` is held low (`node.<id>.sto_low`).
    pub sto_low: u128,
}

impl Extension {
    /// True if `node.<id>.sto_low` is set. RT-safe.
    pub fn sto_low(&self, id: u8) -> bool {
        id < 128 && self.sto_low & (1u128 << id) != 0
    }
}

static NODE_SPECS: std::sync::OnceLock<&'static [rig_params::ParamSpec]> =
    std::sync::OnceLock::new();

/// `node.<id>.sto_low` -> id, for an installed node.
fn sto_entry(name: &str) -> Option<u8> {
    let id: u8 = name
        .strip_prefix("node.")?
        .strip_suffix(".sto_low")?
        .parse()
        .ok()?;
    let installed = NODE_SPECS.get().copied().unwrap_or(&[]);
    installed.iter().any(|s| s.name == name).then_some(id)
}

/// Installs `node.<id>.sto_low` for each of `ids` (the `--node` drives). Call it before
/// anything reads [`PlantParams`]' schema (and before [`crate::fmu_params::install`]), once.
/// Not RT-safe (leaks the specs).
pub fn install_nodes(ids: &[u8]) -> Result<(), crate::fmu_params::InstallError> {
    let specs: Vec<rig_params::ParamSpec> = ids
        .iter()
        .map(|id| rig_params::ParamSpec {
            name: String::leak(format!("node.{id}.sto_low")),
            ty: rig_params::ParamType::Bool,
            unit: "",
            min: None,
            max: None,
            default: rig_params::ParamValue::Bool(false),
            description: String::leak(format!(
                "STO input of EDS node {id} held low: enable refused (SWITCH ON DISABLED), an enabled drive loses its torque at once and faults with its profile's STO EMCY (else 0x5400)"
            )),
            writable_while_running: true,
        })
        .collect();
    // Not by reading the schema (that would freeze the FMU's installation too).
    if SCHEMA_DONE.load(std::sync::atomic::Ordering::SeqCst) {
        return Err(crate::fmu_params::InstallError::TooLate);
    }
    NODE_SPECS
        .set(Vec::leak(specs))
        .map_err(|_| crate::fmu_params::InstallError::TooLate)
}

/// The schema has been completed (a later [`install_nodes`] is too late).
static SCHEMA_DONE: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// The `extend` completion: the FMU's entries, then the nodes'. Runs once.
fn combine_schema(base: &'static [rig_params::ParamSpec]) -> &'static [rig_params::ParamSpec] {
    SCHEMA_DONE.store(true, std::sync::atomic::Ordering::SeqCst);
    let with_fmu = crate::fmu_params::combine_schema(base);
    let nodes = *NODE_SPECS.get_or_init(|| &[]);
    if nodes.is_empty() {
        return with_fmu;
    }
    let mut v = with_fmu.to_vec();
    v.extend(nodes.iter().cloned());
    Vec::leak(v)
}

impl rig_params::ParamExtension for Extension {
    fn get_ext(&self, name: &str) -> Option<rig_params::ParamValue> {
        match sto_entry(name) {
            Some(id) => Some(rig_params::ParamValue::Bool(self.sto_low(id))),
            None => self.fmu.get_ext(name),
        }
    }

    fn set_ext(
        &mut self,
        name: &str,
        v: &rig_params::ParamValue,
    ) -> Result<(), rig_params::ParamError> {
        let Some(id) = sto_entry(name) else {
            return self.fmu.set_ext(name, v);
        };
        let rig_params::ParamValue::Bool(low) = v else {
            return Err(rig_params::ParamError::Rejected {
                name: name.into(),
                reason: "wrong value variant".into(),
            });
        };
        if *low {
            self.sto_low |= 1u128 << id;
        } else {
            self.sto_low &= !(1u128 << id);
        }
        Ok(())
    }
}

// The schema, `get` and `set`: one entry per parameter, in display order (see
// `rig_params::param_set!` and docs/design.md, "Adding a parameter"). Defaults are rig_physics'
// nominal values (a test checks them against `RigParams::default()`). `cli_loads` is no entry.
rig_params::param_set! {
    impl ParamSet for PlantParams {
        friction_kind: enum(FrictionKindNames) = "lugre", always,
            "Joint friction model of every axis: lugre (stiction, presliding, Stribeck), static curve, or none";
        fc_pos_nm: f64 [0.0, 50.0] "N·m" = 2.0, always,
            "Coulomb friction for positive velocity (Fc+)";
        fc_neg_nm: f64 [0.0, 50.0] "N·m" = 1.8, always,
            "Coulomb friction magnitude for negative velocity (Fc-)";
        fs_pos_nm: f64 [0.0, 50.0] "N·m" = 2.6, always,
            "Static (breakaway) friction for positive velocity (Fs+)";
        fs_neg_nm: f64 [0.0, 50.0] "N·m" = 2.6, always,
            "Static (breakaway) friction magnitude for negative velocity (Fs-)";
        vs_rad_s: f64 [1e-4, 10.0] "rad/s" = 0.05, always,
            "Stribeck velocity vs";
        b_nm_s_per_rad: f64 [0.0, 100.0] "N·m·s/rad" = 3.0, always,
            "Viscous friction B";
        sigma0_nm_per_rad: f64 [1.0, 1e7] "N·m/rad" = 1e5, always,
            "LuGre bristle stiffness sigma0 (integrator stability is checked)";
        sigma1_nm_s_per_rad: f64 [0.0, 1e5] "N·m·s/rad" = 300.0, always,
            "LuGre bristle damping sigma1 (integrator stability is checked)";
        kt_nm_per_a: f64 [0.01, 10.0] "N·m/A" = 0.32, always,
            "Motor torque constant Kt of the physics (a change is a drift: the drives keep converting torque with their own 0.32, the estimators keep their model)";
        rotor_inertia_kgm2: f64 [1e-6, 1e-2] "kg·m²" = 1.8e-4, always,
            "Motor rotor inertia Jm (joint inertia J = N² Jm + rocker + tray + extra)";
        extra_inertia_kgm2: f64 [0.0, 100.0] "kg·m²" = 0.0, always,
            "Extra joint-side inertia";
        current_noise_std_a: f64 [0.0, 1.0] "A" = 0.005, always,
            "Current measurement noise (rms)";
        force_noise_std_n: f64 [0.0, 50.0] "N" = 0.15, always,
            "Force sensor noise (rms)";
        force_bias_n: f64 [-100.0, 100.0] "N" = 0.3, always,
            "Force sensor tare bias";
        force_cutoff_hz: f64 [0.0, 5000.0] "Hz" = 200.0, stopped,
            "Force sensor bandwidth (first-order low-pass; 0 = none); set with --config";
        encoder_counts_per_rev: i64 [4.0, 16_777_216.0] "counts/rev" = 10_000, stopped,
            "Encoder resolution (motor side); set with --config";
        load_mode[0] as "load_x_mode": enum(LoadModeNames) = "cli", always,
            "Load of the X axis: cli (the --load-x load, schedule included) or mass (constant weight load_x_mass_kg)";
        load_mass_kg[0] as "load_x_mass_kg": f64 [-20.0, 20.0] "kg" = 0.0, always,
            "Constant weight on the X rope in mass mode (negative: the other rope)";
        load_mode[1] as "load_y_mode": enum(LoadModeNames) = "cli", always,
            "Load of the Y axis: cli (the --load-y load) or mass (constant weight load_y_mass_kg)";
        load_mass_kg[1] as "load_y_mass_kg": f64 [-20.0, 20.0] "kg" = 0.0, always,
            "Constant weight on the Y rope in mass mode";
        load_mode[2] as "load_z_mode": enum(LoadModeNames) = "cli", always,
            "Load of the Z axis (if present): cli or mass";
        load_mass_kg[2] as "load_z_mass_kg": f64 [-20.0, 20.0] "kg" = 0.0, always,
            "Constant weight on the Z rope in mass mode";
        tpdo_drop_probability: f64 [0.0, 1.0] "1" = 0.0, always,
            "Bus impairment: probability that the plant does not send a TPDO (seeded RNG)";
        fault_drop_cob_id: i64 [0.0, 2047.0] "" = 0, always,
            "Fault: COB-ID whose frames the plant does not send (0 = none)";
        fault_drop_probability: f64 [0.0, 1.0] "1" = 1.0, always,
            "Fault: probability of each drop of fault_drop_cob_id (1 = every frame; seeded RNG)";
        fault_delay_cob_id: i64 [0.0, 2047.0] "" = 0, always,
            "Fault: COB-ID whose frames are held and sent later, in order (0 = none)";
        fault_delay_syncs: i64 [0.0, 10_000.0] "SYNCs" = 0, always,
            "Fault: delay of fault_delay_cob_id (sent with the answers of the N-th SYNC after)";
        fault_duplicate_cob_id: i64 [0.0, 2047.0] "" = 0, always,
            "Fault: COB-ID whose frames are sent twice (0 = none)";
        fault_stall_ms: f64 [0.0, 600_000.0] "ms" = 0.0, always,
            "Fault, one-shot: a change to a non-zero value stalls the plant (answers nothing) this long from the SYNC it is applied at (lockstep: round(ms / period) SYNCs)";
        fault_sensor_stuck: bool = false, always, "Fault: the force sensor holds its last value";
        fault_sensor_bias_n: f64 [-1e4, 1e4] "N" = 0.0, always,
            "Fault: bias step on every force channel";
        fault_sensor_noise_std_n: f64 [0.0, 1e4] "N" = 0.0, always,
            "Fault: extra force noise (rms; seeded RNG)";
        fault_sensor_spike_n: f64 [-1e5, 1e5] "N" = 0.0, always,
            "Fault, one-shot: a change to a non-zero value adds it to the next SYNC's force sample";
        fault_encoder_offset_counts[0] as "fault_encoder_x_offset_counts": i64 [-1e9, 1e9] "counts" = 0, always,
            "Fault: offset of the X encoder reading (a change jumps it; the physics keeps its true angle)";
        fault_encoder_offset_counts[1] as "fault_encoder_y_offset_counts": i64 [-1e9, 1e9] "counts" = 0, always,
            "Fault: offset of the Y encoder reading";
        fault_encoder_offset_counts[2] as "fault_encoder_z_offset_counts": i64 [-1e9, 1e9] "counts" = 0, always,
            "Fault: offset of the Z encoder reading";
        fault_drive_node: i64 [0.0, 127.0] "" = 0, always,
            "Fault, one-shot with fault_drive_emcy_code: the drive node to fault (0 = none)";
        fault_drive_emcy_code: i64 [0.0, 65535.0] "" = 0, always,
            "Fault, one-shot: EMCY code of the drive fault; a change of the (node, code) pair to non-zero values faults the drive at the next SYNC";
    }
    extend ext with combine_schema;
}

impl Default for PlantParams {
    fn default() -> Self {
        Self::from_rig_params(&RigParams::default())
    }
}

impl PlantParams {
    /// The parameters in force for a rig built from `rig` (the first axis' values; the loads of
    /// every axis are kept as the `cli` loads). Not RT-safe (clones the loads).
    pub fn from_rig_params(rig: &RigParams) -> Self {
        let a = rig.axes.first().cloned().unwrap_or_default();
        let fr = a.axis.friction;
        let mut cli_loads: [LoadConfig; LOAD_AXES] = Default::default();
        for (slot, cfg) in cli_loads.iter_mut().zip(&rig.axes) {
            *slot = cfg.load.clone();
        }
        Self {
            friction_kind: fr.kind,
            fc_pos_nm: fr.fc_pos_nm,
            fc_neg_nm: fr.fc_neg_nm,
            fs_pos_nm: fr.fs_pos_nm,
            fs_neg_nm: fr.fs_neg_nm,
            vs_rad_s: fr.vs_rad_s,
            b_nm_s_per_rad: fr.b_nm_s_per_rad,
            sigma0_nm_per_rad: fr.sigma0_nm_per_rad,
            sigma1_nm_s_per_rad: fr.sigma1_nm_s_per_rad,
            kt_nm_per_a: a.axis.kt_nm_per_a,
            rotor_inertia_kgm2: a.axis.rotor_inertia_kgm2,
            extra_inertia_kgm2: a.axis.extra_inertia_kgm2,
            current_noise_std_a: a.current_sensor.noise_std_a,
            force_noise_std_n: a.force_sensor.noise_std_n,
            force_bias_n: a.force_sensor.bias_n,
            force_cutoff_hz: a.force_sensor.cutoff_hz,
            encoder_counts_per_rev: i64::from(a.encoder.counts_per_rev),
            load_mode: [LoadMode::Cli; LOAD_AXES],
            load_mass_kg: [0.0; LOAD_AXES],
            tpdo_drop_probability: 0.0,
            fault_drop_cob_id: 0,
            fault_drop_probability: 1.0,
            fault_delay_cob_id: 0,
            fault_delay_syncs: 0,
            fault_duplicate_cob_id: 0,
            fault_stall_ms: 0.0,
            fault_sensor_stuck: false,
            fault_sensor_bias_n: 0.0,
            fault_sensor_noise_std_n: 0.0,
            fault_sensor_spike_n: 0.0,
            fault_encoder_offset_counts: [0; LOAD_AXES],
            fault_drive_node: 0,
            fault_drive_emcy_code: 0,
            cli_loads,
            ext: Extension::default(),
        }
    }

    /// The fault-injection entries as the fault engine takes them (values clamped to their
    /// schema ranges). RT-safe.
    pub fn online_faults(&self) -> crate::faults::OnlineFaults {
        let cob = |v: i64| v.clamp(0, 0x7FF) as u16;
        let mut enc = [0i32; crate::faults::AXES];
        for (e, v) in enc.iter_mut().zip(self.fault_encoder_offset_counts) {
            *e = v.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32;
        }
        crate::faults::OnlineFaults {
            tpdo_drop_probability: self.tpdo_drop_probability.clamp(0.0, 1.0),
            drop_cob_id: cob(self.fault_drop_cob_id),
            drop_probability: self.fault_drop_probability.clamp(0.0, 1.0),
            delay_cob_id: cob(self.fault_delay_cob_id),
            delay_syncs: self.fault_delay_syncs.clamp(0, 10_000) as u32,
            duplicate_cob_id: cob(self.fault_duplicate_cob_id),
            sensor_stuck: self.fault_sensor_stuck,
            sensor_bias_n: self.fault_sensor_bias_n,
            sensor_noise_std_n: self.fault_sensor_noise_std_n.max(0.0),
            encoder_offset_counts: enc,
            stall_ms: self.fault_stall_ms.max(0.0),
            sensor_spike_n: self.fault_sensor_spike_n,
            drive_fault_node: self.fault_drive_node.clamp(0, 127) as u8,
            drive_fault_emcy: self.fault_drive_emcy_code.clamp(0, 0xFFFF) as u16,
        }
    }

    /// The entries that only the native rig takes, as numbers (a hosted plant compares them
    /// with the ones it started with). RT-safe.
    pub fn native_physics(&self) -> [f64; 20] {
        let kind = FRICTION_KINDS
            .iter()
            .position(|k| *k == FrictionKindNames::name(self.friction_kind))
            .unwrap_or(0) as f64;
        let mode = |m: LoadMode| f64::from(u8::from(m == LoadMode::Mass));
        [
            kind,
            self.fc_pos_nm,
            self.fc_neg_nm,
            self.fs_pos_nm,
            self.fs_neg_nm,
            self.vs_rad_s,
            self.b_nm_s_per_rad,
            self.sigma0_nm_per_rad,
            self.sigma1_nm_s_per_rad,
            self.rotor_inertia_kgm2,
            self.extra_inertia_kgm2,
            self.current_noise_std_a,
            self.force_noise_std_n,
            self.force_bias_n,
            mode(self.load_mode[0]),
            self.load_mass_kg[0],
            mode(self.load_mode[1]),
            self.load_mass_kg[1],
            mode(self.load_mode[2]),
            self.load_mass_kg[2],
        ]
    }

    /// The friction these parameters select, keeping `base`'s other fields. RT-safe.
    pub fn friction(&self, base: rig_physics::FrictionParams) -> rig_physics::FrictionParams {
        rig_physics::FrictionParams {
            kind: self.friction_kind,
            fc_pos_nm: self.fc_pos_nm,
            fc_neg_nm: self.fc_neg_nm,
            fs_pos_nm: self.fs_pos_nm,
            fs_neg_nm: self.fs_neg_nm,
            vs_rad_s: self.vs_rad_s,
            b_nm_s_per_rad: self.b_nm_s_per_rad,
            sigma0_nm_per_rad: self.sigma0_nm_per_rad,
            sigma1_nm_s_per_rad: self.sigma1_nm_s_per_rad,
            ..base
        }
    }
}

/// The markdown parameter table (`--print-params-md`).
pub fn markdown() -> String {
    rig_params::markdown_table::<PlantParams>()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rig_params::{ParamSet, ParamValue};
    use serde_json::json;

    #[test]
    fn schema_is_consistent_with_the_physics_defaults() {
        rig_params::check_schema_consistency(PlantParams::default()).unwrap();
    }

    #[test]
    fn internal_fields_and_wrong_types_are_refused() {
        let mut p = PlantParams::default();
        assert!(p.get("cli_loads").is_none());
        assert!(p.set("fc_pos_nm", &ParamValue::Bool(false)).is_err());
    }

    #[test]
    fn batches_validate_and_keep_the_cli_loads() {
        let mut rig = RigParams::default();
        rig.axes[0].load = crate::load_spec::parse_load("paper").unwrap();
        let p = PlantParams::from_rig_params(&rig);
        let b = json!({"load_x_mode": "mass", "load_x_mass_kg": 1.5, "tpdo_drop_probability": 0.1});
        let n = rig_params::apply_batch(&p, b.as_object().unwrap(), true).unwrap();
        assert_eq!(n.load_mode[0], LoadMode::Mass);
        assert_eq!(n.load_mass_kg[0], 1.5);
        assert_eq!(n.cli_loads[0], rig.axes[0].load);
        let bad = json!({"encoder_counts_per_rev": 4096, "tpdo_drop_probability": 2, "load_y_mode": "rope"});
        let e = rig_params::apply_batch(&p, bad.as_object().unwrap(), true).unwrap_err();
        let mut kinds: Vec<_> = e.errors.iter().map(|e| e.kind()).collect();
        kinds.sort_unstable();
        assert_eq!(
            kinds,
            ["not_in_enum", "out_of_range", "read_only_while_running"]
        );
    }
}

#[cfg(test)]
mod docs_tests {
    /// docs/parameters.md carries this process's generated table (regenerate with
    /// `--print-params-md` when the schema changes).
    #[test]
    fn docs_parameters_md_has_the_current_table() {
        let doc = include_str!("../../docs/parameters.md");
        let table = super::markdown();
        assert!(
            doc.contains(table.trim()),
            "docs/parameters.md is out of date: paste the output of --print-params-md"
        );
    }
}
