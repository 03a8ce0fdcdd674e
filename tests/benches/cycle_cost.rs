//! Per-cycle compute cost of both sides, without any bus or clock (`cargo bench -p rig-tests
//! --bench cycle_cost`): target-rt's master plus its application (joint controller, the
//! disturbance / reaction-torque estimator and the momentum observer, all on every axis) and
//! plant-emulator's emulator (physics, drives, force sensor, instruments). The master runs
//! through target-rt's cycle driver (`target_rt::cycle`, the runner's order) against the
//! emulator on an in-memory bus and a mock clock, brought up to OPERATION ENABLED, then
//! timed cycle by cycle in the run phase while following the default reference. Prints p50,
//! p99, p99.9 and max per side, so that a regression in either shows up as a number.
//!
//! Args (after `--`): CYCLES (default 20000).

use std::time::Instant;

use target_rt::master::Phase;

// The in-process pair (target-rt through its cycle driver against the emulator), shared with
// the adaptation's allocation test.
#[path = "../tests/pair/mod.rs"]
mod pair;

use pair::Pair;

fn report(name: &str, ns: &mut [u64]) {
    ns.sort_unstable();
    let q =
        |p: f64| ns[((p * ns.len() as f64).ceil() as usize).clamp(1, ns.len()) - 1] as f64 / 1e3;
    println!(
        "{name:44} p50 {:7.2} us  p99 {:7.2} us  p99.9 {:7.2} us  max {:8.2} us  ({} cycles)",
        q(0.5),
        q(0.99),
        q(0.999),
        *ns.last().unwrap_or(&0) as f64 / 1e3,
        ns.len()
    );
}

fn main() {
    let cycles: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(20_000);
    let mut p = Pair::with_options(&Pair::lockstep_options());
    // Bring-up to the run phase (bounded).
    for _ in 0..20_000 {
        if p.master.phase() == Phase::Run {
            break;
        }
        p.cycle();
    }
    assert_eq!(
        p.master.phase(),
        Phase::Run,
        "the pair did not reach the run phase"
    );
    let mut master_ns = Vec::with_capacity(cycles);
    let mut plant_ns = Vec::with_capacity(cycles);
    for _ in 0..cycles {
        let t0 = Instant::now();
        let plant = p.cycle();
        let total = t0.elapsed().as_nanos() as u64;
        master_ns.push(total.saturating_sub(plant));
        plant_ns.push(plant);
        assert_eq!(
            p.master.phase(),
            Phase::Run,
            "the run stopped: {:?}",
            p.master.stop_reason()
        );
    }
    println!(
        "per-cycle compute cost, two axes + force sensor, no bus (both sides on this thread):"
    );
    report(
        "target-rt: master + application (3 observers)",
        &mut master_ns,
    );
    report("plant-emulator: physics, drives, sensor", &mut plant_ns);
}
