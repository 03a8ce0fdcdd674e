//! Per-step cost of the FMU-hosted plant against the native plant, side by side in one run.
//!
//! `cargo run --release -p rig-fmu-host --example bench_plant [-- <rig_plant.fmu> [steps]]`
//!
//! Both run the default two-axis rig through `rig_physics::Plant`: `advance(1 ms)` (ten 100 µs
//! substeps) then `truth` + `sample` of each axis, as the emulator's 1 kHz cycle would.

use std::time::Instant;

use rig_fmu_host::{FmuMapping, FmuPlant};
use rig_physics::{Plant, Rig, RigParams};

fn run(plant: &mut dyn Plant, steps: usize) -> Result<Vec<f64>, Box<dyn std::error::Error>> {
    let mut ns = Vec::with_capacity(steps);
    let mut sink = 0.0;
    for k in 0..steps {
        let cmd = if (k / 500) % 2 == 0 {
            [0.3, -0.2]
        } else {
            [-0.3, 0.2]
        };
        let t0 = Instant::now();
        plant.advance(1e-3, &cmd)?;
        for a in 0..plant.axis_count() {
            sink += plant.truth(a)?.theta;
            sink += plant.sample(a)?.force_sensor_n;
        }
        ns.push(t0.elapsed().as_nanos() as f64);
    }
    std::hint::black_box(sink);
    ns.sort_by(f64::total_cmp);
    Ok(ns)
}

fn stats(ns: &[f64]) -> (f64, f64, f64, f64) {
    let mean = ns.iter().sum::<f64>() / ns.len() as f64;
    let q = |p: f64| ns[((ns.len() - 1) as f64 * p) as usize] / 1e3;
    (mean / 1e3, q(0.5), q(0.99), q(1.0))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let fmu = args.next().unwrap_or_else(|| {
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../target/fmu/rig_plant.fmu"
        )
        .into()
    });
    let steps: usize = args.next().map(|s| s.parse()).transpose()?.unwrap_or(5000);

    let mut native = Rig::new(RigParams::default())?;
    let mut hosted = FmuPlant::load(&fmu, &FmuMapping::rig_plant())?;
    // Warm-up, then the measured runs.
    run(&mut native, 200)?;
    run(&mut hosted, 200)?;
    let n = stats(&run(&mut native, steps)?);
    let h = stats(&run(&mut hosted, steps)?);
    println!("per 1 ms step (advance + truth + sample, 2 axes), {steps} steps, in µs:");
    println!(
        "{:<22}{:>10}{:>10}{:>10}{:>10}",
        "plant", "mean", "p50", "p99", "max"
    );
    for (name, s) in [("native Rig", n), ("FMU (rig_plant.fmu)", h)] {
        println!(
            "{:<22}{:>10.2}{:>10.2}{:>10.2}{:>10.2}",
            name, s.0, s.1, s.2, s.3
        );
    }
    println!(
        "FMU overhead: {:.2} µs per step ({:.2}x)",
        h.0 - n.0,
        h.0 / n.0
    );
    Ok(())
}
