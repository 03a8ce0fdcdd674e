//! The parameter schedule (`--param-schedule`) is RT-safe on the cycle path: finding the due
//! snapshot and applying it (the adaptation's settings and a rebuild of the observers
//! included) allocate nothing, counted by a global allocator while armed.

use rig_rt::alloc_count::{self, CountingAlloc};
use target_rt::app::{AppParams, RigApp};
use target_rt::schedule::ParamSchedule;

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn due_snapshots_apply_without_allocating() {
    let start = AppParams::default();
    let text = r#"{"entries": [
        {"cycle": 100, "set": {"kp_pos": 30}},
        {"cycle": 200, "set": {"ref_amplitude": 0.1, "kv": 20}},
        {"cycle": 300, "set": {"observer_g": 50}},
        {"cycle": 400, "set": {"dither_amplitude_nm": 3.5, "dither_freq_hz": 20}},
        {"cycle": 500, "set": {"adapt_forgetting": 0.995, "adapt_excitation_rad_s": 0.05}},
        {"cycle": 600, "set": {"adapt_enable": false, "ktn": 0.33}}
    ]}"#;
    let mut schedule = ParamSchedule::parse(text, &start).unwrap();
    let mut app = RigApp::new(start, 2, None).unwrap();
    let (counts, applied) = alloc_count::count(|| {
        let mut applied = 0;
        for cycle in 0..1_000u64 {
            if let Some(p) = schedule.due(cycle) {
                app.apply_params(p).unwrap();
                applied += 1;
            }
        }
        applied
    });
    assert_eq!(applied, 6);
    assert_eq!(counts.allocations, 0, "{counts:?}");
    assert_eq!(counts.frees, 0, "{counts:?}");
    assert_eq!(app.params().gains.kp_pos, 30.0);
    assert_eq!(app.params().gains.kv, 20.0);
    assert_eq!(app.params().observer_g, 50.0);
    assert_eq!(app.params().dither.amplitude_nm, 3.5);
    assert_eq!(app.params().dither.frequency_hz, 20.0);
    assert_eq!(app.params().adapt.forgetting, 0.995);
    assert_eq!(app.params().adapt.excitation_rad_s, 0.05);
    assert!(!app.params().adapt.enabled);
}
