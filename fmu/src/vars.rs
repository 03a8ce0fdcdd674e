//! The FMU's variables: one table that drives the model description, the value array, the
//! range checks and the rule of when a variable may be set.
//!
//! Layout of the value array (value reference = index + 1; VR 0 is `time`):
//! index 0 is the global `substep`, then the first [`PER_AXIS_V1`] entries of [`AXIS_VARS`]
//! per axis (axis [`AXIS_NAMES`]\[0\] first: the layout of version 1 of the FMU, so those
//! value references did not move), then the remaining entries (the brake, added in version
//! 2) per axis. See [`index`]. Boolean variables are stored as 0.0 / 1.0.

use rig_physics::{AxisConfig, AxisTruth};

/// Axes of the exported rig (the default two-axis rig of `RigParams::default()`).
pub const AXIS_NAMES: [&str; 2] = ["X", "Y"];

/// Number of axes.
pub const AXES: usize = AXIS_NAMES.len();

/// Number of global variables before the per-axis blocks.
pub const GLOBALS: usize = 1;

/// Number of variables per axis.
pub const PER_AXIS: usize = AXIS_VARS.len();

/// Variables per axis of version 1 (before the brake): the first block of the layout.
pub const PER_AXIS_V1: usize = 19;

/// Variables per axis added in version 2 (the brake): the second block of the layout.
pub const PER_AXIS_V2: usize = PER_AXIS - PER_AXIS_V1;

/// Total number of variables (without `time`).
pub const N_VARS: usize = GLOBALS + AXES * PER_AXIS;

/// Index of the global `substep` variable.
pub const SUBSTEP: usize = 0;

/// Physical quantity of a variable: becomes its FMI `declaredType` (with unit).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantity {
    /// Electric current \[A\].
    Current,
    /// Force \[N\].
    Force,
    /// Torque \[N.m\].
    Torque,
    /// Angle \[rad\].
    Angle,
    /// Angular velocity \[rad/s\].
    AngularVelocity,
    /// Angular acceleration \[rad/s2\].
    AngularAcceleration,
    /// Moment of inertia \[kg.m2\].
    Inertia,
    /// Mass \[kg\].
    Mass,
    /// Motor torque constant \[N.m/A\].
    TorqueConstant,
    /// Viscous rotational damping \[N.m.s/rad\].
    RotationalDamping,
    /// Time \[s\].
    Time,
    /// Dimensionless ratio \[1\].
    Fraction,
}

/// Every quantity, in the order of the type definitions.
pub const QUANTITIES: [Quantity; 12] = [
    Quantity::Current,
    Quantity::Force,
    Quantity::Torque,
    Quantity::Angle,
    Quantity::AngularVelocity,
    Quantity::AngularAcceleration,
    Quantity::Inertia,
    Quantity::Mass,
    Quantity::TorqueConstant,
    Quantity::RotationalDamping,
    Quantity::Time,
    Quantity::Fraction,
];

impl Quantity {
    /// FMI type name (`declaredType`).
    pub fn type_name(self) -> &'static str {
        match self {
            Quantity::Current => "Current",
            Quantity::Force => "Force",
            Quantity::Torque => "Torque",
            Quantity::Angle => "Angle",
            Quantity::AngularVelocity => "AngularVelocity",
            Quantity::AngularAcceleration => "AngularAcceleration",
            Quantity::Inertia => "Inertia",
            Quantity::Mass => "Mass",
            Quantity::TorqueConstant => "TorqueConstant",
            Quantity::RotationalDamping => "RotationalDamping",
            Quantity::Time => "Time",
            Quantity::Fraction => "Fraction",
        }
    }

    /// Unit symbol.
    pub fn unit(self) -> &'static str {
        match self {
            Quantity::Current => "A",
            Quantity::Force => "N",
            Quantity::Torque => "N.m",
            Quantity::Angle => "rad",
            Quantity::AngularVelocity => "rad/s",
            Quantity::AngularAcceleration => "rad/s2",
            Quantity::Inertia => "kg.m2",
            Quantity::Mass => "kg",
            Quantity::TorqueConstant => "N.m/A",
            Quantity::RotationalDamping => "N.m.s/rad",
            Quantity::Time => "s",
            Quantity::Fraction => "1",
        }
    }

    /// SI base-unit exponents `(kg, m, s, A, rad)` of the unit.
    pub fn base_exponents(self) -> [i32; 5] {
        match self {
            Quantity::Current => [0, 0, 0, 1, 0],
            Quantity::Force => [1, 1, -2, 0, 0],
            Quantity::Torque => [1, 2, -2, 0, 0],
            Quantity::Angle => [0, 0, 0, 0, 1],
            Quantity::AngularVelocity => [0, 0, -1, 0, 1],
            Quantity::AngularAcceleration => [0, 0, -2, 0, 1],
            Quantity::Inertia => [1, 2, 0, 0, 0],
            Quantity::Mass => [1, 0, 0, 0, 0],
            Quantity::TorqueConstant => [1, 2, -2, -1, 0],
            Quantity::RotationalDamping => [1, 2, -1, 0, -1],
            Quantity::Time => [0, 0, 1, 0, 0],
            Quantity::Fraction => [0, 0, 0, 0, 0],
        }
    }
}

/// What a variable is, and so when it may be set.
#[derive(Debug, Clone, Copy)]
pub enum Kind {
    /// Continuous input, held over each communication step.
    Input,
    /// Output computed from the axis' ground truth.
    Output(fn(&AxisTruth) -> f64),
    /// Fixed parameter: settable only before `fmi3ExitInitializationMode`.
    Fixed {
        /// Default value from the rig-physics defaults.
        get: fn(&AxisConfig) -> f64,
        /// Writes the value into the axis configuration.
        set: fn(&mut AxisConfig, f64),
    },
    /// Tunable parameter: also settable between steps; applied at the next `fmi3DoStep`.
    Tunable,
}

/// FMI data type of a variable.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataType {
    /// `Float64`, continuous (inputs, outputs) or fixed / tunable (parameters).
    Float64,
    /// `Boolean`, discrete; stored as 0.0 / 1.0 in the value array.
    Boolean,
}

/// One per-axis variable.
#[derive(Debug, Clone, Copy)]
pub struct AxisVar {
    /// Name without the axis prefix (the FMI name is `X.name`).
    pub name: &'static str,
    /// Description for the model description.
    pub description: &'static str,
    /// FMI data type.
    pub ty: DataType,
    /// Quantity (type and unit; ignored for Boolean variables).
    pub quantity: Quantity,
    /// Input, output or parameter: when it may be set and, for outputs, how it is read.
    pub kind: Kind,
    /// Start value for inputs and tunable parameters (fixed ones take theirs from `get`).
    pub start: f64,
    /// Lowest allowed value.
    pub min: Option<f64>,
    /// Highest allowed value.
    pub max: Option<f64>,
}

/// Offsets into an axis block.
pub mod ax {
    /// Target motor current command.
    pub const I_CMD: usize = 0;
    /// External tangential force.
    pub const F_EXT: usize = 1;
    /// Rope weight mass.
    pub const LOAD_MASS: usize = 2;
    /// Holding brake command (Boolean input).
    pub const BRAKE: usize = 19;
    /// Brake holding torque (fixed parameter).
    pub const BRAKE_HOLDING_TORQUE: usize = 20;
    /// Brake state over the last substep (Boolean output).
    pub const BRAKE_ENGAGED: usize = 22;
    /// Brake torque at the joint (output).
    pub const TAU_BRAKE: usize = 23;
}

/// The per-axis variables, in value-reference order.
pub const AXIS_VARS: [AxisVar; 24] = [
    AxisVar {
        name: "i_cmd",
        description: "Target motor current of the drive's current loop (held over the step)",
        ty: DataType::Float64,
        quantity: Quantity::Current,
        kind: Kind::Input,
        start: 0.0,
        min: None,
        max: None,
    },
    AxisVar {
        name: "f_ext",
        description: "External tangential force at the lever end, load convention (opposes \
                      positive motor torque). Only with load_mass = 0: rig-physics takes one \
                      load per axis",
        ty: DataType::Float64,
        quantity: Quantity::Force,
        kind: Kind::Input,
        start: 0.0,
        min: None,
        max: None,
    },
    AxisVar {
        name: "load_mass",
        description: "Weight on the rope at the lever end; 0 = no rope, negative = the second \
                      rope pulling the other way",
        ty: DataType::Float64,
        quantity: Quantity::Mass,
        kind: Kind::Tunable,
        start: 0.0,
        min: Some(-50.0),
        max: Some(50.0),
    },
    AxisVar {
        name: "kt",
        description: "Motor torque constant Kt",
        ty: DataType::Float64,
        quantity: Quantity::TorqueConstant,
        kind: Kind::Fixed {
            get: |c| c.axis.kt_nm_per_a,
            set: |c, v| c.axis.kt_nm_per_a = v,
        },
        start: 0.0,
        min: Some(1e-6),
        max: Some(10.0),
    },
    AxisVar {
        name: "rotor_inertia",
        description: "Motor rotor inertia Jm (motor side)",
        ty: DataType::Float64,
        quantity: Quantity::Inertia,
        kind: Kind::Fixed {
            get: |c| c.axis.rotor_inertia_kgm2,
            set: |c, v| c.axis.rotor_inertia_kgm2 = v,
        },
        start: 0.0,
        min: Some(1e-9),
        max: Some(1.0),
    },
    AxisVar {
        name: "extra_inertia",
        description: "Extra joint-side inertia on top of the rocker and tray point masses",
        ty: DataType::Float64,
        quantity: Quantity::Inertia,
        kind: Kind::Fixed {
            get: |c| c.axis.extra_inertia_kgm2,
            set: |c, v| c.axis.extra_inertia_kgm2 = v,
        },
        start: 0.0,
        min: Some(0.0),
        max: Some(100.0),
    },
    AxisVar {
        name: "tray_mass",
        description: "Tray + grip + sensor mass beyond the force sensor, at the lever end",
        ty: DataType::Float64,
        quantity: Quantity::Mass,
        kind: Kind::Fixed {
            get: |c| c.axis.tray_mass_kg,
            set: |c, v| c.axis.tray_mass_kg = v,
        },
        start: 0.0,
        min: Some(0.0),
        max: Some(50.0),
    },
    AxisVar {
        name: "fc_pos",
        description: "Coulomb friction level for positive velocity",
        ty: DataType::Float64,
        quantity: Quantity::Torque,
        kind: Kind::Fixed {
            get: |c| c.axis.friction.fc_pos_nm,
            set: |c, v| c.axis.friction.fc_pos_nm = v,
        },
        start: 0.0,
        min: Some(0.0),
        max: Some(100.0),
    },
    AxisVar {
        name: "fc_neg",
        description: "Coulomb friction level (magnitude) for negative velocity",
        ty: DataType::Float64,
        quantity: Quantity::Torque,
        kind: Kind::Fixed {
            get: |c| c.axis.friction.fc_neg_nm,
            set: |c, v| c.axis.friction.fc_neg_nm = v,
        },
        start: 0.0,
        min: Some(0.0),
        max: Some(100.0),
    },
    AxisVar {
        name: "fs_pos",
        description: "Static (breakaway) friction level for positive velocity",
        ty: DataType::Float64,
        quantity: Quantity::Torque,
        kind: Kind::Fixed {
            get: |c| c.axis.friction.fs_pos_nm,
            set: |c, v| c.axis.friction.fs_pos_nm = v,
        },
        start: 0.0,
        min: Some(0.0),
        max: Some(100.0),
    },
    AxisVar {
        name: "fs_neg",
        description: "Static (breakaway) friction level (magnitude) for negative velocity",
        ty: DataType::Float64,
        quantity: Quantity::Torque,
        kind: Kind::Fixed {
            get: |c| c.axis.friction.fs_neg_nm,
            set: |c, v| c.axis.friction.fs_neg_nm = v,
        },
        start: 0.0,
        min: Some(0.0),
        max: Some(100.0),
    },
    AxisVar {
        name: "b",
        description: "Viscous friction coefficient B",
        ty: DataType::Float64,
        quantity: Quantity::RotationalDamping,
        kind: Kind::Fixed {
            get: |c| c.axis.friction.b_nm_s_per_rad,
            set: |c, v| c.axis.friction.b_nm_s_per_rad = v,
        },
        start: 0.0,
        min: Some(0.0),
        max: Some(1000.0),
    },
    AxisVar {
        name: "theta0",
        description: "Joint angle at the start time",
        ty: DataType::Float64,
        quantity: Quantity::Angle,
        kind: Kind::Fixed {
            get: |c| c.initial.theta,
            set: |c, v| c.initial.theta = v,
        },
        start: 0.0,
        min: Some(-std::f64::consts::PI),
        max: Some(std::f64::consts::PI),
    },
    AxisVar {
        name: "theta",
        description: "Joint angle",
        ty: DataType::Float64,
        quantity: Quantity::Angle,
        kind: Kind::Output(|t| t.theta),
        start: 0.0,
        min: None,
        max: None,
    },
    AxisVar {
        name: "omega",
        description: "Joint velocity",
        ty: DataType::Float64,
        quantity: Quantity::AngularVelocity,
        kind: Kind::Output(|t| t.omega),
        start: 0.0,
        min: None,
        max: None,
    },
    AxisVar {
        name: "alpha",
        description: "Joint acceleration over the last substep",
        ty: DataType::Float64,
        quantity: Quantity::AngularAcceleration,
        kind: Kind::Output(|t| t.alpha),
        start: 0.0,
        min: None,
        max: None,
    },
    AxisVar {
        name: "current",
        description: "Actual motor current (output of the drive's current loop)",
        ty: DataType::Float64,
        quantity: Quantity::Current,
        kind: Kind::Output(|t| t.current_a),
        start: 0.0,
        min: None,
        max: None,
    },
    AxisVar {
        name: "f_true",
        description: "True tangential interaction force at the lever end",
        ty: DataType::Float64,
        quantity: Quantity::Force,
        kind: Kind::Output(|t| t.force_true_n),
        start: 0.0,
        min: None,
        max: None,
    },
    AxisVar {
        name: "f_sensor",
        description: "Force the sensor between rocker and tray sees, before its dynamics and \
                      noise: F_t + tray gravity and inertia terms",
        ty: DataType::Float64,
        quantity: Quantity::Force,
        kind: Kind::Output(|t| t.force_sensor_true_n),
        start: 0.0,
        min: None,
        max: None,
    },
    AxisVar {
        name: "brake",
        description: "Holding brake command: true engages the motor brake from the next substep \
                      on (the drives engage it whenever they are not enabled), false releases it",
        ty: DataType::Boolean,
        quantity: Quantity::Fraction,
        kind: Kind::Input,
        start: 0.0,
        min: None,
        max: None,
    },
    AxisVar {
        name: "brake_holding_torque",
        description: "Holding (static) torque of the motor brake, motor side; reaches the joint \
                      as efficiency x ratio x this. 0 = the brake does nothing",
        ty: DataType::Float64,
        quantity: Quantity::Torque,
        kind: Kind::Fixed {
            get: |c| c.axis.brake_holding_torque_nm,
            set: |c, v| c.axis.brake_holding_torque_nm = v,
        },
        start: 0.0,
        min: Some(0.0),
        max: Some(100.0),
    },
    AxisVar {
        name: "brake_kinetic_fraction",
        description: "Kinetic (slipping) brake torque as a fraction of the holding torque",
        ty: DataType::Float64,
        quantity: Quantity::Fraction,
        kind: Kind::Fixed {
            get: |c| c.axis.brake_kinetic_fraction,
            set: |c, v| c.axis.brake_kinetic_fraction = v,
        },
        start: 0.0,
        min: Some(1e-6),
        max: Some(1.0),
    },
    AxisVar {
        name: "brake_engaged",
        description: "Whether the holding brake was engaged over the last substep",
        ty: DataType::Boolean,
        quantity: Quantity::Fraction,
        kind: Kind::Output(|t| if t.brake_engaged { 1.0 } else { 0.0 }),
        start: 0.0,
        min: None,
        max: None,
    },
    AxisVar {
        name: "tau_brake",
        description: "Brake torque at the joint, load convention (positive opposes positive \
                      motion; mean over the last substep); 0 while released",
        ty: DataType::Float64,
        quantity: Quantity::Torque,
        kind: Kind::Output(|t| t.tau_brake),
        start: 0.0,
        min: None,
        max: None,
    },
];

/// A variable of the value array, resolved from its index.
#[derive(Debug, Clone, Copy)]
pub enum Var {
    /// The global substep \[s\].
    Substep,
    /// A per-axis variable.
    Axis {
        /// Axis index.
        axis: usize,
        /// Its table entry.
        var: &'static AxisVar,
    },
}

/// Resolves a value-array index (VR − 1). RT-safe.
pub fn var(index: usize) -> Option<Var> {
    if index == SUBSTEP {
        return Some(Var::Substep);
    }
    let i = index.checked_sub(GLOBALS)?;
    let (axis, k) = if i < AXES * PER_AXIS_V1 {
        (i / PER_AXIS_V1, i % PER_AXIS_V1)
    } else {
        let j = i - AXES * PER_AXIS_V1;
        (j / PER_AXIS_V2, PER_AXIS_V1 + j % PER_AXIS_V2)
    };
    if axis >= AXES {
        return None;
    }
    Some(Var::Axis {
        axis,
        var: &AXIS_VARS[k],
    })
}

/// Index of per-axis variable `k` of `axis` (see the layout in the module docs).
pub const fn index(axis: usize, k: usize) -> usize {
    if k < PER_AXIS_V1 {
        GLOBALS + axis * PER_AXIS_V1 + k
    } else {
        GLOBALS + AXES * PER_AXIS_V1 + axis * PER_AXIS_V2 + (k - PER_AXIS_V1)
    }
}

/// FMI data type of the variable at `index` (`None` if there is none).
pub fn data_type(index: usize) -> Option<DataType> {
    match var(index)? {
        Var::Substep => Some(DataType::Float64),
        Var::Axis { var, .. } => Some(var.ty),
    }
}

/// Range of the substep \[s\] (rig-physics accepts at most 10 ms).
pub const SUBSTEP_RANGE: (f64, f64) = (1e-6, 1e-2);

/// Whether `value` is allowed for the variable at `index` (finite and within its range).
pub fn in_range(index: usize, value: f64) -> bool {
    if !value.is_finite() {
        return false;
    }
    match var(index) {
        Some(Var::Substep) => (SUBSTEP_RANGE.0..=SUBSTEP_RANGE.1).contains(&value),
        Some(Var::Axis { var, .. }) => {
            var.min.is_none_or(|m| value >= m) && var.max.is_none_or(|m| value <= m)
        }
        None => false,
    }
}

fn push_type(types: &mut String, q: Quantity) {
    types.push_str(&format!(
        "<Float64Type name=\"{}\" unit=\"{}\"/>",
        q.type_name(),
        q.unit()
    ));
}

/// `<UnitDefinitions>` and `<TypeDefinitions>` for the quantities above. cargo-fmi 0.3 writes
/// neither, so `scripts/fmu/build.sh` inserts this into the bundled modelDescription.xml.
pub fn type_definitions_xml() -> String {
    const BASE: [&str; 5] = ["kg", "m", "s", "A", "rad"];
    let mut units = String::from("<UnitDefinitions>");
    let mut types = String::from("<TypeDefinitions>");
    for q in QUANTITIES {
        let exps = q.base_exponents();
        // fmi-schema 0.8 (the `fmi` importer) spells the ampere attribute `a`, not the
        // standard's `A`, and rejects `A`: leave BaseUnit out for units with an ampere part
        // (it is optional) so that both FMPy and rig-fmu-host read the description.
        if exps[3] != 0 {
            units.push_str(&format!("<Unit name=\"{}\"/>", q.unit()));
            push_type(&mut types, q);
            continue;
        }
        units.push_str(&format!("<Unit name=\"{}\"><BaseUnit", q.unit()));
        for (b, e) in BASE.iter().zip(exps) {
            if e != 0 {
                units.push_str(&format!(" {b}=\"{e}\""));
            }
        }
        units.push_str("/></Unit>");
        push_type(&mut types, q);
    }
    units.push_str("</UnitDefinitions>");
    types.push_str("</TypeDefinitions>");
    units + &types
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indices_round_trip_and_out_of_range_is_none() {
        assert!(matches!(var(SUBSTEP), Some(Var::Substep)));
        for a in 0..AXES {
            for (k, spec) in AXIS_VARS.iter().enumerate() {
                match var(index(a, k)) {
                    Some(Var::Axis { axis, var }) => {
                        assert_eq!(axis, a);
                        assert_eq!(var.name, spec.name);
                    }
                    _ => panic!("index {a},{k} did not resolve"),
                }
            }
        }
        assert!(var(N_VARS).is_none());
        assert!(var(usize::MAX).is_none());
    }

    #[test]
    fn version_1_value_references_did_not_move() {
        // VR = index + 1. Version 1: substep VR 1, X.i_cmd VR 2 .. X.f_sensor VR 20,
        // Y.i_cmd VR 21 .. Y.f_sensor VR 39; the brake block follows.
        assert_eq!(index(0, ax::I_CMD), 1);
        assert_eq!(index(0, PER_AXIS_V1 - 1), 19);
        assert_eq!(index(1, ax::I_CMD), 20);
        assert_eq!(index(1, PER_AXIS_V1 - 1), 38);
        assert_eq!(index(0, ax::BRAKE), 39);
        assert_eq!(index(1, ax::BRAKE), 39 + PER_AXIS_V2);
        assert_eq!(index(1, PER_AXIS - 1), N_VARS - 1);
        let mut seen = [false; N_VARS];
        for a in 0..AXES {
            for k in 0..PER_AXIS {
                assert!(!std::mem::replace(&mut seen[index(a, k)], true));
            }
        }
        assert!(seen[1..].iter().all(|s| *s));
        assert_eq!(AXIS_VARS[ax::BRAKE].name, "brake");
        assert_eq!(
            AXIS_VARS[ax::BRAKE_HOLDING_TORQUE].name,
            "brake_holding_torque"
        );
        assert_eq!(AXIS_VARS[ax::BRAKE_ENGAGED].name, "brake_engaged");
        assert_eq!(AXIS_VARS[ax::TAU_BRAKE].name, "tau_brake");
        assert_eq!(AXIS_VARS[PER_AXIS_V1 - 1].name, "f_sensor");
    }

    #[test]
    fn names_are_unique() {
        let mut names: Vec<&str> = AXIS_VARS.iter().map(|v| v.name).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), PER_AXIS);
    }

    #[test]
    fn range_checks() {
        assert!(in_range(SUBSTEP, 1e-4));
        assert!(!in_range(SUBSTEP, 0.0));
        assert!(!in_range(SUBSTEP, 0.1));
        let kt = index(0, 3);
        assert!(in_range(kt, 0.32));
        assert!(!in_range(kt, -1.0));
        assert!(!in_range(kt, f64::NAN));
        assert!(in_range(index(1, ax::I_CMD), 1e6));
    }

    #[test]
    fn type_definitions_cover_every_quantity() {
        let xml = type_definitions_xml();
        for q in QUANTITIES {
            assert!(xml.contains(&format!("name=\"{}\"", q.type_name())));
        }
        assert!(xml.contains("<Unit name=\"N\"><BaseUnit kg=\"1\" m=\"1\" s=\"-2\"/></Unit>"));
        assert!(xml.contains("<Unit name=\"A\"/>"));
        assert!(xml.contains("<Unit name=\"1\"><BaseUnit/></Unit>"));
        assert!(!xml.contains(" A=\""));
    }
}
