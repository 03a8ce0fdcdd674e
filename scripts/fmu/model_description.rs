//! The modelDescription.xml of one of our FMI 3.0 FMUs, from the model's own metadata (the
//! `Model` impl that the FMU exports), as cargo-fmi 0.3 writes it but without a generation
//! date (so that the same source gives the same FMU). Included by the `model_description`
//! example of `fmu/` and `fmu-controller/` (`#[path]`); `scripts/fmu/bundle.sh` zips the result
//! with the built library.

use fmi::fmi3::binding;
use fmi::schema::fmi3 as schema;
use fmi_export::fmi3::Model;

/// Package facts the description names (from the including crate's `env!("CARGO_PKG_*")`).
pub struct Package {
    pub model_identifier: &'static str,
    pub name: &'static str,
    pub version: &'static str,
    pub description: &'static str,
    pub license: &'static str,
}

/// The model description of `M`, serialized.
pub fn model_description_xml<M: Model>(
    pkg: &Package,
    default_experiment: Option<schema::DefaultExperiment>,
) -> Result<String, fmi::schema::Error> {
    let meta = M::build_toplevel_metadata();
    // SAFETY: fmi3Version is the header's NUL-terminated version string.
    let fmi_version =
        unsafe { std::ffi::CStr::from_ptr(binding::fmi3Version.as_ptr() as _) }.to_string_lossy();
    let id = pkg.model_identifier.to_string();
    let md = schema::Fmi3ModelDescription {
        fmi_version: fmi_version.into_owned(),
        model_name: pkg.name.to_string(),
        instantiation_token: M::INSTANTIATION_TOKEN.to_string(),
        description: Some(pkg.description.to_string()),
        version: Some(pkg.version.to_string()),
        copyright: Some(pkg.license.to_string()),
        license: Some(pkg.license.to_string()),
        generation_tool: Some("rust-fmi (hil-rig scripts/fmu)".to_string()),
        model_variables: meta.model_variables,
        model_structure: meta.model_structure,
        default_experiment,
        model_exchange: M::SUPPORTS_MODEL_EXCHANGE.then(|| schema::Fmi3ModelExchange {
            model_identifier: id.clone(),
            can_get_and_set_fmu_state: Some(false),
            can_serialize_fmu_state: Some(false),
            ..Default::default()
        }),
        co_simulation: M::SUPPORTS_CO_SIMULATION.then(|| schema::Fmi3CoSimulation {
            model_identifier: id.clone(),
            can_handle_variable_communication_step_size: Some(true),
            has_event_mode: Some(false),
            ..Default::default()
        }),
        scheduled_execution: M::SUPPORTS_SCHEDULED_EXECUTION.then(|| {
            schema::Fmi3ScheduledExecution {
                model_identifier: id.clone(),
                ..Default::default()
            }
        }),
        ..Default::default()
    };
    fmi::schema::serialize(&md, false)
}

/// The `main` of a `model_description` example: prints `$model`'s description with the
/// including crate's package facts and a default experiment from 0 to `$stop` s in 1 ms steps.
macro_rules! model_description_main {
    ($model:ty, $id:literal, stop_time = $stop:expr) => {
        fn main() -> Result<(), fmi::schema::Error> {
            let pkg = md::Package {
                model_identifier: $id,
                name: env!("CARGO_PKG_NAME"),
                version: env!("CARGO_PKG_VERSION"),
                description: env!("CARGO_PKG_DESCRIPTION"),
                license: env!("CARGO_PKG_LICENSE"),
            };
            let experiment = fmi::schema::fmi3::DefaultExperiment {
                start_time: Some(0.0),
                stop_time: Some($stop),
                step_size: Some(0.001),
                ..Default::default()
            };
            println!(
                "{}",
                md::model_description_xml::<$model>(&pkg, Some(experiment))?
            );
            Ok(())
        }
    };
}
