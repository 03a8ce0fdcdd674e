//! Prints the controller FMU's modelDescription.xml (scripts/fmu/bundle.sh puts it in the
//! `.fmu`): generated from `ImpedanceFmu`'s exported metadata, see
//! scripts/fmu/model_description.rs.

#[path = "../../scripts/fmu/model_description.rs"]
#[allow(dead_code, missing_docs)]
mod md;

fn main() -> Result<(), fmi::schema::Error> {
    let pkg = md::Package {
        model_identifier: "rig_controller",
        name: env!("CARGO_PKG_NAME"),
        version: env!("CARGO_PKG_VERSION"),
        description: env!("CARGO_PKG_DESCRIPTION"),
        license: env!("CARGO_PKG_LICENSE"),
    };
    let experiment = fmi::schema::fmi3::DefaultExperiment {
        start_time: Some(0.0),
        stop_time: Some(10.0),
        step_size: Some(0.001),
        ..Default::default()
    };
    println!(
        "{}",
        md::model_description_xml::<rig_controller::ImpedanceFmu>(&pkg, Some(experiment))?
    );
    Ok(())
}
