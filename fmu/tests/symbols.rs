//! The built FMU library exports exactly the FMI 3.0 functions of the headers, by name, plus
//! fmi-export's model metadata statics and the three capability queries cargo-fmi reads when it
//! writes the model description; nothing else named `fmi3*`.

use std::path::PathBuf;

/// The cdylib cargo built beside this test (`target/<profile>/deps/librig_plant.so`).
fn library() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let deps = exe.parent().expect("deps directory");
    let lib = deps.join(format!(
        "{}rig_plant{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    ));
    assert!(lib.exists(), "{} not built", lib.display());
    lib
}

#[test]
fn every_header_function_is_exported_by_name() {
    let lib = library();
    // SAFETY: loading our own FMU library runs no initialisers of consequence (Rust cdylib).
    let handle = unsafe { libloading::Library::new(&lib) }.expect("dlopen the FMU library");
    for name in rig_plant::FMI3_FUNCTIONS {
        // SAFETY: only the address is looked up; nothing is called.
        let sym = unsafe { handle.get::<*const ()>(name.as_bytes()) };
        assert!(sym.is_ok(), "{name} is not exported by {}", lib.display());
    }
}

/// Not FMI 3.0 functions: fmi-export's capability queries, which cargo-fmi calls to fill in the
/// model description (cargo-fmi 0.3.0, src/extractor.rs).
const CARGO_FMI_QUERIES: &[&str] = &[
    "fmi3SupportsModelExchange",
    "fmi3SupportsCoSimulation",
    "fmi3SupportsScheduledExecution",
];

#[test]
fn no_other_fmi3_symbols_are_exported() {
    let lib = library();
    let Ok(out) = std::process::Command::new("nm")
        .args(["-D", "--defined-only"])
        .arg(&lib)
        .output()
    else {
        eprintln!("nm not found: skipping the check for extra symbols");
        return;
    };
    assert!(out.status.success(), "nm failed");
    let text = String::from_utf8_lossy(&out.stdout);
    let exported: Vec<&str> = text
        .lines()
        .filter_map(|l| l.split_whitespace().nth(2))
        .filter(|s| s.starts_with("fmi3"))
        .collect();
    let extra: Vec<_> = exported
        .iter()
        .filter(|s| !rig_plant::FMI3_FUNCTIONS.contains(s))
        .filter(|s| !CARGO_FMI_QUERIES.contains(s))
        .collect();
    assert!(
        extra.is_empty(),
        "exported but not in the FMI 3.0 headers: {extra:?}"
    );
    assert_eq!(
        exported.len(),
        rig_plant::FMI3_FUNCTIONS.len() + CARGO_FMI_QUERIES.len(),
        "{exported:?}"
    );
}
