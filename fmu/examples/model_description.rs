//! Prints the plant FMU's modelDescription.xml without units and types (scripts/fmu/build.sh
//! inserts those with patch_model_description.py and zips it with scripts/fmu/bundle.sh):
//! generated from `RigFmu`'s exported metadata, see scripts/fmu/model_description.rs.

#[path = "../../scripts/fmu/model_description.rs"]
#[allow(dead_code, missing_docs)]
mod md;

fn main() -> Result<(), fmi::schema::Error> {
    let pkg = md::Package {
        model_identifier: "rig_plant",
        name: env!("CARGO_PKG_NAME"),
        version: env!("CARGO_PKG_VERSION"),
        description: env!("CARGO_PKG_DESCRIPTION"),
        license: env!("CARGO_PKG_LICENSE"),
    };
    let experiment = fmi::schema::fmi3::DefaultExperiment {
        start_time: Some(0.0),
        stop_time: Some(2.0),
        step_size: Some(0.001),
        ..Default::default()
    };
    println!(
        "{}",
        md::model_description_xml::<rig_plant::RigFmu>(&pkg, Some(experiment))?
    );
    Ok(())
}
