//! Prints the plant FMU's modelDescription.xml without units and types (scripts/fmu/build.sh
//! inserts those with patch_model_description.py and zips it with scripts/fmu/bundle.sh):
//! generated from `RigFmu`'s exported metadata, see scripts/fmu/model_description.rs.

#[path = "../../scripts/fmu/model_description.rs"]
#[allow(dead_code, missing_docs)]
#[macro_use]
mod md;

model_description_main!(rig_plant::RigFmu, "rig_plant", stop_time = 2.0);
