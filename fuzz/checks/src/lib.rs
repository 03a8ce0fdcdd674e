//! The invariants of every fuzz target, as plain functions over bytes.
//!
//! `fuzz/` (cargo-fuzz, nightly, outside the workspace) calls these through one-line
//! `fuzz_target!` bodies; `tests/replay.rs` runs the same functions over the committed corpora
//! (`fuzz/corpus/<target>/`) and the minimised crash inputs (`fuzz/regressions/<target>/`) on
//! stable, inside the normal workspace build. Each function panics when an invariant breaks
//! (that is the finding); a rejected input is not a finding. Structured targets decode their
//! bytes with [`arbitrary`], so every byte string is a valid input. See docs/fuzzing.md.

pub mod can;
pub mod canopen;
pub mod emulator;
pub mod files;
pub mod http;
pub mod master;
mod support;

pub use support::allocations;

/// Every target, by the name of its `fuzz/fuzz_targets/<name>.rs` and corpus directory.
pub const TARGETS: &[&str] = &[
    "can_msgpack",
    "can_text",
    "sdo_server",
    "pdo_mapping",
    "nmt_hb_emcy",
    "http_patch",
    "http_capture",
    "fmu_mapping",
    "friction_model",
    "load_spec",
    "fault_scenario",
    "emulator",
    "master",
    "eds_read",
];

/// Runs target `name` on `data`. Panics on a broken invariant or an unknown name.
pub fn run(name: &str, data: &[u8]) {
    match name {
        "can_msgpack" => can::msgpack(data),
        "can_text" => can::text(data),
        "sdo_server" => canopen::sdo_server(data),
        "pdo_mapping" => canopen::pdo_mapping(data),
        "nmt_hb_emcy" => canopen::nmt_hb_emcy(data),
        "http_patch" => http::patch(data),
        "http_capture" => http::capture(data),
        "fmu_mapping" => files::fmu_mapping(data),
        "friction_model" => files::friction_model(data),
        "load_spec" => files::load_spec(data),
        "fault_scenario" => files::fault_scenario(data),
        "emulator" => emulator::frames(data),
        "master" => master::frames(data),
        "eds_read" => canopen::eds_read(data),
        _ => panic!("unknown fuzz target {name:?}"),
    }
}
