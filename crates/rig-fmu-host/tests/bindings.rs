//! The FMI bindings checked in under `third_party/fmi-sys/src/bindings/` are exactly what
//! bindgen makes of the headers shipped beside them (upstream fmi-sys 0.6.0's `build.rs`
//! settings, which this copy no longer runs: see `third_party/fmi-sys/PATCHED.md`).
//!
//! Needs libclang at run time. Without it the test says so and passes, unless
//! `FMI_SYS_REQUIRE_BINDGEN=1` (scripts/fmu/test.sh) makes that a failure.
//! `FMI_SYS_BLESS=1` rewrites the checked-in files instead of comparing.

use std::path::{Path, PathBuf};

fn crate_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../third_party/fmi-sys")
}

/// The three builders of upstream's build.rs, with header paths made absolute, formatted with
/// prettyplease (in-process, so the text does not depend on a rustfmt binary and its config).
/// Per file: its name, a declaration it must contain, and the builder.
fn builders(dir: &Path) -> Vec<(&'static str, &'static str, bindgen::Builder)> {
    let h = |p: &str| dir.join(p).to_string_lossy().into_owned();
    vec![
        (
            "fmi2_bindings.rs",
            "pub unsafe fn fmi2DoStep(",
            bindgen::Builder::default()
                .header(h("fmi-standard2/headers/fmi2Functions.h"))
                .dynamic_link_require_all(false)
                .dynamic_library_name("Fmi2Binding")
                .allowlist_item("fmi2.*")
                .wrap_unsafe_ops(true)
                .formatter(bindgen::Formatter::Prettyplease),
        ),
        (
            "fmi3_bindings.rs",
            "pub unsafe fn fmi3DoStep(",
            bindgen::Builder::default()
                .header(h("fmi-standard3/headers/fmi3Functions.h"))
                .dynamic_link_require_all(false)
                .dynamic_library_name("Fmi3Binding")
                .allowlist_item("fmi3.*")
                .wrap_unsafe_ops(true)
                .formatter(bindgen::Formatter::Prettyplease),
        ),
        (
            "ls_bus_bindings.rs",
            "pub struct fmi3LsBusCanOperationCanTransmit",
            bindgen::Builder::default()
                .header(h("fmi-ls-bus/headers/fmi3LsBusCan.h"))
                .header(h("fmi-ls-bus/headers/fmi3LsBusUtil.h"))
                .clang_arg(format!("-I{}", h("fmi-standard3/headers")))
                .dynamic_link_require_all(false)
                .allowlist_item("fmi3LsBus.*")
                .allowlist_item("FMI3_LS_BUS.*")
                .wrap_unsafe_ops(true)
                .formatter(bindgen::Formatter::Prettyplease),
        ),
    ]
}

#[test]
fn checked_in_bindings_equal_bindgen_output_of_the_headers() {
    let dir = crate_dir();
    let require = std::env::var("FMI_SYS_REQUIRE_BINDGEN").is_ok_and(|v| v == "1");
    let bless = std::env::var("FMI_SYS_BLESS").is_ok_and(|v| v == "1");
    let mut checked = 0;
    for (file, must_have, builder) in builders(&dir) {
        // bindgen panics when it cannot load libclang; a header problem is an Err (a failure).
        let generated =
            match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| builder.generate())) {
                // `write` is what upstream's `write_to_file` does (with its formatting).
                Ok(Ok(b)) => {
                    let mut buf = Vec::new();
                    b.write(Box::new(&mut buf)).expect("writing to memory");
                    String::from_utf8(buf).expect("bindgen writes UTF-8")
                }
                Ok(Err(e)) => panic!("bindgen failed on the headers of {file}: {e}"),
                Err(_) => {
                    assert!(!require, "bindgen could not load libclang to check {file}");
                    eprintln!(
                        "SKIPPED: no libclang here to regenerate the bindings; \
                     FMI_SYS_REQUIRE_BINDGEN=1 makes this a failure"
                    );
                    return;
                }
            };
        let path = dir.join("src/bindings").join(file);
        if bless {
            std::fs::write(&path, &generated).expect("writing the bindings");
            continue;
        }
        let checked_in = std::fs::read_to_string(&path).expect("reading the checked-in bindings");
        assert!(
            checked_in == generated,
            "{} differs from bindgen's output of the headers: regenerate with FMI_SYS_BLESS=1 \
             (first differing line: {:?})",
            path.display(),
            checked_in
                .lines()
                .zip(generated.lines())
                .find(|(a, b)| a != b)
        );
        // Not a vacuous comparison: the declarations the importer uses are in there.
        assert!(generated.contains(must_have), "{file}: no {must_have:?}");
        checked += 1;
    }
    assert!(bless || checked == 3);
}
