//! rig-bench names the plant's truth columns before a run (to refuse an unknown one in a test
//! file): its names must be the plant's header (both come from rig_profile::TRUTH_AXIS_SIGNALS).

#[test]
fn the_bench_knows_the_truth_signals_the_plant_writes() {
    let axes = ["x", "y"];
    let want: Vec<String> = plant_emulator::runner::truth_header(&axes)
        .into_iter()
        .map(|h| format!("truth.{h}"))
        .collect();
    assert_eq!(rig_bench::truth_signals(&axes), want);
}
