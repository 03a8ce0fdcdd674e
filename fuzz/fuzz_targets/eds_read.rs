#![no_main]
//! See rig_fuzz_checks (the invariants) and docs/fuzzing.md.

// Counts allocations for the targets' "no allocation on the RT path" checks.
#[global_allocator]
static GLOBAL: rig_rt::alloc_count::CountingAlloc = rig_rt::alloc_count::CountingAlloc;

libfuzzer_sys::fuzz_target!(|data: &[u8]| rig_fuzz_checks::run("eds_read", data));
