//! target-rt's whole application step with the Kt / friction adaptation on and its windows in
//! use allocates nothing: master and `RigApp` (three observers, the adapter, the second
//! Kalman observer, the dither's period mean, the controller) against the in-process
//! emulator, counted per cycle on the target side only by a per-thread counting allocator.
//! The motion (an 8 s sine of 0.25 rad) reverses every 4 s, so both kinds of adaptation
//! window (c: matched speeds of one sign; ρ: reversal pairs) are taken during the count.
//!
//! Also the adapter's cost: `cargo test --release -p rig-tests --test adaptive_cycle_alloc --
//! --ignored --nocapture` times the application step with the adaptation on and off, side
//! by side in one run (two pairs stepped alternately, so both see the same machine load).

mod pair;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use pair::Pair;
use target_rt::master::Phase;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<[u64; 2]> = const { Cell::new([0, 0]) };
}

fn note(i: usize) {
    // `try_with`: never panic in the allocator (thread teardown).
    let _ = ARMED.try_with(|a| {
        if a.get() {
            COUNT.with(|c| {
                let mut v = c.get();
                v[i] += 1;
                c.set(v);
            });
        }
    });
}

struct Counting;

// SAFETY: forwards to the system allocator; the bookkeeping touches only const-initialised
// thread-locals of plain integers (no allocation, no re-entrancy).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(0);
        // SAFETY: the caller's contract is passed on.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(0);
        // SAFETY: as for `alloc`.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(0);
        // SAFETY: `ptr` came from `System` with `layout`; the caller's contract is passed on.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note(1);
        // SAFETY: `ptr` came from `System` with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

mod alloc_count {
    use super::{ARMED, COUNT};

    pub struct Counts {
        pub allocations: u64,
        pub frees: u64,
    }

    pub fn arm() {
        COUNT.with(|c| c.set([0, 0]));
        ARMED.with(|a| a.set(true));
    }

    /// The plant's part of a cycle is not counted: `true` pauses, `false` resumes (only
    /// while armed: the pair calls it on every cycle).
    pub fn pause(entering: bool) {
        thread_local! {
            static PAUSED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
        }
        if entering {
            let armed = ARMED.with(|a| a.replace(false));
            PAUSED.with(|p| p.set(armed));
        } else if PAUSED.with(|p| p.replace(false)) {
            ARMED.with(|a| a.set(true));
        }
    }

    pub fn disarm() -> Counts {
        ARMED.with(|a| a.set(false));
        let [allocations, frees] = COUNT.with(|c| c.get());
        Counts { allocations, frees }
    }
}

#[test]
fn the_application_step_with_the_adaptation_on_does_not_allocate() {
    let mut p = Pair::new(true);
    p.bus.around_plant = alloc_count::pause;
    p.run_to_run_phase();
    // The start blend and the first approach to a reversal, uncounted.
    for _ in 0..500 {
        p.cycle();
    }
    let base_fc = p.app.inner.params().friction.fc_pos;
    let (mut allocs, mut frees, mut active, mut cycles) = (0u64, 0u64, 0u64, 0u64);
    let mut fc_moved = false;
    for _ in 0..12_000 {
        // Only target-rt's part of the cycle (its master, the driver and the application
        // step) is counted: the emulator and the in-process bus are the harness.
        alloc_count::arm();
        p.cycle();
        let c = alloc_count::disarm();
        allocs += c.allocations;
        frees += c.frees;
        cycles += 1;
        assert_eq!(p.master.phase(), Phase::Run, "{:?}", p.master.stop_reason());
        if let Some(s) = p.app.inner.signals(0) {
            active += u64::from(s.adapt_active == 1.0);
            fc_moved |= s.fc_pos_adaptive != base_fc;
        }
    }
    eprintln!(
        "{cycles} cycles: {allocs} allocations, {frees} frees; adaptation windows used in \
         {active} cycles; friction scale moved: {fc_moved}"
    );
    assert_eq!(allocs, 0, "allocations on the cycle path");
    assert_eq!(frees, 0, "frees on the cycle path");
    // The adapter did work during the count: windows for c, and a reversal pair for ρ (only
    // those change the friction).
    assert!(active >= 100, "adaptation windows used in {active} cycles");
    assert!(fc_moved, "no reversal pair was used (ρ never changed)");
}

/// The adapter's cost per cycle: the application step timed with the adaptation on and off,
/// two pairs stepped alternately in one run; prints the medians and p99s of each and their
/// difference. Ignored by default (a measurement, not a check: run it in release).
#[test]
#[ignore]
fn adapter_cost_per_cycle() {
    let cycles: usize = std::env::var("ADAPT_COST_CYCLES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20_000);
    let mut on = Pair::new(true);
    let mut off = Pair::new(false);
    on.run_to_run_phase();
    off.run_to_run_phase();
    for _ in 0..500 {
        on.cycle();
        off.cycle();
    }
    let mut ns = [Vec::with_capacity(cycles), Vec::with_capacity(cycles)];
    for k in 0..cycles {
        // Alternate which goes first, so that neither always runs on a warm cache.
        let order: [usize; 2] = if k % 2 == 0 { [0, 1] } else { [1, 0] };
        for &i in &order {
            let p = if i == 0 { &mut on } else { &mut off };
            p.cycle();
            ns[i].push(p.app.step_ns);
            assert_eq!(p.master.phase(), Phase::Run);
        }
    }
    let q = |v: &mut Vec<u64>, p: f64| {
        v.sort_unstable();
        v[((p * v.len() as f64) as usize).min(v.len() - 1)]
    };
    let [mut a, mut b] = ns;
    let (a50, a99) = (q(&mut a, 0.5), q(&mut a, 0.99));
    let (b50, b99) = (q(&mut b, 0.5), q(&mut b, 0.99));
    let (ma, mb) = (
        a.iter().sum::<u64>() as f64 / a.len() as f64,
        b.iter().sum::<u64>() as f64 / b.len() as f64,
    );
    println!(
        "RigApp::step, 2 axes, {cycles} cycles each:\n  adaptation on : median {a50} ns, p99 {a99} ns, mean {ma:.0} ns\n  adaptation off: median {b50} ns, p99 {b99} ns, mean {mb:.0} ns\n  difference    : median {} ns, mean {:.0} ns per cycle (both axes)",
        a50 as i64 - b50 as i64,
        ma - mb
    );
}
