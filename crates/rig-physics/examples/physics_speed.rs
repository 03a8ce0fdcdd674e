//! Prints how many axis substeps per second the rig runs (X and Y, rope and force loads,
//! LuGre friction, ripple). Run with `cargo run --release -p rig-physics --example physics_speed`.

use std::hint::black_box;
use std::time::Instant;

use rig_physics::{ForceProfile, LoadConfig, Rig, RigParams, RopeLoad};

fn main() -> Result<(), rig_physics::PhysicsError> {
    let mut params = RigParams::default();
    params.axes[0].load = LoadConfig::Rope(RopeLoad::default());
    params.axes[0].axis.ripple_amplitude_nm = 0.15;
    params.axes[1].load = LoadConfig::Force(ForceProfile::sine_sweep_30n());
    let mut rig = Rig::new(params)?;
    let axes = rig.axis_count() as f64;
    let cycles = 50_000; // 50 s of simulated time at 1 kHz, 10 substeps each
    let start = Instant::now();
    for k in 0..cycles {
        let cmd = 0.3 * (k as f64 * 1e-3).sin();
        rig.advance(1e-3, &[cmd, -cmd])?;
        black_box(rig.sample(0)?);
        black_box(rig.sample(1)?);
    }
    let elapsed = start.elapsed().as_secs_f64();
    let substeps = rig.substeps() as f64 * axes;
    println!(
        "{substeps:.0} axis substeps in {elapsed:.3} s: {:.2e} axis substeps/s, {:.1} ns per axis substep, {:.0}x real time",
        substeps / elapsed,
        elapsed / substeps * 1e9,
        rig.time() / elapsed
    );
    Ok(())
}
