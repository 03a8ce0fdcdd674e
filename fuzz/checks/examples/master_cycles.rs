//! The mean warm-up and op cycles of the `master` inputs given as arguments (what an input
//! costs: docs/fuzzing.md), e.g. `cargo run -p rig-fuzz-checks --example master_cycles --
//! fuzz/corpus-run/master/*`.
fn main() {
    let (mut inputs, mut warm, mut cycles, mut bytes) = (0usize, 0usize, 0usize, 0usize);
    for path in std::env::args().skip(1) {
        let Ok(data) = std::fs::read(&path) else {
            eprintln!("{path}: not readable");
            continue;
        };
        if let Some((w, c)) = rig_fuzz_checks::master::input_cycles(&data) {
            inputs += 1;
            warm += w;
            cycles += c;
            bytes += data.len();
        }
    }
    let mean = |x: usize| x as f64 / inputs.max(1) as f64;
    println!(
        "{inputs} inputs: mean warm-up {:.1} cycles, mean op cycles {:.1}, mean length {:.1} bytes",
        mean(warm),
        mean(cycles),
        mean(bytes)
    );
}
