//! A counting global allocator for the tests that back every "allocation-free" / "RT-safe"
//! claim in this workspace: install it in a test binary, arm it on the thread under test, run
//! the code, read the count.
//!
//! ```ignore
//! #[global_allocator]
//! static ALLOC: rig_rt::alloc_count::CountingAlloc = rig_rt::alloc_count::CountingAlloc;
//!
//! let (n, out) = rig_rt::alloc_count::count(|| hot_path());
//! assert_eq!(n.allocations, 0);
//! ```
//!
//! Counting is per thread (a thread-local flag and counters), so other test threads running
//! beside it do not disturb the result.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
    static FREES: Cell<u64> = const { Cell::new(0) };
}

/// The system allocator, counting allocations (alloc, alloc_zeroed, realloc) and frees of the
/// current thread while it is armed.
#[derive(Debug, Clone, Copy, Default)]
pub struct CountingAlloc;

fn note(counter: &'static std::thread::LocalKey<Cell<u64>>) {
    // `try_with`: the thread-locals may already be gone while a thread is torn down.
    if ARMED.try_with(Cell::get).unwrap_or(false) {
        let _ = counter.try_with(|c| c.set(c.get() + 1));
    }
}

// SAFETY: every call is forwarded unchanged to the system allocator; the bookkeeping touches
// only thread-locals of plain integers and never allocates.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(&ALLOCS);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(&ALLOCS);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(&ALLOCS);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note(&FREES);
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// What the current thread did while armed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    /// alloc, alloc_zeroed and realloc calls.
    pub allocations: u64,
    /// dealloc calls.
    pub frees: u64,
}

/// Zeroes the current thread's counters and starts counting.
pub fn arm() {
    let _ = ALLOCS.try_with(|c| c.set(0));
    let _ = FREES.try_with(|c| c.set(0));
    let _ = ARMED.try_with(|a| a.set(true));
}

/// Stops counting and returns what was counted since [`arm`].
pub fn disarm() -> Counts {
    let _ = ARMED.try_with(|a| a.set(false));
    Counts {
        allocations: ALLOCS.try_with(Cell::get).unwrap_or(0),
        frees: FREES.try_with(Cell::get).unwrap_or(0),
    }
}

/// Runs `f` armed and returns the counts with its result. Only meaningful in a binary whose
/// `#[global_allocator]` is [`CountingAlloc`].
pub fn count<R>(f: impl FnOnce() -> R) -> (Counts, R) {
    arm();
    let r = f();
    (disarm(), r)
}
