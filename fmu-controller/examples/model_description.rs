//! Prints the controller FMU's modelDescription.xml (scripts/fmu/bundle.sh puts it in the
//! `.fmu`): generated from `ImpedanceFmu`'s exported metadata, see
//! scripts/fmu/model_description.rs.

#[path = "../../scripts/fmu/model_description.rs"]
#[allow(dead_code, missing_docs)]
#[macro_use]
mod md;

model_description_main!(
    rig_controller::ImpedanceFmu,
    "rig_controller",
    stop_time = 10.0
);
