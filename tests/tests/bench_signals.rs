//! rig-bench names the plant's truth signals before a run (to refuse an unknown one in a test
//! file): its list must be the plant's.

#[test]
fn the_bench_knows_the_truth_signals_the_plant_writes() {
    assert_eq!(
        rig_bench::TRUTH_AXIS_SIGNALS,
        plant_emulator::runner::TRUTH_AXIS_SIGNALS
    );
    let axes = ["x", "y"];
    let want: Vec<String> = plant_emulator::runner::truth_header(&axes)
        .into_iter()
        .map(|h| format!("truth.{h}"))
        .collect();
    assert_eq!(rig_bench::truth_signals(&axes), want);
}
